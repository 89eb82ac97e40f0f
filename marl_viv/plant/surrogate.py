"""The batched surrogate plant: two elastically mounted, motor-driven tandem cylinders (docs/model.md).

Shapes: every tensor that crosses the public API has ``num_envs`` as its first dimension. Units: displacements in
cylinder diameters (Y/D), motor speeds in rpm, time in seconds. One control step is 0.1 s (20 substeps of 5 ms).

Example::

    plant = SurrogatePlant(PlantCfg(u_reduced=7.0), num_envs=64)
    obs = plant.reset(seed=0)                 # developed, uncontrolled vibration (from the reset bank)
    out = plant.step(torch.zeros(64, 2))      # PWM commands in [-1, 1]
    out.y_over_d.shape, out.rpm.shape          # (64, 2), (64, 2): upstream, downstream
"""

from __future__ import annotations

import dataclasses
from typing import Mapping, NamedTuple, Sequence

import torch

from marl_viv.config import PlantCfg, check_value, suggest
from marl_viv.errors import ActionError, ConfigError
from marl_viv.plant import aot, rng, simd
from marl_viv.plant import dynamics as dyn

_STREAM_SNAPSHOT = 7
_BANKS: dict[tuple, dict] = {}  # process-wide reset banks, keyed by everything that shapes a developed state


class PlantStep(NamedTuple):
    """What the plant returns after a reset or a step.

    Attributes:
        y_over_d: measured displacements Y/D of (upstream, downstream), noisy and quantised. Shape (num_envs, 2).
        rpm: measured motor speeds [rpm] of (upstream, downstream). Shape (num_envs, 2).
        dt: control time step [s] (0.1).
        abort: only from a rig plant: the episode must end now (the device was DISARMed). Shape (num_envs,), bool;
            None from the surrogate.
        abort_reason: the rig's reason per env (None where not aborted), e.g. "link_down", "safety_stop".
    """

    y_over_d: torch.Tensor
    rpm: torch.Tensor
    dt: float
    abort: torch.Tensor | None = None
    abort_reason: list | None = None


_JIT: dict[tuple, object] = {}


def _jit(name: str, fn, backend: str = "inductor"):
    """torch.compile, one dynamic-shape graph, for non-CPU devices (the plant's path before the packages).

    Why not the packages there: AOTInductor's CUDA packages need the CUDA toolkit's compiler to build, and no GPU
    was available to verify them; torch.compile needs only triton. (Untested on a GPU for the same reason.)
    ``backend``: torch.compile's; the CPU test of this path traces with "aot_eager" (inductor's CPU code is not
    what a GPU runs, and takes minutes to build).
    """
    if (name, backend) not in _JIT:
        _JIT[name, backend] = torch.compile(fn, dynamic=True, fullgraph=True, backend=backend)
    return _JIT[name, backend]


def _step_function(compile_: bool, dtype: torch.dtype, device: torch.device, chunk: int, dt: float):
    """The fused chunk of ``chunk`` substeps: an AOTInductor package (plant.aot), built once per machine.

    A chunk of 5 substeps is the measured sweet spot on CPU: one call per substep pays ~50 us of call overhead
    20 times per control step, while unrolling all 20 substeps took over 10 minutes to compile. One
    dynamic-batch graph serves every batch size (it measured as fast as a shape-specialised one at 4096 envs).
    Returns ``fn(x, rows, cmd, p, n, dt)`` as :func:`dynamics.substeps_chunk`.
    """
    if not compile_:
        return dyn.substeps_chunk
    if device.type != "cpu":
        return _jit("chunk", dyn.substeps_chunk)

    n_ex = 8
    example = (torch.zeros(dyn.NUM_STATE, n_ex, dtype=dtype, device=device),
               torch.zeros(dyn.NUM_DELAYED, chunk + 1, n_ex, dtype=dtype, device=device),
               torch.zeros(2, n_ex, dtype=dtype, device=device),
               torch.ones(dyn.NUM_PARAMS, n_ex, dtype=dtype, device=device))
    runner = aot.load("chunk", dyn.substeps_chunk, example, (1, 2, 1, 1), {"n": chunk, "dt": dt},
                      sources=(dyn.rhs,))

    def fn(x, rows, cmd, p, n, dt_):
        assert n == chunk and dt_ == dt, (n, dt_)
        return runner(x, rows, cmd, p)
    return fn


def sensor_model(x: torch.Tensor, p: torch.Tensor, seeds: torch.Tensor, counter: torch.Tensor):
    """Measured (Y/D (N, 2), rpm (N, 2)) from the state (15, N): noise from the per-env streams, quantisation."""
    r = dyn._Rows(p)
    y = x[[0, 4]].T.to(torch.float64)
    noise = torch.stack([rng.normal(seeds, counter, c) for c in (0, 1)], dim=1)
    y = y + noise * r.sensor_noise_std.to(torch.float64)[:, None]
    q = r.sensor_quant.to(torch.float64)[:, None]
    y = torch.where(q > 0, torch.round(y / torch.where(q > 0, q, 1.0)) * q, y)
    rpm = x[[8, 9]].T.to(torch.float64) / dyn.RPM_TO_RAD_S
    rq = r.rpm_quant.to(torch.float64)[:, None]
    rpm = torch.where(rq > 0, torch.round(rpm / torch.where(rq > 0, rq, 1.0)) * rq, rpm)
    return y.to(x.dtype), rpm.to(x.dtype)


def _sensor_function(compile_: bool, dtype: torch.dtype, device: torch.device):
    """The sensor model, fused (it is ~100 tiny integer and float ops: launch-bound at small batches)."""
    if not compile_:
        return sensor_model
    if device.type != "cpu":
        return _jit("sensor", sensor_model)

    n_ex = 8
    example = (torch.zeros(dyn.NUM_STATE, n_ex, dtype=dtype, device=device),
               torch.ones(dyn.NUM_PARAMS, n_ex, dtype=dtype, device=device),
               torch.arange(n_ex, dtype=torch.int64, device=device),
               torch.zeros(n_ex, dtype=torch.int64, device=device))
    runner = aot.load("sensor", sensor_model, example, (1, 1, 0, 0), {}, sources=(rng.normal, dyn.rhs))
    return runner


def _lazy(make, *args):
    """A function that builds ``make(*args)`` on its first call and forwards every call to it."""
    box = []

    def call(*a):
        if not box:
            box.append(make(*args))
        return box[0](*a)
    return call


def _simd_kernel(cfg: PlantCfg, dtype: torch.dtype, device: torch.device):
    """The AVX-512 control-step kernel (plant.simd) if cfg asks for it (or 'auto' and it applies), else None."""
    if cfg.kernel == "simd" and not cfg.compile:
        raise ConfigError("plant.kernel='simd' with plant.compile=false asks for the compiled kernel and for eager "
                          "torch at once. Allowed: plant.compile=true with kernel auto, simd or package; or "
                          "plant.compile=false (eager, any kernel setting but simd). Likely fix: drop one of the two.")
    if not cfg.compile or cfg.kernel == "package" or (cfg.kernel == "auto" and not simd.available(device, dtype)):
        return None
    if not simd.available(device, dtype):
        raise ConfigError(f"plant.kernel='simd' needs float32 on a CPU with AVX-512 (this plant: {dtype}, "
                          f"{device}, torch sees {torch.backends.cpu.get_cpu_capability()}). Allowed: auto (simd "
                          f"where it applies), package. Likely fix: plant.kernel=auto.")
    return simd.load()


def _chunk(substeps: int, most: int = 5) -> int:
    """The largest divisor of ``substeps`` that is at most ``most``."""
    return max(c for c in range(1, most + 1) if substeps % c == 0)


def _index(env_ids, num_envs: int, device) -> torch.Tensor:
    """Env indices (int64, Shape (M,)) from None (all), a bool mask (num_envs,) or a sequence of indices."""
    if env_ids is None:
        return torch.arange(num_envs, device=device)
    ids = torch.as_tensor(env_ids, device=device)
    if ids.dtype == torch.bool:
        if ids.shape != (num_envs,):
            raise ActionError(f"env_ids mask has shape {tuple(ids.shape)}, expected ({num_envs},).")
        return ids.nonzero().flatten()
    ids = ids.flatten().long()
    if ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= num_envs):
        raise ActionError(f"env_ids {ids.tolist()[:8]} out of range for num_envs={num_envs}.")
    return ids


class SurrogatePlant:
    """Batched reduced-order model of the tandem-cylinder rig (spec), on CPU or CUDA.

    Args:
        cfg: scalar parameters (PlantCfg); per-env values override them through ``per_env``.
        num_envs: batch size N.
        device: torch device.
        per_env: optional ``{field: tensor or sequence of shape (num_envs,)}`` for domain randomisation and
            sweeps (any numeric physical field of PlantCfg).
        seed: base seed; env k gets seed + k (Gymnasium's convention), so env k of a batch equals a batch of one
            seeded seed + k.
    """

    def __init__(self, cfg: PlantCfg | None = None, num_envs: int = 1, device: str | torch.device = "cpu",
                 per_env: Mapping[str, object] | None = None, seed: int = 0, buffer_len: int | None = None):
        self.cfg = cfg = cfg or PlantCfg()
        if num_envs < 1:
            raise ConfigError(f"num_envs={num_envs} is invalid: a plant needs at least one env.")
        self.num_envs = num_envs
        self.device = torch.device(device)
        self.dtype = torch.float64 if cfg.dtype == "float64" else torch.float32
        self.substeps, self.dt_sub = int(cfg.substeps), float(cfg.dt_s)
        self.control_dt = self.substeps * self.dt_sub
        self.p = torch.empty(dyn.NUM_PARAMS, num_envs, dtype=self.dtype, device=self.device)
        for i, name in enumerate(dyn.PHYSICAL_FIELDS):
            self.p[i] = float(getattr(cfg, name))
        self._build_functions()
        self.x = torch.zeros(dyn.NUM_STATE, num_envs, dtype=self.dtype, device=self.device)
        self.buf = torch.zeros(dyn.NUM_DELAYED, 1, num_envs, dtype=self.dtype, device=self.device)
        self.head = 0
        self._min_buffer = buffer_len or 0
        self.seeds = seed + torch.arange(num_envs, device=self.device, dtype=torch.int64)
        self.step_count = torch.zeros(num_envs, dtype=torch.int64, device=self.device)
        self.reset_count = torch.zeros(num_envs, dtype=torch.int64, device=self.device)
        self.clip_count = torch.zeros(num_envs, 2, dtype=torch.int64, device=self.device)
        self.time_s = torch.zeros(num_envs, dtype=torch.float64, device=self.device)
        self._bank = _BANKS.setdefault(self._bank_key(), {})
        self._k = torch.zeros(num_envs, dtype=torch.int64, device=self.device)
        self.set_params(**dict(per_env or {}))
        self.reset(mode="initial")

    def _build_functions(self) -> None:
        """The compiled step and sensor functions (loaded from the per-machine cache, built there once)."""
        cfg = self.cfg
        self._simd = _simd_kernel(cfg, self.dtype, self.device)
        args = (cfg.compile, self.dtype, self.device, _chunk(self.substeps), self.dt_sub)
        # with the kernel, the chunk graph is only loaded if something asks for it (benchmarks, tests)
        self._fn = _step_function(*args) if self._simd is None else _lazy(_step_function, *args)
        self._sensor_fn = _sensor_function(cfg.compile, self.dtype, self.device)

    def _bank_key(self) -> tuple:
        cfg = self.cfg
        return (str(self.device), cfg.dtype, cfg.substeps, cfg.dt_s, cfg.warmup_s, cfg.bank_extra_s,
                cfg.bank_snapshots)

    # ------------------------------------------------------------------------------------------------ pickling
    _NOT_PICKLED = ("_simd", "_fn", "_sensor_fn", "_bank")

    def __getstate__(self) -> dict:
        """Everything but the compiled functions (modules and C++ handles), which a copy loads again from the
        cache; the reset bank travels with it, so a copy in another process resets without a new warm-up."""
        d = {k: v for k, v in self.__dict__.items() if k not in self._NOT_PICKLED}
        d["_bank_entries"] = dict(self._bank)
        return d

    def __setstate__(self, d: dict) -> None:
        bank = d.pop("_bank_entries")
        self.__dict__.update(d)
        self._build_functions()
        self._bank = _BANKS.setdefault(self._bank_key(), {})
        for key, entry in bank.items():
            self._bank.setdefault(key, entry)

    # ------------------------------------------------------------------------------------------------ parameters
    def params(self, name: str) -> torch.Tensor:
        """The per-env value of a PlantCfg field or a derived quantity (see dynamics.DERIVED_FIELDS). (N,)."""
        return self.p[dyn.PARAM_ROWS[name]]

    def set_params(self, env_ids=None, **values) -> None:
        """Change physical parameters of some envs (None = all) mid-run; the state carries over.

        Values are scalars or tensors of shape (M,) for the M selected envs. Envs whose wake delay changes get a
        constant-history delay line (spec).

        Raises:
            ConfigError: unknown field, out-of-range value, or a wake delay shorter than one control step.
        """
        ids = _index(env_ids, self.num_envs, self.device)
        meta = {f.name: f.metadata for f in dataclasses.fields(PlantCfg)}
        for name, value in values.items():
            if name not in dyn.PHYSICAL_FIELDS:
                raise ConfigError(f"'{name}' is not a per-env plant parameter. Allowed: the numeric PlantCfg fields "
                                  f"({', '.join(dyn.PHYSICAL_FIELDS[:6])}, ...).{suggest('plant.' + name)}")
            v = torch.as_tensor(value, dtype=self.dtype, device=self.device).flatten()
            if v.numel() not in (1, ids.numel()):
                raise ConfigError(f"Per-env value of plant.{name} has {v.numel()} entries, expected 1 or "
                                  f"{ids.numel()} (one per selected env).")
            if name != "flow_on":
                check_value(f"plant.{name}", v.cpu().tolist(), meta[name])
            self.p[dyn.PARAM_ROWS[name], ids] = v
        dyn.derive(self.p)
        k_new = torch.clamp(torch.round(self.params("delay_s") / self.dt_sub), min=2).long()
        if int(k_new.min()) < self.substeps:
            bad = float(self.params("delay_s").min())
            raise ConfigError(f"The wake delay tau = L/(c_v U_inf) = {bad:.3f} s is shorter than one control step "
                              f"({self.control_dt} s); marl_viv requires tau >= one control step. Lower "
                              f"plant.u_reduced or raise plant.spacing_over_d.")
        need = max(int(k_new.max()) + 3, self._min_buffer)
        if need > self.buf.shape[1]:
            self._grow_buffer(need)
        changed = k_new != self._k
        self._k = k_new
        if bool(changed.any()):
            self._refill(changed.nonzero().flatten())

    def _grow_buffer(self, length: int) -> None:
        """Re-allocate the delay line with more rows, keeping the newest history (older rows repeat the oldest)."""
        old, k_old = self.buf, self.buf.shape[1]
        unrolled = old[:, (self.head - torch.arange(k_old, device=self.device)) % k_old]  # newest first
        pad = unrolled[:, -1:].expand(-1, length - k_old, -1)
        self.buf = torch.cat((unrolled, pad), dim=1).flip(1).contiguous()
        self.head = length - 1

    def _refill(self, ids: torch.Tensor) -> None:
        """Constant history: fill the delay-line columns of ``ids`` with their current row."""
        row = torch.stack(dyn.delayed_row(self.x[:, ids], dyn._Rows(self.p[:, ids])))
        self.buf[:, :, ids] = row[:, None, :]

    # ------------------------------------------------------------------------------------------------ dynamics
    def _advance(self, cmd: torch.Tensor) -> None:
        """One control step with motor targets ``cmd`` [rad/s], Shape (2, N); reads and extends the delay line."""
        k_len = self.buf.shape[1]
        if self._simd is not None:      # one call: gather, 20 substeps and the delay-line write (plant.simd)
            self.x = self._simd.step(self.x.contiguous(), self.buf, self.head, self._k.contiguous(),
                                     cmd.contiguous(), self.p.contiguous(), self.substeps, self.dt_sub)
            self.head = (self.head + self.substeps) % k_len
            return
        j = torch.arange(self.substeps + 1, device=self.device)
        idx = (self.head + j[:, None] - self._k[None, :]) % k_len                     # (S+1, N)
        rows = torch.gather(self.buf, 1, idx[None].expand(dyn.NUM_DELAYED, -1, -1))
        self.x, new_rows = dyn.control_step(self.x, rows, cmd, self.p, self.substeps, self.dt_sub,
                                            _chunk(self.substeps), self._fn)
        pos = (self.head + 1 + torch.arange(self.substeps, device=self.device)) % k_len
        self.buf.index_copy_(1, pos, new_rows)
        self.head = (self.head + self.substeps) % k_len

    def _measure(self) -> PlantStep:
        """Sensor model (spec): y_obs = round((y + n)/dq) dq, n ~ N(0, sigma^2); rpm quantised."""
        y, rpm = self._sensor_fn(self.x, self.p, self.seeds, self.step_count)
        return PlantStep(y, rpm, self.control_dt)

    def step(self, action: torch.Tensor) -> PlantStep:
        """Apply PWM commands for one control step (0.1 s) and measure.

        Args:
            action: PWM commands (upstream, downstream) in [-1, 1]. Shape (num_envs, 2). Out-of-range values are
                clipped and counted in ``clip_count``.

        Raises:
            ActionError: wrong shape, or a NaN entry.
        """
        a = torch.as_tensor(action, device=self.device).to(self.dtype)
        if a.shape != (self.num_envs, 2):
            raise ActionError(f"Plant action has shape {tuple(a.shape)}, expected ({self.num_envs}, 2): one PWM "
                              f"command per motor (upstream, downstream) for each env.")
        if bool(torch.isnan(a).any()):
            bad = torch.isnan(a).any(1).nonzero().flatten().tolist()[:8]
            raise ActionError(f"Plant action contains NaN (envs {bad}); PWM commands must be finite numbers in "
                              f"[-1, 1]. Check the policy output for a diverged network.")
        self.clip_count += (a.abs() > 1.0).long()
        a = a.clamp(-1.0, 1.0)
        a = torch.where(a.abs() < self.params("motor_deadband")[:, None], torch.zeros_like(a), a)
        cmd = torch.stack((a[:, 0] * self.params("om_max_u"), a[:, 1] * self.params("om_max_d")))
        self._advance(cmd)
        self.time_s += self.control_dt
        self.step_count += 1
        return self._measure()

    # ------------------------------------------------------------------------------------------------ resets
    def initial_state(self, ids: torch.Tensor) -> torch.Tensor:
        """Bodies at rest, motors stopped, both wakes on their own limit cycle (q = 2). Shape (15, M)."""
        x = torch.zeros(dyn.NUM_STATE, ids.numel(), dtype=self.dtype, device=self.device)
        x[2] = 2.0
        x[6] = 2.0
        return x

    def reset(self, env_ids=None, seed: int | Sequence[int] | torch.Tensor | None = None,
              mode: str = "developed") -> PlantStep:
        """Put the selected envs into a start state and return their measurement (of all envs).

        Args:
            env_ids: None (all), a bool mask (num_envs,) or indices.
            seed: None keeps each env's stream; an int gives env k the seed ``seed + k``; a tensor gives one seed
                per selected env.
            mode: ``developed`` (default): a developed, uncontrolled limit-cycle state from the reset bank, at a
                random extra 0..bank_extra_s seconds; ``initial``: bodies at rest, wakes shedding.
        """
        ids = _index(env_ids, self.num_envs, self.device)
        if seed is not None:
            s = torch.as_tensor(seed, dtype=torch.int64, device=self.device)
            self.seeds[ids] = s + ids if s.numel() == 1 else s.flatten()
            self.step_count[ids] = 0
            self.reset_count[ids] = 0
        if mode == "initial":
            self.x[:, ids] = self.initial_state(ids)
            self._refill(ids)
        elif mode == "developed":
            x, hist = self._developed(ids)
            self.x[:, ids] = x
            k_len = self.buf.shape[1]
            pos = (self.head - torch.arange(k_len, device=self.device)) % k_len
            self.buf[:, pos[:, None], ids[None, :]] = hist[:, :k_len]
        else:
            raise ConfigError(f"Plant reset mode {mode!r} is unknown: use 'developed' or 'initial'.")
        self.reset_count[ids] += 1
        self.clip_count[ids] = 0
        self.time_s[ids] = 0.0
        return self._measure()

    def _bank_keys(self, ids: torch.Tensor) -> tuple[list[tuple], torch.Tensor]:
        """Bank keys of the distinct parameter sets among ``ids`` (filling missing entries) and each env's index."""
        phys = self.p[: len(dyn.PHYSICAL_FIELDS), ids].T.to(torch.float64).cpu()
        uniq, inverse = torch.unique(phys, dim=0, return_inverse=True)
        keys = [tuple(row.tolist()) for row in uniq]  # one per distinct parameter set, not per env
        missing = [i for i, k in enumerate(keys) if k not in self._bank]
        if missing:
            self._fill_bank([keys[i] for i in missing], uniq[missing])
        return keys, inverse.to(self.device)

    def baseline_rms(self, env_ids=None) -> torch.Tensor:
        """Uncontrolled RMS of Y/D (upstream, downstream) for the envs' parameters, cached with the reset bank.

        It is the RMS of the noise-free displacement over the last 30 s of the bank's uncontrolled warm-up (the
        baseline of docs/model.md). Shape (M, 2).
        """
        ids = _index(env_ids, self.num_envs, self.device)
        keys, inverse = self._bank_keys(ids)
        return torch.stack([self._bank[k][2] for k in keys])[inverse]

    def _developed(self, ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Developed states for ``ids`` from the bank: (state (15, M), newest-first delay history (5, K, M))."""
        keys, inv = self._bank_keys(ids)
        k_len = self.buf.shape[1]
        xs = torch.stack([self._bank[k][0] for k in keys])                           # (U, S, 15)
        hs = torch.stack([_fit_rows(self._bank[k][1], k_len) for k in keys])         # (U, S, 5, K)
        n_snap = xs.shape[1]
        u = rng.uniform(self.seeds[ids], self.reset_count[ids], _STREAM_SNAPSHOT)
        snap = torch.clamp((u * n_snap).long(), max=n_snap - 1)
        return xs[inv, snap].T.contiguous(), hs[inv, snap].permute(1, 2, 0).contiguous()

    def _fill_bank(self, keys: list[tuple], phys: torch.Tensor) -> None:
        """Warm up one plant per distinct parameter set (batched) and store developed-state snapshots."""
        cfg = self.cfg
        per_env = {name: phys[:, i] for i, name in enumerate(dyn.PHYSICAL_FIELDS)}
        m = len(keys)
        warm = SurrogatePlant(cfg, num_envs=m, device=self.device, per_env=per_env, buffer_len=self.buf.shape[1])
        zeros = torch.zeros(2, m, dtype=self.dtype, device=self.device)
        n_warm = max(1, int(round(cfg.warmup_s / self.control_dt)))
        n_base = min(n_warm, int(round(30.0 / self.control_dt)))
        sq = torch.zeros(m, 2, dtype=torch.float64, device=self.device)
        for i in range(n_warm):
            warm._advance(zeros)
            if i >= n_warm - n_base:
                sq += warm.true_y_over_d.double().pow(2)
        base = (sq / n_base).sqrt().to(self.dtype)
        n_snap = int(cfg.bank_snapshots)
        gap = max(1, int(round(cfg.bank_extra_s / self.control_dt / n_snap)))
        xs, hs = [], []
        k_len = warm.buf.shape[1]
        for _ in range(n_snap):
            for _ in range(gap):
                warm._advance(zeros)
            pos = (warm.head - torch.arange(k_len, device=self.device)) % k_len
            xs.append(warm.x.T.clone())
            hs.append(warm.buf[:, pos].permute(2, 0, 1).clone())                     # (M, 5, K) newest first
        xs_t, hs_t = torch.stack(xs, 1), torch.stack(hs, 1)                            # (M, S, 15), (M, S, 5, K)
        for i, key in enumerate(keys):
            self._bank[key] = (xs_t[i], hs_t[i], base[i])

    # ------------------------------------------------------------------------------------------------ checkpoints
    _STATE = ("x", "buf", "p", "seeds", "step_count", "reset_count", "clip_count", "time_s", "_k")

    def state_dict(self) -> dict:
        """Everything that determines the future of the plant (state, delay line, parameters, RNG counters)."""
        d = {k: getattr(self, k).clone() for k in self._STATE}
        d["head"] = self.head
        return d

    def load_state_dict(self, d: dict) -> None:
        """Restore :meth:`state_dict` (same num_envs); the plant then continues bit for bit."""
        if d["x"].shape != self.x.shape:
            raise ConfigError(f"Plant state of shape {tuple(d['x'].shape)} does not fit this plant "
                              f"({tuple(self.x.shape)}): the checkpoint was made with another env.num_envs.")
        for k in self._STATE:
            setattr(self, k, d[k].clone().to(self.device))
        self.head = int(d["head"])

    # ------------------------------------------------------------------------------------------------ views
    @property
    def state(self) -> torch.Tensor:
        """The full state, Shape (num_envs, 15) (rows of dynamics.py's docstring as columns)."""
        return self.x.T

    @property
    def true_y_over_d(self) -> torch.Tensor:
        """Noise-free displacements Y/D (upstream, downstream). Shape (num_envs, 2)."""
        return self.x[[0, 4]].T

    @property
    def rpm(self) -> torch.Tensor:
        """Noise-free motor speeds [rpm]. Shape (num_envs, 2)."""
        return self.x[[8, 9]].T / dyn.RPM_TO_RAD_S


def _fit_rows(hist: torch.Tensor, k_len: int) -> torch.Tensor:
    """Trim or pad (repeating the oldest row) a newest-first history (S, 5, K') to K rows."""
    if hist.shape[-1] >= k_len:
        return hist[..., :k_len]
    return torch.cat((hist, hist[..., -1:].expand(*hist.shape[:-1], k_len - hist.shape[-1])), dim=-1)


def control_period(cfg: PlantCfg) -> float:
    """The control step [s] of a plant config (substeps * dt_s)."""
    return cfg.substeps * cfg.dt_s


__all__ = ["SurrogatePlant", "PlantStep", "control_period"]
