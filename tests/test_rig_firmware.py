"""The device rules (docs/protocol.md) as a stateful hypothesis test, plus the watchdog and pacer tests."""

import math

from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule

from marl_viv.rig import codec as C
from marl_viv.rig.firmware import Firmware
from marl_viv.rig.pacer import Pacer


def _msg(t, seq, **f):
    [m] = C.StreamDecoder().feed(C.encode(t, seq, **f))
    return m


def hello(seq, major=1, session=7):
    return _msg(C.HELLO, seq, proto_major=major, proto_minor=0, wdt_ms=250, tlm_hz=50, session=session)


def cmd(seq, u=0.5, d=-0.5, flags=0):
    return _msg(C.CMD, seq, t_host_us=0, pwm_u=C.q15(u), pwm_d=C.q15(d), flags=flags)


def mode(seq, m):
    return _msg(C.SET_MODE, seq, mode=m)


class DeviceMachine(RuleBasedStateMachine):
    """Rules: send_cmd(seq, pwm), advance(ms), set_mode, inject(fault). The invariants of"""

    @initialize()
    def boot(self):
        self.fw = Firmware(pwm_max=0.8, y_hard_um=30000)
        self.now = 0
        self.seq = 0
        self.y = 0
        self.fw.handle(hello(self._next()), self.now)
        self.prev_state = self.fw.state
        self.last_op_clear = False

    def _next(self):
        self.seq += 1
        return self.seq

    @rule(jump=st.integers(-3, 3), u=st.floats(-1, 1), d=st.floats(-1, 1))
    def send_cmd(self, jump, u, d):
        s = max(1, self.seq + jump)       # sometimes stale or duplicate
        self.seq = max(self.seq, s)
        self.fw.handle(cmd(s, u, d), self.now)
        self.last_op_clear = False

    @rule(ms=st.integers(0, 400))
    def advance(self, ms):
        for _ in range(max(1, ms // 5)):
            self.now += 5000
            self.fw.tick(self.now, (self.y, 0), (100.0, 100.0))
        self.last_op_clear = False

    @rule(m=st.sampled_from([C.MODE_DISARM, C.MODE_ARM, C.MODE_CLEAR_FAULT]))
    def set_mode(self, m):
        self.fw.handle(mode(self._next(), m), self.now)
        self.last_op_clear = m == C.MODE_CLEAR_FAULT

    @rule(kind=st.sampled_from(["estop_on", "estop_off", "limit", "limit_off", "reboot_hello"]))
    def inject(self, kind):
        if kind == "estop_on":
            self.fw.estop = True
        elif kind == "estop_off":
            self.fw.estop = False
        elif kind == "limit":
            self.y = 31000
        elif kind == "limit_off":
            self.y = 0
        else:
            self.fw.handle(hello(self._next()), self.now)
        self.fw.tick(self.now, (self.y, 0), (100.0, 100.0))
        self.last_op_clear = False

    @invariant()
    def outputs_zero_unless_armed(self):
        if self.fw.state != C.ARMED:
            assert self.fw.outputs == (0.0, 0.0)

    @invariant()
    def outputs_within_pwm_max(self):
        assert all(abs(v) <= 0.8 + 1e-4 for v in self.fw.outputs)

    @invariant()
    def watchdog(self):
        if self.fw.state == C.ARMED and self.fw.t_last_valid_us is not None:
            assert self.now - self.fw.t_last_valid_us <= 250_000 + 5000

    @invariant()
    def applied_seq_strictly_increases(self):
        a = self.fw.applied
        assert all(x < y for x, y in zip(a, a[1:]))

    @invariant()
    def fault_never_clears_without_clear_fault(self):
        if self.prev_state == C.FAULT and self.fw.state != C.FAULT:
            assert self.last_op_clear
        self.prev_state = self.fw.state


DeviceMachine.TestCase.settings = settings(max_examples=150, stateful_step_count=40, deadline=None)
TestDeviceMachine = DeviceMachine.TestCase


def test_watchdog_zeroes_outputs_after_commands_stop():
    fw = Firmware()
    fw.handle(hello(1), 0)
    fw.handle(mode(2, C.MODE_ARM), 0)
    t, seq = 0, 2
    for _ in range(10):                   # 10 Hz commands: outputs follow them
        seq += 1
        fw.handle(cmd(seq, 0.6, 0.3), t)
        for _ in range(20):
            t += 5000
            fw.tick(t, (0, 0), (500.0, 500.0))
        assert fw.state == C.ARMED and abs(fw.outputs[0] - 0.6) < 1e-4
    stop_at = t
    while fw.outputs != (0.0, 0.0):
        t += 5000
        fw.tick(t, (0, 0), (500.0, 500.0))
    assert t - stop_at <= 250_000 + 5000
    assert fw.state == C.FAULT and fw.latched & C.ST_WDT_TRIP
    fw.handle(mode(seq + 1, C.MODE_ARM), t)      # ARM from FAULT is refused
    assert fw.state == C.FAULT
    fw.handle(mode(seq + 2, C.MODE_CLEAR_FAULT), t)
    assert fw.state == C.DISARMED and fw.latched == 0


def test_cmd_rules_stale_not_armed_and_clamp():
    fw = Firmware(pwm_max=0.5)
    fw.handle(hello(10), 0)
    assert fw.handle(cmd(11), 0) and fw.applied == []          # not armed: NACK
    fw.handle(mode(12, C.MODE_ARM), 0)
    fw.handle(cmd(13, 0.9, -0.9), 0)
    assert fw.outputs == (C.from_q15(C.q15(0.5)), -C.from_q15(C.q15(0.5)))
    tlm = C.StreamDecoder().feed(fw.telemetry(0, (0, 0), (0.0, 0.0)))[0]
    assert tlm.fields["status"] & C.ST_CLAMPED and tlm.fields["cmd_seq"] == 13
    nack = fw.handle(cmd(13, 0.1, 0.1), 100_000)                  # replayed seq: dropped, NACKed
    assert C.StreamDecoder().feed(nack[0])[0].fields["reason"] == C.NACK_STALE_SEQ
    assert fw.applied == [13]
    fw.handle(cmd(14, 0.0, 0.0, flags=C.FLAG_STOP), 100_000)
    assert fw.state == C.DISARMED and fw.outputs == (0.0, 0.0)


def test_hard_limit_estop_and_encoder_stall_latch_fault():
    for inject in ("limit", "estop", "stall"):
        fw = Firmware(y_hard_um=20000)
        fw.handle(hello(1), 0)
        fw.handle(mode(2, C.MODE_ARM), 0)
        t, seq = 0, 2
        y, rpm = (0, 0), (300.0, 300.0)
        if inject == "limit":
            y = (20000, 0)
        elif inject == "estop":
            fw.estop = True
        else:
            rpm = (0.0, 300.0)
        for _ in range(120):
            t += 5000
            if t % 100_000 == 0:
                seq += 1
                fw.handle(cmd(seq, 0.9, 0.0), t)
            fw.tick(t, y, rpm)
        assert fw.state == C.FAULT, inject
        bit = {"limit": C.ST_LIMIT_U, "estop": C.ST_ESTOP_HW, "stall": C.ST_ENC_U_FAULT}[inject]
        assert fw.latched & bit
        if inject in ("limit", "estop"):      # the cause is still there: CLEAR_FAULT is refused
            fw.handle(mode(seq + 1, C.MODE_CLEAR_FAULT), t)
            assert fw.state == C.FAULT


def test_protocol_major_mismatch_is_nacked():
    fw = Firmware()
    out = fw.handle(hello(1, major=2), 0)
    assert C.StreamDecoder().feed(out[0])[0].fields["reason"] == C.NACK_BAD_VERSION
    assert fw.state == C.BOOT


class VirtualClock:
    def __init__(self):
        self.t = 0.0

    def now(self):
        return self.t

    def sleep(self, dt):
        self.t += dt


def test_pacer_skips_exactly_the_missed_ticks_and_keeps_the_grid():
    clk = VirtualClock()
    p = Pacer(0.1, clk.now, clk.sleep, t0=0.0)
    tick = p.wait()
    assert tick.k == 1 and tick.skipped == 0 and math.isclose(tick.wake, 0.1)
    clk.t += 0.25                       # a 250 ms step
    tick = p.wait()
    assert tick.skipped == 2 and tick.k == 4 and math.isclose(tick.deadline, 0.4) and math.isclose(clk.t, 0.4)
    clk.t += 0.13                       # 130 ms: late, but less than a period past the deadline: no skip
    tick = p.wait()
    assert tick.skipped == 0 and tick.k == 5 and math.isclose(tick.wake, 0.53)
    tick = p.wait()
    assert tick.k == 6 and math.isclose(tick.wake, 0.6)


def test_pacer_does_not_drift_over_a_million_ticks():
    clk = VirtualClock()
    p = Pacer(0.1, clk.now, clk.sleep, t0=0.0)
    for i in range(1_000_000):
        clk.t += 0.0123 if i % 7 else 0.0871     # work of varying length, always under a period
        tick = p.wait()
    assert tick.k == 1_000_000 and p.skipped_total == 0
    assert abs(clk.t - 100_000.0) < 1e-6
