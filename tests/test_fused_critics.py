"""The fused critic kernels (Pallas, interpreted on the CPU) against XLA's autodiff of CriticEnsemble."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_envs import random_transitions

from retd3_jax import runner
from retd3_jax.agents import fused_critics, off_policy
from retd3_jax.agents.networks import CriticEnsemble

OBS, ACT, HIDDEN, ROWS = 5, 3, 64, 32  # 8 inputs, padded to 16; one 64-column tile per hidden layer


def _q(params, obs, act):
    return fused_critics.ensemble_q(params, obs, act, block_rows=16, num_warps=4)


@pytest.fixture(scope="module")
def problem():
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    obs = jax.random.normal(keys[0], (ROWS, OBS))
    act = jax.random.uniform(keys[1], (ROWS, ACT), minval=-1.0, maxval=1.0)
    y = jax.random.normal(keys[2], (ROWS,))
    net = CriticEnsemble(n=3, hidden=(HIDDEN, HIDDEN))
    params = net.init(keys[3], obs, act)
    # Biases start at zero; give them values so that a gradient dropped on its way would show.
    params = jax.tree.map(lambda p: p + 0.1 * jax.random.normal(keys[3], p.shape), params)
    return net, params, obs, act, y


def _close(got, expected):
    for g, e in zip(jax.tree.leaves(got), jax.tree.leaves(expected), strict=True):
        np.testing.assert_allclose(g, e, rtol=1e-5, atol=1e-6)


def test_q_matches_the_flax_ensemble_over_two_row_blocks(problem):
    net, params, obs, act, _ = problem
    q = _q(params, obs, act)
    assert q.shape == (3, ROWS)
    _close(q, net.apply(params, obs, act))


def test_critic_loss_gradient_matches_autodiff_for_every_weight(problem):
    net, params, obs, act, y = problem

    def loss(q_fn):
        return lambda p: jnp.sum(jnp.mean((q_fn(p, obs, act) - y) ** 2, axis=-1))

    got, expected = jax.grad(loss(_q))(params), jax.grad(loss(net.apply))(params)
    assert jax.tree.structure(got) == jax.tree.structure(expected)
    assert all(float(jnp.max(jnp.abs(e))) > 0 for e in jax.tree.leaves(expected))
    _close(got, expected)


def test_gradients_with_respect_to_obs_and_action_match_autodiff(problem):
    net, params, obs, act, _ = problem
    got = jax.grad(lambda o, a: jnp.mean(_q(params, o, a) ** 2), argnums=(0, 1))(obs, act)
    expected = jax.grad(lambda o, a: jnp.mean(net.apply(params, o, a) ** 2), argnums=(0, 1))(obs, act)
    _close(got, expected)


def test_backward_computes_only_the_gradients_asked_for(problem):
    """The actor's loss differentiates the action only: no weight-gradient shares are written."""
    _, params, obs, act, _ = problem

    def pallas_calls(jaxpr):
        for eqn in jaxpr.eqns:
            if eqn.primitive.name == "pallas_call":
                yield eqn
            for value in eqn.params.values():
                for sub in value if isinstance(value, (tuple, list)) else [value]:
                    inner = getattr(sub, "jaxpr", sub)
                    if hasattr(inner, "eqns"):
                        yield from pallas_calls(inner)

    def backward_outputs(fn, *args):
        calls = list(pallas_calls(jax.make_jaxpr(fn)(*args).jaxpr))
        return {str(e.params["name"]): len(e.outvars) for e in calls}

    actor_side = backward_outputs(jax.grad(lambda a: jnp.mean(_q(params, obs, a))), act)
    critic_side = backward_outputs(jax.grad(lambda p: jnp.mean(_q(p, obs, act))), params)
    assert actor_side["critic_ensemble_backward"] == 1  # the input's gradient alone
    assert critic_side["critic_ensemble_backward"] == 6  # the six weights', no input's


@pytest.mark.parametrize("algo, n", [("retd3", 4), ("sac", 2)])
def test_updates_with_fused_critics_equal_the_flax_ones(algo, n, monkeypatch):
    """Two critic updates and one actor update (RE-TD3's delay 2; SAC's actor every update)."""
    monkeypatch.setattr(fused_critics, "BLOCK_ROWS", 16)
    base = dict(algo=algo, n_critics=n, hidden=(HIDDEN, HIDDEN), batch_size=ROWS, buffer_capacity=1000)
    states = [off_policy.init_agent(jax.random.PRNGKey(0), OBS, ACT, off_policy.AgentConfig(**base, fused_critics=f))
              for f in (False, True)]
    rng = np.random.default_rng(1)
    batches = jax.tree.map(lambda *x: np.stack(x), *[random_transitions(rng, ROWS, OBS, ACT) for _ in range(2)])
    (plain, plain_metrics), (fused, fused_metrics) = [jax.jit(off_policy.update_many)(s, batches) for s in states]
    _close(fused.critic_params, plain.critic_params)
    _close(fused.actor_params, plain.actor_params)
    _close(fused_metrics, plain_metrics)


@pytest.mark.parametrize("kwargs, message", [
    (dict(hidden=(64,)), "two hidden layers"),
    (dict(hidden=(64, 128)), "two hidden layers of one width"),
    (dict(hidden=(96, 96)), "power of two"),
    (dict(batch_size=100), "multiple of"),
])
def test_agent_config_refuses_what_the_kernels_cannot_run(kwargs, message):
    with pytest.raises(ValueError, match=message):
        off_policy.AgentConfig(**{"hidden": (64, 64), "batch_size": 256, **kwargs}, fused_critics=True)


def test_run_config_refuses_fused_critics_for_ppo_and_odd_batches():
    with pytest.raises(ValueError, match="--fused-critics is for the off-policy"):
        runner.resolve_config(dict(algo="ppo", fused_critics=True))
    with pytest.raises(ValueError, match="--fused-critics: .*multiple of"):
        runner.resolve_config(dict(fused_critics=True, batch_size=200))
    assert runner.train_config(runner.resolve_config(dict(fused_critics=True))).agent.fused_critics
