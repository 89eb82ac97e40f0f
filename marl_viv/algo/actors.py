"""Actors that rsl-rl lacks: a per-agent actor for centralised training with decentralised execution (MAPPO).

:class:`PerAgentMLPModel` is an rsl-rl ``MLPModel`` whose actor set lists one observation group per agent
(``["cylinder_0", "cylinder_1"]``). Instead of one MLP over the concatenation, it holds one MLP per agent: agent i's
action mean is a function of agent i's local observation only (execution is decentralised), while PPO trains the
joint Gaussian policy against a critic on the global state. Observation normalisation is per feature, so it keeps
that independence.
"""

from __future__ import annotations

import torch
from rsl_rl.models import MLPModel
from rsl_rl.modules import MLP
from torch import nn


class _PerAgentMLP(nn.Module):
    """Split the concatenated latent by agent, apply one MLP per agent, concatenate the outputs.

    Args:
        in_dims: input size of each agent's slice.
        out_dims: output size of each agent (its action size).
        hidden: hidden layer sizes; activation: activation name (rsl-rl's MLP).
    """

    def __init__(self, in_dims: list[int], out_dims: list[int], hidden, activation: str):
        super().__init__()
        self.in_dims = list(in_dims)
        self.nets = nn.ModuleList(MLP(i, o, hidden, activation) for i, o in zip(in_dims, out_dims))

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        parts = torch.split(latent, self.in_dims, dim=-1)
        return torch.cat([net(p) for net, p in zip(self.nets, parts)], dim=-1)


class PerAgentMLPModel(MLPModel):
    """rsl-rl MLPModel with one MLP per agent (see the module docstring). Same constructor as MLPModel."""

    def __init__(self, obs, obs_groups, obs_set, output_dim, hidden_dims=(256, 256), activation="tanh",
                 obs_normalization=False, distribution_cfg=None):
        super().__init__(obs, obs_groups, obs_set, output_dim, hidden_dims, activation, obs_normalization,
                         distribution_cfg)
        groups = obs_groups[obs_set]
        if output_dim % len(groups):
            raise ValueError(f"PerAgentMLPModel: output_dim {output_dim} does not split over agents {groups}.")
        in_dims = [obs[g].shape[-1] for g in groups]
        mlp_out = self.distribution.input_dim if self.distribution is not None else output_dim
        self.mlp = _PerAgentMLP(in_dims, [mlp_out // len(groups)] * len(groups), hidden_dims, activation)
