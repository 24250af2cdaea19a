"""A run directory: its config, metrics log, checkpoints, policy files and summary.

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

import csv
import json
import logging
import shutil
import sys
from pathlib import Path
from typing import Any

import jax
import numpy as np

from retd3_jax import envs, figures, policy_file, robot
from retd3_jax.agents.off_policy import ENSEMBLE_ALGORITHMS
from retd3_jax.config import RESUMABLE_CHANGES, defaults, legacy_normalization, flag, validate
from retd3_jax.envs import walking

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.csv"
SUMMARY_FILE = "summary.json"


class RunError(RuntimeError):
    """A problem with the run directory, its config or its checkpoints, with a message for the user."""


class SaveError(RunError):
    """A checkpoint that could not be saved (a full disk, a read-only folder)."""


def leaf_differences(saved: dict[str, Any], asked: dict[str, Any], prefix: str = "") -> list[str]:
    """'key = saved, asked for asked' for every leaf of two nested configs that differs."""
    out = []
    for key, value in saved.items():
        if isinstance(value, dict):
            out += leaf_differences(value, asked[key], f"{prefix}{key}.")
        elif asked[key] != value:
            out.append(f"{prefix}{key} = {value!r}, asked for {asked[key]!r}")
    return out


# What a config without these keys trained with: learning after the env step, and each env
# restarting from its own first start state (a resume may ask for fresh starts instead, which the
# checkpoint's start-state arrays then have to fit; LEGACY_START_STATES_HINT says so).
LEGACY_VALUES = {"overlap_learning": False, "start_states": "fixed"}
LEGACY_START_STATES_HINT = (
    "this run's config has no start_states entry, so fixed start states were assumed; if it trained "
    "with fresh start states, resume it with --start-states fresh"
)


def write_config(run_dir: Path, cfg: dict[str, Any]) -> None:
    (run_dir / CONFIG_FILE).write_text(json.dumps(cfg, indent=2) + "\n")


def read_config(run_dir: Path) -> dict[str, Any]:
    """A run directory's config.json as saved; RunError if there is none or it is unreadable."""
    path = run_dir / CONFIG_FILE
    if not path.is_file():
        raise RunError(f"--resume {run_dir}: no {CONFIG_FILE} there; is this a run directory?")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise RunError(f"--resume {run_dir}: {CONFIG_FILE} is corrupt ({e})") from e


def load_run_config(run_dir: Path, overrides: dict[str, Any]) -> dict[str, Any]:
    """The saved config of a run to resume, with the few changes a resume may make (`overrides`:
    flags as given, None where not), validated."""
    saved = read_config(run_dir)
    # A config may hold only the env's overrides: it resolves against the env's defaults, but for the
    # MJX model, which is the one it trained under.
    saved["env"] = envs.resolved_config(**robot.with_model_before_options(saved.get("env", {})))
    for key, value in LEGACY_VALUES.items():
        if key not in saved:
            saved[key] = overrides.get(key) or value
    saved.setdefault("normalize_observations", legacy_normalization(saved.get("algo", "retd3")))
    # Any other option newer than the run takes its default, as it did not exist to differ.
    saved = {**{k: v for k, v in defaults().items() if v is not None}, **saved}
    if overrides.get("env") is not None:  # a conflict only if it would change the saved env
        overrides = {**overrides, "env": envs.resolved_config(saved["env"], **overrides["env"])}
    conflicts = [
        f"{flag(k)}: run has {saved.get(k)!r}, asked for {v!r}"
        for k, v in overrides.items()
        if v is not None and k not in RESUMABLE_CHANGES and k != "env" and saved.get(k) != v
    ]
    if overrides.get("env") is not None:
        conflicts += [f"{flag('env')}: run has {d}" for d in leaf_differences(saved["env"], overrides["env"])]
    if conflicts:
        raise RunError(f"--resume {run_dir}: incompatible with the saved run:\n  " + "\n  ".join(conflicts))
    saved.update({k: v for k, v in overrides.items() if k in RESUMABLE_CHANGES and v is not None})
    validate(saved)
    return saved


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

    def __init__(self, directory: Path, save_buffer: bool, keep: int = 0):
        """`keep`: how many of the newest checkpoints a save leaves on disk, 0 for all (what a
        reader passes: it deletes nothing)."""
        import orbax.checkpoint as ocp

        self._ocp = ocp
        self.save_buffer = save_buffer
        self._closed = False
        self.manager = ocp.CheckpointManager(
            directory.absolute(),
            options=ocp.CheckpointManagerOptions(max_to_keep=keep or None, enable_async_checkpointing=False),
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
        """RunError in one line if the save fails (a full disk, a read-only folder): orbax's own
        error runs to hundreds of lines, and its threads log each failed write with a traceback,
        so its log is silenced while it saves. What a failed save wrote is removed."""
        item = {"state": self._flat(self._tree(ts)), "host": {k: np.float64(v) for k, v in host.items()}}
        absl_log = logging.getLogger("absl")
        level = absl_log.level
        absl_log.setLevel(logging.CRITICAL)
        try:
            self.manager.save(step, args=self._ocp.args.StandardSave(item), force=True)
            self.manager.wait_until_finished()
        except Exception as e:
            for tmp in Path(self.manager.directory).glob(f"{step}.orbax-checkpoint-tmp*"):
                shutil.rmtree(tmp, ignore_errors=True)
            raise SaveError(f"saving checkpoint {step} in {self.manager.directory} failed ({error_line(e)})") from e
        finally:
            absl_log.setLevel(level)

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
                f"networks/critics/envs ({error_line(e)})"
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


class MetricsLog:
    """Long-format CSV (one row per report and seed) plus TensorBoard; flushed after every report."""

    def __init__(self, run_dir: Path, resume_from_step: int | None):
        self.path = run_dir / METRICS_FILE
        self.rows: list[dict[str, Any]] = []
        self.last_step: int | None = None  # of the last report added
        if resume_from_step is not None and self.path.is_file():
            with self.path.open() as f:
                # Rows written after the checkpoint we resume from would be duplicated: drop them.
                self.rows = [r for r in csv.DictReader(f) if float(r["env_steps"]) <= resume_from_step]
        self._write_all()
        from tensorboardX import SummaryWriter

        self.tb = SummaryWriter(str(run_dir / "tb"), purge_step=resume_from_step)

    def _fieldnames(self, rows: list[dict[str, Any]]) -> list[str]:
        names = ["env_steps", "seed"]  # a header even before the first row
        for r in rows:
            names += [k for k in r if k not in names]
        return names

    def _write_all(self, rows: list[dict[str, Any]] | None = None) -> None:
        rows = self.rows if rows is None else rows
        tmp = self.path.with_suffix(".tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self._fieldnames(rows), restval="")
            writer.writeheader()
            writer.writerows(rows)
        tmp.replace(self.path)

    def add(self, env_steps: int, per_seed: list[dict[str, float]], seeds: list[int]) -> None:
        """The rows of one report; again after a failure, its CSV rows are written once."""
        if env_steps != self.last_step:
            rows = self.rows + [{"env_steps": env_steps, "seed": seed, **values} for seed, values in zip(seeds, per_seed)]
            self._write_all(rows)
            self.rows, self.last_step = rows, env_steps
        for key in per_seed[0]:
            vals = [v[key] for v in per_seed if key in v and np.isfinite(v[key])]
            if vals:
                self.tb.add_scalar(key, float(np.mean(vals)), env_steps)
        self.tb.flush()

    def close(self) -> None:
        if self.tb is not None:  # the normal end and the error path may both close
            self.tb.close()
            self.tb = None


def export_policies(cfg, env, actor_params, env_steps, eval_returns, directory: Path, pattern: str) -> list[Path]:
    """One policy file per seed (actor_params and env_steps with a leading seed axis; eval_returns:
    each seed's evaluation return, None where not evaluated), named by `pattern` (fields: seed,
    env_steps); returns the paths."""
    spec = policy_file.task_spec(env.config)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, seed in enumerate(cfg["seeds"]):
        params = jax.tree.map(lambda x: np.asarray(x)[i], actor_params)
        steps = int(np.asarray(env_steps)[i])
        extra = {"algo": cfg["algo"], "seed": seed, "env_steps": steps, "eval_return": eval_returns[i]}
        paths.append(policy_file.save(directory / pattern.format(seed=seed, env_steps=steps), params, spec, extra))
    return paths


def export_run_policies(cfg, env, run_dir: Path, actor_params, env_steps, eval_returns) -> Path:
    """policy_seed<S>.npz for every seed and policy.npz (the first seed's) in `run_dir`; the latter's path."""
    paths = export_policies(cfg, env, actor_params, env_steps, eval_returns, run_dir, "policy_seed{seed}.npz")
    shutil.copyfile(paths[0], run_dir / policy_file.POLICY_FILENAME)
    return run_dir / policy_file.POLICY_FILENAME


def checkpoint_on_disk(run_dir: Path) -> int | None:
    """The env steps of the latest checkpoint in `run_dir` (an orbax step folder, written whole
    or not at all), without opening a manager; None if there is none."""
    folder = run_dir / "checkpoints"
    steps = [int(p.name) for p in folder.iterdir() if p.name.isdigit()] if folder.is_dir() else []
    return max(steps) if steps else None


def restart(run_dir: Path) -> None:
    """Clear what a run stopped before its first checkpoint left, but its config: the metrics and
    TensorBoard files of steps no checkpoint holds."""
    for name in (METRICS_FILE, "tb"):
        path = run_dir / name
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()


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


def save_after_crash(checkpoints: "Checkpoints", ts, host: dict[str, float], run_dir: Path,
                     log: "MetricsLog | None" = None, pending=None, seeds=None, save: bool = True) -> None:
    """On an error in the training loop (an evaluation, the log's disk, a policy export), save the
    state of the last whole chunk, if it survived, so that `--resume` loses nothing; the error
    itself is raised again by the caller. Orbax keeps the previous checkpoint beside it.

    `pending`: (env steps, rows) of a chunk that finished but whose rows are not in the `log` yet.
    They are written first, and if they cannot be, that chunk's state is not saved: every
    checkpoint has its metrics rows (a resume drops the rows after its checkpoint, and would
    leave a gap in their place). `save=False`: the error was this save failing, not tried again."""
    step, what = None, "writing its metrics"
    try:
        if pending is not None:
            log.add(*pending, seeds)
        what = "saving its state"
        step = save_latest(checkpoints, ts, host) if save else None
    except Exception as e:  # the original error matters more; say why nothing newer was saved
        print(f"training failed, and {what} failed too ({error_line(e)})", file=sys.stderr)
    latest = checkpoint_on_disk(run_dir)  # what is on disk, whatever the manager's state after a failed save
    saved = f"the last checkpoint is at {latest:,} env steps" if latest is not None else "there is no checkpoint"
    print(f"training failed{f' after {step:,} env steps' if step is not None else ''}; {saved}. "
          f"Continue with: python train.py --resume {run_dir}", file=sys.stderr)


def error_line(e: BaseException) -> str:
    """'Type: first line' of an exception, at most 300 characters: orbax's errors run to hundreds of lines."""
    text = str(e).strip()
    return f"{type(e).__name__}: {text.splitlines()[0][:300]}" if text else type(e).__name__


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


def nonfinite_steps(rows: list[dict[str, Any]]) -> tuple[int, int | None]:
    """(env steps with non-finite physics, over all seeds; the env steps at the end of the first
    report that had any, None if none) from the metrics `rows` (numbers or CSV text). A report's
    step_nonfinite is the fraction of its steps (over envs and steps) that went non-finite."""
    def number(v) -> float:
        return float(v) if v not in ("", None) else float("nan")

    count, first, previous = 0, None, {}
    for r in rows:
        seed, steps, fraction = int(number(r["seed"])), int(number(r["env_steps"])), number(r.get("step_nonfinite"))
        if np.isfinite(fraction) and fraction > 0:
            count += max(1, round(fraction * (steps - previous.get(seed, 0))))
            first = steps if first is None else min(first, steps)
        previous[seed] = steps
    return count, first


def nonfinite_line(s: dict[str, Any]) -> str:
    return (f"NON-FINITE STEPS       {s['nonfinite_env_steps']:,} env steps had non-finite physics (first in the "
            f"report at {s['nonfinite_first_env_steps']:,} env steps; metrics.csv step_nonfinite): the env's "
            "config makes the simulation diverge, and these results are not to be trusted")


def algo_label(algo: str, n_critics: int) -> str:
    return f"{algo} (N={n_critics})" if algo in ENSEMBLE_ALGORITHMS else algo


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
        *([nonfinite_line(s)] if s.get("nonfinite_env_steps") else []),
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


def write_final_artefacts(cfg: dict[str, Any], run_dir: Path, env, ts, result, per_seed: list[dict[str, Any]],
                          rows: list[dict[str, Any]]) -> None:
    """final_eval.npz (the final evaluation's traces), every seed's policy file (policy.npz: the
    first seed's) and reward_curve.png."""
    r = jax.tree.map(np.asarray, result)
    np.savez_compressed(run_dir / "final_eval.npz", seeds=np.array(cfg["seeds"]), returns=r.returns,
                        lengths=r.lengths, rewards=r.rewards, alive=r.alive,
                        **{f"metric_{k}": v for k, v in r.metrics.items()})
    export_run_policies(cfg, env, run_dir, ts.agent.deployed_actor(), ts.env_steps, [p["eval_return"] for p in per_seed])
    reward_curve_png(rows, run_dir / "reward_curve.png",
                     f"{algo_label(cfg['algo'], cfg['n_critics'])}, seeds {list(cfg['seeds'])}")


def summarise(cfg: dict[str, Any], run_dir: Path, per_seed: list[dict[str, Any]], rows: list[dict[str, Any]],
              env_steps: int, wall_time: float, extra: dict[str, Any]) -> dict[str, Any]:
    """The end-of-run summary: means and population stds over seeds of the final evaluation's
    columns, the walking verdict with each seed's time to walk (from the metrics `rows`), and
    `extra` (where the process's time went); written to summary.json and printed."""
    keys = list(per_seed[0])
    per_seed = [dict(p, seed=seed, **time_to_walk(rows, seed, (env_steps, p["eval_walking_rate"], wall_time)))
                for seed, p in zip(cfg["seeds"], per_seed)]
    walked = [p for p in per_seed if p["time_to_walk_env_steps"] is not None]
    nonfinite, first_nonfinite = nonfinite_steps(rows)
    first = min(walked, key=lambda p: p["time_to_walk_env_steps"]) if walked else None
    summary = {
        "algo": cfg["algo"], "n_critics": cfg["n_critics"], "seeds": list(cfg["seeds"]),
        "env_steps": env_steps, "wall_clock_s": wall_time,
        **{k: float(np.mean([p[k] for p in per_seed])) for k in keys},
        **{f"{k}_std": float(np.std([p[k] for p in per_seed])) for k in keys},
        "eval_episodes": int(cfg["eval_episodes"]),
        # seeds whose final evaluation walks, and the earliest time to walk over the seeds
        "walking_seeds": sum(walking.seed_walks(p["eval_walking_rate"]) for p in per_seed),
        "time_to_walk_env_steps": None if first is None else first["time_to_walk_env_steps"],
        "time_to_walk_s": None if first is None else first["time_to_walk_s"],
        "per_seed": per_seed, "run_dir": str(run_dir),
        "nonfinite_env_steps": nonfinite, "nonfinite_first_env_steps": first_nonfinite,
        **extra,
    }
    (run_dir / SUMMARY_FILE).write_text(json.dumps(summary, indent=2) + "\n")
    print(format_summary(summary))
    return summary
