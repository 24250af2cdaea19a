"""The walking standard: per episode, per seed (rate), time to walk, and the task's own gaits against it."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from retd3_jax import config, envs, policy_file, rundir
from retd3_jax.envs import walking
from retd3_jax.evaluation import EvalResult, eval_summary, evaluation_key, make_evaluate, make_multi_seed_evaluate, walks

STD = walking.WALKING_STANDARD
# A trained policy, put here to check that learning meets the standard: seed 0 of
# `python train.py --algo ppo --num-envs 512 --seeds 0 ... 9` (5M env steps, one H200), which walked in
# 16 of 16 evaluation episodes. RE-TD3's default command at 5M env steps does not meet the standard
# (docs/results.md), so its policy could not serve here. Without the file the test is skipped.
DEFAULT_POLICY = Path(__file__).resolve().parent / "data" / "default_policy.npz"


def test_the_standard_is_the_tasks_definition():
    assert (STD.episode_length, STD.min_forward_distance, STD.max_y_deviation, STD.max_com_band) == (600, 6.0, 0.3, 0.04)
    assert walking.WALKING_RATE_TO_WALK == 0.9 and walking.MIN_EPISODES == 16
    assert config.defaults()["eval_episodes"] == 16


def test_an_episode_at_the_thresholds_walks_and_each_one_beyond_fails():
    at = dict(length=600, forward_distance=6.0, y_deviation=0.3, com_band=0.04)
    assert walking.episode_walks(**at)
    assert walking.episode_walks(**dict(at, y_deviation=-0.3))  # either side of the line
    for key, beyond in (("length", 599), ("forward_distance", 5.99), ("y_deviation", 0.31), ("y_deviation", -0.31),
                        ("com_band", 0.041), ("forward_distance", np.nan), ("com_band", np.nan)):
        assert not walking.episode_walks(**dict(at, **{key: beyond})), (key, beyond)
    # Shorter episodes of a configured env are judged by their own length, with the same distances.
    assert walking.episode_walks(**dict(at, length=300), standard=STD.for_length(300))
    assert not walking.episode_walks(**dict(at, length=299), standard=STD.for_length(300))


def test_episodes_are_judged_elementwise_and_rated_per_seed():
    length = np.array([[600, 600, 600, 600], [600, 599, 600, 600]])
    distance = np.array([[6.5, 7.0, 5.0, 6.1], [6.5, 7.0, 6.0, 6.1]])
    y = np.array([[0.1, -0.2, 0.1, 0.1], [0.1, 0.1, 0.1, 0.5]])
    band = np.full((2, 4), 0.03)
    walked = walking.episodes_walk(length, distance, y, band)
    np.testing.assert_array_equal(walked, [[True, True, False, True], [True, False, True, False]])
    np.testing.assert_allclose(walking.walking_rate(walked), [0.75, 0.5])


@pytest.mark.parametrize("evaluations, expected", [
    ([], None),
    ([(100, 0.0), (200, 0.5), (300, 0.875)], None),  # 14 of 16 is below 90 %
    ([(100, 0.0), (200, 0.9375), (300, 1.0)], 200),  # 15 of 16
    ([(300, 1.0), (100, 0.2), (200, 0.9)], 200),  # any order; exactly 0.9 counts
    ([(100, 1.0), (200, 0.5), (300, 1.0)], 100),  # the first time, even if it is lost again
    ([(100, float("nan")), (200, 0.95)], 200),  # NaN (no evaluation) never walks
])
def test_time_to_walk_is_the_first_evaluation_at_ninety_percent(evaluations, expected):
    assert walking.time_to_walk(evaluations) == expected


def test_the_summary_takes_time_to_walk_from_the_metrics_rows():
    rows = [  # as MetricsLog holds them: numbers in a run, CSV text after a resume; "" where no evaluation
        {"env_steps": "100", "seed": "0", "eval_walking_rate": "0.5", "wall_time": "10.0"},
        {"env_steps": "100", "seed": "1", "eval_walking_rate": "0.95", "wall_time": "10.0"},
        {"env_steps": "150", "seed": "0", "eval_walking_rate": "", "wall_time": "12.0"},
        {"env_steps": 200, "seed": 0, "eval_walking_rate": 0.9375, "wall_time": 20.0},
        {"env_steps": 200, "seed": 1, "eval_walking_rate": 1.0, "wall_time": 20.0},
    ]
    assert rundir.time_to_walk(rows, 0, (300, 1.0, 30.0)) == {"time_to_walk_env_steps": 200, "time_to_walk_s": 20.0}
    assert rundir.time_to_walk(rows, 1, (300, 1.0, 30.0)) == {"time_to_walk_env_steps": 100, "time_to_walk_s": 10.0}
    # The final evaluation counts where the loop did not log it (it walks only there).
    assert rundir.time_to_walk(rows[:1], 0, (300, 0.9, 30.0)) == {"time_to_walk_env_steps": 300, "time_to_walk_s": 30.0}
    assert rundir.time_to_walk(rows[:1], 0, (300, 0.0, 30.0)) == {"time_to_walk_env_steps": None, "time_to_walk_s": None}


def _result(length, distance, y, com):
    """An EvalResult of [seeds, episodes, steps] traces."""
    length = np.asarray(length)
    steps = np.arange(com.shape[-1])
    alive = (steps < length[..., None]).astype(np.float32)
    return EvalResult(returns=length.astype(np.float32), lengths=length.astype(np.float32),
                      rewards=alive, alive=alive,
                      metrics={"com_height": com, "y_deviation": y, "forward_distance": distance})


def test_eval_summary_judges_each_episode_on_the_steps_that_happened():
    # One seed, three 4-step episodes (standard for 4 steps): the first walks; the second drifts
    # past 0.3 m; the third falls after 3 steps, and its frozen last values are not counted.
    distance = np.array([[[1.0, 3.0, 5.0, 6.5], [2.0, 4.0, 6.0, 7.0], [2.0, 4.0, 6.5, 6.5]]])
    y = np.array([[[0.0, -0.1, 0.2, -0.25], [0.0, 0.1, 0.2, -0.35], [0.0, 0.1, 0.1, 0.1]]])
    com = np.array([[[0.40, 0.42, 0.41, 0.43], [0.40, 0.41, 0.42, 0.40], [0.40, 0.41, 0.40, 0.90]]])
    (summary,) = eval_summary(_result([[4, 4, 3]], distance, y, com), episode_length=4)
    assert summary["eval_walking_rate"] == pytest.approx(1 / 3)
    assert summary["eval_length"] == pytest.approx(11 / 3)
    assert summary["eval_forward_distance"] == pytest.approx((6.5 + 7.0 + 6.5) / 3)
    assert summary["eval_y_deviation"] == pytest.approx((0.25 + 0.35 + 0.1) / 3)
    assert summary["eval_com_band"] == pytest.approx((0.03 + 0.02 + 0.01) / 3)
    assert summary["eval_com_mean"] == pytest.approx(np.mean([*com[0, 0], *com[0, 1], *com[0, 2, :3]]))
    # The same third episode, judged for 3-step episodes, walks too (its COM band is 1 cm).
    assert eval_summary(_result([[4, 4, 3]], distance, y, com), episode_length=3)[0]["eval_walking_rate"] == pytest.approx(2 / 3)


def _zero_actor(obs_size: int, action_size: int, hidden: int = 8):
    """An actor whose action is 0 everywhere: the trajectory generator alone."""
    return {"params": {"mlp": {"hidden_0": {"kernel": jnp.zeros((obs_size, hidden)), "bias": jnp.zeros(hidden)},
                               "out": {"kernel": jnp.zeros((hidden, action_size)), "bias": jnp.zeros(action_size)}}}}


def test_the_zero_residual_generator_fails_the_standard_in_mjx():
    env = envs.make("LaikagoWalk")
    params = _zero_actor(env.observation_size, env.action_size)
    episodes = 4
    result = jax.jit(make_evaluate(env, episodes, env.config.episode_length))(params, evaluation_key(0))
    result = jax.tree.map(lambda x: np.asarray(x)[None], result)  # one seed
    # The whole 600 steps on its feet and walking (2.5 m or more), but short of 6 m: the distance
    # fails it in every episode (the line only in some: 0.17-1.2 m off it in PyBullet and MJX).
    np.testing.assert_array_equal(result.lengths, 600)
    last = result.metrics["forward_distance"][..., -1]
    assert np.all((last > 2.5) & (last < STD.min_forward_distance)), last
    assert not walks(result).any()
    assert eval_summary(result, 600)[0]["eval_walking_rate"] == 0.0


def test_evaluation_episodes_start_from_distinct_fresh_states():
    # Every episode of an evaluation draws its own joint noise at reset: the rate is over distinct starts.
    env = envs.make("LaikagoWalk")
    keys = jax.vmap(lambda k: jax.random.split(k, walking.MIN_EPISODES))(jnp.stack([evaluation_key(0), evaluation_key(1)]))
    joints = np.asarray(jax.vmap(jax.vmap(env.reset))(keys).obs[..., :12]).reshape(-1, 12)
    assert len({tuple(j) for j in joints.round(6)}) == 2 * walking.MIN_EPISODES
    home = np.asarray(env.reset(jax.random.PRNGKey(0)).obs[:12])
    assert np.abs(joints - home).max() <= 2 * env.config.init_joint_noise + 1e-6


def _actor_params(policy: policy_file.NumpyPolicy):
    names = [f"hidden_{i}" for i in range(len(policy.layers) - 1)] + ["out"]
    return {"params": {"mlp": {n: {"kernel": jnp.asarray(k), "bias": jnp.asarray(b)}
                               for n, (k, b) in zip(names, policy.layers)}}}


@pytest.mark.skipif(not DEFAULT_POLICY.is_file(), reason=f"no trained default policy at {DEFAULT_POLICY}")
def test_a_trained_default_policy_meets_the_standard():
    policy = policy_file.load(DEFAULT_POLICY)
    env = envs.make("LaikagoWalk", **policy.spec["env_config"])
    params = jax.tree.map(lambda x: x[None], _actor_params(policy))
    seed = int(policy.spec.get("seed", 0))
    evaluate = jax.jit(make_multi_seed_evaluate(env, walking.MIN_EPISODES, env.config.episode_length))
    (summary,) = eval_summary(evaluate(params, evaluation_key(seed)[None]), env.config.episode_length)
    assert walking.seed_walks(summary["eval_walking_rate"]), summary
