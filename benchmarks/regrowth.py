"""How fast the flow regrows once the motors stop: ``python benchmarks/regrowth.py [RIG | SEED]``.

Runs the main job's robust law (``curricula/laws/staggered_2stage_robust.json``) for 100 s on the surrogate from
4 developed starts, then the motors off, and prints the RMS of Y/D over the uncontrolled one in the 10 s before
each 10 s mark, per cylinder. A rig stage's no-harm rule (``marl_viv.training.rig_stage.keep_better``) deploys
each policy after ``KEEP_BETTER_SETTLE_S`` (60 s) of motors off; this tells whether the flow is developed by then.
``RIG``: a shipped twin (``twin_stiff``), whose ``plant:`` section is used; ``SEED``: a random twin's true plant;
neither: the nominal plant. Used for the session notes of issue 27 (in the 10 s before the 60 s mark 0.97-1.01 on
the nominal plant, twin_stiff and random twins 1 and 2).
"""

from __future__ import annotations

import json
import sys

import torch

from marl_viv.classical.laws import law_of, law_policy
from marl_viv.cli import cpu_threads
from marl_viv.config import LAWS_DIR, load_rig_config, random_twin
from marl_viv.envs.core import TandemCore
from marl_viv.errors import ConfigError
from marl_viv.training.curriculum import resolve_task

ENVS, LAW_S, OFF_S, WINDOW_S = 4, 100.0, 150.0, 10.0


def main(which: str | None) -> None:
    """Print the regrowth after the law stops, on ``which`` (a twin's name, a random twin's seed, or None)."""
    cpu_threads()
    plant = random_twin(int(which)) if which and which.isdigit() else load_rig_config(which).plant if which else {}
    cfg, _ = resolve_task("staggered_2stage", [f"plant.{k}={v}" for k, v in plant.items()])
    cfg.env.num_envs, cfg.env.episode_steps, cfg.env.reset_plant = ENVS, 10**6, "never"
    cfg.env.randomise.redraw, cfg.env.device = "never", "cpu"
    core = TandemCore(cfg)
    core.reset(seed=12345)
    act = law_policy(*law_of(json.loads((LAWS_DIR / "staggered_2stage_robust.json").read_text())["best"]))
    base, dt = core.plant.baseline_rms()[0].double(), core.plant.control_dt
    law, off, win = (int(round(s / dt)) for s in (LAW_S, OFF_S, WINDOW_S))
    ys = []
    for k in range(law + off):
        core.step(act(core) if k < law else torch.zeros(ENVS, core.actuated, dtype=core.dtype))
        ys.append(core.ywin[:, -1].double().clone())
    y = torch.stack(ys)                                     # (steps, ENVS, 2)
    for end in range(law, law + off + 1, win):
        r = y[end - win:end].pow(2).mean(0).sqrt() / base   # (ENVS, 2)
        print(f"{(end - law) * dt:5.0f} s after the motors stop: RMS / uncontrolled upstream {r[:, 0].mean():.2f}, "
              f"downstream {r[:, 1].mean():.2f}", flush=True)


if __name__ == "__main__":
    try:
        main(sys.argv[1] if len(sys.argv) > 1 else None)
    except ConfigError as err:
        sys.exit(str(err))
