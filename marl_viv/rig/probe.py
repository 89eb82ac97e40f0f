"""``python -m marl_viv.rig probe``: a short identification protocol on a rig, inside every safety rule of the loop.

The protocol, in physical time with the defaults ``--segment-s 10 --decay-s 60`` (about 5.8 minutes of channel
time, plus any recovery after an abort and the pump's stop):

1. an uncontrolled segment, motors off, 3 segments long (30 s): the free VIV of both cylinders;
2. for each motor (upstream, then downstream):
   - steps to 0.5 and 1.0: the command held for half a segment, then 0 for the other half;
   - sines of 0.5, 1.35 and 2.3 Hz (below, near and above the natural frequency) at amplitudes 0.25 and 0.5, one
     segment each. A full-command sine at 1.35 Hz drove the emulator's upstream cylinder past the soft limit;
   - a small sine, 0.1 at 0.5 Hz, one segment: a deadband of 0.05 zeroes a third of it, one of 0.1 all of it. The
     larger commands hardly tell a deadband of 0.1 from none (the loss was flat from 0 to 0.12);
   - constant full-command rotation one way, then the other, two segments each (``spin``): the mean offset of each
     cylinder measures the Magnus lift. The steps' half-segment offsets are too short for it: the VIV beats move a
     4 s mean by about as much as a 20 % weaker Magnus slope does, and a 20 s mean by a fifth of that;
3. a still-water free decay (``--decay-s``, default 60 s; 0 leaves it out): the pump stopped, motors off, the
   vibration of both cylinders dies away at their structural damping. With the flow on, the structural damping is
   a few per cent of the cylinders' total damping and the damping ratios are hardly determined; this segment
   determines them and the natural frequencies in water, as a free-decay test does. The emulator stops its flow
   itself (control op ``flow``); on a physical rig the probe holds the loop with the motors off and asks the
   operator to stop the pump, then to restart it after the segment, so it needs an interactive terminal.

Every tick goes through :class:`marl_viv.rig.plant.RigPlant`: the same deadlines, checks, aborts and recoveries as
a training run, and one step-log file per segment (``RUN/episodes/NNNNN.jsonl``). An abort ends nothing but the tick:
the next tick recovers (reconnect, settle, ARM) and the segment goes on, with the abort recorded.
``RUN/probe.json`` lists the segments (kind, motor, amplitude, frequency, step-log episode, first step, steps,
aborts) and the rig's plant parameters where the rig is the emulator, for ``python -m marl_viv.identify``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch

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
    import sys

    import dataclasses

    from marl_viv.config import PlantCfg, load_rig_config, twin_plant
    from marl_viv.errors import ConfigError
    from marl_viv.rig.plant import RigPlant
    from marl_viv.run_dir import atomic_write_text
    from marl_viv.runner import StopFlag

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
