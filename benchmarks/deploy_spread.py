"""One policy deployed K times on an emulated rig: ``python benchmarks/deploy_spread.py POLICY RIG K [OUT]``.

Each deployment is the one ``bench transfer`` makes (``python -m marl_viv.evaluate --policy POLICY --rig RIG``,
deterministic, 100 s after the developed flow, emulator at time scale 5). The emulator's flow is chaotic and the
host's timing moves each start, so the same policy scores differently each time; this prints each deployment's
Delta_u, Delta_d and both tasks' weighted scores (fully actuated 0.5 / 0.5, underactuated 0.2 / 0.8), then their
range. It is the yardstick for a no-harm comparison of one deployment against another (issue 27).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

from marl_viv.experiments.bench_transfer import deploy_score


def main(policy: str, rig: str, k: int, out: str | None = None) -> None:
    """Deploy ``policy`` ``k`` times on ``rig`` (each eval in OUT/deploy-I) and print the scores and their range."""
    root = Path(out or tempfile.mkdtemp(prefix="deploy-spread-"))
    scores = {"fully actuated": [], "underactuated": []}
    for i in range(1, k + 1):
        dest = root / f"deploy-{i}"
        res = subprocess.run([sys.executable, "-m", "marl_viv.evaluate", "--policy", policy, "--rig", rig, "--out",
                              str(dest), "--no-plots", "rig.time_scale=5"], capture_output=True, text=True)
        if res.returncode != 0:          # evaluate's own one-paragraph error (a bad policy file, an unknown rig)
            sys.exit(f"deployment {i} failed: {res.stderr.strip()[-2000:]}")
        ev = json.loads((dest / "eval.json").read_text())
        du, dd = 100 * ev["delta_u"], 100 * ev["delta_d"]
        scores["fully actuated"].append(deploy_score(du, dd, "fully_actuated"))
        scores["underactuated"].append(deploy_score(du, dd, "underactuated"))
        print(f"deployment {i}: Delta_u {du:.1f} %, Delta_d {dd:.1f} %, scores {scores['fully actuated'][-1]:.1f} "
              f"(0.5 / 0.5), {scores['underactuated'][-1]:.1f} (0.2 / 0.8)", flush=True)
    for name, s in scores.items():
        print(f"{name} score over {k} deployments: {min(s):.1f} to {max(s):.1f} (range {max(s) - min(s):.1f})")


if __name__ == "__main__":
    if len(sys.argv) < 4 or not sys.argv[3].isdigit():
        sys.exit("usage: python benchmarks/deploy_spread.py POLICY RIG K [OUT] (K: how many deployments, e.g. 5)")
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4] if len(sys.argv) > 4 else None)
