"""``python -m marl_viv.compare``: centralised vs joint vs independent policies on the fully actuated task.

Trains ``sb3_ppo`` (joint action), ``ppo`` (joint action), ``mappo`` (per-cylinder actors, centralised critic) and
``ippo`` (independent learners) over several seeds with the same environment-step budget on the same batched
env (``env.num_envs`` envs, ``train.num_steps_per_env`` steps per env and update), each with its own preset
hyperparameters; evaluates each deterministically (the paper's 1000-step deployment) and writes
``compare.md`` (a table: Delta_u, Delta_d mean +- sd, episodes, env-steps and wall time until the training
episodes reach Delta >= 0.9 on both cylinders, discovered frequency and phase) and ``learning_curves.png``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from marl_viv.classical import laws
from marl_viv.cli import cpu_threads
from marl_viv.config import ALGO_PRESETS, load_config
from marl_viv.envs.rollout import deploy, policy_for_core
from marl_viv.errors import ConfigError
from marl_viv.training.runner import Plan, drive, make_trainer

ALGOS = ("sb3_ppo", "ppo", "mappo", "ippo")


def train_one(algo: str, seed: int, budget: int, overrides, target: float = 0.9) -> dict:
    """Train one (algo, seed) for ``budget`` env-steps; return its curve, time to target and evaluation."""
    cfg = load_config(files=["fully_actuated"], overrides=[f"train.algo={algo}", f"seed={seed}",
                                                           "env.num_envs=64", *overrides], base=ALGO_PRESETS[algo])
    curve, reach = [], {}
    t0 = time.perf_counter()

    def record(tr):
        log = tr.last_log
        if "VIV/delta_upstream" not in log:
            return
        point = {"env_steps": int(tr.env_steps), "episodes": int(tr.episodes), "wall_s": time.perf_counter() - t0,
                 "delta_u": log["VIV/delta_upstream"], "delta_d": log["VIV/delta_downstream"]}
        curve.append(point)
        if not reach and point["delta_u"] >= target and point["delta_d"] >= target:
            reach.update(point)

    tr = make_trainer(cfg)
    drive(tr, Plan(1 << 62, check=lambda t: record(t) or t.env_steps >= budget, reason="budget spent"),
          progress="none")
    wall = time.perf_counter() - t0
    ev = deploy(cfg, policy_for_core(cfg, tr), cfg.train.eval_steps)
    return {"algo": algo, "seed": seed, "wall_s": wall, "env_steps": int(tr.env_steps), "curve": curve,
            "reach": reach or None, **{k: v for k, v in ev.items() if not k.startswith("_")}}


def _ms(values) -> str:
    vals = [v for v in values if v is not None]
    if not vals:
        return "-"
    sd = statistics.stdev(vals) if len(vals) > 1 else 0.0
    return f"{statistics.mean(vals):.1f} ± {sd:.1f}"


def _circ(degrees) -> str:
    """Circular mean +- circular standard deviation of angles in degrees (phases wrap at 360)."""
    import math

    vals = [math.radians(v) for v in degrees if v is not None]
    if not vals:
        return "-"
    c, s = sum(map(math.cos, vals)) / len(vals), sum(map(math.sin, vals)) / len(vals)
    r = min(1.0, math.hypot(c, s))
    sd = math.degrees(math.sqrt(-2.0 * math.log(r))) if r > 1e-12 else 180.0
    return f"{math.degrees(math.atan2(s, c)) % 360:.0f} ± {sd:.0f}"


def table(results: list[dict], budget: int, classical: dict | None = None) -> str:
    """The comparison as markdown; ``classical``: the best law of marl_viv.baseline, as a last row."""
    lines = [f"Fully actuated, inline, U = 7; {budget} env-steps per run on 64 batched envs; "
             f"{len({r['seed'] for r in results})} seeds. Delta from the deterministic 1000-step deployment; "
             f"'to 0.9' = first training iteration whose finished episodes average Delta >= 0.9 on both cylinders.",
             "", "| algo | Delta_u % | Delta_d % | runs reaching 0.9 | episodes to 0.9 | env-steps to 0.9 | "
             "wall s to 0.9 | wall s total | frequency Hz (u / d) | phase lag deg (circular) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for algo in ALGOS:
        rs = [r for r in results if r["algo"] == algo]
        if not rs:
            continue
        hit = [r["reach"] for r in rs if r["reach"]]
        lines.append(
            f"| {algo} | {_ms([100 * r['delta_u'] for r in rs])} | {_ms([100 * r['delta_d'] for r in rs])} | "
            f"{len(hit)}/{len(rs)} | {_ms([h['episodes'] for h in hit])} | {_ms([h['env_steps'] for h in hit])} | "
            f"{_ms([h['wall_s'] for h in hit])} | {_ms([r['wall_s'] for r in rs])} | "
            f"{_ms([r['dominant_freq_hz'][0] for r in rs])} / {_ms([r['dominant_freq_hz'][1] for r in rs])} | "
            f"{_circ([r['phase_deg'] for r in rs])} |")
    if classical is not None:
        c = classical
        lines.append(f"| best classical law ({c['family']}: {c['law']}) | {100 * c['delta_u']:.1f} | "
                     f"{100 * c['delta_d']:.1f} | - | - | {c['env_steps']} (search) | - | {c['wall_s']:.0f} (search) | "
                     f"{c['dominant_freq_hz'][0]:.2f} / {c['dominant_freq_hz'][1]:.2f} | - |")
    return "\n".join(lines) + "\n"


def plot(results: list[dict], path: Path) -> None:
    """Delta over env-steps per algorithm and seed, as a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    colors = dict(zip(ALGOS, ("tab:gray", "tab:blue", "tab:green", "tab:orange")))
    for r in results:
        xs = [p["env_steps"] for p in r["curve"]]
        for j, key in enumerate(("delta_u", "delta_d")):
            axes[j].plot(xs, [100 * p[key] for p in r["curve"]], color=colors[r["algo"]], alpha=0.8,
                         label=r["algo"] if r["seed"] == results[0]["seed"] else None)
    for j, name in enumerate(("upstream", "downstream")):
        axes[j].set_title(f"training episodes: Delta {name}")
        axes[j].set_xlabel("env steps")
        axes[j].axhline(90, color="k", ls=":", lw=0.8)
        axes[j].set_ylim(-100, 100)
        axes[j].grid(alpha=0.3)
    axes[0].set_ylabel("Delta [%]")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Train and compare the algorithms on the fully actuated case; returns the exit code."""
    ap = argparse.ArgumentParser(prog="python -m marl_viv.compare", description=__doc__.split("\n\n")[0])
    ap.add_argument("--algos", default=",".join(ALGOS))
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--env-steps", type=int, default=600_000, help="env-step budget of every run")
    ap.add_argument("--out", default="runs/compare", help="output directory")
    ap.add_argument("--quick", action="store_true", help="tiny budgets: checks the pipeline, not the science")
    ap.add_argument("overrides", nargs="*", help="KEY=VALUE applied to every run")
    args = ap.parse_args(argv)
    cpu_threads()
    algos = [a for a in args.algos.split(",") if a]
    bad = [a for a in algos if a not in ALGOS]
    if bad:
        raise ConfigError(f"--algos: unknown {bad}; choose from {', '.join(ALGOS)}.")
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    budget = args.env_steps
    overrides = list(args.overrides)
    if args.quick:
        budget = min(budget, 2048)
        overrides += ["train.num_steps_per_env=16", "train.hidden=[32,32]", "train.eval_steps=60",
                      "env.episode_steps=32", "train.batch_size=64"]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for algo in algos:
        for seed in seeds:
            r = train_one(algo, seed, budget, overrides)
            print(f"{algo} seed {seed}: Delta_u {100 * r['delta_u']:.1f} %  Delta_d {100 * r['delta_d']:.1f} %  "
                  f"wall {r['wall_s']:.0f} s", flush=True)
            results.append(r)
    (out / "compare.json").write_text(json.dumps(results, indent=1, default=float))

    task = load_config(files=["fully_actuated"], overrides=overrides)
    classical = laws.best_laws(task, "quick" if args.quick else "full", log=lambda *a: None)[0]
    md = table(results, budget, classical)
    (out / "compare.md").write_text("# Centralised vs joint vs independent PPO\n\n" + md +
                                    f"\nCommand: `python -m marl_viv.compare {' '.join(argv or [])}`\n")
    plot(results, out / "learning_curves.png")
    print(md)
    return 0
