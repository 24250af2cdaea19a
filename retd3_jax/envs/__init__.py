"""Environments: `make("LaikagoWalk", **overrides)` returns a Brax-API env."""

from __future__ import annotations

from typing import Any

from brax.envs.base import Env

from retd3_jax.envs.laikago import NAMED_CONFIGS, LaikagoWalk, default_config, resolved_config
from retd3_jax.envs.wrappers import DEFAULT_START_STATES, START_STATES, FinalObsWrapper, FreshResetWrapper, terminated, wrap_for_training

_REGISTRY = {"LaikagoWalk": LaikagoWalk}


def make(name: str, **overrides: Any) -> Env:
    """Build a registered env; keyword overrides change its `default_config()` (groups as dicts)."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown environment '{name}'; available: {sorted(_REGISTRY)}")
    return _REGISTRY[name](**overrides)


__all__ = ["LaikagoWalk", "NAMED_CONFIGS", "default_config", "resolved_config", "make", "wrap_for_training", "FinalObsWrapper", "FreshResetWrapper", "START_STATES", "DEFAULT_START_STATES", "terminated"]
