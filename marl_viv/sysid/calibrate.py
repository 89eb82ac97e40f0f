"""``python -m marl_viv.calibrate``: the uncontrolled response of the surrogate, as the experiment measured it.

A quasi-static up-sweep U = 4, 4.5, ..., 12 with the state carried from each U to the next (80 s per level, A/D =
sqrt(2) x RMS of the measured Y/D over the last 25 s), for the inline (H/D = 0) and staggered (H/D = 1)
arrangements in one batch. Prints ``{"u_reduced": [...], "inline": {"upstream": [...], "downstream": [...]},
"staggered": {...}}``; ``--plot FILE.png`` draws the curves with the paper's targets.
"""

from __future__ import annotations

import argparse
import json
import math

import torch

from marl_viv.cli import cpu_threads
from marl_viv.config import load_config
from marl_viv.plant import SurrogatePlant

# The paper's uncontrolled targets (Sababha & Daqaq; docs/model.md, Calibration), for the plot: (U, A/D).
PAPER_UPSTREAM = [(5.5, 0.65), (7.0, 0.60)]
PAPER_DOWNSTREAM = [(6.5, 0.70), (7.0, 0.70)]


def sweep(plant_cfg, u_levels, seconds_per_level: float = 80.0, settle_s: float = 25.0,
          offsets=(0.0, 1.0), device: str = "cpu") -> dict:
    """Run the quasi-static sweep and return steady amplitudes.

    Args:
        plant_cfg: PlantCfg (u_reduced and offset_over_d are overridden per level and per env).
        u_levels: reduced velocities, in sweep order.
        seconds_per_level: simulated time per level [s].
        settle_s: the amplitude is taken over the last ``settle_s`` seconds of each level [s].
        offsets: H/D of each env of the batch (inline, staggered).

    Returns:
        ``{"u_reduced": [...], "amplitude": tensor (levels, envs, 2)}`` with A/D of (upstream, downstream).
    """
    n = len(offsets)
    plant = SurrogatePlant(plant_cfg, num_envs=n, device=device,
                           per_env={"offset_over_d": list(offsets), "u_reduced": [float(u_levels[0])] * n})
    zeros = torch.zeros(n, 2)
    steps = int(round(seconds_per_level / plant.control_dt))
    tail = int(round(settle_s / plant.control_dt))
    amps = []
    for u in u_levels:
        plant.set_params(u_reduced=float(u))
        ys = []
        for i in range(steps):
            out = plant.step(zeros)
            if i >= steps - tail:
                ys.append(out.y_over_d.double())
        y = torch.stack(ys)                                                  # (tail, envs, 2)
        amps.append(math.sqrt(2.0) * y.pow(2).mean(0).sqrt())
    return {"u_reduced": [float(u) for u in u_levels], "amplitude": torch.stack(amps)}


def plot(result: dict, path: str) -> None:
    """Draw A/D vs U for both arrangements with the paper's targets marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    u = result["u_reduced"]
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for name, style in (("inline", "-"), ("staggered", "--")):
        ax.plot(u, result[name]["upstream"], "o" + style, color="tab:red", label=f"upstream, {name}")
        ax.plot(u, result[name]["downstream"], "s" + style, color="tab:blue", label=f"downstream, {name}")
    ax.plot(*zip(*PAPER_UPSTREAM), "k*", ms=13, label="paper: upstream")
    ax.plot(*zip(*PAPER_DOWNSTREAM), "kX", ms=11, label="paper: downstream")
    ax.set_xlabel("U = U_inf / (f_n D)")
    ax.set_ylabel("A/D = sqrt(2) RMS(Y/D)")
    ax.set_title("marl_viv surrogate: uncontrolled quasi-static up-sweep (L/D = 5.5)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Print (and plot) the model against the paper's uncontrolled response; returns the exit code."""
    ap = argparse.ArgumentParser(prog="python -m marl_viv.calibrate", description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object (default: a readable table)")
    ap.add_argument("--plot", metavar="FILE.png", help="draw the response curves to this PNG")
    ap.add_argument("--seconds", type=float, default=80.0, help="simulated seconds per U level (default 80)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("overrides", nargs="*", help="plant.KEY=VALUE overrides (see python -m marl_viv.train --help)")
    args = ap.parse_args(argv)
    cpu_threads(args.device, key="--device")
    cfg = load_config(overrides=args.overrides)
    levels = [4.0 + 0.5 * i for i in range(17)]
    res = sweep(cfg.plant, levels, seconds_per_level=args.seconds, device=args.device)
    amp = res["amplitude"]
    out = {"u_reduced": res["u_reduced"]}
    for j, name in enumerate(("inline", "staggered")):
        out[name] = {"upstream": [round(float(v), 4) for v in amp[:, j, 0]],
                     "downstream": [round(float(v), 4) for v in amp[:, j, 1]]}
    if args.plot:
        plot(out, args.plot)
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{'U':>5} | {'inline up':>9} {'inline dn':>9} | {'stag up':>8} {'stag dn':>8}")
        for i, u in enumerate(out["u_reduced"]):
            print(f"{u:5.1f} | {out['inline']['upstream'][i]:9.3f} {out['inline']['downstream'][i]:9.3f} | "
                  f"{out['staggered']['upstream'][i]:8.3f} {out['staggered']['downstream'][i]:8.3f}")
    return 0
