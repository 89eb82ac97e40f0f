"""The safety half of the rig loop: connect and handshake with backoff, ARM, abort, recover, the settling wait after a
limit stop, fault counting, and the host watchdog thread (docs/protocol.md). A mixin of
:class:`marl_viv.rig.plant.RigPlant`, whose state it uses (link, clock, counters, config)."""

from __future__ import annotations

from marl_viv.errors import DiskError, LinkDown, RigError, RigLost
from marl_viv.rig import codec as C

EXIT_LINK_LOST = RigLost.exit_code
EXIT_DISK = DiskError.exit_code


class RigSafety:
    """Connection, recovery and watchdog methods of RigPlant (see the module docstring)."""

    def _connect(self, first: bool = False) -> dict:
        """Open the link and handshake (), leaving the device DISARMED. Reconnects with backoff."""
        start = self.clock.now()
        backoff = 0.5
        allow = self._allowed_clear()
        failed = False
        while True:
            try:
                self.link.open()
                info = self.link.handshake(allow)
                self._event("handshake", **info)
                if failed and not first:
                    self.counters["reconnects"] += 1
                return info
            except LinkDown as err:
                failed = True
                self.link.close()
                if first and self.clock.now() - start > self.cfg.handshake_timeout_s + 1.0:
                    self._shutdown_threads()
                    raise RigError(f"No device answered on {self.url!r} within {self.cfg.handshake_timeout_s} s "
                                   f"({err}). Check the cable and rig.port in rigs/<rig>.yaml (and that no other "
                                   f"program holds the port).") from None
                if self.clock.now() - start > self.cfg.reconnect_give_up_s:
                    raise RigLost(f"The rig at {self.url!r} did not come back within rig.reconnect_give_up_s = "
                                  f"{self.cfg.reconnect_give_up_s} s ({err}); the last checkpoint is kept. "
                                  f"Check the link and resume the run with --resume.") from None
                self._event("reconnect_wait", why=str(err), backoff_s=backoff)
                self.clock.sleep(backoff)
                backoff = min(30.0, backoff * 2)
            except RigError:
                self.link.close()
                self._shutdown_threads()
                raise

    def _count_fault(self, status: int) -> None:
        """Count each latched fault once, whether an episode's telemetry or a handshake sees it first."""
        new = status & C.ST_LATCHED & ~self._seen_latched
        self._seen_latched |= new
        c = self.counters
        c["device_watchdog_trips"] += int(bool(new & C.ST_WDT_TRIP))
        c["hard_limit_stops"] += int(bool(new & (C.ST_LIMIT_U | C.ST_LIMIT_D)))
        c["estops"] += int(bool(new & C.ST_ESTOP_HW))
        c["encoder_faults"] += int(bool(new & (C.ST_ENC_U_FAULT | C.ST_ENC_D_FAULT)))

    def _arm(self) -> None:
        try:
            self.link.arm()
        except LinkDown:
            self._need_recover = "link_down"
            self._recover()
            return
        self._armed = True
        self._last_cmd_t = self.clock.now()   # ARM starts the device watchdog as a command does
        self.pacer.restart()
        self._last_wake = None
        self._wake = self.clock.now()

    def _abort(self, reason: str) -> None:
        """End the episode: DISARM (under the write lock), count, log; the next step recovers."""
        self.link.disarm()
        self._armed = False
        self.counters["aborts"][reason] = self.counters["aborts"].get(reason, 0) + 1
        self._event("abort", reason=reason)
        self._need_recover = reason

    def _recover(self) -> None:
        reason, self._need_recover = self._need_recover, None
        t0 = self.clock.now()
        needs_link = reason in ("link_down", "link_stale", "device_reboot", "obs_stale") or self.link.down
        if needs_link:
            self.link.close()
            self.counters["reconnects"] += 1
        if needs_link or self.link.transport is None:
            info = self._connect()
        else:
            try:
                info = self.link.handshake(self._allowed_clear())
                self._event("handshake", **info)
            except LinkDown:
                self.link.close()
                info = self._connect()
        self._cleared_limit = bool({"LIMIT_U", "LIMIT_D"} & set(info.get("cleared", [])))
        if reason == "safety_stop" or self._cleared_limit:
            self._settle()
        self._cleared_limit = False
        self._wdt_tripped = False
        self._overrun_run = 0
        self.checks.reset_runs()
        self.counters["recoveries"] += 1
        self.counters["disconnected_s"] += self.clock.now() - t0
        self._event("recovered", reason=reason, took_s=self.clock.now() - t0)
        self._arm()

    def _allowed_clear(self) -> set[str]:
        allow = {"WDT_TRIP"}
        if self.counters["hard_limit_stops"] < 3:
            allow |= {"LIMIT_U", "LIMIT_D"}
        if self.counters["encoder_faults"] < 3:
            allow |= {"ENC_U_FAULT", "ENC_D_FAULT"}
        return allow

    def _settle(self, hold_s: float = 2.0, timeout_s: float = 120.0) -> None:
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

    def _supervise(self) -> None:
        """Host watchdog: a step still computing host_wdt_ms after its wake-up gets DISARMed (docs/protocol.md)."""
        poll = max(0.001, 0.005 / self.clock.scale)
        limit = self.cfg.host_wdt_ms / 1e3
        # never later than shortly before the device watchdog: the command of the tick before the hang was sent
        # up to a period before this wake-up, so "150 ms after the wake" alone could tie with the device's 250 ms
        cmd_limit = self.cfg.wdt_ms / 1e3 - 3 * poll * self.clock.scale - 0.01
        while not self._super_stop.wait(poll):
            now = self.clock.now()
            late = now - self._wake > limit or (self._last_cmd_t is not None and now - self._last_cmd_t > cmd_limit)
            if self._busy and self._armed and not self._wdt_tripped and late:
                self._wdt_tripped = True
                self.counters["host_watchdog_stops"] += 1
                try:
                    self.link.set_mode(C.MODE_DISARM)
                except LinkDown:
                    pass
                self._event("host_wdt", late_s=self.clock.now() - self._wake)


__all__ = ["RigSafety"]
