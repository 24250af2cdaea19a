"""Session 36: the generator's gait (zero action) under the shipped physics and under Euler + CG +
sparse Jacobian, on the CPU: 16 envs, one 600-step episode each. Prints the first step any env
ended on, the mean base x after 100 control steps, and over those 100 steps the mean base height
and the mean per-env base-height band (max - min).

    PYTHONPATH=. python docs/data/gpu_2026-12-22_s36/cpu/generator_episodes.py   # from the repository root
"""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from retd3_jax.envs import laikago
from retd3_jax.envs.bounded_solver import fixed_trip_step


def make(variant: str) -> laikago.LaikagoWalk:
    env = laikago.LaikagoWalk()
    if variant == "euler + cg + sparse":
        m = env.mj_model
        m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
        m.opt.solver = mujoco.mjtSolver.mjSOL_CG
        m.opt.jacobian = mujoco.mjtJacobian.mjJAC_SPARSE
        env._mjx_model = mjx.put_model(m, impl="jax")
        env._mjx_step = fixed_trip_step(env._mjx_model)
        env._traced_reset, env._traced_step = jax.jit(env._reset), jax.jit(env._step)
    return env


for variant in ("shipped", "euler + cg + sparse"):
    env = make(variant)
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 16))

    def body(s, _):
        s = jax.vmap(env.step)(s, jnp.zeros((16, 12)))
        return s, (s.pipeline_state.qpos[:, :3], s.done)

    _, (pos, done) = jax.jit(lambda s: jax.lax.scan(body, s, None, 600))(state)
    pos, done = np.asarray(pos), np.asarray(done)
    first_done = int(np.where(done.any(0), done.argmax(0), 600).min())
    z = pos[:100, :, 2]
    print(f"{variant}: first episode end at step {first_done}; x after 100 steps {pos[99, :, 0].mean():.3f} m; "
          f"base height {z.mean():.3f} m; base-height band {100 * (z.max(0) - z.min(0)).mean():.2f} cm")
