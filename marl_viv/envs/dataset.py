"""``python -m marl_viv.dataset RUN [--out DIR] [--id NAMESPACE/NAME-vN]``: a run's logged steps as a Minari dataset.

RUN is any directory with a step log (``RUN/episodes/NNNNN.jsonl``): a rig training, a probe, or a deployment
(``evaluate --policy F --rig R``, or ``--record`` on the surrogate). Each logged episode of the agent (not a
rig's ``hold`` episodes, not the orphans of a resume) becomes one Minari episode: observations rebuilt from the
tick stream exactly as the core builds them (N + 1 per episode), the commands sent, the logged rewards (a probe's
follow the core's reward rule), terminations for a safety abort and truncations otherwise, and per tick the raw
``y_over_d``, ``rpm``, ``t_wake``, ``t_obs_rx``, ``step``, ``obs_valid`` and ``held`` as infos.

The metadata (``marl_viv`` key) name the source, the rig file, a twin's plant overrides, the reward weights, the
run's config and the version; the env spec is the matching surrogate, so ``minari.load_dataset(ID)
.recover_environment()`` gives ``marl_viv/TandemVIV-v0`` with the same task and plant. Datasets go under ``DIR``
(default Minari's root); load one with ``MINARI_DATASETS_PATH=DIR``. Needs ``pip install marl_viv[data]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shutil
import warnings
from pathlib import Path

import numpy as np

import marl_viv
from marl_viv.config import Cfg, PlantCfg, load_config, load_rig_config, to_yaml
from marl_viv.envs.core import effective_plant_cfg, obs_blocks
from marl_viv.errors import ConfigError
from marl_viv.rig.steplog import read_jsonl
from marl_viv.run_dir import read_json

ENV_ID = "marl_viv/TandemVIV-v0"
ENTRY_POINT = "marl_viv.envs.gymnasium_env:TandemVIVEnv"


@dataclasses.dataclass
class Source:
    """What a directory of step logs came from: kind ("rig_training", "probe", "rig_deployment",
    "surrogate_deployment"), the config its steps ran under, the rig file (None on the surrogate) and the plant the
    matching surrogate runs (the config's, with a twin's ``plant:`` overrides)."""

    kind: str
    cfg: Cfg
    rig: str | None
    rig_plant: dict
    plant: PlantCfg


def _require(path: Path, what: str, fix: str) -> None:
    if not path.exists():
        raise ConfigError(f"{str(path.parent)!r} has no {path.name}: {what}. {fix}")


def _json(path: Path) -> dict:
    return read_json(path, "The file", "Re-run the command that wrote it (a probe, a rig run or evaluate).")


def read_source(run: Path) -> Source:
    """Identify the run directory's kind and its config (ConfigError for a directory that is none of them)."""
    run = Path(run)
    if not run.is_dir():
        raise ConfigError(f"{str(run)!r} is not a directory. Pass a run directory with a step log (RUN/episodes): a "
                          f"rig training, a probe, or an evaluate --policy ... --rig/--record output folder.")
    _require(run / "episodes", "there is no step log to convert",
             "Only rig runs, probes and evaluate --record / --rig deployments log their steps; a surrogate training "
             "does not (record a deployment of it: python -m marl_viv.evaluate --policy FILE --record).")

    if (run / "probe.json").exists():
        info = _json(run / "probe.json")
        cfg = load_config()                                   # the probe drives both motors: the fully actuated task
        rig_cfg = load_rig_config(info["rig"]) if info.get("port") == "emulator" and info.get("plant") is None \
            else None
        if info.get("plant") is not None:
            plant = dataclasses.replace(PlantCfg(), **info["plant"])
            rig_plant = {k: v for k, v in info["plant"].items() if getattr(PlantCfg(), k) != v}
        else:
            plant = effective_plant_cfg(cfg, rig_cfg)
            rig_plant = dict(rig_cfg.plant) if rig_cfg is not None else {}
        return Source("probe", cfg, str(info["rig"]), rig_plant, plant)
    _require(run / "config.yaml", "the config its steps ran under is unknown",
             "Pass the directory that python -m marl_viv.train --rig or python -m marl_viv.evaluate wrote.")
    cfg = load_config(files=[run / "config.yaml"])
    if (run / "record.json").exists():                        # evaluate --policy ... (--record or --rig)
        rec = _json(run / "record.json")
        kind, rig = ("rig_deployment", rec["rig"]) if rec.get("rig") else ("surrogate_deployment", None)
    elif (run / "rig.yaml").exists():
        kind, rig = "rig_training", str(_json(run / "run.json").get("rig", "rig.yaml")) \
            if (run / "run.json").exists() else "rig.yaml"
    else:
        raise ConfigError(f"{str(run)!r} has a step log but neither rig.yaml (a rig training), probe.json (a probe) "
                          f"nor record.json (an evaluate deployment): it was not written by marl_viv.")
    rig_cfg = load_rig_config(run / "rig.yaml") if (run / "rig.yaml").exists() else None
    plant = effective_plant_cfg(cfg, rig_cfg)
    return Source(kind, cfg, rig, dict(rig_cfg.plant) if rig_cfg is not None and rig_cfg.plant else {}, plant)


def read_log(run: Path) -> tuple[list[dict], list[dict]]:
    """(every step line of the run in step order, the episodes: ``{"index", "kind", "orphaned", "lines",
    "last_reward"}``), from ``RUN/episodes/*.jsonl`` (a torn last line is ignored, as on --resume)."""
    stream, episodes = {}, []
    files = sorted((p for p in (Path(run) / "episodes").glob("*.jsonl") if p.stem.isdigit()), key=lambda p: int(p.stem))
    for p in files:
        recs = read_jsonl(p)
        head = next((r for r in recs if "episode_start" in r), {})
        lines = [r for r in recs if "step" in r and "y_over_d" in r]
        for r in lines:
            if not (isinstance(r["y_over_d"], list) and len(r["y_over_d"]) == 2):
                raise ConfigError(f"{str(p)!r}: the line of step {r['step']} has y_over_d {r['y_over_d']!r}; a step "
                                  f"line holds two displacements [Y_u/D, Y_d/D]. The step log is damaged.")
            stream.setdefault(int(r["step"]), r)
        end = next((r for r in recs if "episode_end" in r), {})
        episodes.append({"index": int(p.stem), "kind": head.get("kind", lines[0]["kind"] if lines else "?"),
                         "orphaned": any(r.get("orphaned") for r in recs), "lines": lines,
                         "last_reward": end.get("last_reward")})
    return [stream[k] for k in sorted(stream)], episodes


def _reward_rule(cfg: Cfg, y: np.ndarray, a: np.ndarray, prev_a: np.ndarray) -> np.ndarray:
    """The core's reward for each transition: y (n, window, 2) the RMS window after it, a and prev_a (n, 2)."""
    rms = np.sqrt((y ** 2).mean(1))
    r = -(cfg.reward.w_u * rms[:, 0] + cfg.reward.w_d * rms[:, 1])
    return r - cfg.reward.w_rate * ((a - prev_a) ** 2).sum(1)


def episode_buffers(src: Source, stream: list[dict], episodes: list[dict]) -> list[dict]:
    """The Minari episodes of a step log (see the module docstring): dicts of numpy arrays."""
    cfg = src.cfg
    T, W = cfg.obs.history, cfg.reward.window
    actuated = 2 if cfg.env.actuation == "fully_actuated" else 1
    pos = {int(r["step"]): i for i, r in enumerate(stream)}
    y = np.array([r["y_over_d"] for r in stream], dtype=np.float64)                         # (S, 2)
    a = np.array([r.get("action", [0.0, 0.0]) for r in stream], dtype=np.float64)          # (S, 2), clipped
    a = np.clip(a, -1.0, 1.0)
    prev = np.vstack([np.zeros((1, 2)), a[:-1]])        # the command of the tick before each measurement
    hist = np.concatenate([y, prev], axis=1)            # (S, 4): the core's history samples

    def obs(i: int) -> np.ndarray:                      # the observation the agent had at stream index i
        idx = np.clip(np.arange(i - T + 1, i + 1), 0, None)
        return hist[idx].T.reshape(-1).astype(np.float32)          # (4T,): channel blocks, oldest first

    def info(i: int) -> dict:
        r = stream[i]
        return {"y_over_d": y[i], "rpm": np.asarray(r.get("rpm", [math.nan] * 2), dtype=np.float64),
                "t_wake": float(r.get("t_wake") or math.nan), "t_obs_rx": float(r.get("t_obs_rx") or math.nan),
                "step": int(r["step"]), "obs_valid": np.asarray(r.get("obs_valid", [1, 1]), dtype=np.int64),
                "held": bool(r.get("held", False))}

    out = []
    for ep in episodes:
        if ep["kind"] == "hold" or ep["orphaned"]:
            continue
        logged = [r.get("prev", {}).get("reward") for r in ep["lines"][1:]] + [ep["last_reward"]]
        by_step = {int(r["step"]): logged[k] for k, r in enumerate(ep["lines"])}
        if src.kind == "probe":         # no agent, no reward logged: every commanded tick, the core's reward rule
            acted = [r for r in ep["lines"] if "action" in r]
        else:                           # the env's steps: the ticks the core stepped (a reset's fill logs none)
            acted = [r for r in ep["lines"] if "action" in r and by_step[int(r["step"])] is not None]
        if not acted:
            continue
        idx = [pos[int(r["step"])] for r in acted]
        nxt = [min(i + 1, len(stream) - 1) for i in idx]
        if src.kind == "probe":
            win = np.stack([y[np.clip(np.arange(j - W + 1, j + 1), 0, None)] for j in nxt])
            rewards = _reward_rule(cfg, win, a[idx], prev[idx])
        else:
            rewards = np.array([by_step[int(r["step"])] for r in acted], dtype=np.float64)
        term = np.abs(y[nxt]).max(1) > cfg.env.safety_limit
        trunc = np.zeros(len(idx), dtype=bool)
        trunc[-1] = not term[-1]
        infos = [info(idx[0])] + [info(j) for j in nxt]
        out.append({"observations": np.stack([obs(idx[0])] + [obs(j) for j in nxt]),
                    "actions": a[idx, :actuated].astype(np.float32), "rewards": rewards,
                    "terminations": term, "truncations": trunc,
                    "infos": {k: np.stack([d[k] for d in infos]) for k in infos[0]}, "log_episode": ep["index"]})
    return out


def env_kwargs(src: Source) -> dict:
    """``gymnasium.make(ENV_ID, **kwargs)`` keywords of the surrogate env that matches the source (JSON)."""
    cfg = src.cfg
    return {"actuation": cfg.env.actuation, "arrangement": cfg.env.arrangement,
            "episode_steps": cfg.env.episode_steps, "safety_limit": cfg.env.safety_limit, "seed": int(cfg.seed),
            "plant": dataclasses.asdict(src.plant), "obs": dataclasses.asdict(cfg.obs),
            "reward": dataclasses.asdict(cfg.reward)}


def default_id(run: Path) -> str:
    """``marl_viv/<run directory name>-v0`` with the characters Minari's ids allow."""
    name = "".join(c if c.isalnum() or c in "_" else "_" for c in Path(run).resolve().name) or "run"
    return f"marl_viv/{name}-v0"


def write_dataset(run: Path, out: Path | None = None, dataset_id: str | None = None) -> dict:
    """Convert ``run``'s step log into the Minari dataset ``dataset_id`` under ``out``; returns a summary. Nothing
    is left behind if it fails."""
    try:
        import minari
        from gymnasium.envs.registration import EnvSpec
        from minari.data_collector import EpisodeBuffer
    except ImportError as err:
        raise ConfigError(f"python -m marl_viv.dataset needs Minari ({err}): pip install 'marl_viv[data]'.") from None
    run = Path(run)
    dataset_id = dataset_id or default_id(run)
    try:
        minari.dataset.minari_dataset.parse_dataset_id(dataset_id)
    except (ValueError, AttributeError) as err:
        raise ConfigError(f"--id {dataset_id!r} is not a Minari dataset id ({err}); use NAMESPACE/NAME-vN, for "
                          f"example marl_viv/rig_run-v0.") from None
    src = read_source(run)
    if src.cfg.obs.clock_hz > 0:
        raise ConfigError(f"{str(run)!r} ran with obs.clock_hz={src.cfg.obs.clock_hz:g}: its observations hold a "
                          f"clock that the step log does not record, so they cannot be rebuilt exactly, and a "
                          f"dataset is written only from runs without the clock (obs.clock_hz=0, the default). "
                          f"Likely fix: record a deployment of a policy without the clock, or use the run's "
                          f"checkpoints directly.")
    stream, episodes = read_log(run)
    bufs = episode_buffers(src, stream, episodes)
    if not bufs:
        raise ConfigError(f"{str(run)!r}: the step log holds no episode of the agent (only hold or orphaned "
                          f"episodes, or none at all): nothing to convert.")
    if out is not None:
        os.environ["MINARI_DATASETS_PATH"] = str(Path(out).resolve())
    from minari.storage.datasets_root_dir import get_dataset_path

    target = get_dataset_path(dataset_id)
    if target.exists():
        raise ConfigError(f"A dataset {dataset_id!r} already exists at {str(target)!r}. Choose another --id (e.g. "
                          f"bump its version, -v1) or another --out.")
    spec = EnvSpec(id=ENV_ID, entry_point=ENTRY_POINT, kwargs=env_kwargs(src))
    buffer = [EpisodeBuffer(id=k, observations=b["observations"], actions=b["actions"], rewards=list(b["rewards"]),
                            terminations=list(b["terminations"]), truncations=list(b["truncations"]),
                            infos=b["infos"]) for k, b in enumerate(bufs)]
    cfg = src.cfg
    meta = {"source": src.kind, "run": str(run.resolve()), "rig": src.rig, "plant_overrides": src.rig_plant,
            "reward": dataclasses.asdict(cfg.reward), "actuation": cfg.env.actuation,
            "arrangement": cfg.env.arrangement, "log_episodes": [b["log_episode"] for b in bufs],
            "marl_viv_version": marl_viv.__version__, "config": to_yaml(cfg)}
    try:
        with warnings.catch_warnings():      # Minari's advice to name an e-mail, an eval env, a code link: none exists
            warnings.filterwarnings("ignore", message=r"`(author_email|eval_env|code_permalink)` is set to None")
            ds = minari.create_dataset_from_buffers(
                dataset_id, buffer, env=spec, algorithm_name=f"marl_viv {src.kind} ({cfg.train.algo})",
                author={"marl_viv"}, description=f"marl_viv step log of {run.name} ({src.kind})",
                data_format="hdf5")
        ds.storage.update_metadata({"marl_viv": meta})
    except BaseException:
        shutil.rmtree(target, ignore_errors=True)
        raise
    return {"dataset_id": dataset_id, "path": str(target), "episodes": len(bufs),
            "steps": int(sum(len(b["actions"]) for b in bufs)), "source": src.kind}


def open_dataset(spec: str, where: str = "train.imitate_dataset") -> "minari.MinariDataset":  # noqa: F821
    """A Minari dataset from an id (under ``$MINARI_DATASETS_PATH``) or a dataset folder (ConfigError otherwise)."""
    try:
        import minari
    except ImportError as err:
        raise ConfigError(f"{where} = {spec!r} needs Minari ({err}): pip install 'marl_viv[data]'.") from None
    from minari.storage.datasets_root_dir import get_dataset_path

    path = Path(spec)
    if not path.is_dir():
        path = get_dataset_path(spec) if "/" in spec or "-v" in spec else path
    data = path / "data" if (path / "data").is_dir() else path
    if not (data / "metadata.json").is_file():
        raise ConfigError(f"{where} = {spec!r} is neither a dataset folder nor a dataset id under "
                          f"{str(get_dataset_path())!r} (no metadata.json at {str(data)!r}). Write one with python -m "
                          f"marl_viv.dataset RUN, and pass its id (with MINARI_DATASETS_PATH set to its --out) or its "
                          f"folder.")
    try:
        return minari.MinariDataset(data)
    except Exception as err:       # h5py, JSON and Minari's own errors for a damaged dataset
        raise ConfigError(f"{where} = {spec!r}: the dataset at {str(data)!r} cannot be read ({type(err).__name__}: "
                          f"{str(err)[:200]}); it is damaged or truncated. Write it again with python -m "
                          f"marl_viv.dataset RUN.") from None


def imitation_pairs(cfg: Cfg, spec: str) -> tuple:
    """(observations (M, obs_dim) float32, actions (M, actuated) float32, dataset id) of every step of a dataset, for
    behaviour cloning into ``cfg``'s actor; ConfigError if its spaces are not ``cfg``'s task's."""
    import torch

    ds = open_dataset(spec)
    want_obs, want_act = (obs_blocks(cfg)[-1][2],), (2 if cfg.env.actuation == "fully_actuated" else 1,)
    got_obs, got_act = tuple(ds.observation_space.shape or ()), tuple(ds.action_space.shape or ())
    if got_obs != want_obs or got_act != want_act:
        raise ConfigError(f"train.imitate_dataset = {spec!r} has observations of shape {got_obs} and actions of shape "
                          f"{got_act}, but this task's actor takes {want_obs} and gives {want_act} (obs.history="
                          f"{cfg.obs.history}, obs.clock_hz={cfg.obs.clock_hz:g}, env.actuation="
                          f"{cfg.env.actuation!r}). Use a dataset of the same task.")
    try:
        xs, ys = [], []
        for ep in ds.iterate_episodes():
            xs.append(np.asarray(ep.observations)[:-1])
            ys.append(np.asarray(ep.actions))
    except Exception as err:
        raise ConfigError(f"train.imitate_dataset = {spec!r}: an episode cannot be read ({type(err).__name__}: "
                          f"{str(err)[:200]}); the dataset is damaged. Write it again with python -m marl_viv.dataset "
                          f"RUN.") from None
    if not xs:
        raise ConfigError(f"train.imitate_dataset = {spec!r} holds no episode: nothing to imitate.")
    x, y = np.concatenate(xs).astype(np.float32), np.concatenate(ys).astype(np.float32)
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ConfigError(f"train.imitate_dataset = {spec!r} holds non-finite observations or actions: it is "
                          f"damaged. Write it again with python -m marl_viv.dataset RUN.")
    return torch.from_numpy(x), torch.from_numpy(y), ds.spec.dataset_id


def main(argv: list[str] | None = None) -> int:
    """CLI entry point; returns the exit code."""
    ap = argparse.ArgumentParser(prog="python -m marl_viv.dataset", description=__doc__.split("\n")[0])
    ap.add_argument("run", help="a directory with a step log (RUN/episodes): rig training, probe, deployment")
    ap.add_argument("--out", default=None, help="datasets root folder (default: Minari's, $MINARI_DATASETS_PATH)")
    ap.add_argument("--id", default=None, help="dataset id NAMESPACE/NAME-vN (default: marl_viv/<run name>-v0)")
    args = ap.parse_args(argv)
    print(json.dumps(write_dataset(Path(args.run), Path(args.out) if args.out else None, args.id)))
    return 0
