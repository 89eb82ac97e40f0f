"""sb3_ppo: Stable-Baselines3 PPO with the paper's settings (one env, one update per 256-step episode).

The paper's preset: separate 256x256 tanh actor and critic, orthogonal init (SB3's default), n_steps 256, batch 128,
10 epochs, gamma 0.99, lambda 0.95, clip 0.2, entropy 0.01, Adam 2e-4. Our VIV metrics go to SB3's logger (and so
to TensorBoard) from the ``viv`` info of the batched SB3 view.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np
import torch

from marl_viv.envs.sb3_env import TandemSB3VecEnv
from marl_viv.progress import announce
from marl_viv.run_dir import atomic_write_text

if TYPE_CHECKING:
    from stable_baselines3 import PPO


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


def make_model(cfg, env, tensorboard_log: str | None) -> PPO:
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
        """Log VIV metrics per finished episode; at a rollout's end, hold a rig while PPO updates; honour a stop
        request at an episode's end (the rollout then ends there, untrained, as it did in SB3's own loop)."""

        def __init__(self, trainer):
            super().__init__()
            self.trainer = trainer

        def _on_step(self) -> bool:
            tr = self.trainer
            for info in self.locals["infos"]:
                m = info.get("viv")
                if m is None:
                    continue
                tr.episodes += 1
                log = {"VIV/reward": float(m["reward"]), "VIV/phase_deg": float(m["phase_deg"])}
                for j, cyl in enumerate(("upstream", "downstream")):
                    for key, name in (("rms", "rms"), ("delta", "delta"), ("mean_rpm", "mean_rpm"),
                                      ("dominant_freq_hz", "freq_hz"), ("saturated", "saturated")):
                        log[f"VIV/{name}_{cyl}"] = float(m[key][j])
                w = tr.cfg.reward
                log["VIV/score"] = w.w_u * log["VIV/delta_upstream"] + w.w_d * log["VIV/delta_downstream"]
                for k, v in log.items():
                    self.logger.record(k, v)
                if tr.stage_index is not None:
                    self.logger.record("Curriculum/stage", tr.stage_index)
                tr.last_log = log
                if tr.interrupted():
                    return False
            return True

        def _on_rollout_end(self) -> None:
            # a rig: held (safe action, logged) from here to the next rollout's first action (the update, the
            # checkpoint, the loop's bookkeeping); the surrogate: nothing to do
            self.trainer.env.core.pause_plant()

    return VivCallback


class SB3Trainer:
    """The paper's protocol through Stable-Baselines3 (a training ``Trainer``): one :meth:`iterate` is
    one rollout of ``n_steps`` from every env (one 256-step episode with the paper's single env) and one update.

    Args:
        cfg: the root config (cfg.train.algo = sb3_ppo); run: the run directory (None: no files).
        core: a ready TandemCore (a rig's); None builds one on the surrogate.
    """

    suffix, unit = ".zip", "episode"

    def __init__(self, cfg, run=None, core=None):
        self.cfg, self.run = cfg, run
        unused = rsl_only_options(cfg)
        if unused and run is not None:      # a curriculum may set them for its rsl-rl runs: say so, do not fail

            announce(f"sb3_ppo ignores {', '.join(unused)} (options of the rsl-rl trainers ppo, mappo, ippo).")
        self.env = TandemSB3VecEnv(core if core is not None else cfg)
        self.model = make_model(cfg, self.env, None)
        self._set_logger()
        self.episodes = 0
        self.last_log: dict = {}
        self.progress = 0.0          # SB3's schedules are constant here; kept for the protocol
        self.stage_index = None
        self.after_update = None     # called after each update, inside a rig's hold (its checkpoint)
        self.interrupted = lambda: False
        self._callback = _callback_class()(self)

    def _set_logger(self) -> None:
        """One SB3 logger for the trainer's life (``learn`` would otherwise open a new event file per update)."""
        from stable_baselines3.common.logger import Logger, make_output_format

        outputs = [] if self.run is None else [make_output_format("tensorboard", str(Path(self.run) / "sb3"))]
        self.model.set_logger(Logger(folder=None if self.run is None else str(self.run), output_formats=outputs))

    @property
    def env_steps(self) -> int:
        """Env steps so far, all envs (SB3's timestep counter)."""
        return int(self.model.num_timesteps)

    @property
    def iteration(self) -> int:
        """PPO updates so far (one per rollout of n_steps from every env)."""
        return int(self.model.num_timesteps // (self.model.n_steps * self.env.num_envs))

    @property
    def count(self) -> int:
        """Budget progress: episodes of env.episode_steps per env, as ``train.episodes`` counts them (with the
        paper's single env, the episodes)."""
        return int(self.model.num_timesteps // (self.cfg.env.episode_steps * self.env.num_envs))

    def iterate(self) -> dict:
        """One rollout and one PPO update through SB3's own ``learn`` loop; returns last_log."""
        before = self.iteration
        if self.env.core.resume_plant() and self.model._last_obs is not None:
            # a rig held since the last rollout: its first action acts on the newest ticks, not SB3's kept obs
            self.model._last_obs = self.env.core.observation().cpu().numpy().astype(np.float32)
        self.model.learn(total_timesteps=self.model.n_steps * self.env.num_envs, callback=self._callback,
                         reset_num_timesteps=False, progress_bar=False)
        if self.after_update is not None and self.iteration > before:
            self.after_update(self)
        return self.last_log

    # -- checkpoints -------------------------------------------------------------------------------------------
    def save(self, path, extra: dict | None = None) -> None:
        """The SB3 zip, atomically; with ``extra``, a JSON sidecar (``path`` with .json) of the counters and it."""
        import json
        import os

        if extra is not None:      # the sidecar first: a zip on disk always has its sidecar (resume reads both)
            atomic_write_text(Path(path).with_suffix(".json"), json.dumps({"episodes": self.episodes, **extra}))
        tmp = str(path) + ".tmp.zip"
        self.model.save(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)

    def load(self, path, parts=("actor", "critic", "optimizer")) -> dict:
        """Copy the ``parts`` of a checkpoint into this trainer's model, which keeps this config's hyperparameters
        (a curriculum stage may change them). Returns the checkpoint's counters and sidecar."""
        import json

        from stable_baselines3 import PPO

        path = Path(path)
        src = PPO.load(path, device=self.cfg.train.device)
        self._take(src, parts)
        side = path.with_suffix(".json")
        infos = json.loads(side.read_text()) if side.exists() else {}
        episodes = infos.get("episodes", int(path.stem.split("-")[1]) if path.stem.startswith("ckpt-") else 0)
        return {"path": path, "infos": infos, "episodes": int(episodes), "num_timesteps": int(src.num_timesteps)}

    def _take(self, src, parts) -> None:
        """Copy the carried parts of another SB3 model (actor: policy net, action head, log std; critic: value)."""
        sd = src.policy.state_dict()
        keep = {k: v.clone() for k, v in sd.items()
                if ("critic" in parts and "value_net" in k) or ("actor" in parts and "value_net" not in k)}
        self.model.policy.load_state_dict(keep, strict=False)
        if "optimizer" in parts:
            self.model.policy.optimizer.load_state_dict(src.policy.optimizer.state_dict())

    def restore_counters(self, loaded: dict) -> None:
        """Continue a checkpointed run: the episode and timestep counters (the env starts a new episode)."""
        self.take_counters(loaded)

    def take_counters(self, loaded: dict) -> None:
        """The counters of a loaded checkpoint (a warm start from a file)."""
        self.episodes = int(loaded["episodes"])
        self.model.num_timesteps = int(loaded["num_timesteps"])

    def warm_start(self, source: "SB3Trainer", parts=("actor", "critic", "optimizer")) -> None:
        """Take ``parts`` of another trainer (a curriculum's previous stage) and its counters."""
        self._take(source.model, parts)
        self.episodes, self.model.num_timesteps = source.episodes, source.model.num_timesteps

    # -- use ---------------------------------------------------------------------------------------------------
    def policy(self) -> Callable:
        """Deterministic policy: joint observation (num_envs, 4T) tensor -> actions tensor."""
        def act(obs):
            a, _ = self.model.predict(obs.cpu().numpy(), deterministic=True)
            return torch.as_tensor(a).clamp(-1.0, 1.0)
        return act

    def core_policy(self) -> Callable:
        """The deterministic policy as ``core -> actions (num_envs, 2)`` (the core's joint observation)."""
        pol = self.policy()
        return lambda core: pol(core.observation())

    def add_text(self, tag: str, text: str) -> None:
        """A TensorBoard text in the run directory (nothing without one)."""
        if self.run is not None:
            from torch.utils.tensorboard import SummaryWriter

            with SummaryWriter(str(self.run)) as w:
                w.add_text(tag, text)

    def close(self) -> None:
        """Flush SB3's event file."""
        self.model.logger.close()
