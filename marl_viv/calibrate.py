"""``python -m marl_viv.calibrate``: the uncontrolled response of the surrogate, as the experiment measured it.

The entry point only; the work, its options and its docs are in :mod:`marl_viv.sysid.calibrate`.
"""

from __future__ import annotations

from marl_viv.cli import run_cli
from marl_viv.sysid.calibrate import main

__all__ = ["main"]

if __name__ == "__main__":
    run_cli(main)
