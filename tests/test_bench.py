"""The benchmarks' command line: the JSON each prints, and its errors (the figures themselves are not asserted)."""

import json
import os
import subprocess
import sys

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


def test_bench_train_reports_both_algorithms_and_the_speedup():
    """A target every policy meets stops each at its first evaluation: the protocol, not the figures."""
    res = _bench("train", "--target=-100", "--eval-every", "1,2", "--json",
                 "--ppo-overrides", "env.num_envs=8", "train.num_steps_per_env=8", "train.hidden=[16,16]")
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout)
    by = {r["algo"]: r for r in out["results"]}
    assert by["ppo"]["reached"] and by["ppo"]["iterations"] == 1 and by["ppo"]["env_steps"] == 64
    assert by["sb3_ppo"]["reached"] and by["sb3_ppo"]["episodes"] == 2 and by["sb3_ppo"]["num_envs"] == 1
    assert out["speedup"] == pytest.approx(by["sb3_ppo"]["wall_s"] / max(by["ppo"]["wall_s"], 1e-9), rel=0.06,
                                           abs=0.06)
    assert out["ppo_overrides"][0] == "env.num_envs=8" and out["eval_every"] == {"ppo": 1, "sb3_ppo": 2}


@pytest.mark.parametrize("args, needle", [
    (["train", "--eval-every", "0,5"], "--eval-every '0,5'"),
    (["train", "--algos", "ppo,a2c"], "--algos 'ppo,a2c'"),
    (["train", "--ppo-overrides", "train.learnin_rate=1e-3", "--algos", "ppo"], "learnin_rate"),
    (["plant", "--num-envs", "4,x"], "--num-envs '4,x'"),
])
def test_bench_bad_arguments_are_one_paragraph_errors(args, needle):
    res = _bench(*args, timeout=120)
    assert res.returncode == 2 and needle in res.stderr and "Traceback" not in res.stderr, res.stderr[-2000:]
