"""``tandem_viv_v0``: rotary control of flow-induced vibration of two tandem cylinders (PettingZoo Parallel API).

## Description
Two elastically mounted cylinders in a water channel, spaced 5.5 D, the downstream one inline (H/D = 0) or
staggered (H/D = 1), vibrate across the flow (vortex- and wake-induced vibration). A DC motor spins each cylinder
about its axis. Each agent commands one motor at 10 Hz; the team is rewarded for calming both cylinders. The plant
is marl_viv's calibrated surrogate (or a physical rig); this class is a thin adapter over
:class:`marl_viv.envs.core.TandemCore`, which owns observations, rewards and metrics.

## Agents
``cylinder_0`` (upstream motor) and ``cylinder_1`` (downstream motor). With ``actuation="underactuated"`` only
``cylinder_0`` exists and the downstream motor is held at 0.

## Action Space
| agent | shape | range | meaning |
|---|---|---|---|
| cylinder_i | (1,) | [-1, 1] | PWM command of the motor (upstream +-600 rpm, downstream +-400 rpm at full command) |

## Observation Space
Per agent, oldest sample first (T = ``obs.history``, default 15):
| indices | quantity | units |
|---|---|---|
| [0, T) | own cylinder's measured displacement Y/D | D |
| [T, 2T) | own motor's last T commands | [-1, 1] |
| [2T, 3T) | the neighbour's displacement (only with ``include_neighbour=True``) | D |

``state()`` / ``state_space`` give the global state for a centralised critic: Y_u/D, Y_d/D, a_u, a_d histories
(4T values).

## Rewards
A shared team reward, ``-w_u RMS_Nw(Y_u/D) - w_d RMS_Nw(Y_d/D)`` over the last N_w = ``reward.window`` samples.

## Starting State
The developed, uncontrolled vibration at the chosen reduced velocity (from a bank of limit-cycle states), followed
by T uncontrolled steps that fill the history. The rig is never started from rest.

## Episode End
Truncation after ``episode_steps`` (256 = 25.6 s). Termination only for a safety abort (|Y/D| > ``safety_limit``).
With ``reset_plant="never"`` (default) the plant runs on across episodes, as the rig does. At an episode's end each
agent's info holds ``episode`` = ``{"r": return, "l": length, "t": wall seconds since the env was made}`` (the form
SB3's Monitor writes, so SuperSuit's route into SB3 logs it) and ``viv``, the task's metrics (RMS, Delta, rpm, ...).

## Arguments
``parallel_env(**overrides)``: keywords are env config fields (``actuation``, ``arrangement``,
``episode_steps``, ``reset_plant``, ``safety_limit``, ``device``), or ``plant``, ``obs``, ``reward`` dicts, or
``config=`` a full :class:`marl_viv.config.Cfg`. Example:
``parallel_env(actuation="underactuated", arrangement="staggered", reward={"w_u": 0.2, "w_d": 0.8})``.

## Version History
* v0: initial release.
"""

from __future__ import annotations

import functools
import time

import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv

from marl_viv.envs.build import build_config
from marl_viv.envs.core import TandemCore, episode_infos, local_columns, obs_blocks
from marl_viv.errors import ActionError


def parallel_env(**overrides) -> "TandemVIVParallelEnv":
    """Create the PettingZoo parallel env (see the module docstring for the keywords)."""
    return TandemVIVParallelEnv(**overrides)


def local_space(core: TandemCore) -> spaces.Box:
    """Box of a local observation: Y/D blocks bounded by Y_BOUND, command blocks and the clock by 1."""
    return _box(core, local_columns(0, core.cfg))


def joint_space(core: TandemCore) -> spaces.Box:
    """Box of the joint observation / global state (4T, + 2 with the clock)."""
    return _box(core, list(range(core.obs_dim)))


def _box(core: TandemCore, columns: list[int]) -> spaces.Box:
    high = np.concatenate([np.full(stop - start, bound) for _, start, stop, bound in obs_blocks(core.cfg)])
    high = high[columns].astype(np.float32)
    return spaces.Box(-high, high, dtype=np.float32)


class TandemVIVParallelEnv(ParallelEnv):
    """PettingZoo ParallelEnv over a one-env :class:`TandemCore` (see the module docstring)."""

    metadata = {"name": "tandem_viv_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, **overrides):
        cfg = build_config(overrides, num_envs=1)
        self.core = TandemCore(cfg)
        self.possible_agents = list(self.core.agents)
        self.agents: list[str] = []
        self.render_mode = None
        self._t0 = time.time()
        self._local = local_space(self.core)
        self._action = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.state_space = joint_space(self.core)
        if self.core.state_dim > self.core.obs_dim:     # obs.critic_params: log factors of the plant parameters
            extra = self.core.state_dim - self.core.obs_dim
            self.state_space = spaces.Box(np.concatenate([self.state_space.low, np.full(extra, -np.inf)]),
                                          np.concatenate([self.state_space.high, np.full(extra, np.inf)]),
                                          dtype=np.float32)

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Box:
        """PettingZoo API: the agent's observation space."""
        return self._local

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Box:
        """PettingZoo API: the agent's action space."""
        return self._action

    def _observations(self) -> dict[str, np.ndarray]:
        return {a: self.core.local_observation(i)[0].cpu().numpy().astype(np.float32)
                for i, a in enumerate(self.possible_agents)}

    def state(self) -> np.ndarray:
        """The global state (both cylinders' histories), for a centralised critic."""
        return self.core.state()[0].cpu().numpy().astype(np.float32)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple:
        """PettingZoo API: observations and infos by agent."""
        self.core.reset(seed=seed)
        self.agents = list(self.possible_agents)
        return self._observations(), {a: {} for a in self.agents}

    def step(self, actions: dict) -> tuple:
        """PettingZoo API: observations, rewards, terminations, truncations, infos by agent."""
        if not self.agents:
            raise ActionError("step() called on a finished episode: call reset() first.")
        missing = [a for a in self.agents if a not in actions]
        extra = [a for a in actions if a not in self.possible_agents]
        if missing or extra:
            raise ActionError(f"Actions must have one entry per live agent {self.agents}; missing {missing}, "
                              f"unknown {extra}.")
        cols = []
        for a in self.possible_agents:
            v = np.asarray(actions[a], dtype=np.float64).reshape(-1)
            if v.shape != (1,):
                raise ActionError(f"Action of {a} has shape {np.shape(actions[a])}, expected (1,): one PWM command "
                                  f"in [-1, 1].")
            cols.append(v)
        res = self.core.step(torch.as_tensor(np.stack(cols, axis=1)))
        obs = self._observations()
        r = float(res.reward[0])
        term, trunc = bool(res.terminated[0]), bool(res.truncated[0])
        infos = {a: {} for a in self.agents}
        if res.episode:
            info = episode_infos(res.episode, self._t0)[0]
            infos = {a: {"episode": dict(info["episode"]), "viv": info["viv"]} for a in self.agents}
            self.core.reset_envs(res.terminated | res.truncated)
        rewards = {a: r for a in self.agents}
        terminations = {a: term for a in self.agents}
        truncations = {a: trunc for a in self.agents}
        if term or trunc:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def close(self) -> None:
        """Nothing to release (the plant holds no external resource)."""
        pass
