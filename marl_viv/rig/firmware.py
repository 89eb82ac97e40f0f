"""The device rules of docs/protocol.md as a pure state machine on a virtual clock.

The same class is the firmware model inside the emulator (marl_viv.rig.emulator_process) and the object of the
stateful hypothesis tests: no threads, no I/O, time is an argument. Every method takes ``now_us`` (device time in
microseconds, an int that only grows; the wire carries it mod 2**32).

Rules: outputs are zero in every state but ARMED; a CMD is applied only in ARMED and only with seq > the last
applied (a HELLO resets the last seq to its own); the watchdog (wdt_ms without a valid command while ARMED) latches
FAULT; so do |y| >= y_hard, the e-stop input and an encoder reading 0 rpm for 0.5 s at |pwm| > 0.3; FAULT leaves
only through CLEAR_FAULT, and only once its cause is gone.
"""

from __future__ import annotations

import random

from marl_viv.rig import codec as C

STALL_US = 500_000
STALL_PWM = 0.3
STALL_RPM = 1.0
NACK_MIN_GAP_US = 20_000   # NACKs are rate-limited to 50/s


class Firmware:
    """One device: state, watchdog, safety latches, CMD/HELLO/SET_MODE/PING handling, TLM generation.

    Args:
        device_id: the id HELLO_ACK reports (rigs/<rig>.yaml must match it).
        y_hard_um: hard displacement limit [um] (|y| >= y_hard latches FAULT).
        pwm_max: the compiled PWM clamp, in [0, 1].
        boot_id: random per boot (None: drawn from ``rng``).
        proto: (major, minor) protocol version this firmware speaks.
        fw: firmware version (major, minor, patch).
    """

    def __init__(self, device_id: int = 0x5649_5631, y_hard_um: int = 15_000, pwm_max: float = 1.0,
                 boot_id: int | None = None, proto: tuple[int, int] = (C.PROTO_MAJOR, C.PROTO_MINOR),
                 fw: tuple[int, int, int] = (1, 0, 0), rng: random.Random | None = None):
        self.rng = rng or random.Random(0)
        self.device_id, self.y_hard_um, self.proto, self.fw = device_id, y_hard_um, proto, fw
        self.pwm_max_q = C.q15(pwm_max)
        self.boot_id = self.rng.getrandbits(32) if boot_id is None else boot_id
        self.state = C.BOOT
        self.latched = 0             # latched status bits (WDT_TRIP, LIMIT_x, ESTOP_HW, ENC_x_FAULT)
        self.pending = C.ST_BOOT     # bits reported in the next TLM, then cleared (CMD_REJECTED, RX_OVERFLOW, ...)
        self.wdt_ms, self.tlm_hz = 250, 50
        self.session = 0
        self.tx_seq = 0
        self.last_host_seq = 0
        self.cmd_seq = 0             # last applied CMD seq
        self.t_cmd_us = 0            # when it was applied
        self.t_last_valid_us: int | None = None
        self.cmd_q = (0, 0)          # commanded PWM (Q15), after the clamp
        self.rx_bad = 0              # wrapping u16 count of rejected frames
        self.estop = False           # the hardware e-stop input
        self._stall_since = [None, None]
        self._over_limit = 0         # status bits of the displacements now at or past y_hard
        self._last_nack_us = -NACK_MIN_GAP_US
        self.applied: list[int] = []  # applied CMD seqs (tests check they strictly increase)
        self.events: list[tuple[int, str]] = []

    # ------------------------------------------------------------------------------------------------ outputs
    @property
    def outputs_q(self) -> tuple[int, int]:
        """PWM actually driven (Q15): zero unless ARMED."""
        return self.cmd_q if self.state == C.ARMED else (0, 0)

    @property
    def outputs(self) -> tuple[float, float]:
        """PWM actually driven, in [-pwm_max, pwm_max]."""
        u, d = self.outputs_q
        return C.from_q15(u), C.from_q15(d)

    def _fault(self, bits: int, why: str, now_us: int) -> None:
        self.latched |= bits
        if self.state != C.FAULT:
            self.events.append((now_us, f"fault:{why}"))
        self.state = C.FAULT
        self.cmd_q = (0, 0)

    # ------------------------------------------------------------------------------------------------ rx
    def rx_rejected(self, n: int = 1) -> None:
        """A frame the decoder dropped (bad COBS, length, CRC, version, range): counted, reported."""
        self.rx_bad = (self.rx_bad + n) & 0xFFFF
        self.pending |= C.ST_CMD_REJECTED

    def rx_overflow(self) -> None:
        """The receive buffer overflowed: flag it in the next TLM."""
        self.rx_bad = (self.rx_bad + 1) & 0xFFFF
        self.pending |= C.ST_RX_OVERFLOW

    def handle(self, msg: C.Message, now_us: int) -> list[bytes]:
        """Apply one decoded host message; returns the reply frames (wire bytes)."""
        if msg.type == C.HELLO:
            return self._hello(msg, now_us)
        if msg.type == C.SET_MODE:
            return self._set_mode(msg, now_us)
        if msg.type == C.CMD:
            return self._cmd(msg, now_us)
        if msg.type == C.PING:
            return [self._tx(C.PONG, nonce=msg.fields["nonce"], t_dev_us=now_us & 0xFFFFFFFF)]
        self.rx_rejected()                      # a device->host type sent to the device
        return []

    def _nack(self, msg: C.Message, reason: int, now_us: int) -> list[bytes]:
        self.rx_bad = (self.rx_bad + 1) & 0xFFFF
        self.pending |= C.ST_CMD_REJECTED
        if now_us - self._last_nack_us < NACK_MIN_GAP_US:
            return []
        self._last_nack_us = now_us
        return [self._tx(C.NACK, ref_type=msg.type, ref_seq=msg.seq, reason=reason)]

    def _hello(self, msg: C.Message, now_us: int) -> list[bytes]:
        f = msg.fields
        if f["proto_major"] != self.proto[0]:
            return self._nack(msg, C.NACK_BAD_VERSION, now_us)
        self.wdt_ms = min(1000, max(100, int(f["wdt_ms"])))
        self.tlm_hz = min(500, max(10, int(f["tlm_hz"])))
        self.session = f["session"]
        self.last_host_seq = msg.seq
        if self.state == C.BOOT:
            self.state = C.DISARMED
        self.pending &= ~C.ST_BOOT
        return [self._tx(C.HELLO_ACK, proto_major=self.proto[0], proto_minor=self.proto[1], fw_major=self.fw[0],
                         fw_minor=self.fw[1], fw_patch=self.fw[2], device_id=self.device_id, boot_id=self.boot_id,
                         wdt_ms=self.wdt_ms, tlm_hz=self.tlm_hz, y_hard_um=self.y_hard_um, pwm_max=self.pwm_max_q,
                         session=self.session)]

    def _set_mode(self, msg: C.Message, now_us: int) -> list[bytes]:
        mode = msg.fields["mode"]
        if mode == C.MODE_DISARM:
            if self.state == C.ARMED:
                self.state = C.DISARMED
            self.cmd_q = (0, 0)
            return []
        if mode == C.MODE_ARM:
            if self.state != C.DISARMED:
                return self._nack(msg, C.NACK_BAD_TRANSITION, now_us)
            self.state = C.ARMED
            self.cmd_q = (0, 0)
            self.t_last_valid_us = now_us
            return []
        if mode == C.MODE_CLEAR_FAULT:
            if self.state != C.FAULT:
                return []
            if self.cause_active():
                return self._nack(msg, C.NACK_BAD_TRANSITION, now_us)
            self.latched = 0
            self.state = C.DISARMED
            self.events.append((now_us, "clear_fault"))
            return []
        return self._nack(msg, C.NACK_RANGE, now_us)

    def cause_active(self) -> bool:
        """Is the cause of a latched fault still present (e-stop pressed, displacement past the hard limit)?"""
        return self.estop or bool(self._over_limit)

    def _cmd(self, msg: C.Message, now_us: int) -> list[bytes]:
        f = msg.fields
        if msg.seq <= self.last_host_seq:
            return self._nack(msg, C.NACK_STALE_SEQ, now_us)
        if f["flags"] & C.FLAG_STOP:
            self.last_host_seq = msg.seq
            if self.state == C.ARMED:
                self.state = C.DISARMED
            self.cmd_q = (0, 0)
            return []
        if self.state != C.ARMED:
            return self._nack(msg, C.NACK_NOT_ARMED, now_us)
        if f["flags"] & ~C.FLAG_STOP:
            return self._nack(msg, C.NACK_RANGE, now_us)
        m = self.pwm_max_q
        u, d = f["pwm_u"], f["pwm_d"]
        if abs(u) > m or abs(d) > m:
            self.pending |= C.ST_CLAMPED
        self.cmd_q = (max(-m, min(m, u)), max(-m, min(m, d)))
        self.last_host_seq = self.cmd_seq = msg.seq
        self.t_cmd_us = self.t_last_valid_us = now_us
        self.applied.append(msg.seq)
        return []

    # ------------------------------------------------------------------------------------------------ time
    def tick(self, now_us: int, y_um: tuple[int, int] = (0, 0), rpm: tuple[float, float] = (0.0, 0.0)) -> None:
        """One sensor tick: watchdog, hard limits, e-stop, encoder stall (in this order)."""
        if self.state == C.ARMED and self.t_last_valid_us is not None and \
                now_us - self.t_last_valid_us > self.wdt_ms * 1000:
            self._fault(C.ST_WDT_TRIP, "watchdog", now_us)
        over = 0
        for i, bit in enumerate((C.ST_LIMIT_U, C.ST_LIMIT_D)):
            if y_um[i] != C.INVALID_Y and abs(y_um[i]) >= self.y_hard_um:
                over |= bit
        self._over_limit = over
        if over:
            self._fault(over, "hard_limit", now_us)
        if self.estop:
            self._fault(C.ST_ESTOP_HW, "estop", now_us)
        out = self.outputs
        for i, bit in enumerate((C.ST_ENC_U_FAULT, C.ST_ENC_D_FAULT)):
            if abs(out[i]) > STALL_PWM and abs(rpm[i]) < STALL_RPM:
                if self._stall_since[i] is None:
                    self._stall_since[i] = now_us
                elif now_us - self._stall_since[i] >= STALL_US:
                    self._fault(bit, "encoder_stall", now_us)
            else:
                self._stall_since[i] = None

    def telemetry(self, now_us: int, y_um: tuple[int, int], rpm: tuple[float, float],
                  sensor_valid: tuple[bool, bool] = (True, True)) -> bytes:
        """One TLM frame of the current sample (y in um, INT32_MIN where invalid; rpm in rpm)."""
        status = self.latched | self.pending
        y = list(y_um)
        for i, bit in enumerate((C.ST_SENSOR_U_INVALID, C.ST_SENSOR_D_INVALID)):
            if not sensor_valid[i] or y[i] == C.INVALID_Y:
                status |= bit
                y[i] = C.INVALID_Y
        self.pending &= C.ST_BOOT
        ou, od = self.outputs_q
        return self._tx(C.TLM, t_dev_us=now_us & 0xFFFFFFFF, cmd_seq=self.cmd_seq & 0xFFFFFFFF,
                        t_cmd_dev_us=self.t_cmd_us & 0xFFFFFFFF, y_u=int(y[0]), y_d=int(y[1]),
                        rpm_u=int(round(rpm[0] * 100)), rpm_d=int(round(rpm[1] * 100)), pwm_u_out=ou,
                        pwm_d_out=od, state=self.state, status=status & 0x0FFF, rx_bad=self.rx_bad)

    def _tx(self, msg_type: int, **fields) -> bytes:
        self.tx_seq += 1
        return C.encode(msg_type, self.tx_seq, **fields)


__all__ = ["Firmware"]
