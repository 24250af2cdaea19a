"""End-to-end training throughput: env steps/s and wall clock per 1M env steps, compile included.

    python bench/train_throughput.py --num-envs 1024 4096 16384 --total-steps 1000000 --json OUT.json

Each size runs `train.py`'s own code path (`retd3_jax.runner.run`, default parallel preset, RE-TD3
N=4) in a fresh subprocess, so compile time and peak device memory are per size. Reported per size:
compile time (init, training chunk and evaluation, side by side), wall clock from launch to the
end of training (env build, compilation, training, periodic evaluations; the final export not
counted) and its split into phases (`seconds`, as in summary.json), steady-state env
steps/s (median over reports after the first), time per 1M env steps, peak device memory, final
evaluation return and the first env step / wall time at which seed 0's walking rate reached
`retd3_jax.envs.walking.WALKING_RATE_TO_WALK` (its time to walk, from summary.json). Runs on the CPU at toy size (the test does).
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

def single(args) -> dict:
    import jax
    import numpy as np

    sys.path.insert(0, str(ROOT))
    from retd3_jax import config, runner

    overrides = dict(algo=args.algo, num_envs=args.num_envs[0], total_steps=args.total_steps, seeds=args.seeds, progress=False,
                     eval_every=args.eval_every, checkpoint_every=10 * args.total_steps, eval_episodes=args.eval_episodes)
    if args.critic_lr:
        overrides["critic_lr"] = args.critic_lr
    if args.buffer_size:
        overrides["buffer_size"] = args.buffer_size
    if args.episode_length:
        overrides["env"] = {"episode_length": args.episode_length}
    if args.hidden:
        overrides["hidden"] = args.hidden
    if args.batch_size:
        overrides["batch_size"] = args.batch_size
    if args.updates_per_step:
        overrides["updates_per_step"] = args.updates_per_step
    if args.overlap_learning:
        overrides["overlap_learning"] = True
    cfg = config.resolve_config(overrides)
    run_dir = Path(tempfile.mkdtemp()) / "run"
    start = time.time()
    summary = runner.run(cfg, run_dir, fast_compile=args.fast_compile)
    with (run_dir / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    seed0 = [r for r in rows if r["seed"] == str(args.seeds[0])]
    sps = [float(r["steps_per_sec"]) for r in seed0[1:]] or [float(seed0[0]["steps_per_sec"])]
    walked = summary["per_seed"][0]
    stats = jax.devices()[0].memory_stats() or {}
    out = {
        "algo": cfg["algo"], "n_critics": cfg["n_critics"], "num_envs": cfg["num_envs"], "batch_size": cfg["batch_size"], "updates_per_step": cfg["updates_per_step"],
        "seeds": len(args.seeds), "total_steps": summary["env_steps"],
        "wall_clock_s": float(seed0[-1]["wall_time"]), "process_s": time.time() - start,
        "env_steps_per_s": float(np.median(sps)),
        "s_per_1M_steps": 1e6 / float(np.median(sps)) * len(args.seeds) if sps else None,
        "compile_s": summary["seconds"]["compile"], "seconds": summary["seconds"],
        "final_eval_return": summary["eval_return"], "final_eval_return_std": summary["eval_return_std"],
        "final_forward_distance": summary["eval_forward_distance"], "final_y_deviation": summary["eval_y_deviation"],
        "final_com_band": summary["eval_com_band"], "final_eval_length": summary["eval_length"],
        "walking_at_env_steps": walked["time_to_walk_env_steps"],
        "walking_at_wall_s": walked["time_to_walk_s"],
        "peak_device_memory_gb": stats.get("peak_bytes_in_use", 0) / 2**30 if stats else None,
        "device": str(jax.devices()[0].device_kind), "jax": jax.__version__, "fast_compile": args.fast_compile,
        "overlap_learning": cfg["overlap_learning"],
        "eval_curve": [(int(r["env_steps"]), float(r["eval_return"]), float(r["wall_time"]))
                       for r in seed0 if r.get("eval_return") not in ("", None)],
    }
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[1024, 4096, 16384])
    p.add_argument("--algo", default="retd3", help="any train.py --algo (the learner comparison of docs/benchmarks.md)")
    p.add_argument("--critic-lr", type=float, default=None, help="default: the preset's")
    p.add_argument("--total-steps", type=int, default=1_000_000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--eval-every", type=int, default=200_000)
    p.add_argument("--eval-episodes", type=int, default=2)
    p.add_argument("--buffer-size", type=int, default=None)
    p.add_argument("--episode-length", type=int, default=None, help="shorter episodes for toy runs")
    p.add_argument("--hidden", type=int, nargs="+", default=None)
    p.add_argument("--batch-size", type=int, default=None, help="train.py --batch-size (default: the preset's)")
    p.add_argument("--updates-per-step", type=int, default=None, help="train.py --updates-per-step (default: the preset's)")
    p.add_argument("--fast-compile", action="store_true", help="train.py --fast-compile")
    p.add_argument("--overlap-learning", action="store_true", help="train.py --overlap-learning")
    p.add_argument("--json", default=None)
    p.add_argument("--single", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.single:
        print("RESULT " + json.dumps(single(args)), flush=True)
        return

    results = []
    for n in args.num_envs:
        proc = subprocess.run(_child_argv(n, args), capture_output=True, text=True)
        lines = [l for l in proc.stdout.splitlines() if l.startswith("RESULT ")]
        if proc.returncode or not lines:
            print(proc.stdout[-3000:], proc.stderr[-3000:], file=sys.stderr)
            results.append({"num_envs": n, "error": f"exit {proc.returncode}"})
            continue
        r = json.loads(lines[-1][len("RESULT "):])
        results.append(r)
        print(f"num_envs {n}: {r['env_steps_per_s']:,.0f} env steps/s, compile {r['compile_s']} s, {r['wall_clock_s']:.1f} s wall clock, "
              f"eval {r['final_eval_return']:.1f}", flush=True)
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=2))

    print(f"\n{'envs':>6} {'batch':>5} {'upd':>4} {'steps/s':>10} {'s/1M':>6} {'wall s':>7} {'peak GB':>7} "
          f"{'eval':>7} {'dist m':>6} {'walk@steps':>10} {'walk@s':>6}")
    for r in results:
        if "error" in r:
            print(f"{r['num_envs']:>6} {r['error']}")
            continue
        mem = r["peak_device_memory_gb"]
        print(f"{r['num_envs']:>6} {r['batch_size']:>5} {r['updates_per_step']:>4} {r['env_steps_per_s']:>10,.0f} "
              f"{r['s_per_1M_steps']:>6.1f} {r['wall_clock_s']:>7.1f} {mem if mem is not None else float('nan'):>7.2f} "
              f"{r['final_eval_return']:>7.1f} {r['final_forward_distance']:>6.2f} "
              f"{str(r['walking_at_env_steps']):>10} {str(round(r['walking_at_wall_s'], 1) if r['walking_at_wall_s'] else None):>6}")


def _child_argv(n: int, args) -> list[str]:
    cmd = [sys.executable, __file__, "--single", "--num-envs", str(n), "--total-steps", str(args.total_steps),
           "--eval-every", str(args.eval_every), "--eval-episodes", str(args.eval_episodes),
           "--seeds", *map(str, args.seeds), "--algo", args.algo]
    if args.critic_lr:
        cmd += ["--critic-lr", str(args.critic_lr)]
    if args.buffer_size:
        cmd += ["--buffer-size", str(args.buffer_size)]
    if args.episode_length:
        cmd += ["--episode-length", str(args.episode_length)]
    if args.hidden:
        cmd += ["--hidden", *map(str, args.hidden)]
    if args.batch_size:
        cmd += ["--batch-size", str(args.batch_size)]
    if args.updates_per_step:
        cmd += ["--updates-per-step", str(args.updates_per_step)]
    if args.fast_compile:
        cmd += ["--fast-compile"]
    if args.overlap_learning:
        cmd += ["--overlap-learning"]
    return cmd


if __name__ == "__main__":
    main()
