"""The CPU thread-pool deadlock of batched LAPACK kernels (retd3_jax/__init__.py): the guard is set and works.

The hang needs at least as many concurrent batched Cholesky factorisations as XLA's CPU pool has
threads, so the reproduction below hangs (0 % CPU) on a 2-core machine like CI's when the guard
is off (measured: 2 hangs in 3 runs there), and finishes in about a second with it. On a machine of
many cores it finishes either way.
"""

import os
import subprocess
import sys
import textwrap

import pytest

import retd3_jax

# Four independent batched Cholesky factorisations in every step of a scan: the shape of the work
# MJX's solver puts in one training step, reduced to plain JAX.
CONCURRENT_CHOLESKY = textwrap.dedent(
    """
    import retd3_jax  # must come before the first computation: it sets XLA_FLAGS
    import jax, jax.numpy as jnp

    def spd(key):
        a = jax.random.normal(key, (1536, 18, 18))
        return a @ jnp.swapaxes(a, -1, -2) + 18 * jnp.eye(18)

    def body(ms, _):
        return [m + 1e-3 * jnp.linalg.cholesky(m) for m in ms], None

    mats = [spd(jax.random.PRNGKey(i)) for i in range(4)]
    out = jax.jit(lambda ms: jax.lax.scan(body, ms, None, 50)[0])(mats)
    print("finished", float(sum(jnp.sum(m) for m in out)))
    """
)


def _python(code: str, xla_flags: str | None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"
    if xla_flags is not None:
        env["XLA_FLAGS"] = xla_flags
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)


def test_import_sets_the_scheduler_flag_and_keeps_the_users_flags():
    show = "import os, retd3_jax; print(os.environ['XLA_FLAGS'])"
    assert _python(show, None).stdout.split() == [f"{retd3_jax.CPU_SCHEDULER_FLAG}=false"]
    assert _python(show, "--xla_force_host_platform_device_count=2").stdout.split() == [
        "--xla_force_host_platform_device_count=2", f"{retd3_jax.CPU_SCHEDULER_FLAG}=false"]
    # an explicit choice is the user's: not overridden, not duplicated
    mine = f"{retd3_jax.CPU_SCHEDULER_FLAG}=true"
    assert _python(show, mine).stdout.split() == [mine]


def test_concurrent_batched_cholesky_finishes_on_the_cpu():
    try:
        result = _python(CONCURRENT_CHOLESKY, None)
    except subprocess.TimeoutExpired:
        pytest.fail("concurrent batched Cholesky hung for 120 s despite retd3_jax's XLA_FLAGS guard")
    assert result.returncode == 0, result.stderr[-2000:]
    assert "finished" in result.stdout
