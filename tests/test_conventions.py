"""The ecosystem's info conventions: ``info["episode"]`` is {"r", "l", "t"} where a view writes it, the task's
metrics are under ``info["viv"]``, and PettingZoo's documented SuperSuit route trains SB3's PPO on the env."""

import numpy as np
import pytest
import torch

from marl_viv.config import load_config
from marl_viv.envs import parallel_env

SHORT = {"episode_steps": 32}
VIV_KEYS = {"length", "reward", "rms", "delta", "mean_rpm", "dominant_freq_hz", "phase_deg", "saturated", "restarted"}


def test_supersuit_route_trains_sb3_ppo_and_logs_the_episode_return():
    """PettingZoo's SB3 tutorial route: pettingzoo_env_to_vec_env_v1 + concat_vec_envs_v1 + PPO.learn."""
    ss = pytest.importorskip("supersuit")
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    venv = ss.pettingzoo_env_to_vec_env_v1(parallel_env(actuation="fully_actuated", **SHORT))
    venv = ss.concat_vec_envs_v1(venv, 1, num_cpus=0, base_class="stable_baselines3")

    class Sums(BaseCallback):
        """Sum each agent's step rewards and compare at its episode's end with the logged return."""

        def __init__(self):
            super().__init__()
            self.running, self.pairs = np.zeros(2), []

        def _on_step(self) -> bool:
            self.running += self.locals["rewards"]
            for k, info in enumerate(self.locals["infos"]):
                if "episode" in info:
                    self.pairs.append((info["episode"], self.running[k], info["viv"]))
                    self.running[k] = 0.0
            return True

    sums = Sums()
    # no seed= to PPO: SuperSuit's ConcatVecEnv has no seed() (a SuperSuit limitation, not marl_viv's)
    model = PPO("MlpPolicy", venv, n_steps=256, batch_size=128, n_epochs=2, verbose=0, device="cpu")
    model.learn(2048, callback=sums)
    assert len(sums.pairs) == 2048 // 32                     # SB3 counts a step of each of the two agents
    for ep, summed, viv in sums.pairs:
        assert set(ep) == {"r", "l", "t"} and ep["l"] == 32 and ep["t"] >= 0.0
        assert ep["r"] == pytest.approx(summed, rel=1e-5)
        assert set(viv) == VIV_KEYS and viv["delta"].shape == (2,)
    logged = list(model.ep_info_buffer)                       # what SB3's dump_logs averages
    assert logged and all(e["l"] == 32 for e in logged)
    assert np.mean([e["r"] for e in logged]) == pytest.approx(np.mean([p[0]["r"] for p in sums.pairs[-len(logged):]]))


def test_gymnasium_view_leaves_episode_to_record_episode_statistics():
    import gymnasium as gym

    import marl_viv  # noqa: F401  (registers the id)

    env = gym.wrappers.RecordEpisodeStatistics(gym.make("marl_viv/TandemVIV-v0", **SHORT))
    env.reset(seed=3)
    total, info, done = 0.0, {}, False
    while not done:
        _, r, term, trunc, info = env.step(env.action_space.sample() * 0)
        total += r
        done = term or trunc
    assert info["episode"]["l"] == 32 and info["episode"]["r"] == pytest.approx(total, rel=1e-6)
    assert set(info["viv"]) == VIV_KEYS


def test_sb3_vecenv_view_episode_and_viv():
    from marl_viv.envs.sb3_env import TandemSB3VecEnv

    cfg = load_config(overrides=["env.num_envs=3", "env.episode_steps=8"])
    venv = TandemSB3VecEnv(cfg)
    venv.reset()
    total = np.zeros(3)
    for _ in range(8):
        _, r, done, infos = venv.step(np.zeros((3, 2), dtype=np.float32))
        total += r
    assert done.all()
    for i, info in enumerate(infos):
        assert set(info["episode"]) == {"r", "l", "t"} and info["episode"]["l"] == 8
        assert info["episode"]["r"] == pytest.approx(total[i], rel=1e-5)
        assert set(info["viv"]) == VIV_KEYS
        assert torch.is_tensor(info["viv"]["delta"]) is False
