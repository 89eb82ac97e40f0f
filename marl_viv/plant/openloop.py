"""Batched open-loop forcing experiments (docs/model.md): sines, bang-bang and bias on either motor.

Each row of a forcing table is one env: ``a_i(t) = bias_i + amp_i * w(2 pi f_i t - lag_i)`` with ``w = sin`` or
``sign(sin)`` (bang-bang), sampled at the 10 Hz control instants (zero-order hold), starting from the developed
uncontrolled state. Delta_i = 1 - RMS_controlled / RMS_baseline with RMS about zero over the last ``tail_s``
seconds (the spec's protocol: 100 s of control, last 40 s, against the last 30 s of a 120 s uncontrolled run).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from marl_viv.config import PlantCfg
from marl_viv.plant.surrogate import SurrogatePlant


@dataclass
class Forcing:
    """One open-loop experiment (one env). Frequencies in Hz, lags in degrees, amplitudes in PWM units."""

    offset_over_d: float = 0.0
    amp_u: float = 0.0
    f_u: float = 0.0
    bias_u: float = 0.0
    amp_d: float = 0.0
    f_d: float = 0.0
    lag_d_deg: float = 0.0
    bias_d: float = 0.0
    bang_bang: bool = False


def run_open_loop(cfg: PlantCfg, table: list[Forcing], seconds: float = 100.0, tail_s: float = 40.0,
                  device: str = "cpu") -> dict[str, torch.Tensor]:
    """Run every forcing of ``table`` in one batch.

    Returns:
        ``{"delta": (M, 2), "rms": (M, 2), "baseline": (M, 2)}`` for (upstream, downstream).
    """
    m = len(table)
    col = lambda name: torch.tensor([float(getattr(f, name)) for f in table], dtype=torch.float64)  # noqa: E731
    plant = SurrogatePlant(cfg, num_envs=m, device=device, per_env={"offset_over_d": col("offset_over_d")})
    plant.reset(seed=0)
    base = plant.baseline_rms().double().cpu()
    amp_u, f_u, b_u = col("amp_u"), col("f_u"), col("bias_u")
    amp_d, f_d, lag, b_d = col("amp_d"), col("f_d"), torch.deg2rad(col("lag_d_deg")), col("bias_d")
    bb = torch.tensor([f.bang_bang for f in table])
    wave = lambda ph: torch.where(bb, torch.sign(torch.sin(ph)), torch.sin(ph))  # noqa: E731
    steps, tail = int(round(seconds / plant.control_dt)), int(round(tail_s / plant.control_dt))
    sq = torch.zeros(m, 2, dtype=torch.float64)
    for k in range(steps):
        t = k * plant.control_dt
        a = torch.stack((b_u + amp_u * wave(2 * math.pi * f_u * t), b_d + amp_d * wave(2 * math.pi * f_d * t - lag)), 1)
        plant.step(a.to(plant.dtype).to(plant.device))
        if k >= steps - tail:
            sq += plant.true_y_over_d.double().cpu().pow(2)
    rms = (sq / tail).sqrt()
    return {"delta": 1.0 - rms / base, "rms": rms, "baseline": base}
