"""Would a hand-written SIMD kernel reach issue #2's 10^6 env-steps/s? (a measurement, not the plant's code)

    OMP_NUM_THREADS=1 python benchmarks/simd_kernel.py          # ~1 min: compiles a C++ extension once

The plant's physics is the AOTInductor package of ``dynamics.substeps_chunk`` (5 Strang-split RK4 substeps per
call). This file writes the same chunk by hand in C++: one loop over envs (``#pragma omp simd``, gcc -O3
-march=native -ffast-math, glibc's vector math library), with the 15 state rows, the RK stages and the
parameters in local variables across all 5 substeps, so nothing goes back to memory between stages. It prints,
at 4096 envs, one thread, in one run: ms per chunk for both, and the largest relative difference of the state
after one chunk and after 200 control steps of an uncontrolled run (float32, against the package). Needs an
AVX-512 CPU and glibc's libmvec (x86-64 Linux).
"""

from __future__ import annotations

import json
import time

import torch
from torch.utils.cpp_extension import load_inline

from marl_viv.config import PlantCfg
from marl_viv.plant import SurrogatePlant
from marl_viv.plant import dynamics as dyn

N = 4096


def _source() -> str:
    rows = "\n".join(f"#define P_{k} {v}" for k, v in dyn.PARAM_ROWS.items())
    return rows + r"""
#include <torch/extension.h>
#include <immintrin.h>
// AVX-512: 16 envs per vector, GCC vector extensions for the arithmetic, glibc's libmvec for exp/log/tanh/pow
typedef float v16 __attribute__((vector_size(64)));
extern "C" {
__m512 _ZGVeN16v_expf(__m512); __m512 _ZGVeN16v_logf(__m512); __m512 _ZGVeN16v_tanhf(__m512);
__m512 _ZGVeN16vv_powf(__m512, __m512);
}
static inline v16 vexp(v16 a) { return (v16)_ZGVeN16v_expf((__m512)a); }
static inline v16 vlog(v16 a) { return (v16)_ZGVeN16v_logf((__m512)a); }
static inline v16 vtanh(v16 a) { return (v16)_ZGVeN16v_tanhf((__m512)a); }
static inline v16 vpow(v16 a, v16 b) { return (v16)_ZGVeN16vv_powf((__m512)a, (__m512)b); }
static inline v16 vsqrt(v16 a) { return (v16)_mm512_sqrt_ps((__m512)a); }
static inline v16 vmin(v16 a, v16 b) { return (v16)_mm512_min_ps((__m512)a, (__m512)b); }
static inline v16 vmax(v16 a, v16 b) { return (v16)_mm512_max_ps((__m512)a, (__m512)b); }
static inline v16 vabs(v16 a) { return (v16)_mm512_abs_ps((__m512)a); }
static inline v16 ld(const float* q) { return (v16)_mm512_loadu_ps(q); }
static inline void st(float* q, v16 a) { _mm512_storeu_ps(q, (__m512)a); }
static inline v16 sq(v16 a) { return a * a; }
static inline v16 bc(float a) { return (v16)_mm512_set1_ps(a); }

struct Par {
    v16 tau, inv2ud, itg, mk, msat, cr, ud, dampu, wu2, fp, cl0, lamu, omf, ca, wdk, ccy, h, bg, elag, dk, cl0d,
        beta, aref, ite, gmax, its, ck, bw, ur, lup, lwlo, lwhi, dd0, sgd, mu, flow, wd2, kap, eps, ac, pp, qmax;
};

static inline v16 shed(v16 at, const Par& P) {
#ifdef SHEDDING_P4
    v16 a2 = sq(at / P.ac);           // p = 4 for every env of the block: |a|^4 without exp(p log|a|)
    return vmin(vmax(bc(1.f) - a2 * a2, bc(-1.f)), bc(1.f));
#else
    return vmin(vmax(bc(1.f) - vpow(vabs(at / P.ac), P.pp), bc(-1.f)), bc(1.f));
#endif
}

static inline void vdp(const v16* v, const Par& P, float hdt, v16& fu, v16& fd) {
    v16 omfd = P.omf * (1.f - P.dk * vexp(-sq((v[14] - P.h) / P.bg)));
    fu = vexp(-P.eps * P.omf * (sq(v[2]) - shed(v[10], P)) * hdt);
    fd = vexp(-P.eps * omfd * (sq(v[6]) - shed(v[11], P)) * hdt);
}

static inline void rhs(const v16* v, const v16* d, v16 c0, v16 c1, const Par& P, v16* o) {
    v16 dom_u = (c0 - v[8]) / P.tau, dom_d = (c1 - v[9]) / P.tau;
    v16 alpha_d = v[9] * P.inv2ud;
    v16 cm_u = P.mk * P.msat * vtanh(v[10] / P.msat), cm_d = P.mk * P.msat * vtanh(v[11] / P.msat);
    v16 rot_u = P.cr * P.ud * dom_u * P.inv2ud, rot_d = P.cr * P.ud * dom_d * P.inv2ud;
    v16 acc_u = -P.dampu * v[1] - P.wu2 * v[0] + P.fp * (0.5f * P.cl0 * P.lamu * v[2] + cm_u);
    v16 delta_w = -P.wdk * d[2];
    v16 gap = v[4] - (P.ccy * d[1] + delta_w - P.h);
    v16 gprox = vexp(-sq(gap / P.bg));
    v16 gm = vexp(-sq((v[14] - P.h) / P.bg));
    v16 udef = 1.f - P.dk * gm, omfd = P.omf * udef, pd = P.fp * sq(udef);
    v16 chi = 1.f - (1.f - P.cl0d) * gm;
    v16 street = gprox * vsqrt(vmax(d[4], bc(0.f))) * d[3] + P.beta * (alpha_d - v[11]) / P.aref;
    v16 gate = vmin(v[13], P.gmax);
    v16 cw = -P.ck * gate * v[12] * vexp(-sq(v[12] / P.bw));
    v16 u = udef * P.ur;
    v16 w = u < P.lup ? P.lwlo : P.lwhi;
    v16 lamd = vexp(-sq(vlog(vmax(u, bc(1e-6f)) / P.lup) / w));
    v16 dampd = P.dd0 + P.sgd * omfd / P.mu * P.flow;
    v16 acc_d = -dampd * v[5] - P.wd2 * v[4] + pd * (0.5f * P.cl0 * chi * lamd * v[6] + cm_d + cw);
    o[0] = v[1]; o[1] = acc_u; o[2] = v[3];
    o[3] = -sq(P.omf) * v[2] + P.ca * (acc_u + rot_u);
    o[4] = v[5]; o[5] = acc_d; o[6] = v[7];
    o[7] = -sq(omfd) * v[6] + P.ca * (acc_d + rot_d) + P.kap * sq(omfd) * gprox * d[0];
    o[8] = dom_u; o[9] = dom_d;
    o[10] = (v[8] * P.inv2ud - v[10]) * P.itg; o[11] = (alpha_d - v[11]) * P.itg;
    o[12] = (gap - v[12]) * P.its; o[13] = (2.f * sq(street) - v[13]) * P.ite; o[14] = (delta_w - v[14]) / P.elag;
}

std::vector<torch::Tensor> chunk(torch::Tensor x_, torch::Tensor rows_, torch::Tensor cmd_, torch::Tensor p_,
                                 int64_t n, double dt_) {
    const int64_t N = x_.size(1);
    TORCH_CHECK(N % 16 == 0, "this benchmark kernel needs num_envs divisible by 16");
    auto xo_ = torch::empty_like(x_);
    auto out_ = torch::empty({5, n, N}, x_.options());
    const float* x = x_.data_ptr<float>(); const float* rows = rows_.data_ptr<float>();
    const float* cmd = cmd_.data_ptr<float>(); const float* p = p_.data_ptr<float>();
    float* xo = xo_.data_ptr<float>(); float* out = out_.data_ptr<float>();
    const float dt = (float)dt_, hdt = 0.5f * dt;
    const int64_t R = n + 1;
    for (int64_t i = 0; i < N; i += 16) {
#define L(name) ld(p + P_##name * N + i)
        const Par P = {L(motor_tau_s), L(inv_2ud), L(inv_tau_g), L(magnus_k), L(magnus_alpha_sat),
            L(rotation_forcing_cr), L(ud), L(damp_u), L(w_u2), L(force_p), L(lift_cl0), L(lam_u), L(om_f),
            L(coupling_a), L(wake_deflection_k), L(centreline_cy), L(offset_over_d), L(wake_halfwidth_bg),
            L(exposure_lag_s), L(deficit_k), L(lift_cl0_down), L(cancellation_beta), L(alpha_ref), L(inv_tau_e),
            L(gate_max), L(inv_tau_s), L(wake_stiffness_ck), L(stiffness_width_bw), L(u_reduced), L(lambda_u_peak),
            L(lambda_w_lo), L(lambda_w_hi), L(damp_d0), L(stall_gamma_down), L(mu), L(flow_on), L(w_d2),
            L(street_forcing_kappa), L(vdp_eps), L(shedding_alpha_crit), L(shedding_p), L(q_max)};
#undef L
        v16 s[15], k1[15], k2[15], k3[15], k4[15], t[15];
        for (int r = 0; r < 15; ++r) s[r] = ld(x + r * N + i);
        const v16 c0 = ld(cmd + i), c1 = ld(cmd + N + i);
        v16 fu, fd;
        vdp(s, P, hdt, fu, fd);
        for (int64_t j = 0; j < n; ++j) {
            v16 d0[5], d1[5], dh[5];
            for (int q = 0; q < 5; ++q) {
                d0[q] = ld(rows + (q * R + j) * N + i); d1[q] = ld(rows + (q * R + j + 1) * N + i);
                dh[q] = 0.5f * (d0[q] + d1[q]);
            }
            s[3] *= fu; s[7] *= fd;
            rhs(s, d0, c0, c1, P, k1);
            for (int r = 0; r < 15; ++r) t[r] = s[r] + hdt * k1[r];
            rhs(t, dh, c0, c1, P, k2);
            for (int r = 0; r < 15; ++r) t[r] = s[r] + hdt * k2[r];
            rhs(t, dh, c0, c1, P, k3);
            for (int r = 0; r < 15; ++r) t[r] = s[r] + dt * k3[r];
            rhs(t, d1, c0, c1, P, k4);
            for (int r = 0; r < 15; ++r) s[r] += (dt / 6.f) * (k1[r] + 2.f * k2[r] + 2.f * k3[r] + k4[r]);
            s[2] = vmin(vmax(s[2], -P.qmax), P.qmax); s[6] = vmin(vmax(s[6], -P.qmax), P.qmax);
            vdp(s, P, hdt, fu, fd);
            s[3] *= fu; s[7] *= fd;
            v16 cu = s[2] / vsqrt(sq(s[2]) + sq(s[3] / P.omf) + 1e-6f);
            v16 sig = vmin(vmax(shed(s[10], P), bc(0.f)), bc(1.f));
            st(out + (0 * n + j) * N + i, s[2]); st(out + (1 * n + j) * N + i, s[0]);
            st(out + (2 * n + j) * N + i, s[10]); st(out + (3 * n + j) * N + i, cu);
            st(out + (4 * n + j) * N + i, sig);
        }
        for (int r = 0; r < 15; ++r) st(xo + r * N + i, s[r]);
    }
    return {xo_, out_};
}
"""


def _per_call(fn, reps: int = 50) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    return 1e3 * (time.perf_counter() - t0) / reps


def _build(name: str, defines: tuple = ()):
    return load_inline(name, cpp_sources="".join(f"#define {d}\n" for d in defines) + _source(),
                       functions=["chunk"], extra_cflags=["-O3", "-march=native", "-ffast-math"],
                       extra_ldflags=["-lmvec"], verbose=False)


def main() -> None:
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    ext = _build("marl_viv_simd_chunk_v16")
    build_s = time.perf_counter() - t0
    ext_p4 = _build("marl_viv_simd_chunk_v16_p4", ("SHEDDING_P4",))   # the spec's shedding_p = 4, specialised
    plant = SurrogatePlant(PlantCfg(), num_envs=N)
    plant.reset(seed=0)
    for _ in range(3):
        plant.step(torch.zeros(N, 2))
    k_len = plant.buf.shape[1]
    idx = (plant.head + torch.arange(6)[:, None] - plant._k[None, :]) % k_len
    rows = torch.gather(plant.buf, 1, idx[None].expand(5, -1, -1)).contiguous()
    cmd = torch.zeros(2, N)
    ref = plant._fn(plant.x, rows, cmd, plant.p, 5, plant.dt_sub)
    mine = ext.chunk(plant.x.contiguous(), rows, cmd, plant.p.contiguous(), 5, plant.dt_sub)
    scale = ref[0].abs().amax(1, keepdim=True) + 1e-6
    one_chunk = float(((mine[0] - ref[0]).abs() / scale).max())
    p4 = ext_p4.chunk(plant.x.contiguous(), rows, cmd, plant.p.contiguous(), 5, plant.dt_sub)
    one_chunk_p4 = float(((p4[0] - ref[0]).abs() / scale).max())
    times = {"package": [], "simd": [], "simd_p4": []}
    for _ in range(3):
        times["package"].append(_per_call(lambda: plant._fn(plant.x, rows, cmd, plant.p, 5, plant.dt_sub)))
        times["simd"].append(_per_call(lambda: ext.chunk(plant.x, rows, cmd, plant.p, 5, plant.dt_sub)))
        times["simd_p4"].append(_per_call(lambda: ext_p4.chunk(plant.x, rows, cmd, plant.p, 5, plant.dt_sub)))
    # 200 control steps of an uncontrolled run with each chunk: RMS of Y/D per env, against the package's
    twins = []
    for e in (ext, ext_p4):
        twin = SurrogatePlant(PlantCfg(), num_envs=N)
        twin.load_state_dict(plant.state_dict())
        twin._fn = lambda x, r, c, p, n, dt, e=e: e.chunk(x.contiguous(), r.contiguous(), c.contiguous(), p, n, dt)
        twins.append(twin)
    ys = [[], [], []]
    for _ in range(200):
        for y, pl in zip(ys, (plant, *twins)):
            y.append(pl.step(torch.zeros(N, 2)).y_over_d)
    ra, rb, rc = (torch.stack(y).pow(2).mean(0).sqrt() for y in ys)
    ok = ra > 0.05
    out = {"num_envs": N, "threads": torch.get_num_threads(), "build_s": round(build_s, 1),
           "ms_per_5_substep_chunk": {k: [round(v, 3) for v in vs] for k, vs in times.items()},
           "physics_ms_per_control_step": {k: round(4 * min(vs), 2) for k, vs in times.items()},
           "max_rel_state_diff_after_one_chunk": round(one_chunk, 7),
           "max_rel_state_diff_after_one_chunk_p4": round(one_chunk_p4, 7),
           "max_rel_rms_diff_after_200_steps": round(float(((rb - ra).abs() / ra)[ok].max()), 5),
           "max_rel_rms_diff_after_200_steps_p4": round(float(((rc - ra).abs() / ra)[ok].max()), 5)}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
