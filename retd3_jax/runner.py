"""A training run on disk: resolved config, metrics, checkpoints, evaluation, export, summary.

`train.py` parses flags into a config dict (`resolve_config`) and calls `run(config, run_dir)`.
The jitted work lives in `retd3_jax.training`; this module is the host loop around it: it only
logs, evaluates, checkpoints and exports between compiled chunks.

Run directory:
  config.json        the resolved config, the env's whole config included (what --resume continues)
  metrics.csv        one row per (report, seed): training and evaluation metrics
  tb/                the same metrics for TensorBoard
  checkpoints/       orbax checkpoints of the full training state (replay buffer if --save-buffer)
  policy.npz         the final policy of the first seed (policy_seed<S>.npz for every seed)
  snapshots/         with --snapshots: every seed's policy at every evaluation,
                     policy_seed<S>_<env steps>.npz (gait snapshots, learning-curve replays)
  final_eval.npz     per-step traces of the final evaluation episodes (com_height, y_deviation, ...)
  reward_curve.png   evaluation and training return against env steps
  summary.json       the end-of-run summary that is also printed
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import csv
import json
import math
import shutil
import signal
import sys
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from retd3_jax import envs, figures, policy_file
from retd3_jax.envs import walking
from retd3_jax.evaluation import SNAPSHOT_DIR, SNAPSHOT_PATTERN, eval_summary, make_multi_seed_evaluate, seed_keys
from retd3_jax.agents.off_policy import ALGORITHMS, AgentConfig
from retd3_jax.training import CONCURRENT_GRAPHS, TrainConfig, make_multi_seed
from retd3_jax.agents.ppo import PPOConfig
from retd3_jax.ppo_training import PPOTrainConfig, make_ppo_multi_seed

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.csv"
PRESETS = ("parallel", "paper")
# A resumed run may change only how long it goes on, how often it reports, and whether its updates
# overlap the env step (no saved state depends on that).
RESUMABLE_CHANGES = ("total_steps", "eval_every", "checkpoint_every", "progress", "snapshots", "overlap_learning")
# PPO's own hyperparameters (config keys ppo_<name>); lr, gamma and hidden are shared with the others.
PPO_KEYS = ("unroll_length", "num_minibatches", "update_epochs", "gae_lambda", "clip_eps", "entropy_coef")
ALGORITHM_NAMES = tuple(sorted(ALGORITHMS)) + ("ppo",)  # off-policy core + PPO
# Algorithms whose critic count is part of their definition (ppo: its one value network).
FIXED_CRITICS = {"td3": 2, "sac": 2, "ddpg": 1, "ppo": 1}
REPLAY_RATIO = 16  # parallel preset: gradient samples per collected transition
PARALLEL_CRITIC_LR = 3e-4
PARALLEL_TOTAL_STEPS = 5_000_000
# The walking standard is a success rate over at least this many episodes from fresh start states.
EVAL_EPISODES = walking.MIN_EPISODES
EVALUATIONS_PER_RUN = 10  # default eval_every = total_steps / 10 (an H100 evaluation takes ~2.5 s)
CHECKPOINTS_PER_RUN = 10  # default checkpoint_every = total_steps / 10
INT32_MAX = 2**31 - 1  # the device's step and update counters (JAX without x64)


class RunError(RuntimeError):
    """A problem with the run directory, its config or its checkpoints, with a message for the user."""


# ------------------------------------------------------------------------------------------------
# Config
# ------------------------------------------------------------------------------------------------


def defaults() -> dict[str, Any]:
    a = AgentConfig()
    return dict(
        algo="retd3", n_critics=a.n_critics, num_envs=512, total_steps=1_000_000, seeds=[0], preset="parallel",
        batch_size=None, updates_per_step=None, learning_starts=10_000, buffer_size=a.buffer_capacity,
        steps_per_chunk=None, eval_every=None, eval_episodes=EVAL_EPISODES, checkpoint_every=None, save_buffer=False,
        hidden=list(a.hidden), actor_lr=a.actor_lr, critic_lr=a.critic_lr, gamma=a.gamma, tau=a.tau,
        policy_delay=a.policy_delay, exploration_noise=a.exploration_noise, target_noise=a.target_noise,
        target_noise_clip=a.target_noise_clip, alpha=a.alpha, auto_alpha=a.auto_alpha, env={},
        start_states=envs.DEFAULT_START_STATES, overlap_learning=False, progress=True, snapshots=False, **{f"ppo_{k}": getattr(PPOConfig(), k) for k in PPO_KEYS},
    )


def resolve_config(overrides: dict[str, Any]) -> dict[str, Any]:
    """Defaults <- preset <- explicit overrides, then derived sizes; validated, JSON-able."""
    unknown = set(overrides) - set(defaults())
    if unknown:
        raise ValueError(f"unknown config keys: {sorted(unknown)}")
    preset = overrides.get("preset") or "parallel"
    if preset not in PRESETS:
        raise ValueError(f"--preset must be one of {PRESETS}, got {preset!r}")
    cfg = defaults()
    if preset == "paper":
        # Table 3 literally: one env, batch 256, one gradient update per env step, 1M env steps.
        # With --num-envs N, still one update per env step: N per batched step (derived below).
        cfg.update(num_envs=1, batch_size=256, total_steps=1_000_000)
    else:
        # Measured on the H100 (docs/training.md): with batches of 4096 the paper's critic lr 3e-3
        # learned slower than 3e-4. At the README's 512 envs, three seeds walked from 1.75M env
        # steps and all three at 5M ("The README command on the H100"); 1M is too few updates.
        cfg.update(critic_lr=PARALLEL_CRITIC_LR, total_steps=PARALLEL_TOTAL_STEPS)
    cfg.update({k: v for k, v in overrides.items() if v is not None})
    algo = cfg["algo"]
    if overrides.get("n_critics") is None and algo in FIXED_CRITICS:
        cfg["n_critics"] = FIXED_CRITICS[algo]
    if overrides.get("policy_delay") is None and algo in ("ddpg", "sac"):
        cfg["policy_delay"] = 1  # delayed policy updates are TD3's; DDPG and SAC update every step
    n = cfg["num_envs"]
    if cfg["batch_size"] is None:
        # Large batches keep the GPU busy; fewer, larger updates than Table 3 per collected
        # transition (docs/benchmarks.md has the measurements behind these choices).
        cfg["batch_size"] = int(min(4096, max(256, 2 * n)))
    if cfg["updates_per_step"] is None:
        # paper: Table 3's one update per env step; parallel: REPLAY_RATIO gradient samples per transition
        cfg["updates_per_step"] = n if preset == "paper" else max(1, math.ceil(REPLAY_RATIO * n / cfg["batch_size"]))
    if cfg["eval_every"] is None:
        cfg["eval_every"] = max(1, cfg["total_steps"] // EVALUATIONS_PER_RUN)
    if cfg["checkpoint_every"] is None:
        cfg["checkpoint_every"] = max(1, cfg["total_steps"] // CHECKPOINTS_PER_RUN)
    if cfg["steps_per_chunk"] is None:
        report = min(cfg["eval_every"], cfg["checkpoint_every"], max(cfg["total_steps"] // 20, n))
        cfg["steps_per_chunk"] = max(1, report // n)
    # The whole env config, not just the overrides: a later change of an env default must not
    # change a run that is resumed or replayed.
    cfg["env"] = envs.resolved_config(**cfg["env"])
    validate(cfg)
    return cfg


def validate(cfg: dict[str, Any]) -> None:
    def flag(name):
        return "--" + name.replace("_", "-")

    if cfg["algo"] not in ALGORITHM_NAMES:
        raise ValueError(f"{flag('algo')}: unknown algorithm {cfg['algo']!r}; available: {list(ALGORITHM_NAMES)}")
    for name in ("num_envs", "total_steps", "batch_size", "updates_per_step", "buffer_size", "steps_per_chunk",
                 "eval_every", "eval_episodes", "checkpoint_every", "policy_delay"):
        if not isinstance(cfg[name], int) or cfg[name] <= 0:
            raise ValueError(f"{flag(name)} must be a positive integer, got {cfg[name]!r}")
    for name in ("actor_lr", "critic_lr", "tau"):
        if not cfg[name] > 0:
            raise ValueError(f"{flag(name)} must be > 0, got {cfg[name]!r}")
    if not 0 < cfg["tau"] <= 1:
        raise ValueError(f"{flag('tau')} must be in (0, 1], got {cfg['tau']!r}")
    if not 0 <= cfg["gamma"] <= 1:
        raise ValueError(f"{flag('gamma')} must be in [0, 1], got {cfg['gamma']!r}")
    for name in ("exploration_noise", "target_noise", "target_noise_clip"):
        if not cfg[name] >= 0:
            raise ValueError(f"{flag(name)} must be >= 0, got {cfg[name]!r}")
    if cfg["learning_starts"] < 0:
        raise ValueError(f"{flag('learning_starts')} must be >= 0, got {cfg['learning_starts']}")
    if cfg["algo"] == "retd3" and cfg["n_critics"] < 2:
        raise ValueError(f"{flag('n_critics')} must be >= 2 for retd3 (it draws a pair of critics), got {cfg['n_critics']}")
    if cfg["algo"] in FIXED_CRITICS and cfg["n_critics"] != FIXED_CRITICS[cfg["algo"]]:
        raise ValueError(f"{flag('n_critics')}: {cfg['algo']} uses exactly {FIXED_CRITICS[cfg['algo']]} "
                         f"critic(s), got {cfg['n_critics']}")
    if not cfg["alpha"] > 0:
        raise ValueError(f"{flag('alpha')} must be > 0, got {cfg['alpha']!r}")
    if cfg["batch_size"] > cfg["buffer_size"]:
        raise ValueError(f"{flag('batch_size')} {cfg['batch_size']} is larger than {flag('buffer_size')} {cfg['buffer_size']}")
    if cfg["num_envs"] > cfg["buffer_size"]:
        raise ValueError(f"{flag('num_envs')} {cfg['num_envs']} is larger than {flag('buffer_size')} {cfg['buffer_size']}")
    if cfg["start_states"] not in envs.START_STATES:
        raise ValueError(f"{flag('start_states')} must be one of {list(envs.START_STATES)}, got {cfg['start_states']!r}")
    if not cfg["seeds"] or len(set(cfg["seeds"])) != len(cfg["seeds"]):
        raise ValueError(f"{flag('seeds')} must be distinct integers, got {cfg['seeds']}")
    if not cfg["hidden"] or min(cfg["hidden"]) <= 0:
        raise ValueError(f"{flag('hidden')} sizes must be positive, got {cfg['hidden']}")
    if cfg["algo"] == "ppo" and cfg["overlap_learning"]:
        raise ValueError(f"{flag('overlap_learning')} is for the off-policy algorithms; ppo learns from its own rollouts")
    if cfg["overlap_learning"] and cfg["updates_per_step"] % cfg["policy_delay"]:
        raise ValueError(f"{flag('overlap_learning')} needs {flag('updates_per_step')} ({cfg['updates_per_step']}) to be "
                         f"a multiple of {flag('policy_delay')} ({cfg['policy_delay']})")
    if cfg["algo"] == "ppo":
        for name in ("ppo_unroll_length", "ppo_num_minibatches", "ppo_update_epochs"):
            if not isinstance(cfg[name], int) or cfg[name] <= 0:
                raise ValueError(f"{flag(name)} must be a positive integer, got {cfg[name]!r}")
        samples = cfg["num_envs"] * cfg["ppo_unroll_length"]
        if samples % cfg["ppo_num_minibatches"]:
            raise ValueError(f"{flag('num_envs')} x {flag('ppo_unroll_length')} = {samples} samples per rollout "
                             f"do not split into {flag('ppo_num_minibatches')} {cfg['ppo_num_minibatches']} equal minibatches")
        if jax.device_count() > 1:
            raise ValueError(f"{flag('algo')} ppo runs on one device for now; jax sees {jax.device_count()} "
                             "(restrict it, e.g. CUDA_VISIBLE_DEVICES=0)")
        try:
            pcfg = ppo_config(cfg)
        except ValueError as e:
            raise ValueError(f"PPO hyperparameters: {e}") from None
    # The device counts env steps and gradient updates in int32 (JAX's default without x64), and a
    # run may overshoot total_steps by up to one chunk.
    if cfg["algo"] == "ppo":
        counted_steps = cfg["total_steps"] + pcfg.transitions_per_chunk
        iterations = -(-counted_steps // (cfg["num_envs"] * pcfg.ppo.unroll_length))
        counted_updates = iterations * pcfg.ppo.update_epochs * pcfg.ppo.num_minibatches
    else:
        counted_steps = cfg["total_steps"] + cfg["num_envs"] * cfg["steps_per_chunk"]
        counted_updates = (cfg["total_steps"] // cfg["num_envs"] + cfg["steps_per_chunk"]) * cfg["updates_per_step"]
    if max(counted_steps, counted_updates) > INT32_MAX:
        raise ValueError(f"{flag('total_steps')} {cfg['total_steps']} is too large: env steps and gradient updates "
                         f"are counted in int32 on the device, at most {INT32_MAX} including the last chunk")
    ndev = jax.device_count()
    if cfg["num_envs"] % ndev:
        raise ValueError(f"{flag('num_envs')} {cfg['num_envs']} does not divide across {ndev} devices")
    envs.make("LaikagoWalk", **cfg["env"])  # refuses unknown or invalid env overrides


def ppo_config(cfg: dict[str, Any]) -> PPOTrainConfig:
    """The PPO run of `cfg`: a chunk is about `steps_per_chunk` batched env steps, in whole rollouts."""
    pcfg = PPOConfig(lr=cfg["actor_lr"], gamma=cfg["gamma"], hidden=tuple(cfg["hidden"]),
                     **{k: cfg[f"ppo_{k}"] for k in PPO_KEYS})
    iterations = max(1, round(cfg["steps_per_chunk"] / pcfg.unroll_length))
    return PPOTrainConfig(ppo=pcfg, num_envs=cfg["num_envs"], iterations_per_chunk=iterations)


def make_trainer(cfg: dict[str, Any], wrapped_env) -> tuple[Any, Any, int]:
    """(init, train_chunk, transitions per chunk and seed) for the run's algorithm."""
    if cfg["algo"] == "ppo":
        pcfg = ppo_config(cfg)
        return (*make_ppo_multi_seed(wrapped_env, pcfg), pcfg.transitions_per_chunk)
    return (*make_multi_seed(wrapped_env, train_config(cfg)), cfg["num_envs"] * cfg["steps_per_chunk"])


def train_config(cfg: dict[str, Any]) -> TrainConfig:
    agent = AgentConfig(
        algo=cfg["algo"], n_critics=cfg["n_critics"], critic_lr=cfg["critic_lr"], actor_lr=cfg["actor_lr"],
        gamma=cfg["gamma"], tau=cfg["tau"], batch_size=cfg["batch_size"], buffer_capacity=cfg["buffer_size"],
        policy_delay=cfg["policy_delay"], target_noise=cfg["target_noise"],
        target_noise_clip=cfg["target_noise_clip"], exploration_noise=cfg["exploration_noise"],
        hidden=tuple(cfg["hidden"]), alpha=cfg["alpha"], auto_alpha=cfg["auto_alpha"],
    )
    return TrainConfig(agent=agent, num_envs=cfg["num_envs"], learning_starts=cfg["learning_starts"],
                       updates_per_step=cfg["updates_per_step"], steps_per_chunk=cfg["steps_per_chunk"],
                       overlap_learning=cfg["overlap_learning"])


def leaf_differences(saved: dict[str, Any], asked: dict[str, Any], prefix: str = "") -> list[str]:
    out = []
    for key, value in saved.items():
        if isinstance(value, dict):
            out += leaf_differences(value, asked[key], f"{prefix}{key}.")
        elif asked[key] != value:
            out.append(f"{prefix}{key} = {value!r}, asked for {asked[key]!r}")
    return out


@contextlib.contextmanager
def _timed(seconds: dict[str, float], phase: str):
    """Adds the time spent inside the block to seconds[phase]."""
    start = time.time()
    try:
        yield
    finally:
        seconds[phase] += time.time() - start


def _compiled(fn_or_future, seconds: dict[str, float]):
    """The compiled function, waiting for it if it is still compiling in a thread (a
    Future); the wait counts as compile time, so that the phases never overlap."""
    if not isinstance(fn_or_future, concurrent.futures.Future):
        return fn_or_future
    with _timed(seconds, "compile"):
        return fn_or_future.result()


def load_run_config(run_dir: Path, overrides: dict[str, Any]) -> dict[str, Any]:
    """The saved config of a run to resume, with the few changes a resume may make."""
    path = run_dir / CONFIG_FILE
    if not path.is_file():
        raise RunError(f"--resume {run_dir}: no {CONFIG_FILE} there; is this a run directory?")
    try:
        saved = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise RunError(f"--resume {run_dir}: {CONFIG_FILE} is corrupt ({e})") from e
    # Runs saved before the env config was stored whole hold only its overrides.
    saved["env"] = envs.resolved_config(**saved.get("env", {}))
    saved.setdefault("overlap_learning", False)  # runs saved before the setting existed learned after the step
    # Runs saved before the choice existed trained with fixed starts, except those of 2026-12-20
    # (fresh), whose checkpoints resume only with --start-states fresh: either may be asked for.
    if "start_states" not in saved:
        saved["start_states"] = overrides.get("start_states") or "fixed"
    if overrides.get("env") is not None:  # a conflict only if it would change the saved env
        overrides = {**overrides, "env": envs.resolved_config(saved["env"], **overrides["env"])}
    conflicts = [
        f"--{k.replace('_', '-')}: run has {saved.get(k)!r}, asked for {v!r}"
        for k, v in overrides.items()
        if v is not None and k not in RESUMABLE_CHANGES and k != "env" and saved.get(k) != v
    ]
    if overrides.get("env") is not None:
        conflicts += [f"--env-config: run has {d}" for d in leaf_differences(saved["env"], overrides["env"])]
    if conflicts:
        raise RunError(f"--resume {run_dir}: incompatible with the saved run:\n  " + "\n  ".join(conflicts))
    saved.update({k: v for k, v in overrides.items() if k in RESUMABLE_CHANGES and v is not None})
    validate(saved)
    return saved


# ------------------------------------------------------------------------------------------------
# Checkpoints
# ------------------------------------------------------------------------------------------------


# Only for runs whose config predates the start_states entry (see load_run_config): their
# checkpoints hold the start-state arrays of whichever choice they trained with.
LEGACY_START_STATES_HINT = (
    "this run's config predates --start-states, so fixed start states were assumed; runs saved on "
    "2026-12-20 trained with fresh start states: resume those with --start-states fresh"
)


def _check_fits(stored: dict[str, Any], wanted: dict[str, Any]) -> None:
    """Raise ValueError unless `stored` (orbax's array metadata) has `wanted`'s keys, shapes and dtypes."""
    if set(stored) != set(wanted):
        raise ValueError(f"{len(stored)} arrays stored, this run has {len(wanted)}")
    for key, want in wanted.items():
        have = stored[key]
        if tuple(have.shape) != tuple(want.shape) or np.dtype(have.dtype) != np.dtype(want.dtype):
            raise ValueError(f"array {key}: stored {tuple(have.shape)} {have.dtype}, run needs {want.shape} {want.dtype}")


class Checkpoints:
    """Orbax checkpoints of the whole training state; the replay buffer only if asked for."""

    def __init__(self, directory: Path, save_buffer: bool):
        import orbax.checkpoint as ocp

        self._ocp = ocp
        self.save_buffer = save_buffer
        self._closed = False
        self.manager = ocp.CheckpointManager(
            directory.absolute(),
            options=ocp.CheckpointManagerOptions(max_to_keep=2, enable_async_checkpointing=False),
            item_handlers=ocp.StandardCheckpointHandler(),  # lets `load` read the stored shapes alone
        )

    def _tree(self, ts) -> dict[str, Any]:
        tree = {"agent": ts.agent, "env_state": ts.env_state, "env_steps": ts.env_steps, "rng": ts.rng}
        if self.save_buffer:
            tree["buffer"] = ts.buffer
        return tree

    @staticmethod
    def _flat(tree) -> dict[str, Any]:
        # Orbax refuses zero-size arrays (MJX keeps a few, e.g. `act`); they carry no data, so
        # only the others are stored, keyed by their position in the tree.
        return {f"{i:05d}": x for i, x in enumerate(jax.tree.leaves(tree)) if x.size > 0}

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def save(self, ts, step: int, host: dict[str, float]) -> None:
        item = {"state": self._flat(self._tree(ts)), "host": {k: np.float64(v) for k, v in host.items()}}
        self.manager.save(step, args=self._ocp.args.StandardSave(item), force=True)
        self.manager.wait_until_finished()

    def load(self, template_ts, host_template: dict[str, float], hint: str = ""):
        """Read and check the latest checkpoint against the run's shapes (arrays or ShapeDtypeStructs).

        `hint`, if given, ends the error message of a checkpoint that does not fit.

        Called before anything compiles, so that a corrupt or mismatched checkpoint is an error at
        once rather than after minutes of compilation.
        """
        step = self.manager.latest_step()
        if step is None:
            raise RunError(f"no checkpoint in {self.manager.directory}")
        device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
        abstract = jax.tree.map(
            lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=getattr(x, "sharding", None) or device),
            {"state": self._flat(self._tree(template_ts)), "host": {k: np.float64(v) for k, v in host_template.items()}},
        )
        try:
            # Shapes first, from the metadata: a checkpoint of other networks is refused without
            # reading (or failing to read) its arrays.
            _check_fits(self.manager.item_metadata(step).tree["state"], abstract["state"])
            item = self.manager.restore(step, args=self._ocp.args.StandardRestore(abstract))
        except Exception as e:  # orbax raises many types for unreadable or mismatched files
            raise RunError(
                f"checkpoint {step} in {self.manager.directory} is corrupt or does not fit this run's "
                f"networks/critics/envs ({type(e).__name__}: {str(e).splitlines()[0][:300] if str(e) else ''})"
                + (f"; {hint}" if hint else "")
            ) from e
        return item["state"], step, {k: float(v) for k, v in item["host"].items()}

    def apply(self, ts, stored: dict[str, Any]):
        """`ts` (a freshly initialised state) with the arrays `load` read put in."""
        leaves, treedef = jax.tree.flatten(self._tree(ts))
        tree = jax.tree.unflatten(treedef, [stored.get(f"{i:05d}", x) for i, x in enumerate(leaves)])
        ts = ts.replace(agent=tree["agent"], env_state=tree["env_state"], env_steps=tree["env_steps"], rng=tree["rng"])
        if self.save_buffer:
            ts = ts.replace(buffer=tree["buffer"])
        return ts

    def close(self) -> None:
        if not self._closed:  # the normal end and the error path may both close
            self._closed = True
            self.manager.close()


# ------------------------------------------------------------------------------------------------
# Metrics
# ------------------------------------------------------------------------------------------------


class MetricsLog:
    """Long-format CSV (one row per report and seed) plus TensorBoard; flushed after every report."""

    def __init__(self, run_dir: Path, resume_from_step: int | None):
        self.path = run_dir / METRICS_FILE
        self.rows: list[dict[str, Any]] = []
        if resume_from_step is not None and self.path.is_file():
            with self.path.open() as f:
                # Rows written after the checkpoint we resume from would be duplicated: drop them.
                self.rows = [r for r in csv.DictReader(f) if float(r["env_steps"]) <= resume_from_step]
        self._write_all()
        from tensorboardX import SummaryWriter

        self.tb = SummaryWriter(str(run_dir / "tb"), purge_step=resume_from_step)

    def _fieldnames(self) -> list[str]:
        names: list[str] = []
        for r in self.rows:
            names += [k for k in r if k not in names]
        return names

    def _write_all(self) -> None:
        tmp = self.path.with_suffix(".tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self._fieldnames(), restval="")
            writer.writeheader()
            writer.writerows(self.rows)
        tmp.replace(self.path)

    def add(self, env_steps: int, per_seed: list[dict[str, float]], seeds: list[int]) -> None:
        for seed, values in zip(seeds, per_seed):
            self.rows.append({"env_steps": env_steps, "seed": seed, **values})
        self._write_all()
        for key in per_seed[0]:
            vals = [v[key] for v in per_seed if key in v and np.isfinite(v[key])]
            if vals:
                self.tb.add_scalar(key, float(np.mean(vals)), env_steps)
        self.tb.flush()

    def close(self) -> None:
        if self.tb is not None:  # the normal end and the error path may both close
            self.tb.close()
            self.tb = None


# ------------------------------------------------------------------------------------------------
# Evaluation summaries
# ------------------------------------------------------------------------------------------------


def _train_row(metrics: dict[str, np.ndarray], s: int) -> dict[str, float]:
    row = {}
    for k, v in metrics.items():
        if k == "env_steps":
            continue
        row[k.replace("/", "_")] = float(np.asarray(v)[s])
    return row


def reward_curve_png(rows: list[dict[str, Any]], path: Path, title: str) -> None:
    plt = figures.pyplot()
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    for key, label in (("eval_return", "evaluation return"), ("episode_return", "training episodes")):
        pts: dict[float, list[float]] = {}
        for r in rows:
            v = r.get(key, "")
            if v not in ("", None) and np.isfinite(float(v)):
                pts.setdefault(float(r["env_steps"]), []).append(float(v))
        if pts:
            x = np.array(sorted(pts))
            m = np.array([np.mean(pts[k]) for k in x])
            sd = np.array([np.std(pts[k]) for k in x])
            ax.plot(x, m, marker="o" if key == "eval_return" else None, ms=3, label=label)
            ax.fill_between(x, m - sd, m + sd, alpha=0.2)
    ax.set_xlabel("env steps")
    ax.set_ylabel("return (600-step episode)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# ------------------------------------------------------------------------------------------------
# The run
# ------------------------------------------------------------------------------------------------


# Measured on an H100 (docs/benchmarks.md, "Compile options"): the training chunk compiles in
# about 10 s less without XLA's Triton GEMM autotuning, and then trains about 7 % slower.
FAST_COMPILE_OPTIONS = {"xla_gpu_enable_triton_gemm": False}
# init runs once and the evaluation's 600 sequential small steps took the same 2.0 s with GPU
# autotuning off as with it on (H200, docs/benchmarks.md "The 30 s goal"), so they skip autotuning
# entirely; the training chunk keeps it, as untuned it trained 2.9 times slower.
FAST_COMPILE_SIDE_OPTIONS = {**FAST_COMPILE_OPTIONS, "xla_gpu_autotune_level": 0}


def chunk_compiler_options(options: dict[str, Any] | None) -> dict[str, Any]:
    """The training chunk's XLA options: `options`, and CUDA graphs that run independent kernels at once."""
    return {**(options or {}), **CONCURRENT_GRAPHS}


def run(cfg: dict[str, Any], run_dir: Path, resume: bool = False, fast_compile: bool = False,
        started: float | None = None) -> dict[str, Any]:
    """Train (or continue) the run in `run_dir`; returns the summary.

    Wall-clock figures count from this call, so they include building the env and compiling;
    `started` (time.time() at process start, as train.py passes it) adds what came before, the
    imports and flag parsing, as the summary's "startup_s".
    `fast_compile` compiles the chunk with FAST_COMPILE_OPTIONS and init and the evaluation with
    FAST_COMPILE_SIDE_OPTIONS (for short runs; the maths is the same).
    """
    launch = time.time()
    # When each step of a launch finished, in seconds from `launch` (summary.json "timeline_s"):
    # compiling and init overlap in threads, so only the order of events shows what waited for what.
    timeline: dict[str, float] = {}

    def mark(event: str) -> None:
        timeline[event] = round(time.time() - launch, 3)

    run_dir.mkdir(parents=True, exist_ok=True)
    if not resume:
        if (run_dir / CONFIG_FILE).exists():
            raise RunError(f"{run_dir} already holds a run; pass --resume {run_dir} to continue it, or another --logdir/--run-name")
        (run_dir / CONFIG_FILE).write_text(json.dumps(cfg, indent=2) + "\n")

    env = envs.make("LaikagoWalk", **cfg["env"])
    seeds = list(cfg["seeds"])
    init, train_chunk, per_chunk, evaluate = make_functions(cfg, env)
    checkpoints = Checkpoints(run_dir / "checkpoints", cfg["save_buffer"])
    keys, eval_keys = seed_keys(seeds)
    # Where this process's wall clock went (summary.json "seconds"): the 1M-steps-in-30-s goal
    # (docs/benchmarks.md) is decided by these, not by the training rate. "build" holds the env,
    # the functions, the checkpoint manager and the first device work (the keys).
    mark("built")
    seconds = {"build": time.time() - launch, "init": 0.0, "compile": 0.0, "train": 0.0, "evaluate": 0.0, "checkpoint": 0.0}
    host = {"wall_time": 0.0}
    start_step = None
    log = None
    # Whatever fails from here on closes the checkpoint manager and the log, a refused resume as
    # well as a crash: no orbax threads or open files left in a long-lived process.
    try:
        if resume and checkpoints.latest_step() is None:
            raise RunError(f"--resume {run_dir}: the run has no checkpoint yet; nothing to continue")
        # XLA compiles outside the GIL, so on one device init, the chunk and the evaluation compile
        # side by side from shapes alone (docs/benchmarks.md, "Where the compile time goes"). Tracing
        # holds the GIL, so the chunk, needed first, is traced alone before the others start, and
        # training does not wait for the evaluation: it finishes compiling during the first chunks.
        # init also runs in its thread as soon as it is compiled: its first run on a GPU pays for
        # loading the solver libraries' kernels (seconds on an H100), which then overlaps the chunk's
        # compilation. On several devices the sharded state's layouts are known only from init's
        # output, so init runs first.
        sharded = jax.device_count() > 1
        with _timed(seconds, "compile"):
            shapes = jax.block_until_ready(init(keys)) if sharded else jax.eval_shape(init, keys)
        if resume:  # a bad checkpoint is refused before anything is compiled for minutes
            saved_without_start_states = "start_states" not in json.loads((run_dir / CONFIG_FILE).read_text())
            hint = LEGACY_START_STATES_HINT if saved_without_start_states and cfg["start_states"] == "fixed" else ""
            with _timed(seconds, "init"):
                stored, start_step, host = checkpoints.load(shapes, host, hint)
        if resume:  # only now: a resume refused above leaves the run directory as it was
            (run_dir / CONFIG_FILE).write_text(json.dumps(cfg, indent=2) + "\n")
        # Two workers: init and the metrics log are what training waits for, so they start first. The
        # evaluation is first needed after a chunk or more; it is traced only once the log is open, as
        # both hold the GIL: with a warm cache, tracing it beside the log's import delayed training by
        # 4.3 s (H100, docs/benchmarks.md, "The 30 s launch on four H100s"). matplotlib's import,
        # needed last, takes the next free worker.
        pool = concurrent.futures.ThreadPoolExecutor(2)
        options, side_options = (FAST_COMPILE_OPTIONS, FAST_COMPILE_SIDE_OPTIONS) if fast_compile else (None, None)

        def compile_and_run_init():
            compiled = init.lower(keys).compile(side_options)
            mark("init compiled")
            out = jax.block_until_ready(compiled(keys))
            mark("init ran")
            return out

        def open_log():
            opened = MetricsLog(run_dir, start_step if resume else None)
            mark("metrics log opened")
            return opened

        def compile_evaluate(evaluate=evaluate):
            opened_log.result()
            lowered = evaluate.lower(shapes.agent.actor_params, eval_keys)
            mark("evaluation lowered")
            compiled = lowered.compile(side_options)
            mark("evaluation compiled")
            return compiled

        with _timed(seconds, "compile"):
            lowered_chunk = train_chunk.lower(shapes)
            mark("chunk lowered")
            initialised = None if sharded else pool.submit(compile_and_run_init)
            # Opening the log imports TensorBoard's writer: 3-4 s on the H200's host, on the critical
            # path when it followed the compilation (docs/benchmarks.md, "The launch, step by step").
            opened_log = pool.submit(open_log)
            evaluate = pool.submit(compile_evaluate)
            pool.submit(figures.pyplot)  # for the reward curve at the end, imported while XLA compiles
            train_chunk = lowered_chunk.compile(chunk_compiler_options(options))
            mark("chunk compiled")
        pool.shutdown(wait=False)
        print(f"compiled the training chunk in {seconds['compile']:.1f} s{' (--fast-compile)' if fast_compile else ''} "
              "(init and the evaluation compile on meanwhile)")
        with _timed(seconds, "init"):  # waiting for init and the metrics log (sharded: init already ran); a resume's load is counted here too
            ts = shapes if sharded else initialised.result()
            if resume:
                ts = checkpoints.apply(ts, stored)
                print(f"resumed {run_dir} at {start_step:,} env steps")
            log = opened_log.result()
        mark("training starts")

        env_steps = int(np.asarray(ts.env_steps)[0])
        total = cfg["total_steps"]
        next_eval = (env_steps // cfg["eval_every"] + 1) * cfg["eval_every"]
        next_ckpt = (env_steps // cfg["checkpoint_every"] + 1) * cfg["checkpoint_every"]
        latest_eval = float("nan")
        last_evaluation = None  # (env_steps, result): the final one is reused by `finish`

        stop = {"requested": False}

        def request_stop(signum, frame):  # finish the chunk, checkpoint, then exit
            stop["requested"] = True

        old_handler = signal.signal(signal.SIGTERM, request_stop)
        bar = _progress(cfg["progress"], total, env_steps)
        t0 = launch - host["wall_time"]
        try:
            while env_steps < total and not stop["requested"]:
                chunk_start = time.time()
                ts, metrics = train_chunk(ts)
                metrics = jax.tree.map(np.asarray, metrics)
                env_steps = int(metrics["env_steps"][0])
                if "first chunk done" not in timeline:
                    mark("first chunk done")
                chunk_s = time.time() - chunk_start
                seconds["train"] += chunk_s
                sps = per_chunk * len(seeds) / chunk_s
                rows = [dict(_train_row(metrics, s), steps_per_sec=sps, wall_time=time.time() - t0) for s in range(len(seeds))]
                if env_steps >= next_eval or env_steps >= total:
                    evaluate = _compiled(evaluate, seconds)
                    with _timed(seconds, "evaluate"):
                        last_evaluation = (env_steps, evaluate(ts.agent.actor_params, eval_keys))
                        ev = eval_summary(last_evaluation[1], env.config.episode_length)
                    for r, e in zip(rows, ev):
                        r.update(e)
                    latest_eval = float(np.mean([e["eval_return"] for e in ev]))
                    if cfg["snapshots"]:
                        export_policies(cfg, env, ts, ev, run_dir / SNAPSHOT_DIR, SNAPSHOT_PATTERN)
                    next_eval += cfg["eval_every"]
                log.add(env_steps, rows, seeds)
                if env_steps >= next_ckpt:
                    with _timed(seconds, "checkpoint"):
                        checkpoints.save(ts, env_steps, {"wall_time": time.time() - t0})
                    next_ckpt += cfg["checkpoint_every"]
                returns = [r["episode_return"] for r in rows if np.isfinite(r.get("episode_return", np.nan))]
                bar.update(env_steps, sps, latest_eval, float(np.mean(returns)) if returns else float("nan"))
        except KeyboardInterrupt:
            stop["requested"] = True
        except Exception:
            save_after_crash(checkpoints, ts, {"wall_time": time.time() - t0}, run_dir)
            raise
        finally:
            signal.signal(signal.SIGTERM, old_handler)
            bar.close()
        with _timed(seconds, "checkpoint"):
            save_latest(checkpoints, ts, {"wall_time": time.time() - t0})
            last_checkpoint = checkpoints.latest_step()
            checkpoints.close()
        log.close()
        if stop["requested"]:
            saved = f"last checkpoint at {last_checkpoint:,} env steps" if last_checkpoint is not None else "no checkpoint yet"
            print(f"stopped at {env_steps:,} env steps; {saved}. Continue with: python train.py --resume {run_dir}")
            return {"stopped": True, "env_steps": env_steps}
    finally:  # both close once: on the normal way out these are no-ops
        checkpoints.close()
        if log is not None:
            log.close()
    mark("training done")
    final = last_evaluation[1] if last_evaluation and last_evaluation[0] == env_steps else None
    startup = None if started is None else launch - started
    return finish(cfg, run_dir, env, ts, _compiled(evaluate, seconds), eval_keys, log.rows, t0, seconds, final,
                  launch={"startup_s": startup, "timeline_s": timeline})


def _intact(ts) -> bool:
    """False if `ts` was donated to a call that did not return (Ctrl-C or an error inside a chunk):
    then the last periodic checkpoint is what survives."""
    return not any(getattr(x, "is_deleted", lambda: False)() for x in jax.tree.leaves(ts))


def save_latest(checkpoints: "Checkpoints", ts, host: dict[str, float]) -> int | None:
    """Save `ts` unless it was lost or is saved already; its env steps, or None if it was lost."""
    if not _intact(ts):
        return None
    step = int(np.asarray(ts.env_steps)[0])
    if checkpoints.latest_step() != step:
        checkpoints.save(ts, step, host)
    return step


def save_after_crash(checkpoints: "Checkpoints", ts, host: dict[str, float], run_dir: Path) -> None:
    """On an error in the training loop (an evaluation, the log's disk, a policy export), save the
    state of the last whole chunk, if it survived, so that `--resume` loses nothing; the error
    itself is raised again by the caller. Orbax keeps the previous checkpoint beside it."""
    try:
        step = save_latest(checkpoints, ts, host)
        latest = checkpoints.latest_step()
    except Exception as e:  # the original error matters more; say why nothing newer was saved
        print(f"training failed, and saving its state failed too ({type(e).__name__}: {e})", file=sys.stderr)
        step = latest = None
    saved = f"the last checkpoint is at {latest:,} env steps" if latest is not None else "there is no checkpoint"
    print(f"training failed{f' after {step:,} env steps' if step is not None else ''}; {saved}. "
          f"Continue with: python train.py --resume {run_dir}", file=sys.stderr)


def make_functions(cfg: dict[str, Any], env) -> tuple[Any, Any, int, Any]:
    """(init, train_chunk, transitions per chunk and seed, evaluate): the jitted functions of a run
    on `env` (unwrapped), as `run` compiles them; `bench/compile_time.py` times the same ones."""
    episode_length = env.config.episode_length
    init, train_chunk, per_chunk = make_trainer(cfg, envs.wrap_for_training(env, episode_length, cfg["start_states"]))
    evaluate = jax.jit(make_multi_seed_evaluate(env, cfg["eval_episodes"], episode_length))
    return init, train_chunk, per_chunk, evaluate


def export_policies(cfg, env, ts, per_seed_eval, directory: Path, pattern: str) -> list[Path]:
    """One policy file per seed, named by `pattern` (fields: seed, env_steps); returns the paths."""
    spec = policy_file.task_spec(env.config)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, seed in enumerate(cfg["seeds"]):
        params = jax.tree.map(lambda x: np.asarray(x)[i], ts.agent.actor_params)
        steps = int(np.asarray(ts.env_steps)[i])
        extra = {"algo": cfg["algo"], "seed": seed, "env_steps": steps, "eval_return": per_seed_eval[i]["eval_return"]}
        paths.append(policy_file.save(directory / pattern.format(seed=seed, env_steps=steps), params, spec, extra))
    return paths


def finish(cfg, run_dir: Path, env, ts, evaluate, eval_keys, rows, t0: float, seconds: dict[str, float],
           result=None, launch: dict[str, Any] | None = None) -> dict[str, Any]:
    """The final evaluation (`result`, if the loop's last one was at the final step: the same
    params and keys would give the same episodes), policy files, reward curve and summary
    (`launch`: extra summary entries about the process's start)."""
    finish_start = time.time()
    seeds = list(cfg["seeds"])
    if result is None:
        result = evaluate(ts.agent.actor_params, eval_keys)
    per_seed = eval_summary(result, env.config.episode_length)
    r = jax.tree.map(np.asarray, result)
    np.savez_compressed(run_dir / "final_eval.npz", seeds=np.array(seeds), returns=r.returns, lengths=r.lengths,
                        rewards=r.rewards, alive=r.alive, **{f"metric_{k}": v for k, v in r.metrics.items()})

    paths = export_policies(cfg, env, ts, per_seed, run_dir, "policy_seed{seed}.npz")
    shutil.copyfile(paths[0], run_dir / policy_file.POLICY_FILENAME)

    reward_curve_png(rows, run_dir / "reward_curve.png", f"{algo_label(cfg['algo'], cfg['n_critics'])}, seeds {seeds}")
    keys = list(per_seed[0])
    seconds = dict(seconds, finish=time.time() - finish_start)
    wall_time = time.time() - t0
    env_steps = int(np.asarray(ts.env_steps)[0])
    for seed, p in zip(seeds, per_seed):
        p["seed"] = seed
        p.update(time_to_walk(rows, seed, (env_steps, p["eval_walking_rate"], wall_time)))
    walked = [p for p in per_seed if p["time_to_walk_env_steps"] is not None]
    first = min(walked, key=lambda p: p["time_to_walk_env_steps"]) if walked else None
    summary = {
        "algo": cfg["algo"], "n_critics": cfg["n_critics"], "seeds": seeds,
        "env_steps": env_steps, "wall_clock_s": wall_time,
        "seconds": {k: round(v, 3) for k, v in seconds.items()},
        **{k: float(np.mean([p[k] for p in per_seed])) for k in keys},
        **{f"{k}_std": float(np.std([p[k] for p in per_seed])) for k in keys},
        "eval_episodes": int(cfg["eval_episodes"]),
        # seeds whose final evaluation walks, and the earliest time to walk over the seeds
        "walking_seeds": sum(walking.seed_walks(p["eval_walking_rate"]) for p in per_seed),
        "time_to_walk_env_steps": None if first is None else first["time_to_walk_env_steps"],
        "time_to_walk_s": None if first is None else first["time_to_walk_s"],
        "per_seed": per_seed, "run_dir": str(run_dir),
        **(launch or {}),
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(format_summary(summary))
    return summary


def time_to_walk(rows: list[dict[str, Any]], seed: int, final: tuple[int, float, float]) -> dict[str, Any]:
    """The first evaluation of `seed` in the metrics `rows` (values as numbers or CSV text) whose
    walking rate reaches walking.WALKING_RATE_TO_WALK, as env steps and wall-clock seconds (None
    if none did); `final` (env steps, walking rate, wall clock) is the final evaluation's."""
    def number(v) -> float:
        return float(v) if v not in ("", None) else float("nan")

    evaluations = {int(number(r["env_steps"])): (number(r.get("eval_walking_rate")), number(r.get("wall_time")))
                   for r in rows if int(number(r["seed"])) == seed and np.isfinite(number(r.get("eval_walking_rate")))}
    evaluations.setdefault(final[0], final[1:])
    steps = walking.time_to_walk((k, rate) for k, (rate, _) in evaluations.items())
    return {"time_to_walk_env_steps": steps, "time_to_walk_s": None if steps is None else evaluations[steps][1]}


def algo_label(algo: str, n_critics: int) -> str:
    return f"{algo} (N={n_critics})" if algo == "retd3" else algo


def format_summary(s: dict[str, Any]) -> str:
    def pm(k, fmt):
        return f"{format(s[k], fmt)} +- {format(s[k + '_std'], fmt)}"

    return "\n".join([
        f"== {algo_label(s['algo'], s['n_critics'])}, {len(s['seeds'])} seed(s), {s['env_steps']:,} env steps, "
        f"{s['wall_clock_s']:.1f} s wall clock ==",
        f"final eval return      {pm('eval_return', '.1f')}   (episode length {pm('eval_length', '.0f')})",
        f"COM height band        {pm('eval_com_band', '.3f')} m   (mean height {pm('eval_com_mean', '.3f')} m)",
        f"lateral y deviation    {pm('eval_y_deviation', '.3f')} m",
        f"forward distance       {pm('eval_forward_distance', '.2f')} m",
        walking_line(s),
        f"walking rate per seed  " + ", ".join(
            f"{p['seed']}: {p['eval_walking_rate'] * 100:.0f} %" + (f" (walked at {p['time_to_walk_env_steps']:,})"
                                                           if p.get("time_to_walk_env_steps") is not None else "")
            for p in s["per_seed"]),
        *(["wall clock (process)   " + ", ".join(f"{k} {v:.1f} s" for k, v in s["seconds"].items())]
          if "seconds" in s else []),
        *([f"before the run         {s['startup_s']:.1f} s (imports, flags); "
           f"{s['startup_s'] + s['wall_clock_s']:.1f} s in all"] if s.get("startup_s") is not None else []),
        f"run directory          {s['run_dir']}  (policy.npz, reward_curve.png, metrics.csv)",
    ])


def walking_line(s: dict[str, Any]) -> str:
    """The summary's walking verdict: how many seeds walk at the end, and when the first one did."""
    std = walking.WALKING_STANDARD
    first = (f"first at {s['time_to_walk_env_steps']:,} env steps, {s['time_to_walk_s']:.1f} s"
             if s.get("time_to_walk_env_steps") is not None else "none reached it")
    return (f"walking (>= {walking.WALKING_RATE_TO_WALK * 100:.0f} % of {s['eval_episodes']} episodes): "
            f"{s['walking_seeds']} of {len(s['seeds'])} seeds; {first}   (an episode walks: whole episode, "
            f">= {std.min_forward_distance:g} m, |y| <= {std.max_y_deviation:g} m, COM band <= {std.max_com_band:g} m)")


class _progress:
    """tqdm bar over env steps with steps/s, ETA and the latest evaluation return."""

    def __init__(self, enabled: bool, total: int, start: int):
        from tqdm import tqdm

        self.bar = tqdm(total=total, initial=start, unit="step", unit_scale=True, dynamic_ncols=True,
                        disable=not enabled, desc="training")
        self.last = start
        self.train_return = float("nan")

    def update(self, env_steps: int, sps: float, eval_return: float, train_return: float) -> None:
        """train_return: mean return of the training episodes that ended in this report, NaN if none."""
        self.bar.update(env_steps - self.last)
        self.last = env_steps
        # Episodes end only every few reports: show the last one that did, not NaN in between.
        self.train_return = train_return if np.isfinite(train_return) else self.train_return
        self.bar.set_postfix_str(self.postfix(sps, eval_return, self.train_return))

    @staticmethod
    def postfix(sps: float, eval_return: float, train_return: float) -> str:
        def shown(x: float) -> str:
            return f"{x:.1f}" if np.isfinite(x) else "-"

        return f"{sps:,.0f} steps/s, eval {shown(eval_return)}, train ep {shown(train_return)}"

    def close(self) -> None:
        self.bar.close()
