"""Temporally correlated exploration for rsl-rl PPO: a Gaussian policy whose rollout noise is an AR(1) process.

The policy is the usual diagonal Gaussian ``a = mu(o) + sigma * e``; only the way rollouts draw ``e`` changes.
White noise puts only ~6 % of its variance in 0.3-0.6 Hz, where the underactuated laws live. Here each env and
action keeps a unit-variance AR(1) (discrete Ornstein-Uhlenbeck) state::

    e_t = rho * e_{t-1} + sqrt(1 - rho^2) * w_t,   w_t ~ N(0, 1),   rho = exp(-dt / tau)

with ``tau = train.noise_tau_s``. Each step's marginal is still N(0, 1), so PPO's likelihood ratio is rsl-rl's
Gaussian one (as in coloured-noise exploration, Eberhard et al., ICLR 2023). ``tau = 0`` is white noise.

Written here because rsl-rl's distributions draw independent samples and neither rsl-rl nor the ``colorednoise``
package keeps a per-env streaming state that survives checkpoints.
"""

from __future__ import annotations

import math

import torch
from rsl_rl.modules.distribution import GaussianDistribution


class CorrelatedGaussianDistribution(GaussianDistribution):
    """rsl-rl's Gaussian with AR(1) rollout noise (see the module docstring).

    Args:
        output_dim: action size.
        rho: AR(1) coefficient per control step in [0, 1) (0: white noise).
        **kwargs: GaussianDistribution's (init_std, std_type, ...).

    The noise state ``e`` has shape (num_envs, output_dim); it advances once per rollout sample (a call of
    :meth:`sample` with gradients off, as ``PPO.act`` under ``torch.inference_mode``). Samples with gradients on (the
    PPO update re-evaluates the distribution and discards its sample) draw white noise and leave the state alone.
    """

    def __init__(self, output_dim: int, rho: float = 0.0, **kwargs) -> None:
        super().__init__(output_dim, **kwargs)
        if not 0.0 <= rho < 1.0:
            raise ValueError(f"CorrelatedGaussianDistribution: rho must be in [0, 1), got {rho}.")
        self.rho = float(rho)
        self.noise: torch.Tensor | None = None

    def sample(self) -> torch.Tensor:
        """An action sample: the mean plus the AR(1) noise state advanced one step."""
        mean, std = self._distribution.mean, self._distribution.stddev
        if torch.is_grad_enabled() or self.rho == 0.0:
            return super().sample()
        w = torch.randn_like(mean)
        if self.noise is None or self.noise.shape != mean.shape:
            self.noise = w                                        # stationary start: e_0 ~ N(0, 1)
        else:
            self.noise = self.rho * self.noise + math.sqrt(1.0 - self.rho ** 2) * w
        return mean + std * self.noise


def rho_of(tau_s: float, dt_s: float = 0.1) -> float:
    """AR(1) coefficient of a correlation time ``tau_s`` [s] at control step ``dt_s`` [s] (0 for tau_s = 0)."""
    return math.exp(-dt_s / tau_s) if tau_s > 0 else 0.0


__all__ = ["CorrelatedGaussianDistribution", "rho_of"]
