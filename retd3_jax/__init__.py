"""retd3_jax: RE-TD3 gait learning for the Laikago quadruped in JAX + MuJoCo MJX."""

import contextlib
import io
import os

__version__ = "0.1.0"

# jaxlib 0.10's CPU LAPACK kernels (the batched Cholesky factorisations in MJX's solver) split their
# batch over XLA's intra-op thread pool and then block until it is done. When as many of them run at
# once as the pool has threads (independent ones in one scan step, which XLA's concurrency-optimised
# scheduler lines up side by side), no thread is left to do the work and the process hangs at 0 %
# CPU. On a 2-core CPU, `train.py --n-critics 10 --num-envs 512 --seeds 0 1 2` hung in its first
# chunk every time; without that scheduler it trains (docs/training.md, "A CPU deadlock"). XLA reads
# this flag when JAX creates its CPU backend, so it is set here, before anything runs on a device;
# a value the user put in XLA_FLAGS wins. GPU code is unaffected.
CPU_SCHEDULER_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler"
if CPU_SCHEDULER_FLAG not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {CPU_SCHEDULER_FLAG}=false".strip()

# mujoco.mjx prints "Failed to import warp" to stdout when warp-lang is absent; we always use its
# JAX implementation (impl="jax"), so the message is noise in every command's output.
with contextlib.redirect_stdout(io.StringIO()):
    try:
        import mujoco.mjx  # noqa: F401
    except ImportError:  # surfaced with a clearer message where mjx is actually used
        pass
