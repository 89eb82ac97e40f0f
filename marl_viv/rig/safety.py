"""The safety half of the rig loop (docs/protocol.md): :class:`Safety` connects and handshakes with backoff, ARMs,
aborts, recovers, waits for a displacement to settle after a limit stop and counts latched faults;
:class:`HostWatchdog` is the supervisor thread that DISARMs a step whose compute runs late. Both share the loop's
flags with :class:`marl_viv.rig.plant.RigPlant` through one explicit :class:`LoopState`."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Callable

from marl_viv.config import RigCfg
from marl_viv.errors import DiskError, LinkDown, RigError, RigLost
from marl_viv.rig import codec as C

EXIT_LINK_LOST = RigLost.exit_code
EXIT_DISK = DiskError.exit_code


@dataclass
class LoopState:
    """The flags the control loop, its safety actions and the watchdog thread share (times on the rig clock [s])."""

    armed: bool = False               # the device was ARMed by this host and not DISARMed since
    need_recover: str | None = None   # the abort reason the next step recovers from
    wdt_tripped: bool = False         # the host watchdog DISARMed the current step
    busy: bool = False                # the learner is computing the current step's action
    wake: float = 0.0                 # the current tick's wake-up
    last_wake: float | None = None    # the previous tick's wake-up (None after ARM: no period to time)
    last_cmd_t: float | None = None   # when the last command (or ARM) went out: the device watchdog's reference
    overrun_run: int = 0              # late ticks in a row
    seen_latched: int = 0             # latched fault bits already counted


class Safety:
    """Connection, recovery and fault counting of one rig (see the module docstring).

    Args:
        cfg: the rig config; link: its :class:`marl_viv.rig.link.RigLink`; clock: the rig clock; pacer: the loop's
            pacer (restarted at ARM); counters: the plant's counters; state: the shared :class:`LoopState`;
            event: the plant's event logger; url: the link's address (for messages); soft_limit: |Y/D| of a soft
            stop [D]; shutdown: stops the plant's threads before an error leaves the constructor.
    """

    def __init__(self, cfg: RigCfg, link, clock, pacer, counters: dict, state: LoopState, event: Callable,
                 url: str, soft_limit: float, shutdown: Callable[[], None]):
        self.cfg, self.link, self.clock, self.pacer, self.counters = cfg, link, clock, pacer, counters
        self.state, self.event, self.url, self.soft_limit, self.shutdown = state, event, url, soft_limit, shutdown
        self.checks = None            # the plant's TelemetryChecks (their run lengths restart at a recovery)

    def connect(self, first: bool = False) -> dict:
        """Open the link and handshake (), leaving the device DISARMED. Reconnects with backoff."""
        start = self.clock.now()
        backoff = 0.5
        allow = self.allowed_clear()
        failed = False
        while True:
            try:
                self.link.open()
                info = self.link.handshake(allow)
                self.event("handshake", **info)
                if failed and not first:
                    self.counters["reconnects"] += 1
                return info
            except LinkDown as err:
                failed = True
                self.link.close()
                if first and self.clock.now() - start > self.cfg.handshake_timeout_s + 1.0:
                    self.shutdown()
                    raise RigError(f"No device answered on {self.url!r} within {self.cfg.handshake_timeout_s} s "
                                   f"({err}). Check the cable and rig.port in rigs/<rig>.yaml (and that no other "
                                   f"program holds the port).") from None
                if self.clock.now() - start > self.cfg.reconnect_give_up_s:
                    raise RigLost(f"The rig at {self.url!r} did not come back within rig.reconnect_give_up_s = "
                                  f"{self.cfg.reconnect_give_up_s} s ({err}); the last checkpoint is kept. "
                                  f"Check the link and resume the run with --resume.") from None
                self.event("reconnect_wait", why=str(err), backoff_s=backoff)
                self.clock.sleep(backoff)
                backoff = min(30.0, backoff * 2)
            except RigError:
                self.link.close()
                self.shutdown()
                raise

    def count_fault(self, status: int) -> None:
        """Count each latched fault once, whether an episode's telemetry or a handshake sees it first."""
        new = status & C.ST_LATCHED & ~self.state.seen_latched
        self.state.seen_latched |= new
        c = self.counters
        c["device_watchdog_trips"] += int(bool(new & C.ST_WDT_TRIP))
        c["hard_limit_stops"] += int(bool(new & (C.ST_LIMIT_U | C.ST_LIMIT_D)))
        c["estops"] += int(bool(new & C.ST_ESTOP_HW))
        c["encoder_faults"] += int(bool(new & (C.ST_ENC_U_FAULT | C.ST_ENC_D_FAULT)))

    def arm(self) -> None:
        """ARM the device (recovering first if the link is down); the pacer restarts at the ARM."""
        try:
            self.link.arm()
        except LinkDown:
            self.state.need_recover = "link_down"
            self.recover()
            return
        self.state.armed = True
        self.state.last_cmd_t = self.clock.now()   # ARM starts the device watchdog as a command does
        self.pacer.restart()
        self.state.last_wake = None
        self.state.wake = self.clock.now()

    def abort(self, reason: str) -> None:
        """End the episode: DISARM (under the write lock), count, log; the next step recovers."""
        self.link.disarm()
        self.state.armed = False
        self.counters["aborts"][reason] = self.counters["aborts"].get(reason, 0) + 1
        self.event("abort", reason=reason)
        self.state.need_recover = reason

    def recover(self) -> None:
        """After an abort: reconnect if the reason needs it, handshake, settle after a limit stop, ARM."""
        reason, self.state.need_recover = self.state.need_recover, None
        t0 = self.clock.now()
        needs_link = reason in ("link_down", "link_stale", "device_reboot", "obs_stale") or self.link.down
        if needs_link:
            self.link.close()
            self.counters["reconnects"] += 1
        if needs_link or self.link.transport is None:
            info = self.connect()
        else:
            try:
                info = self.link.handshake(self.allowed_clear())
                self.event("handshake", **info)
            except LinkDown:
                self.link.close()
                info = self.connect()
        cleared_limit = bool({"LIMIT_U", "LIMIT_D"} & set(info.get("cleared", [])))
        if reason == "safety_stop" or cleared_limit:
            self.settle()
        self.state.wdt_tripped = False
        self.state.overrun_run = 0
        self.checks.reset_runs()
        self.counters["recoveries"] += 1
        self.counters["disconnected_s"] += self.clock.now() - t0
        self.event("recovered", reason=reason, took_s=self.clock.now() - t0)
        self.arm()

    def allowed_clear(self) -> set[str]:
        """The latched faults this host may clear itself (a watchdog trip; limits and encoders fewer than 3 times)."""
        allow = {"WDT_TRIP"}
        if self.counters["hard_limit_stops"] < 3:
            allow |= {"LIMIT_U", "LIMIT_D"}
        if self.counters["encoder_faults"] < 3:
            allow |= {"ENC_U_FAULT", "ENC_D_FAULT"}
        return allow

    def settle(self, hold_s: float = 2.0, timeout_s: float = 120.0) -> None:
        """After a soft-limit stop: wait DISARMED until |y| < 0.5 y_soft for 2 s before arming again."""
        lim = 0.5 * self.soft_limit * self.cfg.y_um_per_d
        end, since = self.clock.now() + timeout_s, None
        while self.clock.now() < end:
            cur = self.link.newest
            if cur is not None:
                f = cur[0].fields
                ok = all(v != C.INVALID_Y and abs(v) < lim for v in (f["y_u"], f["y_d"]))
                since = (since or self.clock.now()) if ok else None
                if since is not None and self.clock.now() - since >= hold_s:
                    return
            self.clock.sleep(0.01)
        raise RigError(f"After a soft-limit stop the displacement did not settle below {lim / self.cfg.y_um_per_d:.2f}"
                       f" D for {hold_s} s within {timeout_s:.0f} s; the rig stays DISARMED. Check it.")



class HostWatchdog:
    """The supervisor thread: DISARM a step still computing ``rig.host_wdt_ms`` after its wake-up (or about to
    outlast the device's watchdog since the last command)."""

    def __init__(self, cfg: RigCfg, link, clock, counters: dict, state: LoopState, event: Callable):
        self.cfg, self.link, self.clock, self.counters = cfg, link, clock, counters
        self.state, self.event = state, event
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rig-supervisor", daemon=True)

    def start(self) -> None:
        """Start watching."""
        self._thread.start()

    def stop(self) -> None:
        """Stop watching (the thread ends within one poll)."""
        self._stop.set()

    def _run(self) -> None:
        poll = max(0.001, 0.005 / self.clock.scale)
        limit = self.cfg.host_wdt_ms / 1e3
        # never later than shortly before the device watchdog: the command of the tick before the hang was sent
        # up to a period before this wake-up, so "150 ms after the wake" alone could tie with the device's 250 ms
        cmd_limit = self.cfg.wdt_ms / 1e3 - 3 * poll * self.clock.scale - 0.01
        while not self._stop.wait(poll):
            now = self.clock.now()
            st = self.state
            late = now - st.wake > limit or (st.last_cmd_t is not None and now - st.last_cmd_t > cmd_limit)
            if self.state.busy and self.state.armed and not self.state.wdt_tripped and late:
                self.state.wdt_tripped = True
                self.counters["host_watchdog_stops"] += 1
                try:
                    self.link.set_mode(C.MODE_DISARM)
                except LinkDown:
                    pass
                self.event("host_wdt", late_s=self.clock.now() - self.state.wake)


__all__ = ["Safety", "HostWatchdog", "LoopState"]
