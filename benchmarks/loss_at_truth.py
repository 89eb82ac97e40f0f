"""A twin's loss at its true parameters: ``python benchmarks/loss_at_truth.py PROBE FIT.json [KEY=VALUE ...]``.

Takes a fit of an emulator probe (``python -m marl_viv.identify PROBE --out FIT``, whose report FIT.json holds the
twin's truth), replaces its CMA-ES best by the true values of the fitted parameters and judges that with
``identify PROBE --from-fit`` (same probe, seed, held overrides: pass the fit's, e.g. ``plant.u_reduced=7.3``), so
the loss, residuals and verdict printed are the true plant's against the log. A true plant called poor means the
loss or its threshold fails on that rig, not the search (issue 27: ``twin_flow``'s fit 8.41, its truth 8.74, until
the model ran on the device's clock: then 2.84 and 3.10).
Writes ``FIT-at-truth.yaml`` and its ``.json`` beside FIT.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def main(probe: str, fit: str, held: list[str]) -> int:
    """Judge the truth of ``fit``'s twin on ``probe`` (identify --from-fit); identify's exit status."""
    try:
        rep = json.loads(Path(fit).read_text())
        truth = {k: rep["true"][k] for k in rep["fitted"]}
    except (OSError, ValueError, KeyError, TypeError) as err:
        sys.exit(f"{fit!r} is not the report of a fit of an emulated twin ({err!r}): it needs 'fitted' and the "
                 f"truth 'true', which only an emulator probe's fit holds. Give the FIT.json that python -m "
                 f"marl_viv.identify wrote beside FIT for an emulator probe.")
    base = Path(fit).with_suffix("").with_suffix("")            # FIT.yaml.json -> FIT
    best = base.with_name(base.name + "-truth-as-best.json")
    best.write_text(json.dumps({**rep, "fitted": truth}))
    out = base.with_name(base.name + "-at-truth.yaml")
    return subprocess.call([sys.executable, "-m", "marl_viv.identify", probe, "--out", str(out), "--from-fit",
                            str(best), *held])


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit("usage: python benchmarks/loss_at_truth.py PROBE FIT.json [plant.KEY=VALUE ...] (the fit's held keys)")
    sys.exit(main(sys.argv[1], sys.argv[2], sys.argv[3:]))
