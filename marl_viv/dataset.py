"""``python -m marl_viv.dataset``: a run's logged steps as a Minari dataset.

The entry point only; the work, its options and its docs are in :mod:`marl_viv.envs.dataset`.
"""

from __future__ import annotations

from marl_viv.cli import run_cli
from marl_viv.envs.dataset import main

__all__ = ["main"]

if __name__ == "__main__":
    run_cli(main)
