"""Where the surrogate's step time goes at 4096 envs on one thread, and what shortcuts would buy (issue #2).

    OMP_NUM_THREADS=1 python benchmarks/plant_floor.py            # prints one JSON object

Measures, in one run:
- the per-control-step cost of the plant with its compiled graphs (plant.kernel=package; spec integration:
  Strang-split RK4, dt = 0.005 s, 20 substeps) split into the fused physics, the sensor model and the rest
  (delay-line gather / scatter, action handling), and the step of the AVX-512 kernel (plant.kernel=simd, the
  default where it applies: physics and delay line in one call) beside it;
- the floor of the fused physics with every transcendental function (exp, log, tanh, pow, sqrt) replaced by one
  multiply-add (wrong physics, timing only): what no amount of transcendental tuning can go below;
- the shortcut dt = 0.01 s (10 substeps): its speed, and its bias against the spec's dt = 0.005 s integration
  (float64, eager) as the largest relative difference in RMS(Y/D) over 30-60 s of an uncontrolled run from rest,
  U = 4..7.5 and both arrangements (amplitudes above 0.05 D).
- two other integrators inside the same Strang split at the spec's dt = 5 ms, explicit midpoint (RK2) and Kutta's
  third-order method (RK3), by the same bias measure over U = 4..12: what a cheaper inner integrator would cost in
  accuracy (2 or 3 right-hand-side evaluations per substep instead of RK4's 4).
The first call of each compiled graph is excluded (the packages are cached on disk after the first run).
"""

from __future__ import annotations

import json
import time
import types

import torch

from marl_viv.config import PlantCfg
from marl_viv.plant import SurrogatePlant
from marl_viv.plant import dynamics as dyn
from marl_viv.plant import simd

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
    plant = SurrogatePlant(PlantCfg(dt_s=dt, substeps=substeps, kernel="package"), num_envs=N)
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


def chunk_rk(x, rows, cmd, p, n, dt, order):
    """dynamics.substeps_chunk with RK2 (explicit midpoint) or RK3 (Kutta) instead of RK4 inside the split."""
    r = dyn._Rows(p)
    xs, cm = list(x.unbind(0)), cmd.unbind(0)
    rs = [rows[:, j].unbind(0) for j in range(n + 1)]
    out, fac = [], dyn._vdp_factors(xs, r, 0.5 * dt)
    for j in range(n):
        d0, d1 = rs[j], rs[j + 1]
        dh = [0.5 * (a + b) for a, b in zip(d0, d1)]
        xs = dyn._damp(xs, fac)
        k1 = dyn.rhs(xs, d0, cm, r)
        k2 = dyn.rhs([a + (0.5 * dt) * b for a, b in zip(xs, k1)], dh, cm, r)
        if order == 2:
            xs = [a + dt * b for a, b in zip(xs, k2)]
        else:
            k3 = dyn.rhs([a - dt * b1 + 2.0 * dt * b2 for a, b1, b2 in zip(xs, k1, k2)], d1, cm, r)
            xs = [a + (dt / 6.0) * (b1 + 4.0 * b2 + b3) for a, b1, b2, b3 in zip(xs, k1, k2, k3)]
        xs[2] = torch.clamp(xs[2], -r.q_max, r.q_max)
        xs[6] = torch.clamp(xs[6], -r.q_max, r.q_max)
        fac = dyn._vdp_factors(xs, r, 0.5 * dt)
        xs = dyn._damp(xs, fac)
        out.append(torch.stack(dyn.delayed_row(xs, r)))
    return torch.stack(xs), torch.stack(out, dim=1)


def amplitude_bias(dt: float, substeps: int, fn=None, u_max: float = 7.5) -> float:
    u = torch.arange(4.0, u_max + 0.01, 0.5)
    us, hs = torch.cat([u, u]), torch.cat([torch.zeros_like(u), torch.ones_like(u)])

    def rms(dt_, sub_, dtype):
        cfg = PlantCfg(dt_s=dt_, substeps=sub_, compile=False, sensor_noise_std=0.0, sensor_quant=0.0, dtype=dtype)
        p = SurrogatePlant(cfg, num_envs=len(us), per_env={"u_reduced": us, "offset_over_d": hs})
        if fn is not None and dtype == "float32":
            p._fn = fn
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
    kernel = {}
    if simd.available(torch.device("cpu"), torch.float32):
        plant = SurrogatePlant(PlantCfg(kernel="simd"), num_envs=N)
        zeros = torch.zeros(N, 2)
        step = _per_step(lambda: plant.step(zeros))
        sensor = _per_step(plant._measure)
        kernel = {"step_ms": round(1e3 * step, 2), "sensor_ms": round(1e3 * sensor, 2),
                  "physics_and_delay_line_ms": round(1e3 * (step - sensor), 2), "env_steps_per_s": round(N / step)}
    out = {"num_envs": N, "threads": torch.get_num_threads(), "spec": spec, "spec_simd_kernel": kernel,
           "physics_floor_without_transcendentals_ms": round(1e3 * floor_without_transcendentals(), 2),
           "dt_0.01": coarse, "goal_env_steps_per_s": 1_000_000, "goal_step_ms": round(1e3 * N / 1e6, 2),
           "rms_bias_vs_spec_at_dt_0.005_u4_to_12": {
               name: round(amplitude_bias(0.005, 20, lambda *a, o=o: chunk_rk(*a, order=o), u_max=12.0), 4)
               for name, o in (("rk2_midpoint", 2), ("rk3_kutta", 3))}}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
