"""``python -m marl_viv.baseline --config NAME``: search the best classical law of a config or a curriculum's last
stage (:mod:`marl_viv.classical.laws`: an open-loop family and a delayed-feedback family, grid then CMA-ES) and
print each family's best with Delta_u, Delta_d and the score ``w_u Delta_u + w_d Delta_d``, deployed from the same
start as every trained policy, and its worst and mean score over the robustness set R. ``--robust`` then refines
each family's winner for the plants a policy trains across (the mean of its worst quarter over 32 plant sets drawn
from ``env.randomise``'s ranges) and ranks by that: a law that survives a channel's departures. ``--plant FILE``
searches on a rig's identified surrogate (python -m marl_viv.identify), the robust search's plants drawn around it
within the fit's spread (marl_viv.config.FIT_SPREAD), where a feedback law can win.
"""

from __future__ import annotations

import argparse
import json
import time

from marl_viv.classical.laws import best_laws
from marl_viv.cli import cpu_threads, run_cli
from marl_viv.training.command import plant_overrides
from marl_viv.training.curriculum import resolve_task


def main(argv: list[str] | None = None) -> int:
    """Search the best classical law of a config or curriculum; returns the exit code."""
    ap = argparse.ArgumentParser(prog="python -m marl_viv.baseline",
                                 description=__doc__.split("\n\n")[0].replace("``", ""))
    ap.add_argument("--config", required=True, help="a file of configs/ or a curriculum of curricula/ (last stage)")
    ap.add_argument("--budget", choices=("full", "quick"), default="full",
                    help="full: 25 CMA-ES generations of 24 from the 2 best grid laws per family; quick: 6 x 12 from 1")
    ap.add_argument("--seed", type=int, default=0, help="seed of the search (the deployment start is fixed)")
    ap.add_argument("--robust", action="store_true",
                    help="refine each family's winner for the worst quarter of 32 randomised plants; rank by it")
    ap.add_argument("--plant", default=None, metavar="FILE",
                    help="search on a plant file (python -m marl_viv.identify's fit of a rig), as train --plant does: "
                         "the robust search's plants are drawn around it, within the fit's spread")
    ap.add_argument("--accept-poor-fit", action="store_true",
                    help="with --plant: search on a plant file that python -m marl_viv.identify marked a poor fit")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("overrides", nargs="*", help="KEY=VALUE config overrides")
    args = ap.parse_args(argv)
    cpu_threads()
    # a plant file's keys first, the user's own overrides win (train --plant's order)
    plant = [] if args.plant is None else plant_overrides(args.plant, args.accept_poor_fit)
    cfg, what = resolve_task(args.config, plant + list(args.overrides))
    t0 = time.time()
    log = (lambda *a: None) if args.json else print
    log(f"searching control laws for {what} (w_u = {cfg.reward.w_u}, w_d = {cfg.reward.w_d})")
    laws = best_laws(cfg, args.budget, args.seed, log=log, robust=args.robust)
    out = {"config": args.config, "task": what, "plant": args.plant, "w_u": cfg.reward.w_u, "w_d": cfg.reward.w_d,
           "objective": "robust" if args.robust else "nominal",
           "best": laws[0], "laws": laws, "env_steps": int(sum(r["env_steps"] for r in laws)),
           "wall_s": round(time.time() - t0, 2)}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{'family':<18} {'Delta_u':>8} {'Delta_d':>8} {'score':>6} {'R worst':>8} {'R mean':>7}  law")
    for r in laws:
        fam = r["family"] + (f"/{r['wave']}" if r["wave"] else "")
        print(f"{fam:<18} {100 * r['delta_u']:7.1f}% {100 * r['delta_d']:7.1f}% {r['score']:6.1f} "
              f"{r['robust_worst']:8.1f} {r['robust_mean']:7.1f}  {r['law']}")
    print(f"search: {out['env_steps']:,} env-steps in {out['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    run_cli(main)
