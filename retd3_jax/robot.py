"""Laikago constants and the pieces of the task both simulators share.

This module is the single source of truth for joint order, angle conventions, PD gains, time steps,
joint limits, the trajectory generator and the observation layout. The MJX env
(`retd3_jax.envs.laikago`), the URDF->MJCF converter and the PyBullet replay (`validate_pybullet.py`)
all import from here; nothing is copied by hand. Functions take an array module `xp` (numpy or
jax.numpy) so the same code runs in NumPy and under `jit`.

Values read off pybullet 3.2.7's Laikago files are marked (pybullet); see docs/model.md.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np

MODEL_DIR = Path(__file__).resolve().parent.parent / "models" / "laikago_mjcf"
SCENE_XML = MODEL_DIR / "scene.xml"
ROBOT_XML = MODEL_DIR / "laikago.xml"
URDF_RELPATH = "laikago/laikago_toes_zup.urdf"  # inside pybullet_data (pybullet)

LEGS = ("FR", "FL", "RR", "RL")
JOINT_NAMES = tuple(
    f"{leg}_{part}"
    for leg in LEGS
    for part in ("hip_motor_2_chassis_joint", "upper_leg_2_hip_motor_joint", "lower_leg_2_upper_leg_joint")
)
BASE_LINK = "chassis"
TOE_LINKS = tuple(f"toe{leg}" for leg in LEGS)
NUM_JOINTS = 12

# Motor (SDK) angles -> URDF angles: urdf = sdk * direction + offset (pybullet laikago_constants.py).
MOTOR_DIRECTIONS = np.array([-1, 1, 1, 1, 1, 1, -1, 1, 1, 1, 1, 1], dtype=np.float64)
MOTOR_OFFSETS = np.array([0.0, -0.6, 0.66] * 4, dtype=np.float64)

# The paper's Table 2 joint ranges, in the SDK convention, degrees. The paper prints the knee as
# -154.5..52.5; Unitree's own Laikago description gives -154.5..-52.5 (the minus sign dropped in
# the paper). We apply the Unitree reading: docs/model.md.
JOINT_LIMITS_SDK_DEG = {
    "hip": (-46.0, 46.0),
    "swing": (-60.0, 240.0),
    "knee": (-154.5, -52.5),
}
SDK_LOWER = np.radians(np.array([JOINT_LIMITS_SDK_DEG[p][0] for p in ("hip", "swing", "knee")] * 4))
SDK_UPPER = np.radians(np.array([JOINT_LIMITS_SDK_DEG[p][1] for p in ("hip", "swing", "knee")] * 4))

INIT_SDK_ANGLES = np.array([0.0, 0.67, -1.25] * 4, dtype=np.float64)  # (pybullet) standing pose
INIT_BASE_QUAT_WXYZ = np.array([1.0, 0.0, 0.0, 0.0])

# Dynamics and control (pybullet gains; time steps chosen for MJX, used by both simulators).
KP = 220.0
KD = 2.0
TORQUE_LIMIT = 100.0  # URDF <limit effort="100">
GRAVITY = 9.81
SIM_DT = 0.004
# The constraint solver of models/laikago_mjcf/scene.xml (Newton). A vmapped solver runs its full
# iteration count in every world; 4 iterations with the stiffer toe contact below match PyBullet's
# gait speed within 5 % (2 iterations: 17 %) at 8 % of the physics rate (docs/model.md).
SOLVER_ITERATIONS = 4
SOLVER_LS_ITERATIONS = 10
FRICTION_CONE = "pyramidal"
FRICTION_CONES = ("pyramidal", "elliptic")
# How the env runs the solver's loop (envs/bounded_solver.py): "fixed" runs every iteration in every
# world without the host round trip that MJX's early exit costs per iteration on a GPU; "early_exit"
# is MJX's own loop. Raw mjx.step at 4096 envs: fixed 1.17x early_exit at 2 iterations (H100),
# 0.79x at 4 (H200): "auto" takes fixed up to FIXED_LOOP_MAX_ITERATIONS (docs/benchmarks.md).
SOLVER_LOOPS = ("auto", "fixed", "early_exit")
FIXED_LOOP_MAX_ITERATIONS = 2
SUBSTEPS = 5  # physics steps per control step -> 50 Hz control
CONTROL_DT = SIM_DT * SUBSTEPS
EPISODE_STEPS = 600
TOE_RADIUS = 0.03
FRICTION = 1.0
TOE_SOLREF = (0.01, 1.0)  # toe-ground contact: 0.01 s time constant (MuJoCo's default 0.02), critically damped
# The MJX model of an env config stored (a run's config.json, a policy file's spec) before the env
# had the `solver` and `contact` options: it trained under these, and replays and resumes under them.
MODEL_BEFORE_OPTIONS = {"solver": {"iterations": 2, "ls_iterations": 6, "cone": "pyramidal"},
                        "contact": {"solref": [0.02, 1.0]}}
CONTACT_MARGIN = 0.005  # a toe counts as in contact when its sphere is within this of the floor

# Observation layout (37): name -> (start, stop).
OBS_LAYOUT = {
    "joint_angles": (0, 12),
    "joint_velocities": (12, 24),
    "foot_contacts": (24, 28),
    "base_position": (28, 31),
    "base_rpy": (31, 34),
    "base_linear_acceleration": (34, 37),
}
OBS_SIZE = 37
ACTION_SIZE = 12

# Per-step figures both simulators report (`state.metrics` in the MJX env).
METRIC_NAMES = (
    "reward_velocity",
    "reward_orientation",
    "reward_energy",
    "forward_velocity",
    "energy",
    "com_height",
    "y_deviation",
    "forward_distance",
    "fell",
    "nonfinite",
)


def sdk_to_urdf(sdk, xp=np):
    return sdk * xp.asarray(MOTOR_DIRECTIONS) + xp.asarray(MOTOR_OFFSETS)


def urdf_to_sdk(urdf, xp=np):
    return (urdf - xp.asarray(MOTOR_OFFSETS)) * xp.asarray(MOTOR_DIRECTIONS)


def urdf_joint_limits():
    """(lower, upper) of the paper's ranges mapped into URDF angles (a direction of -1 swaps ends)."""
    a, b = sdk_to_urdf(SDK_LOWER), sdk_to_urdf(SDK_UPPER)
    return np.minimum(a, b), np.maximum(a, b)


def quat_to_rpy(quat_wxyz, xp=np):
    """Roll, pitch, yaw (ZYX Tait-Bryan, as pybullet's getEulerFromQuaternion) of a w,x,y,z quaternion."""
    w, x, y, z = quat_wxyz[..., 0], quat_wxyz[..., 1], quat_wxyz[..., 2], quat_wxyz[..., 3]
    roll = xp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = xp.arcsin(xp.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = xp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return xp.stack([roll, pitch, yaw], axis=-1)


def rotate_world_to_body(quat_wxyz, vec, xp=np):
    """R(q)^T v: a world-frame vector expressed in the base frame."""
    w, u = quat_wxyz[..., :1], quat_wxyz[..., 1:]
    # Rotating by the conjugate quaternion: v' = v + 2w(v x -u) + 2(-u) x ((-u) x v)... written out:
    t = 2.0 * xp.cross(-u, vec)
    return vec + w * t + xp.cross(-u, t)


def trajectory_generator(t, params, xp=np):
    """Open-loop trot in SDK angles at time t (s): the motion prior the policy's residual is added to.

    Diagonal pairs FR+RL and FL+RR move in antiphase. Per leg, phase phi = 2*pi*f*t + offset;
    the swing joint sweeps the foot front/back with `swing_amplitude * cos(phi)` about the
    standing pose, and during the swing half (sin phi > 0) the knee flexes by
    `knee_lift * sin(phi)` to clear the ground; in stance the foot pushes backward.
    """
    leg_phase = xp.asarray([0.0, math.pi, math.pi, 0.0])  # FR, FL, RR, RL
    phi = 2.0 * math.pi * params["frequency"] * t + leg_phase
    swing = params["swing_amplitude"] * xp.cos(phi)
    lift = params["knee_lift"] * xp.maximum(xp.sin(phi), 0.0)
    zeros = xp.zeros_like(phi)
    delta = xp.stack([zeros, swing + 0.5 * lift, -lift], axis=-1).reshape(phi.shape[:-1] + (12,))
    return xp.asarray(INIT_SDK_ANGLES) + delta


# roll^2 + pitch^2 where the paper's r_o reaches 0 (tan = 1), half way to its pole at pi / 0.32 = 9.8.
ORIENTATION_TILT2_FLOOR = 0.25 * np.pi / 0.16


def orientation_reward(roll, pitch, xp=np):
    """The paper's r_o = 1 - tan(0.16 * (roll^2 + pitch^2)), held at 0 beyond ORIENTATION_TILT2_FLOOR.

    Live robots never get there (the fall rule ends an episode first, and LaikagoWalk refuses a
    max_tilt that would allow it); the floor is for the step that ends one: a single step can tip a
    robot far past the limit, and past the pole tan turns hugely positive (rpy reaches 12.3 rad^2).
    """
    return 1.0 - xp.tan(0.16 * xp.minimum(roll**2 + pitch**2, ORIENTATION_TILT2_FLOOR))


def along_across(direction, xy, xp=np):
    """(along, across) components of a planar vector in the frame of the unit `direction`.

    The one definition of progress / sideways drift (per step) and forward distance / y deviation
    (of a position) in both simulators; across is positive to the left of the direction.
    """
    return xp.dot(direction, xy), direction[0] * xy[1] - direction[1] * xy[0]


def reward_terms(progress, lateral, roll, pitch, energy, reward, dt, xp=np):
    """The paper's three weighted terms of one control step, in both simulators.

    progress / lateral: metres moved along / across the desired direction in the step; energy:
    joules spent in it; reward: the env config's `reward` group. Two deviations shape r_v, on by
    default and off at 0 (docs/model.md has the measurements behind them): with `velocity_cap` > 0 (m/s) progress beyond
    cap * dt earns nothing more, and `drift_penalty` > 0 subtracts that many metres of progress per
    metre moved sideways (the paper's r_v counts only progress, so drifting off the line was free).
    """
    if reward["velocity_cap"] > 0:
        progress = xp.minimum(progress, reward["velocity_cap"] * dt)
    velocity = progress - reward["drift_penalty"] * xp.abs(lateral)
    return {
        "reward_velocity": reward["velocity_weight"] * reward["velocity_scale"] * velocity,
        "reward_orientation": reward["orientation_weight"] * reward["orientation_scale"] * orientation_reward(roll, pitch, xp),
        "reward_energy": -reward["energy_weight"] * reward["energy_scale"] * energy,
    }


def has_fallen(base_height, roll, pitch, termination):
    """The fall (termination) rule of both simulators: base too low or tilted too far."""
    t = termination
    return (base_height < t["min_base_height"]) | (abs(roll) > t["max_tilt"]) | (abs(pitch) > t["max_tilt"])


def foot_contacts(toe_heights, xp=np):
    """Binary contact per toe from the toe-centre height above the floor (same rule in both simulators)."""
    return (toe_heights < TOE_RADIUS + CONTACT_MARGIN).astype(xp.float32)


def build_observation(joint_angles_urdf, joint_velocities_urdf, toe_heights, base_pos, base_quat_wxyz,
                      base_lin_acc_world, xp=np):
    """The paper's 37-value observation: joint angles and velocities in SDK (motor) convention,
    4 contacts, base position, roll/pitch/yaw, base linear acceleration in the base frame."""
    joint_angles = urdf_to_sdk(joint_angles_urdf, xp)
    joint_velocities = joint_velocities_urdf * xp.asarray(MOTOR_DIRECTIONS)
    return xp.concatenate(
        [
            joint_angles,
            joint_velocities,
            foot_contacts(toe_heights, xp),
            base_pos,
            quat_to_rpy(base_quat_wxyz, xp),
            rotate_world_to_body(base_quat_wxyz, base_lin_acc_world, xp),
        ],
        axis=-1,
    )


def with_model_before_options(env_config: dict) -> dict:
    """A stored env config with the model groups it predates (`MODEL_BEFORE_OPTIONS`) filled in."""
    return {**copy.deepcopy(MODEL_BEFORE_OPTIONS), **env_config}
