"""The benchmarks' command line: the JSON each prints, and its errors (the figures themselves are not asserted)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ENV = dict(os.environ, OMP_NUM_THREADS="1")


def _bench(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "marl_viv.bench", *args], capture_output=True, text=True,
                          timeout=timeout, env=ENV)


@pytest.mark.parametrize("kernel", ["auto", "package"])
def test_bench_plant_json_has_every_batch_size_and_the_start_up(kernel):
    import torch

    from marl_viv.plant import simd

    res = _bench("plant", "--num-envs", "1,3", "--seconds", "0.05", "--json", "--kernel", kernel)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout)
    assert [r["num_envs"] for r in out["results"]] == [1, 3]
    for r in out["results"]:
        assert r["env_steps_per_s"] > 0 and r["ratio"] == pytest.approx(
            r["env_steps_per_s"] / r["baseline_env_steps_per_s"], rel=0.01)
    uses_simd = kernel == "auto" and simd.available(torch.device("cpu"), torch.float32)
    assert out["kernel"] == ("simd" if uses_simd else "package")
    graphs = {e["key"].split("-")[0] for e in out["aot_packages"]}
    assert graphs == ({"sensor"} if uses_simd else {"chunk", "sensor"})
    assert bool(out["simd_kernel_start"]) == uses_simd
    assert {e["how"] for e in out["aot_packages"]} <= {"compiled", "loaded"}


def test_bench_train_reports_both_algorithms_and_the_speedup_per_seed():
    """A target every policy meets stops each at its first evaluation: the protocol, not the figures."""
    import statistics

    res = _bench("train", "--target=-100", "--eval-every", "1,2", "--seeds", "3,1", "--json",
                 "--ppo-overrides", "env.num_envs=8", "train.num_steps_per_env=8", "train.hidden=[16,16]")
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout)
    assert [(r["seed"], r["algo"]) for r in out["results"]] == [(3, "ppo"), (3, "sb3_ppo"), (1, "ppo"), (1, "sb3_ppo")]
    by = {(r["algo"], r["seed"]): r for r in out["results"]}
    ratios = []
    for seed in (3, 1):
        ppo, sb3 = by["ppo", seed], by["sb3_ppo", seed]
        assert ppo["reached"] and ppo["iterations"] == 1 and ppo["env_steps"] == 64
        assert sb3["reached"] and sb3["episodes"] == 2 and sb3["num_envs"] == 1
        ratios.append(sb3["wall_s"] / max(ppo["wall_s"], 1e-9))
    assert out["speedup_by_seed"] == pytest.approx(ratios, rel=0.01, abs=0.01)
    assert out["speedup"] == pytest.approx(statistics.median(ratios), rel=0.01, abs=0.01)
    assert out["speedup_min"] == pytest.approx(min(ratios), rel=0.01, abs=0.01)
    assert out["summary"]["ppo"] == {"median_wall_s": pytest.approx(statistics.median(
        [by["ppo", 3]["wall_s"], by["ppo", 1]["wall_s"]]), abs=1e-3), "reached": 2, "runs": 2}
    # the seed reaches the plant: the two seeds' first deployments differ
    assert by["ppo", 3]["delta_u"] != by["ppo", 1]["delta_u"]
    assert out["ppo_overrides"][0] == "env.num_envs=8" and out["eval_every"] == {"ppo": 1, "sb3_ppo": 2}
    assert out["seeds"] == [3, 1]


@pytest.mark.parametrize("args, needle", [
    (["train", "--eval-every", "0,5"], "--eval-every '0,5'"),
    (["train", "--algos", "ppo,a2c"], "--algos 'ppo,a2c'"),
    (["train", "--seeds", "0,0"], "--seeds '0,0'"),
    (["train", "--seeds", "1,x"], "--seeds '1,x'"),
    (["train", "--ppo-overrides", "train.learnin_rate=1e-3", "--algos", "ppo"], "learnin_rate"),
    (["plant", "--num-envs", "4,x"], "--num-envs '4,x'"),
    (["transfer", "--rig", "example_serial"], "--rig 'example_serial' is a physical port: the benches run emulated"),
    (["identify", "--rigs", "example_serial"], "--rigs 'example_serial' is a physical port: the benches run"),
    (["identify", "--seeds", "3,3"], "--seeds '3,3'"),
    (["identify", "--resume", "missing.json"], "--resume 'missing.json' is not readable JSON"),
    (["transfer", "--rig", "twin_stif"], "Did you mean 'twin_stiff'"),
    (["transfer", "--time-scale", "50"], "--time-scale 50.0: give a value from 1.0 to 20.0"),
    (["transfer", "--task", "inline"], "--task: invalid choice: 'inline'"),
    (["transfer", "--variants", "nominal,identfied"], "--variants 'nominal,identfied': name one or more of"),
    (["transfer", "--population", "0"], "--population 0: give a value from 1 to 16"),
    (["transfer", "--task", "underactuated", "--truth-target", "--target", "0.8"], "give one target rule"),
])
def test_bench_bad_arguments_are_one_paragraph_errors(args, needle):
    res = _bench(*args, timeout=120)
    assert res.returncode == 2 and needle in res.stderr and "Traceback" not in res.stderr, res.stderr[-2000:]


def test_bench_underactuated_json_schema(tmp_path):
    """Tiny trainings through the real commands: the JSON has every field, scores are w-weighted deployments."""
    tiny = ["env.num_envs=2", "env.episode_steps=8", "train.num_steps_per_env=8", "train.hidden=[16,16]",
            "train.eval_steps=30"]
    cmd = [sys.executable, "-m", "marl_viv.bench", "underactuated", "--seeds", "0", "--json", "--budget", "quick",
           "--cases", "main", "--out", str(tmp_path / "b"), "--train-overrides", *tiny]   # one case: CI time
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=tmp_path,
                         env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout)
    assert set(out["passed"]) == {"main"} and all(0 <= n <= 1 for n in out["passed"].values())
    assert [(r["case"], r["seed"]) for r in out["results"]] == [("main", 0)]
    for r in out["results"]:
        assert {"case", "seed", "delta_u", "delta_d", "score", "baseline_score", "ratio", "wall_s",
                "env_steps"} <= set(r)
        assert r["score"] == pytest.approx(100 * (0.2 * r["delta_u"] + 0.8 * r["delta_d"]), abs=0.01)
        assert r["ratio"] == pytest.approx(r["score"] / r["baseline_score"], abs=1e-3)
        assert r["passed_nominal"] == (r["ratio"] >= 0.95 and r["delta_d"] >= 0.85)
        assert r["passed"] == (r["passed_nominal"] and r["robust_worst"] >= 84 and r["robust_mean"] >= 90)
        assert r["robust_worst"] <= r["robust_mean"] and r["baseline_robust_worst"] <= r["baseline_robust_mean"]
        rob = json.loads((tmp_path / "b" / f"{r['case']}-s0" / "robust.json").read_text())
        assert len(rob["robust_rows"]) == 24 and rob["robust_mean"] == r["robust_mean"]
    assert out["passed_nominal"] == {c: sum(r["passed_nominal"] for r in out["results"] if r["case"] == c)
                                     for c in ("main",)}
    from marl_viv.training import curriculum

    # every stage's budget: an iteration of 8 steps is an episode of 8 steps here, in each of 2 envs
    (stage,) = curriculum.load("staggered_2stage").stages
    assert out["results"][0]["env_steps"] == stage.advance.budget * 8 * 2
    assert (tmp_path / "b" / "main-s0" / "eval.json").exists()
    bad = subprocess.run([sys.executable, "-m", "marl_viv.bench", "underactuated", "--cases", "main,stagered"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--cases" in bad.stderr and "Traceback" not in bad.stderr


def test_bench_transfer_summary_counts_seeds_and_compares_identified_with_nominal():
    from marl_viv.experiments.bench_transfer import _summary

    def row(seed, variant, episodes, reached, zero=None):
        r = {"rig": "twin_stiff", "seed": seed, "variant": variant, "rig_episodes": episodes, "reached": reached}
        return r if zero is None else {**r, "zero_shot_delta_u": zero[0], "zero_shot_delta_d": zero[1]}
    rows = [row(0, "scratch", 30, False), row(1, "scratch", 30, False),
            row(0, "nominal", 10, False, (0.95, 0.92)), row(1, "nominal", 4, True, (0.91, 0.93)),
            row(0, "randomised", 2, True, (0.5, 0.6)), row(1, "randomised", 3, True, (0.9, 0.9)),
            row(0, "identified", 1, True, (0.96, 0.95)), row(1, "identified", 2, True, (0.97, 0.92))]
    part = _summary(rows[2:4], ["twin_stiff"], 10, 0.9, variants=("nominal",))["twin_stiff"]
    assert set(part) == {"nominal"} and part["nominal"]["reached"] == 1       # no identified: nothing to compare
    s = _summary(rows, ["twin_stiff"], episodes=10, target=0.9)["twin_stiff"]
    assert s["scratch"] == {"reached": 0, "seeds": 2, "median_rig_episodes": 30, "zero_shot_at_target": 0,
                            "at_target": 0}
    # nominal seed 0: at the target zero-shot, not in a rig episode; randomised seed 0: the other way round
    assert s["nominal"] == {"reached": 1, "seeds": 2, "median_rig_episodes": 7, "zero_shot_at_target": 2,
                            "at_target": 2}
    assert s["identified"]["zero_shot_at_target"] == 2 and s["randomised"]["zero_shot_at_target"] == 1
    assert s["randomised"]["at_target"] == 2
    assert s["identified_within_budget"] and s["identified_beats_nominal"]
    assert "kept_at_target" not in s["nominal"] and "no_harm" not in s["nominal"]     # no deployment after: none


def test_bench_transfer_summary_counts_the_kept_policy_at_target_and_no_harm():
    """kept_at_target scores the kept policy's deployment after the stage; no_harm compares it with the zero-shot
    deployment by the task's weights, one point allowed: underactuated 0.2 / 0.8, fully actuated 0.5 / 0.5."""
    from marl_viv.experiments.bench_transfer import _summary, deploy_score

    def row(seed, zero, after, variant="nominal"):
        return {"rig": "r", "seed": seed, "variant": variant, "rig_episodes": 10, "reached": False,
                "zero_shot_delta_u": zero[0], "zero_shot_delta_d": zero[1],
                "deployed_delta_u": after[0], "deployed_delta_d": after[1]}
    # underactuated scores: zero-shot 0.90, 0.90, 0.90; after 0.892 (-0.8 point), 0.888 (-1.2), 0.95
    rows = [row(0, (0.9, 0.9), (0.9, 0.89)), row(1, (0.9, 0.9), (0.9, 0.885)), row(2, (0.9, 0.9), (0.95, 0.95))]
    assert abs(deploy_score(0.9, 0.89, "underactuated") - 0.892) < 1e-12
    s = _summary(rows, ["r"], 10, 0.889, "underactuated", ("nominal",))["r"]["nominal"]
    assert (s["kept_at_target"], s["no_harm"], s["pretrained"]) == (2, 2, 3)
    # fully actuated: the target is Delta >= 0.9 on both cylinders; 0.5 / 0.5 weights for the no-harm test
    fa = [row(0, (0.96, 0.96), (0.99, 0.89)), row(1, (0.96, 0.96), (0.93, 0.97))]
    s = _summary(fa, ["r"], 10, 0.9, "fully_actuated", ("nominal",))["r"]["nominal"]
    assert (s["kept_at_target"], s["no_harm"], s["no_harm_measured"], s["kept_zero_shot"]) == (1, 1, 1, 0)
    # a stage that kept the zero-shot policy itself does no harm, whatever its second deployment drew
    fa[0]["kept_is_zero_shot"] = True
    s = _summary(fa, ["r"], 10, 0.9, "fully_actuated", ("nominal",))["r"]["nominal"]
    assert (s["no_harm"], s["no_harm_measured"], s["kept_zero_shot"]) == (2, 1, 1)
    scratch = [{**row(0, (0, 0), (0.95, 0.95), "scratch")}]
    for k in ("zero_shot_delta_u", "zero_shot_delta_d"):
        del scratch[0][k]
    s = _summary(scratch, ["r"], 10, 0.9, "fully_actuated", ("scratch",))["r"]["scratch"]
    assert s["kept_at_target"] == 1 and "no_harm" not in s      # nothing pre-trained to harm


def test_same_policy_compares_two_exported_policies_commands(tmp_path, monkeypatch):
    """same_policy: one policy exported twice is one (equal commands on random observations); another network, or
    another input layout, is not."""
    import numpy as np

    from marl_viv.experiments import bench_transfer as bt

    nets = {"a": lambda x: np.tanh(x[:, :2]), "b": lambda x: np.tanh(x[:, :2]),
            "c": lambda x: np.tanh(x[:, :2]) + np.float32(1e-6), "d": lambda x: np.tanh(x[:, :2])}
    shapes = {"a": 60, "b": 60, "c": 60, "d": 61}
    monkeypatch.setattr(bt, "load_policy", lambda p: ({"input": {"shape": ["N", shapes[Path(p).name]]}},
                                                          nets[Path(p).name]))
    assert bt.same_policy(tmp_path / "a", tmp_path / "b")
    assert not bt.same_policy(tmp_path / "a", tmp_path / "c") and not bt.same_policy(tmp_path / "a", tmp_path / "d")


def test_bench_transfer_underactuated_rig_stage_is_the_main_jobs_task(tmp_path):
    """--task underactuated: the rig stage trains the main job's task with its actor and reward (so its checkpoint
    warm-starts it), one env, exploration capped, ended by the score; at_target scores deployments the same way."""
    from marl_viv.training import curriculum
    from marl_viv.experiments.bench_transfer import _curriculum, at_target

    path = _curriculum(tmp_path / "rig.yaml", "twin_stiff", "never", 0.889, 10, True, "underactuated")
    cur = curriculum.load(str(path))
    (cfg,) = curriculum.stage_configs(cur, "ppo")
    main = curriculum.stage_configs(curriculum.load("staggered_2stage"), "ppo")[-1]
    adv = cur.stages[0].advance
    assert cur.stages[0].rig == "twin_stiff" and (adv.metric, adv.threshold, adv.max_episodes) == ("score", 0.889, 10)
    for part, key in (("env", "arrangement"), ("env", "actuation"), ("reward", "w_u"), ("reward", "w_d"),
                      ("reward", "w_rate"), ("train", "noise_tau_s"), ("train", "squash_mean"), ("obs", "history"),
                      ("train", "hidden"), ("train", "activation")):
        assert getattr(getattr(cfg, part), key) == getattr(getattr(main, part), key), (part, key)
    assert (cfg.env.num_envs, cfg.train.init_std, cfg.train.std_cap_end) == (1, 0.1, 0.1)
    # the pre-training's clock and plant-aware critic, without which its checkpoint could not warm-start the stage
    assert (cfg.obs.clock_hz, cfg.obs.critic_params) == (main.obs.clock_hz, main.obs.critic_params) == (0.5046, True)
    # warm-started, it is refined at the main job's learning rate, fixed (the preset's 1e-3 undid on-target
    # policies on the twins); from scratch it keeps the preset's
    assert (cfg.train.learning_rate, cfg.train.lr_schedule) == (1e-4, "fixed") == (main.train.learning_rate, "fixed")
    (cold,) = curriculum.stage_configs(curriculum.load(str(_curriculum(tmp_path / "cold.yaml", "twin_stiff", "never",
                                                                       0.889, 10, False, "underactuated"))), "ppo")
    assert (cold.train.learning_rate, cold.train.init_std) == (1e-3, 0.5)
    assert at_target(0.70, 0.94, "underactuated", 0.889) and not at_target(0.50, 0.92, "underactuated", 0.889)
    assert at_target(0.95, 0.91, "fully_actuated", 0.9) and not at_target(0.95, 0.85, "fully_actuated", 0.9)


def test_bench_transfer_pretraining_population_is_the_shipped_curriculum_with_candidates(tmp_path):
    """--population K: the pre-training is the task's curriculum as shipped, its last stage trained as K candidates
    (the rest unchanged, so K = 1 is the shipped file itself); the runs it warm-starts are named apart. The main
    job's last stage is a keep_better stage, which cannot train candidates: K > 1 is refused before anything runs."""
    import yaml

    from marl_viv.errors import ConfigError
    from marl_viv.training import curriculum
    from marl_viv.experiments import bench_transfer as bt

    assert bt.TASKS["underactuated"]["population"] == 1 and bt.TASKS["fully_actuated"]["population"] == 1
    assert bt._pretrain_curriculum(tmp_path, "underactuated", "nominal", 1) == ("staggered_2stage", [])
    path, extra = bt._pretrain_curriculum(tmp_path, "underactuated", "randomised", 1)
    assert (path, extra) == ("staggered_2stage", ["env.reset_plant=randomised"])
    with pytest.raises(ConfigError, match=r"--population 3: .*staggered_2stage, whose last stage \(both_weighted\) "
                                          r".*keep_better.*Give --population 1"):
        bt.run(["twin_stiff"], [0], tmp_path / "refused", task="underactuated", variants=("nominal",), population=3)
    assert not (tmp_path / "refused").exists()
    bt.check_population("fully_actuated", 2)
    fa, _ = bt._pretrain_curriculum(tmp_path, "fully_actuated", "nominal", 2)
    assert [s.population for s in curriculum.load(fa).stages] == [2]
    got = yaml.safe_load(Path(fa).read_text())
    assert got["stages"][-1].pop("population") == 2
    assert got == yaml.safe_load((tmp_path / "pretrain-nominal.yaml").read_text())
    assert (bt._pop(1), bt._pop(3)) == ("", "-p3")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pretrain-fully_actuated-nominal-p2.yaml",
                                                           "pretrain-nominal.yaml"]


def test_bench_robustness_deploys_a_runs_policy_on_departed_plants(tmp_path):
    """bench robustness: the run's own plant, then one key moved at a time; the same value reproduces the nominal
    row exactly (the deployment depends on the plant alone), the defaults are factors of the run's plant, and a bad
    --values is a one-paragraph error before anything is written."""
    from marl_viv.experiments.bench_robustness import DEPARTURES, departures
    from marl_viv.config import load_config

    run = tmp_path / "run"
    res = subprocess.run([sys.executable, "-m", "marl_viv.train", "--run-dir", str(run), "--no-eval",
                          "train.iterations=1", "env.num_envs=2", "env.episode_steps=8", "train.num_steps_per_env=8",
                          "train.hidden=[16,16]", "plant.fn_up_hz=1.30"], capture_output=True, text=True,
                         timeout=300, env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert res.returncode == 0, res.stderr[-3000:]
    law = tmp_path / "law.json"            # a two-motor sine law, as python -m marl_viv.baseline --json prints it
    labels = [f"{k}_{m}" for m in range(2) for k in ("bias", "amp", "freq_hz", "phase_deg", "amp2", "freq2_hz",
                                                     "phase2_deg")]
    law.write_text(json.dumps({"best": {"family": "open_loop", "wave": "sine", "law": "a two-motor sine",
                                        "params": dict(zip(labels, [0, 0.8, 0.6, 0, 0, 1, 0] * 2))}}))
    cmd = [sys.executable, "-m", "marl_viv.bench", "robustness", str(run), "--json", "--out", str(tmp_path / "b"),
           "--law", str(law), "--values", "plant.fn_up_hz=1.30,1.17"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout)
    same, low = out["departures"]
    assert (same["param"], same["value"], same["nominal"], same["rel"]) == ("fn_up_hz", 1.30, 1.30, 0.0)
    assert {k: same[k] for k in ("delta_u", "delta_d", "score")} == out["nominal"] and same["score_change"] == 0
    assert low["rel"] == pytest.approx(-0.1) and low["delta_u"] != same["delta_u"]
    assert low["score_change"] == pytest.approx(low["score"] - out["nominal"]["score"], abs=0.02)
    assert out["worst"]["score"] == min(same["score"], low["score"])
    assert json.loads((tmp_path / "b" / "bench.json").read_text())["departures"] == out["departures"]
    rows = out["robust_rows"]           # the robustness set R, the policy beside the law
    assert [r["condition"] for r in rows][:2] == ["nominal", "fn_up x0.9"] and len(rows) == 24
    assert out["robust_worst"] == min(r["score"] for r in rows) and out["baseline_law"] == "a two-motor sine"
    assert out["baseline_robust_mean"] == pytest.approx(sum(r["baseline_score"] for r in rows) / 24, abs=0.01)
    staggered = [*cmd[:cmd.index("--law") + 1], "curricula/laws/staggered_2stage.json", "--out", str(tmp_path / "bl")]
    res = subprocess.run(staggered, capture_output=True, text=True, timeout=120, cwd=Path(__file__).parents[1])
    assert res.returncode == 2 and "law for 1 motor(s), but this task actuates 2" in res.stderr
    assert "Traceback" not in res.stderr and not (tmp_path / "bl").exists()
    plant = load_config(overrides=["plant.fn_up_hz=1.30"]).plant
    rows = departures(plant, [])
    assert {k for k, _ in rows} == set(DEPARTURES) and ("fn_up_hz", 1.17) in rows and ("motor_deadband", 0.1) in rows
    for bad, needle in (("plant.fn_up_hx=1.3", "Did you mean 'plant.fn_up_hz'"), ("fn_up_hz=1.3", "plant.KEY=V1"),
                        ("plant.fn_up_hz=1.3,x", "not a comma-separated list"), ("plant.fn_up_hz=-1", "fn_up_hz")):
        res = subprocess.run([*cmd[:-1], bad, "--out", str(tmp_path / "bad")], capture_output=True, text=True,
                             timeout=120)
        assert res.returncode == 2 and needle in res.stderr and "Traceback" not in res.stderr, (bad, res.stderr)
        assert not (tmp_path / "bad").exists()


def test_bench_transfer_tuned_is_the_nominal_pretraining_refit_on_the_identified_plant(tmp_path, monkeypatch):
    """tuned: the nominal pre-training (reused), then the pre-training's last stage on the identified surrogate,
    warm-started from the nominal checkpoint; its cost counts both; the summary compares it with nominal too."""
    import json

    from marl_viv.experiments import bench_transfer as bt

    def finished(run: Path, steps: int, counter: int) -> None:
        (run / "checkpoints").mkdir(parents=True)
        (run / "checkpoints" / "ckpt-7.pt").write_bytes(b"")
        (run / "summary.json").write_text(json.dumps({"stage_ends": [{"stage": "x", "env_steps": counter}],
                                                      "env_steps": steps, "wall_s": 1.0, "last_log": {}}))
    finished(tmp_path / "pretrain-nominal-s4", 100, 40)      # 40 in its last stage
    calls = []

    def cmd(args, log):
        calls.append(args)
        finished(Path(args[args.index("--run-dir") + 1]), 40 + 30, 40 + 10)   # the nominal counter carried over
        return 0.0
    monkeypatch.setattr(bt, "_cmd", cmd)
    fit = tmp_path / "identified-twin_respring.yaml"
    got = bt.tune(tmp_path, 4, fit, "twin_respring", "underactuated", 1)
    (args,) = calls                                   # the nominal run was reused, not trained again
    assert args[:3] == ["marl_viv.train", "--curriculum", "staggered_2stage"]      # the shipped file itself
    assert args[args.index("--stage") + 1] == "both_weighted" == bt._last_stage("staggered_2stage")
    assert args[args.index("--init") + 1] == str(tmp_path / "pretrain-nominal-s4" / "checkpoints" / "ckpt-7.pt")
    assert args[args.index("--plant") + 1] == str(fit) and args[args.index("--seed") + 1] == "4"
    assert got["run"].endswith("pretrain-tuned-twin_respring-s4") and got["env_steps"] == 100 + 30
    assert bt.tune(tmp_path, 4, fit, "twin_respring", "underactuated", 1) == got and len(calls) == 1   # reused
    assert bt._last_stage(bt._pretrain_curriculum(tmp_path, "fully_actuated", "tuned", 1)[0]) == "pretrain"
    rows = [{"rig": "r", "seed": s, "variant": v, "rig_episodes": e, "reached": e <= 10}
            for s in (0, 1) for v, e in (("nominal", 11), ("tuned", 3))]
    summary = bt._summary(rows, ["r"], 10, 0.889, "underactuated", ("nominal", "tuned"))["r"]
    assert summary["tuned_within_budget"] and summary["tuned_beats_nominal"]
    assert "identified_beats_nominal" not in summary


def test_bench_transfer_takes_a_rigs_fit_from_a_bench_identify_folder(tmp_path, monkeypatch):
    """--fits: the fit that bench identify wrote for the rig is copied in and nothing is probed; a folder without
    the rig's fit is a one-paragraph error naming the files it looked for."""
    import json

    from marl_viv.errors import ConfigError
    from marl_viv.experiments import bench_transfer as bt

    fits = tmp_path / "fits"
    fits.mkdir()
    (fits / "identified-random4.yaml").write_text("plant: {zeta_up: 0.004}\n")
    (fits / "identified-random4.yaml.json").write_text(json.dumps({"verdict": "good fit", "values": {}}))
    monkeypatch.setattr(bt, "_cmd", lambda args, log: pytest.fail(f"ran {args[0]}: the fit was given"))
    plant, rep = bt.identify_rig(tmp_path / "out", "random:4", 5.0, [tmp_path / "empty", fits])
    assert plant == tmp_path / "out" / "identified-random4.yaml" and rep["verdict"] == "good fit"
    assert plant.read_text() == "plant: {zeta_up: 0.004}\n"
    with pytest.raises(ConfigError, match=r"--fits .* has no fit of twin_stiff \(identified-twin_stiff.yaml and"):
        bt.identify_rig(tmp_path / "out", "twin_stiff", 5.0, [fits])


def test_bench_transfer_identified_law_clones_a_robust_law_searched_on_the_fit(tmp_path, monkeypatch):
    """identified_law: baseline --robust on the fit (once per rig), cloned by the pre-training with the clock at the
    law's frequency, and the rig stage built with that clock (its warm start needs the same observation)."""
    import json

    import yaml

    from marl_viv.errors import ConfigError
    from marl_viv.experiments import bench_transfer as bt

    fit = tmp_path / "identified-random2.yaml"
    fit.write_text("plant: {zeta_up: 0.004}\n")
    calls = []
    law = {"best": {"family": "open_loop", "wave": "sine", "params": {"freq_hz_0": 0.6123}}}

    def cmd(args, log):
        calls.append(args)
        if args[0] == "marl_viv.baseline":
            log.write_text("searching ...\n" + json.dumps(law) + "\n")
        return 0.0
    monkeypatch.setattr(bt, "_cmd", cmd)
    path, over = bt.law_on_fit(tmp_path, "random:2", fit, "underactuated")
    (args,) = calls
    assert args[:3] == ["marl_viv.baseline", "--config", "staggered_2stage"] and "--robust" in args
    assert args[args.index("--plant") + 1] == str(fit) and path == tmp_path / "law-random2.json"
    assert json.loads(path.read_text()) == law
    assert over == {"train.imitate_law": str(path.resolve()), "obs.clock_hz": 0.6123}
    assert bt.law_on_fit(tmp_path, "random:2", fit, "underactuated")[1] == over and len(calls) == 1   # reused
    cur = bt._curriculum(tmp_path / "rig.yaml", "random:2", "never", 0.889, 10, True, "underactuated",
                         {"obs.clock_hz": 0.6123})
    stage = yaml.safe_load(cur.read_text())["stages"][0]
    assert stage["overrides"]["obs.clock_hz"] == 0.6123 and stage["overrides"]["obs.critic_params"] is True
    with pytest.raises(ConfigError, match="--variants identified_law with --task fully_actuated"):
        bt.run(["twin_stiff"], [0], tmp_path / "fa", variants=("identified_law",))
    with pytest.raises(ConfigError, match="--variants chosen with --task fully_actuated"):
        bt.run(["twin_stiff"], [0], tmp_path / "fa", variants=("chosen",))
    assert not (tmp_path / "fa").exists()


def test_bench_transfer_chosen_starts_from_the_policy_the_rig_ranks_first(tmp_path, monkeypatch):
    """chosen: both pre-trainings deployed from the choice's own starts (never the measured ones), the fit's law
    taken only when it beats the nominal policy by more than CHOICE_MARGIN; its zero-shot deployment, rig stage
    warm start and clock are the chosen policy's."""
    from marl_viv.experiments import bench_transfer as bt

    runs = {"nominal": tmp_path / "pretrain-nominal-s0", "identified_law": tmp_path / "pretrain-law-s0"}
    monkeypatch.setattr(bt, "pretrain", lambda out, variant, *a, **k: {
        "run": str(runs["nominal"]), "checkpoint": "nominal.pt", "env_steps": 7})
    monkeypatch.setattr(bt, "identified_law", lambda *a: (
        {"run": str(runs["identified_law"]), "checkpoint": "law.pt", "env_steps": 9}, {"obs.clock_hz": 0.0}))
    monkeypatch.setattr(bt, "same_policy", lambda a, b: False)
    stages, deployed = [], []

    def on_rig(out, rig, seed, label, init, *a, space=None, **k):
        stages.append((label, init, space))
        return {"rig_episodes": 3, "reached": True, "deployed_delta_u": 0.9, "deployed_delta_d": 0.9}
    monkeypatch.setattr(bt, "on_rig", on_rig)
    for law_score, pick in ((0.92, "identified_law"), (0.905, "nominal")):      # nominal 0.895 on the rig
        def deploy(out, run, rig, scale, name, starts=None, law_score=law_score):
            deployed.append((name, starts))
            s = law_score if Path(run) == runs["identified_law"] else 0.895
            return {"delta_u": s, "delta_d": s, "starts": [{"delta_u": s, "delta_d": s}] * len(starts or bt.STARTS)}
        monkeypatch.setattr(bt, "deploy", deploy)
        deployed.clear()
        row = bt._variant_row(tmp_path, "random:2", 0, "chosen", tmp_path / "fit.yaml", 5.0, 0.87, 10,
                              "underactuated", 1)
        assert row["chosen"] == pick and row["choice_deployments"] == 2 * len(bt.CHOICE_STARTS)
        assert row["choice_scores"]["nominal"] == [89.5] * len(bt.CHOICE_STARTS)
        assert [d for d in deployed if d[1] is not None] == [
            (f"choice-random2-s0-{n}", bt.CHOICE_STARTS) for n in ("nominal", "identified_law")]
        assert not set(bt.CHOICE_STARTS) & set(bt.STARTS)
        assert deployed[-1] == (f"zeroshot-random2-s0-{pick}", None)        # the chosen one's, from STARTS
        assert stages[-1] == ("chosen", *{"identified_law": ("law.pt", {"obs.clock_hz": 0.0}),
                                          "nominal": ("nominal.pt", None)}[pick])


def test_bench_transfer_truth_target_is_a_share_of_the_best_law_on_the_rigs_true_plant(tmp_path, monkeypatch):
    """--truth-target: the best law searched on the twin's true parameters (once per rig), 0.95 of its score is the
    rig's target, and the summary judges each rig by its own; refused where the target is absolute."""
    import json

    from marl_viv.config import random_twin
    from marl_viv.errors import ConfigError
    from marl_viv.experiments import bench_transfer as bt

    calls = []

    def cmd(args, log):
        calls.append(args)
        log.write_text(json.dumps({"best": {"law": "a sine", "score": 53.2}}) + "\n")
        return 0.0
    monkeypatch.setattr(bt, "_cmd", cmd)
    ref = bt.truth_target(tmp_path, "random:2", "underactuated")
    assert ref == {"best_law": "a sine", "best_score": 53.2, "target": round(0.95 * 0.532, 4)}
    (args,) = calls
    assert f"plant.zeta_up={random_twin(2)['zeta_up']}" in args and "--robust" not in args
    assert args[args.index("--budget") + 1] == "full"       # quick missed random twin 2's best law by 39
    assert bt.truth_target(tmp_path, "random:2", "underactuated") == ref and len(calls) == 1      # reused
    rows = [{"rig": r, "seed": 0, "variant": "nominal", "rig_episodes": 10, "reached": False,
             "zero_shot_delta_u": 0.2, "zero_shot_delta_d": 0.6} for r in ("a", "b")]           # score 0.52
    summary = bt._summary(rows, ["a", "b"], 10, {"a": 0.889, "b": 0.505}, "underactuated", ("nominal",))
    assert (summary["a"]["nominal"]["at_target"], summary["b"]["nominal"]["at_target"]) == (0, 1)
    with pytest.raises(ConfigError, match="--truth-target with --task fully_actuated"):
        bt.run(["twin_stiff"], [0], tmp_path / "fa", truth=True)
    assert not (tmp_path / "fa").exists()



def test_bench_transfer_deploys_again_where_a_deployment_was_cut_short(tmp_path, monkeypatch):
    """A bench stopped mid-deployment leaves the deployment's folder with a step log and no eval.json; the rerun
    clears that folder (the bench's own) and deploys again, where evaluate would refuse a folder holding a log."""
    import json

    from marl_viv.experiments import bench_transfer as bt

    run, dest = tmp_path / "run", tmp_path / "deploy-x"
    run.mkdir()
    (run / "policy.onnx").write_text("onnx")
    (dest / "episodes").mkdir(parents=True)
    (dest / "episodes" / "00000.jsonl").write_text("{}\n")
    seeds = []

    def cmd(args, log):
        out = Path(args[args.index("--out") + 1])
        assert not out.exists()                       # evaluate refuses a folder that holds a step log
        out.mkdir()
        seeds.append(int(args[args.index("--seed") + 1]))
        (out / "eval.json").write_text(json.dumps({"delta_u": 0.9 - 0.01 * len(seeds), "delta_d": 0.8}))
        return 0.0
    monkeypatch.setattr(bt, "_cmd", cmd)
    monkeypatch.setattr(bt, "STARTS", [12345, 12346, 12347])
    got = bt.deploy(tmp_path, run, "twin_stiff", 5.0, "deploy-x")
    # three developed starts of the emulator, each its own folder; the mean is the row's figure
    assert seeds == [12345, 12346, 12347] and (tmp_path / "deploy-x.start-3" / "eval.json").exists()
    assert got["delta_u"] == pytest.approx(0.88) and got["delta_d"] == pytest.approx(0.8)
    assert [e["seed"] for e in got["starts"]] == seeds and got["starts"][0]["delta_u"] == pytest.approx(0.89)
    assert bt.deploy(tmp_path, run, "twin_stiff", 5.0, "deploy-x") == got and len(seeds) == 3   # reused
