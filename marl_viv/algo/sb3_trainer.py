"""sb3_ppo: Stable-Baselines3 PPO with the paper's settings (one env, one update per 256-step episode).

The paper's preset: separate 256x256 tanh actor and critic, orthogonal init (SB3's default), n_steps 256, batch 128,
10 epochs, gamma 0.99, lambda 0.95, clip 0.2, entropy 0.01, Adam 2e-4. Our VIV metrics go to SB3's logger (and so
to TensorBoard) from the ``episode_metrics`` info of the batched SB3 view.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from marl_viv.envs.sb3_env import TandemSB3VecEnv


def rsl_only_options(cfg) -> list[str]:
    """The set exploration options that only the rsl-rl trainers implement (``key=value`` texts)."""
    t, out = cfg.train, []
    if t.noise_tau_s > 0:
        out.append(f"train.noise_tau_s={t.noise_tau_s}")
    for key in ("entropy_coef_end", "std_cap_end"):
        if getattr(t, key) is not None:
            out.append(f"train.{key}={getattr(t, key)}")
    if t.squash_mean:
        out.append("train.squash_mean=true")
    return out


def make_model(cfg, env, tensorboard_log: str | None):
    """An SB3 PPO over the batched SB3 view with the config's hyperparameters."""
    from stable_baselines3 import PPO

    t = cfg.train
    act = {"tanh": torch.nn.Tanh, "elu": torch.nn.ELU, "relu": torch.nn.ReLU}[t.activation]
    policy_kwargs = {"net_arch": {"pi": list(t.hidden), "vf": list(t.hidden)}, "activation_fn": act,
                     "ortho_init": True, "log_std_init": float(np.log(t.init_std))}
    # the paper's protocol: one env, one update per episode; batched: num_steps_per_env steps from every env
    n_steps = cfg.env.episode_steps if env.num_envs == 1 else t.num_steps_per_env
    return PPO("MlpPolicy", env, learning_rate=t.learning_rate, n_steps=n_steps,
               batch_size=t.batch_size, n_epochs=t.epochs, gamma=t.gamma, gae_lambda=t.lam, clip_range=t.clip,
               ent_coef=t.entropy_coef, max_grad_norm=t.max_grad_norm, policy_kwargs=policy_kwargs,
               tensorboard_log=tensorboard_log, seed=cfg.seed, device=t.device, verbose=0)


def _callback_class():
    from stable_baselines3.common.callbacks import BaseCallback

    class VivCallback(BaseCallback):
        """Log VIV metrics per finished episode, checkpoint every save_interval episodes, honour stop requests."""

        def __init__(self, trainer):
            super().__init__()
            self.trainer = trainer

        def _on_step(self) -> bool:
            tr = self.trainer
            for info in self.locals["infos"]:
                m = info.get("episode_metrics")
                if m is None:
                    continue
                tr.episodes += 1
                log = {"VIV/reward": float(m["reward"]), "VIV/phase_deg": float(m["phase_deg"])}
                for j, cyl in enumerate(("upstream", "downstream")):
                    for key, name in (("rms", "rms"), ("delta", "delta"), ("mean_rpm", "mean_rpm"),
                                      ("dominant_freq_hz", "freq_hz"), ("saturated", "saturated")):
                        log[f"VIV/{name}_{cyl}"] = float(m[key][j])
                for k, v in log.items():
                    self.logger.record(k, v)
                if getattr(tr, "logger_stage", None) is not None:
                    self.logger.record("Curriculum/stage", tr.logger_stage)
                tr.last_log = log
                tr.on_episode(tr)
            return not tr.stop_requested

        def _on_rollout_start(self) -> None:
            self.trainer.on_rollout_start(self.trainer)

        def _on_rollout_end(self) -> None:
            self.trainer.on_rollout_end(self.trainer)

    return VivCallback


class SB3Trainer:
    """The paper's protocol through Stable-Baselines3, episode by episode."""

    def __init__(self, cfg, run=None, core=None):
        self.cfg, self.run = cfg, run
        unused = rsl_only_options(cfg)
        if unused and run is not None:      # a curriculum may set them for its rsl-rl runs: say so, do not fail
            from marl_viv.progress import announce

            announce(f"sb3_ppo ignores {', '.join(unused)} (options of the rsl-rl trainers ppo, mappo, ippo).")
        self.env = TandemSB3VecEnv(core if core is not None else cfg)
        self.model = make_model(cfg, self.env, str(run) if run is not None else None)
        self.episodes = 0
        self.last_log: dict = {}
        self.stop_requested = False
        self.on_episode = lambda tr: None
        self.on_rollout_start = lambda tr: None   # the rig: end the hold (and checkpoint) after each update
        self.on_rollout_end = lambda tr: None     # the rig: hold the safe action while PPO updates
        self._t0 = time.time()

    @property
    def env_steps(self) -> int:
        return int(self.model.num_timesteps)

    @property
    def iteration(self) -> int:
        """PPO updates so far (one per rollout of n_steps from every env)."""
        return int(self.model.num_timesteps // (self.model.n_steps * self.env.num_envs))

    def learn(self, episodes: int) -> None:
        """Train for ``episodes`` more episodes (continuing the timestep counter and TensorBoard curves)."""
        steps = episodes * self.cfg.env.episode_steps * self.env.num_envs
        self.model.learn(total_timesteps=steps, callback=_callback_class()(self), reset_num_timesteps=False,
                         tb_log_name="sb3", progress_bar=False)

    def save(self, path) -> None:
        tmp = str(path) + ".tmp.zip"
        self.model.save(tmp)
        import os

        os.replace(tmp, path)

    def load(self, path) -> None:
        from stable_baselines3 import PPO

        self.model = PPO.load(path, env=self.env, device=self.cfg.train.device)

    def policy(self):
        """Deterministic policy: joint observation (num_envs, 4T) tensor -> actions tensor."""
        def act(obs):
            a, _ = self.model.predict(obs.cpu().numpy(), deterministic=True)
            return torch.as_tensor(a).clamp(-1.0, 1.0)
        return act

    def close(self) -> None:
        pass
