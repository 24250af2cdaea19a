"""Experiments of the paper: algorithms side by side, and RE-TD3's ensemble size N.

    python -m retd3_jax.experiments compare --out exp/ --algos retd3 td3 sac ppo ddpg --num-envs 4096
    python -m retd3_jax.experiments ablate-n --out exp/ --n-values 2 3 4 5 6 8 10 --num-envs 4096
    python -m retd3_jax.experiments tune --out exp/ --algos retd3 td3 sac ppo ddpg --learning-rates 1e-4 3e-4 1e-3
    python -m retd3_jax.experiments tune-table --runs exp/ --seeds 0 1 2 --out tables/   # from existing runs
    python -m retd3_jax.experiments plot --runs exp/retd3_n4 exp/td3 ...    # re-draw from run dirs
    python -m retd3_jax.experiments stats --runs exp/ --all-pairs    # IQM, intervals, P(improvement) only
    python -m retd3_jax.experiments curves --series RE-TD3=runs/a TD3=runs/b --out curves.png   # runs in progress too
    python -m retd3_jax.experiments sensitivity --runs exp/retd3_n4 exp/td3 --generator --out tables/   # the standard varied

`compare` trains one run directory per algorithm under --out (`<algo>_n<N>` for RE-TD3 and its
ablations retd3_pair and retd3_mean, the algorithm's name otherwise), `ablate-n` one per N
(`retd3_n<N>`), `tune` one per algorithm and learning rate (`<name>_lr<rate>`: the tuning budget,
`retd3_jax.tuning`), each with all --seeds side by side in one jit (`retd3_jax.runner.run`); the
same --out can hold compare and ablate-n, and they then share RE-TD3's N = 4 run. A run whose
directory already has summary.json is skipped, one that was cut off is resumed from its last
checkpoint (or restarted if it had none), so rerunning the same command continues an interrupted
experiment. A directory trained with a different config is refused, not reused. Then the figures
and tables (`retd3_jax.figures`) go to OUT/figures/<command>/.

Every training flag of train.py is passed through (--num-envs, --total-steps, --seeds,
--eval-every, --hidden, --env-config JSON, ...; `--help` lists them), each to the algorithms that
read it (--batch-size to the off-policy ones, --ppo-* to PPO); --algo-config adds per-algorithm
overrides. Unlike train.py, the default is three seeds and --snapshots on (the gait figures need
them). docs/experiments.md describes every output.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path
from typing import Any, Sequence

from retd3_jax.config import flag as _flag, parse_env_config, parse_integer, parse_json_object

DEFAULT_ALGOS = ("retd3", "td3", "sac", "ppo", "ddpg")
DEFAULT_N_VALUES = (2, 3, 4, 5, 6, 8, 10)
DEFAULT_SEEDS = (0, 1, 2)
DEFAULT_LEARNING_RATES = (1e-4, 3e-4, 1e-3)
# Keys a finished or cut-off run may differ in from the experiment's config and still be reused.
REUSABLE_DIFFERENCES = ("progress", "keep_checkpoints")
# config.defaults() keys that are not plain pass-through flags here.
OWN_FLAGS = ("algo", "n_critics")


class ExperimentError(RuntimeError):
    """A problem with the experiment's arguments or directories, with a message for the user."""


# ------------------------------------------------------------------------------------------------
# Flags
# ------------------------------------------------------------------------------------------------


def _scalar(text: str) -> Any:
    """An integer if it is one, else a float, else the text (for config keys without a default)."""
    try:
        return parse_integer(text)
    except argparse.ArgumentTypeError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def add_training_flags(p: argparse.ArgumentParser) -> None:
    """One flag per key of `config.defaults()` (so new training options pass through unchanged),
    typed after its default; unset flags keep the runner's defaults."""
    from retd3_jax import config, envs

    g = p.add_argument_group("training (passed to every run; see train.py --help)")
    for key, default in config.defaults().items():
        if key in OWN_FLAGS:
            continue
        shown = "derived from the preset and --num-envs" if default is None else repr(default)
        kw: dict[str, Any] = {"dest": key, "default": None, "help": f"runner default: {shown}"}
        if key == "seeds":
            kw.update(type=parse_integer, nargs="+", help=f"seeds, trained side by side (default {' '.join(map(str, DEFAULT_SEEDS))})")
        elif key == "snapshots":
            kw.update(action=argparse.BooleanOptionalAction,
                      help="export every seed's policy at every evaluation (default on: the gait figures use them)")
        elif isinstance(default, bool):
            kw.update(action=argparse.BooleanOptionalAction)
        elif isinstance(default, dict):
            kw.update(type=parse_env_config, metavar="JSON",
                      help="LaikagoWalk config overrides, e.g. '{\"episode_length\": 300}', or a named set: robust")
        elif isinstance(default, list):
            kw.update(type=parse_integer if all(isinstance(v, int) for v in default) else _scalar, nargs="+")
        elif key == "preset":
            kw.update(choices=list(config.PRESETS))
        elif key == "start_states":
            kw.update(choices=list(envs.START_STATES))
        elif isinstance(default, int):
            kw.update(type=parse_integer)
        elif isinstance(default, float):
            kw.update(type=float)
        elif isinstance(default, str):
            kw.update(type=str)
        else:
            kw.update(type=_scalar)
        g.add_argument(_flag(key), **kw)
    g.add_argument("--algo-config", type=parse_json_object, default={}, metavar="JSON",
                   help='per-algorithm overrides on top of the flags, e.g. \'{"ppo": {"num_envs": 2048}}\'')


def add_figure_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("figures")
    g.add_argument("--no-render", dest="render", action="store_false",
                   help="no gait filmstrips or videos (they need an OpenGL backend: EGL, OSMesa or a display)")
    g.add_argument("--no-video", dest="video", action="store_false", help="filmstrips only, no rollout video")
    g.add_argument("--gait-steps", type=parse_integer, nargs="+", default=None, metavar="STEPS",
                   help="env steps of the gait filmstrips (nearest snapshot each; default --gait-count spread evenly)")
    g.add_argument("--gait-count", type=parse_integer, default=4, help="filmstrips per run without --gait-steps (default 4)")
    g.add_argument("--gait-frames", type=parse_integer, default=8, help="frames per filmstrip (default 8)")
    g.add_argument("--gait-seconds", type=float, default=1.0, help="simulated seconds a filmstrip spans (default 1)")
    add_stats_flags(p)


def add_stats_flags(p: argparse.ArgumentParser) -> None:
    from retd3_jax.stats import Bootstrap

    g = p.add_argument_group("statistics (stats.md, stats.json: IQM, bootstrap intervals, P(improvement))")
    g.add_argument("--reference", default=None, metavar="LABEL",
                   help="the learner P(improvement) compares every other with (default RE-TD3 at N = 4, "
                        "else the first RE-TD3 run, else the first run), as labelled in the tables")
    g.add_argument("--all-pairs", action="store_true", help="also a verdict for every pair of learners")
    g.add_argument("--bootstrap-reps", type=parse_integer, default=Bootstrap.reps,
                   help=f"bootstrap replications per interval (default {Bootstrap.reps})")
    g.add_argument("--bootstrap-seed", type=parse_integer, default=Bootstrap.seed,
                   help=f"seed of every bootstrap, for reproducible tables (default {Bootstrap.seed})")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m retd3_jax.experiments", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    c = sub.add_parser("compare", help="train several algorithms, then plot", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("--algos", nargs="+", default=list(DEFAULT_ALGOS), help=f"algorithms (default {' '.join(DEFAULT_ALGOS)})")
    c.add_argument("--n-critics", type=parse_integer, default=None,
                   help="the N of retd3, retd3_pair and retd3_mean (default the runner's, 4)")

    a = sub.add_parser("ablate-n", help="train RE-TD3 for several N, then plot", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    a.add_argument("--n-values", type=parse_integer, nargs="+", default=list(DEFAULT_N_VALUES),
                   help=f"ensemble sizes (default {' '.join(map(str, DEFAULT_N_VALUES))})")
    t = sub.add_parser("tune", help="train every algorithm at several learning rates, then tabulate the best",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    t.add_argument("--algos", nargs="+", default=list(DEFAULT_ALGOS), help=f"algorithms (default {' '.join(DEFAULT_ALGOS)})")
    t.add_argument("--n-critics", type=parse_integer, default=None,
                   help="the N of retd3, retd3_pair and retd3_mean (default the runner's, 4)")
    t.add_argument("--learning-rates", type=float, nargs="+", default=list(DEFAULT_LEARNING_RATES),
                   help="Adam rates: actor and critic together (PPO: its one rate) "
                        f"(default {' '.join(f'{v:g}' for v in DEFAULT_LEARNING_RATES)})")
    for s in (c, a, t):
        s.add_argument("--out", type=Path, required=True, help="experiment directory: one run directory per run in it")
        s.add_argument("--no-plot", dest="plot", action="store_false", help="train only")
        s.add_argument("--dry-run", action="store_true", help="print what would be trained, skipped or resumed, and stop")
        add_training_flags(s)
        (add_stats_flags if s is t else add_figure_flags)(s)  # tune draws no gait figures

    pl = sub.add_parser("plot", help="figures and tables from existing run directories")
    pl.add_argument("--runs", nargs="+", type=Path, required=True,
                    help="run directories, or folders of them (every finished run inside)")
    pl.add_argument("--out", type=Path, default=None,
                    help="output folder (default <common parent of the runs>/figures/<mode>)")
    pl.add_argument("--mode", choices=["auto", "compare", "ablate-n"], default="auto",
                    help="compare: label by algorithm; ablate-n: by N; auto (default): ablate-n when all runs "
                         "are one algorithm with different N")
    add_figure_flags(pl)

    st = sub.add_parser("stats", help="only the statistics tables and figures, from config.json, summary.json "
                                      "and metrics.csv of each run (no final_eval.npz needed)")
    st.add_argument("--runs", nargs="+", type=Path, required=True,
                    help="run directories, or folders of them (every finished run inside)")
    st.add_argument("--out", type=Path, default=None,
                    help="output folder (default <common parent of the runs>/figures/<mode>)")
    st.add_argument("--mode", choices=["auto", "compare", "ablate-n"], default="auto",
                    help="labels: as for plot")
    add_stats_flags(st)

    tt = sub.add_parser("tune-table", help="the tuning tables and figure from existing run directories")
    tt.add_argument("--runs", nargs="+", type=Path, required=True,
                    help="run directories, or folders of them (every finished run inside)")
    tt.add_argument("--out", type=Path, default=None,
                    help="output folder (default <common parent of the runs>/figures/tune)")
    tt.add_argument("--seeds", type=parse_integer, nargs="+", default=None,
                    help="only these seeds of every run (default all; every run must have the same)")
    tt.add_argument("--at-steps", type=float, default=None, metavar="STEPS",
                    help="score every run, finished or cut off, at its last evaluation by STEPS env steps "
                         "(default: finished runs, at their final evaluation)")
    add_stats_flags(tt)

    cu = sub.add_parser("curves", help="evaluation curves of runs, finished or still training, or of metrics CSVs")
    cu.add_argument("--series", nargs="+", required=True, metavar="[LABEL=]PATH[,PATH...]",
                    help="one curve each: run directories (finished or not) or metrics.csv files, comma-separated "
                         "to pool their seeds under one label (default label: the first path's name)")
    cu.add_argument("--out", type=Path, required=True,
                    help="the PNG to write; the plotted numbers go beside it (.json) and the table too (.md)")
    cu.add_argument("--x", default="env_steps", choices=["env_steps", "updates", "wall_time"],
                    help="what the curves are drawn against: env steps per seed (default), gradient updates per "
                         "seed, or the run's wall clock (compilation included; compare runs of one machine only)")

    from retd3_jax import sensitivity
    from retd3_jax.envs import walking

    se = sub.add_parser("sensitivity", help="the walking standard with its thresholds varied, judged on every final "
                                            "evaluation episode of some runs", description=sensitivity.__doc__,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    source = se.add_mutually_exclusive_group(required=True)
    source.add_argument("--runs", nargs="+", metavar="[LABEL=]RUN_DIR",
                        help="run directories with final_eval.npz, one learner each (default label: the directory's name)")
    source.add_argument("--episodes", type=Path, metavar="CSV",
                        help="instead of --runs: a final_episodes.csv this command wrote, the tables recomputed from it")
    se.add_argument("--generator", action="store_true",
                    help=f"with --runs: also the open-loop generator (zero residual), labelled {sensitivity.GENERATOR!r}, "
                         "evaluated as the training's final evaluation under the first run's env config and seeds")
    se.add_argument("--env-config", type=parse_env_config, default=None, metavar="JSON",
                    help="with --generator: LaikagoWalk overrides on top of the first run's env config, or a named set")
    se.add_argument("--episode-length", type=parse_integer, default=None, metavar="STEPS",
                    help="steps an episode must last to walk (default: the runs' episode length; with --episodes the "
                         f"standard's {walking.WALKING_STANDARD.episode_length})")
    se.add_argument("--out", type=Path, required=True, metavar="DIR",
                    help=f"folder for {sensitivity.EPISODES_FILE}, {sensitivity.TABLE_FILE} and {sensitivity.MARKDOWN_FILE}")
    return p


def parse_series(specs: Sequence[str], flag: str = "--series", pool: bool = True) -> dict[str, list[Path]]:
    """`[LABEL=]PATH[,PATH...]` specs as {label: paths}, in order; a repeated label is an error, and
    so is a comma-separated pool unless `pool` (errors name `flag`)."""
    series: dict[str, list[Path]] = {}
    for spec in specs:
        label, sep, paths = spec.rpartition("=")
        parts = [Path(x) for x in (paths.split(",") if pool else [paths]) if x]
        if not parts:
            raise ExperimentError(f"{flag} {spec!r}: no path")
        label = label if sep else parts[0].stem if parts[0].suffix == ".csv" else parts[0].name
        if label in series:
            raise ExperimentError(f"{flag}: label {label!r} given twice" + (" (pool paths with commas)" if pool else ""))
        series[label] = parts
    return series


def draw_curves(args: argparse.Namespace) -> None:
    from retd3_jax import figures

    if args.out.suffix.lower() != ".png":
        raise ExperimentError(f"--out {args.out}: must end in .png")
    table = figures.make_curves(parse_series(args.series), args.out, args.x)
    print(table, end="")
    print(f"curves in {args.out} (numbers: {args.out.with_suffix('.json')})")


def write_sensitivity(args: argparse.Namespace) -> None:
    """The walking standard's sensitivity tables (`retd3_jax.sensitivity`) into args.out, printed."""
    from retd3_jax import sensitivity
    from retd3_jax.envs import walking

    if args.episode_length is not None and args.episode_length < 1:
        raise ExperimentError(f"--episode-length: must be positive, got {args.episode_length}")
    if args.env_config is not None and not args.generator:
        raise ExperimentError("--env-config: only with --generator (the env it evaluates the generator in)")
    if args.episodes is not None:
        if args.generator:
            raise ExperimentError("--generator: needs --runs (it is evaluated under the first run's config); "
                                  "an --episodes CSV keeps the generator's rows it has")
        episodes = sensitivity.read_episodes(args.episodes)
        length = args.episode_length or walking.WALKING_STANDARD.episode_length
    else:
        runs = {label: paths[0] for label, paths in parse_series(args.runs, "--runs", pool=False).items()}
        if args.generator and sensitivity.GENERATOR in runs:
            raise ExperimentError(f"--runs: label {sensitivity.GENERATOR!r} is --generator's; give that run another label")
        episodes, length = sensitivity.read_runs(runs, args.episode_length)
        if args.generator:
            first = next(iter(runs.values()))
            print(f"evaluating the open-loop generator under {first}'s config", flush=True)
            seeds, result = sensitivity.generator_evaluation(first, args.env_config)
            episodes = {sensitivity.GENERATOR: sensitivity.episode_rows(sensitivity.GENERATOR, seeds, result), **episodes}
    markdown = sensitivity.write_sensitivity(episodes, args.out, length)
    print(markdown, end="")
    print(f"tables in {args.out}: {sensitivity.EPISODES_FILE}, {sensitivity.TABLE_FILE}, {sensitivity.MARKDOWN_FILE}")


# ------------------------------------------------------------------------------------------------
# Planning and running
# ------------------------------------------------------------------------------------------------


def run_name(cfg: dict[str, Any]) -> str:
    from retd3_jax.agents.off_policy import ENSEMBLE_ALGORITHMS  # those whose N --n-critics sets

    return f"{cfg['algo']}_n{cfg['n_critics']}" if cfg["algo"] in ENSEMBLE_ALGORITHMS else cfg["algo"]


def common_overrides(args: argparse.Namespace) -> dict[str, Any]:
    from retd3_jax import config

    out = {k: getattr(args, k) for k in config.defaults() if k not in OWN_FLAGS and getattr(args, k, None) is not None}
    out.setdefault("seeds", list(DEFAULT_SEEDS))
    out.setdefault("snapshots", args.command != "tune")  # only the gait figures use them
    return out


def shared_for(base: dict[str, Any], algo: str) -> dict[str, Any]:
    """The shared flags as `algo` reads them: one that only other learners read (--batch-size for
    PPO, --ppo-* for the off-policy ones) applies to those; `--algo-config` is checked strictly."""
    from retd3_jax import config

    return {k: v for k, v in base.items() if algo in config.READ_BY.get(k, (algo,))}


def plan(args: argparse.Namespace) -> list[tuple[str, dict[str, Any]]]:
    """[(run name, resolved config)], every config resolved (and so validated) before any training."""
    from retd3_jax import config
    from retd3_jax.agents.off_policy import ENSEMBLE_ALGORITHMS

    base = common_overrides(args)
    per_algo = args.algo_config or {}
    if args.command == "compare":
        requests = []
        for algo in args.algos:
            o = dict(shared_for(base, algo), algo=algo)
            if algo in ENSEMBLE_ALGORITHMS and args.n_critics is not None:
                o["n_critics"] = args.n_critics
            requests.append((algo, o, ""))
        unused = set(per_algo) - set(args.algos)
    elif args.command == "tune":
        from retd3_jax.tuning import rate_text

        for key in ("actor_lr", "critic_lr"):
            if key in base:
                raise ExperimentError(f"{_flag(key)}: tune sets the learning rates itself (--learning-rates)")
        if any(v <= 0 for v in args.learning_rates):
            raise ExperimentError(f"--learning-rates: every rate must be positive, got {args.learning_rates}")
        requests = []
        for algo in args.algos:
            for lr in args.learning_rates:
                o = dict(shared_for(base, algo), algo=algo, actor_lr=lr)
                if algo in config.READ_BY["critic_lr"]:  # PPO's one rate is actor_lr
                    o["critic_lr"] = lr
                if algo in ENSEMBLE_ALGORITHMS and args.n_critics is not None:
                    o["n_critics"] = args.n_critics
                requests.append((algo, o, f"_lr{rate_text(lr)}"))
        unused = set(per_algo) - set(args.algos)
    else:
        requests = [("retd3", dict(base, algo="retd3", n_critics=n), "") for n in args.n_values]
        unused = set(per_algo) - {"retd3"}
    if unused:
        raise ExperimentError(f"--algo-config names algorithms not in this experiment: {sorted(unused)}")
    unread = [k for k in base if not any(k in o for _, o, _ in requests)]
    if unread:
        raise ExperimentError(f"{_flag(unread[0])} is read by none of this experiment's algorithms "
                              f"(only by {', '.join(config.READ_BY[unread[0]])})")
    planned: list[tuple[str, dict[str, Any]]] = []
    for algo, o, suffix in requests:
        extra = per_algo.get(algo, {})
        if not isinstance(extra, dict):
            raise ExperimentError(f"--algo-config {algo}: expected a JSON object, got {extra!r}")
        o.update(extra)
        try:
            cfg = config.resolve_config(o)
        except (ValueError, KeyError, TypeError) as e:
            raise ExperimentError(f"{algo}: {e.args[0] if isinstance(e, KeyError) else e}") from e
        name = run_name(cfg) + suffix
        if any(name == n for n, _ in planned):
            raise ExperimentError(f"two runs would share the directory {name!r}; list each algorithm, N or rate once")
        planned.append((name, cfg))
    return planned


def _differences(saved: dict[str, Any], cfg: dict[str, Any]) -> list[str]:
    """Config entries in which a run directory differs from the experiment; an option newer than
    the saved run counts as equal while the experiment leaves it at the runner's default."""
    from retd3_jax import config, envs, robot, rundir

    defaults = config.defaults()
    keys = (set(saved) | set(cfg)) - set(REUSABLE_DIFFERENCES) - {"env"}
    out = [f"{_flag(k)}: directory has {saved.get(k)!r}, experiment asks for {cfg.get(k)!r}"
           for k in sorted(keys)
           if saved.get(k) != cfg.get(k) and not (k not in saved and k in defaults and cfg.get(k) == defaults[k])]
    # Env configs compare leaf by leaf, whole: runs saved before the env config was stored whole hold
    # only its overrides, which resolve against today's defaults but for the MJX model they trained
    # under (as a --resume of them does).
    try:
        saved_env = envs.resolved_config(**robot.with_model_before_options(saved.get("env", {})))
    except (KeyError, TypeError, ValueError) as e:
        return out + [f"--env-config: the directory's env config is no longer valid ({e})"]
    asked_env = envs.resolved_config(**cfg.get("env", {}))
    return out + [f"--env-config: directory has {d}" for d in rundir.leaf_differences(saved_env, asked_env)]


def run_state(run_dir: Path, cfg: dict[str, Any]) -> str:
    """'new', 'done' (summary.json), 'resume' (cut off after a checkpoint) or 'restart' (cut off
    before one); ExperimentError if the directory holds a run of another config."""
    from retd3_jax import rundir

    config = run_dir / rundir.CONFIG_FILE
    if not config.is_file():
        if run_dir.exists() and any(run_dir.iterdir()):
            raise ExperimentError(f"{run_dir} exists but holds no {rundir.CONFIG_FILE}; move it out of --out")
        return "new"
    try:
        saved = json.loads(config.read_text())
    except json.JSONDecodeError as e:
        raise ExperimentError(f"{config} is corrupt ({e}); delete {run_dir} to retrain it") from e
    diffs = _differences(saved, cfg)
    if diffs:
        raise ExperimentError(
            f"{run_dir} holds a run with another config; use another --out, or delete it to retrain:\n  "
            + "\n  ".join(diffs))
    if (run_dir / "summary.json").is_file():
        return "done"
    checkpoints = rundir.Checkpoints(run_dir / "checkpoints", bool(saved.get("save_buffer")))
    try:
        latest = checkpoints.latest_step()
    finally:
        checkpoints.close()
    return "resume" if latest is not None else "restart"


def train_all(planned: Sequence[tuple[str, dict[str, Any]]], out: Path, dry_run: bool = False) -> tuple[list[Path], bool]:
    """Train (or skip, or continue) every planned run; (run dirs, stopped early by a signal)."""
    from retd3_jax import rundir, runner

    states = [(name, cfg, run_state(out / name, cfg)) for name, cfg in planned]  # refuse before training
    words = {"new": "train", "done": "skip (finished: summary.json)", "resume": "resume from its last checkpoint",
             "restart": "restart (cut off before its first checkpoint)"}
    for name, cfg, state in states:
        print(f"{out / name}: {words[state]}")
    if dry_run:
        return [out / name for name, _, _ in states], False
    dirs = []
    for i, (name, cfg, state) in enumerate(states):
        run_dir = out / name
        dirs.append(run_dir)
        if state == "done":
            continue
        print(f"== [{i + 1}/{len(states)}] {name}: {words[state]} ==", flush=True)
        if state == "restart":
            shutil.rmtree(run_dir)
        if state == "resume":
            summary = runner.run(rundir.load_run_config(run_dir, cfg), run_dir, resume=True)
        else:
            summary = runner.run(cfg, run_dir)
        if summary.get("stopped"):
            return dirs, True
    return dirs, False


def default_figure_dir(run_dirs: Sequence[Path], mode: str) -> Path:
    parents = {p.resolve().parent for p in run_dirs}
    base = parents.pop() if len(parents) == 1 else Path.cwd()
    return base / "figures" / mode


def bootstrap_of(args: argparse.Namespace):
    from retd3_jax.stats import Bootstrap

    try:
        return Bootstrap(reps=args.bootstrap_reps, seed=args.bootstrap_seed)
    except ValueError as e:
        flag = "--bootstrap-seed" if str(e).startswith("bootstrap seed") else "--bootstrap-reps"
        raise ExperimentError(f"{flag}: {e}") from None


def draw(run_dirs: Sequence[Path], out: Path, mode: str, args: argparse.Namespace) -> dict[str, Any]:
    from retd3_jax import figures

    result = figures.make_all(run_dirs, out, mode=mode, render=args.render, gait_steps=args.gait_steps,
                              gait_count=args.gait_count, gait_frames=args.gait_frames,
                              gait_seconds=args.gait_seconds, video=args.video, bootstrap=bootstrap_of(args),
                              reference=args.reference, all_pairs=args.all_pairs)
    print(f"figures ({result['mode']}, {len(result['runs'])} runs) in {out}:")
    for f in result["files"]:
        print(f"  {f}")
    print((out / "table.md").read_text())
    print((out / "stats.md").read_text())
    return result


def write_tables(run_dirs: Sequence[Path], out: Path, args: argparse.Namespace) -> None:
    """The tuning tables and figure (`retd3_jax.tuning`) of `run_dirs` into `out`, printed."""
    from retd3_jax import tuning

    table_only = args.command == "tune-table"
    files = tuning.write_tuning(run_dirs, out, bootstrap_of(args), args.seeds if table_only else None,
                                args.at_steps if table_only else None)
    print(f"tuning tables ({len(run_dirs)} runs) in {out}:")
    for f in files:
        print(f"  {f}")
    print((out / "tuning.md").read_text())


def finished_runs(paths: Sequence[Path]) -> list[Path]:
    """The finished runs (with summary.json) among `paths` (run directories or folders of them);
    the others are named as left out."""
    from retd3_jax import figures

    run_dirs = figures.discover(paths)
    finished = [d for d in run_dirs if (d / "summary.json").is_file()]
    for d in sorted(set(run_dirs) - set(finished)):
        print(f"not finished, left out: {d}")
    if not finished:
        raise ExperimentError(f"no finished runs (with summary.json) in {' '.join(map(str, paths))}")
    return finished


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    from retd3_jax import rundir

    try:
        if args.command == "curves":
            draw_curves(args)
            return 0
        if args.command == "sensitivity":
            write_sensitivity(args)
            return 0
        if args.command == "tune-table":
            if args.at_steps is not None and args.at_steps <= 0:
                raise ExperimentError(f"--at-steps: must be positive, got {args.at_steps:g}")
            from retd3_jax import figures

            runs = finished_runs(args.runs) if args.at_steps is None else figures.discover(args.runs)
            out = args.out or default_figure_dir(runs, "tune")
            write_tables(runs, out, args)
            return 0
        if args.command in ("plot", "stats"):
            from retd3_jax import figures

            finished = finished_runs(args.runs)
            mode = args.mode
            if mode == "auto":
                mode = figures.detect_mode([figures.load_run(d, with_final_eval=False) for d in finished])
            out = args.out or default_figure_dir(finished, mode)
            if args.command == "plot":
                draw(finished, out, mode, args)
            else:
                result = figures.make_stats(finished, out, mode, bootstrap_of(args), args.reference, args.all_pairs)
                print(f"statistics ({result['mode']}, {len(result['runs'])} runs) in {out}:")
                print((out / "stats.md").read_text())
            return 0

        planned = plan(args)
        run_dirs, stopped = train_all(planned, args.out, args.dry_run)
        if stopped:
            print("experiment stopped; rerun the same command to continue it", file=sys.stderr)
            return 130
        if args.plot and not args.dry_run:
            if args.command == "tune":
                write_tables(run_dirs, args.out / "figures" / "tune", args)
            else:
                draw(run_dirs, args.out / "figures" / args.command, args.command, args)
        return 0
    except (ExperimentError, rundir.RunError, FileNotFoundError, ValueError) as e:
        print(f"experiments: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
