"""Does a jitted scan of vmapped `mjx.step` on our model return, at a given batch, on this machine?

    python -m bench.cpu_mjx_batch_probe --num-envs 128 136 256 --timeout 45 [--one-core]

Each batch runs in a fresh child process (5 control-free physics steps, compiled, then timed twice)
killed after --timeout seconds; --one-core pins the child to one core before JAX starts. Prints one
line per batch: the time of the second call, or "no return within T s". The probe behind
`train.avoid_cpu_deadlock` and docs/benchmarks.md ("CPU pitfall"); the test runs it at 8 envs.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

CHILD = """
import os, sys, time
if {one_core}:
    os.sched_setaffinity(0, {{min(os.sched_getaffinity(0))}})
import jax, jax.numpy as jnp, mujoco
from mujoco import mjx
from retd3_jax import robot
m = mujoco.MjModel.from_xml_path(str(robot.SCENE_XML))
mx = mjx.put_model(m, impl="jax")
home = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "home")
d = mjx.make_data(mx, impl="jax").replace(qpos=jnp.asarray(m.key_qpos[home]), ctrl=jnp.asarray(m.key_ctrl[home]))
batch = jax.tree.map(lambda x: jnp.broadcast_to(x, ({n},) + x.shape), d)
step = jax.vmap(mjx.step, in_axes=(None, 0))
run = jax.jit(lambda b: jax.lax.scan(lambda b, _: (step(mx, b), None), b, None, length=5)[0]).lower(batch).compile()
for _ in range(2):
    t = time.perf_counter(); batch = jax.block_until_ready(run(batch)); seconds = time.perf_counter() - t
print("RESULT", seconds)
"""


def probe(n: int, timeout: float, one_core: bool) -> float | None:
    """Seconds of the second call, or None if the child did not finish within timeout."""
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    try:
        out = subprocess.run([sys.executable, "-c", CHILD.format(n=n, one_core=one_core)], env=env,
                             capture_output=True, text=True, timeout=timeout, check=True).stdout
    except subprocess.TimeoutExpired:
        return None
    return float([line for line in out.splitlines() if line.startswith("RESULT")][-1].split()[1])


def main(argv: list[str] | None = None) -> dict[int, float | None]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[128, 136, 256])
    p.add_argument("--timeout", type=float, default=45.0)
    p.add_argument("--one-core", action="store_true")
    args = p.parse_args(argv)
    results = {}
    for n in args.num_envs:
        results[n] = probe(n, args.timeout, args.one_core)
        shown = f"{results[n]:.3f} s" if results[n] is not None else f"no return within {args.timeout:.0f} s"
        print(f"{n} envs{' (one core)' if args.one_core else ''}: {shown}", flush=True)
    return results


if __name__ == "__main__":
    main()
