"""Step logs as Minari datasets (python -m marl_viv.dataset): a rig training on the emulator and a recorded surrogate
deployment load with minari.load_dataset, match their step logs, and recover the matching surrogate env; damaged
inputs are refused with the clear error."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

minari = pytest.importorskip("minari")

from marl_viv.errors import ConfigError  # noqa: E402
from marl_viv.rig.steplog import read_jsonl  # noqa: E402

ENV = dict(os.environ, OMP_NUM_THREADS="1")


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=600, env=ENV,
                          cwd=cwd)


@pytest.fixture(scope="module")
def rig_run(tmp_path_factory):
    """A 2-update ppo training on the emulator twin twin_stiff (a rig file with plant overrides)."""
    tmp = tmp_path_factory.mktemp("rig")
    run = tmp / "run"
    res = _cli("marl_viv.train", "--rig", "twin_stiff", "--algo", "ppo", "--run-dir", str(run), "rig.time_scale=5",
               "env.episode_steps=32", "train.num_steps_per_env=32", "train.iterations=2", "--no-eval", cwd=tmp)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    return run


def _agent_episodes(run):
    """(lines, rewards) of each agent episode of the step log, read here independently of marl_viv.dataset."""
    out = []
    for p in sorted((run / "episodes").glob("*.jsonl")):
        recs = read_jsonl(p)
        lines = [r for r in recs if "step" in r]
        if recs[0]["kind"] == "hold" or any(r.get("orphaned") for r in recs):
            continue
        carried = [r.get("prev", {}).get("reward") for r in lines[1:]]
        carried.append(next((r["last_reward"] for r in recs if "episode_end" in r), None))
        steps = [(line, rew) for line, rew in zip(lines, carried) if "action" in line and rew is not None]
        if steps:
            out.append(steps)
    return out


def _load(root, dataset_id, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return minari.load_dataset(dataset_id)


def test_a_rig_training_becomes_a_dataset_that_matches_its_step_log(rig_run, tmp_path, monkeypatch):
    res = _cli("marl_viv.dataset", str(rig_run), "--out", str(tmp_path / "ds"), "--id", "marl_viv/stiff-v0",
               cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    ds = _load(tmp_path / "ds", "marl_viv/stiff-v0", monkeypatch)
    logged = _agent_episodes(rig_run)
    assert ds.total_episodes == len(logged) == summary["episodes"] >= 2
    assert ds.total_steps == sum(len(e) for e in logged) == summary["steps"]
    T = 15
    for ep, steps in zip(ds.iterate_episodes(), logged):
        lines = [s[0] for s in steps]
        n = len(steps)
        assert ep.observations.shape == (n + 1, 4 * T) and ep.actions.shape == (n, 2)
        np.testing.assert_allclose(ep.actions, [line["action"] for line in lines], rtol=0, atol=1e-7)
        np.testing.assert_allclose(ep.rewards, [s[1] for s in steps], rtol=0, atol=1e-12)
        # the newest sample of each observation: the measurement of its tick and the command of the tick before
        y_new = ep.observations[:n, [T - 1, 2 * T - 1]]
        np.testing.assert_allclose(y_new, [line["y_over_d"] for line in lines], atol=1e-6)
        np.testing.assert_allclose(ep.observations[1:n, [3 * T - 1, 4 * T - 1]], ep.actions[:-1], atol=1e-7)
        np.testing.assert_allclose(ep.infos["rpm"][:n], [line["rpm"] for line in lines])
        assert list(ep.infos["step"][:n]) == [line["step"] for line in lines]
        assert ep.truncations[-1] and not ep.truncations[:-1].any() and not ep.terminations.any()
    meta = ds.storage.metadata["marl_viv"]
    assert meta["source"] == "rig_training" and meta["plant_overrides"]["fn_up_hz"] == 1.4
    assert meta["reward"]["w_u"] == 0.5 and meta["marl_viv_version"]
    env = ds.recover_environment()
    assert env.unwrapped.core.cfg.plant.fn_up_hz == 1.4                      # the twin's surrogate
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4 * T,) and env.observation_space == ds.observation_space
    env.step(ds.action_space.sample())


@pytest.fixture(scope="module")
def deployment(tmp_path_factory):
    """A 1-iteration underactuated run, exported, and a recorded 40-step surrogate deployment of it."""
    tmp = tmp_path_factory.mktemp("dep")
    run = tmp / "r"
    res = _cli("marl_viv.train", "--config", "underactuated_staggered", "--algo", "ppo", "--run-dir", str(run),
               "env.num_envs=4", "train.num_steps_per_env=16", "train.iterations=1", "train.hidden=[16,16]",
               "--no-eval", cwd=tmp)
    assert res.returncode == 0, res.stderr[-2000:]
    assert _cli("marl_viv.export", str(run), cwd=tmp).returncode == 0
    out = tmp / "dep"
    res = _cli("marl_viv.evaluate", "--policy", str(run / "policy.onnx"), "--record", "--steps", "40", "--out",
               str(out), "--no-plots", cwd=tmp)
    assert res.returncode == 0, res.stderr[-2000:]
    return run, out


def test_a_recorded_surrogate_deployment_and_the_errors(deployment, tmp_path, monkeypatch):
    from marl_viv.envs.dataset import write_dataset

    run, out = deployment
    info = write_dataset(out, tmp_path / "ds", "marl_viv/dep-v0")
    ds = _load(tmp_path / "ds", "marl_viv/dep-v0", monkeypatch)
    ep = next(ds.iterate_episodes())
    assert info["steps"] == ds.total_steps == 40 and ep.actions.shape == (40, 1)     # underactuated: one motor
    lines = [r for r in read_jsonl(out / "episodes" / "00000.jsonl") if "step" in r]
    np.testing.assert_allclose(ep.actions[:, 0], [line["action"][0] for line in lines], atol=1e-7)
    assert ds.storage.metadata["marl_viv"]["source"] == "surrogate_deployment"
    assert ds.recover_environment().unwrapped.core.cfg.env.arrangement == "staggered"
    # the same id again, a folder without a step log, a damaged step line: clear errors, nothing written
    with pytest.raises(ConfigError, match="already exists"):
        write_dataset(out, tmp_path / "ds", "marl_viv/dep-v0")
    with pytest.raises(ConfigError, match="no episodes"):
        write_dataset(run, tmp_path / "ds", "marl_viv/r-v0")
    with pytest.raises(ConfigError, match="not a Minari dataset id"):
        write_dataset(out, tmp_path / "ds", "no id")
    damaged = tmp_path / "damaged"
    (damaged / "episodes").mkdir(parents=True)
    for name in ("config.yaml", "record.json"):
        (damaged / name).write_text((out / name).read_text())
    text = (out / "episodes" / "00000.jsonl").read_text().splitlines()
    text[3] = text[3].replace('"y_over_d": [', '"y_over_d": [9.0, ')
    (damaged / "episodes" / "00000.jsonl").write_text("\n".join(text) + "\n")
    with pytest.raises(ConfigError, match="two displacements"):
        write_dataset(damaged, tmp_path / "ds", "marl_viv/dep-v1")
    assert not (tmp_path / "ds" / "marl_viv" / "dep-v1").exists()
    # a damaged exported policy or sidecar: the clear one-paragraph error, no traceback
    pol = tmp_path / "p.onnx"
    pol.write_bytes((run / "policy.onnx").read_bytes()[:200])
    (tmp_path / "p.onnx.json").write_text((run / "policy.onnx.json").read_text())
    res = _cli("marl_viv.evaluate", "--policy", str(pol), "--no-plots", cwd=tmp_path)
    assert res.returncode == 2 and "not a valid onnx policy file" in res.stderr and "Traceback" not in res.stderr
    (tmp_path / "p.onnx.json").write_text("{not json")
    res = _cli("marl_viv.evaluate", "--policy", str(pol), "--no-plots", cwd=tmp_path)
    assert res.returncode == 2 and "not readable JSON" in res.stderr and "Traceback" not in res.stderr


def test_behaviour_cloning_from_a_dataset_and_a_damaged_one(deployment, tmp_path, monkeypatch):
    """train.imitate_dataset fits the actor to the dataset's actions; a damaged dataset or one of another task is
    refused with the clear error."""
    import torch

    from marl_viv.algo.rsl_trainer import RslTrainer
    from marl_viv.classical.laws import imitate_into
    from marl_viv.config import load_config
    from marl_viv.envs.dataset import imitation_pairs, write_dataset

    _, out = deployment
    write_dataset(out, tmp_path / "ds", "marl_viv/bc-v0")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "ds"))
    over = ["env.num_envs=2", "train.num_steps_per_env=8", "train.hidden=[32,32]", "train.imitate_steps=600",
            "train.imitate_dataset=marl_viv/bc-v0"]
    cfg = load_config(files=["underactuated_staggered"], overrides=over)
    obs, actions, _ = imitation_pairs(cfg, "marl_viv/bc-v0")
    tr = RslTrainer(cfg)
    policy = tr.algs[0].actor
    from tensordict import TensorDict

    def err():
        with torch.no_grad():
            return float((policy(TensorDict({"policy": obs}, batch_size=[obs.shape[0]])) - actions).pow(2).mean())
    before = err()
    summary = imitate_into(tr, cfg, log=lambda *a: None)
    assert summary["samples"] == 40 and err() < 0.1 * before
    with pytest.raises(ConfigError, match="shape"):                     # a dataset of another task
        imitation_pairs(load_config(files=["fully_actuated"]), "marl_viv/bc-v0")
    with pytest.raises(ConfigError, match="imitates one teacher"):
        load_config(files=["underactuated_staggered"], overrides=[*over, "train.imitate_law=staggered_2stage"])
    h5 = next((tmp_path / "ds" / "marl_viv" / "bc-v0" / "data").glob("*.hdf5"))
    h5.write_bytes(h5.read_bytes()[:300])
    with pytest.raises(ConfigError, match="damaged"):
        imitation_pairs(cfg, "marl_viv/bc-v0")
    with pytest.raises(ConfigError, match="neither a dataset folder nor a dataset id"):
        imitation_pairs(cfg, "marl_viv/none-v0")


def test_a_probe_and_a_rig_deployment_become_datasets(deployment, tmp_path, monkeypatch):
    """A probe (no agent: every commanded tick, rewards by the core's rule from the logged measurements) and a
    deployment of an exported policy on the emulator rig."""
    from marl_viv.envs.dataset import read_log, read_source, write_dataset

    probe = tmp_path / "probe"
    res = _cli("marl_viv.rig", "probe", "--rig", "twin_flow", "--run-dir", str(probe), "--segment-s", "1",
               "--decay-s", "0", "time_scale=5", cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    info = write_dataset(probe, tmp_path / "ds", "marl_viv/probe-v0")
    ds = _load(tmp_path / "ds", "marl_viv/probe-v0", monkeypatch)
    segments = json.loads((probe / "probe.json").read_text())["segments"]
    commanded = sum(1 for p in (probe / "episodes").glob("*.jsonl") for r in read_jsonl(p) if "action" in r)
    assert info["source"] == "probe" and ds.total_steps == commanded and ds.total_episodes <= len(segments)
    src = read_source(probe)
    assert src.plant.u_reduced == 7.3 and src.rig == "twin_flow"            # the twin's flow speed
    stream, _ = read_log(probe)
    ep = next(ds.iterate_episodes())
    # the reward rule by hand on the first segment's last transition: the RMS window of the 5 measurements up to
    # the tick after it
    k = len(ep.rewards) - 1
    first = next(i for i, r in enumerate(stream) if int(r["step"]) == int(ep.infos["step"][k]))
    win = np.array([r["y_over_d"] for r in stream[max(0, first - 3):first + 2]])
    rms = np.sqrt((win ** 2).mean(0))
    w = src.cfg.reward
    a0, prev0 = np.array(stream[first]["action"]), np.array(stream[first - 1].get("action", [0.0, 0.0]))
    want = -(w.w_u * rms[0] + w.w_d * rms[1]) - w.w_rate * ((a0 - prev0) ** 2).sum()
    assert len(win) == 5 and ep.rewards[k] == pytest.approx(want, rel=1e-9)
    run, _ = deployment
    dep = tmp_path / "rigdep"
    res = _cli("marl_viv.evaluate", "--policy", str(run / "policy.onnx"), "--rig", "emulator", "--steps", "30",
               "--out", str(dep), "--no-plots", "rig.time_scale=5", cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    info = write_dataset(dep, tmp_path / "ds", "marl_viv/rigdep-v0")
    ds = _load(tmp_path / "ds", "marl_viv/rigdep-v0", monkeypatch)
    assert info["source"] == "rig_deployment" and ds.total_steps == 30 and ds.total_episodes == 1
    assert ds.storage.metadata["marl_viv"]["rig"] == "emulator"
