"""Massively parallel off-policy training: the whole loop is one jitted `lax.scan`.

One iteration: act in all B envs (with observation normalisation on, their observations first
enter the running stats), step them, insert the B transitions into the
replay buffer, then run `updates_per_step` gradient updates (with `overlap_learning`, the
updates read the buffer as it was before the step, so that nothing ties them to the env step and
the GPU runs the two at once). `train_chunk`
scans `steps_per_chunk` iterations and returns chunk metrics; the host only
logs between chunks. Everything is a pytree, so seeds are one `jax.vmap` away
and devices one `jax.shard_map` away (both in `make_multi_seed`, the shard_map
only where there is more than one device).

The env must be wrapped by `retd3_jax.envs.wrappers.wrap_for_training` (see its
contract): we bootstrap from info['final_obs'], never from the auto-reset obs,
and stop bootstrapping only on termination, not on truncation. Actions are in
[-1, 1]^act_dim; the env maps them to its actuators.

Chunk metrics (scalars, NaN where a count is zero, e.g. before learning starts):
  env_steps, updates, episodes          counters (episodes: ended within the chunk)
  critic_loss, actor_loss, q_mean, target_mean
                                        means over the chunk's updates (actor_loss over actor updates)
  alpha                                 SAC only: mean entropy temperature over the chunk's updates
  reward_per_step                       mean reward over all envs and steps of the chunk
  episode_return, episode_length        means over the episodes that ended in the chunk
  episode_sum/<m>                       mean over those episodes of the per-episode sum of state.metrics[m]
  step/<m>                              mean over all envs and steps of state.metrics[m]
All are accumulated as sums and counts inside the scan, so the means are exact.
"""

from __future__ import annotations

import dataclasses
import operator
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State
from flax import struct
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from retd3_jax.agents import replay
from retd3_jax.agents.fused import UPDATE_SUMS, update_many, update_many_sampling, zero_sums
from retd3_jax.agents.normalizer import update_obs_stats
from retd3_jax.agents.off_policy import AgentConfig, AgentState, explore, init_agent
from retd3_jax.agents.replay import ReplayBuffer, Transition
from retd3_jax.envs.wrappers import terminated


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """The jitted loop's static settings. A run builds them with `retd3_jax.config.train_config`
    from its checked config; built directly, their values are the caller's to check."""

    agent: AgentConfig = dataclasses.field(default_factory=AgentConfig)
    num_envs: int = 256
    # Env transitions (summed over all envs) taken with uniform random actions;
    # learning starts once max(learning_starts, batch_size) transitions are stored.
    learning_starts: int = 10_000
    updates_per_step: int = 1  # gradient updates per batched env step (i.e. per num_envs transitions)
    steps_per_chunk: int = 100  # batched env steps per train_chunk call
    # Learn beside the env step instead of after it: a step's updates sample the buffer as it was
    # before the step's own transitions went in. Then nothing orders the two, and a chunk compiled
    # with CONCURRENT_GRAPHS runs them at once on a GPU.
    overlap_learning: bool = False
    # A curriculum on the residual range: the env sees the policy's action times an authority that
    # grows linearly from action_ramp_start to 1 over the first action_ramp_steps env steps (0: off).
    # The replay stores the policy's own action; evaluations and the exported policy act at 1.
    action_ramp_steps: int = 0
    action_ramp_start: float = 0.2



@struct.dataclass
class TrainState:
    agent: AgentState
    buffer: ReplayBuffer
    env_state: State
    env_steps: jax.Array  # int32 transitions collected over all envs (overflows past 2**31)
    rng: jax.Array


# XLA captures runs of kernels as CUDA graphs; by default a graph runs its kernels one after the
# other. CONCURRENT has each graph follow the data's dependencies instead, so kernels that do not
# depend on each other (the critics', the env step's and, with overlap_learning, the learner's
# beside the env step's) run at once. Same kernels, same numbers: 1.14 times the env steps/s of
# RE-TD3 and PPO on an H100, and 1.21-1.23 times with overlap_learning (docs/benchmarks.md,
# "Concurrent CUDA graphs"). The CPU ignores it.
CONCURRENT_GRAPHS = {"xla_gpu_command_buffer_scheduling_mode": "CONCURRENT"}


# What a chunk's learning adds up: the learners' sums and the number of updates.
LEARN_SUMS = ("updates", *UPDATE_SUMS)


DEVICE_AXIS = "devices"


def obs_action_sizes(env: Env) -> tuple[int, int]:
    """(observation size, action size) of an env with a flat observation vector."""
    obs_size = env.observation_size
    try:
        return operator.index(obs_size), operator.index(env.action_size)
    except TypeError:
        raise ValueError(f"need a flat observation vector, env has observation_size {obs_size!r}") from None


def make_pure_train_fns(env: Env, config: TrainConfig) -> tuple[Callable, Callable]:
    """Un-jitted `init(key)` and `train_chunk(train_state)`, for composing with vmap / jit."""
    return _make_init(env, config), _make_chunk(env, config)


def _make_init(env: Env, config: TrainConfig) -> Callable[[jax.Array], TrainState]:
    obs_dim, act_dim = obs_action_sizes(env)
    acfg = config.agent

    def init(key: jax.Array) -> TrainState:
        agent_key, env_key, rng = jax.random.split(key, 3)
        return TrainState(
            agent=init_agent(agent_key, obs_dim, act_dim, acfg),
            buffer=replay.init(acfg.buffer_capacity, obs_dim, act_dim),
            env_state=env.reset(jax.random.split(env_key, config.num_envs)),
            env_steps=jnp.zeros((), jnp.int32),
            rng=rng,
        )

    return init


def _make_chunk(env: Env, config: TrainConfig, axis_name: str | None = None, num_devices: int = 1) -> Callable:
    """`train_chunk(ts)`; with `axis_name`, the per-device body of the data-parallel chunk.

    Per device, the body sees num_envs / num_devices envs and a buffer of capacity / num_devices
    holding their transitions, and samples batch_size / num_devices of them per update; `update`
    averages the gradients over the axis. Everything config counts (env_steps, learning_starts,
    the metrics) stays global.
    """
    acfg = config.agent
    learn_from = max(config.learning_starts, acfg.batch_size)
    # Devices insert in lockstep, so the global fill is num_devices times the local one.
    local_learn_from = -(-min(learn_from, acfg.buffer_capacity) // num_devices)
    local_batch = acfg.batch_size // num_devices

    def device_keys(*keys):
        # Envs and buffers differ per device, so must their noise and sample indices; the agent's
        # own rng is left replicated so that every device draws the same critic pair.
        if axis_name is None:
            return keys
        index = jax.lax.axis_index(axis_name)
        return tuple(jax.random.fold_in(k, index) for k in keys)

    def learn(agent: AgentState, buffer: ReplayBuffer, key: jax.Array):
        keys = jax.random.split(key, config.updates_per_step)
        with jax.named_scope("replay_sample"):
            batches = agent.normalized(jax.vmap(lambda k: replay.sample(buffer, k, local_batch))(keys))
        agent, m = update_many(agent, batches, axis_name=axis_name)
        return agent, {
            "updates": jnp.float32(config.updates_per_step),
            "actor_updates": jnp.sum(m["actor_updated"]),
            "critic_loss": jnp.sum(m["critic_loss"]),
            "actor_loss": jnp.sum(m["actor_loss"] * m["actor_updated"]),
            "q_mean": jnp.sum(m["q_mean"]),
            "target_mean": jnp.sum(m["target_mean"]),
            "alpha": jnp.sum(m["alpha"]),
        }

    def ready_to_learn(env_steps: jax.Array, buffer: ReplayBuffer) -> jax.Array:
        # The buffer-size test matters after resuming from a checkpoint saved without the buffer:
        # learning pauses until the buffer holds learn_from transitions again.
        return (env_steps >= learn_from) & (buffer.size >= local_learn_from)

    def no_learning(agent: AgentState, buffer: ReplayBuffer, key: jax.Array):
        return agent, zero_sums(LEARN_SUMS)

    def learn_beside_env(agent: AgentState, buffer: ReplayBuffer, key: jax.Array):
        # Batches are sampled inside the loop, a group's at its start, instead of all being gathered
        # first: beside the env step that is 1.06 times as fast (one H100, 4096 envs, batch 4096).
        agent, sums = update_many_sampling(agent, lambda k: agent.normalized(replay.sample(buffer, k, local_batch)),
                                           config.updates_per_step, key, axis_name)
        return agent, dict(sums, updates=jnp.float32(config.updates_per_step))

    def action_authority(env_steps: jax.Array) -> jax.Array:
        progress = jnp.minimum(env_steps / config.action_ramp_steps, 1.0)
        return config.action_ramp_start + (1.0 - config.action_ramp_start) * progress

    def as_env_sees_it(action: jax.Array, env_steps: jax.Array) -> jax.Array:
        return action * action_authority(env_steps) if config.action_ramp_steps else action

    def iteration(carry: tuple[TrainState, dict[str, jax.Array]], _):
        ts, learn_totals = carry
        rng, noise_key, uniform_key, learn_key = jax.random.split(ts.rng, 4)
        noise_key, uniform_key, learn_key = device_keys(noise_key, uniform_key, learn_key)
        obs = ts.env_state.obs
        agent = ts.agent
        if acfg.normalize_observations:
            agent = agent.replace(obs_stats=update_obs_stats(agent.obs_stats, obs, axis_name))
        # The named scopes label the GPU kernels of each phase in a profile (bench/profile_chunk.py).
        with jax.named_scope("act"):
            policy_action = explore(acfg, agent.actor_params, agent.observe(obs), noise_key)
            uniform = jax.random.uniform(uniform_key, policy_action.shape, policy_action.dtype, -1.0, 1.0)
            action = jnp.where(ts.env_steps < config.learning_starts, uniform, policy_action)

        if config.overlap_learning:
            with jax.named_scope("learn"):
                agent, learn_sums = jax.lax.cond(ready_to_learn(ts.env_steps, ts.buffer), learn_beside_env,
                                                 no_learning, agent, ts.buffer, learn_key)
        with jax.named_scope("env_step"):
            env_state = env.step(ts.env_state, as_env_sees_it(action, ts.env_steps))
        with jax.named_scope("replay_insert"):
            buffer = replay.insert(
                ts.buffer,
                Transition(
                    obs=obs,
                    action=action,
                    reward=env_state.reward,
                    next_obs=env_state.info["final_obs"],
                    terminated=terminated(env_state),
                ),
            )
        env_steps = ts.env_steps + config.num_envs

        if not config.overlap_learning:
            with jax.named_scope("learn"):
                agent, learn_sums = jax.lax.cond(ready_to_learn(env_steps, buffer), learn, no_learning,
                                                 agent, buffer, learn_key)

        # Sums and counts, not means, so the chunk averages are exact. Brax's episode_metrics
        # hold each episode's running sums; where episode_done they are that episode's totals.
        ended = env_state.info["episode_done"]
        with jax.named_scope("metrics"):
            episode_sums = {f"episode/{k}": jnp.sum(jnp.where(ended, v, 0.0))
                            for k, v in env_state.info["episode_metrics"].items()}
            step_means = {f"step/{k}": jnp.mean(v) for k, v in env_state.metrics.items()}
            sums = {"reward": jnp.sum(env_state.reward), "episodes": jnp.sum(ended), **episode_sums, **step_means}
            # The learner's sums are added up in the carry: the chunk reports only their totals.
            learn_totals = {k: learn_totals[k] + learn_sums[k] for k in LEARN_SUMS}
        return (TrainState(agent, buffer, env_state, env_steps, rng), learn_totals), sums

    def train_chunk(ts: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        (ts, learn_totals), per_step = jax.lax.scan(iteration, (ts, zero_sums(LEARN_SUMS)), None,
                                                    length=config.steps_per_chunk)
        s = {**jax.tree.map(jnp.sum, per_step), **learn_totals}
        if axis_name is not None:
            # Learning sums come out of `update` already averaged over devices; env sums are local.
            s = {k: v if k in LEARN_SUMS else jax.lax.psum(v, axis_name) for k, v in s.items()}

        def ratio(num, den):
            return jnp.where(den > 0, num / jnp.maximum(den, 1.0), jnp.nan)

        metrics = {
            "env_steps": ts.env_steps,
            "reward_per_step": s["reward"] / (config.steps_per_chunk * config.num_envs),
            "episodes": s["episodes"],
            "updates": s["updates"],
            "critic_loss": ratio(s["critic_loss"], s["updates"]),
            "actor_loss": ratio(s["actor_loss"], s["actor_updates"]),
            "q_mean": ratio(s["q_mean"], s["updates"]),
            "target_mean": ratio(s["target_mean"], s["updates"]),
            **({"alpha": ratio(s["alpha"], s["updates"])} if acfg.algo == "sac" else {}),
            **({"action_authority": action_authority(ts.env_steps)} if config.action_ramp_steps else {}),
            "episode_return": ratio(s["episode/sum_reward"], s["episodes"]),
            "episode_length": ratio(s["episode/length"], s["episodes"]),
        }
        for k in per_step:
            if k.startswith("episode/") and k not in ("episode/sum_reward", "episode/length"):
                metrics[f"episode_sum/{k[len('episode/'):]}"] = ratio(s[k], s["episodes"])
            elif k.startswith("step/"):  # mean over envs and steps of the env's per-step metrics
                metrics[k] = s[k] / (config.steps_per_chunk * num_devices)
        return ts, metrics

    return train_chunk


def make_train_fns(env: Env, config: TrainConfig) -> tuple[Callable, Callable]:
    """Jitted `init(key) -> TrainState` and `train_chunk(ts) -> (ts, metrics)`; ts is donated."""
    init, train_chunk = make_pure_train_fns(env, config)
    return jax.jit(init), jax.jit(train_chunk, donate_argnums=0)


def make_multi_seed(env: Env, config: TrainConfig) -> tuple[Callable, Callable]:
    """Like `make_train_fns`, vmapped over a leading seed axis: `init(keys)` with keys of shape (S, 2).

    Every leaf of the TrainState, counters included, has the leading seed axis. Seeds run in
    lockstep, so inside the chunk the counters (env_steps, agent.step, buffer size and position) are handed to
    vmap unbatched: a batched lax.cond predicate would make vmap run both branches, i.e. an
    actor update on every critic update and gradient updates during learning_starts.

    With more than one device (`jax.device_count() > 1`) training is data parallel over all of
    them (`jax.shard_map` over a 1-D mesh, axis `DEVICE_AXIS`): each device steps
    num_envs / ndev envs, keeps their transitions in its capacity / ndev slice of the buffer,
    samples batch_size / ndev per update, and the gradients are averaged over devices, so the
    agent is replicated and every update is one of a batch_size batch. The TrainState keeps the
    single-device shapes as global arrays: agent, counters and rng replicated, env state and
    buffer split along their env / capacity axis (device d holds envs and slots
    [d * n / ndev, (d + 1) * n / ndev)). `buffer.size` and `buffer.insert_pos` are those of each
    device's slice (the same on all), not of the whole buffer. init gives the same state as on
    one device; chunks then differ from a one-device run, because every device draws its own
    exploration noise and replay indices. Metrics are over all envs and devices.
    """
    init = over_seeds(_make_init(env, config))
    n_dev = jax.device_count()
    if n_dev == 1:
        return jax.jit(init), jax.jit(_seeds_in_lockstep(_make_chunk(env, config)), donate_argnums=0)

    for name, value in (
        ("num_envs", config.num_envs),
        ("batch_size", config.agent.batch_size),
        ("buffer_capacity", config.agent.buffer_capacity),
    ):
        if value % n_dev:
            raise ValueError(
                f"{name} {value} does not divide by the {n_dev} devices (jax.device_count()): "
                "data-parallel training gives every device an equal share"
            )
    mesh = Mesh(np.asarray(jax.devices()), (DEVICE_AXIS,))
    local_chunk = _seeds_in_lockstep(_make_chunk(env, config, DEVICE_AXIS, n_dev))

    def shardings(ts: TrainState):
        return jax.tree.map(lambda spec: NamedSharding(mesh, spec), _state_specs(ts))

    def sharded_init(keys: jax.Array) -> TrainState:
        ts = init(keys)
        return jax.lax.with_sharding_constraint(ts, shardings(ts))

    def sharded_chunk(ts: TrainState):
        specs = _state_specs(ts)
        # No check_vma: MJX's solver does not type-check under it (a lax.cond whose branches
        # return device-varying and invariant values). The agent stays replicated because every
        # device applies the same pmean'd gradients from the same state and rng.
        return jax.shard_map(
            local_chunk, mesh=mesh, in_specs=(specs,), out_specs=(specs, P()), check_vma=False
        )(ts)

    return jax.jit(sharded_init), jax.jit(sharded_chunk, donate_argnums=0)


def _state_specs(ts: TrainState) -> TrainState:
    """PartitionSpecs of a multi-seed TrainState (axis 0 seeds, axis 1 envs or buffer slots)."""
    split, replicated = P(None, DEVICE_AXIS), P()
    return TrainState(
        agent=jax.tree.map(lambda _: replicated, ts.agent),
        buffer=jax.tree.map(lambda _: split, ts.buffer).replace(insert_pos=replicated, size=replicated),
        env_state=jax.tree.map(lambda _: split, ts.env_state),
        env_steps=replicated,
        rng=replicated,
    )


def over_seeds(fn: Callable) -> Callable:
    """`jax.vmap(fn)` over the leading seed axis of every argument and output, except that one seed
    is squeezed out and put back instead of vmapped.

    Why: tracing is most of the compile time of a short run (docs/benchmarks.md, "Where the
    compile time goes"), and every vmap level batches the whole MJX step once more; one seed, the
    common case, needs none.
    """

    def fn_over_seeds(*args):
        if jax.tree.leaves(args)[0].shape[0] == 1:
            out = fn(*jax.tree.map(lambda x: x[0], args))
            return jax.tree.map(lambda x: x[None], out)
        return jax.vmap(fn)(*args)

    return fn_over_seeds


def _seeds_in_lockstep(train_chunk: Callable) -> Callable:
    """train_chunk vmapped over seeds with the counters unbatched (see `make_multi_seed`)."""
    counters = ("env_steps", "step", "size", "insert_pos")

    def get_counters(ts: TrainState) -> tuple:
        return ts.env_steps, ts.agent.step, ts.buffer.size, ts.buffer.insert_pos

    def shared_counters(ts: TrainState, values: tuple) -> TrainState:
        env_steps, step, size, insert_pos = values
        return ts.replace(
            env_steps=env_steps,
            agent=ts.agent.replace(step=step),
            buffer=ts.buffer.replace(size=size, insert_pos=insert_pos),
        )

    def multi_chunk(ts: TrainState):
        n_seeds = ts.env_steps.shape[0]
        if n_seeds == 1:
            return over_seeds(train_chunk)(ts)
        axes = shared_counters(jax.tree.map(lambda _: 0, ts), (None,) * len(counters))
        chunk = jax.vmap(train_chunk, in_axes=(axes,), out_axes=(axes, 0))
        ts, metrics = chunk(shared_counters(ts, tuple(c[0] for c in get_counters(ts))))
        return shared_counters(ts, tuple(jnp.broadcast_to(c, (n_seeds,)) for c in get_counters(ts))), metrics

    return multi_chunk
