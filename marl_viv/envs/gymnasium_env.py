"""``marl_viv/TandemVIV-v0``: the tandem-cylinder task as one Gymnasium agent with a joint action.

## Description
The same task as the PettingZoo env ``tandem_viv_v0`` (see :mod:`marl_viv.envs.pettingzoo_env`), seen by a single
agent that commands every actuated motor. A thin adapter over :class:`marl_viv.envs.core.TandemCore`.

## Action Space
``Box(-1, 1, (2,))`` fully actuated (upstream, downstream PWM), ``Box(-1, 1, (1,))`` underactuated (upstream).

## Observation Space
``Box((4T,))``: the last T samples of Y_u/D, Y_d/D, a_u, a_d as four blocks, oldest first (Y bounded by +-10 D).

## Rewards
``-w_u RMS_Nw(Y_u/D) - w_d RMS_Nw(Y_d/D)``.

## Starting State
The developed uncontrolled vibration, then T uncontrolled steps that fill the history.

## Episode End
Truncation after ``episode_steps`` (256); termination only for a safety abort (|Y/D| > ``safety_limit``). At an
episode's end ``info["viv"]`` holds the task's metrics (RMS, Delta, rpm, ...); ``info["episode"]`` (r, l, t) is left
to the usual wrapper, ``gymnasium.wrappers.RecordEpisodeStatistics`` or SB3's ``Monitor``.

## Arguments
``gymnasium.make("marl_viv/TandemVIV-v0", **overrides)`` with the keywords of ``marl_viv.envs.parallel_env``.

## Version History
* v0: initial release.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from marl_viv.envs.build import build_config
from marl_viv.envs.core import TandemCore, episode_infos
from marl_viv.envs.pettingzoo_env import joint_space
from marl_viv.errors import ActionError


class TandemVIVEnv(gym.Env):
    """Single-agent Gymnasium env over a one-env :class:`TandemCore` (see the module docstring)."""

    metadata = {"render_modes": []}

    def __init__(self, render_mode=None, **overrides):
        cfg = build_config(overrides, num_envs=1)
        self.core = TandemCore(cfg)
        self.observation_space = joint_space(self.core)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(self.core.actuated,), dtype=np.float32)
        self.render_mode = render_mode

    def _obs(self) -> np.ndarray:
        return self.core.observation()[0].cpu().numpy().astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple:
        """Gymnasium API: the first observation and info."""
        super().reset(seed=seed)
        self.core.reset(seed=seed)
        return self._obs(), {}

    def step(self, action) -> tuple:
        """Gymnasium API: (observation, reward, terminated, truncated, info)."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.core.actuated,):
            raise ActionError(f"Action has shape {a.shape}, expected ({self.core.actuated},): one PWM command in "
                              f"[-1, 1] per actuated motor ({', '.join(self.core.agents)}).")
        res = self.core.step(torch.as_tensor(a)[None])
        info = {}
        if res.episode:
            # no info["episode"]: in Gymnasium a wrapper writes it (RecordEpisodeStatistics, SB3's Monitor), and
            # RecordEpisodeStatistics refuses an env that already has the key
            info["viv"] = episode_infos(res.episode, 0.0)[0]["viv"]
            self.core.reset_envs(res.terminated | res.truncated)
        return self._obs(), float(res.reward[0]), bool(res.terminated[0]), bool(res.truncated[0]), info
