"""Terrain, perturbations and the robustness evaluation (retd3_jax/envs/terrain.py, randomize.py,
robustness.py, the PyBullet side in pybullet_sim.py).

Compiling an MJX env is most of this file's time, so each env config is compiled once
(`robustness.env_functions`, shared with the robustness evaluation's own calls): the default flat
env, a course of steps starting under the robot, a slope under the robot, and one rough course with
every perturbation switched on.
"""

from __future__ import annotations

import csv
import json
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import flat_reference
from retd3_jax import policy_file, robot, robustness
from retd3_jax.envs import laikago, terrain, wrap_for_training
from retd3_jax.pybullet_sim import LaikagoBullet, zero_actor_params

STEPS_CFG = {"terrain": {"kind": "steps", "steps": {"start": 0.1, "depth": (0.3, 0.4)}}}  # front toes on box 1
SLOPE_CFG = {"terrain": {"kind": "slope", "slope": {"start": -0.5, "angle": 8.0}}}  # all toes on the incline
PUSH = 0.7  # m/s
RANDOM_CFG = {
    "terrain": {"kind": "rough", "shift": 0.3, "rough": {"relief": 0.08, "flat_start": 0.0}},
    "randomize": {"friction": (0.4, 1.0), "mass_scale": (0.8, 1.2), "com_offset": 0.03, "kp_scale": (0.8, 1.2),
                  "kd_scale": (0.5, 1.5), "strength": (0.9, 1.1), "action_delay": (0, 2)},
    "obs_noise": {"joint_angles": 0.01, "base_rpy": 0.02},
    "push": {"magnitude": (PUSH, PUSH), "interval": (0.4, 0.6), "direction": "lateral"},
}
NUM_RANDOM = 4
RANDOM_EPISODE = 8  # control steps: the fresh auto-reset redraws within a short rollout


def _config(overrides=None):
    return laikago.resolved_config(overrides or {})


@pytest.fixture(scope="module")
def flat():
    return robustness.env_functions(_config())


@pytest.fixture(scope="module")
def steps_env():
    return robustness.env_functions(_config(STEPS_CFG))


@pytest.fixture(scope="module")
def slope_env():
    return robustness.env_functions(_config(SLOPE_CFG))


@pytest.fixture(scope="module")
def randomized():
    """The perturbed rough env under the training wrappers with fresh start states, jitted."""
    from retd3_jax import envs

    env = envs.make("LaikagoWalk", **RANDOM_CFG)
    wrapped = wrap_for_training(env, RANDOM_EPISODE, "fresh")
    return env, jax.jit(wrapped.reset), jax.jit(wrapped.step)


@pytest.fixture(scope="module")
def randomized_start(randomized):
    env, reset, _ = randomized
    return reset(jax.random.split(jax.random.PRNGKey(3), NUM_RANDOM))


def _zero_steps(functions, n, num_envs=2, key=0):
    env, reset, step = functions
    state = reset(jax.random.split(jax.random.PRNGKey(key), num_envs))
    done = np.zeros(num_envs)
    for _ in range(n):
        state = step(state, jnp.zeros((num_envs, env.action_size)))
        done = np.maximum(done, np.asarray(state.done))
    return state, done


# --- flat defaults -------------------------------------------------------------------------------
def test_flat_default_rollout_is_bit_identical_to_the_stored_one():
    here = flat_reference.fingerprint()
    path = flat_reference.reference_path(here)
    if not path.is_file():
        stored = sorted(p.name for p in flat_reference.DATA.glob("flat_rollout_*.npz"))
        pytest.skip(f"no stored rollout for {here} (stored: {stored})")
    stored = np.load(path)
    assert json.loads(str(stored["fingerprint"])) == here
    now = flat_reference.rollout(robustness.env_functions(_config(laikago.NAMED_CONFIGS[flat_reference.CONFIG])))
    for key in ("qpos", "qvel", "obs", "reward", "done"):
        np.testing.assert_array_equal(now[key], stored[key], err_msg=key)


def test_defaults_are_flat_and_unperturbed(flat):
    env = flat[0]
    assert env.config.terrain.kind == "flat" and env.terrain.flat
    assert not env.perturbations.active and env.perturbations.size == 0
    scene = mujoco.MjModel.from_xml_path(str(robot.SCENE_XML))
    assert env.mj_model.nuserdata == 0 and env.mj_model.ngeom == scene.ngeom


@pytest.mark.parametrize("overrides, key", [
    ({"terrain": {"kind": "lava"}}, r"'terrain\.kind'"),
    ({"terrain": {"rough": {"relief": 0.2}}}, r"'terrain\.rough\.relief'"),
    ({"terrain": {"rough": {"relief": -0.01}}}, r"'terrain\.rough\.relief'"),
    ({"terrain": {"steps": {"height": (-0.01, 0.02)}}}, r"'terrain\.steps\.height'"),
    ({"terrain": {"steps": {"height": (0.05, 0.09)}}}, r"'terrain\.steps\.height'"),
    ({"terrain": {"slope": {"angle": 12.0}}}, r"'terrain\.slope\.angle'"),
    ({"terrain": {"shift": -1.0}}, r"'terrain\.shift'"),
    ({"randomize": {"friction": (0.0, 1.0)}}, r"'randomize\.friction'"),
    ({"randomize": {"mass_scale": (1.2, 1.1)}}, r"'randomize\.mass_scale'"),
    ({"randomize": {"action_delay": (0, 3)}}, r"'randomize\.action_delay'"),
    ({"randomize": {"action_delay": (0.5, 1)}}, r"'randomize\.action_delay'"),
    ({"randomize": {"com_offset": -0.01}}, r"'randomize\.com_offset'"),
    ({"obs_noise": {"joint_angles": -0.1}}, r"'obs_noise\.joint_angles'"),
    ({"push": {"magnitude": (-1.0, 0.5)}}, r"'push\.magnitude'"),
    ({"push": {"interval": (0.0, 1.0)}}, r"'push\.interval'"),
    ({"push": {"direction": "up"}}, r"'push\.direction'"),
])
def test_bad_options_are_refused_naming_the_key(overrides, key):
    with pytest.raises(ValueError, match=key):
        laikago.resolved_config(overrides)


def test_unknown_terrain_keys_are_refused_naming_the_key():
    with pytest.raises(KeyError, match=r"'terrain\.rough\.releif'"):
        laikago.resolved_config({"terrain": {"rough": {"releif": 0.05}}})


# --- one surface from one data -------------------------------------------------------------------
TERRAINS = {"rough": {"kind": "rough", "rough": {"relief": 0.08}}, "steps": STEPS_CFG["terrain"],
            "slope": SLOPE_CFG["terrain"]}


def _terrain(name):
    return terrain.build(_config({"terrain": TERRAINS[name]})["terrain"])


@pytest.mark.parametrize("name", TERRAINS)
def test_mujoco_and_pybullet_surfaces_are_the_height_data(name):
    """Vertical rays onto the MuJoCo scene and onto the PyBullet world land on `Terrain.height`."""
    import pybullet as p

    ter = _terrain(name)
    model = ter.model()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    rng = np.random.default_rng(0)
    xy = np.c_[rng.uniform(0.8, 12.0, 200), rng.uniform(-2.5, 2.5, 200)]  # clear of the robot at the origin
    expected = ter.height(xy)
    geom = np.zeros(1, np.int32)
    mj = np.array([3.0 - mujoco.mj_ray(model, data, np.array([x, y, 3.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geom)
                   for x, y in xy])
    np.testing.assert_allclose(mj, expected, atol=1e-9)
    with LaikagoBullet(_config({"terrain": TERRAINS[name]})) as sim:
        hits = p.rayTestBatch([[x, y, 3.0] for x, y in xy], [[x, y, -3.0] for x, y in xy], physicsClientId=sim.client)
        assert {h[0] for h in hits} <= set(sim.ground) and len(sim.ground) == len(ter.boxes) + (ter.heights is not None) + ter.floor
        # Bullet's heightfield is float32 throughout.
        np.testing.assert_allclose([h[3][2] for h in hits], expected, atol=1e-6)
    if name == "rough":
        assert ter.heights.max() - ter.heights.min() == pytest.approx(0.08, abs=1e-6)
        assert expected.max() - expected.min() > 0.03  # the rays cross the bumps


def test_rough_heights_come_from_the_seed_alone():
    cfg = {"kind": "rough"}
    a = terrain.build(_config({"terrain": cfg})["terrain"]).heights
    b = terrain.build(_config({"terrain": cfg})["terrain"]).heights
    c = terrain.build(_config({"terrain": {**cfg, "seed": 1}})["terrain"]).heights
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert a.max() - a.min() == pytest.approx(0.05, abs=1e-6)
    # The start patch is flat at height 0.
    ter = terrain.build(_config({"terrain": cfg})["terrain"])
    assert np.abs(ter.height(np.array([[0.2, 0.13], [-0.24, -0.13], [0.0, 0.3]]))).max() < 1e-6


@pytest.mark.parametrize("name, per_pair", [("flat", 1), ("rough", 4), ("steps", 1), ("slope", 1)])
def test_mjx_collides_every_toe_with_every_ground_geom(name, per_pair):
    """The pairs MJX builds: each toe sphere against each ground geom (plane, hfield or box), and nothing else."""
    ter = terrain.build(_config({"terrain": TERRAINS.get(name, {"kind": "flat"})})["terrain"])
    spec = mujoco.MjSpec.from_file(str(robot.SCENE_XML))
    ground = ter.add_to_spec(spec)
    model = spec.compile()
    from mujoco.mjx._src.collision_driver import geom_pairs

    pairs = [tuple(sorted(g[:2])) for g in geom_pairs(model)]
    toes = [model.geom(n).id for n in robot.TOE_LINKS]
    expected = {tuple(sorted((t, model.geom(g).id))) for t in toes for g in ground}
    assert sorted(pairs) == sorted(expected)
    # Contact slots: one per pair with a plane or a box, four per toe-hfield pair.
    contact = mjx.make_data(mjx.put_model(model, impl="jax"), impl="jax")._impl.contact
    assert len(contact.dist) == per_pair * len(expected)


def test_a_written_scene_is_the_envs_model(tmp_path):
    cfg = {"kind": "rough", "rough": {"relief": 0.03}}
    written = mujoco.MjModel.from_xml_path(str(laikago.write_scene(cfg, tmp_path / "rough.xml")))
    built = terrain.build(_config({"terrain": cfg})["terrain"]).model()
    assert (written.ngeom, written.nhfield) == (built.ngeom, 1)
    np.testing.assert_allclose(written.hfield_data, built.hfield_data, atol=1e-6)  # MJCF prints 6 digits
    np.testing.assert_allclose(written.hfield_size, built.hfield_size)


def test_a_policy_file_carries_its_terrain_and_replays_on_it(tmp_path):
    import validate_pybullet

    config = laikago.default_config()
    config.terrain.kind, config.terrain.rough.relief = "rough", 0.03
    spec = policy_file.task_spec(config)
    path = policy_file.save(tmp_path / "rough.npz", zero_actor_params(), spec)
    _, replayed = validate_pybullet.load_policy(path)
    _, evaluated = robustness.load_policy(path)
    for cfg in (replayed, evaluated):
        assert cfg["terrain"]["kind"] == "rough" and cfg["terrain"]["rough"]["relief"] == 0.03
    # The observation and action stay the paper's; a spec that says otherwise is refused.
    assert (spec["obs_size"], spec["action_size"]) == (37, 12)
    spec["obs_layout"] = {**spec["obs_layout"], "height_scan": [37, 40]}
    bad = policy_file.save(tmp_path / "scan.npz", zero_actor_params(), spec)
    for load in (validate_pybullet.load_policy, robustness.load_policy):
        with pytest.raises(policy_file.PolicyFileError, match="obs_layout"):
            load(bad)


# --- MJX and PyBullet on each terrain ------------------------------------------------------------
def _support(toe_xyz, ground, tan):
    """Heights of the toe centres above the ground under them, less the radius a resting sphere has
    there (r / cos of the surface's slope)."""
    return toe_xyz[..., 2] - ground - robot.TOE_RADIUS * math.sqrt(1 + tan**2)


@pytest.mark.parametrize("which", ["steps", "slope"])
def test_each_terrain_steps_in_mjx_with_the_toes_supported_on_it(which, steps_env, slope_env):
    functions = {"steps": steps_env, "slope": slope_env}[which]
    env = functions[0]
    state, done = _zero_steps(functions, 25)
    data = state.pipeline_state
    assert not done.any() and np.isfinite(np.asarray(data.qpos)).all()
    toes = np.asarray(data.xpos[:, env._toe_body_ids])
    ground = env.terrain.height(toes[..., :2])
    tan = env.terrain.slope_tan
    gap = _support(toes, ground, tan)
    touching = gap < robot.CONTACT_MARGIN
    assert touching.sum(axis=1).min() >= 2  # standing on the terrain
    # Resting on it, not sunk into it: MuJoCo's soft contact lets a toe sink up to about 12 mm during
    # the gait on the flat floor too.
    assert gap.min() > -0.015
    if which == "steps":
        assert (ground[touching] > 0.01).any()  # some toe stands on the box
    else:
        assert (np.abs(ground[touching]) > 0.01).all()  # every toe on the incline
    base = np.asarray(data.qpos[:, :3])
    assert (base[:, 2] - env.terrain.height(base[:, :2]) > 0.40).all()
    _assert_contacts(state.obs[:, 24:28], toes[..., 2] - ground)


def _assert_contacts(observed, heights):
    """The observation's contacts are the toe heights above the local ground against the flat-ground
    threshold (away from the threshold itself, where float32 and float64 may differ)."""
    heights = np.asarray(heights)
    clear = np.abs(heights - robot.TOE_RADIUS - robot.CONTACT_MARGIN) > 1e-5
    np.testing.assert_array_equal(np.asarray(observed)[clear], robot.foot_contacts(heights)[clear])


def test_the_moved_rough_terrain_supports_the_toes_in_mjx(randomized, randomized_start):
    """The perturbed env: toes rest on the hfield where its episode moved it (`terrain.shift`),
    not where it lies unmoved (0.08 m relief)."""
    env, _, step = randomized
    state = randomized_start
    for _ in range(RANDOM_EPISODE - 2):  # before the first push and the episode's end
        state = step(state, jnp.zeros((NUM_RANDOM, 12)))
    assert not np.asarray(state.done).any()
    data = state.pipeline_state
    toes = np.asarray(data.xpos[:, env._toe_body_ids])
    offset = np.asarray(data.userdata[:, env.perturbations.layout["terrain_offset"]])[:, None]
    gap = _support(toes, env.terrain.height(toes[..., :2], offset), 0.0)
    # Masses up to 1.2 times, just dropped from the spawn height: a little deeper than on the plane.
    assert (gap < robot.CONTACT_MARGIN).sum(axis=1).min() >= 2 and gap.min() > -0.02
    unmoved = _support(toes, env.terrain.height(toes[..., :2]), 0.0)
    assert np.abs(unmoved).max() > 0.02  # the shift matters on this course


@pytest.mark.parametrize("name", ["rough", "steps", "slope"])
def test_each_terrain_steps_in_pybullet_from_the_same_data(name):
    overrides = {"steps": STEPS_CFG, "slope": SLOPE_CFG, "rough": {"terrain": {**TERRAINS["rough"],
                                                                               "rough": {"relief": 0.08, "flat_start": 0.0}}}}[name]
    with LaikagoBullet(_config(overrides)) as sim:
        sim.reset(0)
        for _ in range(25):
            obs, _, done, _ = sim.step(np.zeros(12))
            assert not done
        states = sim._p.getLinkStates(sim.body, sim.toes, computeForwardKinematics=1, physicsClientId=sim.client)
        toes = np.array([s[4] for s in states])
        ground = sim.ground_height(toes[:, :2])
        gap = _support(toes, ground, sim.terrain.slope_tan)
        assert (gap < robot.CONTACT_MARGIN).sum() >= 2 and gap.min() > -0.006  # PyBullet's soft contact sinks more
        np.testing.assert_array_equal(obs[24:28], toes[:, 2] - ground < robot.TOE_RADIUS + robot.CONTACT_MARGIN)


# --- perturbations -------------------------------------------------------------------------------
def test_randomised_parameters_land_in_the_batched_model(randomized, randomized_start):
    env = randomized[0]
    perturb = env.perturbations
    data = randomized_start.pipeline_state
    fields = jax.tree.map(np.asarray, jax.vmap(env.randomized_fields)(data))
    params = {k: np.asarray(v) for k, v in jax.vmap(perturb.params)(data.userdata).items()}
    m = env.mj_model
    contact, ground = env._contact_geoms, env._ground_geoms
    others = np.setdiff1d(np.arange(m.ngeom), contact)
    for i in range(NUM_RANDOM):
        f = params["friction"][i, 0]
        assert 0.4 <= f <= 1.0
        np.testing.assert_allclose(fields["geom_friction"][i, contact, 0], f)
        np.testing.assert_array_equal(fields["geom_friction"][i, others], m.geom_friction[others].astype(np.float32))
        scale = params["mass_scale"][i]
        assert ((0.8 <= scale) & (scale <= 1.2)).all()
        np.testing.assert_allclose(fields["body_mass"][i, 1:], m.body_mass[1:] * scale, rtol=1e-6)
        np.testing.assert_allclose(fields["body_inertia"][i, 1:], m.body_inertia[1:] * scale[:, None], rtol=1e-6)
        assert fields["body_subtreemass"][i, 1] == pytest.approx(fields["body_mass"][i].sum(), rel=1e-6)
        chassis = env._base_body_id
        offset = fields["body_ipos"][i, chassis] - m.body_ipos[chassis]
        assert (np.abs(offset) <= 0.03).all() and np.abs(offset).max() > 0
        strength = params["strength"][i]
        np.testing.assert_allclose(fields["actuator_gainprm"][i, :, 0], robot.KP * params["kp_scale"][i] * strength, rtol=1e-6)
        np.testing.assert_allclose(fields["actuator_biasprm"][i, :, 1], -fields["actuator_gainprm"][i, :, 0])
        np.testing.assert_allclose(fields["actuator_biasprm"][i, :, 2], -robot.KD * params["kd_scale"][i] * strength, rtol=1e-6)
        moved = fields["geom_pos"][i, ground, :2] - m.geom_pos[ground, :2]
        np.testing.assert_allclose(moved, np.broadcast_to(params["terrain_offset"][i], moved.shape), atol=1e-6)
        assert params["action_delay"][i, 0] in (0, 1, 2)
        assert 20 <= params["push_interval"][i, 0] <= 30
    # One draw per env: no two envs alike.
    assert len(np.unique(params["friction"])) == NUM_RANDOM
    # The reset's centre of mass is the randomised model's.
    com = np.asarray(data.subtree_com[:, env._base_body_id])
    assert len(np.unique(com[:, 2].round(6))) == NUM_RANDOM


def test_draws_hold_for_an_episode_and_are_redrawn_with_a_fresh_start(randomized, randomized_start):
    env, _, step = randomized
    state = randomized_start
    drawn = np.asarray(state.pipeline_state.userdata[:, env.perturbations.layout["friction"]])
    for i in range(RANDOM_EPISODE):
        state = step(state, jnp.zeros((NUM_RANDOM, 12)))
        now = np.asarray(state.pipeline_state.userdata[:, env.perturbations.layout["friction"]])
        ended = np.asarray(state.done) > 0
        np.testing.assert_array_equal(now[~ended], drawn[~ended])
    assert np.asarray(state.info["truncation"]).all()  # every episode reached its 8 steps
    assert not np.isin(now, drawn).any()  # the next episodes drew anew


def test_fixed_start_states_keep_each_envs_draws(randomized):
    """Brax's AutoResetWrapper restarts an env from its first pipeline state, whose userdata holds
    the draws: with fixed starts each env keeps one draw, as DomainRandomizationVmapWrapper would."""
    env = randomized[0]
    wrapped = wrap_for_training(env, RANDOM_EPISODE, "fixed")
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(3), NUM_RANDOM))
    first = state.info["first_pipeline_state"].userdata
    np.testing.assert_array_equal(np.asarray(first), np.asarray(state.pipeline_state.userdata))
    assert len(np.unique(np.asarray(first[:, env.perturbations.layout["friction"]]))) == NUM_RANDOM


def _with_userdata(state, slot, values):
    ps = state.pipeline_state
    return state.replace(pipeline_state=ps.replace(userdata=ps.userdata.at[:, slot].set(values)))


def test_a_push_changes_the_base_velocity_by_the_requested_amount(randomized, randomized_start):
    env, _, step = randomized
    layout = env.perturbations.layout
    interval = randomized_start.pipeline_state.userdata[:, layout["push_interval"]]
    action = jnp.zeros((NUM_RANDOM, 12))
    # The physics does not read the step count: a step due a push and one not due start alike.
    pushed = step(_with_userdata(randomized_start, layout["steps"], interval - 1), action)
    calm = step(_with_userdata(randomized_start, layout["steps"], interval), action)
    kick = np.asarray(pushed.pipeline_state.qvel[:, :3] - calm.pipeline_state.qvel[:, :3])
    np.testing.assert_allclose(np.linalg.norm(kick[:, :2], axis=1), PUSH, rtol=1e-5)
    np.testing.assert_allclose(kick[:, [0, 2]], 0.0, atol=1e-6)  # lateral to +x, horizontal
    np.testing.assert_allclose(np.asarray(pushed.info["push"]), kick[:, :2], atol=1e-6)
    np.testing.assert_array_equal(np.asarray(calm.info["push"]), 0.0)
    np.testing.assert_array_equal(np.asarray(pushed.pipeline_state.qpos), np.asarray(calm.pipeline_state.qpos))


def test_a_push_in_pybullet_changes_the_base_velocity_by_the_requested_amount():
    import copy

    config = _config({"push": RANDOM_CFG["push"]})
    with LaikagoBullet(config) as sim:
        sim.reset(0)
        for _ in range(3):
            sim.step(np.zeros(12))
        p, c = sim._p, sim.client
        interval = int(sim.episode["push_interval"][0])
        saved = p.saveState(physicsClientId=c), copy.deepcopy(sim._rng), sim.time
        velocities = []
        for steps in (interval - 1, interval):
            p.restoreState(saved[0], physicsClientId=c)
            sim._rng, sim.time, sim.steps = copy.deepcopy(saved[1]), saved[2], steps
            sim.step(np.zeros(12))
            velocities.append(np.array(p.getBaseVelocity(sim.body, physicsClientId=c)[0]))
        kick = velocities[0] - velocities[1]
        assert np.linalg.norm(kick[:2]) == pytest.approx(PUSH, rel=1e-6)
        assert abs(kick[0]) < 1e-9 and abs(kick[2]) < 1e-9
        np.testing.assert_allclose(sim.last_push, 0.0)  # the second step was not due


def test_action_delay_applies_the_action_of_delay_steps_ago(randomized, randomized_start):
    env, _, step = randomized
    layout = env.perturbations.layout
    state = _with_userdata(randomized_start, layout["action_delay"], jnp.ones((NUM_RANDOM, 1)))
    t0 = np.asarray(state.pipeline_state.time)
    a = jnp.full((NUM_RANDOM, 12), 0.8)
    state = step(state, a)
    expected = np.clip(robot.sdk_to_urdf(robot.trajectory_generator(t0[:, None], env._generator)), *robot.urdf_joint_limits())
    np.testing.assert_allclose(np.asarray(state.pipeline_state.ctrl), expected, atol=1e-5)  # zero before the first
    t1 = np.asarray(state.pipeline_state.time)
    state = step(state, -a)
    target = robot.trajectory_generator(t1[:, None], env._generator) + env.config.action_scale * 0.8
    np.testing.assert_allclose(np.asarray(state.pipeline_state.ctrl),
                               np.clip(robot.sdk_to_urdf(target), *robot.urdf_joint_limits()), atol=1e-5)
    # PyBullet: the same rule.
    with LaikagoBullet(_config({"randomize": {"action_delay": (1, 1)}})) as sim:
        sim.reset(0)
        first = sim.targets(np.full(12, 0.8))
        np.testing.assert_allclose(first, np.clip(robot.sdk_to_urdf(robot.trajectory_generator(0.0, sim.generator)),
                                                  sim.joint_lower, sim.joint_upper))
        second = sim.targets(np.zeros(12))
        np.testing.assert_allclose(second, np.clip(robot.sdk_to_urdf(robot.trajectory_generator(0.0, sim.generator)
                                                                     + sim.action_scale * 0.8), sim.joint_lower, sim.joint_upper))


def test_observation_noise_has_the_configured_spread(randomized, randomized_start):
    env, _, step = randomized
    state, noise = randomized_start, []
    for _ in range(6):
        state = step(state, jnp.zeros((NUM_RANDOM, 12)))
        clean = robot.urdf_to_sdk(np.asarray(state.pipeline_state.qpos[:, 7:]))
        noise.append(np.asarray(state.obs[:, :12]) - clean)
        toes = np.asarray(state.pipeline_state.xpos[:, env._toe_body_ids])
        heights = toes[..., 2] - env.terrain.height(toes[..., :2], np.asarray(
            state.pipeline_state.userdata[:, env.perturbations.layout["terrain_offset"]])[:, None])
        _assert_contacts(state.obs[:, 24:28], heights)  # no noise on contacts
    assert np.std(noise) == pytest.approx(0.01, rel=0.2)


def test_pybullet_refuses_what_it_cannot_reproduce():
    with pytest.raises(NotImplementedError, match=r"'randomize\.com_offset'"):
        LaikagoBullet(_config({"randomize": {"com_offset": 0.02}}))


def test_pybullet_draws_masses_friction_and_gains_per_episode():
    overrides = {"randomize": {k: RANDOM_CFG["randomize"][k] for k in ("friction", "mass_scale", "kp_scale", "strength")}}
    with LaikagoBullet(_config(overrides)) as sim:
        nominal = LaikagoBullet(_config())
        try:
            nominal_masses = nominal.masses.copy()
        finally:
            nominal.close()
        sim.reset(1)
        p, c = sim._p, sim.client
        scale = dict(zip(sim.perturbations.body_names[1:], sim.episode["mass_scale"]))
        by_name = {robot.BASE_LINK: -1, **{p.getJointInfo(sim.body, j, physicsClientId=c)[12].decode(): j
                                           for j in range(p.getNumJoints(sim.body, physicsClientId=c))}}
        order = [-1] + sim.links
        names = {v: k for k, v in by_name.items()}
        np.testing.assert_allclose(sim.masses, nominal_masses * np.array([scale[names[i]] for i in order]), rtol=1e-9)
        friction = p.getDynamicsInfo(sim.ground[0], -1, physicsClientId=c)[1]
        assert friction == pytest.approx(sim.episode["friction"][0])
        np.testing.assert_allclose(sim.kp, robot.KP * sim.episode["kp_scale"] * sim.episode["strength"])
        first = sim.episode["friction"][0]
        sim.reset(2)
        assert sim.episode["friction"][0] != first


# --- the robustness evaluation -------------------------------------------------------------------
@pytest.fixture(scope="module")
def zero_policy(tmp_path_factory):
    path = tmp_path_factory.mktemp("policy") / "zero.npz"
    return policy_file.save(path, zero_actor_params(), policy_file.task_spec(laikago.default_config()))


def _trace(n, distance, y, com):
    trace = {k: [0.0] * n for k in robot.METRIC_NAMES}
    trace["forward_distance"] = list(np.linspace(0, distance, n))
    trace["y_deviation"] = [y] * n
    trace["com_height"] = list(0.45 + com * np.sin(np.linspace(0, 3, n)))
    return trace


def test_success_criteria_adapt_the_walking_standard():
    config = _config()
    walk = _trace(600, 6.5, 0.1, 0.01)
    drift = _trace(600, 6.5, 0.5, 0.01)
    bounce = _trace(600, 6.5, 0.1, 0.05)
    short = _trace(300, 6.5, 0.1, 0.01)
    judge = robustness.judge
    assert judge(walk, config, "walking", 600)["success"]
    assert not judge(drift, config, "walking", 600)["success"] and judge(drift, config, "survival_distance", 600)["success"]
    assert not judge(bounce, config, "walking", 600)["success"] and judge(bounce, config, "terrain", 600)["success"]
    assert not any(judge(short, config, c, 600)["success"] for c in robustness.CRITERIA)
    # On a slope the band is also measured from the ground under the base.
    slope = _config({"terrain": {"kind": "slope", "slope": {"angle": 5.0, "start": 0.0}}})
    climb = _trace(600, 6.5, 0.0, 0.0)
    climb["com_height"] = list(0.45 + np.tan(np.radians(5.0)) * np.asarray(climb["forward_distance"]))
    judged = judge(climb, slope, "terrain", 600)
    assert judged["com_band"] > 0.5 and judged["com_band_ground"] < 1e-9


def test_robustness_runs_end_to_end_on_a_tiny_matrix(zero_policy, flat, slope_env, tmp_path):
    conditions = {"flat": robustness.Condition({}, "walking"),
                  "slope": robustness.Condition(SLOPE_CFG, "terrain")}
    result = robustness.evaluate({"zero": zero_policy, "again": zero_policy}, conditions, episodes=2, steps=4,
                                 log=lambda *_: None)
    cells = result["cells"]
    assert {(c["condition"], c["policy"], c["sim"]) for c in cells} == {
        (k, p, s) for k in conditions for p in ("zero", "again") for s in robustness.SIMS}
    for c in cells:
        assert c["episodes"] == 2
        assert c["survival_rate"] == 1.0  # the generator's gait stands 4 steps
        assert c["success_rate"] == 0.0  # and has not walked 6 m
    paths = robustness.write_outputs(result, tmp_path)
    assert len((tmp_path / "robustness.csv").read_text().strip().splitlines()) == 1 + len(cells)
    assert "| slope | terrain |" in (tmp_path / "robustness.md").read_text()
    import matplotlib.pyplot as plt

    assert plt.imread(paths[2]).ndim == 3
    assert len(json.loads((tmp_path / "robustness.json").read_text())["episodes"]["slope/zero/pybullet"]) == 2


def test_robustness_command_line(zero_policy, flat, tmp_path, capsys):
    out = tmp_path / "out"
    assert robustness.main(["--policy", f"A={zero_policy}", "--policy", str(zero_policy), "--episodes", "2",
                            "--steps", "3", "--conditions", "flat", "--sim", "mjx", "pybullet", "--out", str(out)]) == 0
    rows = (out / "robustness.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 2 * 2 and any(",zero," in r for r in rows) and any(",A," in r for r in rows)
    with pytest.raises(SystemExit):
        robustness.main(["--policy", str(zero_policy), "--out", str(out), "--conditions", "lava"])

    # cells evaluated apart join one table: the PyBullet cells of a run beside a fresh MJX one
    merged_out = tmp_path / "merged"
    assert robustness.main(["--merge", str(out / "robustness.json"), "--policy", f"B={zero_policy}", "--episodes", "2",
                            "--steps", "3", "--conditions", "flat", "--sim", "mjx", "--out", str(merged_out)]) == 0
    merged_rows = (merged_out / "robustness.csv").read_text().strip().splitlines()
    assert merged_rows[:5] == rows and merged_rows[5].startswith("flat,walking,B,mjx,2,")
    table = (merged_out / "robustness.md").read_text()
    assert "A (pybullet)" in table and "B (mjx)" in table
    merged_json = json.loads((merged_out / "robustness.json").read_text())
    assert list(merged_json["conditions"]) == ["flat"]
    episodes = merged_json["episodes"]
    assert sorted(episodes) == ["flat/A/mjx", "flat/A/pybullet", "flat/B/mjx", "flat/zero/mjx", "flat/zero/pybullet"]
    # a cell twice, a name already merged, or a file that is not one are refused with the file named
    assert robustness.main(["--merge", str(out / "robustness.json"), str(out / "robustness.json"),
                            "--out", str(tmp_path / "twice")]) == 2
    assert robustness.main(["--merge", str(out / "robustness.json"), "--policy", f"A={zero_policy}",
                            "--out", str(tmp_path / "same_name")]) == 2
    assert robustness.main(["--merge", str(out / "robustness.csv"), "--out", str(tmp_path / "csv")]) == 2
    err = capsys.readouterr().err
    assert "flat/A/mjx is in an earlier file too" in err and "--policy A: a merged file has cells" in err
    assert f"--merge {out / 'robustness.csv'}: cannot read it" in err
    with pytest.raises(SystemExit):
        robustness.main(["--out", str(tmp_path / "nothing")])


def test_retd3_trains_on_the_named_robust_config_and_exports_its_env(tmp_path):
    # `--env-config robust` at toy size: the whole robust env (rough ground, 4 solver iterations,
    # the randomised model, noise and pushes) trains RE-TD3 without a non-finite step, the run stores
    # the resolved config, and the policy file carries the terrain the replay rebuilds.
    import train
    from retd3_jax import envs

    run = tmp_path / "robust"
    code = train.main(["--algo", "retd3", "--env-config", "robust", "--num-envs", "4", "--buffer-size", "2000",
                       "--batch-size", "32", "--learning-starts", "64", "--hidden", "16", "16", "--total-steps", "192",
                       "--steps-per-chunk", "16", "--eval-every", "192", "--eval-episodes", "1",
                       "--checkpoint-every", "192", "--no-progress", "--logdir", str(tmp_path), "--run-name", run.name])
    assert code == 0
    saved = json.loads((run / "config.json").read_text())["env"]
    assert saved == envs.resolved_config(**envs.NAMED_CONFIGS["robust"])
    assert saved["solver"]["iterations"] == 4 and saved["terrain"]["kind"] == "rough"
    with (run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert rows and all(float(r["step_nonfinite"]) == 0.0 for r in rows if r.get("step_nonfinite"))
    assert all(math.isfinite(float(r["critic_loss"])) for r in rows if r.get("critic_loss"))
    _, replayed = robustness.load_policy(run / "policy.npz")
    assert replayed["terrain"] == saved["terrain"] and replayed["push"]["direction"] == "any"
