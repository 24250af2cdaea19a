"""Data-parallel training (`make_multi_seed` on several devices), on CPU devices forced by XLA_FLAGS.

XLA reads --xla_force_host_platform_device_count when JAX initialises, i.e. before any test
could set it, so the runs happen in child processes (tests/multidevice_worker.py): one with
one device and one with two, started together. The tests below judge what they recorded.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.sharding import PartitionSpec as P
from toy_envs import random_transitions

from retd3_jax.agents.off_policy import AgentConfig, init_agent, update

WORKER = Path(__file__).with_name("multidevice_worker.py")
TIMEOUT_S = 900
NUM_ENVS, CAPACITY, STEPS_PER_CHUNK, LEARNING_STARTS = 32, 20_000, 25, 500  # the worker's CONFIG


def _start(n_devices: int, out: Path) -> subprocess.Popen:
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={n_devices}".strip()
    root = str(WORKER.parent.parent)
    path = os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=flags, PYTHONPATH=path)
    return subprocess.Popen(
        [sys.executable, str(WORKER), str(out)],
        env=env, cwd=root, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("multidevice")
    started = {n: (_start(n, tmp / f"{n}.npz"), tmp / f"{n}.npz") for n in (1, 2)}
    results = {}
    for n, (proc, out) in started.items():
        try:
            log, _ = proc.communicate(timeout=TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            log, _ = proc.communicate()
            pytest.fail(f"{n}-device worker timed out after {TIMEOUT_S} s:\n{log[-4000:]}")
        if proc.returncode != 0:
            pytest.fail(f"{n}-device worker exited with {proc.returncode}:\n{log[-6000:]}")
        with np.load(out) as f:
            results[n] = {k: f[k] for k in f.files}
        assert int(results[n]["device_count"]) == n
    return results


def test_one_device_keeps_the_plain_path_and_both_keep_real_branches(runs):
    assert int(runs[1]["n_shard_map"]) == 0
    assert int(runs[2]["n_shard_map"]) == 1
    # "Has learning started?" is still a real cond under shard_map and the seed vmap. (The actor's
    # turn needs none: 2 updates per env step, policy delay 2, so update_many groups them.)
    assert int(runs[1]["n_cond"]) == int(runs[2]["n_cond"]) == 1


def test_state_is_global_with_one_device_shapes_and_the_same_initial_values(runs):
    one, two = runs[1], runs[2]
    assert list(two["shapes"]) == list(one["shapes"])
    assert str(two["buffer_spec"]) == str(two["env_spec"]) == str(P(None, "devices"))
    assert str(two["agent_spec"]) == str(P())
    np.testing.assert_array_equal(two["init/env_obs"], one["init/env_obs"])
    np.testing.assert_array_equal(two["init/actor_leaves"], one["init/actor_leaves"])
    assert two["first_seed_leaf"].shape == one["first_seed_leaf"].shape == (2,)


def test_two_devices_train_and_stay_replicated(runs):
    two = runs[2]
    assert float(two["agent_spread"]) == 0.0  # params, optimiser, rng, counters: bit-identical copies
    for k in ("critic_loss", "actor_loss", "q_mean", "episode_return", "reward_per_step"):
        assert np.all(np.isfinite(two[f"metrics/{k}"])), k
    assert np.all(two["eval_after"] > two["eval_before"] + 4.0), (two["eval_before"], two["eval_after"])
    assert np.all(two["metrics/episode_return"][-1] > two["metrics/episode_return"][0])


def test_two_devices_learn_like_one_at_equal_total_batch(runs):
    one, two = runs[1], runs[2]
    # Counters are global: same env steps, update count and learning start as on one device.
    for k in ("env_steps", "updates", "episodes"):
        assert two[f"metrics/{k}"].shape == one[f"metrics/{k}"].shape == (8, 2)
    np.testing.assert_array_equal(two["metrics/env_steps"], one["metrics/env_steps"])
    np.testing.assert_array_equal(two["metrics/updates"], one["metrics/updates"])
    np.testing.assert_array_equal(two["final_step"], one["final_step"])
    # Not equal (other noise and replay samples), but the same learning.
    ratio = two["metrics/critic_loss"][-4:].mean() / one["metrics/critic_loss"][-4:].mean()
    assert 1 / 3 < ratio < 3, ratio
    assert abs(two["eval_after"].mean() - one["eval_after"].mean()) < 2.5, (one["eval_after"], two["eval_after"])
    late = slice(-4, None)
    assert abs(two["metrics/episode_return"][late].mean() - one["metrics/episode_return"][late].mean()) < 2.0


def test_each_device_buffers_its_own_envs_and_metrics_are_global(runs):
    for n, r in runs.items():
        n_local, cap_local, pos = NUM_ENVS // n, CAPACITY // n, int(r["chunk1/insert_pos"][0])
        filled = STEPS_PER_CHUNK * n_local
        assert pos == int(r["chunk1/size"][0]) == filled  # per device, the same on every device
        blocks = [slice(d * cap_local, d * cap_local + filled) for d in range(n)]
        for d, block in enumerate(blocks):
            # The last step's transitions of device d's envs sit at the end of its own slice.
            last = slice(block.stop - n_local, block.stop)
            np.testing.assert_array_equal(
                r["chunk1/buffer_next_obs"][:, last], r["chunk1/final_obs"][:, d * n_local : (d + 1) * n_local]
            )
        rewards = np.concatenate([r["chunk1/buffer_reward"][:, b] for b in blocks], axis=1)
        np.testing.assert_allclose(r["metrics/reward_per_step"][0], rewards.mean(axis=1), rtol=1e-5, atol=1e-6)
    # Uniform random actions of the first steps: each device draws its own.
    two = runs[2]
    first_steps = (LEARNING_STARTS // NUM_ENVS) * (NUM_ENVS // 2)
    a0 = two["chunk1/buffer_action"][:, :first_steps]
    a1 = two["chunk1/buffer_action"][:, CAPACITY // 2 : CAPACITY // 2 + first_steps]
    assert np.mean(np.isclose(a0, a1)) < 0.01


def test_data_parallel_update_is_the_whole_batch_update(runs):
    two = runs[2]
    assert float(two["update/param_change"]) > 1e-4
    assert np.all(np.isfinite(two["update/critic_loss"]))
    for check_vma in (True, False):
        assert float(two[f"update_vma{check_vma}/max_diff"]) < 1e-5, check_vma
        assert float(two[f"update_vma{check_vma}/spread"]) == 0.0


def test_data_parallel_sac_temperature_step_is_the_single_device_step(runs):
    """The learnt temperature's gradient is averaged over devices, not summed (check_vma casts included)."""
    two = runs[2]
    assert float(two["sac/log_alpha_change"]) > 1e-5
    for check_vma in (True, False):
        assert float(two[f"sac_vma{check_vma}/max_diff"]) < 1e-6, check_vma


def test_sizes_that_do_not_divide_by_the_devices_are_refused(runs):
    for name in ("num_envs", "batch_size", "buffer_capacity"):
        message = str(runs[2][f"error/{name}"])
        assert message.startswith(f"ValueError: {name} ") and "2 devices" in message, message


def test_sharded_state_checkpoints_and_resumes(runs):
    two = runs[2]
    assert float(two["restore_max_diff"]) == 0.0
    assert bool(two["restore_same_shardings"])
    np.testing.assert_array_equal(two["restored_chunk_env_steps"], two["metrics/env_steps"][-1] + NUM_ENVS * STEPS_PER_CHUNK)
    assert np.all(np.isfinite(two["restored_chunk_critic_loss"]))


def test_update_with_axis_name_under_vmap_matches_the_whole_batch():
    """The pmean maths without devices: vmap with an axis name stands in for them."""
    obs_dim, act_dim, b = 3, 2, 32
    cfg = AgentConfig(hidden=(16, 16), batch_size=b, buffer_capacity=1000, target_noise=0.0, policy_delay=1)
    state = init_agent(jax.random.PRNGKey(5), obs_dim, act_dim, cfg)
    batch = random_transitions(np.random.default_rng(1), b, obs_dim, act_dim)
    want_state, want = jax.jit(update)(state, batch)
    shares = jax.tree.map(lambda x: x.reshape(4, b // 4, *x.shape[1:]), batch)
    split = jax.jit(jax.vmap(lambda s, x: update(s, x, axis_name="shares"), in_axes=(None, 0), axis_name="shares"))
    got_state, got = split(state, shares)
    for w, g in zip(jax.tree.leaves((want_state, want)), jax.tree.leaves((got_state, got))):
        g = np.asarray(g)
        for i in range(4):  # every share ends with the same, whole-batch, result
            np.testing.assert_allclose(g[i], w, rtol=1e-5, atol=1e-6)
    assert float(want["actor_updated"]) == 1.0
    moved = jnp.abs(want_state.actor_params["params"]["mlp"]["out"]["bias"] - state.actor_params["params"]["mlp"]["out"]["bias"])
    assert float(moved.max()) > 0


def test_train_py_runs_data_parallel_on_two_devices(tmp_path):
    """The whole command on two devices: the runner compiles the chunk and the evaluation for the
    sharded state's layouts (lowered from shapes alone, they were built for one device and refused
    the sharded arrays)."""
    root = WORKER.parent.parent
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2".strip()
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=flags)
    cmd = [sys.executable, str(root / "train.py"), "--num-envs", "8", "--batch-size", "16", "--buffer-size", "4096",
           "--total-steps", "512", "--eval-every", "512", "--eval-episodes", "1", "--hidden", "16", "16",
           "--env-config", '{"episode_length": 50}', "--no-progress", "--compile-cache", "none",
           "--logdir", str(tmp_path), "--run-name", "r"]
    proc = subprocess.run(cmd, env=env, cwd=root, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["env_steps"] >= 512 and np.isfinite(summary["eval_return"])
    assert (tmp_path / "r" / "policy.npz").exists()
