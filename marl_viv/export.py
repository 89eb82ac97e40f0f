"""``python -m marl_viv.export``: one self-contained policy file per run, for a rig PC without marl_viv.

The entry point only; the work, its options and its docs are in :mod:`marl_viv.deploy.export`.
"""

from __future__ import annotations

from marl_viv.cli import run_cli
from marl_viv.deploy.export import main

__all__ = ["main"]

if __name__ == "__main__":
    run_cli(main)
