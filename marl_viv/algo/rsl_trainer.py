"""ppo, mappo and ippo: rsl-rl PPO on thousands of batched surrogate envs.

Each learner is built by rsl-rl itself (``PPO.construct_algorithm``: models, storage, optimiser) and driven by the
same four calls as ``OnPolicyRunner.learn`` (act, process_env_step, compute_returns, update). The loop is ours
because the runner holds exactly one algorithm (ippo needs one per cylinder), re-creates its log writer on every
``learn()`` call, and cannot stop cleanly between iterations on Ctrl-C or hand over to a curriculum stage.
Orthogonal initialisation and action clipping, which rsl-rl lacks, are added.

- ppo: one learner, joint action, actor on the joint observation (``policy``), critic on the global state.
- mappo: one learner whose actor is :class:`marl_viv.algo.actors.PerAgentMLPModel` (one MLP per cylinder on its
  local observation), critic on the global state: centralised training, decentralised execution.
- ippo: one independent learner per cylinder, actor and critic on that cylinder's local observation, each trained
  on the shared team reward.
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
import time
from types import SimpleNamespace
from typing import Callable

import torch
from torch import nn

from marl_viv.algo.noise import rho_of
from marl_viv.algo.rsl_ppo import runner_cfg
from marl_viv.envs.rsl_rl_env import TandemRslRlEnv, observation_groups
from marl_viv.errors import ConfigError
from marl_viv.run_dir import atomic_save


def orthogonal_init(model: nn.Module, out_gain: float) -> None:
    """Orthogonal weights (gain sqrt(2) hidden, ``out_gain`` on each last layer) and zero biases (as SB3/CleanRL)."""
    heads = set()
    for seq in [m for m in model.modules() if isinstance(m, nn.Sequential)]:
        last = [m for m in seq if isinstance(m, nn.Linear)]
        if last:
            heads.add(id(last[-1]))
    for lin in [m for m in model.modules() if isinstance(m, nn.Linear)]:
        nn.init.orthogonal_(lin.weight, gain=out_gain if id(lin) in heads else math.sqrt(2.0))
        nn.init.zeros_(lin.bias)


def squash_mean(actor: nn.Module) -> None:
    """train.squash_mean: a Tanh after the last layer of the actor's MLP (of each per-agent MLP for mappo), so the
    Gaussian's mean, the deterministic command, lies in (-1, 1); parameters and checkpoints are unchanged."""
    nets = actor.mlp.nets if hasattr(actor.mlp, "nets") else [actor.mlp]
    for net in nets:
        net.add_module(str(len(net)), nn.Tanh())


def _noise_state(alg):
    """The AR(1) exploration state of a learner (marl_viv.algo.noise), or None with white noise."""
    noise = getattr(alg.actor.distribution, "noise", None)
    return None if noise is None else noise.clone()


class ClippedActions(TandemRslRlEnv):
    """The rsl-rl view with actions clipped to [-1, 1] before the plant (rsl-rl has no action clipping)."""

    def step(self, actions: torch.Tensor) -> tuple:
        """Step the plant with the actions clipped to [-1, 1]."""
        return super().step(actions.clamp(-1.0, 1.0))


def learner_specs(cfg, agents: list[str]) -> list[dict]:
    """Per learner: actor/critic observation groups, actor class and the action columns it controls."""
    algo = cfg.train.algo
    if algo == "ippo":
        return [{"actor": [a], "critic": [a], "actor_class": "rsl_rl.models.MLPModel", "cols": [i]}
                for i, a in enumerate(agents)]
    if algo == "mappo":
        return [{"actor": list(agents), "critic": ["critic"], "actor_class": "marl_viv.algo.actors.PerAgentMLPModel",
                 "cols": list(range(len(agents)))}]
    return [{"actor": ["policy"], "critic": ["critic"], "actor_class": "rsl_rl.models.MLPModel",
             "cols": list(range(len(agents)))}]


class RslTrainer:
    """Iterations of rsl-rl PPO learners over one batched env, with checkpoints and TensorBoard (a
    :class:`marl_viv.training.runner.Trainer`).

    Args:
        cfg: the root config (cfg.train.algo in {ppo, mappo, ippo}); run: the run directory (None: no files).
        core: a ready TandemCore (a rig's); None builds one on the surrogate.
    """

    suffix, unit = ".pt", "it"

    def __init__(self, cfg, run=None, core=None):
        from rsl_rl.algorithms import PPO

        self.cfg, self.run = cfg, run
        t = cfg.train
        # rsl-rl draws network init, action noise and mini-batch order from torch's global generator, so a run is
        # reproducible only if that generator is seeded (and checkpointed: see state / restore_counters).
        torch.manual_seed(int(cfg.seed))
        self.env = ClippedActions(core if core is not None else cfg, device=t.device)
        self.env.core.pause_plant()      # a rig holds from its reset to the first rollout (models built, warm start)
        self.specs = learner_specs(cfg, self.env.core.agents)
        # only the groups the models read: rsl-rl's storage copies every group of every step
        self.env.groups = sorted({g for spec in self.specs for g in spec["actor"] + spec["critic"]})
        obs = self.env.get_observations()
        self.algs = []
        for spec in self.specs:
            rcfg = runner_cfg(num_steps_per_env=t.num_steps_per_env, hidden=tuple(t.hidden), activation=t.activation,
                              learning_rate=t.learning_rate, num_learning_epochs=t.epochs,
                              num_mini_batches=t.mini_batches, gamma=t.gamma, lam=t.lam, clip_param=t.clip,
                              entropy_coef=t.entropy_coef, init_std=t.init_std, actor_groups=spec["actor"],
                              critic_groups=spec["critic"], obs_normalization=t.obs_normalization,
                              actor_class=spec["actor_class"], max_grad_norm=t.max_grad_norm,
                              schedule=t.lr_schedule, desired_kl=t.desired_kl,
                              noise_rho=rho_of(t.noise_tau_s, cfg.plant.dt_s * cfg.plant.substeps))
            view = SimpleNamespace(num_envs=self.env.num_envs, num_actions=len(spec["cols"]))
            with contextlib.redirect_stdout(io.StringIO()):   # rsl-rl prints the model architectures
                alg = PPO.construct_algorithm(obs, view, rcfg, t.device)
            orthogonal_init(alg.actor, 0.01)
            orthogonal_init(alg.critic, 1.0)
            if t.squash_mean:
                squash_mean(alg.actor)
            self.algs.append(alg)
        self.num_steps = t.num_steps_per_env
        self.iteration = 0           # iterations completed
        self.episodes = 0            # episodes completed (all envs)
        self.env_steps = 0
        self.last_log: dict = {}
        self.writer = None
        self.after_update = None     # called after each update, still inside a rig's hold (its checkpoint)
        self.progress = 0.0          # fraction of the run (or curriculum stage) done, set by the loop: schedules
        self.stage_index = None      # the curriculum stage, logged as Curriculum/stage
        self.interrupted = lambda: False   # a rollout always runs to its end here
        self.warmup_left = 0         # iterations of train.critic_warmup still to run (set by imitate)
        self._obs = None

    @property
    def count(self) -> int:
        """Budget progress: PPO iterations."""
        return self.iteration

    # -- checkpoints -------------------------------------------------------------------------------------------
    def state(self) -> dict:
        """Everything a checkpoint holds: learners, counters, env state, RNG and noise states."""
        st = {"algs": [alg.save() for alg in self.algs], "iter": self.iteration, "episodes": self.episodes,
              "env_steps": self.env_steps, "env": self.env.core.state_dict(), "torch_rng": torch.get_rng_state(),
              "noise": [_noise_state(alg) for alg in self.algs], "warmup_left": self.warmup_left}
        device = torch.device(self.cfg.train.device)
        if device.type == "cuda":           # a learner on a GPU draws its action noise from that GPU's generator
            st["cuda_rng"] = torch.cuda.get_rng_state(device)
        return st

    def save(self, path, extra: dict | None = None) -> None:
        """Write a checkpoint atomically (``extra``: its ``infos``, e.g. the curriculum stage)."""
        st = self.state()
        st["infos"] = extra or {}
        atomic_save(st, path)

    def load(self, path, parts=("actor", "critic", "optimizer")) -> dict:
        """Load the ``parts`` of the checkpoint at ``path``; returns the loaded dict."""
        loaded = torch.load(path, weights_only=False, map_location=self.cfg.train.device)
        self.load_state(loaded, parts)
        return loaded

    def load_state(self, loaded: dict, parts=("actor", "critic", "optimizer")) -> None:
        """Load the ``parts`` of a loaded checkpoint into the learners (a fixed schedule keeps this config's rate)."""
        load_cfg = {"actor": "actor" in parts, "critic": "critic" in parts, "optimizer": "optimizer" in parts,
                    "iteration": False}
        for alg, saved in zip(self.algs, loaded["algs"]):
            alg.load(copy.deepcopy(saved), load_cfg, strict=True)
            if self.cfg.train.lr_schedule == "fixed":
                # the loaded optimizer state carries the learning rate it was saved with; a fixed schedule means
                # this config's (a curriculum stage may set its own); an adaptive one goes on from where it was
                alg.learning_rate = self.cfg.train.learning_rate
                for group in alg.optimizer.param_groups:
                    group["lr"] = self.cfg.train.learning_rate

    def warm_start(self, source: "RslTrainer", parts=("actor", "critic", "optimizer")) -> None:
        """Take ``parts`` of another trainer (a curriculum's previous stage) and its counters."""
        self.load_state(source.state(), parts=parts)
        self.iteration, self.episodes, self.env_steps = source.iteration, source.episodes, source.env_steps

    def take_counters(self, loaded: dict) -> None:
        """The counters of a loaded checkpoint (a warm start from a file)."""
        self.iteration, self.episodes, self.env_steps = loaded["iter"], loaded["episodes"], loaded["env_steps"]

    def restore_counters(self, loaded: dict) -> None:
        """Continue a checkpointed run exactly: counters, and the environment (plant, histories, episodes)."""
        self.take_counters(loaded)
        self.warmup_left = int(loaded.get("warmup_left", 0))
        if "env" in loaded:
            self.env.core.load_state_dict(loaded["env"])
            self._obs = None
        for alg, noise in zip(self.algs, loaded.get("noise", [])):
            if noise is not None:          # correlated exploration continues its AR(1) state
                alg.actor.distribution.noise = noise.clone().to(self.cfg.train.device)
        if "torch_rng" in loaded:     # checkpoints from before it was saved resume with a freshly seeded generator
            torch.set_rng_state(loaded["torch_rng"].cpu())
        device = torch.device(self.cfg.train.device)
        if "cuda_rng" in loaded and device.type == "cuda":
            torch.cuda.set_rng_state(loaded["cuda_rng"].cpu(), device)

    # -- the loop ----------------------------------------------------------------------------------------------
    def _act(self, obs) -> torch.Tensor:
        acts = [alg.act(obs) for alg in self.algs]
        return torch.cat(acts, dim=1) if len(acts) > 1 else acts[0]

    def iterate(self) -> dict:
        """One iteration: rollout of num_steps_per_env steps in every env, GAE, PPO update(s). Returns the log."""
        env = self.env
        fresh = env.core.resume_plant()     # a rig held since the last rollout: act on its newest ticks
        if self._obs is None:
            self._obs = env.get_observations()
            for alg in self.algs:
                alg.train_mode()
        elif fresh:
            self._obs = env.get_observations()
        self._schedule()          # before the rollout: rollout and update see the same std bound
        t0 = time.time()
        logs = []
        with torch.inference_mode():
            for _ in range(self.num_steps):
                actions = self._act(self._obs)
                self._obs, rewards, dones, extras = env.step(actions)
                for alg in self.algs:
                    alg.process_env_step(self._obs, rewards, dones, extras)
                if extras["log"]:
                    logs.append(extras["log"])
                    self.episodes += int(dones.sum())
            collect = time.time() - t0
            # a rig: held from here to the next rollout's first action (GAE, update, checkpoint, logs, and whatever
            # the loop does between iterations), every tick logged as hold; the surrogate: nothing to do
            env.core.pause_plant()
            for alg in self.algs:
                alg.compute_returns(self._obs)
        if logs:     # before the update: a rig's checkpoint inside the hold records this rollout's episodes
            keys = dict.fromkeys(k for d in logs for k in d)      # some tags come only with some episodes
            self.last_log = {k: sum(d[k] for d in logs if k in d) / sum(k in d for d in logs) for k in keys}
        t1 = time.time()
        frozen = self.warmup_left > 0     # train.critic_warmup: no gradient for the actor (Adam skips it)
        for alg in self.algs:
            alg.actor.requires_grad_(not frozen)
        losses = [alg.update() for alg in self.algs]
        for alg in self.algs:
            alg.actor.requires_grad_(True)
        self.warmup_left = max(0, self.warmup_left - 1)
        learn = time.time() - t1
        self.env_steps += self.num_steps * env.num_envs
        self.iteration += 1
        if self.after_update is not None:      # a rig's checkpoint: written while the rig still holds
            self.after_update(self)
        self.last_log["steps_per_s"] = self.num_steps * env.num_envs / (collect + learn)
        for i, loss in enumerate(losses):
            suffix = f"_{env.core.agents[i]}" if len(losses) > 1 else ""
            self.last_log.update({f"Loss/{k}{suffix}": float(v) for k, v in loss.items()})
            self.last_log[f"Policy/mean_std{suffix}"] = float(self.algs[i].get_policy().output_std.detach().mean())
        if self.cfg.train.entropy_coef_end is not None:
            self.last_log["Policy/entropy_coef"] = float(self.algs[0].entropy_coef)
        if self.cfg.train.std_cap_end is not None:
            self.last_log["Policy/std_cap"] = float(self.algs[0].actor.distribution.std_range[1])
        self._write(logs)
        return self.last_log

    def _schedule(self) -> None:
        """train.entropy_coef_end and train.std_cap_end: linear in the progress of the run or stage."""
        t = self.cfg.train
        p = min(max(float(self.progress), 0.0), 1.0)
        for alg in self.algs:
            if t.entropy_coef_end is not None:
                alg.entropy_coef = t.entropy_coef + (t.entropy_coef_end - t.entropy_coef) * p
            if t.std_cap_end is not None:   # rsl-rl's Gaussian clamps its std to std_range in every forward pass
                alg.actor.distribution.std_range[1] = t.init_std + (t.std_cap_end - t.init_std) * p

    def _write(self, logs: list) -> None:
        if self.run is None:
            return
        self._writer()
        x = self.iteration - 1          # curricula continue one timeline: the counters carry over
        for k, v in self.last_log.items():
            if k.startswith("VIV/") and not logs:
                continue               # no episode ended in this iteration: keep the curve honest
            self.writer.add_scalar(k if "/" in k else f"Perf/{k}", v, x)
        self.writer.add_scalar("Perf/env_steps", self.env_steps, x)
        if self.stage_index is not None:
            self.writer.add_scalar("Curriculum/stage", self.stage_index, x)

    def _writer(self):
        if self.writer is None:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(self.run))
        return self.writer

    def add_text(self, tag: str, text: str) -> None:
        """A TensorBoard text in the run directory (nothing without one)."""
        if self.run is not None:
            self._writer().add_text(tag, text)

    def imitate(self, obs: torch.Tensor, actions: torch.Tensor, steps: int, lr: float = 1e-3,
                batch: int = 1024) -> float:
        """Behaviour cloning: fit the actor's deterministic command to ``actions`` (M, num_actions) on ``obs``
        (M, 4T, the ``policy`` group) by ``steps`` Adam steps on mean-squared error (ppo's one learner; its own
        optimizer and generator, so PPO's optimizer and the run's random stream are untouched; the observation
        normaliser, if any, first takes the data's statistics). Returns the mean loss of the last 100 steps."""
        from tensordict import TensorDict

        if len(self.algs) != 1 or self.specs[0]["actor"] != ["policy"]:
            raise ConfigError("Behaviour cloning warm-starts the single joint actor of train.algo=ppo only.")
        actor = self.algs[0].actor
        dev = torch.device(self.cfg.train.device)
        x, y = obs.to(dev), actions.to(dev)
        actor.update_normalization(TensorDict({"policy": x}, batch_size=[x.shape[0]]))
        opt = torch.optim.Adam(actor.parameters(), lr=lr)
        g = torch.Generator().manual_seed(int(self.cfg.seed) + 4242)
        tail = []
        for i in range(steps):
            idx = torch.randint(0, x.shape[0], (batch,), generator=g).to(dev)
            loss = (actor(TensorDict({"policy": x[idx]}, batch_size=[batch])) - y[idx]).pow(2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            if i >= steps - 100:
                tail.append(float(loss.detach()))
        self.warmup_left = self.cfg.train.critic_warmup
        return sum(tail) / len(tail)

    def policy(self) -> Callable:
        """Deterministic policy: TensorDict observations -> actions (num_envs, num_actions), clipped."""
        actors = [alg.get_policy() for alg in self.algs]
        for a in actors:
            a.eval()

        device = torch.device(self.cfg.train.device)

        def act(obs):
            with torch.inference_mode():
                if obs.device != device:
                    obs = obs.to(device)
                out = [a(obs) for a in actors]
                return (torch.cat(out, dim=1) if len(out) > 1 else out[0]).clamp(-1.0, 1.0)
        return act

    def core_policy(self) -> Callable:
        """The deterministic policy as ``core -> actions (num_envs, num_actions)`` (observation groups of the core)."""
        pol = self.policy()
        return lambda core: pol(observation_groups(core))

    def close(self) -> None:
        """Close the TensorBoard writer."""
        if self.writer is not None:
            self.writer.close()
