import jax
import jax.numpy as jnp
import numpy as np
import pytest

from retd3_jax.agents import replay
from retd3_jax.agents.replay import Transition


def _batch(ids, obs_dim=3, act_dim=2):
    """Transitions whose every field encodes the id, so slots can be traced back."""
    ids = np.asarray(ids, np.float32)
    return Transition(
        obs=np.repeat(ids[..., None], obs_dim, axis=-1),
        action=np.repeat(-ids[..., None], act_dim, axis=-1),
        reward=ids,
        next_obs=np.repeat(ids[..., None] + 0.5, obs_dim, axis=-1),
        terminated=ids % 2,
    )


def test_init_is_empty_and_validates():
    buf = replay.init(10, 3, 2)
    assert buf.capacity == 10
    assert buf.obs.shape == (10, 3) and buf.action.shape == (10, 2) and buf.reward.shape == (10,)
    assert int(buf.size) == 0 and int(buf.insert_pos) == 0
    assert buf.size.dtype == jnp.int32 and buf.insert_pos.dtype == jnp.int32
    for bad in [(0, 3, 2), (10, 0, 2), (10, 3, -1)]:
        with pytest.raises(ValueError):
            replay.init(*bad)


def test_insert_wraps_when_batch_does_not_divide_capacity():
    insert = jax.jit(replay.insert)
    buf = replay.init(10, 3, 2)
    buf = insert(buf, _batch([0, 1, 2, 3]))
    buf = insert(buf, _batch([4, 5, 6, 7]))
    assert int(buf.size) == 8 and int(buf.insert_pos) == 8
    buf = insert(buf, _batch([8, 9, 10, 11]))  # 10 and 11 overwrite slots 0 and 1
    assert int(buf.size) == 10 and int(buf.insert_pos) == 2
    np.testing.assert_array_equal(buf.reward, [10, 11, 2, 3, 4, 5, 6, 7, 8, 9])
    np.testing.assert_array_equal(buf.obs[:, 0], buf.reward)
    np.testing.assert_array_equal(buf.action[:, 1], -buf.reward)
    np.testing.assert_array_equal(buf.next_obs[:, 2], buf.reward + 0.5)
    np.testing.assert_array_equal(buf.terminated, np.asarray(buf.reward) % 2)


def test_insert_many_times_keeps_newest_and_saturates():
    capacity, b = 7, 3
    buf = replay.init(capacity, 3, 2)
    insert = jax.jit(replay.insert)
    n_batches = 10
    for i in range(n_batches):
        buf = insert(buf, _batch(np.arange(i * b, (i + 1) * b)))
        assert int(buf.size) == min((i + 1) * b, capacity)
    total = n_batches * b
    assert int(buf.insert_pos) == total % capacity
    # Exactly the newest `capacity` ids survive, each at slot id % capacity.
    newest = np.arange(total - capacity, total)
    assert sorted(np.asarray(buf.reward).astype(int)) == list(newest)
    for i in newest:
        assert int(buf.reward[i % capacity]) == i


def test_insert_rejects_oversized_or_misshaped_batch():
    buf = replay.init(4, 3, 2)
    with pytest.raises(ValueError):
        replay.insert(buf, _batch(np.arange(5)))
    with pytest.raises(ValueError):
        replay.insert(buf, _batch(np.arange(2), obs_dim=4))


def test_sample_only_from_filled_part_and_uniform():
    buf = jax.jit(replay.insert)(replay.init(5000, 3, 2), _batch(np.arange(1, 11)))  # ids 1..10 in slots 0..9
    s = jax.device_get(jax.jit(replay.sample, static_argnums=2)(buf, jax.random.PRNGKey(0), 5000))
    ids = np.asarray(s.reward).astype(int)
    assert set(ids) == set(range(1, 11))  # never an empty (zero) slot
    counts = np.bincount(ids, minlength=11)[1:]
    assert counts.min() > 400 and counts.max() < 600  # 500 expected each
    # Fields of one sample stay aligned.
    np.testing.assert_array_equal(s.obs[:, 0], s.reward)
    np.testing.assert_array_equal(s.next_obs[:, 1], s.reward + 0.5)
    np.testing.assert_array_equal(s.terminated, ids % 2)


def test_sample_validates_batch_size():
    buf = replay.init(8, 3, 2)
    with pytest.raises(ValueError):
        replay.sample(buf, jax.random.PRNGKey(0), 9)
    with pytest.raises(ValueError):
        replay.sample(buf, jax.random.PRNGKey(0), 0)


def test_buffer_is_a_pytree_that_vmaps():
    @jax.jit
    def run(batches):
        bufs = jax.vmap(lambda _: replay.init(6, 3, 2))(jnp.arange(2))
        return jax.vmap(replay.insert)(bufs, batches)

    bufs = run(_batch([[1, 2, 3, 4], [5, 6, 7, 8]]))
    np.testing.assert_array_equal(bufs.size, [4, 4])
    np.testing.assert_array_equal(bufs.reward[:, :4], [[1, 2, 3, 4], [5, 6, 7, 8]])
