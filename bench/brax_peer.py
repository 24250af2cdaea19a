"""Peer learners: Brax's own PPO and SAC trained on our LaikagoWalk, for throughput and time to walk.

    python -m bench.brax_peer --algo sac --settings matched --num-envs 4096 --batch-size 4096 \
        --updates-per-step 16 --total-steps 2e6 --json OUT.json
    python -m bench.brax_peer --algo ppo --settings playground --total-steps 5e7 \
        --walk-eval-every 2e6 --eval-episodes 16 --metrics-csv RUN/metrics.csv --json OUT.json

Settings (`--settings`, Brax's keyword names; a flag given on the command line overrides its entry):
  matched     ours where Brax has the same knob: num_envs, batch size, gradient updates per env step,
              learning rate 3e-4, discount 0.99, tau 0.005, networks 256-256, the env's episode
              length; Brax's own defaults otherwise (its SAC learns alpha). For env steps/s side by
              side at the same settings.
  playground  the settings MuJoCo Playground ships (google-deepmind/mujoco_playground, commit
              ae111a7c1a22192d55cf1b0d626960e3c1560c26). PPO: `brax_ppo_config` of
              mujoco_playground/config/locomotion_params.py for its Go1 envs (Go1JoystickFlatTerrain,
              Go1JoystickRoughTerrain, Go1Getup, Go1Handstand, Go1Footstand): num_envs 8192,
              batch_size 256, num_minibatches 32, unroll_length 20, num_updates_per_batch 4,
              discounting 0.97, learning_rate 3e-4, entropy_cost 1e-2, reward_scaling 1.0,
              normalize_observations True, max_grad_norm 1.0, action_repeat 1,
              num_resets_per_eval 10, policy and value networks 512-256-128. Playground trains
              them for num_timesteps 200M (joystick), 100M (handstand) or 50M (getup) with
              num_evals 10 or 5; here --total-steps is a cap and the reports come every
              --walk-eval-every env steps, rounded up to Brax's epochs (`evaluations_every`: 1.6M
              env steps at least, 10 training steps of 163,840). Playground's value network reads
              a privileged state; LaikagoWalk has one observation, which both networks read.
              SAC: Playground ships SAC settings only for its DM Control Suite envs
              (`brax_sac_config` of mujoco_playground/config/dm_control_suite_params.py), taken as
              they are: num_envs 128, batch_size 512, grad_updates_per_step 8, learning_rate 1e-3,
              discounting 0.99, reward_scaling 1.0, normalize_observations True, min_replay_size
              8192, max_replay_size 4194304, action_repeat 1, LayerNorm in the Q network, Brax's
              default networks (256-256).
  Both run our env's episode length (600 steps; Playground's Go1 envs run 1000).

Brax 0.14.2's training agents call `jax.device_put_replicated`, which JAX 0.10 removed. This file
(benchmarks only, never the package) puts back a stand-in with the old meaning (stack `x` once per
device, put the stack on those devices) before importing them; nothing else of Brax's training is
changed.

Reported (`--json`): env steps/s of Brax's training epochs by Brax's own clock (`training/sps`,
evaluation excluded, as our `steps_per_sec` excludes it; see `summarize`), the rate between reports
too, wall clock from the call to the end including compilation, and the evaluation reward at each
report. Rewritten at every report, so a run cut off keeps what it had.

Judged by our evaluation (`--walk-eval-every N`): Brax builds one evaluator (`acting.Evaluator`) and
calls it with the current policy parameters at each of its `num_evals` reports; here it is replaced
by `OurEvaluation`, which runs train.py's evaluation on them: the same `--eval-episodes` episodes
from the same start states as our seed `--seed` (its evaluation key), deterministic actions from
Brax's own inference function (`make_policy(params, deterministic=True)`), the walking standard
per episode. Each report then also writes a row of train.py's metrics.csv columns to
`--metrics-csv` (env_steps, seed, wall_time, steps_per_sec, updates, eval_return, ...,
eval_walking_rate), and the device's peak memory to `--info-json`, so bench/time_to_walk.py reads
both learners alike. SIGTERM ends the run after the current training epoch. Runs on the CPU at toy
size in the tests.
"""

from __future__ import annotations

import argparse
import csv
import functools
import io
import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

from bench.common import ROOT, peak_bytes, write_json

BRAX_TIMINGS = ("training/sps", "training/walltime", "eval/epoch_eval_time", "eval/sps")

# Brax's keyword names. "hidden", "policy_hidden", "value_hidden" and "q_layer_norm" go to the network factory.
SETTINGS = {
    "sac": {
        "matched": dict(num_envs=4096, batch_size=4096, grad_updates_per_step=16, learning_rate=3e-4, discounting=0.99,
                        tau=0.005, min_replay_size=10_000, max_replay_size=1_000_000, hidden=(256, 256)),
        "playground": dict(num_envs=128, batch_size=512, grad_updates_per_step=8, learning_rate=1e-3, discounting=0.99,
                           reward_scaling=1.0, normalize_observations=True, min_replay_size=8192,
                           max_replay_size=1048576 * 4, action_repeat=1, q_layer_norm=True, hidden=(256, 256)),
    },
    "ppo": {
        # batch_size None: num_envs / num_minibatches, so that one epoch sees every env's unroll once, as ours does
        "matched": dict(num_envs=4096, batch_size=None, num_minibatches=8, unroll_length=32, num_updates_per_batch=4,
                        learning_rate=3e-4, discounting=0.99, normalize_observations=True, policy_hidden=(256, 256),
                        value_hidden=(256, 256)),
        "playground": dict(num_envs=8192, batch_size=256, num_minibatches=32, unroll_length=20, num_updates_per_batch=4,
                           learning_rate=3e-4, discounting=0.97, entropy_cost=1e-2, reward_scaling=1.0,
                           normalize_observations=True, max_grad_norm=1.0, action_repeat=1, num_resets_per_eval=10,
                           policy_hidden=(512, 256, 128), value_hidden=(512, 256, 128)),
    },
}
# flag -> Brax keyword, for the flags that override an entry of SETTINGS
OVERRIDES = {"num_envs": "num_envs", "batch_size": "batch_size", "updates_per_step": "grad_updates_per_step",
             "learning_starts": "min_replay_size", "buffer_size": "max_replay_size", "lr": "learning_rate",
             "discount": "discounting", "unroll_length": "unroll_length", "ppo_minibatches": "num_minibatches",
             "ppo_epochs": "num_updates_per_batch", "entropy_cost": "entropy_cost"}
TAKES = {"sac": {"num_envs", "batch_size", "grad_updates_per_step", "min_replay_size", "max_replay_size",
                 "learning_rate", "discounting"},
         "ppo": {"num_envs", "batch_size", "unroll_length", "num_minibatches", "num_updates_per_batch",
                 "learning_rate", "discounting", "entropy_cost"}}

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
        # kind: with a hand-made mesh, Brax's evaluator compiles again at its 2nd and 3rd
        # evaluation, about 15 s each on an H200.
        from brax.training.agents.sac.train import _PMAP_AXIS_NAME  # "i", PPO's too

        devices = list(devices)
        stacked = jax.tree.map(lambda a: jnp.stack([jnp.asarray(a)] * len(devices)), x)
        return jax.pmap(lambda t: t, axis_name=_PMAP_AXIS_NAME, devices=devices)(stacked)

    jax.device_put_replicated = device_put_replicated
    return True


def resolve_settings(args) -> dict:
    """The Brax keywords of this run: SETTINGS[algo][settings], then the flags given."""
    kw = dict(SETTINGS[args.algo][args.settings])
    for flag, key in OVERRIDES.items():
        value = getattr(args, flag)
        if value is not None:
            if key not in TAKES[args.algo]:
                raise SystemExit(f"--{flag.replace('_', '-')} is not a setting of Brax {args.algo.upper()}")
            kw[key] = value
    if args.hidden:
        kw.update({k: tuple(args.hidden) for k in ("hidden", "policy_hidden", "value_hidden") if k in kw})
    if args.algo == "ppo":
        kw["batch_size"] = ppo_batch_size(kw["num_envs"], kw["num_minibatches"], kw["batch_size"])
    return kw


def brax_train_kwargs(kw: dict) -> dict:
    """`kw` as Brax's train() takes it: the network sizes folded into its network factory."""
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.sac import networks as sac_networks

    kw = dict(kw)
    if "policy_hidden" in kw:
        kw["network_factory"] = functools.partial(ppo_networks.make_ppo_networks,
                                                  policy_hidden_layer_sizes=kw.pop("policy_hidden"),
                                                  value_hidden_layer_sizes=kw.pop("value_hidden"))
    else:
        kw["network_factory"] = functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=kw.pop("hidden"),
                                                  q_network_layer_norm=kw.pop("q_layer_norm", False))
    return kw


def updates_at(kw: dict, algo: str, env_steps: int) -> float:
    """Gradient updates Brax has made by `env_steps` (SAC: none during its replay prefill)."""
    repeat = kw.get("action_repeat", 1)
    if algo == "ppo":
        per_training_step = kw["batch_size"] * kw["unroll_length"] * kw["num_minibatches"] * repeat
        return env_steps // per_training_step * kw["num_updates_per_batch"] * kw["num_minibatches"]
    prefill_steps = -(-kw["min_replay_size"] // kw["num_envs"])
    return max(0, env_steps // (kw["num_envs"] * repeat) - prefill_steps) * kw["grad_updates_per_step"]


def evaluations_every(kw: dict, algo: str, total_steps: int, every: int) -> tuple[int, int]:
    """(num_evals, env steps between reports) for Brax to report about every `every` env steps.

    Brax runs num_evals - 1 epochs of whole training steps (PPO: batch_size x unroll_length x
    num_minibatches env steps each, num_resets_per_eval of them at least, 1.6M env steps with
    Playground's settings; SAC: num_envs), so the interval is `every` rounded up to those."""
    repeat = kw.get("action_repeat", 1)
    if algo == "ppo":
        resets = max(kw.get("num_resets_per_eval", 0), 1)
        grain = kw["batch_size"] * kw["unroll_length"] * kw["num_minibatches"] * repeat * resets
        trained = total_steps
    else:
        grain = kw["num_envs"] * repeat
        trained = total_steps - -(-kw["min_replay_size"] // kw["num_envs"]) * kw["num_envs"] * repeat
    interval = -(-every // grain) * grain
    return -(-max(trained, 1) // interval) + 1, interval


# --- our evaluation of Brax's policy ----------------------------------------------------------------


def policy_evaluation(env, episodes: int, episode_length: int, policy):
    """Jitted `evaluate(params, key) -> EvalResult`: train.py's evaluation episodes, with actions
    from `policy(params, obs)` instead of our actor's."""
    import jax

    from retd3_jax.evaluation import make_evaluate

    return jax.jit(make_evaluate(env, episodes, episode_length, policy=policy))


def walking_summary(result, episode_length: int) -> dict[str, float]:
    """An evaluation's metrics.csv columns (means over its episodes, eval_walking_rate the
    fraction of them that meet the walking standard), from a one-seed EvalResult, as train.py
    writes them."""
    import jax
    import numpy as np

    from retd3_jax.evaluation import eval_summary

    (row,) = eval_summary(jax.tree.map(lambda x: np.asarray(x)[None], result), episode_length)  # one seed
    return row


class OurEvaluation:
    """Stands in for `brax.training.acting.Evaluator` (same constructor, same `run_evaluation`),
    running our evaluation on the policy parameters Brax passes (see the module's docstring)."""

    def __init__(self, env, episodes: int, episode_length: int, seed: int, on_report):
        import jax

        from retd3_jax.evaluation import evaluation_key

        self.env, self.episodes, self.episode_length, self.on_report = env, episodes, episode_length, on_report
        self.key = evaluation_key(seed)
        self.deterministic_key = jax.random.PRNGKey(0)  # a deterministic Brax policy ignores its key
        self.evaluate = None

    def __call__(self, eval_env, eval_policy_fn, *args, **kwargs) -> "OurEvaluation":
        """What `acting.Evaluator(...)` returns inside Brax's train(): this, with Brax's inference function."""
        key = self.deterministic_key

        def policy(params, obs):
            return eval_policy_fn(params)(obs, key)[0]

        self.evaluate = policy_evaluation(self.env, self.episodes, self.episode_length, policy)
        return self

    def run_evaluation(self, policy_params, training_metrics, aggregate_episodes: bool = True) -> dict:
        start = time.time()
        result = self.evaluate(policy_params, self.key)
        row = walking_summary(result, self.episode_length)
        metrics = {**{k: float(v) for k, v in training_metrics.items()}, "eval/epoch_eval_time": time.time() - start,
                   "eval/episode_reward": row["eval_return"], "eval/walking_rate": row["eval_walking_rate"]}
        self.on_report(row)
        return metrics


class MetricsCsv:
    """Rows in train.py's metrics.csv columns, the whole file rewritten at each report (atomically,
    as train.py does), so a reader never sees half a row."""

    def __init__(self, path: Path, seed: int):
        self.path, self.seed, self.rows = Path(path), seed, []
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def add(self, row: dict) -> None:
        self.rows.append({"seed": self.seed, **row})
        text = io.StringIO(newline="")
        writer = csv.DictWriter(text, fieldnames=list(dict.fromkeys(k for r in self.rows for k in r)), restval="")
        writer.writeheader()
        writer.writerows(self.rows)
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(text.getvalue())
        tmp.replace(self.path)


class Stopped(Exception):
    """SIGTERM arrived: end the run (bench/time_to_walk.py stops a run that walks)."""


def _stop(signum, frame):
    raise Stopped


# --- the run --------------------------------------------------------------------------------------


def run(args) -> dict:
    import jax

    shimmed = install_device_put_replicated_shim()
    from brax.training import acting
    from brax.training.agents.ppo import train as ppo_train
    from brax.training.agents.sac import train as sac_train

    from retd3_jax import envs

    env = envs.make("LaikagoWalk", episode_length=args.episode_length)
    eval_env = None
    if args.profile_report:
        env, eval_env = named_env_step(env), stand_in_eval_env(env)
    settings = resolve_settings(args)
    reports: list[tuple[float, int, float]] = []
    timings: list[dict] = []  # Brax's own per-epoch timings, where it reports them
    profile: dict = {}  # the open trace window, between reports profile_report - 1 and profile_report
    walk_row: dict = {}  # our evaluation of the report in progress (OurEvaluation fills it)
    metrics_csv = MetricsCsv(args.metrics_csv, args.seed) if args.metrics_csv else None
    updates_before = [0.0]

    def progress(step, metrics):
        report = len(reports) + 1  # this report's number
        if report == args.profile_report:
            profile_stop(profile, step, args)
        reports.append((time.time(), int(step), float(metrics.get("eval/episode_reward", float("nan")))))
        timings.append({k: float(metrics[k]) for k in BRAX_TIMINGS if k in metrics})
        if "training/sps" in timings[-1]:
            timings[-1]["training/sps"] /= sps_overcount(settings, args.algo)
        print(f"  {args.algo} step {int(step):>10,}  eval reward {reports[-1][2]:8.1f}"
              + (f"  walking {walk_row['eval_walking_rate']:.2f}" if walk_row else "")
              + f"  at {reports[-1][0] - start:7.1f} s", flush=True)
        if metrics_csv is not None:
            updates = updates_at(settings, args.algo, int(step))
            metrics_csv.add({"env_steps": int(step), "wall_time": reports[-1][0] - start,
                             "steps_per_sec": timings[-1].get("training/sps", ""), "updates": updates - updates_before[0],
                             **walk_row})
            updates_before[0] = updates
        walk_row.clear()
        write_json(args.info_json, {"device": str(jax.devices()[0].device_kind), "peak_bytes_in_use": peak_bytes(),
                                    "num_envs": args.num_envs_used})
        # written at every report, so a run cut off by a timeout still leaves its rates
        write_json(args.json, summarize(args, settings, reports, timings, start, shimmed, finished=False))
        if args.profile_report and report == args.profile_report - 1:
            profile.update(profile_start(step, args))

    num_evals = args.num_evals
    if args.walk_eval_every:  # Brax reports at step 0 and after each epoch
        num_evals, args.eval_interval = evaluations_every(settings, args.algo, args.total_steps, args.walk_eval_every)
        acting_evaluator = acting.Evaluator
        acting.Evaluator = OurEvaluation(envs.make("LaikagoWalk", episode_length=args.episode_length),
                                         args.eval_episodes, args.episode_length, args.seed, walk_row.update)
    common = dict(environment=env, num_timesteps=args.total_steps, episode_length=args.episode_length,
                  num_eval_envs=args.eval_envs, num_evals=num_evals, seed=args.seed, progress_fn=progress,
                  deterministic_eval=True, eval_env=eval_env, **brax_train_kwargs(settings))
    finished = True
    previous = signal.signal(signal.SIGTERM, _stop)
    start = time.time()
    try:
        (sac_train if args.algo == "sac" else ppo_train).train(**common)
    except Stopped:
        finished = False
    finally:
        signal.signal(signal.SIGTERM, previous)
        if args.walk_eval_every:
            acting.Evaluator = acting_evaluator
    return summarize(args, settings, reports, timings, start, shimmed, finished=finished)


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
    batched_steps = env_steps // args.num_envs_used
    out = {"algo": f"brax_{args.algo}", "num_envs": args.num_envs_used, "env_steps_in_window": env_steps,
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


def sps_overcount(settings: dict, algo: str) -> int:
    """The factor by which Brax's `training/sps` overstates the rate: Brax 0.14.2's PPO times one
    training epoch but counts the env steps of `num_resets_per_eval` of them (ppo/train.py,
    `training_epoch_with_timing`), ten with Playground's settings. Its SAC counts right."""
    return max(int(settings.get("num_resets_per_eval") or 0), 1) if algo == "ppo" else 1


def summarize(args, settings: dict, reports: list[tuple[float, int, float]], timings: list[dict], start: float,
              shimmed: bool, finished: bool) -> dict:
    """The result so far. `env_steps_per_s` is Brax's own `training/sps` (training epochs only,
    divided by `sps_overcount`;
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
        "algo": f"brax_{args.algo}", "settings": args.settings,
        "brax": {k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()},
        "num_envs": settings["num_envs"], "batch_size": settings["batch_size"],
        "updates_per_step": settings.get("grad_updates_per_step"), "total_steps": args.total_steps,
        "finished": finished, "wall_clock_s": time.time() - start,
        "env_steps_per_s": brax_sps if brax_sps is not None else between_reports,
        "brax_training_sps": brax_sps, "between_reports_env_steps_per_s": between_reports,
        "reports": [(t - start, s, r) for t, s, r in reports], "brax_timings": timings,
        "final_eval_reward": reports[-1][2] if reports else None,
        # a profiled run evaluates a stand-in env (see stand_in_eval_env): its rewards mean nothing
        "walk_eval_every": getattr(args, "eval_interval", None),
        "eval_env": ("stand-in, no physics" if args.profile_report
                     else f"ours, {args.eval_episodes} episodes" if args.walk_eval_every else "LaikagoWalk"),
        "shim_installed": shimmed, "device": str(jax.devices()[0].device_kind), "jax": jax.__version__,
    }


def ppo_batch_size(num_envs: int, minibatches: int, batch_size: int | None = None) -> int:
    """Brax PPO's `batch_size` (env trajectories per minibatch): by default num_envs / minibatches, so
    that one epoch sees every env's unroll once, as ours does. Brax asserts
    batch_size * minibatches % num_envs == 0; refused here with the flags named instead."""
    batch_size = batch_size or num_envs // minibatches
    if batch_size < 1 or batch_size * minibatches % num_envs:
        raise SystemExit(f"brax PPO needs --batch-size x --ppo-minibatches ({batch_size} x {minibatches}) "
                         f"to be a multiple of --num-envs {num_envs}")
    return batch_size


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", choices=["sac", "ppo"], default="sac")
    p.add_argument("--settings", choices=["matched", "playground"], default="matched", help="see above")
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--batch-size", type=int, default=None,
                   help="SAC: gradient batch; PPO: Brax's batch_size, env trajectories per minibatch")
    p.add_argument("--updates-per-step", type=int, default=None, help="SAC: gradient updates per batched env step")
    p.add_argument("--learning-starts", type=int, default=None, help="SAC: min_replay_size")
    p.add_argument("--buffer-size", type=int, default=None, help="SAC: max_replay_size")
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--discount", type=float, default=None)
    p.add_argument("--entropy-cost", type=float, default=None, help="PPO")
    p.add_argument("--hidden", type=int, nargs="+", default=None, help="every network's hidden layers")
    p.add_argument("--unroll-length", type=int, default=None, help="PPO")
    p.add_argument("--ppo-minibatches", type=int, default=None)
    p.add_argument("--ppo-epochs", type=int, default=None, help="PPO: num_updates_per_batch")
    p.add_argument("--total-steps", type=float, default=2e6)
    p.add_argument("--episode-length", type=int, default=600)
    p.add_argument("--eval-envs", type=int, default=16, help="Brax's own evaluator (without --walk-eval-every)")
    p.add_argument("--num-evals", type=int, default=5, help="progress reports (Brax evaluates at each)")
    p.add_argument("--walk-eval-every", type=float, default=None, metavar="N",
                   help="report every N env steps, each judged by our evaluation (see above)")
    p.add_argument("--eval-episodes", type=int, default=16, help="our evaluation's episodes (--walk-eval-every)")
    p.add_argument("--metrics-csv", type=Path, default=None, help="with --walk-eval-every: train.py's columns here")
    p.add_argument("--info-json", type=Path, default=None, help="the device and its peak memory, at every report")
    p.add_argument("--compile-cache", default="none", metavar="DIR",
                   help="JAX's persistent compilation cache, as train.py's flag (default none: compile afresh)")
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
    args.walk_eval_every = int(args.walk_eval_every) if args.walk_eval_every else None
    if args.profile_report is not None and not (2 <= args.profile_report <= args.num_evals and args.profile_json):
        p.error("--profile-report K needs 2 <= K <= --num-evals and --profile-json")
    if args.hlo_dump and not args.profile_report:
        p.error("--hlo-dump is for --profile-report")
    if args.walk_eval_every and args.profile_report:
        p.error("--walk-eval-every and --profile-report: a profile evaluates a stand-in env, not ours")
    if args.metrics_csv and not args.walk_eval_every:
        p.error("--metrics-csv needs --walk-eval-every (its rows are our evaluations)")
    if args.eval_episodes < 1:
        p.error("--eval-episodes must be positive")
    args.num_envs_used = resolve_settings(args)["num_envs"]
    return args


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    if args.hlo_dump:
        if "jax" in sys.modules:  # XLA reads its flags once, when the backend starts
            print("--hlo-dump: JAX is imported already, XLA may not dump; phases then come from the trace alone")
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {hlo_dump_flags(args.hlo_dump)}".strip()
    sys.path.insert(0, str(ROOT))
    from train import use_compile_cache

    use_compile_cache(args.compile_cache)
    result = run(args)
    print(json.dumps({k: v for k, v in result.items() if k not in ("reports", "brax_timings")}, indent=1))
    write_json(args.json, result)
    return result


if __name__ == "__main__":
    main()
