"""Shared test setup: CPU only, and one persistent XLA compilation cache for the whole session.

Compiling the MJX env step takes tens of seconds on a CPU; the cache lets test modules and the
subprocesses of the kill-and-resume test reuse what another already compiled.
"""

import os
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(tempfile.gettempdir(), "retd3_jax_test_xla_cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
