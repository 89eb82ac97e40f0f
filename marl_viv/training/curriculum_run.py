"""Running a curriculum: stages in order, warm starts, checkpoints that know their stage, one TensorBoard timeline.

Every checkpoint records (in a .pt's ``infos``, or an SB3 zip's JSON sidecar) the curriculum name, stage index and
name, the stage's rule state (episodes in the stage, streak, completion reason) and the stage ends so far, so
``--resume`` continues in the right stage at the right episode. Iterations, episodes and env-steps count on across
stages (TensorBoard x = the global iteration, ``Curriculum/stage`` = the stage index). Each stage is one
:meth:`marl_viv.training.runner.Runner.train` call with a :class:`StagePlan`, for every algorithm.
"""

from __future__ import annotations

import copy
import json
import time
from pathlib import Path

import torch

from marl_viv.classical.laws import imitate_into
from marl_viv.cli import NoStop
from marl_viv.envs.rollout import validate, validate_robust
from marl_viv.run_dir import checkpoints, start_snapshot, store_checkpoint, store_start
from marl_viv.training.curriculum import Curriculum, RuleState
from marl_viv.training.rig_session import unverified
from marl_viv.training.rig_stage import train_rig_stage
from marl_viv.training.runner import Plan, checkpoint_suffix, drive, hyperparameter_text, make_trainer

ALL_PARTS = ("actor", "critic", "optimizer")


class StagePlan(Plan):
    """One curriculum stage: its advance rule decides when it is complete; checkpoints record the rule's state.

    Args:
        cur: the curriculum; si: the stage index; rule: its :class:`RuleState`; num_envs: envs per batch;
        stage_ends: the list of finished stages (appended to when this one completes).
    """

    def __init__(self, cur: Curriculum, si: int, rule: RuleState, num_envs: int, stage_ends: list, tag: str = ""):
        stage = cur.stages[si]
        adv = stage.advance
        budget = adv.budget or (adv.episodes if adv.metric is None else adv.max_episodes)
        one = len(cur.stages) == 1 and not tag         # a plain or rig run: one stage, labelled as a run
        super().__init__(budget, label="training" if one else f"stage {si + 1}/{len(cur.stages)} {stage.name}{tag}")
        self.cur, self.si, self.rule, self.num_envs, self.stage_ends = cur, si, rule, num_envs, stage_ends
        self.by_budget, self.one = adv.budget is not None, one

    def begin(self, tr) -> None:
        """Before the first update: a budget rule's stage starts at the trainer's count (kept on resume)."""
        if self.rule.start is None:
            self.rule.start = tr.count
        super().begin(tr)

    def finished(self, tr) -> bool:
        """The stage is complete once its rule has a reason (a budget rule: or its budget is spent, e.g. a run
        resumed with the budget it already reached)."""
        return bool(self.rule.reason) or (self.by_budget and self.rule.done_units(tr.count) >= self.total)

    def progress(self, tr) -> float:
        """Fraction of the stage's budget done (episodes per env, or the trainer's units)."""
        if self.by_budget:
            return self.rule.done_units(tr.count) / self.total
        return self.rule.episodes / (self.total * self.num_envs)

    def position(self, tr) -> int:
        """Episodes per env done in the stage (a budget rule: its units)."""
        if self.by_budget:
            return self.rule.done_units(tr.count)
        return int(self.rule.episodes / self.num_envs)

    def after(self, tr, new_episodes: int) -> bool:
        """Count the new episodes into the rule; record the stage's end when it completes."""
        if not self._advance(self.rule, self.stage_ends, tr, new_episodes):
            return False
        tr.add_text("curriculum/stage_end", f"{self.cur.stages[self.si].name}: {self.rule.reason} at iteration "
                                            f"{tr.iteration}")
        return True

    def _advance(self, rule: RuleState, stage_ends: list, tr, new_episodes: int) -> bool:
        if not rule.update(new_episodes, tr.last_log, tr.count):
            return False
        stage = self.cur.stages[self.si]
        stage_ends.append({"stage": stage.name, "index": self.si, "iteration": tr.iteration, "episodes": tr.episodes,
                           "episodes_per_env": rule.episodes / self.num_envs, "env_steps": tr.env_steps,
                           "rule": stage.advance.describe(), "reason": rule.reason})
        return True

    def info_after(self, tr, new_episodes: int) -> dict:
        """The :meth:`info` that :meth:`after` will leave once it counts ``new_episodes`` (a rig checkpoints inside
        the update's hold, before the Runner calls after); changes nothing."""
        rule, ends = RuleState(self.rule.rule, self.num_envs, self.rule.as_dict()), list(self.stage_ends)
        self._advance(rule, ends, tr, new_episodes)
        return self._info(rule, ends)

    def _info(self, rule: RuleState, stage_ends: list) -> dict:
        stage = self.cur.stages[self.si]
        return {"curriculum": {"name": self.cur.name, "stage_index": self.si, "stage_name": stage.name,
                               "rule_state": rule.as_dict(), "stage_ends": list(stage_ends)}}

    def info(self) -> dict:
        """The curriculum state a checkpoint records."""
        return self._info(self.rule, self.stage_ends)

    def summary(self, tr) -> str:
        """The stage's closing line."""
        if self.one:
            return super().summary(tr)
        return f"{self.rule.reason or 'stopped'}; {tr.env_steps:,} env-steps so far"

    def status(self, tr) -> str:
        """One plain progress line of the stage (of a one-stage run: the run's ``[count/budget]`` line)."""
        if self.one:
            return super().status(tr)
        log = tr.last_log
        counter = "it" if tr.unit == "it" else "episode"
        return (f"[{self.cur.stages[self.si].name} {self.si + 1}/{len(self.cur.stages)}] {counter} {tr.count}  "
                f"episodes/env {self.rule.episodes / self.num_envs:6.1f}  "
                f"reward {log.get('VIV/reward', float('nan')):8.2f}  "
                f"Delta_u {100 * log.get('VIV/delta_upstream', float('nan')):6.1f}%  "
                f"Delta_d {100 * log.get('VIV/delta_downstream', float('nan')):6.1f}%  "
                f"{log.get('steps_per_s', tr.env_steps / max(time.time() - self.t0, 1e-9)):7.0f} steps/s  "
                f"{time.time() - self.t0:5.0f}s")


def checkpoint_info(path: Path) -> dict:
    """The ``infos`` a checkpoint was saved with (a .pt's own, an SB3 zip's JSON sidecar)."""
    if path.suffix == ".pt":
        return torch.load(path, weights_only=False, map_location="cpu").get("infos", {})
    side = path.with_suffix(".json")
    return json.loads(side.read_text()) if side.exists() else {}


def resume_point(run: Path, suffix: str, cur: Curriculum | None = None) -> tuple:
    """(stage index to run, rule state dict or None, checkpoint path or None, stage ends) of a run.

    A finished last stage with a budget rule is reopened (its end record dropped): ``--resume RUN
    train.iterations=N`` continues a finished plain run to the new budget. A checkpoint without a curriculum
    record (a plain run's, before plain runs were one-stage curricula) resumes inside stage 0 from count 0."""
    bad = unverified(run)              # a rig stage's checkpoint whose file no longer matches its manifest entry
    ckpts = [c for c in checkpoints(run, suffix) if c.name not in bad]
    if not ckpts:
        return 0, None, None, []
    info = checkpoint_info(ckpts[-1]).get("curriculum")
    if info is None:
        return 0, {"start": 0}, ckpts[-1], []
    si, state, ends = info["stage_index"], dict(info["rule_state"]), list(info["stage_ends"])
    last_budget = cur is not None and si == len(cur.stages) - 1 and cur.stages[si].advance.budget is not None
    if state.get("reason") and last_budget:
        state["reason"] = None
        return si, state, ckpts[-1], [e for e in ends if e.get("index") != si]
    if state.get("reason"):           # that stage had finished: go on with the next one
        return si + 1, None, ckpts[-1], ends
    return si, state, ckpts[-1], ends


def _stage_trainer(cur, si, cfg, run, prev, ckpt, same_stage: bool):
    """The trainer of stage ``si``, warm-started from the previous stage's trainer or from a checkpoint."""
    tr = make_trainer(cfg, run)
    _start(tr, cur, si, prev, ckpt, same_stage)
    return tr


def _texts(tr, cur: Curriculum, cfg) -> None:
    """TensorBoard's texts of a new run: every config key, and the stages of a curriculum of more than one."""
    tr.add_text("hyperparameters", hyperparameter_text(cfg))
    if len(cur.stages) > 1:
        tr.add_text("curriculum", "\n".join(f"{i + 1}. {s.name}: {s.overrides} -> {s.advance.describe()}"
                                            for i, s in enumerate(cur.stages)))


def _start(tr, cur, si, prev, ckpt, same_stage: bool) -> None:
    """Warm-start stage ``si``'s trainer from the previous stage's trainer, or load a checkpoint (all of it and
    its counters when resuming inside the stage)."""
    tr.stage_index = si
    if prev is not None:
        tr.warm_start(prev, cur.stages[si].carry)
    elif ckpt is not None:
        loaded = tr.load(ckpt, parts=ALL_PARTS if same_stage else cur.stages[si].carry)
        if same_stage:
            tr.restore_counters(loaded)          # resume inside the stage: the env continues exactly
        else:
            tr.take_counters(loaded)
    else:                                        # a fresh first stage: from a classical law, if asked
        imitate_into(tr, tr.cfg)


CANDIDATE_SEED_STEP = 1000


def judge(stage, cfg, act, board: Path, step: int, what: str) -> dict:
    """Validate a policy (``act``: core -> actions) as the stage's ``select`` asks: the score from 8 developed
    starts (:func:`validate`), and with ``select: robust`` the worst and mean over the robustness set R; the scalars
    go to TensorBoard in ``board`` at ``step`` (``Validation/*``) and a line is printed. Returns the validation
    (``key``: the figure the stage selects by)."""
    from torch.utils.tensorboard import SummaryWriter

    val = validate(cfg, act, cfg.train.eval_steps)
    scalars = {"Validation/score": val["score"]}
    robust = ""
    if stage.select == "robust":
        rob = validate_robust(cfg, act, cfg.train.eval_steps)
        val.update(robust_worst=rob["worst"], robust_mean=rob["mean"], robust_worst_condition=rob["worst_condition"])
        scalars.update({"Validation/robust_worst": rob["worst"], "Validation/robust_mean": rob["mean"]})
        robust = f"; over R worst {rob['worst']:.1f} ({rob['worst_condition']}), mean {rob['mean']:.1f}"
    with SummaryWriter(str(board)) as w:
        for tag, v in scalars.items():
            w.add_scalar(tag, v, step)
    print(f"{what}: validation score {val['score']:.1f} (Delta_u {100 * val['delta_u']:.1f} %, Delta_d "
          f"{100 * val['delta_d']:.1f} %, {len(val['scores'])} starts){robust}", flush=True)
    val["key"] = val["robust_mean"] if stage.select == "robust" else val["score"]
    return val


def _population_stage(cur, si, cfg, run, prev, ckpt, stop, stage_ends):
    """Train the stage's candidates one after another from the same start; keep the best by validation score.

    Returns:
        (the selected trainer, or None if a signal stopped the stage; env-steps of the candidates not selected).
    """
    stage = cur.stages[si]
    found = []
    for k in range(stage.population):
        ccfg = copy.deepcopy(cfg)
        ccfg.seed = int(cfg.seed) + CANDIDATE_SEED_STEP * k
        crun = run / "candidates" / f"stage-{si + 1}-{k}"
        (crun / "checkpoints").mkdir(parents=True, exist_ok=True)
        tr = _stage_trainer(cur, si, ccfg, crun, prev, ckpt, same_stage=False)
        steps0 = tr.env_steps
        ends: list = []
        plan = StagePlan(cur, si, RuleState(stage.advance, ccfg.env.num_envs), ccfg.env.num_envs, ends,
                         tag=f" candidate {k + 1}/{stage.population}")
        done = drive(tr, plan, crun, stop, save_interval=ccfg.train.save_interval)
        if not done:
            tr.close()
            return None, sum(f["steps"] for f in found) + tr.env_steps - steps0
        val = judge(stage, ccfg, tr.core_policy(), crun, tr.count,
                    f"stage {si + 1}/{len(cur.stages)} {stage.name} candidate {k + 1}/{stage.population} (seed "
                    f"{ccfg.seed})")
        found.append({"trainer": tr, "plan": plan, "ends": ends, "val": val, "seed": ccfg.seed,
                      "steps": tr.env_steps - steps0})
    best = max(found, key=lambda f: f["val"]["key"])
    for f in found:
        f["trainer"].close()
    unselected = sum(f["steps"] for f in found if f is not best)
    end = dict(best["ends"][-1], selected_seed=best["seed"], unselected_env_steps=unselected,
               selected_by=stage.select,
               candidates=[{"seed": f["seed"], **{k: v for k, v in f["val"].items() if k not in ("scores", "key")}}
                           for f in found])
    stage_ends.append(end)
    tr = best["trainer"]
    tr.run = run           # the next stages, and its checkpoint below, live in the run directory itself
    info = best["plan"].info()
    info["curriculum"]["stage_ends"] = list(stage_ends)
    store_checkpoint(tr, run, info, cfg.train.keep_checkpoints, protect=True)      # a stage end, validated best
    return tr, unselected


def _rig_stage(cur, si, cfg, run, prev, ckpt, rule_state, stop, stage_ends, rig, resumed: bool,
               first: bool) -> tuple:
    """Stage ``si`` on its rig (``rig``: (RigCfg, the PlantCfg its emulator runs)), warm-started from ``prev`` or
    ``ckpt`` (``rule_state``: resuming inside the stage). A warm-started stage with ``keep_better`` is judged (the
    no-harm rule); resumed inside the stage, it is judged when it kept its start.

    Returns:
        (trainer or None, the rig session's summary: its exit code and any error).
    """
    inside = rule_state is not None
    warm_started = start_snapshot(run, si, checkpoint_suffix(cfg.train.algo)).exists() if inside else \
        prev is not None or ckpt is not None

    def start(tr):
        _start(tr, cur, si, prev, ckpt, inside)
        if first:
            _texts(tr, cur, cfg)
    plan = StagePlan(cur, si, RuleState(cur.stages[si].advance, cfg.env.num_envs, rule_state), cfg.env.num_envs,
                     stage_ends)
    print(f"stage {si + 1}/{len(cur.stages)} {cur.stages[si].name}: on the rig {cur.stages[si].rig} "
          f"({rig[0].port})", flush=True)
    tr, summary, _ = train_rig_stage(cfg, rig[0], run, stop, plan, start, rig[1], resumed=resumed,
                                     judge=cur.stages[si].keep_better and warm_started)
    return tr, summary


def run_curriculum(cur: Curriculum, cfgs, run: Path, resume: bool, stop=None, init=None, start_stage: int = 0,
                   on_stage_start=None, rigs=None) -> dict:
    """Run the stages of ``cur`` (configs ``cfgs``, one per stage) with any algorithm; returns the summary.

    Args:
        resume: continue the run in ``run`` from its newest checkpoint; init: a checkpoint to warm-start the first
            stage from (with ``start_stage``); on_stage_start: ``(stage index, trainer)`` hook (tests); rigs: per
            stage, None (the surrogate) or (RigCfg, the PlantCfg of its emulator) for a ``rig:`` stage.
    """
    stop = stop or NoStop()
    suffix = checkpoint_suffix(cfgs[0].train.algo)
    si0, rule_state, ckpt, stage_ends = resume_point(run, suffix, cur) if resume else (start_stage, None, None, [])
    if not resume and init is not None:
        ckpt = Path(init)
    prev, t0, tr, out = None, time.time(), None, {"exit_code": 0}
    rigs = rigs or [None] * len(cur.stages)
    extra_steps = sum(e.get("unselected_env_steps", 0) for e in stage_ends)   # populations before a resume
    for si in range(si0, len(cur.stages)):
        stage, cfg = cur.stages[si], cfgs[si]
        start = None if prev is not None else ckpt
        if stage.population > 1:
            tr, spent = _population_stage(cur, si, cfg, run, prev, start, stop, stage_ends)
            extra_steps += spent
        elif rigs[si] is not None:
            tr, rig_out = _rig_stage(cur, si, cfg, run, prev, start, rule_state, stop, stage_ends, rigs[si],
                                     resumed=resume and si == si0, first=si == 0 and not resume)
            out.update({k: rig_out[k] for k in ("exit_code", "error", "rig", "rig_summary") if k in rig_out})
        else:
            tr = _surrogate_stage(cur, si, cfg, run, prev, start, rule_state, stop, stage_ends, on_stage_start,
                                  first=si == 0 and not resume)
        rule_state = None
        if prev is not None and (stage.population > 1 or rigs[si] is not None):
            prev.close()        # a surrogate stage closed it once warm-started, before it trained
        if tr is None or out["exit_code"] or stop.signum is not None:
            break        # stopped (a population stopped inside runs again on resume), or the rig was lost
        prev = tr
    tr = tr or prev
    out.update({"iterations": 0, "episodes": 0, "env_steps": extra_steps, "wall_s": round(time.time() - t0, 2),
                "stage_ends": stage_ends, "last_log": {}, "curriculum": cur.name, "final_stage": cur.stages[-1].name})
    if tr is not None:
        tr.close()
        # env_steps: everything simulated, the candidates that were not selected included (the budget)
        out.update(iterations=tr.iteration, episodes=tr.episodes, env_steps=tr.env_steps + extra_steps,
                   last_log=tr.last_log)
    return out


def _surrogate_stage(cur, si, cfg, run, prev, ckpt, rule_state, stop, stage_ends, on_stage_start, first: bool):
    """Stage ``si`` on the surrogate: warm start, then one Runner.train with the stage's plan; returns the trainer."""
    tr = _stage_trainer(cur, si, cfg, run, prev, ckpt, same_stage=rule_state is not None)
    if prev is not None:
        prev.close()
    if first:
        _texts(tr, cur, cfg)
    if on_stage_start is not None:
        on_stage_start(si, tr)
    stage = cur.stages[si]
    snap = start_snapshot(run, si, tr.suffix)
    if stage.keep_better and rule_state is None:      # the stage's start, judged against its end
        store_start(tr, run, si)
    rule = RuleState(stage.advance, cfg.env.num_envs, rule_state)
    plan = StagePlan(cur, si, rule, cfg.env.num_envs, stage_ends)
    done = drive(tr, plan, run, stop, save_interval=cfg.train.save_interval)
    if stage.keep_better and done:
        _keep_better(cur, si, cfg, run, tr, plan, snap)
    return tr


def _keep_better(cur, si, cfg, run, tr, plan, snap: Path) -> None:
    """The no-harm rule of a surrogate stage (``keep_better``): validate the stage's start (``snap``) and its end
    by the stage's ``select`` (:func:`judge`); when the start is better, load it back into ``tr`` (actor, critic,
    optimizer; the counters stay) and rewrite the stage's last checkpoint. The verdict goes into the stage's end."""
    stage = cur.stages[si]
    name = f"stage {si + 1}/{len(cur.stages)} {stage.name}"
    end = judge(stage, cfg, tr.core_policy(), run, tr.count, f"{name}, fine-tuned")
    first = make_trainer(cfg)
    try:
        first.load(snap)
        begin = judge(stage, cfg, first.core_policy(), run / "start", tr.count, f"{name}, its start")
    finally:
        first.close()
    kept = "start" if begin["key"] > end["key"] else "fine-tuned"
    if kept == "start":
        tr.load(snap)
    figures = ("score", "delta_u", "delta_d", "robust_worst", "robust_mean")
    verdict = {"start": {k: begin[k] for k in figures if k in begin},
               "fine_tuned": {k: end[k] for k in figures if k in end}, "by": stage.select, "kept": kept}
    print(f"{name}: kept the {kept} policy (by {stage.select}: start {begin['key']:.1f}, fine-tuned "
          f"{end['key']:.1f})", flush=True)
    if plan.stage_ends and plan.stage_ends[-1].get("index") == si:
        plan.stage_ends[-1]["keep_better"] = verdict
    store_checkpoint(tr, run, {**plan.info(), "keep_better": verdict}, cfg.train.keep_checkpoints, protect=True)


__all__ = ["run_curriculum", "StagePlan", "resume_point", "checkpoint_info"]
