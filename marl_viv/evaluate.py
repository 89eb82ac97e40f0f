"""``python -m marl_viv.evaluate``: deploy the frozen policy as the paper did, write eval.json and figures.

The entry point only; the work, its options and its docs are in :mod:`marl_viv.deploy.evaluate`.
"""

from __future__ import annotations

from marl_viv.cli import run_cli
from marl_viv.deploy.evaluate import main

__all__ = ["main"]

if __name__ == "__main__":
    run_cli(main)
