"""Time to walk: how soon each learner has a policy that walks, from typing the command, on this machine.

    python -m bench.time_to_walk --out ttw.jsonl --learners retd3 td3 sac ppo brax_ppo brax_sac \
        --seeds 0 1 2 3 4 --num-envs 4096 --total-steps 2e7 --eval-every 2.5e5 --warm
    python -m bench.time_to_walk --out ttw.jsonl --summary-only
    python -m bench.time_to_walk --out scaling.jsonl --learners retd3 sac --num-envs 128 512 1024 4096 16384 \
        --seeds 0 1 2 --seeds-per-process 3 --total-steps 2e7 --timeout 600    # the scaling table
    python -m bench.plots time-to-walk scaling.jsonl --out scaling.png         # ... and its figure

Each learner, num_envs and seed group trains in a fresh process from a cold launch (several
--num-envs: one run per size, batch size and updates per step scaled by train.py's preset; the
peers keep their own num_envs): `train.py` for ours
(`--algo retd3|td3|sac|ppo`, the default preset; `--num-envs` and `--train-args` reach it), and
bench/brax_peer.py for the peers (`brax_ppo`, `brax_sac`: Brax's own trainers with MuJoCo
Playground's settings, `--settings playground`; `--peer-args` reach it), judged by our evaluation
through Brax's inference function. Every process gets an empty JAX compilation cache of its own
(`--compile-cache`); `--warm` runs the same again on the cache the cold run filled. Every learner
evaluates `--eval-episodes` deterministic episodes per seed every `--eval-every` env steps, from the
same start states for the same seed.

A seed walks at the first evaluation at which at least `--walk-rate` (0.9) of its episodes meet
the walking standard (metrics.csv's `eval_walking_rate`). Stop rule: once every seed of a process
walks, the process gets SIGTERM (train.py finishes its chunk and exits; brax_peer.py after its
epoch); one that never walks stops at `--total-steps` or after `--timeout` s.

Reported per learner, num_envs, mode (cold / warm) and seed, one JSON line appended to `--out` as soon as its
process ends (an interrupted benchmark loses the process running, no more; a rerun skips what
`--out` holds for the same settings):
  walk_s              launch to the first passing evaluation: from just before the process starts
                      to the moment metrics.csv held that evaluation (its file time, corrected by
                      the run's own clock if later reports came with it): imports, compilation,
                      training and the evaluations so far, all included
  walk_run_clock_s    the same evaluation on the run's own clock (metrics.csv's wall_time)
  env_steps_to_walk   env steps of that seed at that evaluation
  updates_to_walk     gradient updates of that seed until then (the sum of metrics.csv's updates)
  env_steps_per_s     steady env steps/s of the process (steps_per_sec, median after the first report;
                      all its seeds together)
  peak_gpu_bytes      the process's peak device memory (None on the CPU)
  num_envs            the --num-envs asked for (None: the learner's default);
  num_envs_run        the num_envs it ran at (train.py's config.json, the peer's report)
The summary (printed, and written beside --out as .summary.json) gives per learner, num_envs and mode the
median and range over seeds; a seed that did not walk counts as never (median over all seeds, the
maximum None).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shlex
import shutil
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

from bench.common import ROOT, first_walk, number, train_child_argv, write_json
from retd3_jax.envs.walking import WALKING_RATE_TO_WALK


def ours(algo: str) -> Callable:
    def build(args, seeds: list[int], run_dir: Path, cache: Path, info: Path) -> tuple[list[str], list[str], list[str]]:
        """(settings, paths, command): the learner's flags, the flags naming this run's files, and the command."""
        settings = ["--algo", algo, "--seeds", *map(str, seeds), "--total-steps", str(args.total_steps),
                    "--eval-every", str(args.eval_every), "--eval-episodes", str(args.eval_episodes),
                    "--checkpoint-every", str(10**12), "--no-progress"]
        if args.num_envs:
            settings += ["--num-envs", str(args.num_envs)]
        settings += shlex.split(args.train_args)
        paths = ["--compile-cache", str(cache), "--logdir", str(run_dir.parent), "--run-name", run_dir.name]
        return settings, paths, train_child_argv(info, settings + paths)

    return build


def peer(algo: str) -> Callable:
    def build(args, seeds: list[int], run_dir: Path, cache: Path, info: Path) -> tuple[list[str], list[str], list[str]]:
        (seed,) = seeds  # Brax trains one seed per process
        settings = ["--algo", algo, "--settings", "playground", "--seed", str(seed), "--total-steps", str(args.total_steps),
                    "--walk-eval-every", str(args.eval_every), "--eval-episodes", str(args.eval_episodes),
                    *shlex.split(args.peer_args)]
        paths = ["--compile-cache", str(cache), "--metrics-csv", str(run_dir / "metrics.csv"), "--info-json", str(info),
                 "--json", str(run_dir / "brax.json")]
        return settings, paths, [sys.executable, "-m", "bench.brax_peer", *settings, *paths]

    build.one_seed_per_process = True
    build.own_num_envs = True  # Playground's settings set it (--peer-args may change it)
    return build


LEARNERS = {"retd3": ours("retd3"), "td3": ours("td3"), "sac": ours("sac"), "ppo": ours("ppo"),
            "brax_ppo": peer("ppo"), "brax_sac": peer("sac")}


# --- one process ----------------------------------------------------------------------------------


def snapshot(path: Path) -> tuple[float | None, list[dict]]:
    """(modification time, rows) of one version of a metrics.csv, both from the same open file (the
    writers replace it whole, so an open file is one report's version); (None, []) if absent."""
    try:
        with path.open(newline="") as f:
            return os.fstat(f.fileno()).st_mtime, list(csv.DictReader(f))
    except FileNotFoundError:
        return None, []


def watch(cmd: list[str], metrics_csv: Path, seeds: list[int], log: Path, rate: float, timeout: float,
          poll: float = 0.1, grace: float = 120.0) -> dict:
    """Run `cmd`, stop it once every seed walks (or after `timeout` s), and time each seed's walk.

    Returns {"walks": {seed: (walk_s, row)}, "rows", "exit_code", "stopped", "process_s"}; walk_s
    counts from just before the process started (see the module's docstring)."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}  # it would override --compile-cache
    walks: dict[int, tuple[float, dict]] = {}
    seen_mtime, rows, stopped, stop_sent = None, [], None, None
    with log.open("w") as out:
        launch = time.time()
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, env=env)
        while True:
            ended = proc.poll() is not None
            try:
                changed = os.stat(metrics_csv).st_mtime != seen_mtime
            except FileNotFoundError:
                changed = False
            if changed:
                seen_mtime, rows = snapshot(metrics_csv)
                latest = max((number(r, "wall_time") for r in rows), default=math.nan)
                for seed in seeds:
                    row = first_walk(rows, seed, rate) if seed not in walks else None
                    if row is not None:  # later reports in the same version: back to this one by the run's clock
                        walks[seed] = (seen_mtime - launch - (latest - number(row, "wall_time")), row)
            if ended:
                break
            now = time.time()
            if stop_sent is None and (len(walks) == len(seeds) or now - launch > timeout):
                stopped = "walked" if len(walks) == len(seeds) else "timeout"
                proc.send_signal(signal.SIGTERM)
                stop_sent = now
            elif stop_sent is not None and now - stop_sent > grace:
                proc.kill()
            time.sleep(poll)
    return {"walks": walks, "rows": snapshot(metrics_csv)[1], "exit_code": proc.returncode, "stopped": stopped,
            "process_s": time.time() - launch}


def records(learner: str, mode: str, seeds: list[int], settings: list[str], run: dict, info: dict) -> list[dict]:
    """One result per seed of a finished process."""
    out = []
    has_rate = any("eval_walking_rate" in r for r in run["rows"])
    for seed in seeds:
        mine = sorted((r for r in run["rows"] if str(r.get("seed")) == str(seed)), key=lambda r: number(r, "env_steps"))
        sps = [number(r, "steps_per_sec") for r in mine[1:]]
        sps = [x for x in sps if math.isfinite(x)]
        walk_s, row = run["walks"].get(seed, (None, None))
        steps = number(row, "env_steps") if row else None
        updates = [number(r, "updates") for r in mine if steps is not None and number(r, "env_steps") <= steps]
        evaluations = [(int(number(r, "env_steps")), number(r, "eval_walking_rate"), number(r, "wall_time"))
                       for r in mine if r.get("eval_return") not in ("", None)]
        out.append({
            "learner": learner, "mode": mode, "seed": seed, "seeds_in_process": len(seeds), "settings": settings,
            "walked": row is not None, "walk_s": walk_s, "walk_run_clock_s": number(row, "wall_time") if row else None,
            "env_steps_to_walk": int(steps) if row else None,
            "updates_to_walk": sum(updates) if updates and all(map(math.isfinite, updates)) else None,
            "env_steps_per_s": statistics.median(sps) if sps else None,
            "peak_gpu_bytes": info.get("peak_bytes_in_use"), "device": info.get("device"),
            "env_steps_run": int(number(mine[-1], "env_steps")) if mine else 0, "evaluations": evaluations,
            "stopped": run["stopped"], "exit_code": run["exit_code"], "process_s": run["process_s"],
            **({} if has_rate else {"note": "metrics.csv has no eval_walking_rate: the walking standard was not applied"}),
        })
    return out


# --- the benchmark --------------------------------------------------------------------------------


def read_results(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def envs_of(record: dict) -> int | None:
    """The --num-envs a result ran at (None: train.py's default, or a peer's own settings); results
    written before records carried it are read from their settings."""
    if "num_envs" in record:
        return record["num_envs"]
    settings = record.get("settings", [])
    return int(settings[settings.index("--num-envs") + 1]) if "--num-envs" in settings else None


def env_counts(args, learner: str) -> list[int | None]:
    """The num_envs values a learner runs at: each of --num-envs for ours, the peers' own once."""
    if getattr(LEARNERS[learner], "own_num_envs", False) or not args.num_envs:
        return [None]
    return list(args.num_envs)


def groups(args, learner: str) -> list[list[int]]:
    size = 1 if getattr(LEARNERS[learner], "one_seed_per_process", False) else args.seeds_per_process
    return [args.seeds[i:i + size] for i in range(0, len(args.seeds), size)]


def run_group(args, learner: str, seeds: list[int], done: dict, num_envs: int | None = None) -> None:
    """The cold run (and with --warm the warm one) of one learner and seed group at `num_envs`
    (None: the learner's default), unless --out has them."""
    args = argparse.Namespace(**dict(vars(args), num_envs=num_envs))  # what the learner's build reads
    envs_part = "" if num_envs is None else f"_n{num_envs}"
    folder = args.work / f"{learner}{envs_part}_seeds{'-'.join(map(str, seeds))}"
    cache = folder / "compile_cache"
    for mode in ("cold", "warm") if args.warm else ("cold",):
        run_dir, info_json = folder / mode, folder / f"{mode}_info.json"
        build = LEARNERS[learner]
        settings, _, cmd = build(args, seeds, run_dir, cache, info_json)
        held = [done.get((learner, num_envs, mode, s)) for s in seeds]
        for record in filter(None, held):
            if record["settings"] != settings:
                raise SystemExit(f"--out {args.out} holds {learner} {mode} seed {record['seed']} run with other settings "
                                 f"({shlex.join(record['settings'])}); give another --out")
        where = f"{learner}{'' if num_envs is None else f' at {num_envs} envs'} {mode} seeds {seeds}"
        if all(held):
            print(f"{where}: in {args.out} already", flush=True)
            continue
        if mode == "cold":
            shutil.rmtree(folder, ignore_errors=True)  # an empty compile cache, no earlier run
            cache.mkdir(parents=True)
        elif not (cache.is_dir() and any(cache.iterdir())):
            print(f"{where}: no compile cache of a cold run in {cache}; skipped", flush=True)
            continue
        else:
            shutil.rmtree(run_dir, ignore_errors=True)
            info_json.unlink(missing_ok=True)
        run_dir.mkdir(parents=True, exist_ok=True)
        print(f"{where}: {shlex.join(cmd)}", flush=True)
        run = watch(cmd, run_dir / "metrics.csv", seeds, folder / f"{mode}.log", args.walk_rate, args.timeout,
                    poll=args.poll)
        if run["stopped"] is None and run["exit_code"] != 0:
            tail = (folder / f"{mode}.log").read_text()[-3000:]
            print(f"{where}: exit {run['exit_code']}, nothing recorded\n{tail}", file=sys.stderr)
            continue
        info = json.loads(info_json.read_text()) if info_json.is_file() else {}
        config = run_dir / "config.json"  # ours: train.py's resolved config; the peers put theirs in info
        envs_run = json.loads(config.read_text()).get("num_envs") if config.is_file() else info.get("num_envs")
        with args.out.open("a") as f:
            for record in records(learner, mode, seeds, settings, run, info):
                record["num_envs"], record["num_envs_run"] = num_envs, envs_run
                f.write(json.dumps(record) + "\n")
                done[learner, num_envs, mode, record["seed"]] = record
                shown = f"walked in {record['walk_s']:.1f} s at {record['env_steps_to_walk']:,} env steps" \
                    if record["walked"] else f"did not walk in {record['env_steps_run']:,} env steps"
                print(f"  seed {record['seed']}: {shown}", flush=True)


def spread(values: list[float | None]) -> dict:
    """Median and range over seeds, a None (did not walk) counting as never."""
    if not values:
        return {"median": None, "min": None, "max": None}
    finite = [v for v in values if v is not None]
    median = statistics.median([math.inf if v is None else v for v in values])
    return {"median": None if math.isinf(median) else median, "min": min(finite) if finite else None,
            "max": max(finite) if len(finite) == len(values) else None}


def summarize(results: list[dict]) -> list[dict]:
    """Per learner, num_envs and mode (in the order first met): seeds, how many walked, and the spreads."""
    rows = []
    key = lambda r: (r["learner"], envs_of(r), r["mode"])  # noqa: E731
    for learner, num_envs, mode in dict.fromkeys(map(key, results)):
        mine = [r for r in results if key(r) == (learner, num_envs, mode)]
        peaks = [r["peak_gpu_bytes"] for r in mine if r["peak_gpu_bytes"] is not None]
        run_at = sorted({r["num_envs_run"] for r in mine if r.get("num_envs_run") is not None})
        rows.append({"learner": learner, "num_envs": num_envs, "num_envs_run": run_at[0] if len(run_at) == 1 else None,
                     "mode": mode, "seeds": len(mine),
                     "walked": sum(r["walked"] for r in mine),
                     **{k: spread([r[k] for r in mine]) for k in ("walk_s", "env_steps_to_walk", "updates_to_walk")},
                     "env_steps_per_s": spread([r["env_steps_per_s"] for r in mine if r["env_steps_per_s"] is not None]),
                     "peak_gpu_gb": max(peaks) / 2**30 if peaks else None,
                     "device": ", ".join(sorted({r["device"] for r in mine if r.get("device")}))})
    return rows


def _fmt(s: dict, scale: float = 1.0, digits: int = 1) -> str:
    def one(v):
        return "never" if v is None else f"{v / scale:.{digits}f}"

    return "-" if s["min"] is None else f"{one(s['median'])} ({one(s['min'])}-{one(s['max'])})"


def print_summary(rows: list[dict]) -> None:
    print("\n| learner | num_envs | mode | walked | time to walk s | env steps to walk (M) | updates to walk (k) | env steps/s (k) "
          "| peak GPU GB |")
    print("|---|---:|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        peak = "n/a" if r["peak_gpu_gb"] is None else f"{r['peak_gpu_gb']:.2f}"
        envs = next((f"{n:,}" for n in (r["num_envs"], r.get("num_envs_run")) if n is not None), "default")
        print(f"| {r['learner']} | {envs} | {r['mode']} | {r['walked']}/{r['seeds']} | {_fmt(r['walk_s'])} "
              f"| {_fmt(r['env_steps_to_walk'], 1e6, 2)} | {_fmt(r['updates_to_walk'], 1e3)} "
              f"| {_fmt(r['env_steps_per_s'], 1e3)} | {peak} |")
    print("median (min-max) over seeds; 'never': a seed that did not walk")


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="JSON lines, one per learner, mode and seed (appended)")
    p.add_argument("--learners", nargs="+", choices=list(LEARNERS), default=list(LEARNERS))
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--seeds-per-process", type=int, default=1,
                   help="our learners' seeds trained side by side in one process (the peers train one)")
    p.add_argument("--num-envs", type=int, nargs="+", default=None,
                   help="our learners' --num-envs, each a run of its own: several make the scaling table "
                        "(python -m bench.plots time-to-walk draws it; default: train.py's; the peers keep their own)")
    p.add_argument("--total-steps", type=float, default=2e7, help="env steps per seed at most")
    p.add_argument("--eval-every", type=float, default=2.5e5, help="env steps between evaluations")
    p.add_argument("--eval-episodes", type=int, default=16, help="evaluation episodes per seed")
    p.add_argument("--walk-rate", type=float, default=WALKING_RATE_TO_WALK, help="fraction of episodes that must walk")
    p.add_argument("--warm", action="store_true", help="also run each again on the compile cache its cold run filled")
    p.add_argument("--train-args", default="", help="more train.py flags for our learners, as one string")
    p.add_argument("--peer-args", default="", help="more bench/brax_peer.py flags for the peers, as one string")
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds per process before it is stopped")
    p.add_argument("--poll", type=float, default=0.1, help="seconds between looks at a run's metrics.csv")
    p.add_argument("--work", type=Path, default=None, help="run directories and caches (default: beside --out)")
    p.add_argument("--summary-only", action="store_true", help="summarize --out, run nothing")
    args = p.parse_args(argv)
    args.total_steps, args.eval_every = int(args.total_steps), int(args.eval_every)
    for name in ("total_steps", "eval_every", "eval_episodes", "seeds_per_process", "timeout", "poll"):
        if getattr(args, name) <= 0:
            p.error(f"--{name.replace('_', '-')} must be positive")
    if not 0 < args.walk_rate <= 1:
        p.error(f"--walk-rate must be in (0, 1], got {args.walk_rate}")
    if len(set(args.seeds)) != len(args.seeds):
        p.error(f"--seeds must be distinct, got {args.seeds}")
    if args.num_envs and (min(args.num_envs) <= 0 or len(set(args.num_envs)) != len(args.num_envs)):
        p.error(f"--num-envs must be distinct positive integers, got {args.num_envs}")
    args.work = args.work or args.out.with_name(args.out.stem + "_runs")
    results = read_results(args.out)
    if not args.summary_only:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        done = {(r["learner"], envs_of(r), r["mode"], r["seed"]): r for r in results}
        for learner in args.learners:
            for num_envs in env_counts(args, learner):
                for seeds in groups(args, learner):
                    run_group(args, learner, seeds, done, num_envs)
        results = read_results(args.out)
    summary = summarize(results)
    write_json(args.out.with_suffix(".summary.json"), summary)
    print_summary(summary)
    return summary


if __name__ == "__main__":
    main()
