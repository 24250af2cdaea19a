#!/usr/bin/env python
"""Train a Laikago gait with RE-TD3 on thousands of batched MJX envs.

    python train.py --num-envs 512                       # RE-TD3, N=4, 5M env steps
    python train.py --preset paper --seeds 0 1 2         # Table 3 literally: one env, batch 256
    python train.py --resume runs/retd3_20261213-120000  # continue a killed run

Writes a run directory (see retd3_jax/runner.py): config.json, metrics.csv, tb/, checkpoints/,
policy.npz (for validate_pybullet.py), final_eval.npz, reward_curve.png, summary.json.
"""

from __future__ import annotations

import time

STARTED = time.time()  # before the imports: as a script, the summary reports what came before the run

import argparse
import json
import sys
from pathlib import Path


def _integer(text: str, minimum: int) -> int:
    try:
        value = float(text)  # accepts 1e6
    except ValueError:
        value = float("nan")
    if not value.is_integer() or value < minimum:
        raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}")
    return int(value)


def json_dict(text: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"not valid JSON ({e}): {text!r}")
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
    return value


def _number(text: str, strictly_positive: bool) -> float:
    bound = "> 0" if strictly_positive else ">= 0"
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value > 0 if strictly_positive else value >= 0):  # also refuses nan
        raise argparse.ArgumentTypeError(f"expected a number {bound}, got {text!r}")
    return value


def positive_float(text: str) -> float:
    return _number(text, strictly_positive=True)


def non_negative_float(text: str) -> float:
    return _number(text, strictly_positive=False)


def positive_int(text: str) -> int:
    return _integer(text, 1)


def non_negative_int(text: str) -> int:
    return _integer(text, 0)


def parser() -> argparse.ArgumentParser:
    from retd3_jax.envs import START_STATES
    from retd3_jax.runner import ALGORITHM_NAMES

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", choices=ALGORITHM_NAMES, default=None, help="algorithm (default retd3)")
    p.add_argument("--n-critics", type=int, default=None, help="critics in the ensemble, N >= 2 for retd3 (default 4; td3 and sac: 2, ddpg: 1)")
    p.add_argument("--num-envs", type=positive_int, default=None, help="parallel envs per seed (default 512; paper preset 1)")
    p.add_argument("--total-steps", type=positive_int, default=None,
                   help="env steps (transitions) per seed, rounded up to whole reports (default 5e6; paper preset 1e6)")
    p.add_argument("--seeds", type=int, nargs="+", default=None, help="seeds trained side by side in one jit (default 0)")
    p.add_argument("--preset", choices=["parallel", "paper"], default=None,
                   help="parallel (default): batch and updates scaled to --num-envs; paper: Table 3 literally "
                        "(with --num-envs N, still one update of batch 256 per env step: N per batched step)")
    p.add_argument("--logdir", type=Path, default=Path("runs"), help="parent folder of run directories (default runs/)")
    p.add_argument("--run-name", default=None, help="run directory name (default <algo>_<date>-<time>)")
    p.add_argument("--resume", type=Path, default=None, metavar="RUN_DIR",
                   help="continue the run in RUN_DIR from its last checkpoint (its saved config is used)")
    p.add_argument("--eval-every", type=positive_int, default=None, help="env steps between evaluations (default total/10)")
    p.add_argument("--eval-episodes", type=positive_int, default=None, help="deterministic episodes per evaluation and seed, each from a fresh start state; the walking rate is over these (default 16)")
    p.add_argument("--checkpoint-every", type=positive_int, default=None, help="env steps between checkpoints (default total/10)")
    p.add_argument("--save-buffer", action="store_true", default=None, help="include the replay buffer in checkpoints")
    p.add_argument("--batch-size", type=positive_int, default=None, help="gradient batch (default: preset)")
    p.add_argument("--updates-per-step", type=positive_int, default=None, help="gradient updates per batched env step (default: preset; paper: --num-envs)")
    p.add_argument("--learning-starts", type=non_negative_int, default=None, help="random-action env steps before learning (default 1e4)")
    p.add_argument("--buffer-size", type=positive_int, default=None, help="replay capacity in transitions (default 1e6)")
    p.add_argument("--steps-per-chunk", type=positive_int, default=None, help="batched env steps per compiled chunk (default: derived)")
    p.add_argument("--hidden", type=positive_int, nargs="+", default=None, help="hidden layer sizes (default 256 256)")
    hp = p.add_argument_group("agent hyperparameters (defaults: the paper's Table 3 and TD3's usual values)")
    hp.add_argument("--actor-lr", type=positive_float, default=None, help="actor Adam learning rate (default 3e-4)")
    hp.add_argument("--critic-lr", type=positive_float, default=None,
                    help="critic Adam learning rate (default 3e-4; paper preset 3e-3, Table 3)")
    hp.add_argument("--gamma", type=non_negative_float, default=None, help="discount, in [0, 1] (default 0.99)")
    hp.add_argument("--tau", type=positive_float, default=None, help="soft target update rate, in (0, 1] (default 0.005)")
    hp.add_argument("--policy-delay", type=positive_int, default=None, help="critic updates per actor update (default 2)")
    hp.add_argument("--exploration-noise", type=non_negative_float, default=None,
                    help="std of the Gaussian exploration noise on the [-1, 1] action (default 0.1)")
    hp.add_argument("--target-noise", type=non_negative_float, default=None, help="target smoothing sigma (default 0.2)")
    hp.add_argument("--target-noise-clip", type=non_negative_float, default=None, help="target smoothing clip c (default 0.5)")
    hp.add_argument("--alpha", type=positive_float, default=None, help="SAC entropy temperature (default 0.2, the paper's)")
    hp.add_argument("--auto-alpha", action="store_true", default=None,
                    help="SAC: learn the temperature towards entropy -act_dim, starting from --alpha")
    pp = p.add_argument_group("PPO (--algo ppo; it shares --actor-lr as its learning rate, --gamma and --hidden)")
    pp.add_argument("--ppo-unroll-length", type=positive_int, default=None, help="env steps per env per rollout (default 32)")
    pp.add_argument("--ppo-num-minibatches", type=positive_int, default=None, help="minibatches per epoch (default 8)")
    pp.add_argument("--ppo-update-epochs", type=positive_int, default=None, help="epochs per rollout (default 4)")
    pp.add_argument("--ppo-gae-lambda", type=non_negative_float, default=None, help="GAE lambda, in [0, 1] (default 0.95)")
    pp.add_argument("--ppo-clip-eps", type=positive_float, default=None, help="surrogate clip epsilon (default 0.2)")
    pp.add_argument("--ppo-entropy-coef", type=non_negative_float, default=None, help="entropy bonus weight (default 0)")
    p.add_argument("--env-config", type=json_dict, default=None, dest="env", metavar="JSON",
                   help='LaikagoWalk config overrides, e.g. \'{"episode_length": 300, "reward": {"velocity_scale": 250}}\'')
    p.add_argument("--start-states", choices=list(START_STATES), default=None,
                   help="fixed (default): each env restarts every training episode from its own first random "
                        "start state (Brax's AutoResetWrapper); fresh: a new random start state for every episode, "
                        "which trained worse at 128 envs (docs/training.md). Evaluations always draw fresh starts")
    p.add_argument("--snapshots", action="store_true", default=None,
                   help="export every seed's policy at every evaluation to RUN_DIR/snapshots/")
    p.add_argument("--compile-cache", default=str(DEFAULT_COMPILE_CACHE), metavar="DIR",
                   help=f"persistent XLA compilation cache; 'none' to compile afresh (default {DEFAULT_COMPILE_CACHE})")
    p.add_argument("--fast-compile", action="store_true",
                   help="compile faster on a GPU and train about 7%% slower: no Triton GEMM autotuning, and no "
                        "autotuning at all for init and the evaluation; for short runs (docs/benchmarks.md)")
    p.add_argument("--overlap-learning", action=argparse.BooleanOptionalAction, default=None,
                   help="experimental, off-policy algorithms: each step's gradient updates sample the buffer as it "
                        "was before the step, so that the GPU runs them and the env step at once; needs "
                        "--updates-per-step to be a multiple of --policy-delay; 1.07-1.09x the env steps/s on an H100 "
                        "(docs/benchmarks.md, \"Concurrent CUDA graphs\"); a resume keeps the run's setting unless "
                        "given either form")
    p.add_argument("--no-progress", dest="progress", action="store_false", default=None, help="no progress bar")
    return p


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
    overrides = {k: v for k, v in vars(args).items() if k not in ("logdir", "run_name", "resume", "compile_cache", "fast_compile")}
    use_compile_cache(args.compile_cache)
    batch = _batch_of(args)
    pinned = avoid_cpu_deadlock(batch)

    from retd3_jax import runner

    try:
        if args.resume is not None:
            run_dir = args.resume
            cfg = runner.load_run_config(run_dir, overrides)
        else:
            cfg = runner.resolve_config(overrides)
            name = args.run_name or f"{cfg['algo']}_{time.strftime('%Y%m%d-%H%M%S')}"
            run_dir = args.logdir / name
    except (ValueError, KeyError, TypeError, runner.RunError) as e:
        print(f"train.py: error: {e.args[0] if isinstance(e, KeyError) else e}", file=sys.stderr)
        return 2
    if pinned:  # said only once the flags are known to be good, so that a refusal stands alone
        print(f"train.py: CPU-only JAX with {batch} envs in a batch: running XLA on one core (XLA CPU "
              f"can deadlock on MJX batches above {CPU_SAFE_BATCH} with several threads; see train.py)", file=sys.stderr)
    print(f"run directory: {run_dir}")
    try:
        summary = runner.run(cfg, run_dir, resume=args.resume is not None, fast_compile=args.fast_compile,
                             started=started)
    except runner.RunError as e:
        print(f"train.py: error: {e}", file=sys.stderr)
        return 2
    return 0 if not summary.get("stopped") else 130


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
