"""retd3_jax: RE-TD3 gait learning for the Laikago quadruped in JAX + MuJoCo MJX."""

import contextlib
import io

__version__ = "0.1.0"

# mujoco.mjx prints "Failed to import warp" to stdout when warp-lang is absent; we always use its
# JAX implementation (impl="jax"), so the message is noise in every command's output.
with contextlib.redirect_stdout(io.StringIO()):
    try:
        import mujoco.mjx  # noqa: F401
    except ImportError:  # surfaced with a clearer message where mjx is actually used
        pass
