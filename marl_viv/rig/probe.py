"""``python -m marl_viv.rig probe``: a short identification protocol on a rig, inside every safety rule of the loop.

With the defaults (``--segment-s 10 --decay-s 60``, about 350 s of channel time): 30 s uncontrolled; for each
motor, steps to 0.5 and 1.0 (held half a segment), sines of 0.5, 1.35 and 2.3 Hz at amplitudes 0.25 and 0.5, a
small sine (0.1 at 0.5 Hz, which a deadband zeroes) and constant full rotation each way for two segments
(``spin``: the Magnus offset); then a still-water free decay (``--decay-s``; 0 leaves it out), which determines
the structural damping and natural frequencies. The emulator stops its own flow; on a physical rig the probe
holds the loop with the motors off and asks the operator at the terminal to stop and restart the pump.

Every tick goes through :class:`marl_viv.rig.plant.RigPlant`, one step-log file per segment; an abort recovers and
the segment goes on. ``RUN/probe.json`` lists the segments (kind, motor, amplitude, frequency, episode, first
step, steps, aborts) and, on the emulator, the plant's parameters, for ``python -m marl_viv.identify``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch

from marl_viv.cli import StopFlag
from marl_viv.config import PlantCfg, load_rig_config, twin_plant
from marl_viv.errors import ConfigError
from marl_viv.rig.plant import RigPlant
from marl_viv.run_dir import atomic_write_text

AMPLITUDES = (0.5, 1.0)                 # steps
SINE_AMPLITUDES = (0.25, 0.5)           # sines: at full command, 1.35 Hz drives a cylinder past the soft limit
FREQUENCIES_HZ = (0.5, 1.35, 2.3)
SMALL_SINE = (0.1, 0.5)                 # amplitude, Hz: a command the motor's deadband swallows in part
SPIN_AMPLITUDES = (1.0, -1.0)           # constant rotation, each way, for 2 segments: the Magnus offsets


DECAY_S = 60.0                          # the still-water free decay [s]


def schedule(segment_s: float = 10.0, decay_s: float = DECAY_S) -> list[dict]:
    """The probe's segments, in order: {"kind", "motor" (0 upstream, 1 downstream, None), "amp", "freq_hz",
    "seconds"}; the last, a ``decay`` in still water, when ``decay_s`` > 0."""
    segs = [{"kind": "uncontrolled", "motor": None, "amp": 0.0, "freq_hz": 0.0, "seconds": 3 * segment_s}]
    for motor in (0, 1):
        for amp in AMPLITUDES:
            segs.append({"kind": "step", "motor": motor, "amp": amp, "freq_hz": 0.0, "seconds": segment_s})
        for f in FREQUENCIES_HZ:
            for amp in SINE_AMPLITUDES:
                segs.append({"kind": "sine", "motor": motor, "amp": amp, "freq_hz": f, "seconds": segment_s})
        amp, f = SMALL_SINE
        segs.append({"kind": "sine", "motor": motor, "amp": amp, "freq_hz": f, "seconds": segment_s})
        for amp in SPIN_AMPLITUDES:
            segs.append({"kind": "spin", "motor": motor, "amp": amp, "freq_hz": 0.0, "seconds": 2 * segment_s})
    if decay_s > 0:
        segs.append({"kind": "decay", "motor": None, "amp": 0.0, "freq_hz": 0.0, "seconds": decay_s})
    return segs


def command(seg: dict, t: float) -> torch.Tensor:
    """The PWM commands (upstream, downstream) of a segment at ``t`` seconds into it. Shape (1, 2)."""
    a = torch.zeros(1, 2)
    if seg["kind"] == "step":
        a[0, seg["motor"]] = seg["amp"] if t < seg["seconds"] / 2 else 0.0
    elif seg["kind"] == "spin":
        a[0, seg["motor"]] = seg["amp"]
    elif seg["kind"] == "sine":
        a[0, seg["motor"]] = seg["amp"] * math.sin(2 * math.pi * seg["freq_hz"] * t)
    return a


def _run_segment(plant, seg: dict, stop) -> dict:
    n = int(round(seg["seconds"] / plant.control_dt))
    first, episode, aborts = plant.global_step, plant.episode_index, []
    for k in range(n):
        if stop.signum is not None:
            break
        res = plant.step(command(seg, k * plant.control_dt))
        if bool(res.abort[0]):
            aborts.append({"step": plant.global_step - 1, "reason": res.abort_reason[0]})
    plant.note(0.0, True)               # one step-log file per segment
    return {**seg, "episode": episode, "first_step": first, "steps": plant.global_step - first, "aborts": aborts}


def _flow(plant, on: bool, ask=input) -> None:
    """Stop or restart the channel's flow: the emulator's own (control op ``flow``), or the operator's pump, the
    loop held with the motors off until they confirm."""
    if plant.emulator is not None:
        plant.emulator.control("flow", on=on)
        return
    with plant.hold():
        ask("\nprobe: " + ("restart the pump; press Enter once the flow runs again." if on else
                            "stop the channel's pump now (the motors are off); press Enter once the water is at "
                            "rest, and the free decay is logged.") + " ")


def _run_decay(plant, seg: dict, stop, ask=input) -> dict:
    _flow(plant, False, ask)
    try:
        return _run_segment(plant, seg, stop)
    finally:
        _flow(plant, True, ask)


def probe(rig_name: str, overrides: list[str], run_dir: str | Path, segment_s: float = 10.0,
          decay_s: float = DECAY_S) -> dict:
    """Run the protocol on the rig ``rig_name``; writes RUN/probe.json and the step logs. Returns probe.json's
    content."""
    import dataclasses
    import sys

    if segment_s < 1.0:
        raise ConfigError(f"--segment-s {segment_s}: a segment must last at least 1 s (10 ticks) to show a response; "
                          f"the default is 10 s.")
    if decay_s != 0 and decay_s < 20.0:
        raise ConfigError(f"--decay-s {decay_s:g}: the still-water decay needs at least 20 s (its first 10 s are "
                          f"skipped while the water comes to rest); the default is {DECAY_S:g} s, 0 leaves it out.")
    rig = load_rig_config(rig_name, overrides)
    if decay_s > 0 and rig.port != "emulator" and not sys.stdin.isatty():
        raise ConfigError(f"--decay-s {decay_s:g} on the physical rig {rig_name!r}: the still-water decay needs an "
                          f"operator to stop and restart the pump, at a terminal. Run the probe interactively, or "
                          f"pass --decay-s 0 (the damping ratios are then hardly determined).")
    run = Path(run_dir)
    if (run / "probe.json").exists():
        raise ConfigError(f"--run-dir {str(run)!r} already holds a probe (probe.json). Choose a new --run-dir.")
    run.mkdir(parents=True, exist_ok=True)
    plant_cfg = twin_plant(PlantCfg(), rig)
    plant = RigPlant(rig, run=run, plant_cfg=plant_cfg)
    stop = StopFlag()
    stop.on_signal = plant.request_stop
    segments = []
    try:
        plant.reset()
        for seg in schedule(segment_s, decay_s):
            segments.append((_run_decay if seg["kind"] == "decay" else _run_segment)(plant, seg, stop))
            if stop.signum is not None:
                break
    finally:
        stop.restore()
        summary = plant.close(interrupted=stop.signum is not None)
    out = {"rig": str(rig_name), "port": rig.port, "time_scale": rig.time_scale, "segment_s": segment_s,
           "control_dt_s": plant.control_dt, "segments": segments, "interrupted": stop.signum is not None,
           "steps_lost": summary["steps_lost"], "aborts": summary["aborts"],
           "plant": dataclasses.asdict(plant_cfg) if rig.port == "emulator" else None}
    atomic_write_text(run / "probe.json", json.dumps(out, indent=1))
    return out


def duration_s(segment_s: float = 10.0, decay_s: float = DECAY_S) -> float:
    """Physical seconds of the protocol (without recoveries and the pump's stop)."""
    return sum(s["seconds"] for s in schedule(segment_s, decay_s))


__all__ = ["probe", "schedule", "command", "duration_s"]
