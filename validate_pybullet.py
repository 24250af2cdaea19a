#!/usr/bin/env python
"""Replay a policy in PyBullet and in the MJX env: each episode's walking verdict in both, and the gap.

    python validate_pybullet.py --policy RUN_DIR_OR_POLICY_FILE [...] [--episodes K] [--steps 600] [--seed S]
                                [--json OUT.json] [--no-traces] [--plot OUT.png] [--gui] [--frames DIR] [--no-mjx]
                                [--mjx-model '{"solver": {...}, "contact": {...}}']

PyBullet runs pybullet's own `laikago_toes_zup.urdf` (retd3_jax/pybullet_sim.py) with the policy's
NumPy forward pass; the MJX env `LaikagoWalk` is built from the env config in the policy's spec and
driven from a host loop with the same NumPy policy. Episode k uses seed S + k: the MJX env draws its
initial joint noise from PRNGKey(S + k) and the PyBullet episode starts from exactly those joint
angles, so the two simulators are compared from the same state. Both run the env config the policy
was trained with (action scale, generator, reward, termination, init noise; `--mjx-model` swaps
MJX's solver or contact model for another, to measure which model PyBullet agrees with); its spec must equal
what this code builds from that config (`policy_file.task_spec`) in every entry that defines what an
action means, so other robot constants or a spec that contradicts its config are refused.
Every episode is judged in each simulator by the task's walking standard (`retd3_jax.envs.walking`,
episodes of the config's episode_length); the report gives each simulator's walking rate, the
fraction of episodes on which the two give the same verdict, and the forward-speed gap
|v_pybullet - v_mjx| / v_mjx (mean over episodes). Several policies (all seeds of a run) are replayed
in turn, each from the same episode seeds, and pooled (`all_policies` in the JSON). docs/sim2sim.md
has the measured gap.

Exit status: 0 on success, 2 for a missing, unreadable or mismatched policy (or bad arguments), 1 if
a simulator fails.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from retd3_jax import policy_file, robot
from retd3_jax.envs import walking
from retd3_jax.pybullet_sim import METRIC_NAMES, LaikagoBullet, run_episode, summarize

SIMS = ("pybullet", "mjx")

# Rows of the terminal table: (summary key, label, format).
TABLE_ROWS = (
    ("survived", "survived (episodes)", None),
    ("walks", "walks (episodes)", None),
    ("steps", "steps", "{:.1f}"),
    ("return", "return", "{:.2f}"),
    ("reward_velocity", "  velocity term", "{:.2f}"),
    ("reward_orientation", "  orientation term", "{:.2f}"),
    ("reward_energy", "  energy term", "{:.2f}"),
    ("forward_distance", "forward distance (m)", "{:.3f}"),
    ("forward_speed", "forward speed (m/s)", "{:.3f}"),
    ("com_mean", "COM height mean (m)", "{:.4f}"),
    ("com_band", "COM height band (m)", "{:.4f}"),
    ("y_max_abs", "max |y| (m)", "{:.3f}"),
    ("energy", "energy (J)", "{:.1f}"),
    ("energy_per_step", "energy per step (J)", "{:.3f}"),
)
FRAMES_PER_EPISODE = 6
# Env config groups that change how MJX simulates, not what the task or an action is.
MJX_MODEL_KEYS = ("solver", "contact")


class ValidationError(Exception):
    """Refusal with a message for the user (exit status 2), never a traceback."""


# --- policy ---------------------------------------------------------------------------------------
def load_policy(path: str | Path) -> tuple[policy_file.NumpyPolicy, dict[str, Any]]:
    """The policy and the env config to run it under (the one it was trained with).

    Refuses a file whose spec differs from what this code builds from that env config: other robot
    constants (joint order, conventions, gains, limits), other observation or action sizes, or a spec
    that contradicts its own env config. Env settings the config holds (action scale, generator,
    reward) come from the policy, so a policy trained with `--env-config` replays as trained.
    """
    policy = policy_file.load(path)
    env_config = policy.spec.get("env_config")
    if not isinstance(env_config, dict):
        raise policy_file.PolicyFileError(f"{path}: the spec has no env_config")
    from retd3_jax.envs.laikago import default_config

    config = default_config()
    try:
        _merge(config, env_config)
    except (KeyError, TypeError) as e:
        raise policy_file.PolicyFileError(f"{path}: the spec's env_config does not fit LaikagoWalk ({e})") from e
    policy_file.check_spec(policy.spec, policy_file.task_spec(config))
    return policy, config.to_dict()


def _merge(config, overrides: dict[str, Any]) -> None:
    from ml_collections import config_dict

    for key, value in overrides.items():
        if key not in config:
            raise KeyError(f"unknown key '{key}'")
        if isinstance(config[key], config_dict.ConfigDict):
            _merge(config[key], value)
        else:
            config[key] = tuple(value) if isinstance(value, list) else value


# --- MJX side -------------------------------------------------------------------------------------
class MjxReplay:
    """LaikagoWalk with jitted reset/step, driven one control step at a time from the host."""

    def __init__(self, env_config: dict[str, Any]):
        import jax

        from retd3_jax import envs

        self._jax = jax
        self.env = envs.make("LaikagoWalk", **env_config)
        self.dt = float(self.env.dt)
        self._reset = jax.jit(self.env.reset)
        self._step = jax.jit(self.env.step)
        self._state = None

    def compile(self) -> float:
        start = time.perf_counter()
        state = self._reset(self._jax.random.PRNGKey(0))
        self._jax.block_until_ready(self._step(state, self._jax.numpy.zeros(robot.ACTION_SIZE)))
        return time.perf_counter() - start

    def reset(self, seed: int) -> np.ndarray:
        self._state = self._reset(self._jax.random.PRNGKey(seed))
        return np.asarray(self._state.obs)

    def initial_joint_angles(self) -> np.ndarray:
        """URDF joint angles of the state `reset` drew (for starting PyBullet from the same pose)."""
        return np.asarray(self._state.pipeline_state.qpos[7:], dtype=np.float64)

    def step(self, action: np.ndarray):
        self._state = self._step(self._state, self._jax.numpy.asarray(action, dtype=np.float32))
        # Only what the host loop needs crosses to the host, not the whole physics state.
        obs, reward, done, metrics = self._jax.device_get(
            (self._state.obs, self._state.reward, self._state.done, self._state.metrics)
        )
        return np.asarray(obs), float(reward), bool(done > 0.5), {k: float(metrics[k]) for k in METRIC_NAMES}


# --- running --------------------------------------------------------------------------------------
def _fmt_line(sim: str, s: dict[str, Any], wall: float) -> str:
    fate = f"survived {s['steps']} steps" if s["survived"] else f"FELL at step {s['fell_at_step']} ({s['fell_at_time']:.2f} s)"
    return (
        f"  {sim:8s} {fate:28s} return {s['return']:8.2f}  dist {s['forward_distance']:6.3f} m  "
        f"speed {s['forward_speed']:6.3f} m/s  COM {s['com_mean']:.4f} m (band {s['com_band']:.4f})  "
        f"max|y| {s['y_max_abs']:.3f} m  energy {s['energy_per_step']:.3f} J/step  [{wall:.1f} s]"
    )


class FrameWriter:
    """Saves a few offscreen PyBullet frames per episode; switches itself off on the first failure."""

    def __init__(self, out_dir: Path, steps: int):
        self.dir = out_dir
        self.at = set(np.linspace(0, steps - 1, FRAMES_PER_EPISODE).round().astype(int).tolist())
        self.enabled = True
        self.written: list[str] = []

    def __call__(self, sim: LaikagoBullet, episode: int, step: int) -> None:
        if not self.enabled or step not in self.at:
            return
        try:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt

            rgb = sim.render()
            if rgb.size == 0 or not rgb.any():
                raise RuntimeError("the renderer returned an empty image")
            self.dir.mkdir(parents=True, exist_ok=True)
            path = self.dir / f"pybullet_ep{episode:02d}_step{step:04d}.png"
            plt.imsave(path, rgb)
            self.written.append(str(path))
        except Exception as e:  # rendering is optional: never lose the replay over it
            self.enabled = False
            print(f"frames: rendering failed ({type(e).__name__}: {e}); continuing without frames", flush=True)


def compiled_replay(env_config: dict[str, Any], log=print) -> MjxReplay:
    mjx = MjxReplay(env_config)
    log("compiling the MJX env (about 30 s on CPU) ...")
    log(f"  compiled in {mjx.compile():.1f} s")
    return mjx


def validate(
    policy: policy_file.NumpyPolicy,
    env_config: dict[str, Any],
    episodes: int = 1,
    steps: int = robot.EPISODE_STEPS,
    seed: int = 0,
    mjx: MjxReplay | None = None,
    mjx_config: dict[str, Any] | None = None,
    run_mjx: bool = True,
    gui: bool = False,
    frames: FrameWriter | None = None,
    log=print,
) -> dict[str, Any]:
    """Run `episodes` paired episodes; returns the report (per-episode summaries and traces).

    `mjx_config`: the env config MJX runs (default `env_config`), for a replay under another physics model."""
    if run_mjx and mjx is None:
        mjx = compiled_replay(mjx_config or env_config, log)
    bullet = LaikagoBullet(env_config, gui=gui)
    dt = bullet.dt
    standard = walking.WALKING_STANDARD.for_length(env_config.get("episode_length", robot.EPISODE_STEPS))
    report: dict[str, Any] = {"episodes": []}
    try:
        for k in range(episodes):
            ep_seed = seed + k
            record: dict[str, Any] = {"episode": k, "seed": ep_seed}
            if run_mjx:
                mjx.reset(ep_seed)
                joints = mjx.initial_joint_angles()
            else:
                joints = bullet.initial_joint_angles(np.random.default_rng(ep_seed))
            record["initial_joint_angles_urdf"] = joints.tolist()

            def on_step(i, _metrics, k=k):
                if frames is not None:
                    frames(bullet, k, i)
                if gui:
                    time.sleep(dt)

            log(f"episode {k + 1}/{episodes} (seed {ep_seed})")
            trace, wall = run_episode(lambda: bullet.reset(joint_angles=joints), bullet.step, policy, steps, on_step)
            record["pybullet"] = _judged(summarize(trace, dt, steps), standard)
            record["traces"] = {"pybullet": _trace_subset(trace)}
            log(_fmt_line("pybullet", record["pybullet"], wall))
            if run_mjx:
                trace, wall = run_episode(lambda: mjx.reset(ep_seed), mjx.step, policy, steps)
                record["mjx"] = _judged(summarize(trace, mjx.dt, steps), standard)
                record["traces"]["mjx"] = _trace_subset(trace)
                record["gap"] = _gap(record["pybullet"], record["mjx"])
                record["gap"]["forward_speed_rel"] = _speed_gap(record["pybullet"], record["mjx"])
                record["same_verdict"] = record["pybullet"]["walks"] == record["mjx"]["walks"]
                log(_fmt_line("mjx", record["mjx"], wall))
            report["episodes"].append(record)
    finally:
        bullet.close()
    sims = [s for s in SIMS if s in report["episodes"][0]] if report["episodes"] else []
    report["mean"] = {s: _mean([e[s] for e in report["episodes"]]) for s in sims}
    if "mjx" in report["mean"]:
        report["mean"]["gap"] = _gap(report["mean"]["pybullet"], report["mean"]["mjx"])
    report["walking"] = _walking_summary(report["episodes"], sims, standard)
    report["control_dt"] = dt
    return report


def _judged(summary: dict[str, Any], standard: walking.WalkingStandard) -> dict[str, Any]:
    """The episode's summary with its verdict under `standard` added as "walks"."""
    summary["walks"] = walking.episode_walks(
        summary["steps"], summary["forward_distance"], summary["y_max_abs"], summary["com_band"], standard)
    return summary


def _speed_gap(pybullet: dict[str, Any], mjx: dict[str, Any]) -> float:
    """|v_pybullet - v_mjx| / v_mjx of one episode (NaN where MJX made no forward progress)."""
    v_mjx = float(mjx["forward_speed"])
    return abs(float(pybullet["forward_speed"]) - v_mjx) / abs(v_mjx) if v_mjx != 0 else float("nan")


def _walking_summary(episodes: list[dict[str, Any]], sims: list[str], standard: walking.WalkingStandard) -> dict[str, Any]:
    """Walking rate per simulator, and with both the fraction of episodes judged alike and the mean
    relative forward-speed gap."""
    out: dict[str, Any] = {
        "standard": dataclasses.asdict(standard),
        "rate": {s: float(walking.walking_rate([e[s]["walks"] for e in episodes])) for s in sims},
    }
    out["seed_walks"] = {s: walking.seed_walks(out["rate"][s]) for s in sims}
    if len(sims) == 2:
        out["same_verdict"] = float(np.mean([e["same_verdict"] for e in episodes]))
        gaps = np.array([e["gap"]["forward_speed_rel"] for e in episodes], dtype=np.float64)
        out["forward_speed_gap"] = float(np.nanmean(gaps)) if np.isfinite(gaps).any() else float("nan")
    return out


def _trace_subset(trace: dict[str, list[float]]) -> dict[str, list[float]]:
    return {k: [round(v, 6) for v in trace[k]] for k in ("com_height", "y_deviation", "forward_distance")}


def _gap(a: dict[str, Any], b: dict[str, Any]) -> dict[str, float]:
    """PyBullet minus MJX for every numeric figure."""
    return {
        k: float(a[k]) - float(b[k])
        for k in a
        if isinstance(a[k], (int, float)) and isinstance(b.get(k), (int, float)) and a[k] is not None and b[k] is not None
    }


def _mean(summaries: list[dict[str, Any]]) -> dict[str, float]:
    """Mean of every figure that is numeric in all episodes (booleans become fractions)."""
    out = {}
    for k in summaries[0]:
        vals = [s[k] for s in summaries]
        if all(isinstance(v, (int, float)) for v in vals):
            out[k] = float(np.mean(vals))
    return out


def format_table(report: dict[str, Any]) -> str:
    eps = report["episodes"]
    sims = [s for s in SIMS if eps and s in eps[0]]
    head = f"{'mean over ' + str(len(eps)) + ' episode(s)':26s}" + "".join(f"{s:>12s}" for s in sims)
    if len(sims) == 2:
        head += f"{'gap (PB-MJX)':>14s}{'rel':>8s}"
    lines = [head, "-" * len(head)]
    for key, label, fmt in TABLE_ROWS:
        if fmt is None:  # a count of episodes
            vals = [sum(e[s][key] for e in eps) for s in sims]
            row = f"{label:26s}" + "".join(f"{f'{v}/{len(eps)}':>12s}" for v in vals)
            if len(sims) == 2:
                row += f"{vals[0] - vals[1]:>+14d}"
            lines.append(row)
            continue
        vals = [report["mean"][s][key] for s in sims]
        row = f"{label:26s}" + "".join(f"{fmt.format(v):>12s}" for v in vals)
        if len(sims) == 2:
            gap = vals[0] - vals[1]
            rel = f"{100 * gap / abs(vals[1]):+.1f}%" if abs(vals[1]) > 1e-9 else "-"
            row += f"{fmt.format(gap) if gap < 0 else '+' + fmt.format(gap):>14s}{rel:>8s}"
        lines.append(row)
    if len(sims) == 2:
        w = report["walking"]
        lines.append(f"same walking verdict in both: {sum(e['same_verdict'] for e in eps)}/{len(eps)} episodes "
                     f"({100 * w['same_verdict']:.0f} %)")
        lines.append(f"forward-speed gap |PB - MJX| / MJX: {100 * w['forward_speed_gap']:.1f} % (mean over episodes)")
    falls = [(e["episode"], s, e[s]["fell_at_step"]) for e in eps for s in sims if not e[s]["survived"]]
    if falls:
        lines.append("falls: " + ", ".join(f"episode {k} {s} at step {t}" for k, s, t in falls))
    return "\n".join(lines)


def write_plot(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"pybullet": "tab:red", "mjx": "tab:blue"}
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    dt = report["control_dt"]
    for e in report["episodes"]:
        for sim, tr in e["traces"].items():
            t = np.arange(1, len(tr["com_height"]) + 1) * dt
            label = sim if e["episode"] == 0 else None
            alpha = 0.9 if len(report["episodes"]) == 1 else 0.55
            axes[0].plot(t, tr["com_height"], color=colors[sim], lw=1, alpha=alpha, label=label)
            axes[1].plot(t, tr["y_deviation"], color=colors[sim], lw=1, alpha=alpha, label=label)
            if not e[sim]["survived"]:
                axes[0].plot(t[-1], tr["com_height"][-1], "x", color=colors[sim], ms=8)
                axes[1].plot(t[-1], tr["y_deviation"][-1], "x", color=colors[sim], ms=8)
    axes[0].set_ylabel("COM height (m)")
    axes[1].set_ylabel("lateral y (m)")
    axes[1].set_xlabel("time (s)")
    axes[0].legend(loc="lower left")
    axes[0].set_title(f"{report.get('policy', 'policy')}: PyBullet vs MJX ({len(report['episodes'])} episode(s); x = fall)", fontsize=9)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --- CLI ------------------------------------------------------------------------------------------
def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", required=True, nargs="+",
                    help="run directory holding policy.npz, or the policy file; several (e.g. RUN/policy_seed*.npz) "
                         "are replayed one after another, compiling MJX once, and pooled")
    ap.add_argument("--episodes", type=int, default=1)
    ap.add_argument("--steps", type=int, default=robot.EPISODE_STEPS, help="control steps per episode (50 Hz)")
    ap.add_argument("--seed", type=int, default=0, help="episode k uses seed + k")
    ap.add_argument("--json", type=Path, help="write every per-episode figure of both simulators here")
    ap.add_argument("--plot", type=Path, help="PNG of COM height and y over time in both simulators")
    ap.add_argument("--gui", action="store_true", help="PyBullet GUI in real time (needs a display)")
    ap.add_argument("--frames", type=Path, help="save a few offscreen PyBullet frames per episode here (PNG)")
    ap.add_argument("--no-mjx", action="store_true", help="PyBullet only (no gap; skips the MJX compile)")
    ap.add_argument("--no-traces", action="store_true", help="leave the per-step traces out of --json")
    ap.add_argument("--mjx-model", metavar="JSON", default=None,
                    help="replay in MJX under another physics model than the policy trained in: a JSON object of "
                         f"the env config groups {' and '.join(MJX_MODEL_KEYS)}, e.g. "
                         "'{\"solver\": {\"iterations\": 4}, \"contact\": {\"solref\": [0.01, 1]}}' "
                         "(PyBullet is unchanged)")
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.steps < 1:
        ap.error("--episodes and --steps must be at least 1")
    if len(args.policy) > 1 and (args.plot or args.frames or args.gui):
        ap.error("--plot, --frames and --gui take one --policy")
    if args.mjx_model is not None:
        try:
            args.mjx_model = json.loads(args.mjx_model)
        except json.JSONDecodeError as e:
            ap.error(f"--mjx-model is not JSON ({e})")
        if not isinstance(args.mjx_model, dict) or not set(args.mjx_model) <= set(MJX_MODEL_KEYS):
            ap.error(f"--mjx-model takes a JSON object of {' and '.join(MJX_MODEL_KEYS)} only, "
                     f"got {sorted(args.mjx_model) if isinstance(args.mjx_model, dict) else args.mjx_model!r}")
        if args.no_mjx:
            ap.error("--mjx-model needs the MJX replay: drop --no-mjx")
    return args


def main(argv: list[str] | None = None, mjx: MjxReplay | None = None) -> int:
    args = parse_args(argv)
    loaded = []
    for given in args.policy:
        try:
            loaded.append((policy_file.resolve(given), *load_policy(given)))
        except policy_file.PolicyFileError as e:
            print(f"validate_pybullet: refused: {e}", file=sys.stderr)
            return 2
    if args.gui and sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        print("validate_pybullet: --gui needs a display (DISPLAY is not set); use --frames DIR to render offscreen", file=sys.stderr)
        return 2
    command = " ".join(["python", "validate_pybullet.py", *(sys.argv[1:] if argv is None else argv)])

    def log(line: str) -> None:
        print(line, flush=True)

    replays: dict[str, MjxReplay] = {}  # one compile per distinct MJX config, shared by the policies
    reports = []
    for k, (path, policy, env_config) in enumerate(loaded):
        print(f"policy {path}: {len(policy.layers)} layers, spec matches this task"
              + (f" ({k + 1} of {len(loaded)})" if len(loaded) > 1 else ""))
        mjx_config = None
        if args.mjx_model:
            from retd3_jax.envs import laikago

            try:
                mjx_config = laikago.resolved_config(env_config, **args.mjx_model)
            except (KeyError, TypeError, ValueError) as e:
                print(f"validate_pybullet: refused: --mjx-model: {e}", file=sys.stderr)
                return 2
            print(f"MJX replays under solver {mjx_config['solver']}, contact {mjx_config['contact']}")
        replay = mjx
        if mjx is None and not args.no_mjx:
            config_key = json.dumps(mjx_config or env_config, sort_keys=True, default=list)
            if config_key not in replays:
                replays[config_key] = compiled_replay(mjx_config or env_config, log)
            replay = replays[config_key]
        frames = FrameWriter(args.frames, args.steps) if args.frames else None
        try:
            report = validate(
                policy, env_config, episodes=args.episodes, steps=args.steps, seed=args.seed, mjx=replay,
                run_mjx=not args.no_mjx, gui=args.gui, frames=frames, log=log,
            )
        except Exception as e:  # a simulator failing is reported, not dumped
            print(f"validate_pybullet: a simulator failed: {type(e).__name__}: {e}", file=sys.stderr)
            return 1
        report["policy"] = str(path)
        report["command"] = command
        report["env_config"] = env_config
        if mjx_config is not None:
            report["mjx_model"] = {key: mjx_config[key] for key in MJX_MODEL_KEYS}
        if args.no_traces:
            for episode in report["episodes"]:
                episode.pop("traces", None)
        print()
        print(format_table(report))
        if frames is not None:
            print(f"frames: {len(frames.written)} written to {args.frames}" if frames.written else "frames: none written")
            report["frames"] = frames.written
        reports.append(report)
    if len(reports) == 1:
        out = reports[0]
    else:
        out = {"command": command, "policies": reports, "all_policies": _pooled(reports)}
        print()
        print(format_pooled(out["all_policies"]))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(_finite(out), indent=1))
        print(f"json: {args.json}")
    if args.plot:
        try:
            write_plot(reports[0], args.plot)
            print(f"plot: {args.plot}")
        except Exception as e:
            print(f"plot: failed ({type(e).__name__}: {e})", file=sys.stderr)
            return 1
    return 0


def _pooled(reports: list[dict[str, Any]]) -> dict[str, Any]:
    """The walking summary over every episode of every policy, and how many policies walk (>= 90 %)."""
    episodes = [e for r in reports for e in r["episodes"]]
    sims = [s for s in SIMS if s in episodes[0]]
    standard = walking.WalkingStandard(**reports[0]["walking"]["standard"])
    pooled = _walking_summary(episodes, sims, standard)
    pooled.pop("seed_walks")
    pooled["policies"] = len(reports)
    pooled["episodes"] = len(episodes)
    pooled["policies_walking"] = {s: int(sum(r["walking"]["seed_walks"][s] for r in reports)) for s in sims}
    pooled["forward_speed"] = {s: float(np.mean([e[s]["forward_speed"] for e in episodes])) for s in sims}
    return pooled


def format_pooled(pooled: dict[str, Any]) -> str:
    sims = list(pooled["rate"])
    lines = [f"all {pooled['policies']} policies, {pooled['episodes']} episodes:"]
    for s in sims:
        lines.append(f"  {s:8s} walking rate {100 * pooled['rate'][s]:5.1f} %, policies walking (>= 90 %) "
                     f"{pooled['policies_walking'][s]}/{pooled['policies']}, forward speed {pooled['forward_speed'][s]:.3f} m/s")
    if "same_verdict" in pooled:
        lines.append(f"  same verdict in {100 * pooled['same_verdict']:.1f} % of episodes; forward-speed gap "
                     f"{100 * pooled['forward_speed_gap']:.1f} % (mean over episodes)")
    return "\n".join(lines)


def _finite(x: Any) -> Any:
    """JSON has no NaN: write null instead."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


if __name__ == "__main__":
    sys.exit(main())
