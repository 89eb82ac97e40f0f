"""``python -m marl_viv.identify``: fit the surrogate's uncertain parameters to a probe run's logs.

The entry point only; the work, its options and its docs are in :mod:`marl_viv.sysid.identify`.
"""

from __future__ import annotations

from marl_viv.cli import run_cli
from marl_viv.sysid.identify import main

__all__ = ["main"]

if __name__ == "__main__":
    run_cli(main)
