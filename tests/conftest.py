"""Shared test setup: one torch thread (small kernels on 2 cores are erratic otherwise), shared fixtures."""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def plant_cfg():
    """The default plant config (compiled; the graph is shared by every test of the session)."""
    from marl_viv.config import PlantCfg

    return PlantCfg()
