"""Keyword overrides of the views (``parallel_env(actuation=...)``, ``gymnasium.make(..., arrangement=...)``)."""

from __future__ import annotations

import dataclasses

from marl_viv.config import Cfg, EnvCfg, load_config, suggest
from marl_viv.errors import ConfigError

_SECTIONS = ("plant", "obs", "reward")


def build_config(overrides: dict, num_envs: int | None = None) -> Cfg:
    """A validated Cfg from view keywords.

    Args:
        overrides: env config fields as keywords (``actuation="underactuated"``), section dicts
            (``reward={"w_u": 0.2}``), ``seed=``, or ``config=`` a full Cfg to start from.
        num_envs: force the batch size (single-env views pass 1).

    Raises:
        ConfigError: an unknown keyword (with the closest valid one) or an invalid value.
    """
    overrides = dict(overrides)
    base = overrides.pop("config", None)
    env_fields = {f.name for f in dataclasses.fields(EnvCfg)}
    dotlist = []
    for key, value in overrides.items():
        if key in _SECTIONS:
            if not isinstance(value, dict):
                raise ConfigError(f"Keyword '{key}' must be a dict of {key} fields, got {value!r}.")
            dotlist += [f"{key}.{k}={_text(v)}" for k, v in value.items()]
        elif key in env_fields:
            dotlist.append(f"env.{key}={_text(value)}")
        elif key == "seed":
            dotlist.append(f"seed={int(value)}")
        else:
            raise ConfigError(f"Unknown keyword '{key}'. Allowed: env fields ({', '.join(sorted(env_fields))}), "
                              f"the dicts {', '.join(_SECTIONS)}, seed, config.{suggest('env.' + key)}")
    if num_envs is not None:
        dotlist.append(f"env.num_envs={num_envs}")
    return load_config(overrides=dotlist, base=base)


def _text(value) -> str:
    """A value as omegaconf dotlist text."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)
