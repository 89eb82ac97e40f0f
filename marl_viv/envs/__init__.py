"""Environments: one batched core (:mod:`marl_viv.envs.core`) and thin views over it.

- PettingZoo: :func:`parallel_env` (``tandem_viv_v0``), agents ``cylinder_0`` (upstream), ``cylinder_1``.
- Gymnasium: ``gymnasium.make("marl_viv/TandemVIV-v0", **overrides)`` (registered on ``import marl_viv``).
- rsl-rl: :class:`marl_viv.envs.rsl_rl_env.TandemRslRlEnv`; SB3: :class:`marl_viv.envs.sb3_env.TandemSB3VecEnv`.
"""

from marl_viv.envs.core import TandemCore
from marl_viv.envs.pettingzoo_env import TandemVIVParallelEnv, parallel_env

__all__ = ["TandemCore", "parallel_env", "TandemVIVParallelEnv"]
