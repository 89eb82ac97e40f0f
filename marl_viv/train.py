"""``python -m marl_viv.train``: train a controller on the embedded surrogate.

Examples::

    python -m marl_viv.train --config fully_actuated --algo ppo
    python -m marl_viv.train --config fully_actuated --algo sb3_ppo train.episodes=200
    python -m marl_viv.train --config underactuated_inline_asym --algo ppo reward.w_u=0.3 train.iterations=300
    python -m marl_viv.train --resume runs/fully_actuated-ppo-20261213-081500

The run directory holds config.yaml, version.txt, TensorBoard events, checkpoints/ckpt-<n>, summary.json and,
after training, eval.json and the deployment figures (python -m marl_viv.evaluate). Ctrl-C (or SIGTERM) finishes the
current iteration, writes a checkpoint and exits 130; --resume continues with the same iteration counter, optimiser
and normaliser state.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

from marl_viv.cli import check_device, cpu_threads, run_cli
from marl_viv.config import ALGO_PRESETS, Cfg, field_docs, iter_fields, load_config
from marl_viv.errors import ConfigError
from marl_viv.progress import StageProgress, set_quiet


def config_help() -> str:
    """Every config key with its default and docstring (for --help), then the rig keys."""
    from marl_viv.config import RigCfg

    lines = []
    for title, cls, prefix in (("config keys (override any with KEY=VALUE):", Cfg, ""),
                               ("rig keys (rigs/<rig>.yaml; with --rig, override with rig.KEY=VALUE):", RigCfg,
                                "rig.")):
        lines.append(title)
        for key, f, owner in iter_fields(cls):
            doc = field_docs(owner).get(f.name, "")
            default = f.default_factory() if callable(getattr(f, "default_factory", None)) and \
                f.default_factory is not __import__("dataclasses").MISSING else f.default
            lines.append(f"  {prefix}{key} = {default!r}\n      {doc}")
    return "\n".join(lines)


def parse(argv):
    ap = argparse.ArgumentParser(prog="python -m marl_viv.train", description=__doc__.split("\n\n")[0],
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
    ap.add_argument("--device", default=None, help="torch device of learner and plant: cpu, cuda or cuda:N "
                                                    "(the same as train.device=... env.device=...; default cpu)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar or lines, no build messages: only the run "
                                                           "directory, one summary line per stage and the evaluation")
    ap.add_argument("overrides", nargs="*", help="KEY=VALUE config overrides")
    args = ap.parse_intermixed_args(argv)   # KEY=VALUE overrides may come before or after the flags
    set_quiet(args.quiet)
    if args.device is not None:
        args.overrides += [f"train.device={args.device}", f"env.device={args.device}"]
    return args


def split_rig_overrides(overrides) -> tuple[list[str], list[str]]:
    """(config overrides, rig overrides without their 'rig.' prefix)."""
    cfg_o = [o for o in overrides if not o.startswith("rig.")]
    return cfg_o, [o[len("rig."):] for o in overrides if o.startswith("rig.")]


def resolve_rig(args, cfg: Cfg, run: Path | None):
    """The RigCfg of --rig (or of a resumed rig run), checked against the task config; None for the surrogate."""
    from marl_viv.config import load_rig_config

    _, rig_o = split_rig_overrides(args.overrides)
    if args.resume and run is not None and (run / "rig.yaml").exists():
        rig = load_rig_config(run / "rig.yaml", rig_o)
    elif args.rig == "surrogate":
        if rig_o:
            raise ConfigError(f"The override {'rig.' + rig_o[0]!r} sets a rig key, but --rig is 'surrogate'. Pass "
                              f"--rig NAME (a file in rigs/, e.g. emulator) or drop the override.")
        return None
    else:
        from marl_viv.config import RIG_DIR, resolve_config_path

        try:
            resolve_config_path(args.rig, RIG_DIR)
        except ConfigError as err:
            raise ConfigError(f"--rig {args.rig!r}: {err} Use 'surrogate' for the embedded model or 'emulator' "
                              f"for the device emulator.") from None
        try:
            rig = load_rig_config(args.rig, rig_o)
        except ConfigError as err:   # the overrides were given as rig.KEY: name them so
            msg = str(err)
            for a, b in (("config key '", "config key 'rig."), ("Config key '", "Config key 'rig."),
                         ("Did you mean '", "Did you mean 'rig."), ("override '", "override 'rig."),
                         ("or the '", "or the 'rig.")):
                msg = msg.replace(a, b)
            raise ConfigError(msg) from None
    if cfg.env.num_envs != 1:
        raise ConfigError(f"env.num_envs = {cfg.env.num_envs}, but a rig is one physical plant: training on --rig "
                          f"needs env.num_envs=1 (drop the override).")
    if cfg.env.reset_plant != "never":
        raise ConfigError(f"env.reset_plant = {cfg.env.reset_plant!r}, but a rig cannot be reset: use "
                          f"env.reset_plant=never with --rig.")
    if cfg.env.uncontrolled_fraction > 0:
        raise ConfigError(f"env.uncontrolled_fraction = {cfg.env.uncontrolled_fraction}, but a rig cannot be reset "
                          f"to its uncontrolled state between episodes: use env.uncontrolled_fraction=0 with --rig.")
    return rig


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
    return cfg, run or __import__("marl_viv.run_dir", fromlist=["x"]).default_name(args.config, algo), False


def hyperparameter_text(cfg: Cfg) -> str:
    """A markdown table of every config key, for TensorBoard's text tab (CleanRL style)."""
    from dataclasses import asdict

    rows = []

    def walk(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict):
                walk(v, f"{prefix}{k}.")
            else:
                rows.append(f"|{prefix}{k}|{v}|")
    walk(asdict(cfg))
    return "|key|value|\n|-|-|\n" + "\n".join(rows)


def check_checkpoint(path: Path, algo: str) -> None:
    """Refuse an --init file that is missing or is not a checkpoint of ``algo`` (before any file is written)."""
    import zipfile

    import torch

    kind = "an SB3 model (.zip)" if algo == "sb3_ppo" else "a marl_viv rsl-rl checkpoint (.pt)"
    if not path.is_file():
        raise ConfigError(f"--init {str(path)!r}: no such checkpoint file. Give {kind} from a run's checkpoints/.")
    try:
        if algo == "sb3_ppo":
            ok = zipfile.is_zipfile(path)
        else:
            ok = "algs" in torch.load(path, weights_only=False, map_location="cpu")
    except Exception:  # any unreadable file is the same user mistake
        ok = False
    if not ok:
        raise ConfigError(f"--init {str(path)!r} is not {kind}, which --algo {algo} needs. Pass a file from the "
                          f"checkpoints/ folder of a run trained with the same algorithm.")


def _is_curriculum_run(run: Path) -> bool:
    meta = run / "run.json"
    return meta.exists() and bool(json.loads(meta.read_text()).get("curriculum"))


class StopFlag:
    """SIGINT/SIGTERM set a flag; the trainer stops after the current iteration. A second signal exits at once."""

    def __init__(self):
        self.signum = None
        self.on_signal = None      # the rig: end the episode at the next tick and DISARM
        self._old = {s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)}

    def _handle(self, signum, frame):
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum
        if self.on_signal is not None:
            self.on_signal()
        print("\nstopping after this iteration (signal again to abort without a checkpoint)", file=sys.stderr)

    def restore(self):
        for s, h in self._old.items():
            signal.signal(s, h)


def status(it: int, total: int, tr, t0: float, done0: int) -> str:
    log = tr.last_log
    elapsed = time.time() - t0
    eta = elapsed / max(it - done0, 1) * (total - it)
    return (f"[{it}/{total}] episodes {tr.episodes}  reward {log.get('VIV/reward', float('nan')):8.2f}  "
            f"Delta_u {100 * log.get('VIV/delta_upstream', float('nan')):6.1f}%  "
            f"Delta_d {100 * log.get('VIV/delta_downstream', float('nan')):6.1f}%  "
            f"{log.get('steps_per_s', tr.env_steps / max(elapsed, 1e-9)):8.0f} steps/s  ETA {eta:5.0f}s")


def train_rsl(cfg: Cfg, run: Path, resume: bool, stop: StopFlag) -> dict:
    from marl_viv.algo.rsl_trainer import RslTrainer
    from marl_viv.run_dir import checkpoints, latest_checkpoint

    tr = RslTrainer(cfg, run)
    if resume:
        loaded = tr.load(latest_checkpoint(run, ".pt"))
        tr.restore_counters(loaded)
    else:
        from torch.utils.tensorboard import SummaryWriter

        tr.writer = SummaryWriter(str(run))
        tr.writer.add_text("hyperparameters", hyperparameter_text(cfg))
    t0, start = time.time(), tr.iteration
    total = cfg.train.iterations
    bar = StageProgress("training", total, start, "it")
    while tr.iteration < total and stop.signum is None:
        tr.progress = tr.iteration / total
        tr.iterate()
        bar.update(tr.iteration, tr.last_log, status(tr.iteration, total, tr, t0, start))
        if tr.iteration % cfg.train.save_interval == 0 or tr.iteration == total or stop.signum is not None:
            tr.save(run / "checkpoints" / f"ckpt-{tr.iteration}.pt")
    if not checkpoints(run, ".pt"):
        tr.save(run / "checkpoints" / f"ckpt-{tr.iteration}.pt")
    bar.close(tr.last_log, f"{tr.env_steps:,} env-steps")
    tr.close()
    return {"iterations": tr.iteration, "episodes": tr.episodes, "env_steps": tr.env_steps,
            "wall_s": round(time.time() - t0, 2), "last_log": tr.last_log}


def train_sb3(cfg: Cfg, run: Path, resume: bool, stop: StopFlag) -> dict:
    from marl_viv.algo.sb3_trainer import SB3Trainer
    from marl_viv.run_dir import latest_checkpoint

    tr = SB3Trainer(cfg, run)
    if resume:
        ckpt = latest_checkpoint(run, ".zip")
        tr.load(ckpt)
        tr.episodes = int(ckpt.stem.split("-")[1].split(".")[0])
    else:
        from torch.utils.tensorboard import SummaryWriter

        with SummaryWriter(str(run)) as w:
            w.add_text("hyperparameters", hyperparameter_text(cfg))
    t0, start = time.time(), tr.episodes
    total = cfg.train.episodes
    bar = StageProgress("training", total, start, "episode")

    def on_episode(t):
        bar.update(t.episodes, t.last_log, status(t.episodes, total, t, t0, start))
        if t.episodes % cfg.train.save_interval == 0 or t.episodes >= total or stop.signum is not None:
            t.stop_requested = t.stop_requested or stop.signum is not None
            t.save(run / "checkpoints" / f"ckpt-{t.episodes}.zip")
    tr.on_episode = on_episode
    if tr.episodes < total:
        tr.learn(total - tr.episodes)
    tr.save(run / "checkpoints" / f"ckpt-{tr.episodes}.zip")
    bar.close(tr.last_log, f"{tr.env_steps:,} env-steps")
    return {"episodes": tr.episodes, "env_steps": tr.env_steps, "wall_s": round(time.time() - t0, 2),
            "last_log": tr.last_log}


def finish(run: Path, summary: dict, stop: "StopFlag", no_eval: bool) -> int:
    """Deploy the final policy (unless interrupted or --no-eval), write summary.json, return the exit code."""
    from marl_viv import run_dir

    summary["interrupted"] = stop.signum is not None
    if stop.signum is None and not no_eval:
        from marl_viv.evaluate import evaluate_run

        summary["eval"] = evaluate_run(run)
        print("evaluation: " + json.dumps({k: summary["eval"][k] for k in ("delta_u", "delta_d",
                                                                        "dominant_freq_hz", "phase_deg")}))
    run_dir.write_summary(run, summary)
    return 130 if stop.signum is not None else 0


def main_curriculum(args, argv) -> int:
    """Train a named curriculum (see marl_viv.curriculum)."""
    from torch.utils.tensorboard import SummaryWriter

    from marl_viv import curriculum, curriculum_run, run_dir

    if args.rig != "surrogate":
        raise ConfigError(f"--rig {args.rig!r} with --curriculum: curricula run on the surrogate only in this "
                          f"version. Train the stages on the surrogate, then warm-start a rig run from the last "
                          f"stage's checkpoint.")
    resume = args.resume is not None
    if resume:
        run = Path(args.resume)
        meta_path = run / "run.json"
        meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
        if not meta.get("curriculum"):
            raise ConfigError(f"--resume {str(run)!r}: not a curriculum run (run.json names no curriculum).")
        cur = curriculum.load(str(run / "curriculum.yaml"), display_name=meta["curriculum"])
        algo, overrides, seed = meta["algo"], meta["overrides"] + list(args.overrides), meta["seed"]
    else:
        cur = curriculum.load(args.curriculum)
        algo, overrides, seed = args.algo or cur.algo, list(args.overrides), args.seed
    cfgs = curriculum.stage_configs(cur, algo, overrides, seed)
    names = [s.name for s in cur.stages]
    start = 0
    if args.stage is not None:
        if args.stage not in names:
            raise ConfigError(f"--stage {args.stage!r} is not a stage of curriculum {cur.name!r}: {', '.join(names)}.")
        start = names.index(args.stage)
    if args.init is not None:
        check_checkpoint(Path(args.init), algo)
    cpu_threads(cfgs[0].train.device, cfgs[0].train.threads)
    check_device(cfgs[0].env.device, "env.device")
    if not resume:
        run = Path(args.run_dir) if args.run_dir else run_dir.default_name(cur.name, algo)
        run_dir.create(run, cfgs[-1], extra={"argv": sys.argv[1:] if argv is None else argv,
                                             "curriculum": cur.name, "algo": algo, "overrides": overrides,
                                             "seed": seed})
        run_dir.atomic_write_text(run / "curriculum.yaml", curriculum.source_path(args.curriculum).read_text())
        for i, c in enumerate(cfgs):
            run_dir.atomic_write_text(run / f"stage-{i + 1}-{names[i]}.yaml", __import__("marl_viv.config",
                                      fromlist=["x"]).to_yaml(c))
    print(f"run directory: {run}\ncurriculum {cur.name}: " + "; ".join(
        f"{s.name} ({s.advance.describe()})" for s in cur.stages), flush=True)
    stop = StopFlag()
    try:
        if algo == "sb3_ppo":
            summary = curriculum_run.run_sb3(cur, cfgs, run, resume, stop, init=args.init, start_stage=start)
        else:
            writer = SummaryWriter(str(run))
            if not resume:
                writer.add_text("hyperparameters", hyperparameter_text(cfgs[0]))
                writer.add_text("curriculum", "\n".join(f"{i + 1}. {s.name}: {s.overrides} -> {s.advance.describe()}"
                                                         for i, s in enumerate(cur.stages)))
            summary = curriculum_run.run_rsl(cur, cfgs, run, resume, stop, writer, init=args.init,
                                             start_stage=start)
            writer.close()
    finally:
        stop.restore()
    summary.pop("trainer", None)
    summary.update({"algo": algo})
    return finish(run, summary, stop, args.no_eval)


def main(argv: list[str] | None = None) -> int:
    from marl_viv import run_dir

    args = parse(argv)
    if args.curriculum or args.stage or (args.resume and _is_curriculum_run(Path(args.resume))):
        return main_curriculum(args, argv)
    cfg, run, resume = resolve(args)
    rig = resolve_rig(args, cfg, run)
    cpu_threads(cfg.train.device, cfg.train.threads)
    check_device(cfg.env.device, "env.device")
    if not resume:
        run_dir.create(run, cfg, extra={"argv": sys.argv[1:] if argv is None else argv, "config": args.config,
                                        "rig": args.rig})
        if rig is not None:
            run_dir.atomic_write_text(run / "rig.yaml", __import__("marl_viv.config", fromlist=["x"]).to_yaml(rig))
    print(f"run directory: {run}", flush=True)
    stop = StopFlag()
    if rig is not None:
        from marl_viv.rig.train_rig import train_rig

        try:
            summary, code = train_rig(cfg, rig, run, resume, stop, status=status)
        finally:
            stop.restore()
        summary.update({"algo": cfg.train.algo, "config": str(args.config), "interrupted": stop.signum is not None,
                        "eval": "skipped: a rig run is evaluated on the rig (deploy the checkpoint), not on the "
                                "surrogate"})
        run_dir.write_summary(run, summary)
        return code
    try:
        fn = train_sb3 if cfg.train.algo == "sb3_ppo" else train_rsl
        summary = fn(cfg, run, resume, stop)
    finally:
        stop.restore()
    summary.update({"algo": cfg.train.algo, "config": str(args.config)})
    return finish(run, summary, stop, args.no_eval)


if __name__ == "__main__":
    run_cli(main)
