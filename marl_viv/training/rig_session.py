"""Crash-safe rig runs: the run lock, checkpoints with a verified manifest, and ``--resume`` after a SIGKILL.

- :class:`RunLock`: an flock on ``RUN/.lock`` for the life of the process (a second trainer on the same run fails).
- checkpoints: :func:`marl_viv.run_dir.store_checkpoint` with a manifest ``record`` (sha256, update, episodes,
  step-log episode index in ``checkpoints/manifest.json``; the last 3 and every 25th kept).
- :func:`prepare_resume`: truncates torn last lines of the step logs, picks the newest checkpoint whose sha256
  verifies (falling back to older ones), and marks every step-log episode after it ``orphaned`` (an appended line:
  the log itself is append-only and keeps every step); appends a ``resume`` event.
"""

from __future__ import annotations

import fcntl
import json
import os
import time
from pathlib import Path

from marl_viv.errors import ConfigError
from marl_viv.rig.steplog import read_jsonl, repair
from marl_viv.run_dir import read_manifest, sha256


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


__all__ = ["RunLock", "newest_verified", "unverified", "prepare_resume", "orphaned_steps"]
