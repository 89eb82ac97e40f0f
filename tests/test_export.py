"""Exported policies (marl_viv.deploy.export): equal to the torch policy, self-contained, deployable on surrogate
and rig."""

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

ENV = dict(os.environ, OMP_NUM_THREADS="1")
TINY = ["env.num_envs=4", "train.num_steps_per_env=16", "train.hidden=[32,32]", "train.eval_steps=60",
        "env.episode_steps=32", "train.iterations=2", "train.episodes=2", "train.batch_size=32"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Tiny trained runs: ppo (normaliser on), mappo (with neighbour observations), ippo, sb3_ppo."""
    base = tmp_path_factory.mktemp("export")
    out = {}
    for algo, extra in (("ppo", ["train.obs_normalization=true"]), ("mappo", ["obs.include_neighbour=true"]),
                        ("ippo", []), ("sb3_ppo", [])):
        run = base / algo
        cmd = [sys.executable, "-m", "marl_viv.train", "--config", "fully_actuated", "--algo", algo, "--run-dir",
               str(run), "--no-eval", *TINY, *extra]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=ENV)
        assert res.returncode == 0, res.stderr[-3000:]
        out[algo] = run
    return out


def _recorded_observations(cfg, act, n=1000):
    """1,000 joint observations (50 envs x 20 steps) visited by the policy itself from developed starts."""
    from marl_viv.envs.core import TandemCore

    c = copy.deepcopy(cfg)
    c.env.num_envs, c.env.device = 50, "cpu"
    core = TandemCore(c)
    core.reset(seed=7)
    obs = []
    for _ in range(n // 50):
        obs.append(core.observation().float().clone())
        core.step(act(core))
    return torch.cat(obs)


@pytest.mark.parametrize("algo", ["ppo", "mappo", "ippo", "sb3_ppo"])
@pytest.mark.parametrize("fmt", ["onnx", "torchscript"])
def test_exported_policy_equals_the_torch_policy(runs, algo, fmt, tmp_path):
    from marl_viv.deploy.evaluate import load_run
    from marl_viv.envs.rollout import policy_for_core
    from marl_viv.deploy.export import export_run, load_policy

    cfg, tr = load_run(runs[algo])
    pol = policy_for_core(cfg, tr)
    obs = _recorded_observations(cfg, pol)
    assert obs.shape == (1000, 60)
    # the torch policy, on a core that holds exactly these observations
    from marl_viv.envs.core import TandemCore

    c = copy.deepcopy(cfg)
    c.env.num_envs = 1000
    core = TandemCore(c)
    core.hist = obs.reshape(1000, 4, 15).to(core.dtype)
    ref = pol(core).numpy()
    path = export_run(runs[algo], fmt, tmp_path / f"p.{fmt}")
    meta, act = load_policy(path)
    got = act(obs.numpy())
    assert got.shape == (1000, 2) and np.abs(got - ref).max() <= 1e-5
    assert np.abs(got).max() <= 1.0                                     # clipping is inside the graph
    assert meta["algo"] == algo and meta["history"] == 15 and meta["agents"] == ["cylinder_0", "cylinder_1"]
    assert meta["input"]["layout"][1] == {"block": "Y_d/D", "columns": [15, 30], "order": "oldest first"}
    if algo in ("mappo", "ippo"):    # decentralised: agent 0's command ignores every column it does not read
        cols0 = set(meta["agent_inputs"][0]["columns"])
        other = [k for k in range(60) if k not in cols0]
        assert cols0 == set(range(0, 15)) | set(range(30, 45)) | (set(range(15, 30)) if algo == "mappo" else set())
        noisy = obs.numpy().copy()
        noisy[:, other] += 0.3
        assert np.array_equal(act(noisy)[:, 0], got[:, 0]) and not np.array_equal(act(noisy)[:, 1], got[:, 1])


def test_evaluate_from_the_file_alone_on_surrogate_and_emulator(runs, tmp_path):
    """The file deploys without its run directory, as the run's own deployment does; and on the device emulator."""
    import shutil

    from marl_viv.deploy.evaluate import evaluate_run
    from marl_viv.deploy.export import export_run

    src = tmp_path / "copy_of_run"
    shutil.copytree(runs["ppo"], src)
    path = export_run(src, "torchscript", tmp_path / "policy.pt")
    shutil.rmtree(src)                                                   # the file alone
    res = subprocess.run([sys.executable, "-m", "marl_viv.evaluate", "--policy", str(path), "--steps", "120",
                          "--no-plots"], capture_output=True, text=True, timeout=600, env=ENV)
    assert res.returncode == 0, res.stderr[-3000:]
    from_file = json.loads((tmp_path / "policy.pt.eval" / "eval.json").read_text())
    from_run = evaluate_run(runs["ppo"], steps=120, plots=False)
    assert from_file["delta_u"] == pytest.approx(from_run["delta_u"], abs=1e-9)
    assert from_file["delta_d"] == pytest.approx(from_run["delta_d"], abs=1e-9)
    out = tmp_path / "rig_eval"
    res = subprocess.run([sys.executable, "-m", "marl_viv.evaluate", "--policy", str(path), "--rig", "emulator",
                          "--steps", "30", "rig.time_scale=10", "--out", str(out), "--no-plots"],
                         capture_output=True, text=True, timeout=600, env=ENV)
    assert res.returncode == 0, res.stderr[-3000:]
    ev = json.loads((out / "eval.json").read_text())
    assert ev["plant"] == "emulator" and ev["steps"] == 30 and np.isfinite(ev["delta_u"])
    summary = json.loads((out / "run_summary.json").read_text())
    assert summary["steps_executed"] >= 30 and summary["steps_lost"] == 0     # logged like any rig run


def test_evaluate_seeds_the_emulators_start(tmp_path, monkeypatch):
    """evaluate --seed picks the emulator's developed start (bench transfer deploys each policy from several), as
    it picks the surrogate's."""
    from marl_viv.deploy import evaluate

    got = {}

    class Stop(Exception):
        pass

    def rig_plant(rig_cfg, **kw):
        got.update(kw)
        raise Stop
    monkeypatch.setattr(evaluate, "RigPlant", rig_plant)
    monkeypatch.setattr(evaluate, "load_policy", lambda path: ({"format": "onnx"}, None))
    from marl_viv.config import load_config

    monkeypatch.setattr(evaluate, "config_of", lambda meta: load_config())
    with pytest.raises(Stop):
        evaluate.evaluate_policy(tmp_path / "p.onnx", 30, seed=4242, rig="emulator", out_dir=tmp_path / "o")
    assert got["seed"] == 4242


def test_bad_policy_arguments_are_clear_errors(tmp_path):
    for args, says in ((["--policy", str(tmp_path / "nope.onnx")], "no such file"),
                       (["--rig", "emulator"], "--rig needs --policy"),
                       ([str(tmp_path), "--policy", "x.onnx"], "not both")):
        res = subprocess.run([sys.executable, "-m", "marl_viv.evaluate", *args], capture_output=True, text=True,
                             timeout=120, env=ENV)
        assert res.returncode == 2 and says in res.stderr and "Traceback" not in res.stderr, res.stderr
    res = subprocess.run([sys.executable, "-m", "marl_viv.export", str(tmp_path)], capture_output=True, text=True,
                         timeout=120, env=ENV)
    assert res.returncode == 2 and "not a run directory" in res.stderr
    assert Path(tmp_path).exists() and not list(Path(tmp_path).iterdir())     # nothing written
