"""Env throughput: `LaikagoWalk` (wrapped for training, auto-reset included) against raw `mjx.step`.

Both run side by side at each batch size, on the same MjModel (the env's: `robot.SCENE_XML`,
timestep `robot.SIM_DT`, with the terrain's geoms when `--env-config` sets one) and with the same
physics steps per control step (`robot.SUBSTEPS` unless `--env-config` changes `n_substeps`):

  env  `wrap_for_training(make("LaikagoWalk", **ENV_CONFIG), episode_length)`: vmap -> episode
       limit -> final obs -> auto-reset; actions random in [-1, 1] (or zero), drawn inside the scan.
  raw  `jax.vmap` of `SUBSTEPS` x `mjx.step` with ctrl held at the reset pose; nothing else.

`--env-config JSON` overrides the LaikagoWalk config as train.py's flag of that name does (groups
as objects, docs/terrain.md): the env, the raw column and the env-step ablations then run that
env, e.g. a terrain, so its cost is read against a flat run of the same command (rough terrain's
env control steps/s over flat's at 4096 envs). The solver variants always step the shipped scene.

Timing: every function is lowered and AOT-compiled once (compile time reported; `--compile-workers`
compiles several at once in threads), run once as warm-up, then timed `--repeats` times with
`jax.block_until_ready`; env and raw repeats are interleaved. One call is a `lax.scan` over `--steps`
control steps inside one jit, so the host loop is not measured. Control steps/s = batch * steps /
median time. Peak device memory is `memory_stats()["peak_bytes_in_use"]` where the backend has it
(a running high-water mark of the process, read after each batch size; sizes run in ascending order).

Extras (off unless asked): `--variant-envs N` times raw mjx.step at N envs for solver-option variants
set on the loaded MjModel (integrator, iterations/ls_iterations, joint limits; the model files are
not touched), and the shipped model stepped as the env steps it (`bounded_loop`: MJX's solver loop
as guarded iterations, which the "raw" column does not have); `--profile-envs N` times ablations
of the env step at N envs to locate an env/raw gap.

  python -m bench.env_throughput --num-envs 1024 4096 16384 --steps 100 --repeats 5 --json out.json
  python -m bench.env_throughput --num-envs 8 --steps 5 --repeats 1 --fast-compile --json t.json  # CPU, toy size
  python -m bench.env_throughput --num-envs 4096 --json rough.json \
      --env-config '{"terrain": {"kind": "rough", "rough": {"relief": 0.05}}}'

The results table is printed last; the JSON is rewritten after every measurement, so a run cut off
still leaves what it had.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import importlib.metadata
import json
import os
import platform
import statistics
import sys
import time
import types
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from bench.common import memory_stats, peak_bytes
from retd3_jax import config, envs, robot
from retd3_jax.envs import laikago as laikago_module
from retd3_jax.envs.bounded_solver import fixed_trip_step

# Solver-option variants for raw mjx.step, applied to a freshly loaded MjModel. "baseline" is the
# scene as shipped (implicitfast, iterations 2, ls_iterations 6, joint limits on).
VARIANTS: dict[str, dict[str, Any]] = {
    "baseline": {},
    "euler": {"integrator": "euler"},
    "iter1_ls4": {"iterations": 1, "ls_iterations": 4},
    "iter4_ls10": {"iterations": 4, "ls_iterations": 10},
    "no_joint_limits": {"joint_limits": False},
    # The shipped options, stepped the way the env steps them: the solver's loop as guarded
    # iterations (retd3_jax/envs/bounded_solver.py), the ceiling for the env's own step.
    "bounded_loop": {"bounded_loop": True},
}


# --- models and initial states ----------------------------------------------------------------


def load_model(options: dict[str, Any] | None = None) -> mujoco.MjModel:
    """The env's MjModel (same XML, same timestep), with solver options changed in memory only."""
    m = mujoco.MjModel.from_xml_path(str(robot.SCENE_XML))
    m.opt.timestep = robot.SIM_DT
    for key, value in (options or {}).items():
        if key == "integrator":
            m.opt.integrator = {"euler": mujoco.mjtIntegrator.mjINT_EULER,
                                "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST}[value]
        elif key == "iterations":
            m.opt.iterations = int(value)
        elif key == "ls_iterations":
            m.opt.ls_iterations = int(value)
        elif key == "joint_limits":
            if not value:
                m.jnt_limited[:] = 0
        else:
            raise KeyError(f"unknown solver option {key!r}")
    return m


def describe_model(m: mujoco.MjModel) -> dict[str, Any]:
    return {
        "integrator": mujoco.mjtIntegrator(int(m.opt.integrator)).name.removeprefix("mjINT_").lower(),
        "iterations": int(m.opt.iterations),
        "ls_iterations": int(m.opt.ls_iterations),
        "limited_joints": int(np.sum(m.jnt_limited)),
        "timestep": float(m.opt.timestep),
        "heightfields": int(m.nhfield),
    }


def make_raw_init(m: mujoco.MjModel, mx: mjx.Model) -> Callable[[jax.Array], mjx.Data]:
    """Batched initial data like the env's reset: home pose, uniform joint noise, ctrl = joints.
    No `mjx.forward` (a second large compile): the first `mjx.step` computes everything from qpos."""
    home = m.key("home")
    home_qpos = jnp.asarray(home.qpos)
    noise = float(envs.default_config().init_joint_noise)

    def one(key):
        joints = home_qpos[7:] + jax.random.uniform(key, (robot.NUM_JOINTS,), minval=-noise, maxval=noise)
        return mjx.make_data(mx, impl="jax").replace(qpos=home_qpos.at[7:].set(joints), ctrl=joints)

    return jax.vmap(one)


# --- rollouts (one jit = lax.scan over `steps` control steps) ----------------------------------


def make_env_rollout(env, steps: int, actions: str) -> Callable:
    def rollout(state, key):
        batch = state.reward.shape[0]

        def body(carry, _):
            state, key = carry
            if actions == "random":
                key, sub = jax.random.split(key)
                action = jax.random.uniform(sub, (batch, env.action_size), minval=-1.0, maxval=1.0)
            else:
                action = jnp.zeros((batch, env.action_size))
            return (env.step(state, action), key), None

        (state, key), _ = jax.lax.scan(body, (state, key), None, length=steps)
        return state, key

    return rollout


def make_raw_rollout(mx: mjx.Model, steps: int, substeps: int, bounded_loop: bool = False) -> Callable:
    physics_step = fixed_trip_step(mx) if bounded_loop else (lambda d: mjx.step(mx, d))

    def control_step(data):
        def substep(d, _):
            return physics_step(d), None

        data, _ = jax.lax.scan(substep, data, None, length=substeps)
        return data

    def rollout(data):
        def body(d, _):
            return jax.vmap(control_step)(d), None

        data, _ = jax.lax.scan(body, data, None, length=steps)
        return data

    return rollout


# --- env ablations for locating an env/raw gap (the env module itself is not changed) ------------


class _FiniteAlwaysTrue(types.ModuleType):
    """jax.numpy with `isfinite` answering True: the env's non-finite guard becomes a constant
    select, which XLA folds away. Installed as `laikago.jnp` only while the step is traced."""

    def __init__(self):
        super().__init__("jnp_no_guard")

    def __getattr__(self, name):
        return getattr(jnp, name)

    @staticmethod
    def isfinite(x):
        return jnp.ones(jnp.shape(x), dtype=bool)


class _NoGuardEnv(laikago_module.LaikagoWalk):
    def step(self, state, action):
        saved = laikago_module.jnp
        laikago_module.jnp = _FiniteAlwaysTrue()
        try:
            return super().step(state, action)
        finally:
            laikago_module.jnp = saved


class _NoObsEnv(laikago_module.LaikagoWalk):
    def _observation(self, data, lin_acc_world):
        return jnp.zeros(robot.OBS_SIZE, jnp.float32)


class _PhysicsOnlyEnv(laikago_module.LaikagoWalk):
    """ctrl from the generator + action, the env's substep scan with its energy sum, nothing else."""

    def step(self, state, action):
        before = state.pipeline_state
        target = self.generator_targets(before.time) + self._config.action_scale * jnp.clip(action, -1.0, 1.0)
        ctrl = jnp.clip(robot.sdk_to_urdf(target, jnp), self._joint_lower, self._joint_upper)
        data, energy = self._physics(before.replace(ctrl=ctrl))
        return state.replace(pipeline_state=data, reward=energy)


def ablation_envs(episode_length: int, env_config: dict[str, Any]) -> dict[str, Any]:
    """Batched envs whose step takes the fully wrapped state (extra info keys just ride along)."""
    from brax.envs.wrappers.training import VmapWrapper

    return {
        "env_vmap_only (no episode/final-obs/auto-reset wrappers)": VmapWrapper(envs.make("LaikagoWalk", **env_config)),
        # A new start state per episode (FreshResetWrapper) resets every env at every step; the
        # gap to the default (Brax's auto-reset, fixed starts) is what that costs.
        "env_fresh_starts (FreshResetWrapper)": envs.wrap_for_training(envs.make("LaikagoWalk", **env_config),
                                                                       episode_length, start_states="fresh"),
        "env_no_nonfinite_guard": envs.wrap_for_training(_NoGuardEnv(**env_config), episode_length),
        "env_no_observation": envs.wrap_for_training(_NoObsEnv(**env_config), episode_length),
        "physics_energy_only (vmap, generator ctrl)": VmapWrapper(_PhysicsOnlyEnv(**env_config)),
    }


# --- measurement ---------------------------------------------------------------------------------


class Job:
    """One function: lowered in the main thread, compiled (maybe in a worker thread), then run."""

    def __init__(self, name: str, fn: Callable, example_args: tuple, donate: tuple[int, ...] = ()):
        self.name = name
        t0 = time.perf_counter()
        self.lowered = jax.jit(fn, donate_argnums=donate).lower(*example_args)
        self.lower_s = time.perf_counter() - t0
        self.compiled = None
        self.compile_s = float("nan")

    def compile(self, options: dict[str, Any] | None = None) -> "Job":
        t0 = time.perf_counter()
        self.compiled = self.lowered.compile(compiler_options=options or None)
        self.compile_s = time.perf_counter() - t0
        self.lowered = None
        return self


def compile_all(jobs: list[Job], workers: int, options: dict[str, Any] | None = None) -> float:
    t0 = time.perf_counter()
    if workers <= 1:
        for job in jobs:
            job.compile(options)
    else:
        with concurrent.futures.ThreadPoolExecutor(workers) as pool:
            list(pool.map(lambda job: job.compile(options), jobs))
    return time.perf_counter() - t0


def timed(fn: Callable, *args):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t0


def shape_of(tree):
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), tree)


def rate_entry(job: Job, times: list[float], batch: int, steps: int, substeps: int, warmup_s: float):
    median = statistics.median(times)
    return {
        "times_s": times,
        "median_s": median,
        "warmup_s": warmup_s,
        "control_steps_per_s": batch * steps / median,
        "physics_steps_per_s": batch * steps * substeps / median,
        "lower_s": job.lower_s,
        "compile_s": job.compile_s,
    }


def versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "jax": jax.__version__}
    for dist in ("jaxlib", "mujoco", "mujoco-mjx", "brax"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "?"
    return out


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--num-envs", type=int, nargs="+", default=[1024, 4096, 16384])
    p.add_argument("--steps", type=int, default=100, help="control steps per timed call (one lax.scan)")
    p.add_argument("--repeats", type=int, default=5, help="timed calls per function; the median is reported")
    p.add_argument("--actions", choices=("random", "zero"), default="random")
    p.add_argument("--episode-length", type=int, default=robot.EPISODE_STEPS)
    p.add_argument("--variant-envs", type=int, default=0, help="batch for raw solver variants (0: skip)")
    p.add_argument("--profile-envs", type=int, default=0, help="batch for env-step ablations (0: skip)")
    p.add_argument("--compile-workers", type=int, default=1, help="threads compiling at once")
    p.add_argument("--fast-compile", action="store_true",
                   help="XLA backend optimization level 0 (toy runs on the CPU: quicker compile, slower code)")
    p.add_argument("--env-config", default=None, metavar="JSON",
                   help="LaikagoWalk config overrides as a JSON object, e.g. a terrain (docs/terrain.md), "
                        "or a named set of them: robust")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    if args.steps <= 0 or args.repeats <= 0 or min(args.num_envs) <= 0:
        p.error("--steps, --repeats and --num-envs must be positive")
    args.env_config = parse_env_config(p, args.env_config)
    return args


def parse_env_config(p: argparse.ArgumentParser, text: str | None) -> dict[str, Any]:
    """--env-config as LaikagoWalk overrides (JSON, or a name of `envs.NAMED_CONFIGS`), checked by
    the config's own validation."""
    if text is None:
        return {}
    try:
        overrides = config.parse_env_config(text)
        envs.resolved_config(**overrides)
    except argparse.ArgumentTypeError as e:
        p.error(f"--env-config: {e}")
    except (KeyError, ValueError, TypeError) as e:
        p.error(f"--env-config: {e.args[0] if e.args else e}")
    return overrides


def main(argv=None) -> dict[str, Any]:
    args = parse_args(argv)
    base_env = envs.make("LaikagoWalk", **args.env_config)
    substeps = int(base_env.config.n_substeps)
    dev = jax.devices()[0]
    report: dict[str, Any] = {
        "meta": {
            "device": str(dev),
            "device_kind": dev.device_kind,
            "platform": dev.platform,
            "num_devices": jax.device_count(),
            "cpu_count": os.cpu_count(),
            **versions(),
            "substeps": substeps,
            "sim_dt": float(base_env.config.sim_dt),
            "env_config": args.env_config,
            "steps": args.steps,
            "repeats": args.repeats,
            "actions": args.actions,
            "episode_length": args.episode_length,
            "compile_workers": args.compile_workers,
            "fast_compile": args.fast_compile,
            "argv": sys.argv[1:] if argv is None else list(argv),
        },
        "results": [],
        "variants": [],
        "profile": [],
    }

    def save():
        if args.json is not None:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(report, indent=2, default=float))

    def log(msg):
        print(msg, flush=True)

    log(f"device {dev.device_kind} ({dev.platform}), jax {jax.__version__}, "
        f"{substeps} substeps x {base_env.config.sim_dt} s, {args.steps} control steps per call, {args.repeats} repeats")

    env = envs.wrap_for_training(base_env, args.episode_length)
    base_model = base_env.mj_model  # the env's model, terrain included: raw steps the same physics
    base_mx = mjx.put_model(base_model, impl="jax")
    report["meta"]["model"] = describe_model(base_model)
    env_rollout = make_env_rollout(env, args.steps, args.actions)
    raw_rollout = make_raw_rollout(base_mx, args.steps, substeps)
    key_spec = jax.ShapeDtypeStruct((2,), jnp.uint32)

    # Three phases (main table, solver variants, env ablations), each: lower its functions (main
    # thread: tracing is Python), compile them all (`--compile-workers` threads), then time them.
    # A run cut off early still has the earlier phases in its JSON.
    options = {"xla_backend_optimization_level": 0} if args.fast_compile else None
    jobs: dict[tuple, Job] = {}
    report["meta"]["phases"] = {}
    report["meta"]["compile_total_s"] = 0.0

    def prepare(phase: str, build: Callable[[], dict[tuple, Job]]) -> None:
        t0 = time.perf_counter()
        new = build()
        lower_s = time.perf_counter() - t0
        log(f"{phase}: lowered {len(new)} functions in {lower_s:.1f} s; compiling with {args.compile_workers} worker(s)")
        compile_s = compile_all(list(new.values()), args.compile_workers, options)
        log(f"{phase}: compiled in {compile_s:.1f} s: " + ", ".join(f"{j.name} {j.compile_s:.1f}s" for j in new.values()))
        report["meta"]["phases"][phase] = {"functions": len(new), "lower_s": lower_s, "compile_wall_s": compile_s}
        report["meta"]["compile_total_s"] += compile_s
        jobs.update(new)
        save()

    batches = sorted(set(args.num_envs))

    def build_main():
        new = {}
        for b in batches:
            keys = jax.ShapeDtypeStruct((b, 2), jnp.uint32)
            new["reset", b] = Job(f"env.reset[{b}]", env.reset, (keys,))
            state_spec = jax.eval_shape(env.reset, keys)
            new["env", b] = Job(f"env rollout[{b}]", env_rollout, (state_spec, key_spec), donate=(0,))
            new["raw", b] = Job(f"raw rollout[{b}]", raw_rollout, (state_spec.pipeline_state,), donate=(0,))
        return new

    variant_models = {}

    def build_variants():
        new = {}
        b = args.variant_envs
        keys = jax.ShapeDtypeStruct((b, 2), jnp.uint32)
        for name, opts in VARIANTS.items():
            opts = dict(opts)
            bounded_loop = opts.pop("bounded_loop", False)
            m = load_model(opts)
            mx = mjx.put_model(m, impl="jax")
            init = make_raw_init(m, mx)
            variant_models[name] = m
            new["vinit", name] = Job(f"variant init {name}", init, (keys,))
            new["var", name] = Job(f"variant {name}", make_raw_rollout(mx, args.steps, substeps, bounded_loop),
                                   (jax.eval_shape(init, keys),), donate=(0,))
        return new

    ablations = ablation_envs(args.episode_length, args.env_config) if args.profile_envs else {}

    def build_profile():
        new = {}
        b = args.profile_envs
        keys = jax.ShapeDtypeStruct((b, 2), jnp.uint32)
        state_spec = jax.eval_shape(env.reset, keys)
        for kind, fn, spec in (("reset", env.reset, (keys,)), ("env", env_rollout, (state_spec, key_spec)),
                               ("raw", raw_rollout, (state_spec.pipeline_state,))):
            if (kind, b) not in jobs:
                new[kind, b] = Job(f"{kind}[{b}]", fn, spec, donate=() if kind == "reset" else (0,))
        for name, abl_env in ablations.items():  # each from its own reset: its state may hold other keys
            new["abl_reset", name] = Job(f"reset {name}", abl_env.reset, (keys,))
            new["abl", name] = Job(name, make_env_rollout(abl_env, args.steps, args.actions),
                                   (jax.eval_shape(abl_env.reset, keys), key_spec), donate=(0,))
        return new

    prepare("main", build_main)

    rng = jax.random.PRNGKey(args.seed)

    def run_pair(named: dict[str, tuple[Job, tuple]], batch: int):
        """Warm up each function once, then interleave the timed repeats. Inputs chain from each
        call's output (donated), so episodes progress and auto-resets happen as in training."""
        carry, times, warm = {}, {k: [] for k in named}, {}
        for k, (job, args0) in named.items():
            carry[k], warm[k] = timed(job.compiled, *args0)
        for _ in range(args.repeats):
            for k, (job, _) in named.items():
                out = carry[k]
                carry[k], dt = timed(job.compiled, *(out if isinstance(out, tuple) else (out,)))
                times[k].append(dt)
        entries = {k: rate_entry(named[k][0], times[k], batch, args.steps, substeps, warm[k]) for k in named}
        return entries, carry

    # Main table: env vs raw at each batch size.
    for b in batches:
        try:
            rng, kr, ka = jax.random.split(rng, 3)
            state = jax.block_until_ready(jobs["reset", b].compiled(jax.random.split(kr, b)))
            raw0 = jax.tree.map(jnp.copy, state.pipeline_state)
            entries, carry = run_pair({"env": (jobs["env", b], (state, ka)), "raw": (jobs["raw", b], (raw0,))}, b)
            final_state = carry["env"][0]
            row = {
                "num_envs": b,
                "env": entries["env"],
                "raw": entries["raw"],
                "ratio_env_over_raw": entries["env"]["control_steps_per_s"] / entries["raw"]["control_steps_per_s"],
                "reset_compile_s": jobs["reset", b].compile_s,
                "env_done_fraction_last_step": float(jnp.mean(final_state.done)),
                "env_nonfinite_last_step": float(jnp.mean(final_state.metrics["nonfinite"])),
                "peak_bytes_in_use": peak_bytes(),
            }
            del state, raw0, carry, final_state
        except Exception as exc:  # e.g. out of memory at the largest size: keep the rest
            row = {"num_envs": b, "error": f"{type(exc).__name__}: {exc}"[:2000]}
        report["results"].append(row)
        save()
        if "error" in row:
            log(f"[{b}] FAILED: {row['error'][:300]}")
        else:
            log(f"[{b}] env {row['env']['control_steps_per_s']:.4g}/s, raw {row['raw']['control_steps_per_s']:.4g}/s, "
                f"ratio {row['ratio_env_over_raw']:.3f}")

    # Raw solver variants.
    if args.variant_envs:
        b = args.variant_envs
        try:
            prepare("variants", build_variants)
            rng, kv = jax.random.split(rng)
            keys = jax.random.split(kv, b)
            named = {name: (jobs["var", name], (jax.block_until_ready(jobs["vinit", name].compiled(keys)),))
                     for name in VARIANTS}
            entries, carry = run_pair(named, b)
            del named
            base = entries["baseline"]["control_steps_per_s"]
            for name, e in entries.items():
                report["variants"].append({
                    "name": name, "num_envs": b, "model": describe_model(variant_models[name]),
                    **e, "speedup_vs_baseline": e["control_steps_per_s"] / base,
                    "state_finite": bool(jnp.all(jnp.isfinite(carry[name].qpos))),
                    "init_compile_s": jobs["vinit", name].compile_s,
                })
            del carry
        except Exception as exc:
            report["variants"].append({"error": f"{type(exc).__name__}: {exc}"[:2000]})
            log(f"variants FAILED: {report['variants'][-1]['error'][:300]}")
        save()

    # Env-step ablations, timed next to the full env and raw at the same batch.
    if ablations:
        b = args.profile_envs
        try:
            prepare("profile", build_profile)
            rng, kr, ka = jax.random.split(rng, 3)
            reset_keys = jax.random.split(kr, b)
            state = jax.block_until_ready(jobs["reset", b].compiled(reset_keys))
            named = {"env (wrapped, as in the table)": (jobs["env", b], (jax.tree.map(jnp.copy, state), ka))}
            for name in ablations:
                named[name] = (jobs["abl", name], (jobs["abl_reset", name].compiled(reset_keys), ka))
            named["raw mjx.step"] = (jobs["raw", b], (jax.tree.map(jnp.copy, state.pipeline_state),))
            del state
            entries, carry = run_pair(named, b)
            del carry, named
            raw = entries["raw mjx.step"]["control_steps_per_s"]
            for name, e in entries.items():
                report["profile"].append({"name": name, "num_envs": b, **e,
                                          "ratio_vs_raw": e["control_steps_per_s"] / raw})
        except Exception as exc:
            report["profile"].append({"error": f"{type(exc).__name__}: {exc}"[:2000]})
            log(f"profile FAILED: {report['profile'][-1]['error'][:300]}")
        save()

    report["meta"]["final_memory_stats"] = memory_stats()
    save()
    print_tables(report)
    return report


def _fmt_rate(x):
    return f"{x / 1e6:.3f}M" if x >= 1e5 else f"{x:.0f}"


def print_tables(report):
    meta = report["meta"]
    print()
    print(f"device: {meta['device_kind']} ({meta['platform']}), jax {meta['jax']}, mujoco {meta['mujoco']}, "
          f"mjx {meta['mujoco-mjx']}, brax {meta['brax']}; {meta['substeps']} substeps/control step; "
          f"{meta['steps']} steps x {meta['repeats']} repeats; actions {meta['actions']}; "
          f"compile {meta['compile_total_s']:.1f} s total ({meta['compile_workers']} worker(s)"
          f"{', XLA opt level 0' if meta['fast_compile'] else ''})"
          + (f"; env config {json.dumps(meta['env_config'])}" if meta.get("env_config") else ""))
    _print_table(["envs", "env ctrl steps/s", "raw ctrl steps/s", "env/raw", "env compile s", "raw compile s", "peak GiB"],
                 report["results"], lambda r: [
                     r["num_envs"], _fmt_rate(r["env"]["control_steps_per_s"]), _fmt_rate(r["raw"]["control_steps_per_s"]),
                     f"{r['ratio_env_over_raw']:.3f}", f"{r['env']['compile_s']:.1f}", f"{r['raw']['compile_s']:.1f}",
                     "n/a" if r["peak_bytes_in_use"] is None else f"{r['peak_bytes_in_use'] / 2**30:.2f}"])
    _print_table(["raw variant", "envs", "integrator", "iter/ls", "limited joints", "ctrl steps/s", "vs baseline", "finite"],
                 report["variants"], lambda v: [
                     v["name"], v["num_envs"], v["model"]["integrator"],
                     f"{v['model']['iterations']}/{v['model']['ls_iterations']}", v["model"]["limited_joints"],
                     _fmt_rate(v["control_steps_per_s"]), f"{v['speedup_vs_baseline']:.3f}", v["state_finite"]])
    _print_table(["env-step ablation", "envs", "ctrl steps/s", "vs raw"], report["profile"], lambda a: [
        a["name"], a["num_envs"], _fmt_rate(a["control_steps_per_s"]), f"{a['ratio_vs_raw']:.3f}"])


def _print_table(columns: list[str], entries: list[dict], cells) -> None:
    """A Markdown table, first column left-aligned and the rest right-aligned, one row per entry; an
    entry holding an "error" prints it instead of its cells. Nothing for no entries."""
    if not entries:
        return
    print()
    print("| " + " | ".join(columns) + " |")
    print("|---|" + "---:|" * (len(columns) - 1))
    for e in entries:
        row = [f"error: {e['error'][:100]}"] if "error" in e else [str(c) for c in cells(e)]
        print("| " + " | ".join(row) + " |")

if __name__ == "__main__":
    main()
