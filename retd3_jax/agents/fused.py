"""Many `off_policy.update`s in a row, as training runs them: the same numbers, fewer kernels.

`update_many(state, batches)` equals a `lax.scan` of `off_policy.update` over the batches, and
`update_many_sampling` equals `update_many` on the batches it samples inside its loop (both
pinned by tests/test_agents.py). On a GPU at our batch sizes kernel launches and host round trips
cost more than the arithmetic, so the updates are regrouped:

* groups of `policy_delay` critic steps, then the group's actor update, with no per-update
  `lax.cond` (a cond waits for its predicate to reach the host);
* every update's random numbers drawn before the loop in one vmapped draw (`draw_ahead`): the key
  arithmetic is about a quarter of the kernels of a critic update that draws its own (counted on
  the CPU);
* a group's targets in one batched pass (`group_targets`).

The named scopes label each phase's kernels in a profile (bench/profile_chunk.py).
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp

from retd3_jax.agents.off_policy import (
    ALGORITHMS,
    AgentState,
    actor_update,
    critic_step,
    make_networks,
    update,
    update_keys,
)
from retd3_jax.agents.replay import Transition

# The metrics update_many_sampling sums over its updates.
UPDATE_SUMS = ("actor_updates", "critic_loss", "actor_loss", "q_mean", "target_mean", "alpha")


def zero_sums(names: tuple[str, ...]) -> dict[str, jax.Array]:
    return {k: jnp.zeros((), jnp.float32) for k in names}


def update_many(
    state: AgentState, batches: Transition, axis_name: Any = None
) -> tuple[AgentState, dict[str, jax.Array]]:
    """`update` on each of batches[0], batches[1], ... in turn; metrics stacked along that axis.

    Grouped when the count is a multiple of `policy_delay` and `state.step` is too (training's
    step advances by that count); otherwise a plain scan of `update`.
    """
    cfg = state.config
    count = batches.reward.shape[0]
    if count % cfg.policy_delay:
        return jax.lax.scan(lambda s, b: update(s, b, axis_name), state, batches)

    def critic_only(state, batch_and_y):
        with jax.named_scope("critic_update"):
            return critic_step(state, *batch_and_y, axis_name)

    def group(state, group_inputs):
        batches, (target_draws, actor_keys) = group_inputs
        ys = group_targets(state, batches, target_draws)
        state, metrics = jax.lax.scan(critic_only, state, (batches, ys))
        alpha_before = jnp.exp(state.log_alpha)
        last = jax.tree.map(lambda x: x[-1], batches)
        with jax.named_scope("actor_update"):
            state, actor_loss = actor_update(state, last, actor_keys[-1], axis_name)
        on_last = jnp.arange(cfg.policy_delay) == cfg.policy_delay - 1
        metrics = dict(
            metrics,
            actor_loss=jnp.where(on_last, actor_loss, 0.0),
            actor_updated=on_last.astype(jnp.float32),
            alpha=jnp.where(on_last, jnp.exp(state.log_alpha), alpha_before),
        )
        return state, metrics

    drawn = draw_ahead(state, count, batches.reward.shape[1])
    grouped = jax.tree.map(lambda x: x.reshape(count // cfg.policy_delay, cfg.policy_delay, *x.shape[1:]),
                           (batches, drawn))
    state, metrics = jax.lax.scan(group, state, grouped)
    return state, jax.tree.map(lambda x: x.reshape(count, *x.shape[2:]), metrics)


def update_many_sampling(
    state: AgentState, sample_batch: Callable[[jax.Array], Transition], count: int, key: jax.Array,
    axis_name: Any = None,
) -> tuple[AgentState, dict[str, jax.Array]]:
    """`count` updates as `update_many` groups them, update k training on `sample_batch(fold_in(key, k))`
    and drawing its own random numbers; the metrics summed over the updates, not stacked.

    For learning beside the env step (`TrainConfig.overlap_learning`): there, sampling inside the
    loop gives 1.06 times the env steps/s of gathering every batch first and scanning over them
    (4096 envs, batch 4096, one H100). Each group samples its policy_delay batches at its start
    and computes their targets in one pass. actor_loss sums the actor updates' losses;
    actor_updates counts them.
    """
    cfg = state.config
    delay = cfg.policy_delay
    if count % delay:
        raise ValueError(f"count {count} is not a multiple of policy_delay {delay}")

    def group(carry, _):
        state, n, sums = carry
        batches = jax.vmap(lambda i: sample_batch(jax.random.fold_in(key, i)))(n + jnp.arange(delay))
        target_draws, actor_keys = draw_ahead(state, delay, batches.reward.shape[1])
        ys = group_targets(state, batches, target_draws)
        alpha_before = jnp.exp(state.log_alpha)
        # Unrolled: at batch 256 an update takes 0.89 times as long as with a scan of the critic steps (H200).
        for i in range(delay):
            with jax.named_scope("critic_update"):
                state, m = critic_step(state, jax.tree.map(lambda x: x[i], batches), ys[i], axis_name)
            sums = dict(sums, **{k: sums[k] + v for k, v in m.items()})
        with jax.named_scope("actor_update"):
            state, actor_loss = actor_update(state, jax.tree.map(lambda x: x[-1], batches), actor_keys[-1],
                                             axis_name)
        sums = dict(sums, actor_loss=sums["actor_loss"] + actor_loss, actor_updates=sums["actor_updates"] + 1.0,
                    alpha=sums["alpha"] + (delay - 1) * alpha_before + jnp.exp(state.log_alpha))
        return (state, n + delay, sums), None

    (state, _, sums), _ = jax.lax.scan(group, (state, jnp.zeros((), jnp.int32), zero_sums(UPDATE_SUMS)), None,
                                       length=count // delay)
    return state, sums


def draw_ahead(state: AgentState, count: int, batch_size: int) -> tuple[Any, jax.Array]:
    """What the next `count` updates draw, in one vmapped draw: (target draws, actor keys).

    The same numbers as one `update` after another; leading axis `count`.
    """
    cfg = state.config
    draw = ALGORITHMS[cfg.algo].draw

    def one(step):
        target_key, actor_key = update_keys(state.rng, step)
        return draw(cfg, target_key, batch_size, state.act_dim), actor_key

    return jax.vmap(one)(state.step + jnp.arange(count, dtype=state.step.dtype))


def group_targets(state: AgentState, batches: Transition, target_draws: Any) -> jax.Array:
    """The y of a group's policy_delay critic updates, in one pass over their stacked batches, shape (delay, B).

    Exact, not an approximation: a target reads only the actor and target networks (and SAC's
    temperature), which move at the group's actor update, after its critic updates. One batched
    pass instead of policy_delay: fewer, larger kernels, and no critic update waits for its own
    target chain; it takes 1.8 % off an update at batch 256 (H100).
    """
    nets = make_networks(state.config, state.act_dim)
    target = ALGORITHMS[state.config.algo].target
    with jax.named_scope("critic_update"):  # a profile counts the target's kernels as the critic update's
        return jax.vmap(lambda batch, drawn: target(nets, state, batch, drawn))(batches, target_draws)
