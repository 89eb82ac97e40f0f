"""Shared command-line plumbing: one-paragraph errors instead of tracebacks, thread defaults."""

from __future__ import annotations

import os
import sys
from typing import Callable

from marl_viv.errors import MarlVivError


def cpu_threads(device: str = "cpu", threads: int | None = None) -> None:
    """Use one torch thread on CPU by default (small MLPs on 2 cores are 10-50x slower at random otherwise)."""
    import torch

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
