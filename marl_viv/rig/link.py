"""Host side of the serial link: clock, transport, reader thread, sequence rules, handshake (docs/protocol.md).

- :class:`Clock`: physical time = ``time_scale`` x ``time.monotonic()`` (never ``time.time()``, which jumps).
- :class:`Transport`: the one small interface a rig's I/O sits behind (open / read / write / reset_input / close);
  :class:`SerialTransport` is the serial implementation over ``serial.serial_for_url`` (a DAQ- or Phidget-based rig
  implements the same five methods and reuses the loop).
- :class:`RigLink`: a reader thread that decodes frames, applies the TLM sequence rules (), keeps the newest
  telemetry with its host receive time, confirms commands (``cmd_seq``), and counts everything of; ``send``
  writes one frame under the write lock (the supervisor thread's DISARM shares it); ``handshake`` is
"""

from __future__ import annotations

import dataclasses
import random
import threading
import time

from marl_viv.config import RigCfg
from marl_viv.errors import LinkDown, RigError
from marl_viv.rig import codec as C


class Clock:
    """Physical time [s] of a (possibly time-scaled) run on the monotonic clock."""

    def __init__(self, scale: float = 1.0):
        self.scale = float(scale)
        self._wake = threading.Event()

    def now(self) -> float:
        """Physical time [s]: time_scale x the monotonic clock."""
        return time.monotonic() * self.scale

    def sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` of physical time (``Event.wait``: :meth:`interrupt` cuts it short)."""
        if seconds > 0:
            self._wake.wait(seconds / self.scale)

    def interrupt(self) -> None:
        """Wake every sleep() now (shutdown)."""
        self._wake.set()


class Transport:
    """The I/O a rig sits behind. Implementations raise :class:`LinkDown` on any failure of the link."""

    def open(self) -> None:
        """Open the link (LinkDown if the port is not there)."""

    def read(self, n: int) -> bytes:
        """Up to ``n`` bytes; blocks at most the read timeout; b"" when nothing arrived."""

    def write(self, data: bytes) -> None:
        """Write all of ``data`` (LinkDown on a write timeout)."""

    def reset_input(self) -> None:
        """Drop whatever is buffered on the input."""

    def close(self) -> None:
        """Close the link (idempotent)."""


class SerialTransport(Transport):
    """pyserial: 8N1, no flow control, ``exclusive=True`` (an flock: a second trainer cannot take the rig),
    read timeout 10 ms in the reader thread (divided by the time scale), write timeout 50 ms of real time.

    The write timeout is not divided by the time scale: pyserial raises its write timeout even after every byte
    went out when the writing thread got the GIL back late (its check comes after ``os.write``), and a thread can
    wait a whole GIL switch interval (5 ms) for it. At time scale 10 a scaled timeout would be 5 ms, and a loaded
    host aborted emulator episodes with a spurious ``link_down``. A stuck link is still caught: by this timeout, by
    the host watchdog (``host_wdt_ms``) and by the device watchdog, which both run on the scaled clock."""

    WRITE_TIMEOUT_S = 0.05

    def __init__(self, url: str, baud: int, scale: float = 1.0):
        self.url, self.baud, self.scale = url, baud, scale
        self.ser = None

    def open(self) -> None:
        """Open the serial port (LinkDown if it is not there)."""
        import serial

        kw = {"baudrate": self.baud, "timeout": 0.01 / self.scale, "write_timeout": self.WRITE_TIMEOUT_S}
        if "://" not in self.url:
            kw["exclusive"] = True
        try:
            self.ser = serial.serial_for_url(self.url, **kw)
        except (serial.SerialException, OSError, ValueError) as err:
            raise LinkDown(f"cannot open the rig port {self.url!r}: {err}") from None

    def read(self, n: int) -> bytes:
        """Up to ``n`` bytes within the read timeout (LinkDown on an I/O error)."""
        import serial

        try:
            # block for the first byte (up to the timeout), then take what is already there: no waiting for n
            data = self.ser.read(1)
            if data:
                waiting = self.ser.in_waiting
                if waiting:
                    data += self.ser.read(min(waiting, n))
            return data
        except (serial.SerialException, OSError, TypeError, AttributeError) as err:
            raise LinkDown(f"read failed: {err}") from None

    def write(self, data: bytes) -> None:
        """Write all of ``data`` (LinkDown on a write timeout or error)."""
        import serial

        try:
            self.ser.write(data)
        except (serial.SerialException, serial.SerialTimeoutException, OSError, AttributeError) as err:
            raise LinkDown(f"write failed: {err}") from None

    def reset_input(self) -> None:
        """Drop the input buffer."""
        try:
            self.ser.reset_input_buffer()
        except Exception as err:   # pyserial raises several types here; any is a dead link
            raise LinkDown(f"reset_input_buffer failed: {err}") from None

    def close(self) -> None:
        """Close the port (idempotent)."""
        if self.ser is not None:
            try:
                self.ser.close()
            except Exception:      # closing a dead port may fail in any way; it is closed either way
                pass
            self.ser = None


@dataclasses.dataclass
class LinkCounters:
    """Host-side link counters of docs/rig.md."""

    tx_frames: int = 0
    tx_cmd: int = 0
    rx_tlm: int = 0
    rx_other: int = 0
    tlm_lost: int = 0
    tlm_stale: int = 0
    nacks: int = 0
    reconnects: int = 0
    handshake_failures: int = 0
    reboots: int = 0
    link_downs: int = 0
    disconnected_s: float = 0.0
    device_rx_bad: int = 0       # the device's wrapping count of rejected frames, unwrapped
    invalid_samples: int = 0


class RigLink:
    """One connection to the device (reconnectable). See the module docstring.

    Attributes read by the control loop (under no lock: single-reference swaps):
        newest: (Message, host rx time [s]) of the newest TLM, or None.
        last_rx: host time of the last good frame of any type.
        down: the reader saw the link fail.
    """

    def __init__(self, cfg: RigCfg, transport_factory, clock: Clock, on_event=None):
        self.cfg, self.factory, self.clock = cfg, transport_factory, clock
        self.on_event = on_event or (lambda kind, **kw: None)
        self.counters = LinkCounters()
        self.decoder = C.StreamDecoder()
        self.transport: Transport | None = None
        self.write_lock = threading.Lock()
        self.tx_seq = 0
        self.newest = None
        self.last_rx = None
        self.down = False
        self.hello_ack: C.Message | None = None
        self.hello_refused = False       # a NACK of HELLO for its protocol version (not any NACK: see _hello)
        self.boot_id: int | None = None
        self.rebooted = False
        self._tlm_seq: int | None = None
        self._dev_rx_bad: int | None = None
        self._pending: dict[int, float] = {}        # cmd seq -> host tx time (last 64)
        # the reader thread confirms commands while the control thread registers them: without this lock the
        # reader's scan of _pending met an insertion ("dictionary changed size during iteration") and the reader
        # died, seen once in a probe on a loaded machine (an abort, then no telemetry)
        self._pending_lock = threading.Lock()
        self.acks: dict[int, tuple[float, int]] = {}  # cmd seq -> (host time of the confirming TLM, t_cmd_dev_us)
        self._pong: dict[int, tuple[float, int]] = {}
        self._ack_event = threading.Event()
        self._reader: threading.Thread | None = None
        self._stop = threading.Event()
        self.session = random.getrandbits(32)

    # ------------------------------------------------------------------------------------------------ connection
    def open(self) -> None:
        """Open the transport and start the reader thread (no handshake)."""
        self.close()
        self.transport = self.factory()
        self.transport.open()
        self.down = False
        self._stop.clear()
        self.decoder = C.StreamDecoder()
        self._tlm_seq = None
        self.newest = None
        self._reader = threading.Thread(target=self._read_loop, name="rig-reader", daemon=True)
        self._reader.start()

    def close(self) -> None:
        """Stop the reader thread and close the transport."""
        self._stop.set()
        if self._reader is not None:
            self._reader.join(timeout=1.0)
            self._reader = None
        if self.transport is not None:
            self.transport.close()
            self.transport = None

    def _read_loop(self) -> None:
        tr = self.transport
        while not self._stop.is_set():
            try:
                data = tr.read(256)
            except LinkDown as err:
                if not self._stop.is_set():
                    self.down = True
                    self.counters.link_downs += 1
                    self.on_event("link_down", why=str(err))
                return
            if not data:
                continue
            t_rx = self.clock.now()
            for msg in self.decoder.feed(data):
                self.last_rx = t_rx
                self._handle(msg, t_rx)

    def _handle(self, msg: C.Message, t_rx: float) -> None:
        if msg.type == C.TLM:
            f = msg.fields
            if self._tlm_seq is not None and msg.seq <= self._tlm_seq:
                if f["status"] & C.ST_BOOT and msg.seq < 16:
                    self.rebooted = True               # seq restarted with the BOOT flag: the device rebooted
                    self.counters.reboots += 1
                    self.on_event("device_reboot", how="tlm_seq")
                else:
                    self.counters.tlm_stale += 1
                    return
            elif self._tlm_seq is not None:
                self.counters.tlm_lost += msg.seq - self._tlm_seq - 1
            self._tlm_seq = msg.seq
            self.counters.rx_tlm += 1
            if self._dev_rx_bad is not None:
                self.counters.device_rx_bad += (f["rx_bad"] - self._dev_rx_bad) & 0xFFFF
            self._dev_rx_bad = f["rx_bad"]
            with self._pending_lock:
                done = [k for k in self._pending if k <= f["cmd_seq"]]
                for k in done:
                    self.acks[k] = (t_rx, f["t_cmd_dev_us"])
                    del self._pending[k]
            if len(self.acks) > 256:
                for k in sorted(self.acks)[:-128]:
                    del self.acks[k]
            self.newest = (msg, t_rx)
            return
        self.counters.rx_other += 1
        if msg.type == C.HELLO_ACK:
            self.hello_ack = msg
            self._ack_event.set()
        elif msg.type == C.PONG:
            self._pong[msg.fields["nonce"]] = (t_rx, msg.fields["t_dev_us"])
        elif msg.type == C.NACK:
            self.counters.nacks += 1
            if msg.fields["ref_type"] == C.HELLO and msg.fields["reason"] == C.NACK_BAD_VERSION:
                self.hello_refused = True
            self.on_event("nack", ref_type=msg.fields["ref_type"], ref_seq=msg.fields["ref_seq"],
                          reason=msg.fields["reason"])

    # ------------------------------------------------------------------------------------------------ tx
    def send(self, msg_type: int, **fields) -> tuple[int, float]:
        """Write one frame (under the write lock). Returns (seq, host time after write returned)."""
        with self.write_lock:
            if self.transport is None:
                raise LinkDown("the link is closed")
            self.tx_seq += 1
            seq = self.tx_seq
            if msg_type == C.CMD:     # registered before the write: its confirming TLM may beat write()'s return
                with self._pending_lock:
                    self._pending[seq] = self.clock.now()
                    if len(self._pending) > 64:
                        del self._pending[min(self._pending)]
            self.transport.write(C.encode(msg_type, seq, **fields))
            t_tx = self.clock.now()
            self.counters.tx_frames += 1
            self.counters.tx_cmd += int(msg_type == C.CMD)
            return seq, t_tx

    def send_cmd(self, pwm_u: float, pwm_d: float, stop: bool = False) -> tuple[int, float]:
        """Send one CMD of PWM fractions; returns (seq, host time after the write)."""
        t_host_us = int(self.clock.now() * 1e6) & 0xFFFFFFFF
        return self.send(C.CMD, t_host_us=t_host_us, pwm_u=C.q15(pwm_u), pwm_d=C.q15(pwm_d),
                         flags=C.FLAG_STOP if stop else 0)

    def set_mode(self, mode: int) -> None:
        """Send SET_MODE (DISARM, ARM or CLEAR_FAULT)."""
        self.send(C.SET_MODE, mode=mode)

    def disarm(self) -> None:
        """Best effort: CMD STOP + SET_MODE DISARM (a dead link cannot be disarmed; the device watchdog does it)."""
        try:
            self.send_cmd(0.0, 0.0, stop=True)
            self.set_mode(C.MODE_DISARM)
        except LinkDown:
            pass

    def ping(self, timeout_s: float = 0.2) -> float | None:
        """Round-trip time [s, physical] of one PING/PONG, None if no PONG came back."""
        nonce = random.getrandbits(32)
        _, t_tx = self.send(C.PING, nonce=nonce)
        end = t_tx + timeout_s
        while self.clock.now() < end:
            if nonce in self._pong:
                return self._pong.pop(nonce)[0] - t_tx
            self.clock.sleep(0.0005)
        return None

    # ------------------------------------------------------------------------------------------------ handshake
    def wait_tlm(self, cond, count: int, timeout_s: float) -> bool:
        """Wait until ``count`` consecutive new TLM frames satisfy ``cond(fields)``; False on timeout or link down."""
        end, seen, last = self.clock.now() + timeout_s, 0, None
        while self.clock.now() < end and not self.down:
            cur = self.newest
            if cur is not None and cur is not last:
                last = cur
                seen = seen + 1 if cond(cur[0].fields) else 0
                if seen >= count:
                    return True
            self.clock.sleep(0.002)
        return False

    def handshake(self, allow_clear: set[str]) -> dict:
        """: resync, HELLO until HELLO_ACK, identity checks, fault handling, 3 DISARMED TLMs, ARM.

        Args:
            allow_clear: fault causes the host may clear by itself (names of latched status bits, e.g. WDT_TRIP).

        Returns: {"boot_id", "rebooted", "cleared": [...], "status": [...]}.
        Raises: RigError (wrong device, firmware, protocol; a fault that needs the operator); LinkDown.
        """
        f = self._hello()
        self._check_identity(f)
        rebooted = self.boot_id is not None and f["boot_id"] != self.boot_id
        if rebooted:
            self.counters.reboots += 1
            self.on_event("device_reboot", how="boot_id")
        self.boot_id = f["boot_id"]
        self.rebooted = False
        if not self.wait_tlm(lambda t: True, 1, 1.0):
            raise LinkDown("no telemetry after HELLO_ACK")
        cleared = self._clear_fault(allow_clear)
        ok = self.wait_tlm(lambda t: t["state"] == C.DISARMED and not t["status"] & (
            C.ST_SENSOR_U_INVALID | C.ST_SENSOR_D_INVALID), 3, 2.0)
        if not ok:
            raise LinkDown("no 3 valid DISARMED telemetry frames after the handshake")
        return {"boot_id": self.boot_id, "rebooted": rebooted, "cleared": cleared}

    def _hello(self) -> dict:
        """Resync, then HELLO every 0.25 s until HELLO_ACK; returns its fields."""
        cfg = self.cfg
        self.transport.reset_input()
        with self.write_lock:
            self.transport.write(b"\x00\x00")          # end any partial frame on the device
        self.hello_ack, self.hello_refused = None, False
        self._ack_event.clear()
        end = self.clock.now() + cfg.handshake_timeout_s
        while self.hello_ack is None and self.clock.now() < end and not self.down:
            self.send(C.HELLO, proto_major=C.PROTO_MAJOR, proto_minor=C.PROTO_MINOR, wdt_ms=cfg.wdt_ms,
                      tlm_hz=cfg.tlm_hz, session=self.session)
            self._ack_event.wait(0.25 / self.clock.scale)
        if self.down:
            raise LinkDown("the link dropped during the handshake")
        if self.hello_ack is None:
            self.counters.handshake_failures += 1
            # only a version NACK of HELLO says so: a NACK left from before a reconnect (a stale CMD) said it
            # wrongly once, when the handshake had merely timed out on a loaded machine
            if self.hello_refused:
                raise RigError(f"The device at {cfg.port!r} refused HELLO (NACK): it does not speak protocol "
                               f"{C.PROTO_MAJOR}.x. Update the firmware or marl_viv; nothing was armed.")
            raise LinkDown(f"no HELLO_ACK within {cfg.handshake_timeout_s} s")
        return self.hello_ack.fields

    def _check_identity(self, f: dict) -> None:
        """Refuse a device whose HELLO_ACK does not match the rig config (RigError, nothing armed)."""
        cfg, problems = self.cfg, []
        if f["proto_major"] != C.PROTO_MAJOR:
            problems.append(f"protocol {f['proto_major']}.{f['proto_minor']} (marl_viv speaks {C.PROTO_MAJOR}.x)")
        if f["device_id"] != cfg.device_id:
            problems.append(f"device_id 0x{f['device_id']:08X} (the rig config expects 0x{cfg.device_id:08X})")
        fw = (f["fw_major"], f["fw_minor"], f["fw_patch"])
        if fw < tuple(int(v) for v in cfg.firmware_min):
            problems.append(f"firmware {'.'.join(map(str, fw))} (the rig config needs at least "
                            f"{'.'.join(str(int(v)) for v in cfg.firmware_min)})")
        if f["session"] != self.session:
            problems.append("a session echo that does not match this host's HELLO")
        if f["y_hard_um"] != cfg.y_hard_um:
            problems.append(f"y_hard_um {f['y_hard_um']} (config: {cfg.y_hard_um})")
        if abs(C.from_q15(f["pwm_max"]) - cfg.pwm_max) > 1e-3:
            problems.append(f"pwm_max {C.from_q15(f['pwm_max']):.4f} (config: {cfg.pwm_max})")
        if problems:
            self.counters.handshake_failures += 1
            raise RigError(f"Refusing the device at {cfg.port!r}: it reports " + "; ".join(problems) +
                           ". Check that the port is the right rig and that rigs/<rig>.yaml matches its firmware; "
                           "nothing was armed.")

    def _clear_fault(self, allow_clear: set[str]) -> list[str]:
        """A device in FAULT: clear the allowed latched causes (waiting for the cause to go), else RigError."""
        tlm = self.newest[0].fields
        if tlm["state"] != C.FAULT:
            return []
        names = C.status_names(tlm["status"] & C.ST_LATCHED)
        self.on_event("device_fault_at_connect", status=names)
        if not set(names) <= allow_clear:
            need = sorted(set(names) - allow_clear)
            raise RigError(f"The device is in FAULT with {', '.join(need)}, which needs the operator: remove "
                           f"the cause (e-stop, displacement past the hard limit, a stalled motor), then clear "
                           f"the fault on the rig and run again; marl_viv only clears {sorted(allow_clear)}.")
        end_clear = self.clock.now() + self.cfg.fault_clear_wait_s
        while True:     # the firmware leaves FAULT only once the cause is gone (a displacement settling)
            self.set_mode(C.MODE_CLEAR_FAULT)
            if self.wait_tlm(lambda t: t["state"] != C.FAULT, 1, 0.5) or self.clock.now() > end_clear:
                break
        if self.newest[0].fields["state"] == C.FAULT:
            raise RigError(f"The device stayed in FAULT ({', '.join(names)}) after CLEAR_FAULT: its cause is "
                           f"still present. Check the rig before running again.")
        return names

    def arm(self, timeout_s: float = 1.0) -> None:
        """SET_MODE ARM and wait for state ARMED (LinkDown if it does not come)."""
        self.set_mode(C.MODE_ARM)
        if not self.wait_tlm(lambda t: t["state"] == C.ARMED, 1, timeout_s):
            raise LinkDown("the device did not report ARMED after SET_MODE ARM")


__all__ = ["Clock", "Transport", "SerialTransport", "RigLink", "LinkDown", "LinkCounters"]
