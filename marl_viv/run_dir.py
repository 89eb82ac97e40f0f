"""Run directories: resolved config, code version, checkpoints written atomically, summary.json.

Layout::

    RUN/config.yaml      the resolved configuration (python -m marl_viv.train --resume RUN reads it back)
    RUN/version.txt      marl_viv version and git commit of the code that ran
    RUN/checkpoints/     ckpt-<iteration>.pt (rsl-rl) or ckpt-<episode>.zip (sb3_ppo), newest = highest number
    RUN/events.*         TensorBoard event files
    RUN/summary.json     what the run reached
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import time
from pathlib import Path

from marl_viv.config import to_yaml
from marl_viv.errors import ConfigError


def code_version() -> str:
    """marl_viv version plus the git commit (and '-dirty') of the source tree, if it is a git checkout."""
    import marl_viv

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


def store_checkpoint(trainer, run: Path, extra: dict, keep: int, protect: bool = False) -> Path:
    """Write ``RUN/checkpoints/ckpt-<count><suffix>`` (atomically, through the trainer's ``save``), then apply the
    retention rule: the newest ``keep`` checkpoints (0: all), every protected one (``protect``: a stage's end or a
    validated best) and every rig checkpoint of ``manifest.json`` (the rig session keeps its own crash-safe set).
    Older ones are removed only after the new one is on disk, so a crash leaves a run that resumes."""
    ckdir = Path(run) / "checkpoints"
    ckdir.mkdir(parents=True, exist_ok=True)
    path = ckdir / f"ckpt-{trainer.count}{trainer.suffix}"
    trainer.save(path, extra=extra)
    marked = retained(run)
    if protect and path.name not in marked:
        marked.add(path.name)
        atomic_write_text(ckdir / RETAINED, json.dumps(sorted(marked)))
    if keep > 0:
        rig = ckdir / "manifest.json"
        marked |= {e["file"] for e in json.loads(rig.read_text())} if rig.exists() else set()
        drop = [p for p in checkpoints(run, trainer.suffix)[:-keep] if p.name not in marked]
        for p in drop:
            p.unlink(missing_ok=True)
            p.with_suffix(".json").unlink(missing_ok=True)      # an SB3 checkpoint's sidecar
        if drop:
            fsync_dir(ckdir)
    return path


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


def write_summary(run: Path, summary: dict) -> None:
    """summary.json, atomically."""
    atomic_write_text(Path(run) / "summary.json", json.dumps(summary, indent=2, default=float))
