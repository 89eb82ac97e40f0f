"""``python -m marl_viv.compare``: centralised vs joint vs independent policies on the fully actuated task.

The entry point only; the work, its options and its docs are in :mod:`marl_viv.experiments.compare`.
"""

from __future__ import annotations

from marl_viv.cli import run_cli
from marl_viv.experiments.compare import main

__all__ = ["main"]

if __name__ == "__main__":
    run_cli(main)
