"""Crash-safe step logs of a rig run (docs/rig.md).

``RUN/episodes/NNNNN.jsonl`` holds one JSON line per control tick of one physical episode (a training episode, or a
``hold`` segment while the learner updates); ``RUN/events.jsonl`` holds events (aborts, reconnects, reboots,
resumes, orphans). Every line is written and flushed by the control loop itself the moment its tick's command goes
out (a few microseconds into the page cache: a process crash, SIGKILL included, loses no executed step); a
background thread fsyncs every ``fsync_every`` lines and at each episode end, so the slow part never runs on the
control thread (a power cut loses at most that much). A write error (ENOSPC, EIO) is raised to the control loop,
which DISARMs first.

:func:`repair` truncates a torn last line (what a crash in mid-write leaves) before a resumed run appends.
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
    """``open_episode(index, meta)``, ``write(record)``, ``end_episode()``, ``event(kind, ...)``, ``close()``.

    Args:
        run: the run directory; fsync_every: lines between fsyncs; opener: ``open`` (tests pass a failing one).
    """

    def __init__(self, run: Path, fsync_every: int = 50, opener=open):
        self.dir = Path(run) / "episodes"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.events_path = Path(run) / "events.jsonl"
        self.fsync_every, self.opener = fsync_every, opener
        self.lock = threading.Lock()
        self.error: OSError | None = None
        self.lines = 0            # step lines written and flushed
        self.fsync_s: list[float] = []
        self._f = None
        self._since_sync = 0
        self._q: queue.Queue = queue.Queue()
        self._t = threading.Thread(target=self._fsync_loop, name="rig-fsync", daemon=True)
        self._t.start()

    def path(self, index: int) -> Path:
        """The file of episode ``index``."""
        return self.dir / f"{index:05d}.jsonl"

    def _line(self, f, obj: dict) -> None:
        f.write(json.dumps(obj) + "\n")
        f.flush()

    def open_episode(self, index: int, meta: dict) -> None:
        """Start the file of physical episode ``index`` (the previous one is fsynced and closed off-thread)."""
        with self.lock:
            self._raise()
            old, self._f = self._f, None
            if old is not None:
                self._q.put(("close", old))
            try:
                self._f = self.opener(self.path(index), "a")
                self._line(self._f, {"episode_start": index, **meta})
            except OSError as err:
                self.error = err
                raise

    def write(self, record: dict) -> None:
        """Write and flush one step line now (raises the first write error, then on every call)."""
        with self.lock:
            self._raise()
            if self._f is None:
                raise OSError("step record with no open episode file")
            try:
                self._line(self._f, record)
            except OSError as err:
                self.error = err
                raise
            self.lines += 1
            self._since_sync += 1
            if self._since_sync >= self.fsync_every:
                self._since_sync = 0
                self._q.put(("sync", self._f))

    def write_meta(self, record: dict) -> None:
        """A non-step line (an episode end) in the current file, written and flushed now."""
        with self.lock:
            self._raise()
            if self._f is not None:
                try:
                    self._line(self._f, record)
                except OSError as err:
                    self.error = err
                    raise

    def end_episode(self) -> None:
        """Close the current episode's file (fsynced by the background thread)."""
        with self.lock:
            if self._f is not None:
                self._since_sync = 0
                self._q.put(("sync", self._f))

    def event(self, kind: str, **fields) -> None:
        """Append one event line to events.jsonl (flushed now, fsynced off-thread)."""
        with self.lock:
            try:
                with self.opener(self.events_path, "a") as f:
                    self._line(f, {"event": kind, "t_wall": time.time(), **fields})
            except OSError as err:
                self.error = self.error or err

    def flush(self, timeout: float = 10.0) -> None:
        """fsync everything written so far (waits for the fsync thread)."""
        done = threading.Event()
        with self.lock:
            if self._f is not None:
                self._q.put(("sync", self._f))
        self._q.put(("mark", done))
        done.wait(timeout)
        self._raise()

    def close(self) -> None:
        """Flush, fsync and close everything."""
        with self.lock:
            if self._f is not None:
                self._q.put(("close", self._f))
                self._f = None
        self._q.put(("stop", None))
        self._t.join(timeout=10.0)

    def _raise(self) -> None:
        if self.error is not None:
            raise self.error

    def _fsync_loop(self) -> None:
        while True:
            kind, obj = self._q.get()
            try:
                if kind in ("sync", "close"):
                    t = time.perf_counter()
                    os.fsync(obj.fileno())
                    self.fsync_s.append(time.perf_counter() - t)
                    if kind == "close":
                        obj.close()
                elif kind == "mark":
                    try:
                        if self.events_path.exists():
                            fd = os.open(self.events_path, os.O_RDONLY)
                            os.fsync(fd)
                            os.close(fd)
                    finally:
                        obj.set()
                elif kind == "stop":
                    return
            except (OSError, ValueError) as err:      # ValueError: a file closed under us at shutdown
                if isinstance(err, OSError):
                    self.error = self.error or err


__all__ = ["StepLog", "repair", "read_jsonl"]
