"""Shared command-line plumbing: one-paragraph errors instead of tracebacks, thread defaults."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

from marl_viv.errors import ConfigError, MarlVivError


def check_device(device: str, key: str = "train.device") -> None:
    """A ConfigError unless ``device`` is cpu, or cuda / cuda:N with that GPU present in this torch build."""
    import torch

    dev = str(device)
    if dev == "cpu":
        return
    if not re.fullmatch(r"cuda(:\d+)?", dev):
        raise ConfigError(f"{key}={dev!r} is not a device marl_viv runs on. Allowed: cpu, cuda or cuda:N (N the "
                          f"GPU index). Likely fix: {key}=cpu, or {key}=cuda on a machine with an NVIDIA GPU.")
    if not torch.cuda.is_available():
        why = ("this torch build has no CUDA support" if torch.version.cuda is None else
               "torch sees no CUDA GPU on this machine")
        raise ConfigError(f"{key}={dev!r}, but {why} (torch {torch.__version__}). Allowed here: cpu. Likely fix: "
                          f"drop the device setting to train on the CPU, or install a CUDA build of torch on a "
                          f"machine with an NVIDIA GPU.")
    index = int(dev.split(":")[1]) if ":" in dev else 0
    if index >= torch.cuda.device_count():
        raise ConfigError(f"{key}={dev!r}, but this machine has {torch.cuda.device_count()} CUDA GPU(s), indices "
                          f"0..{torch.cuda.device_count() - 1}. Likely fix: {key}=cuda:0.")


def cpu_threads(device: str = "cpu", threads: int | None = None, key: str = "train.device") -> None:
    """Check the device (check_device), and use one torch thread on CPU by default (small MLPs on 2 cores are
    10-50x slower at random otherwise)."""
    import torch

    check_device(device, key)
    if str(device).startswith("cpu"):
        torch.set_num_threads(int(threads or os.environ.get("MARL_VIV_THREADS", 1)))


def run_cli(main: Callable[[list[str] | None], int | None], argv: list[str] | None = None) -> None:
    """Run ``main(argv)`` and exit with its code; a MarlVivError becomes ``error: <paragraph>`` and exit 2."""
    try:
        code = main(argv)
    except MarlVivError as err:
        print(f"error: {err}", file=sys.stderr)   # one paragraph, one line: easy to read and to grep
        sys.exit(2)
    sys.exit(code or 0)


def run_module(args: list[str], log: Path, check: bool = True, append: bool = False,
               own_source: bool = False) -> tuple[int, float]:
    """Run ``python -m ARGS`` with one torch thread, its stdout and stderr into the file ``log``: the one way the
    benches and the study start a job in its own process.

    Args:
        check: a RuntimeError (naming the command, its exit code and the log's tail) on a non-zero exit.
        append: append to ``log`` (a resumed trial's log goes on) instead of writing it anew.
        own_source: put the source tree of this very package first on PYTHONPATH (a Ray worker runs in a
            directory of its own, where an uninstalled checkout would not be importable).

    Returns:
        (exit code, wall time [s]).
    """
    env = dict(os.environ, OMP_NUM_THREADS="1")
    if own_source:
        root = str(Path(__file__).resolve().parents[1])
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
    t0 = time.time()
    with open(log, "a" if append else "w") as out:
        code = subprocess.run([sys.executable, "-m", *args], stdout=out, stderr=subprocess.STDOUT, env=env).returncode
    if check and code != 0:
        tail = Path(log).read_text(errors="replace")[-1500:]
        raise RuntimeError(f"python -m {' '.join(args)} failed ({code}); see {log}: {tail}")
    return code, time.time() - t0


class StopFlag:
    """SIGINT/SIGTERM set a flag; the trainer stops after the current iteration. A second signal exits at once."""

    def __init__(self) -> None:
        self.signum = None
        self.on_signal = None      # the rig: end the episode at the next tick and DISARM
        self._old = {s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)}

    def _handle(self, signum, frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum
        if self.on_signal is not None:
            self.on_signal()
        print("\nstopping after this iteration (signal again to abort without a checkpoint)", file=sys.stderr)

    def restore(self) -> None:
        """Put back the signal handlers that were there before."""
        for s, h in self._old.items():
            signal.signal(s, h)


class NoStop:
    """A stop flag that is never set (library use: benchmarks, the comparison, tests)."""

    signum = None
