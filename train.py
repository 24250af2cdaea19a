#!/usr/bin/env python
"""Train a Laikago gait with RE-TD3 on thousands of batched MJX envs.

    python train.py --num-envs 512                       # RE-TD3, N=4, 5M env steps
    python train.py --preset paper --seeds 0 1 2         # Table 3 literally: one env, batch 256
    python train.py --resume runs/retd3_20261213-120000  # continue a killed run

Writes a run directory (see retd3_jax/rundir.py): config.json, metrics.csv, tb/, checkpoints/,
policy.npz (for validate_pybullet.py), final_eval.npz, reward_curve.png, summary.json.

Stopping: the first Ctrl-C or SIGTERM stops after the current chunk, keeping its checkpoint,
metrics and policy.npz; a second Ctrl-C stops at once, keeping the last checkpoint. While
building or compiling a signal stops the run at once (an XLA compile under way finishes first).
`--resume RUN_DIR` continues a stopped run; `--resume RUN_DIR --total-steps <its env steps>`
finishes it there (final evaluation, summary). Besides the periodic checkpoints
(--checkpoint-every) one is saved at the first chunk end 2 minutes or more after the last.

Exit status: 0 when the run finished; 2 for bad flags, a run directory that cannot be used, or a
failed write (disk full, read-only folder: after saving what could be saved, said in one line);
3 when the run finished but some env steps had non-finite physics (the summary counts them);
130 after Ctrl-C, 143 after SIGTERM (128 + the signal).
"""

from __future__ import annotations

import time

STARTED = time.time()  # before the imports: as a script, the summary reports what came before the run

import argparse
import json
import sys
from pathlib import Path


def parser() -> argparse.ArgumentParser:
    """The run's flags come from its config's fields (`retd3_jax.config.RunConfig`); these few
    say where the run lives and how this process compiles."""
    from retd3_jax import config

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--logdir", type=Path, default=Path("runs"), help="parent folder of run directories (default runs/)")
    p.add_argument("--run-name", default=None, help="run directory name (default <algo>_<date>-<time>)")
    p.add_argument("--resume", type=Path, default=None, metavar="RUN_DIR",
                   help="continue the run in RUN_DIR from its last checkpoint (its saved config is used)")
    p.add_argument("--compile-cache", default=str(DEFAULT_COMPILE_CACHE), metavar="DIR",
                   help=f"persistent XLA compilation cache; 'none' to compile afresh (default {DEFAULT_COMPILE_CACHE})")
    p.add_argument("--fast-compile", action="store_true",
                   help="compile faster on a GPU and train about 7%% slower: no Triton GEMM autotuning, and no "
                        "autotuning at all for init and the evaluation; for short runs (docs/benchmarks.md)")
    config.add_arguments(p)
    return p


# Flags of the process, not of the run's config.
PROCESS_FLAGS = ("logdir", "run_name", "resume", "compile_cache", "fast_compile")


DEFAULT_COMPILE_CACHE = Path.home() / ".cache" / "retd3_jax" / "xla"


def use_compile_cache(directory: str) -> None:
    """JAX's persistent compilation cache: a second run of the same shapes skips XLA compilation
    (on the H100 35-50 s of every launch). An existing JAX_COMPILATION_CACHE_DIR wins."""
    import os

    if directory == "none" or os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return
    import jax

    jax.config.update("jax_compilation_cache_dir", str(Path(directory).expanduser()))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


CPU_SAFE_BATCH = 128  # measured limit, see avoid_cpu_deadlock


def gpu_backend_installed() -> bool:
    """Whether a JAX GPU/TPU plugin is installed, found without creating any JAX backend."""
    from importlib import metadata

    return any(d.metadata["Name"].lower().startswith(("jax-cuda", "jax_cuda", "jax-rocm", "libtpu"))
               for d in metadata.distributions())


def avoid_cpu_deadlock(batch: int) -> bool:
    """Pin this process to one core when a CPU-only JAX would run MJX batches above CPU_SAFE_BATCH.

    Measured here (jax 0.10.2 CPU, mujoco-mjx 3.17, 2 cores; docs/benchmarks.md): a jitted scan of
    vmapped `mjx.step` on our model can hang for good at batches above 128 (intermittently; every
    XLA worker parked on a futex), with or without --xla_cpu_multi_thread_eigen=false or async
    dispatch off, and runs normally when the process is limited to one core. XLA sizes its CPU thread pool from
    the affinity when its client starts, so this must run before the first JAX computation.
    Returns True if the process now runs XLA on one core for this reason.
    """
    import os

    platforms = os.environ.get("JAX_PLATFORMS", "")
    cpu_only = platforms == "cpu" or (not platforms and not gpu_backend_installed())
    if batch <= CPU_SAFE_BATCH or not cpu_only or not hasattr(os, "sched_setaffinity"):
        return False
    cores = os.sched_getaffinity(0)
    if len(cores) > 1:
        os.sched_setaffinity(0, {min(cores)})
    return True


def _batch_of(args) -> int:
    """Envs x seeds this invocation will simulate at once (from the saved run on --resume)."""
    num_envs, seeds = args.num_envs, args.seeds
    if args.resume is not None:
        try:
            saved = json.loads((args.resume / "config.json").read_text())
            num_envs, seeds = saved["num_envs"], saved["seeds"]
        except (OSError, ValueError, KeyError, TypeError):
            pass  # the runner reports what is wrong with the run directory
    return (num_envs or (1 if args.preset == "paper" else 512)) * len(seeds or [0])


def main(argv: list[str] | None = None, started: float | None = None) -> int:
    """The command line; `started` (time.time() at process start) adds the time before the run to
    the summary, so only the script passes it: called as a function, the process began elsewhere."""
    args = parser().parse_args(argv)
    overrides = {k: v for k, v in vars(args).items() if k not in PROCESS_FLAGS}
    use_compile_cache(args.compile_cache)
    batch = _batch_of(args)
    pinned = avoid_cpu_deadlock(batch)

    from retd3_jax import config, rundir, runner

    try:
        if args.resume is not None:
            run_dir = args.resume
            cfg = rundir.load_run_config(run_dir, overrides)
        else:
            cfg = config.resolve_config(overrides)
            name = args.run_name or f"{cfg['algo']}_{time.strftime('%Y%m%d-%H%M%S')}"
            run_dir = args.logdir / name
    except (ValueError, KeyError, TypeError, rundir.RunError) as e:
        print(f"train.py: error: {e.args[0] if isinstance(e, KeyError) else e}", file=sys.stderr)
        return 2
    if pinned:  # said only once the flags are known to be good, so that a refusal stands alone
        print(f"train.py: CPU-only JAX with {batch} envs in a batch: running XLA on one core (XLA CPU "
              f"can deadlock on MJX batches above {CPU_SAFE_BATCH} with several threads; see train.py)", file=sys.stderr)
    print(f"run directory: {run_dir}")
    try:
        summary = runner.run(cfg, run_dir, resume=args.resume is not None, fast_compile=args.fast_compile,
                             started=started)
    except (rundir.RunError, OSError) as e:  # a run directory, checkpoint or disk that fails: one line, not a traceback
        print(f"train.py: error: {e}", file=sys.stderr)
        return 2
    if summary.get("stopped"):
        return 128 + int(summary["signal"])  # 130 after Ctrl-C, 143 after SIGTERM
    if summary.get("nonfinite_env_steps"):
        print(f"train.py: error: {summary['nonfinite_env_steps']:,} env steps had non-finite physics, the first in "
              f"the report at {summary['nonfinite_first_env_steps']:,} env steps (see the summary)", file=sys.stderr)
        return 3
    return 0


def exit_without_teardown(code: int) -> None:
    """End the process with `code` once `main` has returned, skipping the interpreter's teardown.

    By then every file of the run is written and closed (checkpoints, metrics, TensorBoard, policy,
    summary). What is left is freeing the XLA client and its compiled programs in C++ destructors:
    1.9 s on this project's 2-core CPU and 1.6-2.2 s on H100s after a 1M-step run (docs/benchmarks.md,
    "The 30 s launch on four H100s"), for memory the OS takes back at exit anyway. An exception
    from `main` still ends the process the usual way."""
    import logging
    import os

    sys.stdout.flush()
    sys.stderr.flush()
    logging.shutdown()
    os._exit(code)


if __name__ == "__main__":
    exit_without_teardown(main(started=STARTED))
