"""Robustness of exported policies: the success rate over a matrix of conditions x policies x simulators.

    python -m retd3_jax.robustness --policy A.npz [--policy NAME=B.npz ...] --episodes 100 --out DIR
        [--sim mjx pybullet] [--conditions flat rough_5cm ...] [--steps 600] [--seed 0] [--workers N]
    python -m retd3_jax.robustness --merge mjx/robustness.json pybullet/robustness.json --out DIR   # run apart

Each policy runs under its own env config (from its file's spec: action scale, generator, reward,
termination, start noise), with the terrain and perturbation groups replaced by the condition's
(`CONDITIONS`; all other groups at their defaults). The MJX side runs all episodes of a condition as
one batch (the env vmapped, stepped from the host with the policy's NumPy forward pass, as
`validate_pybullet.py` does); the PyBullet side runs `retd3_jax.pybullet_sim.LaikagoBullet` on the
same terrain data and perturbations, episode k from seed + k, over `--workers` processes.

Success is the task's walking standard (`WALKING`: the whole episode without a fall, >= 6 m along
the desired direction, max |y| <= 0.3 m, COM band <= 4 cm), adapted where a condition makes part of
it meaningless (`CRITERIA`): on uneven ground the COM height follows the ground, so its band is
measured from the ground under the base and reported, not required; after lateral pushes neither
the line nor the band can hold, so a pushed episode succeeds on survival and distance alone.

Output in DIR: `robustness.csv` (one row per condition x policy x simulator), `robustness.md` (the
success rates as a table), `robustness.png` (the same as a heat map) and `robustness.json` (every
episode's figures).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import functools
import json
import multiprocessing
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from retd3_jax import policy_file, robot
from retd3_jax.envs.walking import WALKING_STANDARD

SIMS = ("mjx", "pybullet")
# Groups a condition sets; a policy's own values of them (what it was trained on) are dropped.
CONDITION_GROUPS = ("terrain", "randomize", "obs_noise", "push")
# Held out: training configs default to terrain seed 0.
EVAL_TERRAIN_SEED = 1
# The task's walking standard as plain thresholds (the JSON output records them).
WALKING = {k: float(getattr(WALKING_STANDARD, k)) for k in ("min_forward_distance", "max_y_deviation", "max_com_band")}

# What each criterion requires of an episode besides lasting it whole without a fall.
CRITERIA = {
    "walking": ("distance", "line", "com_band"),  # the walking standard
    "terrain": ("distance", "line"),  # uneven ground: the COM band is measured from the ground, reported only
    "survival_distance": ("distance",),  # pushes: survive and get there
}


@dataclasses.dataclass(frozen=True)
class Condition:
    overrides: dict[str, Any]  # env config groups (CONDITION_GROUPS only)
    criterion: str  # a CRITERIA key
    label: str = ""


def _terrain(kind: str, **params: Any) -> dict[str, Any]:
    return {"terrain": {"kind": kind, "seed": EVAL_TERRAIN_SEED, **({kind: params} if params else {})}}


def _push(magnitude: float) -> dict[str, Any]:
    # Lateral, every 2 s: pushes at 2, 4, 6, 8 and 10 s of a 12 s episode.
    return {"push": {"magnitude": (magnitude, magnitude), "interval": (2.0, 2.0), "direction": "lateral"}}


CONDITIONS: dict[str, Condition] = {
    "flat": Condition({}, "walking", "flat"),
    "rough_3cm": Condition(_terrain("rough", relief=0.03), "terrain", "rough, 3 cm relief"),
    "rough_5cm": Condition(_terrain("rough", relief=0.05), "terrain", "rough, 5 cm relief"),
    "rough_8cm": Condition(_terrain("rough", relief=0.08), "terrain", "rough, 8 cm relief"),
    "steps": Condition(_terrain("steps"), "terrain", "steps, 2-5 cm"),
    "slope_5deg": Condition(_terrain("slope", angle=5.0), "terrain", "slope, 5 deg uphill"),
    "push_0.5": Condition(_push(0.5), "survival_distance", "lateral pushes, 0.5 m/s every 2 s"),
    "push_1.0": Condition(_push(1.0), "survival_distance", "lateral pushes, 1.0 m/s every 2 s"),
    "friction_0.4": Condition({"randomize": {"friction": (0.4, 0.4)}}, "walking", "friction 0.4"),
    "mass_+20%": Condition({"randomize": {"mass_scale": (1.2, 1.2)}}, "walking", "masses +20 %"),
    "delay_1": Condition({"randomize": {"action_delay": (1, 1)}}, "walking", "action delay, 1 step"),
}


# --- configs and policies --------------------------------------------------------------------------
def condition_config(policy_env_config: dict[str, Any], condition: Condition) -> dict[str, Any]:
    """The whole env config a policy runs under in `condition`."""
    from retd3_jax.envs.laikago import resolved_config

    unknown = set(condition.overrides) - set(CONDITION_GROUPS)
    if unknown:
        raise ValueError(f"a condition may set only {list(CONDITION_GROUPS)}, not {sorted(unknown)}")
    if condition.criterion not in CRITERIA:
        raise ValueError(f"unknown criterion {condition.criterion!r}; one of {list(CRITERIA)}")
    base = {k: v for k, v in policy_env_config.items() if k not in CONDITION_GROUPS}
    return resolved_config(base, **condition.overrides)


def load_policy(path: str | Path) -> tuple[policy_file.NumpyPolicy, dict[str, Any]]:
    """A policy and its env config; refuses a file whose spec does not fit this code's task."""
    from retd3_jax.envs.laikago import resolved_config

    policy = policy_file.load(path)
    env_config = policy.spec.get("env_config")
    if not isinstance(env_config, dict):
        raise policy_file.PolicyFileError(f"{path}: the spec has no env_config")
    try:
        config = resolved_config(env_config)
    except (KeyError, TypeError, ValueError) as e:
        raise policy_file.PolicyFileError(f"{path}: the spec's env_config does not fit LaikagoWalk ({e})") from e
    policy_file.check_spec(policy.spec, policy_file.task_spec(config))
    return policy, config


def parse_policy_arg(arg: str) -> tuple[str, Path]:
    """`NAME=PATH` or `PATH` (named after the file, or its directory for a run's policy.npz)."""
    name, sep, path = arg.partition("=")
    if not sep:
        path, p = arg, Path(arg)
        name = p.name if p.is_dir() else (p.parent.name if p.name == policy_file.POLICY_FILENAME else p.stem)
    return name, Path(path)


# --- MJX -------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _env_functions(config_json: str):
    import jax

    from retd3_jax import envs

    env = envs.make("LaikagoWalk", **json.loads(config_json))
    return env, jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))


def env_functions(config: dict[str, Any]):
    """(env, batched reset, batched step) for a whole env config, built and compiled once per config
    in a process (the tests share them)."""
    return _env_functions(json.dumps(config, sort_keys=True))


def run_mjx(policy: policy_file.NumpyPolicy, config: dict[str, Any], episodes: int, steps: int,
            seed: int) -> list[dict[str, list[float]]]:
    """Per-episode metric traces (cut after the step that ended the episode) of `episodes` episodes
    run as one batch from the keys split from PRNGKey(seed)."""
    import jax

    _, reset, step = env_functions(config)
    state = reset(jax.random.split(jax.random.PRNGKey(seed), episodes))
    names = robot.METRIC_NAMES
    per_step = {k: [] for k in names}
    done = []
    ended = np.zeros(episodes, dtype=bool)
    for _ in range(steps):
        state = step(state, np.asarray(policy(np.asarray(state.obs)), dtype=np.float32))
        metrics, d = jax.device_get(({k: state.metrics[k] for k in names}, state.done))
        for k in names:
            per_step[k].append(np.asarray(metrics[k], dtype=np.float64))
        done.append(np.asarray(d) > 0.5)
        ended |= done[-1]
        if ended.all():
            break
    done_arr = np.array(done)  # (T, B)
    arrays = {k: np.array(v) for k, v in per_step.items()}
    traces = []
    for b in range(episodes):
        hits = np.flatnonzero(done_arr[:, b])
        end = hits[0] + 1 if len(hits) else len(done_arr)
        traces.append({k: arrays[k][:end, b].tolist() for k in names})
    return traces


# --- PyBullet --------------------------------------------------------------------------------------
def run_pybullet(policy_path: str, config: dict[str, Any], seeds: list[int], steps: int) -> list[dict[str, list[float]]]:
    """Per-episode metric traces of one PyBullet episode per seed (episode k: rng default_rng(seed))."""
    from retd3_jax.pybullet_sim import LaikagoBullet, run_episode

    policy = policy_file.load(policy_path)
    traces = []
    with LaikagoBullet(config) as sim:
        for s in seeds:
            trace, _ = run_episode(lambda s=s: sim.reset(np.random.default_rng(s)), sim.step, policy, steps)
            traces.append(trace)
    return traces


# --- judging ---------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _terrain_of(terrain_json: str):
    from retd3_jax.envs import terrain

    return terrain.build(json.loads(terrain_json))


def judge(trace: dict[str, list[float]], config: dict[str, Any], criterion: str, steps: int) -> dict[str, Any]:
    """One episode's figures and whether it succeeded under `criterion`."""
    from retd3_jax.pybullet_sim import summarize

    dt = float(config["sim_dt"]) * int(config["n_substeps"])
    s = summarize(trace, dt, steps)
    d = np.asarray(config["reward"]["direction"], dtype=np.float64)
    d = d / np.linalg.norm(d)
    along, across = np.asarray(trace["forward_distance"]), np.asarray(trace["y_deviation"])
    # The base's x, y from its distance along and across the direction (the start is the origin).
    xy = along[:, None] * d + across[:, None] * np.array([-d[1], d[0]])
    ground = _terrain_of(json.dumps(config["terrain"], sort_keys=True)).height(xy) if len(xy) else np.zeros(0)
    com = np.asarray(trace["com_height"]) - ground
    s["com_band_ground"] = float(com.max() - com.min()) if len(com) else float("nan")
    checks = {
        "survived": bool(s["survived"] and s["steps"] >= steps),
        "distance": s["forward_distance"] >= WALKING["min_forward_distance"],
        "line": s["y_max_abs"] <= WALKING["max_y_deviation"],
        "com_band": s["com_band"] <= WALKING["max_com_band"],
    }
    s["checks"] = checks
    s["success"] = bool(checks["survived"] and all(checks[c] for c in CRITERIA[criterion]))
    return s


def summarise_cell(episodes: list[dict[str, Any]]) -> dict[str, float]:
    def mean(key):
        return float(np.mean([e[key] for e in episodes])) if episodes else float("nan")

    return {
        "episodes": len(episodes),
        "success_rate": mean("success"),
        "survival_rate": float(np.mean([e["checks"]["survived"] for e in episodes])) if episodes else float("nan"),
        "forward_distance": mean("forward_distance"),
        "y_max_abs": mean("y_max_abs"),
        "com_band": mean("com_band"),
        "com_band_ground": mean("com_band_ground"),
    }


# --- the matrix ------------------------------------------------------------------------------------
def evaluate(policies: dict[str, str | Path], conditions: dict[str, Condition] | None = None,
             sims: tuple[str, ...] = SIMS, episodes: int = 100, steps: int | None = None, seed: int = 0,
             workers: int = 1, log=print) -> dict[str, Any]:
    """Every condition x policy x simulator; returns {"cells": [...], "episodes": {...}}.

    steps: control steps per episode (default: the policy's episode_length); the walking standard
    still asks for the whole `steps`."""
    conditions = CONDITIONS if conditions is None else conditions
    bad = [s for s in sims if s not in SIMS]
    if bad:
        raise ValueError(f"--sim: unknown simulator(s) {bad}; choose from {list(SIMS)}")
    loaded = {name: load_policy(path) for name, path in policies.items()}
    cells, per_episode = [], {}
    pool = None
    if "pybullet" in sims and workers > 1:
        pool = concurrent.futures.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
    try:
        for cname, condition in conditions.items():
            for pname, (policy, env_config) in loaded.items():
                config = condition_config(env_config, condition)
                n_steps = int(steps or config["episode_length"])
                for sim in sims:
                    start = time.time()
                    if sim == "mjx":
                        traces = run_mjx(policy, config, episodes, n_steps, seed)
                    else:
                        seeds = [seed + k for k in range(episodes)]
                        path = str(policy_file.resolve(policies[pname]))
                        if pool is None:
                            traces = run_pybullet(path, config, seeds, n_steps)
                        else:
                            chunks = [seeds[i::workers] for i in range(workers) if seeds[i::workers]]
                            parts = list(pool.map(run_pybullet, [path] * len(chunks), [config] * len(chunks), chunks,
                                                  [n_steps] * len(chunks)))
                            by_seed = {s: t for chunk, part in zip(chunks, parts) for s, t in zip(chunk, part)}
                            traces = [by_seed[s] for s in seeds]
                    judged = [judge(t, config, condition.criterion, n_steps) for t in traces]
                    cell = {"condition": cname, "criterion": condition.criterion, "policy": pname, "sim": sim,
                            **summarise_cell(judged), "seconds": round(time.time() - start, 2)}
                    cells.append(cell)
                    per_episode[f"{cname}/{pname}/{sim}"] = judged
                    log(f"{cname:14s} {pname:16s} {sim:8s} success {cell['success_rate']:6.1%}  survival "
                        f"{cell['survival_rate']:6.1%}  distance {cell['forward_distance']:6.2f} m  [{cell['seconds']:.1f} s]")
    finally:
        if pool is not None:
            pool.shutdown()
    return {"cells": cells, "episodes": per_episode, "walking_standard": WALKING, "criteria": CRITERIA,
            "conditions": {k: dataclasses.asdict(v) for k, v in conditions.items()}, "seed": seed}


# --- output ----------------------------------------------------------------------------------------
CSV_COLUMNS = ("condition", "criterion", "policy", "sim", "episodes", "success_rate", "survival_rate",
               "forward_distance", "y_max_abs", "com_band", "com_band_ground", "seconds")


def _columns(cells: list[dict[str, Any]]) -> list[tuple[str, str]]:
    seen = []
    for c in cells:
        if (c["policy"], c["sim"]) not in seen:
            seen.append((c["policy"], c["sim"]))
    return seen


def _grid(cells: list[dict[str, Any]], key: str) -> tuple[list[str], list[tuple[str, str]], np.ndarray]:
    rows = list(dict.fromkeys(c["condition"] for c in cells))
    cols = _columns(cells)
    grid = np.full((len(rows), len(cols)), np.nan)
    for c in cells:
        grid[rows.index(c["condition"]), cols.index((c["policy"], c["sim"]))] = c[key]
    return rows, cols, grid


def write_outputs(result: dict[str, Any], out: Path) -> list[Path]:
    import csv

    out.mkdir(parents=True, exist_ok=True)
    cells = result["cells"]
    paths = [out / "robustness.csv", out / "robustness.md", out / "robustness.png", out / "robustness.json"]
    with paths[0].open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        w.writeheader()
        w.writerows(cells)

    rows, cols, success = _grid(cells, "success_rate")
    _, _, survival = _grid(cells, "survival_rate")
    criteria = {c["condition"]: c["criterion"] for c in cells}
    lines = ["| condition | criterion | " + " | ".join(f"{p} ({s})" for p, s in cols) + " |",
             "|---|---|" + "---:|" * len(cols)]
    for i, r in enumerate(rows):
        vals = [f"{success[i, j]:.0%} ({survival[i, j]:.0%})" if np.isfinite(success[i, j]) else "–" for j in range(len(cols))]
        lines.append(f"| {r} | {criteria[r]} | " + " | ".join(vals) + " |")
    n = sorted({c["episodes"] for c in cells})
    lines += ["", f"Success rate (survival rate in brackets) over {', '.join(map(str, n))} episodes per cell. "
              f"Criteria: walking = whole episode, >= {WALKING['min_forward_distance']} m, max |y| <= "
              f"{WALKING['max_y_deviation']} m, COM band <= {WALKING['max_com_band']} m; terrain = the same without "
              "the COM band; survival_distance = whole episode and the distance."]
    paths[1].write_text("\n".join(lines) + "\n")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(1.6 + 1.3 * len(cols), 0.9 + 0.45 * len(rows)))
    im = ax.imshow(success, vmin=0.0, vmax=1.0, cmap="RdYlGn", aspect="auto")
    for i in range(len(rows)):
        for j in range(len(cols)):
            if np.isfinite(success[i, j]):
                ax.text(j, i, f"{success[i, j]:.0%}", ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(cols)), [f"{p}\n{s}" for p, s in cols], fontsize=8)
    ax.set_yticks(range(len(rows)), rows, fontsize=8)
    ax.set_title("success rate", fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.05)
    fig.tight_layout()
    fig.savefig(paths[2], dpi=120)
    plt.close(fig)

    paths[3].write_text(json.dumps(result, indent=1, default=float) + "\n")
    return paths


# --- command line ----------------------------------------------------------------------------------
def merged(paths: list[Path]) -> dict[str, Any]:
    """One result from robustness.json files written apart (MJX on a GPU, PyBullet on a CPU, say):
    their cells and episodes in the order given; a cell present twice is refused."""
    result: dict[str, Any] = {"cells": [], "episodes": {}}
    for path in paths:
        try:
            loaded = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"--merge {path}: cannot read it ({e})") from None
        if not (isinstance(loaded, dict) and isinstance(loaded.get("cells"), list) and isinstance(loaded.get("episodes"), dict)):
            raise ValueError(f"--merge {path}: not a robustness.json (no 'cells' and 'episodes')")
        if loaded.get("walking_standard", WALKING) != WALKING:
            raise ValueError(f"--merge {path}: judged by another walking standard ({loaded['walking_standard']})")
        for key in ("walking_standard", "criteria", "seed"):
            result.setdefault(key, loaded.get(key))
        result["conditions"] = {**result.get("conditions", {}), **loaded.get("conditions", {})}
        for cell in loaded["cells"]:
            key = f"{cell['condition']}/{cell['policy']}/{cell['sim']}"
            if key in result["episodes"]:
                raise ValueError(f"--merge {path}: the cell {key} is in an earlier file too")
            result["cells"].append(cell)
            result["episodes"][key] = loaded["episodes"].get(key, [])
    return result


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", action="append", default=[], metavar="[NAME=]PATH",
                    help="a policy file or run directory; repeat for more policies")
    ap.add_argument("--merge", type=Path, nargs="+", default=[], metavar="JSON",
                    help="robustness.json files evaluated before: their cells join the table and heat map, "
                         "before the cells evaluated now")
    ap.add_argument("--episodes", type=int, default=100, help="episodes per condition, policy and simulator")
    ap.add_argument("--out", type=Path, required=True, help="directory for the table, heat map and per-episode JSON")
    ap.add_argument("--sim", nargs="+", default=list(SIMS), help=f"simulators, from {list(SIMS)}")
    ap.add_argument("--conditions", nargs="+", default=list(CONDITIONS), help=f"conditions, from {list(CONDITIONS)}".replace("%", "%%"))
    ap.add_argument("--steps", type=int, default=None, help="control steps per episode (default: the policy's episode_length)")
    ap.add_argument("--seed", type=int, default=0, help="MJX episodes from PRNGKey(seed); PyBullet episode k from seed + k")
    ap.add_argument("--workers", type=int, default=1, help="processes for the PyBullet episodes")
    args = ap.parse_args(argv)
    if not args.policy and not args.merge:
        ap.error("give --policy to evaluate, --merge robustness.json files, or both")
    for flag in ("episodes", "workers"):
        if getattr(args, flag) < 1:
            ap.error(f"--{flag} must be at least 1, got {getattr(args, flag)}")
    if args.steps is not None and args.steps < 1:
        ap.error(f"--steps must be at least 1, got {args.steps}")
    unknown = [c for c in args.conditions if c not in CONDITIONS]
    if unknown:
        ap.error(f"--conditions: unknown {unknown}; choose from {list(CONDITIONS)}")
    bad = [s for s in args.sim if s not in SIMS]
    if bad:
        ap.error(f"--sim: unknown {bad}; choose from {list(SIMS)}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    policies = dict(parse_policy_arg(a) for a in args.policy)
    if len(policies) != len(args.policy):
        print("--policy: two policies share a name; name them NAME=PATH", file=sys.stderr)
        return 2
    try:
        result = merged(args.merge)
        if policies:
            for name in policies:
                if any(c["policy"] == name for c in result["cells"]):
                    raise ValueError(f"--policy {name}: a merged file has cells of that name already; name it NAME=PATH")
            evaluated = evaluate(policies, {c: CONDITIONS[c] for c in args.conditions}, tuple(args.sim), args.episodes,
                                 args.steps, args.seed, args.workers)
            result = {**evaluated, "cells": result["cells"] + evaluated["cells"],
                      "episodes": {**result["episodes"], **evaluated["episodes"]},
                      "conditions": {**result.get("conditions", {}), **evaluated["conditions"]}}
    except (policy_file.PolicyFileError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for path in write_outputs(result, args.out):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
