"""The rig plant: the surrogate's API (``num_envs = 1``) over the physical channel, on a safe, timed, logged 10 Hz loop.

``step(action)`` sends the tick's command, sleeps to the next absolute deadline (skip-forward on overrun), takes
the newest telemetry, checks it and returns Y/D and rpm like :class:`marl_viv.plant.SurrogatePlant`, plus ``abort``
when the episode must end (the device is DISARMed; the next step recovers). :meth:`hold` runs the same loop with
the motors off on its own thread while the learner updates; :meth:`idle` holds until :meth:`resume`;
:attr:`recent` keeps the last ticks, held ones included. Each tick is one line of ``RUN/episodes/NNNNN.jsonl``;
``run_summary.json`` holds the counters (docs/rig.md).

    rig = RigPlant(load_rig_config("emulator"), run=Path("runs/dry"), plant_cfg=PlantCfg())
    out = rig.reset()                       # the current measurement (a rig cannot be reset)
    out = rig.step(torch.zeros(1, 2))       # one 0.1 s tick
    rig.close()                             # STOP + DISARM, logs fsynced, run_summary.json
"""

from __future__ import annotations

import collections
import dataclasses
import gc
import json
import shutil
import sys
import tempfile
import threading
from pathlib import Path

import torch

from marl_viv.config import PlantCfg, RigCfg
from marl_viv.errors import ActionError, ConfigError, DiskError, LinkDown, RigLost
from marl_viv.plant.surrogate import PlantStep, SurrogatePlant
from marl_viv.rig import codec as C
from marl_viv.rig.checks import TelemetryChecks
from marl_viv.rig.emulator import EmulatorProcess
from marl_viv.rig.hold import HoldLoop
from marl_viv.rig.link import Clock, RigLink, SerialTransport
from marl_viv.rig.pacer import Pacer
from marl_viv.rig.recorder import EpisodeRecorder
from marl_viv.rig.safety import HostWatchdog, LoopState, Safety
from marl_viv.rig.steplog import StepLog, read_jsonl
from marl_viv.rig.timing import pct, timing_table
from marl_viv.run_dir import atomic_write_text

RECENT_TICKS = 1000   # ticks kept in RigPlant.recent: more than any observation history or RMS window
COUNTERS = ("steps_executed", "steps_held", "steps_logged", "steps_lost", "steps_orphaned", "host_watchdog_stops",
            "device_watchdog_trips", "soft_limit_stops", "hard_limit_stops", "estops", "encoder_faults",
            "invalid_samples", "obs_stale_steps", "overruns", "overrun_steps", "recoveries", "reconnects",
            "checkpoints_written", "checkpoints_failed", "resumes", "physical_episodes", "disk_errors")
TIMING = ("lateness_ms", "period_ms", "obs_age_ms", "rtt_ms", "compute_ms", "cmd_dev_dt_ms")


class RigPlant:
    """The rig behind the plant API. See the module docstring.

    Args:
        rig: the rig config (rigs/<name>.yaml).
        run: the run directory (step logs, events, run_summary.json); None keeps no logs (bench without a run).
        plant_cfg: the surrogate config the emulator runs (port: emulator) and the source of the baseline RMS when
            rig.baseline_rms is 0.
        seed: emulator seed.
        emulator: an already running EmulatorProcess to talk to (tests), instead of starting one.
        episode_steps: the task's episode length (the 2 % overrun budget of an episode).
    """

    num_envs = 1

    def __init__(self, rig: RigCfg, run: Path | None = None, plant_cfg: PlantCfg | None = None, seed: int = 0,
                 emulator: EmulatorProcess | None = None, first_episode: int | None = None,
                 episode_steps: int = 256):
        self.cfg = rig
        self.episode_steps = episode_steps   # an episode with more than 2 % overrun steps is aborted
        self.plant_cfg = plant_cfg or PlantCfg()
        self.device = torch.device("cpu")
        self.dtype = torch.float32
        self.control_dt = float(rig.control_period_s)
        self.clock = Clock(rig.time_scale)
        self.run = Path(run) if run is not None else None
        self.seeds = torch.zeros(1, dtype=torch.int64)
        self.reset_count = torch.zeros(1, dtype=torch.int64)
        self.clip_count = torch.zeros(1, 2, dtype=torch.int64)
        self.url = self._start_emulator(emulator, seed)
        self.log = StepLog(self.run, rig.fsync_every) if self.run is not None else None
        if self.run is not None:
            self._preflight()
        self.link = RigLink(rig, lambda: SerialTransport(self.url, rig.baud, rig.time_scale), self.clock, self._event)
        self.pacer = Pacer(self.control_dt, self.clock.now, self.clock.sleep)
        self.baseline = self._baseline()
        self.soft_limit = rig.soft_limit_frac * rig.y_hard_um / rig.y_um_per_d
        self.counters = {k: 0 for k in COUNTERS}
        self.counters.update(aborts={}, disconnected_s=0.0)
        self.timing = {k: [] for k in TIMING}
        self._init_loop_state()
        self.safety = Safety(rig, self.link, self.clock, self.pacer, self.counters, self.loop, self._event, self.url,
                             self.soft_limit, self._shutdown_threads)
        self.checks = self.safety.checks = TelemetryChecks(rig, self.soft_limit, self.counters, self.timing,
                                                            self.safety.count_fault)
        self.global_step = self._last_logged_step() + 1 if self.run is not None else 0   # continuous across resumes
        self.rec = EpisodeRecorder(self.log, self.run, rig.min_free_gib, self.counters, self.timing, self.link,
                                   self._event, self._disk_failure, first_episode)
        self.watchdog = HostWatchdog(rig, self.link, self.clock, self.counters, self.loop, self._event)
        self.watchdog.start()
        self._switch = sys.getswitchinterval()
        sys.setswitchinterval(0.001)   # the control, reader and hold threads must not wait 5 ms for the GIL
        self.safety.connect(first=True)
        gc.collect()
        gc.freeze()   # torch's and the trainer's objects leave the collector: a full collection took ~100+ ms

    def _start_emulator(self, emulator: EmulatorProcess | None, seed: int) -> str:
        """The link's URL: rig.port, or the pty of the device emulator (started here unless one was given)."""
        self._own_tmp = None
        self.emulator = emulator
        if self.cfg.port != "emulator":
            return self.cfg.port
        if emulator is None:
            self._own_tmp = Path(tempfile.mkdtemp(prefix="marl_viv_rig_"))
            self.emulator = EmulatorProcess(self._own_tmp / "rig", self.plant_cfg, self.cfg, seed=seed)
        return str(self.emulator.link)

    def _init_loop_state(self) -> None:
        """The loop's own flags, and the state it shares with its safety actions and the watchdog thread."""
        self._loop_lock = threading.RLock()
        self.loop = LoopState(wake=self.clock.now())
        self._late_cmd = False
        self._rec: dict | None = None
        self._idle: HoldLoop | None = None
        # the last ticks, held ones included: (Y/D (upstream, downstream), the tick's command in [-1, 1], (2,) each),
        # oldest first; the core rebuilds its observation history from them after a hold (TandemCore.resume_plant)
        self.recent: collections.deque = collections.deque(maxlen=RECENT_TICKS)
        self._stop_requested = False
        self._stop_counted = False
        self._closed = False

    @property
    def episode_index(self) -> int:
        """The current physical episode (its step-log file number)."""
        return self.rec.episode_index if hasattr(self, "rec") else 0

    @property
    def train_episode(self) -> int:
        """Agent episodes finished in this process."""
        return self.rec.train_episode

    # ------------------------------------------------------------------------------------------------ setup
    def _last_logged_step(self) -> int:
        """The highest step number in this run's step logs (-1 for a new run)."""
        for p in sorted((self.run / "episodes").glob("*.jsonl"), reverse=True):
            steps = [r["step"] for r in read_jsonl(p) if "step" in r]
            if steps:
                return max(steps)
        return -1

    def _preflight(self) -> None:
        free = shutil.disk_usage(self.run).free / 2 ** 30
        if free < self.cfg.min_free_gib:
            raise DiskError(f"The run directory {str(self.run)!r} has {free:.2f} GiB free; a rig run needs at least "
                            f"rig.min_free_gib = {self.cfg.min_free_gib} GiB for its step logs. Free space or "
                            f"choose another --run-dir.")

    def _baseline(self) -> torch.Tensor:
        b = [float(v) for v in self.cfg.baseline_rms]
        if min(b) > 0:
            return torch.tensor([b], dtype=self.dtype)
        if self.cfg.port != "emulator" and self.emulator is None:
            raise ConfigError(f"rig.baseline_rms = {b}: a physical rig needs its measured uncontrolled RMS of Y/D "
                              f"(upstream, downstream) to report Delta. Measure it with the motors off and set "
                              f"baseline_rms in rigs/<rig>.yaml.")

        return SurrogatePlant(self.plant_cfg, num_envs=1).baseline_rms().to(self.dtype)

    def _event(self, kind: str, **fields) -> None:
        if kind == "device_fault_at_connect":
            self.safety.count_fault(sum(bit for bit, name in C.STATUS_NAMES.items() if name in fields["status"]))
        elif kind == "handshake":
            self.loop.seen_latched = 0           # the device is out of FAULT: a new latch is a new fault
        if self.log is not None:
            self.log.event(kind, t=self.clock.now(), step=self.global_step, episode=self.episode_index, **fields)

    # ------------------------------------------------------------------------------------------------ API
    def baseline_rms(self, env_ids=None) -> torch.Tensor:
        """The rig's uncontrolled RMS of Y/D (upstream, downstream), Shape (1, 2) (from the rig config)."""
        return self.baseline.clone()

    def set_params(self, env_ids=None, **values) -> None:
        """Refused: a rig's physics cannot be set."""
        raise ConfigError(f"The rig's physics cannot be set ({', '.join(values)}): env.reset_plant must be 'never' "
                          f"and no per-env plant parameters can be given on a rig.")

    def reset(self, env_ids=None, seed=None, mode: str = "developed") -> PlantStep:
        """A rig cannot be reset: the current measurement (waiting for a fresh telemetry frame)."""
        if self.loop.need_recover is not None:
            self.safety.recover()
        self.link.wait_tlm(lambda f: True, 1, 1.0)
        y, rpm, _ = self.checks.measure(self.link, self.clock.now(), check=False)
        return PlantStep(torch.tensor([y], dtype=self.dtype), torch.tensor([rpm], dtype=self.dtype), self.control_dt)

    def step(self, action) -> PlantStep:
        """Send the command of this tick, wait for the next deadline, return the checked measurement.

        Args:
            action: PWM commands (upstream, downstream) in [-1, 1]. Shape (1, 2). Clipped and counted.

        Returns:
            PlantStep with ``abort`` (Shape (1,), bool) and ``abort_reason`` set when the episode must end.
        Raises:
            ActionError (shape, NaN); RigLost (link gone for good); DiskError (log write failed; DISARMed first).
        """
        a = torch.as_tensor(action, dtype=torch.float64)
        if a.shape != (1, 2):
            raise ActionError(f"Rig action has shape {tuple(a.shape)}, expected (1, 2): one PWM command per motor.")
        if bool(torch.isnan(a).any()):
            raise ActionError("Rig action contains NaN; PWM commands must be finite numbers in [-1, 1]. Check the "
                              "policy output for a diverged network.")
        self.clip_count += (a.abs() > 1.0).long()
        a = a.clamp(-1.0, 1.0)[0].tolist()
        if self._idle is not None:           # the caller did not resume: its action is as old as the hold
            self.resume()
        with self._loop_lock:
            return self._step(a, held=False)

    def note(self, reward: float, done: bool) -> None:
        """The core's reward for the last transition (logged with the next tick's line), and its episode end."""
        self.rec.prev_reward = float(reward)
        if done:
            self.rec.end_train_episode(self.global_step - 1)

    def request_stop(self) -> None:
        """Ctrl-C / SIGTERM: the next tick ends the episode with ``interrupted`` and DISARMs."""
        self._stop_requested = True

    def hold(self) -> HoldLoop:
        """Keep the rig controlled (safe action, logged as ``hold``, never trained on) while the learner updates:
        ``with rig.hold(): learner.update()``. Inside an :meth:`idle` hold, that hold (it ends with the block)."""
        if self._idle is not None:
            held, self._idle = self._idle, None
            return held
        return HoldLoop(lambda: self._step([0.0, 0.0], held=True), self._loop_lock,
                        enter=lambda: self.rec.next_episode("hold"), leave=self._end_hold)

    def idle(self) -> None:
        """Hold from now until :meth:`resume` (or the next :meth:`step`, :meth:`hold` or :meth:`close`): the safe
        action, every tick logged as ``hold``, while the learner does anything but act (its update, checkpoint,
        logs, the loop's bookkeeping). A no-op while already held."""
        if self._idle is None:
            self._idle = self.hold()
            self._idle.__enter__()

    def resume(self) -> bool:
        """End an :meth:`idle` hold (the learner acts next, on :attr:`recent`); whether there was one. Raises what
        the hold's thread raised (RigLost, DiskError)."""
        if self._idle is None:
            return False
        held, self._idle = self._idle, None
        held.__exit__(None, None, None)
        return True

    def _end_hold(self) -> None:
        self.rec.next_episode("train")
        self.loop.busy = True
        self.loop.wake = self.clock.now()   # the learner's first action is computed now

    # ------------------------------------------------------------------------------------------------ the tick
    def _step(self, a: list[float], held: bool) -> PlantStep:
        """One tick: command (unless stopping), the line on disk, sleep to the deadline, measure and check."""
        if self.log is not None and self.log.error is not None:
            self._disk_failure(self.log.error)
        abort = None
        if self._stop_requested:
            abort = "interrupted"            # stays DISARMed: no recovery, no command, until close()
        else:
            if self.loop.need_recover is not None:
                self.safety.recover()
            if not self.loop.armed:
                self.safety.arm()
        if self._rec is None:      # the first tick of this plant: the record of the observation it acts on
            y0, rpm0, _ = self.checks.measure(self.link, self.clock.now(), check=False)
            self._rec = {"step": self.global_step, "k": 0, "t_wake": self.loop.wake, "y_over_d": y0, "rpm": rpm0,
                         "flags": ["first"], "held": held}
        rec = self._rec
        if abort is None:
            abort = "host_wdt" if self.loop.wdt_tripped else self._command(rec, a)
        if abort is not None and "abort" not in rec:
            rec["abort_before_cmd"] = abort
        self.rec.tick(rec)          # this tick is executed: its line is on disk before the loop sleeps
        self.loop.busy = False
        tick = self.pacer.wait()
        self.loop.wake = tick.wake
        self.loop.busy = not held
        return self._after_wake(tick, held, abort, [0.0, 0.0] if held else a)

    def _command(self, rec: dict, a: list[float]) -> str | None:
        """Send this tick's PWM command; returns "link_down" if it could not be sent."""
        pwm = [a[0] * self.cfg.pwm_scale[0], a[1] * self.cfg.pwm_scale[1]]
        try:
            seq, t_tx = self.link.send_cmd(*pwm)
        except LinkDown as err:
            self._event("link_down", why=str(err))
            return "link_down"
        self.loop.last_cmd_t = t_tx
        rec.update(action=a, cmd_seq=seq, t_cmd_tx=t_tx)
        compute = t_tx - self.loop.wake
        self.timing["compute_ms"].append(compute * 1e3)
        if compute > self.control_dt:      # the command went out after the next deadline: an overrun
            rec.setdefault("flags", []).append("overrun")
            self._late_cmd = True
        return None

    def _overrun_flags(self, tick) -> list[str]:
        """Count an overrun (a skipped deadline or a late command) of this tick."""
        late, self._late_cmd = tick.skipped or self._late_cmd, False
        if not late:
            self.loop.overrun_run = 0
            return []
        self.counters["overruns"] += tick.skipped
        self.counters["overrun_steps"] += 1
        self.rec.ep_overruns += 1
        self.loop.overrun_run += 1
        return ["overrun"]

    def _after_wake(self, tick, held: bool, abort: str | None, a: list[float]) -> PlantStep:
        """Timing, the measurement and its checks at the wake-up; the record of the next tick; the abort.
        ``a``: the command of the tick that ended (the safe action if held), kept in :attr:`recent`."""
        self.counters["steps_held"] += int(held)
        self.global_step += 1
        self.rec.ep_steps += 1
        self.timing["lateness_ms"].append((tick.wake - tick.deadline) * 1e3)
        if self.loop.last_wake is not None:
            self.timing["period_ms"].append((tick.wake - self.loop.last_wake) * 1e3)
        self.loop.last_wake = tick.wake
        flags = self._overrun_flags(tick)
        y, rpm, info = self.checks.measure(self.link, tick.wake)
        flags += info["flags"]
        self.recent.append((y, a))
        abort = abort or info["abort"]
        if abort is None and (self.loop.overrun_run >= 3 or self.rec.ep_overruns > max(2, 0.02 * self.episode_steps)):
            abort = "overrun"
        self._rec = {"step": self.global_step, "k": self.rec.ep_steps, "t_deadline": tick.deadline,
                     "t_wake": tick.wake, "skipped": tick.skipped, "t_obs_rx": info.get("t_obs_rx"),
                     "tlm_seq": info.get("tlm_seq"), "t_dev_us": info.get("t_dev_us"), "y_over_d": y, "rpm": rpm,
                     "obs_valid": info["valid"], "flags": flags, "held": held}
        if abort is not None:
            if abort != "interrupted" or not self._stop_counted:
                self._stop_counted = self._stop_counted or abort == "interrupted"
                self.safety.abort(abort)         # DISARM (again, if a fault already did), count once, log
            self._rec["abort"] = abort
        out = PlantStep(torch.tensor([y], dtype=self.dtype), torch.tensor([rpm], dtype=self.dtype), self.control_dt)
        return out._replace(abort=torch.tensor([abort is not None]), abort_reason=[abort])

    # ------------------------------------------------------------------------------------------------ logging
    def _disk_failure(self, err: OSError) -> None:
        self.counters["disk_errors"] += 1
        self.link.disarm()
        self.loop.armed = False
        self.loop.need_recover = None
        self._stop_requested = True          # no more commands from this process
        raise DiskError(f"The step log cannot be written ({err}); the rig was DISARMed and stepping stopped. The "
                        f"last good checkpoint is kept: free disk space, then --resume the run.")

    # ------------------------------------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """A physical plant cannot be restored: only its counters travel with a checkpoint."""
        return {"rig": True, "episode_index": self.episode_index, "global_step": self.global_step}

    def load_state_dict(self, d: dict) -> None:
        """Nothing to restore on a physical plant."""
        pass

    # ------------------------------------------------------------------------------------------------ shutdown
    def summary(self) -> dict:
        """The counters, frame statistics and timing table of this process."""
        c = dict(self.counters)
        lc = dataclasses.asdict(self.link.counters)
        dc = self.link.decoder.counters
        c["steps_logged"] = self.log.lines if self.log is not None else c["steps_logged"]
        c["frames"] = {"tx": lc["tx_frames"], "tx_cmd": lc["tx_cmd"], "rx_tlm": lc["rx_tlm"],
                       "rx_other": lc["rx_other"],
                       "rx_bad_cobs": dc.bad_cobs, "rx_bad_len": dc.bad_len, "rx_bad_crc": dc.bad_crc,
                       "rx_unknown": dc.unknown, "rx_bad_range": dc.bad_range, "rx_overflow": dc.overflow,
                       "tlm_lost": lc["tlm_lost"], "tlm_stale": lc["tlm_stale"], "nacks": lc["nacks"],
                       "device_rx_bad": lc["device_rx_bad"], "resyncs": dc.resyncs, "resync_bytes": dc.resync_bytes}
        c["link"] = {"reconnects": c["reconnects"], "link_downs": lc["link_downs"],
                     "handshake_failures": lc["handshake_failures"], "reboots": lc["reboots"],
                     "disconnected_s": c["disconnected_s"]}
        c["timing"] = timing_table(self.timing)
        c["time_scale"] = self.cfg.time_scale
        if self.log is not None and self.log.fsync_s:
            c["fsync_p99_ms"] = pct(self.log.fsync_s, 99) * 1e3
        return c

    def _shutdown_threads(self) -> None:
        gc.unfreeze()
        gc.enable()                                # also on a failed connect: the process goes on without us
        sys.setswitchinterval(getattr(self, "_switch", sys.getswitchinterval()))
        self.watchdog.stop()
        if self.log is not None:
            self.log.close()
        if self.emulator is not None and self._own_tmp is not None:
            self.emulator.close()
            shutil.rmtree(self._own_tmp, ignore_errors=True)

    def close(self, interrupted: bool = False) -> dict:
        """STOP + DISARM x3, wait <= 300 ms for pwm_out = 0, fsync the logs, write run_summary.json."""
        if self._closed:
            return self.summary()
        self._closed = True
        if self._idle is not None:          # a hold the trainer left running: stop its thread first
            held, self._idle = self._idle, None
            try:
                held.__exit__(None, None, None)
            except (LinkDown, DiskError, RigLost) as err:   # the link or disk is gone: shut down all the same
                self._event("hold_error_at_close", why=str(err))   # the motors first; the error is in the log
        self.loop.busy = False
        gc.enable()
        sys.setswitchinterval(self._switch)
        for _ in range(3):          # motors first, logs after
            self.link.disarm()
        try:
            if self._rec:           # the last wake-up: its observation, no command
                self._rec.setdefault("flags", []).append("final")
                self.rec.tick(self._rec)
                self._rec = None
        except DiskError:
            pass                    # already reported; the lines that could not be written count as lost
        stopped = self.link.wait_tlm(lambda f: f["pwm_u_out"] == 0 and f["pwm_d_out"] == 0, 1, 0.3)
        self._event("close", motors_stopped=stopped, interrupted=interrupted)
        if self.log is not None:
            try:
                self.log.flush()
            except OSError:
                pass
        summary = self.summary()
        summary["motors_stopped_at_close"] = stopped
        summary["interrupted"] = interrupted
        summary["steps_lost"] = max(0, summary["steps_executed"] - summary["steps_logged"]) if self.log else 0
        self.link.close()
        self._shutdown_threads()
        if self.run is not None:
            prev = self.run / "run_summary.json"
            if prev.exists():   # a resumed run adds to the counters of the processes before it
                summary["previous_processes"] = json.loads(prev.read_text()).get("previous_processes", []) + [
                    {k: v for k, v in json.loads(prev.read_text()).items() if k != "previous_processes"}]
            atomic_write_text(prev, json.dumps(summary, indent=2))
        return summary


__all__ = ["RigPlant"]
