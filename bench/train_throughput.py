"""End-to-end training throughput: env steps/s and wall clock per 1M env steps, compile included.

    python -m bench.train_throughput --num-envs 1024 4096 16384 --total-steps 1000000 --json OUT.json

Each size runs `train.py` (default parallel preset, RE-TD3 N=4 unless `--algo` says otherwise) in
a fresh process, so compile time and peak device memory are per size; `--train-args` passes any
other train.py flags. Reported per size, from the run's summary.json and metrics.csv: compile time,
wall clock from the run's start to the end of training (env build, compilation, training, periodic
evaluations; the final export not counted) and its split into phases (`seconds`), steady-state env
steps/s (median over reports after the first, all seeds together), time per 1M env steps of each seed, peak
device memory, the final evaluation and the first env step / wall time at which seed 0's
evaluation met the walking standard (eval_walking_rate >= 0.9). The JSON is rewritten after each
size. Runs on the CPU at toy size (the test does).
"""

from __future__ import annotations

import argparse
import json
import shlex
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from bench.common import ROOT, first_walk, number, read_rows, train_child_argv, write_json


def train_args(args, num_envs: int, run_dir: Path) -> list[str]:
    """train.py's arguments for one size: this benchmark's flags, then --train-args."""
    out = ["--algo", args.algo, "--num-envs", num_envs, "--total-steps", args.total_steps, "--seeds", *args.seeds,
           "--eval-every", args.eval_every, "--eval-episodes", args.eval_episodes, "--checkpoint-every", 10**12,
           "--no-progress", "--logdir", run_dir.parent, "--run-name", run_dir.name]
    if args.fast_compile:
        out.append("--fast-compile")
    return [str(a) for a in out] + shlex.split(args.train_args)


def measure(args, num_envs: int) -> dict:
    """One size in a fresh process; the row of the table (or {"num_envs", "error"})."""
    work = Path(tempfile.mkdtemp(prefix="train_throughput_"))
    run_dir, info_json = work / "run", work / "info.json"
    cmd = train_child_argv(info_json, train_args(args, num_envs, run_dir))
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if proc.returncode or not (run_dir / "summary.json").is_file():
        print(proc.stdout[-3000:], proc.stderr[-3000:], file=sys.stderr)
        return {"num_envs": num_envs, "error": f"exit {proc.returncode}"}
    summary = json.loads((run_dir / "summary.json").read_text())
    cfg = json.loads((run_dir / "config.json").read_text())
    info = json.loads(info_json.read_text())
    seed = cfg["seeds"][0]
    rows = [r for r in read_rows(run_dir / "metrics.csv") if str(r["seed"]) == str(seed)]
    sps = [number(r, "steps_per_sec") for r in rows[1:]] or [number(rows[0], "steps_per_sec")]
    median_sps = statistics.median(sps)
    walk = first_walk(rows, seed)
    peak = info.get("peak_bytes_in_use")
    return {
        "algo": cfg["algo"], "n_critics": cfg["n_critics"], "num_envs": cfg["num_envs"], "batch_size": cfg["batch_size"],
        "updates_per_step": cfg["updates_per_step"], "seeds": len(cfg["seeds"]), "total_steps": summary["env_steps"],
        "wall_clock_s": number(rows[-1], "wall_time"), "startup_s": summary.get("startup_s"),
        "env_steps_per_s": median_sps, "s_per_1M_steps": 1e6 * len(cfg["seeds"]) / median_sps,
        "compile_s": summary["seconds"]["compile"], "seconds": summary["seconds"],
        "final_eval_return": summary["eval_return"], "final_eval_return_std": summary["eval_return_std"],
        "final_eval_walking_rate": summary.get("eval_walking_rate"),
        "final_forward_distance": summary["eval_forward_distance"],
        "walking_at_env_steps": int(number(walk, "env_steps")) if walk else None,
        "walking_at_wall_s": number(walk, "wall_time") if walk else None,
        "peak_device_memory_gb": peak / 2**30 if peak is not None else None,
        "device": info["device"], "fast_compile": args.fast_compile, "overlap_learning": cfg["overlap_learning"],
        "train_args": cmd[5:],
        "eval_curve": [(int(number(r, "env_steps")), number(r, "eval_return"), number(r, "wall_time"))
                       for r in rows if r.get("eval_return") not in ("", None)],
    }


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[1024, 4096, 16384])
    p.add_argument("--algo", default="retd3", help="any train.py --algo")
    p.add_argument("--total-steps", type=int, default=1_000_000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--eval-every", type=int, default=200_000)
    p.add_argument("--eval-episodes", type=int, default=2)
    p.add_argument("--fast-compile", action="store_true", help="train.py --fast-compile")
    p.add_argument("--train-args", default="", help='more train.py flags as one string, e.g. "--overlap-learning"')
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    if min(args.num_envs) < 1 or args.total_steps < 1:
        p.error("--num-envs and --total-steps must be positive")

    results = []
    for n in args.num_envs:
        r = measure(args, n)
        results.append(r)
        write_json(args.json, results)
        if "error" not in r:
            print(f"num_envs {n}: {r['env_steps_per_s']:,.0f} env steps/s, compile {r['compile_s']} s, "
                  f"{r['wall_clock_s']:.1f} s wall clock, eval {r['final_eval_return']:.1f}", flush=True)

    print(f"\n{'envs':>6} {'batch':>5} {'upd':>4} {'steps/s':>10} {'s/1M':>6} {'wall s':>7} {'peak GB':>7} "
          f"{'eval':>7} {'dist m':>6} {'walk@steps':>10} {'walk@s':>6}")
    for r in results:
        if "error" in r:
            print(f"{r['num_envs']:>6} {r['error']}")
            continue
        mem = r["peak_device_memory_gb"]
        walk_s = r["walking_at_wall_s"]
        print(f"{r['num_envs']:>6} {r['batch_size']:>5} {r['updates_per_step']:>4} {r['env_steps_per_s']:>10,.0f} "
              f"{r['s_per_1M_steps']:>6.1f} {r['wall_clock_s']:>7.1f} {mem if mem is not None else float('nan'):>7.2f} "
              f"{r['final_eval_return']:>7.1f} {r['final_forward_distance']:>6.2f} "
              f"{str(r['walking_at_env_steps']):>10} {str(round(walk_s, 1) if walk_s is not None else None):>6}")
    return results


if __name__ == "__main__":
    main()
