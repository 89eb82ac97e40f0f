"""Rollouts of a policy on fresh cores, shared by training (a curriculum's population selection, the rig stage's
no-harm judgement) and evaluation: :func:`deploy` (the paper's protocol on one env, with its traces),
:func:`validate` (a batch of starts, scored by the reward weights) and :func:`validate_robust` (the same on every
condition of the robustness set R at once).

A policy here is ``act(core) -> actions`` (num_envs, num_actions) in [-1, 1], e.g. ``trainer.core_policy()``.
"""

from __future__ import annotations

import copy
from typing import Callable

import torch

from marl_viv.envs.core import SATURATION, TandemCore, effective_plant_cfg, spectral_diagnostics
from marl_viv.plant import SurrogatePlant

TAIL_S = 40.0       # the deployment's scored tail [s] (the paper's last 40 s)
COMMAND_BINS = 10   # bins of the deployment command histogram over [-1, 1]


def deploy(cfg, act, steps: int, seed: int = 12345, plant=None, record: list | None = None) -> dict:
    """Run ``act`` (core -> actions (num_envs, num_actions)) for ``steps`` steps on a fresh core (over ``plant``,
    e.g. a rig, if given; else a fresh surrogate). ``record``: a list that gets one step-log line per step (the
    rig's line format: the measurement the action was computed on, the motor speed, the command, the reward).

    Returns:
        metrics (floats, per cylinder lists) and the traces ``t`` (steps,), ``y`` (steps, 2), ``rpm`` (steps, 2),
        ``a`` (steps, 2) of env 0.
    """
    ecfg = copy.deepcopy(cfg)
    ecfg.env.num_envs, ecfg.env.episode_steps, ecfg.env.reset_plant = 1, steps + 1, "never"
    ecfg.env.randomise.redraw = "never"   # a deployment is on the task's own plant
    ecfg.env.device = "cpu"           # one env: the CPU plant (policies on a GPU get their observations moved)
    core = TandemCore(ecfg, plant=plant)
    core.reset(seed=seed)
    ys, rpms, acts = [], [], []
    for k in range(steps):
        if record is not None:
            rpm0 = core.plant.rpm[0] if hasattr(core.plant, "rpm") else None
            line = {"step": k, "k": k, "t_wake": k * core.plant.control_dt, "held": False,
                    "y_over_d": core.hist[0, 0:2, -1].double().tolist(),
                    "rpm": rpm0.double().tolist() if rpm0 is not None else None}
        a = act(core)
        res = core.step(a)
        if record is not None:
            record.append({**line, "action": core.last_action[0].double().tolist(), "reward": float(res.reward[0])})
        ys.append(core.ywin[0, -1].double().clone())
        # the surrogate's noise-free motor speed; a rig's measured one (what the core logged for this step)
        rpm = core.plant.rpm[0] if hasattr(core.plant, "rpm") else core.ep_rpm[0, int(core.ep_len[0]) - 1]
        rpms.append(rpm.double().clone())
        acts.append(core.last_action[0].double().clone())
        if bool(res.terminated[0]):
            break
    y, rpm, a = torch.stack(ys), torch.stack(rpms), torch.stack(acts)
    tail = min(len(y), int(round(TAIL_S / core.plant.control_dt)))
    rms = y[-tail:].pow(2).mean(0).sqrt()
    base = core.plant.baseline_rms()[0].double()
    freq, phase = spectral_diagnostics(rpm[-tail:][None], torch.ones(1, tail, dtype=torch.float64),
                                       core.plant.control_dt)
    return {
        "delta_u": float(1 - rms[0] / base[0]), "delta_d": float(1 - rms[1] / base[1]),
        "rms": rms.tolist(), "baseline_rms": base.tolist(), "dominant_freq_hz": freq[0].tolist(),
        "phase_deg": float(phase[0]), "mean_rpm": rpm[-tail:].mean(0).tolist(),
        "saturated": (a[-tail:].abs() >= SATURATION).double().mean(0).tolist(), "steps": len(y),
        # The distribution of commands (bang-bang = mass at +-1): fraction of the tail's steps in each of
        # COMMAND_BINS equal bins over [-1, 1], per motor, shape (2, COMMAND_BINS).
        "command_hist": [(torch.histc(a[-tail:, j], COMMAND_BINS, -1.0, 1.0) / tail).tolist() for j in range(2)],
        "terminated": len(y) < steps, "actuation": cfg.env.actuation, "arrangement": cfg.env.arrangement,
        "_traces": {"t": (torch.arange(len(y)) * core.plant.control_dt).tolist(), "y": y.tolist(),
                    "rpm": rpm.tolist(), "a": a.tolist()},
    }


VALIDATION_SEED = 777      # the starts a curriculum's population selection deploys from (the test start is 12345)


def validate(cfg, act: Callable, steps: int, starts: int = 8, seed: int = VALIDATION_SEED) -> dict:
    """Deploy ``act`` (core -> actions) from ``starts`` developed uncontrolled states at once (env k from stream
    ``seed + k``) for ``steps`` steps; score each by the config's reward weights on the last TAIL_S seconds.

    Returns:
        {"score": mean of 100 (w_u Delta_u + w_d Delta_d) over the starts (a start whose episode a safety limit
        ended scores -100), "delta_u", "delta_d": means, "scores": per start}.
    """
    delta, score = validate_batch(cfg, act, steps, torch.full((starts,), seed) + torch.arange(starts))
    return {"score": float(score.mean()), "delta_u": float(delta[:, 0].mean()), "delta_d": float(delta[:, 1].mean()),
            "scores": [round(float(v), 2) for v in score]}


def validate_batch(cfg, act: Callable, steps: int, seeds: torch.Tensor, per_env: dict | None = None) -> tuple:
    """One batch of deployments, env k from the developed state of stream ``seeds[k]`` on the task's plant with
    ``per_env`` parameters (``{plant field: (N,)}``). Returns (Delta (N, 2), score (N,), -100 where aborted)."""
    n = int(seeds.numel())
    ecfg = copy.deepcopy(cfg)
    ecfg.env.num_envs, ecfg.env.episode_steps, ecfg.env.reset_plant = n, steps + 1, "never"
    ecfg.env.device, ecfg.env.uncontrolled_fraction = "cpu", 0.0
    ecfg.env.randomise.redraw = "never"
    offset = effective_plant_cfg(ecfg).offset_over_d           # the arrangement's, as the core sets it
    plant = SurrogatePlant(ecfg.plant, num_envs=n, per_env={"offset_over_d": offset, **(per_env or {})})
    plant.reset(seed=seeds.long(), mode="initial")     # per-env streams: the same starts for every condition
    core = TandemCore(ecfg, plant=plant)
    core.reset()
    ys, ended = [], torch.zeros(n, dtype=torch.bool)
    for _ in range(steps):
        res = core.step(act(core))
        ended |= res.terminated.cpu()
        ys.append(core.ywin[:, -1].double().clone())
    tail = min(steps, int(round(TAIL_S / core.plant.control_dt)))
    rms = torch.stack(ys)[-tail:].pow(2).mean(0).sqrt()                       # (N, 2)
    delta = 1 - rms / core.plant.baseline_rms().double()
    score = 100 * (cfg.reward.w_u * delta[:, 0] + cfg.reward.w_d * delta[:, 1])
    return delta, torch.where(ended, torch.full_like(score, -100.0), score)


def _robust_set() -> tuple:
    """The robustness set R: (name, {plant field: factor of the task's own value}), 24 conditions."""
    out = [("nominal", {})]
    for f in (0.9, 0.95, 1.05, 1.1):
        out += [(f"fn_up x{f:g}", {"fn_up_hz": f}), (f"fn_down x{f:g}", {"fn_down_hz": f}),
                (f"fn_both x{f:g}", {"fn_up_hz": f, "fn_down_hz": f})]
    out += [("flow_speed x0.9", {"u_reduced": 0.9}), ("flow_speed x1.1", {"u_reduced": 1.1}),
            ("zeta_both x0.5", {"zeta_up": 0.5, "zeta_down": 0.5}),
            ("zeta_both x2", {"zeta_up": 2.0, "zeta_down": 2.0}),
            ("motor_lag x2", {"motor_tau_s": 2.0}), ("top_speed_up x0.8", {"motor_max_rpm_up": 0.8}),
            ("magnus x0.8", {"magnus_k": 0.8}), ("magnus x1.2", {"magnus_k": 1.2}),
            ("rotation_forcing x0.8", {"rotation_forcing_cr": 0.8}),
            ("rotation_forcing x1.2", {"rotation_forcing_cr": 1.2}), ("sensor_noise x3", {"sensor_noise_std": 3.0})]
    return tuple(out)


ROBUST_SET = _robust_set()


def validate_robust(cfg, act: Callable, steps: int, starts: int = 8, seed: int = VALIDATION_SEED,
                    conditions=ROBUST_SET) -> dict:
    """:func:`validate` on every condition of the robustness set R at once (one batch of len(R) x ``starts``
    plants, condition c's plant values = the task's times its factors; every condition from the same starts).

    Returns:
        {"worst", "mean": the worst and mean condition score over R, "worst_condition": its name,
        "rows": [{"condition", "score", "delta_u", "delta_d"}] in R's order}.
    """
    c = len(conditions)
    seeds = (torch.full((starts,), seed) + torch.arange(starts)).repeat(c)
    per_env = {}
    for name in sorted({k for _, f in conditions for k in f}):
        factor = torch.tensor([f.get(name, 1.0) for _, f in conditions], dtype=torch.float64)
        per_env[name] = factor.repeat_interleave(starts) * float(getattr(cfg.plant, name))
    delta, score = validate_batch(cfg, act, steps, seeds, per_env)
    delta, score = delta.view(c, starts, 2).mean(1), score.view(c, starts).mean(1)
    rows = [{"condition": name, "score": round(float(score[i]), 2), "delta_u": round(float(delta[i, 0]), 4),
             "delta_d": round(float(delta[i, 1]), 4)} for i, (name, _) in enumerate(conditions)]
    worst = min(rows, key=lambda r: r["score"])
    return {"worst": worst["score"], "mean": round(float(score.mean()), 2), "worst_condition": worst["condition"],
            "rows": rows}


def policy_for_core(cfg, trainer) -> Callable:
    """A ``core -> actions`` function of a trainer's deterministic policy."""
    return trainer.core_policy()


__all__ = ["deploy", "validate", "validate_robust", "validate_batch", "policy_for_core", "ROBUST_SET",
           "VALIDATION_SEED", "TAIL_S"]
