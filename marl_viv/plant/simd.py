"""The control step as one hand-written AVX-512 kernel: the plant's fast path on CPUs that have AVX-512 (float32).

Why by hand: inductor's fused graph of dynamics.substeps_chunk keeps its intermediates in memory between its loops
and computes |a|^p as exp(p log|a|). This kernel keeps 16 envs per vector, the state, RK4 stages and parameters in
registers over all substeps, reads and writes the ring buffer in place, and uses two squares for |a|^4 where p = 4.
Speed: ``python -m marl_viv.bench plant`` (docs/model.md, Speed).

The equations are those of :mod:`marl_viv.plant.dynamics`, line for line; the tests compare the two. One call
advances one control step: ``step(x, buf, head, k, cmd, p, substeps, dt)`` returns the new state (15, N) and writes
rows head+1..head+substeps (mod K) of ``buf`` (5, K, N) in place; each block of 16 envs reads all its delayed rows
before it writes any, so a short ring buffer is safe. Built once per machine with torch.utils.cpp_extension into
the package cache (plant.aot.cache_dir), keyed by a hash of this source and torch's version.
"""

from __future__ import annotations

import hashlib
import time

import torch

from marl_viv.errors import MarlVivError
from marl_viv.plant import aot
from marl_viv.plant import dynamics as dyn
from marl_viv.progress import announce

_EXT = {}
# explicit ISA flags, not -march=native: a cache directory shared by machines of different AVX-512 generations
# must not hold a binary that uses instructions one of them lacks
_CFLAGS = ["-O3", "-mavx512f", "-mavx512dq", "-mavx512vl", "-mfma", "-ffast-math"]
EVENTS: list[tuple[str, float]] = []   # (build key, seconds to build or load), read by the bench


def available(device: torch.device, dtype: torch.dtype) -> bool:
    """Whether the kernel applies: a CPU with AVX-512 (as torch detects it) and float32."""
    return (device.type == "cpu" and dtype == torch.float32
            and torch.backends.cpu.get_cpu_capability() in ("AVX512", "AVX512_BF16", "AMX"))


def _source() -> str:
    defines = "\n".join(f"#define P_{k} {v}" for k, v in dyn.PARAM_ROWS.items())
    return defines + r"""
#include <torch/extension.h>
#include <immintrin.h>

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
static inline v16 sq(v16 a) { return a * a; }
static inline v16 bc(float a) { return (v16)_mm512_set1_ps(a); }
static inline v16 ld(const float* q, __mmask16 m) { return (v16)_mm512_maskz_loadu_ps(m, q); }
static inline void st(float* q, v16 a, __mmask16 m) { _mm512_mask_storeu_ps(q, m, (__m512)a); }

struct Par {
    v16 tau, inv2ud, itg, mk, msat, cr, ud, dampu, wu2, fp, cl0, lamu, omf, ca, wdk, ccy, h, bg, elag, dk, cl0d,
        beta, aref, ite, gmax, its, ck, bw, ur, lup, lwlo, lwhi, dd0, sgd, mu, flow, wd2, kap, eps, ac, pp, qmax;
    __mmask16 p4;       // lanes whose shedding exponent is exactly 4
    bool any_other;     // some lane has another exponent
};

// s = clip(1 - |at/alpha_c|^p, -1, 1); |a|^4 as two squares where p == 4
static inline v16 shed(v16 at, const Par& P) {
    v16 a = at / P.ac;
    v16 a2 = a * a;
    v16 pw = a2 * a2;
    if (P.any_other) pw = (v16)_mm512_mask_blend_ps(P.p4, (__m512)vpow(vabs(a), P.pp), (__m512)pw);
    return vmin(vmax(bc(1.f) - pw, bc(-1.f)), bc(1.f));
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

constexpr int MAXS = 200;   // PlantCfg.substeps <= 200

torch::Tensor step(torch::Tensor x_, torch::Tensor buf_, int64_t head, torch::Tensor k_, torch::Tensor cmd_,
                   torch::Tensor p_, int64_t S, double dt_) {
    TORCH_CHECK(x_.is_contiguous() && buf_.is_contiguous() && cmd_.is_contiguous() && p_.is_contiguous()
                && k_.is_contiguous(), "marl_viv simd step: inputs must be contiguous");
    TORCH_CHECK(S >= 1 && S <= MAXS, "marl_viv simd step: substeps out of range");
    const int64_t N = x_.size(1), K = buf_.size(1);
    auto xo_ = torch::empty_like(x_);
    const float* x = x_.data_ptr<float>(); float* buf = buf_.data_ptr<float>();
    const int64_t* kk = k_.data_ptr<int64_t>();
    const float* cmd = cmd_.data_ptr<float>(); const float* p = p_.data_ptr<float>();
    float* xo = xo_.data_ptr<float>();
    const float dt = (float)dt_, hdt = 0.5f * dt;
    // flush denormals to zero (FTZ, DAZ) while the kernel runs: a motor whose command is zero decays toward 0
    // through denormal floats, which made a control step ~4x slower; the caller's MXCSR is restored on return
    struct Mxcsr { unsigned int saved = _mm_getcsr(); Mxcsr() { _mm_setcsr(saved | 0x8040u); }
                   ~Mxcsr() { _mm_setcsr(saved); } } mxcsr;
    v16 rows[MAXS + 1][5];
    for (int64_t i = 0; i < N; i += 16) {
        const int64_t nl = N - i < 16 ? N - i : 16;
        const __mmask16 m = (__mmask16)((1u << nl) - 1u);
#define L(name) ld(p + P_##name * N + i, m)
        Par P = {L(motor_tau_s), L(inv_2ud), L(inv_tau_g), L(magnus_k), L(magnus_alpha_sat),
            L(rotation_forcing_cr), L(ud), L(damp_u), L(w_u2), L(force_p), L(lift_cl0), L(lam_u), L(om_f),
            L(coupling_a), L(wake_deflection_k), L(centreline_cy), L(offset_over_d), L(wake_halfwidth_bg),
            L(exposure_lag_s), L(deficit_k), L(lift_cl0_down), L(cancellation_beta), L(alpha_ref), L(inv_tau_e),
            L(gate_max), L(inv_tau_s), L(wake_stiffness_ck), L(stiffness_width_bw), L(u_reduced), L(lambda_u_peak),
            L(lambda_w_lo), L(lambda_w_hi), L(damp_d0), L(stall_gamma_down), L(mu), L(flow_on), L(w_d2),
            L(street_forcing_kappa), L(vdp_eps), L(shedding_alpha_crit), L(shedding_p), L(q_max)};
#undef L
        // masked-off lanes hold zeros: give them harmless parameters (no division by zero)
        for (v16* f : {&P.tau, &P.msat, &P.bg, &P.bw, &P.aref, &P.elag, &P.lup, &P.lwlo, &P.lwhi, &P.mu, &P.ac,
                       &P.omf})
            *f = (v16)_mm512_mask_blend_ps(m, (__m512)bc(1.f), (__m512)*f);
        P.pp = (v16)_mm512_mask_blend_ps(m, (__m512)bc(4.f), (__m512)P.pp);
        P.p4 = _mm512_cmp_ps_mask((__m512)P.pp, (__m512)bc(4.f), _CMP_EQ_OQ);
        P.any_other = P.p4 != (__mmask16)0xFFFF;
        // the delayed rows of substep instants 0..S (ring rows head + j - k), read before anything is written
        int64_t base[16];
        bool uniform = true;
        for (int64_t l = 0; l < 16; ++l) {
            base[l] = l < nl ? ((head - kk[i + l]) % K + K) % K : 0;
            uniform = uniform && (l >= nl || base[l] == base[0]);
        }
        for (int64_t j = 0; j <= S; ++j) {
            for (int q = 0; q < 5; ++q) {
                if (uniform) {                  // one delay in the block: a contiguous load
                    int64_t idx = base[0] + j;
                    if (idx >= K) idx -= K;
                    rows[j][q] = ld(buf + (q * K + idx) * N + i, m);
                } else {
                    float tmp[16] __attribute__((aligned(64)));
                    for (int64_t l = 0; l < 16; ++l) {
                        int64_t idx = base[l] + j;
                        if (idx >= K) idx -= K;
                        tmp[l] = l < nl ? buf[(q * K + idx) * N + i + l] : 0.f;
                    }
                    rows[j][q] = (v16)_mm512_load_ps(tmp);
                }
            }
        }
        v16 s[15], k1[15], k2[15], k3[15], k4[15], t[15];
        for (int r = 0; r < 15; ++r) s[r] = ld(x + r * N + i, m);
        const v16 c0 = ld(cmd + i, m), c1 = ld(cmd + N + i, m);
        v16 fu, fd;
        vdp(s, P, hdt, fu, fd);
        for (int64_t j = 0; j < S; ++j) {
            const v16* d0 = rows[j];
            const v16* d1 = rows[j + 1];
            v16 dh[5];
            for (int q = 0; q < 5; ++q) dh[q] = 0.5f * (d0[q] + d1[q]);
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
            const int64_t pos = (head + 1 + j) % K;
            st(buf + (0 * K + pos) * N + i, s[2], m); st(buf + (1 * K + pos) * N + i, s[0], m);
            st(buf + (2 * K + pos) * N + i, s[10], m); st(buf + (3 * K + pos) * N + i, cu, m);
            st(buf + (4 * K + pos) * N + i, sig, m);
        }
        for (int r = 0; r < 15; ++r) st(xo + r * N + i, s[r], m);
    }
    return xo_;
}
"""


def load() -> object:
    """The compiled extension (built on first use per machine, then loaded). Raises MarlVivError on failure."""
    from torch.utils.cpp_extension import load_inline

    src = _source()
    key = "simd_" + hashlib.sha256((src + torch.__version__ + " ".join(_CFLAGS)).encode()).hexdigest()[:16]
    if key in _EXT:
        return _EXT[key]
    build = aot.cache_dir().parent / "simd" / key
    t0 = time.perf_counter()
    fresh = not (build / f"{key}.so").exists()
    if fresh:
        announce(f"building the plant's AVX-512 control-step kernel for this machine and torch {torch.__version__} "
                 f"(once: it is cached in {build}; about 25 s to 1 min) ...")
    try:
        build.mkdir(parents=True, exist_ok=True)
        ext = load_inline(key, cpp_sources=src, functions=["step"], build_directory=str(build),
                          extra_cflags=_CFLAGS, extra_ldflags=["-lmvec"],
                          verbose=False)
    except Exception as exc:   # not a user mistake: say what failed and how to run without it
        raise MarlVivError(
            f"Building the plant's AVX-512 kernel failed ({type(exc).__name__}: "
            f"{(str(exc).splitlines() or [''])[0][:300]}). Set plant.kernel=package to use the compiled graphs "
            f"instead (or plant.compile=false for eager torch); the kernel needs gcc and glibc's libmvec.") from exc
    EVENTS.append((key, time.perf_counter() - t0))
    if fresh:
        announce(f"kernel built in {time.perf_counter() - t0:.0f} s")
    _EXT[key] = ext
    return ext
