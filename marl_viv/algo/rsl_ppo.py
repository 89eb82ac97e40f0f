"""rsl-rl PPO configuration for the tandem-cylinder views.

rsl-rl 5.x's runner mutates its config dict, so :func:`runner_cfg` builds a fresh plain dict on every call.
"""

from __future__ import annotations


def runner_cfg(num_steps_per_env: int = 64, hidden=(256, 256), activation: str = "tanh", learning_rate: float = 2e-4,
               num_learning_epochs: int = 10, num_mini_batches: int = 4, gamma: float = 0.99, lam: float = 0.95,
               clip_param: float = 0.2, entropy_coef: float = 0.01, init_std: float = 0.6, schedule: str = "fixed",
               actor_groups=("policy",), critic_groups=("critic",), obs_normalization: bool = False,
               save_interval: int = 10**9, actor_class: str = "rsl_rl.models.MLPModel", actor_extra: dict | None = None,
               max_grad_norm: float = 1.0, desired_kl: float = 0.01, noise_rho: float = 0.0) -> dict:
    """A fresh OnPolicyRunner config dict (the paper's PPO settings by default, tanh MLPs)."""
    dist = {"class_name": "rsl_rl.modules.distribution.GaussianDistribution", "init_std": init_std,
            "std_type": "scalar"}
    if noise_rho > 0.0:   # temporally correlated rollout noise (marl_viv.algo.noise)
        dist.update({"class_name": "marl_viv.algo.noise.CorrelatedGaussianDistribution", "rho": noise_rho})
    actor = {"class_name": actor_class, "hidden_dims": list(hidden), "activation": activation,
             "obs_normalization": obs_normalization, "distribution_cfg": dist, **(actor_extra or {})}
    critic = {"class_name": "rsl_rl.models.MLPModel", "hidden_dims": list(hidden), "activation": activation,
              "obs_normalization": obs_normalization}
    return {
        "algorithm": {"class_name": "rsl_rl.algorithms.PPO", "num_learning_epochs": num_learning_epochs,
                      "num_mini_batches": num_mini_batches, "clip_param": clip_param, "gamma": gamma, "lam": lam,
                      "value_loss_coef": 1.0, "entropy_coef": entropy_coef, "learning_rate": learning_rate,
                      "max_grad_norm": max_grad_norm, "schedule": schedule, "desired_kl": desired_kl},
        "actor": actor, "critic": critic,
        "obs_groups": {"actor": list(actor_groups), "critic": list(critic_groups)},
        "num_steps_per_env": num_steps_per_env, "save_interval": save_interval, "multi_gpu": None,
        "logger": "tensorboard", "check_for_nan": True,
    }
