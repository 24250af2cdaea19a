import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_envs import TOY_EPISODE_LENGTH as EPISODE_LENGTH
from toy_envs import TOY_NUM_CHUNKS as NUM_CHUNKS
from toy_envs import TOY_NUM_EVAL as NUM_EVAL
from toy_envs import count_primitive, primitive_eqns, toy_point_mass, toy_train_config

from retd3_jax.agents import normalizer, replay
from retd3_jax.agents.fused import update_many, update_many_sampling
from retd3_jax.agents.off_policy import explore
from retd3_jax.evaluation import evaluate, make_evaluate, make_multi_seed_evaluate
from retd3_jax.training import (
    CONCURRENT_GRAPHS,
    make_multi_seed,
    make_pure_train_fns,
    make_train_fns,
    over_seeds,
)

# Compiling init / train_chunk / evaluate dominates CPU time, so every test below shares one
# training run (and one compilation of each function) wherever it can.
BASE_ENV, POINT_MASS = toy_point_mass()
CONFIG = toy_train_config()
SNAPSHOT_CHUNK = 2  # the multi-seed test compares against the single-seed run after this many chunks


@pytest.fixture(scope="module")
def run():
    init, train_chunk = make_train_fns(POINT_MASS, CONFIG)
    ts = init(jax.random.PRNGKey(0))
    initial_agent = jax.device_get(ts.agent)
    history, snapshot = [], None
    for i in range(NUM_CHUNKS):
        ts, m = train_chunk(ts)  # ts is donated: only the returned state is valid
        history.append(jax.device_get(m))
        if i + 1 == SNAPSHOT_CHUNK:
            snapshot = jax.device_get((ts.agent.actor_params, ts.agent.critic_params, ts.env_steps))
    return dict(ts=ts, history=history, initial_agent=initial_agent, snapshot=snapshot)


def by_env(buf, n_steps):
    """Buffer fields as (num_envs, steps): the batched env inserts slot = step * num_envs + env."""
    def split(x):
        return np.swapaxes(np.asarray(x)[: n_steps * CONFIG.num_envs].reshape(n_steps, CONFIG.num_envs, -1), 0, 1)

    return {k: split(getattr(buf, k)) for k in ("obs", "action", "reward", "next_obs", "terminated")}


def test_training_improves_return_on_point_mass(run):
    key = jax.random.PRNGKey(123)  # start/goal pairs of the evaluation's own key
    before = evaluate(BASE_ENV, run["initial_agent"].actor_params, key, NUM_EVAL, EPISODE_LENGTH)
    after = evaluate(POINT_MASS, run["ts"].agent.actor_params, key, NUM_EVAL, EPISODE_LENGTH)
    # Untrained it drifts and rarely reaches the goal (return ~ 0); reaching it is worth ~ distance / 0.1 + 1.
    assert float(after.returns.mean()) > float(before.returns.mean()) + 4.0, (before.returns, after.returns)
    assert float(after.metrics["success"].max(axis=1).mean()) > 0.6
    history = run["history"]
    assert history[-1]["episode_return"] > history[0]["episode_return"]
    assert np.isfinite(history[-1]["critic_loss"]) and np.isfinite(history[-1]["actor_loss"])


def test_init_agent(run):
    agent = run["initial_agent"]
    kernels = agent.critic_params["params"]["members"]["mlp"]["hidden_0"]["kernel"]
    assert kernels.shape == (CONFIG.agent.n_critics, 4 + 2, 64)
    for i in range(1, CONFIG.agent.n_critics):  # each member from its own rng split
        assert not np.allclose(kernels[0], kernels[i])
    pairs = [(agent.actor_params, agent.target_actor_params), (agent.critic_params, agent.target_critic_params)]
    for online, target in pairs:
        for a, b in zip(jax.tree.leaves(online), jax.tree.leaves(target)):
            np.testing.assert_array_equal(a, b)  # targets start as copies
    assert int(agent.step) == 0
    assert all(np.all(x == 0) for x in jax.tree.leaves(agent.critic_opt_state))


def test_learning_schedule(run):
    history = run["history"]
    per_chunk = CONFIG.num_envs * CONFIG.steps_per_chunk
    assert [int(m["env_steps"]) for m in history] == [per_chunk * (i + 1) for i in range(NUM_CHUNKS)]
    # Uniform random actions and no updates until learning_starts transitions are stored:
    # 500 / 32 envs -> updates from the 16th batched step on.
    first_learning_step = -(-CONFIG.learning_starts // CONFIG.num_envs)
    assert int(history[0]["updates"]) == (CONFIG.steps_per_chunk - first_learning_step + 1) * CONFIG.updates_per_step
    assert all(int(m["updates"]) == CONFIG.steps_per_chunk * CONFIG.updates_per_step for m in history[1:])
    buf = by_env(run["ts"].buffer, NUM_CHUNKS * CONFIG.steps_per_chunk)
    random_phase = buf["action"][:, : first_learning_step - 1]
    assert np.abs(random_phase).max() > 0.95 and abs(random_phase.mean()) < 0.1  # ~ U(-1, 1)
    assert int(run["ts"].buffer.size) == NUM_CHUNKS * per_chunk


def test_buffer_holds_true_transitions_across_resets(run):
    """next_obs is the observation the step produced (info['final_obs']), also where the env auto-reset."""
    steps = NUM_CHUNKS * CONFIG.steps_per_chunk
    b = by_env(run["ts"].buffer, steps)
    obs, act, next_obs, term = b["obs"], b["action"], b["next_obs"], b["terminated"][..., 0]
    np.testing.assert_allclose(next_obs[..., :2], obs[..., :2] + 0.1 * act, atol=1e-5)  # PointMass dynamics
    np.testing.assert_allclose(obs[..., :2] + obs[..., 2:], next_obs[..., :2] + next_obs[..., 2:], atol=1e-5)
    # Terminated exactly where the goal was reached or the box was left; truncation does not count.
    ended_by_env = (np.linalg.norm(next_obs[..., 2:], axis=-1) < 0.1) | (np.abs(next_obs[..., :2]) > 1.2).any(-1)
    np.testing.assert_array_equal(term, ended_by_env.astype(np.float32))
    assert 0 < term.sum() < term.size


def test_the_action_ramp_scales_what_the_env_sees_and_not_what_the_buffer_stores(run):
    # 2 chunks of 25 batched steps of 32 envs against a ramp of 3200 env steps from 0.2: the
    # authority grows by 0.8 * 32 / 3200 per step, from 0.2 to 0.6 at the end of the second chunk.
    config = dataclasses.replace(CONFIG, action_ramp_steps=3200, action_ramp_start=0.2)
    init, train_chunk = make_train_fns(POINT_MASS, config)
    ts = init(jax.random.PRNGKey(0))
    authorities = []
    for _ in range(2):
        ts, m = train_chunk(ts)
        authorities.append(float(m["action_authority"]))
    np.testing.assert_allclose(authorities, [0.2 + 0.8 * 800 / 3200, 0.2 + 0.8 * 1600 / 3200], rtol=1e-6)
    steps = 2 * config.steps_per_chunk
    b = by_env(ts.buffer, steps)
    authority = 0.2 + 0.8 * np.arange(steps) * config.num_envs / 3200  # before each step
    moved = b["next_obs"][..., :2] - b["obs"][..., :2]  # next_obs is the step's own, also where an episode ended
    np.testing.assert_allclose(moved, 0.1 * authority[None, :, None] * np.clip(b["action"], -1, 1), atol=1e-5)
    assert np.abs(b["action"]).max() > 0.6  # the buffer holds the policy's action, beyond any authority used
    # Off by default: no authority column, the env sees the policy's action as it is.
    assert "action_authority" not in run["history"][0]


def test_episode_stats_are_exact(run):
    """Rebuild every episode from the buffer and recompute each chunk's episode metrics."""
    steps = NUM_CHUNKS * CONFIG.steps_per_chunk
    b = by_env(run["ts"].buffer, steps)
    returns = [[] for _ in range(NUM_CHUNKS)]
    lengths = [[] for _ in range(NUM_CHUNKS)]
    truncated = restarts = 0
    for e in range(CONFIG.num_envs):
        ret, length = 0.0, 0
        for t in range(steps):
            ret, length = ret + float(b["reward"][e, t, 0]), length + 1
            ended = bool(b["terminated"][e, t, 0]) or length == EPISODE_LENGTH
            if t + 1 < steps and not ended:
                np.testing.assert_allclose(b["obs"][e, t + 1], b["next_obs"][e, t], atol=1e-6)
            elif t + 1 < steps:  # auto-reset: a freshly drawn start (pos and goal in [-0.8, 0.8]^2)
                start = b["obs"][e, t + 1]
                pos, goal = start[:2], start[:2] + start[2:]
                assert np.all(np.abs(pos) <= 0.8 + 1e-6) and np.all(np.abs(goal) <= 0.8 + 1e-6)
                assert not np.allclose(start, b["obs"][e, 0]), "an episode restarted from the env's first start"
                restarts += 1
            if ended:
                truncated += not b["terminated"][e, t, 0]
                returns[t // CONFIG.steps_per_chunk].append(ret)
                lengths[t // CONFIG.steps_per_chunk].append(length)
                ret, length = 0.0, 0
    assert truncated > 0 and restarts > CONFIG.num_envs  # time limits and terminations, several per env
    for c, m in enumerate(run["history"]):
        assert int(m["episodes"]) == len(returns[c])
        np.testing.assert_allclose(m["episode_return"], np.mean(returns[c]), rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(m["episode_length"], np.mean(lengths[c]), rtol=1e-6)
        chunk_rewards = b["reward"][:, c * CONFIG.steps_per_chunk : (c + 1) * CONFIG.steps_per_chunk]
        np.testing.assert_allclose(m["reward_per_step"], chunk_rewards.mean(), rtol=1e-4, atol=1e-6)
        assert 0.0 <= m["episode_sum/success"] <= 1.0 and np.isfinite(m["step/distance"])


def test_learning_pauses_until_the_buffer_refills_after_a_resume_without_it(run):
    """A checkpoint saved without --save-buffer restores all but the buffer: no update may sample the
    empty buffer, and learning restarts in the iteration where it holds learn_from transitions again."""
    init, train_chunk = make_train_fns(POINT_MASS, CONFIG)
    trained = jax.tree.map(jnp.copy, run["ts"])  # train_chunk donates its input; the fixture's stays valid
    ts = trained.replace(buffer=init(jax.random.PRNGKey(1)).buffer)
    updates_before = int(ts.agent.step)
    ts, _ = train_chunk(ts)
    learn_from = max(CONFIG.learning_starts, CONFIG.agent.batch_size)
    idle = -(-learn_from // CONFIG.num_envs) - 1  # iterations whose buffer is still short of learn_from
    assert 0 < idle < CONFIG.steps_per_chunk
    assert int(ts.agent.step) - updates_before == (CONFIG.steps_per_chunk - idle) * CONFIG.updates_per_step
    assert int(ts.buffer.size) == CONFIG.steps_per_chunk * CONFIG.num_envs


def test_overlapped_learning_trains_from_the_buffer_as_it_was_before_the_step(run):
    """overlap_learning: a step's updates sample the buffer before the step's transitions go in (so
    that nothing orders them after the env step, and a GPU's concurrent graphs run the two at once),
    learning starts one step later, and it still learns."""
    config = dataclasses.replace(CONFIG, overlap_learning=True)
    init, train_chunk = make_train_fns(POINT_MASS, config)
    ts = init(jax.random.PRNGKey(0))
    # Learning is gated by a cond, so nothing is computed before it starts, and it stays a cond
    # under make_multi_seed's vmap (the counters are unbatched), which would otherwise run both branches.
    init_seeds, chunk_seeds = make_multi_seed(POINT_MASS, config)
    for chunk, state in ((train_chunk, ts), (chunk_seeds, init_seeds(jnp.stack([jax.random.PRNGKey(0)] * 2)))):
        conds = primitive_eqns(jax.make_jaxpr(chunk)(state).jaxpr, "cond")
        learners = [c for c in conds if any(primitive_eqns(b.jaxpr, "scan") for b in c.params["branches"])]
        assert len(learners) == 1
    compiled = train_chunk.lower(ts).compile(CONCURRENT_GRAPHS)  # XLA checks the option's name and value
    history = []
    for _ in range(NUM_CHUNKS):
        ts, m = compiled(ts)
        history.append(jax.device_get(m))
    plain = run["history"]
    assert int(history[0]["updates"]) == int(plain[0]["updates"]) - CONFIG.updates_per_step
    assert [int(m["updates"]) for m in history[1:]] == [int(m["updates"]) for m in plain[1:]]
    key = jax.random.PRNGKey(123)
    before = evaluate(BASE_ENV, run["initial_agent"].actor_params, key, NUM_EVAL, EPISODE_LENGTH)
    after = evaluate(POINT_MASS, ts.agent.actor_params, key, NUM_EVAL, EPISODE_LENGTH)
    assert float(after.returns.mean()) > float(before.returns.mean()) + 4.0, (before.returns, after.returns)

    # One step from the plain run's trained state, against the same updates done by hand.
    one_step = jax.jit(make_pure_train_fns(POINT_MASS, dataclasses.replace(config, steps_per_chunk=1))[1])
    start = jax.tree.map(jnp.copy, run["ts"])
    stepped, _ = one_step(jax.tree.map(jnp.copy, start))
    learn_key = jax.random.split(start.rng, 4)[3]  # the iteration's split: rng, noise, uniform, learn

    def updated_from(buffer):
        def sample(k):
            return replay.sample(buffer, k, CONFIG.agent.batch_size)

        return update_many_sampling(start.agent, sample, CONFIG.updates_per_step, learn_key)[0].critic_params

    assert int(stepped.buffer.size) == int(start.buffer.size) + CONFIG.num_envs
    got = jax.tree.leaves(stepped.agent.critic_params)
    for g, want in zip(got, jax.tree.leaves(updated_from(start.buffer))):
        np.testing.assert_allclose(g, want, rtol=1e-5, atol=1e-6)
    after_insert = jax.tree.leaves(updated_from(stepped.buffer))  # what the plain loop would learn from
    assert max(float(np.max(np.abs(g - w))) for g, w in zip(got, after_insert)) > 1e-4


def test_multi_seed_vmapped_run_matches_single_seed(run):
    init, train_chunk = make_multi_seed(POINT_MASS, CONFIG)
    ts = init(jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)]))
    assert ts.buffer.obs.shape == (2, CONFIG.agent.buffer_capacity, 4)
    for _ in range(SNAPSHOT_CHUNK):
        ts, m = train_chunk(ts)
    assert m["critic_loss"].shape == (2,) and np.all(np.isfinite(m["critic_loss"]))
    actor, critic, env_steps = run["snapshot"]
    np.testing.assert_array_equal(ts.env_steps, [env_steps, env_steps])  # counters keep their seed axis
    assert ts.agent.step.shape == (2,) and ts.agent.step[0] == ts.agent.step[1] > 0
    params = (ts.agent.actor_params, ts.agent.critic_params)
    same_seed = jax.tree.leaves(jax.tree.map(lambda x: x[0], params))
    other_seed = jax.tree.leaves(jax.tree.map(lambda x: x[1], params))
    for got, want in zip(same_seed, jax.tree.leaves((actor, critic))):
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
    assert max(float(np.max(np.abs(a - b))) for a, b in zip(same_seed, other_seed)) > 1e-2



@pytest.mark.parametrize("updates_per_step, conds", [(2, 1), (1, 2)])
def test_multi_seed_keeps_real_branches(updates_per_step, conds):
    """vmap turns a cond with a per-seed predicate into 'compute both, select': the shared counters avoid it.

    Conds: 'has learning started?', and 'is the actor update due?' unless the updates per env
    step are a multiple of the policy delay (2), when update_many needs no cond for it.
    """
    config = dataclasses.replace(CONFIG, updates_per_step=updates_per_step)
    init, train_chunk = make_pure_train_fns(POINT_MASS, config)
    keys = jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)])
    single = count_primitive(jax.make_jaxpr(train_chunk)(jax.eval_shape(init, keys[0])).jaxpr, "cond")
    multi_init, multi_chunk = make_multi_seed(POINT_MASS, config)
    multi = count_primitive(jax.make_jaxpr(multi_chunk)(jax.eval_shape(multi_init, keys)).jaxpr, "cond")
    assert single == multi == conds


def test_one_seed_runs_unvmapped_and_matches_the_single_seed_run(run):
    """over_seeds squeezes one seed instead of vmapping it (half the tracing of the env step):
    the state and metrics keep their seed axis of 1, and the run is the plain one."""
    init, train_chunk = make_multi_seed(POINT_MASS, CONFIG)
    keys = jax.random.PRNGKey(0)[None]
    jaxpr = jax.make_jaxpr(train_chunk)(jax.eval_shape(init, keys)).jaxpr
    assert count_primitive(jaxpr, "cond") == 1
    ts = init(keys)
    assert ts.buffer.obs.shape == (1, CONFIG.agent.buffer_capacity, 4) and ts.env_steps.shape == (1,)
    for _ in range(SNAPSHOT_CHUNK):
        ts, m = train_chunk(ts)
    assert m["critic_loss"].shape == (1,)
    actor, critic, env_steps = run["snapshot"]
    assert int(ts.env_steps[0]) == int(env_steps)
    got = jax.tree.leaves(jax.tree.map(lambda x: x[0], (ts.agent.actor_params, ts.agent.critic_params)))
    for g, w in zip(got, jax.tree.leaves((actor, critic))):
        np.testing.assert_allclose(g, w, rtol=1e-4, atol=1e-5)
    # several seeds still vmap: the same function of two stacked copies gives two copies
    doubled = over_seeds(lambda x, y: (x * y, x + 1))(jnp.arange(2.0), jnp.full(2, 3.0))
    np.testing.assert_array_equal(doubled[0], [0.0, 3.0])
    np.testing.assert_array_equal(doubled[1], [1.0, 2.0])


def test_multi_seed_evaluate_equals_per_seed_evaluate(run):
    """Seeds' episodes batched on one flat axis replay exactly the episodes of a per-seed vmap."""
    params = run["ts"].agent.actor_params
    other = jax.tree.map(lambda x: x * 0.5, params)
    stacked = jax.tree.map(lambda a, b: jnp.stack([a, b]), params, other)
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    flat = jax.jit(make_multi_seed_evaluate(POINT_MASS, NUM_EVAL, EPISODE_LENGTH))(stacked, keys)
    nested = jax.jit(jax.vmap(make_evaluate(POINT_MASS, NUM_EVAL, EPISODE_LENGTH)))(stacked, keys)
    assert flat.rewards.shape == (2, NUM_EVAL, EPISODE_LENGTH)
    for a, b in zip(jax.tree.leaves(flat), jax.tree.leaves(nested)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    assert not np.allclose(flat.returns[0], flat.returns[1])
    with pytest.raises(ValueError, match="num_episodes"):
        make_multi_seed_evaluate(POINT_MASS, 0, EPISODE_LENGTH)


def test_evaluate_traces_are_deterministic_and_consistent(run):
    actor = run["ts"].agent.actor_params
    key = jax.random.PRNGKey(7)
    res = jax.device_get(evaluate(POINT_MASS, actor, key, NUM_EVAL, EPISODE_LENGTH))
    assert set(res.metrics) == {"distance", "success"}
    assert res.metrics["distance"].shape == res.rewards.shape == res.alive.shape == (NUM_EVAL, EPISODE_LENGTH)
    np.testing.assert_allclose(res.returns, (res.rewards * res.alive).sum(axis=1), rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(res.lengths, res.alive.sum(axis=1))
    assert np.all(np.diff(res.alive, axis=1) <= 0)  # once over, an episode stays over
    assert (res.lengths < EPISODE_LENGTH).any()
    # An episode ends on the step that reaches the goal or leaves the box, and its trace then stays frozen.
    for e in np.flatnonzero(res.lengths < EPISODE_LENGTH):
        last = int(res.lengths[e]) - 1
        dist = res.metrics["distance"][e]
        assert res.metrics["success"][e, last] == 1.0 or dist[last] > 0.1
        assert np.all(dist[last:] == dist[last])
    # Wrapped or not, the same base env runs the same episodes; another key gives others.
    np.testing.assert_array_equal(evaluate(BASE_ENV, actor, key, NUM_EVAL, EPISODE_LENGTH).returns, res.returns)
    other = evaluate(POINT_MASS, actor, jax.random.PRNGKey(8), NUM_EVAL, EPISODE_LENGTH)
    assert not np.allclose(other.returns, res.returns)


def test_normalised_observations_train_and_every_network_sees_them():
    """normalize_observations: the stats take in every collected observation once, the updates see
    batches normalised with the stats of the moment, the exploring actor the normalised observation,
    and the deployed actor (the normaliser folded in) learns the task on raw observations."""
    config = dataclasses.replace(CONFIG, agent=dataclasses.replace(CONFIG.agent, normalize_observations=True))
    init, train_chunk = make_train_fns(POINT_MASS, config)
    ts = init(jax.random.PRNGKey(0))
    for _ in range(NUM_CHUNKS):
        ts, m = train_chunk(ts)
    stats = ts.agent.obs_stats
    assert float(stats.count) == int(ts.env_steps)
    assert not np.allclose(stats.mean, 0.0) and not np.allclose(stats.var, 1.0)
    key = jax.random.PRNGKey(123)
    before = evaluate(BASE_ENV, init(jax.random.PRNGKey(0)).agent.deployed_actor(), key, NUM_EVAL, EPISODE_LENGTH)
    after = evaluate(POINT_MASS, ts.agent.deployed_actor(), key, NUM_EVAL, EPISODE_LENGTH)
    assert float(after.returns.mean()) > float(before.returns.mean()) + 4.0, (before.returns, after.returns)

    # One more step, against the same stats, action and updates done by hand.
    one_step = jax.jit(make_pure_train_fns(POINT_MASS, dataclasses.replace(config, steps_per_chunk=1))[1])
    start = jax.tree.map(jnp.copy, ts)
    stepped, _ = one_step(jax.tree.map(jnp.copy, start))
    want_stats = normalizer.update_obs_stats(start.agent.obs_stats, start.env_state.obs)
    np.testing.assert_allclose(stepped.agent.obs_stats.mean, want_stats.mean, rtol=1e-6)
    np.testing.assert_allclose(stepped.agent.obs_stats.var, want_stats.var, rtol=1e-5)
    _, noise_key, _, learn_key = jax.random.split(start.rng, 4)
    agent = start.agent.replace(obs_stats=want_stats)
    want_action = explore(config.agent, agent.actor_params, normalizer.normalize(want_stats, start.env_state.obs), noise_key)
    np.testing.assert_allclose(stepped.buffer.action[int(start.buffer.size):][:CONFIG.num_envs], want_action, atol=1e-6)
    keys = jax.random.split(learn_key, CONFIG.updates_per_step)
    raw = jax.vmap(lambda k: replay.sample(stepped.buffer, k, CONFIG.agent.batch_size))(keys)
    batches = raw.replace(obs=normalizer.normalize(want_stats, raw.obs), next_obs=normalizer.normalize(want_stats, raw.next_obs))
    want_critics = update_many(agent, batches)[0].critic_params
    for g, w in zip(jax.tree.leaves(stepped.agent.critic_params), jax.tree.leaves(want_critics)):
        np.testing.assert_allclose(g, w, rtol=1e-5, atol=1e-6)
    unnormalised = update_many(agent, raw)[0].critic_params  # what training on raw batches would give
    assert max(float(np.max(np.abs(g - w))) for g, w in
               zip(jax.tree.leaves(stepped.agent.critic_params), jax.tree.leaves(unnormalised))) > 1e-4
