"""Crash-safe rig runs: the run lock, checkpoints with a verified manifest, and ``--resume`` after a SIGKILL.

- :class:`RunLock`: an flock on ``RUN/.lock`` for the life of the process (a second trainer on the same run fails).
- :func:`write_checkpoint`: the trainer's file through temp -> fsync -> ``os.replace`` -> directory fsync, then
  ``checkpoints/manifest.json`` (sha256, update, episodes, step-log episode index) the same way; keeps the last 3
  and every 25th.
- :func:`prepare_resume`: truncates torn last lines of the step logs, picks the newest checkpoint whose sha256
  verifies (falling back to older ones), and marks every step-log episode after it ``orphaned`` (an appended line:
  the log itself is append-only and keeps every step); appends a ``resume`` event.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import time
from pathlib import Path

from marl_viv.errors import ConfigError
from marl_viv.run_dir import fsync_dir
from marl_viv.rig.steplog import read_jsonl, repair

KEEP_LAST, KEEP_EVERY = 3, 25


class RunLock:
    """An exclusive flock on RUN/.lock; ConfigError if another process holds it."""

    def __init__(self, run: Path):
        self.path = Path(run) / ".lock"
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self.fd)
            raise ConfigError(f"Run {str(run)!r} is in use by another marl_viv process (its .lock is held). Stop "
                              f"that process first; two trainers must never drive one rig run.") from None

    def release(self) -> None:
        """Release the lock (idempotent)."""
        if self.fd is not None:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None


def sha256(path: Path) -> str:
    """The SHA-256 of a file, hex."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def manifest_path(run: Path) -> Path:
    return Path(run) / "checkpoints" / "manifest.json"


def read_manifest(run: Path) -> list[dict]:
    p = manifest_path(run)
    if not p.exists():
        return []
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError:
        return []


def _atomic_json(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(json.dumps(obj, indent=1))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)


def write_checkpoint(save, run: Path, update: int, episodes: int, log_episode: int, suffix: str) -> Path:
    """Write one checkpoint crash-safely.

    Args:
        save: ``save(path)`` writes the trainer's file (an SB3 zip or a torch .pt) to ``path``.
        update: PPO updates done; episodes: training episodes trained on; log_episode: the step-log episode index
            current at the checkpoint (every log episode after it is orphaned on resume).
        suffix: ".zip" or ".pt".
    """
    ckdir = Path(run) / "checkpoints"
    ckdir.mkdir(parents=True, exist_ok=True)
    final = ckdir / f"ckpt-{update}{suffix}"
    tmp = ckdir / f"ckpt-{update}.tmp{suffix}"
    save(tmp)
    with open(tmp, "rb+") as f:
        os.fsync(f.fileno())
    side = tmp.with_suffix(".json")       # an SB3 checkpoint's sidecar (its counters and curriculum record)
    if side.exists():
        os.replace(side, final.with_suffix(".json"))
    os.replace(tmp, final)
    fsync_dir(ckdir)
    entries = [e for e in read_manifest(run) if e["file"] != final.name]
    entries.append({"file": final.name, "sha256": sha256(final), "update": update, "episodes": episodes,
                    "log_episode": log_episode, "t_wall": time.time()})
    keep = {e["file"] for e in entries[-KEEP_LAST:]} | {e["file"] for e in entries if e["update"] % KEEP_EVERY == 0}
    for e in entries:
        if e["file"] not in keep:
            (ckdir / e["file"]).unlink(missing_ok=True)
            (ckdir / e["file"]).with_suffix(".json").unlink(missing_ok=True)
    entries = [e for e in entries if e["file"] in keep]
    _atomic_json(manifest_path(run), entries)
    return final


def newest_verified(run: Path) -> dict | None:
    """The newest manifest entry whose file exists and whose sha256 matches (None if there is none)."""
    ckdir = Path(run) / "checkpoints"
    for e in reversed(read_manifest(run)):
        p = ckdir / e["file"]
        if p.exists() and sha256(p) == e["sha256"]:
            return {**e, "path": str(p)}
    return None


def unverified(run: Path) -> set[str]:
    """Names of the manifest's checkpoints whose file is missing or no longer matches its sha256."""
    ckdir = Path(run) / "checkpoints"
    return {e["file"] for e in read_manifest(run)
            if not (ckdir / e["file"]).exists() or sha256(ckdir / e["file"]) != e["sha256"]}


def prepare_resume(run: Path) -> tuple[dict | None, list[int]]:
    """Repair the step logs, choose the checkpoint, mark the orphans. Returns (checkpoint entry or None, orphans)."""
    run = Path(run)
    eps = sorted((run / "episodes").glob("*.jsonl"))
    for p in eps:
        repair(p)
    repair(run / "events.jsonl")
    ck = newest_verified(run)
    after = -1 if ck is None else int(ck["log_episode"])
    orphans = []
    for p in eps:
        idx = int(p.stem)
        if idx <= after:
            continue
        recs = read_jsonl(p)
        if recs and recs[-1].get("orphaned"):
            orphans.append(idx)
            continue
        steps = sum(1 for r in recs if "step" in r)
        with open(p, "a") as f:
            f.write(json.dumps({"orphaned": True, "reason": "resume", "steps": steps}) + "\n")
            f.flush()
            os.fsync(f.fileno())
        orphans.append(idx)
    with open(run / "events.jsonl", "a") as f:
        f.write(json.dumps({"event": "resume", "t_wall": time.time(), "checkpoint": ck and ck["file"],
                            "orphaned_episodes": orphans}) + "\n")
        f.flush()
        os.fsync(f.fileno())
    return ck, orphans


def orphaned_steps(run: Path) -> int:
    """Steps in step-log episodes marked orphaned."""
    total = 0
    for p in sorted((Path(run) / "episodes").glob("*.jsonl")):
        recs = read_jsonl(p)
        if recs and recs[-1].get("orphaned"):
            total += sum(1 for r in recs if "step" in r)
    return total


__all__ = ["RunLock", "write_checkpoint", "newest_verified", "unverified", "prepare_resume", "orphaned_steps", "sha256"]
