"""Off-policy agents: networks, replay buffer, and the shared TD3 / RE-TD3 update."""

from retd3_jax.agents import fused, networks, off_policy, replay
from retd3_jax.agents.off_policy import (
    ALGORITHMS,
    AgentConfig,
    AgentState,
    act,
    act_deterministic,
    init_agent,
    update,
)
from retd3_jax.agents.replay import ReplayBuffer, Transition

__all__ = [
    "ALGORITHMS",
    "AgentConfig",
    "AgentState",
    "ReplayBuffer",
    "Transition",
    "act",
    "act_deterministic",
    "fused",
    "init_agent",
    "networks",
    "off_policy",
    "replay",
    "update",
]
