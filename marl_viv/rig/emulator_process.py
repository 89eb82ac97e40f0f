"""The device emulator: the firmware rules (marl_viv.rig.firmware) around the surrogate plant, on a pseudo-terminal,
in real time (time-scalable), with seeded fault injection in both directions (docs/rig.md).

A separate process owns the master side of ``os.openpty()`` and exposes the slave under a stable symlink (like
/dev/serial/by-id), so the host opens it with the real ``serial.Serial`` and a replug swaps the pty under the same
name; it outlives host processes, as a rig does. The sensor tick is 200 Hz of physical time (one 5 ms plant
substep, then the firmware's watchdog and limits; a TLM every 200/tlm_hz ticks); physical time is ``time_scale``
x the monotonic clock, and a late loop catches up tick by tick, so the dynamics stay deterministic.

    python -m marl_viv.rig.emulator_process --spec SPEC.json     # SPEC: {"link": PATH, "plant": {...}, "rig": {...}}

Control: one JSON object per line on stdin (the comment below gives each op with its fields: stats, link_drop,
reboot, stall, garbage, sensor, force_y, encoder_stall, estop, flow, faults, device_id, proto_major, quit);
replies and events come back as JSON lines on stdout.
"""

# Control ops (one JSON object per line on stdin):
#   {"op": "stats"}                                    counters
#   {"op": "link_drop", "down_s": 1.0}                 close the pty, replug a new one under the link after down_s
#   {"op": "reboot"}                                   new boot_id, seq from 1, BOOT state, outputs 0
#   {"op": "stall", "s": 0.3}                          stop reading and writing for s (physical) seconds
#   {"op": "garbage", "n": 40}                         a garbage burst now (zeros included)
#   {"op": "sensor", "cyl": 0, "kind": "dropout"|"spike"|"stuck"|"invalid", "ticks": 20, "magnitude": 5.0}
#   {"op": "force_y", "cyl": 0, "y_over_d": 1.4, "s": 1.0}   add a displacement offset (past a limit)
#   {"op": "encoder_stall", "cyl": 0, "s": 1.0}        the encoder reads 0 rpm
#   {"op": "estop", "on": true}                        the hardware e-stop input
#   {"op": "flow", "on": false}                        stop (or restart) the channel's flow: still water
#   {"op": "faults", "flip_per_byte": 1e-3, ...}        change the fault rates (keys of FaultCfg)
#   {"op": "device_id", "value": 123} / {"op": "proto_major", "value": 2}   identity faults (from the next boot)
#   {"op": "quit"}

from __future__ import annotations

import argparse
import json
import os
import random
import select
import sys
import time
import tty
from pathlib import Path

from marl_viv.config import PlantCfg
from marl_viv.plant.surrogate import SurrogatePlant
from marl_viv.rig import codec as C
from marl_viv.rig.codec import StreamDecoder
from marl_viv.rig.firmware import Firmware

TICK_S = 0.005


class FaultShim:
    """Seeded byte and frame faults between the pty and the codec (both directions)."""

    def __init__(self, cfg: dict):
        self.rng = random.Random(int(cfg.get("seed", 0)))
        self.flip = float(cfg.get("flip_per_byte", 0.0))
        self.drop = float(cfg.get("drop_per_frame", 0.0))
        self.dup = float(cfg.get("dup_per_frame", 0.0))
        self.garbage = float(cfg.get("garbage_per_s", 0.0))
        self.counts = {"flipped_bytes": 0, "dropped_frames": 0, "duplicated_frames": 0, "garbage_bursts": 0}

    def _flip(self, data: bytes) -> bytes:
        if self.flip <= 0.0:
            return data
        out = bytearray(data)
        for i in range(len(out)):
            if self.rng.random() < self.flip:
                out[i] ^= 1 << self.rng.randrange(8)
                self.counts["flipped_bytes"] += 1
        return bytes(out)

    def outgoing(self, frame: bytes) -> bytes:
        """A device frame on its way to the host: maybe dropped, duplicated, bit-flipped."""
        if self.drop and self.rng.random() < self.drop:
            self.counts["dropped_frames"] += 1
            return b""
        if self.dup and self.rng.random() < self.dup:
            self.counts["duplicated_frames"] += 1
            frame = frame + frame
        return self._flip(frame)

    def incoming(self, data: bytes) -> bytes:
        """Host bytes on their way to the firmware: bit flips (frame drops are modelled as byte-burst drops)."""
        if self.drop and data and self.rng.random() < self.drop:
            self.counts["dropped_frames"] += 1
            return b""
        return self._flip(data)

    def burst(self, n: int | None = None) -> bytes:
        """Seeded garbage bytes (a burst of noise on the line)."""
        n = n or self.rng.randint(1, 40)
        self.counts["garbage_bursts"] += 1
        return bytes(self.rng.choice((0, self.rng.randrange(256))) for _ in range(n))


class Emulator:
    """The emulated device: pty, firmware, plant, shim, control channel. See the module docstring."""

    def __init__(self, spec: dict):
        import torch

        torch.set_num_threads(1)
        self.spec = spec
        rig = spec.get("rig", {})
        self.scale = float(rig.get("time_scale", 1.0))
        self.y_um_per_d = float(rig.get("y_um_per_d", 17500.0))
        self.device_id = int(spec.get("device_id", rig.get("device_id", 0x56495631)))
        self.proto_major = int(spec.get("proto_major", 1))
        self.y_hard_um = int(spec.get("y_hard_um", rig.get("y_hard_um", 26250)))
        self.pwm_max = float(spec.get("pwm_max", rig.get("pwm_max", 1.0)))
        self.link = Path(spec["link"])
        self.rng = random.Random(int(spec.get("seed", 0)))
        self.shim = FaultShim(rig.get("emulator_faults", {}))
        plant = dict(spec.get("plant", {}))
        plant.pop("substeps", None)
        # a developed state from the usual 20-substep plant (its compiled graph and reset bank are the common
        # ones), carried into a one-substep plant: one plant step per 5 ms sensor tick
        base = SurrogatePlant(PlantCfg(**plant), num_envs=1, seed=int(spec.get("seed", 0)))
        base.reset()
        self.plant = SurrogatePlant(PlantCfg(**{**plant, "substeps": 1}), num_envs=1, seed=int(spec.get("seed", 0)))
        state = base.state_dict()
        self.plant.load_state_dict(state)
        self.plant.step(torch.zeros(1, 2, dtype=self.plant.dtype))   # compile (or load) its graphs now, not live
        self.plant.load_state_dict(state)
        self._torch = torch
        self._action = torch.zeros(1, 2, dtype=self.plant.dtype)
        self.decoder = StreamDecoder()
        self.master: int | None = None
        self.down_until: float | None = None
        self.stall_until = -1.0
        self.boots = 0
        self.fw = self._boot()
        self.sensor_faults: list[dict] = []
        self.forced: list[dict] = []
        self.enc_stall: list[dict] = []
        self.stuck = [None, None]
        self.t0 = time.monotonic()
        self.ticks = 0
        self.counters = {"ticks": 0, "late_ticks": 0, "tlm_sent": 0, "tx_dropped": 0, "rx_bytes": 0, "reboots": 0,
                         "link_drops": 0, "host_absent_reads": 0, "tick_max_ms": 0.0, "ticks_over_2ms": 0}
        self.quit = False
        self._open_pty()

    # ------------------------------------------------------------------------------------------------ setup
    def _boot(self):
        self.boots += 1
        fw = Firmware(device_id=self.device_id, y_hard_um=self.y_hard_um, pwm_max=self.pwm_max,
                      boot_id=self.rng.getrandbits(32), proto=(self.proto_major, 0), rng=self.rng)
        return fw

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        name = os.ttyname(slave)
        os.close(slave)      # no copy of the slave here: the host's close or death reaches us as EIO
        os.set_blocking(master, False)
        self.master = master
        tmp = self.link.with_name(self.link.name + ".new")
        if tmp.is_symlink() or tmp.exists():
            tmp.unlink()
        os.symlink(name, tmp)
        os.replace(tmp, self.link)
        self.emit({"event": "port", "link": str(self.link), "pty": name})

    def emit(self, obj: dict) -> None:
        """One JSON event on stdout (the handle reads them)."""
        sys.stdout.write(json.dumps(obj) + "\n")
        sys.stdout.flush()

    # ------------------------------------------------------------------------------------------------ clock
    def now(self) -> float:
        """Physical time [s] since start."""
        return (time.monotonic() - self.t0) * self.scale

    def now_us(self) -> int:
        """The device clock [us], 32-bit, wrapping."""
        return int(self.ticks * TICK_S * 1e6)

    # ------------------------------------------------------------------------------------------------ I/O
    def write(self, data: bytes) -> None:
        """Write bytes to the pty master through the fault shim."""
        if not data or self.master is None or self.now() < self.stall_until:
            if data:
                self.counters["tx_dropped"] += 1
            return
        try:
            os.write(self.master, data)
        except (BlockingIOError, OSError):
            self.counters["tx_dropped"] += 1   # host absent or not reading: the bytes are lost, as on a wire

    def send(self, frames: list[bytes]) -> None:
        """Send frames, unless the link is dropped."""
        for f in frames:
            self.write(self.shim.outgoing(f))

    def read_host(self) -> bool:
        """Read and handle what the host sent; False when no host holds the pty (EIO)."""
        if self.master is None or self.now() < self.stall_until:
            return True
        try:
            data = os.read(self.master, 4096)
        except BlockingIOError:
            return True
        except OSError:
            self.counters["host_absent_reads"] += 1
            return False
        self.counters["rx_bytes"] += len(data)
        before = self.decoder.counters.rejected()
        msgs = self.decoder.feed(self.shim.incoming(data))
        bad = self.decoder.counters.rejected() - before
        if bad:
            self.fw.rx_rejected(bad)
        for msg in msgs:
            self.send(self.fw.handle(msg, self.now_us()))
        return True

    # ------------------------------------------------------------------------------------------------ physics
    def tick(self) -> None:
        """One 5 ms sensor tick: plant substep with the driven PWM, sensor faults, firmware checks, TLM."""
        fw = self.fw
        u, d = fw.outputs
        self._action[0, 0], self._action[0, 1] = u, d
        out = self.plant.step(self._action)
        self.ticks += 1
        now_us = self.now_us()
        t = self.ticks * TICK_S
        y = [float(out.y_over_d[0, 0]), float(out.y_over_d[0, 1])]
        rpm = [float(out.rpm[0, 0]), float(out.rpm[0, 1])]
        for f in self.forced:
            if f["until"] > t:
                y[f["cyl"]] += f["y_over_d"]
        self.forced = [f for f in self.forced if f["until"] > t]
        for f in self.enc_stall:
            if f["until"] > t:
                rpm[f["cyl"]] = 0.0
        self.enc_stall = [f for f in self.enc_stall if f["until"] > t]
        y_um = [int(round(v * self.y_um_per_d)) for v in y]
        valid = [True, True]
        for f in self.sensor_faults:
            i = f["cyl"]
            if f["kind"] in ("dropout", "invalid"):
                valid[i] = False
            elif f["kind"] == "spike":
                y_um[i] += int(f.get("magnitude", 5.0) * self.y_um_per_d)
            elif f["kind"] == "stuck":
                self.stuck[i] = self.stuck[i] if self.stuck[i] is not None else y_um[i]
                y_um[i] = self.stuck[i]
            f["ticks"] -= 1
        for f in self.sensor_faults:
            if f["ticks"] <= 0 and f["kind"] == "stuck":
                self.stuck[f["cyl"]] = None
        self.sensor_faults = [f for f in self.sensor_faults if f["ticks"] > 0]
        fw.tick(now_us, tuple(y_um), tuple(rpm))
        every = max(1, int(round(1.0 / (fw.tlm_hz * TICK_S))))
        if self.ticks % every == 0:
            y_tx = [v if ok else C.INVALID_Y for v, ok in zip(y_um, valid)]
            self.send([fw.telemetry(now_us, tuple(y_tx), tuple(rpm), tuple(valid))])
            self.counters["tlm_sent"] += 1
        if self.shim.garbage and self.shim.rng.random() < self.shim.garbage * TICK_S:
            self.write(self.shim.burst())
        self.counters["ticks"] += 1

    # ------------------------------------------------------------------------------------------------ control
    def control(self, line: str) -> None:
        """Apply one control-channel command (a JSON line on stdin)."""
        try:
            cmd = json.loads(line)
        except json.JSONDecodeError:
            self.emit({"event": "error", "line": line.strip()})
            return
        op = cmd.get("op")
        t = self.ticks * TICK_S
        if op == "stats":
            self.emit({"event": "stats", "id": cmd.get("id"), "state": self.fw.state, "outputs": list(self.fw.outputs),
                       "boot_id": self.fw.boot_id, "boots": self.boots, "fw_events": self.fw.events[-20:],
                       "decoder": vars(self.decoder.counters), "shim": self.shim.counts, **self.counters,
                       "rx_bad": self.fw.rx_bad, "applied": len(self.fw.applied), "t_phys": t,
                       "y_over_d": [float(v) for v in self.plant.true_y_over_d[0]]})
        elif op == "link_drop":
            if self.master is not None:
                os.close(self.master)
                self.master = None
            self.counters["link_drops"] += 1
            self.down_until = self.now() + float(cmd.get("down_s", 1.0))
        elif op == "reboot":
            self.fw = self._boot()
            self.decoder = type(self.decoder)()
            self.counters["reboots"] += 1
        elif op == "stall":
            self.stall_until = self.now() + float(cmd.get("s", 0.3))
        elif op == "garbage":
            self.write(self.shim.burst(int(cmd.get("n", 40))))
        elif op == "sensor":
            self.sensor_faults.append({"cyl": int(cmd.get("cyl", 0)), "kind": cmd.get("kind", "dropout"),
                                       "ticks": int(cmd.get("ticks", 20)),
                                       "magnitude": float(cmd.get("magnitude", 5.0))})
        elif op == "force_y":
            self.forced.append({"cyl": int(cmd.get("cyl", 0)), "y_over_d": float(cmd["y_over_d"]),
                                "until": t + float(cmd.get("s", 1.0))})
        elif op == "encoder_stall":
            self.enc_stall.append({"cyl": int(cmd.get("cyl", 0)), "until": t + float(cmd.get("s", 1.0))})
        elif op == "estop":
            self.fw.estop = bool(cmd.get("on", True))
        elif op == "flow":
            self.plant.set_params(flow_on=1.0 if cmd.get("on", True) else 0.0)
        elif op == "device_id":
            self.device_id = int(cmd["value"])
        elif op == "proto_major":
            self.proto_major = int(cmd["value"])
        elif op == "faults":
            for key, attr in (("flip_per_byte", "flip"), ("drop_per_frame", "drop"), ("dup_per_frame", "dup"),
                              ("garbage_per_s", "garbage")):
                if key in cmd:
                    setattr(self.shim, attr, float(cmd[key]))
        elif op == "quit":
            self.quit = True
        else:
            self.emit({"event": "error", "unknown_op": op})
            return
        self.emit({"event": "ok", "op": op, "id": cmd.get("id")})

    # ------------------------------------------------------------------------------------------------ loop
    def run(self) -> None:
        """The emulator's loop: read commands, step the firmware and plant at the sensor tick, send TLM."""
        import gc

        gc.collect()
        gc.freeze()     # the plant allocates per tick; a full collection over torch's objects would stall the device
        self.emit({"event": "ready", "link": str(self.link), "boot_id": self.fw.boot_id})
        stdin = sys.stdin.fileno()
        os.set_blocking(stdin, False)
        pending = b""
        while not self.quit:
            now = self.now()
            if self.down_until is not None and now >= self.down_until:
                self.down_until = None
                self._open_pty()
            target = int(now / TICK_S)
            if target - self.ticks > 2:
                self.counters["late_ticks"] += target - self.ticks - 2
            while self.ticks < target:
                t_tick = time.perf_counter()
                self.tick()
                if self.master is not None:
                    self.read_host()         # commands that arrived meanwhile reach the firmware before its next tick
                took = time.perf_counter() - t_tick
                self.counters["tick_max_ms"] = max(self.counters["tick_max_ms"], took * 1e3)
                self.counters["ticks_over_2ms"] += int(took > 0.002)
            wait = max(0.0, ((self.ticks + 1) * TICK_S - self.now()) / self.scale)
            fds = [stdin] + ([self.master] if self.master is not None and self.now() >= self.stall_until else [])
            try:
                ready, _, _ = select.select(fds, [], [], wait)
            except (OSError, ValueError):
                ready = []
            if self.master is not None and self.master in ready:
                if not self.read_host():
                    time.sleep(min(wait, 0.002))   # EIO with no host: poll instead of spinning on select
            if stdin in ready:
                try:
                    chunk = os.read(stdin, 65536)
                except BlockingIOError:
                    chunk = b""
                if not chunk:
                    break          # the controlling process closed our stdin: shut down
                pending += chunk
                while b"\n" in pending:
                    line, pending = pending.split(b"\n", 1)
                    if line.strip():
                        self.control(line.decode())
        if self.master is not None:
            os.close(self.master)
        self.emit({"event": "bye"})


def main(argv=None) -> int:
    """``python -m marl_viv.rig.emulator_process --spec SPEC.json``; returns the exit code."""
    ap = argparse.ArgumentParser(prog="python -m marl_viv.rig.emulator_process", description=__doc__.split("\n\n")[0])
    ap.add_argument("--spec", required=True, help="JSON file: link, plant, rig, seed (see the module docstring)")
    args = ap.parse_args(argv)
    spec = json.loads(Path(args.spec).read_text())
    Emulator(spec).run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
