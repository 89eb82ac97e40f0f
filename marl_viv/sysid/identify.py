"""``python -m marl_viv.identify RUN``: fit the surrogate's uncertain parameters to a probe run's logs.

Thousands of candidate parameter sets run in one batch on the plant, each through the probe's exact command
sequence from developed uncontrolled starts, and are compared with the log on statistics that survive phase drift:
per segment each cylinder's Y/D RMS, each motor's rpm RMS and the dominant frequencies; the steps' offsets and the
driven motor's rpm 0.1-0.3 s after the step (its lag); the spins' Magnus offsets; and from the still-water decay
each cylinder's natural frequency (zero crossings) and damping ratio (the slope of log RMS). The model runs on the
device's clock (:func:`device_schedule`) and replays the log's latency and any abort's recovery. Each statistic is
scaled by its own chaotic spread over 16 developed starts (the loss: a mean squared z-score). CMA-ES (``cma``) fits
``RANGES`` in two stages (the decay's f_n and zeta, then the motor, c_r, Magnus); ``plant.KEY=VALUE`` holds the known.

The output FILE is a plant override (``plant: {...}``, and the verdict as ``fit:``) for ``train --plant FILE``;
FILE.json holds the residual of each statistic group, how well each parameter is determined, the verdict and its
reasons (:func:`verdict`), and on the emulator the true values and the fitted plant's open-loop response error.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import torch

from marl_viv.config import PlantCfg, load_config
from marl_viv.errors import ConfigError
from marl_viv.plant.surrogate import SurrogatePlant
from marl_viv.rig.steplog import read_jsonl
from marl_viv.run_dir import read_json

# the fitted parameters and their search ranges: (low, high) as factors of the search centre (log-uniform), or as
# absolute bounds (uniform) where the nominal value is 0. The centre is the closed-form estimate from the probe where
# it gives one (:func:`priors`), the nominal (or held) value otherwise; the ranges hold the wide priors of the random
# twins (config.TWIN_PRIORS) with a margin: a channel is not chosen to fit the model
RANGES = {"fn_up_hz": (1 / 1.5, 1.5), "fn_down_hz": (1 / 1.5, 1.5), "zeta_up": (1 / 5, 5), "zeta_down": (1 / 5, 5),
          "motor_tau_s": (1 / 3, 3), "motor_max_rpm_up": (1 / 1.5, 1.5), "motor_max_rpm_down": (1 / 1.5, 1.5),
          "motor_deadband": ("abs", 0.0, 0.15), "rotation_forcing_cr": (1 / 2.2, 2.2), "magnus_k": (1 / 2.2, 2.2)}
PARAMS = tuple(RANGES)
STEPS_PROFILE = (0.02, 0.05, 0.1, 0.2, 0.4)
RPM_SCALE = 600.0
STARTS = 4                # developed starts averaged per candidate
SPREAD_STARTS = 16        # starts that measure each statistic's spread
START_SPAN_S = 60.0       # the starts sample the developed flow over this long (bank_extra_s)
FLOOR_REL, FLOOR_ABS = 0.01, 0.002     # the least spread a statistic is given: 1 % of it plus 0.002
DECAY_FLOOR_REL = 0.0002                 # of a still-water decay's frequency and damping: 0.02 % of it
STRUCTURAL = ("fn_up_hz", "fn_down_hz", "zeta_up", "zeta_down")   # fitted to the still-water decay first
DECAY_GENERATIONS, DECAY_POPSIZE = 40, 16      # the decay's own stage: at most 40 generations (fewer if asked)


@dataclasses.dataclass
class ProbeLog:
    """A probe's commands and measurements, tick by tick, and its segments.

    actions, y, rpm: Shape (S, 2) each (PWM commands, Y/D, rpm); segments: probe.json's segment dicts with
    ``start`` and ``stop`` indices into the ticks; dt: the control period [s]; plant: the emulator's true
    parameters (None on a physical rig); times: Shape (S,), when the device sampled each measurement [s] (its
    telemetry clock ``t_dev_us``), None where the log lacks it.
    """

    actions: torch.Tensor
    y: torch.Tensor
    rpm: torch.Tensor
    segments: list
    dt: float
    plant: dict | None
    times: torch.Tensor | None = None


def read_probe(run: Path) -> ProbeLog:
    """The ProbeLog of a probe run directory (probe.json and its step logs)."""
    path = Path(run) / "probe.json"
    if not path.exists():
        raise ConfigError(f"{str(run)!r} has no probe.json: pass a directory written by python -m marl_viv.rig probe "
                          f"--run-dir RUN.")
    fix = "Run the probe again into a new --run-dir (python -m marl_viv.rig probe)."
    meta = read_json(path, "The probe's record", fix)
    seg_keys = {"kind", "first_step", "steps"}
    bad = ("it is not a JSON object" if not isinstance(meta, dict) else
           "it has no 'control_dt_s' number" if not isinstance(meta.get("control_dt_s"), (int, float)) else
           "its 'segments' is not a non-empty list" if not isinstance(meta.get("segments"), list)
           or not meta["segments"] else
           next((f"segment {i} lacks {sorted(seg_keys - set(sg))}" for i, sg in enumerate(meta["segments"])
                 if not isinstance(sg, dict) or not seg_keys <= set(sg)), None))
    if bad:
        raise ConfigError(f"{str(path)!r} is not a probe record: {bad} (python -m marl_viv.rig probe writes "
                          f"control_dt_s and segments with kind, first_step and steps). {fix}")
    lines = {r["step"]: r for p in sorted((Path(run) / "episodes").glob("*.jsonl")) for r in read_jsonl(p)
             if "step" in r}
    for r in lines.values():
        shaped = all(isinstance(r.get(k), list) and len(r[k]) == 2 for k in ("y_over_d", "rpm"))
        if not shaped:
            raise ConfigError(f"{str(run)!r}: the step log's line of step {r['step']} has y_over_d "
                              f"{r.get('y_over_d')!r} and rpm {r.get('rpm')!r}; a step line holds two of each. The "
                              f"step log is damaged. {fix}")
    acts, ys, rpms, segs, times = [], [], [], [], []
    for seg in meta["segments"]:
        start = len(acts)
        for step in range(seg["first_step"], seg["first_step"] + seg["steps"]):
            rec, nxt = lines.get(step), lines.get(step + 1)
            if rec is None or nxt is None:
                raise ConfigError(f"{str(run)!r}: the step log lacks step {step} of the probe (a killed probe?). Run "
                                  f"the probe again.")
            acts.append(rec.get("action", [0.0, 0.0]))   # an aborted tick sent no command: the device was DISARMed
            ys.append(nxt["y_over_d"])          # the measurement that followed the command
            rpms.append(nxt["rpm"])
            times.append(nxt.get("t_dev_us"))
        segs.append({**seg, "start": start, "stop": len(acts)})
        if seg["kind"] == "step":
            segs[-1]["delay_s"] = _step_delays(lines, seg["first_step"], float(meta["control_dt_s"]))
    as_t = lambda v: torch.tensor(v, dtype=torch.float64)   # noqa: E731
    # the device's clock of each measurement: the host reads the newest telemetry frame (50 Hz), so a sample is now
    # and then one frame (20 ms) older than its tick
    t = as_t(times) * 1e-6 if all(v is not None for v in times) else None
    return ProbeLog(as_t(acts), as_t(ys), as_t(rpms), segs, float(meta["control_dt_s"]), meta.get("plant"), t)


def _step_delays(lines: dict, first: int, dt: float) -> list[float]:
    """How much less than 0.1, 0.2, 0.3 s the motor had between a step's command taking effect and the three samples
    after it [s] (the model applies a command and samples exactly dt apart); zeros where the log has no timestamps.

    Timed on the device's clock where the log has it: the command's confirmation (the next line's ``prev``) carries
    the device time the firmware applied it, and each sample its frame's device time. The host's clock (the
    command's send to the sample's receipt) adds both transits and the frame's age, which a loaded or time-scaled
    link stretches (the motor seems to have had longer, so the lag comes out high); on an idle 2-core machine at 5x
    the two differed by at most 5.4 ms. The host's times are the fallback for a log without device stamps."""
    t_cmd = lines[first].get("t_cmd_tx")
    t_cmd_dev = (lines.get(first + 1, {}).get("prev") or {}).get("t_cmd_dev_us")
    out = []
    for j in range(3):
        nxt = lines.get(first + j + 1, {})
        t_dev, t_obs = nxt.get("t_dev_us"), nxt.get("t_obs_rx")
        if t_cmd_dev is not None and t_dev is not None:
            elapsed = ((int(t_dev) - int(t_cmd_dev)) & 0xFFFFFFFF) / 1e6      # the device clock wraps at 2^32 us
            elapsed = elapsed if elapsed < 2.0 ** 31 / 1e6 else 0.0          # the sample predates the command
        elif t_cmd is not None and t_obs is not None:
            elapsed = t_obs - t_cmd
        else:
            out.append(0.0)
            continue
        out.append(min(max(0.0, dt * (j + 1) - elapsed), dt * (j + 1)))
    return out


def peak_frequency(x: torch.Tensor, dt: float) -> torch.Tensor:
    """The dominant frequency [Hz] of traces x (M, N, C), refined to the power centroid of the 5 bins around the
    spectral peak (a continuous figure, where the peak bin alone moves in steps of 1 / (4 N dt)). Shape (M, C)."""
    n = x.shape[1]
    power = torch.fft.rfft(x - x.mean(1, keepdim=True), dim=1, n=4 * n).abs().pow(2)       # (M, F, C)
    freqs = torch.fft.rfftfreq(4 * n, dt, dtype=x.dtype)
    k = power[:, 1:].argmax(1) + 1                                                        # (M, C), no DC
    idx = (k[:, None, :] + torch.arange(-2, 3, device=x.device)[None, :, None]).clamp(0, power.shape[1] - 1)
    w = power.gather(1, idx)
    return (w * freqs[idx]).sum(1) / w.sum(1).clamp_min(1e-30)


DECAY_SKIP_S, DECAY_WINDOWS = 10.0, 5      # the decay's first 10 s are skipped (the water comes to rest)


def crossing_frequency(x: torch.Tensor, dt: float, times: torch.Tensor | None = None) -> torch.Tensor:
    """The frequency [Hz] of oscillations x (M, N, C) from their upward zero crossings (linearly interpolated
    between samples): 1 over the least-squares slope of crossing time against crossing number. Over a free decay of
    50 s it resolves a few 1e-5 of f_n, where the spectral peak of :func:`peak_frequency` resolves about 1e-3.

    ``times`` (N,) [s]: when each sample was taken (a log's device clock); None: every ``dt``. A sample one
    telemetry frame (20 ms) older than its tick next to the first or the last crossing moved the old estimate (the
    cycles between those two over the time between them) by 0.04 % over 50 s: a rig's f_n came out 0.035 % high on
    both cylinders. Shape (M, C); 0 where a trace crosses upwards fewer than twice (no oscillation to time)."""
    x = x - x.mean(1, keepdim=True)
    a, b = x[:, :-1], x[:, 1:]
    up = (a < 0) & (b >= 0)                                                        # (M, N-1, C)
    ts = torch.arange(x.shape[1], dtype=x.dtype) * dt if times is None else times.to(x.dtype)
    t0, t1 = ts[:-1][None, :, None], ts[1:][None, :, None]
    t = t0 + (t1 - t0) * a / (a - b).where(up, torch.ones_like(a))
    n = up.sum(1)                                                                  # (M, C)
    upf = up.to(x.dtype)
    j = upf.cumsum(1) - 1.0                                                        # the crossing's number
    mj = (j * upf).sum(1) / n.clamp_min(1)
    mt = (t.where(up, torch.zeros_like(t))).sum(1) / n.clamp_min(1)
    dj, dtt = (j - mj[:, None]) * upf, (t - mt[:, None]).where(up, torch.zeros_like(t))
    period = (dj * dtt).sum(1) / dj.pow(2).sum(1).clamp_min(1e-12)
    return torch.where(n >= 2, 1.0 / period.clamp_min(dt), torch.zeros_like(period))


def _decay_record(y: torch.Tensor, dt: float) -> torch.Tensor:
    """A decay segment's record after its first DECAY_SKIP_S (a quarter of it at most)."""
    return y[:, min(int(round(DECAY_SKIP_S / dt)), y.shape[1] // 4):]


def decay_damping(y: torch.Tensor, dt: float, times: torch.Tensor | None = None) -> torch.Tensor:
    """The damping ratio [%] of free decays y (M, N, C) as a free-decay test reads it: the least-squares slope of
    log RMS over DECAY_WINDOWS windows after the first DECAY_SKIP_S (a quarter of the record at most), over 2 pi
    times the frequency of the zero crossings (``times``: see :func:`crossing_frequency`); 0 where there is no
    oscillation. Shape (M, C)."""
    x = _decay_record(y, dt)
    times = None if times is None else _decay_record(times[None, :, None], dt)[0, :, 0]
    w = x.shape[1] // DECAY_WINDOWS
    x = x[:, :w * DECAY_WINDOWS] - x.mean(1, keepdim=True)
    rms = x.reshape(x.shape[0], DECAY_WINDOWS, w, -1).pow(2).mean(2).sqrt().clamp_min(1e-9)   # (M, K, C)
    # each window's centre in time: by the log's sample times where given (a device that fell behind its host's
    # ticks, or stale samples, space them unevenly), every dt otherwise
    t = ((torch.arange(DECAY_WINDOWS, dtype=y.dtype) + 0.5) * w * dt if times is None else
         times[:w * DECAY_WINDOWS].to(y.dtype).reshape(DECAY_WINDOWS, w).mean(1))
    t = (t - t.mean())[None, :, None]
    slope = (t * rms.log()).sum(1) / t.pow(2).sum()
    f = crossing_frequency(x, dt, None if times is None else times[:x.shape[1]])
    return torch.where(f > 0, -100.0 * slope / (2 * torch.pi * f.clamp_min(1e-9)), torch.zeros_like(f))


NOISE_WINDOW_S = 5.0       # the decay's record is split into windows this long for the noise estimate


def noise_estimate(log: ProbeLog, base: PlantCfg) -> float | None:
    """The displacement sensor's noise sigma [D] from the still-water decay: in each 5 s window of its record, the
    residual of a least-squares fit of a slowly varying oscillation at the decay's frequency (a cosine and sine
    with a linear envelope, and an offset), less the quantisation's q^2 / 12, averaged over windows and both
    cylinders. None without a decay. On the plant's own decays it comes within 2 % of the true sigma."""
    dec = next((sg for sg in log.segments if sg["kind"] == "decay"), None)
    if dec is None:
        return None
    y = _decay_record(log.y[None, dec["start"]:dec["stop"]], log.dt)[0]
    n = y.shape[0]
    times = (torch.arange(n, dtype=torch.float64) * log.dt if log.times is None else
             _decay_record(log.times[None, dec["start"]:dec["stop"], None], log.dt)[0, :, 0].double())
    f = crossing_frequency(y[None], log.dt, times)[0]
    w = int(round(NOISE_WINDOW_S / log.dt))
    var = []
    for j in range(2):
        if f[j] <= 0:
            continue
        om = 2 * np.pi * float(f[j])
        for a in range(0, n - w + 1, w):
            t = times[a:a + w] - times[a]                   # the samples' own times (a log's device clock)
            basis = torch.stack([torch.ones_like(t), torch.cos(om * t), torch.sin(om * t), t * torch.cos(om * t),
                                 t * torch.sin(om * t)], 1)
            seg = y[a:a + w, j:j + 1]
            r = seg - basis @ torch.linalg.lstsq(basis, seg).solution
            var.append(float(r.pow(2).sum()) / (w - basis.shape[1]))
    if not var:
        return None
    return float(np.sqrt(max(np.mean(var) - base.sensor_quant ** 2 / 12.0, 0.0)))


def priors(log: ProbeLog) -> dict:
    """Closed-form estimates from the probe, made before any optimisation: {name: (value, how)}. They set the
    search centre of each parameter they estimate.

    - natural frequencies and damping ratios from the still-water decay (zero crossings; the slope of log RMS,
      which a free-decay test reads as the logarithmic decrement);
    - the motor lag from the steps: the first two rpm samples after each step against the rpm it settles at, by
      the first-order law rpm(t) = final (1 - exp(-(t - latency) / tau)), the median over steps;
    - the top speeds from the spins: the mean |rpm| at full command.
    """
    out = {}
    dec = next((sg for sg in log.segments if sg["kind"] == "decay"), None)
    if dec is not None:
        yy = log.y[None, dec["start"]:dec["stop"]]
        ts = None if log.times is None else log.times[dec["start"]:dec["stop"]]
        rec = None if ts is None else _decay_record(ts[None, :, None], log.dt)[0, :, 0]
        f = crossing_frequency(_decay_record(yy, log.dt), log.dt, rec)[0]
        z = decay_damping(yy, log.dt, ts)[0] / 100.0
        for j, cyl in enumerate(("up", "down")):
            if f[j] > 0:
                out[f"fn_{cyl}_hz"] = (float(f[j]), "zero crossings of the still-water decay")
            if z[j] > 0:
                out[f"zeta_{cyl}"] = (float(z[j]), "logarithmic decrement of the still-water decay")
    taus = []
    for sg in log.segments:
        if sg["kind"] != "step":
            continue
        n, rr = sg["stop"] - sg["start"], log.rpm[sg["start"]:sg["stop"], sg["motor"]]
        final = float(rr[n // 2 - 5:n // 2 - 1].mean())
        for j, late in enumerate(sg.get("delay_s", (0.0, 0.0))[:2]):
            r, t = float(rr[j]) / final if abs(final) > 20 else 0.0, log.dt * (j + 1) - late
            if 0.05 < r < 0.98 and t > 0:
                taus.append(-t / np.log(1.0 - r))
    if taus:
        out["motor_tau_s"] = (float(np.median(taus)), "first-order rise of the rpm after the steps")
    for motor, name in enumerate(("motor_max_rpm_up", "motor_max_rpm_down")):
        tops = [float(log.rpm[sg["start"] + 10:sg["stop"], motor].abs().mean()) / abs(sg["amp"])
                for sg in log.segments if sg["kind"] == "spin" and sg["motor"] == motor and sg["amp"]]
        if tops:
            out[name] = (float(np.mean(tops)), "mean rpm of the spins at full command")
    return out


def statistics(y: torch.Tensor, rpm: torch.Tensor, segments: list, dt: float,
               tau: torch.Tensor | None = None, times: torch.Tensor | None = None) -> torch.Tensor:
    """The fit's statistics of batched traces y, rpm (M, S, 2). Returns Shape (M, F).

    ``tau`` (M,) [s]: the motor lag of simulated traces; with it, each step's three samples are moved to the log's
    effective sample times (``delay_s``) by the first-order motor law. None for the log itself.
    ``times`` (S,) [s]: a log's sample times (ProbeLog.times), which the decay's zero crossings are timed by; None:
    every ``dt`` (simulated traces).
    """
    out = []
    for seg in segments:
        yy, rr = y[:, seg["start"]:seg["stop"]], rpm[:, seg["start"]:seg["stop"]]
        n = yy.shape[1]
        out.append(yy[:, n // 2:].pow(2).mean(1).sqrt())
        out.append(rr.pow(2).mean(1).sqrt() / RPM_SCALE)
        if seg["kind"] == "decay":     # the still-water natural frequencies, then the damping ratios
            ts = None if times is None else times[seg["start"]:seg["stop"]]
            rec = None if ts is None else _decay_record(ts[None, :, None], dt)[0, :, 0]
            out += [crossing_frequency(_decay_record(yy, dt), dt, rec), decay_damping(yy, dt, ts)]
        else:
            out.append(peak_frequency(yy, dt))
        if seg["kind"] == "step":
            out.append(yy[:, min(10, n // 4):n // 2].mean(1))  # the offset under constant rotation, after 1 s
            r = rr[:, 0:3, seg["motor"]]                      # 0.1 to 0.3 s after the step: the lag
            if tau is not None and any(seg.get("delay_s", ())):
                # where the motor settles: the end of the step's on half (the probe's step turns off half-way)
                final = rr[:, n // 2 - 5:n // 2 - 1, seg["motor"]].mean(1, keepdim=True)
                delay = torch.tensor(seg["delay_s"], dtype=r.dtype)
                r = final + (r - final) * torch.exp(delay[None] / tau[:, None].to(r.dtype))
            out.append(r / RPM_SCALE)
        if seg["kind"] == "spin":
            out.append(yy[:, min(20, n // 4):].mean(1))      # the Magnus offset, from 2 s on
    return torch.cat([o.reshape(o.shape[0], -1) for o in out], 1)


def statistic_groups(segments: list) -> list[str]:
    """The group of each column of :func:`statistics`: y_rms, rpm_rms, frequency, decay, step_y_mean, step_rpm or
    spin_y_mean."""
    out = []
    for seg in segments:
        # the still-water frequencies belong to the decay: a free decay gives f_n far more precisely than a flow
        out += ["y_rms"] * 2 + ["rpm_rms"] * 2 + (["decay"] * 4 if seg["kind"] == "decay" else ["frequency"] * 2)
        out += ["step_y_mean"] * 2 + ["step_rpm"] * 3 if seg["kind"] == "step" else []
        out += ["spin_y_mean"] * 2 if seg["kind"] == "spin" else []
    return out


def simulate(values: np.ndarray, log: ProbeLog, base: PlantCfg, seed: int = 0,
             starts: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """Run the probe's commands on ``starts`` plants per row of ``values`` (M, len(PARAMS)), from developed
    uncontrolled starts (start r draws with seed ``seed + r``), on the device's clock (:func:`device_schedule`), and
    read each tick's measurement where the log's was taken. Returns y, rpm: Shape (M * starts, S, 2), the starts of a
    row next to each other."""
    values = np.repeat(values, starts, axis=0)
    m = values.shape[0]
    per_env = {k: torch.as_tensor(values[:, i]) for i, k in enumerate(PARAMS)}
    plant = SurrogatePlant(base, num_envs=m, per_env=per_env, seed=seed)
    # every candidate gets the same noise streams and start draws: its loss is a function of its parameters alone,
    # not of its place in the batch (the default stream seed + k would let CMA-ES select lucky noise)
    plant.reset(seed=(seed + torch.arange(starts, dtype=torch.int64)).repeat(m // starts))
    grid, pick, _ = device_schedule(log)
    still = min((seg["start"] for seg in log.segments if seg["kind"] == "decay"), default=None)   # the pump stops
    acts, off = log.actions.to(plant.dtype), torch.zeros(2, dtype=plant.dtype)
    ys, rpms, flowing = [], [], True
    for k in grid:
        if flowing and still is not None and k >= still:
            plant.set_params(flow_on=0.0)
            flowing = False
        out = plant.step((acts[k] if k >= 0 else off)[None].expand(m, 2))
        ys.append(out.y_over_d)
        rpms.append(out.rpm)
    idx = torch.as_tensor(pick)
    return torch.stack(ys, 1).double()[:, idx], torch.stack(rpms, 1).double()[:, idx]


MAX_GAP_S = 10.0        # a longer pause inside a segment is not simulated beyond this
HOLD_S = 0.25           # the device holds a command this long without a newer one (the protocol's watchdog, wdt_ms)


def device_schedule(log: ProbeLog) -> tuple[list[int], list[int], torch.Tensor | None]:
    """The probe on the device's clock: which tick's command each control period of the simulation runs, and which
    simulated period's end state stands for each tick's measurement. Returns (grid, pick, times): ``grid`` (G,) the
    tick whose command a simulated period runs (-1: motors off), ``pick`` (S,) the period whose end state is tick
    k's measurement, ``times`` (S,) [s] when the simulation took it ((pick + 1) * dt; None without a device clock).

    Tick k's command holds from the measurement it answered to the next (``times[k-1]`` to ``times[k]``, the
    device clock), on the motors for HOLD_S at most (then the watchdog stops them; an aborted tick sent none, the
    device DISARMed); a simulated period runs the command in force at its midpoint. Without a device clock, or where
    the ticks keep the control period, this is one period per tick (a sample one telemetry frame stale rounds to its
    own tick). Each segment starts on its own first tick: a pause between segments is not simulated, and one inside a
    segment at most MAX_GAP_S. The still-water decay runs one period a tick (no commands: the clock only times its
    samples, which :func:`statistics` reads from ``times``).

    Left out, an abort's recovery of 0.36 s inside a sine put the rig's later segments into another branch of the
    downstream response than every simulated start (a 0.6 D amplitude where the model said 0.39; the loss 3.3 where a
    probe without an abort ends at 0.2 to 0.3). And one period per tick had been assumed between aborts: on an
    emulator at x5 whose process the host starved, the device ran 9.1 s of flow over one segment's 100 ticks and
    11.6 s over another, and the spectral frequencies of those segments read 9 to 28 % off the model's (twin_flow:
    RMS z-score 4.9 at the twin's true parameters, a good fit called poor).
    """
    s, dt = len(log.actions), log.dt
    if log.times is None:
        return list(range(s)), list(range(s)), None
    t, firsts = log.times.tolist(), {seg["start"] for seg in log.segments}
    # the still-water decay sends no commands: its ticks are one period each, and its statistics are timed by each
    # side's own clock (the log's samples by the device's, the model's by its periods)
    still = {k for seg in log.segments if seg["kind"] == "decay" for k in range(seg["start"], seg["stop"])}
    grid, pick, now = [], [], 0.0
    for k in range(s):
        end = now + (dt if k == 0 or k in firsts or k in still else min(max(t[k] - t[k - 1], 0.0), MAX_GAP_S))
        while (len(grid) + 0.5) * dt < end:
            grid.append(k if (len(grid) + 0.5) * dt < now + HOLD_S else -1)
        pick.append(min(max(int(round(end / dt)) - 1, 0), max(len(grid) - 1, 0)))
        now = end
    return grid, pick, torch.tensor([(p + 1) * dt for p in pick], dtype=torch.float64)


def start_statistics(values: np.ndarray, log: ProbeLog, base: PlantCfg, starts: int, seed: int) -> torch.Tensor:
    """The statistics of the probe simulated for each row of ``values`` (M, len(PARAMS)) from each of ``starts``
    developed starts of ``base``. Shape (M, starts, F)."""
    y, rpm = simulate(values, log, base, seed, starts)
    tau = torch.as_tensor(np.repeat(values[:, PARAMS.index("motor_tau_s")], starts))
    times = device_schedule(log)[2]         # when the simulation took each measurement (the decay's clock)
    return statistics(y, rpm, log.segments, log.dt, tau, times).reshape(values.shape[0], starts, -1)


class Fit:
    """The loss of candidate parameter sets against one probe log (see the module docstring)."""

    def __init__(self, log: ProbeLog, base: PlantCfg, seed: int = 0, starts: int = STARTS):
        self.log, self.seed, self.starts = log, seed, starts
        self.base = dataclasses.replace(base, bank_extra_s=START_SPAN_S)
        self.target = statistics(log.y[None], log.rpm[None], log.segments, log.dt, times=log.times)[0]
        self.log_scale = np.array([RANGES[k][0] != "abs" for k in PARAMS])
        lo, hi = [], []
        for k in PARAMS:
            r, v = RANGES[k], getattr(base, k)
            lo.append(r[1] if r[0] == "abs" else np.log(v * r[0]))
            hi.append(r[2] if r[0] == "abs" else np.log(v * r[1]))
        self.lo, self.hi = np.array(lo), np.array(hi)
        # each statistic's spread over developed starts, at the nominal parameters: the log is one such start and
        # a candidate the mean of ``starts`` of them, so their difference has variance spread^2 (1 + 1 / starts)
        nominal = np.array([[getattr(base, k) for k in PARAMS]])
        self.spread = self.stats(nominal, SPREAD_STARTS, seed + 1000).std(1)[0]
        decay = torch.tensor([g == "decay" for g in statistic_groups(log.segments)])
        floor = torch.where(decay, DECAY_FLOOR_REL * self.target.abs() + 1e-5,
                            FLOOR_REL * self.target.abs() + FLOOR_ABS)
        self.scale = (self.spread.pow(2) * (1.0 + 1.0 / starts) + floor.pow(2)).sqrt()

    def stats(self, values: np.ndarray, starts: int, seed: int) -> torch.Tensor:
        """The statistics of each row of ``values`` from each of ``starts`` starts. Shape (M, starts, F)."""
        return start_statistics(values, self.log, self.base, starts, seed)

    def decode(self, x: np.ndarray) -> np.ndarray:
        """Search coordinates in [0, 1] -> parameter values."""
        v = self.lo + np.clip(x, 0.0, 1.0) * (self.hi - self.lo)
        return np.where(self.log_scale, np.exp(v), v)

    def losses(self, values: np.ndarray, columns: torch.Tensor | None = None) -> torch.Tensor:
        """Mean squared z-score of each row of ``values`` (its mean over the starts against the log), over the
        statistics ``columns`` (a bool mask; None: all). Shape (M,)."""
        s = self.stats(values, self.starts, self.seed).mean(1)
        z = ((s - self.target) / self.scale).pow(2)
        return (z if columns is None else z[:, columns]).mean(1)

    def pin(self, values: dict) -> None:
        """Hold the parameters of ``values`` at those values in every later decode (the search ignores them)."""
        for k, v in values.items():
            i = PARAMS.index(k)
            self.lo[i] = self.hi[i] = np.log(v) if self.log_scale[i] else v

    def residuals(self, values: np.ndarray) -> dict:
        """RMS z-score (the difference over each statistic's spread) of all statistics and of each group
        (statistic_groups) at one parameter set."""
        s = self.stats(values[None], self.starts, self.seed).mean(1)
        r = ((s - self.target) / self.scale)[0]
        groups = statistic_groups(self.log.segments)
        out = {"all": float(r.pow(2).mean().sqrt())}
        for g in dict.fromkeys(groups):
            mask = torch.tensor([x == g for x in groups])
            out[g] = float(r[mask].pow(2).mean().sqrt())
        return out


def _decode_subset(f: Fit, idx: list[int], x) -> np.ndarray:
    """Search coordinates in [0, 1] of the parameters ``idx`` of PARAMS -> their values."""
    lo, hi = f.lo[idx], f.hi[idx]
    v = lo + np.clip(np.asarray(x), 0.0, 1.0) * (hi - lo)
    return np.where(f.log_scale[idx], np.exp(v), v)


def _centred(log: ProbeLog, base: PlantCfg, given: frozenset) -> tuple:
    """``base`` with the closed-form priors (those the user did not give) as search centres and the sensor noise
    estimated from the decay; returns (that plant, the priors, the noise estimate or None)."""
    est = {k: v for k, v in priors(log).items() if k not in given}
    noise = None if "sensor_noise_std" in given else noise_estimate(log, base)
    return (dataclasses.replace(base, **{k: v for k, (v, _) in est.items()},
                                **({} if noise is None else {"sensor_noise_std": noise})), est, noise)


def _why_kept(k: str, est: dict) -> str:
    """Why parameter ``k`` keeps its search centre in the plant file."""
    return (f"moving it by 40 % raises the loss's chi-square sum by less than {INFO_CHI2:g}, and so does its search "
            f"centre: the probe carries no information about it; kept at " + (
                f"its closed-form estimate ({est[k][1]})" if k in est else "its nominal or given value"))


def _why_weak(centre: float, rise: float) -> str:
    """Why an undetermined parameter keeps the fit's value: its search centre is far worse."""
    return (f"weakly determined: moving it by 40 % raises the loss's chi-square sum by less than {INFO_CHI2:g}, but "
            f"its search centre ({centre:.4g}) raises it by {rise:.3g}: the data prefer the fit's value, written")


BEYOND = 0.2          # a parameter at a bound is tried this much (a factor) past it: do the data push it out?


def judge(f: Fit, best: np.ndarray, est: dict) -> dict:
    """What the plant file gets from the fit ``best`` (len(PARAMS),) and why: {"determined", "values" (array),
    "kept_nominal", "kept_why", "weak", "beyond_bound"}.

    A parameter is kept at its search centre only when the data carry no information about it: moving it by 40 %
    (:func:`determination`) and moving it to the centre both raise the loss's chi-square sum by less than
    INFO_CHI2. One whose loss is flat around the fit but steep towards the centre is weakly determined and keeps
    the fit's value (``weak``: {name: the centre's rise}). Measured on random twin 7: c_r flat from 0.08 to 0.19
    around the fit's 0.136 (truth 0.162), the centre 0.3 moving 7 of 71 amplitudes by more than 10 %.

    ``beyond_bound``: {name: the change of the chi-square sum when a fitted parameter at a bound of its range
    (within AT_BOUND) is moved BEYOND past it}: negative by INFO_CHI2 or more, the data push it out of the range
    (the rig lies outside the prior, or the model trades it for a statistic it cannot reproduce: random twin 11's
    c_r, fitted 41 % low at its bound, truth 0.23 inside the range); otherwise the bound does not bind.
    """
    det = determination(f, best)
    n_stats = int(f.target.numel())
    loss0 = float(f.losses(best[None])[0])
    centre = np.array([getattr(f.base, k) for k in PARAMS])
    undetermined = [k for k in PARAMS if det[k] is None]
    rows = [np.where(np.arange(len(PARAMS)) == PARAMS.index(k), centre, best) for k in undetermined]
    rise = dict(zip(undetermined, (n_stats * (f.losses(np.array(rows)) - loss0)).tolist())) if rows else {}
    weak = {k: r for k, r in rise.items() if r >= INFO_CHI2}
    kept = [k for k in undetermined if k not in weak]
    values = np.where([k in kept for k in PARAMS], centre, best)
    ends, rows = [], []
    for i, k in enumerate(PARAMS):
        if not f.log_scale[i] or f.lo[i] == f.hi[i]:
            continue               # an absolute range (the deadband) starts at its physical minimum, 0
        x = (np.log(best[i]) - f.lo[i]) / (f.hi[i] - f.lo[i])
        if x <= AT_BOUND or x >= 1 - AT_BOUND:
            v = best.copy()
            v[i] *= (1 - BEYOND) if x <= AT_BOUND else (1 + BEYOND)
            ends.append(k)
            rows.append(v)
    beyond = dict(zip(ends, (n_stats * (f.losses(np.array(rows)) - loss0)).tolist())) if rows else {}
    why = {k: _why_kept(k, est) for k in kept}
    why.update({k: _why_weak(float(centre[PARAMS.index(k)]), r) for k, r in weak.items()})
    return {"determined": det, "values": values, "kept_nominal": kept, "kept_why": why, "weak": weak,
            "beyond_bound": beyond}


def fit(log: ProbeLog, base: PlantCfg | None = None, generations: int = 120, popsize: int = 32,
        seed: int = 0, given: frozenset = frozenset(), start: dict | None = None) -> dict:
    """Fit PARAMS to ``log`` with CMA-ES. Returns {"values", "loss", "determined", "residuals", "evaluations",
    "fitted", "fitted_loss", "kept_nominal", "kept_why", "weak", "beyond_bound", "from_decay", "priors", "centre",
    "sensor_noise_std"}.

    Search centres: the closed-form priors unless the user gave the key (``given``); the decay's noise estimate is
    held (:func:`_centred`). With a still-water decay, STRUCTURAL (``from_decay``) is fitted to it first and held.

    ``values`` are what the plant file gets (:func:`judge`): the fit, except that a parameter about which the data
    carry no information keeps its search centre, listed in ``kept_nominal`` with the reason in ``kept_why``.
    ``fitted`` and ``fitted_loss`` are CMA-ES's own best; ``loss`` and ``residuals`` are those of ``values``.
    ``start``: an earlier fit's best ({name: value}, its ``fitted``) judged again without a search (``evaluations``
    0): the same probe, base and seed give what the fit's own judgement would (CMA-ES is deterministic).
    """
    import cma

    base, est, noise = _centred(log, base or PlantCfg(), given)
    f = Fit(log, base, seed)
    decay = torch.tensor([g == "decay" for g in statistic_groups(log.segments)])
    structural = {}
    if start is not None:
        best = np.array([float(start[k]) for k in PARAMS])
        j = judge(f, best, est)
        fitted_loss = float(f.losses(best[None])[0])
        return _result(f, best, j, fitted_loss, 0, list(STRUCTURAL) if bool(decay.any()) else [], est, noise)
    if bool(decay.any()):
        # the still-water decay first, on its own statistics: it measures the structure alone (no flow, motors
        # off), as a free-decay test does. Held in the main fit, these cannot buy a better match of the flow's
        # chaotic statistics: left free there, f_n up moved +0.08 % off the decay's value (4 of its floors) and the
        # driven downstream amplitudes of the fitted plant differed from the twin's by up to 44 %.
        idx = [PARAMS.index(k) for k in STRUCTURAL]
        nominal = np.array([getattr(base, k) for k in PARAMS])

        def with_structure(xs):     # the nominal plant with the structural parameters of each candidate
            rows = np.repeat(nominal[None], len(xs), 0)
            for r, x in zip(rows, xs):
                r[idx] = _decode_subset(f, idx, x)
            return rows
        es = cma.CMAEvolutionStrategy([0.5] * len(idx), 0.2, {"popsize": DECAY_POPSIZE, "bounds": [0.0, 1.0],
                                                             "verbose": -9, "seed": seed + 1})
        for _ in range(min(DECAY_GENERATIONS, generations)):
            xs = es.ask()
            es.tell(xs, f.losses(with_structure(xs), decay).tolist())
        structural = dict(zip(STRUCTURAL, _decode_subset(f, idx, es.result.xbest).tolist()))
        ranges = f.lo.copy(), f.hi.copy()
        f.pin(structural)
    es = cma.CMAEvolutionStrategy([0.5] * len(PARAMS), 0.2, {"popsize": popsize, "bounds": [0.0, 1.0],
                                                              "verbose": -9, "seed": seed + 1})
    for _ in range(generations):
        xs = es.ask()
        es.tell(xs, f.losses(np.array([f.decode(x) for x in xs])).tolist())
    best = f.decode(es.result.xbest)
    if structural:
        f.lo, f.hi = ranges            # unpinned: the determination moves every parameter
    evaluations = generations * popsize + (min(DECAY_GENERATIONS, generations) * DECAY_POPSIZE if structural else 0)
    return _result(f, best, judge(f, best, est), float(es.result.fbest), evaluations, list(structural), est, noise)


def _result(f: Fit, best: np.ndarray, j: dict, fitted_loss: float, evaluations: int, from_decay: list, est: dict,
            noise: float | None) -> dict:
    """:func:`fit`'s report of the best ``best`` and its judgement ``j`` (:func:`judge`)."""
    values = j["values"]
    return {"values": dict(zip(PARAMS, values.tolist())), "loss": float(f.losses(values[None])[0]),
            "determined": j["determined"], "residuals": f.residuals(values), "evaluations": evaluations,
            "fitted": dict(zip(PARAMS, best.tolist())), "fitted_loss": fitted_loss,
            "kept_nominal": j["kept_nominal"], "kept_why": j["kept_why"], "weak": j["weak"],
            "beyond_bound": j["beyond_bound"], "from_decay": from_decay,
            "priors": {k: {"value": v, "from": how} for k, (v, how) in est.items()},
            "centre": {k: getattr(f.base, k) for k in PARAMS}, "sensor_noise_std": noise}




RESPONSE_WINDOWS, RESPONSE_STARTS = 8, 25     # the expected response: 8 stretches of developed flow, 25 starts each


def _expected(values: np.ndarray, log: ProbeLog, plant: PlantCfg, first_window: int, seed: int) -> torch.Tensor:
    """The expected statistics of the probe on ``plant`` with PARAMS set to ``values`` (len(PARAMS),): the mean over
    RESPONSE_WINDOWS consecutive stretches of START_SPAN_S of developed flow after a warm-up of warmup_s + START_SPAN_S
    ``first_window``, sampled by RESPONSE_STARTS starts per stretch (one bank over all the stretches: its snapshots
    are those of a bank per stretch, as the warm-up is deterministic). Shape (F,).

    One stretch is not enough: a bank's starts come from one minute of one trajectory, and the downstream amplitude
    of a driven segment varies by 30 to 50 % from start to start, so 16 starts of one bank differ from 16 starts of
    another by up to 25 % on the true plant itself."""
    n = RESPONSE_STARTS * RESPONSE_WINDOWS
    p = dataclasses.replace(plant, bank_extra_s=START_SPAN_S * RESPONSE_WINDOWS, bank_snapshots=n,
                            warmup_s=plant.warmup_s + START_SPAN_S * first_window)
    return start_statistics(values[None], log, p, n, seed).mean(1)[0]


def segment_label(seg: dict) -> str:
    """A probe segment's name: ``uncontrolled``, ``step up 0.5``, ``sine down 0.25 @ 1.35 Hz``, ``spin up -1``."""
    if seg["kind"] in ("uncontrolled", "decay"):
        return {"uncontrolled": "uncontrolled", "decay": "still-water decay"}[seg["kind"]]
    motor = ("up", "down")[seg["motor"]]
    if seg["kind"] in ("step", "spin"):
        return f"{seg['kind']} {motor} {seg['amp']:g}"
    return f"sine {motor} {seg['amp']:g} @ {seg['freq_hz']:g} Hz"


def response_error(f: Fit, values: np.ndarray, true_plant: PlantCfg, tolerance: float = 0.1) -> dict:
    """How far the fitted plant's open-loop responses to the probe are from the true plant's (an emulator's, all
    of its parameters, the unfitted ones included): the relative difference of the expected amplitude (:func:
    `_expected`) of every segment's Y/D RMS of each cylinder and rpm RMS of each driven motor (those above 0.02).

    Returns the largest and the mean difference, the count above ``tolerance`` and each amplitude
    (``per_segment``). ``floor_max`` / ``floor_mean``: the same comparison of the true plant with itself over other
    stretches of flow, the estimate's own noise.
    """
    true = dataclasses.replace(true_plant, bank_extra_s=START_SPAN_S)
    true_values = np.array([getattr(true, k) for k in PARAMS])
    fitted = _expected(values, f.log, f.base, 0, f.seed + 2000)
    truth = _expected(true_values, f.log, true, 0, f.seed + 2000)
    again = _expected(true_values, f.log, true, RESPONSE_WINDOWS, f.seed + 3000)
    names = []
    for seg in f.log.segments:
        lab = segment_label(seg)
        names += [(lab, "y_up"), (lab, "y_down"), (lab, "rpm_up"), (lab, "rpm_down"), (lab, "f_up"), (lab, "f_down")]
        names += [(lab, "zeta_up"), (lab, "zeta_down")] if seg["kind"] == "decay" else []
        names += [(lab, "y_mean_up"), (lab, "y_mean_down")] + [(lab, "step")] * 3 if seg["kind"] == "step" else []
        names += [(lab, "y_mean_up"), (lab, "y_mean_down")] if seg["kind"] == "spin" else []
    groups = statistic_groups(f.log.segments)
    keep = torch.tensor([g in ("y_rms", "rpm_rms") for g in groups]) & (truth.abs() > 0.02)
    rel = (fitted - truth).abs() / truth.abs()
    floor = ((again - truth).abs() / truth.abs())[keep]
    scale = torch.tensor([RPM_SCALE if g == "rpm_rms" else 1.0 for g in groups], dtype=truth.dtype)
    per = [{"segment": names[i][0], "amplitude": names[i][1], "fitted": round(float(fitted[i] * scale[i]), 5),
            "true": round(float(truth[i] * scale[i]), 5), "rel": round(float(rel[i]), 4)}
           for i in keep.nonzero().flatten().tolist()]
    return {"max": float(rel[keep].max()), "mean": float(rel[keep].mean()), "statistics": int(keep.sum()),
            "above_tolerance": int((rel[keep] > tolerance).sum()), "tolerance": tolerance,
            "floor_max": float(floor.max()), "floor_mean": float(floor.mean()), "per_segment": per}


INFO_CHI2 = 9.0       # a parameter is determined where moving it raises the loss's chi-square sum by this much


def determination(f: Fit, best: np.ndarray) -> dict:
    """Per parameter: the smallest relative change d (of STEPS_PROFILE) at which the data's information about it
    shows, with the others held at the fit: the loss's curvature term, the mean of the increases at +d and -d
    times the number of statistics (a chi-square sum, each statistic's difference in units of its own spread),
    reaches INFO_CHI2. None where even 40 % does not: the probe carries no information about the parameter.
    Judged by the increase and not by its ratio to the loss, so a misfit elsewhere (a large loss) does not hide a
    well-determined parameter; the mean of both signs cancels the slope of a fit that has not quite converged."""
    rows, index = [], []
    for i in range(len(PARAMS)):
        for d in STEPS_PROFILE:
            for sign in (-1.0, 1.0):
                v = best.copy()
                v[i] = v[i] * (1.0 + sign * d) if f.log_scale[i] else max(0.0, v[i] + sign * d * (f.hi[i] - f.lo[i]))
                rows.append(v)
                index.append((i, d))
    loss0 = float(f.losses(best[None])[0])
    losses = f.losses(np.array(rows)).tolist()
    n_stats = int(f.target.numel())
    out = {}
    for i, name in enumerate(PARAMS):
        hit = []
        for d in STEPS_PROFILE:
            pair = [loss for (j, dd), loss in zip(index, losses) if j == i and dd == d]
            if n_stats * (sum(pair) / 2 - loss0) >= INFO_CHI2:
                hit.append(d)
        out[name] = min(hit) if hit else None
    return out


GOOD_LOSS = 5.0       # a good fit's loss (mean squared z-score): the shipped twins' end at 0.4 to 0.6, a rig outside
                      # the ranges at 4e3
AT_BOUND = 0.01       # a fitted parameter this close to a range end (a fraction of its search span) is at a bound


def search_position(base: PlantCfg, name: str, value: float) -> float:
    """Where ``value`` lies in ``name``'s search range around ``base`` (RANGES): 0 at the low end, 1 at the high end
    (log scale for factor ranges)."""
    r, v0 = RANGES[name], getattr(base, name)
    if r[0] == "abs":
        return (value - r[1]) / (r[2] - r[1])
    return (np.log(value) - np.log(v0 * r[0])) / (np.log(r[1]) - np.log(r[0]))


def verdict(res: dict, log: ProbeLog, base: PlantCfg, held: set = frozenset()) -> dict:
    """"good fit" or "poor fit", with its reasons: a loss above GOOD_LOSS (the statistics that the model reproduces
    worst, by group), a fitted parameter at a bound of its search range that the data push past it (the rig lies
    outside the prior), a segment of the probe that aborted. ``held``: parameters the user held (never at a bound).

    A parameter at a bound that the data do not push past (``res["beyond_bound"]``, :func:`judge`: moving it BEYOND
    past the bound does not lower the chi-square sum by INFO_CHI2) is a note, not a reason: the data barely
    constrain it there, and the bound does not bind. Without that measurement every bound is a reason."""
    reasons, notes = [], []
    base = dataclasses.replace(base, **res.get("centre", {}))      # the ranges lie around the fit's search centre
    worst = sorted(((g, v) for g, v in res["residuals"].items() if g != "all"), key=lambda gv: -gv[1])[:3]
    if res["loss"] > GOOD_LOSS:
        reasons.append(f"loss {res['loss']:.3g} > {GOOD_LOSS:g} (a good fit ends below 1): the model does not "
                       f"reproduce " + ", ".join(f"{g} (RMS z-score {v:.3g})" for g, v in worst))
    beyond = res.get("beyond_bound", {})
    for k, v in res["fitted"].items():
        if k in held or RANGES[k][0] == "abs":
            continue               # an absolute range (the deadband) starts at its physical minimum, 0
        x = search_position(base, k, v)
        if x <= AT_BOUND or x >= 1 - AT_BOUND:
            r, end = RANGES[k], "low" if x <= AT_BOUND else "high"
            where = f"{k} = {v:.4g} at the {end} end of its search range (x{r[0]:.3g} to x{r[1]:.3g} of " \
                    f"{getattr(base, k):g})"
            if k in beyond and beyond[k] > -INFO_CHI2:
                notes.append(f"{where}: {100 * BEYOND:.0f} % past the bound changes the loss's chi-square sum by "
                             f"{beyond[k]:+.3g} (data that push it out lower it by {INFO_CHI2:g} or more): the bound "
                             f"does not bind")
            else:
                pushed = f": {100 * BEYOND:.0f} % past the bound lowers the loss's chi-square sum by " \
                         f"{-beyond[k]:.3g}" if k in beyond else ""
                reasons.append(f"{where}{pushed}: the rig lies outside the prior, or the model trades it for a "
                               f"statistic it cannot reproduce")
    aborted = [f"{seg['kind']} {i}" for i, seg in enumerate(log.segments) if seg.get("aborts")]
    if aborted:
        reasons.append(f"segments that aborted: {', '.join(aborted[:5])}{' ...' if len(aborted) > 5 else ''}")
    return {"verdict": "poor fit" if reasons else "good fit", "reasons": reasons, "notes": notes,
            "worst_statistics": [{"group": g, "rms_z": round(v, 4)} for g, v in worst]}


def _base_plant(overrides: list[str]) -> PlantCfg:
    """The nominal plant with the user's ``plant.KEY=VALUE`` overrides, checked by the typed config."""
    bad = [o for o in overrides if not o.startswith("plant.")]
    if bad:
        raise ConfigError(f"identify override {bad[0]!r}: only plant keys are held in a fit. Give plant.KEY=VALUE "
                          f"(e.g. plant.u_reduced=7.3, the channel's measured flow speed).")
    return load_config(overrides=list(overrides)).plant


def _print_values(res: dict, log: ProbeLog, truth: dict | None) -> None:
    """One line per written parameter: its value, how well the probe determines it, the truth on an emulator."""
    for k in PARAMS:
        det, v = res["determined"][k], res["values"][k]
        true = "" if not truth else f"  (true {truth[k]:.5g}" + (
            f", {100 * (v / truth[k] - 1):+.1f} %)" if truth[k] else ")")
        how = f"±{det:.0%}" if det is not None else res["kept_why"][k] if k in res.get("weak", {}) else \
            f"not determined (the fit: {res['fitted'][k]:.5g}): {res['kept_why'][k]}"
        print(f"{k:20s} {v:10.5g}  {how}{true}")
    if res["sensor_noise_std"] is not None:
        true = "" if not log.plant or "sensor_noise_std" not in log.plant else \
            f"  (true {log.plant['sensor_noise_std']:.5g})"
        print(f"{'sensor_noise_std':20s} {res['sensor_noise_std']:10.5g}  from the still-water decay" + true)


def _earlier_fit(path: Path, overrides: list[str], seed: int, centre: PlantCfg, run: str) -> dict:
    """The report of an earlier fit (identify's FILE.json) for ``--from-fit``, checked: its CMA-ES best (every
    fitted parameter, a positive number), evaluations, the overrides and seed it was fitted with, and its search
    centres against ``centre`` (those of the probe ``run``: another probe's fit is refused)."""
    fix = "Give the FILE.json that python -m marl_viv.identify wrote beside the plant file of this probe's fit."
    rep = read_json(path, "--from-fit", fix)
    fitted = rep.get("fitted") if isinstance(rep, dict) else None
    ok = isinstance(fitted, dict) and isinstance(rep.get("centre"), dict) and all(
        isinstance(d.get(k), (int, float)) and not isinstance(d.get(k), bool) and d[k] >= 0
        for d in (fitted, rep["centre"]) for k in PARAMS) and isinstance(rep.get("evaluations"), int) and \
        isinstance(rep.get("fitted_loss"), (int, float))
    if not ok:
        raise ConfigError(f"--from-fit {str(path)!r} is not a fit's report: it needs 'fitted' and 'centre' with a "
                          f"non-negative number for each of {', '.join(PARAMS)}, and 'evaluations' and "
                          f"'fitted_loss'. {fix}")
    if rep.get("held", overrides) != overrides or rep.get("seed", seed) != seed:
        raise ConfigError(f"--from-fit {str(path)!r} was fitted with overrides {rep.get('held')} and seed "
                          f"{rep.get('seed', seed)}, not {overrides} and {seed}: judged with other held values it "
                          f"would not be the same fit. Give the same overrides and --seed, or fit again.")
    moved = [k for k in PARAMS if not np.isclose(getattr(centre, k), rep["centre"][k], rtol=1e-9, atol=0.0)]
    if moved:
        which = ", ".join(f"{k} {rep['centre'][k]:.5g}, here {getattr(centre, k):.5g}" for k in moved[:3])
        raise ConfigError(f"--from-fit {str(path)!r}: its search centres differ from this probe's ({which}): it is "
                          f"the fit of another probe. Give the report identify wrote for {run!r}, or fit it again "
                          f"without --from-fit.")
    return rep


def main(argv: list[str] | None = None) -> int:
    """``python -m marl_viv.identify RUN [--out FILE]``; returns the exit code."""
    import yaml

    ap = argparse.ArgumentParser(prog="python -m marl_viv.identify", description=__doc__.split("\n\n")[0])
    ap.add_argument("run", help="a probe run directory (python -m marl_viv.rig probe --run-dir RUN)")
    ap.add_argument("--out", default=None, help="the plant-override file (default RUN/identified.yaml)")
    ap.add_argument("--generations", type=int, default=120,
                    help="CMA-ES generations (default 120; the still-water decay's own stage runs at most 40)")
    ap.add_argument("--popsize", type=int, default=32, help="candidates simulated per generation (default 32)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--from-fit", default=None, metavar="REPORT",
                    help="an earlier fit's report of this probe (FILE.json): its CMA-ES best is judged again (what is "
                         "determined, the plant file, the verdict) without a search, e.g. after an update of "
                         "marl_viv; give the same overrides and --seed")
    ap.add_argument("overrides", nargs="*", help="plant.KEY=VALUE: what is known of the rig and held in the fit "
                    "(e.g. plant.u_reduced=7.3, the channel's measured flow speed); a fitted key sets the centre of "
                    "its search range")
    args = ap.parse_intermixed_args(argv)
    if args.generations < 1 or args.popsize < 4:
        raise ConfigError(f"--generations {args.generations} / --popsize {args.popsize}: give at least 1 "
                          f"generation and 4 candidates (defaults 120 and 32).")
    torch.set_num_threads(1)
    base = _base_plant(args.overrides)
    log = read_probe(Path(args.run))
    held = frozenset(o.split("=", 1)[0][len("plant."):] for o in args.overrides)
    earlier = None if args.from_fit is None else _earlier_fit(Path(args.from_fit), list(args.overrides), args.seed,
                                                              _centred(log, base, held)[0], args.run)
    res = fit(log, base, generations=args.generations, popsize=args.popsize, seed=args.seed, given=held,
              start=None if earlier is None else earlier["fitted"])
    if earlier is not None:
        res.update(evaluations=earlier["evaluations"], fitted_loss=earlier["fitted_loss"],
                   judged_again_from=str(args.from_fit))
    out = Path(args.out) if args.out else Path(args.run) / "identified.yaml"
    judged = verdict(res, log, base, held)
    # the held values (the measured flow speed) belong to the plant the fit describes: left out, a training on the
    # file ran at the nominal flow speed (random twin 2: its fit's best law scored 83.4 there, 36.8 at the held one)
    written = {**{k: getattr(base, k) for k in sorted(held)}, **res["values"],
               **({} if res["sensor_noise_std"] is None else {"sensor_noise_std": res["sensor_noise_std"]})}
    out.write_text(yaml.safe_dump({"plant": {k: round(v, 6) if isinstance(v, float) else v for k, v in written.items()},
                                   "fit": {"verdict": judged["verdict"], "reasons": judged["reasons"],
                                           "notes": judged["notes"], "loss": round(res["loss"], 6),
                                           "probe": str(args.run)}},
                                  sort_keys=False))
    truth = {k: log.plant[k] for k in PARAMS} if log.plant else None
    report = {**res, **judged, "true": truth, "probe": str(args.run), "held": list(args.overrides), "seed": args.seed,
              "error": {k: res["values"][k] - truth[k] for k in PARAMS} if truth else None}
    if truth:     # an emulator's probe: the fitted plant's responses against the true plant's
        report["true_sensor_noise_std"] = log.plant.get("sensor_noise_std")
        noise = res["sensor_noise_std"]
        f = Fit(log, base if noise is None else dataclasses.replace(base, sensor_noise_std=noise), args.seed)
        fields = {x.name for x in dataclasses.fields(PlantCfg)}
        true_plant = PlantCfg(**{k: v for k, v in log.plant.items() if k in fields})
        report["response_error"] = response_error(f, np.array([res["values"][k] for k in PARAMS]), true_plant)
    out.with_name(out.name + ".json").write_text(json.dumps(report, indent=1))
    _print_values(res, log, truth)
    _print_end(report if truth else None, res, judged, out)
    return 0


def _print_end(report: dict | None, res: dict, judged: dict, out: Path) -> None:
    """identify's last lines: the responses against the true plant's (``report``: an emulator's, else None), the
    loss and the files, the verdict and its notes."""
    if report:
        e = report["response_error"]
        worst = max(e["per_segment"], key=lambda r: r["rel"])
        print(f"open-loop responses against the true plant's: {100 * e['mean']:.1f} % mean, {100 * e['max']:.1f} % "
              f"largest difference ({worst['segment']}, {worst['amplitude']}) over {e['statistics']} expected "
              f"amplitudes, {e['above_tolerance']} above {100 * e['tolerance']:.0f} %; the true plant against "
              f"itself over other stretches of flow: {100 * e['floor_mean']:.1f} % mean, {100 * e['floor_max']:.1f} "
              f"% largest")
    print(f"loss {res['loss']:.3g}; wrote {out} and {out.name}.json")
    print(judged["verdict"] + ("" if not judged["reasons"] else ": " + "; ".join(judged["reasons"])
                               + ". Training on it needs --accept-poor-fit."))
    for note in judged["notes"]:
        print(f"note: {note}")
