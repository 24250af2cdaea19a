"""The paper's simulator against ours: PyBullet Laikago env steps/s on one CPU core versus LaikagoWalk.

    python -m bench.pybullet_throughput --steps 3000 --mjx-envs 1 64 128 --json docs/data/pybullet_vs_mjx_cpu.json

PyBullet side: `retd3_jax.pybullet_sim.LaikagoBullet` (the validator's env: the same 5 substeps of
the PD controller, observation and reward per control step), the zero-residual policy, episodes
restarted on a fall, one process pinned to one core where the OS allows (`os.sched_setaffinity`).
Ours: `LaikagoWalk` wrapped for training (vmap, episode limit, auto-reset), a jitted `lax.scan` of
`--scan-steps` control steps with zero actions, timed after a warm-up call (compile time reported
apart), at each `--mjx-envs` batch on whatever device JAX uses (the CPU here; the GPU figures are
in docs/benchmarks.md). Reported: control steps per second, the time 1M env steps (the paper's
budget) would take at that rate, and the ratios to PyBullet. Runs at toy size in the tests.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import multiprocessing
import os
import sys
import time
from pathlib import Path

import numpy as np

from bench.common import write_json

ROOT = Path(__file__).resolve().parent.parent
PAPER_STEPS = 1_000_000


def pybullet_rate(steps: int, seed: int) -> dict:
    from retd3_jax.envs.laikago import default_config
    from retd3_jax.pybullet_sim import LaikagoBullet

    zero = np.zeros(12)
    rng = np.random.default_rng(seed)
    with LaikagoBullet(default_config()) as sim:
        sim.reset(rng)
        start, resets = time.perf_counter(), 0
        for _ in range(steps):
            _, _, done, _ = sim.step(zero)
            if done:
                sim.reset(rng)
                resets += 1
        elapsed = time.perf_counter() - start
    return {"steps": steps, "seconds": elapsed, "steps_per_s": steps / elapsed, "resets": resets}


def _pinned_pybullet_rate(steps: int, seed: int) -> dict:
    pinned = False
    if hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
            pinned = True
        except OSError:
            pass
    return {**pybullet_rate(steps, seed), "pinned_to_one_core": pinned}


def mjx_rate(num_envs: int, scan_steps: int, repeats: int) -> dict:
    import jax
    import jax.numpy as jnp

    from retd3_jax import envs

    env = envs.make("LaikagoWalk")
    wrapped = envs.wrap_for_training(env, env.config.episode_length)
    action = jnp.zeros((num_envs, env.action_size))

    def rollout(state):
        def body(s, _):
            return wrapped.step(s, action), None

        return jax.lax.scan(body, state, None, length=scan_steps)[0]

    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), num_envs))
    t = time.perf_counter()
    run = jax.jit(rollout).lower(state).compile()
    compile_s = time.perf_counter() - t
    state = jax.block_until_ready(run(state))  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        state = jax.block_until_ready(run(state))
        times.append(time.perf_counter() - t)
    seconds = float(np.median(times))
    return {"num_envs": num_envs, "scan_steps": scan_steps, "compile_s": compile_s, "seconds": seconds,
            "steps_per_s": num_envs * scan_steps / seconds, "device": str(jax.devices()[0].device_kind)}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=2000, help="PyBullet control steps timed")
    p.add_argument("--mjx-envs", type=int, nargs="+", default=[1, 64, 128],
                   help="LaikagoWalk batch sizes (on a multi-core CPU at most 128: train.py avoid_cpu_deadlock)")
    p.add_argument("--scan-steps", type=int, default=50, help="control steps per timed jitted call")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    if args.steps < 1 or args.scan_steps < 1 or args.repeats < 1 or min(args.mjx_envs) < 1:
        p.error("--steps, --scan-steps, --repeats and --mjx-envs must be positive")

    # PyBullet in a child process pinned to one core, as the paper ran it; pinning this process
    # instead would leave XLA's thread pools pinned too.
    with concurrent.futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        bullet = pool.submit(_pinned_pybullet_rate, args.steps, args.seed).result()
    print(f"pybullet (1 core): {bullet['steps_per_s']:,.0f} control steps/s; 1M steps in "
          f"{PAPER_STEPS / bullet['steps_per_s'] / 3600:.2f} h", flush=True)
    mjx = []
    for n in args.mjx_envs:
        r = mjx_rate(n, args.scan_steps, args.repeats)
        r["vs_pybullet"] = r["steps_per_s"] / bullet["steps_per_s"]
        mjx.append(r)
        print(f"LaikagoWalk x{n} on {r['device']}: {r['steps_per_s']:,.0f} control steps/s "
              f"({r['vs_pybullet']:.2f}x PyBullet), compile {r['compile_s']:.1f} s", flush=True)
    import jax
    import pybullet

    result = {"pybullet": bullet, "mjx": mjx, "paper_steps": PAPER_STEPS,
              "pybullet_hours_for_paper_steps": PAPER_STEPS / bullet["steps_per_s"] / 3600,
              "cpu_count": os.cpu_count(), "jax": jax.__version__, "pybullet_api": pybullet.getAPIVersion(),
              "command": " ".join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])])}
    write_json(args.json, result)
    return result


if __name__ == "__main__":
    main()
