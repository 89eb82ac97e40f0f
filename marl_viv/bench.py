"""``python -m marl_viv.bench``: speed figures, each against a baseline measured in the same run.

``plant``: env-steps per second of the batched surrogate (one env-step = 0.1 s of physical time) for several batch
sizes, against a baseline that steps single-env plants one after another in Python, and the ratio. The first
call of each compiled graph is timed separately (``first_call_s``: compilation, or a disk-cache hit).
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from marl_viv.cli import cpu_threads, run_cli
from marl_viv.errors import ConfigError


def _rate(step, n_envs: int, min_seconds: float, min_steps: int = 3) -> float:
    """Env-steps per second of ``step()`` (which advances ``n_envs`` env-steps), timed for >= min_seconds."""
    count, t0 = 0, time.perf_counter()
    while True:
        step()
        count += 1
        elapsed = time.perf_counter() - t0
        if count >= min_steps and elapsed >= min_seconds:
            return count * n_envs / elapsed


def bench_plant(num_envs: list[int], seconds: float = 2.0, device: str = "cpu", compile_: bool = True,
                baseline_plants: int = 32) -> list[dict]:
    """Measure batched vs serial single-env stepping. Returns one dict per batch size."""
    from marl_viv.config import PlantCfg
    from marl_viv.plant import SurrogatePlant

    cfg = PlantCfg(compile=compile_)
    results = []
    # baseline: single-env plants stepped one after another (its rate does not depend on how many there are,
    # so a bounded number of them is timed)
    singles = [SurrogatePlant(cfg, num_envs=1, device=device, seed=i) for i in range(baseline_plants)]
    for p in singles:
        p.reset(mode="initial")
    zero1 = torch.zeros(1, 2, device=device)
    t0 = time.perf_counter()
    singles[0].step(zero1)
    first_single = time.perf_counter() - t0

    def serial():
        for p in singles:
            p.step(zero1)

    base_rate = _rate(serial, len(singles), seconds)
    for n in num_envs:
        plant = SurrogatePlant(cfg, num_envs=n, device=device)
        plant.reset(mode="initial")
        zeros = torch.zeros(n, 2, device=device)
        t0 = time.perf_counter()
        plant.step(zeros)
        first = time.perf_counter() - t0
        rate = _rate(lambda: plant.step(zeros), n, seconds)
        results.append({"num_envs": n, "env_steps_per_s": round(rate, 1), "baseline_env_steps_per_s":
                        round(base_rate, 1), "ratio": round(rate / base_rate, 2), "first_call_s": round(first, 2),
                        "baseline_first_call_s": round(first_single, 2)})
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m marl_viv.bench", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    pp = sub.add_parser("plant", help="batched surrogate vs serial single-env plants")
    pp.add_argument("--num-envs", default="1,64,1024,4096", help="comma-separated batch sizes")
    pp.add_argument("--seconds", type=float, default=2.0, help="timing window per measurement [s]")
    pp.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    pp.add_argument("--device", default="cpu")
    pp.add_argument("--eager", action="store_true", help="do not compile (eager torch)")
    pp.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    cpu_threads(args.device, args.threads)
    try:
        sizes = [int(v) for v in args.num_envs.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--num-envs {args.num_envs!r} is not a comma-separated list of integers "
                          f"(for example 1,64,1024,4096).") from None
    if not sizes or min(sizes) < 1:
        raise ConfigError(f"--num-envs {args.num_envs!r} must list batch sizes >= 1.")
    res = bench_plant(sizes, args.seconds, args.device, not args.eager)
    out = {"results": res, "threads": torch.get_num_threads(), "device": args.device, "compiled": not args.eager,
           "torch": torch.__version__}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{'num_envs':>9} {'env-steps/s':>13} {'baseline':>10} {'ratio':>8} {'first call [s]':>15}")
        for r in res:
            print(f"{r['num_envs']:9d} {r['env_steps_per_s']:13.0f} {r['baseline_env_steps_per_s']:10.0f} "
                  f"{r['ratio']:8.1f} {r['first_call_s']:15.2f}")
    return 0


if __name__ == "__main__":
    run_cli(main)
