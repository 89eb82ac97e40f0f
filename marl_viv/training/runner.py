"""The one training loop: a :class:`Runner` drives any :class:`Trainer` through a :class:`Plan`.

Plain training, curriculum stages, rig runs, the benchmarks and the comparison all run this loop; what differs
between them is the plan (how far to go, what the progress bar says, what a checkpoint records) and the hooks of
the trainer (a rig checkpoints inside its hold after every update). The trainers are thin: ``RslTrainer``
(ppo, mappo, ippo on rsl-rl) and ``SB3Trainer`` (sb3_ppo) implement the same small protocol, one PPO update per
:meth:`Trainer.iterate`. The loop is ours because rsl-rl's ``OnPolicyRunner`` holds one algorithm (ippo needs one
per cylinder) and SB3's ``learn`` runs to a step budget: neither stops cleanly between updates on a signal, hands
over to a curriculum stage or checkpoints inside a rig's hold.

Counting: ``iteration`` = PPO updates, ``episodes`` = finished episodes summed over envs, ``env_steps`` = env steps
summed over envs. The budget unit is the update for the rsl-rl trainers (``train.iterations``) and the episode for
sb3_ppo (``train.episodes``, the paper's protocol of one update per 256-step episode).
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path
from typing import Callable, Protocol

from marl_viv import run_dir
from marl_viv.cli import NoStop
from marl_viv.config import load_config
from marl_viv.errors import ConfigError
from marl_viv.progress import StageProgress


class Trainer(Protocol):
    """What the Runner needs of a trainer (see marl_viv.algo.rsl_trainer and marl_viv.algo.sb3_trainer)."""

    cfg: object
    iteration: int            # PPO updates done
    episodes: int             # episodes finished, all envs
    env_steps: int            # env steps, all envs
    last_log: dict            # the last update's log: VIV/* episode means, Loss/*, Policy/*
    progress: float           # fraction of the run or stage done, set before each update (schedules read it)
    stage_index: int | None   # the curriculum stage (logged as Curriculum/stage), None outside a curriculum
    after_update: Callable | None   # called after each update, inside a rig's hold (its checkpoint)
    interrupted: Callable[[], bool]  # the Runner's stop flag, read by trainers that can end a rollout early
    suffix: str               # checkpoint file suffix: ".pt" or ".zip"
    unit: str                 # budget unit: "it" or "episode"

    @property
    def count(self) -> int:
        """Progress in the budget unit (iteration or episodes)."""

    def iterate(self) -> dict:
        """One rollout from every env and one PPO update; returns last_log."""

    def save(self, path: Path, extra: dict | None = None) -> None:
        """Write a checkpoint (``extra``: what a curriculum records about its stage)."""

    def load(self, path: Path, parts: tuple = ("actor", "critic", "optimizer")) -> dict:
        """Load the parts of a checkpoint; returns what restore_counters reads."""

    def restore_counters(self, loaded: dict) -> None:
        """Continue a checkpointed run: counters (and the env, where the checkpoint holds it)."""

    def take_counters(self, loaded: dict) -> None:
        """The counters of a loaded checkpoint, without the env's state (a warm start from a file)."""

    def warm_start(self, source: "Trainer", parts: tuple) -> None:
        """Take the parts of another trainer of the same algorithm, and its counters (a curriculum stage)."""

    def core_policy(self) -> Callable:
        """The deterministic policy as ``core -> actions (num_envs, num_actions)``."""

    def add_text(self, tag: str, text: str) -> None:
        """A TensorBoard text (hyperparameters, the curriculum)."""

    def close(self) -> None:
        """Flush and close the log writers."""


def make_trainer(cfg, run: Path | None = None, core=None) -> Trainer:
    """The trainer of ``cfg.train.algo`` (the only place that branches on the algorithm to build one)."""
    if cfg.train.algo == "sb3_ppo":
        from marl_viv.algo.sb3_trainer import SB3Trainer     # lazy: SB3 loads only for an sb3_ppo run

        return SB3Trainer(cfg, run, core=core)
    from marl_viv.algo.rsl_trainer import RslTrainer        # lazy: rsl-rl and tensordict (~3 s) only when one is made

    return RslTrainer(cfg, run, core=core)


def checkpoint_suffix(algo: str) -> str:
    """".zip" for sb3_ppo, ".pt" for the rsl-rl trainers."""
    return ".zip" if algo == "sb3_ppo" else ".pt"


def hyperparameter_text(cfg) -> str:
    """A markdown table of every config key, for TensorBoard's text tab (CleanRL style)."""
    rows = []

    def walk(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict):
                walk(v, f"{prefix}{k}.")
            else:
                rows.append(f"|{prefix}{k}|{v}|")
    walk(asdict(cfg))
    return "|key|value|\n|-|-|\n" + "\n".join(rows)


def _pct(log: dict, key: str) -> str:
    return f"{100 * log.get(key, float('nan')):6.1f}%"


class Plan:
    """How far one Runner.train call goes, and what it reports. This base class is a budget in the trainer's unit.

    Args:
        total: the budget (iterations for the rsl-rl trainers, episodes for sb3_ppo).
        label: the progress bar's name; check: optional ``trainer -> bool``, called after every update, True ends
            the plan early (a benchmark's target reached).
    """

    def __init__(self, total: int, label: str = "training", check: Callable | None = None,
                 reason: str = "target reached"):
        self.total, self.label, self.check, self.check_reason = int(total), label, check, reason
        self.start, self.t0 = None, time.time()
        self.reason = ""

    def begin(self, tr: Trainer) -> None:
        """Called once before the first update (``tr`` may be a resumed trainer)."""
        self.start, self.t0 = self.position(tr), time.time()

    def finished(self, tr: Trainer) -> bool:
        """True when the budget is spent (checked before each update)."""
        return tr.count >= self.total

    def progress(self, tr: Trainer) -> float:
        """Fraction done, for the trainer's schedules."""
        return tr.count / max(self.total, 1)

    def position(self, tr: Trainer) -> int:
        """The progress bar's position."""
        return tr.count

    def after(self, tr: Trainer, new_episodes: int) -> bool:
        """After each update; True when the plan is complete."""
        if self.check is not None and self.check(tr):
            self.reason = self.check_reason
            return True
        return self.finished(tr)

    def info(self) -> dict:
        """What a checkpoint records of the plan."""
        return {}

    def summary(self, tr: Trainer) -> str:
        """What the plan's closing line adds."""
        return f"{tr.env_steps:,} env-steps"

    def status(self, tr: Trainer) -> str:
        """One plain progress line."""
        log, pos = tr.last_log, self.position(tr)
        elapsed = time.time() - self.t0
        eta = elapsed / max(pos - self.start, 1) * (self.total - pos)
        return (f"[{pos}/{self.total}] episodes {tr.episodes}  reward {log.get('VIV/reward', float('nan')):8.2f}  "
                f"Delta_u {_pct(log, 'VIV/delta_upstream')}  Delta_d {_pct(log, 'VIV/delta_downstream')}  "
                f"{log.get('steps_per_s', tr.env_steps / max(elapsed, 1e-9)):8.0f} steps/s  ETA {eta:5.0f}s")


class Runner:
    """Drive a trainer: updates until the plan is complete or a signal arrives, progress, checkpoints.

    Args:
        trainer: a :class:`Trainer`; run: the run directory (None: no checkpoints).
        stop: a :class:`StopFlag` (or anything with ``signum``); save_interval: checkpoint every this many units
            (None: the Runner writes none, as on a rig, whose trainer checkpoints in ``after_update``).
        progress: "bar" (a progress bar per plan, or plain lines off a terminal: marl_viv.progress), "echo" (every
            status line: a rig run) or "none" (library use that prints its own output, e.g. a JSON benchmark).
    """

    def __init__(self, trainer: Trainer, run: Path | None = None, stop=None, save_interval: int | None = None,
                 progress: str = "bar"):
        self.trainer, self.run, self.stop = trainer, run, stop or NoStop()
        self.save_interval, self.mode = save_interval, progress
        self.saved_at = None
        trainer.interrupted = self.stopped

    def stopped(self) -> bool:
        """A signal asked to stop."""
        return self.stop.signum is not None

    def save(self, plan: Plan, stage_end: bool = False) -> None:
        """Checkpoint ``RUN/checkpoints/ckpt-<count><suffix>`` with the plan's info; ``train.keep_checkpoints``
        retention, which never removes a plan's (a stage's) last checkpoint."""
        tr = self.trainer
        run_dir.store_checkpoint(tr, self.run, plan.info(), tr.cfg.train.keep_checkpoints, protect=stage_end)
        self.saved_at = tr.count

    def _due(self, before: int, complete: bool) -> bool:
        if self.save_interval is None or self.run is None:
            return False
        si, now = self.save_interval, self.trainer.count
        return complete or self.stopped() or now // si > before // si

    def train(self, plan: Plan) -> bool:
        """Run ``plan``; returns True when it completed (False: stopped by a signal, or it had nothing to do)."""
        tr = self.trainer
        plan.begin(tr)
        bar = StageProgress(plan.label, plan.total, plan.position(tr), tr.unit) if self.mode == "bar" else None
        complete = False
        while not plan.finished(tr) and not self.stopped():
            tr.progress = plan.progress(tr)
            before, ep0 = tr.count, tr.episodes
            tr.iterate()
            complete = plan.after(tr, tr.episodes - ep0)
            line = plan.status(tr)
            if bar is not None:
                bar.update(plan.position(tr), tr.last_log, line)
            elif self.mode == "echo":
                print(line, flush=True)
            if complete and bar is not None:
                bar.close(tr.last_log, plan.summary(tr))
                bar = None
            if self._due(before, complete):
                self.save(plan, stage_end=complete)
            if complete:
                break
        if bar is not None:
            bar.close(tr.last_log, plan.summary(tr))
        return complete

    def finish(self, plan: Plan) -> None:
        """The final checkpoint, if the last update has none yet."""
        if self.save_interval is not None and self.run is not None and self.saved_at != self.trainer.count:
            self.save(plan, stage_end=True)


def drive(trainer: Trainer, plan: Plan, run: Path | None = None, stop=None, save_interval: int | None = None,
          progress: str = "bar", final_checkpoint: bool = False) -> bool:
    """Train ``trainer`` through ``plan`` in the one loop: the only place a :class:`Runner` is made (every run kind,
    bench, comparison and rig stage comes through here). ``final_checkpoint``: after the loop, checkpoint the last
    update if the loop wrote none (a plain run's end). Returns True when the plan completed."""
    runner = Runner(trainer, run, stop, save_interval=save_interval, progress=progress)
    done = runner.train(plan)
    if final_checkpoint:
        runner.finish(plan)
    return done


def load_run(run: Path) -> tuple:
    """(cfg, trainer with the newest checkpoint loaded) of a run directory."""
    import copy

    if not (run / "config.yaml").exists():
        raise ConfigError(f"{str(run)!r} is not a run directory (no config.yaml). Pass the directory that "
                          f"python -m marl_viv.train created (see its --run-dir).")
    cfg = load_config(files=[run / "config.yaml"])
    small = copy.deepcopy(cfg)
    small.env.num_envs = 1
    # one env at 10 Hz: the deployment runs on the CPU, wherever the run trained (a GPU run evaluates anywhere)
    small.env.device = small.train.device = "cpu"
    tr = make_trainer(small)
    tr.load(run_dir.latest_checkpoint(run, tr.suffix), parts=("actor",))
    return cfg, tr


__all__ = ["Trainer", "Runner", "Plan", "drive", "make_trainer", "hyperparameter_text",
           "checkpoint_suffix", "load_run"]
