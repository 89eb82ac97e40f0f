"""Numerics of the surrogate: stability under bang-bang, reproducibility, batch == single, precision, API errors."""

import pytest
import torch

from marl_viv.config import PlantCfg
from marl_viv.errors import ActionError, ConfigError
from marl_viv.plant import SurrogatePlant
from marl_viv.plant import rng


def test_random_bang_bang_stays_finite_and_bounded(plant_cfg):
    """Spec: plain RK4 gave NaN under random bang-bang at U = 12; the split scheme must not (300 s)."""
    u = torch.arange(4.0, 12.01, 0.5)
    n = len(u)
    plant = SurrogatePlant(plant_cfg, num_envs=2 * n, per_env={"u_reduced": torch.cat((u, u)),
                                                              "offset_over_d": [0.0] * n + [1.0] * n})
    plant.reset(mode="initial")
    g = torch.Generator().manual_seed(0)
    worst = torch.zeros(2 * n)
    for _ in range(3000):
        a = torch.randint(0, 2, (2 * n, 2), generator=g).float() * 2 - 1
        plant.step(a)
        worst = torch.maximum(worst, plant.state.abs().max(1).values)
    assert torch.isfinite(plant.state).all()
    y_max = plant.true_y_over_d.abs().max()
    assert float(y_max) < 2.5
    q_max = plant.state[:, [2, 6]].abs().max()
    assert float(q_max) < 20.0            # the guard is not what keeps it bounded


def _trajectory(plant, steps, seed=0):
    g = torch.Generator().manual_seed(seed)
    ys = []
    for _ in range(steps):
        a = torch.rand(plant.num_envs, 2, generator=g) * 2 - 1
        ys.append(plant.step(a.to(plant.dtype)).y_over_d.clone())
    return torch.stack(ys)


def test_same_seed_is_bit_identical_and_other_seed_differs(plant_cfg):
    runs = []
    for seed in (5, 5, 6):
        p = SurrogatePlant(plant_cfg, num_envs=3)
        p.reset(seed=seed)
        runs.append(_trajectory(p, 50))
    assert torch.equal(runs[0], runs[1])
    assert not torch.equal(runs[0], runs[2])


def test_env_k_of_a_batch_equals_a_batch_of_one(plant_cfg):
    """Env k seeded seed + k, with its own parameters, equals a single-env plant with those values."""
    u = [6.0, 7.0, 8.0]
    batch = SurrogatePlant(plant_cfg, num_envs=3, per_env={"u_reduced": u})
    batch.reset(seed=10)
    g = torch.Generator().manual_seed(1)
    actions = torch.rand(40, 3, 2, generator=g) * 2 - 1
    yb = torch.stack([batch.step(a).y_over_d.clone() for a in actions])
    for k in (0, 2):
        single = SurrogatePlant(plant_cfg, num_envs=1, per_env={"u_reduced": [u[k]]})
        single.reset(seed=10 + k)
        ys = torch.stack([single.step(a[k:k + 1]).y_over_d.clone() for a in actions])
        torch.testing.assert_close(ys[:, 0], yb[:, k], rtol=0, atol=1e-6)


def test_float32_compiled_matches_float64_eager_within_1_percent():
    """The fast path (float32, torch.compile) against the spec's dt = 5 ms integration in float64, eager."""
    fast = SurrogatePlant(PlantCfg(warmup_s=60.0), num_envs=2, per_env={"offset_over_d": [0.0, 1.0]})
    ref = SurrogatePlant(PlantCfg(warmup_s=60.0, dtype="float64", compile=False), num_envs=2,
                         per_env={"offset_over_d": [0.0, 1.0]})
    outs = []
    for p in (fast, ref):
        p.reset(mode="initial")
        ys = []
        for k in range(300):
            a = torch.full((2, 2), 0.8 if (k // 3) % 2 else -0.8, dtype=p.dtype)
            p.step(a)
            ys.append(p.true_y_over_d.double().clone())
        outs.append(torch.stack(ys))
    rms_fast, rms_ref = (o[-150:].pow(2).mean(0).sqrt() for o in outs)
    assert torch.allclose(rms_fast, rms_ref, rtol=0.01)
    assert float((outs[0] - outs[1]).abs().max()) < 0.01 * float(outs[1].abs().max()) * 5


def test_action_errors_and_clipping(plant_cfg):
    p = SurrogatePlant(plant_cfg, num_envs=2)
    with pytest.raises(ActionError, match=r"shape \(2, 1\), expected \(2, 2\)"):
        p.step(torch.zeros(2, 1))
    with pytest.raises(ActionError, match="NaN"):
        p.step(torch.tensor([[0.0, float("nan")], [0.0, 0.0]]))
    p.step(torch.tensor([[1.5, 0.0], [-3.0, 0.2]]))
    assert p.clip_count.tolist() == [[1, 0], [1, 0]]


def test_per_env_parameter_validation(plant_cfg):
    with pytest.raises(ConfigError, match="plant.zeta_up"):
        SurrogatePlant(plant_cfg, num_envs=2, per_env={"zeta_up": [0.001, 5.0]})
    with pytest.raises(ConfigError, match="not a per-env plant parameter"):
        SurrogatePlant(plant_cfg, num_envs=2, per_env={"u_reducd": [7.0, 7.0]})


def test_rng_streams_are_uniform_and_independent():
    seeds = torch.arange(20000, dtype=torch.int64)
    u = rng.uniform(seeds, torch.zeros_like(seeds), 0)
    assert abs(float(u.mean()) - 0.5) < 0.01 and 0 < float(u.min()) and float(u.max()) < 1
    v = rng.uniform(seeds, torch.zeros_like(seeds), 1)
    assert abs(float(torch.corrcoef(torch.stack((u, v)))[0, 1])) < 0.03
    z = rng.normal(seeds, torch.ones_like(seeds), 0)
    assert abs(float(z.std()) - 1.0) < 0.03
