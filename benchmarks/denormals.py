"""Control-step time with motors that have been commanded to zero (their speeds decay through denormal floats).

    OMP_NUM_THREADS=1 python benchmarks/denormals.py [--num-envs 128]

For the AVX-512 kernel (which flushes denormals to zero while it runs) and the compiled graphs (which do not):
microseconds per plant step with random bang-bang commands, and after 12 s of zero commands that followed them
(the motor speeds then sit in the denormal range on the graphs' path, exactly 0 on the kernel's).
"""

import argparse
import time

import torch

from marl_viv.config import PlantCfg
from marl_viv.plant import SurrogatePlant


def per_step_us(plant, actions, n: int = 200) -> float:
    for a in actions[:5]:
        plant.step(a)
    t0 = time.perf_counter()
    for i in range(n):
        plant.step(actions[i % len(actions)])
    return (time.perf_counter() - t0) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--num-envs", type=int, default=128)
    args = ap.parse_args()
    torch.set_num_threads(1)
    n = args.num_envs
    g = torch.Generator().manual_seed(0)
    bang = [torch.where(torch.rand(n, 2, generator=g) < 0.5, -1.0, 1.0) for _ in range(64)]
    zero = [torch.zeros(n, 2)]
    tiny = torch.finfo(torch.float32).tiny
    print(f"{'path':>8} {'random cmds [us/step]':>22} {'after zero cmds [us/step]':>26} {'denormal entries':>17}")
    for kernel in ("simd", "package"):
        plant = SurrogatePlant(PlantCfg(kernel=kernel), num_envs=n, seed=1)
        busy = per_step_us(plant, bang)
        for _ in range(120):                    # 12 s of zero commands: the motors spin down
            plant.step(zero[0])
        idle = per_step_us(plant, zero)
        denormal = int(((plant.x != 0) & (plant.x.abs() < tiny)).sum())
        print(f"{kernel:>8} {busy:22.1f} {idle:26.1f} {denormal:17d}")


if __name__ == "__main__":
    main()
