"""Training wrappers: Brax's own, plus the one piece Brax lacks.

Brax's `AutoResetWrapper` replaces `state.obs` by the first observation of the
next episode, so an off-policy learner can no longer bootstrap a truncated
transition from the observation the episode really ended in. `FinalObsWrapper`
sits just inside the auto-reset and keeps that observation in
`state.info["final_obs"]`.

Contract of a wrapped env (batch B):
  state.obs                (B, obs)  observation to act on (already reset where done)
  state.reward, state.done (B,)      done = terminated or truncated
  state.info["truncation"] (B,)      1 where the episode hit its time limit
  state.info["final_obs"]  (B, obs)  observation the step really produced
  terminated = done * (1 - truncation): only those transitions stop bootstrapping.
"""

from __future__ import annotations

import jax
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers.training import AutoResetWrapper, EpisodeWrapper, VmapWrapper


class FinalObsWrapper(Wrapper):
    """Copies each step's observation to info['final_obs'] before auto-reset can replace it."""

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        state.info["final_obs"] = state.obs
        return state

    def step(self, state: State, action: jax.Array) -> State:
        state = self.env.step(state, action)
        state.info["final_obs"] = state.obs
        return state


def wrap_for_training(env: Env, episode_length: int) -> Env:
    """Vmap -> episode limit -> keep final obs -> auto-reset (reset with a (B, 2) key batch)."""
    if episode_length <= 0:
        raise ValueError(f"episode_length must be positive, got {episode_length}")
    env = VmapWrapper(env)
    env = EpisodeWrapper(env, episode_length, action_repeat=1)
    env = FinalObsWrapper(env)
    return AutoResetWrapper(env)


def terminated(state: State) -> jax.Array:
    """1 where the episode ended by a fall (no bootstrap), 0 on truncation or while running."""
    return state.done * (1.0 - state.info["truncation"])
