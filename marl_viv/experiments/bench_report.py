"""``python -m marl_viv.bench report``: the results pages of ``benchmarks/results``, generated from its JSON.

Each topic folder (``benchmarks/results/TOPIC/``) holds the JSON files that benches wrote there (``bench.json`` of
``bench underactuated``, ``transfer``, ``identify``, ``robustness``, or the ``--json`` output of ``bench plant`` and
``bench train`` saved to a file). ``report`` turns every folder into one page, ``benchmarks/results/TOPIC.md``: per
JSON file its command and machine (the ``command`` and ``machine`` fields each bench records), a table of its
results and its summary. ``--check`` regenerates in memory and exits 1 when a page on disk differs from its JSON.
"""

from __future__ import annotations

from pathlib import Path

from marl_viv.errors import ConfigError
from marl_viv.run_dir import read_json


def _pair(row: dict, a: str, b: str, scale: float = 100.0) -> str:
    if row.get(a) is None or row.get(b) is None:
        return ""
    return f"{scale * row[a]:.1f} / {scale * row[b]:.1f}"


def _twin(twin: int | str) -> str:
    """A bench identify row's rig: ``random:SEED`` or a shipped twin's name."""
    return f"random:{twin}" if isinstance(twin, int) else f"`{twin}`"


def _num(v, fmt: str = "{:.1f}") -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, dict):
        return ", ".join(f"{k} {n}" for k, n in v.items()) or "0"
    return fmt.format(v) if isinstance(v, float) else str(v)


COLUMNS = {
    "underactuated": [
        ("case", lambda r: r["case"]), ("seed", lambda r: str(r["seed"])),
        ("deployed Δ_u / Δ_d %", lambda r: _pair(r, "delta_u", "delta_d")),
        ("steady training Δ_u / Δ_d %", lambda r: _pair(r, "train_delta_u", "train_delta_d")),
        ("score", lambda r: _num(r.get("score"))), ("× best law", lambda r: _num(r.get("ratio"), "{:.2f}")),
        ("robust worst / mean", lambda r: (f"{r['robust_worst']:.1f} / {r['robust_mean']:.1f}"
                                           if r.get("robust_worst") is not None else "not measured")),
        ("env-steps", lambda r: f"{r['env_steps']:,}"), ("passed", lambda r: _num(r.get("passed")))],
    "transfer": [
        ("rig", lambda r: f"`{r['rig']}`"), ("seed", lambda r: str(r["seed"])),
        ("variant", lambda r: r["variant"] + (f" ({r['chosen']})" if r.get("chosen") else "")),
        ("zero-shot Δ_u / Δ_d %", lambda r: _pair(r, "zero_shot_delta_u", "zero_shot_delta_d")),
        ("rig episodes", lambda r: str(r["rig_episodes"])), ("reached", lambda r: _num(r.get("reached"))),
        ("deployed after Δ_u / Δ_d %", lambda r: _pair(r, "deployed_delta_u", "deployed_delta_d")),
        ("kept (start / fine-tuned score)", lambda r: "" if "kept" not in r else
         f"{r['kept']} ({r['judged_start_score']:.1f} / {r['judged_fine_tuned_score']:.1f})"),
        ("aborts", lambda r: _num(r.get("aborts")))],
    "identify": [
        ("twin", lambda r: _twin(r["twin"])),
        ("verdict", lambda r: r["verdict"]),
        ("loss", lambda r: _num(r.get("loss"), "{:.3g}")),
        ("parameter errors %", lambda r: ", ".join(f"{k} {100 * v:+.1f}" for k, v in r.get("errors", {}).items()
                                                   if v is not None)),
        ("response error (mean) %", lambda r: f"{100 * r['response_error_mean']:.1f}"),
        ("undetermined: at the centre / the fit's value", lambda r: " / ".join(
            ", ".join(r.get(key) or []) or "-" for key in ("kept_nominal", "weak")))],
    "train": [
        ("seed", lambda r: str(r["seed"])), ("algo", lambda r: r["algo"]), ("reached", lambda r: _num(r["reached"])),
        ("wall s", lambda r: _num(r["wall_s"], "{:.2f}")), ("env-steps", lambda r: f"{r['env_steps']:,}"),
        ("deployed Δ_u / Δ_d %", lambda r: _pair(r, "delta_u", "delta_d"))],
    "plant": [
        ("num_envs", lambda r: str(r["num_envs"])), ("env-steps/s", lambda r: f"{r['env_steps_per_s']:,.0f}"),
        ("baseline env-steps/s", lambda r: f"{r['baseline_env_steps_per_s']:,.0f}"),
        ("ratio", lambda r: _num(r["ratio"]))],
}


def kind(res: dict) -> str:
    """Which bench wrote ``res`` (a key of COLUMNS, or 'robustness'), told by the keys of its results."""
    if "departures" in res:
        return "robustness"
    rows = res.get("results") or [{}]
    if not isinstance(rows, list) or not isinstance(rows[0], dict):
        rows = [{}]
    for name, keys in (("underactuated", {"case", "score"}), ("transfer", {"rig", "variant"}),
                       ("identify", {"twin", "verdict"}), ("train", {"algo", "wall_s"}),
                       ("plant", {"num_envs", "env_steps_per_s"})):
        if keys <= set(rows[0]):
            return name
    raise ConfigError(f"a results file holds no bench result this report knows (keys {sorted(res)[:8]}): give "
                      f"the JSON of bench underactuated, transfer, identify, robustness, plant or train.")


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "-|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]


def _summary(res: dict, k: str) -> list[str]:
    """The bench's own summary figures, as bullet lines."""
    out = []
    if k == "underactuated":
        n = len(res.get("seeds", []))
        out.append("passed (nominal and robust criteria): " + ", ".join(f"{c} {v}/{n}" for c, v in
                                                                         res["passed"].items()))
        if "passed_nominal" in res:
            out.append("passed (nominal criteria only): " + ", ".join(f"{c} {v}/{n}" for c, v in
                                                                       res["passed_nominal"].items()))
        for c, b in res.get("baselines", {}).items():
            rob = (f"; over R worst {b['robust_worst']:.1f}, mean {b['robust_mean']:.1f}" if "robust_worst" in b
                   else "")
            out.append(f"best classical law, {c}: score {b['score']:.1f} ({b['law']}){rob}")
        out.append(f"pass rule: score >= {res.get('ratio', 0.95)} x the best law's and Δ_d >= "
                   f"{100 * res.get('delta_d_min', 0.85):.0f} %" + (", and over R worst >= 84, mean >= 90"
                                                                      if "passed_nominal" in res else ""))
    elif k == "transfer":
        out.append(f"task {res.get('task')}, target {res.get('metric')} >= {res.get('target')}, emulator time "
                   f"scale {res.get('time_scale')}")
        for rig, per in res.get("summary", {}).items():
            out.append(f"`{rig}`: " + "; ".join(f"{v} reached {s['reached']}/{s['seeds']}, median "
                                               f"{s['median_rig_episodes']} rig episodes"
                                               + (f", at the target zero-shot {s['zero_shot_at_target']}/{s['seeds']}"
                                                  if "zero_shot_at_target" in s else "")
                                               + (f", either way {s['at_target']}/{s['seeds']}"
                                                  if "at_target" in s else "")
                                               + (f", kept policy at the target {s['kept_at_target']}/{s['seeds']}"
                                                  if "kept_at_target" in s else "")
                                               + (f", kept no worse than zero-shot (1 point) "
                                                  f"{s['no_harm']}/{s['pretrained']}" if "no_harm" in s else "")
                                               + (f" ({s['kept_zero_shot']} kept the zero-shot policy itself; by "
                                                  f"the deployments alone {s['no_harm_measured']})"
                                                  if "kept_zero_shot" in s else "")
                                               for v, s in per.items() if isinstance(s, dict)))
        for rig, ref in res.get("truth_targets", {}).items():
            out.append(f"`{rig}`: target {ref['target']} = 0.95 x the best law on its true plant ({ref['best_score']}: "
                       f"{ref['best_law']})")
        for rig, fit in res.get("identified", {}).items():
            errs = ", ".join(f"{p} {100 * e['rel']:+.1f} %" for p, e in fit.items()
                             if isinstance(e, dict) and e.get("rel") is not None)
            out.append(f"identified `{rig}`: {errs}")
    elif k == "identify":
        out += [f"{key}: {v}" for key, v in res.get("summary", {}).items()]
        out += [f"{_twin(r['twin'])}: {n}" for r in res["results"] for n in r.get("notes") or []]
        out += [f"{_twin(r['twin'])}: probed again after {d['probe']} aborted ("
                + ", ".join(f"{a} {n}" for a, n in d["aborts"].items()) + ")"
                for r in res["results"] for d in r.get("reprobed") or []]
        chunks = {}                # a bench run in chunks (--resume): each chunk's command and machine, its twins
        for r in res["results"]:
            chunks.setdefault((r.get("command"), r.get("machine")), []).append(str(r["twin"]))
        if len(chunks) > 1:
            out += [f"chunk `{c or 'command not recorded'}` on {m or 'an unrecorded machine'}: twins {', '.join(t)}"
                    for (c, m), t in chunks.items()]
    elif k == "train":
        out += [f"{key}: {res[key]}" for key in ("speedup", "speedup_min", "speedup_by_seed", "ppo_overrides")
                if key in res]
    elif k == "plant":
        out += [f"plant kernel: {res.get('kernel')}, torch threads {res.get('threads')}, torch {res.get('torch')}"]
    return ["- " + line for line in out]


def _robustness(res: dict) -> list[str]:
    rows = [[d["param"], _num(d["value"], "{:g}"), _num(d["score"]), _num(d["score_change"], "{:+.1f}")]
            for d in res["departures"]]
    lines = _table(["parameter", "value", "score", "change"], rows)
    lines += ["", f"- nominal score {res['nominal']['score']:.1f}; over R worst {res['robust_worst']:.1f}, mean "
                  f"{res['robust_mean']:.1f}; best law over R worst {res['baseline_robust_worst']:.1f}, mean "
                  f"{res['baseline_robust_mean']:.1f}"]
    return lines


def page_section(name: str, res: dict) -> list[str]:
    """The Markdown of one JSON file ``name`` (its command, machine, table and summary)."""
    k = kind(res)
    lines = [f"## `{name}` (bench {k})", ""]
    lines.append(f"Command: `{res['command']}`" if res.get("command") else "Command: not recorded in the JSON.")
    lines += ["", f"Machine: {res.get('machine') or 'not recorded in the JSON'}.", ""]
    if k == "robustness":
        return lines + _robustness(res) + [""]
    cols = COLUMNS[k]
    lines += _table([h for h, _ in cols], [[f(r) for _, f in cols] for r in res["results"]])
    return lines + [""] + _summary(res, k) + [""]


def _load(f: Path) -> dict | None:
    """A bench result read from ``f``, or None when the file is JSON of something else (a baseline, a law)."""
    res = read_json(f, "a bench's results file", "Restore it from git, or rerun the bench that wrote it.")
    if not isinstance(res, dict):
        return None
    try:
        kind(res)
    except ConfigError:
        return None
    return res


def render(folder: Path) -> str:
    """The page of one topic folder: every JSON file in it that a bench wrote, in name order."""
    parts = [f"# Results: {folder.name}", "",
             f"Generated by `python -m marl_viv.bench report` from the JSON files in `{folder.name}/`; do not edit "
             f"by hand. Figures are one machine's: the plant is chaotic, so another CPU gives other digits of the "
             f"same seed (compare pass rates over seeds).", ""]
    for f in sorted(folder.glob("*.json")):
        res = _load(f)
        if res is not None:                # a baseline's JSON or a law is not a bench result: the page skips it
            parts += page_section(f.name, res)
    return "\n".join(parts).rstrip() + "\n"


def topics(root: Path) -> list[Path]:
    """The topic folders under ``root`` that hold at least one bench result."""
    return [d for d in sorted(p for p in root.iterdir() if p.is_dir())
            if any(_load(f) is not None for f in d.glob("*.json"))]


def main(root: str, check: bool) -> int:
    """Write (or with ``check`` compare) ``ROOT/TOPIC.md`` for every topic folder; returns the exit code."""
    base = Path(root)
    if not base.is_dir():
        raise ConfigError(f"--results {root!r} is not a folder: give the results folder of the repository "
                          f"(benchmarks/results), run from the repository root.")
    stale = []
    for d in topics(base):
        text, page = render(d), base / f"{d.name}.md"
        if check:
            if not page.exists() or page.read_text() != text:
                stale.append(str(page))
        else:
            page.write_text(text)
            print(f"wrote {page}")
    if stale:
        print("out of date (run python -m marl_viv.bench report): " + ", ".join(stale))
        return 1
    return 0


def machine() -> str:
    """This machine in words (CPU model, cores, OS, torch), as each bench records it beside its figures."""
    import os
    import platform

    import torch

    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    return f"{model}, {os.cpu_count()} CPUs, {platform.system()} {platform.machine()}, torch {torch.__version__}, {gpu}"


def command(argv: list[str] | None) -> str:
    """The command line of a bench run, as a user would type it."""
    import shlex
    import sys

    return "python -m marl_viv.bench " + " ".join(shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv))
