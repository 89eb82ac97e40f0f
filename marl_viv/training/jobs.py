"""What ``python -m marl_viv.train`` runs, once its arguments are parsed: a plain run, a curriculum or a rig run.

Everything is validated before a file is written (a user mistake leaves no half-made run directory). Every job is
a curriculum (a plain or rig run is a one-stage one, :func:`one_stage`) run by
:func:`marl_viv.training.curriculum_run.run_curriculum`, so every run kind trains through the one loop of
:class:`~marl_viv.training.runner.Runner`, writes one checkpoint format and one summary; a surrogate run then
deploys the final policy with the ``evaluate`` function the entry point hands in (evaluation is the layer above
training).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from marl_viv import run_dir
from marl_viv.cli import StopFlag, check_device, cpu_threads
from marl_viv.config import (
    ALGO_PRESETS,
    RIG_DIR,
    Cfg,
    RigCfg,
    load_config,
    load_rig_config,
    random_twin_seed,
    resolve_config_path,
    to_yaml,
)
from marl_viv.envs.core import effective_plant_cfg
from marl_viv.errors import ConfigError
from marl_viv.training import curriculum
from marl_viv.training.curriculum_run import run_curriculum
from marl_viv.training.runner import checkpoint_suffix

RIG_EVAL = "skipped: a rig run is evaluated on the rig (deploy the checkpoint), not on the surrogate"


def split_rig_overrides(overrides) -> tuple[list[str], list[str]]:
    """(config overrides, rig overrides without their 'rig.' prefix)."""
    cfg_o = [o for o in overrides if not o.startswith("rig.")]
    return cfg_o, [o[len("rig."):] for o in overrides if o.startswith("rig.")]


def resolve_rig(args, cfg: Cfg, run: Path | None) -> RigCfg | None:
    """The RigCfg of --rig (or of a resumed rig run), checked against the task config; None for the surrogate."""
    _, rig_o = split_rig_overrides(args.overrides)
    if args.resume and run is not None and (run / "rig.yaml").exists():
        rig = load_rig_config(run / "rig.yaml", rig_o)
    elif args.rig == "surrogate":
        if rig_o:
            raise ConfigError(f"The override {'rig.' + rig_o[0]!r} sets a rig key, but --rig is 'surrogate'. Pass "
                              f"--rig NAME (a file in rigs/, e.g. emulator) or drop the override.")
        return None
    else:
        rig = load_rig(args.rig, rig_o, "--rig")
    if cfg.env.num_envs != 1:
        raise ConfigError(f"env.num_envs = {cfg.env.num_envs}, but a rig is one physical plant: training on --rig "
                          f"needs env.num_envs=1 (drop the override).")
    if cfg.env.reset_plant != "never":
        raise ConfigError(f"env.reset_plant = {cfg.env.reset_plant!r}, but a rig cannot be reset: use "
                          f"env.reset_plant=never with --rig.")
    if cfg.env.randomise.redraw != "never":
        raise ConfigError(f"env.randomise.redraw = {cfg.env.randomise.redraw!r}, but a rig's physics cannot be "
                          f"drawn: use env.randomise.redraw=never with --rig (train across plants on the surrogate "
                          f"first).")
    if cfg.train.imitate_law is not None:
        raise ConfigError(f"train.imitate_law = {cfg.train.imitate_law!r} with --rig: the imitation rolls the law out "
                          f"on the surrogate, not on the channel. Imitate in a surrogate stage of a curriculum and "
                          f"fine-tune in a rig stage after it (rig: NAME), or set train.imitate_law=null.")
    if cfg.env.uncontrolled_fraction > 0:
        raise ConfigError(f"env.uncontrolled_fraction = {cfg.env.uncontrolled_fraction}, but a rig cannot be reset "
                          f"to its uncontrolled state between episodes: use env.uncontrolled_fraction=0 with --rig.")
    return rig


def load_rig(name, rig_o: list[str], where: str) -> RigCfg:
    """A rig file (a name in rigs/ or a path) with ``rig.KEY=VALUE`` overrides (given without the prefix)."""
    if not Path(str(name)).exists() and random_twin_seed(name) is None:
        try:
            resolve_config_path(str(name), RIG_DIR)
        except ConfigError as err:
            raise ConfigError(f"{where} {str(name)!r}: {err} Use 'surrogate' for the embedded model or 'emulator' "
                              f"for the device emulator.") from None
    try:
        return load_rig_config(name, rig_o)
    except ConfigError as err:   # the overrides were given as rig.KEY: name them so
        msg = str(err)
        for a, b in (("config key '", "config key 'rig."), ("Config key '", "Config key 'rig."),
                     ("Did you mean '", "Did you mean 'rig."), ("override '", "override 'rig."),
                     ("or the '", "or the 'rig.")):
            msg = msg.replace(a, b)
        raise ConfigError(msg) from None


def stage_rigs(cur, cfgs: list, args, run: Path | None) -> list:
    """Per curriculum stage: None (the surrogate) or (RigCfg, the PlantCfg its emulator runs), all loaded and
    checked before anything runs. ``--rig NAME`` replaces the rig of every ``rig:`` stage; a resumed run reads the
    rig files it wrote (``stage-<i>-<name>.rig.yaml``); ``rig.KEY=VALUE`` overrides apply to every rig stage."""
    import dataclasses

    _, rig_o = split_rig_overrides(args.overrides)
    on_rig = [i for i, st in enumerate(cur.stages) if st.rig is not None]
    if not on_rig and (rig_o or args.rig != "surrogate"):
        what = f"--rig {args.rig!r}" if args.rig != "surrogate" else f"the override 'rig.{rig_o[0]}'"
        raise ConfigError(f"{what} with --curriculum {cur.name!r}: no stage of that curriculum trains on a rig. A "
                          f"stage trains on one when it names it (rig: NAME, see curricula/sim_to_real.yaml); "
                          f"--rig then replaces that rig. Drop {what}, or use a curriculum with a rig stage.")
    base = load_config(files=[cur.base]).plant
    out = [None] * len(cur.stages)
    for i in on_rig:
        st = cur.stages[i]
        saved = None if run is None else run / f"stage-{i + 1}-{st.name}.rig.yaml"
        if saved is not None and saved.exists():
            if args.rig != "surrogate":
                raise ConfigError(f"--rig {args.rig!r} with --resume: a resumed run keeps the rig it was started "
                                  f"with ({saved.name}), so its logs and checkpoints stay one rig's. Drop --rig (a "
                                  f"rig.KEY=VALUE override, e.g. rig.port=..., still applies), or start a new run.")
            rig = load_rig_config(saved, rig_o)
        else:
            name = args.rig if args.rig != "surrogate" else st.rig
            rig = load_rig(name, rig_o, f"stage {st.name!r}: rig" if args.rig == "surrogate" else "--rig")
        # the emulator is the rig, not the model: the base config's plant and the twin's own plant: section
        out[i] = (rig, effective_plant_cfg(dataclasses.replace(cfgs[i], plant=base), rig))
    return out


def resolve(args) -> tuple[Cfg, Path, bool]:
    """(config, run directory, resuming?) from the arguments; validates everything before any file is written."""
    overrides, _ = split_rig_overrides(args.overrides)
    if args.resume:
        run = Path(args.resume)
        if not (run / "config.yaml").exists():
            raise ConfigError(f"--resume {str(run)!r}: no config.yaml there, so it is not a marl_viv run directory.")
        cfg = load_config(files=[run / "config.yaml"], overrides=overrides)
        return cfg, run, True
    algo = args.algo
    if algo is None:
        algo = load_config(files=[args.config]).train.algo
    dotlist = list(overrides) + ([f"seed={args.seed}"] if args.seed is not None else [])
    base = ALGO_PRESETS[algo]
    if args.rig != "surrogate":       # a rig is one env, and it is never reset
        base = {**base, "env": {**base.get("env", {}), "num_envs": 1, "reset_plant": "never"}}
    cfg = load_config(files=[args.config], overrides=dotlist + [f"train.algo={algo}"], base=base)
    run = Path(args.run_dir) if args.run_dir else None
    return cfg, run or run_dir.default_name(args.config, algo), False


def check_checkpoint(path: Path, algo: str) -> None:
    """Refuse an --init file that is missing or is not a checkpoint of ``algo`` (before any file is written)."""
    import zipfile

    import torch

    kind = "an SB3 model (.zip)" if checkpoint_suffix(algo) == ".zip" else "a marl_viv rsl-rl checkpoint (.pt)"
    if not path.is_file():
        raise ConfigError(f"--init {str(path)!r}: no such checkpoint file. Give {kind} from a run's checkpoints/.")
    try:
        if checkpoint_suffix(algo) == ".zip":
            ok = zipfile.is_zipfile(path)
        else:
            ok = "algs" in torch.load(path, weights_only=False, map_location="cpu")
    except Exception:  # any unreadable file is the same user mistake
        ok = False
    if not ok:
        raise ConfigError(f"--init {str(path)!r} is not {kind}, which --algo {algo} needs. Pass a file from the "
                          f"checkpoints/ folder of a run trained with the same algorithm.")


def is_curriculum_run(run: Path) -> bool:
    """A run directory made by a curriculum (its run.json names one)."""
    meta = run / "run.json"
    return meta.exists() and bool(json.loads(meta.read_text()).get("curriculum"))


def finish(run: Path, summary: dict, stop: "StopFlag", evaluate, code: int = 0) -> int:
    """Deploy the final policy with ``evaluate`` (run directory -> eval dict; None: --no-eval or a rig) unless
    interrupted or failed, write summary.json, return the exit code (``code``: a rig stage's, e.g. 75 when the link
    did not come back)."""
    summary["interrupted"] = stop.signum is not None
    if code:
        run_dir.write_summary(run, summary)
        return code
    if stop.signum is None and evaluate is not None:
        summary["eval"] = evaluate(run)
        print("evaluation: " + json.dumps({k: summary["eval"][k] for k in ("delta_u", "delta_d",
                                                                        "dominant_freq_hz", "phase_deg")}))
    run_dir.write_summary(run, summary)
    return 130 if stop.signum is not None else 0


def _load_curriculum(args):
    """(curriculum, algo, overrides, seed, run or None) of a new or resumed curriculum run."""
    if args.resume is None:
        cur = curriculum.load(args.curriculum)
        return cur, args.algo or cur.algo, list(args.overrides), args.seed, None
    run = Path(args.resume)
    meta_path = run / "run.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    if not meta.get("curriculum"):
        raise ConfigError(f"--resume {str(run)!r}: not a curriculum run (run.json names no curriculum).")
    cur = curriculum.load(str(run / "curriculum.yaml"), display_name=meta["curriculum"])
    return cur, meta["algo"], meta["overrides"] + list(args.overrides), meta["seed"], run


def _start_stage(cur, stage: str | None) -> int:
    names = [s.name for s in cur.stages]
    if stage is None:
        return 0
    if stage not in names:
        raise ConfigError(f"--stage {stage!r} is not a stage of curriculum {cur.name!r}: {', '.join(names)}.")
    return names.index(stage)


def curriculum_job(args, argv, evaluate=None) -> int:
    """Train a named curriculum (see marl_viv.training.curriculum)."""
    cur, algo, overrides, seed, run = _load_curriculum(args)
    cfgs = curriculum.stage_configs(cur, algo, split_rig_overrides(overrides)[0], seed)
    rigs = stage_rigs(cur, cfgs, args, run)
    start = _start_stage(cur, args.stage)
    if args.init is not None:
        check_checkpoint(Path(args.init), algo)
    cpu_threads(cfgs[0].train.device, cfgs[0].train.threads)
    check_device(cfgs[0].env.device, "env.device")
    if run is None:
        run = Path(args.run_dir) if args.run_dir else run_dir.default_name(cur.name, algo)
        run_dir.create(run, cfgs[-1], extra={"argv": sys.argv[1:] if argv is None else argv,
                                             "curriculum": cur.name, "algo": algo, "overrides": overrides,
                                             "seed": seed})
        run_dir.atomic_write_text(run / "curriculum.yaml", curriculum.source_path(args.curriculum).read_text())
        for i, c in enumerate(cfgs):
            run_dir.atomic_write_text(run / f"stage-{i + 1}-{cur.stages[i].name}.yaml", to_yaml(c))
            if rigs[i] is not None:
                run_dir.atomic_write_text(run / f"stage-{i + 1}-{cur.stages[i].name}.rig.yaml", to_yaml(rigs[i][0]))
    print(f"run directory: {run}\ncurriculum {cur.name}: " + "; ".join(
        f"{s.name} ({s.advance.describe()}{', on the rig ' + s.rig if s.rig else ''})" for s in cur.stages),
        flush=True)
    stop = StopFlag()
    try:
        summary = run_curriculum(cur, cfgs, run, args.resume is not None, stop, init=args.init, start_stage=start,
                                 rigs=rigs)
    finally:
        stop.restore()
    summary.update({"algo": algo, "kind": "curriculum"})
    if rigs[-1] is not None:         # the policy was last trained on a rig: it is evaluated there, not here
        summary["eval"] = RIG_EVAL
    no_eval = args.no_eval or rigs[-1] is not None
    return finish(run, summary, stop, None if no_eval else evaluate, code=summary["exit_code"])


def one_stage(cfg: Cfg, config: str, rig: RigCfg | None, rig_name: str) -> curriculum.Curriculum:
    """A plain or rig run as the one-stage curriculum it is: one stage of the run's own config whose advance rule
    is the run's budget (``train.iterations``; ``train.episodes`` for sb3_ppo), on the rig if one is given."""
    total = cfg.train.episodes if checkpoint_suffix(cfg.train.algo) == ".zip" else cfg.train.iterations
    stage = curriculum.Stage("train", {}, curriculum.AdvanceRule(budget=total),
                             rig=None if rig is None else rig_name, keep_better=rig is not None)
    return curriculum.Curriculum(f"{Path(config).stem} (one stage)", "", config, cfg.train.algo, {}, [stage])


def plain_job(args, argv, evaluate=None) -> int:
    """One run of a config on the surrogate (or, with --rig, on a rig): a one-stage curriculum (:func:`one_stage`)."""
    cfg, run, resume = resolve(args)
    rig = resolve_rig(args, cfg, run)
    if args.init is not None:
        check_checkpoint(Path(args.init), cfg.train.algo)
    cpu_threads(cfg.train.device, cfg.train.threads)
    check_device(cfg.env.device, "env.device")
    if not resume:
        run_dir.create(run, cfg, extra={"argv": sys.argv[1:] if argv is None else argv, "config": args.config,
                                        "rig": args.rig})
        if rig is not None:
            run_dir.atomic_write_text(run / "rig.yaml", to_yaml(rig))
    print(f"run directory: {run}", flush=True)
    cur = one_stage(cfg, str(args.config), rig, str(args.rig) if not resume else "rig.yaml")
    rigs = [None if rig is None else (rig, effective_plant_cfg(cfg, rig))]
    stop = StopFlag()
    try:
        summary = run_curriculum(cur, [cfg], run, resume, stop, init=args.init, rigs=rigs)
    finally:
        stop.restore()
    for key in ("curriculum", "final_stage"):
        summary.pop(key)
    summary.update({"kind": "plain" if rig is None else "rig", "algo": cfg.train.algo, "config": str(args.config)})
    if rig is not None:
        summary.update(interrupted=stop.signum is not None, eval=RIG_EVAL)
        run_dir.write_summary(run, summary)
        return summary["exit_code"]
    return finish(run, summary, stop, None if args.no_eval else evaluate, code=summary["exit_code"])


__all__ = ["plain_job", "curriculum_job", "one_stage", "resolve", "resolve_rig", "check_checkpoint", "finish"]
