"""Crash-safe step logs of a rig run (rig-protocol.md §3 "Logs and crash-resume").

``RUN/episodes/NNNNN.jsonl`` holds one JSON line per control tick of one physical episode (a training episode, or a
``hold`` segment while the learner updates); ``RUN/events.jsonl`` holds events (aborts, reconnects, reboots,
resumes, orphans). Every line is written and flushed at once, from a writer thread (a process crash loses nothing
the loop handed over); the file is fsynced every ``fsync_every`` lines and at each episode end (a power cut loses at
most that much). A write error (ENOSPC, EIO) is kept and re-raised to the control loop, which DISARMs first.

:func:`repair` truncates a torn last line (what a SIGKILL in mid-write leaves) before a resumed run appends.
"""

from __future__ import annotations

import json
import os
import queue
import threading
import time
from pathlib import Path


def repair(path: Path) -> int:
    """Truncate a torn (unterminated) last line of a JSONL file; returns the bytes removed."""
    if not path.exists():
        return 0
    data = path.read_bytes()
    if not data or data.endswith(b"\n"):
        return 0
    keep = data.rfind(b"\n") + 1
    with open(path, "r+b") as f:
        f.truncate(keep)
        f.flush()
        os.fsync(f.fileno())
    return len(data) - keep


def read_jsonl(path: Path) -> list[dict]:
    """The records of a JSONL file (a torn last line is ignored)."""
    out = []
    for line in Path(path).read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    return out


class StepLog:
    """The writer thread. ``open_episode(index, meta)``, ``write(record)``, ``end_episode()``, ``event(...)``.

    Args:
        run: the run directory; fsync_every: lines between fsyncs; opener: ``open`` (tests pass a failing one).
    """

    def __init__(self, run: Path, fsync_every: int = 50, opener=open):
        self.dir = Path(run) / "episodes"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.events_path = Path(run) / "events.jsonl"
        self.fsync_every, self.opener = fsync_every, opener
        self.q: queue.Queue = queue.Queue()
        self.error: OSError | None = None
        self.lines = 0            # step lines written and flushed
        self.handed = 0           # step lines handed to the writer
        self.fsync_s: list[float] = []
        self._f = None
        self._since_sync = 0
        self._t = threading.Thread(target=self._run, name="rig-steplog", daemon=True)
        self._t.start()

    def path(self, index: int) -> Path:
        return self.dir / f"{index:05d}.jsonl"

    # -- producer side (the control loop): never blocks on I/O -------------------------------------------------
    def open_episode(self, index: int, meta: dict) -> None:
        self.q.put(("open", index, meta))

    def write(self, record: dict) -> None:
        if self.error is not None:
            raise self.error
        self.handed += 1
        self.q.put(("step", record))

    def end_episode(self) -> None:
        self.q.put(("end",))

    def event(self, kind: str, **fields) -> None:
        self.q.put(("event", {"event": kind, "t_wall": time.time(), **fields}))

    def flush(self, timeout: float = 5.0) -> None:
        """Wait until everything handed over is written (and fsynced)."""
        done = threading.Event()
        self.q.put(("sync", done))
        done.wait(timeout)
        if self.error is not None:
            raise self.error

    def close(self) -> None:
        self.q.put(("close",))
        self._t.join(timeout=10.0)

    # -- the writer thread ---------------------------------------------------------------------------------
    def _sync(self) -> None:
        if self._f is not None and self._since_sync:
            t = time.perf_counter()
            os.fsync(self._f.fileno())
            self.fsync_s.append(time.perf_counter() - t)
            self._since_sync = 0

    def _run(self) -> None:
        while True:
            item = self.q.get()
            try:
                kind = item[0]
                if kind == "open":
                    self._sync()
                    if self._f is not None:
                        self._f.close()
                    self._f = self.opener(self.path(item[1]), "a")
                    self._f.write(json.dumps({"episode_start": item[1], **item[2]}) + "\n")
                    self._f.flush()
                    self._since_sync += 1
                elif kind == "step":
                    if self._f is None:
                        raise OSError("step record with no open episode file")
                    self._f.write(json.dumps(item[1]) + "\n")
                    self._f.flush()
                    self.lines += 1
                    self._since_sync += 1
                    if self._since_sync >= self.fsync_every:
                        self._sync()
                elif kind == "end":
                    self._sync()
                elif kind == "event":
                    with self.opener(self.events_path, "a") as f:
                        f.write(json.dumps(item[1]) + "\n")
                        f.flush()
                        os.fsync(f.fileno())
                elif kind == "sync":
                    self._sync()
                    item[1].set()
                elif kind == "close":
                    self._sync()
                    if self._f is not None:
                        self._f.close()
                    return
            except OSError as err:          # ENOSPC, EIO: keep it for the control loop, keep draining
                self.error = self.error or err
                if kind == "sync":
                    item[1].set()
                if kind == "close":
                    return


__all__ = ["StepLog", "repair", "read_jsonl"]
