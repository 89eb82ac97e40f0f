"""Running a curriculum: stages in order, warm starts, checkpoints that know their stage, one TensorBoard timeline.

Every checkpoint's ``infos["curriculum"]`` holds the curriculum name, stage index and name, the stage's rule state
(episodes in the stage, streak, completion reason) and the stage ends so far, so ``--resume`` continues in the
right stage at the right episode. Iterations, episodes and env-steps count on across stages (TensorBoard x = the
global iteration, ``Curriculum/stage`` = the stage index).
"""

from __future__ import annotations

import time
from pathlib import Path

import torch

from marl_viv.curriculum import Curriculum, RuleState
from marl_viv.progress import StageProgress
from marl_viv.run_dir import atomic_save, checkpoints


def _status(cur, si, tr, rule, t0, counter: str = "it") -> str:
    log = tr.last_log
    count = tr.iteration if counter == "it" else tr.episodes
    return (f"[{cur.stages[si].name} {si + 1}/{len(cur.stages)}] {counter} {count}  episodes/env "
            f"{rule.episodes / tr.env.num_envs:6.1f}  reward {log.get('VIV/reward', float('nan')):8.2f}  "
            f"Delta_u {100 * log.get('VIV/delta_upstream', float('nan')):6.1f}%  "
            f"Delta_d {100 * log.get('VIV/delta_downstream', float('nan')):6.1f}%  "
            f"{log.get('steps_per_s', tr.env_steps / max(time.time() - t0, 1e-9)):7.0f} steps/s  "
            f"{time.time() - t0:5.0f}s")


def _resume_point(run: Path, suffix: str):
    """(stage index to run, rule state dict or None, loaded checkpoint or None, stage ends) of a run."""
    ckpts = checkpoints(run, suffix)
    if not ckpts:
        return 0, None, None, []
    if suffix == ".pt":
        loaded = torch.load(ckpts[-1], weights_only=False)
        info = loaded["infos"]["curriculum"]
    else:
        import json

        info = json.loads(ckpts[-1].with_suffix(".json").read_text())["curriculum"]
        loaded = {"path": ckpts[-1], "info": info}
    if info["rule_state"].get("reason"):           # that stage had finished: go on with the next one
        return info["stage_index"] + 1, None, loaded, info["stage_ends"]
    return info["stage_index"], info["rule_state"], loaded, info["stage_ends"]


def run_rsl(cur: Curriculum, cfgs, run: Path, resume: bool, stop, writer, init=None, start_stage: int = 0,
            on_stage_start=None) -> dict:
    """Run the stages with the rsl-rl trainers (ppo, mappo, ippo)."""
    from marl_viv.algo.rsl_trainer import RslTrainer

    si0, rule_state, loaded, stage_ends = (_resume_point(run, ".pt") if resume else (start_stage, None, None, []))
    if not resume and init is not None:
        loaded = torch.load(init, weights_only=False)
    prev, t0, tr = None, time.time(), None
    counters = (loaded["iter"], loaded["episodes"], loaded["env_steps"]) if loaded is not None else (0, 0, 0)
    for si in range(si0, len(cur.stages)):
        stage, cfg = cur.stages[si], cfgs[si]
        tr = RslTrainer(cfg, run)
        tr.writer = writer
        if prev is not None:
            tr.load_state(prev.state(), parts=stage.carry)
            tr.iteration, tr.episodes, tr.env_steps = prev.iteration, prev.episodes, prev.env_steps
        elif loaded is not None:
            same_stage = rule_state is not None
            tr.load_state(loaded, parts=("actor", "critic", "optimizer") if same_stage else stage.carry)
            if same_stage and "env" in loaded:
                tr.restore_counters(loaded)          # resume inside the stage: the env continues exactly
            tr.iteration, tr.episodes, tr.env_steps = counters
        rule = RuleState(stage.advance, cfg.env.num_envs, rule_state)
        rule_state = None
        if on_stage_start is not None:
            on_stage_start(si, tr)
        done = bool(rule.reason)
        budget = stage.advance.episodes if stage.advance.metric is None else stage.advance.max_episodes
        bar = StageProgress(f"stage {si + 1}/{len(cur.stages)} {stage.name}", budget,
                            int(rule.episodes / cfg.env.num_envs), "episode")
        while not done and stop.signum is None:
            ep0 = tr.episodes
            tr.progress = rule.episodes / (budget * cfg.env.num_envs)
            tr.iterate()
            done = rule.update(tr.episodes - ep0, tr.last_log)
            if writer is not None:
                writer.add_scalar("Curriculum/stage", si, tr.iteration - 1)
            bar.update(int(rule.episodes / cfg.env.num_envs), tr.last_log, _status(cur, si, tr, rule, t0))
            if done:
                stage_ends.append({"stage": stage.name, "index": si, "iteration": tr.iteration,
                                   "episodes_per_env": rule.episodes / cfg.env.num_envs, "env_steps": tr.env_steps,
                                   "rule": stage.advance.describe(), "reason": rule.reason})
                if writer is not None:
                    writer.add_text("curriculum/stage_end", f"{stage.name}: {rule.reason} at iteration "
                                    f"{tr.iteration}", tr.iteration)
                bar.close(tr.last_log, f"{rule.reason}; {tr.env_steps:,} env-steps so far")
            if done or stop.signum is not None or tr.iteration % cfg.train.save_interval == 0:
                info = {"curriculum": {"name": cur.name, "stage_index": si, "stage_name": stage.name,
                                       "rule_state": rule.as_dict(), "stage_ends": list(stage_ends)}}
                tr.save(run / "checkpoints" / f"ckpt-{tr.iteration}.pt", extra=info)
        if stop.signum is not None:
            break
        prev = tr
    return {"iterations": tr.iteration, "episodes": tr.episodes, "env_steps": tr.env_steps,
            "wall_s": round(time.time() - t0, 2), "stage_ends": stage_ends, "last_log": tr.last_log,
            "curriculum": cur.name, "final_stage": cur.stages[-1].name, "trainer": tr}


def _sb3_parts(policy, parts) -> dict:
    """The SB3 policy parameters of the carried parts (actor: policy net, action head, log std; critic: value)."""
    keep = []
    for k in policy.state_dict():
        is_critic = "value_net" in k
        if ("critic" in parts and is_critic) or ("actor" in parts and not is_critic):
            keep.append(k)
    sd = policy.state_dict()
    return {k: sd[k].clone() for k in keep}


def run_sb3(cur: Curriculum, cfgs, run: Path, resume: bool, stop, init=None, start_stage: int = 0,
            on_stage_start=None) -> dict:
    """Run the stages with SB3 PPO (the paper's protocol)."""
    import json

    from marl_viv.algo.sb3_trainer import SB3Trainer

    si0, rule_state, loaded, stage_ends = (_resume_point(run, ".zip") if resume else (start_stage, None, None, []))
    prev, t0, tr = None, time.time(), None
    for si in range(si0, len(cur.stages)):
        stage, cfg = cur.stages[si], cfgs[si]
        tr = SB3Trainer(cfg, run)
        src = None
        if prev is not None:
            src = prev
        elif loaded is not None or init is not None:
            src = SB3Trainer(cfg)
            src.load(loaded["path"] if loaded is not None else init)
            src.episodes = loaded["info"]["episodes"] if loaded is not None else 0
        if src is not None:
            same_stage = prev is None and rule_state is not None
            parts = ("actor", "critic", "optimizer") if same_stage else stage.carry
            tr.model.policy.load_state_dict(_sb3_parts(src.model.policy, parts), strict=False)
            if "optimizer" in parts:
                tr.model.policy.optimizer.load_state_dict(src.model.policy.optimizer.state_dict())
            tr.episodes = src.episodes
            tr.model.num_timesteps = src.model.num_timesteps
        rule = RuleState(stage.advance, cfg.env.num_envs, rule_state)
        rule_state = None
        if on_stage_start is not None:
            on_stage_start(si, tr)
        budget = stage.advance.episodes if stage.advance.metric is None else stage.advance.max_episodes
        bar = StageProgress(f"stage {si + 1}/{len(cur.stages)} {stage.name}", budget,
                            int(rule.episodes / cfg.env.num_envs), "episode")

        def on_episode(t, rule=rule, stage=stage, si=si, bar=bar):
            if rule.update(1, t.last_log):
                stage_ends.append({"stage": stage.name, "index": si, "episodes": t.episodes,
                                   "episodes_per_env": rule.episodes / cfg.env.num_envs,
                                   "env_steps": t.env_steps, "rule": stage.advance.describe(), "reason": rule.reason})
                t.stop_requested = True
            t.logger_stage = si
            if stop.signum is not None:
                t.stop_requested = True
            bar.update(int(rule.episodes / cfg.env.num_envs), t.last_log,
                       _status(cur, si, t, rule, t0, counter="episode"))
            if rule.reason:
                bar.close(t.last_log, f"{rule.reason}; {t.env_steps:,} env-steps so far")
            if rule.reason or t.stop_requested or t.episodes % cfg.train.save_interval == 0:
                path = run / "checkpoints" / f"ckpt-{t.episodes}.zip"
                t.save(path)
                info = {"curriculum": {"name": cur.name, "stage_index": si, "stage_name": stage.name,
                                       "rule_state": rule.as_dict(), "stage_ends": list(stage_ends)},
                        "episodes": t.episodes}
                from marl_viv.run_dir import atomic_write_text

                atomic_write_text(path.with_suffix(".json"), json.dumps(info))
        tr.on_episode = on_episode
        if not rule.reason:
            tr.learn(max(1, budget - int(rule.episodes / cfg.env.num_envs)) + 1)
        if stop.signum is not None:
            break
        prev = tr
    return {"episodes": tr.episodes, "env_steps": tr.env_steps, "wall_s": round(time.time() - t0, 2),
            "stage_ends": stage_ends, "last_log": tr.last_log, "curriculum": cur.name,
            "final_stage": cur.stages[-1].name, "trainer": tr}


__all__ = ["run_rsl", "run_sb3", "atomic_save"]
