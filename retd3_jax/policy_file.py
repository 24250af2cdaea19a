"""The exported policy: weights plus the observation/action spec it was trained with.

A policy file is a NumPy `.npz` holding the actor's dense layers (`kernel_i`, `bias_i`, i = 0..L-1:
ReLU between layers, tanh after the last) and `spec`, a JSON string. Loading needs NumPy only (no
JAX, no Flax), so the PyBullet replay and anyone else can run it. `spec` records everything an
action means: the observation layout, joint order and angle conventions, the trajectory generator,
the action scale, gains and time steps. `check_spec` refuses a policy whose spec differs from the
simulator's in any of them.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from retd3_jax import robot

FORMAT = "retd3_jax.policy/1"
POLICY_FILENAME = "policy.npz"

# Spec entries that must match exactly for a policy to mean the same thing in another simulator.
MUST_MATCH = (
    "format", "obs_size", "action_size", "obs_layout", "joint_names", "motor_directions", "motor_offsets",
    "generator", "action_scale", "sim_dt", "n_substeps", "kp", "kd", "torque_limit", "joint_lower_sdk",
    "joint_upper_sdk",
)


class PolicyFileError(ValueError):
    """A policy file that is missing, unreadable, or does not fit the simulator."""


def task_spec(env_config: Any) -> dict[str, Any]:
    """The spec of the LaikagoWalk task described by `env_config` (a ConfigDict or dict)."""
    cfg = env_config.to_dict() if hasattr(env_config, "to_dict") else dict(env_config)
    return {
        "format": FORMAT,
        "obs_size": robot.OBS_SIZE,
        "action_size": robot.ACTION_SIZE,
        "obs_layout": {k: list(v) for k, v in robot.OBS_LAYOUT.items()},
        "joint_names": list(robot.JOINT_NAMES),
        "motor_directions": robot.MOTOR_DIRECTIONS.tolist(),
        "motor_offsets": robot.MOTOR_OFFSETS.tolist(),
        "joint_lower_sdk": robot.SDK_LOWER.tolist(),
        "joint_upper_sdk": robot.SDK_UPPER.tolist(),
        "generator": {k: float(v) for k, v in dict(cfg["generator"]).items()},
        "action_scale": float(cfg["action_scale"]),
        "sim_dt": float(cfg["sim_dt"]),
        "n_substeps": int(cfg["n_substeps"]),
        "episode_length": int(cfg["episode_length"]),
        "kp": robot.KP,
        "kd": robot.KD,
        "torque_limit": robot.TORQUE_LIMIT,
        "env_config": _jsonable(cfg),
    }


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def actor_layers(actor_params: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    """(kernel, bias) per dense layer, input to output, from the Flax `Actor`'s parameter tree."""
    mlp = actor_params["params"]["mlp"]
    names = sorted((n for n in mlp if n.startswith("hidden_")), key=lambda n: int(n.split("_")[1])) + ["out"]
    return [(np.asarray(mlp[n]["kernel"], np.float32), np.asarray(mlp[n]["bias"], np.float32)) for n in names]


def save(path: str | Path, actor_params: Any, spec: dict[str, Any], extra: dict[str, Any] | None = None) -> Path:
    path = Path(path)
    layers = actor_layers(actor_params)
    if layers[0][0].shape[0] != spec["obs_size"] or layers[-1][0].shape[1] != spec["action_size"]:
        raise PolicyFileError(
            f"actor maps {layers[0][0].shape[0]} -> {layers[-1][0].shape[1]}, spec says "
            f"{spec['obs_size']} -> {spec['action_size']}"
        )
    arrays = {}
    for i, (kernel, bias) in enumerate(layers):
        arrays[f"kernel_{i}"], arrays[f"bias_{i}"] = kernel, bias
    meta = dict(spec, **(extra or {}))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, spec=np.array(json.dumps(meta)), **arrays)
    tmp.replace(path)  # never leave a half-written policy behind
    return path


class NumpyPolicy:
    """Deterministic actor forward pass in NumPy: obs (..., obs_size) -> action (..., action_size) in [-1, 1]."""

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray]], spec: dict[str, Any]):
        self.layers = layers
        self.spec = spec

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, np.float32)
        if x.shape[-1] != self.spec["obs_size"]:
            raise PolicyFileError(f"observation has {x.shape[-1]} values, the policy expects {self.spec['obs_size']}")
        for i, (kernel, bias) in enumerate(self.layers):
            x = x @ kernel + bias
            x = np.maximum(x, 0.0) if i < len(self.layers) - 1 else np.tanh(x)
        return x


def resolve(path: str | Path) -> Path:
    """A run directory or a policy file -> the policy file."""
    path = Path(path)
    if path.is_dir():
        path = path / POLICY_FILENAME
    if not path.is_file():
        raise PolicyFileError(f"no policy file at {path} (pass a run directory holding {POLICY_FILENAME} or the file itself)")
    return path


def load(path: str | Path) -> NumpyPolicy:
    path = resolve(path)
    try:
        with np.load(path, allow_pickle=False) as f:
            spec = json.loads(str(f["spec"]))
            n = sum(1 for k in f.files if k.startswith("kernel_"))
            layers = [(f[f"kernel_{i}"], f[f"bias_{i}"]) for i in range(n)]
    except (OSError, EOFError, KeyError, ValueError, zipfile.BadZipFile, json.JSONDecodeError) as e:  # EOFError: empty
        raise PolicyFileError(f"{path} is not a readable policy file ({type(e).__name__}: {e})") from e
    if not isinstance(spec, dict):
        raise PolicyFileError(f"{path}: the spec is not a JSON object")
    if spec.get("format") != FORMAT:
        raise PolicyFileError(f"{path}: format {spec.get('format')!r}, expected {FORMAT!r}")
    if not layers:
        raise PolicyFileError(f"{path}: no layers")
    for i, (kernel, bias) in enumerate(layers):
        if kernel.ndim != 2 or bias.shape != kernel.shape[1:]:
            raise PolicyFileError(f"{path}: layer {i} has kernel {kernel.shape} and bias {bias.shape}; "
                                  "expected (inputs, outputs) and (outputs,)")
        if not (np.issubdtype(kernel.dtype, np.floating) and np.issubdtype(bias.dtype, np.floating)):
            raise PolicyFileError(f"{path}: layer {i} holds {kernel.dtype}/{bias.dtype}, not floating-point weights")
        bad = int(np.size(kernel) - np.count_nonzero(np.isfinite(kernel)) + np.size(bias) - np.count_nonzero(np.isfinite(bias)))
        if bad:
            raise PolicyFileError(f"{path}: layer {i} holds {bad} non-finite weight(s) (NaN or inf); the policy "
                                  "it was exported from diverged")
    for (k0, _), (k1, _) in zip(layers, layers[1:]):
        if k0.shape[1] != k1.shape[0]:
            raise PolicyFileError(f"{path}: layer shapes do not chain ({k0.shape} then {k1.shape})")
    if layers[0][0].shape[0] != spec.get("obs_size") or layers[-1][0].shape[1] != spec.get("action_size"):
        raise PolicyFileError(f"{path}: weights do not match the spec's obs/action sizes")
    if isinstance(spec.get("env_config"), dict):  # a file older than the model options replays as trained
        spec["env_config"] = robot.with_model_before_options(spec["env_config"])
    return NumpyPolicy(layers, spec)


def check_spec(policy_spec: dict[str, Any], expected: dict[str, Any]) -> None:
    """Raise PolicyFileError naming every entry in which the policy's spec differs from `expected`."""
    diffs = []
    for key in MUST_MATCH:
        a, b = policy_spec.get(key), expected.get(key)
        if not _same(a, b):
            diffs.append(f"  {key}: policy has {a!r}, simulator has {b!r}")
    if diffs:
        raise PolicyFileError("the policy was trained on a different task spec:\n" + "\n".join(diffs))


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return bool(np.isclose(a, b, rtol=1e-9, atol=1e-12))
    return a == b
