"""Shared test setup: CPU only, and one persistent XLA compilation cache for the whole session.

Compiling the MJX env step takes tens of seconds on a CPU; the cache lets test modules and the
subprocesses of the kill-and-resume test reuse what another already compiled.
"""

import os
import tempfile

import pytest

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(tempfile.gettempdir(), "retd3_jax_test_xla_cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")


@pytest.fixture(autouse=True)
def keep_cpu_affinity():
    """Undo train.py's one-core pin after each test that calls `train.main` in this process.

    `train.main` pins its process to one core for CPU batches above train.CPU_SAFE_BATCH (the
    default 512 envs are above it), even when it then refuses the flags: without this, the first
    such test would leave every later test of the session on one core.
    """
    cores = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    yield
    if cores is not None and os.sched_getaffinity(0) != cores:
        os.sched_setaffinity(0, cores)
