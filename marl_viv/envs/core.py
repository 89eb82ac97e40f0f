"""The batched environment core: the only place that defines the tandem-cylinder control task.

Every view (PettingZoo, Gymnasium, rsl-rl, Stable-Baselines3) is a thin adapter over :class:`TandemCore`. Tensors
have ``num_envs`` as their first dimension.

Observation (the paper's): the last T control steps (``obs.history``, default 15) of four channels, oldest first,
as four contiguous blocks of T values each:

=========  ==================  ==============================================  ============
block      indices             quantity                                        units
=========  ==================  ==============================================  ============
0          ``[0, T)``          Y_u/D, measured upstream displacement           D
1          ``[T, 2T)``         Y_d/D, measured downstream displacement         D
2          ``[2T, 3T)``        a_u, upstream PWM command (after clipping)      [-1, 1]
3          ``[3T, 4T)``        a_d, downstream PWM command (0 if underactuated)  [-1, 1]
=========  ==================  ==============================================  ============

With ``obs.clock_hz`` = f > 0 two columns follow, ``[4T, 4T+2)``: sin and cos of 2 pi f t, t = k x 0.1 s and k
the control steps since the core's first reset (running on across episodes), for a policy that carries an
open-loop law. Local observation of agent i (multi-agent): its own Y_i/D and a_i blocks (``2T``), plus the
neighbour's Y/D block when ``obs.include_neighbour`` (``3T``), plus the clock. The global state for a centralised
critic is the joint observation. :func:`obs_blocks` gives the layout (the export's sidecar prints it).

Reward: ``r = -w_u RMS_Nw(Y_u/D) - w_d RMS_Nw(Y_d/D) - w_rate sum_i (a_i,t - a_i,t-1)^2``, RMS over the last N_w
measured samples (``reward.window``), the command-rate term over the actuated motors' clipped commands
(``reward.w_rate``, 0 by default: the paper's reward); one shared team reward in the multi-agent case.

Episodes: ``env.episode_steps`` steps (256 = 25.6 s), ended by truncation; ``terminated`` only for a safety abort
(|Y/D| > ``env.safety_limit``), which costs the rest of the episode at the limit (``reward.abort_penalty``):
otherwise, with negative rewards, driving a cylinder past the limit would be a way to end an episode cheaply. At
episode end the plant follows ``env.reset_plant``: ``never`` (runs on, as the rig), ``uncontrolled`` (developed
uncontrolled state) or ``randomised`` (the developed state of a parameter set drawn from ``env.randomise``'s
ranges); with ``never``, ``env.uncontrolled_fraction`` of the batch restarts from the developed uncontrolled state
each episode.

Training across plants (``env.randomise.redraw=episode``): at every episode start each env draws a parameter set
(natural frequencies, damping ratios, flow speed, motor lag and top speeds, Magnus slope, rotation forcing, sensor
noise; factor ranges in ``env.randomise``) from a pool of ``env.randomised_pool`` sets drawn once from the seed;
the draw uses the env's own stream and a per-env draw counter, so it is reproducible and differs across envs.

Metrics, per finished episode and cylinder: RMS(Y/D), Delta = 1 - RMS / RMS_baseline (the uncontrolled RMS of the
same parameters, from the plant's reset bank), mean and dominant frequency of each motor's rpm (FFT), phase lag of
the downstream motor behind the upstream one (Hilbert transform), fraction of saturated commands, and whether the
episode began from a reset of the plant (``restarted``) or ran on from the previous one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch

from marl_viv.config import RANDOMISED_FIELDS, Cfg, twin_plant
from marl_viv.errors import ActionError, ConfigError
from marl_viv.plant import SurrogatePlant, rng

ARRANGEMENT_OFFSET = {"inline": 0.0, "staggered": 1.0}


def effective_plant_cfg(cfg: Cfg, rig=None) -> "PlantCfg":  # noqa: F821 (config's PlantCfg)
    """The plant a task runs: ``cfg.plant`` with the offset of ``env.arrangement`` (as :class:`TandemCore` sets it),
    and a twin's ``plant:`` overrides when ``rig`` (a RigCfg) has them (what the emulator of that rig runs)."""
    import dataclasses

    env = cfg.env
    offset = cfg.plant.offset_over_d if env.arrangement == "custom" else ARRANGEMENT_OFFSET[env.arrangement]
    plant = dataclasses.replace(cfg.plant, offset_over_d=offset)
    return plant if rig is None else twin_plant(plant, rig)
AGENT_NAMES = ("cylinder_0", "cylinder_1")
Y_BOUND = 10.0              # observation-space bound of Y/D [D]; the safety abort acts well before
SATURATION = 0.99           # |a| at or above this counts as a saturated command
_STREAM_POOL = 11
BLOCKS = ("Y_u/D", "Y_d/D", "a_u", "a_d")


def obs_blocks(cfg: Cfg) -> list[tuple[str, int, int, float]]:
    """The joint observation's layout: (block, first column, end column, bound of its values)."""
    t = cfg.obs.history
    out = [(b, k * t, (k + 1) * t, Y_BOUND if k < 2 else 1.0) for k, b in enumerate(BLOCKS)]
    if cfg.obs.clock_hz > 0:
        out.append(("clock", 4 * t, 4 * t + 2, 1.0))
    return out


def local_columns(agent: int, cfg: Cfg) -> list[int]:
    """Columns of the joint observation that make agent ``agent``'s local observation (TandemCore's order)."""
    blocks = obs_blocks(cfg)
    own = [agent, 2 + agent] + ([1 - agent] if cfg.obs.include_neighbour else []) + ([4] if len(blocks) > 4 else [])
    return [c for b in own for c in range(blocks[b][1], blocks[b][2])]


@dataclass
class CoreStep:
    """The result of :meth:`TandemCore.step` (before any auto-reset).

    Attributes:
        obs: joint observation after the step. Shape (num_envs, obs_dim).
        reward: team reward. Shape (num_envs,).
        terminated: safety abort. Shape (num_envs,), bool.
        truncated: time limit reached (and not terminated). Shape (num_envs,), bool.
        episode: metrics of the episodes that ended at this step (``done`` envs only): name -> Shape (M,) or
            (M, 2), with ``episode["env_ids"]`` their indices; empty if no episode ended.
    """

    obs: torch.Tensor
    reward: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor
    episode: dict


class TandemCore:
    """Batched tandem-cylinder task over a :class:`SurrogatePlant` (or any plant with its API).

    Args:
        cfg: the root config (plant, env, obs, reward, seed).
        plant: an optional plant (for example the rig adapter); default: a SurrogatePlant built from ``cfg``.
    """

    def __init__(self, cfg: Cfg, plant=None):
        self.cfg = cfg
        env = cfg.env
        self.num_envs = env.num_envs
        self.device = torch.device(env.device)
        self.actuated = 2 if env.actuation == "fully_actuated" else 1
        self.agents = list(AGENT_NAMES[: self.actuated])
        self.history = cfg.obs.history
        self.window = cfg.reward.window
        self.episode_steps = env.episode_steps
        self.clock_hz = cfg.obs.clock_hz
        offset = cfg.plant.offset_over_d if env.arrangement == "custom" else ARRANGEMENT_OFFSET[env.arrangement]
        self.nominal = {"offset_over_d": offset}
        self.plant = plant or SurrogatePlant(cfg.plant, num_envs=self.num_envs, device=self.device,
                                             per_env=self.nominal, seed=cfg.seed)
        self.dtype = self.plant.dtype
        n, t = self.num_envs, self.history
        self.hist = torch.zeros(n, 4, t, dtype=self.dtype, device=self.device)   # channels x time, oldest first
        self.ywin = torch.zeros(n, self.window, 2, dtype=self.dtype, device=self.device)
        self.ep_len = torch.zeros(n, dtype=torch.long, device=self.device)
        self.clock = torch.zeros(n, dtype=torch.long, device=self.device)   # control steps since the first reset
        self.ep_y = torch.zeros(n, self.episode_steps, 2, dtype=self.dtype, device=self.device)
        self.ep_rpm = torch.zeros_like(self.ep_y)
        self.ep_sat = torch.zeros(n, 2, dtype=self.dtype, device=self.device)
        self.ep_reward = torch.zeros(n, dtype=self.dtype, device=self.device)
        self.baseline = torch.ones(n, 2, dtype=self.dtype, device=self.device)
        self._pool = None
        self._started = False
        # env.uncontrolled_fraction: these envs restart from the developed uncontrolled state at every episode end
        n_unc = int(round(env.uncontrolled_fraction * n)) if env.reset_plant == "never" else 0
        self.uncontrolled_envs = torch.arange(n, device=self.device) < n_unc
        self.ep_restarted = torch.ones(n, dtype=torch.bool, device=self.device)   # episode began from a reset
        self.last_action = torch.zeros(n, 2, dtype=self.dtype, device=self.device)
        self.draws = torch.zeros(n, dtype=torch.int64, device=self.device)   # parameter draws per env so far
        self.redraw = env.randomise.redraw == "episode"
        if (self.redraw or env.reset_plant == "randomised") and not hasattr(self.plant, "set_params"):
            raise ConfigError(f"env.randomise.redraw={env.randomise.redraw!r} with env.reset_plant="
                              f"{env.reset_plant!r} draws plant parameters, but this plant "
                              f"({type(self.plant).__name__}, e.g. a rig) has physics that cannot be set. Allowed "
                              f"on a rig: env.randomise.redraw=never and env.reset_plant=never. Likely fix: add "
                              f"those overrides to the rig run or stage.")

    # ---------------------------------------------------------------------------------------------- dimensions
    @property
    def obs_dim(self) -> int:
        """Joint observation size: 4T, + 2 with the clock."""
        return obs_blocks(self.cfg)[-1][2]

    @property
    def local_obs_dim(self) -> int:
        """Per-agent observation size: 2T, or 3T with the neighbour's displacement; + 2 with the clock."""
        return len(local_columns(0, self.cfg))

    # ---------------------------------------------------------------------------------------------- observations
    def clock_features(self) -> torch.Tensor:
        """sin and cos of 2 pi f t (``obs.clock_hz`` = f, t = :attr:`clock` x the control period). Shape (N, 2)."""
        phase = (2 * torch.pi * self.clock_hz * self.plant.control_dt) * self.clock.double()
        return torch.stack((phase.sin(), phase.cos()), dim=1).to(self.dtype)

    def observation(self) -> torch.Tensor:
        """Joint observation (blocks Y_u, Y_d, a_u, a_d, oldest first; then the clock). Shape (num_envs, obs_dim)."""
        joint = self.hist.reshape(self.num_envs, -1)
        return torch.cat((joint, self.clock_features()), dim=1) if self.clock_hz > 0 else joint

    def local_observation(self, agent: int) -> torch.Tensor:
        """Local observation of agent 0 (upstream) or 1 (downstream). Shape (num_envs, local_obs_dim)."""
        own = [self.hist[:, agent], self.hist[:, 2 + agent]]
        if self.cfg.obs.include_neighbour:
            own.append(self.hist[:, 1 - agent])
        if self.clock_hz > 0:
            own.append(self.clock_features())
        return torch.cat(own, dim=1)

    @property
    def state_dim(self) -> int:
        """Global state size: obs_dim, plus one per randomised plant parameter with ``obs.critic_params``."""
        return self.obs_dim + (len(RANDOMISED_FIELDS) if self.cfg.obs.critic_params else 0)

    def state(self) -> torch.Tensor:
        """Global state for a centralised critic: the joint observation, and with ``obs.critic_params`` the
        :meth:`plant_factors`. Shape (num_envs, state_dim)."""
        if not self.cfg.obs.critic_params:
            return self.observation()
        return torch.cat((self.observation(), self.plant_factors()), dim=1)

    def plant_factors(self) -> torch.Tensor:
        """log(value / the task's value) of each randomised plant parameter (RANDOMISED_FIELDS order): 0 at
        nominal, and 0 for a plant whose parameters cannot be read (a rig). Shape (num_envs, 11)."""
        out = torch.zeros(self.num_envs, len(RANDOMISED_FIELDS), dtype=self.dtype, device=self.device)
        if not hasattr(self.plant, "params"):
            return out
        for j, name in enumerate(RANDOMISED_FIELDS):
            nominal = float(getattr(self.cfg.plant, name))
            if nominal > 0:
                out[:, j] = torch.log(self.plant.params(name).to(self.dtype) / nominal)
        return out

    # ---------------------------------------------------------------------------------------------- reset
    def reset(self, seed: int | None = None) -> torch.Tensor:
        """Start new episodes in every env.

        The first call, and any call with a seed, puts every plant into its developed uncontrolled state and runs
        max(T, N_w) uncontrolled steps so the history is real. Later calls without a seed follow
        ``env.reset_plant`` (with ``never`` the plant runs on, as the rig does: only the episode restarts).

        Returns:
            joint observation. Shape (num_envs, obs_dim).
        """
        if seed is None and self._started:
            self.reset_envs(torch.ones(self.num_envs, dtype=torch.bool, device=self.device))
            return self.observation()
        self._started = True
        ids = torch.arange(self.num_envs, device=self.device)
        if seed is not None:
            self.plant.reset(seed=seed, mode="initial")   # reseed every env stream (env k: seed + k)
            self.draws.zero_()
        if self.redraw or self.cfg.env.reset_plant == "randomised":
            self._randomise(ids)
        self.plant.reset(ids)
        self._refresh_baseline(ids)
        zeros = torch.zeros(self.num_envs, 2, dtype=self.dtype, device=self.device)
        for _ in range(max(self.history, self.window)):
            out = self.plant.step(zeros)
            self._push(out.y_over_d, zeros)
        self._clear_episode(ids)
        self.clock.zero_()
        self.ep_restarted[:] = True
        return self.observation()

    def reset_envs(self, done: torch.Tensor) -> None:
        """Start new episodes for the ``done`` envs (bool mask (num_envs,)), following ``env.reset_plant``."""
        ids = done.nonzero().flatten()
        if ids.numel() == 0:
            return
        policy = self.cfg.env.reset_plant
        fresh = (done if policy != "never" else done & self.uncontrolled_envs).nonzero().flatten()
        if self.redraw:               # every ending env draws; those that run on keep their state into the new set
            self._randomise(ids)
            self._refresh_baseline(ids)
        elif policy == "randomised" and fresh.numel():
            self._randomise(fresh)
        if fresh.numel():
            out = self.plant.reset(fresh)
            self._refresh_baseline(fresh)
            self.hist[fresh, 0:2] = out.y_over_d[fresh].to(self.dtype)[:, :, None]      # constant history
            self.hist[fresh, 2:4] = 0.0
            self.ywin[fresh] = out.y_over_d[fresh].to(self.dtype)[:, None, :]
        self._clear_episode(ids)
        self.ep_restarted[ids] = False
        self.ep_restarted[fresh] = True

    def pause_plant(self) -> bool:
        """A rig (a plant with ``idle``): hold it (safe action, logged) until :meth:`resume_plant`, while the learner
        is busy with anything but acting. Whether the plant can (False on the surrogate: nothing to do)."""
        idle = getattr(self.plant, "idle", None)
        if idle is None:
            return False
        idle()
        return True

    def resume_plant(self) -> bool:
        """End a :meth:`pause_plant` hold and rebuild the observation history and RMS window from the rig's newest
        ticks (``plant.recent``: Y/D and the command of each tick, the held ones' safe action included), so the
        next action is computed on the measurements of now, not of the hold's start. Whether there was a hold."""
        resume = getattr(self.plant, "resume", None)
        if resume is None or not resume():
            return False
        ticks = list(self.plant.recent)                 # [(y (2,), a (2,))], oldest first; num_envs = 1
        n, m = min(len(ticks), self.history), min(len(ticks), self.window)
        if n:
            y = torch.tensor([t[0] for t in ticks[-n:]], dtype=self.dtype, device=self.device)     # (n, 2)
            a = torch.tensor([t[1] for t in ticks[-n:]], dtype=self.dtype, device=self.device)
            # new tensors, not in-place writes: the rollout's tensors are inference tensors
            self.hist = torch.cat((self.hist[:, :, :self.history - n], torch.cat((y, a), dim=1).T[None]), dim=2)
            self.ywin = torch.cat((self.ywin[:, :self.window - m], y[-m:][None]), dim=1)
            self.last_action = a[-1:].clone()
        return True

    def _clear_episode(self, ids: torch.Tensor) -> None:
        self.ep_len[ids] = 0
        self.ep_y[ids] = 0.0
        self.ep_rpm[ids] = 0.0
        self.ep_sat[ids] = 0.0
        self.ep_reward[ids] = 0.0

    def _refresh_baseline(self, ids: torch.Tensor) -> None:
        self.baseline[ids] = self.plant.baseline_rms(ids).to(self.dtype)

    def _randomise(self, ids: torch.Tensor) -> None:
        """Give each env of ``ids`` a parameter set from the pool (:func:`parameter_pool`), picked by its own stream
        at its draw counter (so reproducible from the seed, different across envs, exact across a resume)."""
        if self._pool is None:
            self._pool = parameter_pool(self.cfg)
        m = self.cfg.env.randomised_pool
        u = rng.uniform(self.plant.seeds[ids], self.draws[ids], _STREAM_POOL)
        self.draws[ids] += 1
        pick = torch.clamp((u * m).long(), max=m - 1).cpu()
        self.plant.set_params(ids, **{k: v[pick] for k, v in self._pool.items()})

    # ---------------------------------------------------------------------------------------------- step
    def joint_action(self, actions: torch.Tensor) -> torch.Tensor:
        """Map the actuated commands (num_envs, 1 or 2) to the plant's (num_envs, 2) (a_d = 0 if underactuated)."""
        a = torch.as_tensor(actions, device=self.device)
        if a.ndim == 1 and self.actuated == 1 and a.shape[0] == self.num_envs:
            a = a[:, None]
        if a.shape != (self.num_envs, self.actuated):
            raise ActionError(f"Action has shape {tuple(a.shape)}, expected ({self.num_envs}, {self.actuated}): "
                              f"one PWM command in [-1, 1] per actuated motor ({', '.join(self.agents)}) per env "
                              f"(env.actuation={self.cfg.env.actuation!r}).")
        a = a.to(self.dtype)
        if self.actuated == 1:
            a = torch.cat((a, torch.zeros_like(a)), dim=1)
        return a

    def _push(self, y: torch.Tensor, a: torch.Tensor) -> None:
        """Append one sample to the observation history and the RMS window (oldest dropped)."""
        new = torch.cat((y.to(self.dtype), a), dim=1)                         # (N, 4)
        self.hist = torch.cat((self.hist[:, :, 1:], new[:, :, None]), dim=2)
        self.ywin = torch.cat((self.ywin[:, 1:], y.to(self.dtype)[:, None]), dim=1)

    def reward(self, rate: torch.Tensor | None = None) -> torch.Tensor:
        """Team reward -w_u RMS_Nw(Y_u/D) - w_d RMS_Nw(Y_d/D) - w_rate * rate. Shape (num_envs,).

        Args:
            rate: sum over the actuated motors of the squared command change of this step, (num_envs,); None: 0.
        """
        rms = self.ywin.pow(2).mean(1).sqrt()                                    # (N, 2)
        r = -(self.cfg.reward.w_u * rms[:, 0] + self.cfg.reward.w_d * rms[:, 1])
        if rate is not None and self.cfg.reward.w_rate > 0.0:
            r = r - self.cfg.reward.w_rate * rate
        return r

    def step(self, actions: torch.Tensor) -> CoreStep:
        """Apply the actuated commands, advance the plant 0.1 s, compute reward, episode flags and metrics.

        Args:
            actions: PWM commands of the actuated motors. Shape (num_envs, 2) fully actuated, (num_envs, 1)
                underactuated. Out-of-range values are clipped (and counted by the plant); NaN is an error.
        """
        a = self.joint_action(actions)
        out = self.plant.step(a)
        a = a.clamp(-1.0, 1.0)
        self.last_action = a
        rate = (a - self.hist[:, 2:4, -1]).pow(2).sum(1)                        # the previous command, (N,)
        self._push(out.y_over_d, a)
        r = self.reward(rate)
        k = self.ep_len.clamp(max=self.episode_steps - 1)
        rows = torch.arange(self.num_envs, device=self.device)
        self.ep_y[rows, k] = out.y_over_d.to(self.dtype)
        self.ep_rpm[rows, k] = out.rpm.to(self.dtype)
        self.ep_sat += (a.abs() >= SATURATION).to(self.dtype)
        self.ep_len += 1
        self.clock += 1
        terminated = (out.y_over_d.abs() > self.cfg.env.safety_limit).any(1)
        if self.cfg.reward.abort_penalty:
            # the rest of the episode at the limit: never better than continuing (every step's RMS < the limit)
            rest = (self.episode_steps - self.ep_len).clamp(min=0).to(self.dtype)
            # and at the largest command-rate cost, (2)^2 per actuated motor
            w = self.cfg.reward.w_u + self.cfg.reward.w_d
            worst = w * self.cfg.env.safety_limit + 4.0 * self.actuated * self.cfg.reward.w_rate
            r = torch.where(terminated, r - worst * rest, r)
        self.ep_reward += r
        truncated = self.ep_len >= self.episode_steps
        if out.abort is not None:          # a rig abort (link, device fault, soft limit ...): the episode ends
            truncated = truncated | out.abort.to(self.device)
        truncated = truncated & ~terminated
        done = terminated | truncated
        note = getattr(self.plant, "note", None)
        if note is not None:               # the rig logs every transition with its reward
            note(float(r[0]), bool(done[0]))
        episode = self.episode_metrics(done) if bool(done.any()) else {}
        return CoreStep(self.observation(), r, terminated, truncated, episode)

    # ---------------------------------------------------------------------------------------------- checkpoints
    _STATE = ("hist", "ywin", "ep_len", "ep_y", "ep_rpm", "ep_sat", "ep_reward", "baseline", "last_action",
              "ep_restarted", "draws", "clock")

    def state_dict(self) -> dict:
        """The core's and its plant's state: a resumed run continues exactly where it stopped."""
        d = {k: getattr(self, k).clone() for k in self._STATE}
        d["started"] = self._started
        d["plant"] = self.plant.state_dict()
        return d

    def load_state_dict(self, d: dict) -> None:
        """Restore a state_dict (plant, histories, episode counters) exactly."""
        self.plant.load_state_dict(d["plant"])
        for k in self._STATE:
            if k in d:                     # checkpoints from before ep_restarted / draws / clock keep the fresh core's
                setattr(self, k, d[k].clone().to(self.device))
        self._started = bool(d["started"])

    # ---------------------------------------------------------------------------------------------- metrics
    def episode_metrics(self, done: torch.Tensor) -> dict:
        """Metrics of the episodes of the ``done`` envs (batched over them), see the module docstring."""
        ids = done.nonzero().flatten()
        length = self.ep_len[ids].clamp(min=1)
        valid = (torch.arange(self.episode_steps, device=self.device)[None] < length[:, None]).to(self.dtype)
        y, rpm = self.ep_y[ids], self.ep_rpm[ids]
        rms = ((y.pow(2) * valid[..., None]).sum(1) / length[:, None]).sqrt()
        mean_rpm = (rpm * valid[..., None]).sum(1) / length[:, None]
        freq, phase = spectral_diagnostics(rpm, valid, self.plant.control_dt)
        return {
            "env_ids": ids, "length": length, "reward": self.ep_reward[ids], "rms": rms,
            "delta": 1.0 - rms / self.baseline[ids], "mean_rpm": mean_rpm, "dominant_freq_hz": freq,
            "phase_deg": phase, "saturated": self.ep_sat[ids] / length[:, None],
            "restarted": self.ep_restarted[ids],
        }


def episode_infos(episode: dict, t0: float) -> dict[int, dict]:
    """The info entries of the envs that finished this step, by env id, in the ecosystem's form.

    Args:
        episode: :meth:`TandemCore.episode_metrics` of the step (empty if none finished).
        t0: the view's start, ``time.time()`` [s].

    Returns:
        ``{env_id: {"episode": {"r": return, "l": length [steps], "t": wall time since t0 [s]}, "viv": {metric:
        numpy value}}}``: ``episode`` exactly as SB3's Monitor and Gymnasium's RecordEpisodeStatistics write it,
        ``viv`` this task's diagnostics (keys of :meth:`TandemCore.episode_metrics` less ``env_ids``).
    """
    if not episode:
        return {}
    ep = {k: v.cpu().numpy() for k, v in episode.items()}
    t = round(time.time() - t0, 6)
    return {int(i): {"episode": {"r": float(ep["reward"][j]), "l": int(ep["length"][j]), "t": t},
                     "viv": {k: v[j] for k, v in ep.items() if k != "env_ids"}}
            for j, i in enumerate(ep["env_ids"].tolist())}


def parameter_pool(cfg: Cfg) -> dict[str, torch.Tensor]:
    """``env.randomised_pool`` parameter sets, uniform in ``env.randomise``'s factor ranges times the task's plant
    values, drawn from ``seed + 7919`` alone: ``{plant field: Shape (pool,) float64}``."""
    m = cfg.env.randomised_pool
    g = torch.Generator().manual_seed(cfg.seed + 7919)
    pool = {}
    for name in RANDOMISED_FIELDS:
        lo, hi = (float(v) for v in getattr(cfg.env.randomise, name))
        u = torch.rand(m, generator=g, dtype=torch.float64) * (hi - lo) + lo
        pool[name] = u * float(getattr(cfg.plant, name))
    return pool


def spectral_diagnostics(rpm: torch.Tensor, valid: torch.Tensor, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Dominant actuation frequency (FFT) of each motor and the downstream motor's phase lag (Hilbert transform).

    Args:
        rpm: motor speeds. Shape (M, L, 2).
        valid: 1 for samples inside the episode, 0 after. Shape (M, L).
        dt: sample period [s].

    Returns:
        (dominant frequency [Hz], Shape (M, 2); phase lag of motor 1 behind motor 0 in [0, 360) degrees, (M,)).
    """
    m, length, _ = rpm.shape
    n_valid = valid.sum(1).clamp(min=1)
    mean = (rpm * valid[..., None]).sum(1, keepdim=True) / n_valid[:, None, None]
    x = ((rpm - mean) * valid[..., None]).double()
    spec = torch.fft.rfft(x, dim=1)                                              # (M, F, 2)
    power = spec.abs().pow(2)
    power[:, 0] = 0.0
    k = power.argmax(1).double()                                                 # (M, 2)
    freq = k / (length * dt)
    # analytic signal: zero negative frequencies, double positive ones (Hilbert transform by FFT)
    full = torch.fft.fft(x, dim=1)
    h = torch.zeros(length, dtype=torch.float64, device=rpm.device)
    h[0] = 1.0
    h[1:(length + 1) // 2] = 2.0
    if length % 2 == 0:
        h[length // 2] = 1.0
    z = torch.fft.ifft(full * h[None, :, None], dim=1)
    cross = (z[..., 0] * z[..., 1].conj() * valid.double()).sum(1)
    return freq.to(rpm.dtype), wrap_deg(torch.rad2deg(torch.angle(cross)), rpm.dtype)


def wrap_deg(angle: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """Angles [deg] into [0, 360) in ``dtype``: remainder(-tiny, 360) rounds to 360 (in float64 or in the cast to
    float32), which would report two motors in phase as 360 degrees apart."""
    out = torch.remainder(angle, 360.0).to(dtype)
    return torch.where(out >= 360.0, out - 360.0, out)


__all__ = ["TandemCore", "CoreStep", "spectral_diagnostics", "parameter_pool", "AGENT_NAMES"]
