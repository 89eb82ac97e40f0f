"""``python -m marl_viv.evaluate RUN_DIR``: deploy the frozen policy as the paper did, write eval.json and figures.

Protocol: deterministic mean action for ``train.eval_steps`` (1000) steps, starting from the developed
uncontrolled state; Delta_i = 1 - RMS_controlled / RMS_uncontrolled with the controlled RMS over the last 40 s and
the uncontrolled baseline of the same plant (the last 30 s of 120 s without control). Also: dominant frequency of
each motor's rpm (FFT) and the downstream motor's phase lag (Hilbert transform) over the last 40 s, mean rpm, and
the fraction of saturated commands and the histogram of commands. Figures: displacement.png, rpm.png, rpm_psd.png.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from marl_viv.cli import cpu_threads
from marl_viv.config import load_rig_config, to_yaml
from marl_viv.deploy.export import config_of, load_policy
from marl_viv.envs.core import effective_plant_cfg
from marl_viv.envs.rollout import TAIL_S, deploy, policy_for_core
from marl_viv.errors import ConfigError
from marl_viv.rig.plant import RigPlant
from marl_viv.run_dir import atomic_write_text
from marl_viv.training.runner import load_run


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


def evaluate_run(run: Path, steps: int | None = None, seed: int = 12345, plots: bool = True) -> dict:
    """Deploy a run's newest policy; write eval.json (and the PNGs) into the run directory."""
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
        rig_cfg = load_rig_config(rig, rig_overrides)
        plant = RigPlant(rig_cfg, run=out_dir, plant_cfg=effective_plant_cfg(cfg, rig_cfg), seed=seed,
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
    ap.add_argument("--seed", type=int, default=12345, help="the start: the surrogate's developed state, or the "
                    "emulator's (a physical rig starts from its own flow)")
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
