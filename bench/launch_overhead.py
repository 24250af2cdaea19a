"""What a fresh process pays before `train.py` reaches `runner.run`: the imports and the
accelerator's start, each timed in a new interpreter, `--repeats` times.

    python -m bench.launch_overhead --repeats 3 --json OUT.json

Part of the 1M-steps-in-30-s goal of docs/benchmarks.md: that goal counts the whole process. Rows:
  sequential   import jax, start the backend (jax.devices() and one tiny op), then import the
               rest of what train.py needs (mujoco, mjx, brax, flax, optax, orbax, our runner)
  overlapped   the same, the backend started in a thread while the main thread imports the rest:
               a gain only where the backend's start lets go of the GIL
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys

from bench.common import write_json

CHILD = r"""
import json, sys, threading, time
t0 = time.time()
import jax
t_jax = time.time()
def start_backend():
    jax.devices(); jax.numpy.ones(3).block_until_ready()
def import_rest():
    import mujoco, mujoco.mjx, brax, flax, optax, orbax.checkpoint  # noqa: F401
    import retd3_jax.runner  # noqa: F401
out = {"import_jax": t_jax - t0}
if sys.argv[1] == "sequential":
    start_backend(); t_b = time.time(); import_rest(); t_r = time.time()
    out.update(backend=t_b - t_jax, import_rest=t_r - t_b, total=t_r - t0)
else:
    thread = threading.Thread(target=start_backend); thread.start()
    import_rest(); t_r = time.time(); thread.join(); t_end = time.time()
    out.update(import_rest=t_r - t_jax, backend_wait=t_end - t_r, total=t_end - t0)
out["platform"] = jax.devices()[0].platform
print(json.dumps(out))
"""


def measure(mode: str) -> dict:
    proc = subprocess.run([sys.executable, "-c", CHILD, mode], capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"{mode} child failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")
    result = {}
    for mode in ("sequential", "overlapped"):
        runs = [measure(mode) for _ in range(args.repeats)]
        median = {k: statistics.median(r[k] for r in runs) for k in runs[0] if k != "platform"}
        result[mode] = {"median_s": median, "runs": runs}
        print(f"{mode:>10} ({runs[0]['platform']}): " + ", ".join(f"{k} {v:.2f} s" for k, v in median.items()))
    write_json(args.json, result)
    return result


if __name__ == "__main__":
    main()
