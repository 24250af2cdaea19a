"""Domain randomisation and perturbations of LaikagoWalk: all off by default, drawn per env and
per episode.

Three config groups of the env (`randomize`, `obs_noise`, `push`; `default_configs()`):

* `randomize`: model fields drawn at every reset, uniformly from [low, high]: the contact friction,
  each body's mass (inertia scaled with it), the chassis' centre of mass, the PD gains and the motor
  strength per joint, and an action delay of whole control steps. A range with low == high == the
  nominal value (the defaults) is off and costs nothing.
* `obs_noise`: Gaussian noise of a standard deviation per observation group, added to every
  observation.
* `push`: velocity kicks of the base, a horizontal change of `magnitude` m/s every `interval` s.

Where the draws live: in the episode's own MuJoCo data, `mjx.Data.userdata` (the model is given
`nuserdata` slots for them). `reset` draws them with the start state, and `step` builds the
episode's model from them (`Perturbations.model_fields` -> `mjx.Model.tree_replace`), so under
Brax's `VmapWrapper` every randomised field is a per-env batch, the same model pytree with a batch
axis on those fields that Brax's `DomainRandomizationVmapWrapper` passes with its `in_axes`.
Keeping them in the data rather than in a wrapper means the auto-reset wrappers of
`retd3_jax.envs.wrap_for_training` restart them with the start state and need no change: with
`--start-states fixed` (Brax's `AutoResetWrapper`) each env keeps its first episode's draw, which
is what `DomainRandomizationVmapWrapper` gives (one draw per env); with `--start-states fresh` every
episode draws anew. The same slots carry the episode's control-step count (for pushes) and the
last actions (for the delay), which therefore restart with the episode too.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from ml_collections import config_dict

from retd3_jax import robot

OBS_NOISE_GROUPS = ("joint_angles", "joint_velocities", "base_position", "base_rpy", "base_linear_acceleration")
PUSH_DIRECTIONS = ("any", "lateral")
MAX_DELAY = 2  # control steps


def default_configs() -> dict[str, config_dict.ConfigDict]:
    return {
        "randomize": config_dict.create(
            friction=(robot.FRICTION, robot.FRICTION),  # sliding friction of every toe contact
            mass_scale=(1.0, 1.0),  # factor on each body's mass and inertia, one draw per body
            com_offset=0.0,  # m, the chassis' centre of mass moved by U[-v, v] on each axis
            kp_scale=(1.0, 1.0),  # factor on each joint's position gain (nominal robot.KP)
            kd_scale=(1.0, 1.0),  # factor on each joint's damping gain (nominal robot.KD)
            strength=(1.0, 1.0),  # factor on each motor's PD torque (both gains)
            action_delay=(0, 0),  # control steps, an integer drawn from [low, high] per episode
        ),
        # Standard deviations, in the observation's units (rad, rad/s, m, rad, m/s^2). Foot
        # contacts stay exact.
        "obs_noise": config_dict.create(**{name: 0.0 for name in OBS_NOISE_GROUPS}),
        "push": config_dict.create(
            magnitude=(0.0, 0.0),  # m/s, horizontal velocity change of each push; (0, 0) is off
            interval=(2.0, 2.0),  # s, drawn per episode; pushes at interval, 2 interval, ...
            direction="any",  # "any": a uniform heading; "lateral": across reward.direction, either side
        ),
    }


def _pair(cfg, key: str, group: str, low: float, high: float = math.inf, integer: bool = False) -> tuple:
    value = tuple(cfg[key])
    ok = len(value) == 2 and low <= value[0] <= value[1] <= high
    if integer:
        ok = ok and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in value)
    if not ok:
        kind = "integers" if integer else "a range"
        raise ValueError(f"LaikagoWalk config '{group}.{key}' must be {kind} (low, high) with {low} <= low <= high"
                         f"{f' <= {high}' if high < math.inf else ''}, got {cfg[key]}")
    return value


def validate(config: config_dict.ConfigDict) -> None:
    """Raise ValueError naming the offending `randomize.*`, `obs_noise.*` or `push.*` key."""
    r = config.randomize
    for key in ("friction", "mass_scale", "kp_scale", "kd_scale", "strength"):
        low, _ = _pair(r, key, "randomize", 0.0)
        if key in ("friction", "mass_scale") and low <= 0:
            raise ValueError(f"LaikagoWalk config 'randomize.{key}' must have low > 0, got {r[key]}")
    if not r.com_offset >= 0:
        raise ValueError(f"LaikagoWalk config 'randomize.com_offset' must be >= 0, got {r.com_offset}")
    _pair(r, "action_delay", "randomize", 0, MAX_DELAY, integer=True)
    for name in OBS_NOISE_GROUPS:
        if not config.obs_noise[name] >= 0:
            raise ValueError(f"LaikagoWalk config 'obs_noise.{name}' must be >= 0, got {config.obs_noise[name]}")
    p = config.push
    _pair(p, "magnitude", "push", 0.0)
    lo, _ = _pair(p, "interval", "push", 0.0)
    if lo < config.sim_dt * config.n_substeps:
        raise ValueError(f"LaikagoWalk config 'push.interval' must be at least one control step "
                         f"({config.sim_dt * config.n_substeps} s), got {p.interval}")
    if p.direction not in PUSH_DIRECTIONS:
        raise ValueError(f"LaikagoWalk config 'push.direction' must be one of {list(PUSH_DIRECTIONS)}, got {p.direction!r}")


class Perturbations:
    """What a config's randomisation and perturbations need, decided once from the config.

    Per episode it draws `params` (name -> array): friction (1,), mass_scale (nbody - 1,), com_offset
    (3,), kp_scale / kd_scale / strength (12,), action_delay (1,), push_interval (1,, control steps),
    terrain_offset (2,); only those switched on. `layout` places them, then the step count and the
    action history, in `mjx.Data.userdata` (`size` slots).
    """

    def __init__(self, config: config_dict.ConfigDict, body_names: list[str] | None = None):
        r, dt = config.randomize, config.sim_dt * config.n_substeps
        self.dt = dt
        nominal = {"friction": robot.FRICTION, "mass_scale": 1.0, "kp_scale": 1.0, "kd_scale": 1.0, "strength": 1.0}
        self.ranges: dict[str, tuple[float, float]] = {
            k: (float(r[k][0]), float(r[k][1])) for k in nominal if tuple(r[k]) != (nominal[k], nominal[k])
        }
        self.com_offset = float(r.com_offset)
        self.delay = (int(r.action_delay[0]), int(r.action_delay[1]))
        self.noise = {k: float(config.obs_noise[k]) for k in OBS_NOISE_GROUPS if config.obs_noise[k] > 0}
        p = config.push
        self.push_magnitude = (float(p.magnitude[0]), float(p.magnitude[1]))
        self.push_on = self.push_magnitude[1] > 0
        self.push_interval = tuple(max(1, int(round(float(v) / dt))) for v in p.interval)
        self.push_direction = p.direction
        self.shift = float(config.terrain.shift)
        self.body_names = list(body_names or [])
        n_bodies = max(len(self.body_names) - 1, 0)  # no draw for the world body

        sizes = {"friction": 1, "mass_scale": n_bodies, "kp_scale": robot.NUM_JOINTS, "kd_scale": robot.NUM_JOINTS,
                 "strength": robot.NUM_JOINTS}
        self.param_sizes = {k: sizes[k] for k in self.ranges}
        if self.com_offset > 0:
            self.param_sizes["com_offset"] = 3
        if self.delay[1] > 0:
            self.param_sizes["action_delay"] = 1
        if self.push_on:
            self.param_sizes["push_interval"] = 1
        if self.shift > 0:
            self.param_sizes["terrain_offset"] = 2
        state_sizes = {}
        if self.push_on:
            state_sizes["steps"] = 1
        if self.delay[1] > 0:
            state_sizes["action_history"] = self.delay[1] * robot.ACTION_SIZE
        self.layout: dict[str, slice] = {}
        start = 0
        for name, n in {**self.param_sizes, **state_sizes}.items():
            self.layout[name] = slice(start, start + n)
            start += n
        self.size = start
        self.n_uniform = sum(self.param_sizes.values())

    @property
    def model_randomised(self) -> bool:
        return bool(self.ranges) or self.com_offset > 0 or self.shift > 0

    @property
    def needs_step_key(self) -> bool:
        """Whether `step` draws random numbers (noise, pushes) from the env's `info["rng"]`."""
        return bool(self.noise) or self.push_on

    @property
    def active(self) -> bool:
        return self.size > 0 or self.needs_step_key

    # --- draws ----------------------------------------------------------------------------------
    def params_from_uniform(self, u, xp=np) -> dict[str, Any]:
        """Episode parameters from `n_uniform` uniforms in [0, 1): the one mapping both simulators use."""
        out, i = {}, 0
        for name, n in self.param_sizes.items():
            x = u[i:i + n]
            i += n
            if name in self.ranges:
                lo, hi = self.ranges[name]
                out[name] = lo + (hi - lo) * x
            elif name == "com_offset":
                out[name] = self.com_offset * (2.0 * x - 1.0)
            elif name == "terrain_offset":
                out[name] = self.shift * (2.0 * x - 1.0)
            elif name == "action_delay":
                lo, hi = self.delay
                out[name] = xp.minimum(xp.floor(lo + (hi - lo + 1) * x), hi)
            elif name == "push_interval":
                lo, hi = self.push_interval
                out[name] = xp.minimum(xp.floor(lo + (hi - lo + 1) * x), hi)
        return out

    def draw_numpy(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        return self.params_from_uniform(rng.random(self.n_uniform), np)

    def userdata(self, params: dict[str, Any]):
        """The `userdata` an episode starts with (jax.numpy): its parameters, zero steps, zero actions."""
        import jax.numpy as jnp

        data = jnp.zeros((self.size,), dtype=jnp.float32)
        for name, value in params.items():
            data = data.at[self.layout[name]].set(value)
        return data

    def params(self, userdata) -> dict[str, Any]:
        return {name: userdata[self.layout[name]] for name in self.param_sizes}

    # --- the model -------------------------------------------------------------------------------
    def model_fields(self, model, params: dict[str, Any], contact_geoms, terrain_geoms, subtree, chassis: int) -> dict:
        """The randomised fields of an `mjx.Model` for `tree_replace` (jax.numpy)."""
        import jax.numpy as jnp

        fields = {}
        if "friction" in params:
            fields["geom_friction"] = jnp.asarray(model.geom_friction).at[contact_geoms, 0].set(params["friction"][0])
        if "mass_scale" in params:
            scale = jnp.concatenate([jnp.ones(1), params["mass_scale"]])
            mass = jnp.asarray(model.body_mass) * scale
            fields["body_mass"] = mass
            fields["body_inertia"] = jnp.asarray(model.body_inertia) * scale[:, None]
            fields["body_subtreemass"] = jnp.asarray(subtree) @ mass
        if "com_offset" in params:
            fields["body_ipos"] = jnp.asarray(model.body_ipos).at[chassis].add(params["com_offset"])
        gains = {k: params[k] for k in ("kp_scale", "kd_scale", "strength") if k in params}
        if gains:
            one = jnp.ones(robot.NUM_JOINTS)
            strength = gains.get("strength", one)
            kp = robot.KP * gains.get("kp_scale", one) * strength
            kd = robot.KD * gains.get("kd_scale", one) * strength
            fields["actuator_gainprm"] = jnp.asarray(model.actuator_gainprm).at[:, 0].set(kp)
            fields["actuator_biasprm"] = jnp.asarray(model.actuator_biasprm).at[:, 1].set(-kp).at[:, 2].set(-kd)
        if "terrain_offset" in params:
            fields["geom_pos"] = jnp.asarray(model.geom_pos).at[terrain_geoms, :2].add(params["terrain_offset"])
        return fields

    # --- per step -------------------------------------------------------------------------------
    def delayed_action(self, userdata, action):
        """(the action to apply, the new userdata), jax.numpy: the action of `action_delay` steps ago
        (zero before the episode's first), and the history shifted by one."""
        import jax.numpy as jnp

        sl = self.layout["action_history"]
        history = userdata[sl].reshape(self.delay[1], robot.ACTION_SIZE)
        delay = userdata[self.layout["action_delay"]][0].astype(jnp.int32)
        stacked = jnp.concatenate([action[None], history], axis=0)
        return stacked[delay], userdata.at[sl].set(stacked[:-1].reshape(-1))

    def push_kick(self, u, steps, interval, direction, xp=np):
        """The horizontal velocity kick (2,) after control step `steps` (1 = the episode's first), from
        two uniforms `u`: a push at every multiple of `interval` steps, of a magnitude uniform in
        `push.magnitude`, heading uniform (`any`) or across the unit `direction` to either side
        (`lateral`). Both simulators use it."""
        lo, hi = self.push_magnitude
        size = lo + (hi - lo) * u[0]
        if self.push_direction == "lateral":
            side = xp.where(u[1] < 0.5, -1.0, 1.0)
            heading = side * xp.stack([-direction[1], direction[0]])
        else:
            angle = 2.0 * np.pi * u[1]
            heading = xp.stack([xp.cos(angle), xp.sin(angle)])
        due = (steps > 0) & (xp.mod(steps, interval) == 0)
        return xp.where(due, size, 0.0) * heading

    def noise_std(self) -> np.ndarray:
        """Per observation entry (37,), the standard deviation of its noise."""
        std = np.zeros(robot.OBS_SIZE, dtype=np.float32)
        for name, value in self.noise.items():
            a, b = robot.OBS_LAYOUT[name]
            std[a:b] = value
        return std
