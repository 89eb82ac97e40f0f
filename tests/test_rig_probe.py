"""python -m marl_viv.rig probe: the identification protocol on the device emulator (a twin), through the rig loop."""

import json
import subprocess
import sys

import pytest

from marl_viv.rig.probe import command, duration_s, schedule
from marl_viv.rig.steplog import read_jsonl


def test_the_schedule_and_its_commands():
    segs = schedule(10.0)
    assert segs[0] == {"kind": "uncontrolled", "motor": None, "amp": 0.0, "freq_hz": 0.0, "seconds": 30.0}
    assert len(segs) == 1 + 2 * (2 + 3 * 2 + 1 + 2) + 1 and duration_s(10.0) == 350.0 and \
        duration_s(10.0, 0.0) == 290.0
    small = [s for s in segs if s["kind"] == "sine" and s["amp"] == 0.1]     # the deadband's: one per motor
    assert [(s["motor"], s["freq_hz"]) for s in small] == [(0, 0.5), (1, 0.5)]
    assert segs[-1] == {"kind": "decay", "motor": None, "amp": 0.0, "freq_hz": 0.0, "seconds": 60.0}
    assert command(segs[-1], 3.0).tolist() == [[0.0, 0.0]]
    step = next(s for s in segs if s["kind"] == "step" and s["motor"] == 1 and s["amp"] == 1.0)
    assert command(step, 4.9).tolist() == [[0.0, 1.0]] and command(step, 5.0).tolist() == [[0.0, 0.0]]
    sine = next(s for s in segs if s["kind"] == "sine" and s["freq_hz"] == 0.5 and s["amp"] == 0.25)
    assert command(sine, 0.5)[0, 0] == pytest.approx(0.25) and command(sine, 0.5)[0, 1] == 0.0
    spins = [s for s in segs if s["kind"] == "spin"]      # constant rotation each way, two segments long
    assert [(s["motor"], s["amp"], s["seconds"]) for s in spins] == [(0, 1.0, 20.0), (0, -1.0, 20.0), (1, 1.0, 20.0),
                                                                     (1, -1.0, 20.0)]
    assert command(spins[1], 0.0).tolist() == [[-1.0, 0.0]] and command(spins[1], 19.9).tolist() == [[-1.0, 0.0]]


@pytest.mark.timeout(300)
def test_a_probe_of_a_twin_logs_every_commanded_tick(tmp_path):
    run = tmp_path / "probe"
    cmd = [sys.executable, "-m", "marl_viv.rig", "probe", "--rig", "twin_slow_motor", "--run-dir", str(run),
           "--segment-s", "2", "time_scale=10"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    out = json.loads((run / "probe.json").read_text())
    assert out["plant"]["motor_tau_s"] == 0.1 and out["steps_lost"] == 0 and not out["interrupted"]
    assert [(s["kind"], s["motor"], s["amp"], s["freq_hz"]) for s in out["segments"]] == \
        [(s["kind"], s["motor"], s["amp"], s["freq_hz"]) for s in schedule(2.0)]
    lines = {r["step"]: r for p in sorted((run / "episodes").glob("*.jsonl")) for r in read_jsonl(p) if "step" in r}
    first = out["segments"][0]["first_step"]
    # At time scale 10 the rig's timing margins are 10x tighter in wall time (the host watchdog is 15 ms), so a
    # loaded host may abort a tick now and then. The probe's contract is that the segment goes on: every tick is
    # still logged, each abort is recorded in probe.json and on its line, and every other tick sent its command.
    timing = {"host_wdt", "device_fault", "device_disarmed", "link_stale", "link_down", "obs_stale", "overrun",
              "device_reboot"}
    aborts = [a for seg in out["segments"] for a in seg["aborts"]]
    assert len(aborts) <= 3 and all(a["reason"] in timing for a in aborts), aborts
    for seg in out["segments"]:
        assert seg["steps"] == int(round(seg["seconds"] / out["control_dt_s"]))
        for a in seg["aborts"]:       # the abort is on the line of the observation it was found at
            assert a["step"] + 1 not in lines or lines[a["step"] + 1]["abort"] == a["reason"]
        for k in range(seg["steps"]):
            rec = lines[seg["first_step"] + k]
            if "action" not in rec:                       # this tick's command was not sent: the abort says why
                assert rec.get("abort_before_cmd") in timing, rec
                continue
            assert rec["action"] == pytest.approx(command(seg, k * out["control_dt_s"])[0].tolist(), abs=1e-6)
    # the still-water decay: the emulator stopped its flow, and both cylinders ring down at their damping ratios
    from marl_viv.sysid.identify import decay_damping

    import torch

    decay = out["segments"][-1]
    y = torch.tensor([lines[decay["first_step"] + k + 1]["y_over_d"] for k in range(decay["steps"] - 1)])
    zeta = decay_damping(y[None].double(), out["control_dt_s"])[0] / 100.0
    assert decay["kind"] == "decay" and zeta.tolist() == pytest.approx([out["plant"]["zeta_up"],
                                                                        out["plant"]["zeta_down"]], rel=0.1)
    last = out["segments"][-1]
    assert sorted(lines)[0] == first and all(s in lines for s in range(first, last["first_step"] + last["steps"]))
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert again.returncode == 2 and "already holds a probe" in again.stderr and "Traceback" not in again.stderr
    bad = subprocess.run([*cmd[:-4], str(tmp_path / "p2"), "--segment-s", "0.5"], capture_output=True, text=True,
                         timeout=240)
    assert bad.returncode == 2 and "--segment-s 0.5" in bad.stderr and not (tmp_path / "p2").exists()
    bad = subprocess.run([*cmd[:-4], str(tmp_path / "p2"), "--decay-s", "5"], capture_output=True, text=True,
                         timeout=240)
    assert bad.returncode == 2 and "--decay-s 5: the still-water decay needs at least 20 s" in bad.stderr
    # a physical rig: the operator must stop the pump, so a probe without a terminal is refused before it starts
    bad = subprocess.run([sys.executable, "-m", "marl_viv.rig", "probe", "--rig", "example_serial", "--run-dir",
                          str(tmp_path / "p3")], capture_output=True, text=True, timeout=240, stdin=subprocess.DEVNULL)
    assert bad.returncode == 2 and "needs an operator" in bad.stderr and "--decay-s 0" in bad.stderr
    assert not (tmp_path / "p3").exists() and "Traceback" not in bad.stderr


def test_a_physical_rigs_decay_asks_the_operator_while_the_loop_is_held():
    # no emulator: the pump is the operator's; each question comes while the hold loop keeps the motors off
    from contextlib import contextmanager

    from marl_viv.rig.probe import _flow

    events = []

    class Rig:
        emulator = None

        @contextmanager
        def hold(self):
            events.append("hold")
            yield
            events.append("released")

    _flow(Rig(), False, ask=lambda msg: events.append("stop" if "stop the channel's pump" in msg else msg))
    _flow(Rig(), True, ask=lambda msg: events.append("restart" if "restart the pump" in msg else msg))
    assert events == ["hold", "stop", "released", "hold", "restart", "released"]
