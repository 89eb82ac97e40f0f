"""The sweep behind bench's FAST_PPO: iterations and training wall time to Delta >= 0.9 on both cylinders.

    OMP_NUM_THREADS=1 python benchmarks/ppo_sweep.py GRID.jsonl --seeds 0,1,2      # one JSON line per trial

GRID.jsonl holds one JSON list of key=value overrides of ppo's preset per line, for example
``["env.num_envs=128", "train.num_steps_per_env=32", "train.learning_rate=3e-3", "train.init_std=1.0"]``.
Each trial trains on the fully actuated config and deploys the policy deterministically (1000 steps) every
``--every`` iterations; ``wall_excl_first`` is training time after the first iteration (evaluations excluded).
"""

import argparse
import json
import time

import torch

from marl_viv.algo.rsl_trainer import RslTrainer
from marl_viv.config import ALGO_PRESETS, load_config
from marl_viv.evaluate import deploy, policy_for_core


def trial(ov: list, seed: int, every: int = 2, budget: int = 80, cap_s: float = 120.0) -> dict:
    """Train ppo with overrides ``ov`` until the deterministic deployment reaches 0.9 on both cylinders."""
    cfg = load_config(files=["fully_actuated"], overrides=["train.algo=ppo", f"seed={seed}", *ov],
                      base=ALGO_PRESETS["ppo"])
    tr = RslTrainer(cfg)
    tr.iterate()                                   # the first iteration (start-up) is not timed
    wall, hit, last = 0.0, None, None
    while tr.iteration < budget and wall < cap_s:
        t0 = time.perf_counter()
        tr.iterate()
        wall += time.perf_counter() - t0
        if tr.iteration % every == 0:
            last = deploy(cfg, policy_for_core(cfg, tr), cfg.train.eval_steps)
            if last["delta_u"] >= 0.9 and last["delta_d"] >= 0.9:
                hit = tr.iteration
                break
    return {"ov": ov, "seed": seed, "hit_iter": hit, "iters": tr.iteration, "wall_excl_first": round(wall, 1),
            "per_iter": round(wall / max(tr.iteration - 1, 1), 3), "env_steps": tr.env_steps,
            "du": round(last["delta_u"], 3) if last else None, "dd": round(last["delta_d"], 3) if last else None,
            "f": last["dominant_freq_hz"] if last else None}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("grid")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--every", type=int, default=2)
    ap.add_argument("--budget", type=int, default=80)
    args = ap.parse_args()
    torch.set_num_threads(1)
    grid = [json.loads(line) for line in open(args.grid) if line.strip()]
    for ov in grid:
        for seed in (int(s) for s in args.seeds.split(",")):
            print(json.dumps(trial(ov, seed, args.every, args.budget)), flush=True)


if __name__ == "__main__":
    main()
