"""The per-tick checks of the rig loop on the newest telemetry frame (docs/protocol.md, "What each fault does").

:class:`TelemetryChecks` turns a frame into Y/D and rpm and says whether the episode must end: the link is down or
silent (``link_stale``), the observation is old three ticks running (``obs_stale``), a sensor is invalid or jumps
faster than ``rig.v_max_d_per_s`` three ticks running (``sensor_invalid``; a bad sample is never passed on, the last
good one is held), the device rebooted, left ARMED (``device_fault`` / ``device_disarmed``), or a cylinder passed the
soft limit (``safety_stop``). It keeps only its own state (last good samples, run lengths) and counts into the
plant's counters.
"""

from __future__ import annotations

from typing import Callable

from marl_viv.config import RigCfg
from marl_viv.rig import codec as C

SENSORS = (("y_u", C.ST_SENSOR_U_INVALID), ("y_d", C.ST_SENSOR_D_INVALID))


def is_jump(y: float, y_last: float, t_us: int, t_last_us: int, v_max: float) -> bool:
    """A sample is invalid if |y - y_last| > v_max dt [D, D/s], dt the time between the two samples on the device's
    32-bit microsecond clock (it wraps; a stale previous sample is older; at least 20 ms)."""
    dt = max(((t_us - t_last_us) & 0xFFFFFFFF) / 1e6, 0.02)
    return abs(y - y_last) > v_max * dt


class TelemetryChecks:
    """Checks of one rig's telemetry, tick by tick.

    Args:
        cfg: the rig config; soft_limit: |Y/D| that stops an episode [D]; counters: the plant's counters
            (``obs_stale_steps``, ``invalid_samples``, ``soft_limit_stops`` are added to); timing: the plant's
            timing lists (``obs_age_ms`` is appended to); count_fault: ``status -> None``, counts latched faults.
    """

    def __init__(self, cfg: RigCfg, soft_limit: float, counters: dict, timing: dict,
                 count_fault: Callable[[int], None]):
        self.cfg, self.soft_limit, self.counters, self.timing = cfg, soft_limit, counters, timing
        self.count_fault = count_fault
        self.last_y = [0.0, 0.0]          # the last good Y/D per cylinder (held through invalid samples)
        self.last_rpm = [0.0, 0.0]
        self.reset_runs()

    def reset_runs(self) -> None:
        """Forget run lengths and sample times (after a recovery: the device restarted its clock)."""
        self.stale_run = 0
        self.invalid_run = [0, 0]
        self.last_valid_t = [None, None]

    def measure(self, link, wake: float, check: bool = True) -> tuple[list, list, dict]:
        """Y/D [D] and rpm of the newest frame of ``link`` at the wake-up time ``wake`` [s, the rig clock].

        Returns:
            (y, rpm, info): info has ``flags`` (list of str), ``abort`` (reason or None), ``valid`` (per sensor 0/1),
            and ``t_obs_rx``, ``tlm_seq``, ``t_dev_us`` when a frame exists. ``check=False`` only reads.
        """
        info = {"flags": [], "abort": None, "valid": [1, 1]}
        cur = link.newest
        if link.down:
            info["abort"] = "link_down"
        elif cur is None or link.last_rx is None or (wake - link.last_rx) * 1e3 > self.cfg.link_stale_ms:
            info["abort"] = "link_stale"
        if cur is None:
            return list(self.last_y), list(self.last_rpm), info
        msg, t_rx = cur
        f = msg.fields
        info.update(t_obs_rx=t_rx, tlm_seq=msg.seq, t_dev_us=f["t_dev_us"])
        self._age(wake - t_rx, info, check)
        y = self._sensors(f, info, check)
        self.last_rpm = rpm = [f["rpm_u"] / 100.0, f["rpm_d"] / 100.0]
        if check and info["abort"] is None:
            info["abort"] = self._device(link, f, y, info)
        return y, rpm, info

    def _age(self, age_s: float, info: dict, check: bool) -> None:
        self.timing["obs_age_ms"].append(age_s * 1e3)
        if check and age_s * 1e3 > self.cfg.obs_stale_ms:
            info["flags"].append("obs_stale")
            self.counters["obs_stale_steps"] += 1
            self.stale_run += 1
            if self.stale_run >= 3 and info["abort"] is None:
                info["abort"] = "obs_stale"
        else:
            self.stale_run = 0

    def _sensors(self, f: dict, info: dict, check: bool) -> list:
        cfg, y = self.cfg, list(self.last_y)
        for i, (key, bit) in enumerate(SENSORS):
            raw = f[key]
            ok = raw != C.INVALID_Y and not f["status"] & bit
            val = (raw - cfg.y_offset_um[i]) / cfg.y_um_per_d if ok else None
            if ok and check and self.last_valid_t[i] is not None:
                if is_jump(val, self.last_y[i], f["t_dev_us"], self.last_valid_t[i], cfg.v_max_d_per_s):
                    ok = False                                     # a spike: no fake values, hold the last
            if ok:
                y[i] = self.last_y[i] = val
                self.last_valid_t[i] = f["t_dev_us"]
                self.invalid_run[i] = 0
            elif check:
                info["valid"][i] = 0
                self.invalid_run[i] += 1
                self.counters["invalid_samples"] += 1
                info["flags"].append(f"sensor_invalid_{'ud'[i]}")
                if self.invalid_run[i] >= 3 and info["abort"] is None:
                    info["abort"] = "sensor_invalid"
        return y

    def _device(self, link, f: dict, y: list, info: dict) -> str | None:
        if link.rebooted or f["status"] & C.ST_BOOT:
            return "device_reboot"
        if f["state"] != C.ARMED:
            info["status"] = C.status_names(f["status"] & C.ST_LATCHED)
            self.count_fault(f["status"])
            return "device_fault" if f["state"] == C.FAULT else "device_disarmed"
        if max(abs(y[0]), abs(y[1])) >= self.soft_limit:
            self.counters["soft_limit_stops"] += 1
            return "safety_stop"
        return None


__all__ = ["TelemetryChecks", "is_jump"]
