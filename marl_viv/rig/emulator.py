"""A handle on the device emulator process (marl_viv.rig.emulator_process): start it on a pty, talk to its control
channel, stop it. Used by ``--rig emulator``, the rig bench and the tests."""

from __future__ import annotations

import dataclasses
import json
import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

from marl_viv.config import PlantCfg, RigCfg
from marl_viv.errors import RigError


class EmulatorProcess:
    """The device emulator (marl_viv.rig.emulator_process) in its own process, on a pty under the symlink ``link``.

    ``control(op, **kw)`` sends one control line and returns the emulator's reply (see the emulator's docstring).
    """

    def __init__(self, link: Path, plant_cfg: PlantCfg, rig: RigCfg, seed: int = 0, extra: dict | None = None,
                 timeout_s: float = 300.0):
        self.link = Path(link)
        spec = {"link": str(self.link), "plant": dataclasses.asdict(plant_cfg), "rig": dataclasses.asdict(rig),
                "seed": seed, **(extra or {})}
        self.spec_path = self.link.with_name(self.link.name + ".spec.json")
        self.spec_path.write_text(json.dumps(spec))
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        self.proc = subprocess.Popen([sys.executable, "-m", "marl_viv.rig.emulator_process", "--spec",
                                      str(self.spec_path)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True, env=env, start_new_session=True)
        self.lines: queue.Queue = queue.Queue()
        self._id = 0
        self._t = threading.Thread(target=self._pump, daemon=True)
        self._t.start()
        self.wait_event("ready", timeout_s)

    def _pump(self) -> None:
        for line in self.proc.stdout:
            try:
                self.lines.put(json.loads(line))
            except json.JSONDecodeError:
                pass
        self.lines.put({"event": "exit"})

    def wait_event(self, name: str, timeout_s: float = 10.0) -> dict:
        """The next event ``name`` the emulator reports on stdout (within ``timeout_s``)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                msg = self.lines.get(timeout=max(0.01, end - time.monotonic()))
            except queue.Empty:
                break
            if msg.get("event") == name:
                return msg
            if msg.get("event") == "exit":
                raise RigError(f"The device emulator exited (code {self.proc.poll()}) before '{name}'.")
        raise RigError(f"The device emulator did not report '{name}' within {timeout_s:.0f} s.")

    def send(self, op: str, **kw) -> None:
        """Send one control line without waiting for the reply (fault injection while a host is stepping)."""
        self.proc.stdin.write(json.dumps({"op": op, **kw}) + "\n")
        self.proc.stdin.flush()

    def control(self, op: str, timeout_s: float = 10.0, **kw) -> dict:
        """Send one control line and return the emulator's reply to it (matched by id)."""
        self._id += 1
        self.proc.stdin.write(json.dumps({"op": op, "id": self._id, **kw}) + "\n")
        self.proc.stdin.flush()
        name = "stats" if op == "stats" else "ok"
        end = time.monotonic() + timeout_s
        while True:
            msg = self.wait_event(name, max(0.01, end - time.monotonic()))
            if msg.get("id") == self._id:
                return msg

    def close(self) -> None:
        """Stop the emulator process and remove its link."""
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write('{"op": "quit"}\n')
                self.proc.stdin.flush()
                self.proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired, ValueError):
                self.proc.kill()
                self.proc.wait()


__all__ = ["EmulatorProcess"]
