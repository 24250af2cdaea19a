"""Deterministic evaluation episodes, their keys, and what a training run records of them.

`make_evaluate` / `make_multi_seed_evaluate` roll the deterministic policy out from fresh start
states (one key per episode, so every episode draws its own joint noise at reset);
`evaluation_key` / `seed_keys` fix those keys per seed, so every evaluation of a seed, the final
one and a replay (`episode_key`) see the same start states. `eval_summary` turns an evaluation
into the per-seed columns of metrics.csv, the walking rate of `retd3_jax.envs.walking` among them.
"""

from __future__ import annotations

import functools
import warnings
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env
from flax import struct

from retd3_jax.agents.off_policy import act_deterministic
from retd3_jax.envs import walking

# A training run's folder of per-evaluation policies (`--snapshots`), named by seed and env steps.
SNAPSHOT_DIR = "snapshots"
SNAPSHOT_PATTERN = "policy_seed{seed}_{env_steps:010d}.npz"


@struct.dataclass
class EvalResult:
    """Arrays of shape (num_episodes,) or (num_episodes, episode_length), with a leading seed axis
    from `make_multi_seed_evaluate`.

    After an episode terminates its state is frozen, so traces repeat the final
    values; `alive` marks the steps that really happened.
    """

    returns: jax.Array
    lengths: jax.Array
    rewards: jax.Array
    alive: jax.Array
    metrics: dict[str, jax.Array]


def make_evaluate(env: Env, num_episodes: int, episode_length: int,
                  policy: Callable[[Any, jax.Array], jax.Array] = act_deterministic,
                  ) -> Callable[[Any, jax.Array], EvalResult]:
    """Pure `evaluate(params, key) -> EvalResult` of deterministic episodes, each action
    `policy(params, obs)` (our actor's by default; a peer learner's policy in bench/brax_peer.py).

    Runs `env.unwrapped`: training wrappers would auto-reset mid-trace and
    truncate on their own clock; here the time limit is `episode_length`.
    """
    episodes = _make_episodes(env, num_episodes, episode_length, params_per_episode=False, policy=policy)

    def evaluate(actor_params, key):
        return episodes(actor_params, jax.random.split(key, num_episodes))

    return evaluate


def _make_episodes(env: Env, num_episodes: int, episode_length: int, params_per_episode: bool,
                   policy: Callable = act_deterministic) -> Callable:
    """`episodes(actor_params, keys) -> EvalResult`: one deterministic episode per key, each frozen
    once done; actor_params are shared, or one set per episode (leading axis) if
    `params_per_episode`. num_episodes is only checked here, for both evaluations.

    The scan runs over a vmapped step rather than a vmap over a scanned episode: the same
    episodes, a third less tracing and lowering with one seed (the evaluation's part of a
    launch's compile time; docs/benchmarks.md, "Where the compile time goes")."""
    if num_episodes < 1 or episode_length < 1:
        raise ValueError(f"need num_episodes, episode_length >= 1, got {num_episodes}, {episode_length}")
    base = env.unwrapped

    def step(actor_params, carry):
        state, running = carry
        stepped = base.step(state, policy(actor_params, state.obs))
        state = jax.tree.map(lambda new, old: jnp.where(running, new, old), stepped, state)
        trace = (jnp.where(running, state.reward, 0.0), running, state.metrics)
        return (state, running * (1.0 - state.done)), trace

    batched_step = jax.vmap(step, in_axes=(0 if params_per_episode else None, 0))

    def episodes(actor_params, keys):
        def body(carry, _):
            return batched_step(actor_params, carry)

        state = jax.vmap(base.reset)(keys)
        running = jnp.ones(keys.shape[:1], jnp.float32)
        _, (rewards, alive, metrics) = jax.lax.scan(body, (state, running), None, length=episode_length)
        rewards, alive, metrics = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), (rewards, alive, metrics))
        return EvalResult(jnp.sum(rewards, axis=1), jnp.sum(alive, axis=1), rewards, alive, metrics)

    return episodes


def make_multi_seed_evaluate(env: Env, num_episodes: int, episode_length: int,
                             policy: Callable[[Any, jax.Array], jax.Array] = act_deterministic,
                             ) -> Callable[[Any, jax.Array], EvalResult]:
    """`jax.vmap(make_evaluate(...))` over a leading seed axis of actor_params and keys, with the
    same episodes, but the seeds' episodes batched as one flat axis: one vmap level over the env
    instead of two, which halves the tracing of the MJX step (`training.over_seeds` says why
    that counts). `policy` as for `make_evaluate` (the open-loop generator's zero action in
    `retd3_jax.sensitivity`)."""
    episodes = _make_episodes(env, num_episodes, episode_length, params_per_episode=True, policy=policy)

    def evaluate(actor_params, keys):
        n_seeds = keys.shape[0]
        episode_keys = jax.vmap(lambda k: jax.random.split(k, num_episodes))(keys)
        flat_keys = episode_keys.reshape(n_seeds * num_episodes, *episode_keys.shape[2:])
        flat_params = jax.tree.map(lambda p: jnp.repeat(p, num_episodes, axis=0), actor_params)
        flat = episodes(flat_params, flat_keys)
        return jax.tree.map(lambda x: x.reshape(n_seeds, num_episodes, *x.shape[1:]), flat)

    return evaluate


@functools.lru_cache(maxsize=16)
def _jitted_evaluate(base_env: Env, num_episodes: int, episode_length: int):
    return jax.jit(make_evaluate(base_env, num_episodes, episode_length))


def evaluate(env: Env, actor_params: Any, key: jax.Array, num_episodes: int, episode_length: int) -> EvalResult:
    """Deterministic episodes of env, wrapped or not (see `make_evaluate`).

    Compiled once per (env.unwrapped, num_episodes, episode_length), so a wrapped training env
    and its base env share the compilation.
    """
    return _jitted_evaluate(env.unwrapped, num_episodes, episode_length)(actor_params, key)


# ------------------------------------------------------------------------------------------------
# Keys
# ------------------------------------------------------------------------------------------------


def evaluation_key(seed: int) -> jax.Array:
    """The key of every evaluation of `seed`, split over the episodes inside `make_evaluate`, so
    each evaluation replays the same start states (never those the seed trains from: its
    training keys descend from PRNGKey(seed))."""
    return jax.random.PRNGKey(10_000 + int(seed))


def episode_key(seed: int, num_episodes: int, episode: int = 0) -> jax.Array:
    """The key of evaluation episode `episode` of `num_episodes` (the run's eval_episodes) of `seed`:
    the episode that every evaluation of the seed, the final one included, measured."""
    return jax.random.split(evaluation_key(seed), num_episodes)[episode]


def seed_keys(seeds: list[int]) -> tuple[jax.Array, jax.Array]:
    """(init keys, evaluation keys), one of each per seed; the evaluation keys are the same at
    every evaluation. Both depend on the seed alone, so seed 1 trains and is evaluated alike in
    `--seeds 0 1` and in `--seeds 1`."""
    return (jnp.stack([jax.random.PRNGKey(s) for s in seeds]),
            jnp.stack([evaluation_key(s) for s in seeds]))


# ------------------------------------------------------------------------------------------------
# What an evaluation measured
# ------------------------------------------------------------------------------------------------


def episode_measures(result: EvalResult) -> dict[str, np.ndarray]:
    """Per episode ([seeds, episodes]): length, return, forward distance at the last step, and over
    the steps that happened, max |y| and the COM band (max - min height); plus "com_height", the
    trace with NaN where the episode had ended."""
    r = jax.tree.map(np.asarray, result)
    alive = r.alive > 0
    com = np.where(alive, r.metrics["com_height"], np.nan)
    y = np.where(alive, np.abs(r.metrics["y_deviation"]), np.nan)
    last = np.maximum(r.lengths.astype(int) - 1, 0)
    distance = np.take_along_axis(r.metrics["forward_distance"], last[..., None], axis=-1)[..., 0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an episode with no step has an all-NaN trace
        return {
            "length": r.lengths.astype(np.float64),
            "return": r.returns.astype(np.float64),
            "forward_distance": distance.astype(np.float64),
            "y_deviation": np.nanmax(y, axis=-1),
            "com_band": np.nanmax(com, axis=-1) - np.nanmin(com, axis=-1),
            "com_height": com,
        }


def walks(result: EvalResult, standard: walking.WalkingStandard = walking.WALKING_STANDARD) -> np.ndarray:
    """[seeds, episodes]: which episodes of `result` meet the walking standard."""
    m = episode_measures(result)
    return walking.episodes_walk(m["length"], m["forward_distance"], m["y_deviation"], m["com_band"], standard)


def eval_summary(result: EvalResult, episode_length: int) -> list[dict[str, float]]:
    """Per seed: the fraction of its episodes that walk (`eval_walking_rate`, episodes of
    `episode_length` steps), and the means over its episodes of return, length, COM band and
    height, max |y| and forward distance."""
    m = episode_measures(result)
    walked = walks(result, walking.WALKING_STANDARD.for_length(episode_length))
    rate = walking.walking_rate(walked)
    return [{
        "eval_return": float(np.mean(m["return"][s])),
        "eval_length": float(np.mean(m["length"][s])),
        "eval_com_band": float(np.mean(m["com_band"][s])),
        "eval_com_mean": float(np.nanmean(m["com_height"][s])),  # over all the seed's steps
        "eval_y_deviation": float(np.mean(m["y_deviation"][s])),
        "eval_forward_distance": float(np.mean(m["forward_distance"][s])),
        "eval_walking_rate": float(rate[s]),
    } for s in range(m["return"].shape[0])]
