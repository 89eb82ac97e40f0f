"""The timing figures of a rig run (docs/rig.md) from per-step samples."""

from __future__ import annotations


def pct(xs: list[float], q: float) -> float:
    """The ``q``-th percentile of ``xs`` (NaN for no samples)."""
    if not xs:
        return float("nan")
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(q / 100.0 * (len(s) - 1))))]


def timing_table(t: dict) -> dict:
    """The timing figures of docs/rig.md from per-step samples [ms, physical time]."""
    def stats(xs):
        return {"p50": pct(xs, 50), "p95": pct(xs, 95), "p99": pct(xs, 99), "max": max(xs) if xs else float("nan")}
    period = t["period_ms"]
    mean = sum(period) / len(period) if period else float("nan")
    sd = (sum((p - mean) ** 2 for p in period) / len(period)) ** 0.5 if period else float("nan")
    dev = t["cmd_dev_dt_ms"]
    dmean = sum(dev) / len(dev) if dev else float("nan")
    return {"ticks": len(t["lateness_ms"]), "lateness_ms": stats(t["lateness_ms"]),
            "period_ms": {"mean": mean, "sd": sd, "min": min(period) if period else float("nan"),
                          "max": max(period) if period else float("nan")},
            "obs_age_ms": stats(t["obs_age_ms"]), "cmd_rtt_ms": stats(t["rtt_ms"]),
            "compute_ms": stats(t["compute_ms"]),
            "device_cmd_interarrival_sd_ms": (sum((d - dmean) ** 2 for d in dev) / len(dev)) ** 0.5 if dev else
            float("nan"),
            "deadline_misses": sum(1 for x in t["lateness_ms"] if x > 10.0)}


__all__ = ["pct", "timing_table"]
