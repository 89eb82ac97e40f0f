"""Integration over a real pseudo-terminal with the real serial.Serial (docs/protocol.md).

One device emulator process (the firmware rules around the surrogate) serves the whole module in real time (the
margins of the contract are tens of ms, and this VM stalls whole processes for 20-90 ms now and then: at 5x those
stalls become spurious aborts); each test connects a host, injects a fault through the emulator's control channel
or from the host side, and asserts the host's reaction and its counter. The emulator outlives the host objects, as
a rig does.
"""

import json

import pytest
import torch

from marl_viv.config import PlantCfg, load_rig_config
from marl_viv.errors import ConfigError, LinkDown, RigError
from marl_viv.rig import codec as C
from marl_viv.rig.emulator import EmulatorProcess
from marl_viv.rig.link import Clock, RigLink, SerialTransport
from marl_viv.errors import DiskError
from marl_viv.rig.plant import RigPlant
from marl_viv.training.rig_session import RunLock
from marl_viv.rig.steplog import read_jsonl

pytestmark = [pytest.mark.pty, pytest.mark.timeout(240)]
SCALE = 1.0


@pytest.fixture(scope="module")
def emu(tmp_path_factory):
    d = tmp_path_factory.mktemp("rig")
    rig = load_rig_config("emulator", [f"time_scale={SCALE}"])
    e = EmulatorProcess(d / "rig", PlantCfg(), rig, seed=3)
    yield e
    e.close()


def rig_cfg(emu, *over):
    scale = json.loads(emu.spec_path.read_text())["rig"]["time_scale"]
    return load_rig_config("emulator", [f"port={emu.link}", f"time_scale={scale}", *over])


_OPEN: list = []


def make(emu, tmp_path, *over, run=True):
    p = RigPlant(rig_cfg(emu, *over), run=tmp_path if run else None, plant_cfg=PlantCfg(), emulator=emu)
    _OPEN.append(p)
    return p


def steps(plant, n, a=(0.0, 0.0)):
    out = []
    for _ in range(n):
        out.append(plant.step(torch.tensor([a])))
    return out


def aborts(outs):
    return [o.abort_reason[0] for o in outs if o.abort is not None and bool(o.abort[0])]


@pytest.fixture(autouse=True)
def healthy_device(emu):
    """Every test starts with a booted device without faults (a reboot clears the latches and the e-stop)."""
    emu.control("faults", flip_per_byte=0.0, drop_per_frame=0.0, dup_per_frame=0.0, garbage_per_s=0.0)
    emu.control("proto_major", value=1)
    emu.control("estop", on=False)
    emu.control("reboot")
    yield
    while _OPEN:              # a failed test must not leave the port locked for the next one
        _OPEN.pop().close()


def test_handshake_arm_step_and_log(emu, tmp_path):
    p = make(emu, tmp_path)
    p.reset()
    outs = steps(p, 30, (0.4, -0.4))
    f = p.link.newest[0].fields        # what the device drives, from its own telemetry
    assert f["state"] == C.ARMED and (f["pwm_u_out"], f["pwm_d_out"]) == (C.q15(0.4), C.q15(-0.4))
    s = p.close()
    assert emu.control("stats")["outputs"] == [0.0, 0.0] and s["motors_stopped_at_close"]
    assert s["steps_lost"] == 0 and s["steps_executed"] == s["steps_logged"] == 31
    recs = [r for f in sorted((tmp_path / "episodes").glob("*.jsonl")) for r in read_jsonl(f) if "step" in r]
    assert [r["step"] for r in recs] == list(range(31))
    for key in ("t_deadline", "t_wake", "t_obs_rx", "tlm_seq", "t_dev_us", "t_cmd_tx", "cmd_seq"):
        # a line without a command must say why (an abort, e.g. a VM stall past the host watchdog)
        missing = [r for r in recs[1:-1] if key not in r and "abort_before_cmd" not in r]
        assert not missing, (key, missing[:2], s["aborts"])
    # each command's confirmation (the first TLM with cmd_seq >= it) rides on the next line
    acked = [r for r in recs[1:] if "t_cmd_ack" in r.get("prev", {})]
    assert len(acked) >= 0.9 * len(recs[1:])
    assert all(r["prev"]["t_cmd_ack"] > prev["t_cmd_tx"] for prev, r in zip(recs, recs[1:]) if r in acked)
    assert all(o.y_over_d.shape == (1, 2) and o.rpm.shape == (1, 2) for o in outs)
    assert (tmp_path / "run_summary.json").exists()


def test_wrong_device_id_is_refused_before_anything_moves(emu, tmp_path):
    applied = emu.control("stats")["applied"]
    with pytest.raises(RigError, match="device_id"):
        make(emu, tmp_path, "device_id=1")
    st = emu.control("stats")
    assert st["applied"] == applied and st["state"] != C.ARMED


def test_protocol_major_mismatch_is_refused(emu, tmp_path):
    emu.control("proto_major", value=2)
    emu.control("reboot")
    try:
        with pytest.raises(RigError, match="protocol"):
            make(emu, tmp_path)
    finally:
        emu.control("proto_major", value=1)
        emu.control("reboot")
    assert emu.control("stats")["state"] != C.ARMED


def test_old_firmware_is_refused(emu, tmp_path):
    with pytest.raises(RigError, match="firmware 1.0.0"):
        make(emu, tmp_path, "firmware_min=[2,0,0]")
    assert emu.control("stats")["state"] != C.ARMED


def test_second_host_on_the_same_port_is_refused(emu, tmp_path):
    p = make(emu, tmp_path / "a")
    try:
        with pytest.raises(RigError, match="port"):
            make(emu, tmp_path / "b", "handshake_timeout_s=1.0")
    finally:
        p.close()


def test_wrong_port_is_a_clear_error(tmp_path):
    cfg = load_rig_config("emulator", [f"port={tmp_path / 'no_such_tty'}", "handshake_timeout_s=0.5",
                                       "baseline_rms=[0.46,0.49]"])
    with pytest.raises(RigError, match="No device answered") as err:
        RigPlant(cfg, run=tmp_path / "run", plant_cfg=PlantCfg())
    assert "rig.port" in str(err.value) and "no_such_tty" in str(err.value)


def test_run_directory_lock(tmp_path):
    lock = RunLock(tmp_path)
    with pytest.raises(ConfigError, match="in use"):
        RunLock(tmp_path)
    lock.release()
    RunLock(tmp_path).release()


def test_device_watchdog_zeroes_motors_when_commands_stop(emu):
    cfg = rig_cfg(emu)
    clock = Clock(SCALE)
    link = RigLink(cfg, lambda: SerialTransport(str(emu.link), cfg.baud, SCALE), clock)
    # open and handshake as the safety supervisor does (safety.connect), again after a LinkDown: the fixture's
    # reboot can still hold the port when a loaded machine runs this first (seen in a full suite, never alone)
    for attempt in range(5):
        link.open()
        try:
            link.handshake({"WDT_TRIP"})
            break
        except LinkDown:
            link.close()
            if attempt == 4:
                raise
            clock.sleep(0.5)
    try:
        link.arm()
        for _ in range(5):
            link.send_cmd(0.7, 0.7)
            clock.sleep(0.1)
        assert link.newest[0].fields["pwm_u_out"] == C.q15(0.7)
        assert link.wait_tlm(lambda f: f["pwm_u_out"] == 0, 1, 2.0)       # no more commands from here
        f = link.newest[0].fields
        assert f["state"] == C.FAULT and f["status"] & C.ST_WDT_TRIP
        # in device time: the motors stopped within the watchdog (250 ms) plus one TLM period (20 ms)
        assert ((f["t_dev_us"] - f["t_cmd_dev_us"]) & 0xFFFFFFFF) <= 250_000 + 20_000 + 5_000
        link.set_mode(C.MODE_ARM)                                           # a fault never clears by ARM
        assert not link.wait_tlm(lambda f: f["state"] != C.FAULT, 1, 0.3)
    finally:
        link.close()


def test_host_watchdog_disarms_a_hung_step(emu, tmp_path):
    p = make(emu, tmp_path)
    steps(p, 5)
    p.clock.sleep(0.3)                      # the policy hangs for 300 ms: the supervisor DISARMs at 150 ms
    st = emu.control("stats")
    assert st["state"] == C.DISARMED, (st["fw_events"][-3:], p.counters["aborts"], p.counters["host_watchdog_stops"])
    outs = steps(p, 3)
    s = p.close()
    assert "host_wdt" in aborts(outs)[:1] and s["host_watchdog_stops"] >= 1 and s["steps_lost"] == 0


def test_overrun_is_flagged_and_three_in_a_row_abort(emu, tmp_path):
    p = make(emu, tmp_path)
    steps(p, 3)
    p.clock.sleep(0.105)                    # one 105 ms step: tolerated, flagged
    steps(p, 2)
    assert p.counters["overrun_steps"] >= 1, p.counters["aborts"]
    outs = []
    for _attempt in range(3):               # a VM stall can trip the device watchdog first: try again
        for _ in range(3):
            p.clock.sleep(0.105)
            outs += steps(p, 1)
        if "overrun" in aborts(outs):
            break
        steps(p, 3)
    s = p.close()
    assert "overrun" in aborts(outs) and s["aborts"].get("overrun", 0) >= 1
    recs = [r for f in sorted((tmp_path / "episodes").glob("*.jsonl")) for r in read_jsonl(f) if "step" in r]
    assert any("overrun" in r.get("flags", []) for r in recs)


def test_link_drop_reconnects_and_counts(emu, tmp_path):
    p = make(emu, tmp_path)
    steps(p, 5)
    emu.send("link_drop", down_s=1.0)
    outs = steps(p, 25)
    s = p.close()
    assert s["reconnects"] >= 1 and s["recoveries"] >= 1 and s["steps_lost"] == 0
    assert set(aborts(outs)) & {"link_down", "link_stale", "obs_stale"}
    assert emu.control("stats")["link_drops"] >= 1


def test_stall_flags_stale_observations(emu, tmp_path):
    p = make(emu, tmp_path)
    steps(p, 5)
    emu.send("stall", s=0.4)
    outs = steps(p, 15)
    s = p.close()
    assert s["obs_stale_steps"] >= 1 and set(aborts(outs)) & {"obs_stale", "link_stale", "device_fault"}


def test_corrupted_frames_are_dropped_and_counted(emu, tmp_path):
    p = make(emu, tmp_path)
    emu.send("faults", flip_per_byte=0.003)
    steps(p, 40)
    emu.send("faults", flip_per_byte=0.0)
    s = p.close()
    f = s["frames"]
    assert f["rx_bad_cobs"] + f["rx_bad_crc"] + f["rx_bad_len"] + f["rx_unknown"] + f["rx_bad_range"] > 0
    assert f["resyncs"] >= 1
    assert emu.control("stats")["shim"]["flipped_bytes"] > 0


def test_garbage_burst_resyncs(emu, tmp_path):
    p = make(emu, tmp_path)
    steps(p, 3)
    for _ in range(3):
        emu.send("garbage", n=60)
        steps(p, 2)
    s = p.close()
    assert s["frames"]["rx_bad_cobs"] + s["frames"]["rx_bad_crc"] + s["frames"]["rx_overflow"] + \
        s["frames"]["rx_bad_len"] + s["frames"]["rx_unknown"] >= 1
    assert s["steps_lost"] == 0


def test_replayed_command_is_nacked(emu, tmp_path):
    p = make(emu, tmp_path)
    steps(p, 3)
    seq = p.link.tx_seq
    with p.link.write_lock:
        p.link.transport.write(C.encode(C.CMD, seq - 1, t_host_us=0, pwm_u=C.q15(0.9), pwm_d=0, flags=0))
    steps(p, 3)
    s = p.close()
    assert s["frames"]["nacks"] >= 1


def test_telemetry_gaps_and_duplicates_are_counted(emu, tmp_path):
    p = make(emu, tmp_path)
    emu.send("faults", drop_per_frame=0.05, dup_per_frame=0.05)
    steps(p, 40)
    emu.send("faults", drop_per_frame=0.0, dup_per_frame=0.0)
    s = p.close()
    assert s["frames"]["tlm_lost"] > 0 and s["frames"]["tlm_stale"] > 0


def test_device_reboot_aborts_and_rehandshakes(emu, tmp_path):
    p = make(emu, tmp_path)
    boot0 = p.link.boot_id
    steps(p, 5)
    emu.send("reboot")
    outs = steps(p, 15)
    s = p.close()
    assert "device_reboot" in aborts(outs) and s["link"]["reboots"] >= 1 and p.link.boot_id != boot0


def test_sensor_dropout_holds_then_aborts(emu, tmp_path):
    p = make(emu, tmp_path)
    before = steps(p, 5)[-1].y_over_d.clone()
    emu.send("sensor", cyl=0, kind="dropout", ticks=24)           # 120 ms: one or two control steps
    outs = steps(p, 6)
    assert p.counters["invalid_samples"] >= 1 and "sensor_invalid" not in aborts(outs), (aborts(outs),
                                                                                         p.counters["aborts"])
    emu.send("sensor", cyl=1, kind="dropout", ticks=200)          # 1 s: three invalid steps -> abort
    outs = steps(p, 8)
    s = p.close()
    assert "sensor_invalid" in aborts(outs) and s["invalid_samples"] >= 3
    recs = [r for f in sorted((tmp_path / "episodes").glob("*.jsonl")) for r in read_jsonl(f) if "step" in r]
    held = [r for r in recs if r.get("obs_valid") == [0, 1]]
    assert held and before.shape == (1, 2)   # the invalid upstream samples were logged as such, not faked


def test_sensor_spike_is_not_passed_on(emu, tmp_path):
    """A +1.2 D sensor spike for 220 ms is flagged and held, never passed on. Whether one spike is caught depends on
    the vibration's phase: the rule |dy| > v_max dt (10 D/s x 100 ms = 1.0 D) lets a 1.2 D spike through when the
    cylinder moves ~0.5 D the other way in the same 100 ms (a full-suite run showed it; the rule itself is tested
    deterministically in test_rig_codec). So four spikes at different phases (7, 9 and 11 steps apart)."""
    p = make(emu, tmp_path)
    steps(p, 5)
    for gap in (7, 9, 11, 0):
        emu.send("sensor", cyl=0, kind="spike", ticks=44, magnitude=1.2)
        steps(p, 4 + gap)
    p.close()
    assert p.counters["invalid_samples"] >= 1
    recs = [r for f in sorted((tmp_path / "episodes").glob("*.jsonl")) for r in read_jsonl(f) if "step" in r]
    held = [i for i, r in enumerate(recs) if i and r.get("obs_valid") == [0, 1]]
    assert held and all(recs[i]["y_over_d"][0] == recs[i - 1]["y_over_d"][0] for i in held)   # held, not faked


@pytest.mark.parametrize("op,kw,action,expect,counter", [
    ("encoder_stall", {"cyl": 0, "s": 1.5}, (0.8, 0.0), {"device_fault"}, "encoder_faults"),
    ("force_y", {"cyl": 0, "y_over_d": 1.25, "s": 1.0}, (0.0, 0.0), {"safety_stop"}, "soft_limit_stops"),
    ("force_y", {"cyl": 1, "y_over_d": 2.8, "s": 0.5}, (0.0, 0.0), {"device_fault"}, "hard_limit_stops"),
], ids=["encoder_stall", "soft_limit", "hard_limit"])
def test_device_and_limit_faults_abort_count_and_recover(emu, tmp_path, op, kw, action, expect, counter):
    """Encoder stall (firmware FAULT), soft limit (host stop, settling wait), hard limit (firmware FAULT, cleared by
    the host once the displacement is back, then the same settling wait)."""
    p = make(emu, tmp_path)
    steps(p, 3, action)
    emu.send(op, **kw)
    outs = steps(p, 20, action)
    s = p.close()
    assert expect & set(aborts(outs)) and s[counter] >= 1, (aborts(outs), s["aborts"])
    assert s["recoveries"] >= 1 and s["steps_lost"] == 0


def test_estop_needs_the_operator(emu, tmp_path):
    p = make(emu, tmp_path)
    steps(p, 3)
    emu.send("estop", on=True)
    with pytest.raises(RigError, match="ESTOP_HW"):
        steps(p, 10)
    assert emu.control("stats")["outputs"] == [0.0, 0.0]
    p.close()
    assert p.counters["estops"] >= 1


def test_disk_full_disarms_first(emu, tmp_path):
    p = make(emu, tmp_path)
    steps(p, 3)
    p.log.opener = lambda path, mode: open("/dev/full", mode)
    p.rec.next_episode("train")               # the next line opens a file on a full disk
    with pytest.raises(DiskError, match="DISARMed"):
        steps(p, 10)
    assert emu.control("stats")["state"] != C.ARMED
    p.close()


def test_bench_command_prints_the_timing_table(emu, tmp_path, capsys):
    from marl_viv.rig.__main__ import main

    assert main(["bench", "--rig", "emulator", "--seconds", "3", "--run-dir", str(tmp_path), f"port={emu.link}",
                 f"time_scale={SCALE}", "baseline_rms=[0.46,0.49]"]) == 0
    out = capsys.readouterr().out
    assert "wake lateness" in out and "PING" in out and "lost 0" in out
    assert (tmp_path / "bench.json").exists()



def test_idle_holds_the_rig_until_resume_and_keeps_the_held_ticks(emu, tmp_path):
    """RigPlant.idle: the learner busy for 0.5 s (5 control periods) between steps, held, not a watchdog stop; the
    held ticks in ``recent`` with the safe action; a hold inside idle adopts it; close ends it first."""
    import threading

    p = make(emu, tmp_path)
    p.reset()
    steps(p, 5, (0.3, -0.3))
    p.idle()
    p.idle()                                # already held: the same hold
    p.clock.sleep(0.5)
    assert p.resume() and not p.resume()
    acts = [a for _, a in p.recent]
    held = len(acts) - 5
    assert held >= 3 and acts[5:] == [[0.0, 0.0]] * held
    assert torch.allclose(torch.tensor(acts[:5]), torch.tensor([[0.3, -0.3]] * 5))
    assert not aborts(steps(p, 3, (0.2, 0.2)))
    p.idle()
    assert not aborts(steps(p, 2, (0.2, 0.2))) and not p.resume()    # a step without resume ends the hold itself
    p.idle()
    with p.hold():                          # the update's hold inside an idle one: one thread, ended by the block
        assert sum(t.name == "rig-hold" for t in threading.enumerate()) == 1
    assert not p.resume()
    p.idle()
    s = p.close()                           # the trainer left a hold running: close stops it, then the motors
    recs = [r for f in sorted((tmp_path / "episodes").glob("*.jsonl")) for r in read_jsonl(f) if "step" in r]
    assert s["motors_stopped_at_close"] and s["steps_lost"] == 0 and s["host_watchdog_stops"] == 0
    assert s["steps_held"] >= held + 1 and sum(bool(r.get("held")) for r in recs) == s["steps_held"]
