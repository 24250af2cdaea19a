"""LaikagoWalk: observation, reward terms, termination vs truncation, robustness, the generator's gait."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from retd3_jax import envs, robot
from retd3_jax.envs.laikago import METRIC_NAMES

NUM_ENVS = 4
HORIZON = 605  # one full episode plus a few steps after the auto-reset


@pytest.fixture(scope="module")
def env():
    # The default reward and generator, with a residual range (0.25 rad) large enough that an
    # all -1 action falls: the default 0.05 rad barely moves the generator's gait.
    return envs.make("LaikagoWalk", action_scale=0.25)


@pytest.fixture(scope="module")
def single(env):
    return jax.jit(env.reset), jax.jit(env.step)


def _rollout_fn(env, episode_length=robot.EPISODE_STEPS, start_states=envs.DEFAULT_START_STATES):
    wrapped = envs.wrap_for_training(env, episode_length, start_states)

    @jax.jit
    def rollout(key, actions):
        state = wrapped.reset(jax.random.split(key, actions.shape[1]))

        def body(state, action):
            state = wrapped.step(state, action)
            out = dict(
                reward=state.reward, done=state.done, truncation=state.info["truncation"],
                obs=state.obs, final_obs=state.info["final_obs"], steps=state.info["steps"],
                terminated=envs.terminated(state), **state.metrics,
            )
            return state, out

        return jax.lax.scan(body, state, actions)[1]

    return rollout


@pytest.fixture(scope="module")
def rollout(env):
    return _rollout_fn(env)


@pytest.fixture(scope="module")
def gait(rollout):
    """The generator's own gait: zero residual in every env for a whole episode and a bit."""
    return jax.tree.map(np.asarray, rollout(jax.random.PRNGKey(0), jnp.zeros((HORIZON, NUM_ENVS, 12))))


def _episode_return(trace, env_index=0):
    done = np.flatnonzero(trace["done"][:, env_index])
    end = done[0] + 1 if len(done) else len(trace["done"])
    return trace["reward"][:end, env_index].sum(), end


def test_make_and_config_overrides():
    env = envs.make("LaikagoWalk", action_scale=0.2, reward={"velocity_scale": 2.0}, generator={"frequency": 1.5})
    assert env.config.action_scale == 0.2 and env.config.reward.velocity_scale == 2.0
    assert env.config.reward.energy_weight == 0.2 and env.config.generator.frequency == 1.5
    assert envs.default_config().reward.velocity_scale != 2.0  # the default is not mutated
    assert (env.observation_size, env.action_size) == (37, 12)
    assert env.dt == pytest.approx(robot.CONTROL_DT)
    with pytest.raises(KeyError, match="unknown LaikagoWalk config key 'reward.velocity_sacle'"):
        envs.make("LaikagoWalk", reward={"velocity_sacle": 1.0})
    with pytest.raises(KeyError, match="unknown LaikagoWalk config key 'speed'"):
        envs.make("LaikagoWalk", speed=1.0)
    with pytest.raises(ValueError, match="n_substeps"):
        envs.make("LaikagoWalk", n_substeps=0)
    with pytest.raises(ValueError, match="pole"):
        envs.make("LaikagoWalk", termination={"max_tilt": 2.0})
    with pytest.raises(ValueError, match="reward.drift_penalty"):
        envs.make("LaikagoWalk", reward={"drift_penalty": -1.0})
    with pytest.raises(ValueError, match="unknown environment"):
        envs.make("LaikagoRun")


def test_solver_option_reaches_both_models_and_defaults_to_the_scene():
    option = ET.parse(robot.SCENE_XML).getroot().find("option").attrib
    default = envs.make("LaikagoWalk")
    assert (default.config.solver.iterations, default.config.solver.ls_iterations, default.config.solver.cone) == (
        int(option["iterations"]), int(option["ls_iterations"]), option["cone"])
    assert default.mjx_model.opt.iterations == int(option["iterations"])
    converged = envs.make("LaikagoWalk", solver={"iterations": 8, "ls_iterations": 12, "cone": "elliptic"})
    for model in (converged.mj_model, converged.mjx_model):
        assert (int(model.opt.iterations), int(model.opt.ls_iterations)) == (8, 12)
        assert int(model.opt.cone) == int(mujoco.mjtCone.mjCONE_ELLIPTIC)
    # The option changes the physics: standing on the floor, 25 steps of MuJoCo under each.
    heights = []
    for env in (default, converged):
        data = mujoco.MjData(env.mj_model)
        mujoco.mj_resetDataKeyframe(env.mj_model, data, env.mj_model.key("home").id)
        data.ctrl[:] = data.qpos[7:]
        mujoco.mj_step(env.mj_model, data, 25)
        heights.append(data.qpos[2])
    assert abs(heights[0] - heights[1]) > 1e-7
    for bad, message in [({"iterations": 0}, "'solver.iterations' must be an integer in [1, 50], got 0"),
                         ({"ls_iterations": True}, "'solver.ls_iterations' must be an integer"),
                         ({"cone": "round"}, "'solver.cone' must be one of ['pyramidal', 'elliptic'], got 'round'")]:
        with pytest.raises(ValueError, match=re.escape(message)):
            envs.make("LaikagoWalk", solver=bad)
    with pytest.raises(TypeError, match=re.escape("'solver.iterations' must be of type int, got 2.5")):
        envs.make("LaikagoWalk", solver={"iterations": 2.5})


def _standing_height(env, seconds: float = 2.0) -> float:
    """Base height after standing on `home` under PD (C MuJoCo on the env's model)."""
    data = mujoco.MjData(env.mj_model)
    mujoco.mj_resetDataKeyframe(env.mj_model, data, env.mj_model.key("home").id)
    data.ctrl[:] = data.qpos[7:]
    mujoco.mj_step(env.mj_model, data, int(seconds / env.mj_model.opt.timestep))
    return float(data.qpos[2])


def test_contact_solref_sets_both_sides_of_the_toe_contact_and_stiffens_it():
    default = envs.make("LaikagoWalk")
    contact = np.r_[[default.mj_model.geom(n).id for n in robot.TOE_LINKS], default.mj_model.geom("floor").id]
    np.testing.assert_allclose(default.mj_model.geom_solref[contact], [robot.TOE_SOLREF] * 5)
    stiff = envs.make("LaikagoWalk", contact={"solref": [0.008, 1.0]})
    direct = envs.make("LaikagoWalk", contact={"solref": [-10000.0, -330.0]}, terrain={"kind": "rough"})
    np.testing.assert_allclose(stiff.mj_model.geom_solref[contact], [[0.008, 1.0]] * 5)
    np.testing.assert_allclose(np.asarray(stiff.mjx_model.geom_solref)[contact], [[0.008, 1.0]] * 5)
    # The heightfield is the ground there, and gets the contact too.
    np.testing.assert_allclose(direct.mj_model.geom_solref[direct._contact_geoms], [[-10000.0, -330.0]] * 5)
    # Other geoms keep MuJoCo's default.
    others = np.setdiff1d(np.arange(stiff.mj_model.ngeom), contact)
    np.testing.assert_allclose(stiff.mj_model.geom_solref[others], default.mj_model.geom_solref[others])
    # A stiffer contact lets the toes sink less: the standing base is higher (about 1.5 mm here).
    soft = envs.make("LaikagoWalk", contact={"solref": [0.02, 1.0]})
    assert _standing_height(stiff) > _standing_height(soft) + 1e-3
    # The named cheaper model: 2 iterations and MuJoCo's default contact on the same geoms.
    cheap = envs.make("LaikagoWalk", **envs.NAMED_CONFIGS["newton2_soft"])
    assert (cheap.mjx_model.opt.iterations, cheap.mjx_model.opt.ls_iterations) == (2, 6)
    np.testing.assert_allclose(np.asarray(cheap.mjx_model.geom_solref)[contact], [[0.02, 1.0]] * 5)
    for bad in ([0.004, 1.0], [0.01], [-1.0, 1.0], [0.01, 0.0]):
        with pytest.raises(ValueError, match=re.escape("'contact.solref' must be (time constant >= 2 sim_dt = 0.008 s")):
            envs.make("LaikagoWalk", contact={"solref": bad})

def test_observation_layout_at_reset(single, env):
    reset, _ = single
    state = reset(jax.random.PRNGKey(3))
    obs = np.asarray(state.obs)
    assert obs.shape == (37,) and obs.dtype == np.float32
    sl = {k: slice(*v) for k, v in robot.OBS_LAYOUT.items()}
    assert sum(s.stop - s.start for s in sl.values()) == 37
    data = state.pipeline_state
    np.testing.assert_allclose(obs[sl["joint_angles"]], robot.urdf_to_sdk(np.asarray(data.qpos[7:])), atol=1e-6)
    assert np.abs(obs[sl["joint_angles"]] - robot.INIT_SDK_ANGLES).max() <= env.config.init_joint_noise + 1e-6
    np.testing.assert_allclose(obs[sl["joint_velocities"]], 0.0)
    assert set(np.unique(obs[sl["foot_contacts"]])) <= {0.0, 1.0}
    np.testing.assert_allclose(obs[sl["base_position"]], np.asarray(data.qpos[:3]), atol=1e-6)
    np.testing.assert_allclose(obs[sl["base_rpy"]], 0.0, atol=1e-6)
    np.testing.assert_allclose(obs[sl["base_linear_acceleration"]], 0.0)
    assert set(state.metrics) == set(METRIC_NAMES)


def test_observation_after_a_step_matches_mujoco_state(single, env):
    reset, step = single
    state = step(reset(jax.random.PRNGKey(4)), jnp.full(12, 0.3))
    obs, data = np.asarray(state.obs), state.pipeline_state
    sl = {k: slice(*v) for k, v in robot.OBS_LAYOUT.items()}
    np.testing.assert_allclose(obs[sl["joint_velocities"]], np.asarray(data.qvel[6:]) * robot.MOTOR_DIRECTIONS, rtol=1e-5, atol=1e-5)
    toe_z = np.asarray(data.xpos[[env.mj_model.body(t).id for t in robot.TOE_LINKS], 2])
    np.testing.assert_array_equal(obs[sl["foot_contacts"]], (toe_z < robot.TOE_RADIUS + robot.CONTACT_MARGIN).astype(np.float32))
    assert np.abs(obs[sl["base_linear_acceleration"]]).max() > 0


def test_each_reward_term_against_a_hand_computation(single, env):
    """Step from a known state; recompute progress, tilt and motor energy with C MuJoCo (float64)."""
    reset, step = single
    state = reset(jax.random.PRNGKey(5))
    for _ in range(30):  # into the gait, so every term is non-trivial
        state = step(state, jnp.zeros(12))
    action = jnp.linspace(-0.5, 0.5, 12)
    after = step(state, action)

    m = env.mj_model
    d = mjx.get_data(m, state.pipeline_state)
    sdk_target = robot.trajectory_generator(float(d.time), dict(env.config.generator)) + env.config.action_scale * np.asarray(action)
    lo, hi = robot.urdf_joint_limits()
    d.ctrl[:] = np.clip(robot.sdk_to_urdf(sdk_target), lo, hi)
    x0 = d.qpos[:2].copy()
    energy = 0.0
    for _ in range(robot.SUBSTEPS):
        qdot = d.qvel[6:].copy()
        mujoco.mj_step(m, d)
        energy += np.sum(np.abs(d.actuator_force * qdot)) * m.opt.timestep
    roll, pitch, _ = robot.quat_to_rpy(d.qpos[3:7])
    r = env.config.reward
    assert r.velocity_cap > 0 and r.drift_penalty > 0  # the default r_v: capped, drift penalised
    forward, sideways = d.qpos[:2] - x0
    expected = {
        "reward_velocity": 0.3 * r.velocity_scale * (min(forward, r.velocity_cap * env.dt) - r.drift_penalty * abs(sideways)),
        "reward_orientation": 0.5 * r.orientation_scale * (1.0 - np.tan(0.16 * (roll**2 + pitch**2))),
        "reward_energy": -0.2 * r.energy_scale * energy,
    }
    for name, value in expected.items():
        assert float(after.metrics[name]) == pytest.approx(value, rel=0.03, abs=1e-4), name
    assert float(after.metrics["energy"]) == pytest.approx(energy, rel=0.03)
    assert float(after.reward) == pytest.approx(sum(float(after.metrics[k]) for k in expected), rel=1e-5)
    # The paper's weights are the config's.
    assert (r.velocity_weight, r.orientation_weight, r.energy_weight) == (0.3, 0.5, 0.2)


def test_truncation_at_600_steps_and_auto_reset_keeps_final_obs(gait):
    done, trunc = gait["done"], gait["truncation"]
    assert not gait["fell"].any()
    np.testing.assert_array_equal(np.flatnonzero(done[:, 0]), [robot.EPISODE_STEPS - 1])
    np.testing.assert_array_equal(trunc[robot.EPISODE_STEPS - 1], 1.0)
    np.testing.assert_array_equal(gait["terminated"], 0.0)  # a time limit is not a fall: bootstrap
    last = robot.EPISODE_STEPS - 1
    # The learner sees the observation the episode ended in; the env already restarted.
    assert gait["final_obs"][last, 0, 28] > 1.5  # base x after walking 12 s
    assert gait["obs"][last, 0, 28] == pytest.approx(0.0, abs=1e-6)  # back at the start
    np.testing.assert_array_equal(gait["obs"][:last, 0], gait["final_obs"][:last, 0])
    assert gait["steps"][last + 1, 0] == 1  # the new episode counts from one


def test_fresh_start_states_draw_a_new_start_state_for_every_episode(env):
    """start_states="fresh": each episode starts from its own joint noise, not from the env's first start."""
    rollout = _rollout_fn(env, start_states="fresh")
    trace = jax.tree.map(np.asarray, rollout(jax.random.PRNGKey(3), -jnp.ones((300, NUM_ENVS, 12))))
    starts = [trace["obs"][t, e] for t, e in zip(*np.nonzero(trace["done"]))]
    assert len(starts) > 2 * NUM_ENVS  # the all -1 action falls again and again
    noise = env.config.init_joint_noise
    reference = np.asarray(jax.jit(env.reset)(jax.random.PRNGKey(0)).obs)
    for start in starts:
        # A start state: at the home base pose, joints within the start noise of home, at rest.
        np.testing.assert_allclose(start[28:31], reference[28:31], atol=1e-6)
        assert np.max(np.abs(start[:12] - reference[:12])) <= 2 * noise + 1e-5
        np.testing.assert_array_equal(start[12:24], 0.0)
    joints = np.stack([s[:12] for s in starts])
    # Distinct draws: no two episodes share a start.
    gaps = np.abs(joints[:, None] - joints[None]).max(axis=-1) + np.eye(len(joints))
    assert gaps.min() > 1e-4, gaps.min()


def test_fixed_start_states_restart_every_episode_of_an_env_from_its_first_start(env):
    """start_states="fixed" (Brax's AutoResetWrapper): the start noise is drawn once per env."""
    rollout = _rollout_fn(env, episode_length=40, start_states="fixed")
    trace = jax.tree.map(np.asarray, rollout(jax.random.PRNGKey(3), -jnp.ones((130, NUM_ENVS, 12))))
    first = np.asarray(jax.jit(envs.wrap_for_training(env, 40, "fixed").reset)(
        jax.random.split(jax.random.PRNGKey(3), NUM_ENVS)).obs)
    assert np.abs(first[:, None, :12] - first[None, :, :12]).max() > 1e-3  # the envs' starts differ
    times, which = np.nonzero(trace["done"])
    assert len(times) > 2 * NUM_ENVS
    for t, e in zip(times, which):
        np.testing.assert_array_equal(trace["obs"][t, e], first[e])
    with pytest.raises(ValueError, match="start_states"):
        envs.wrap_for_training(env, 40, "random")


def test_positions_only_reset_steps_exactly_like_a_full_forward(single, env):
    """The reset computes kinematics only; mjx.step must not depend on what mjx.forward would add."""
    reset, step = single
    state = reset(jax.random.PRNGKey(11))
    full = state.replace(pipeline_state=jax.jit(mjx.forward)(env.mjx_model, state.pipeline_state))
    actions = jax.random.uniform(jax.random.PRNGKey(12), (5, 12), minval=-1, maxval=1)
    for action in actions:
        state, full = step(state, action), step(full, action)
        np.testing.assert_array_equal(np.asarray(state.obs), np.asarray(full.obs))
        assert float(state.reward) == float(full.reward)


def test_a_fall_terminates_without_truncation(rollout):
    trace = jax.tree.map(np.asarray, rollout(jax.random.PRNGKey(1), -jnp.ones((HORIZON, NUM_ENVS, 12))))
    first = np.argmax(trace["done"], axis=0)
    assert np.all(trace["done"].any(axis=0)) and np.all(first < 100)
    idx = (first, np.arange(NUM_ENVS))
    np.testing.assert_array_equal(trace["terminated"][idx], 1.0)
    np.testing.assert_array_equal(trace["truncation"][idx], 0.0)
    np.testing.assert_array_equal(trace["fell"][idx], 1.0)


def test_generator_gait_beats_standing_and_standing_beats_falling(gait, rollout):
    walk_return, walk_len = _episode_return(gait)
    assert walk_len == robot.EPISODE_STEPS
    assert gait["forward_distance"][robot.EPISODE_STEPS - 1].min() > 1.5  # the zero action walks forward
    assert np.abs(gait["y_deviation"][: robot.EPISODE_STEPS]).max() < 0.5 * gait["forward_distance"][robot.EPISODE_STEPS - 1].min()

    stand_env = envs.make("LaikagoWalk", generator={"swing_amplitude": 0.0, "knee_lift": 0.0})
    stand = jax.tree.map(np.asarray, _rollout_fn(stand_env)(jax.random.PRNGKey(0), jnp.zeros((robot.EPISODE_STEPS, 1, 12))))
    stand_return, stand_len = _episode_return(stand)
    assert stand_len == robot.EPISODE_STEPS
    assert abs(stand["forward_distance"][-1, 0]) < 0.05

    fall = jax.tree.map(np.asarray, rollout(jax.random.PRNGKey(2), -jnp.ones((HORIZON, NUM_ENVS, 12))))
    fall_return, fall_len = _episode_return(fall)
    assert fall_len < 100
    assert walk_return > 1.3 * stand_return, (walk_return, stand_return)
    assert stand_return > fall_return + 100, (stand_return, fall_return)


def test_random_actions_never_produce_nan(rollout):
    actions = jax.random.uniform(jax.random.PRNGKey(7), (HORIZON, NUM_ENVS, 12), minval=-1, maxval=1)
    trace = jax.tree.map(np.asarray, rollout(jax.random.PRNGKey(8), actions))
    for name in ("reward", "obs", "final_obs", *METRIC_NAMES):
        assert np.all(np.isfinite(trace[name])), name
    assert trace["done"].sum() > 0  # random flailing falls, and auto-reset carries on
    assert trace["nonfinite"].sum() == 0


def test_nonfinite_physics_ends_the_episode_with_zero_reward(single):
    reset, step = single
    state = reset(jax.random.PRNGKey(9))
    # A finite state whose next step overflows, as a diverging simulation would.
    poisoned = state.replace(pipeline_state=state.pipeline_state.replace(qvel=state.pipeline_state.qvel.at[7].set(1e38)))
    out = step(poisoned, jnp.zeros(12))
    assert float(out.done) == 1.0 and float(out.reward) == 0.0 and float(out.metrics["nonfinite"]) == 1.0
    assert np.all(np.isfinite(np.asarray(out.obs)))
    assert all(np.isfinite(float(v)) for v in out.metrics.values())


def test_tilt_terminates_far_before_the_orientation_pole(single, env):
    reset, step = single
    state = reset(jax.random.PRNGKey(10))
    tilt = env.config.termination.max_tilt + 0.1
    quat = np.array([np.cos(tilt / 2), np.sin(tilt / 2), 0, 0])  # rolled past the limit
    data = state.pipeline_state.replace(qpos=state.pipeline_state.qpos.at[3:7].set(quat))
    out = step(state.replace(pipeline_state=data), jnp.zeros(12))
    assert float(out.done) == 1.0 and float(out.metrics["fell"]) == 1.0
    # Everywhere a live robot can be, r_o stays bounded and below its upright value.
    edge = env.config.termination.max_tilt
    assert 0.0 < robot.orientation_reward(edge, edge) < 1.0
    # The step that ends upside down (past the pole at roll^2 + pitch^2 = 9.8) earns r_o = 0, not tan's
    # huge positive values.
    for roll, pitch in ((3.1, 0.0), (3.1, 1.5), (2.3, 0.5)):
        assert robot.orientation_reward(roll, pitch) == pytest.approx(0.0, abs=1e-6)
    flipped = np.array([np.cos(3.05 / 2), np.sin(3.05 / 2), 0, 0])
    out = step(state.replace(pipeline_state=state.pipeline_state.replace(qpos=state.pipeline_state.qpos.at[3:7].set(flipped))), jnp.zeros(12))
    assert float(out.done) == 1.0 and abs(float(out.metrics["reward_orientation"])) < 1e-6


def test_reward_terms_and_fall_rule_shared_by_both_simulators():
    from retd3_jax.envs.laikago import default_config

    cfg = default_config()
    r = envs.resolved_config(**envs.NAMED_CONFIGS["paper_reward"])["reward"]  # the paper's r_v
    fast = robot.reward_terms(0.05, 0.03, 0.1, -0.2, 3.0, r, 0.02)  # 2.5 m/s, 3 J, 3 cm sideways
    assert fast["reward_velocity"] == pytest.approx(0.3 * 500 * 0.05)
    assert fast["reward_orientation"] == pytest.approx(0.5 * (1 - np.tan(0.16 * 0.05)))
    assert fast["reward_energy"] == pytest.approx(-0.2 * 0.1 * 3.0)
    capped = default_config()
    capped.reward.drift_penalty = 0.0
    capped.reward.velocity_cap = 1.0  # m/s: progress beyond 0.02 m per 0.02 s step earns nothing more
    assert robot.reward_terms(0.05, 0.0, 0.1, -0.2, 3.0, capped.reward, 0.02)["reward_velocity"] == pytest.approx(0.3 * 500 * 0.02)
    assert robot.reward_terms(0.01, 0.0, 0.1, -0.2, 3.0, capped.reward, 0.02)["reward_velocity"] == pytest.approx(0.3 * 500 * 0.01)
    as_jax = robot.reward_terms(jnp.float32(0.05), jnp.float32(0.0), 0.1, -0.2, 3.0, capped.reward, 0.02, jnp)
    assert float(as_jax["reward_velocity"]) == pytest.approx(3.0, rel=1e-6)
    # Drift costs progress in either sideways direction; the paper's r_v (drift_penalty 0) ignores it, as above.
    capped.reward.drift_penalty = 2.0
    for lateral in (0.004, -0.004):
        drifting = robot.reward_terms(0.01, lateral, 0.1, -0.2, 3.0, capped.reward, 0.02)
        assert drifting["reward_velocity"] == pytest.approx(0.3 * 500 * (0.01 - 2.0 * 0.004))
    t = cfg.termination
    assert not robot.has_fallen(0.45, 0.1, 0.1, t)
    assert robot.has_fallen(0.2, 0.0, 0.0, t) and robot.has_fallen(0.45, 0.0, -0.9, t) and robot.has_fallen(0.45, 0.9, 0.0, t)


def test_along_across_is_the_frame_of_the_desired_direction():
    north = np.array([0.0, 1.0])
    assert robot.along_across(north, np.array([1.0, 2.0])) == pytest.approx((2.0, -1.0))  # east is to the right
    diagonal = np.array([1.0, 1.0]) / np.sqrt(2.0)
    along, across = robot.along_across(jnp.asarray(diagonal), jnp.array([0.0, 1.0]), jnp)
    assert float(along) == pytest.approx(np.sqrt(0.5), rel=1e-6) and float(across) == pytest.approx(np.sqrt(0.5), rel=1e-6)
