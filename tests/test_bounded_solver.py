"""The env's MJX step with the solver's while loop unrolled into guarded iterations
(retd3_jax/envs/bounded_solver.py): the same results as the loop, and no loop left; where the env uses it."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from jax import lax
from mujoco import mjx
from toy_envs import count_primitive

from retd3_jax import robot
from retd3_jax.envs.bounded_solver import fixed_trip_step, with_bounded_loop


def _double_until(x, limit):
    """Doubles x until it passes limit: a loop whose trip count depends on the data."""
    return lax.while_loop(lambda c: c[0] < limit, lambda c: (c[0] * 2.0, c[1] + 1), (x, 0))


def test_bounded_loop_matches_the_while_loop_under_vmap_with_per_env_trip_counts():
    starts = jnp.array([1.0, 3.0, 9.0, 20.0, 0.7])  # 5, 3, 2, 1 and 5 doublings to pass 17
    looped = jax.vmap(_double_until, in_axes=(0, None))(starts, 17.0)
    bounded_fn = with_bounded_loop(_double_until, bound=5)
    bounded = jax.jit(jax.vmap(bounded_fn, in_axes=(0, None)))(starts, 17.0)
    np.testing.assert_array_equal(bounded[0], looped[0])
    np.testing.assert_array_equal(bounded[1], looped[1])
    np.testing.assert_array_equal(looped[1], [5, 3, 1, 0, 5])
    assert count_primitive(jax.make_jaxpr(jax.vmap(bounded_fn, in_axes=(0, None)))(starts, 17.0).jaxpr, "while") == 0


def test_a_bound_below_the_trip_count_cuts_the_loop_short():
    # The caller vouches for the bound; this is what a wrong one does.
    x, trips = with_bounded_loop(_double_until, bound=2)(1.0, 17.0)
    assert (float(x), int(trips)) == (4.0, 2)


def test_more_than_one_loop_or_a_nested_loop_is_refused():
    def two_loops(x):
        return _double_until(_double_until(x, 5.0)[0], 50.0)

    def nested(x):
        return jax.jit(_double_until)(x, 5.0)

    for fn in (two_loops, nested):
        with pytest.raises(NotImplementedError, match="while loops"):
            with_bounded_loop(fn, bound=8)(1.0)


def _random_states(mx: mjx.Model, m: mujoco.MjModel, n: int) -> mjx.Data:
    home = jnp.asarray(m.key("home").qpos)

    def one(key):
        k_joints, k_vel = jax.random.split(key)
        qpos = home.at[7:].add(jax.random.uniform(k_joints, (12,), minval=-0.2, maxval=0.2)).at[2].add(-0.02)
        return mjx.make_data(mx).replace(qpos=qpos, qvel=0.3 * jax.random.normal(k_vel, (m.nv,)), ctrl=home[7:])

    return jax.vmap(one)(jax.random.split(jax.random.PRNGKey(0), n))


def _model(iterations: int | None = None) -> tuple[mujoco.MjModel, mjx.Model]:
    """The shipped model, or with another solver iteration count."""
    m = mujoco.MjModel.from_xml_path(str(robot.SCENE_XML))
    if iterations is not None:
        m.opt.iterations = iterations
    return m, mjx.put_model(m, impl="jax")


def test_fixed_trip_step_is_mjx_step():
    m, mx = _model()
    assert m.opt.iterations > 1  # a loop of more than one iteration to bound
    data = _random_states(mx, m, 16)  # falling onto the floor from a random pose: contacts from the first steps
    reference_step = jax.jit(jax.vmap(lambda d: mjx.step(mx, d)))
    bounded_step = jax.jit(jax.vmap(fixed_trip_step(mx)))

    assert count_primitive(jax.make_jaxpr(jax.vmap(lambda d: mjx.step(mx, d)))(data).jaxpr, "while") == 1
    assert count_primitive(jax.make_jaxpr(jax.vmap(fixed_trip_step(mx)))(data).jaxpr, "while") == 0

    one_ref, one_bounded = reference_step(data), bounded_step(data)
    ref, bounded = data, data
    for _ in range(20):
        ref, bounded = reference_step(ref), bounded_step(bounded)
    assert np.abs(np.asarray(one_ref.qfrc_constraint)).max() > 1.0  # the solver had contacts to solve
    for name in ("qacc", "qfrc_constraint"):  # one step: float rounding only
        scale = np.abs(np.asarray(getattr(one_ref, name))).max()
        np.testing.assert_allclose(getattr(one_bounded, name), getattr(one_ref, name), rtol=0, atol=1e-5 * scale)
    for name in ("qpos", "qvel"):  # 20 steps of contact dynamics let that rounding grow a little
        np.testing.assert_allclose(getattr(bounded, name), getattr(ref, name), rtol=0, atol=1e-3)


def test_fixed_trip_step_passes_a_loopless_solver_through():
    # With 1 iteration MJX runs the solver's body once, without a loop: nothing to bound, and the
    # traced program must be mjx.step's own, equation for equation.
    m, mx = _model(1)
    data = mjx.make_data(mx)
    reference = jax.make_jaxpr(lambda d: mjx.step(mx, d))(data).jaxpr
    bounded = jax.make_jaxpr(fixed_trip_step(mx))(data).jaxpr
    assert count_primitive(reference, "while") == 0
    assert [e.primitive for e in bounded.eqns] == [e.primitive for e in reference.eqns]


def test_the_env_runs_the_fixed_loop_where_it_is_faster_and_mjx_early_exit_elsewhere():
    from ml_collections import config_dict

    from retd3_jax import envs
    from retd3_jax.envs.laikago import solver_loop

    def loop_of(overrides):
        return solver_loop(config_dict.ConfigDict(envs.resolved_config(**overrides)["solver"]))

    assert loop_of({}) == "early_exit"  # the default model's 4 iterations
    assert loop_of(envs.NAMED_CONFIGS["newton2_soft"]) == "fixed"  # 2 iterations
    assert loop_of({"solver": {"iterations": robot.FIXED_LOOP_MAX_ITERATIONS + 1}}) == "early_exit"
    assert loop_of({"solver": {"loop": "fixed"}}) == "fixed"
    assert loop_of({"solver": {"iterations": 2, "loop": "early_exit"}}) == "early_exit"
    # The env steps the loop it names: MJX's while loops are in its step, the fixed loop leaves none.
    for overrides, loop in (({}, "early_exit"), (envs.NAMED_CONFIGS["newton2_soft"], "fixed")):
        env = envs.make("LaikagoWalk", **overrides)
        assert env.solver_loop == loop
        state = env.reset(jax.random.PRNGKey(0))
        loops = count_primitive(jax.make_jaxpr(env.step)(state, jnp.zeros(env.action_size)).jaxpr, "while")
        assert (loops > 0) == (loop == "early_exit"), overrides
    with pytest.raises(ValueError, match=re.escape("'solver.loop' must be one of ['auto', 'fixed', 'early_exit'], got 'unrolled'")):
        envs.resolved_config(solver={"loop": "unrolled"})
