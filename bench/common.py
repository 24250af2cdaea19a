"""Small helpers shared by the benchmark scripts."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import retd3_jax  # noqa: F401  # sets XLA_FLAGS before any computation (docs/training.md, "A CPU deadlock")


def write_json(path: Path | None, result: Any) -> None:
    """Write a benchmark's result as indented JSON (nothing when path is None), creating parents."""
    if path is None:
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2))
