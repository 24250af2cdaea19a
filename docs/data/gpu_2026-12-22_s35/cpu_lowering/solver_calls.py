"""Session 35: which solver-library calls one raw mjx.step of our model lowers to for CUDA, read on
the CPU (no GPU needed). Counts occurrences in the lowered StableHLO text, per model variant.

    PYTHONPATH=. python docs/data/gpu_2026-12-22_s35/cpu_lowering/solver_calls.py   # from the repository root
"""
import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from bench import env_throughput


def counts(m: mujoco.MjModel) -> dict:
    mx = mjx.put_model(m, impl="jax")
    data = jax.vmap(lambda _: mjx.make_data(mx))(jnp.arange(8))
    text = jax.jit(jax.vmap(lambda d: mjx.step(mx, d))).trace(data).lower(lowering_platforms=("cuda",)).as_text()
    return {name: text.count(name) for name in ("cusolver_potrf_ffi", "stablehlo.triangular_solve", "stablehlo.while")}


def variant(integrator="implicitfast", solver=None, sparse=False, iterations=None) -> mujoco.MjModel:
    m = env_throughput.load_model({"integrator": integrator})
    if solver == "cg":
        m.opt.solver = mujoco.mjtSolver.mjSOL_CG
    if sparse:
        m.opt.jacobian = mujoco.mjtJacobian.mjJAC_SPARSE
    if iterations is not None:
        m.opt.iterations = iterations
    return m


for name, m in {"shipped": variant(), "euler + cg + sparse jacobian": variant("euler", "cg", True),
                "iterations 1": variant(iterations=1)}.items():
    print(name, counts(m))
