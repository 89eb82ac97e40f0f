"""``python -m marl_viv.study``: the reference paper's experiments on the surrogate, as independent trials.

The entry point only; the work, its options and its docs are in :mod:`marl_viv.experiments.study`.
"""

from __future__ import annotations

from marl_viv.cli import run_cli
from marl_viv.experiments.study import main

__all__ = ["main"]

if __name__ == "__main__":
    run_cli(main)
