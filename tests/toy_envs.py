"""A tiny pure-JAX env with the brax Env API, for fast CPU tests of the training loop.

Its dynamic state lives in `pipeline_state` because the auto-reset (either kind,
`retd3_jax.envs.START_STATES`) replaces only `pipeline_state` and `obs` on reset.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from retd3_jax.envs.bounded_solver import primitive_eqns  # noqa: F401  # re-exported for the tests


class PointMass(Env):
    """Steer a point in the plane to a goal.

    obs = (pos, goal - pos); action = velocity in [-1, 1]^dim, scaled by step_size.
    Reward is progress towards the goal in units of one full step (so about +1
    per step at best), +1 on reaching it. Terminates on success (within
    goal_radius) or on leaving the box |pos| <= bound, the latter with -1.
    """

    def __init__(self, dim: int = 2, step_size: float = 0.1, goal_radius: float = 0.1, bound: float = 1.2):
        self.dim, self.step_size, self.goal_radius, self.bound = dim, step_size, goal_radius, bound

    def reset(self, rng: jax.Array) -> State:
        pos_key, goal_key = jax.random.split(rng)
        pos = jax.random.uniform(pos_key, (self.dim,), minval=-0.8, maxval=0.8)
        goal = jax.random.uniform(goal_key, (self.dim,), minval=-0.8, maxval=0.8)
        zero = jnp.zeros(())
        return State(
            pipeline_state={"pos": pos, "goal": goal},
            obs=self._obs(pos, goal),
            reward=zero,
            done=zero,
            metrics={"distance": jnp.linalg.norm(goal - pos), "success": zero},
        )

    def step(self, state: State, action: jax.Array) -> State:
        pos, goal = state.pipeline_state["pos"], state.pipeline_state["goal"]
        new_pos = pos + self.step_size * jnp.clip(action, -1.0, 1.0)
        dist, new_dist = jnp.linalg.norm(goal - pos), jnp.linalg.norm(goal - new_pos)
        success = (new_dist < self.goal_radius).astype(jnp.float32)
        out = jnp.any(jnp.abs(new_pos) > self.bound).astype(jnp.float32)
        reward = (dist - new_dist) / self.step_size + success - out
        return state.replace(
            pipeline_state={"pos": new_pos, "goal": goal},
            obs=self._obs(new_pos, goal),
            reward=reward,
            done=jnp.maximum(success, out),
            metrics={"distance": new_dist, "success": success},
        )

    def _obs(self, pos, goal):
        return jnp.concatenate([pos, goal - pos])

    @property
    def observation_size(self) -> int:
        return 2 * self.dim

    @property
    def action_size(self) -> int:
        return self.dim

    @property
    def backend(self) -> str:
        return "jax"


def toy_train_config():
    """The point-mass training run shared by tests/test_training.py and tests/multidevice_worker.py:
    one device learns the task in 8 chunks of it."""
    from retd3_jax.agents import AgentConfig
    from retd3_jax.training import TrainConfig

    return TrainConfig(
        agent=AgentConfig(hidden=(64, 64), batch_size=128, buffer_capacity=20_000, actor_lr=1e-3),
        num_envs=32,
        learning_starts=500,
        updates_per_step=2,
        steps_per_chunk=25,
    )


TOY_EPISODE_LENGTH = 40
TOY_NUM_EVAL = 128
TOY_NUM_CHUNKS = 8


def toy_point_mass():
    """(base env, env wrapped for training) of the shared point-mass run."""
    from retd3_jax.envs.wrappers import wrap_for_training

    base = PointMass()
    # A new start and goal every episode: with fixed ones each env would learn its own single goal.
    return base, wrap_for_training(base, TOY_EPISODE_LENGTH, start_states="fresh")


def count_primitive(jaxpr, name: str) -> int:
    """Occurrences of a primitive in a jaxpr, nested jaxprs included."""
    return len(primitive_eqns(jaxpr, name))


def random_transitions(rng: np.random.Generator, b: int, obs_dim: int, act_dim: int):
    """A replay batch of b random transitions (about 30% terminal), NumPy leaves."""
    from retd3_jax.agents.replay import Transition

    return Transition(
        obs=rng.standard_normal((b, obs_dim)).astype(np.float32),
        action=rng.uniform(-1, 1, (b, act_dim)).astype(np.float32),
        reward=rng.standard_normal(b).astype(np.float32),
        next_obs=rng.standard_normal((b, obs_dim)).astype(np.float32),
        terminated=(rng.uniform(size=b) < 0.3).astype(np.float32),
    )
