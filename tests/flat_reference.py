"""The default LaikagoWalk's 50-step zero-action rollout, kept in tests/data/flat_rollout_*.npz.

    git worktree add /tmp/f7ab4a5 f7ab4a5
    PYTHONPATH=/tmp/f7ab4a5 python tests/flat_reference.py   # writes the file of this machine's fingerprint

The stored rollout is that of the env at commit f7ab4a5, which had no terrain or perturbation code,
under its model: 2 Newton iterations and MuJoCo's default toe contact, the named config
`newton2_soft` today. `tests/test_terrain.py::test_flat_default_rollout_is_bit_identical_to_the_stored_one`
replays it with the code of the tree under that config and demands equal bits. Bits depend on the MuJoCo and XLA builds and the
CPU's instruction set, so each file records where it was made (`fingerprint`, also in its name)
and the test compares with the file of its own fingerprint; where there is none it says so and
skips rather than report a false difference.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import sys
from pathlib import Path

# The flags the test suite compiles with (tests/conftest.py): the bits depend on them.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_backend_optimization_level=0".strip()

import numpy as np  # noqa: E402

DATA = Path(__file__).resolve().parent / "data"
NUM_ENVS = 2
STEPS = 50


def fingerprint() -> dict[str, str]:
    import retd3_jax  # noqa: F401  (sets an XLA flag before JAX starts its backend)

    import jax
    import jaxlib
    import mujoco

    flags = ""
    try:
        cpuinfo = Path("/proc/cpuinfo").read_text().split("\n")
        line = next(x for x in cpuinfo if x.startswith("flags"))
        flags = " ".join(sorted(f for f in line.split(":")[1].split() if f in ("avx2", "avx512f", "fma", "sse4_2")))
    except (OSError, StopIteration):
        pass
    return {
        "jax": jax.__version__, "jaxlib": jaxlib.__version__, "mujoco": mujoco.__version__,
        "machine": platform.machine(), "cpu_flags": flags, "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "backend": jax.default_backend(),
    }


def reference_path(fp: dict[str, str]) -> Path:
    digest = hashlib.sha256(json.dumps(fp, sort_keys=True).encode()).hexdigest()[:10]
    return DATA / f"flat_rollout_mujoco{fp['mujoco']}_{digest}.npz"


CONFIG = "newton2_soft"  # the stored rollouts' model, a key of envs.NAMED_CONFIGS


def rollout(functions=None) -> dict[str, np.ndarray]:
    """`NUM_ENVS` flat envs under `CONFIG` (keys split from PRNGKey(0)) for `STEPS` zero-action steps,
    vmapped and jitted; per step: qpos, qvel, obs, reward, done. `functions`: (env,
    jit(vmap(env.reset)), jit(vmap(env.step))) of such an env, where the caller has them compiled already."""
    import jax
    import jax.numpy as jnp

    from retd3_jax import envs

    if functions is None:
        # At f7ab4a5, which writes the files, CONFIG was the default and had no name.
        env = envs.make("LaikagoWalk", **getattr(envs, "NAMED_CONFIGS", {}).get(CONFIG, {}))
        functions = env, jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))
    env, reset, step = functions
    state = reset(jax.random.split(jax.random.PRNGKey(0), NUM_ENVS))
    out = {k: [] for k in ("qpos", "qvel", "obs", "reward", "done")}
    for _ in range(STEPS):
        state = step(state, jnp.zeros((NUM_ENVS, env.action_size)))
        for k, v in (("qpos", state.pipeline_state.qpos), ("qvel", state.pipeline_state.qvel), ("obs", state.obs),
                     ("reward", state.reward), ("done", state.done)):
            out[k].append(np.asarray(v))
    return {k: np.stack(v) for k, v in out.items()}


def main() -> int:
    fp = fingerprint()
    path = reference_path(fp)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, fingerprint=np.array(json.dumps(fp)), **rollout())
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
