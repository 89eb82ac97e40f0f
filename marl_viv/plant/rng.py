"""Counter-based random numbers, one independent stream per env.

Why by hand: torch's generators are per device, not per env, so the noise env k receives from a shared
``torch.Generator`` depends on how many envs share the batch. A counter-based hash (the idea behind Philox) makes
every sample a pure function of ``(env_seed, counter, stream)``: env k of a batch then equals a batch of one with
the same seed bit for bit, on any device, with no per-env Python loop.

The mixer is Chris Wellons' 32-bit ``lowbias32`` (bias 0.17 in his avalanche test); int64 arithmetic wraps modulo
2^64, so masking with 0xFFFFFFFF keeps exact 32-bit products.
"""

from __future__ import annotations

import math

import torch

_M32 = 0xFFFFFFFF


def hash_u32(x: torch.Tensor) -> torch.Tensor:
    """lowbias32 avalanche hash of int64 values taken modulo 2^32. Shape preserved, result in [0, 2^32)."""
    x = x & _M32
    x = x ^ (x >> 16)
    x = (x * 0x7FEB352D) & _M32
    x = x ^ (x >> 15)
    x = (x * 0x846CA68B) & _M32
    return x ^ (x >> 16)


def uniform(seed: torch.Tensor, counter: torch.Tensor, stream: int) -> torch.Tensor:
    """Uniform samples in (0, 1), float64.

    Args:
        seed: per-env seeds, int64. Shape: (num_envs,).
        counter: per-env draw counters, int64. Shape: (num_envs,) (or broadcastable).
        stream: a small integer separating independent uses (sensor channel, reset sampling, ...).

    Returns:
        Shape: broadcast of seed and counter, dtype float64.
    """
    key = hash_u32(hash_u32(seed) ^ hash_u32((seed >> 32) + 0x9E3779B9))
    h = hash_u32(key ^ hash_u32(counter * 0x2545F491 + stream * 0x632BE5AB + 0x85EBCA6B))
    return (h.to(torch.float64) + 0.5) / 4294967296.0


def normal(seed: torch.Tensor, counter: torch.Tensor, stream: int) -> torch.Tensor:
    """Standard normal samples by Box-Muller over two uniform streams (2*stream, 2*stream+1). float64."""
    u1 = uniform(seed, counter, 2 * stream)
    u2 = uniform(seed, counter, 2 * stream + 1)
    return torch.sqrt(-2.0 * torch.log(u1)) * torch.cos(2.0 * math.pi * u2)
