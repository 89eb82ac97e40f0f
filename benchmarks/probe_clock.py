"""A probe's device clock per segment: ``python benchmarks/probe_clock.py PROBE [PROBE ...]``.

Prints, for each segment of each probe run directory, the device time its ticks spanned (``t_dev_us`` of the
measurements, :func:`marl_viv.sysid.identify.read_probe`) against its ticks times the control period, and the
count of segments more than 2 % off. Issue 27: ``twin_flow``'s probe of session 23 spanned 9.1 to 11.6 s over some
segments' 100 ticks (10 of 24 segments over 2 %), which ``identify`` now simulates (``device_schedule``).
"""

from __future__ import annotations

import sys
from pathlib import Path

from marl_viv.errors import ConfigError
from marl_viv.sysid.identify import read_probe, segment_label


def main(probes: list[str]) -> int:
    """One line per segment and a count per probe; 1 when a probe cannot be read or has no device clock."""
    for run in probes:
        try:
            log = read_probe(Path(run))
        except ConfigError as err:
            print(err, file=sys.stderr)
            return 1
        if log.times is None:
            print(f"{run}: the step log has no device clock (t_dev_us)", file=sys.stderr)
            return 1
        t, off = log.times.tolist(), 0
        for seg in log.segments:
            a, b = seg["start"], seg["stop"]
            span, nominal = t[b - 1] - t[a] + log.dt, (b - a) * log.dt
            off += abs(span / nominal - 1) > 0.02
            print(f"{run}: {segment_label(seg):28s} {b - a:4d} ticks, {span:7.2f} s of device time "
                  f"({100 * (span / nominal - 1):+5.1f} %)")
        print(f"{run}: {off} of {len(log.segments)} segments more than 2 % off the control period")
    return 0


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: python benchmarks/probe_clock.py PROBE [PROBE ...] (probe run directories)")
    sys.exit(main(sys.argv[1:]))
