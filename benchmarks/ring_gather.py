"""Does the delay-line gather belong inside the compiled graph? (issue #2; measured, not adopted)

    OMP_NUM_THREADS=1 python benchmarks/ring_gather.py      # ~90 s: compiles one extra package into /tmp

Times one 5-substep chunk at 4096 envs two ways, in one run: the plant's way (gather the 6 delayed rows from the
ring buffer in eager torch, then the packaged chunk), and a package that takes the ring buffer and per-env start
indices and gathers inside the graph. Prints the largest difference of the outputs and ms per chunk.
"""

import time

import torch

from marl_viv.config import PlantCfg
from marl_viv.plant import SurrogatePlant, aot
from marl_viv.plant import dynamics as dyn

torch.set_num_threads(1)


def chunk_ring(x, buf, base, cmd, p, n, dt):
    """substeps_chunk reading its n + 1 delayed rows from the ring buffer (5, K, N) at base + j (mod K)."""
    k_len = buf.shape[1]
    j = torch.arange(n + 1, device=buf.device)
    idx = (base[None, :] + j[:, None]) % k_len                        # (n+1, N)
    rows = torch.gather(buf, 1, idx[None].expand(buf.shape[0], -1, -1))
    return dyn.substeps_chunk(x, rows, cmd, p, n, dt)


N = 4096


def main() -> None:
    plant = SurrogatePlant(PlantCfg(), num_envs=N)
    for _ in range(3):
        plant.step(torch.zeros(N, 2))
    k_len = plant.buf.shape[1]
    ex = (torch.zeros(15, 8), torch.zeros(5, 70, 8), torch.zeros(8, dtype=torch.long), torch.zeros(2, 8),
          torch.ones(dyn.NUM_PARAMS, 8))
    t0 = time.perf_counter()
    n_dim = torch.export.Dim("num_envs", min=1, max=1 << 24)
    k_dim = torch.export.Dim("k_len", min=2, max=1 << 20)
    ep = torch.export.export(aot._Module(chunk_ring, {"n": 5, "dt": 0.005}), ex,
                             dynamic_shapes=(({1: n_dim}, {1: k_dim, 2: n_dim}, {0: n_dim}, {1: n_dim}, {1: n_dim}),))
    path = torch._inductor.aoti_compile_and_package(ep, package_path="/tmp/marl_viv_ring_gather.pt2")
    print("compile s", round(time.perf_counter() - t0, 1), flush=True)
    ring = torch._inductor.aoti_load_package(path)
    base = (plant.head + 1 - plant._k) % k_len
    cmd = torch.zeros(2, N)
    a = ring(plant.x, plant.buf, base, cmd, plant.p)
    b = chunk_ring(plant.x, plant.buf, base, cmd, plant.p, 5, 0.005)
    print("max |difference| (state, rows)", float((a[0] - b[0]).abs().max()), float((a[1] - b[1]).abs().max()))
    j = torch.arange(6)

    def plant_way():
        idx = (plant.head + j[:, None] - plant._k[None, :]) % k_len
        rows = torch.gather(plant.buf, 1, idx[None].expand(5, -1, -1))
        return plant._fn(plant.x, rows, cmd, plant.p, 5, 0.005)

    for _ in range(3):
        for name, f in (("gather inside the graph", lambda: ring(plant.x, plant.buf, base, cmd, plant.p)),
                        ("gather, then the plant's chunk", plant_way)):
            f()
            t = time.perf_counter()
            for _ in range(50):
                f()
            print(f"{name}: {1e3 * (time.perf_counter() - t) / 50:.3f} ms per chunk")


if __name__ == "__main__":
    main()
