"""``python -m marl_viv.bench identify --twins N``: identification on rigs nobody shaped for the model.

Each of N random twins (``--rig random:SEED``, seeds 0 to N-1, or ``--seeds``: drawn from the wide priors of
``marl_viv.config.TWIN_PRIORS``; ``--rigs``: shipped twins) is probed (``rig probe``; again, up to three probes,
while one aborts: twins inject no faults, so that is the host's timing) and fitted (``identify``, the flow speed
held as a flow meter gives it). Per twin: each parameter's error against the truth, the fit's open-loop responses
against the true plant's (mean relative difference of expected amplitudes) and the verdict. The summary counts
the twins with natural frequencies within 2 %, damping ratios and motor lag within 25 %, responses within 10 % on
the mean, and good fits that miss one (there should be none). A fit on disk in ``--out`` is reused.

A long bench runs in chunks (``--seeds 0,1,2``, then ``--seeds 3,4,5 --resume`` the first chunk's JSON, or chunks run
side by side, joined by ``--resume A,B``): earlier rows are kept, each with the machine that measured it, and the
summary counts them all. A chunk cut short leaves OUT/partial.json, which ``--resume`` takes too. ``--rejudge``
judges the fits on disk again without a search (``identify --from-fit``, a minute a twin, not a refit's 16).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from marl_viv.config import PlantCfg, load_rig_config
from marl_viv.errors import ConfigError
from marl_viv.experiments.bench_transfer import _cmd, tag
from marl_viv.run_dir import read_json

FN, DAMPING_LAG = ("fn_up_hz", "fn_down_hz"), ("zeta_up", "zeta_down", "motor_tau_s")
FN_TOL, DAMPING_LAG_TOL, RESPONSE_TOL = 0.02, 0.25, 0.10


def identify_twin(out: Path, twin: int | str, scale: float, segment_s: float, decay_s: float, generations: int,
                  popsize: int, rejudge: bool = False) -> dict:
    """Probe and fit random twin ``twin`` (a seed) or the emulator rig of that name (a shipped twin), reused when its
    fit is on disk (``rejudge``: judged again from that fit's CMA-ES best, ``identify --from-fit``, as the fit
    itself would judge it with today's code); the fit's report (FILE.json)."""
    rig = label(twin)
    probe, fitted = out / f"probe-{tag(rig)}", out / f"identified-{tag(rig)}.yaml"
    report = fitted.with_name(fitted.name + ".json")
    # the channel's measured flow speed, held (a shipped twin that keeps the nominal flow: the nominal one)
    held = f"plant.u_reduced={load_rig_config(rig).plant.get('u_reduced', PlantCfg().u_reduced)}"
    if not report.exists():
        _probe(out, rig, probe, ["--segment-s", str(segment_s), "--decay-s", str(decay_s), f"time_scale={scale}"])
        _cmd(["marl_viv.identify", str(probe), "--out", str(fitted), "--generations", str(generations),
              "--popsize", str(popsize), held], out / f"identify-{tag(rig)}.log")
    elif rejudge:
        _cmd(["marl_viv.identify", str(probe), "--out", str(fitted), "--from-fit", str(report), held],
             out / f"judge-{tag(rig)}.log")
    discarded = out / f"reprobed-{tag(rig)}.json"
    return {**json.loads(report.read_text()), "reprobed": json.loads(discarded.read_text())
            if discarded.exists() else []}


PROBE_TRIES = 3     # probes of a twin in all while one aborts: on the emulator an abort is the host's timing


def _probe(out: Path, rig: str, probe: Path, args: list[str]) -> list[dict]:
    """Probe ``rig`` into ``probe`` (``python -m marl_viv.rig probe ARGS``) and again, up to PROBE_TRIES probes,
    while one aborts: an emulated twin injects no faults, so its aborts are the host's timing (a probe beside other
    work on a loaded core), which is not what the bench measures. A discarded probe is kept as
    ``probe-TAG.aborted-K`` and its aborts are written to ``reprobed-TAG.json`` (the row's ``reprobed``); the last
    probe is fitted whatever it holds, and identify calls it poor if it aborted."""
    discarded = []
    for k in range(PROBE_TRIES):
        shutil.rmtree(probe, ignore_errors=True)
        _cmd(["marl_viv.rig", "probe", "--rig", rig, "--run-dir", str(probe), *args],
             out / (f"probe-{tag(rig)}.log" if k == 0 else f"probe-{tag(rig)}-{k + 1}.log"))
        aborts = read_json(probe / "probe.json", "the probe", "Probe the twin again.").get("aborts") or {}
        if not aborts or k == PROBE_TRIES - 1:
            break
        keep = probe.with_name(f"{probe.name}.aborted-{k + 1}")
        shutil.rmtree(keep, ignore_errors=True)
        probe.rename(keep)
        discarded.append({"probe": keep.name, "aborts": aborts})
    (out / f"reprobed-{tag(rig)}.json").write_text(json.dumps(discarded))
    return discarded


def label(twin: int | str) -> str:
    """A row's rig: ``random:SEED`` or a shipped twin's name."""
    return f"random:{twin}" if isinstance(twin, int) else twin


def row(seed: int | str, rep: dict) -> dict:
    """One twin's line: errors, response error, verdict, and which of the bench's criteria it meets."""
    true = rep["true"]
    errors = {k: v / true[k] - 1 for k, v in rep["values"].items() if true.get(k)}
    if rep.get("sensor_noise_std") and rep.get("true_sensor_noise_std"):      # estimated from the decay
        errors["sensor_noise_std"] = rep["sensor_noise_std"] / rep["true_sensor_noise_std"] - 1
    resp = rep["response_error"]["mean"]
    ok = {"fn": all(abs(errors[k]) <= FN_TOL for k in FN),
          "damping_lag": all(abs(errors[k]) <= DAMPING_LAG_TOL for k in DAMPING_LAG),
          "response": resp <= RESPONSE_TOL}
    return {"twin": seed, "verdict": rep["verdict"], "reasons": rep["reasons"], "loss": rep["loss"],
            "errors": {k: round(v, 4) for k, v in errors.items()}, "response_error_mean": round(resp, 4),
            "criteria": ok, "kept_nominal": rep.get("kept_nominal", []), "weak": sorted(rep.get("weak", {})),
            "notes": rep.get("notes", []), "reprobed": rep.get("reprobed", [])}


SETTINGS = ("time_scale", "segment_s", "decay_s", "generations", "popsize")
ROW_KEYS = {"twin", "verdict", "reasons", "loss", "errors", "response_error_mean", "criteria"}


def read_resume(path: Path, settings: dict) -> list[dict]:
    """The rows of an earlier bench identify JSON (``--resume``), which must have been run with ``settings``."""
    fix = "Give the bench.json an earlier python -m marl_viv.bench identify wrote, with the same settings."
    res = read_json(path, "--resume", fix)
    rows = res.get("results") if isinstance(res, dict) else None
    if not isinstance(rows, list) or not all(isinstance(r, dict) and ROW_KEYS <= set(r) for r in rows):
        raise ConfigError(f"--resume {str(path)!r} is not a bench identify result: it has no 'results' list of "
                          f"twin rows (each with {', '.join(sorted(ROW_KEYS))}). {fix}")
    differ = [f"{k} {res.get(k)!r} (now {settings[k]!r})" for k in SETTINGS if res.get(k) != settings[k]]
    if differ:
        raise ConfigError(f"--resume {str(path)!r} was run with other settings: {', '.join(differ)}. Twins probed "
                          f"and fitted with other settings do not belong in one summary. Run with the earlier "
                          f"settings, or start a new bench without --resume.")
    machine, command = res.get("machine"), res.get("command")
    return [{**r, "machine": r.get("machine", machine), "command": r.get("command", command)} for r in rows]


def read_resumes(paths: list[Path], settings: dict) -> list[dict]:
    """The rows of several earlier chunks (:func:`read_resume`); a twin in two of them is refused."""
    rows, where = [], {}
    for path in paths:
        for r in read_resume(path, settings):
            if r["twin"] in where:
                raise ConfigError(f"--resume: twin {label(r['twin'])} is in both {str(where[r['twin']])!r} and "
                                  f"{str(path)!r}; a summary counts each twin once. Drop it from one of the files "
                                  f"(or leave one file out).")
            where[r["twin"]] = path
            rows.append(r)
    return rows


def run(seeds: list[int | str], out: Path, scale: float = 5.0, segment_s: float = 10.0, decay_s: float = 60.0,
        generations: int = 120, popsize: int = 32, log=print, earlier: list[dict] = (),
        machine: str | None = None, command: str | None = None, rejudge: bool = False) -> dict:
    """Every twin of ``seeds`` (random twins' seeds, shipped twins' names) not among the ``earlier`` rows (kept as
    they are); the bench's JSON (rows sorted by twin, and the summary over them all). ``machine``, ``command``: the
    provenance written into each new row (a bench run in chunks keeps each chunk's). ``rejudge``: fits on disk in
    ``out`` are judged again (:func:`identify_twin`)."""
    out.mkdir(parents=True, exist_ok=True)
    settings = dict(zip(SETTINGS, (scale, segment_s, decay_s, generations, popsize)))
    rows = list(earlier)
    done = {r["twin"] for r in rows}
    for seed in seeds:
        if seed in done:
            continue
        r = row(seed, identify_twin(out, seed, scale, segment_s, decay_s, generations, popsize, rejudge))
        r.update({k: v for k, v in (("machine", machine), ("command", command)) if v})
        rows.append(r)
        # a chunk cut short leaves a JSON that --resume takes: the finished twins, the settings and the machine
        (out / "partial.json").write_text(json.dumps({**result(rows, settings), "machine": machine,
                                                      "command": command}, indent=1))
        worst = max(r["errors"], key=lambda k: abs(r["errors"][k]))
        log(f"{label(seed)}: {r['verdict']}, loss {r['loss']:.3g}; f_n {100 * r['errors']['fn_up_hz']:+.1f} / "
            f"{100 * r['errors']['fn_down_hz']:+.1f} %, zeta {100 * r['errors']['zeta_up']:+.1f} / "
            f"{100 * r['errors']['zeta_down']:+.1f} %, motor lag {100 * r['errors']['motor_tau_s']:+.1f} %, worst "
            f"{worst} {100 * r['errors'][worst]:+.1f} %; responses {100 * r['response_error_mean']:.1f} % mean")
    return result(rows, settings)


def result(rows: list[dict], settings: dict) -> dict:
    """The bench's JSON of ``rows``: sorted by twin, with the summary over them and the ``settings``."""
    rows = sorted(rows, key=lambda r: (isinstance(r["twin"], str), r["twin"]))     # random twins, then named
    summary = {"twins": len(rows),
               "fn_within_2pct": sum(r["criteria"]["fn"] for r in rows),
               "damping_lag_within_25pct": sum(r["criteria"]["damping_lag"] for r in rows),
               "response_within_10pct": sum(r["criteria"]["response"] for r in rows),
               "poor": sum(r["verdict"] == "poor fit" for r in rows),
               "good_but_outside": [r["twin"] for r in rows
                                    if r["verdict"] == "good fit" and not all(r["criteria"].values())]}
    return {"results": rows, "summary": summary, **settings}


__all__ = ["run", "row", "read_resume", "read_resumes", "result", "label"]
