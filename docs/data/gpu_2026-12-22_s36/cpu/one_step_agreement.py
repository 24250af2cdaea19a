"""Session 36: how closely `fixed_trip_step` follows `mjx.step` on the CPU, 64 random states
falling onto the floor: the largest difference after 1 and after 50 steps, against the largest value.

    PYTHONPATH=. python docs/data/gpu_2026-12-22_s36/cpu/one_step_agreement.py   # from the repository root
"""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from retd3_jax import robot
from retd3_jax.envs.bounded_solver import fixed_trip_step

m = mujoco.MjModel.from_xml_path(str(robot.SCENE_XML))
mx = mjx.put_model(m, impl="jax")
home = jnp.asarray(m.key("home").qpos)


def init(key):
    k1, k2 = jax.random.split(key)
    qpos = home.at[7:].add(jax.random.uniform(k1, (12,), minval=-0.2, maxval=0.2)).at[2].add(-0.02)
    return mjx.make_data(mx).replace(qpos=qpos, qvel=jax.random.normal(k2, (m.nv,)) * 0.3, ctrl=home[7:])


data = jax.vmap(init)(jax.random.split(jax.random.PRNGKey(0), 64))
reference_step = jax.jit(jax.vmap(lambda d: mjx.step(mx, d)))
bounded_step = jax.jit(jax.vmap(fixed_trip_step(mx)))
ref, bounded = data, data
for steps in range(1, 51):
    ref, bounded = reference_step(ref), bounded_step(bounded)
    if steps in (1, 50):
        for name in ("qpos", "qvel", "qacc", "qfrc_constraint"):
            x, y = np.asarray(getattr(ref, name)), np.asarray(getattr(bounded, name))
            print(f"after {steps} steps, {name}: max |difference| {np.abs(x - y).max():.3g}, max |value| {np.abs(x).max():.4g}")
