"""Where a rig run's host-watchdog stops came: ``python benchmarks/rig_gaps.py RUN [RUN ...]``.

Each ``host_wdt`` event of ``RUN/events.jsonl`` is put in one of three places, from the step logs
(``RUN/episodes/*.jsonl``):

- ``warmup_end``: step 15, the first action after the reset's uncontrolled steps (``obs.history`` = 15);
- ``rollout_end``: the first tick of a ``hold`` episode, i.e. the learner's work between a rollout's last step and
  the start of the hold ran past the watchdog;
- ``other``: anywhere else (a stall inside an episode).

Prints one line per run and the total. Used for docs/sim-to-real.md (the underactuated bench's stops) and
docs/rig.md (the rig loop's holds, before and after).
"""

from __future__ import annotations

import glob
import json
import sys
from collections import Counter
from pathlib import Path


def classify(run: Path) -> Counter | None:
    """The host-watchdog stops of ``run`` by place; None if it is not a rig run directory."""
    try:
        events = [json.loads(line) for line in open(run / "events.jsonl")]
    except (FileNotFoundError, NotADirectoryError):
        return None
    first_kind = {}                      # the first step of each physical episode -> its kind
    for f in glob.glob(str(run / "episodes" / "*.jsonl")):
        lines = [json.loads(line) for line in open(f)]
        steps = [r for r in lines if "step" in r]
        if steps:
            first_kind[steps[0]["step"]] = lines[0].get("kind")
    out = Counter()
    for e in events:
        if e.get("event") == "host_wdt":
            s = e["step"]
            out["warmup_end" if s == 15 else "rollout_end" if first_kind.get(s) == "hold" else "other"] += 1
    return out


def main(runs: list[str]) -> None:
    total = Counter()
    for r in runs:
        c = classify(Path(r))
        if c is not None:
            total.update(c)
            print(f"{Path(r).name}: {dict(c)}")
    print(f"total: {dict(total)}")


if __name__ == "__main__":
    main(sys.argv[1:])
