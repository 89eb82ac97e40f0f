"""The surrogate held to the paper (docs/model.md, Calibration) and to its design's behaviour table (docs/model.md).

Uncontrolled: quasi-static up-sweep U = 4..12. Still water: free decay gives back f_n and zeta. Open loop at U = 7:
the control behaviours Q1-Q4, Q7, Q8 with the tolerances of docs/model.md.
"""

import math

import pytest
import torch

from marl_viv.sysid.calibrate import sweep
from marl_viv.config import PlantCfg
from marl_viv.plant import SurrogatePlant
from marl_viv.plant.openloop import Forcing, run_open_loop

LEVELS = [4.0 + 0.5 * i for i in range(17)]


@pytest.fixture(scope="module")
def response(plant_cfg):
    """A/D (levels, [inline, staggered], [up, down]) of the experiment's protocol (80 s per level, last 25 s)."""
    return sweep(plant_cfg, LEVELS)["amplitude"]


def at(u):
    return LEVELS.index(u)


def test_inline_amplitudes_at_u7(response):
    up, down = response[at(7.0), 0]
    assert abs(float(up) - 0.60) <= 0.06, float(up)      # paper: ~0.60
    assert abs(float(down) - 0.70) <= 0.07, float(down)  # paper: ~0.70


def test_upstream_peak(response):
    up = response[:, 0, 0]
    i = int(up.argmax())
    assert 5.0 <= LEVELS[i] <= 6.5, LEVELS[i]            # paper: peak near U = 5.5
    assert abs(float(up[i]) - 0.65) <= 0.07, float(up[i])
    assert float(up[at(4.0)]) < float(up[i]) - 0.2        # sharp rise from lock-in onset near U = 4


def test_downstream_exceeds_upstream_inline(response):
    """The WIV signature: downstream >= upstream - 0.02 over 5.5 <= U <= 12, and above it for U >= 6.5."""
    for u in LEVELS:
        up, down = (float(v) for v in response[at(u), 0])
        if u >= 5.5:
            assert down >= up - 0.02, (u, up, down)
        if u >= 6.5:
            assert down > up, (u, up, down)


def test_staggered_against_inline_at_u7(response):
    inline, stag = response[at(7.0), 0], response[at(7.0), 1]
    assert float(stag[1]) < float(inline[1])              # the offset weakens the wake forcing
    assert abs(float(stag[0]) - float(inline[0])) <= 0.05  # upstream unchanged


def test_free_decay_gives_back_fn_and_zeta():
    """Still water: f_n by zero crossings within 1 %, zeta by the logarithmic decrement within 20 %."""
    cfg = PlantCfg(flow_on=False, sensor_noise_std=0.0, sensor_quant=0.0, warmup_s=0.0, bank_snapshots=1,
                   bank_extra_s=0.1)
    plant = SurrogatePlant(cfg, num_envs=1)
    plant.reset(mode="initial")
    plant.x[0] = 0.5      # release both cylinders from Y/D = 0.5
    plant.x[4] = 0.5
    ys = []
    for _ in range(600):  # 60 s, sampled at 10 Hz
        plant.step(torch.zeros(1, 2))
        ys.append(plant.true_y_over_d[0].double().clone())
    y = torch.stack(ys)
    t = torch.arange(1, 601, dtype=torch.float64) * 0.1
    for j, (fn, zeta) in enumerate(((1.35, 0.001), (1.31, 0.0025))):
        s = y[:, j]
        idx = ((s[:-1] < 0) & (s[1:] >= 0)).nonzero().flatten()
        tc = t[idx] - s[idx] * (t[idx + 1] - t[idx]) / (s[idx + 1] - s[idx])   # interpolated upward crossings
        f = (len(tc) - 1) / float(tc[-1] - tc[0])
        assert abs(f - fn) / fn < 0.01, (j, f)
        cycles = len(tc) - 1
        # amplitude at the crossings' quarter period later is ~ the envelope: use RMS over first / last 10 s
        a0, a1 = s[:100].pow(2).mean().sqrt(), s[-100:].pow(2).mean().sqrt()
        decrement = math.log(float(a0 / a1)) / (f * 50.0)            # per cycle, 50 s between window centres
        z = decrement / (2 * math.pi)
        assert abs(z - zeta) / zeta < 0.2, (j, z, cycles)


@pytest.fixture(scope="module")
def open_loop(plant_cfg):
    F = Forcing
    table = {
        "Q1": F(amp_u=1, f_u=2.27, amp_d=1, f_d=2.27, lag_d_deg=90),
        "Q1b": F(amp_u=1, f_u=2.27, amp_d=1, f_d=2.27, lag_d_deg=270),
        "Q2": F(amp_u=1, f_u=2.0),
        "Q3": F(amp_u=1, f_u=0.7),
        "Q4": F(bias_u=1.0),
        "Q7a": F(offset_over_d=1, amp_u=1, f_u=0.35),
        "Q7b": F(offset_over_d=1, amp_u=1, f_u=0.7),
        "Q7c": F(offset_over_d=1, amp_u=1, f_u=2.0),
        "Q8-": F(offset_over_d=1, bias_u=-0.6),
        "Q8+": F(offset_over_d=1, bias_u=0.6),
        "base": F(),
    }
    res = run_open_loop(plant_cfg, list(table.values()))
    return {k: res["delta"][i] for i, k in enumerate(table)}


def test_q1_phase_locked_both_motors_suppress_both(open_loop):
    assert float(open_loop["Q1"][0]) > 0.85 and float(open_loop["Q1"][1]) > 0.85


def test_q1b_wrong_phase_makes_downstream_worse(open_loop):
    assert float(open_loop["Q1b"][1]) < 0.0


def test_q2_upstream_only_high_frequency(open_loop):
    assert float(open_loop["Q2"][0]) > 0.85 and float(open_loop["Q2"][1]) < 0.10


def test_q3_upstream_only_low_frequency(open_loop):
    assert float(open_loop["Q3"][0]) > 0.60 and float(open_loop["Q3"][1]) > 0.80


def test_q4_steady_rotation_does_not_suppress(open_loop):
    assert float(open_loop["Q4"][0]) < 0.20 and float(open_loop["Q4"][1]) < 0.20


def test_q7_staggered_upstream_sines_fail_downstream(open_loop):
    for k in ("Q7a", "Q7b", "Q7c"):
        assert float(open_loop[k][1]) < 0.10, k


def test_q8_staggered_bias_is_sign_selective(open_loop):
    assert float(open_loop["Q8-"][1]) > 0.5 and float(open_loop["Q8+"][1]) < 0.0


def test_uncontrolled_control_is_no_control(open_loop):
    """The zero-forcing row must give Delta ~ 0: controlled and baseline RMS share one definition."""
    assert float(open_loop["base"].abs().max()) < 0.1
