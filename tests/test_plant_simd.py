"""The hand-written AVX-512 control-step kernel (plant.simd) against the compiled graphs of dynamics.py.

The physics tests (calibration, open-loop behaviours, free decay, stability, batched == single) already run on the
kernel wherever it applies (plant.kernel=auto); these check it step by step against the other path, on the cases
the kernel treats specially: a batch that is not a multiple of 16, envs with different wake delays in one vector,
and lanes whose shedding exponent is not the spec's 4.
"""

import pytest
import torch

from marl_viv.config import PlantCfg
from marl_viv.errors import ConfigError
from marl_viv.plant import SurrogatePlant, simd

needs_avx512 = pytest.mark.skipif(not simd.available(torch.device("cpu"), torch.float32),
                                  reason="the kernel needs a CPU with AVX-512")


def _pair(n, per_env=None):
    fast = SurrogatePlant(PlantCfg(kernel="simd"), num_envs=n, per_env=per_env, seed=5)
    ref = SurrogatePlant(PlantCfg(kernel="package"), num_envs=n, per_env=per_env, seed=5)
    assert fast._simd is not None and ref._simd is None
    return fast, ref


def _sync(dst, src):
    dst.load_state_dict(src.state_dict())


@needs_avx512
@pytest.mark.parametrize("case", ["uniform", "mixed"])
def test_kernel_step_matches_compiled_graphs_from_the_same_state(case):
    """30 control steps along a trajectory with random bang-bang actions: from the same state each time, one
    step of the kernel equals one step of the compiled graphs to float32 rounding (state and delay line)."""
    n = 37                                                    # two full vectors and a tail of 5
    per_env = None
    if case == "mixed":                                       # per-env delays, and some lanes with p != 4
        per_env = {"u_reduced": torch.linspace(5.0, 9.0, n),
                   "shedding_p": torch.where(torch.arange(n) % 3 == 0, 3.0, 4.0)}
    fast, ref = _pair(n, per_env)
    if case == "mixed":
        assert len(set(ref._k.tolist())) > 1 and bool((ref.params("shedding_p") != 4.0).any())
    g = torch.Generator().manual_seed(0)
    for _ in range(30):
        a = torch.sign(torch.rand(n, 2, generator=g) - 0.5)
        _sync(fast, ref)
        f, r = fast.step(a), ref.step(a)
        scale = ref.x.abs().amax(1, keepdim=True) + 1e-3
        assert float(((fast.x - ref.x).abs() / scale).max()) < 2e-5
        buf_scale = ref.buf.abs().amax((1, 2), keepdim=True) + 1e-3
        assert float(((fast.buf - ref.buf).abs() / buf_scale).max()) < 2e-5
        assert fast.head == ref.head
        torch.testing.assert_close(f.rpm, r.rpm, atol=1.0, rtol=0)  # quantised to 1 rpm


@needs_avx512
def test_kernel_trajectory_stays_with_the_compiled_graphs_over_100_s():
    """1000 free-running steps (no re-sync) at U = 7 inline and staggered: the same amplitudes within 0.5 %."""
    fast, ref = _pair(2, {"offset_over_d": [0.0, 1.0]})
    _sync(fast, ref)
    z = torch.zeros(2, 2)
    yf = torch.stack([fast.step(z).y_over_d for _ in range(1000)])
    yr = torch.stack([ref.step(z).y_over_d for _ in range(1000)])
    rf, rr = yf.pow(2).mean(0).sqrt(), yr.pow(2).mean(0).sqrt()
    assert float(((rf - rr).abs() / rr).max()) < 5e-3


def test_simd_kernel_where_it_does_not_apply_is_a_clear_error():
    with pytest.raises(ConfigError, match=r"plant.kernel='simd' needs float32.*Allowed: auto.*package"):
        SurrogatePlant(PlantCfg(kernel="simd", dtype="float64"), num_envs=2)
    with pytest.raises(ConfigError, match=r"plant.kernel='simd' with plant.compile=false"):
        SurrogatePlant(PlantCfg(kernel="simd", compile=False), num_envs=2)
    p = SurrogatePlant(PlantCfg(kernel="auto", dtype="float64", compile=False), num_envs=2)
    assert p._simd is None                                    # auto: not for float64


@needs_avx512
def test_kernel_flushes_denormals_and_restores_the_callers_float_mode():
    """A motor whose command drops to zero decays toward 0 through denormal floats (which made a control step ~4x
    slower): the kernel flushes them to zero while it runs. The compiled graphs reach denormals on this
    trajectory (so the case is exercised), the kernel never, and the caller's float mode is unchanged after."""
    tiny = torch.finfo(torch.float32).tiny
    found = {}
    for kernel in ("simd", "package"):
        plant = SurrogatePlant(PlantCfg(kernel=kernel), num_envs=16, seed=5)
        plant.reset()
        for _ in range(5):
            plant.step(torch.tensor([[1.0, -1.0]]).repeat(16, 1))
        count = 0
        for _ in range(120):
            plant.step(torch.zeros(16, 2))
            count += int(((plant.x != 0) & (plant.x.abs() < tiny)).sum())
        found[kernel] = count
        assert torch.isfinite(plant.x).all()
    assert found["package"] > 0 and found["simd"] == 0, found
    assert float(torch.tensor([1e-39]) * 1.0) > 0.0        # denormals still exist outside the kernel
