"""Twins: rig files whose plant: section makes the device emulator run a plant that departs from the nominal
surrogate (rigs/twin_*.yaml), every key checked like a plant.* override before anything runs."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from marl_viv.config import PlantCfg, load_config, load_rig_config, twin_plant
from marl_viv.errors import ConfigError

TWINS = ("twin_slow_motor", "twin_stiff", "twin_flow", "twin_respring")


@pytest.mark.parametrize("name", TWINS)
def test_each_shipped_twin_loads_and_departs_from_the_nominal_plant(name):
    rig = load_rig_config(name)
    twin, nominal = twin_plant(PlantCfg(), rig), PlantCfg()
    assert rig.plant and all(getattr(twin, k) == pytest.approx(v) != getattr(nominal, k) for k, v in rig.plant.items())
    assert all(getattr(twin, k) == getattr(nominal, k) for k in vars(nominal) if k not in rig.plant)


def test_a_bad_twin_is_refused_with_the_key_and_the_fix():
    with pytest.raises(ConfigError, match=r"plant: section \(a twin\).*'plant.fn_up_hzz'.*Did you mean "
                                          r"'plant.fn_up_hz'"):
        load_rig_config("emulator", ["plant={fn_up_hzz: 1.4}"])
    with pytest.raises(ConfigError, match=r"'plant.zeta_up' has the value 0.9, outside the allowed range"):
        load_rig_config("emulator", ["plant={zeta_up: 0.9}"])
    with pytest.raises(ConfigError, match=r"only the device emulator simulates a plant"):
        load_rig_config("example_serial", ["plant={fn_up_hz: 1.4}"])


def test_a_bad_twin_through_the_cli_writes_nothing(tmp_path):
    res = subprocess.run([sys.executable, "-m", "marl_viv.train", "--rig", "emulator", "--algo", "sb3_ppo",
                          "--run-dir", str(tmp_path / "run"), "rig.plant={magnus_kk: 1.0}"], capture_output=True,
                         text=True, timeout=300, cwd=tmp_path)
    assert res.returncode == 2 and "Did you mean 'rig.plant.magnus_k'" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.timeout(300)
def test_the_emulator_runs_the_twin_and_the_rig_reports_the_twin_baseline(tmp_path):
    from marl_viv.plant.surrogate import SurrogatePlant
    from marl_viv.rig.plant import RigPlant
    from marl_viv.envs.core import effective_plant_cfg

    cfg = load_config(files=["underactuated_inline_asym"], overrides=["env.num_envs=1", "env.reset_plant=never"])
    rig = load_rig_config("twin_stiff", ["time_scale=10"])
    plant_cfg = effective_plant_cfg(cfg, rig)
    assert (plant_cfg.fn_up_hz, plant_cfg.zeta_down) == (1.40, 0.002)
    p = RigPlant(rig, run=tmp_path / "run", plant_cfg=plant_cfg, seed=1)
    try:
        spec = json.loads(p.emulator.spec_path.read_text())
        assert spec["plant"]["fn_up_hz"] == 1.40 and spec["plant"]["fn_down_hz"] == 1.27
        twin_rms = SurrogatePlant(plant_cfg, num_envs=1).baseline_rms()
        nominal_rms = SurrogatePlant(effective_plant_cfg(cfg), num_envs=1).baseline_rms()
        assert p.baseline_rms()[0].tolist() == pytest.approx(twin_rms[0].tolist(), rel=1e-6)
        assert p.baseline_rms()[0].tolist() != pytest.approx(nominal_rms[0].tolist(), rel=1e-3)
    finally:
        p.close()


def test_random_twins_are_reproducible_inside_their_priors_and_differ_by_seed(tmp_path):
    """--rig random:SEED and the file python -m marl_viv.rig twin --seed SEED writes are one rig, drawn from
    TWIN_PRIORS; seeds give different rigs; malformed names and overrides of a drawn plant are refused."""
    import math

    from marl_viv.config import TWIN_PRIORS, random_twin
    from marl_viv.training.jobs import load_rig

    nominal = PlantCfg()
    draws = [random_twin(s) for s in range(20)]
    assert random_twin(7) == draws[7] and len({json.dumps(d, sort_keys=True) for d in draws}) == 20
    for name, (lo, hi) in TWIN_PRIORS.items():
        factors = [d[name] / getattr(nominal, name) for d in draws]
        assert all(lo * 0.999 <= f <= hi * 1.001 for f in factors), (name, factors)
        logs = [math.log(f) for f in factors]             # log-uniform: both halves of the range are drawn
        mid = (math.log(lo) + math.log(hi)) / 2
        assert min(logs) < mid < max(logs), name
    out = tmp_path / "r3.yaml"
    res = subprocess.run([sys.executable, "-m", "marl_viv.rig", "twin", "--seed", "3", "--out", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    from_file, drawn = load_rig_config(out), load_rig_config("random:3")
    assert from_file == drawn and drawn.port == "emulator" and drawn.plant == draws[3]
    assert twin_plant(PlantCfg(), drawn).zeta_down == draws[3]["zeta_down"]
    assert load_rig("random:3", ["time_scale=5"], "--rig").time_scale == 5.0
    with pytest.raises(ConfigError, match="random:SEED with SEED a whole number"):
        load_rig_config("random:x")
    with pytest.raises(ConfigError, match="a random twin's plant is its seed's draw"):
        load_rig_config("random:3", ["plant={fn_up_hz: 1.3}"])


@pytest.mark.timeout(600)
def test_bench_identify_probes_and_fits_a_random_twin_and_reports_errors_and_the_verdict(tmp_path):
    """One random twin, a short probe and a 1-generation fit: the row has every fitted parameter's error against
    the twin's truth, the responses and the verdict; the summary counts it; a bad argument is a clear error."""
    from marl_viv.config import random_twin

    out = tmp_path / "bi"
    res = subprocess.run([sys.executable, "-m", "marl_viv.bench", "identify", "--twins", "1", "--segment-s", "1",
                          "--decay-s", "0", "--generations", "1", "--popsize", "4", "--out", str(out), "--json"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    got = json.loads(res.stdout.strip().splitlines()[-1])
    (row,) = got["results"]
    fit = json.loads((out / "identified-random0.yaml.json").read_text())
    truth = random_twin(0)
    assert fit["true"]["zeta_down"] == truth["zeta_down"] and fit["held"] == [f"plant.u_reduced={truth['u_reduced']}"]
    assert row["errors"]["zeta_down"] == pytest.approx(fit["values"]["zeta_down"] / truth["zeta_down"] - 1, abs=1e-4)
    assert row["verdict"] in ("good fit", "poor fit") and got["summary"]["twins"] == 1
    assert got["summary"]["poor"] == int(row["verdict"] == "poor fit")
    from marl_viv.experiments.bench_identify import read_resume      # a chunk cut short resumes from its partial
    settings = {"time_scale": 5.0, "segment_s": 1.0, "decay_s": 0.0, "generations": 1, "popsize": 4}
    assert [r["errors"] for r in read_resume(out / "partial.json", settings)] == [row["errors"]]
    # --rejudge: the fit on disk judged again from its CMA-ES best (today's code), nothing probed or searched
    probed = (out / "probe-random0" / "probe.json").stat().st_mtime_ns
    res = subprocess.run([sys.executable, "-m", "marl_viv.bench", "identify", "--twins", "1", "--segment-s", "1",
                          "--decay-s", "0", "--generations", "1", "--popsize", "4", "--out", str(out), "--json",
                          "--rejudge"], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    (again,) = json.loads(res.stdout.strip().splitlines()[-1])["results"]
    assert {k: again[k] for k in row if k != "command"} == {k: row[k] for k in row if k != "command"}
    assert "--rejudge" in again["command"] and (out / "judge-random0.log").exists()
    assert (out / "probe-random0" / "probe.json").stat().st_mtime_ns == probed
    assert json.loads((out / "identified-random0.yaml.json").read_text())["judged_again_from"].endswith(
        "identified-random0.yaml.json")
    res = subprocess.run([sys.executable, "-m", "marl_viv.bench", "identify", "--twins", "0"], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 2 and "--twins 0" in res.stderr and "Traceback" not in res.stderr


def test_bench_identify_resumes_from_an_earlier_chunk_and_refuses_one_with_other_settings(tmp_path):
    """A chunk's JSON is kept whole (its rows, with their machine) and the summary counts every twin; an earlier
    JSON with other settings, or one that is not a bench identify result, is refused with the setting named."""
    from marl_viv.experiments import bench_identify as bi

    settings = {"time_scale": 5.0, "segment_s": 10.0, "decay_s": 60.0, "generations": 120, "popsize": 32}
    ok = {"fn": True, "damping_lag": True, "response": True}

    def twin(i, verdict, criteria):
        return {"twin": i, "verdict": verdict, "reasons": [], "loss": 0.5, "errors": {}, "response_error_mean": 0.01,
                "criteria": criteria}
    chunk = {"results": [twin(2, "good fit", ok), twin(0, "poor fit", {**ok, "fn": False})], **settings,
             "machine": "machine A", "command": "bench identify --seeds 0,2"}
    path = tmp_path / "chunk.json"
    path.write_text(json.dumps(chunk))
    rows = bi.read_resume(path, settings)
    assert [(r["machine"], r["command"]) for r in rows] == [("machine A", "bench identify --seeds 0,2")] * 2
    res = bi.run([0, 2], tmp_path / "out", earlier=rows, machine="machine B")      # nothing left to probe
    assert [r["twin"] for r in res["results"]] == [0, 2]
    assert res["summary"] == {"twins": 2, "fn_within_2pct": 1, "damping_lag_within_25pct": 2,
                              "response_within_10pct": 2, "poor": 1, "good_but_outside": []}
    mixed = bi.result([twin("twin_stiff", "good fit", ok), twin(1, "good fit", ok)], settings)   # named ones last
    assert [bi.label(r["twin"]) for r in mixed["results"]] == ["random:1", "twin_stiff"]
    other = tmp_path / "other.json"
    other.write_text(json.dumps({**settings, "results": [twin(1, "good fit", ok)], "machine": "machine C"}))
    both = bi.read_resumes([path, other], settings)
    assert [r["twin"] for r in both] == [2, 0, 1] and both[2]["machine"] == "machine C"
    from marl_viv.experiments.bench_report import page_section      # the page names each chunk's command

    page = "\n".join(page_section("bench.json", {**bi.result(both, settings), "command": "merge"}))
    assert "chunk `bench identify --seeds 0,2` on machine A: twins 0, 2" in page
    assert "chunk `command not recorded` on machine C: twins 1" in page
    with pytest.raises(ConfigError, match=r"twin random:2 is in both .*chunk.json.* and .*chunk.json"):
        bi.read_resumes([path, path], settings)
    with pytest.raises(ConfigError, match=r"other settings: generations 120 \(now 40\)"):
        bi.read_resume(path, {**settings, "generations": 40})
    path.write_text(json.dumps({"results": [{"twin": 0}]}))
    with pytest.raises(ConfigError, match="is not a bench identify result"):
        bi.read_resume(path, settings)
    path.write_text('{"results": [')
    with pytest.raises(ConfigError, match="not readable JSON"):
        bi.read_resume(path, settings)


def test_bench_identify_probes_a_twin_again_while_its_probe_aborts(tmp_path, monkeypatch):
    """An emulated twin's probe that aborted (the host's timing) is discarded, kept aside and probed again, up to
    three probes; the last one is fitted whatever it holds, and the row names the discarded probes' aborts."""
    from marl_viv.experiments import bench_identify as bi

    probes, aborts = [], [{"host_wdt": 1}, {"link_stale": 2}, {"host_wdt": 1}, {}]
    def cmd(args, log):
        if args[:2] == ["marl_viv.rig", "probe"]:
            run = Path(args[args.index("--run-dir") + 1])
            run.mkdir(parents=True)
            (run / "probe.json").write_text(json.dumps({"aborts": aborts[len(probes)]}))
            probes.append(log.name)
        else:                                         # identify: the report of whatever probe it was given
            out = Path(args[args.index("--out") + 1])
            probe = json.loads((Path(args[1]) / "probe.json").read_text())
            out.with_name(out.name + ".json").write_text(json.dumps({"aborts_fitted": probe["aborts"]}))
        return 0.0
    monkeypatch.setattr(bi, "_cmd", cmd)
    rep = bi.identify_twin(tmp_path, 4, 5.0, 1.0, 0.0, 1, 4)
    assert probes == ["probe-random4.log", "probe-random4-2.log", "probe-random4-3.log"]      # three in all
    assert rep["aborts_fitted"] == {"host_wdt": 1}                # the last one is fitted, aborted or not
    assert rep["reprobed"] == [{"probe": "probe-random4.aborted-1", "aborts": {"host_wdt": 1}},
                               {"probe": "probe-random4.aborted-2", "aborts": {"link_stale": 2}}]
    assert json.loads((tmp_path / "probe-random4.aborted-2" / "probe.json").read_text())["aborts"] == {"link_stale": 2}
    assert bi.identify_twin(tmp_path, 4, 5.0, 1.0, 0.0, 1, 4) == rep and len(probes) == 3       # reused from disk
    probes.clear()
    aborts[:] = [{}, {"host_wdt": 1}]
    assert bi.identify_twin(tmp_path, 5, 5.0, 1.0, 0.0, 1, 4)["reprobed"] == [] and len(probes) == 1
    from marl_viv.experiments.bench_report import page_section      # the page names the discarded probes

    ok = {"fn": True, "damping_lag": True, "response": True}
    rows = [{"twin": 4, "verdict": "good fit", "reasons": [], "loss": 0.4, "errors": {}, "response_error_mean": 0.01,
             "criteria": ok, "reprobed": rep["reprobed"]}]
    page = "\n".join(page_section("bench.json", {**bi.result(rows, {}), "command": "bench identify"}))
    assert "probed again after probe-random4.aborted-2 aborted (link_stale 2)" in page
