"""The surrogate's equations of motion, as pure batched tensor functions (docs/model.md).

plant/simd.py mirrors these equations line for line in C++ (the default CPU path) and tests/test_plant_simd.py
compares the two step by step: an edit here needs the same edit there. Everything is a function of packed tensors,
so one control step (20 Strang-split RK4 substeps) compiles into a few fused kernels (ahead of time, plant.aot):

- state ``x``: Shape (15, num_envs), rows y_u, dy_u, q_u, dq_u, y_d, dy_d, q_d, dq_d, Om_u, Om_d, at_u, at_d, z,
  E, m_w (``at``: the lagged circulation spin ratio); the plant exposes ``(num_envs, 15)`` views;
- delayed upstream rows ``d``: Shape (5, num_envs): q_u, y_u, at_u, c_u, sigma_u at t - tau (the delay line);
- commands ``cmd``: Shape (2, num_envs): target motor speeds a_i Omega_max,i [rad/s], held over the step;
- parameters ``p``: Shape (NUM_PARAMS, num_envs), rows named in :data:`PARAM_ROWS` (see :func:`derive`).
"""

from __future__ import annotations

import collections
import math
from typing import Sequence

import torch

NUM_STATE = 15
NUM_DELAYED = 5

# Physical PlantCfg fields that may vary per env (the order is the packing order).
PHYSICAL_FIELDS = (
    "u_reduced", "spacing_over_d", "offset_over_d", "fn_up_hz", "fn_down_hz", "zeta_up", "zeta_down", "mass_ratio",
    "added_mass_coeff", "strouhal", "vdp_eps", "coupling_a", "lift_cl0", "lambda_u_peak", "lambda_w_lo",
    "lambda_w_hi", "stall_gamma_up", "stall_gamma_down", "lift_cl0_down", "motor_tau_s", "motor_max_rpm_up",
    "motor_max_rpm_down", "motor_deadband", "circulation_lag_n", "magnus_k", "magnus_alpha_sat",
    "shedding_alpha_crit", "shedding_p", "rotation_forcing_cr", "wake_deflection_k", "convection_cv",
    "centreline_cy", "wake_halfwidth_bg", "street_forcing_kappa", "deficit_k", "wake_stiffness_ck",
    "stiffness_width_bw", "stiffness_lag_n", "gate_lag_n", "cancellation_beta", "alpha_ref", "gate_max",
    "exposure_lag_s", "q_max", "sensor_noise_std", "sensor_quant", "rpm_quant", "flow_on",
)
DERIVED_FIELDS = (
    "ud",          # U_inf / D = U f_ref [1/s]
    "om_f",        # Omega_f = 2 pi St U_inf/D [rad/s]
    "w_u2", "w_d2",  # omega_i^2 [1/s^2]
    "mu",          # (m* + C_A) pi / 4
    "force_p",     # P = (U_inf/D)^2 / (2 mu) * flow [D/s^2 per unit lift coefficient]
    "damp_u",      # 2 zeta_u omega_u + gamma_u Omega_f / mu * flow [1/s]
    "damp_d0",     # 2 zeta_d omega_d [1/s] (the downstream stall term depends on the state)
    "lam_u",       # lambda(U)
    "inv_2ud",     # 1 / (2 U_inf/D) [s]: alpha = Omega / (2 U_inf/D)
    "inv_tau_g", "inv_tau_e", "inv_tau_s",  # circulation, gate, stiffness lags [1/s]
    "om_max_u", "om_max_d",  # Omega_max [rad/s]
    "delay_s",     # tau = L / (c_v U_inf/D) [s]
)
PARAM_ROWS = {name: i for i, name in enumerate(PHYSICAL_FIELDS + DERIVED_FIELDS)}
NUM_PARAMS = len(PARAM_ROWS)
RPM_TO_RAD_S = 2.0 * math.pi / 60.0


_RowsTuple = collections.namedtuple("_RowsTuple", PHYSICAL_FIELDS + DERIVED_FIELDS)


def _Rows(p: torch.Tensor) -> _RowsTuple:
    """Named rows of the packed parameter tensor, each Shape (N,) (a namedtuple: compile-friendly)."""
    return _RowsTuple(*p.unbind(0))


def lift_factor(u: torch.Tensor, u_peak: torch.Tensor, w_lo: torch.Tensor, w_hi: torch.Tensor) -> torch.Tensor:
    """lambda(U) = exp(-[ln(U/U_p)/w]^2), w = w_lo below U_p, w_hi above (spec). Elementwise."""
    w = torch.where(u < u_peak, w_lo, w_hi)
    return torch.exp(-torch.square(torch.log(torch.clamp(u, min=1e-6) / u_peak) / w))


def derive(p: torch.Tensor) -> torch.Tensor:
    """Fill the derived rows of a packed parameter tensor from its physical rows. Shape (NUM_PARAMS, N), in place."""
    r = _Rows(p)
    flow = r.flow_on
    ud = r.u_reduced * r.fn_up_hz
    om_f = 2.0 * math.pi * r.strouhal * ud
    mu = (r.mass_ratio + r.added_mass_coeff) * math.pi / 4.0
    w_u = 2.0 * math.pi * r.fn_up_hz
    vals = {
        "ud": ud, "om_f": om_f, "w_u2": w_u ** 2, "w_d2": (2.0 * math.pi * r.fn_down_hz) ** 2, "mu": mu,
        "force_p": ud ** 2 / (2.0 * mu) * flow,
        "damp_u": 2.0 * r.zeta_up * w_u + r.stall_gamma_up * om_f / mu * flow,
        "damp_d0": 4.0 * math.pi * r.zeta_down * r.fn_down_hz,
        "lam_u": lift_factor(r.u_reduced, r.lambda_u_peak, r.lambda_w_lo, r.lambda_w_hi),
        "inv_2ud": 1.0 / (2.0 * ud), "inv_tau_g": ud / r.circulation_lag_n, "inv_tau_e": ud / r.gate_lag_n,
        "inv_tau_s": ud / r.stiffness_lag_n, "om_max_u": r.motor_max_rpm_up * RPM_TO_RAD_S,
        "om_max_d": r.motor_max_rpm_down * RPM_TO_RAD_S, "delay_s": r.spacing_over_d / (r.convection_cv * ud),
    }
    for name, v in vals.items():
        p[PARAM_ROWS[name]] = v
    return p


def _shedding(at: torch.Tensor, r: _Rows) -> torch.Tensor:
    """Intrinsic shedding strength s = clip(1 - |at/alpha_c|^p, -1, 1) (spec)."""
    return torch.clamp(1.0 - torch.pow(torch.abs(at / r.shedding_alpha_crit), r.shedding_p), -1.0, 1.0)


def _exposure(m_w: torch.Tensor, r: _Rows) -> torch.Tensor:
    """Slow exposure G_m = exp(-((m_w - h)/b_G)^2) (spec)."""
    return torch.exp(-torch.square((m_w - r.offset_over_d) / r.wake_halfwidth_bg))


def rhs(x: Sequence[torch.Tensor], d: Sequence[torch.Tensor], cmd: Sequence[torch.Tensor],
        r: _RowsTuple) -> tuple[torch.Tensor, ...]:
    """Time derivative of the state without the van der Pol damping terms (they are split off, spec).

    Args:
        x: the 15 state rows, each Shape (N,).
        d: the 5 delayed upstream rows (q_u, y_u, at_u, c_u, sigma_u) at t - tau, each Shape (N,).
        cmd: target motor speeds [rad/s] (upstream, downstream), each Shape (N,).
        r: named parameter rows, each Shape (N,).

    Returns:
        dx/dt: 15 rows, each Shape (N,). Tuples, not stacked tensors: inductor then fuses a whole substep into one
        loop instead of copying stacks between stages.
    """
    yu, vu, qu, wu, yd, vd, qd, wd, om_u, om_d, at_u, at_d, z, e, m_w = x
    qu_l, yu_l, atu_l, cu_l, su_l = d
    # -- actuators (): first-order motors; alpha = Omega / (2 U_inf/D)
    dom_u = (cmd[0] - om_u) / r.motor_tau_s
    dom_d = (cmd[1] - om_d) / r.motor_tau_s
    alpha_d = om_d * r.inv_2ud
    dat_u = (om_u * r.inv_2ud - at_u) * r.inv_tau_g          # circulation lag
    dat_d = (alpha_d - at_d) * r.inv_tau_g
    cm_u = r.magnus_k * r.magnus_alpha_sat * torch.tanh(at_u / r.magnus_alpha_sat)   # quasi-steady Magnus lift
    cm_d = r.magnus_k * r.magnus_alpha_sat * torch.tanh(at_d / r.magnus_alpha_sat)
    rot_u = r.rotation_forcing_cr * r.ud * dom_u * r.inv_2ud   # c_r U_inf/D dalpha/dt
    rot_d = r.rotation_forcing_cr * r.ud * dom_d * r.inv_2ud
    # -- upstream cylinder (): Facchinetti structure + wake with acceleration coupling
    acc_u = -r.damp_u * vu - r.w_u2 * yu + r.force_p * (0.5 * r.lift_cl0 * r.lam_u * qu + cm_u)
    dwu = -torch.square(r.om_f) * qu + r.coupling_a * (acc_u + rot_u)
    # -- downstream station (): delayed, deflected upstream wake
    delta_w = -r.wake_deflection_k * atu_l
    gap = yd - (r.centreline_cy * yu_l + delta_w - r.offset_over_d)      # Delta = y_d - y_c
    g_prox = torch.exp(-torch.square(gap / r.wake_halfwidth_bg))
    dm_w = (delta_w - m_w) / r.exposure_lag_s
    g_m = _exposure(m_w, r)
    u_def = 1.0 - r.deficit_k * g_m
    om_fd = r.om_f * u_def
    p_d = r.force_p * torch.square(u_def)
    chi = 1.0 - (1.0 - r.lift_cl0_down) * g_m
    # vortex-street gate: coherent vortices that reach the body; downstream rotation can cancel them
    street = (g_prox * torch.sqrt(torch.clamp(su_l, min=0.0)) * cu_l
              + r.cancellation_beta * (alpha_d - at_d) / r.alpha_ref)
    de = (2.0 * torch.square(street) - e) * r.inv_tau_e
    gate = torch.minimum(e, r.gate_max)
    # lagged wake stiffness (WIV, Paidoussis & Price 1988): C_W = -C_K g z exp(-(z/b_W)^2)
    dz = (gap - z) * r.inv_tau_s
    c_w = -r.wake_stiffness_ck * gate * z * torch.exp(-torch.square(z / r.stiffness_width_bw))
    lam_d = lift_factor(u_def * r.u_reduced, r.lambda_u_peak, r.lambda_w_lo, r.lambda_w_hi)
    damp_d = r.damp_d0 + r.stall_gamma_down * om_fd / r.mu * r.flow_on
    acc_d = -damp_d * vd - r.w_d2 * yd + p_d * (0.5 * r.lift_cl0 * chi * lam_d * qd + cm_d + c_w)
    dwd = (-torch.square(om_fd) * qd + r.coupling_a * (acc_d + rot_d)
           + r.street_forcing_kappa * torch.square(om_fd) * g_prox * qu_l)
    return (vu, acc_u, wu, dwu, vd, acc_d, wd, dwd, dom_u, dom_d, dat_u, dat_d, dz, de, dm_w)


def _vdp_factors(x: Sequence[torch.Tensor], r: _RowsTuple, half_dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Factors of the exact van der Pol damping sub-flow over dt/2, exp(-eps Om (q^2 - s) dt/2) (spec).

    During the sub-flow only dq changes, so its coefficient is constant: the second half-step of one substep
    and the first half-step of the next use the same factor, computed once per substep boundary.
    """
    om_fd = r.om_f * (1.0 - r.deficit_k * _exposure(x[14], r))
    f_u = torch.exp(-r.vdp_eps * r.om_f * (torch.square(x[2]) - _shedding(x[10], r)) * half_dt)
    f_d = torch.exp(-r.vdp_eps * om_fd * (torch.square(x[6]) - _shedding(x[11], r)) * half_dt)
    return f_u, f_d


def _damp(x: list[torch.Tensor], f: tuple[torch.Tensor, torch.Tensor]) -> list[torch.Tensor]:
    """Apply half-step damping factors to dq_u, dq_d."""
    x = list(x)
    x[3] = x[3] * f[0]
    x[7] = x[7] * f[1]
    return x


def delayed_row(x: Sequence[torch.Tensor], r: _RowsTuple) -> tuple[torch.Tensor, ...]:
    """The upstream quantities the delay line carries: q_u, y_u, at_u, c_u (wake phase cosine), sigma_u.

    Args: x: the 15 state rows (a (15, N) tensor also works). Returns: 5 rows, each Shape (N,).
    """
    qu, wu = x[2], x[3]
    c_u = qu / torch.sqrt(torch.square(qu) + torch.square(wu / r.om_f) + 1e-6)
    sigma_u = torch.clamp(_shedding(x[10], r), 0.0, 1.0)
    return (qu, x[0], x[10], c_u, sigma_u)


def substeps_chunk(x: torch.Tensor, rows: torch.Tensor, cmd: torch.Tensor, p: torch.Tensor, n: int,
                   dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Advance ``n`` Strang-split RK4 substeps of ``dt`` seconds (spec); the unit that is compiled and fused.

    Delayed inputs are piecewise linear in time: the RK4 stages at t, t+dt/2, t+dt read rows j, (j + j+1)/2, j+1.

    Args:
        x: state at the first substep. Shape (15, N).
        rows: delayed rows for the substep instants t_j - tau, j = 0..n. Shape (5, n + 1, N).
        cmd: target motor speeds [rad/s], zero-order held. Shape (2, N).
        p: packed parameters. Shape (NUM_PARAMS, N).
        n: number of substeps (a Python int: it is unrolled).
        dt: substep [s].

    Returns:
        (state after n substeps (15, N), new delay-line rows for t_1..t_n (5, n, N)).
    """
    r = _Rows(p)
    xs = list(x.unbind(0))
    rs = [rows[:, j].unbind(0) for j in range(n + 1)]
    cm = cmd.unbind(0)
    out = []
    fac = _vdp_factors(xs, r, 0.5 * dt)
    for j in range(n):
        d0, d1 = rs[j], rs[j + 1]
        dh = [0.5 * (a + b) for a, b in zip(d0, d1)]
        xs = _damp(xs, fac)
        k1 = rhs(xs, d0, cm, r)
        k2 = rhs([a + (0.5 * dt) * b for a, b in zip(xs, k1)], dh, cm, r)
        k3 = rhs([a + (0.5 * dt) * b for a, b in zip(xs, k2)], dh, cm, r)
        k4 = rhs([a + dt * b for a, b in zip(xs, k3)], d1, cm, r)
        xs = [a + (dt / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(xs, k1, k2, k3, k4)]
        # guard |q| <= q_max before the closing half-step (it is never active in the spec's runs: max |q| = 13)
        xs[2] = torch.clamp(xs[2], -r.q_max, r.q_max)
        xs[6] = torch.clamp(xs[6], -r.q_max, r.q_max)
        fac = _vdp_factors(xs, r, 0.5 * dt)
        xs = _damp(xs, fac)
        out.append(torch.stack(delayed_row(xs, r)))
    return torch.stack(xs), torch.stack(out, dim=1)


def control_step(x: torch.Tensor, rows: torch.Tensor, cmd: torch.Tensor, p: torch.Tensor, substeps: int,
                 dt: float, chunk: int = 1, fn=None) -> tuple[torch.Tensor, torch.Tensor]:
    """One control step as ``substeps / chunk`` calls of ``fn`` (default: eager :func:`substeps_chunk`).

    Args: as :func:`substeps_chunk`, with ``rows`` of Shape (5, substeps + 1, N); ``chunk`` must divide substeps.

    Returns:
        (state at the end of the step (15, N), new delay-line rows (5, substeps, N)).
    """
    fn = fn or substeps_chunk
    out = []
    for c in range(0, substeps, chunk):
        sub = rows[:, c:c + chunk + 1]
        x, new = fn(x, sub, cmd, p, chunk, dt)
        out.append(new)
    return x, torch.cat(out, dim=1)
