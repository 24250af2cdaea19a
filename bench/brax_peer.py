"""Peer learners: Brax's own SAC and PPO trained on our LaikagoWalk, for side-by-side throughput.

    python -m bench.brax_peer --algo sac --num-envs 4096 --batch-size 4096 --updates-per-step 16 \
        --total-steps 2e6 --json OUT.json

Brax 0.14.2's training agents call `jax.device_put_replicated`, which JAX 0.10 removed. This file
(benchmarks only, never the package) puts back a stand-in with the old meaning (stack `x` once per
device, put the stack on those devices) before importing them; nothing else of Brax is changed.
Reported: env steps/s of Brax's training epochs by Brax's own clock (`training/sps`, evaluation
excluded, as our `steps_per_sec` excludes it; see `summarize`), the rate between reports too,
wall clock from the call to the end including compilation, and the final evaluation reward Brax reports. Settings are matched to
ours where Brax has them: num_envs, batch size, gradient updates per env step, learning rate,
discount, tau, network sizes (256-256), episode length 600; Brax's own defaults otherwise (e.g. its
SAC learns alpha). Runs on the CPU at toy size in the tests.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from bench.common import write_json


BRAX_TIMINGS = ("training/sps", "training/walltime", "eval/epoch_eval_time", "eval/sps")


def install_device_put_replicated_shim() -> bool:
    """Give JAX back `device_put_replicated(x, devices)` if it lacks it; True if installed."""
    import jax
    import jax.numpy as jnp

    if hasattr(jax, "device_put_replicated"):
        return False

    def device_put_replicated(x, devices):
        # Through an identity pmap over Brax's own axis name, so the arrays carry exactly the
        # sharding (a mesh named after the pmap axis, on JAX >= 0.10) that Brax's pmapped
        # functions return. Any other sharding makes each jit that sees both compile once per
        # kind: with a hand-made mesh (this shim's first version) Brax's evaluator compiled at
        # its 1st, 2nd and 3rd evaluation, about 15 s each on an H200.
        from brax.training.agents.sac.train import _PMAP_AXIS_NAME  # "i", PPO's too

        devices = list(devices)
        stacked = jax.tree.map(lambda a: jnp.stack([jnp.asarray(a)] * len(devices)), x)
        return jax.pmap(lambda t: t, axis_name=_PMAP_AXIS_NAME, devices=devices)(stacked)

    jax.device_put_replicated = device_put_replicated
    return True


def run(args) -> dict:
    import jax

    shimmed = install_device_put_replicated_shim()
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo_train
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac_train

    from retd3_jax import envs

    env = envs.make("LaikagoWalk", episode_length=args.episode_length)
    eval_env = None
    if args.profile_report:
        env, eval_env = named_env_step(env), stand_in_eval_env(env)
    reports: list[tuple[float, int, float]] = []
    timings: list[dict] = []  # Brax's own per-epoch timings, where it reports them

    profile: dict = {}  # the open trace window, between reports profile_report - 1 and profile_report

    def progress(step, metrics):
        report = len(reports) + 1  # this report's number
        if report == args.profile_report:
            profile_stop(profile, step, args)
        reports.append((time.time(), int(step), float(metrics.get("eval/episode_reward", float("nan")))))
        timings.append({k: float(metrics[k]) for k in BRAX_TIMINGS if k in metrics})
        print(f"  {args.algo} step {int(step):>10,}  eval reward {reports[-1][2]:8.1f}  "
              f"at {reports[-1][0] - start:7.1f} s", flush=True)
        # written at every report, so a run cut off by a timeout still leaves its rates
        write_json(args.json, summarize(args, reports, timings, start, shimmed, finished=False))
        if args.profile_report and report == args.profile_report - 1:
            profile.update(profile_start(step, args))

    hidden = tuple(args.hidden)
    start = time.time()
    if args.algo == "sac":
        sac_train.train(
            environment=env, num_timesteps=args.total_steps, episode_length=args.episode_length,
            num_envs=args.num_envs, num_eval_envs=args.eval_envs, learning_rate=args.lr, discounting=0.99,
            batch_size=args.batch_size, grad_updates_per_step=args.updates_per_step, tau=0.005,
            min_replay_size=args.learning_starts, max_replay_size=args.buffer_size, num_evals=args.num_evals,
            seed=args.seed, progress_fn=progress, deterministic_eval=True, eval_env=eval_env,
            network_factory=functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=hidden),
        )
    else:
        ppo_train.train(
            environment=env, num_timesteps=args.total_steps, episode_length=args.episode_length,
            num_envs=args.num_envs, num_eval_envs=args.eval_envs, learning_rate=args.lr, discounting=0.99,
            unroll_length=args.unroll_length, batch_size=ppo_batch_size(args.num_envs, args.ppo_minibatches, args.ppo_batch_size), num_minibatches=args.ppo_minibatches,
            num_updates_per_batch=args.ppo_epochs, normalize_observations=True, num_evals=args.num_evals,
            seed=args.seed, progress_fn=progress, deterministic_eval=True, eval_env=eval_env,
            network_factory=functools.partial(ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=hidden,
                                              value_hidden_layer_sizes=hidden),
        )
    return summarize(args, reports, timings, start, shimmed, finished=True)


def named_env_step(env):
    """`env` with its step under `jax.named_scope("env_step")`, the scope our training loop puts it
    in, so that a profile of Brax's loop attributes the env's kernels as bench/profile_chunk does ours.
    A scope is metadata: the compiled program is the same."""
    import jax
    from brax.envs.base import Wrapper

    class NamedEnvStep(Wrapper):
        def step(self, state, action):
            with jax.named_scope("env_step"):
                return self.env.step(state, action)

    return NamedEnvStep(env)


def stand_in_eval_env(env):
    """An env of `env`'s sizes that simulates nothing: Brax evaluates at every report, inside the
    profiled window, and a real evaluation (600 sequential env steps, about 1.1M kernels on an H100)
    would outnumber the training epoch's kernels several times over. Used only when profiling:
    that run's evaluation rewards mean nothing."""
    import jax.numpy as jnp
    from brax.envs.base import Env, State

    class StandIn(Env):
        observation_size = env.observation_size
        action_size = env.action_size
        backend = env.backend

        def reset(self, rng):
            zero = jnp.zeros(())
            return State(pipeline_state=None, obs=jnp.zeros(self.observation_size), reward=zero, done=zero)

        def step(self, state, action):
            return state.replace(reward=jnp.sum(action) * 0.0)

    return StandIn()


def profile_start(step: int, args) -> dict:
    """Start a jax.profiler trace after a report: it covers the next training epoch and evaluation."""
    import jax

    trace_dir = tempfile.mkdtemp(prefix="brax_profile_")
    jax.profiler.start_trace(trace_dir, create_perfetto_trace=True)
    return {"trace_dir": trace_dir, "from_step": int(step), "start": time.perf_counter(),
            "hlo_dump": args.hlo_dump}


def profile_stop(profile: dict, step: int, args) -> None:
    """Stop the trace at the next report and write bench/profile_chunk's summary of it to --profile-json.

    Brax keeps its training epoch inside `train()`, so it cannot be traced alone; the window holds
    one training epoch and the stand-in evaluation, told apart by their XLA modules ("modules").
    "training_epoch" summarises the busiest module alone, its kernels put in phases through the HLO
    XLA dumped for it (see `hlo_dump_flags`), where the dump exists."""
    import shutil

    import jax

    from bench import profile_chunk

    jax.profiler.stop_trace()
    wall_s = time.perf_counter() - profile["start"]
    events = profile_chunk.read_trace_events(profile["trace_dir"])
    shutil.rmtree(profile["trace_dir"], ignore_errors=True)
    env_steps = int(step) - profile["from_step"]
    batched_steps = env_steps // args.num_envs
    out = {"algo": f"brax_{args.algo}", "num_envs": args.num_envs, "env_steps_in_window": env_steps,
           "batched_env_steps_in_window": batched_steps, "device": str(jax.devices()[0].device_kind),
           "evaluation": "stand-in env, no physics", **profile_chunk.summarise(events, wall_s, {})}
    # the busiest module is the training epoch's; the stand-in evaluation's kernels are a few per step
    train_name = next((m for m in out["modules"] if m != "?"), "?")
    train_events = [e for e in events if e.get("args", {}).get("hlo_module", "?") == train_name]
    op_names, hlo_file = training_op_names(profile.get("hlo_dump"), train_name)
    epoch = dict(profile_chunk.summarise(train_events, wall_s, op_names), module=train_name, hlo_file=hlo_file)
    out["training_epoch"] = epoch
    per_step = max(1, batched_steps)
    out["training_kernels_per_batched_step"] = epoch["kernels"] / per_step
    write_json(args.profile_json, out)
    env = epoch["phases"].get("env_step", {"kernels": 0, "kernel_s": 0.0})
    print(f"  profiled {env_steps:,} env steps: {out['kernels']} kernels, busy {out['busy_s']:.2f} of {wall_s:.2f} s; "
          f"training epoch {out['training_kernels_per_batched_step']:.0f} kernels per batched step, env_step "
          f"{env['kernels'] / per_step:.0f} of them, {env['kernel_s'] * 1e3 / per_step:.2f} ms", flush=True)


def hlo_dump_flags(dump_dir: str) -> str:
    """XLA_FLAGS that dump each module's optimised HLO as text, read by `training_op_names`. They act
    only if set before JAX starts its backend (on the GPU run; not in the in-process CPU tests)."""
    return f"--xla_dump_to={dump_dir} --xla_dump_hlo_as_text"


def training_op_names(dump_dir: str | None, module: str) -> tuple[dict[str, str], str | None]:
    """{kernel name: JAX name stack} of `module`'s optimised HLO in dump_dir, and the file read.
    Several of Brax's pmapped functions share one module name: the training epoch is the largest
    program of that name that steps the env."""
    from bench import profile_chunk

    if not dump_dir:
        return {}, None
    files = sorted(Path(dump_dir).glob(f"*.{module}.*after_optimizations.txt"), key=lambda f: -f.stat().st_size)
    for f in files:
        text = f.read_text()
        if "env_step" in text:
            return profile_chunk.hlo_op_names(text), f.name
    return {}, None


def summarize(args, reports: list[tuple[float, int, float]], timings: list[dict], start: float, shimmed: bool,
              finished: bool) -> dict:
    """The result so far. `env_steps_per_s` is Brax's own `training/sps` (training epochs only,
    evaluation excluded, as our `steps_per_sec` excludes it), median over the epochs after the first
    (which compiles); without it, the rate between the 2nd and the last report (evaluations and any
    recompilation in between included). Both need three reports."""
    import jax
    import numpy as np

    between_reports = None
    if len(reports) >= 3:
        (t0, s0, _), (t1, s1, _) = reports[1], reports[-1]
        between_reports = (s1 - s0) / (t1 - t0) if t1 > t0 else None
    training_sps = [t["training/sps"] for t in timings[2:] if "training/sps" in t]  # [0]: no training yet
    brax_sps = float(np.median(training_sps)) if training_sps else None
    return {
        "algo": f"brax_{args.algo}", "num_envs": args.num_envs, "batch_size": args.batch_size,
        "updates_per_step": args.updates_per_step, "total_steps": args.total_steps, "finished": finished,
        "wall_clock_s": time.time() - start,
        "env_steps_per_s": brax_sps if brax_sps is not None else between_reports,
        "brax_training_sps": brax_sps, "between_reports_env_steps_per_s": between_reports,
        "reports": [(t - start, s, r) for t, s, r in reports], "brax_timings": timings,
        "final_eval_reward": reports[-1][2] if reports else None,
        # a profiled run evaluates a stand-in env (see stand_in_eval_env): its rewards mean nothing
        "eval_env": "stand-in, no physics" if args.profile_report else "LaikagoWalk",
        "shim_installed": shimmed, "device": str(jax.devices()[0].device_kind), "jax": jax.__version__,
    }


def ppo_batch_size(num_envs: int, minibatches: int, batch_size: int | None = None) -> int:
    """Brax PPO's `batch_size` (env trajectories per minibatch): by default num_envs / minibatches, so
    that one epoch sees every env's unroll once, as ours does. Brax asserts
    batch_size * minibatches % num_envs == 0; refused here with the flags named instead."""
    batch_size = batch_size or num_envs // minibatches
    if batch_size < 1 or batch_size * minibatches % num_envs:
        raise SystemExit(f"brax PPO needs --ppo-batch-size x --ppo-minibatches ({batch_size} x {minibatches}) "
                         f"to be a multiple of --num-envs {num_envs}")
    return batch_size


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", choices=["sac", "ppo"], default="sac")
    p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--batch-size", type=int, default=4096, help="SAC gradient batch")
    p.add_argument("--updates-per-step", type=int, default=16, help="SAC gradient updates per batched env step")
    p.add_argument("--total-steps", type=float, default=2e6)
    p.add_argument("--learning-starts", type=int, default=10_000)
    p.add_argument("--buffer-size", type=int, default=1_000_000)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    p.add_argument("--episode-length", type=int, default=600)
    p.add_argument("--eval-envs", type=int, default=16)
    p.add_argument("--num-evals", type=int, default=5, help="progress reports (Brax evaluates at each)")
    p.add_argument("--unroll-length", type=int, default=32, help="PPO")
    p.add_argument("--ppo-batch-size", type=int, default=None,
                   help="PPO: Brax's batch_size, env trajectories per minibatch (default num_envs / minibatches, as ours)")
    p.add_argument("--ppo-minibatches", type=int, default=8)
    p.add_argument("--ppo-epochs", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--profile-report", type=int, default=None, metavar="K",
                   help="trace with jax.profiler from report K-1 to report K (K >= 2) and write a summary to --profile-json")
    p.add_argument("--profile-json", type=Path, default=None)
    p.add_argument("--hlo-dump", default=None, metavar="DIR",
                   help="with --profile-report: have XLA dump its optimised HLO here, so that the training epoch's "
                        "kernels are put in phases (env_step and the rest)")
    args = p.parse_args(argv)
    args.total_steps = int(args.total_steps)
    if args.profile_report is not None and not (2 <= args.profile_report <= args.num_evals and args.profile_json):
        p.error("--profile-report K needs 2 <= K <= --num-evals and --profile-json")
    if args.hlo_dump and not args.profile_report:
        p.error("--hlo-dump is for --profile-report")
    if args.hlo_dump:
        if "jax" in sys.modules:  # XLA reads its flags once, when the backend starts
            print("--hlo-dump: JAX is imported already, XLA may not dump; phases then come from the trace alone")
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {hlo_dump_flags(args.hlo_dump)}".strip()
    result = run(args)
    print(json.dumps({k: v for k, v in result.items() if k not in ("reports", "brax_timings")}, indent=1))
    write_json(args.json, result)
    return result


if __name__ == "__main__":
    main()
