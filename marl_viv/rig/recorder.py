"""The rig loop's record keeping: physical episodes and their kinds, one step-log line per tick, and what a line
learns only after it was written (docs/rig.md).

:class:`EpisodeRecorder` numbers the physical episodes (``train`` episodes of the agent and ``hold`` episodes while
the learner updates), opens each episode's file with its first line (no empty files), writes one line per executed
tick before the loop sleeps, and carries the previous tick's reward and command confirmation in the next line, so
that no line waits. A failed write goes to ``on_disk_failure`` (the plant DISARMs first, then raises DiskError).
"""

from __future__ import annotations

import dataclasses
import gc
import shutil
import time
from pathlib import Path
from typing import Callable


class EpisodeRecorder:
    """The step log of one rig process.

    Args:
        log: a :class:`marl_viv.rig.steplog.StepLog` (None: count lines, write nothing); run: the run directory.
        min_free_gib: the free space an episode end checks for; counters, timing: the plant's; link: the
            :class:`marl_viv.rig.link.RigLink` (command confirmations, frame counters); event: the plant's event
            logger; on_disk_failure: ``OSError -> None`` (never returns: raises DiskError).
        first_episode: the index of the first episode (default: after the run's last one).
    """

    def __init__(self, log, run: Path | None, min_free_gib: float, counters: dict, timing: dict, link,
                 event: Callable, on_disk_failure: Callable, first_episode: int | None = None):
        self.log, self.run, self.min_free_gib = log, run, min_free_gib
        self.counters, self.timing, self.link, self.event = counters, timing, link, event
        self.on_disk_failure = on_disk_failure
        self.episode_index = first_episode if first_episode is not None else self._next_index()
        self.train_episode = 0       # agent episodes finished in this process
        self.prev_reward: float | None = None
        self._prev_cmd: tuple | None = None
        self._last_dev_cmd = None
        self._held_before = False
        self.open_episode("train")

    def _next_index(self) -> int:
        if self.run is None:
            return 0
        idx = [int(p.stem) for p in (self.run / "episodes").glob("*.jsonl") if p.stem.isdigit()]
        return max(idx) + 1 if idx else 0

    def open_episode(self, kind: str) -> None:
        """Start a physical episode of ``kind`` ("train" or "hold"); its file is created with its first line."""
        self.kind = kind
        self.ep_steps = 0
        self.ep_overruns = 0
        self.written = False
        if kind == "train":
            gc.disable()          # no collector pauses inside a controlled episode (docs/rig.md, timing)
        else:
            if not self._held_before:
                # what the learner built since connecting (its imports and models) leaves the collector too: the
                # first collection would scan all of it, holding the GIL while the hold's thread waits to command
                # (a 25 to 69 ms generation-0 collection on the first hold)
                self._held_before = True
                gc.freeze()
            gc.enable()           # young generations only: everything older was frozen at connect

    def next_episode(self, kind: str) -> None:
        """End the current episode (if anything was logged in it) and open the next one."""
        if not self.written:       # nothing was logged in this one: it simply changes its kind
            self.open_episode(kind)
            return
        if self.log is not None:
            self.log.end_episode()
            if self.run is not None and shutil.disk_usage(self.run).free / 2 ** 30 < self.min_free_gib:
                self.on_disk_failure(OSError(f"less than rig.min_free_gib = {self.min_free_gib} GiB free"))
            # the counters so far, so that a process killed later still leaves them (run_summary.json is
            # written at a clean exit only)
            c = dict(self.counters)
            c["frames"] = {**dataclasses.asdict(self.link.counters), **vars(self.link.decoder.counters)}
            self.event("counters", **c)
        self.episode_index += 1
        self.open_episode(kind)

    def end_train_episode(self, last_step: int) -> None:
        """The agent's episode ended at step ``last_step``: its closing line, then the next episode."""
        if self.log is not None and self.written:
            self.line({"episode_end": self.episode_index, "end_step": last_step, "last_reward": self.prev_reward})
            self.prev_reward = None
        self.train_episode += 1
        self.next_episode("train")

    def _prev_info(self) -> dict:
        """What arrived for the previous line since it was written: its reward and its command's confirmation
        (the first TLM with cmd_seq >= it)."""
        out = {}
        if self.prev_reward is not None:
            out["reward"] = self.prev_reward
        seq = self._prev_cmd
        if seq is not None:
            ack = self.link.acks.get(seq[0])
            if ack is not None:
                out["t_cmd_ack"], out["t_cmd_dev_us"] = ack
                self.timing["rtt_ms"].append((ack[0] - seq[1]) * 1e3)
                if self._last_dev_cmd is not None:
                    self.timing["cmd_dev_dt_ms"].append(((ack[1] - self._last_dev_cmd) & 0xFFFFFFFF) / 1e3)
                self._last_dev_cmd = ack[1]
        return out

    def tick(self, rec: dict) -> None:
        """Write one executed tick's line now, in the physical episode whose command it carries."""
        rec["episode"], rec["kind"] = self.episode_index, self.kind
        prev = self._prev_info()
        if prev:
            rec["prev"] = prev
        self.prev_reward = None
        self._prev_cmd = (rec["cmd_seq"], rec["t_cmd_tx"]) if "cmd_seq" in rec else None
        self.counters["steps_executed"] += 1
        self.line(rec, step=True)

    def line(self, rec: dict, step: bool = False) -> None:
        """Write a line (a tick's with ``step``, else a meta line), opening the episode's file first."""
        if not self.written:
            self.written = True
            self.counters["physical_episodes"] += 1
            if self.log is not None:
                try:
                    self.log.open_episode(self.episode_index, {"kind": self.kind, "train_episode": self.train_episode,
                                                               "t_wall": time.time()})
                except OSError as err:
                    self.on_disk_failure(err)
        if self.log is None:
            self.counters["steps_logged"] += int(step)
            return
        try:
            self.log.write(rec) if step else self.log.write_meta(rec)
        except OSError as err:
            self.on_disk_failure(err)


__all__ = ["EpisodeRecorder"]
