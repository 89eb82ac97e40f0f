"""Training on a rig (a ``rig:`` stage, or ``python -m marl_viv.train --rig NAME``, a one-stage curriculum): the
trainers of marl_viv.algo over a RigPlant.

What differs from the surrogate: one env; the plant never resets; every PPO update runs inside
:meth:`RigPlant.hold` (the rig keeps its 10 Hz loop with the safe action, those ticks are logged as ``hold`` and
never trained on); a crash-safe checkpoint follows every update, written while the hold still runs; Ctrl-C or
SIGTERM ends the episode at the next tick and DISARMs (a second signal skips everything but the shutdown);
``--resume`` after a SIGKILL keeps every logged step and marks what came after the last checkpoint as orphaned.

Exit codes: 0 done; 130 / 143 after SIGINT / SIGTERM; 75 the link did not come back (RigLost); 74 the step log
could not be written (DiskError).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from marl_viv.config import PlantCfg
from marl_viv.envs.core import TandemCore
from marl_viv.envs.rollout import deploy
from marl_viv.errors import DiskError, RigLost
from marl_viv.rig.plant import RigPlant
from marl_viv.rig.timing import timing_table
from marl_viv.run_dir import atomic_write_text, start_snapshot, store_checkpoint, store_start
from marl_viv.training.rig_session import RunLock, orphaned_steps, prepare_resume
from marl_viv.training.runner import drive, make_trainer


def train_rig_stage(cfg, rig_cfg, run: Path, stop, plan, start, plant_cfg: PlantCfg, resumed: bool,
                    judge: bool = False) -> tuple:
    """One curriculum stage on a rig (a rig run is a one-stage curriculum: marl_viv.training.jobs.one_stage).

    Args:
        cfg: the stage's config (one env, never reset); rig_cfg: its rig; run: the curriculum's run directory (the
            step logs, events and manifest live there, as in a rig run).
        plan: the stage's ``StagePlan`` (marl_viv.training.curriculum_run); its ``info_after`` is what each checkpoint
            records (the rule as this update leaves it), so ``--resume`` finds the stage and its progress.
        start: ``start(trainer)`` warm-starts the new trainer (from the previous stage or a checkpoint).
        plant_cfg: the plant the emulator runs (the base config's plant with the twin's ``plant:`` section; the
            surrogate stages' plant keys are the model, not the rig).
        resumed: the curriculum was resumed into this stage: repair the step logs and mark the orphans first.
        judge: the no-harm rule (a warm-started stage with ``keep_better``): the stage's starting policy is kept
            (``RUN/checkpoints/stage-<i>-start``), and at the stage's end it and the fine-tuned policy are each
            deployed on the rig (:func:`keep_better`); the better one is the stage's last checkpoint.

    Returns:
        (the trainer, or None if the rig never came up; the session summary; the exit code, as in this module's
        docstring).
    """
    def body(tr, plant, ck):
        start(tr)
        mark = [tr.episodes]
        snap = start_snapshot(run, plan.si, tr.suffix)
        if judge and not snap.exists():       # before the first rig update (a resume inside the stage has it)
            store_start(tr, run, plan.si)

        def after_update(t):
            new, mark[0] = t.episodes - mark[0], t.episodes
            _checkpoint(t, run, plant, t.suffix, extra=plan.info_after(t, new))
        tr.after_update = after_update
        drive(tr, plan, run, stop, progress="echo")
        if judge and stop.signum is None and plan.finished(tr):
            verdict = keep_better(tr, cfg, run, plant, snap)
            _checkpoint(tr, run, plant, tr.suffix, extra={**plan.info_after(tr, 0), "keep_better": verdict})
            if plan.stage_ends and plan.stage_ends[-1].get("index") == plan.si:
                plan.stage_ends[-1]["keep_better"] = verdict
    return _session(cfg, rig_cfg, run, resumed, stop, plant_cfg, body)


KEEP_BETTER_SETTLE_S = 60.0      # physical seconds with the motors off before each judging deployment


def rig_score(cfg, act, plant, steps: int) -> dict:
    """Deploy ``act`` on the rig as a deployment does, from the developed uncontrolled flow: the motors off for
    KEEP_BETTER_SETTLE_S (a hold, logged as such), then ``steps`` deterministic steps, scored 100 (w_u Delta_u +
    w_d Delta_d) with the config's weights against the rig's own uncontrolled RMS."""
    plant.idle()
    time.sleep(KEEP_BETTER_SETTLE_S / plant.cfg.time_scale)
    plant.resume()
    budget, plant.episode_steps = plant.episode_steps, steps + 1     # the overrun budget of one deployment
    try:
        res = deploy(cfg, act, steps, plant=plant)
    finally:
        plant.episode_steps = budget
    w = cfg.reward
    return {"score": round(100 * (w.w_u * res["delta_u"] + w.w_d * res["delta_d"]), 2),
            "delta_u": round(res["delta_u"], 4), "delta_d": round(res["delta_d"], 4)}


def keep_better(tr, cfg, run, plant, snap: Path) -> dict:
    """The no-harm rule of a warm-started rig stage: deploy the fine-tuned policy and the policy the stage started
    from (``snap``) on the rig ``cfg.train.judge_deployments`` times each, each from the developed flow
    (:func:`rig_score`), interleaved ABBA (fine-tuned, start, start, fine-tuned, ...) so that a drift of the rig
    weighs on both alike; when the start is kept, load it back into ``tr`` (actor, critic, optimizer; the counters
    stay). One deployment is not enough: on a chaotic rig one policy's deployments spread by several points, more
    than what fine-tuning changes. Returns each policy's mean (``score``, ``delta_u``,
    ``delta_d``) with its deployments' ``scores``, ``kept`` ("fine-tuned" when its mean beats the start's by more
    than JUDGE_SE ``standard_error`` (:func:`_standard_error`); else "start"), ``standard_error`` and ``judge_se``."""
    import copy

    steps, k = cfg.train.eval_steps, cfg.train.judge_deployments
    surrogate = copy.deepcopy(cfg)                 # the starting policy, in a trainer of its own on the surrogate
    surrogate.env.device = "cpu"
    first = make_trainer(surrogate)
    runs: dict = {"fine_tuned": [], "start": []}
    try:
        first.load(snap)
        acts = {"fine_tuned": tr.core_policy(), "start": first.core_policy()}
        for i in range(k):
            for name in (("fine_tuned", "start") if i % 2 == 0 else ("start", "fine_tuned")):
                runs[name].append(rig_score(cfg, acts[name], plant, steps))
    finally:
        if hasattr(first, "close"):
            first.close()
    begin, final = (_mean_score(runs[n]) for n in ("start", "fine_tuned"))
    se = _standard_error(begin["scores"], final["scores"])
    kept = "fine-tuned" if final["score"] - begin["score"] > JUDGE_SE * se else "start"
    if kept == "start":
        tr.load(snap)
    each = lambda n: ", ".join(f"{r['score']:.1f}" for r in runs[n])  # noqa: E731
    print(f"no-harm rule: the stage's start deployed {begin['score']:.1f} ({each('start')}), the fine-tuned policy "
          f"{final['score']:.1f} ({each('fine_tuned')}) on the rig, the fine-tuned one kept only above {JUDGE_SE:g} "
          f"standard errors of the difference ({JUDGE_SE * se:.1f}): kept the {kept} policy", flush=True)
    return {"start": begin, "fine_tuned": final, "kept": kept, "standard_error": round(se, 2), "judge_se": JUDGE_SE}


# The fine-tuned policy must beat the start by this many standard errors of the difference of the mean scores: a
# one-sided test (about 2.5 % with normal deployments) that keeps the start, which does no harm, when in doubt. One
# standard error kept a fine-tuned policy that then deployed 1.3 points below its start (random twin 1, seed 2).
JUDGE_SE = 2.0


def _standard_error(start: list[float], fine: list[float]) -> float:
    """The standard error of the difference of two deployments' mean scores (0 with one deployment each). The
    fine-tuned policy is kept only when it beats the start by more than JUDGE_SE of it: where the deployments cannot
    tell the two apart the start stays, the policy the stage was given, so that keeping it does no harm by
    construction (a plain comparison of means keeps a policy that only drew kinder deployments half the time)."""
    import statistics

    if min(len(start), len(fine)) < 2:
        return 0.0
    return (statistics.variance(start) / len(start) + statistics.variance(fine) / len(fine)) ** 0.5


def _mean_score(runs: list[dict]) -> dict:
    """The mean of rig deployments' scores (:func:`rig_score`), with each deployment's score."""
    mean = {key: round(sum(r[key] for r in runs) / len(runs), 4 if key != "score" else 2)
            for key in runs[0] if key != "scores"}
    return {**mean, "scores": [r["score"] for r in runs]}


def _session(cfg, rig_cfg, run: Path, resume: bool, stop, plant_cfg: PlantCfg, body) -> tuple:
    """The rig session around ``body(trainer, plant, checkpoint entry)``: the run lock, the resume repair, the
    plant, signals, the exit code of a lost link or disk, the shutdown and ``run_summary.json``."""
    lock = RunLock(run)
    ck, orphans = prepare_resume(run) if resume else (None, [])
    try:
        plant = RigPlant(rig_cfg, run=run, plant_cfg=plant_cfg, seed=cfg.seed, episode_steps=cfg.env.episode_steps)
    except BaseException:
        lock.release()
        raise
    plant.counters["resumes"] = int(resume)
    stop.on_signal = plant.request_stop
    code, error = 0, None
    t0 = time.time()
    tr = None
    try:
        tr = make_trainer(cfg, run, core=TandemCore(cfg, plant=plant))
        body(tr, plant, ck)
        plant.resume()          # the hold the trainer left after its last update: what its thread raised counts here
    except (RigLost, DiskError) as err:
        code, error = err.exit_code, str(err)
    except KeyboardInterrupt:           # the second signal: shut down now, no checkpoint
        code = 128 + (stop.signum or 2)
    finally:
        stop.on_signal = None
        rig_summary = plant.close(interrupted=stop.signum is not None)
        if tr is not None and hasattr(tr, "close"):
            tr.close()
        w = _WRITERS.pop(str(run), None)
        if w is not None:
            w.close()
        lock.release()
    if code == 0 and stop.signum is not None:
        code = 128 + stop.signum
    rig_summary["steps_orphaned"] = orphaned_steps(run)
    rig_summary["orphaned_episodes_at_resume"] = orphans

    atomic_write_text(run / "run_summary.json", json.dumps(rig_summary, indent=2, default=float))
    summary = {"rig": rig_cfg.port, "wall_s": round(time.time() - t0, 2), "exit_code": code,
               "rig_summary": "run_summary.json"}
    if tr is not None:
        summary.update({"episodes": tr.episodes, "env_steps": tr.env_steps, "iterations": _updates(tr),
                        "last_log": tr.last_log})
    if error:
        summary["error"] = error
        print(f"error: {error}", flush=True)
    return tr, summary, code


def _updates(tr) -> int:
    return int(tr.iteration)


def _checkpoint(tr, run, plant, suffix, extra: dict | None = None):
    """A crash-safe checkpoint of this update (inside the hold); ``extra``: a curriculum stage's record. A rig run
    names it by update; a curriculum's rig stage by the trainer's count, as its surrogate stages are named."""
    number = _updates(tr) if extra is None else tr.count
    try:
        store_checkpoint(tr, run, extra, number=number, record={"update": number, "episodes": tr.episodes,
                                                                "log_episode": plant.episode_index})
        plant.counters["checkpoints_written"] += 1
    except OSError:
        plant.counters["checkpoints_failed"] += 1
        raise
    _board(run, plant, _updates(tr))


_WRITERS: dict = {}


def _board(run, plant, update: int) -> None:
    """TensorBoard Rig/* after each update (the counters of docs/rig.md and the recent timing)."""
    from torch.utils.tensorboard import SummaryWriter

    w = _WRITERS.get(str(run))
    if w is None:
        w = _WRITERS[str(run)] = SummaryWriter(str(Path(run) / "rig"))
    c = plant.counters
    lc, dc = plant.link.counters, plant.link.decoder.counters
    recent = {k: v[-300:] for k, v in plant.timing.items()}
    t = timing_table(recent)
    scalars = {"aborts": sum(c["aborts"].values()), "host_watchdog_stops": c["host_watchdog_stops"],
               "device_watchdog_trips": c["device_watchdog_trips"], "reconnects": c["reconnects"],
               "soft_limit_stops": c["soft_limit_stops"], "hard_limit_stops": c["hard_limit_stops"],
               "invalid_samples": c["invalid_samples"], "overruns": c["overruns"], "steps_held": c["steps_held"],
               "steps_executed": c["steps_executed"], "tlm_lost": lc.tlm_lost, "rx_rejected": dc.rejected(),
               "nacks": lc.nacks, "lateness_p99_ms": t["lateness_ms"]["p99"], "obs_age_p99_ms": t["obs_age_ms"]["p99"],
               "period_sd_ms": t["period_ms"]["sd"]}
    for k, v in scalars.items():
        if v == v:   # not NaN
            w.add_scalar(f"Rig/{k}", v, update)
    w.flush()


__all__ = ["train_rig_stage", "keep_better", "rig_score"]
