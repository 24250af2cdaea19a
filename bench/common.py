"""Helpers shared by the benchmark scripts, and the child process that runs `train.py` for them.

    python -m bench.common train INFO_JSON [train.py arguments ...]

runs `train.py` with those arguments in this process, as the script would, then writes INFO_JSON:
the device's kind and its allocator's peak memory (`memory_stats()["peak_bytes_in_use"]`, None
where the backend has no allocator stats, as on the CPU). A benchmark launches it instead of
`python train.py` when it wants the peak device memory of the run, which only the process that
ran it can read.
"""

from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path
from typing import Any

import retd3_jax  # noqa: F401  # sets XLA_FLAGS before any computation (docs/training.md, "A CPU deadlock")
from retd3_jax.envs.walking import WALKING_RATE_TO_WALK

ROOT = Path(__file__).resolve().parent.parent


def write_json(path: Path | None, result: Any) -> None:
    """Write a benchmark's result as indented JSON (nothing when path is None), creating parents."""
    if path is None:
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2))


def memory_stats() -> dict[str, int] | None:
    """The first device's allocator statistics, or None where the backend keeps none."""
    import jax

    try:
        stats = jax.devices()[0].memory_stats()
    except Exception:  # backends without allocator stats
        return None
    return dict(stats) if stats else None


def peak_bytes() -> int | None:
    """The process's high-water mark of device memory in use so far, or None (see memory_stats)."""
    stats = memory_stats()
    return None if stats is None else stats.get("peak_bytes_in_use")


def read_rows(metrics_csv: Path) -> list[dict[str, str]]:
    """metrics.csv's rows (one per report and seed) as written, or [] while it does not exist yet."""
    try:
        with Path(metrics_csv).open(newline="") as f:
            return list(csv.DictReader(f))
    except FileNotFoundError:
        return []


def number(row: dict, key: str) -> float:
    """A metrics.csv cell as a float; NaN when the column or the value is missing."""
    try:
        return float(row.get(key, ""))
    except (TypeError, ValueError):
        return math.nan


def first_walk(rows: list[dict], seed: int, rate: float = WALKING_RATE_TO_WALK) -> dict | None:
    """The first row of `seed` (in env steps) whose evaluation has eval_walking_rate >= rate (the
    fraction of its episodes that meet the walking standard; docs/benchmarks.md, "Time to walk"), or None."""
    mine = sorted((r for r in rows if str(r.get("seed")) == str(seed)), key=lambda r: number(r, "env_steps"))
    return next((r for r in mine if number(r, "eval_walking_rate") >= rate), None)


def train_child_argv(info_json: Path, train_args: list[str]) -> list[str]:
    """The command that runs `train.py train_args` in a fresh process and writes info_json (see above)."""
    return [sys.executable, "-m", "bench.common", "train", str(info_json), *map(str, train_args)]


def _train_child(info_json: str, train_args: list[str]) -> None:
    sys.path.insert(0, str(ROOT))
    import train  # its STARTED is this process's start, near enough: only this module came before

    code = train.main(train_args, started=train.STARTED)
    import jax

    write_json(Path(info_json), {"device": str(jax.devices()[0].device_kind), "peak_bytes_in_use": peak_bytes(),
                                 "exit_code": code})
    train.exit_without_teardown(code)


if __name__ == "__main__":
    if len(sys.argv) < 3 or sys.argv[1] != "train":
        sys.exit("usage: python -m bench.common train INFO_JSON [train.py arguments ...]")
    _train_child(sys.argv[2], sys.argv[3:])
