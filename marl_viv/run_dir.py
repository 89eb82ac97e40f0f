"""Run directories: resolved config, code version, checkpoints written atomically, summary.json.

Layout::

    RUN/config.yaml      the resolved configuration (python -m marl_viv.train --resume RUN reads it back)
    RUN/version.txt      marl_viv version and git commit of the code that ran
    RUN/checkpoints/     ckpt-<iteration>.pt (rsl-rl) or ckpt-<episode>.zip (sb3_ppo), newest = highest number
    RUN/events.*         TensorBoard event files
    RUN/summary.json     what the run reached
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import subprocess
import time
from pathlib import Path

import marl_viv
from marl_viv.config import to_yaml
from marl_viv.errors import ConfigError


def code_version() -> str:
    """marl_viv version plus the git commit (and '-dirty') of the source tree, if it is a git checkout."""
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=here, capture_output=True,
                                text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return f"marl_viv {marl_viv.__version__}" + (f" ({commit})" if commit else "")


def create(path: str | Path, cfg, extra: dict | None = None) -> Path:
    """Create a new run directory with config.yaml and version.txt; refuse one that already holds a run."""
    run = Path(path)
    if (run / "config.yaml").exists():
        raise ConfigError(f"--run-dir {str(run)!r} already holds a run (config.yaml exists). Use --resume {run} to "
                          f"continue it, or choose a new --run-dir.")
    (run / "checkpoints").mkdir(parents=True, exist_ok=True)
    atomic_write_text(run / "config.yaml", to_yaml(cfg))
    atomic_write_text(run / "version.txt", code_version() + "\n")
    if extra:
        atomic_write_text(run / "run.json", json.dumps(extra, indent=2))
    return run


def default_name(config_name: str, algo: str) -> Path:
    """runs/<config>-<algo>-<YYYYmmdd-HHMMSS>."""
    return Path("runs") / f"{Path(config_name).stem}-{algo}-{time.strftime('%Y%m%d-%H%M%S')}"


def atomic_write_text(path: Path, text: str) -> None:
    """Write through a temp file, fsync, os.replace, fsync the directory: a crash leaves old or new, never half."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)


def atomic_save(obj, path: Path) -> None:
    """torch.save through a temp file and os.replace (atomic on POSIX)."""
    import torch

    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)


def fsync_dir(path: Path) -> None:
    """fsync a directory: the names written into it survive a crash."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def checkpoints(run: Path, suffix: str = ".pt") -> list[Path]:
    """Checkpoints of a run, oldest first (by the number in ckpt-<n>)."""
    found = []
    for p in (Path(run) / "checkpoints").glob(f"ckpt-*{suffix}"):
        m = re.fullmatch(rf"ckpt-(\d+){re.escape(suffix)}", p.name)
        if m:
            found.append((int(m.group(1)), p))
    return [p for _, p in sorted(found)]


def latest_checkpoint(run: Path, suffix: str = ".pt") -> Path:
    """The newest checkpoint; ConfigError if the run has none."""
    ckpts = checkpoints(run, suffix)
    if not ckpts:
        raise ConfigError(f"Run {str(run)!r} has no checkpoint (checkpoints/ckpt-*{suffix}): it did not finish a "
                          f"single iteration. Start a new run instead.")
    return ckpts[-1]


RETAINED = "retained.json"        # checkpoints/: the names retention never removes (stage ends, validated bests)


KEEP_LAST, KEEP_EVERY = 3, 25    # a rig run's retention (its manifest): the newest 3 and every 25th


def sha256(path: Path) -> str:
    """The SHA-256 of a file, hex."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def manifest_path(run: Path) -> Path:
    """``RUN/checkpoints/manifest.json``: a rig run's verified checkpoints."""
    return Path(run) / "checkpoints" / "manifest.json"


def read_manifest(run: Path) -> list[dict]:
    """The manifest's entries, oldest first ([] if there is none or it is unreadable)."""
    p = manifest_path(run)
    if not p.exists():
        return []
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError:
        return []


def start_snapshot(run: Path, si: int, suffix: str) -> Path:
    """Where a judged stage (``keep_better``) keeps the policy it started from (it exists only for a judged stage)."""
    return Path(run) / "checkpoints" / f"stage-{si}-start{suffix}"


def store_start(trainer, run: Path, si: int) -> Path:
    """Keep stage ``si``'s starting policy (:func:`start_snapshot`) as :func:`store_checkpoint` writes a checkpoint
    (the trainer's atomic save, the folder fsynced); outside retention, never a resume point."""
    path = start_snapshot(run, si, trainer.suffix)
    path.parent.mkdir(parents=True, exist_ok=True)
    trainer.save(path)
    fsync_dir(path.parent)
    return path


def store_checkpoint(trainer, run: Path, extra: dict | None = None, keep: int = 0, protect: bool = False,
                     number: int | None = None, record: dict | None = None) -> Path:
    """The one checkpoint writer of every run kind: ``RUN/checkpoints/ckpt-<number><suffix>`` (``number``: the
    trainer's count by default) through the trainer's own atomic save (temp -> fsync -> ``os.replace``; an SB3
    model's JSON sidecar first), then the folder fsynced. Older ones are removed only after the new one is on disk,
    so a crash leaves a run that resumes.

    Args:
        extra: what the checkpoint records besides the model (a plan's info, a curriculum stage).
        keep, protect: retention of a surrogate run: the newest ``keep`` (0: all), every protected one (a stage's
            end or a validated best, listed in ``checkpoints/retained.json``) and every one of the manifest.
        record: a rig run's manifest fields (``update``, ``episodes``, ``log_episode``: the step-log episode current
            at the checkpoint): the file enters ``checkpoints/manifest.json`` with its sha256 (resume verifies it)
            and the manifest keeps its newest KEEP_LAST and every KEEP_EVERY-th.
    """
    ckdir = Path(run) / "checkpoints"
    ckdir.mkdir(parents=True, exist_ok=True)
    path = ckdir / f"ckpt-{trainer.count if number is None else number}{trainer.suffix}"
    trainer.save(path, extra=extra)
    fsync_dir(ckdir)
    if record is not None:
        _manifest_add(run, path, record)
        return path
    marked = retained(run)
    if protect and path.name not in marked:
        marked.add(path.name)
        atomic_write_text(ckdir / RETAINED, json.dumps(sorted(marked)))
    if keep > 0:
        marked |= {e["file"] for e in read_manifest(run)}
        drop = [p for p in checkpoints(run, trainer.suffix)[:-keep] if p.name not in marked]
        for p in drop:
            p.unlink(missing_ok=True)
            p.with_suffix(".json").unlink(missing_ok=True)      # an SB3 checkpoint's sidecar
        if drop:
            fsync_dir(ckdir)
    return path


def _manifest_add(run: Path, path: Path, record: dict) -> None:
    """Enter ``path`` into the manifest (replacing an entry of the same name) and apply the manifest's retention."""
    entries = [e for e in read_manifest(run) if e["file"] != path.name]
    entries.append({"file": path.name, "sha256": sha256(path), **record, "t_wall": time.time()})
    keep = {e["file"] for e in entries[-KEEP_LAST:]} | {e["file"] for e in entries if e["update"] % KEEP_EVERY == 0}
    for e in entries:
        if e["file"] not in keep:
            (path.parent / e["file"]).unlink(missing_ok=True)
            (path.parent / e["file"]).with_suffix(".json").unlink(missing_ok=True)
    atomic_write_text(manifest_path(run), json.dumps([e for e in entries if e["file"] in keep], indent=1))


def retained(run: Path) -> set[str]:
    """Checkpoint names that retention keeps whatever their age (``checkpoints/retained.json``)."""
    p = Path(run) / "checkpoints" / RETAINED
    return set(json.loads(p.read_text())) if p.exists() else set()


def read_json(path: Path, what: str, fix: str) -> object:
    """The JSON content of ``path``; a ConfigError naming ``what`` it is and the ``fix`` when the file cannot be read
    or parsed (a damaged or truncated file, never a traceback)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ConfigError(f"{what} {str(path)!r} is not readable JSON ({err}): it is damaged, cut short or not "
                          f"marl_viv's. {fix}") from None


# summary.json: one schema for every run kind (a plain run, a curriculum, a rig run), key -> what it holds
SUMMARY = {
    "kind": "plain, curriculum or rig",
    "algo": "the trainer (ppo, mappo, ippo, sb3_ppo)",
    "iterations": "PPO updates done",
    "episodes": "training episodes",
    "env_steps": "every env-step trained on or simulated (a population's unselected candidates included)",
    "wall_s": "the training's wall time [s]",
    "interrupted": "a signal stopped the run",
    "exit_code": "the process's exit code (0; 130/143 after a signal; 75: the rig did not come back)",
    "last_log": "the scalars of the last update",
    "stage_ends": "one record per finished stage (a plain or rig run is a one-stage curriculum)",
    "eval": "the deployment's metrics (python -m marl_viv.evaluate), a reason why there is none, or null",
}
SUMMARY_OPTIONAL = {
    "config": "the config file (a plain or rig run)",
    "curriculum": "the curriculum's name", "final_stage": "its last stage's name",
    "rig": "the rig's port", "rig_summary": "the rig's own counters file (run_summary.json)",
    "error": "why the run stopped early (a lost rig, a full disk)",
}


def write_summary(run: Path, summary: dict) -> None:
    """summary.json, atomically, in the one schema (SUMMARY; a missing count is 0, a missing eval null). A key
    outside SUMMARY and SUMMARY_OPTIONAL is a programming error (ValueError): every run kind reports alike."""
    unknown = sorted(set(summary) - set(SUMMARY) - set(SUMMARY_OPTIONAL))
    if unknown or summary.get("kind") not in ("plain", "curriculum", "rig"):
        raise ValueError(f"summary.json: keys {unknown} are not in run_dir.SUMMARY, or kind "
                         f"{summary.get('kind')!r} is not plain, curriculum or rig")
    out = {"iterations": 0, "episodes": 0, "env_steps": 0, "wall_s": 0.0, "interrupted": False, "exit_code": 0,
           "last_log": {}, "stage_ends": [], "eval": None, **summary}
    atomic_write_text(Path(run) / "summary.json", json.dumps(out, indent=2, default=float))
