"""A law on random twins' true plants: ``python benchmarks/law_on_twins.py SEED [SEED ...] [--law FILE]``.

Deploys ``curricula/laws/staggered_2stage_robust.json`` (the law the main job clones) on the surrogate with each
random twin's true parameters (``marl_viv.config.random_twin``), by the deployment protocol every policy is scored
with (``marl_viv.classical.laws.deploy_law``), and prints Delta_u, Delta_d and the score 100 (0.2 Delta_u + 0.8
Delta_d) against the main job's target, 88.9. It tells which twins the shipped law already carries and which need
a law of their own (``python -m marl_viv.baseline --robust --plant FIT``). Used for README.md and the session
notes of issue 27 (random twins 0-9). ``--law FILE``: another law (``python -m marl_viv.baseline --json``'s output,
e.g. a law searched on a twin's fit) instead of the shipped one.
"""

from __future__ import annotations

import json
import sys

from marl_viv.classical.laws import deploy_law, law_of
from marl_viv.cli import cpu_threads
from marl_viv.config import LAWS_DIR, random_twin
from marl_viv.training.curriculum import resolve_task

TARGET = 88.9


def main(seeds: list[int], law: str | None = None) -> None:
    """One line per twin: its deployed Delta_u, Delta_d, score and whether the score reaches TARGET; ``law``: a
    baseline JSON (its ``best``) instead of the shipped robust law."""
    cpu_threads()
    path = law or LAWS_DIR / "staggered_2stage_robust.json"
    try:
        fam, theta = law_of(json.loads(open(path).read())["best"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        sys.exit(f"--law {str(path)!r} is not a law ({err!r}): give the JSON that python -m marl_viv.baseline --json "
                 f"printed (its 'best' is the law).")
    for seed in seeds:
        cfg, _ = resolve_task("staggered_2stage", [f"plant.{k}={v}" for k, v in random_twin(seed).items()])
        r = deploy_law(cfg, fam, theta)
        score = 100 * (cfg.reward.w_u * r["delta_u"] + cfg.reward.w_d * r["delta_d"])
        print(f"random:{seed}: Delta_u {100 * r['delta_u']:.1f} %, Delta_d {100 * r['delta_d']:.1f} %, score "
              f"{score:.1f} ({'at' if score >= TARGET else 'below'} the target {TARGET})", flush=True)


if __name__ == "__main__":
    args = sys.argv[1:]
    law = args.pop(args.index("--law") + 1) if "--law" in args else None
    main([int(a) for a in args if a != "--law"] or [0, 1, 2], law)
