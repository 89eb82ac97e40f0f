"""``python -m marl_viv.evaluate RUN_DIR``: deploy the frozen policy as the paper did, write eval.json and figures.

Protocol: deterministic mean action for ``train.eval_steps`` (1000) steps, starting from the developed
uncontrolled state; Delta_i = 1 - RMS_controlled / RMS_uncontrolled with the controlled RMS over the last 40 s and
the uncontrolled baseline of the same plant (the last 30 s of 120 s without control). Also: dominant frequency of
each motor's rpm (FFT) and the downstream motor's phase lag (Hilbert transform) over the last 40 s, mean rpm, and
the fraction of saturated commands and the histogram of commands. Figures: displacement.png, rpm.png, rpm_psd.png.
"""

from __future__ import annotations

from typing import Callable

import argparse
import copy
import json
from pathlib import Path

import torch

from marl_viv.cli import cpu_threads, run_cli
from marl_viv.envs.core import SATURATION, TandemCore, effective_plant_cfg, spectral_diagnostics
from marl_viv.errors import ConfigError
from marl_viv.runner import load_run

TAIL_S = 40.0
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


def figures(result: dict, out_dir: Path) -> list[Path]:
    """The paper's deployment figures: displacement histories, motor rpm, PSD of motor speed (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from scipy.signal import welch

    tr = result["_traces"]
    t, y, rpm = np.array(tr["t"]), np.array(tr["y"]), np.array(tr["rpm"])
    names = ("upstream", "downstream")
    paths = []
    fig, axes = plt.subplots(2, 1, figsize=(8, 4.5), sharex=True)
    for j, ax in enumerate(axes):
        ax.plot(t, y[:, j], lw=0.8, color=("tab:red", "tab:blue")[j])
        ax.set_ylabel(f"Y/D {names[j]}")
        ax.grid(alpha=0.3)
    axes[0].set_title(f"Deployment: Delta_u = {100 * result['delta_u']:.1f} %, "
                      f"Delta_d = {100 * result['delta_d']:.1f} %")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    paths.append(out_dir / "displacement.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    def save(fig, name):
        ax = fig.axes[-1]
        ax.legend()
        ax.grid(alpha=0.3)
        fig.tight_layout()
        paths.append(out_dir / name)
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 3.2))
    for j in range(2):
        ax.plot(t, rpm[:, j], lw=0.8, label=names[j])
    ax.set_xlabel("t [s]")
    ax.set_ylabel("motor speed [rpm]")
    save(fig, "rpm.png")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    tail = min(len(t), int(TAIL_S * 10))
    for j in range(2):
        f, p = welch(rpm[-tail:, j] - rpm[-tail:, j].mean(), fs=10.0, nperseg=min(256, tail))
        ax.semilogy(f, p + 1e-12, label=names[j])
    ax.set_xlabel("f [Hz]")
    ax.set_ylabel("PSD of motor speed [rpm^2/Hz]")
    save(fig, "rpm_psd.png")
    return paths


VALIDATION_SEED = 777      # the starts a curriculum's population selection deploys from (the test start is 12345)


def validate(cfg, act: Callable, steps: int, starts: int = 8, seed: int = VALIDATION_SEED) -> dict:
    """Deploy ``act`` (core -> actions) from ``starts`` developed uncontrolled states at once (env k from stream
    ``seed + k``) for ``steps`` steps; score each by the config's reward weights on the last TAIL_S seconds.

    Returns:
        {"score": mean of 100 (w_u Delta_u + w_d Delta_d) over the starts (a start whose episode a safety limit
        ended scores -100), "delta_u", "delta_d": means, "scores": per start}.
    """
    delta, score = _validate_batch(cfg, act, steps, torch.full((starts,), seed) + torch.arange(starts))
    return {"score": float(score.mean()), "delta_u": float(delta[:, 0].mean()), "delta_d": float(delta[:, 1].mean()),
            "scores": [round(float(v), 2) for v in score]}


def _validate_batch(cfg, act: Callable, steps: int, seeds: torch.Tensor, per_env: dict | None = None) -> tuple:
    """One batch of deployments, env k from the developed state of stream ``seeds[k]`` on the task's plant with
    ``per_env`` parameters (``{plant field: (N,)}``). Returns (Delta (N, 2), score (N,), -100 where aborted)."""
    from marl_viv.plant import SurrogatePlant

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
    delta, score = _validate_batch(cfg, act, steps, seeds, per_env)
    delta, score = delta.view(c, starts, 2).mean(1), score.view(c, starts).mean(1)
    rows = [{"condition": name, "score": round(float(score[i]), 2), "delta_u": round(float(delta[i, 0]), 4),
             "delta_d": round(float(delta[i, 1]), 4)} for i, (name, _) in enumerate(conditions)]
    worst = min(rows, key=lambda r: r["score"])
    return {"worst": worst["score"], "mean": round(float(score.mean()), 2), "worst_condition": worst["condition"],
            "rows": rows}


def policy_for_core(cfg, trainer) -> Callable:
    """A ``core -> actions`` function of a trainer's deterministic policy."""
    return trainer.core_policy()


def evaluate_run(run: Path, steps: int | None = None, seed: int = 12345, plots: bool = True) -> dict:
    """Deploy a run's newest policy; write eval.json (and the PNGs) into the run directory."""
    from marl_viv.run_dir import atomic_write_text

    cfg, tr = load_run(run)
    res = deploy(cfg, policy_for_core(cfg, tr), steps or cfg.train.eval_steps, seed)
    if plots:
        figures(res, run)
    out = {k: v for k, v in res.items() if not k.startswith("_")}
    atomic_write_text(run / "eval.json", json.dumps(out, indent=2))
    return out


def write_record(out_dir: Path, lines: list[dict]) -> None:
    """A surrogate deployment's step log, ``OUT/episodes/00000.jsonl``, in the rig's format (the reward of each
    line carried by the next one, the last by the episode's end line), for python -m marl_viv.dataset."""
    from marl_viv.run_dir import atomic_write_text

    ep = out_dir / "episodes"
    ep.mkdir(parents=True, exist_ok=True)
    recs = [{"episode_start": 0, "kind": "deploy"}]
    for k, line in enumerate(lines):
        rec = {key: v for key, v in line.items() if key != "reward" and v is not None}
        rec.update(episode=0, kind="deploy")
        if k:
            rec["prev"] = {"reward": lines[k - 1]["reward"]}
        recs.append(rec)
    recs.append({"episode_end": 0, "end_step": len(lines), "last_reward": lines[-1]["reward"] if lines else None})
    atomic_write_text(ep / "00000.jsonl", "".join(json.dumps(r) + "\n" for r in recs))


def evaluate_policy(path: Path, steps: int | None = None, seed: int = 12345, rig: str | None = None,
                    rig_overrides=(), out_dir: Path | None = None, plots: bool = True, record: bool = False) -> dict:
    """Deploy an exported policy file (python -m marl_viv.export) from it and its sidecar alone, on the surrogate
    or on a rig; write ``eval.json`` (and the PNGs) into ``out_dir`` (default: beside the file). A rig deployment
    logs its steps there (``episodes/``), a surrogate one with ``record``; both then also write ``config.yaml`` and
    ``record.json`` (what python -m marl_viv.dataset reads)."""
    import numpy as np

    from marl_viv.export import config_of, load_policy
    from marl_viv.run_dir import atomic_write_text

    meta, run_policy = load_policy(path)
    cfg = config_of(meta)
    out_dir = Path(out_dir) if out_dir else Path(path).with_name(Path(path).name + ".eval")
    if (record or rig is not None) and (out_dir / "episodes").exists():
        raise ConfigError(f"--out {str(out_dir)!r} already holds a step log (episodes/): a recorded deployment needs "
                          f"a folder of its own. Pass another --out.")
    out_dir.mkdir(parents=True, exist_ok=True)

    def act(core):
        a = run_policy(core.observation().float().cpu().numpy())
        return torch.as_tensor(np.asarray(a), dtype=core.dtype)
    plant = None
    if rig is not None:
        from marl_viv.config import load_rig_config
        from marl_viv.rig.plant import RigPlant

        rig_cfg = load_rig_config(rig, rig_overrides)
        plant = RigPlant(rig_cfg, run=out_dir, plant_cfg=effective_plant_cfg(cfg, rig_cfg), seed=cfg.seed,
                         episode_steps=(steps or cfg.train.eval_steps) + 1)
    lines = [] if record and rig is None else None
    try:
        res = deploy(cfg, act, steps or cfg.train.eval_steps, seed, plant=plant, record=lines)
    finally:
        if plant is not None:
            plant.close()
    if lines is not None:
        write_record(out_dir, lines)
    if record or rig is not None:
        from marl_viv.config import to_yaml

        atomic_write_text(out_dir / "config.yaml", to_yaml(cfg))
        if rig is not None:
            atomic_write_text(out_dir / "rig.yaml", to_yaml(rig_cfg))
        atomic_write_text(out_dir / "record.json", json.dumps({"rig": rig, "policy": str(path), "seed": seed}))
    if plots:
        figures(res, out_dir)
    result = {k: v for k, v in res.items() if not k.startswith("_")}
    result.update({"policy": str(path), "format": meta["format"], "plant": rig or "surrogate"})
    atomic_write_text(out_dir / "eval.json", json.dumps(result, indent=2))
    return result


def main(argv: list[str] | None = None) -> int:
    """Deploy a run's or an exported file's policy; returns the exit code."""
    ap = argparse.ArgumentParser(prog="python -m marl_viv.evaluate", description=__doc__.split("\n\n")[0])
    ap.add_argument("run", nargs="?", help="run directory written by python -m marl_viv.train")
    ap.add_argument("--policy", default=None, metavar="FILE",
                    help="deploy an exported policy file (python -m marl_viv.export) instead of a run's checkpoint")
    ap.add_argument("--rig", default=None, metavar="NAME",
                    help="with --policy: deploy on this rig of rigs/ (e.g. emulator); override its keys with "
                         "rig.KEY=VALUE")
    ap.add_argument("--out", default=None, help="with --policy: folder for eval.json and the figures "
                                                "(default FILE.eval/)")
    ap.add_argument("--steps", type=int, default=None, help="deployment length (default: train.eval_steps)")
    ap.add_argument("--seed", type=int, default=12345)
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--record", action="store_true", help="with --policy on the surrogate: log every step into "
                    "OUT/episodes, as a rig deployment does (python -m marl_viv.dataset OUT makes a dataset of it)")
    ap.add_argument("overrides", nargs="*", help="rig.KEY=VALUE overrides of the rig file (with --rig)")
    args = ap.parse_intermixed_args(argv)
    if args.run is not None and "=" in args.run:          # argparse gave the first KEY=VALUE to the optional run
        args.overrides, args.run = [args.run, *args.overrides], None
    cpu_threads()
    if args.rig is not None and args.policy is None:
        raise ConfigError("--rig needs --policy FILE: export the run first (python -m marl_viv.export RUN), then "
                          "deploy the file on the rig.")
    if args.record and args.policy is None:
        raise ConfigError("--record needs --policy FILE: export the run first (python -m marl_viv.export RUN), then "
                          "record a deployment of the file (its step log goes to --out).")
    if (args.run is None) == (args.policy is None):
        raise ConfigError("Give either a run directory (python -m marl_viv.evaluate RUN) or --policy FILE (an "
                          "exported policy), not both and not neither.")
    bad = [o for o in args.overrides if not o.startswith("rig.") or "=" not in o]
    if bad or (args.overrides and args.rig is None):
        raise ConfigError(f"Overrides {args.overrides!r}: evaluate takes only rig.KEY=VALUE overrides, and only "
                          f"with --rig (for example rig.time_scale=5).")
    if args.policy is not None:
        out = evaluate_policy(Path(args.policy), args.steps, args.seed, args.rig,
                              [o[len("rig."):] for o in args.overrides], args.out, not args.no_plots, args.record)
    else:
        out = evaluate_run(Path(args.run), args.steps, args.seed, not args.no_plots)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    run_cli(main)
