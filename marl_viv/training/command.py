"""The command line of ``python -m marl_viv.train``: its parser (every config key in --help), the ``--plant`` file
and the dispatch to a plain, rig or curriculum job (:mod:`marl_viv.training.jobs`).

The deployment after training belongs to the layer above (:mod:`marl_viv.deploy`): the entry point hands it in as
``evaluate`` (a function ``run directory -> eval dict``), so training never imports evaluation.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Callable

import yaml

from marl_viv.config import ALGO_PRESETS, FIT_SPREAD, Cfg, RigCfg, field_docs, iter_fields
from marl_viv.errors import ConfigError
from marl_viv.progress import set_quiet
from marl_viv.training import jobs

DESCRIPTION = "Train a controller on the embedded surrogate, a rig, or through a curriculum of stages."


def config_help() -> str:
    """Every config key with its default and docstring (for --help), then the rig keys."""
    lines = []
    for title, cls, prefix in (("config keys (override any with KEY=VALUE):", Cfg, ""),
                               ("rig keys (rigs/<rig>.yaml; with --rig, override with rig.KEY=VALUE):", RigCfg,
                                "rig.")):
        lines.append(title)
        for key, f, owner in iter_fields(cls):
            doc = field_docs(owner).get(f.name, "")
            default = f.default_factory() if callable(getattr(f, "default_factory", None)) and \
                f.default_factory is not dataclasses.MISSING else f.default
            lines.append(f"  {prefix}{key} = {default!r}\n      {doc}")
    return "\n".join(lines)


def parse(argv: list[str] | None) -> argparse.Namespace:
    """The command line, with --device turned into its two overrides."""
    ap = argparse.ArgumentParser(prog="python -m marl_viv.train", description=DESCRIPTION,
                                 epilog=config_help(), formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="fully_actuated", help="a file in configs/ (or a YAML path)")
    ap.add_argument("--algo", choices=sorted(ALGO_PRESETS), default=None, help="trainer (default: train.algo)")
    ap.add_argument("--rig", default="surrogate",
                    help="plant: 'surrogate' (the embedded model), or a rig of rigs/ (NAME or a YAML path), e.g. "
                         "'emulator' (the device emulator on a pty: the whole real-time path); override its keys "
                         "with rig.KEY=VALUE")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--run-dir", default=None, help="run directory (default runs/<config>-<algo>-<time>)")
    ap.add_argument("--resume", default=None, metavar="RUN", help="continue an interrupted run")
    ap.add_argument("--no-eval", action="store_true", help="skip the deterministic deployment at the end")
    ap.add_argument("--curriculum", default=None, metavar="NAME", help="run a curriculum of curricula/ (stages)")
    ap.add_argument("--stage", default=None, metavar="NAME", help="curriculum: start at this stage")
    ap.add_argument("--init", default=None, metavar="CHECKPOINT",
                    help="warm-start the first trained stage from this checkpoint (with --stage)")
    ap.add_argument("--plant", default=None, metavar="FILE",
                    help="a plant-override file ({plant: {KEY: VALUE}}, e.g. from python -m marl_viv.identify): its "
                         "keys apply as plant.KEY=VALUE overrides to the run or to every stage of a curriculum; an "
                         "identified fit's also set env.randomise to the fit's spread (marl_viv.config.FIT_SPREAD)")
    ap.add_argument("--accept-poor-fit", action="store_true",
                    help="with --plant: train on a plant file that python -m marl_viv.identify marked a poor fit")
    ap.add_argument("--device", default=None, help="torch device of learner and plant: cpu, cuda or cuda:N "
                                                    "(the same as train.device=... env.device=...; default cpu)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar or lines, no build messages: only the run "
                                                           "directory, one summary line per stage and the evaluation")
    ap.add_argument("overrides", nargs="*", help="KEY=VALUE config overrides")
    args = ap.parse_intermixed_args(argv)   # KEY=VALUE overrides may come before or after the flags
    set_quiet(args.quiet)
    if args.plant is not None:           # before the user's own overrides, which win
        args.overrides = plant_overrides(args.plant, args.accept_poor_fit) + list(args.overrides)
    if args.device is not None:
        args.overrides += [f"train.device={args.device}", f"env.device={args.device}"]
    return args


def plant_overrides(path: str, accept_poor_fit: bool = False) -> list[str]:
    """The ``plant.KEY=VALUE`` overrides of a plant-override file (``{plant: {KEY: VALUE}}``, and the ``fit:``
    verdict that python -m marl_viv.identify adds: a poor fit is refused unless ``accept_poor_fit``). A fit's file
    also sets env.randomise's ranges to FIT_SPREAD (the user's own overrides, which come later, win)."""
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f"--plant {path!r}: cannot read it as YAML ({err}). Give a file written by python -m "
                          f"marl_viv.identify, or one of the form 'plant: {{fn_up_hz: 1.4}}'.") from None
    if not isinstance(data, dict) or "plant" not in data or not set(data) <= {"plant", "fit"} \
            or not isinstance(data["plant"], dict):
        raise ConfigError(f"--plant {path!r} holds {sorted(data) if isinstance(data, dict) else type(data).__name__}; "
                          f"a plant-override file has one section, 'plant: {{KEY: VALUE, ...}}' (and the 'fit:' "
                          f"verdict python -m marl_viv.identify writes).")
    fit = data.get("fit") or {}
    if isinstance(fit, dict) and fit.get("verdict") == "poor fit" and not accept_poor_fit:
        why = "; ".join(str(r) for r in fit.get("reasons") or []) or "no reason recorded"
        raise ConfigError(f"--plant {path!r}: python -m marl_viv.identify marked this fit poor ({why}). A surrogate "
                          f"fitted that badly trains a policy for another plant than the rig's. Probe the rig again "
                          f"(python -m marl_viv.rig probe) and refit, or pass --accept-poor-fit to train on it "
                          f"anyway.")
    # a fit's plant is known to within FIT_SPREAD: training across plants (env.randomise) draws around it there
    spread = [f"env.randomise.{k}=[{lo},{hi}]" for k, (lo, hi) in FIT_SPREAD.items()] if "fit" in data else []
    return [f"plant.{k}={v}" for k, v in data["plant"].items()] + spread


def run_job(args: argparse.Namespace, argv: list[str] | None, evaluate: Callable[[Path], dict] | None) -> int:
    """Run the job ``args`` names (a curriculum, a rig run or a plain run); ``evaluate`` deploys the final policy
    of a surrogate run (None: no deployment). Returns the exit code."""
    if args.curriculum or args.stage or (args.resume and jobs.is_curriculum_run(Path(args.resume))):
        return jobs.curriculum_job(args, argv, evaluate)
    return jobs.plain_job(args, argv, evaluate)


__all__ = ["parse", "plant_overrides", "config_help", "run_job"]
