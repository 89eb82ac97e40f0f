"""The clock in the observation (obs.clock_hz): its columns, its run across episodes and resumes, the envs' spaces and
checkers, its checks against the cloned law, cloning with it, and a short CLI training that exports, deploys from
the file like the run, and is refused as a dataset source."""

import json
import math
import os
import subprocess
import sys

import pytest
import torch

from marl_viv.config import load_config
from marl_viv.envs.core import TandemCore, local_columns, obs_blocks
from marl_viv.errors import ConfigError

ENV = dict(os.environ, OMP_NUM_THREADS="1")
INLINE_HZ = 0.6017          # the frequency of curricula/laws/inline_asym.json's law


def _core(n=3, extra=()):
    cfg = load_config(files=["underactuated_inline_asym"], overrides=[f"env.num_envs={n}", "env.episode_steps=7",
                                                                 f"obs.clock_hz={INLINE_HZ}", *extra])
    core = TandemCore(cfg)
    core.reset(seed=4)
    return core


def _expected(k):
    phase = 2 * math.pi * INLINE_HZ * 0.1 * k
    return [math.sin(phase), math.cos(phase)]


def test_the_clock_columns_count_control_steps_across_episodes_and_a_resume():
    core = _core()
    t = core.history
    assert core.obs_dim == 4 * t + 2 and obs_blocks(core.cfg)[-1] == ("clock", 4 * t, 4 * t + 2, 1.0)
    assert core.observation()[:, -2:].tolist() == [_expected(0)] * 3           # 0 at the first command
    for k in range(1, 20):                                                  # past two episode ends (7 steps)
        res = core.step(torch.full((3, 1), 0.3))
        core.reset_envs(res.truncated | res.terminated)
        assert torch.allclose(res.obs[:, -2:].double(), torch.tensor([_expected(k)] * 3, dtype=torch.float64),
                              atol=1e-6)
        assert torch.equal(res.obs[:, :4 * t], core.hist.reshape(3, -1))    # the four blocks are unchanged
    state = core.state_dict()
    other = _core()
    other.load_state_dict(state)
    a = torch.full((3, 1), -0.2)
    assert torch.equal(core.step(a).obs, other.step(a).obs)                 # the clock resumes exactly
    assert int(other.clock[0]) == 20
    # the local observation of agent i carries the clock too, and the columns say where
    local = core.local_observation(0)
    assert local.shape == (3, 2 * t + 2) and torch.equal(local, core.observation()[:, local_columns(0, core.cfg)])
    off = TandemCore(load_config(files=["underactuated_inline_asym"], overrides=["env.num_envs=3"]))
    assert off.reset(seed=4).shape == (3, 4 * t)                            # off by default: the paper's observation


def test_one_env_sees_the_clock_of_the_batch():
    batch, single = _core(4), _core(1)
    for _ in range(12):
        a = torch.linspace(-0.5, 0.5, 4)[:, None]
        ob = batch.step(a).obs
        os_ = single.step(a[:1]).obs
    assert torch.equal(ob[:1, -2:], os_[:, -2:])


def test_the_envs_spaces_and_checkers_with_the_clock():
    import gymnasium
    from gymnasium.utils.env_checker import check_env
    from pettingzoo.test import parallel_api_test

    from marl_viv.envs.pettingzoo_env import parallel_env

    env = gymnasium.make("marl_viv/TandemVIV-v0", episode_steps=50, obs={"clock_hz": 0.5})
    assert env.observation_space.shape == (62,) and env.observation_space.high[-2:].tolist() == [1.0, 1.0]
    check_env(env.unwrapped)
    pz = parallel_env(episode_steps=50, obs={"clock_hz": 0.5, "include_neighbour": True})
    assert pz.observation_space("cylinder_1").shape == (47,) and pz.state_space.shape == (62,)
    parallel_api_test(pz, num_cycles=60)
    obs, _ = pz.reset(seed=1)
    assert obs["cylinder_0"][-2:].tolist() == [0.0, 1.0]


@pytest.mark.parametrize("overrides, words", [
    (["obs.clock_hz=-0.5"], r"obs.clock_hz.*-0.5"),
    (["train.imitate_law=inline_asym", "obs.clock_hz=0.5"], r"obs.clock_hz = 0.5 with train.imitate_law = "
                                                              r"'inline_asym', an open-loop law at 0.6017 Hz.*"
                                                              r"Likely fix: set obs.clock_hz=0.6017"),
])
def test_bad_clock_values_are_refused_with_the_key_and_the_fix(overrides, words):
    with pytest.raises(ConfigError, match=words):
        load_config(files=["underactuated_inline_asym"], overrides=overrides)


def test_the_clock_check_accepts_the_laws_frequency_and_refuses_others():
    from marl_viv.config import check_clock

    cfg = load_config(files=["underactuated_inline_asym"], overrides=["obs.clock_hz=0.6"])
    check_clock(cfg, {"family": "open_loop", "params": {"freq_hz_0": 0.6009}}, "x")      # within 0.2 %
    with pytest.raises(ConfigError, match="not an open-loop law.*clone an open-loop law"):
        check_clock(cfg, {"family": "feedback", "params": {}}, "x")
    with pytest.raises(ConfigError, match="open-loop law at 0.61 Hz"):
        check_clock(cfg, {"family": "open_loop", "params": {"freq_hz_0": 0.61}}, "x")


def test_cloning_with_the_clock_carries_the_law_onto_other_plants():
    """The clone of the inline law with the clock scores like the law on the robustness set's harder plants (the
    condition where a clone without the clock lost about 10 points: top speed x0.8)."""
    from marl_viv.classical import laws
    from marl_viv.envs.rollout import ROBUST_SET, validate_robust
    from marl_viv.training.runner import make_trainer

    cfg = load_config(files=["underactuated_inline_asym"], overrides=[
        "env.num_envs=4", "train.hidden=[64,64]", "train.squash_mean=true", "reward.w_u=0.2", "reward.w_d=0.8",
        "train.imitate_law=inline_asym", "train.imitate_steps=1500", f"obs.clock_hz={INLINE_HZ}",
        "env.randomise.redraw=episode", "env.randomised_pool=64"])
    tr = make_trainer(cfg)
    out = laws.imitate_into(tr, cfg, log=lambda *a: None)
    assert out["loss"] < 0.01
    some = [c for c in ROBUST_SET if c[0] in ("nominal", "top_speed_up x0.8", "fn_down x1.1", "flow_speed x1.1")]
    fam, theta = laws.law_of(json.loads(laws.law_path("inline_asym").read_text())["best"])
    law = validate_robust(cfg, laws.law_policy(fam, theta), 600, starts=4, conditions=some)
    clone = validate_robust(cfg, tr.core_policy(), 600, starts=4, conditions=some)
    for a, b in zip(law["rows"], clone["rows"]):
        assert b["score"] == pytest.approx(a["score"], abs=2.0), (a, b)


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=600, env=ENV,
                          cwd=cwd)


def test_a_short_training_with_the_clock_exports_and_deploys_like_the_run(tmp_path):
    pytest.importorskip("onnxruntime")
    run = tmp_path / "r"
    res = _cli("marl_viv.train", "--config", "underactuated_inline_asym", "--run-dir", str(run), "env.num_envs=4",
               "train.num_steps_per_env=16", "train.hidden=[16,16]", "train.iterations=2", "train.eval_steps=30",
               f"obs.clock_hz={INLINE_HZ}", "train.imitate_law=inline_asym", "train.imitate_steps=20", cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "imitation of a_0 = -0.00 +0.96 sine(2pi 0.602 Hz t)" in res.stdout
    ck = torch.load(run / "checkpoints" / "ckpt-2.pt", weights_only=False)
    actor_in = [v for k, v in ck["algs"][0]["actor_state_dict"].items() if k.endswith("weight")][0]
    assert actor_in.shape[1] == 62
    out = tmp_path / "p.onnx"
    assert _cli("marl_viv.export", str(run), "--out", str(out), cwd=tmp_path).returncode == 0
    side = json.loads((tmp_path / "p.onnx.json").read_text())
    assert side["input"]["shape"] == ["N", 62] and side["input"]["layout"][-1]["hz"] == INLINE_HZ
    res = _cli("marl_viv.evaluate", "--policy", str(out), "--no-plots", "--record", cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    from_file = json.loads((tmp_path / "p.onnx.eval" / "eval.json").read_text())
    from_run = json.loads((run / "eval.json").read_text())
    assert from_file["delta_d"] == pytest.approx(from_run["delta_d"], abs=1e-4)
    pytest.importorskip("minari")
    from marl_viv.envs.dataset import write_dataset

    with pytest.raises(ConfigError, match="obs.clock_hz=0.6017: its observations hold a clock"):
        write_dataset(tmp_path / "p.onnx.eval", tmp_path / "ds")
    assert not (tmp_path / "ds").exists()


# a searched square law whose clone failed before the data rollouts kept their first steps (actor -24 against 85)
SQUARE = {"family": "open_loop", "wave": "square", "params": {"bias_0": -0.7559, "amp_0": 0.6602, "freq_hz_0": 0.645,
          "phase_deg_0": 3.2403, "amp2_0": 0.0226, "freq2_hz_0": 1.7518, "phase2_deg_0": 64.8856}}


@pytest.mark.parametrize("law,hz", [("square", 0.6452), ("staggered_2stage_robust", 0.5046)])
def test_a_cloned_law_deploys_like_the_law_from_the_start_and_under_command_noise(tmp_path, law, hz):
    """The clone scores like the law from developed uncontrolled starts (the deployment's first action history is
    the uncontrolled one), and with noise on its commands it loses no more than the law itself does (the data's
    noisy envs teach it the law away from its own past commands)."""
    from marl_viv.classical import laws
    from marl_viv.envs.rollout import validate
    from marl_viv.training.runner import make_trainer

    if law == "square":
        (tmp_path / "square.json").write_text(json.dumps({"best": SQUARE}))
        law = str(tmp_path / "square.json")
    cfg = load_config(files=["underactuated_staggered"], overrides=[
        "env.num_envs=4", "train.squash_mean=true", "reward.w_u=0.2", "reward.w_d=0.8", f"train.imitate_law={law}",
        "train.imitate_steps=2000", f"obs.clock_hz={hz}"])
    tr = make_trainer(cfg)
    out = laws.imitate_into(tr, cfg, log=lambda *a: None)
    assert out["actor_score"] == pytest.approx(out["law_score"], abs=2.0) and out["law_score"] > 80, out

    def noisy(act):
        gen = torch.Generator().manual_seed(5)

        def run(core):
            a = act(core)
            return (a + 0.15 * torch.randn(a.shape, generator=gen, dtype=a.dtype)).clamp(-1.0, 1.0)
        return run
    fam, theta = laws.law_of(laws.resolve_law(cfg, law, log=lambda *a: None))
    steps = cfg.train.eval_steps                 # a deployment's length: a slow law's score at 60 s misleads
    law_noisy = validate(cfg, noisy(laws.law_policy(fam, theta)), steps)["score"]
    actor_noisy = validate(cfg, noisy(tr.core_policy()), steps)["score"]
    assert actor_noisy > law_noisy - 2.5, (actor_noisy, law_noisy)
