"""The LaikagoWalk task in PyBullet: pybullet's own Laikago URDF, driven exactly as the MJX env drives
the MJCF, for replaying exported policies in the paper's simulator (`validate_pybullet.py`).

Everything that defines the task (joint order, SDK<->URDF conventions, PD gains, torque limit, time
step, substeps, gravity, friction, joint ranges, the trajectory generator, the observation) comes
from `retd3_jax.robot`; the episode settings (noise, reward weights and scales, termination) come
from an env config, normally the one recorded in a policy file's spec. The simulation runs in NumPy
and PyBullet only; the terrain and the perturbations come from the same definitions as the MJX
env's (`retd3_jax.envs.terrain`, `retd3_jax.envs.randomize`): the same height grid through
`p.GEOM_HEIGHTFIELD`, the same boxes, the same per-episode draws and pushes (from NumPy's generator,
so the same distributions, not the same numbers). What PyBullet lacks: `randomize.com_offset`
(PyBullet reports the base's centre-of-mass frame, and this class reads it as the link frame).

The one thing deliberately *not* matched is the physics engine: PyBullet's soft toe contacts
(stiffness 30000, damping 1000, from the URDF), its sequential-impulse solver and its explicit PD
torques, against MuJoCo's constraint solver with `implicitfast` actuators. That difference is what
the replay measures (docs/sim2sim.md).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from retd3_jax import robot

METRIC_NAMES = robot.METRIC_NAMES


def home_qpos() -> np.ndarray:
    """The MJCF keyframe `home` (base position, w-x-y-z quaternion, 12 URDF joint angles)."""
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(robot.SCENE_XML))
    return np.array(model.key("home").qpos, dtype=np.float64)


def urdf_path() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / robot.URDF_RELPATH


def as_dict(config: Any) -> dict[str, Any]:
    return config.to_dict() if hasattr(config, "to_dict") else dict(config)


class LaikagoBullet:
    """One Laikago on a flat plane in its own PyBullet client.

    `reset()` returns the first observation; `step(action)` returns (obs, reward, done, metrics) with
    the MJX env's per-step metrics. `config` is a LaikagoWalk env config (dict or ConfigDict).

    `linear_damping` / `angular_damping`: Bullet gives every multibody 0.04 by default; the MJCF has no
    damping at all, so the default here is 0 (docs/sim2sim.md measures what the 0.04 changes).
    """

    def __init__(
        self,
        config: Any,
        gui: bool = False,
        linear_damping: float = 0.0,
        angular_damping: float = 0.0,
        joint_limits: bool = True,
        solver_iterations: int | None = None,
    ):
        import pybullet as p

        self._p = p
        cfg = as_dict(config)
        self.config = cfg
        self.sim_dt = float(cfg["sim_dt"])
        self.n_substeps = int(cfg["n_substeps"])
        self.dt = self.sim_dt * self.n_substeps
        self.action_scale = float(cfg["action_scale"])
        self.init_joint_noise = float(cfg["init_joint_noise"])
        self.generator = {k: float(v) for k, v in dict(cfg["generator"]).items()}
        self.reward_cfg = dict(cfg["reward"])
        self.termination = dict(cfg["termination"])
        direction = np.asarray(self.reward_cfg["direction"], dtype=np.float64)
        self.direction = direction / np.linalg.norm(direction)
        self.home = home_qpos()
        self.joint_lower, self.joint_upper = robot.urdf_joint_limits()
        from ml_collections import config_dict

        from retd3_jax.envs import laikago, randomize, terrain

        # The whole config, new groups at their defaults where `config` predates them.
        full = config_dict.ConfigDict(laikago.resolved_config(_plain(cfg)))
        self.terrain = terrain.build(full.terrain)
        self.perturbations = randomize.Perturbations(full, _mjcf_body_names())
        if self.perturbations.com_offset > 0:
            raise NotImplementedError("LaikagoWalk config 'randomize.com_offset' is not supported in PyBullet "
                                      "(set it to 0 for a PyBullet replay)")
        self.noise_std = self.perturbations.noise_std().astype(np.float64)
        # The nominal episode until `reset` draws one.
        self.episode: dict[str, np.ndarray] = {}
        self._rng = np.random.default_rng(0)
        self.history = np.zeros((self.perturbations.delay[1], robot.ACTION_SIZE))
        self.last_push = np.zeros(2)
        self._options = dict(
            linear_damping=linear_damping, angular_damping=angular_damping, joint_limits=joint_limits,
            solver_iterations=solver_iterations,
        )
        self.gui = gui
        if gui and sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            # PyBullet's GUI calls exit(1) from C when it cannot open a window: refuse before that.
            raise RuntimeError("--gui needs a display (DISPLAY is not set); use --frames DIR to render offscreen")
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        if self.client < 0:
            raise RuntimeError("could not connect to PyBullet" + (" (GUI needs a display)" if gui else ""))
        self._build()

    # --- world ---------------------------------------------------------------------------------
    def _build(self) -> None:
        """Load ground and robot afresh, so no contact cache or solver warm start leaks between episodes."""
        p, c = self._p, self.client
        import pybullet_data

        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -robot.GRAVITY, physicsClientId=c)
        params = dict(fixedTimeStep=self.sim_dt, numSubSteps=0)
        if self._options["solver_iterations"] is not None:
            params["numSolverIterations"] = int(self._options["solver_iterations"])
        p.setPhysicsEngineParameter(physicsClientId=c, **params)
        self.ground = []
        if self.terrain.floor:
            self.ground.append(p.loadURDF(str(Path(pybullet_data.getDataPath()) / "plane.urdf"), physicsClientId=c))
        self.ground += add_terrain(p, c, self.terrain, self.terrain_offset())
        self.plane = self.ground[0]
        # No flags: PyBullet's Laikago envs load it this way (inertias recomputed from the collision
        # shapes, which the MJCF copies; no self-collision).
        self.body = p.loadURDF(str(urdf_path()), self.home[:3].tolist(), [0, 0, 0, 1], physicsClientId=c)

        by_joint, by_link = {}, {}
        for j in range(p.getNumJoints(self.body, physicsClientId=c)):
            info = p.getJointInfo(self.body, j, physicsClientId=c)
            by_joint[info[1].decode()] = j
            by_link[info[12].decode()] = j
        missing = [n for n in robot.JOINT_NAMES if n not in by_joint] + [n for n in robot.TOE_LINKS if n not in by_link]
        if missing:
            raise RuntimeError(f"{urdf_path()} lacks {missing}")
        self.joints = [by_joint[n] for n in robot.JOINT_NAMES]
        self.toes = [by_link[n] for n in robot.TOE_LINKS]
        self.links = sorted(by_link.values())
        self._link_of = {robot.BASE_LINK: -1, **by_link}

        episode = self.episode
        friction = float(episode["friction"][0]) if "friction" in episode else robot.FRICTION
        for ground in self.ground:
            # PyBullet multiplies the two bodies' frictions (the toes keep 1.0), MuJoCo takes the
            # larger: the MJX env sets toes and ground alike, so both give `friction`.
            p.changeDynamics(ground, -1, lateralFriction=friction, physicsClientId=c)
        if "mass_scale" in episode:
            for name, scale in zip(self.perturbations.body_names[1:], episode["mass_scale"]):
                link = self._link_of[name]
                info = p.getDynamicsInfo(self.body, link, physicsClientId=c)
                p.changeDynamics(self.body, link, mass=info[0] * scale,
                                 localInertiaDiagonal=(np.asarray(info[2]) * scale).tolist(), physicsClientId=c)
        self.masses = np.array(
            [p.getDynamicsInfo(self.body, i, physicsClientId=c)[0] for i in [-1] + self.links], dtype=np.float64
        )
        one = np.ones(robot.NUM_JOINTS)
        strength = episode.get("strength", one)
        self.kp = robot.KP * episode.get("kp_scale", one) * strength
        self.kd = robot.KD * episode.get("kd_scale", one) * strength

        for link in [-1] + self.links:
            p.changeDynamics(
                self.body, link, linearDamping=self._options["linear_damping"],
                angularDamping=self._options["angular_damping"], physicsClientId=c,
            )
        for toe in self.toes:
            # Stiffness, damping and the friction anchor stay as the URDF sets them (the paper's contact).
            p.changeDynamics(self.body, toe, lateralFriction=robot.FRICTION, physicsClientId=c)
        if self._options["joint_limits"]:
            # The URDF's joints are continuous; the MJCF limits them to the paper's ranges.
            for j, lo, hi in zip(self.joints, self.joint_lower, self.joint_upper):
                p.changeDynamics(self.body, j, jointLowerLimit=lo, jointUpperLimit=hi, physicsClientId=c)
        # Bullet's default velocity motors would otherwise hold every joint with a hidden torque.
        p.setJointMotorControlArray(
            self.body, self.joints, p.VELOCITY_CONTROL, forces=[0.0] * robot.NUM_JOINTS, physicsClientId=c
        )

    def terrain_offset(self) -> np.ndarray | None:
        return self.episode.get("terrain_offset")

    def ground_height(self, xy: np.ndarray) -> np.ndarray:
        return self.terrain.height(np.asarray(xy, dtype=np.float64), self.terrain_offset(), np)

    def close(self) -> None:
        if self.client is not None and self.client >= 0:
            try:
                self._p.disconnect(physicsClientId=self.client)
            except self._p.error:
                pass
            self.client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --- state ---------------------------------------------------------------------------------
    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        states = self._p.getJointStates(self.body, self.joints, physicsClientId=self.client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def base_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Base position, w-x-y-z quaternion, world linear velocity (the chassis' inertial frame is its
        link frame, so PyBullet's base COM pose is the MJCF free joint's pose)."""
        p, c = self._p, self.client
        pos, quat_xyzw = p.getBasePositionAndOrientation(self.body, physicsClientId=c)
        lin_vel, _ = p.getBaseVelocity(self.body, physicsClientId=c)
        x, y, z, w = quat_xyzw
        return np.array(pos), np.array([w, x, y, z]), np.array(lin_vel)

    def toe_heights(self) -> np.ndarray:
        """Toe-centre heights above the ground under each toe (above the floor on flat ground)."""
        states = self._p.getLinkStates(self.body, self.toes, computeForwardKinematics=1, physicsClientId=self.client)
        toes = np.array([s[4] for s in states])
        return toes[:, 2] if self.terrain.flat else toes[:, 2] - self.ground_height(toes[:, :2])

    def com_height(self) -> float:
        """Whole-robot centre of mass height, as MuJoCo's subtree_com of the chassis."""
        p, c = self._p, self.client
        base = p.getBasePositionAndOrientation(self.body, physicsClientId=c)[0][2]
        links = p.getLinkStates(self.body, self.links, computeForwardKinematics=1, physicsClientId=c)
        z = np.array([base] + [s[0][2] for s in links])
        return float(self.masses @ z / self.masses.sum())

    def observation(self, lin_acc_world: np.ndarray) -> np.ndarray:
        q, qd = self.joint_state()
        pos, quat, _ = self.base_state()
        obs = robot.build_observation(q, qd, self.toe_heights(), pos, quat, lin_acc_world, np)
        if self.perturbations.noise:
            obs = obs + self.noise_std * self._rng.standard_normal(obs.shape)
        return obs.astype(np.float32)

    # --- episode -------------------------------------------------------------------------------
    def initial_joint_angles(self, rng: np.random.Generator) -> np.ndarray:
        """`home` plus the env's uniform per-joint noise, clipped to the joint ranges (the MJX reset rule)."""
        noise = self.init_joint_noise
        joints = self.home[7:] + rng.uniform(-noise, noise, robot.NUM_JOINTS)
        return np.clip(joints, self.joint_lower, self.joint_upper)

    def reset(self, rng: np.random.Generator | int | None = None, joint_angles: np.ndarray | None = None) -> np.ndarray:
        """Start an episode from `home`; joint angles given (URDF convention) or drawn from `rng`. The
        episode's randomised parameters, pushes and observation noise come from `rng` after that."""
        rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        if joint_angles is None:
            joint_angles = self.initial_joint_angles(rng)
        joint_angles = np.asarray(joint_angles, dtype=np.float64)
        perturb = self.perturbations
        self.episode = perturb.draw_numpy(rng) if perturb.n_uniform else {}
        self._rng = rng
        self.history = np.zeros((perturb.delay[1], robot.ACTION_SIZE))
        self.last_push = np.zeros(2)
        p, c = self._p, self.client
        self._build()
        w, x, y, z = self.home[3:7]
        base = self.home[:3].copy()
        for j, angle in zip(self.joints, joint_angles):
            p.resetJointState(self.body, j, float(angle), 0.0, physicsClientId=c)
        if not self.terrain.flat:
            # The MJX reset's rule: the toe over the highest ground touches it.
            p.resetBasePositionAndOrientation(self.body, base.tolist(), [x, y, z, w], physicsClientId=c)
            toes = np.array([s[4] for s in p.getLinkStates(self.body, self.toes, computeForwardKinematics=1,
                                                             physicsClientId=c)])
            base[2] += float(np.max(self.ground_height(toes[:, :2])))
        p.resetBasePositionAndOrientation(self.body, base.tolist(), [x, y, z, w], physicsClientId=c)
        p.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        self.time = 0.0
        self.steps = 0
        pos, _, _ = self.base_state()
        self.start_xy = pos[:2].copy()
        return self.observation(np.zeros(3))

    def pd_torque(self, target_urdf: np.ndarray, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """The MJCF position actuator's law, applied explicitly: kp (q* - q) - kd qdot, clipped (the
        episode's gains where `randomize` draws them)."""
        return np.clip(self.kp * (target_urdf - q) - self.kd * qd, -robot.TORQUE_LIMIT, robot.TORQUE_LIMIT)

    def targets(self, action: np.ndarray) -> np.ndarray:
        """Policy action -> clipped URDF joint targets, as `LaikagoWalk.step` computes its ctrl
        (delayed by the episode's `action_delay` steps where that is drawn)."""
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        if len(self.history):
            stacked = np.concatenate([action[None], self.history])
            action = stacked[int(self.episode["action_delay"][0])]
            self.history = stacked[:-1]
        target_sdk = robot.trajectory_generator(self.time, self.generator, np) + self.action_scale * action
        return np.clip(robot.sdk_to_urdf(target_sdk, np), self.joint_lower, self.joint_upper)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, dict[str, float]]:
        p, c = self._p, self.client
        target = self.targets(action)
        pos0, _, vel0 = self.base_state()
        energy = 0.0
        for _ in range(self.n_substeps):
            q, qd = self.joint_state()
            torque = self.pd_torque(target, q, qd)
            # The MJX env's rule: torque over the substep times the velocity at its start.
            energy += float(np.sum(np.abs(torque * qd))) * self.sim_dt
            p.setJointMotorControlArray(self.body, self.joints, p.TORQUE_CONTROL, forces=torque.tolist(), physicsClientId=c)
            p.stepSimulation(physicsClientId=c)
        self.time += self.dt
        self.steps += 1
        if self.perturbations.push_on:
            # After the physics, as in the MJX env.
            interval = float(self.episode["push_interval"][0])
            kick = self.perturbations.push_kick(self._rng.random(2), self.steps, interval, self.direction, np)
            self.last_push = kick
            if np.any(kick):
                lin, ang = p.getBaseVelocity(self.body, physicsClientId=c)
                p.resetBaseVelocity(self.body, (np.asarray(lin) + [kick[0], kick[1], 0.0]).tolist(), ang, physicsClientId=c)

        pos, quat, vel = self.base_state()
        q, qd = self.joint_state()
        finite = bool(np.all(np.isfinite(pos)) and np.all(np.isfinite(quat)) and np.all(np.isfinite(q)) and np.all(np.isfinite(qd)))
        lin_acc = (vel - vel0) / self.dt
        obs = self.observation(lin_acc)
        rpy = robot.quat_to_rpy(quat, np)
        step = pos[:2] - pos0[:2]
        progress, lateral = (float(v) for v in robot.along_across(self.direction, step))
        terms = {k: float(v) for k, v in robot.reward_terms(progress, lateral, rpy[0], rpy[1], energy, self.reward_cfg,
                                                            self.dt).items()}
        base_height = pos[2] if self.terrain.flat else pos[2] - float(self.ground_height(pos[:2]))
        fell = bool(robot.has_fallen(base_height, rpy[0], rpy[1], self.termination))
        if not finite:
            terms = dict.fromkeys(terms, 0.0)
        reward = sum(terms.values())
        forward_distance, y_deviation = (float(v) for v in robot.along_across(self.direction, pos[:2]))
        metrics = {
            **terms,
            "forward_velocity": progress / self.dt,
            "energy": energy,
            "com_height": self.com_height(),
            "y_deviation": y_deviation,
            "forward_distance": forward_distance,
            "fell": float(fell),
            "nonfinite": float(not finite),
        }
        return obs, float(reward), fell or not finite, metrics

    # --- pictures ------------------------------------------------------------------------------
    def render(self, width: int = 480, height: int = 360) -> np.ndarray:
        """An RGB frame from a camera following the base, with the software renderer (works headless)."""
        p, c = self._p, self.client
        pos, _, _ = self.base_state()
        view = p.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=[float(pos[0]), float(pos[1]), 0.3], distance=1.4, yaw=30.0, pitch=-20.0, roll=0.0,
            upAxisIndex=2, physicsClientId=c,
        )
        proj = p.computeProjectionMatrixFOV(fov=60.0, aspect=width / height, nearVal=0.05, farVal=20.0, physicsClientId=c)
        renderer = p.ER_BULLET_HARDWARE_OPENGL if self.gui else p.ER_TINY_RENDERER
        _, _, rgba, _, _ = p.getCameraImage(width, height, view, proj, renderer=renderer, physicsClientId=c)
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[..., :3]


def add_terrain(p, client: int, terrain, offset: np.ndarray | None = None) -> list[int]:
    """The static bodies of a non-flat `retd3_jax.envs.terrain.Terrain` (moved by `offset` in x, y):
    its height grid as one `GEOM_HEIGHTFIELD`, its boxes as `GEOM_BOX`es. Returns their body ids."""
    shift = np.zeros(3) if offset is None else np.array([offset[0], offset[1], 0.0])
    bodies = []
    if terrain.heights is not None:
        h = terrain.heights
        ny, nx = h.shape
        # PyBullet splits every cell along its (x0, y1)-(x1, y0) diagonal, MuJoCo along (x0, y0)-(x1, y1):
        # the grid turned by 90 degrees about z gives the same triangles. Local row a runs along world
        # y, local column b against world x; PyBullet centres the grid between its lowest and highest point.
        local = h[:, ::-1].T
        shape = p.createCollisionShape(p.GEOM_HEIGHTFIELD, meshScale=[terrain.cell, terrain.cell, 1.0],
                                       heightfieldData=local.reshape(-1).tolist(), numHeightfieldRows=ny,
                                       numHeightfieldColumns=nx, physicsClientId=client)
        centre = [terrain.x0 + 0.5 * terrain.cell * (nx - 1), terrain.y0 + 0.5 * terrain.cell * (ny - 1),
                  0.5 * (h.min() + h.max())]
        bodies.append(p.createMultiBody(0, shape, basePosition=(np.array(centre) + shift).tolist(),
                                        baseOrientation=[0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)],
                                        physicsClientId=client))
    for box in terrain.boxes:
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=box[3:6].tolist(), physicsClientId=client)
        pitch = float(box[6])
        bodies.append(p.createMultiBody(0, shape, basePosition=(box[:3] + shift).tolist(),
                                        baseOrientation=[0.0, np.sin(pitch / 2), 0.0, np.cos(pitch / 2)],
                                        physicsClientId=client))
    return bodies


def _mjcf_body_names() -> list[str]:
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(robot.SCENE_XML))
    return [model.body(i).name for i in range(model.nbody)]


def _plain(config: dict[str, Any]) -> dict[str, Any]:
    return {k: _plain(v) if isinstance(v, dict) else v for k, v in config.items()}


def summarize(trace: dict[str, list[float]], dt: float, steps_requested: int) -> dict[str, Any]:
    """Per-episode figures from per-step metrics (one list per METRIC_NAMES entry, one value per step)."""
    n = len(trace["energy"])
    arr = {k: np.asarray(v, dtype=np.float64) for k, v in trace.items()}
    fell_steps = np.flatnonzero(arr["fell"] > 0.5)
    bad_steps = np.flatnonzero(arr["nonfinite"] > 0.5)
    ended = np.concatenate([fell_steps, bad_steps])
    end = int(ended.min()) + 1 if len(ended) else None
    com = arr["com_height"]
    distance = float(arr["forward_distance"][-1]) if n else 0.0
    return {
        "steps": n,
        "steps_requested": steps_requested,
        "survived": end is None,
        "fell": len(fell_steps) > 0,
        "nonfinite": len(bad_steps) > 0,
        "fell_at_step": end,
        "fell_at_time": None if end is None else end * dt,
        "return": float(sum(arr[k].sum() for k in ("reward_velocity", "reward_orientation", "reward_energy"))),
        "reward_velocity": float(arr["reward_velocity"].sum()),
        "reward_orientation": float(arr["reward_orientation"].sum()),
        "reward_energy": float(arr["reward_energy"].sum()),
        "forward_distance": distance,
        "forward_speed": distance / (n * dt) if n else 0.0,
        "com_mean": float(com.mean()) if n else float("nan"),
        "com_min": float(com.min()) if n else float("nan"),
        "com_max": float(com.max()) if n else float("nan"),
        "com_band": float(com.max() - com.min()) if n else float("nan"),
        "y_max_abs": float(np.abs(arr["y_deviation"]).max()) if n else 0.0,
        "y_final": float(arr["y_deviation"][-1]) if n else 0.0,
        "energy": float(arr["energy"].sum()),
        "energy_per_step": float(arr["energy"].mean()) if n else 0.0,
    }


def run_episode(reset, step, policy, steps: int, on_step=None) -> tuple[dict[str, list[float]], float]:
    """Drive `policy` (obs -> action) through one episode of a reset()/step() simulator for up to
    `steps` control steps, stopping at the first fall. Returns the per-step metric lists and the
    wall time. `on_step(i, metrics)` is called after every step (frames, GUI pacing)."""
    import time

    trace = {k: [] for k in METRIC_NAMES}
    start = time.perf_counter()
    obs = reset()
    for i in range(steps):
        obs, _, done, metrics = step(policy(obs))
        for k in METRIC_NAMES:
            trace[k].append(float(metrics[k]))
        if on_step is not None:
            on_step(i, metrics)
        if done:
            break
    return trace, time.perf_counter() - start


def zero_actor_params(obs_size: int = robot.OBS_SIZE, action_size: int = robot.ACTION_SIZE, hidden: tuple[int, ...] = (256, 256)) -> dict:
    """A Flax-shaped actor tree with every weight zero: tanh(0) = 0, so it plays the bare generator gait."""
    sizes = (obs_size, *hidden, action_size)
    mlp = {}
    for i, (a, b) in enumerate(zip(sizes, sizes[1:])):
        name = "out" if i == len(sizes) - 2 else f"hidden_{i}"
        mlp[name] = {"kernel": np.zeros((a, b), np.float32), "bias": np.zeros((b,), np.float32)}
    return {"params": {"mlp": mlp}}


__all__ = ["LaikagoBullet", "METRIC_NAMES", "add_terrain", "home_qpos", "run_episode", "summarize", "urdf_path",
           "zero_actor_params"]
