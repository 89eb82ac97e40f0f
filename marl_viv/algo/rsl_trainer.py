"""ppo and mappo: rsl-rl PPO on thousands of batched surrogate envs.

rsl-rl's OnPolicyRunner builds the algorithm, saves, loads and logs; this module drives the iterations itself
(the same four calls as ``OnPolicyRunner.learn``: act, process_env_step, compute_returns, update) because
``learn()`` re-creates its log writer on every call and cannot stop cleanly between iterations on Ctrl-C or hand
over to the next curriculum stage. Orthogonal initialisation and action clipping, which rsl-rl lacks, are added.
"""

from __future__ import annotations

import contextlib
import io
import math
import time

import torch
from torch import nn

from marl_viv.algo.rsl_ppo import runner_cfg
from marl_viv.envs.rsl_rl_env import TandemRslRlEnv


def orthogonal_init(model: nn.Module, out_gain: float) -> None:
    """Orthogonal weights (gain sqrt(2) hidden, ``out_gain`` on each last layer) and zero biases (as SB3/CleanRL)."""
    linears = [m for m in model.modules() if isinstance(m, nn.Linear)]
    heads = set()
    for seq in [m for m in model.modules() if isinstance(m, nn.Sequential)]:
        last = [m for m in seq if isinstance(m, nn.Linear)]
        if last:
            heads.add(id(last[-1]))
    for lin in linears:
        nn.init.orthogonal_(lin.weight, gain=out_gain if id(lin) in heads else math.sqrt(2.0))
        nn.init.zeros_(lin.bias)


class ClippedActions(TandemRslRlEnv):
    """The rsl-rl view with actions clipped to [-1, 1] before the plant (rsl-rl has no action clipping)."""

    def step(self, actions: torch.Tensor):
        return super().step(actions.clamp(-1.0, 1.0))


def build_runner(cfg, log_dir: str | None):
    """An OnPolicyRunner for cfg.train.algo in {ppo, mappo} over a fresh batched env."""
    from rsl_rl.runners import OnPolicyRunner

    t = cfg.train
    env = ClippedActions(cfg)
    if t.algo == "mappo":
        actor_groups, actor_class = list(env.core.agents), "marl_viv.algo.actors.PerAgentMLPModel"
    else:
        actor_groups, actor_class = ["policy"], "rsl_rl.models.MLPModel"
    rcfg = runner_cfg(num_steps_per_env=t.num_steps_per_env, hidden=tuple(t.hidden), activation=t.activation,
                      learning_rate=t.learning_rate, num_learning_epochs=t.epochs, num_mini_batches=t.mini_batches,
                      gamma=t.gamma, lam=t.lam, clip_param=t.clip, entropy_coef=t.entropy_coef, init_std=t.init_std,
                      actor_groups=actor_groups, critic_groups=["critic"], obs_normalization=t.obs_normalization,
                      actor_class=actor_class, max_grad_norm=t.max_grad_norm)
    with contextlib.redirect_stdout(io.StringIO()):   # rsl-rl prints the model architectures
        runner = OnPolicyRunner(env, rcfg, log_dir=log_dir, device=t.device)
    orthogonal_init(runner.alg.actor, 0.01)
    orthogonal_init(runner.alg.critic, 1.0)
    return runner, env


class RslTrainer:
    """Iterations of rsl-rl PPO with checkpoints, TensorBoard and a status line.

    Args:
        cfg: the root config; run: the run directory (None: no files, for tests and benchmarks).
    """

    def __init__(self, cfg, run=None):
        self.cfg, self.run = cfg, run
        self.runner, self.env = build_runner(cfg, str(run) if run is not None else None)
        self.iteration = 0           # iterations completed
        self.episodes = 0            # episodes completed (all envs)
        self.env_steps = 0
        self.last_log: dict = {}
        self.stop_requested = False
        self._obs = None

    # -- checkpoints -------------------------------------------------------------------------------------------
    def state(self) -> dict:
        saved = self.runner.alg.save()
        saved.update({"iter": self.iteration, "episodes": self.episodes, "env_steps": self.env_steps})
        return saved

    def save(self, path, extra: dict | None = None) -> None:
        from marl_viv.run_dir import atomic_save

        st = self.state()
        st["infos"] = extra or {}
        atomic_save(st, path)

    def load(self, path, parts=("actor", "critic", "optimizer")) -> dict:
        loaded = torch.load(path, weights_only=False, map_location=self.cfg.train.device)
        load_cfg = {"actor": "actor" in parts, "critic": "critic" in parts, "optimizer": "optimizer" in parts,
                    "iteration": False}
        self.runner.alg.load(loaded, load_cfg, strict=True)
        return loaded

    def restore_counters(self, loaded: dict) -> None:
        self.iteration, self.episodes, self.env_steps = loaded["iter"], loaded["episodes"], loaded["env_steps"]
        self.runner.current_learning_iteration = self.iteration

    # -- the loop ----------------------------------------------------------------------------------------------
    def iterate(self) -> dict:
        """One iteration: rollout of num_steps_per_env steps in every env, GAE, PPO update. Returns the log."""
        runner, alg, env = self.runner, self.runner.alg, self.env
        if self._obs is None:
            if self.run is not None and runner.logger.writer is None:
                with contextlib.redirect_stdout(io.StringIO()):   # it reports the git diff it stores
                    runner.logger.init_logging_writer()
            self._obs = env.get_observations().to(runner.device)
            alg.train_mode()
        t0 = time.time()
        logs = []
        with torch.inference_mode():
            for _ in range(runner.cfg["num_steps_per_env"]):
                actions = alg.act(self._obs)
                self._obs, rewards, dones, extras = env.step(actions.to(env.device))
                alg.process_env_step(self._obs, rewards, dones, extras)
                if runner.logger.writer is not None:
                    runner.logger.process_env_step(rewards, dones, extras, None)
                if extras["log"]:
                    logs.append(dict(extras["log"]))   # a copy: rsl-rl's logger turns its values into tensors
                    self.episodes += int(dones.sum())
            collect = time.time() - t0
            alg.compute_returns(self._obs)
        t1 = time.time()
        loss = alg.update()
        learn = time.time() - t1
        self.env_steps += runner.cfg["num_steps_per_env"] * env.num_envs
        if runner.logger.writer is not None:
            with contextlib.redirect_stdout(io.StringIO()):
                runner.logger.log(it=self.iteration, start_it=0, total_it=self.cfg.train.iterations,
                                  collect_time=collect, learn_time=learn, loss_dict=loss,
                                  learning_rate=alg.learning_rate, action_std=alg.get_policy().output_std,
                                  rnd_weight=None, print_minimal=True)
        self.iteration += 1
        if logs:
            self.last_log = {k: sum(d[k] for d in logs) / len(logs) for k in logs[-1]}
        self.last_log["steps_per_s"] = runner.cfg["num_steps_per_env"] * env.num_envs / (collect + learn)
        self.last_log.update({f"loss/{k}": float(v) for k, v in loss.items()})
        return self.last_log

    def policy(self):
        """Deterministic policy: TensorDict observations -> actions (num_envs, num_actions), clipped."""
        actor = self.runner.alg.get_policy()
        actor.eval()

        def act(obs):
            with torch.inference_mode():
                return actor(obs).clamp(-1.0, 1.0)
        return act

    def close(self) -> None:
        if self.runner.logger.writer is not None:
            self.runner.logger.stop_logging_writer()
