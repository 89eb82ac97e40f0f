"""Training through the whole real-time rig path, via the CLI in subprocesses (docs/protocol.md).

- ``--rig emulator``: the CLI starts the device emulator itself (a dry run of a rig session), sb3_ppo and ppo.
- SIGINT / SIGTERM mid-run: the episode ends at the next tick, the motors stop, exit 130 / 143, nothing lost.
- The soak: 10 episodes at time scale 5 with realistic fault rates (1e-5 bit flips per byte, 1e-4 dropped frames),
  one link drop, one device reboot, and one SIGKILL + ``--resume`` against an emulator that outlives the host:
  every step of the log kept and numbered without a gap, the steps after the last checkpoint marked orphaned,
  steps lost = 0, every fault counted.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from marl_viv.config import PlantCfg, load_rig_config
from marl_viv.rig.emulator import EmulatorProcess
from marl_viv import run_dir
from marl_viv.run_dir import read_manifest
from marl_viv.rig.steplog import read_jsonl

pytestmark = [pytest.mark.pty]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}


def train(*args, timeout=400, **kw):
    return subprocess.run([sys.executable, "-m", "marl_viv.train", *args], capture_output=True, text=True, env=ENV,
                          timeout=timeout, **kw)


def step_lines(run: Path) -> list[dict]:
    return [r for p in sorted((run / "episodes").glob("*.jsonl")) for r in read_jsonl(p) if "step" in r]


def events(run: Path) -> list[dict]:
    return read_jsonl(run / "events.jsonl")


def wait_for(cond, timeout_s: float, what: str):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.mark.timeout(600)
@pytest.mark.parametrize("algo,budget", [("sb3_ppo", "train.episodes=2"), ("ppo", "train.iterations=2")])
def test_train_on_the_emulator_through_the_cli(tmp_path, algo, budget):
    run = tmp_path / "run"
    res = train("--rig", "emulator", "--algo", algo, "--run-dir", str(run), "rig.time_scale=5",
                "env.episode_steps=64", "train.num_steps_per_env=64", budget)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    summary = json.loads((run / "summary.json").read_text())
    rig = json.loads((run / "run_summary.json").read_text())
    assert summary["iterations"] == 2 and summary["exit_code"] == 0 and summary["kind"] == "rig"
    assert set(run_dir.SUMMARY) <= set(summary) and summary["rig_summary"] == "run_summary.json"  # one schema
    assert [(e["stage"], e["reason"]) for e in summary["stage_ends"]] == [("train", "budget 2 reached")]
    assert rig["steps_lost"] == 0 and rig["steps_executed"] == rig["steps_logged"] > 128
    assert rig["checkpoints_written"] == 2 and [e["update"] for e in read_manifest(run)] == [1, 2]
    assert rig["motors_stopped_at_close"] and rig["steps_held"] >= 1
    kinds = {read_jsonl(p)[0]["kind"] for p in (run / "episodes").glob("*.jsonl")}
    assert kinds == {"train", "hold"}                  # the updates ran while the rig held the safe action
    assert (run / "rig.yaml").exists() and list(run.glob("**/events.out.tfevents.*"))
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run / "rig"))
    acc.Reload()
    assert {"Rig/aborts", "Rig/lateness_p99_ms", "Rig/steps_held", "Rig/tlm_lost"} <= set(acc.Tags()["scalars"])


def _rig_yaml(tmp_path: Path, emu: EmulatorProcess, scale: float) -> Path:
    y = tmp_path / "rig.yaml"
    y.write_text(f"port: {emu.link}\ntime_scale: {scale}\nbaseline_rms: [0.46, 0.49]\n")
    return y


@pytest.mark.timeout(600)
@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"])
def test_signal_stops_the_motors_and_exits(tmp_path, sig, code):
    emu = EmulatorProcess(tmp_path / "pty", PlantCfg(), load_rig_config("emulator", ["time_scale=5"]), seed=2)
    try:
        run = tmp_path / "run"
        proc = subprocess.Popen([sys.executable, "-m", "marl_viv.train", "--rig", str(_rig_yaml(tmp_path, emu, 5)),
                                 "--algo", "sb3_ppo", "--run-dir", str(run), "train.episodes=50",
                                 "env.episode_steps=64"], env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True)
        wait_for(lambda: len(read_manifest(run)) >= 1, 300, "the first checkpoint")
        time.sleep(0.5)
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=120)
        assert proc.returncode == code, out[-3000:]
        rig = json.loads((run / "run_summary.json").read_text())
        assert rig["interrupted"] and rig["motors_stopped_at_close"] and rig["steps_lost"] == 0
        # the signal ends the episode at the next tick ("interrupted"); when another abort (a host_wdt on a slow
        # machine) got that tick first, the trainer stops on the flag before another tick: the episode ended anyway
        assert rig["aborts"].get("interrupted", 0) >= 1 or step_lines(run)[-1].get("abort"), rig["aborts"]
        assert emu.control("stats")["outputs"] == [0.0, 0.0]
        assert json.loads((run / "summary.json").read_text())["interrupted"]
    finally:
        emu.close()


@pytest.mark.timeout(900)
def test_soak_link_drop_reboot_sigkill_resume(tmp_path):
    rig = load_rig_config("emulator", ["time_scale=5", "emulator_faults.seed=11",
                                       "emulator_faults.flip_per_byte=1e-5", "emulator_faults.drop_per_frame=1e-4"])
    emu = EmulatorProcess(tmp_path / "pty", PlantCfg(), rig, seed=5)
    try:
        run = tmp_path / "run"
        yaml = _rig_yaml(tmp_path, emu, 5)
        cmd = [sys.executable, "-m", "marl_viv.train", "--rig", str(yaml), "--algo", "sb3_ppo", "--run-dir",
               str(run), "train.episodes=10", "seed=1"]
        log = open(tmp_path / "first.log", "w")
        proc = subprocess.Popen(cmd, env=ENV, stdout=log, stderr=subprocess.STDOUT)
        ckpts = lambda: max([e["update"] for e in read_manifest(run)], default=0)   # noqa: E731
        wait_for(lambda: ckpts() >= 1, 300, "checkpoint 1")
        emu.send("link_drop", down_s=1.0)
        wait_for(lambda: ckpts() >= 3, 300, "checkpoint 3")
        emu.send("reboot")
        wait_for(lambda: ckpts() >= 5, 300, "checkpoint 5")
        n = len(step_lines(run))
        wait_for(lambda: len(step_lines(run)) > n + 60, 120, "steps into episode 6")
        proc.kill()                                          # SIGKILL mid-episode
        proc.wait(timeout=30)
        log.close()
        killed_at = len(step_lines(run))
        wait_for(lambda: emu.control("stats")["outputs"] == [0.0, 0.0], 10, "the device watchdog")
        res = train("--resume", str(run), timeout=600)
        assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]

        man = read_manifest(run)
        assert man[-1]["update"] == 10
        lines = step_lines(run)
        steps = [r["step"] for r in lines]
        assert steps == list(range(len(steps))) and len(steps) > killed_at   # continuous, nothing lost
        for p in sorted((run / "episodes").glob("*.jsonl")):                  # episode ids unique and consistent
            assert all(r["episode"] == int(p.stem) for r in read_jsonl(p) if "step" in r)
        ev = events(run)
        resume = [e for e in ev if e["event"] == "resume"]
        assert len(resume) == 1 and resume[0]["orphaned_episodes"]
        for idx in resume[0]["orphaned_episodes"]:
            assert read_jsonl(run / "episodes" / f"{idx:05d}.jsonl")[-1]["orphaned"]
        summary = json.loads((run / "run_summary.json").read_text())
        assert summary["steps_lost"] == 0 and summary["resumes"] == 1 and summary["steps_orphaned"] > 0
        aborts = [e["reason"] for e in ev if e["event"] == "abort"]
        # the link drop, seen (the reader's link_down event, a reconnect wait, or an abort for it: a drop that falls
        # in the recovery after another abort, e.g. a host_wdt on a slow machine, aborts nothing) and survived
        kinds = [e["event"] for e in ev]
        seen = [i for i, e in enumerate(ev) if e["event"] in ("link_down", "reconnect_wait")
                or (e["event"] == "abort" and e["reason"] in ("link_down", "link_stale"))]
        assert seen and "handshake" in kinds[seen[0]:]                     # and the link came back
        assert any(e["event"] == "device_reboot" for e in ev) or "device_reboot" in aborts
        st = emu.control("stats")
        assert st["link_drops"] == 1 and st["reboots"] == 1
        assert st["shim"]["flipped_bytes"] + st["shim"]["dropped_frames"] > 0
        counted = [e for e in ev if e["event"] == "counters"]
        host_bad = max(c["frames"]["bad_crc"] + c["frames"]["bad_cobs"] + c["frames"]["bad_len"] +
                       c["frames"]["tlm_lost"] for c in counted) + summary["frames"]["rx_bad_crc"] + \
            summary["frames"]["tlm_lost"] + summary["frames"]["rx_bad_cobs"]
        assert host_bad > 0 or st["decoder"]["bad_crc"] + st["decoder"]["bad_cobs"] > 0
    finally:
        emu.close()


@pytest.mark.parametrize("args,expect", [
    (["--rig", "emulator", "rig.time_scal=3"], "Did you mean 'rig.time_scale'"),
    (["--rig", "emulator", "rig.time_scale=300"], "'rig.time_scale' has the value 300.0"),
    (["--rig", "emulator", "env.num_envs=4"], "env.num_envs=1"),
    (["--rig", "emulator", "env.reset_plant=uncontrolled"], "env.reset_plant=never"),
    (["--rig", "emulator", "--curriculum", "staggered_2stage"], "no stage of that curriculum trains on a rig"),
    (["rig.port=/dev/ttyACM0"], "but --rig is 'surrogate'"),
])
def test_rig_user_errors_are_one_paragraph_and_write_nothing(tmp_path, args, expect):
    res = train(*args, "--run-dir", str(tmp_path / "x"), timeout=120)
    assert res.returncode == 2 and expect in res.stderr and "Traceback" not in res.stderr, res.stderr[-1500:]
    assert not (tmp_path / "x").exists()
