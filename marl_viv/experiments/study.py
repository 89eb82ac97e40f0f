"""``python -m marl_viv.study NAME``: the reference paper's experiments on the surrogate, as independent trials.

    python -m marl_viv.study sensitivity            # lr x N_w table, fully actuated, the paper's sb3_ppo protocol
    python -m marl_viv.study fully_actuated         # sb3_ppo (paper) and ppo / mappo (batched)
    python -m marl_viv.study underactuated_inline   # equal vs asymmetric weights
    python -m marl_viv.study staggered              # direct vs the paper's curriculum (staggered_2stage_scratch)
    python -m marl_viv.study all --quick            # tiny budgets: the pipeline and its files, not the science

Each trial (config x algorithm x overrides x seed) is one ``python -m marl_viv.train`` run in
``OUT/trials/<study>/<trial>``; a finished trial is skipped and a started one resumed. With ``pip install
marl_viv[sweep]`` the trials run through Ray Tune (``--workers`` at a time, or a cluster with ``--address``).
``OUT/results.md`` (default OUT: benchmarks/results/study) is regenerated from every finished trial: the paper's
tables beside ours, the discovered control laws, wall times and training curves as PNGs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import re
import statistics
import sys
import time
from pathlib import Path

from marl_viv.classical import laws
from marl_viv.cli import run_module
from marl_viv.errors import ConfigError
from marl_viv.training.curriculum import resolve_task, source_path

STUDIES = ("sensitivity", "fully_actuated", "underactuated_inline", "staggered")
CONVERGED = 0.5   # (Delta_u + Delta_d) / 2 over the last 20 % of training below this: "did not converge"


@dataclasses.dataclass
class Trial:
    """One training run of a study: the train CLI arguments, the table row it belongs to, the paper's numbers."""

    study: str
    row: str                 # the table row (e.g. "lr=2e-4 N_w=5" or "sb3_ppo")
    protocol: str            # "paper" (sb3_ppo, one env, 200 episodes) or "fast" (batched ppo / mappo)
    args: list
    seed: int
    paper: str               # what the paper reports for the row

    @property
    def name(self) -> str:
        """The trial's name (row, protocol, seed)."""
        slug = self.row.replace(" ", "_").replace("=", "").replace("/", "-")
        return f"{slug}-{self.protocol}-s{self.seed}"


def _budget(algo: str, quick: bool) -> list[str]:
    if not quick:
        return ["train.episodes=200"] if algo == "sb3_ppo" else ["train.iterations=200"]
    if algo == "sb3_ppo":
        return ["train.episodes=2", "env.episode_steps=32", "train.batch_size=32", "train.eval_steps=20"]
    return ["train.iterations=2", "env.num_envs=8", "train.num_steps_per_env=16", "train.eval_steps=20"]


def trials(study: str, seeds: list[int], quick: bool, out: Path) -> list[Trial]:
    """The trials of a named study (``all``: every study)."""
    if study == "all":
        return [t for s in STUDIES for t in trials(s, seeds, quick, out)]
    rows: list[tuple[str, str, list[str], str]] = []
    if study == "sensitivity":
        table = [(1e-3, 1, "did not converge"), (5e-4, 1, "85 %"), (2e-4, 1, "85 %"), (2e-4, 5, "95 %"),
                 (2e-4, 10, "85 %"), (2e-4, 20, "85 %"), (2e-4, 30, "did not converge")]
        for lr, nw, ref in table:
            rows.append((f"lr={lr:g} N_w={nw}", "paper", ["--config", "fully_actuated", "--algo", "sb3_ppo",
                                                          f"train.learning_rate={lr}", f"reward.window={nw}",
                                                          "--no-eval", *_budget("sb3_ppo", quick)], ref))
    elif study == "fully_actuated":
        ref = "96.2 / 94.4 %, bang-bang at ~2.27 Hz, phase-locked, mean rpm -> 0"
        for algo, proto in (("sb3_ppo", "paper"), ("ppo", "fast"), ("mappo", "fast")):
            rows.append((algo, proto, ["--config", "fully_actuated", "--algo", algo, *_budget(algo, quick)], ref))
    elif study == "underactuated_inline":
        refs = {"equal": "upstream large, downstream negative / small (~2.0 Hz)",
                "asym": "~70 / ~90 %, sinusoid +-600 rpm at ~0.7 Hz"}
        for weights in ("equal", "asym"):
            for algo, proto in (("sb3_ppo", "paper"), ("ppo", "fast")):
                rows.append((f"{weights} {algo}", proto, ["--config", f"underactuated_inline_{weights}", "--algo",
                                                          algo, *_budget(algo, quick)], refs[weights]))
        # the shipped recipe from scratch for the asymmetric case (curricula/inline_asym_scratch.yaml, the bench's
        # inline_scratch case); the study asks what learning alone reaches, so not the law-cloning default
        cur = "inline_asym_scratch" if not quick else str(_quick_curriculum(out, "inline_asym_scratch"))
        rows.append(("asym recipe ppo", "fast", ["--curriculum", cur, *(["env.num_envs=8", "train.num_steps_per_env=16",
                                                                          "train.eval_steps=20"] if quick else [])],
                     refs["asym"]))
    elif study == "staggered":
        for algo, proto in (("sb3_ppo", "paper"), ("ppo", "fast")):
            rows.append((f"direct {algo}", proto, ["--config", "underactuated_staggered", "--algo", algo,
                                                   *_budget(algo, quick)], "does not converge"))
            cur = "staggered_2stage_scratch" if not quick else str(_quick_curriculum(out))   # the paper's curriculum
            # the curriculum file sets 64 batched envs; the paper's protocol is one env, 200 episodes per stage
            extra = ["env.num_envs=8", "train.num_steps_per_env=16", "train.eval_steps=20"] if quick and \
                algo != "sb3_ppo" else (["env.episode_steps=32", "train.batch_size=32", "train.eval_steps=20"]
                                        if quick else [])
            if algo == "sb3_ppo":
                extra = ["env.num_envs=1", *extra]
            rows.append((f"curriculum {algo}", proto, ["--curriculum", cur, "--algo", algo, *extra],
                         "~70 / ~89 % (stage 2), bias + bi-harmonic 0.35 and ~1.5 Hz"))
    else:
        import difflib

        close = difflib.get_close_matches(study, STUDIES + ("all",), n=1)
        raise ConfigError(f"Unknown study {study!r}. Available: {', '.join(STUDIES + ('all',))}."
                          + (f" Did you mean {close[0]!r}?" if close else ""))
    return [Trial(study, row, proto, args, seed, ref) for row, proto, args, ref in rows for seed in seeds]


def _quick_curriculum(out: Path, name: str = "staggered_2stage_scratch") -> Path:
    """A shipped curriculum with one episode per env and stage (for --quick)."""
    text = re.sub(r"advance: \{episodes: \d+\}", "advance: {episodes: 1}", source_path(name).read_text())
    path = Path(out) / f"{name}_quick.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


# ---------------------------------------------------------------------------------------------------- one trial
def trial_dir(out: Path, t: Trial) -> Path:
    """The run directory of a trial."""
    return Path(out) / "trials" / t.study / t.name


def finished(run: Path) -> bool:
    """A trial whose run finished (its summary.json exists and says it was not interrupted)."""
    p = run / "summary.json"
    return p.exists() and not json.loads(p.read_text()).get("interrupted", False)


def run_trial(spec: dict) -> dict:
    """Run (or resume, or skip) one trial given as a dict (picklable for Ray). Returns its metrics."""
    t, out = Trial(**spec["trial"]), Path(spec["out"])
    run = trial_dir(out, t)
    if not finished(run):
        run.parent.mkdir(parents=True, exist_ok=True)
        args = ["--resume", str(run)] if (run / "config.yaml").exists() else [*t.args, "--seed", str(t.seed),
                                                                              "--run-dir", str(run)]
        # Ray runs a trial in its own working directory: this very package must be importable there
        code, _ = run_module(["marl_viv.train", *args], run.parent / f"{t.name}.log", check=False, append=True,
                             own_source=True)
        if code != 0:
            return {"trial": t.name, "ok": False, "returncode": code}
    return {"trial": t.name, "ok": True, **metrics(run)}


def _scalars(run: Path) -> dict[str, list[float]]:
    """Every TensorBoard scalar series of a run (all its event files), by tag."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    series: dict[str, list[tuple[float, float]]] = {}
    for ev in sorted(run.glob("**/events.out.tfevents.*")):
        if "rig" in ev.parts:
            continue
        acc = EventAccumulator(str(ev.parent), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            series.setdefault(tag, []).extend((e.step, e.value) for e in acc.Scalars(tag))
    return {k: [v for _, v in sorted(set(xs))] for k, xs in series.items()}


CURVES = ("VIV/reward", "VIV/rms_upstream", "VIV/rms_downstream", "VIV/freq_hz_upstream", "VIV/phase_deg",
          "VIV/mean_rpm_upstream", "VIV/delta_upstream", "VIV/delta_downstream")


def metrics(run: Path) -> dict:
    """What a finished trial reached: training (last 20 % of episodes) and deployment figures, wall time."""
    summary = json.loads((run / "summary.json").read_text())
    s = _scalars(run)
    out = {"wall_s": summary.get("wall_s"), "env_steps": summary.get("env_steps")}
    du, dd = s.get("VIV/delta_upstream", []), s.get("VIV/delta_downstream", [])
    if du and dd:
        k = max(1, len(du) // 5)
        out["train_delta_u"] = statistics.fmean(du[-k:])
        out["train_delta_d"] = statistics.fmean(dd[-k:])
    ev = json.loads((run / "eval.json").read_text()) if (run / "eval.json").exists() else summary.get("eval")
    if isinstance(ev, dict):
        out.update({f"eval_{k}": ev.get(k) for k in ("delta_u", "delta_d", "dominant_freq_hz", "phase_deg",
                                                      "mean_rpm", "saturated", "command_hist", "actuation")})
    out["curves"] = {k: s.get(k, []) for k in CURVES}
    return out


# ---------------------------------------------------------------------------------------------------- runners
def trial_counts(specs: list[dict]) -> tuple[int, int, int]:
    """(done, running, left) of the trials on disk: done = finished, running = started (config.yaml written)."""
    done = running = 0
    for spec in specs:
        run = trial_dir(Path(spec["out"]), Trial(**spec["trial"]))
        if finished(run):
            done += 1
        elif (run / "config.yaml").exists():
            running += 1
    return done, running, len(specs) - done - running


def _counts_text(specs: list[dict]) -> str:
    done, running, left = trial_counts(specs)
    return f"trials: {done} done, {running} running, {left} left"


class TrialMonitor:
    """While Ray runs the trials, print the done / running / left counts whenever they change (polls the disk)."""

    def __init__(self, specs: list[dict], every_s: float = 5.0):
        import threading

        self.specs, self.every_s, self._stop = specs, every_s, threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        last = None
        while not self._stop.wait(self.every_s):
            text = _counts_text(self.specs)
            if text != last:
                print(text, flush=True)
                last = text

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=2 * self.every_s)


def run_sequential(specs: list[dict]) -> list[dict]:
    """Run the trials one after another (without Ray)."""
    results = []
    for i, spec in enumerate(specs):
        t0 = time.time()
        r = run_trial(spec)
        print(f"[{i + 1}/{len(specs)}] {spec['trial']['study']}/{r['trial']}: "
              f"{'ok' if r['ok'] else 'FAILED'} ({time.time() - t0:.0f} s); {_counts_text(specs)}", flush=True)
        results.append(r)
    return results


def _ray_trainable(config: dict) -> dict:
    """Ray Tune function trainable: one trial (its result is the trial's final metrics)."""
    r = run_trial(config["spec"])
    return {k: v for k, v in r.items() if isinstance(v, (int, float, bool))}


def run_ray(specs: list[dict], out: Path, workers: int, address: str | None) -> list[dict]:
    """The trials through Ray Tune (one CPU each, ``workers`` at a time locally); results read back from disk."""
    import ray
    from ray import tune

    ray.init(address=address, num_cpus=None if address else workers, include_dashboard=False,
             log_to_driver=False, ignore_reinit_error=True)
    try:
        RunConfig = getattr(tune, "RunConfig", None)
        if RunConfig is None:          # Ray < 2.40 kept it in ray.train
            from ray.train import RunConfig
        tuner = tune.Tuner(tune.with_resources(_ray_trainable, {"cpu": 1}),
                           param_space={"spec": tune.grid_search(specs)},
                           tune_config=tune.TuneConfig(max_concurrent_trials=workers),
                           run_config=RunConfig(name="study", storage_path=str((out / "ray").resolve()),
                                                verbose=0))
        with TrialMonitor(specs):
            tuner.fit()
    finally:
        ray.shutdown()
    results = []
    for spec in specs:       # a failed trial has no summary: report it as failed rather than guessing
        run = trial_dir(out, Trial(**spec["trial"]))
        ok = finished(run)
        results.append({"trial": Trial(**spec["trial"]).name, "ok": ok, **(metrics(run) if ok else {})})
    return results


# ---------------------------------------------------------------------------------------------------- report
def _pm(xs: list, scale: float = 100.0, unit: str = " %", digits: int = 1) -> str:
    """mean +- sd over seeds; per-cylinder pairs (lists) as 'upstream / downstream'."""
    xs = [x for x in xs if x is not None]
    if not xs:
        return "-"
    if isinstance(xs[0], (list, tuple)):
        return " / ".join(_pm([x[i] for x in xs], scale, unit, digits) for i in range(len(xs[0])))
    m = statistics.fmean(xs) * scale
    sd = statistics.stdev(xs) * scale if len(xs) > 1 else 0.0
    return f"{m:.{digits}f} +- {sd:.{digits}f}{unit}"


def _pm_deg(xs: list) -> str:
    """Circular mean +- circular sd over seeds of angles in degrees (350 and 10 average to 0, not 180)."""
    import math

    xs = [x for x in xs if x is not None and x == x]       # no phase (NaN) where a motor does not move
    if not xs:
        return "-"
    c = statistics.fmean(math.cos(math.radians(x)) for x in xs)
    s = statistics.fmean(math.sin(math.radians(x)) for x in xs)
    r = min(1.0, math.hypot(c, s))
    if r < 0.05:
        return "no common phase"
    sd = math.degrees(math.sqrt(max(0.0, -2 * math.log(r))))
    return f"{round(math.degrees(math.atan2(s, c))) % 360} +- {sd:.0f}"


# What the paper reports per row, as numbers the verdict column can compare with (fractions; None: did not
# converge; "qualitative": a rule below). Keyed by (study, row prefix).
PAPER_NUMBERS = {
    ("sensitivity", "lr=0.001 N_w=1"): None, ("sensitivity", "lr=0.0005 N_w=1"): 0.85,
    ("sensitivity", "lr=0.0002 N_w=1"): 0.85, ("sensitivity", "lr=0.0002 N_w=5"): 0.95,
    ("sensitivity", "lr=0.0002 N_w=10"): 0.85, ("sensitivity", "lr=0.0002 N_w=20"): 0.85,
    ("sensitivity", "lr=0.0002 N_w=30"): None,
    ("fully_actuated", ""): (0.962, 0.944),
    ("underactuated_inline", "equal"): "qualitative", ("underactuated_inline", "asym"): (0.70, 0.90),
    ("staggered", "direct"): None, ("staggered", "curriculum"): (0.70, 0.89),
}
AGREE = 0.10      # within 10 percentage points of the paper's figure: "agrees"


def _pts(d: float) -> str:
    """A difference of fractions in signed percentage points, rounded (no '-0')."""
    return f"{round(100 * d) + 0:+d}"


def verdict(study: str, row: str, rs: list[dict]) -> str:
    """Agreement of one table row with the paper: 'agrees', 'better' or 'worse' (by how much), or a mismatch."""
    ref = next((v for (st, pre), v in PAPER_NUMBERS.items() if st == study and row.startswith(pre)), "qualitative")
    train = [(r["train_delta_u"] + r["train_delta_d"]) / 2 for r in rs if "train_delta_u" in r]
    if not rs or not train:
        return "-"
    ours = statistics.fmean(train)
    if ref is None:
        return "agrees (did not converge)" if ours < CONVERGED else f"disagrees: converged ({100 * ours:.0f} %)"
    if isinstance(ref, float):
        d = ours - ref
        return ("agrees" if abs(d) <= AGREE else ("better" if d > 0 else "worse")) + f" ({_pts(d)} pts)"
    du = [r.get("eval_delta_u") for r in rs if r.get("eval_delta_u") is not None]
    dd = [r.get("eval_delta_d") for r in rs if r.get("eval_delta_d") is not None]
    if not du or not dd:
        return "-"
    mu, md = statistics.fmean(du), statistics.fmean(dd)
    if ref == "qualitative":       # equal weights, underactuated: upstream suppressed, downstream small or worse
        ok = mu > 0.5 and md < 0.3
        return ("agrees" if ok else "disagrees") + f" (upstream {100 * mu:.0f} %, downstream {100 * md:.0f} %)"
    parts = []
    for name, ours_i, ref_i in (("up", mu, ref[0]), ("down", md, ref[1])):
        d = ours_i - ref_i
        parts.append(f"{name} " + ("agrees" if abs(d) <= AGREE else ("better" if d > 0 else "worse"))
                     + f" ({_pts(d)} pts)")
    return ", ".join(parts)


def _invocations(out: Path) -> tuple[float, list[dict]]:
    """Total wall time of the invocations that ran trials, and those invocations (from invocations.jsonl)."""
    p = out / "invocations.jsonl"
    recs = [json.loads(x) for x in p.read_text().splitlines() if x.strip()] if p.exists() else []
    ran = [r for r in recs if r.get("trials_todo", r.get("trials_run"))]   # "trials_run": the first log format
    return sum(r["wall_s"] for r in ran), ran


def _ran(rec: dict) -> str:
    if "trials_finished" in rec:
        return f"finished {rec['trials_finished']} (of {rec['trials_todo']} to run)"
    return f"{rec['trials_run']} to run"


def _figures(study: str, ts: list[Trial], results: dict[str, dict], out: Path) -> list:
    """The study's training figures (one line per row, its first seed) and deployment command histograms."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(dict.fromkeys((t.row, t.protocol) for t in ts))
    curves = out / f"{study}_curves.png"
    if any(r and r.get("curves") for r in (results.get(t.name) for t in ts)):
        _curves_figure(plt, rows, ts, results, curves)
    # else: a study carried over from OUT/trials.json, which keeps no curves; its figure of the run that made it stays

    if not any(r and r.get("eval_command_hist") for r in (results.get(t.name) for t in ts)):
        return [curves.name, None]           # no deployments (the sensitivity study trains only)
    return [curves.name, _commands_figure(plt, rows, ts, results, out / f"{study}_commands.png")]


def _curves_figure(plt, rows: list, ts: list[Trial], results: dict[str, dict], path: Path) -> None:
    """One line per row (its first seed) for each of the CURVES tags, saved to ``path``."""
    fig, axes = plt.subplots(2, 4, figsize=(17, 6.4))
    titles = {"VIV/reward": "episode reward", "VIV/rms_upstream": "RMS Y_u/D", "VIV/rms_downstream": "RMS Y_d/D",
              "VIV/freq_hz_upstream": "dominant freq. upstream motor [Hz]",
              "VIV/phase_deg": "phase lag down vs up motor [deg]", "VIV/mean_rpm_upstream": "mean rpm upstream",
              "VIV/delta_upstream": "Delta_u", "VIV/delta_downstream": "Delta_d"}
    for row in rows:
        rs = [results.get(t.name) for t in ts if (t.row, t.protocol) == row]
        rs = [r for r in rs if r and r.get("ok")]
        for ax, tag in zip(axes.flat, CURVES):
            for r in rs[:1]:
                ys = r["curves"].get(tag, [])
                ax.plot(range(len(ys)), ys, lw=0.9, label=f"{row[0]} ({row[1]})")
            ax.set_title(titles[tag], fontsize=9)
            ax.set_xlabel("episode (per env in the batched runs)", fontsize=8)
    if axes[0, 0].get_legend_handles_labels()[0]:
        axes[0, 0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _commands_figure(plt, rows: list, ts: list[Trial], results: dict[str, dict], path: Path) -> str:
    """Per row, the deployment's command distribution (mean over seeds), saved to ``path``; its file name."""
    fig, axes = plt.subplots(1, len(rows), figsize=(2.6 * len(rows) + 1, 2.6), squeeze=False)
    for ax, row in zip(axes[0], rows):
        rs = [results.get(t.name) for t in ts if (t.row, t.protocol) == row]
        hs = [r["eval_command_hist"] for r in rs if r and r.get("ok") and r.get("eval_command_hist")]
        ax.set_title(f"{row[0]} ({row[1]})", fontsize=8)
        if not hs:
            ax.text(0.5, 0.5, "no deployment", ha="center", transform=ax.transAxes, fontsize=8)
            continue
        nb = len(hs[0][0])
        centres = [-1 + (2 * k + 1) / nb for k in range(nb)]
        motors = 2 if any(r.get("eval_actuation") == "fully_actuated" for r in rs if r) else 1
        for j, (c, lab) in enumerate(((("C0"), "upstream"), (("C1"), "downstream"))[:motors]):
            mean = [statistics.fmean(h[j][k] for h in hs) for k in range(nb)]
            ax.bar([x + (j - (motors - 1) / 2) * 0.08 for x in centres], mean, width=0.16 / motors, color=c,
                   label=lab)
        ax.set_xlim(-1.1, 1.1)
        ax.set_xlabel("command a", fontsize=8)
        ax.legend(fontsize=6)
    axes[0, 0].set_ylabel("fraction of deployment steps", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path.name


def _phase_of(r: dict):
    """The deployed phase lag between the motors; None where only the upstream motor acts (no second signal)."""
    return r.get("eval_phase_deg") if r.get("eval_actuation") == "fully_actuated" else None


def _phase(x) -> str:
    return "no phase" if x is None or x != x else f"{x:.0f} deg"


def _trial_line(t: Trial, r: dict) -> str:
    """One markdown bullet with a trial's deployed control law."""
    f, m, sat = (r.get(k) or [float("nan")] * 2 for k in ("eval_dominant_freq_hz", "eval_mean_rpm", "eval_saturated"))
    return (f"- {t.row} ({t.protocol}) seed {t.seed}: {100 * r['eval_delta_u']:.1f} / {100 * r['eval_delta_d']:.1f} %, "
            f"{f[0]:.2f} / {f[1]:.2f} Hz, {_phase(_phase_of(r))}, "
            f"{m[0]:+.0f} / {m[1]:+.0f} rpm, saturated {sat[0]:.2f} / {sat[1]:.2f}")


BASELINE_TASKS = {"fully_actuated": ["fully_actuated"], "staggered": ["staggered_2stage"],
                  "underactuated_inline": ["underactuated_inline_equal", "underactuated_inline_asym"]}


def baseline_lines(study: str, out: Path, quick: bool) -> list[str]:
    """Table rows of the best classical laws (marl_viv.baseline) for a study's tasks, cached in OUT/baselines/."""
    lines = []
    for task in BASELINE_TASKS.get(study, []):
        path = out / "baselines" / f"{task}{'-quick' if quick else ''}.json"
        if path.exists():
            found = json.loads(path.read_text())
        else:
            cfg, _ = resolve_task(task, ["train.eval_steps=20"] if quick else [])
            found = laws.best_laws(cfg, "quick" if quick else "full", log=lambda *a: None)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(found, indent=1))
        b = found[0]
        f, m, sat = (b[k] for k in ("dominant_freq_hz", "mean_rpm", "saturated"))
        lines.append(f"| best classical law, {task} | search ({b['family']}) | - | - | - | "
                     f"{100 * b['delta_u']:.1f} % | "
                     f"{100 * b['delta_d']:.1f} % | {f[0]:.2f} / {f[1]:.2f} | - | {m[0]:+.0f} / {m[1]:+.0f} | "
                     f"{sat[0]:.2f} / {sat[1]:.2f} | {sum(r['wall_s'] for r in found):.0f} | score {b['score']:.1f}: "
                     f"{b['law']} |")
    return lines


def _study_section(study: str, ts: list[Trial], results: dict[str, dict], out: Path, quick: bool) -> list[str]:
    """The markdown of one study: its table beside the paper, the classical baseline, per-trial laws, figures."""
    lines = []
    lines += [f"## {study}", "", "| row | protocol | seeds | paper | train, last 20 % | deploy Delta_u | "
              "deploy Delta_d | freq up / down [Hz] | phase [deg] | mean rpm up / down | saturated up / down | "
              "wall [s] | vs paper |", "|-|-|-|-|-|-|-|-|-|-|-|-|-|"]
    for row in dict.fromkeys((t.row, t.protocol) for t in ts):
        rs = [results.get(t.name) for t in ts if (t.row, t.protocol) == row]
        rs = [r for r in rs if r and r.get("ok")]
        train = [(r["train_delta_u"] + r["train_delta_d"]) / 2 for r in rs if "train_delta_u" in r]
        cell = _pm(train)
        if train and statistics.fmean(train) < CONVERGED:
            cell = f"did not converge ({cell})"
        paper = next(t.paper for t in ts if (t.row, t.protocol) == row)
        lines.append(f"| {row[0]} | {row[1]} | {len(rs)} | {paper} | {cell} | "
                     f"{_pm([r.get('eval_delta_u') for r in rs])} | {_pm([r.get('eval_delta_d') for r in rs])} | "
                     f"{_pm([r.get('eval_dominant_freq_hz') for r in rs], 1.0, '', 2)} | "
                     f"{_pm_deg([_phase_of(r) for r in rs])} | "
                     f"{_pm([r.get('eval_mean_rpm') for r in rs], 1.0, '', 0)} | "
                     f"{_pm([r.get('eval_saturated') for r in rs], 1.0, '', 2)} | "
                     f"{_pm([r.get('wall_s') for r in rs], 1.0, '', 0)} | {verdict(study, row[0], rs)} |")
    lines += baseline_lines(study, out, quick)
    per_trial = [_trial_line(t, results[t.name]) for t in ts
                 if results.get(t.name, {}).get("ok") and results[t.name].get("eval_delta_u") is not None]
    if per_trial:
        lines += ["", "Per trial (deployment): Delta_u / Delta_d, dominant frequency up / down, phase lag, "
                  "mean rpm up / down, saturated fraction up / down:", "", *per_trial]
    curves, hist = _figures(study, ts, results, out)
    lines += ["", f"Training (first seed of each row): ![training curves]({curves})", "",
              *([f"Deployment commands (mean over seeds): ![command distribution]({hist})", ""] if hist else [])]
    disc = out / "discussion" / f"{study}.md"
    lines += [disc.read_text().strip() if disc.exists() else
              f"*No discussion written for this run (add `{disc.relative_to(out)}`).*", ""]
    return lines


def write_docs_copy(results: Path, docs: Path) -> None:
    """Write the results page ``results`` (OUT/results.md) to ``docs``, its figure links relative to ``docs``."""
    rel = Path(os.path.relpath(results.parent.resolve(), docs.resolve().parent))
    text = re.sub(r"\]\((?!https?:)([^)]+\.png)\)", lambda m: f"]({(rel / m.group(1)).as_posix()})",
                  results.read_text())
    docs.parent.mkdir(parents=True, exist_ok=True)
    docs.write_text(text)


def report(all_trials: list[Trial], results: dict[str, dict], out: Path, argv: list[str], quick: bool,
           docs: Path | None = None) -> Path:
    """Regenerate OUT/results.md (and its PNGs) from every finished trial, with OUT/discussion/<study>.md; with
    ``docs``, the same page there (figure links relative to it)."""
    total, ran = _invocations(out)
    lines = ["# The paper's study on the surrogate", "",
             f"Generated by `python -m marl_viv.study {' '.join(argv)}` on {platform.node()} ({platform.machine()}, "
             f"{os.cpu_count()} CPUs, Python {platform.python_version()})."
             + (" **--quick: tiny budgets; these numbers test the pipeline, not the science.**" if quick else ""),
             ""]
    if ran:
        lines += [f"Training time: {total / 60:.1f} min of wall time over {len(ran)} invocation(s) that ran trials ("
                  + "; ".join(f"`{' '.join(r['argv'])}`: {_ran(r)} of {r['trials']} trials in "
                              f"{r['wall_s'] / 60:.1f} min, {r['workers']} at a time"
                              + (" (interrupted)" if r.get("interrupted") else "") for r in ran) + ").", ""]
    note = out / "discussion" / "run.md"             # hand-written notes on this particular run, if any
    if note.exists():
        lines += [note.read_text().strip(), ""]
    lines += ["Columns: *train* is (Delta_u + Delta_d) / 2 over the last 20 % of training episodes (the paper's "
              "sensitivity metric); *deploy* is the frozen deterministic policy over 1000 steps from the developed "
              "uncontrolled state (the paper's protocol), last 40 s; frequencies (FFT of rpm), the downstream "
              "motor's phase lag behind the upstream one (Hilbert), the mean rpm (the bias) and the fraction of "
              "saturated commands (|a| >= 0.99: bang-bang) are from the same deployment. Mean +- sd over seeds. "
              f"*vs paper*: within {100 * AGREE:.0f} points of the paper's figure is 'agrees'.", ""]
    for study in dict.fromkeys(t.study for t in all_trials):
        lines += _study_section(study, [t for t in all_trials if t.study == study], results, out, quick)
    path = out / "results.md"
    path.write_text("\n".join(lines) + "\n")
    if docs is not None:        # the same page in the documentation, its figures linked from there
        write_docs_copy(path, Path(docs))
    # the same figures, machine-readable: every trial's arguments and metrics (curves left to TensorBoard)
    table = {t.name if len(set(x.study for x in all_trials)) == 1 else f"{t.study}/{t.name}":
             {"study": t.study, "row": t.row, "protocol": t.protocol, "seed": t.seed, "args": t.args,
              **{k: v for k, v in (results.get(t.name) or {}).items() if k != "curves"}} for t in all_trials}
    (out / "trials.json").write_text(json.dumps(table, indent=1, sort_keys=True) + "\n")
    return path


def carried_trials(out: Path, running: set[str], quick: bool) -> tuple[list[Trial], dict[str, dict]]:
    """The finished trials of the studies not in ``running``, from OUT/trials.json (metrics and deployments; the
    curves stay in the trial directories): a study rerun alone keeps the rest of the results page."""
    path = out / "trials.json"
    if not path.exists():
        return [], {}
    recs = [r for r in json.loads(path.read_text()).values() if r["study"] not in running and r.get("ok")]
    ts, res = [], {}
    for study in [s for s in STUDIES if any(r["study"] == s for r in recs)]:
        mine = {(r["row"], r["protocol"], r["seed"]): r for r in recs if r["study"] == study}
        for t in trials(study, sorted({k[2] for k in mine}), quick, out):     # the study's own row order
            r = mine.get((t.row, t.protocol, t.seed))
            if r is not None:             # a row the study no longer has is dropped
                ts.append(t)
                res[t.name] = {k: v for k, v in r.items() if k not in ("study", "row", "protocol", "seed", "args")}
    return ts, res


def _log_invocation(out: Path, argv: list[str], use_ray: bool, workers: int, n: int, todo: list[Trial],
                    wall_s: float, interrupted: bool = False) -> None:
    """Append this invocation (trials it had to run, trials it finished, wall time) to OUT/invocations.jsonl."""
    done = sum(finished(trial_dir(out, t)) for t in todo)
    rec = {"argv": argv, "finished_at": time.strftime("%Y-%m-%d %H:%M:%S"), "ray": use_ray,
           "workers": workers if use_ray else 1, "trials": n, "trials_todo": len(todo), "trials_finished": done,
           "interrupted": interrupted, "wall_s": round(wall_s, 1), "host": platform.node(), "cpus": os.cpu_count()}
    with open(out / "invocations.jsonl", "a") as f:
        f.write(json.dumps(rec) + "\n")


DEFAULT_OUT = "benchmarks/results/study"


def main(argv: list[str] | None = None) -> int:
    """Run (or continue) a study and regenerate its results page; returns the exit code."""
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(prog="python -m marl_viv.study", description=__doc__.split("\n\n")[0])
    ap.add_argument("name", help=f"one of {', '.join(STUDIES)}, all")
    ap.add_argument("--seeds", default="0,1", help="comma-separated seeds (default 0,1)")
    ap.add_argument("--out", default=DEFAULT_OUT, help="study directory (trials, results.md)")
    ap.add_argument("--quick", action="store_true", help="tiny budgets (CI): the pipeline, not the science")
    ap.add_argument("--workers", type=int, default=2, help="Ray: trials at a time on this machine")
    ap.add_argument("--address", default=None, help="Ray: the address of a running cluster")
    ap.add_argument("--no-ray", action="store_true", help="run the trials one after another even with Ray")
    ap.add_argument("--limit", type=int, default=None, help="only the first N trials (tests, dry runs)")
    ap.add_argument("--docs", default=None, metavar="FILE",
                    help="also write a copy of the results page there, its figure links relative to it "
                         "(default: none; OUT/results.md is always written)")
    args = ap.parse_args(argv)
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        raise ConfigError(f"--seeds {args.seeds!r}: give comma-separated integers, e.g. --seeds 0,1,2.") from None
    if args.workers < 1:
        raise ConfigError(f"--workers {args.workers}: Ray needs at least one trial at a time; give --workers 1 or "
                          f"more (default 2, one per CPU core here).")
    if args.limit is not None and args.limit < 1:
        raise ConfigError(f"--limit {args.limit}: give the number of trials to run, 1 or more (or leave it out for "
                          f"all of them).")
    if not seeds:
        raise ConfigError(f"--seeds {args.seeds!r} names no seed: give comma-separated integers, e.g. --seeds 0,1.")
    out = Path(args.out)
    ts = trials(args.name, seeds, args.quick, out)[: args.limit]
    out.mkdir(parents=True, exist_ok=True)
    specs = [{"trial": dataclasses.asdict(t), "out": str(out.resolve())} for t in ts]
    use_ray = not args.no_ray
    if use_ray:
        try:
            import ray  # noqa: F401  (only whether it is there)
        except ImportError:
            use_ray = False
            print("Ray is not installed: running the trials one after another. For parallel trials (or a cluster "
                  "with --address): pip install 'marl_viv[sweep]'", flush=True)
    if args.address and not use_ray:
        raise ConfigError("--address needs Ray: pip install 'marl_viv[sweep]' (or drop --address / --no-ray).")
    t0 = time.time()
    todo = [t for t in ts if not finished(trial_dir(out, t))]
    try:
        res = run_ray(specs, out, args.workers, args.address) if use_ray else run_sequential(specs)
    except KeyboardInterrupt:
        _log_invocation(out, argv, use_ray, args.workers, len(ts), todo, time.time() - t0, interrupted=True)
        raise
    _log_invocation(out, argv, use_ray, args.workers, len(ts), todo, time.time() - t0,
                    interrupted=not all(r["ok"] for r in res))
    by_name = {r["trial"]: r for r in res}
    kept, kept_res = carried_trials(out, {t.study for t in ts}, args.quick)
    docs = args.docs if args.docs is not None else "none"
    order = sorted(kept + ts, key=lambda t: STUDIES.index(t.study))
    path = report(order, {**kept_res, **by_name}, out, argv, args.quick, None if docs == "none" else Path(docs))
    failed = [r["trial"] for r in res if not r["ok"]]
    print(f"{len(res) - len(failed)}/{len(res)} trials finished in {time.time() - t0:.0f} s; wrote {path}"
          + (f"; failed: {', '.join(failed)} (see their .log files)" if failed else ""), flush=True)
    return 1 if failed else 0
