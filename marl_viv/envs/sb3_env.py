"""Stable-Baselines3 view: a ``VecEnv`` over the batched :class:`TandemCore` (not a loop over single envs).

Finished episodes are auto-reset inside ``step_wait`` with ``terminal_observation`` and ``TimeLimit.truncated``
in their info dicts, so SB3 bootstraps time limits, ``episode`` ({"r", "l", "t"}, as SB3's Monitor writes it) and
``viv`` (the task's diagnostics, see :func:`marl_viv.envs.core.episode_infos`).
"""

from __future__ import annotations

import time

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from marl_viv.config import Cfg
from marl_viv.envs.core import TandemCore, episode_infos
from marl_viv.envs.pettingzoo_env import joint_space


class TandemSB3VecEnv(VecEnv):
    """SB3 VecEnv over a batched core (``cfg.env.num_envs`` envs)."""

    def __init__(self, cfg: Cfg | TandemCore):
        self.core = cfg if isinstance(cfg, TandemCore) else TandemCore(cfg)
        self.render_mode = None
        action_space = spaces.Box(-1.0, 1.0, shape=(self.core.actuated,), dtype=np.float32)
        super().__init__(self.core.num_envs, joint_space(self.core), action_space)
        self._actions = None
        self._seed = self.core.cfg.seed
        self._t0 = time.time()

    def reset(self) -> np.ndarray:
        """SB3 VecEnv API: the observations of a fresh start."""
        obs = self.core.reset(seed=self._seed)
        self._seed = None
        return obs.cpu().numpy().astype(np.float32)

    def step_async(self, actions: np.ndarray) -> None:
        """SB3 VecEnv API: keep the actions for step_wait."""
        self._actions = np.asarray(actions).reshape(self.num_envs, -1)

    def step_wait(self) -> tuple:
        """SB3 VecEnv API: step every env; finished envs restart (terminal observation in the info)."""
        res = self.core.step(torch.as_tensor(self._actions))
        done = (res.terminated | res.truncated)
        obs = res.obs.cpu().numpy().astype(np.float32)
        # SB3's API is a list of info dicts; only finished envs (a handful at episode ends) get entries.
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        if res.episode:
            truncated = res.truncated.cpu().numpy()
            for i, info in episode_infos(res.episode, self._t0).items():
                infos[i] = {"terminal_observation": obs[i].copy(), "TimeLimit.truncated": bool(truncated[i]), **info}
            self.core.reset_envs(done)
            obs = self.core.observation().cpu().numpy().astype(np.float32)
        return obs, res.reward.cpu().numpy().astype(np.float32), done.cpu().numpy(), infos

    def close(self) -> None:
        """Nothing to release."""
        pass

    def seed(self, seed: int | None = None) -> list:
        """SB3 VecEnv API: the seed is the config's (``seed``); returns one per env."""
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def get_attr(self, attr_name, indices=None) -> list:
        """SB3 VecEnv API: an attribute of the view, once per env."""
        return [getattr(self, attr_name)] * len(self._idx(indices))

    def set_attr(self, attr_name, value, indices=None) -> None:
        """SB3 VecEnv API: set an attribute of the view."""
        setattr(self, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs) -> list:
        """SB3 VecEnv API: call a method of the view, once per env."""
        return [getattr(self, method_name)(*args, **kwargs)] * len(self._idx(indices))

    def env_is_wrapped(self, wrapper_class, indices=None) -> list:
        """SB3 VecEnv API: no env is wrapped."""
        return [False] * len(self._idx(indices))

    def _idx(self, indices):
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else list(indices)
