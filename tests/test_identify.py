"""python -m marl_viv.identify: a surrogate refit from a probe's logs (CMA-ES over batched plants)."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
import yaml

from marl_viv.config import PlantCfg, load_config
from marl_viv.plant.surrogate import SurrogatePlant
from marl_viv.sysid.identify import PARAMS, ProbeLog, fit, peak_frequency, simulate
from marl_viv.rig.probe import command, schedule


def _synthetic(true: dict, seed: int, segment_s: float = 10.0) -> ProbeLog:
    """The probe's commands (``segment_s``-second segments) run on the plant itself with the parameters ``true``: a
    log without any emulator."""
    segs, acts = [], []
    for s in schedule(segment_s):
        start = len(acts)
        acts += [command(s, k * 0.1)[0] for k in range(int(round(s["seconds"] / 0.1)))]
        segs.append({**s, "start": start, "stop": len(acts)})
    log = ProbeLog(torch.stack(acts).double(), None, None, segs, 0.1, true)
    y, rpm = simulate(np.array([[true[k] for k in PARAMS]]), log, PlantCfg(), seed=seed)
    log.y, log.rpm = y[0], rpm[0]
    return log


def test_the_peak_frequency_is_continuous():
    t = torch.arange(400) * 0.1
    x = torch.stack([torch.sin(2 * np.pi * f * t) for f in (1.31, 1.3125)], 1)[None].double()
    f = peak_frequency(x, 0.1)[0]
    assert f[0] == pytest.approx(1.31, abs=0.005) and 0 < float(f[1] - f[0]) < 0.01


def test_the_decay_reads_the_damping_ratio_of_a_free_decay():
    from marl_viv.sysid.identify import decay_damping

    t = torch.arange(600, dtype=torch.float64) * 0.1
    y = torch.stack([0.4 * torch.exp(-z * 2 * np.pi * f * t) * torch.cos(2 * np.pi * f * t)
                     for z, f in ((0.001, 1.35), (0.0025, 1.27))], 1)
    assert decay_damping(y[None], 0.1)[0].tolist() == pytest.approx([0.1, 0.25], rel=0.01)
    # a cylinder at rest (noise only, or nothing) has no frequency to time: 0, not a negative or infinite figure
    from marl_viv.sysid.identify import crossing_frequency

    still = torch.stack([torch.zeros(600, dtype=torch.float64), torch.linspace(0, 1, 600, dtype=torch.float64)], 1)
    assert crossing_frequency(still[None], 0.1)[0].tolist() == [0.0, 0.0]
    assert decay_damping(still[None], 0.1)[0].tolist() == [0.0, 0.0]
    assert crossing_frequency(y[None], 0.1)[0].tolist() == pytest.approx([1.35, 1.27], rel=1e-4)


def test_zero_crossings_are_timed_by_the_devices_clock():
    # a rig's host reads the newest 50 Hz telemetry frame, so now and then a sample is 20 ms older than its tick;
    # timed by the device clock the crossings give f_n to 1e-5, timed by the ticks a few such samples move it
    from marl_viv.sysid.identify import crossing_frequency

    tick = torch.arange(500, dtype=torch.float64) * 0.1
    stale = torch.zeros(500, dtype=torch.float64)
    stale[[3, 4, 5, 10, 11, 12, 200, 201, 202]] = 0.02
    stale[-40:] = 0.02                                             # the pick slips by a frame for the last 4 s
    t = tick - stale
    y = torch.stack([torch.exp(-0.01 * t) * torch.sin(2 * np.pi * f * t) for f in (1.35, 1.31)], 1)[None]
    clock = crossing_frequency(y, 0.1, t)[0]
    assert clock.tolist() == pytest.approx([1.35, 1.31], rel=1e-5)
    ticks = crossing_frequency(y, 0.1)[0]
    assert all(abs(float(v) / f - 1) > 1e-4 for v, f in zip(ticks, (1.35, 1.31))), ticks


def _two_sines(times=None) -> ProbeLog:
    segs = [{"kind": "sine", "motor": 0, "amp": 0.5, "freq_hz": 1.35, "seconds": 3.0, "start": 0, "stop": 30},
            {"kind": "sine", "motor": 1, "amp": 0.5, "freq_hz": 1.35, "seconds": 3.0, "start": 30, "stop": 60}]
    acts = torch.stack([command(sg, k * 0.1)[0] for sg in segs for k in range(30)]).double()
    return ProbeLog(acts, None, None, segs, 0.1, None, times)


def test_an_aborts_recovery_runs_on_the_plant_with_the_motors_held_then_off():
    # the device clock shows 0.36 s over an abort's recovery (reconnect, settle, ARM) where a tick takes 0.1 s; a
    # stale sample (20 ms early) is its own tick. The command in force holds for the watchdog's HOLD_S (0.25 s), then
    # the motors are off; the measurement after the recovery is read 0.36 s on
    from marl_viv.sysid.identify import HOLD_S, device_schedule

    t = torch.arange(60, dtype=torch.float64) * 0.1
    t[10] -= 0.02                                  # a stale telemetry frame: no gap
    t[20] -= 0.06                                  # the abort's tick read a stale frame ...
    t[21:] += 0.2                                  # ... and its recovery let 0.2 s more pass
    t[30:] += 5.0                                  # between segments (an operator's pause): not simulated
    log = _two_sines(t)
    grid, pick, times = device_schedule(log)
    assert HOLD_S == 0.25
    # tick 20 (0.04 s) holds no period's midpoint; tick 21 (0.36 s) runs 0.25 s, then the motors are off
    assert grid[:20] == list(range(20)) and grid[20:24] == [21, 21, 21, -1] and grid[24:] == list(range(22, 60))
    assert pick[:20] == list(range(20)) and pick[20] == 19 and pick[21] == 23 and pick[22:] == list(range(24, 62))
    assert len(grid) == 62 and times.tolist() == pytest.approx([(p + 1) * 0.1 for p in pick])
    true = np.array([[getattr(PlantCfg(), k) for k in PARAMS]])
    y_gap, _ = simulate(true, log, PlantCfg(), seed=1)
    log.times = None                               # no device clock: one control period per tick
    assert device_schedule(log)[:2] == (list(range(60)), list(range(60)))
    y, _ = simulate(true, log, PlantCfg(), seed=1)
    assert y_gap.shape == y.shape == (1, 60, 2)
    assert torch.equal(y_gap[:, :20], y[:, :20]) and not torch.allclose(y_gap[:, 21:], y[:, 21:])


def test_a_device_slower_or_faster_than_its_host_is_simulated_on_its_own_clock():
    # a starved emulator: 100 ticks over 9 s of the device's clock (0.09 s each), or over 11.5 s; the simulation runs
    # the device's periods (the command in force at each period's midpoint) and reads each tick where it was taken
    from marl_viv.sysid.identify import device_schedule

    seg = [{"kind": "sine", "motor": 0, "amp": 0.5, "freq_hz": 0.5, "seconds": 10.0, "start": 0, "stop": 100}]
    acts = torch.zeros(100, 2, dtype=torch.float64)
    for period, periods in ((0.09, 90), (0.115, 115)):        # the 9.01 s and 11.49 s the device ran
        t = 0.1 + period * torch.arange(100, dtype=torch.float64)   # the first tick takes the control period
        grid, pick, times = device_schedule(ProbeLog(acts, None, None, seg, 0.1, None, t))
        assert len(grid) == periods and grid == sorted(grid) and set(grid) <= set(range(100))
        end = 0.1 + period * np.arange(100)
        assert pick == sorted(pick) and all(grid[p] <= k for k, p in enumerate(pick))   # no read ahead of its tick
        assert np.abs(times.numpy() - end).max() <= 0.05 + 1e-9          # each read within half a period of its tick
        # a still-water decay sends no commands: one period a tick whatever the clock, read on the model's periods
        decay = [{**seg[0], "kind": "decay"}]
        grid, pick, times = device_schedule(ProbeLog(acts, None, None, decay, 0.1, None, t))
        assert grid == pick == list(range(100)) and times.tolist() == pytest.approx([0.1 * (k + 1) for k in range(100)])


def test_a_log_taken_on_a_slow_device_clock_is_reproduced_exactly_where_one_tick_a_period_is_not():
    # the truth: a device whose host ticks every 0.2 s (two control periods, under the watchdog), holding each
    # command for both and sampling after the second (a segment's first tick: one period, as the model takes it).
    # The model on the device's clock reproduces that log exactly; one period a tick does not
    true = np.array([[getattr(PlantCfg(), k) for k in PARAMS]])
    log = _two_sines()
    plant = SurrogatePlant(PlantCfg(), num_envs=1, per_env={k: torch.as_tensor(true[:, i]) for i, k in
                                                            enumerate(PARAMS)}, seed=3)
    plant.reset(seed=torch.tensor([3]))
    ys = []
    for k, a in enumerate(log.actions.to(plant.dtype)):
        if k % 30:
            plant.step(a[None])
        ys.append(plant.step(a[None]).y_over_d)
    truth = torch.stack(ys, 1).double()
    log.times = 0.2 * torch.arange(60, dtype=torch.float64)
    y, _ = simulate(true, log, PlantCfg(), seed=3)
    assert torch.equal(y, truth)
    log.times = None
    y_ticks, _ = simulate(true, log, PlantCfg(), seed=3)
    assert torch.equal(y_ticks[:, 0], truth[:, 0]) and (y_ticks[:, 1:] - truth[:, 1:]).abs().max() > 0.1


def test_the_step_response_is_moved_to_the_logs_sample_times():
    # a first-order motor from rest sampled at 0.1, 0.2, 0.3 s; the log's samples came 12 ms earlier than that
    from marl_viv.sysid.identify import statistics

    tau, top, n = 0.08, 500.0, 40
    t = 0.1 * torch.arange(1, n + 1, dtype=torch.float64)
    rpm = torch.zeros(1, n, 2, dtype=torch.float64)
    rpm[0, :, 0] = top * (1 - torch.exp(-t / tau)) * (t <= n / 2 * 0.1)
    seg = {"kind": "step", "motor": 0, "start": 0, "stop": n, "delay_s": [0.012, 0.012, 0.012]}
    y = torch.zeros(1, n, 2, dtype=torch.float64)
    moved = statistics(y, rpm, [seg], 0.1, torch.tensor([tau]))[0, -3:] * 600.0
    want = top * (1 - torch.exp(-(t[:3] - 0.012) / tau))
    assert torch.allclose(moved, want, rtol=1e-6), (moved, want)
    assert torch.allclose(statistics(y, rpm, [seg], 0.1)[0, -3:] * 600.0, rpm[0, :3, 0])   # the log: as measured


def test_a_steps_sample_times_are_read_on_the_devices_clock_and_the_host_clock_is_the_fallback():
    # the command was applied at device time 2^32 - 30 ms (the clock wraps before the samples), the samples were
    # taken 85, 185, 285 ms after it; the host saw send-to-receipt 120 ms later each (transits, the frame's age)
    from marl_viv.sysid.identify import _step_delays

    t_cmd_dev = 2 ** 32 - 30_000
    lines = {10: {"t_cmd_tx": 5.0}}
    for j in range(3):
        lines[11 + j] = {"t_dev_us": (t_cmd_dev + 85_000 + 100_000 * j) % 2 ** 32, "t_obs_rx": 5.0 + 0.12 + 0.1 * j}
    lines[11]["prev"] = {"t_cmd_dev_us": t_cmd_dev}
    assert np.allclose(_step_delays(lines, 10, 0.1), [0.015] * 3)
    del lines[11]["prev"]                    # no confirmation: the host's clock, clipped at no delay
    assert np.allclose(_step_delays(lines, 10, 0.1), [0.0] * 3)
    lines[11]["prev"] = {"t_cmd_dev_us": (t_cmd_dev + 90_000) % 2 ** 32}   # the first sample predates the command
    assert np.allclose(_step_delays(lines, 10, 0.1), [0.1, 0.105, 0.105])
    assert _step_delays({10: {}}, 10, 0.1) == [0.0] * 3          # no timestamps at all


@pytest.mark.timeout(600)
def test_identification_recovers_a_known_parameter_set_from_a_synthetic_log():
    torch.set_num_threads(1)
    true = {**{k: getattr(PlantCfg(), k) for k in PARAMS}, "fn_up_hz": 1.40, "fn_down_hz": 1.27, "zeta_up": 0.0015,
            "zeta_down": 0.002, "motor_tau_s": 0.09, "magnus_k": 1.6}
    # a third of the CLI's default budget (120 x 32) on 5 s segments (the CLI's default: 10 s): enough from the
    # closed-form centres (measured on an AMD EPYC: f_n 0.0 %, damping 0.1 / 0.9 %, lag 1.3 %, Magnus 3.8 % off;
    # the fit took 369 s beside another job, where 10 s segments took 530 s alone)
    res = fit(_synthetic(true, seed=5, segment_s=5.0), generations=40, popsize=16, seed=0)   # its own noise seed
    rel = {k: res["values"][k] / true[k] - 1 for k in PARAMS if true[k]}
    assert abs(rel["fn_up_hz"]) < 0.03 and abs(rel["fn_down_hz"]) < 0.03, rel
    assert all(abs(rel[k]) < 0.25 for k in ("zeta_up", "zeta_down", "motor_tau_s")), rel
    assert res["evaluations"] == 40 * 16 + 40 * 16 and set(res["determined"]) == set(PARAMS)
    assert set(res["priors"]) == {"fn_up_hz", "fn_down_hz", "zeta_up", "zeta_down", "motor_tau_s",
                                  "motor_max_rpm_up", "motor_max_rpm_down"}
    assert res["sensor_noise_std"] == pytest.approx(PlantCfg().sensor_noise_std, rel=0.05)
    assert res["from_decay"] == ["fn_up_hz", "fn_down_hz", "zeta_up", "zeta_down"]    # the decay's own stage
    assert set(res["residuals"]) == {"all", "y_rms", "rpm_rms", "frequency", "decay", "step_y_mean", "step_rpm",
                                     "spin_y_mean"}
    # the constant rotations' offsets determine the Magnus slope (20 % below nominal here)
    assert res["determined"]["magnus_k"] is not None and abs(rel["magnus_k"]) < 0.05, rel
    # the still-water decay does better than the targets: it pins f_n and the damping ratios like a free-decay test
    assert abs(rel["fn_up_hz"]) < 0.005 and abs(rel["fn_down_hz"]) < 0.005, rel
    assert abs(rel["zeta_up"]) < 0.05 and abs(rel["zeta_down"]) < 0.05, rel
    assert res["residuals"]["all"] ** 2 == pytest.approx(res["loss"], rel=1e-6)    # the reported loss, recomputed
    # what the probe does not determine keeps its search centre (closed-form or nominal); the rest is the fit
    undetermined = [k for k in PARAMS if res["determined"][k] is None]
    assert sorted(res["kept_why"], key=PARAMS.index) == undetermined
    assert set(res["kept_nominal"]) | set(res["weak"]) == set(undetermined)
    assert set(res["kept_nominal"]).isdisjoint(res["weak"])
    assert all(res["values"][k] == (res["centre"][k] if k in res["kept_nominal"] else res["fitted"][k])
               for k in PARAMS)


@pytest.mark.timeout(420)
def test_the_cli_on_an_emulator_probe_writes_a_plant_file_that_train_takes(tmp_path):
    from marl_viv.training.command import parse

    run = tmp_path / "probe"
    res = subprocess.run([sys.executable, "-m", "marl_viv.rig", "probe", "--rig", "twin_stiff", "--run-dir", str(run),
                          "--segment-s", "2", "time_scale=10"], capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, res.stderr[-2000:]
    out = tmp_path / "fit.yaml"
    res = res_fit = subprocess.run([sys.executable, "-m", "marl_viv.identify", str(run), "--out", str(out),
                                    "--generations", "2", "--popsize", "6", "plant.u_reduced=7.0"],
                                   capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, res.stderr[-2000:]
    report = json.loads((tmp_path / "fit.yaml.json").read_text())
    assert report["true"]["fn_up_hz"] == 1.40 and set(report["values"]) == set(PARAMS)
    assert report["held"] == ["plant.u_reduced=7.0"] and 0 <= report["response_error"]["mean"] <= \
        report["response_error"]["max"] and report["response_error"]["statistics"] > 20
    # the closed-form centres and the noise estimate of the still-water decay, written with the rest
    assert {"fn_up_hz", "fn_down_hz", "zeta_up", "zeta_down", "motor_tau_s"} <= set(report["priors"])
    # at 10x a busy machine's emulator falls behind its host, and a tick without telemetry leaves the log without
    # device times: the centres are then only near the truth (the fit's ranges hold it)
    assert report["priors"]["fn_up_hz"]["value"] == pytest.approx(1.40, rel=0.1)
    assert report["sensor_noise_std"] == pytest.approx(report["true_sensor_noise_std"], rel=0.5)
    assert "sensor_noise_std:" in out.read_text()
    # the held flow speed is part of the plant the fit describes: a training on the file runs at it
    assert yaml.safe_load(out.read_text())["plant"]["u_reduced"] == 7.0
    # --from-fit: the earlier fit's best judged again, no search: the same judgement, the same file
    again = tmp_path / "again.yaml"
    from marl_viv.sysid import identify
    from marl_viv.errors import ConfigError

    assert identify.main([str(run), "--out", str(again), "--from-fit", str(tmp_path / "fit.yaml.json"),
                          "plant.u_reduced=7.0"]) == 0
    rejudged = json.loads((tmp_path / "again.yaml.json").read_text())
    for key in ("values", "loss", "determined", "kept_nominal", "weak", "verdict", "reasons", "notes", "fitted",
                "evaluations", "residuals"):
        assert rejudged[key] == report[key], key
    assert again.read_text() == out.read_text() and rejudged["judged_again_from"] == str(tmp_path / "fit.yaml.json")
    other_probe = tmp_path / "other.json"
    other_probe.write_text(json.dumps({**report, "centre": {**report["centre"], "zeta_up": 1.0}}))
    centres = "its search centres differ from this probe's \\(zeta_up 1"
    for argv, msg in (([str(tmp_path / "fit.yaml"), "plant.u_reduced=7.0"], "is not readable JSON"),
                      ([str(other_probe), "plant.u_reduced=7.0"], centres),
                      ([str(tmp_path / "fit.yaml.json"), "plant.u_reduced=7.1"], "was fitted with overrides")):
        with pytest.raises(ConfigError, match=msg):
            identify.main([str(run), "--out", str(tmp_path / "no.yaml"), "--from-fit", argv[0], *argv[1:]])
        assert not (tmp_path / "no.yaml").exists()
    res = subprocess.run([sys.executable, "-m", "marl_viv.identify", str(run), "plant.u_reducd=7"],
                         capture_output=True, text=True, timeout=120)        # the CLI's own path: exit 2, no traceback
    assert res.returncode == 2 and "Did you mean 'plant.u_reduced'" in res.stderr and "Traceback" not in res.stderr
    with pytest.raises(ConfigError, match="only plant keys"):
        identify.main([str(run), "env.num_envs=2"])
    import shutil

    probe_json = (run / "probe.json").read_text()
    broken = tmp_path / "broken"
    for damage, msg in ((lambda d: (d / "probe.json").write_text(probe_json[:len(probe_json) // 2]),
                         "not readable JSON"),
                        (lambda d: (d / "probe.json").write_text(json.dumps({"control_dt_s": 0.1})),
                         "'segments' is not a non-empty list"),
                        (lambda d: (d / "probe.json").write_text(probe_json.replace('"first_step"', '"first"', 1)),
                         r"lacks \['first_step'\]"),
                        (lambda d: (d / "episodes" / "00002.jsonl").write_text(
                            (d / "episodes" / "00002.jsonl").read_text().replace('"rpm": [', '"rpm": [1, ', 1)),
                         "holds two of each")):
        shutil.rmtree(broken, ignore_errors=True)
        shutil.copytree(run, broken)
        damage(broken)
        with pytest.raises(ConfigError, match=msg):
            identify.main([str(broken), "--generations", "1", "--popsize", "4"])
        assert not (broken / "identified.yaml").exists()
    assert report["verdict"] in ("good fit", "poor fit") and report["verdict"] in res_fit.stdout
    accept = ["--accept-poor-fit"] if report["verdict"] == "poor fit" else []      # 2 generations: likely poor
    args = parse(["--plant", str(out), *accept, "plant.zeta_up=0.003"])          # a later override wins
    cfg = load_config(files=["underactuated_staggered"], overrides=args.overrides)
    assert cfg.plant.fn_up_hz == pytest.approx(report["values"]["fn_up_hz"], rel=1e-5) and cfg.plant.zeta_up == 0.003
    assert "plant.u_reduced=7.0" in args.overrides
    bad = tmp_path / "bad.yaml"
    bad.write_text("env: {num_envs: 4}\n")
    res = subprocess.run([sys.executable, "-m", "marl_viv.train", "--plant", str(bad)], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 2 and "a plant-override file has one section" in res.stderr
    assert "Traceback" not in res.stderr


@pytest.mark.timeout(300)
def test_the_response_error_compares_expected_amplitudes_over_independent_stretches_of_flow():
    # a 3 % error in the upstream natural frequency against the true plant: visible above the estimate's own noise
    from marl_viv.sysid.identify import Fit, response_error

    torch.set_num_threads(1)
    true = {k: getattr(PlantCfg(), k) for k in PARAMS}
    log = _synthetic(true, seed=3)
    f = Fit(log, PlantCfg(), seed=0, starts=1)
    wrong = np.array([true[k] * (1.03 if k == "fn_up_hz" else 1.0) for k in PARAMS])
    e = response_error(f, wrong, PlantCfg())
    rel = [r["rel"] for r in e["per_segment"]]
    assert len(rel) == e["statistics"] > 20 and max(rel) == pytest.approx(e["max"], abs=1e-4)
    assert e["above_tolerance"] == sum(r > 0.1 for r in rel) >= 1 and e["max"] > 0.1
    assert e["floor_max"] < 0.05 < e["max"], e          # the true plant against itself over other stretches
    assert {r["segment"] for r in e["per_segment"]} >= {"uncontrolled", "step up 0.5", "sine down 0.25 @ 1.35 Hz"}


def test_the_verdict_names_a_bound_a_misfit_and_an_aborted_segment_and_train_refuses_a_poor_fit(tmp_path):
    """identify's verdict: good for a fit inside its ranges at a low loss; poor, with the reason, for a loss above
    GOOD_LOSS, a parameter at a bound of its range, an aborted segment. train --plant refuses a poor fit with the
    clear error and takes it with --accept-poor-fit."""
    from marl_viv.sysid.identify import GOOD_LOSS, RANGES, ProbeLog, verdict
    from marl_viv.training.command import parse

    base = PlantCfg()
    log = ProbeLog(torch.zeros(1, 2), torch.zeros(1, 2), torch.zeros(1, 2), [{"kind": "step", "aborts": []}], 0.1,
                   None)
    fitted = {k: getattr(base, k) for k in PARAMS}
    fitted["motor_deadband"] = 0.0                      # an absolute range starting at 0: never "at a bound"
    good = {"loss": 0.5, "fitted": fitted, "residuals": {"all": 0.7, "uncontrolled": 0.9, "step": 0.4}}
    assert verdict(good, log, base) == {"verdict": "good fit", "reasons": [], "notes": [],
                                        "worst_statistics": [{"group": "uncontrolled", "rms_z": 0.9},
                                                             {"group": "step", "rms_z": 0.4}]}
    bad = {**good, "loss": 10 * GOOD_LOSS, "fitted": {**fitted, "zeta_up": RANGES["zeta_up"][1] * base.zeta_up}}
    got = verdict(bad, log, base)
    assert got["verdict"] == "poor fit" and len(got["reasons"]) == 2
    assert "does not reproduce uncontrolled (RMS z-score 0.9)" in got["reasons"][0]
    assert got["reasons"][1].startswith("zeta_up = 0.005 at the high end of its search range")
    assert got["reasons"][1].endswith("the rig lies outside the prior, or the model trades it for a statistic it "
                                      "cannot reproduce")
    # the ranges lie around the fit's search centre (its closed-form estimate): there the same value is inside
    centred = verdict({**bad, "centre": {"zeta_up": 2 * base.zeta_up}}, log, base)
    assert len(centred["reasons"]) == 1
    assert verdict(bad, log, base, held={"zeta_up"})["reasons"] == got["reasons"][:1]
    aborted = ProbeLog(log.actions, log.y, log.rpm, [{"kind": "sine", "aborts": [3]}], 0.1, None)
    assert verdict(good, aborted, base)["reasons"] == ["segments that aborted: sine 0"]
    plant_file = tmp_path / "fit.yaml"
    plant_file.write_text("plant: {zeta_up: 0.002}\nfit: {verdict: poor fit, reasons: ['zeta_up at a bound']}\n")
    res = subprocess.run([sys.executable, "-m", "marl_viv.train", "--plant", str(plant_file), "--run-dir",
                          str(tmp_path / "r")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "marked this fit poor (zeta_up at a bound)" in res.stderr
    assert "--accept-poor-fit" in res.stderr and "Traceback" not in res.stderr and not (tmp_path / "r").exists()
    args = parse(["--plant", str(plant_file), "--accept-poor-fit"])
    assert "plant.zeta_up=0.002" in args.overrides


def _analytic_probe(fn=(1.42, 1.21), zeta=(0.004, 0.0012), tau=0.11, top=(450.0, 330.0), sigma=0.003, latency=0.015):
    """A probe log written from closed forms with known answers: a still-water decay of two damped oscillators with
    Gaussian sensor noise, first-order motor steps seen ``latency`` s early, and spins at full command."""
    g = torch.Generator().manual_seed(3)
    dt, segs, y, rpm = 0.1, [], [], []

    def add(kind, n, motor=None, amp=0.0, yy=None, rr=None, **extra):
        start = sum(len(a) for a in y)
        y.append(torch.zeros(n, 2, dtype=torch.float64) if yy is None else yy)
        rpm.append(torch.zeros(n, 2, dtype=torch.float64) if rr is None else rr)
        segs.append({"kind": kind, "motor": motor, "amp": amp, "start": start, "stop": start + n, **extra})

    for motor in (0, 1):
        for amp in (0.5, 1.0):
            t = torch.arange(1, 101, dtype=torch.float64) * dt - latency      # each sample 15 ms early
            rr = torch.zeros(100, 2, dtype=torch.float64)
            rr[:50, motor] = amp * top[motor] * (1 - torch.exp(-t[:50] / tau))
            add("step", 100, motor, amp, rr=rr, delay_s=[latency] * 3)
        for amp in (1.0, -1.0):
            rr = torch.zeros(200, 2, dtype=torch.float64)
            rr[:, motor] = amp * top[motor] * (1 - torch.exp(-torch.arange(1, 201, dtype=torch.float64) * dt / tau))
            add("spin", 200, motor, amp, rr=rr)
    t = torch.arange(600, dtype=torch.float64) * dt
    dec = torch.stack([0.3 * torch.exp(-z * 2 * np.pi * f * t) * torch.cos(2 * np.pi * f * np.sqrt(1 - z * z) * t)
                       for f, z in zip(fn, zeta)], 1)
    add("decay", 600, yy=dec + sigma * torch.randn(600, 2, generator=g, dtype=torch.float64))
    return ProbeLog(torch.zeros(len(torch.cat(y)), 2), torch.cat(y), torch.cat(rpm), segs, dt, None)


def test_closed_form_priors_and_the_sensor_noise_recover_known_answers():
    """#27: the search centres come from the data: f_n from the decay's zero crossings, zeta from its logarithmic
    decrement, the motor lag from the steps' first-order rise (latency included), the top speeds from the spins,
    and the sensor noise from the decay's residual; each against the closed form that wrote the log."""
    from marl_viv.sysid.identify import noise_estimate, priors

    log = _analytic_probe()
    est = {k: v for k, (v, _) in priors(log).items()}
    assert est["fn_up_hz"] == pytest.approx(1.42, rel=2e-4) and est["fn_down_hz"] == pytest.approx(1.21, rel=2e-4)
    assert est["zeta_up"] == pytest.approx(0.004, rel=0.05) and est["zeta_down"] == pytest.approx(0.0012, rel=0.1)
    assert est["motor_tau_s"] == pytest.approx(0.11, rel=0.01)
    assert est["motor_max_rpm_up"] == pytest.approx(450, rel=0.01) and est["motor_max_rpm_down"] == pytest.approx(
        330, rel=0.01)
    assert noise_estimate(log, PlantCfg(sensor_quant=0.0)) == pytest.approx(0.003, rel=0.05)
    # without the decay: no structural prior and no noise estimate (the centres stay nominal)
    no_decay = ProbeLog(log.actions[:1200], log.y[:1200], log.rpm[:1200], log.segments[:-1], 0.1, None)
    assert set(priors(no_decay)) == {"motor_tau_s", "motor_max_rpm_up", "motor_max_rpm_down"}
    assert noise_estimate(no_decay, PlantCfg()) is None


def test_a_parameter_the_data_determine_stays_determined_when_another_misfit_dominates_the_loss():
    """#27: identifiability from the data's information (the loss's chi-square increase), not from whether a change
    doubles a loss: a loss of 4e3 from a misfit elsewhere left every parameter 'not determined' by the doubling
    test. Here one parameter is informative (motor_tau_s: a 5 % change raises the chi-square sum by 12.5, 2 %
    by 2) and one is not (magnus_k: 40 % raises it by 0.2)."""
    from marl_viv.sysid.identify import INFO_CHI2, determination

    best = np.array([getattr(PlantCfg(), k) or 0.05 for k in PARAMS])
    chi2 = np.array([{"motor_tau_s": 5000.0, "magnus_k": 1.0}.get(k, 0.0) for k in PARAMS])
    n_stats = 100

    class Quadratic:             # mean squared z-score: a misfit of 4e3 plus sum_i chi2_i log(v_i / best_i)^2 / F
        log_scale = np.array([k != "motor_deadband" for k in PARAMS])
        lo, hi, target = np.zeros(len(PARAMS)), np.ones(len(PARAMS)), torch.zeros(n_stats)

        def losses(self, values):
            x = np.log(np.maximum(values, 1e-12) / best)
            return torch.tensor(4000.0 + (chi2 * x ** 2).sum(1) / n_stats)

    assert INFO_CHI2 == 9.0
    det = determination(Quadratic(), best)
    assert det["motor_tau_s"] == 0.05
    assert det["magnus_k"] is None and det["zeta_up"] is None


def test_the_judgement_keeps_a_weakly_determined_fit_and_tells_a_binding_bound_from_a_loose_one():
    """judge on a loss with known shape (a stand-in for Fit: 100 statistics, each parameter's own term): a
    parameter flat within 40 % of the fit but steep towards its centre keeps the fit's value (weak, random twin 7's
    c_r); one flat everywhere keeps its centre; a bound the loss falls beyond makes the fit poor, a bound it is flat
    beyond is a note and the fit stays good."""
    from marl_viv.sysid.identify import INFO_CHI2, RANGES, ProbeLog, judge, verdict

    base = PlantCfg()
    centre = np.array([getattr(base, k) for k in PARAMS])
    i_cr, i_mk, i_lag, i_tau = (PARAMS.index(k) for k in ("rotation_forcing_cr", "magnus_k", "motor_deadband",
                                                          "motor_tau_s"))

    class Stand:
        target = torch.zeros(100)
        log_scale = np.array([RANGES[k][0] != "abs" for k in PARAMS])
        lo = np.array([RANGES[k][1] if RANGES[k][0] == "abs" else np.log(v * RANGES[k][0])
                       for k, v in zip(PARAMS, centre)])
        hi = np.array([RANGES[k][2] if RANGES[k][0] == "abs" else np.log(v * RANGES[k][1])
                       for k, v in zip(PARAMS, centre)])

        def __init__(self, falls_beyond: bool):
            self.base, self.falls_beyond = base, falls_beyond

        def losses(self, values):
            v = np.atleast_2d(values)
            rel = (v - centre) / np.where(centre == 0, 1.0, centre)
            # sharp in every parameter but three; c_r flat below 0.2 and steep above; the deadband flat throughout
            out = (100 * np.delete(rel, [i_cr, i_lag, i_mk], 1) ** 2).sum(1)
            out += np.maximum(v[:, i_cr] - 0.2, 0) ** 2 * 1e4
            # magnus_k: fitted at the high end of its range (x2.2), its optimum there or past it (x3)
            out += 100 * (v[:, i_mk] / centre[i_mk] - (3.0 if self.falls_beyond else 2.2)) ** 2
            return torch.as_tensor(out / 100.0)

    best = centre.copy()
    best[i_cr], best[i_mk], best[i_tau] = 0.136, 2.2 * centre[i_mk], centre[i_tau] * 1.01
    log = ProbeLog(torch.zeros(1, 2), torch.zeros(1, 2), torch.zeros(1, 2), [{"kind": "step"}], 0.1, None)
    for falls in (False, True):
        j = judge(Stand(falls), best, {})
        assert j["determined"]["rotation_forcing_cr"] is None and j["determined"]["motor_tau_s"] is not None
        assert list(j["weak"]) == ["rotation_forcing_cr"] and j["weak"]["rotation_forcing_cr"] >= INFO_CHI2
        assert j["values"][i_cr] == 0.136 and "the data prefer the fit's value" in j["kept_why"]["rotation_forcing_cr"]
        assert "motor_deadband" in j["kept_nominal"] and j["values"][i_lag] == centre[i_lag]
        # c_r 0.136 sits at the low end of its range (0.3 / 2.2), flat past it: a bound that does not bind
        assert j["values"][i_tau] == best[i_tau] and set(j["beyond_bound"]) == {"magnus_k", "rotation_forcing_cr"}
        res = {"loss": 0.5, "fitted": dict(zip(PARAMS, best.tolist())), "residuals": {"all": 0.7},
               "beyond_bound": j["beyond_bound"]}
        got = verdict(res, log, base)
        if falls:        # 20 % past x2.2 (x2.64) lowers the sum by 100 (0.8^2 - 0.36^2) = 51: pushed out of the range
            assert got["verdict"] == "poor fit" and j["beyond_bound"]["magnus_k"] <= -INFO_CHI2
            assert len(got["reasons"]) == 1 and got["reasons"][0].startswith("magnus_k = ")
            assert "lowers the loss's chi-square sum by 51" in got["reasons"][0]
        else:
            assert got["verdict"] == "good fit" and got["reasons"] == []
        assert got["notes"][0].startswith("rotation_forcing_cr = 0.136 at the low end")
        assert all(n.endswith("the bound does not bind") for n in got["notes"]) and len(got["notes"]) == 2 - falls
