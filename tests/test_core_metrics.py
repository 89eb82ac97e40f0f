"""Core metrics against analytic signals, and the plant reset policies."""

import math

import pytest
import torch

from marl_viv.config import load_config
from marl_viv.envs import TandemCore
from marl_viv.envs.core import spectral_diagnostics, wrap_deg


@pytest.mark.parametrize("lag_deg", [30.0, 90.0, 180.0, 270.0])
def test_dominant_frequency_and_phase_of_known_sines(lag_deg):
    dt, n = 0.1, 256
    t = torch.arange(n, dtype=torch.float64) * dt
    f = 100.0 / (n * dt) * 0.2 * 2.905            # ~2.27 Hz, not on an FFT bin
    up = 460 * torch.sin(2 * math.pi * f * t)
    down = 300 * torch.sin(2 * math.pi * f * t - math.radians(lag_deg)) + 20.0   # a mean offset too
    rpm = torch.stack((up, down), -1)[None]
    freq, phase = spectral_diagnostics(rpm, torch.ones(1, n, dtype=torch.float64), dt)
    assert freq[0].tolist() == pytest.approx([f, f], abs=1.0 / (n * dt))   # within one FFT bin
    assert float(phase[0]) == pytest.approx(lag_deg, abs=3.0)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_phase_is_wrapped_into_0_360(dtype):
    """A lag of a hair below 0 (two motors in phase, the 5 Hz bang-bang both agents often find) is reported as 0,
    not 360: remainder(-tiny, 360) rounds to 360 in float64, and -1e-6 degrees does in the cast to float32."""
    lag = torch.tensor([-1e-20, -1e-6, -90.0, 0.0, 359.5, 720.0, 45.0], dtype=torch.float64)
    assert float(torch.remainder(lag[0], 360.0)) == 360.0            # the rounding this guards against
    out = wrap_deg(lag, dtype)
    assert out.dtype == dtype and bool(((out >= 0) & (out < 360)).all())
    assert out.tolist() == pytest.approx([0.0, 0.0 if dtype == torch.float32 else 360 - 1e-6, 270.0, 0.0, 359.5,
                                          0.0, 45.0], abs=1e-9)


def test_episode_metrics_of_an_uncontrolled_episode():
    cfg = load_config(overrides=["env.num_envs=2", "env.episode_steps=256"])
    core = TandemCore(cfg)
    core.reset(seed=0)
    for _ in range(256):
        res = core.step(torch.zeros(2, 2))
    ep = res.episode
    assert ep["env_ids"].tolist() == [0, 1] and ep["length"].tolist() == [256, 256]
    assert float(ep["delta"][:, 0].abs().max()) < 0.05      # uncontrolled upstream: Delta ~ 0
    assert float(ep["saturated"].abs().max()) == 0.0 and float(ep["mean_rpm"].abs().max()) == 0.0
    assert bool(res.truncated.all()) and not bool(res.terminated.any())


def test_full_command_counts_as_saturated_and_spins_the_motors():
    cfg = load_config(overrides=["env.num_envs=1", "env.episode_steps=50"])
    core = TandemCore(cfg)
    core.reset(seed=0)
    for _ in range(50):
        res = core.step(torch.tensor([[1.0, -1.0]]))
    assert res.episode["saturated"][0].tolist() == [1.0, 1.0]
    assert res.episode["mean_rpm"][0, 0] > 500 and res.episode["mean_rpm"][0, 1] < -300


@pytest.mark.parametrize("penalty", [True, False])
def test_safety_abort_terminates_and_costs_the_rest_of_the_episode(penalty):
    cfg = load_config(overrides=["env.num_envs=1", "env.safety_limit=0.3", f"reward.abort_penalty={penalty}"])
    core = TandemCore(cfg)
    core.reset(seed=0)
    term = False
    for _ in range(30):
        res = core.step(torch.zeros(1, 2))
        if bool(res.terminated[0]):
            term = True
            length = int(res.episode["length"][0])
            assert not bool(res.truncated[0]) and length < 256
            window_cost = float(core.reward()[0])                     # -w . RMS over the window, unpenalised
            expected = window_cost - (0.5 + 0.5) * 0.3 * (256 - length) if penalty else window_cost
            assert float(res.reward[0]) == pytest.approx(expected, rel=1e-5)
            # aborting is then never cheaper than running the episode out at the limit
            if penalty:
                assert float(res.episode["reward"][0]) < -(0.5 + 0.5) * 0.3 / 2 * (256 - length)
            break
    assert term


def test_command_rate_penalty_is_the_squared_change_of_the_clipped_commands():
    """reward.w_rate charges w_rate * sum_i (a_i,t - a_i,t-1)^2 on the clipped commands, on top of the RMS terms;
    the first step's previous command is the reset's 0, and an underactuated task counts the upstream motor only."""
    base = ["env.num_envs=2", "env.safety_limit=10"]
    plain, rated = (TandemCore(load_config(overrides=base + [f"reward.w_rate={w}"])) for w in (0.0, 0.25))
    seq = [torch.tensor([[0.5, -0.5], [0.0, 0.0]]), torch.tensor([[1.7, 0.5], [0.0, 1.0]]),
           torch.tensor([[1.0, 0.5], [-1.0, 1.0]])]
    prev = torch.zeros(2, 2)
    plain.reset(seed=4)
    rated.reset(seed=4)
    for a in seq:
        r0, r1 = plain.step(a).reward, rated.step(a).reward
        clipped = a.clamp(-1.0, 1.0)
        expected = r0 - 0.25 * (clipped - prev).pow(2).sum(1)
        assert torch.allclose(r1, expected, rtol=0, atol=1e-6), (r1, expected)
        prev = clipped
    # [0.5 -> 1.7 (clipped 1.0)] costs 0.25 * (0.5^2 + 1^2) in env 0 at step 2: the clip is applied first
    under = ["env.num_envs=1", "env.actuation=underactuated", "env.safety_limit=10"]
    u0, u1 = (TandemCore(load_config(overrides=under + [f"reward.w_rate={w}"])) for w in (0.0, 1.0))
    u0.reset(seed=1)
    u1.reset(seed=1)
    for a in (0.4, -0.6):
        d = float(u0.step(torch.tensor([[a]])).reward[0] - u1.step(torch.tensor([[a]])).reward[0])
    assert d == pytest.approx(1.0, abs=1e-6)          # (-0.6 - 0.4)^2


def test_abort_penalty_covers_the_largest_command_rate_cost():
    """With a rate penalty the abort still charges every step left at its worst: the limit and (2)^2 per motor."""
    cfg = load_config(overrides=["env.num_envs=1", "env.safety_limit=0.3", "reward.w_rate=0.1"])
    core = TandemCore(cfg)
    core.reset(seed=0)
    for _ in range(30):
        res = core.step(torch.zeros(1, 2))
        if bool(res.terminated[0]):
            length = int(res.episode["length"][0])
            expected = float(core.reward()[0]) - ((0.5 + 0.5) * 0.3 + 4.0 * 2 * 0.1) * (256 - length)
            assert float(res.reward[0]) == pytest.approx(expected, rel=1e-5)
            return
    raise AssertionError("the plant never crossed the 0.3 D limit in 30 steps")


def _episode_start(policy, steps=30):
    cfg = load_config(overrides=["env.num_envs=2", f"env.episode_steps={steps}", f"env.reset_plant={policy}",
                                 "env.randomised_pool=8"])
    core = TandemCore(cfg)
    core.reset(seed=3)
    for _ in range(steps):
        res = core.step(torch.ones(2, 2))        # spin the motors up: a state no uncontrolled reset can give
    core.reset_envs(res.truncated)
    return core


def test_reset_policy_never_runs_on():
    core = _episode_start("never")
    assert float(core.plant.rpm.abs().min()) > 300     # motors still spinning: the plant was not touched


def test_reset_policy_uncontrolled_restarts_developed_state():
    core = _episode_start("uncontrolled")
    assert float(core.plant.rpm.abs().max()) == 0.0
    assert float(core.plant.true_y_over_d.abs().max()) > 0.2   # vibrating, not at rest


def test_reset_policy_randomised_draws_parameters():
    core = _episode_start("randomised")
    fn = core.plant.params("fn_up_hz")
    lo, hi = core.cfg.env.randomise.fn_up_hz
    assert float((fn - 1.35).abs().max()) > 0 and 1.35 * lo - 1e-6 <= float(fn.min()) <= float(fn.max()) <= \
        1.35 * hi + 1e-6
    assert float(core.plant.rpm.abs().max()) == 0.0
