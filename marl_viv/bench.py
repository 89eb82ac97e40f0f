"""``python -m marl_viv.bench``: speed and learning figures, each against a baseline measured in the same run.

The entry point only; the work, its options and its docs are in :mod:`marl_viv.experiments.bench`.
"""

from __future__ import annotations

from marl_viv.cli import run_cli
from marl_viv.experiments.bench import main

__all__ = ["main"]

if __name__ == "__main__":
    run_cli(main)
