"""Shared test setup: CPU only, one persistent XLA compilation cache, and XLA's cheapest CPU codegen.

Compiling the MJX env step takes tens of seconds on a CPU; the cache lets test modules and the
subprocesses of the kill-and-resume test reuse what another already compiled.

Compilation, not running, is most of the suite's time: the tests run toy sizes. LLVM at
optimization level 0 compiles about 1.6x faster (on 2 cores, `python -m bench.compile_time --num-envs 4
--seeds 0 1 --eval-episodes 1 --buffer-size 1024 --steps-per-chunk 4`: 48.9 s against 30.4 s) and runs about 2x slower, a good trade at toy sizes. The maths is the
same: XLA's HLO passes still run, only the backend's code generation is cheaper. Put another
xla_backend_optimization_level in XLA_FLAGS to test at that one.
"""

import os
import tempfile

import pytest

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(tempfile.gettempdir(), "retd3_jax_test_xla_cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_backend_optimization_level=0".strip()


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
