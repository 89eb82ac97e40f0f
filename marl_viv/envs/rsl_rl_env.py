"""rsl-rl view: a ``VecEnv`` over the batched :class:`TandemCore`, auto-reset inside ``step``.

Observation groups (a TensorDict of batch size num_envs, float32):
``policy`` (joint observation, 4T), ``critic`` (global state, 4T), and one group per actuated agent
(``cylinder_0``, ``cylinder_1``: local observations) for decentralised actors. ``extras["time_outs"]`` marks
truncations so PPO bootstraps them; ``extras["log"]`` carries episode metrics (means over finished episodes).
"""

from __future__ import annotations

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from marl_viv.config import Cfg
from marl_viv.envs.core import TandemCore


def episode_log(episode: dict, weights: tuple[float, float] | None = None) -> dict[str, float]:
    """Scalar means of finished-episode metrics under stable TensorBoard tags ``VIV/<metric>[_<cylinder>]``; with
    some envs restarting each episode, ``VIV/steady_delta_<cylinder>`` averages only those that ran on. With the
    reward ``weights`` (w_u, w_d), ``VIV/score`` = w_u Delta_u + w_d Delta_d (the underactuated benchmark's score,
    as a fraction)."""
    if not episode:
        return {}
    log = {"VIV/reward": episode["reward"].mean(), "VIV/phase_deg": episode["phase_deg"].mean()}
    if weights is not None:
        log["VIV/score"] = (weights[0] * episode["delta"][:, 0] + weights[1] * episode["delta"][:, 1]).mean()
    for j, cyl in enumerate(("upstream", "downstream")):
        log[f"VIV/rms_{cyl}"] = episode["rms"][:, j].mean()
        log[f"VIV/delta_{cyl}"] = episode["delta"][:, j].mean()
        log[f"VIV/mean_rpm_{cyl}"] = episode["mean_rpm"][:, j].mean()
        log[f"VIV/freq_hz_{cyl}"] = episode["dominant_freq_hz"][:, j].mean()
        log[f"VIV/saturated_{cyl}"] = episode["saturated"][:, j].mean()
    steady = ~episode["restarted"]
    if bool(steady.any()) and not bool(steady.all()):   # some envs restart (env.uncontrolled_fraction): the others
        for j, cyl in enumerate(("upstream", "downstream")):   # are in steady state, like a deployment's tail
            log[f"VIV/steady_delta_{cyl}"] = episode["delta"][steady, j].mean()
    return {k: float(v) for k, v in log.items()}


def observation_groups(core: TandemCore, names=None) -> TensorDict:
    """The observation TensorDict of a core: policy, critic, and one group per actuated agent (float32).

    ``names``: only these groups (None: all). A learner's rollout storage copies, and its mini-batches index, every
    group it is given, so a trainer asks for the groups its models read.
    """
    want = set(core.agents) | {"policy", "critic"} if names is None else set(names)
    groups = {}
    if "policy" in want:
        groups["policy"] = core.observation().float()
    if "critic" in want:
        groups["critic"] = core.state().float()
    for i, name in enumerate(core.agents):
        if name in want:
            groups[name] = core.local_observation(i).float()
    return TensorDict(groups, batch_size=[core.num_envs], device=core.device)


class TandemRslRlEnv(VecEnv):
    """rsl-rl VecEnv over a batched core.

    Args:
        cfg: root config (``env.num_envs`` sets the batch) or an existing core.
        groups: the observation groups to return (None: all; see :func:`observation_groups`); settable later.
        device: the learner's device, where observations, rewards and dones are returned (None: the core's);
            actions may come on either device.
    """

    def __init__(self, cfg: Cfg | TandemCore, groups=None, device=None):
        self.core = cfg if isinstance(cfg, TandemCore) else TandemCore(cfg)
        self.groups = groups
        self.num_envs = self.core.num_envs
        self.num_actions = self.core.actuated
        self.max_episode_length = self.core.episode_steps
        self.device = torch.device(device) if device is not None else self.core.device
        self._move = self.device != self.core.device
        self.cfg = {"env": "tandem_viv_v0"}
        self._obs = self.core.reset(seed=self.core.cfg.seed)

    @property
    def episode_length_buf(self) -> torch.Tensor:
        """Steps into the current episode. Shape (num_envs,)."""
        return self.core.ep_len

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.core.ep_len[:] = value.to(self.core.ep_len)

    def get_observations(self) -> TensorDict:
        """rsl-rl API: the observation groups of the current state."""
        obs = observation_groups(self.core, self.groups)
        return obs.to(self.device) if self._move else obs

    def step(self, actions: torch.Tensor) -> tuple:
        """rsl-rl API: (observations, rewards, dones, extras) of one step."""
        """Step, auto-reset finished episodes, and return (obs, rewards (N,), dones (N,), extras)."""
        res = self.core.step(actions)
        done = res.terminated | res.truncated
        # only "log": rsl-rl's logger prefers extras["episode"] and would average its per-cylinder tensors together
        w = self.core.cfg.reward
        extras = {"time_outs": res.truncated, "log": episode_log(res.episode, (w.w_u, w.w_d))}
        if res.episode:
            self.core.reset_envs(done)
        reward, done = res.reward.float(), done.long()
        if self._move:
            reward, done = reward.to(self.device), done.to(self.device)
            extras["time_outs"] = extras["time_outs"].to(self.device)
        return self.get_observations(), reward, done, extras
