"""The parts of RigPlant on their own, without a link or a device: the telemetry checks, the step-log recorder and
the hold loop (the whole loop over the emulator is tested in test_rig_pty.py)."""

from __future__ import annotations

import dataclasses
import json
import threading
import time
from types import SimpleNamespace

import pytest
import torch

from marl_viv.config import load_rig_config
from marl_viv.rig import codec as C
from marl_viv.rig.checks import TelemetryChecks
from marl_viv.rig.hold import HoldLoop
from marl_viv.rig.recorder import EpisodeRecorder
from marl_viv.rig.steplog import StepLog, read_jsonl

CFG = load_rig_config("emulator")
UM = CFG.y_um_per_d


class FakeLink:
    """What the checks read of a RigLink: the newest frame with its receive time, down, rebooted, last_rx."""

    def __init__(self):
        self.newest, self.down, self.rebooted, self.last_rx = None, False, False, None
        self.seq = 0
        self.acks = {}
        self.counters = dataclasses.make_dataclass("Counters", [("tx_frames", int, 0)])()
        self.decoder = SimpleNamespace(counters=SimpleNamespace(bad_crc=0))

    def frame(self, t_rx, y_u=0.0, y_d=0.0, t_dev_us=None, state=C.ARMED, status=0, raw_u=None):
        self.seq += 1
        f = {"y_u": raw_u if raw_u is not None else int(y_u * UM), "y_d": int(y_d * UM), "rpm_u": 12000,
             "rpm_d": -500, "t_dev_us": t_dev_us if t_dev_us is not None else int(t_rx * 1e6), "state": state,
             "status": status}
        self.newest, self.last_rx = (C.Message(0, "TLM", self.seq, f), t_rx), t_rx


def checks():
    counters = {"obs_stale_steps": 0, "invalid_samples": 0, "soft_limit_stops": 0}
    faults = []
    return TelemetryChecks(CFG, 1.0, counters, {"obs_age_ms": []}, faults.append), counters, faults


def test_a_fresh_frame_gives_y_over_d_and_rpm():
    ch, counters, _ = checks()
    link = FakeLink()
    link.frame(1.0, y_u=0.3, y_d=-0.2)
    y, rpm, info = ch.measure(link, 1.01)
    assert y == pytest.approx([0.3, -0.2], abs=1e-4) and rpm == [120.0, -5.0]
    assert info["abort"] is None and info["valid"] == [1, 1] and info["flags"] == []


def test_no_frame_or_a_silent_link_ends_the_episode():
    ch, _, _ = checks()
    link = FakeLink()
    assert ch.measure(link, 1.0)[2]["abort"] == "link_stale"
    link.frame(1.0)
    assert ch.measure(link, 1.0 + CFG.link_stale_ms / 1e3 + 0.01)[2]["abort"] == "link_stale"
    link.down = True
    assert ch.measure(link, 1.0)[2]["abort"] == "link_down"


def test_an_old_observation_three_ticks_running_aborts():
    ch, counters, _ = checks()
    link = FakeLink()
    late = CFG.obs_stale_ms / 1e3 + 0.005
    got = []
    for k in range(3):
        link.frame(1.0 + 0.1 * k)
        got.append(ch.measure(link, 1.0 + 0.1 * k + late)[2])
    assert [i["abort"] for i in got] == [None, None, "obs_stale"] and counters["obs_stale_steps"] == 3
    assert all("obs_stale" in i["flags"] for i in got)


def test_a_spike_is_never_passed_on_and_three_invalid_samples_abort():
    ch, counters, _ = checks()
    link = FakeLink()
    link.frame(1.0, y_u=0.1)
    ch.measure(link, 1.0)
    link.frame(1.1, y_u=0.1 + 2.0)            # 2 D in 0.1 s: faster than v_max = 10 D/s allows
    y, _, info = ch.measure(link, 1.1)
    assert y[0] == pytest.approx(0.1, abs=1e-4) and info["valid"] == [0, 1] and "sensor_invalid_u" in info["flags"]
    link.frame(1.2, raw_u=C.INVALID_Y)
    ch.measure(link, 1.2)
    link.frame(1.3, y_u=0.1, status=C.ST_SENSOR_U_INVALID)
    y, _, info = ch.measure(link, 1.3)
    assert info["abort"] == "sensor_invalid" and counters["invalid_samples"] == 3 and y[0] == pytest.approx(0.1, 1e-3)
    ch.reset_runs()
    link.frame(1.4, y_u=0.5)
    assert ch.measure(link, 1.4)[2]["abort"] is None        # after a recovery: a new start, no jump test


def test_device_state_and_the_soft_limit():
    ch, counters, faults = checks()
    link = FakeLink()
    link.frame(1.0, y_u=1.0)
    assert ch.measure(link, 1.0)[2]["abort"] == "safety_stop" and counters["soft_limit_stops"] == 1
    link.frame(1.1, state=C.FAULT, status=C.ST_WDT_TRIP)
    info = ch.measure(link, 1.1)[2]
    assert info["abort"] == "device_fault" and info["status"] == ["WDT_TRIP"] and faults == [C.ST_WDT_TRIP]
    link.frame(1.2, status=C.ST_BOOT)
    assert ch.measure(link, 1.2)[2]["abort"] == "device_reboot"
    link.frame(1.3, y_u=5.0)
    assert ch.measure(link, 1.3, check=False)[2]["abort"] is None      # reading only: no checks


def recorder(tmp_path, log=True):
    counters = {"steps_executed": 0, "physical_episodes": 0, "steps_logged": 0}
    events, failures = [], []
    link = FakeLink()
    rec = EpisodeRecorder(StepLog(tmp_path, 10) if log else None, tmp_path, 0.0, counters,
                          {"rtt_ms": [], "cmd_dev_dt_ms": []}, link, lambda k, **f: events.append(k),
                          failures.append)
    return rec, counters, events, link


def test_the_recorder_writes_one_line_per_tick_and_carries_reward_and_ack(tmp_path):
    rec, counters, events, link = recorder(tmp_path)
    rec.tick({"step": 0, "cmd_seq": 7, "t_cmd_tx": 1.0})
    link.acks[7] = (1.004, 123)
    rec.prev_reward = -0.5
    rec.tick({"step": 1})
    rec.end_train_episode(last_step=1)
    rec.next_episode("hold")                  # nothing written yet in episode 1: it only changes its kind
    rec.tick({"step": 2})
    rec.log.close()
    first = [r for r in read_jsonl(tmp_path / "episodes" / "00000.jsonl") if "step" in r]
    assert [r["step"] for r in first] == [0, 1] and first[1]["prev"] == {"reward": -0.5, "t_cmd_ack": 1.004,
                                                                           "t_cmd_dev_us": 123}
    assert rec.timing["rtt_ms"] == [pytest.approx(4.0)]
    second = read_jsonl(tmp_path / "episodes" / "00001.jsonl")
    assert [r.get("kind") for r in second if "step" in r] == ["hold"] and rec.episode_index == 1
    assert counters == {"steps_executed": 3, "physical_episodes": 2, "steps_logged": 0} and "counters" in events
    assert rec.train_episode == 1


def test_a_failed_write_goes_to_the_disk_failure_handler(tmp_path):
    rec, *_ = recorder(tmp_path)
    rec.log.opener = lambda path, mode: open("/dev/full", mode)
    got = []
    rec.on_disk_failure = got.append
    rec.tick({"step": 0})
    rec.tick({"step": 1})
    assert got and all(isinstance(e, OSError) for e in got)


def test_the_hold_loop_ticks_on_its_thread_and_surfaces_its_error():
    lock, calls, order = threading.RLock(), [], []

    def tick():
        calls.append(threading.current_thread().name)
        time.sleep(0.001)
    with HoldLoop(tick, lock, lambda: order.append("enter"), lambda: order.append("leave")):
        while len(calls) < 5:
            time.sleep(0.001)
    n = len(calls)
    time.sleep(0.01)
    assert len(calls) == n and set(calls) == {"rig-hold"} and order == ["enter", "leave"]

    def broken():
        raise OSError("log write failed")
    with pytest.raises(OSError, match="log write failed"):
        with HoldLoop(broken, lock, lambda: None, lambda: order.append("left")):
            time.sleep(0.01)
    assert order[-1] == "left"            # the plant switched back to a training episode first


def test_meta_lines_are_json(tmp_path):
    rec, *_ = recorder(tmp_path)
    rec.tick({"step": 0})
    rec.end_train_episode(0)
    rec.log.close()
    lines = (tmp_path / "episodes" / "00000.jsonl").read_text().splitlines()
    assert json.loads(lines[-1])["episode_end"] == 0


def test_the_write_timeout_stays_in_real_time_at_a_time_scale():
    # pyserial checks its write timeout after os.write returns, so a thread that waits a GIL switch interval (5 ms)
    # for the interpreter fails a write that went out. Scaled by 10 the timeout would be exactly that 5 ms.
    from marl_viv.rig.link import SerialTransport

    tr = SerialTransport("loop://", 115200, scale=10.0)
    tr.open()
    try:
        assert tr.ser.write_timeout == SerialTransport.WRITE_TIMEOUT_S == 0.05
        assert tr.ser.timeout == pytest.approx(0.001)          # the reader's poll still follows the scale
        tr.write(b"abc")
        assert tr.read(8) == b"abc"
    finally:
        tr.close()


class _Device:
    """An in-memory transport whose device answers each HELLO with ``reply`` (wire bytes) or stays silent."""

    def __init__(self, reply=None):
        self.reply, self.inbox = reply, b""

    def open(self):
        pass

    def read(self, n):
        out, self.inbox = self.inbox[:n], self.inbox[n:]
        if not out:
            time.sleep(0.002)
        return out

    def write(self, data):
        body = C.StreamDecoder().feed(data)
        if self.reply is not None and any(m.type == C.HELLO for m in body):
            self.inbox += self.reply(body[-1].seq)

    def reset_input(self):
        self.inbox = b""

    def close(self):
        pass


@pytest.mark.parametrize("nack, error", [
    (None, "no HELLO_ACK within 0.5 s"),                        # silent: a timeout, even after an earlier NACK
    ((C.HELLO, C.NACK_STALE_SEQ), "no HELLO_ACK within 0.5 s"),   # another NACK of HELLO is no version refusal
    ((C.HELLO, C.NACK_BAD_VERSION), "refused HELLO (NACK): it does not speak protocol 1.x"),
])
def test_only_a_version_nack_of_hello_is_called_a_protocol_mismatch(nack, error):
    """A NACK counted before the handshake (a stale CMD before a reconnect) once turned a plain handshake timeout
    on a loaded machine into "does not speak protocol 1.x"."""
    from marl_viv.errors import RigError
    from marl_viv.rig.link import Clock, LinkDown, RigLink

    reply = None if nack is None else (lambda seq: C.encode(C.NACK, 1, ref_type=nack[0], ref_seq=seq,
                                                            reason=nack[1]))
    link = RigLink(dataclasses.replace(CFG, handshake_timeout_s=0.5), lambda: _Device(reply), Clock(1.0))
    link.open()
    try:
        link.counters.nacks = 1                     # a NACK of a stale CMD, before this handshake
        with pytest.raises(RigError) as got:            # LinkDown is a RigError: a reconnect may follow
            link._hello()
        assert error in str(got.value)
        assert isinstance(got.value, LinkDown) != (nack is not None and nack[1] == C.NACK_BAD_VERSION)
    finally:
        link.close()


def test_a_command_registered_while_the_reader_confirms_others_waits_for_it():
    """The reader thread scans the pending commands when a TLM confirms them while the control thread registers
    the next one: unguarded, the insertion met the scan ("dictionary changed size during iteration", seen in a
    probe on a loaded machine) and the reader thread died. Here the scan pauses after its first key until the
    other thread has tried to send; the send waits for the scan and both complete."""
    from marl_viv.rig.link import Clock, RigLink

    scanning, sent = threading.Event(), threading.Event()

    class SlowScan(dict):
        def __iter__(self):
            for i, k in enumerate(dict.__iter__(self)):
                yield k
                if i == 0:
                    scanning.set()
                    sent.wait(0.3)          # the other thread's send runs now, or waits for the scan to end

    link = RigLink(CFG, lambda: _Device(), Clock(1.0))
    link.open()
    try:
        link._pending = SlowScan({1: 0.0, 2: 0.0, 3: 0.0})
        errors = []

        def control():
            scanning.wait(2.0)
            try:
                link.send_cmd(0.1, 0.1)
            except Exception as err:        # noqa: BLE001 (the test reports whatever the send raised)
                errors.append(err)
            sent.set()
        t = threading.Thread(target=control)
        t.start()
        fields = {"status": 0, "rx_bad": 0, "cmd_seq": 2, "t_cmd_dev_us": 5}
        link._handle(C.Message(C.TLM, "TLM", 1, fields), 1.0)        # raised RuntimeError before the lock
        t.join(2.0)
        assert not errors and set(link._pending) == {3, link.tx_seq} and set(link.acks) == {1, 2}
    finally:
        link.close()


# ---------------------------------------------------------------------------------------- pause and resume
class HeldPlant:
    """A rig's pause / resume over the surrogate (num_envs = 1): ``resume`` runs ``held`` ticks of the safe action,
    as the hold's thread does, and every tick goes to ``recent`` as RigPlant keeps it; ``calls`` records the order."""

    def __init__(self, cfg, held: int = 7):
        import collections

        from marl_viv.plant.surrogate import SurrogatePlant

        self.inner = SurrogatePlant(cfg.plant, num_envs=1, seed=cfg.seed)
        self.held, self.calls, self.paused = held, [], False
        self.recent = collections.deque(maxlen=1000)

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def step(self, a):
        self.calls.append("step")
        out = self.inner.step(a)
        self.recent.append((out.y_over_d[0].tolist(), a[0].clamp(-1, 1).tolist()))
        return out

    def idle(self):
        self.calls.append("idle")
        self.paused = True

    def resume(self):
        self.calls.append("resume")
        was, self.paused = self.paused, False
        for _ in range(self.held if was else 0):
            out = self.inner.step(torch.zeros(1, 2, dtype=self.inner.dtype))
            self.recent.append((out.y_over_d[0].tolist(), [0.0, 0.0]))
        return was


def _held_core(*over):
    from marl_viv.config import load_config
    from marl_viv.envs import TandemCore

    cfg = load_config(overrides=["env.num_envs=1", "env.episode_steps=16", "train.num_steps_per_env=16", *over])
    plant = HeldPlant(cfg)
    return cfg, TandemCore(cfg, plant=plant), plant


def test_a_resumed_core_observes_the_held_ticks():
    """After a hold the history and RMS window are the rig's last T and N_w ticks, held ones included (their
    command 0), not what they were when the hold began."""
    cfg, core, plant = _held_core()
    core.reset(seed=0)
    for k in range(20):
        core.step(torch.full((1, 2), 0.5 if k % 2 else -0.5))
    assert core.pause_plant() and plant.paused
    before = core.hist.clone()
    assert core.resume_plant() and not core.resume_plant()      # the second: nothing was held
    t, w = cfg.obs.history, cfg.reward.window
    ticks = list(plant.recent)
    y = torch.tensor([p[0] for p in ticks[-t:]], dtype=core.dtype)
    a = torch.tensor([p[1] for p in ticks[-t:]], dtype=core.dtype)
    assert torch.equal(core.hist[0, 0:2], y.T) and torch.equal(core.hist[0, 2:4], a.T)
    assert torch.equal(core.ywin[0], y[-w:]) and torch.equal(core.last_action, a[-1:])
    assert torch.equal(core.hist[0, 2:4, -7:], torch.zeros(2, 7)) and torch.equal(core.hist[0, 2:4, :8].abs(),
                                                                                  torch.full((2, 8), 0.5))
    assert not torch.equal(before, core.hist)
    from marl_viv.envs import TandemCore

    surrogate = TandemCore(cfg)                 # no rig: nothing to hold, nothing changes
    surrogate.reset(seed=0)
    h = surrogate.hist.clone()
    assert not surrogate.pause_plant() and not surrogate.resume_plant() and torch.equal(h, surrogate.hist)


def test_the_trainer_holds_a_rig_between_rollouts_and_acts_on_fresh_ticks():
    """ppo on a rig: held from its reset to the first rollout and from each rollout's end to the next one's first
    action (GAE, update, checkpoint, logs), and each rollout's first action is computed on the resumed history."""
    from marl_viv.training.runner import make_trainer

    cfg, core, plant = _held_core("train.algo=ppo")
    seen = []
    resume = core.resume_plant

    def spy():
        fresh = resume()
        seen.append(core.observation().float().clone())
        return fresh
    core.resume_plant = spy
    tr = make_trainer(cfg, None, core=core)
    tr.after_update = lambda t: plant.calls.append("checkpoint")
    warm = ["step"] * cfg.obs.history            # the reset's uncontrolled steps, then the hold
    assert plant.calls == warm + ["idle"]
    tr.iterate()
    tr.iterate()
    rollout = ["resume"] + ["step"] * 16 + ["idle", "checkpoint"]
    assert plant.calls == warm + ["idle"] + rollout + rollout
    first = tr.algs[0].storage.observations["policy"][0]       # what the second rollout's first action saw
    assert torch.equal(first, seen[-1]) and torch.equal(seen[-1].reshape(4, 15)[2:4, -7:], torch.zeros(2, 7))


def test_sb3_holds_a_rig_between_rollouts_and_acts_on_fresh_ticks():
    """sb3_ppo on a rig (the paper's protocol): held from each rollout's end to the next one's first action, which
    SB3 computes on the resumed history, not on the observation it kept from before the hold."""
    from marl_viv.training.runner import make_trainer

    cfg, core, plant = _held_core("train.algo=sb3_ppo", "train.batch_size=16")
    seen = []
    resume = core.resume_plant

    def spy():
        fresh = resume()
        seen.append(core.observation().float().numpy().copy())
        return fresh
    core.resume_plant = spy
    tr = make_trainer(cfg, None, core=core)
    tr.after_update = lambda t: plant.calls.append("checkpoint")
    tr.iterate()
    tr.iterate()
    warm = ["step"] * cfg.obs.history             # SB3 resets in its first learn()
    assert plant.calls == (["resume"] + warm + ["step"] * 16 + ["idle", "checkpoint"]
                           + ["resume"] + ["step"] * 16 + ["idle", "checkpoint"])
    first = tr.model.rollout_buffer.observations[0]           # what the second rollout's first action saw
    assert (first == seen[-1]).all() and (seen[-1].reshape(4, 15)[2:4, -7:] == 0).all()
