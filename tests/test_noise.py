"""Correlated exploration (marl_viv.algo.noise): AR(1) statistics, unchanged log-probabilities, checkpoints."""

import math

import torch

from marl_viv.algo.noise import CorrelatedGaussianDistribution, rho_of


def test_rollout_noise_is_unit_variance_ar1_and_log_prob_is_gaussian():
    torch.manual_seed(0)
    rho = rho_of(1.0, 0.1)
    assert rho == math.exp(-0.1)
    dist = CorrelatedGaussianDistribution(1, rho=rho, init_std=0.5)
    mean = torch.full((4096, 1), 0.2)
    xs = []
    with torch.inference_mode():
        for _ in range(200):
            dist.update(mean)
            xs.append(dist.sample())
    e = (torch.stack(xs)[..., 0] - 0.2) / 0.5                 # (T, N) standardised noise
    assert abs(float(e.var()) - 1.0) < 0.03                   # marginal N(0, 1): log-probabilities stay exact
    lag1 = float((e[1:] * e[:-1]).mean() / e.var())
    assert abs(lag1 - rho) < 0.01
    ref = torch.distributions.Normal(mean, 0.5)
    assert torch.allclose(dist.log_prob(xs[-1]), ref.log_prob(xs[-1]).sum(-1))


def test_samples_with_gradients_leave_the_rollout_state_alone():
    torch.manual_seed(1)
    dist = CorrelatedGaussianDistribution(2, rho=0.9)
    with torch.inference_mode():
        dist.update(torch.zeros(8, 2))
        dist.sample()
    state = dist.noise.clone()
    dist.update(torch.zeros(64, 2, requires_grad=True))       # a PPO update re-evaluates on a mini-batch
    dist.sample()
    assert torch.equal(dist.noise, state)


def test_white_noise_is_rsl_rls_own():
    torch.manual_seed(2)
    a = CorrelatedGaussianDistribution(1, rho=0.0)
    with torch.inference_mode():
        a.update(torch.zeros(16, 1))
        x = a.sample()
    torch.manual_seed(2)
    ref = torch.distributions.Normal(torch.zeros(16, 1), 1.0).sample()
    assert torch.equal(x, ref) and a.noise is None
