"""Child process of tests/test_multidevice.py: trains the toy env on however many CPU devices XLA was given.

XLA fixes its device count when JAX initialises, so the test starts this script with
XLA_FLAGS=--xla_force_host_platform_device_count=N and reads back what it measured:

    python tests/multidevice_worker.py OUT.npz

It records raw arrays and numbers and leaves the judging to the test, so that a failure there
names the property that broke. Keys of OUT.npz are documented where they are written.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

sys.path.insert(0, str(Path(__file__).resolve().parent))
from toy_envs import TOY_EPISODE_LENGTH as EPISODE_LENGTH  # noqa: E402
from toy_envs import TOY_NUM_CHUNKS as NUM_CHUNKS  # noqa: E402
from toy_envs import TOY_NUM_EVAL as NUM_EVAL  # noqa: E402
from toy_envs import count_primitive, random_transitions, toy_point_mass, toy_train_config  # noqa: E402

from retd3_jax.agents import AgentConfig  # noqa: E402
from retd3_jax.agents.off_policy import init_agent, update  # noqa: E402
from retd3_jax.evaluation import make_evaluate  # noqa: E402
from retd3_jax.training import DEVICE_AXIS, TrainConfig, make_multi_seed  # noqa: E402

BASE_ENV, POINT_MASS = toy_point_mass()
CONFIG = toy_train_config()
SEEDS = (0, 1)



def shard_spread(tree) -> float:
    """Largest difference between the copies that the devices hold of each replicated leaf."""
    spread = 0.0
    for leaf in jax.tree.leaves(tree):
        copies = [np.asarray(s.data) for s in leaf.addressable_shards]
        if len(copies) != jax.device_count() or any(c.shape != leaf.shape for c in copies):
            return float("inf")  # not replicated on every device at all
        spread = max([spread] + [float(np.max(np.abs(c - copies[0]), initial=0.0)) for c in copies[1:]])
    return spread


def training(out: dict) -> None:
    init, train_chunk = make_multi_seed(POINT_MASS, CONFIG)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in SEEDS])
    ts = init(keys)
    # init: the state a one-device run starts from, shapes and values.
    out["init/env_obs"] = np.asarray(ts.env_state.obs)
    out["init/actor_leaves"] = np.concatenate([np.asarray(x).ravel() for x in jax.tree.leaves(ts.agent.actor_params)])
    out["shapes"] = np.array([f"{jax.tree_util.keystr(k)} {x.shape}" for k, x in jax.tree_util.tree_leaves_with_path(ts)])
    out["buffer_spec"] = np.array(str(getattr(ts.buffer.obs.sharding, "spec", None)))
    out["env_spec"] = np.array(str(getattr(ts.env_state.obs.sharding, "spec", None)))
    out["agent_spec"] = np.array(str(getattr(ts.agent.critic_params["params"]["members"]["mlp"]["out"]["bias"].sharding, "spec", None)))
    jaxpr = jax.make_jaxpr(train_chunk)(ts).jaxpr
    out["n_shard_map"] = np.array(count_primitive(jaxpr, "shard_map"))
    out["n_cond"] = np.array(count_primitive(jaxpr, "cond"))

    evaluate = jax.jit(jax.vmap(make_evaluate(BASE_ENV, NUM_EVAL, EPISODE_LENGTH)))
    eval_keys = jnp.stack([jax.random.PRNGKey(123)] * len(SEEDS))
    out["eval_before"] = np.asarray(evaluate(ts.agent.actor_params, eval_keys).returns.mean(axis=1))

    history = []
    for i in range(NUM_CHUNKS):
        ts, m = train_chunk(ts)
        history.append(jax.device_get(m))
        if i == 0:  # the whole buffer is still the first chunk's: raw data for the exact checks
            for field in ("obs", "action", "reward", "next_obs"):
                out[f"chunk1/buffer_{field}"] = np.asarray(getattr(ts.buffer, field))
            out["chunk1/final_obs"] = np.asarray(ts.env_state.info["final_obs"])
            out["chunk1/size"] = np.asarray(ts.buffer.size)
            out["chunk1/insert_pos"] = np.asarray(ts.buffer.insert_pos)
    for k in history[0]:
        out[f"metrics/{k}"] = np.stack([np.asarray(m[k]) for m in history])  # (chunks, seeds)
    out["agent_spread"] = np.array(shard_spread((ts.agent, ts.env_steps, ts.rng, ts.buffer.size)))
    out["final_step"] = np.asarray(ts.agent.step)
    out["eval_after"] = np.asarray(evaluate(ts.agent.actor_params, eval_keys).returns.mean(axis=1))
    out["first_seed_leaf"] = np.asarray(jax.tree.map(lambda x: np.asarray(x)[0], ts.agent.actor_params)["params"]["mlp"]["out"]["bias"])

    # Save and restore with the runner's orbax checkpoints, then go on training from the copy.
    from retd3_jax.rundir import Checkpoints

    with tempfile.TemporaryDirectory() as tmp:
        ckpt = Checkpoints(Path(tmp) / "checkpoints", save_buffer=True)
        ckpt.save(ts, int(np.asarray(ts.env_steps)[0]), {"wall_time": 1.0})
        saved = jax.device_get(ts)
        template = init(keys)
        stored, step, _ = ckpt.load(template, {"wall_time": 0.0})
        restored = ckpt.apply(template, stored)
        ckpt.close()
    out["restore_max_diff"] = np.array(
        max(float(np.max(np.abs(np.asarray(a) - np.asarray(b)), initial=0.0))
            for a, b in zip(jax.tree.leaves(saved), jax.tree.leaves(restored)))
    )
    out["restore_same_shardings"] = np.array(
        all(a.sharding.is_equivalent_to(b.sharding, a.ndim)
            for a, b in zip(jax.tree.leaves(ts), jax.tree.leaves(restored)))
    )
    restored, m = train_chunk(restored)
    out["restored_chunk_env_steps"] = np.asarray(m["env_steps"])
    out["restored_chunk_critic_loss"] = np.asarray(m["critic_loss"])


def exact_update(out: dict) -> None:
    """One update on a batch vs the same batch split over the devices, gradients pmean'd.

    No target smoothing noise: each device would draw its own share's noise from the same key,
    which is not the slice of the whole batch's noise. Everything else is deterministic given
    the (replicated) agent rng, so the data-parallel update is the whole-batch update up to
    float summation order. policy_delay=1 puts the actor update in every step. The comparison
    takes in the Adam moments, which is what catches a gradient off by a constant factor (say
    summed instead of averaged over devices): Adam's step itself is blind to that scale.
    """
    n_dev = jax.device_count()
    obs_dim, act_dim, b = 3, 2, 16 * n_dev
    cfg = AgentConfig(hidden=(16, 16), batch_size=b, buffer_capacity=1000, target_noise=0.0, policy_delay=1)
    state = init_agent(jax.random.PRNGKey(3), obs_dim, act_dim, cfg)
    rng = np.random.default_rng(0)
    batches = [random_transitions(rng, b, obs_dim, act_dim) for _ in range(3)]

    def steps(state, batches, axis_name=None):
        metrics = []
        for batch in batches:
            state, m = update(state, batch, axis_name=axis_name)
            metrics.append(m)
        return state, metrics

    ref_state, ref_metrics = jax.jit(steps)(state, batches)
    for check_vma in (True, False):
        got_state, got_metrics = data_parallel(steps, check_vma)(state, batches)
        out[f"update_vma{check_vma}/max_diff"] = np.array(max_abs_diff((ref_state, ref_metrics), (got_state, got_metrics)))
        out[f"update_vma{check_vma}/spread"] = np.array(shard_spread(got_state))
    moved = [
        float(np.max(np.abs(np.asarray(a) - np.asarray(b))))
        for a, b in zip(jax.tree.leaves((state.critic_params, state.actor_params)),
                        jax.tree.leaves((ref_state.critic_params, ref_state.actor_params)))
    ]
    out["update/param_change"] = np.array(min(moved))  # every leaf really moved: the check has teeth
    out["update/critic_loss"] = np.array([float(m["critic_loss"]) for m in ref_metrics])


def sac_temperature_update(out: dict) -> None:
    """SAC with a learnt temperature, data parallel: every device holds the same share of the batch.

    SAC samples its actions from the agent's (replicated) key, so devices with different shares
    would not reproduce the whole-batch draw; with equal shares each device computes the
    single-device update on that share, and the pmean of equal gradients is that gradient. Adam's
    first moment of log_alpha (in the state compared) catches a gradient summed over devices.
    """
    n_dev, b = jax.device_count(), 16
    cfg = AgentConfig(algo="sac", n_critics=2, auto_alpha=True, hidden=(16, 16), batch_size=b, buffer_capacity=1000, policy_delay=1)
    state = init_agent(jax.random.PRNGKey(4), 3, 2, cfg)
    share = random_transitions(np.random.default_rng(2), b, 3, 2)
    ref_state, _ = jax.jit(update)(state, share)
    tiled = jax.tree.map(lambda x: np.concatenate([x] * n_dev), share)
    for check_vma in (True, False):
        got_state, _ = data_parallel(update, check_vma)(state, tiled)
        out[f"sac_vma{check_vma}/max_diff"] = np.array(max_abs_diff(ref_state, got_state))
    out["sac/log_alpha_change"] = np.array(abs(float(ref_state.log_alpha) - float(state.log_alpha)))


def data_parallel(fn, check_vma: bool):
    """jit(shard_map(fn)): agent state replicated, batch split over all devices, result replicated."""
    mesh = Mesh(np.asarray(jax.devices()), (DEVICE_AXIS,))
    return jax.jit(jax.shard_map(
        lambda s, batch: fn(s, batch, axis_name=DEVICE_AXIS),
        mesh=mesh, in_specs=(P(), P(DEVICE_AXIS)), out_specs=P(), check_vma=check_vma,
    ))


def max_abs_diff(want, got) -> float:
    return max(float(np.max(np.abs(np.asarray(a) - np.asarray(b)))) for a, b in zip(jax.tree.leaves(want), jax.tree.leaves(got)))


def divisibility_errors(out: dict) -> None:
    agent = dict(hidden=(64, 64), batch_size=128, buffer_capacity=20_000)
    cases = {
        "num_envs": TrainConfig(agent=AgentConfig(**agent), num_envs=33),
        "batch_size": TrainConfig(agent=AgentConfig(**{**agent, "batch_size": 129}), num_envs=32),
        "buffer_capacity": TrainConfig(agent=AgentConfig(**{**agent, "buffer_capacity": 20_001}), num_envs=32),
    }
    for name, config in cases.items():
        try:
            make_multi_seed(POINT_MASS, config)
            message = "no error"
        except ValueError as e:
            message = f"ValueError: {e}"
        out[f"error/{name}"] = np.array(message)


def main() -> None:
    out: dict = {"device_count": np.array(jax.device_count())}
    training(out)
    if jax.device_count() > 1:
        exact_update(out)
        sac_temperature_update(out)
        divisibility_errors(out)
    np.savez(sys.argv[1], **out)


if __name__ == "__main__":
    main()
