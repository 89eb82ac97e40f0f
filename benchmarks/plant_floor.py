"""Where the surrogate's step time goes at 4096 envs on one thread, and what two shortcuts would buy (issue #2).

    OMP_NUM_THREADS=1 python benchmarks/plant_floor.py            # prints one JSON object

Measures, in one run:
- the per-control-step cost of the default plant (spec integration: Strang-split RK4, dt = 0.005 s, 20 substeps)
  split into the fused physics, the sensor model and the rest (delay-line gather / scatter, action handling);
- the floor of the fused physics with every transcendental function (exp, log, tanh, pow, sqrt) replaced by one
  multiply-add (wrong physics, timing only): what no amount of transcendental tuning can go below;
- the shortcut dt = 0.01 s (10 substeps): its speed, and its bias against the spec's dt = 0.005 s integration
  (float64, eager) as the largest relative difference in RMS(Y/D) over 30-60 s of an uncontrolled run from rest,
  U = 4..7.5 and both arrangements (amplitudes above 0.05 D).
The first call of each compiled graph is excluded (inductor's disk cache makes it cheap after the first run).
"""

from __future__ import annotations

import json
import time
import types

import torch

from marl_viv.config import PlantCfg
from marl_viv.plant import SurrogatePlant
from marl_viv.plant import dynamics as dyn

N = 4096
REPS = 40


def _per_step(fn, reps: int = REPS) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t0) / reps


def _physics_call(plant: SurrogatePlant, fn):
    k_len = plant.buf.shape[1]
    j = torch.arange(plant.substeps + 1)
    idx = (plant.head + j[:, None] - plant._k[None, :]) % k_len
    rows = torch.gather(plant.buf, 1, idx[None].expand(dyn.NUM_DELAYED, -1, -1))
    cmd = torch.zeros(2, plant.num_envs)
    chunk = max(c for c in range(1, 6) if plant.substeps % c == 0)
    return lambda: dyn.control_step(plant.x, rows, cmd, plant.p, plant.substeps, plant.dt_sub, chunk, fn)


def breakdown(dt: float, substeps: int) -> dict:
    plant = SurrogatePlant(PlantCfg(dt_s=dt, substeps=substeps), num_envs=N)
    plant.reset(mode="initial")
    zeros = torch.zeros(N, 2)
    step = _per_step(lambda: plant.step(zeros))
    physics = _per_step(_physics_call(plant, plant._fn))
    sensor = _per_step(plant._measure)
    return {"dt_s": dt, "substeps": substeps, "step_ms": round(1e3 * step, 2), "physics_ms": round(1e3 * physics, 2),
            "sensor_ms": round(1e3 * sensor, 2), "rest_ms": round(1e3 * (step - physics - sensor), 2),
            "env_steps_per_s": round(N / step)}


def floor_without_transcendentals() -> float:
    fake = types.SimpleNamespace(**{k: getattr(torch, k) for k in dir(torch) if not k.startswith("__")})
    fake.exp = lambda x: 1.0 + 0.01 * x
    fake.log = lambda x: 0.5 * x
    fake.tanh = lambda x: 0.3 * x
    fake.pow = lambda x, p: x * x
    fake.sqrt = lambda x: 0.7 * x
    real, dyn.torch = dyn.torch, fake
    try:
        plant = SurrogatePlant(PlantCfg(compile=False), num_envs=N)
        plant.reset(mode="initial")
        fn = torch.compile(dyn.substeps_chunk, dynamic=False, fullgraph=True)
        return _per_step(_physics_call(plant, fn))
    finally:
        dyn.torch = real


def amplitude_bias(dt: float, substeps: int) -> float:
    u = torch.arange(4.0, 7.51, 0.5)
    us, hs = torch.cat([u, u]), torch.cat([torch.zeros_like(u), torch.ones_like(u)])

    def rms(dt_, sub_, dtype):
        cfg = PlantCfg(dt_s=dt_, substeps=sub_, compile=False, sensor_noise_std=0.0, sensor_quant=0.0, dtype=dtype)
        p = SurrogatePlant(cfg, num_envs=len(us), per_env={"u_reduced": us, "offset_over_d": hs})
        p.reset(mode="initial")
        z = torch.zeros(len(us), 2)
        ys = torch.stack([p.step(z).y_over_d.double() for _ in range(600)])
        return ys[300:].pow(2).mean(0).sqrt()

    ref, x = rms(0.005, 20, "float64"), rms(dt, substeps, "float32")
    ok = ref > 0.05
    return float(((x - ref).abs() / ref)[ok].max())


def main() -> None:
    torch.set_num_threads(1)
    spec = breakdown(0.005, 20)
    coarse = breakdown(0.01, 10)
    coarse["rms_bias_vs_spec"] = round(amplitude_bias(0.01, 10), 4)
    out = {"num_envs": N, "threads": torch.get_num_threads(), "spec": spec,
           "physics_floor_without_transcendentals_ms": round(1e3 * floor_without_transcendentals(), 2),
           "dt_0.01": coarse, "goal_env_steps_per_s": 1_000_000, "goal_step_ms": round(1e3 * N / 1e6, 2)}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
