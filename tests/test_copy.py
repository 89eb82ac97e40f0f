"""Envs that copy and travel: pickle / deepcopy bit for bit, and third-party vectorisers with fork and spawn."""

import copy
import pickle

import numpy as np
import pytest
import torch

import marl_viv  # noqa: F401  (registers marl_viv/TandemVIV-v0 in this process)
from marl_viv.config import load_config
from marl_viv.envs import TandemCore, parallel_env

ENV_ID = "marl_viv:marl_viv/TandemVIV-v0"      # "module:id": gymnasium imports marl_viv first, in any process


def _pz_rollout(env, steps, seed):
    g = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        if not env.agents:
            out.append(env.reset()[0]["cylinder_0"])
        acts = {a: g.uniform(-1, 1, 1).astype(np.float32) for a in env.agents}
        obs, rew, *_ = env.step(acts)
        out.append((obs["cylinder_0"], rew["cylinder_0"]))
    return out


def _gym_rollout(env, steps, seed):
    g = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        obs, r, term, trunc, _ = env.step(g.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        out.append((obs, r))
        if term or trunc:
            out.append(env.reset()[0])
    return out


def _core_rollout(core, steps, seed):
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(steps):
        res = core.step(torch.rand(core.num_envs, core.actuated, generator=g) * 2 - 1)
        out.append((res.obs.clone(), res.reward.clone()))
        core.reset_envs(res.terminated | res.truncated)
    return out


def _same(a, b) -> bool:
    for x, y in zip(a, b, strict=True):
        xs, ys = (x, y) if isinstance(x, tuple) else ((x,), (y,))
        for u, v in zip(xs, ys, strict=True):
            if not np.array_equal(np.asarray(u), np.asarray(v)):
                return False
    return True


@pytest.mark.parametrize("copier", [lambda e: pickle.loads(pickle.dumps(e)), copy.deepcopy],
                         ids=["pickle", "deepcopy"])
def test_every_env_copies_and_steps_on_bit_for_bit(copier):
    """A copy taken mid-episode continues exactly as the original for 300 steps (over three episode ends)."""
    import gymnasium as gym

    pz = parallel_env(episode_steps=100)
    pz.reset(seed=4)
    _pz_rollout(pz, 37, 0)
    gy = gym.make("marl_viv/TandemVIV-v0", episode_steps=100, actuation="underactuated")
    gy.reset(seed=5)
    _gym_rollout(gy, 41, 0)
    core = TandemCore(load_config(overrides=["env.num_envs=3", "env.episode_steps=100",
                                             "env.uncontrolled_fraction=0.34"]))
    core.reset(seed=6)
    _core_rollout(core, 53, 0)
    for env, roll in ((pz, _pz_rollout), (gy, _gym_rollout), (core, _core_rollout)):
        twin = copier(env)
        a, b = roll(env, 300, 1), roll(twin, 300, 1)
        assert _same(a, b), type(env).__name__
        assert not _same(a, roll(twin, 300, 2))                       # the rollouts do depend on the actions


@pytest.mark.parametrize("start", ["fork", "spawn"])
def test_sb3_subproc_vec_env_by_id_learns(start, tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    venv = make_vec_env(ENV_ID, n_envs=2, seed=0, vec_env_cls=SubprocVecEnv, vec_env_kwargs={"start_method": start},
                        env_kwargs={"episode_steps": 32})
    try:
        model = PPO("MlpPolicy", venv, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
        before = [p.clone() for p in model.policy.parameters()]
        model.learn(64)
        assert any(not torch.equal(x, y) for x, y in zip(before, model.policy.parameters()))
        obs = venv.reset()
        assert obs.shape == (2, 60) and np.isfinite(obs).all()
    finally:
        venv.close()
    # an env built here and sent to the workers (pickled with its compiled plant): they step it on from its state
    import gymnasium as gym

    here = gym.make("marl_viv/TandemVIV-v0", episode_steps=32)
    here.reset(seed=11)
    ref = copy.deepcopy(here)
    sent = SubprocVecEnv([lambda e=here: e], start_method=start)
    try:
        a = np.full((1, 2), 0.5, dtype=np.float32)
        obs, *_ = sent.step(a)
        np.testing.assert_array_equal(obs[0], ref.step(a[0])[0])
    finally:
        sent.close()


@pytest.mark.parametrize("start", ["fork", "spawn"])
def test_gymnasium_async_vector_env_equals_sync(start):
    import gymnasium as gym

    fns = [lambda: gym.make(ENV_ID, episode_steps=20)] * 2
    sync, asyn = gym.vector.SyncVectorEnv(fns), gym.vector.AsyncVectorEnv(fns, context=start)
    try:
        o1, _ = sync.reset(seed=[3, 4])
        o2, _ = asyn.reset(seed=[3, 4])
        np.testing.assert_array_equal(o1, o2)
        g = np.random.default_rng(0)
        for _ in range(30):                                          # one autoreset on the way
            a = g.uniform(-1, 1, (2, 2)).astype(np.float32)
            s1, s2 = sync.step(a), asyn.step(a)
            for x, y in zip(s1[:4], s2[:4]):
                np.testing.assert_array_equal(x, y)
    finally:
        sync.close()
        asyn.close()


def test_pettingzoo_parallel_aec_round_trip():
    from pettingzoo.utils.conversions import aec_to_parallel, parallel_to_aec

    env, back = parallel_env(episode_steps=40), aec_to_parallel(parallel_to_aec(parallel_env(episode_steps=40)))
    o1, _ = env.reset(seed=9)
    o2, _ = back.reset(seed=9)
    assert all(np.array_equal(o1[a], o2[a]) for a in o1)
    g = np.random.default_rng(1)
    for _ in range(39):
        acts = {a: g.uniform(-1, 1, 1).astype(np.float32) for a in env.agents}
        r1, r2 = env.step(acts), back.step(acts)
        for d1, d2 in zip(r1[:2], r2[:2]):
            assert all(np.array_equal(np.asarray(d1[a]), np.asarray(d2[a])) for a in d1)
    assert env.agents == back.agents
