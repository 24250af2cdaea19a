"""Training wrappers: Brax's vmap and episode limit, plus the two pieces Brax lacks.

Auto-reset replaces `state.obs` by the first observation of the next episode, so an
off-policy learner can no longer bootstrap a truncated transition from the observation
the episode really ended in. `FinalObsWrapper` sits just inside the auto-reset and keeps
that observation in `state.info["final_obs"]`.

Brax's `AutoResetWrapper` restarts every episode of an env from that env's first start
state (it stores it once in `info["first_pipeline_state"]`), so the start-state noise
(`init_joint_noise`) is drawn once per env and never again: with one env (the paper
preset) every episode begins identically. `FreshResetWrapper` draws a new start state
for every episode from a per-env key in `info["reset_rng"]`. Training defaults to Brax's
(`DEFAULT_START_STATES`): over 6 seeds at 128 envs, agents trained on fixed starts evaluated
better (evaluations always draw fresh starts) than agents trained on fresh ones
(docs/training.md, "Fresh start states against fixed ones").

Contract of a wrapped env (batch B):
  state.obs                (B, obs)  observation to act on (already reset where done)
  state.reward, state.done (B,)      done = terminated or truncated
  state.info["truncation"] (B,)      1 where the episode hit its time limit
  state.info["final_obs"]  (B, obs)  observation the step really produced
  terminated = done * (1 - truncation): only those transitions stop bootstrapping.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers.training import AutoResetWrapper, EpisodeWrapper, VmapWrapper

# fold_in constant that separates the reset-key stream from the key the env's own reset was given.
_RESET_STREAM = 0x5E5E7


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


class FreshResetWrapper(Wrapper):
    """Auto-reset of a batched env where every new episode gets a freshly drawn start state.

    Each step also resets every env with a new key and keeps that start where `done`: under vmap a
    reset only where done would compute it everywhere anyway. Its cost beside the physics is in
    docs/benchmarks.md (`env_fresh_starts` ablation of bench/env_throughput.py).
    """

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        state.info["reset_rng"] = jax.vmap(jax.random.fold_in, in_axes=(0, None))(rng, _RESET_STREAM)
        return state

    def step(self, state: State, action: jax.Array) -> State:
        info = dict(state.info)
        if "steps" in info:  # EpisodeWrapper's count starts again with the new episode
            info["steps"] = jnp.where(state.done, jnp.zeros_like(info["steps"]), info["steps"])
        state = self.env.step(state.replace(done=jnp.zeros_like(state.done), info=info), action)
        keys = jax.vmap(jax.random.split)(state.info["reset_rng"])
        fresh = self.env.reset(keys[:, 1])

        def where_done(new_episode, running):
            done = jnp.reshape(state.done, state.done.shape + (1,) * (running.ndim - state.done.ndim))
            return jnp.where(done, new_episode, running)

        pipeline_state = jax.tree.map(where_done, fresh.pipeline_state, state.pipeline_state)
        obs = jax.tree.map(where_done, fresh.obs, state.obs)
        info = {**state.info, "reset_rng": keys[:, 0]}
        return state.replace(pipeline_state=pipeline_state, obs=obs, info=info)


# How an episode's start state is chosen after an auto-reset (see the module's docstring).
START_STATES = {"fresh": FreshResetWrapper, "fixed": AutoResetWrapper}
DEFAULT_START_STATES = "fixed"


def wrap_for_training(env: Env, episode_length: int, start_states: str = DEFAULT_START_STATES) -> Env:
    """Vmap -> episode limit -> keep final obs -> auto-reset (reset with a (B, 2) key batch).

    start_states: "fresh", a new start state for every episode; "fixed", every episode of an env
    starts from that env's first start state.
    """
    if episode_length <= 0:
        raise ValueError(f"episode_length must be positive, got {episode_length}")
    if start_states not in START_STATES:
        raise ValueError(f"start_states must be one of {list(START_STATES)}, got {start_states!r}")
    env = VmapWrapper(env)
    env = EpisodeWrapper(env, episode_length, action_repeat=1)
    env = FinalObsWrapper(env)
    return START_STATES[start_states](env)


def terminated(state: State) -> jax.Array:
    """1 where the episode ended by a fall (no bootstrap), 0 on truncation or while running."""
    return state.done * (1.0 - state.info["truncation"])
