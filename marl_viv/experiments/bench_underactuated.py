"""``python -m marl_viv.bench underactuated``: does learning reach what the best classical law reaches?

For each case and seed it runs the shipped command as a user would (a subprocess of ``python -m marl_viv.train``):
``main`` is ``--curriculum staggered_2stage --seed S`` (the Quick start job: the task's robust law cloned and
fine-tuned across plants), ``inline`` is ``--curriculum inline_asym --seed S`` (likewise); the opt-in
``main_scratch`` / ``inline_scratch`` train the paper's recipes from scratch on the nominal plant, ``main_robust`` /
``inline_robust`` the same across plants with an asymmetric critic. It reads the run's deterministic deployment
(``eval.json``) and its last steady training episodes (``summary.json``), and sets the deployment's score ``w_u
Delta_u + w_d Delta_d`` beside the best law that :mod:`marl_viv.baseline` finds for the task. A seed passes when its
score is at least ``--ratio`` (0.95) of the law's, Delta_d >= 0.85, and over the robustness set R its worst score is
>= 84 and its mean >= 90 (``passed_nominal`` counts the nominal criteria alone). A finished run in ``--out`` is
reused.
"""

from __future__ import annotations

import json
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

from marl_viv.classical import laws
from marl_viv.cli import run_module
from marl_viv.errors import ConfigError
from marl_viv.experiments.bench_robustness import robust_figures
from marl_viv.run_dir import atomic_write_text
from marl_viv.training.curriculum import resolve_task
from marl_viv.training.runner import load_run

CASES = {
    "main": {"args": ["--curriculum", "staggered_2stage"], "task": "staggered_2stage"},
    "inline": {"args": ["--curriculum", "inline_asym"], "task": "inline_asym"},
    # the paper's recipes from scratch on the nominal plant (docs/curricula.md), scored against the same laws
    "main_scratch": {"args": ["--curriculum", "staggered_2stage_scratch"], "task": "staggered_2stage"},
    "inline_scratch": {"args": ["--curriculum", "inline_asym_scratch"], "task": "inline_asym"},
    # the same trained across plants with a critic that sees the plant
    "main_robust": {"args": ["--curriculum", "staggered_robust"], "task": "staggered_2stage"},
    "inline_robust": {"args": ["--curriculum", "inline_robust"], "task": "inline_asym"},
}
DELTA_D_MIN = 0.85
ROBUST_WORST_MIN = 84.0     # over the robustness set R: 0.9 x the best law's nominal 93.6
ROBUST_MEAN_MIN = 90.0


def baseline_score(task: str, out: Path, budget: str = "full", overrides=()) -> dict:
    """The best law of marl_viv.baseline for ``task`` with the trainings' ``overrides`` (cached in
    ``out/baseline-<task>.json``)."""
    path = out / f"baseline-{task}.json"
    if path.exists():
        return json.loads(path.read_text())
    cfg, _ = resolve_task(task, overrides)
    t0 = time.time()
    found = laws.best_laws(cfg, budget, log=lambda *a: None)
    res = {"task": task, "best": found[0], "laws": found, "wall_s": round(time.time() - t0, 2)}
    path.write_text(json.dumps(res, indent=2))
    return res


def train_one(case: str, seed: int, out: Path, extra=()) -> dict:
    """Run one case's command for one seed; its deployment and last training episodes."""
    run = out / f"{case}-s{seed}"
    cmd = ["marl_viv.train", *CASES[case]["args"], "--seed", str(seed), "--run-dir", str(run),
           *extra]
    done = run / "summary.json"
    if done.exists() and "eval" in json.loads(done.read_text()):     # finished before (an interrupted bench):
        summary = json.loads(done.read_text())                        # a run repeats itself, so it is reused
        wall = None
    else:
        if run.exists():                  # a run killed half-way: start it again from nothing
            import shutil

            shutil.rmtree(run)
        _, wall = run_module(cmd, out / f"{case}-s{seed}.log")
        summary = json.loads(done.read_text())
    ev, last = summary["eval"], summary.get("last_log", {})
    # the last training episodes that ran on from the one before (steady state, like the deployment's last 40 s);
    # where none restart, every episode
    steady = "VIV/steady_delta_upstream" in last
    tag = "VIV/steady_delta_" if steady else "VIV/delta_"
    return {"case": case, "seed": seed, "delta_u": ev["delta_u"], "delta_d": ev["delta_d"],
            "train_delta_u": last.get(tag + "upstream"), "train_delta_d": last.get(tag + "downstream"),
            "train_all_delta_u": last.get("VIV/delta_upstream"), "train_all_delta_d": last.get("VIV/delta_downstream"),
            "dominant_freq_hz": ev["dominant_freq_hz"][0], "mean_rpm": ev["mean_rpm"][0],
            "saturated": ev["saturated"][0], "wall_s": round(float(summary["wall_s"]), 1),
            "command_s": None if wall is None else round(wall, 1), "env_steps": int(summary["env_steps"]),
            "command": " ".join(["python", "-m", "marl_viv.train", *cmd[3:]])}


def run(cases: list[str], seeds: list[int], out: Path, jobs: int = 1, ratio: float = 0.95, budget: str = "full",
        extra=(), log=print) -> dict:
    """Every (case, seed), ``jobs`` at a time; scores against each case's baseline; the passes per case."""
    out.mkdir(parents=True, exist_ok=True)
    base = {}
    for case in cases:
        base[case] = baseline_score(CASES[case]["task"], out, budget, extra)
        b = base[case]["best"]
        log(f"{case}: best classical law scores {b['score']:.1f} ({b['law']})")
    todo = [(c, s) for s in seeds for c in cases]
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(train_one, c, s, out, extra) for c, s in todo]
        for f in as_completed(futures):
            r = f.result()
            log(f"finished {r['case']} seed {r['seed']} ({r['wall_s']:.0f} s of training)")
        results = [f.result() for f in futures]
    for r in results:
        cfg, _ = resolve_task(CASES[r["case"]]["task"], extra)
        w_u, w_d = cfg.reward.w_u, cfg.reward.w_d
        r["score"] = round(100 * (w_u * r["delta_u"] + w_d * r["delta_d"]) / (w_u + w_d), 2)
        r["baseline_score"] = round(base[r["case"]]["best"]["score"], 2)
        r["ratio"] = round(r["score"] / r["baseline_score"], 3)
        r["passed_nominal"] = bool(r["ratio"] >= ratio and r["delta_d"] >= DELTA_D_MIN)
        rob = robust_of(r, out, base[r["case"]]["best"])
        r.update({k: rob[k] for k in ("robust_worst", "robust_mean", "robust_worst_condition", "baseline_robust_worst",
                                      "baseline_robust_mean")})
        r["passed"] = bool(r["passed_nominal"] and r["robust_worst"] >= ROBUST_WORST_MIN
                           and r["robust_mean"] >= ROBUST_MEAN_MIN)
        gaps = [abs(r[k] - r["train_" + k]) for k in ("delta_u", "delta_d") if r["train_" + k] is not None]
        r["deploy_gap_pts"] = round(100 * max(gaps), 1) if gaps else None
        log(f"{r['case']:6s} seed {r['seed']}: deployed {100 * r['delta_u']:5.1f} / {100 * r['delta_d']:5.1f} % "
            f"(training {100 * (r['train_delta_u'] or float('nan')):5.1f} / "
            f"{100 * (r['train_delta_d'] or float('nan')):5.1f} %), score {r['score']:5.1f} = {r['ratio']:.2f} x "
            f"baseline, {r['dominant_freq_hz']:.2f} Hz, {r['env_steps']:,} env-steps, {r['wall_s']:.0f} s training; "
            f"over R worst {r['robust_worst']:.1f} ({r['robust_worst_condition']}), mean {r['robust_mean']:.1f} (best "
            f"law {r['baseline_robust_worst']:.1f}, {r['baseline_robust_mean']:.1f})")
    passed = {c: sum(r["passed"] for r in results if r["case"] == c) for c in cases}
    nominal = {c: sum(r["passed_nominal"] for r in results if r["case"] == c) for c in cases}
    return {"results": results, "passed": passed, "passed_nominal": nominal, "seeds": seeds, "ratio": ratio,
            "delta_d_min": DELTA_D_MIN, "robust_worst_min": ROBUST_WORST_MIN, "robust_mean_min": ROBUST_MEAN_MIN,
            "baselines": {c: base[c]["best"] for c in cases}}


def robust_of(r: dict, out: Path, law: dict) -> dict:
    """The robust figures over R of a finished (case, seed) run and of the case's best law (cached in the run's
    ``robust.json``, so a rerun bench reuses them)."""
    run = out / f"{r['case']}-s{r['seed']}"
    path = run / "robust.json"
    if path.exists():
        return json.loads(path.read_text())
    cfg, tr = load_run(run)
    rob = robust_figures(cfg, tr.core_policy(), law)
    tr.close()
    atomic_write_text(path, json.dumps(rob, indent=1))
    return rob


def parse_cases(text: str) -> list[str]:
    """The --cases list (main, inline), checked."""
    cases = [c for c in text.split(",") if c]
    bad = [c for c in cases if c not in CASES]
    if bad or not cases:
        raise ConfigError(f"--cases {text!r}: unknown {bad or 'empty'}; choose from {', '.join(CASES)} "
                          f"(comma-separated, e.g. main,inline).")
    return cases
