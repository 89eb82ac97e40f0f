"""Environments: upstream checkers, determinism, batched == single, views == core, rewards by hand, errors."""

import warnings

import numpy as np
import pytest
import torch

import marl_viv  # noqa: F401  (registers the Gymnasium id)
from marl_viv.config import load_config
from marl_viv.envs import TandemCore, parallel_env
from marl_viv.errors import ActionError, ConfigError

SHORT = {"episode_steps": 100}


@pytest.mark.parametrize("actuation", ["fully_actuated", "underactuated"])
def test_pettingzoo_checkers(actuation):
    from pettingzoo.test import api_test, parallel_api_test
    from pettingzoo.test.state_test import state_test
    from pettingzoo.utils.conversions import parallel_to_aec

    parallel_api_test(parallel_env(actuation=actuation, **SHORT), num_cycles=250)
    api_test(parallel_to_aec(parallel_env(actuation=actuation, **SHORT)), num_cycles=250)
    pe = parallel_env(actuation=actuation, **SHORT)
    state_test(parallel_to_aec(pe), pe)


def test_agents_and_spaces():
    env = parallel_env(actuation="underactuated", arrangement="staggered")
    assert env.possible_agents == ["cylinder_0"] and env.metadata["name"] == "tandem_viv_v0"
    full = parallel_env(obs={"include_neighbour": True})
    assert full.possible_agents == ["cylinder_0", "cylinder_1"]
    assert full.observation_space("cylinder_0").shape == (45,) and full.state_space.shape == (60,)
    assert full.observation_space("cylinder_0") is full.observation_space("cylinder_0")
    assert np.isfinite(full.state_space.high).all()


def _no_user_warnings(record):
    """No warning at all, except torch's own deprecation notices raised inside torch (its compile stack imports)."""
    bad = [f"{w.category.__name__}: {w.message} ({w.filename})" for w in record
           if not (issubclass(w.category, DeprecationWarning) and "/torch/" in w.filename)]
    assert not bad, bad


def test_gymnasium_and_sb3_checkers():
    import gymnasium
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        env = gymnasium.make("marl_viv/TandemVIV-v0", actuation="underactuated", **SHORT)
        check_env(env.unwrapped)
        sb3_check_env(gymnasium.make("marl_viv/TandemVIV-v0", **SHORT).unwrapped, warn=True)
    _no_user_warnings(record)


def _rollout(env, seed, steps=300):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(0)
    trace = [obs]
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()   # no seed: the streams run on, as they would in training
            trace.append(obs)
        act = {a: rng.uniform(-1, 1, 1).astype(np.float32) for a in env.agents}
        obs, rew, term, trunc, info = env.step(act)
        trace.append((obs, rew, term, trunc, info))
    return trace


def _equal(a, b):
    """Exact equality of nested rollouts, except the wall-clock time ``t`` of an ``episode`` info (SB3's Monitor
    form: seconds since the env was made, never reproducible)."""
    if isinstance(a, dict):
        if set(a) == {"r", "l", "t"}:
            return b.keys() == a.keys() and a["r"] == b["r"] and a["l"] == b["l"]
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b)
    return a == b


def test_multistep_determinism_across_episode_boundary():
    """PettingZoo's seed test compares one step only: 300 steps, over two episode ends, compared exactly."""
    t1 = _rollout(parallel_env(**SHORT), seed=4)
    t2 = _rollout(parallel_env(**SHORT), seed=4)
    t3 = _rollout(parallel_env(**SHORT), seed=5)
    assert _equal(t1, t2)
    assert not _equal(t1, t3)
    assert any(isinstance(x, tuple) and x[4].get("cylinder_0", {}).get("episode") is not None for x in t1)


def test_batched_core_env_k_equals_single_env():
    cfg = load_config(overrides=["env.num_envs=3", "env.episode_steps=40"])
    core = TandemCore(cfg)
    core.reset(seed=20)
    singles = [parallel_env(episode_steps=40) for _ in range(3)]
    obs_s = [e.reset(seed=20 + k)[0] for k, e in enumerate(singles)]
    for k in range(3):
        np.testing.assert_array_equal(core.local_observation(0)[k].numpy(), obs_s[k]["cylinder_0"])
    g = torch.Generator().manual_seed(3)
    for _ in range(60):
        a = torch.rand(3, 2, generator=g) * 2 - 1
        res = core.step(a)
        done = res.terminated | res.truncated
        for k, env in enumerate(singles):
            if not env.agents:
                env.reset()
            o, r, *_ = env.step({"cylinder_0": a[k, :1].numpy(), "cylinder_1": a[k, 1:].numpy()})
            assert r["cylinder_0"] == pytest.approx(float(res.reward[k]), abs=1e-6)
            np.testing.assert_allclose(o["cylinder_1"], core.local_observation(1)[k].numpy(), atol=1e-6)
        core.reset_envs(done)


def test_reward_by_hand():
    cfg = load_config(overrides=["env.num_envs=2", "reward.w_u=0.2", "reward.w_d=0.8", "reward.window=5"])
    core = TandemCore(cfg)
    core.reset(seed=1)
    res = core.step(torch.zeros(2, 2))
    t = cfg.obs.history
    obs = res.obs.numpy().astype(np.float64)
    y_u, y_d = obs[:, t - 5:t], obs[:, 2 * t - 5:2 * t]       # the last N_w = 5 samples of each displacement block
    expected = -(0.2 * np.sqrt((y_u ** 2).mean(1)) + 0.8 * np.sqrt((y_d ** 2).mean(1)))
    np.testing.assert_allclose(res.reward.numpy(), expected, rtol=1e-5)


def test_rsl_rl_and_sb3_views_give_the_core_rewards():
    from marl_viv.envs.rsl_rl_env import TandemRslRlEnv
    from marl_viv.envs.sb3_env import TandemSB3VecEnv

    cfg = load_config(overrides=["env.num_envs=4", "env.episode_steps=30", "seed=9"])
    core, rsl, sb3 = TandemCore(cfg), TandemRslRlEnv(cfg), TandemSB3VecEnv(cfg)
    core.reset(seed=9)
    sb3.reset()
    g = torch.Generator().manual_seed(0)
    saw_timeout = False
    for _ in range(45):
        a = torch.rand(4, 2, generator=g) * 2 - 1
        ref = core.step(a)
        _, r_rsl, d_rsl, extras = rsl.step(a)
        sb3.step_async(a.numpy())
        _, r_sb3, d_sb3, infos = sb3.step_wait()
        torch.testing.assert_close(r_rsl, ref.reward.float())
        np.testing.assert_allclose(r_sb3, ref.reward.numpy(), rtol=1e-6)
        done = ref.terminated | ref.truncated
        assert torch.equal(d_rsl.bool(), done) and np.array_equal(d_sb3, done.numpy())
        if bool(done.any()):
            saw_timeout = True
            assert bool(extras["time_outs"].all()) and "VIV/delta_upstream" in extras["log"]
            assert all(info["TimeLimit.truncated"] and "terminal_observation" in info for info in infos)
        core.reset_envs(done)
    assert saw_timeout
    obs = rsl.get_observations()
    assert set(obs.keys()) == {"policy", "critic", "cylinder_0", "cylinder_1"} and obs["policy"].shape == (4, 60)


def test_rsl_rl_view_returns_groups_asked_for_on_the_learners_device():
    """A learner on another device than the core (a GPU learner over a CPU plant) gets everything it reads on its
    own device. No second real device here: the 'meta' device stands in (it holds shapes, no values)."""
    from marl_viv.envs.rsl_rl_env import TandemRslRlEnv

    cfg = load_config(overrides=["env.num_envs=3", "env.episode_steps=2"])
    view = TandemRslRlEnv(cfg, groups=["critic", "cylinder_1"], device="meta")
    obs = view.get_observations()
    assert sorted(obs.keys()) == ["critic", "cylinder_1"] and obs.device == torch.device("meta")
    assert all(v.device == torch.device("meta") for v in obs.values()) and obs["cylinder_1"].shape == (3, 30)
    for _ in range(2):                                        # the second step ends the episodes (time-outs)
        obs, reward, done, extras = view.step(torch.zeros(3, 2))
    assert {t.device.type for t in (reward, done, extras["time_outs"], *obs.values())} == {"meta"}
    assert reward.shape == (3,) and done.dtype == torch.long and "VIV/delta_upstream" in extras["log"]
    same = TandemRslRlEnv(cfg, device="cpu")
    assert not same._move and same.get_observations()["policy"].device == torch.device("cpu")


def test_short_sb3_ppo_run_changes_the_policy():
    from stable_baselines3 import PPO

    from marl_viv.envs.sb3_env import TandemSB3VecEnv

    env = TandemSB3VecEnv(load_config(overrides=["env.num_envs=2", "env.episode_steps=64"]))
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=2, seed=0, device="cpu")
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=256)
    assert any(not torch.equal(a, b) for a, b in zip(before, model.policy.parameters()))


def test_short_rsl_rl_learn_changes_the_policy(tmp_path):
    from rsl_rl.runners import OnPolicyRunner

    from marl_viv.algo.rsl_ppo import runner_cfg
    from marl_viv.envs.rsl_rl_env import TandemRslRlEnv

    env = TandemRslRlEnv(load_config(overrides=["env.num_envs=8", "env.episode_steps=32"]))
    runner = OnPolicyRunner(env, runner_cfg(num_steps_per_env=16, hidden=(32, 32)), log_dir=str(tmp_path))
    before = [p.detach().clone() for p in runner.alg.actor.parameters()]
    runner.learn(num_learning_iterations=2)
    assert any(not torch.equal(a, b) for a, b in zip(before, runner.alg.actor.parameters()))


def test_bad_input_is_a_clear_error():
    env = parallel_env(**SHORT)
    env.reset(seed=0)
    with pytest.raises(ActionError, match="missing \\['cylinder_1'\\]"):
        env.step({"cylinder_0": np.zeros(1)})
    with pytest.raises(ActionError, match="shape"):
        env.step({"cylinder_0": np.zeros(2), "cylinder_1": np.zeros(1)})
    with pytest.raises(ActionError, match="NaN"):
        env.step({"cylinder_0": np.array([np.nan]), "cylinder_1": np.zeros(1)})
    with pytest.raises(ConfigError, match="Did you mean 'env.arrangement'"):
        parallel_env(arangement="staggered")
    with pytest.raises(ConfigError, match="'env.actuation' has the value 'half'"):
        parallel_env(actuation="half")
    core = TandemCore(load_config(overrides=["env.num_envs=2"]))
    with pytest.raises(ActionError, match=r"expected \(2, 2\)"):
        core.step(torch.zeros(3, 2))


def test_uncontrolled_fraction_restarts_only_its_envs_from_the_developed_state():
    """env.uncontrolled_fraction: the first round(f N) envs restart from a developed uncontrolled state at each
    episode end (as deployments start); the others run on; each restarted env equals a fresh developed reset."""
    cfg = load_config(files=["underactuated_inline_asym"],
                      overrides=["env.num_envs=4", "env.episode_steps=20", "env.uncontrolled_fraction=0.5"])
    core = TandemCore(cfg)
    core.reset(seed=0)
    assert core.uncontrolled_envs.tolist() == [True, True, False, False]
    for _ in range(20):
        res = core.step(torch.ones(4, 1))
    assert bool(res.truncated.all())
    before = core.plant.x.clone()
    core.reset_envs(res.truncated)
    ref = TandemCore(cfg)                             # the same plant, reset by hand with the same stream
    ref.reset(seed=0)
    for _ in range(20):
        ref.step(torch.ones(4, 1))
    ref.plant.reset(torch.tensor([0, 1]))
    assert torch.equal(core.plant.x, ref.plant.x)
    assert not torch.equal(core.plant.x[:, :2], before[:, :2]) and torch.equal(core.plant.x[:, 2:], before[:, 2:])
    h = core.hist
    assert torch.equal(h[:2, 2:], torch.zeros_like(h[:2, 2:]))            # restarted: no past commands
    assert bool((h[:2, 0:2] == h[:2, 0:2, :1]).all())                    # and a constant displacement history
    assert bool((h[2:, 2] == 1.0).all())                                 # the others keep their history
    assert core.ep_restarted.tolist() == [True, True, False, False]      # episode metrics tell them apart
    for _ in range(20):
        res = core.step(torch.ones(4, 1))
    assert res.episode["restarted"].tolist() == [True, True, False, False]
    from marl_viv.envs.rsl_rl_env import episode_log

    log = episode_log(res.episode)
    assert log["VIV/steady_delta_downstream"] == pytest.approx(float(res.episode["delta"][2:, 1].mean()))
    never = TandemCore(load_config(files=["underactuated_inline_asym"], overrides=["env.num_envs=4"]))
    assert not bool(never.uncontrolled_envs.any())
