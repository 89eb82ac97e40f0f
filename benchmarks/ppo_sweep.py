"""The sweep behind bench's FAST_PPO: iterations and training wall time to Delta >= 0.9 on both cylinders.

    OMP_NUM_THREADS=1 python benchmarks/ppo_sweep.py GRID.jsonl --seeds 0,1,2      # one JSON line per trial
    python benchmarks/ppo_sweep.py --summary TRIALS.jsonl ...                      # the markdown table of trials

GRID.jsonl holds one JSON list of key=value overrides of ppo's preset per line, for example
``["env.num_envs=128", "train.num_steps_per_env=32", "train.learning_rate=3e-3", "train.init_std=1.0"]``.
Each trial trains on the fully actuated config and deploys the policy deterministically (1000 steps) every
``--every`` iterations; ``wall_excl_first`` is training time after the first iteration (evaluations excluded).
"""

import argparse
import json
import statistics
import time

import torch

from marl_viv.config import ALGO_PRESETS, load_config
from marl_viv.envs.rollout import deploy, policy_for_core
from marl_viv.training.runner import Plan, drive, make_trainer


def trial(ov: list, seed: int, every: int = 2, budget: int = 80, cap_s: float = 120.0) -> dict:
    """Train ppo with overrides ``ov`` until the deterministic deployment reaches 0.9 on both cylinders."""
    cfg = load_config(files=["fully_actuated"], overrides=["train.algo=ppo", f"seed={seed}", *ov],
                      base=ALGO_PRESETS["ppo"])
    tr = make_trainer(cfg)
    drive(tr, Plan(1), progress="none")                # the first iteration (start-up) is not timed
    st = {"wall": 0.0, "t0": time.perf_counter(), "hit": None, "last": None}

    def check(t) -> bool:                              # after each update: time it, deploy every ``every``
        st["wall"] += time.perf_counter() - st["t0"]
        done = st["wall"] >= cap_s
        if t.iteration % every == 0:
            st["last"] = deploy(cfg, policy_for_core(cfg, t), cfg.train.eval_steps)
            if st["last"]["delta_u"] >= 0.9 and st["last"]["delta_d"] >= 0.9:
                st["hit"], done = t.iteration, True
        st["t0"] = time.perf_counter()
        return done
    drive(tr, Plan(budget, check=check), progress="none")
    wall, hit, last = st["wall"], st["hit"], st["last"]
    return {"ov": ov, "seed": seed, "hit_iter": hit, "iters": tr.iteration, "wall_excl_first": round(wall, 1),
            "per_iter": round(wall / max(tr.iteration - 1, 1), 3), "env_steps": tr.env_steps,
            "du": round(last["delta_u"], 3) if last else None, "dd": round(last["delta_d"], 3) if last else None,
            "f": last["dominant_freq_hz"] if last else None}


def summary(files: list[str]) -> str:
    """Markdown table: one row per setting (first seen order), iterations to target by seed (- missed)."""
    keys = [("env.num_envs", "256"), ("train.num_steps_per_env", "64"), ("train.learning_rate", "1e-3"),
            ("train.init_std", "0.5"), ("train.gamma", "0.99"), ("train.hidden", "[64,64]"),
            ("train.activation", "tanh"), ("train.epochs", "5"), ("train.mini_batches", "4")]
    rows: dict = {}                  # one row per resolved setting (the same overrides in another order merge)
    for f in files:
        for line in open(f):
            if line.strip():
                d = json.loads(line)
                kv = {**dict(keys), **dict(x.split("=", 1) for x in d["ov"])}
                rows.setdefault(tuple(sorted(kv.items())), {})[d["seed"]] = d["hit_iter"]
    out = ["| envs | steps | lr | std | gamma | hidden | activation | epochs | mini-batches | other | reached | worst "
           "| median | iterations to target, seed: count (- missed) |", "|" + "---|" * 14]
    for ov, by_seed in rows.items():
        kv = dict(ov)
        other = " ".join(f"{k}={v}" for k, v in kv.items() if k not in dict(keys))
        hits = [by_seed[s] for s in sorted(by_seed)]
        ok = sorted(h for h in hits if h is not None)
        worst = str(max(ok)) if len(ok) == len(hits) else "-"
        median = str(statistics.median(ok)) if len(ok) == len(hits) else "-"
        cells = [kv.get(k, d) for k, d in keys] + [other or "", f"{len(ok)}/{len(hits)}", worst, median,
                                                   ", ".join(f"{s}: {'-' if by_seed[s] is None else by_seed[s]}"
                                                             for s in sorted(by_seed))]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("grid", nargs="+", help="GRID.jsonl (or, with --summary, TRIALS.jsonl files)")
    ap.add_argument("--summary", action="store_true", help="print the markdown table of the trial files given")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--every", type=int, default=2)
    ap.add_argument("--budget", type=int, default=80)
    args = ap.parse_args()
    if args.summary:
        print(summary(args.grid))
        return
    torch.set_num_threads(1)
    grid = [json.loads(line) for g in args.grid for line in open(g) if line.strip()]
    for ov in grid:
        for seed in (int(s) for s in args.seeds.split(",")):
            print(json.dumps(trial(ov, seed, args.every, args.budget)), flush=True)


if __name__ == "__main__":
    main()
