"""Shared test setup: one torch thread (small kernels on 2 cores are erratic otherwise), shared fixtures, and the
lock that keeps real-time rig tests alone on the machine when the suite runs on several workers (pytest-xdist)."""

import contextlib
import fcntl
import os
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)

# Tests that run the device emulator in (scaled) real time or time a loop: a second worker's training beside them
# turns scheduling stalls into spurious watchdog aborts, so each runs alone (every other worker waits between tests).
# Tests of those modules that only check an error before anything starts share the machine as usual.
ALONE_MODULES = {"test_rig_pty", "test_rig_probe"}
ALONE_TESTS = {"test_train_on_the_emulator_through_the_cli", "test_signal_stops_the_motors_and_exits",
               "test_soak_link_drop_reboot_sigkill_resume",
               "test_the_emulator_runs_the_twin_and_the_rig_reports_the_twin_baseline",
               "test_bench_identify_probes_and_fits_a_random_twin_and_reports_errors_and_the_verdict",
               "test_killed_at_the_stage_switch_and_resumed_no_step_is_lost",
               "test_a_warm_started_rig_stage_judges_both_policies_on_the_rig",
               "test_a_rig_training_becomes_a_dataset_that_matches_its_step_log",
               "test_a_probe_and_a_rig_deployment_become_datasets",
               "test_evaluate_from_the_file_alone_on_surrogate_and_emulator",
               "test_the_cli_on_an_emulator_probe_writes_a_plant_file_that_train_takes",
               "test_the_write_timeout_stays_in_real_time_at_a_time_scale"}


def runs_alone(item) -> bool:
    """Whether a test must have the machine to itself (see ALONE_MODULES)."""
    return item.module.__name__.rsplit(".", 1)[-1] in ALONE_MODULES or item.originalname in ALONE_TESTS


@contextlib.contextmanager
def machine_share(alone: bool):
    """A readers-writer lock over the workers of one xdist run: an ordinary test holds it shared, a test that must
    run alone holds it exclusive. A turnstile taken first gives the exclusive side priority, so a waiting rig test
    is not starved by a stream of short tests on the other worker. Without xdist: nothing."""
    uid = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if uid is None:
        yield
        return
    base = Path(tempfile.gettempdir()) / f"marl_viv-tests-{uid}"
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


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Each test's whole protocol (its fixtures' setup, a module fixture's rig training included, the call and the
    teardown) under the machine share."""
    with machine_share(runs_alone(item)):
        yield


@pytest.fixture(scope="session")
def plant_cfg():
    """The default plant config (compiled; the graph is shared by every test of the session)."""
    from marl_viv.config import PlantCfg

    return PlantCfg()
