"""LaikagoWalk: the paper's gait task, on flat ground by default, as a Brax-API MJX environment.

Observation (37): 12 joint angles, 12 joint velocities (SDK/motor convention), 4 binary foot
contacts, base position, roll/pitch/yaw, base linear acceleration (base frame). Action (12) in
[-1, 1]: residual joint-angle targets, times `action_scale` rad, added to an open-loop trot
(`robot.trajectory_generator`) and tracked by the MJCF's PD position actuators. A zero action
walks the generator's own gait.

Reward, in the paper's form: r = w_v * s_v * r_v + w_o * s_o * r_o + w_e * s_e * r_e, with
r_v the base's forward progress along the desired direction during the step (m; by default
capped at 0.6 m/s and less the metres moved sideways, two deviations from the paper), r_o = 1 -
tan(0.16 (roll^2 + pitch^2)), r_e = -(motor energy spent in the step, J). The per-term unit
scales s_* make walking beat standing still; docs/model.md has the measurements.

The env is Markov in MuJoCo's data alone (generator phase from `data.time`; progress and
acceleration from the state before the step; an episode's randomised model and perturbation state
in `data.userdata`), so Brax's auto-reset, which swaps in the first pipeline state but keeps
`info`, resets everything that matters.

Beyond the paper, all off by default (docs/terrain.md): `terrain` (rough heightfield, low steps,
slope: `retd3_jax.envs.terrain`), and `randomize`, `obs_noise`, `push` (domain randomisation and
perturbations: `retd3_jax.envs.randomize`). Observation and action stay the paper's 37 and 12.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from ml_collections import config_dict
from mujoco import mjx

from retd3_jax import robot
from retd3_jax.envs import randomize, terrain
from retd3_jax.envs.bounded_solver import fixed_trip_step, with_bounded_loop

METRIC_NAMES = robot.METRIC_NAMES
# Each guarded iteration is traced into the step (bounded_solver.py): beyond this the compile grows for no gain.
MAX_SOLVER_ITERATIONS = 50


def default_config() -> config_dict.ConfigDict:
    return config_dict.create(
        sim_dt=robot.SIM_DT,
        n_substeps=robot.SUBSTEPS,
        episode_length=robot.EPISODE_STEPS,
        # rad of residual per unit of action. Near the generator's 0.08 rad swing the policy stays
        # close to the motion prior: 0.25 learned slower and into bounds, 0.05 walked with the
        # smallest COM band (docs/training.md, "Residual range and reward shaping").
        action_scale=0.05,
        init_joint_noise=0.05,  # rad, uniform, on each joint at reset
        # Hz. At 3 Hz the learned walk gets its speed from cadence rather than longer, bouncier
        # steps: COM band 3.9 cm against 6.0-6.6 cm at 2 Hz (docs/training.md, "Generator cadence").
        generator=config_dict.create(frequency=3.0, swing_amplitude=0.08, knee_lift=0.3),
        reward=config_dict.create(
            # The paper's weights.
            velocity_weight=0.3,
            orientation_weight=0.5,
            energy_weight=0.2,
            # Unit scales: r_v per metre of progress (500/m = 1 per 0.1 m/s at 50 Hz), r_e per joule.
            velocity_scale=500.0,
            orientation_scale=1.0,
            energy_scale=0.1,
            # Deviations from the paper's r_v (robot.reward_terms; docs/model.md): its unbounded,
            # drift-blind progress term learns a 2.4 m/s bound that wanders metres off the line.
            # Both 0 give the paper's r_v.
            velocity_cap=0.6,  # m/s; progress beyond cap * dt in a step earns nothing more
            drift_penalty=1.0,  # progress lost per metre moved sideways
            direction=(1.0, 0.0),
        ),
        # Both measured from the ground under the base on uneven terrain.
        termination=config_dict.create(min_base_height=0.25, max_tilt=0.8),
        # MJX's constraint solver (Newton). More iterations converge further at a cost per step
        # (docs/model.md, "Solver"); the scene's own settings by default. loop: robot.SOLVER_LOOPS.
        solver=config_dict.create(iterations=robot.SOLVER_ITERATIONS, ls_iterations=robot.SOLVER_LS_ITERATIONS,
                                  cone=robot.FRICTION_CONE, loop="auto"),
        # The toe-ground contact's MuJoCo solref: (time constant s, damping ratio), or (-stiffness,
        # -damping). Stiffer than MuJoCo's default (0.02, 1) by default: it brings MJX's gait speed and
        # COM height to PyBullet's (docs/sim2sim.md, "Contact and solver variants").
        contact=config_dict.create(solref=robot.TOE_SOLREF),
        terrain=terrain.default_config(),
        **randomize.default_configs(),
    )


def _apply_overrides(config: config_dict.ConfigDict, overrides: dict[str, Any], prefix: str = "") -> None:
    for key, value in overrides.items():
        if key not in config:
            raise KeyError(f"unknown LaikagoWalk config key '{prefix}{key}'; valid: {sorted(config.keys())}")
        if isinstance(config[key], config_dict.ConfigDict):
            if not isinstance(value, dict):
                raise TypeError(f"config key '{prefix}{key}' is a group; pass a dict, got {value!r}")
            _apply_overrides(config[key], value, prefix=f"{prefix}{key}.")
        else:
            try:
                config[key] = value
            except TypeError as e:  # ConfigDict keeps each field's type: 2.0 for an integer, say
                raise TypeError(f"LaikagoWalk config '{prefix}{key}' must be of type {type(config[key]).__name__}, "
                                f"got {value!r}") from e


# Named override sets, for `--env-config NAME`. robust: the config the robustness goals were met
# with (docs/terrain.md, "Training on it"): MuJoCo's default toe contact (0.02, 1), which it was
# trained and measured under, a residual range that can catch a push, 6 cm bumps shifted per
# episode, the randomised model PyBullet can reproduce, observation noise and pushes to 1.2 m/s in
# any direction.
# newton2_soft: the cheaper MJX model that PyBullet agrees with less (2 Newton iterations, MuJoCo's
# default toe contact; docs/model.md), which the ablations and benchmarks in docs/ that say so ran under.
# paper_reward: the paper's r_v (progress only, unbounded) at our unit scales: no velocity cap, no
# drift penalty (docs/model.md, "Return ceilings").
NAMED_CONFIGS: dict[str, dict[str, Any]] = {
    "newton2_soft": robot.MODEL_BEFORE_OPTIONS,
    "paper_reward": {"reward": {"velocity_cap": 0.0, "drift_penalty": 0.0}},
    "robust": {
        "action_scale": 0.25,
        "solver": {"iterations": 4, "ls_iterations": 10},
        "contact": {"solref": [0.02, 1.0]},
        "terrain": {"kind": "rough", "shift": 1.0, "rough": {"relief": 0.06}},
        "randomize": {"friction": [0.4, 1.0], "mass_scale": [0.9, 1.1], "kp_scale": [0.9, 1.1],
                      "kd_scale": [0.8, 1.2], "action_delay": [0, 1]},
        "obs_noise": {"joint_angles": 0.01, "joint_velocities": 0.1, "base_rpy": 0.02},
        "push": {"magnitude": [0.0, 1.2], "interval": [1.0, 3.0], "direction": "any"},
    },
}


def _built_config(start: config_dict.ConfigDict | None, *changes: dict[str, Any]) -> config_dict.ConfigDict:
    """`start` (default: `default_config()`) with each of `changes` applied in turn, validated."""
    config = (start or default_config()).copy_and_resolve_references()
    for change in changes:
        _apply_overrides(config, change)
    _validate(config)
    return config


def resolved_config(base: dict[str, Any] | None = None, **overrides: Any) -> dict[str, Any]:
    """The whole config that `LaikagoWalk(**base, then **overrides)` runs under, validated, as plain
    JSON-able data.

    A run directory stores this rather than the overrides, so that a run resumed or replayed after a
    default changed keeps the env it was trained in.
    """
    return json.loads(_built_config(None, base or {}, overrides).to_json())


def _check_finite(config: config_dict.ConfigDict, prefix: str = "") -> None:
    """Every number finite: NaN passes the range checks of `_validate`."""
    for key, value in config.items():
        if isinstance(value, config_dict.ConfigDict):
            _check_finite(value, f"{prefix}{key}.")
        elif any(isinstance(v, float) and not np.isfinite(v) for v in np.ravel(np.asarray(value, dtype=object))):
            raise ValueError(f"LaikagoWalk config '{prefix}{key}' must be finite, got {value}")


def _validate(config: config_dict.ConfigDict) -> None:
    _check_finite(config)
    positive = {
        "sim_dt": config.sim_dt,
        "n_substeps": config.n_substeps,
        "episode_length": config.episode_length,
        "generator.frequency": config.generator.frequency,
        "termination.max_tilt": config.termination.max_tilt,
    }
    for name, value in positive.items():
        if not value > 0:
            raise ValueError(f"LaikagoWalk config '{name}' must be positive, got {value}")
    for name in ("velocity_cap", "drift_penalty"):
        if not config.reward[name] >= 0:
            raise ValueError(f"LaikagoWalk config 'reward.{name}' must be >= 0, got {config.reward[name]}")
    if config.action_scale < 0 or config.init_joint_noise < 0:
        raise ValueError("LaikagoWalk 'action_scale' and 'init_joint_noise' must be >= 0")
    # tan(0.16 * (roll^2 + pitch^2)) has its pole at roll^2 + pitch^2 = pi / 0.32 = 9.8; a fall must
    # end the episode before the orientation reward reaches the floor that keeps it off the pole.
    if 2 * config.termination.max_tilt**2 >= robot.ORIENTATION_TILT2_FLOOR:
        raise ValueError(
            f"termination.max_tilt={config.termination.max_tilt} rad lets the orientation reward approach its pole"
        )
    if len(config.reward.direction) != 2 or np.linalg.norm(config.reward.direction) == 0:
        raise ValueError(f"reward.direction must be a non-zero 2-vector, got {config.reward.direction}")
    for key in ("iterations", "ls_iterations"):
        value = config.solver[key]
        if not (isinstance(value, (int, np.integer)) and not isinstance(value, bool) and 1 <= value <= MAX_SOLVER_ITERATIONS):
            raise ValueError(f"LaikagoWalk config 'solver.{key}' must be an integer in [1, {MAX_SOLVER_ITERATIONS}], got {value!r}")
    if config.solver.cone not in robot.FRICTION_CONES:
        raise ValueError(f"LaikagoWalk config 'solver.cone' must be one of {list(robot.FRICTION_CONES)}, "
                         f"got {config.solver.cone!r}")
    if config.solver.loop not in robot.SOLVER_LOOPS:
        raise ValueError(f"LaikagoWalk config 'solver.loop' must be one of {list(robot.SOLVER_LOOPS)}, "
                         f"got {config.solver.loop!r}")
    solref = tuple(config.contact.solref)
    timeconst_ok = len(solref) == 2 and solref[0] >= 2 * config.sim_dt and solref[1] > 0
    direct_ok = len(solref) == 2 and solref[0] < 0 and solref[1] <= 0
    if not (timeconst_ok or direct_ok):
        # MuJoCo would silently raise a time constant below two time steps to two time steps.
        raise ValueError(f"LaikagoWalk config 'contact.solref' must be (time constant >= 2 sim_dt = {2 * config.sim_dt:g} s, "
                         f"damping ratio > 0) or (-stiffness < 0, -damping <= 0), got {list(solref)}")
    terrain.validate(config.terrain)
    randomize.validate(config)


def solver_loop(solver: config_dict.ConfigDict) -> str:
    """"fixed" or "early_exit": how the env runs the constraint solver's loop (robot.SOLVER_LOOPS).
    The same physics to float rounding either way (tests/test_bounded_solver.py); only the speed differs."""
    if solver.loop != "auto":
        return solver.loop
    return "fixed" if solver.iterations <= robot.FIXED_LOOP_MAX_ITERATIONS else "early_exit"


class LaikagoWalk(Env):
    """Flat-ground gait learning for the Laikago, 600-step episodes (the episode limit is applied by
    Brax's EpisodeWrapper: `retd3_jax.envs.wrap_for_training`)."""

    def __init__(self, config: config_dict.ConfigDict | None = None, **overrides: Any):
        self._config = cfg = _built_config(config, overrides)

        mj_model = mujoco.MjModel.from_xml_path(str(robot.SCENE_XML))
        body_names = [mj_model.body(i).name for i in range(mj_model.nbody)]
        self.terrain = terrain.build(cfg.terrain)
        self.perturbations = perturb = randomize.Perturbations(cfg, body_names)
        ground = ["floor"]
        if not self.terrain.flat or perturb.size:
            # The terrain's geoms, and userdata slots for an episode's draws (randomize.py).
            spec = mujoco.MjSpec.from_file(str(robot.SCENE_XML))
            ground = self.terrain.add_to_spec(spec)
            spec.nuserdata = perturb.size
            mj_model = spec.compile()
        mj_model.opt.timestep = cfg.sim_dt
        mj_model.opt.iterations = cfg.solver.iterations
        mj_model.opt.ls_iterations = cfg.solver.ls_iterations
        mj_model.opt.cone = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL,
                             "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}[cfg.solver.cone]
        toe_geoms = [mj_model.geom(n).id for n in robot.TOE_LINKS]
        ground_geoms = [mj_model.geom(n).id for n in ground]
        # Both sides of the contact, so MuJoCo's mixing of the two geoms' solref leaves it as given.
        mj_model.geom_solref[toe_geoms + ground_geoms] = np.asarray(cfg.contact.solref, dtype=np.float64)
        self.mj_model = mj_model
        self._mjx_model = mjx.put_model(mj_model, impl="jax")
        self._n_substeps = int(cfg.n_substeps)

        home = mj_model.key("home")
        self._home_qpos = jnp.asarray(home.qpos)
        self._joint_lower, self._joint_upper = (jnp.asarray(v) for v in robot.urdf_joint_limits())
        self._toe_body_ids = np.array([mj_model.body(n).id for n in robot.TOE_LINKS])
        self._base_body_id = mj_model.body(robot.BASE_LINK).id
        self._ground_geoms = np.array(ground_geoms)
        self._contact_geoms = np.array(toe_geoms + ground_geoms)
        # subtree[i, j] = 1 where body j lies in body i's subtree (for body_subtreemass).
        subtree = np.eye(mj_model.nbody)
        for j in range(mj_model.nbody - 1, 0, -1):
            subtree[mj_model.body_parentid[j]] += subtree[j]
        self._subtree = np.minimum(subtree, 1.0)
        self._noise_std = jnp.asarray(perturb.noise_std())
        self.solver_loop = solver_loop(cfg.solver)
        base = self._mjx_model
        if perturb.model_randomised:
            # The episode's model fields are inputs of the step rather than constants of it.
            def step(fields, data):
                return mjx.step(base.tree_replace(fields), data)

            self._mjx_step = with_bounded_loop(step, int(base.opt.iterations)) if self.solver_loop == "fixed" else step
        elif self.solver_loop == "fixed":
            # The same physics as mjx.step, without the solver's host round trips on a GPU.
            fixed = fixed_trip_step(base)
            self._mjx_step = lambda fields, data: fixed(data)
        else:
            self._mjx_step = lambda fields, data: mjx.step(base, data)
        self._generator = {k: float(v) for k, v in cfg.generator.items()}
        direction = np.asarray(cfg.reward.direction, dtype=np.float32)
        self._direction = jnp.asarray(direction / np.linalg.norm(direction))
        # Each is traced once per env and reused wherever it is called (init, the training chunk,
        # the evaluation, under any vmap): tracing the MJX step is most of the lowering time, which
        # no compilation cache saves (docs/benchmarks.md, "Where the compile time goes").
        self._traced_reset = jax.jit(self._reset)
        self._traced_step = jax.jit(self._step)

    # --- Brax Env API -------------------------------------------------------------------------
    @property
    def config(self) -> config_dict.ConfigDict:
        return self._config

    @property
    def observation_size(self) -> int:
        return robot.OBS_SIZE

    @property
    def action_size(self) -> int:
        return robot.ACTION_SIZE

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        return self._config.sim_dt * self._n_substeps

    @property
    def mjx_model(self) -> mjx.Model:
        return self._mjx_model

    def reset(self, rng: jax.Array) -> State:
        return self._traced_reset(rng)

    def step(self, state: State, action: jax.Array) -> State:
        return self._traced_step(state, action)

    def _reset(self, rng: jax.Array) -> State:
        rng, noise_key = jax.random.split(rng)
        noise = self._config.init_joint_noise
        joints = self._home_qpos[7:] + jax.random.uniform(noise_key, (robot.NUM_JOINTS,), minval=-noise, maxval=noise)
        joints = jnp.clip(joints, self._joint_lower, self._joint_upper)
        qpos = self._home_qpos.at[7:].set(joints)
        data = mjx.make_data(self._mjx_model, impl="jax").replace(qpos=qpos, ctrl=joints)
        perturb = self.perturbations
        model = self._mjx_model
        if perturb.size:
            rng, draw_key = jax.random.split(rng)
            params = perturb.params_from_uniform(jax.random.uniform(draw_key, (perturb.n_uniform,)), jnp)
            data = data.replace(userdata=perturb.userdata(params))
            model = model.tree_replace(self.randomized_fields(data))
        # Positions only (no collision, no constraint solve): auto-reset runs this every control step
        # in every env, and mjx.step recomputes the rest from qpos/qvel (tests/test_env.py checks the
        # trajectory equals one started from a full mjx.forward).
        data = mjx.com_pos(model, mjx.kinematics(model, data))
        if not self.terrain.flat:
            # The start may lie over bumps, a box or the incline (a moved terrain, a course that
            # starts under the robot): the toe over the highest ground touches it, the others hang
            # above theirs.
            lift = jnp.max(self.ground_height(data.xpos[self._toe_body_ids, :2], data))
            data = mjx.com_pos(model, mjx.kinematics(model, data.replace(qpos=data.qpos.at[2].add(lift))))
        zero = jnp.zeros(())
        obs = self._observation(data, jnp.zeros(3))
        info = {"rng": rng}
        if perturb.noise:
            info["rng"], key = jax.random.split(rng)
            obs = obs + self._noise_std * jax.random.normal(key, obs.shape)
        if perturb.push_on:
            info["push"] = jnp.zeros(2)
        metrics = {name: zero for name in METRIC_NAMES}
        metrics["com_height"] = data.subtree_com[self._base_body_id, 2]
        return State(data, obs, zero, zero, metrics, info)

    def _step(self, state: State, action: jax.Array) -> State:
        cfg = self._config
        perturb = self.perturbations
        before = state.pipeline_state
        action = jnp.clip(action, -1.0, 1.0)
        userdata = before.userdata
        if perturb.delay[1] > 0:
            action, userdata = perturb.delayed_action(userdata, action)
        target_sdk = self.generator_targets(before.time) + cfg.action_scale * action
        ctrl = robot.sdk_to_urdf(target_sdk, jnp)
        ctrl = jnp.clip(ctrl, self._joint_lower, self._joint_upper)
        data, energy = self._physics(before.replace(ctrl=ctrl, userdata=userdata), self.randomized_fields(before))

        finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel)) & jnp.isfinite(energy)
        # A blown-up state never leaves the env: keep the last good one, which auto-reset then replaces.
        data = jax.tree.map(lambda new, old: jnp.where(finite, new, old), data, before)
        energy = jnp.where(finite, energy, 0.0)

        info = state.info
        if perturb.needs_step_key:
            rng, noise_key, push_key = jax.random.split(info["rng"], 3)
            info = {**info, "rng": rng}
        if perturb.push_on:
            # After the physics, so the step's state carries exactly the kick (tests/test_terrain.py).
            steps_slot = perturb.layout["steps"]
            steps = data.userdata[steps_slot][0] + 1.0
            interval = data.userdata[perturb.layout["push_interval"]][0]
            kick = perturb.push_kick(jax.random.uniform(push_key, (2,)), steps, interval, self._direction, jnp)
            data = data.replace(qvel=data.qvel.at[:2].add(kick), userdata=data.userdata.at[steps_slot].set(steps))
            info = {**info, "push": kick}

        lin_acc = (data.qvel[:3] - before.qvel[:3]) / self.dt
        obs = self._observation(data, lin_acc)
        if perturb.noise:
            obs = obs + self._noise_std * jax.random.normal(noise_key, obs.shape)
        rpy = robot.quat_to_rpy(data.qpos[3:7], jnp)
        step = data.qpos[:2] - before.qpos[:2]
        progress, lateral = robot.along_across(self._direction, step, jnp)
        terms = robot.reward_terms(progress, lateral, rpy[0], rpy[1], energy, cfg.reward, self.dt, jnp)
        reward = jnp.where(finite, sum(terms.values()), 0.0)
        base_height = data.qpos[2]
        if not self.terrain.flat:
            base_height = base_height - self.ground_height(data.qpos[:2], data)
        fell = robot.has_fallen(base_height, rpy[0], rpy[1], cfg.termination)
        done = (fell | ~finite).astype(jnp.float32)
        forward_distance, y_deviation = robot.along_across(self._direction, data.qpos[:2], jnp)
        metrics = {
            **{k: jnp.where(finite, v, 0.0) for k, v in terms.items()},
            "forward_velocity": progress / self.dt,
            "energy": energy,
            "com_height": data.subtree_com[self._base_body_id, 2],
            "y_deviation": y_deviation,
            "forward_distance": forward_distance,
            "fell": fell.astype(jnp.float32),
            "nonfinite": (~finite).astype(jnp.float32),
        }
        # Metrics other wrappers put in (Brax's own training wrappers add some) are kept: the state's
        # pytree structure may not change from step to step under a scan.
        metrics = {**state.metrics, **metrics}
        return state.replace(pipeline_state=data, obs=obs, reward=reward, done=done, metrics=metrics, info=info)

    # --- pieces -------------------------------------------------------------------------------
    def generator_targets(self, time: jax.Array) -> jax.Array:
        """SDK joint targets of the open-loop trot at simulation time `time` (zero-action gait)."""
        return robot.trajectory_generator(time, self._generator, jnp)

    def randomized_fields(self, data: mjx.Data) -> dict[str, jax.Array]:
        """The episode's randomised `mjx.Model` fields (name -> array) drawn into `data.userdata` at
        reset; empty when nothing of the model is randomised. Vmapped over envs, the per-env batch."""
        perturb = self.perturbations
        if not perturb.model_randomised:
            return {}
        return perturb.model_fields(self._mjx_model, perturb.params(data.userdata), self._contact_geoms,
                                    self._ground_geoms, self._subtree, self._base_body_id)

    def ground_height(self, xy: jax.Array, data: mjx.Data) -> jax.Array:
        """Height of the ground under the points `xy` (..., 2), where this episode's terrain lies."""
        offset = None
        if "terrain_offset" in self.perturbations.param_sizes:
            offset = data.userdata[self.perturbations.layout["terrain_offset"]]
        return self.terrain.height(xy, offset, jnp)

    def _physics(self, data: mjx.Data, fields: dict[str, jax.Array]) -> tuple[mjx.Data, jax.Array]:
        """n_substeps of MJX; energy = sum |torque * joint velocity| * dt, the torque applied over a
        substep times the velocity at its start (the same rule the PyBullet replay uses)."""
        dt = self._config.sim_dt

        def substep(carry, _):
            data, energy = carry
            joint_velocity = data.qvel[6:]
            data = self._mjx_step(fields, data)
            energy = energy + jnp.sum(jnp.abs(data.actuator_force * joint_velocity)) * dt
            return (data, energy), None

        # The energy starts as a function of the data, not a constant: under vmap a constant carry
        # becomes batched after one step, and JAX then batches the whole MJX step a second time
        # (docs/benchmarks.md, "Where the compile time goes").
        (data, energy), _ = jax.lax.scan(substep, (data, 0.0 * data.time), None, length=self._n_substeps)
        return data, energy

    def _observation(self, data: mjx.Data, lin_acc_world: jax.Array) -> jax.Array:
        toes = data.xpos[self._toe_body_ids]
        toe_heights = toes[:, 2]
        if not self.terrain.flat:
            toe_heights = toe_heights - self.ground_height(toes[:, :2], data)
        return robot.build_observation(
            data.qpos[7:], data.qvel[6:], toe_heights, data.qpos[:3], data.qpos[3:7], lin_acc_world, jnp
        ).astype(jnp.float32)


def write_scene(terrain_config: dict[str, Any], path: str | Path) -> Path:
    """Save the whole MJCF scene (robot and heights inline, to the 6 digits MJCF prints) of the env's
    terrain group with the changes `terrain_config` (validated), to open in MuJoCo's viewer:
    `python -c "from retd3_jax.envs import laikago; laikago.write_scene({'kind': 'rough'}, 'rough.xml')"`."""
    spec = mujoco.MjSpec.from_file(str(robot.SCENE_XML))
    terrain.build(resolved_config({"terrain": dict(terrain_config)})["terrain"]).add_to_spec(spec)
    spec.compile()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(spec.to_xml())
    return path
