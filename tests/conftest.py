"""Shared test setup: one torch thread (small kernels on 2 cores are erratic otherwise), shared fixtures, and the
lock that keeps real-time rig tests alone on the machine when the suite runs on several workers (pytest-xdist)."""

import fcntl
import os
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)

# Tests that run the device emulator in (scaled) real time or time a loop: a second worker's training beside them
# turns scheduling stalls into spurious watchdog aborts, so each runs alone (every other worker waits between tests)
ALONE_MODULES = {"test_rig_pty", "test_rig_train", "test_rig_probe", "test_rig_twins", "test_sim_to_real",
                 "test_dataset"}
ALONE_TESTS = {"test_bench_transfer_summary_counts_seeds_and_compares_identified_with_nominal",
               "test_bench_transfer_underactuated_rig_stage_is_the_main_jobs_task",
               "test_bench_transfer_tuned_is_the_nominal_pretraining_refit_on_the_identified_plant",
               "test_evaluate_from_the_file_alone_on_surrogate_and_emulator",
               "test_bad_policy_arguments_are_clear_errors",
               "test_the_cli_on_an_emulator_probe_writes_a_plant_file_that_train_takes",
               "test_unknown_algo_and_rig_are_clear_errors",
               "test_the_write_timeout_stays_in_real_time_at_a_time_scale"}


def runs_alone(item) -> bool:
    """Whether a test must have the machine to itself (see ALONE_MODULES)."""
    return item.module.__name__.rsplit(".", 1)[-1] in ALONE_MODULES or item.originalname in ALONE_TESTS


@pytest.fixture(autouse=True)
def _machine_share(request):
    """A readers-writer lock over the workers of one xdist run: an ordinary test holds it shared, a test that must
    run alone holds it exclusive. A turnstile taken first gives the exclusive side priority, so a waiting rig test
    is not starved by a stream of short tests on the other worker. Without xdist: nothing."""
    uid = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if uid is None:
        yield
        return
    base = Path(tempfile.gettempdir()) / f"marl_viv-tests-{uid}"
    alone = runs_alone(request.node)
    with open(f"{base}.turnstile", "a") as gate, open(f"{base}.lock", "a") as lock:
        fcntl.flock(gate, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        fcntl.flock(lock, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        if not alone:
            fcntl.flock(gate, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
            fcntl.flock(gate, fcntl.LOCK_UN)


@pytest.fixture(scope="session")
def plant_cfg():
    """The default plant config (compiled; the graph is shared by every test of the session)."""
    from marl_viv.config import PlantCfg

    return PlantCfg()
