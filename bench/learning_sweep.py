"""Run several `train.py` configurations one after another and tabulate their evaluation curves.

    python -m bench.learning_sweep --out DIR --run base "--num-envs 4096 --total-steps 2e7" \
                                             --run ratio64 "--num-envs 4096 --updates-per-step 64"

Each `--run NAME ARGS` is one `train.py` process (own compile, own run directory DIR/NAME) with
`--no-progress` and a large `--checkpoint-every` added unless ARGS sets them. After each run all but
its KEEP files are deleted (checkpoints, TensorBoard, per-seed policies; `--snapshots` policies are
kept when the run asks for them) and DIR/sweep.json is rewritten, so a
sweep cut off part way keeps every finished run. Printed per run: wall clock, and per evaluation
env steps, return, episode length, forward distance and walking rate (mean over seeds). Used for
the learning experiments in docs/training.md; runs on the CPU at toy size (tests/test_train_cli.py).

`--parallel K` runs K processes at once, each given 1/K of the accelerator's memory. Measured on
the H100 (docs/training.md): four 512-env learners side by side each ran at 27k env steps/s and
compiled in 86 s, so sharing one GPU does not overlap their small updates; prefer vmapped seeds in
one process there. It pays on a many-core CPU host. Wall clocks and steps/s of parallel runs are
shared and not comparable with a run alone.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import shutil
import subprocess
import sys
import time
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from retd3_jax.figures import read_metrics

ROOT = Path(__file__).resolve().parent.parent
KEEP = ("config.json", "metrics.csv", "summary.json", "policy.npz", "final_eval.npz")
EVAL_COLUMNS = ("eval_return", "eval_length", "eval_forward_distance", "eval_y_deviation", "eval_com_band",
                "eval_walking_rate")


def eval_curve(metrics_csv: Path) -> list[dict]:
    """Per evaluation: env_steps, wall_time (s since launch) and each EVAL_COLUMNS value, averaged over seeds."""
    by_step: dict[int, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for row in read_metrics(metrics_csv):  # one row per report and seed
        if not math.isfinite(row.get("eval_return", math.nan)):
            continue
        for k in EVAL_COLUMNS + ("wall_time",):
            if math.isfinite(row.get(k, math.nan)):
                by_step[int(row["env_steps"])][k].append(row[k])
    return [{"env_steps": step, **{k: sum(v) / len(v) for k, v in cols.items()}}
            for step, cols in sorted(by_step.items())]


def kept(file_name: str, args: list[str]) -> bool:
    """Whether a run directory's entry survives the clean-up after the run."""
    return file_name in KEEP or (file_name == "snapshots" and "--snapshots" in args)


def run_one(name: str, args: list[str], out: Path, timeout: float, parallel: int = 1) -> dict:
    if "--checkpoint-every" not in args:
        args = args + ["--checkpoint-every", "1e9"]
    if "--no-progress" not in args:
        args = args + ["--no-progress"]
    cmd = [sys.executable, str(ROOT / "train.py"), *args, "--logdir", str(out), "--run-name", name]
    print(f"== {name}: {shlex.join(cmd[1:])}", flush=True)
    env = dict(os.environ)
    if parallel > 1:
        env.update(XLA_PYTHON_CLIENT_MEM_FRACTION=f"{0.9 / parallel:.3f}", XLA_PYTHON_CLIENT_PREALLOCATE="false")
    start = time.time()
    try:
        with open(out / f"{name}.log", "w") as log:
            rc = subprocess.run(cmd, cwd=ROOT, timeout=timeout, env=env, stdout=log, stderr=subprocess.STDOUT).returncode
    except subprocess.TimeoutExpired:
        rc = "timeout"
    wall = time.time() - start
    run_dir = out / name
    for path in run_dir.iterdir() if run_dir.is_dir() else ():
        if not kept(path.name, args):  # a sweep keeps what its tables read, not gigabytes of checkpoints
            shutil.rmtree(path) if path.is_dir() else path.unlink()
    curve = eval_curve(run_dir / "metrics.csv") if (run_dir / "metrics.csv").is_file() else []
    summary = {}
    if (run_dir / "summary.json").is_file():
        summary = json.loads((run_dir / "summary.json").read_text())
    result = {"name": name, "args": args, "rc": rc, "wall_s": round(wall, 1), "curve": curve, "summary": summary}
    lines = [f"-- {name}: rc {rc}, {wall:.0f} s (output in {out / name}.log)"]
    if rc != 0:
        lines += ["   " + line for line in (out / f"{name}.log").read_text().splitlines()[-8:]]
    for p in curve:
        lines.append("   {env_steps:>10} {w:6.0f} s  return {r:8.1f}  length {l:5.0f}  distance {d:5.2f} m  "
                     "y {y:5.2f} m  COM band {b:5.3f} m  walking {w_rate:4.2f}".format(
                         env_steps=p["env_steps"], w=p.get("wall_time", float("nan")), r=p.get("eval_return", float("nan")),
                         l=p.get("eval_length", float("nan")), d=p.get("eval_forward_distance", float("nan")),
                         y=p.get("eval_y_deviation", float("nan")), b=p.get("eval_com_band", float("nan")),
                         w_rate=p.get("eval_walking_rate", float("nan"))))
    print("\n".join(lines), flush=True)
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="parent folder of the run directories")
    p.add_argument("--run", nargs=2, action="append", metavar=("NAME", "ARGS"), required=True,
                   help="a run name and its train.py arguments as one string")
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds per run before it is killed")
    p.add_argument("--parallel", type=int, default=1, help="runs at once (see above); default 1")
    args = p.parse_args(argv)
    if args.parallel < 1:
        p.error(f"--parallel must be >= 1, got {args.parallel}")
    names = [name for name, _ in args.run]
    if len(set(names)) != len(names):
        p.error(f"--run names must be distinct, got {names}")
    args.out.mkdir(parents=True, exist_ok=True)
    # Earlier sweeps into the same folder keep their records (a rerun of a name replaces its own).
    sweep_json = args.out / "sweep.json"
    earlier = json.loads(sweep_json.read_text()) if sweep_json.is_file() else []
    results = [r for r in earlier if r.get("name") not in names]

    def finish(future):
        results.append(future.result())
        sweep_json.write_text(json.dumps(results, indent=1))

    with ThreadPoolExecutor(args.parallel) as pool:
        for name, run_args in args.run:
            pool.submit(run_one, name, shlex.split(run_args), args.out, args.timeout, args.parallel).add_done_callback(finish)
    missing = set(names) - {r["name"] for r in results}
    if missing:  # run_one itself failed (its traceback was printed by the pool)
        print(f"no result for {sorted(missing)}", file=sys.stderr)
        return 1
    return 0 if all(r["rc"] == 0 for r in results if r["name"] in names) else 1


if __name__ == "__main__":
    sys.exit(main())
