"""Figures and tables of an experiment, drawn from its run directories alone.

A run directory (`retd3_jax.rundir`) holds config.json, metrics.csv, final_eval.npz, summary.json,
policy files and, if trained with snapshots, snapshots/. Everything here reads only those files,
so results trained elsewhere (a GPU machine) are re-drawn by copying the directories back and
running `python -m retd3_jax.experiments plot --runs DIR...`. docs/experiments.md lists the
outputs; each PNG's plotted numbers are also written to figure_data.json.

Mode "compare" labels runs by algorithm (the paper's Figures 7-9 and its comparison table), mode
"ablate-n" by the RE-TD3 ensemble size N (Figure 5 and the N table).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from retd3_jax import robot
from retd3_jax.envs import walking

CONVERGE_TOLERANCE = 0.10  # steps to converge: within 10% of the final evaluation return from then on

DISPLAY = {"retd3": "RE-TD3", "td3": "TD3", "sac": "SAC", "ppo": "PPO", "ddpg": "DDPG",
           "retd3_pair": "RE-TD3 pair target only", "retd3_mean": "RE-TD3 mean actor only"}

# The paper's reported results (read off its figures and text, so "about"): final reward after
# training, centre-of-mass height band (max - min over an episode), lateral y deviation.
PAPER = {
    "retd3": {"reward": 3300, "reward_note": "about 3300, converged by about 400k steps", "com_band_m": 0.02,
              "y_deviation_m": 0.2},
    "td3": {"reward": 2500, "reward_note": "about 2500", "com_band_m": 0.03, "y_deviation_m": 0.5},
    "sac": {"reward": 2500, "reward_note": "about 2500", "com_band_m": 0.02,
            "com_note": "about 2 cm higher than the others", "y_deviation_m": 2.0},
    "ppo": {"reward": 2800, "reward_note": "about 2800", "com_band_m": 0.08, "y_deviation_m": 0.3},
    "ddpg": {"reward": None, "reward_note": "does not converge", "com_band_m": None, "y_deviation_m": 0.5},
}
PAPER_BEST_N = 4  # the paper's ablation over the ensemble size


# ------------------------------------------------------------------------------------------------
# Reading run directories
# ------------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Run:
    path: Path
    config: dict[str, Any]
    summary: dict[str, Any]
    rows: list[dict[str, float]]  # metrics.csv, numbers (NaN where blank)
    final_eval: dict[str, np.ndarray]
    label: str = ""

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def algo(self) -> str:
        return self.config["algo"]

    @property
    def n_critics(self) -> int:
        return int(self.config["n_critics"])

    @property
    def seeds(self) -> list[int]:
        return [int(s) for s in self.config["seeds"]]

    @property
    def dt(self) -> float:
        """Control step (s) of the run's env."""
        env = self.config.get("env", {})
        return float(env.get("sim_dt", robot.SIM_DT)) * int(env.get("n_substeps", robot.SUBSTEPS))


def _number(text: Any) -> float:
    if text is None or text == "":
        return math.nan
    try:
        return float(text)
    except ValueError:
        return math.nan


def read_metrics(path: Path) -> list[dict[str, float]]:
    with path.open() as f:
        return [{k: _number(v) for k, v in row.items()} for row in csv.DictReader(f)]


def is_run_dir(path: Path) -> bool:
    return (path / "config.json").is_file()


def discover(paths: Iterable[str | Path]) -> list[Path]:
    """Run directories named by `paths`: each a run directory or a folder of them (sorted by name)."""
    found: list[Path] = []
    for p in map(Path, paths):
        if is_run_dir(p):
            found.append(p)
        elif p.is_dir():
            found += sorted(c for c in p.iterdir() if c.is_dir() and is_run_dir(c))
        else:
            raise FileNotFoundError(f"{p}: not a run directory or a folder of run directories")
    return list(dict.fromkeys(found))


def load_run(path: str | Path, with_final_eval: bool = True) -> Run:
    """A finished run (one with summary.json); FileNotFoundError naming what is missing.
    `with_final_eval=False` does without final_eval.npz: the statistics tables need only the others."""
    path = Path(path)
    needed = ("config.json", "summary.json", "metrics.csv") + (("final_eval.npz",) if with_final_eval else ())
    missing = [f for f in needed if not (path / f).is_file()]
    if missing:
        raise FileNotFoundError(f"{path}: not a finished run (missing {', '.join(missing)})")
    final_eval = {}
    if with_final_eval:
        with np.load(path / "final_eval.npz") as f:
            final_eval = {k: f[k] for k in f.files}
    return Run(path, json.loads((path / "config.json").read_text()), json.loads((path / "summary.json").read_text()),
               read_metrics(path / "metrics.csv"), final_eval)


def detect_mode(runs: Sequence[Run]) -> str:
    """ablate-n when every run is the same algorithm with distinct N, else compare."""
    if len(runs) > 1 and len({r.algo for r in runs}) == 1 and len({r.n_critics for r in runs}) == len(runs):
        return "ablate-n"
    return "compare"


def assign_labels(runs: Sequence[Run], mode: str) -> None:
    if mode == "ablate-n":
        for r in runs:
            r.label = f"N={r.n_critics}"
        return
    algos = [r.algo for r in runs]
    for r in runs:
        r.label = DISPLAY.get(r.algo, r.algo.upper())
        if algos.count(r.algo) > 1:
            r.label += f" (N={r.n_critics})"
    labels = [r.label for r in runs]
    for r in runs:
        if labels.count(r.label) > 1:
            r.label += f" [{r.name}]"


# ------------------------------------------------------------------------------------------------
# Numbers
# ------------------------------------------------------------------------------------------------


def eval_curve(run: Run, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(env_steps, eval_return) of one seed's evaluations, in order."""
    pts = sorted((r["env_steps"], r["eval_return"]) for r in run.rows
                 if r["seed"] == seed and np.isfinite(r.get("eval_return", math.nan)))
    return np.array([p[0] for p in pts]), np.array([p[1] for p in pts])


def mean_std_curve(run: Run, key: str, x: str = "env_steps") -> dict[str, list[float]]:
    """Mean and std over seeds of column `key` at each report where it is finite, against column
    `x` (its mean over the seeds of that report)."""
    groups: dict[float, list[dict[str, float]]] = {}
    for r in run.rows:
        if np.isfinite(r.get(key, math.nan)):
            groups.setdefault(r["env_steps"], []).append(r)
    steps = sorted(groups)
    return {
        "env_steps": steps,
        x: [float(np.mean([r[x] for r in groups[s]])) for s in steps],
        "mean": [float(np.mean([r[key] for r in groups[s]])) for s in steps],
        "std": [float(np.std([r[key] for r in groups[s]])) for s in steps],
        "n_seeds": [len(groups[s]) for s in steps],
    }


def steps_to_converge(steps: Sequence[float], returns: Sequence[float], tol: float = CONVERGE_TOLERANCE) -> float:
    """The env steps of the first evaluation from which every evaluation, to the last, returns at
    least F - tol |F|, F being the last evaluation's return (for F > 0: stays above 90% of it).
    NaN without evaluations."""
    returns = np.asarray(returns, float)
    if len(returns) == 0:
        return math.nan
    threshold = returns[-1] - tol * abs(returns[-1])
    below = np.nonzero(returns < threshold)[0]
    first = below[-1] + 1 if len(below) else 0
    return float(steps[first])


def _stats(values: Sequence[float]) -> dict[str, Any]:
    v = np.asarray(values, float)
    return {"mean": float(np.mean(v)), "std": float(np.std(v)), "per_seed": [float(x) for x in v]}


def run_row(run: Run) -> dict[str, Any]:
    """One table row: mean and std over seeds of the final evaluation (summary.json's per-seed
    values) and of steps to converge (metrics.csv's evaluations)."""
    per_seed = run.summary["per_seed"]
    conv, conv_before_end = [], 0
    for seed in run.seeds:
        steps, returns = eval_curve(run, seed)
        c = steps_to_converge(steps, returns)
        conv.append(c)
        conv_before_end += int(len(steps) > 1 and c < steps[-1])
    row = {
        "run": run.name, "label": run.label, "algo": run.algo, "n_critics": run.n_critics, "seeds": run.seeds,
        "env_steps": int(run.summary["env_steps"]), "wall_clock_s": float(run.summary["wall_clock_s"]),
        "final_return": _stats([p["eval_return"] for p in per_seed]),
        "steps_to_converge": dict(_stats(conv), converged_before_end=conv_before_end),
        "com_band_m": _stats([p["eval_com_band"] for p in per_seed]),
        "com_mean_m": _stats([p["eval_com_mean"] for p in per_seed]),
        "y_deviation_m": _stats([p["eval_y_deviation"] for p in per_seed]),
        "forward_distance_m": _stats([p["eval_forward_distance"] for p in per_seed]),
        "eval_length": _stats([p["eval_length"] for p in per_seed]),
        "paper": PAPER.get(run.algo, {}),
    }
    return row


def table_rows(runs: Sequence[Run], mode: str) -> list[dict[str, Any]]:
    rows = [run_row(r) for r in runs]
    if mode == "ablate-n":
        for row in rows:
            row["paper"] = {"best_n": PAPER_BEST_N, "is_paper_best": row["n_critics"] == PAPER_BEST_N}
    return rows


def _pm(s: dict[str, Any], fmt: str, scale: float = 1.0) -> str:
    if not np.isfinite(s["mean"]):
        return "n/a"
    return f"{format(s['mean'] * scale, fmt)} ± {format(s['std'] * scale, fmt)}"


def _paper(value: Any, fmt: str, scale: float = 1.0) -> str:
    return "–" if value is None else format(value * scale, fmt)


def table_markdown(rows: Sequence[dict[str, Any]], mode: str) -> str:
    def conv(r):
        c = r["steps_to_converge"]
        return f"{_pm(c, ',.0f')} ({c['converged_before_end']}/{len(r['seeds'])})"

    if mode == "ablate-n":
        best = max(rows, key=lambda r: r["final_return"]["mean"])
        lines = [
            "| N | seeds | env steps | final reward | steps to converge (seeds before the end) | COM band (cm) "
            "| y deviation (m) | paper |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for r in rows:
            lines.append(
                f"| {r['n_critics']} | {len(r['seeds'])} | {r['env_steps']:,} | {_pm(r['final_return'], '.1f')} "
                f"| {conv(r)} | {_pm(r['com_band_m'], '.2f', 100)} | {_pm(r['y_deviation_m'], '.3f')} "
                f"| {'best' if r['paper']['is_paper_best'] else ''} |")
        lines += ["", f"Best N here (highest mean final reward): {best['n_critics']}; the paper's: {PAPER_BEST_N}."]
    else:
        lines = [
            "| algorithm | seeds | env steps | final reward | paper | steps to converge (seeds before the end) "
            "| COM band (cm) | paper (cm) | COM mean height (m) | y deviation (m) | paper (m) | forward distance (m) |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for r in rows:
            p = r["paper"]
            com_paper = _paper(p.get("com_band_m"), ".0f", 100) + (f" ({p['com_note']})" if p.get("com_note") else "")
            lines.append(
                f"| {r['label']} | {len(r['seeds'])} | {r['env_steps']:,} | {_pm(r['final_return'], '.1f')} "
                f"| {p.get('reward_note', '–')} | {conv(r)} | {_pm(r['com_band_m'], '.2f', 100)} | {com_paper} "
                f"| {_pm(r['com_mean_m'], '.3f')} | {_pm(r['y_deviation_m'], '.3f')} "
                f"| {_paper(p.get('y_deviation_m'), '.1f')} | {_pm(r['forward_distance_m'], '.2f')} |")
    lines += [
        "",
        "Mean ± std over seeds (population std). Final reward, COM band (max - min of the centre-of-mass "
        "height over an episode), y deviation (max |y|) and forward distance: the final evaluation "
        "(summary.json). Steps to converge: env steps of the first evaluation from which every later "
        f"evaluation returns at least F - {CONVERGE_TOLERANCE:g}|F|, F the seed's last evaluation return; "
        "in brackets, how many seeds got there before their last evaluation (docs/experiments.md).",
    ]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------------
# Figures
# ------------------------------------------------------------------------------------------------


def pyplot():
    """matplotlib.pyplot on the Agg backend (files only, no display), imported on first use: the
    import costs about half a second, which `runner.run` spends while XLA compiles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _band(ax, x, m, s, label, marker=None):
    x, m, s = (np.asarray(v, float) for v in (x, m, s))
    (line,) = ax.plot(x, m, marker=marker, ms=3, label=label)
    ax.fill_between(x, m - s, m + s, color=line.get_color(), alpha=0.2, lw=0)


def reward_figures(runs: Sequence[Run], out: Path, data: dict[str, Any]) -> list[Path]:
    plt = pyplot()
    data["reward_vs_steps"] = {r.label: mean_std_curve(r, "eval_return") for r in runs}
    data["train_return_vs_steps"] = {r.label: mean_std_curve(r, "episode_return") for r in runs}
    data["reward_vs_time"] = {r.label: mean_std_curve(r, "eval_return", x="wall_time") for r in runs}

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), dpi=100)
    for label, c in data["reward_vs_steps"].items():
        _band(axes[0], c["env_steps"], c["mean"], c["std"], label, marker="o")
    for label, c in data["train_return_vs_steps"].items():
        _band(axes[1], c["env_steps"], c["mean"], c["std"], label)
    axes[0].set_title("evaluation return (deterministic policy)")
    axes[1].set_title("training episode return")
    for ax in axes:
        ax.set_xlabel("env steps (per seed)")
        ax.set_ylabel("return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("mean ± std over seeds")
    fig.tight_layout()
    p1 = out / "reward_vs_steps.png"
    fig.savefig(p1)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=100)
    for label, c in data["reward_vs_time"].items():
        _band(ax, np.asarray(c["wall_time"]) / 60.0, c["mean"], c["std"], label, marker="o")
    ax.set_xlabel("wall-clock time since launch (min; includes compilation)")
    ax.set_ylabel("evaluation return")
    ax.set_title("evaluation return against wall-clock time (mean ± std over seeds)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    p2 = out / "reward_vs_time.png"
    fig.savefig(p2)
    plt.close(fig)
    return [p1, p2]


def episode_trace(run: Run, metric: str, seed_index: int = 0, episode: int = 0) -> dict[str, Any]:
    """One final-evaluation episode's per-step `metric` while the robot was alive."""
    fe = run.final_eval
    alive = fe["alive"][seed_index, episode] > 0
    values = fe[f"metric_{metric}"][seed_index, episode][alive]
    steps = np.nonzero(alive)[0]
    return {"seed": int(fe["seeds"][seed_index]), "episode": episode, "time_s": ((steps + 1) * run.dt).tolist(),
            "value": values.astype(float).tolist()}


def trace_figures(runs: Sequence[Run], out: Path, data: dict[str, Any]) -> list[Path]:
    plt = pyplot()
    paths = []
    for metric, fname, ylabel, title in (
        ("com_height", "com_height.png", "centre-of-mass height (m)", "centre-of-mass height over an evaluation episode"),
        ("y_deviation", "y_deviation.png", "lateral deviation y (m)", "lateral y deviation over an evaluation episode"),
    ):
        data[metric] = {r.label: episode_trace(r, metric) for r in runs}
        fig, ax = plt.subplots(figsize=(7, 4.2), dpi=100)
        for label, t in data[metric].items():
            ax.plot(t["time_s"], t["value"], label=label)
        ax.set_xlabel("time (s)")
        ax.set_ylabel(ylabel)
        ax.set_title(title + " (final policy, first seed, episode 0)", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / fname)
        plt.close(fig)
        paths.append(out / fname)
    return paths


def bar_figures(rows: Sequence[dict[str, Any]], out: Path, data: dict[str, Any], mode: str) -> list[Path]:
    """COM band (and for the ablation the final reward) per run: mean ± std over seeds, paper beside."""
    plt = pyplot()
    labels = [r["label"] for r in rows]
    paths = []
    data["com_band"] = {r["label"]: {k: r["com_band_m"][k] for k in ("mean", "std", "per_seed")} for r in rows}
    fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(rows) + 2), 4), dpi=100)
    x = np.arange(len(rows))
    ax.bar(x, [100 * r["com_band_m"]["mean"] for r in rows], yerr=[100 * r["com_band_m"]["std"] for r in rows],
           capsize=4, label="ours", color="tab:blue", alpha=0.8)
    if mode == "compare":
        paper = [r["paper"].get("com_band_m") for r in rows]
        px = [i for i, v in enumerate(paper) if v is not None]
        if px:
            ax.scatter(px, [100 * paper[i] for i in px], marker="D", color="tab:red", zorder=3, label="paper")
    ax.set_xticks(x, labels)
    ax.set_ylabel("COM height band, max - min (cm)")
    ax.set_title("centre-of-mass height band over an evaluation episode", fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "com_band.png")
    plt.close(fig)
    paths.append(out / "com_band.png")

    if mode == "ablate-n":
        ns = [r["n_critics"] for r in rows]
        data["final_return_vs_n"] = {"n": ns, "mean": [r["final_return"]["mean"] for r in rows],
                                     "std": [r["final_return"]["std"] for r in rows]}
        fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
        d = data["final_return_vs_n"]
        ax.errorbar(ns, d["mean"], yerr=d["std"], marker="o", capsize=4, label="ours")
        ax.axvline(PAPER_BEST_N, color="tab:red", ls="--", lw=1, label=f"paper's best N = {PAPER_BEST_N}")
        ax.set_xlabel("ensemble size N")
        ax.set_ylabel("final evaluation return")
        ax.set_xticks(ns)
        ax.set_title("RE-TD3: final return against N (mean ± std over seeds)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "final_return_vs_n.png")
        plt.close(fig)
        paths.append(out / "final_return_vs_n.png")
    return paths


# ------------------------------------------------------------------------------------------------
# Statistics over seeds: IQM, bootstrap intervals, P(improvement), profiles (retd3_jax.stats)
# ------------------------------------------------------------------------------------------------

WALKING_RATE = "eval_walking_rate"  # per seed and evaluation: the fraction of its episodes that walk
PROFILE_TAUS = 51  # thresholds per performance profile


@dataclasses.dataclass(frozen=True)
class SeedMetric:
    """A per-seed score of the statistics tables."""

    key: str
    title: str
    higher_is_better: bool
    fmt: str


SEED_METRICS = (
    SeedMetric("final_return", "final evaluation return", True, ".0f"),
    SeedMetric("walking_rate", "walking rate", True, ".2f"),
    SeedMetric("steps_to_walk", "env steps to walk", False, ",.0f"),
    # The gait of the final evaluation (the paper's Figures 8 and 9): mean over the seed's episodes.
    SeedMetric("forward_distance", "forward distance (m)", True, ".2f"),
    SeedMetric("com_band", "COM band (cm)", False, ".1f"),
    SeedMetric("y_deviation", "max |y| (m)", False, ".2f"),
)
# The summary's keys of the gait scores, and their factor into the table's units.
GAIT_KEYS = {"forward_distance": ("eval_forward_distance", 1.0), "com_band": ("eval_com_band", 100.0),
             "y_deviation": ("eval_y_deviation", 1.0)}


def seed_scores(run: Run) -> dict[str, np.ndarray]:
    """Per-seed scores of a finished run, in the order of `run.seeds`: final_return (the final
    evaluation, summary.json), walking_rate (the final evaluation's eval_walking_rate) and
    steps_to_walk (env steps of the seed's first evaluation with eval_walking_rate >=
    walking.WALKING_RATE_TO_WALK; stats.NEVER if none had), only for runs that record
    eval_walking_rate; forward_distance (m), com_band (cm) and y_deviation (m, the episodes'
    max |y|), the final evaluation's means, where summary.json has them."""
    from retd3_jax import stats

    per_seed = run.summary["per_seed"]
    out = {"final_return": np.array([p["eval_return"] for p in per_seed], float)}
    for key, (summary_key, factor) in GAIT_KEYS.items():
        if all(summary_key in p for p in per_seed):
            out[key] = factor * np.array([p[summary_key] for p in per_seed], float)
    evals = [r for r in run.rows if np.isfinite(r.get(WALKING_RATE, math.nan))]
    final_steps = float(run.summary["env_steps"])
    rates, steps_to_walk = [], []
    for seed, p in zip(run.seeds, per_seed):
        mine = {r["env_steps"]: r[WALKING_RATE] for r in evals if r["seed"] == seed}
        if WALKING_RATE in p:  # the final evaluation, whether or not metrics.csv logged it
            mine[final_steps] = float(p[WALKING_RATE])
        if not mine:
            return out
        rates.append(mine.get(final_steps, math.nan))
        steps_to_walk.append(stats.first_reaching(list(mine), list(mine.values()), walking.WALKING_RATE_TO_WALK))
    if not np.isnan(rates).any():
        out["walking_rate"] = np.array(rates)
    out["steps_to_walk"] = np.array(steps_to_walk)
    return out


def default_reference(runs: Sequence[Run]) -> str:
    """The learner the others are compared with: RE-TD3 at the paper's N = 4 if there, else the
    first RE-TD3 run, else the first run."""
    retd3 = [r for r in runs if r.algo == "retd3"]
    return ([r for r in retd3 if r.n_critics == PAPER_BEST_N] or retd3 or list(runs))[0].label


def stats_report(runs: Sequence[Run], bootstrap=None, reference: str | None = None,
                 all_pairs: bool = False) -> dict[str, Any]:
    """Each learner's IQM with its bootstrap interval for every SEED_METRICS score it has, and
    verdicts of P(learner > reference) (with `all_pairs`, of every pair of learners too)."""
    from retd3_jax import stats

    bootstrap = bootstrap or stats.Bootstrap()
    labels = [r.label for r in runs]
    reference = reference or default_reference(runs)
    if reference not in labels:
        raise ValueError(f"--reference {reference!r}: not one of the runs' labels {labels}")
    scores = {r.label: seed_scores(r) for r in runs}
    learners = {}
    for r in runs:
        budget = int(r.summary["env_steps"])
        entry = {"run": r.name, "seeds": r.seeds, "env_steps": budget, "per_seed": {}, "iqm": {}}
        for m in SEED_METRICS:
            if m.key in scores[r.label]:
                x = scores[r.label][m.key]
                entry["per_seed"][m.key] = x.tolist()
                entry["iqm"][m.key] = stats.iqm_interval(x, bootstrap, f"{r.label}: {m.key}",
                                                         censor_at=budget if m.key == "steps_to_walk" else None)
        if "steps_to_walk" in scores[r.label]:
            entry["walked"] = int(np.isfinite(scores[r.label]["steps_to_walk"]).sum())
        learners[r.label] = entry
    improvement: dict[str, dict[str, Any]] = {}
    pairs: dict[str, list[Any]] = {}
    for m in SEED_METRICS:
        have = {label: s[m.key] for label, s in scores.items() if m.key in s}
        if reference in have:
            improvement[m.key] = {label: stats.verdict(label, x, reference, have[reference], bootstrap, m.higher_is_better)
                                  for label, x in have.items() if label != reference}
        if all_pairs:
            names = list(have)
            pairs[m.key] = [stats.verdict(a, have[a], b, have[b], bootstrap, m.higher_is_better)
                            for i, a in enumerate(names) for b in names[i + 1:]]
    return {"bootstrap": bootstrap.as_dict(), "reference": reference, "walking_rate_to_walk": walking.WALKING_RATE_TO_WALK,
            "metrics": [dataclasses.asdict(m) for m in SEED_METRICS], "learners": learners,
            "improvement": improvement, "pairs": pairs}


def _verdict_json(v) -> dict[str, Any]:
    return {"a": v.a, "b": v.b, "p": v.estimate.as_dict(), "better": v.better, "text": v.text}


def stats_json(report: dict[str, Any]) -> dict[str, Any]:
    """`stats_report` as plain JSON: estimates as {point, low, high[, censored]}, NEVER as null."""
    learners = {label: dict(e, iqm={k: est.as_dict() for k, est in e["iqm"].items()})
                for label, e in report["learners"].items()}
    return json_safe(dict(
        report, learners=learners,
        improvement={k: {label: _verdict_json(v) for label, v in per.items()} for k, per in report["improvement"].items()},
        pairs={k: [_verdict_json(v) for v in per] for k, per in report["pairs"].items()}))


def _iqm_cell(entry: dict[str, Any], m: SeedMetric) -> str:
    est = entry["iqm"].get(m.key)
    if est is None:
        return "n/a"
    # Censored seeds are the largest values: the IQM trims floor(n / 4) of them from the top.
    bound = "≥ " if est.censored > len(entry["seeds"]) // 4 else ""
    text = bound + est.text(m.fmt)
    return text + (f" ({entry['walked']}/{len(entry['seeds'])})" if m.key == "steps_to_walk" else "")


def _improvement_cell(report: dict[str, Any], m: SeedMetric, label: str) -> str:
    v = report["improvement"].get(m.key, {}).get(label)
    if v is None:
        return "n/a"
    return f"{v.estimate.text('.2f')} {'**' + v.better + '**' if v.better else 'not separated'}"


def _cell_title(m: SeedMetric) -> str:
    return m.title.replace("|", "\\|")  # a table cell's own pipes


def stats_markdown(report: dict[str, Any]) -> str:
    b, ref = report["bootstrap"], report["reference"]
    level = f"{100 * b['confidence']:g} %"
    # A score no learner has gets no column.
    shown = [m for m in SEED_METRICS if any(m.key in e["iqm"] for e in report["learners"].values())]
    lines = [
        f"| learner | seeds | env steps | {' | '.join(_cell_title(m) + ' IQM [' + level + ' CI]' for m in shown)} |",
        "| --- | --- | --- |" + " --- |" * len(shown),
    ]
    for label, e in report["learners"].items():
        lines.append(f"| {label} | {len(e['seeds'])} | {e['env_steps']:,} | "
                     + " | ".join(_iqm_cell(e, m) for m in shown) + " |")
    lines += ["", f"P(learner > {ref}), the probability that a random seed of the learner does better than a "
                  f"random seed of {ref}, with its {level} interval, and which of the two the interval "
                  "separates (\"not separated\": it contains 0.5):", "",
              f"| learner | {' | '.join(_cell_title(m) for m in shown)} |", "| --- |" + " --- |" * len(shown)]
    for label in report["learners"]:
        if label != ref:
            lines.append(f"| {label} | " + " | ".join(_improvement_cell(report, m, label) for m in shown) + " |")
    verdicts = [(m, v) for m in shown for v in report["improvement"].get(m.key, {}).values()]
    # Pairs with the reference are listed already (stats.json keeps every pair).
    verdicts += [(m, v) for m in shown for v in report["pairs"].get(m.key, []) if ref not in (v.a, v.b)]
    lower = [m.title for m in shown if not m.higher_is_better]
    if verdicts:
        lines += ["", f"Verdicts (\">\" reads \"does better than\"; for {', '.join(lower)}: lower):", ""]
        lines += [f"- {m.title}: {v.text}" for m, v in verdicts]
    lines += [
        "",
        f"IQM: the mean of the middle 50 % of the seeds' scores (below 4 seeds, the mean). Intervals: "
        f"{level} stratified bootstrap percentile intervals over seeds (rliable; {b['reps']:,} replications, "
        f"bootstrap seed {b['seed']}). Final evaluation return: summary.json. Walking rate: the final "
        f"evaluation's {WALKING_RATE}, the fraction of the seed's evaluation episodes that meet the walking "
        f"standard. Env steps to walk: the first evaluation (metrics.csv) with {WALKING_RATE} >= "
        f"{walking.WALKING_RATE_TO_WALK:g}; in brackets the seeds that got there. A seed that never did counts as "
        "its run's env steps in the IQM (so an IQM marked ≥ is a lower bound) and as worse than any time "
        "in P(learner > reference). COM band (max - min centre-of-mass height over an episode) and max |y| "
        "(the episode's largest distance from the start line): the final evaluation's means over the seed's "
        "episodes (summary.json). n/a: the run records no walking rate.",
    ]
    return "\n".join(lines) + "\n"


def _shared_metrics(learners: dict[str, Any]) -> list[SeedMetric]:
    """The SEED_METRICS every learner of a `stats_report` has an IQM of."""
    return [m for m in SEED_METRICS if all(m.key in e["iqm"] for e in learners.values())]


def interval_figure(report: dict[str, Any]):
    """rliable's interval plot of `stats_report`: each learner's IQM and interval, one panel per
    score every learner has; the open matplotlib figure."""
    pyplot()  # before rliable's plot_utils imports pyplot: the Agg backend
    from rliable import plot_utils

    learners = report["learners"]
    shown = _shared_metrics(learners)
    points = {label: np.array([e["iqm"][m.key].point for m in shown]) for label, e in learners.items()}
    intervals = {label: np.array([[e["iqm"][m.key].low for m in shown], [e["iqm"][m.key].high for m in shown]])
                 for label, e in learners.items()}
    # wspace: room between panels for the tick labels at their edges (rliable's 0.11 lets a
    # panel's last label run into the next one's first).
    fig, axes = plot_utils.plot_interval_estimates(points, intervals, [m.title for m in shown],
                                                   algorithms=list(learners), xlabel="", subfigure_width=4.0,
                                                   row_height=0.5, wspace=0.3)
    # Above the panels' titles, wherever their size puts them in a figure only a few rows high.
    renderer = fig.canvas.get_renderer()
    titles_top = max(ax.title.get_window_extent(renderer).y1 for ax in np.atleast_1d(axes))
    fig.suptitle(f"IQM and {100 * report['bootstrap']['confidence']:g} % bootstrap interval over seeds",
                 y=fig.transFigure.inverted().transform((0, titles_top))[1] + 0.08 / fig.get_figheight(),
                 va="bottom", fontsize="xx-large")
    return fig


def stats_figures(report: dict[str, Any], out: Path) -> tuple[list[Path], dict[str, Any]]:
    """iqm_intervals.png (`interval_figure`) and performance_profiles.png (the fraction of seeds
    above each threshold, with bootstrap bands, of the final return and the walking rate);
    (paths, the profiles' numbers)."""
    from retd3_jax import stats

    plt = pyplot()  # before rliable's plot_utils imports pyplot: the Agg backend
    from rliable import plot_utils

    learners = report["learners"]
    shown = _shared_metrics(learners)
    fig = interval_figure(report)
    paths = [out / "iqm_intervals.png"]
    fig.savefig(paths[0], dpi=100, bbox_inches="tight")
    plt.close(fig)

    bootstrap = stats.Bootstrap(**report["bootstrap"])
    profiled = [m for m in shown if m.higher_is_better]  # a profile counts the seeds above a threshold
    fig, axes = plt.subplots(1, len(profiled), figsize=(6 * len(profiled), 4.2), dpi=100, squeeze=False)
    numbers = {}
    for ax, m in zip(axes[0], profiled):
        per_learner = {label: e["per_seed"][m.key] for label, e in learners.items()}
        values = np.concatenate([np.asarray(v, float) for v in per_learner.values()])
        lo, hi = (0.0, 1.0) if m.key == "walking_rate" else (float(values.min()), float(values.max()))
        lo, hi = lo - 0.02 * (hi - lo), hi + 0.02 * (hi - lo)  # the drop at the lowest score shows
        taus = np.linspace(lo, hi, PROFILE_TAUS)
        profiles = stats.performance_profiles(per_learner, taus, bootstrap)
        numbers[m.key] = {"tau": taus.tolist(),
                          "profiles": {label: {"fraction": p.fraction.tolist(), "low": p.low.tolist(),
                                               "high": p.high.tolist()} for label, p in profiles.items()}}
        plot_utils.plot_performance_profiles({k: p.fraction for k, p in profiles.items()}, taus,
                                             performance_profile_cis={k: (p.low, p.high) for k, p in profiles.items()},
                                             ax=ax, xlabel=f"{m.title} (τ)", ylabel="fraction of seeds above τ",
                                             legend=True, labelsize="large", ticklabelsize="medium",
                                             legendsize="medium")
    fig.suptitle("performance profiles (bands: bootstrap intervals over seeds)")
    fig.tight_layout()
    paths.append(out / "performance_profiles.png")
    fig.savefig(paths[-1])
    plt.close(fig)
    return paths, numbers


def write_stats(runs: Sequence[Run], out: Path, bootstrap=None, reference: str | None = None,
                all_pairs: bool = False) -> list[Path]:
    """stats.md and stats.json (`stats_report` of `runs`, labelled already; the JSON also holds the
    performance profiles' numbers) and the two statistics figures, into `out`."""
    report = stats_report(runs, bootstrap, reference, all_pairs)
    paths, profiles = stats_figures(report, out)
    (out / "stats.md").write_text(stats_markdown(report))
    (out / "stats.json").write_text(json.dumps(dict(stats_json(report), performance_profiles=json_safe(profiles)),
                                               indent=1) + "\n")
    return paths + [out / "stats.md", out / "stats.json"]


def make_stats(run_dirs: Sequence[str | Path], out: str | Path, mode: str = "auto", bootstrap=None,
               reference: str | None = None, all_pairs: bool = False) -> dict[str, Any]:
    """The statistics tables and figures alone (`write_stats`), from config.json, summary.json and
    metrics.csv of each run (no final_eval.npz needed); returns {"mode", "runs", "files"}."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs, mode = _labelled_runs(run_dirs, mode, with_final_eval=False)
    files = write_stats(runs, out, bootstrap, reference, all_pairs)
    return {"mode": mode, "runs": [str(r.path) for r in runs], "files": [str(f) for f in files]}


# ------------------------------------------------------------------------------------------------
# Gait snapshots (Figure 6)
# ------------------------------------------------------------------------------------------------


def snapshot_steps(run_dir: Path, seed: int) -> dict[int, Path]:
    """env steps -> snapshot policy file of `seed`."""
    from retd3_jax.evaluation import SNAPSHOT_DIR

    out = {}
    for p in (run_dir / SNAPSHOT_DIR).glob(f"policy_seed{seed}_*.npz"):
        tail = p.stem.rsplit("_", 1)[-1]
        if tail.isdigit():
            out[int(tail)] = p
    return dict(sorted(out.items()))


def choose_steps(available: Sequence[int], wanted: Sequence[int] | None, count: int = 4) -> list[int]:
    """The available snapshot steps nearest to each wanted one, or `count` spread evenly over all."""
    available = sorted(available)
    if not available:
        return []
    if wanted:
        picked = [min(available, key=lambda s: (abs(s - w), s)) for w in wanted]
    else:
        idx = np.linspace(0, len(available) - 1, min(count, len(available))).round().astype(int)
        picked = [available[i] for i in idx]
    return sorted(set(picked))


def gait_figures(runs: Sequence[Run], out: Path, data: dict[str, Any], steps: Sequence[int] | None = None,
                 count: int = 4, n_frames: int = 8, seconds: float = 1.0, video: bool = True) -> list[Path]:
    """Per run: a filmstrip PNG of the first seed's policy at each chosen snapshot step
    (gait/<run>/gait_<steps>.png) and a video of the final policy's evaluation episode 0
    (gait/<run>/rollout.mp4 or .gif). Every rollout uses the run's evaluation key, so it is the
    episode the evaluation measured."""
    from retd3_jax import render
    from retd3_jax.evaluation import episode_key

    paths: list[Path] = []
    data["gait"] = {}
    with render.OffscreenRenderer() as renderer:
        for run in runs:
            seed = run.seeds[0]
            key = episode_key(seed, int(run.config["eval_episodes"]))
            folder = out / "gait" / run.name
            entry: dict[str, Any] = {"seed": seed, "snapshots": {}}
            available = snapshot_steps(run.path, seed)
            for s in choose_steps(list(available), steps, count):
                info = render.render_filmstrip(available[s], folder / f"gait_{s:010d}.png", key, n_frames, seconds,
                                               renderer, title=f"{run.label} at {s:,} env steps (seed {seed})")
                info["policy"] = str(available[s])
                entry["snapshots"][str(s)] = info
                paths.append(Path(info["path"]))
            if video:
                policy = run.path / f"policy_seed{seed}.npz"
                if not policy.is_file():
                    policy = run.path / "policy.npz"
                info = render.render_video(policy, folder / "rollout", key, renderer=renderer)
                info["policy"] = str(policy)
                entry["video"] = info
                paths.append(Path(info["path"]))
            data["gait"][run.label] = entry
    return paths


# ------------------------------------------------------------------------------------------------
# Learning curves of any metrics.csv, finished or not
# ------------------------------------------------------------------------------------------------


def metrics_path(source: str | Path) -> Path:
    """The metrics.csv a source names: a run directory (finished or still training) or the CSV itself."""
    source = Path(source)
    path = source / "metrics.csv" if source.is_dir() else source
    if not path.is_file():
        raise FileNotFoundError(f"{source}: no metrics.csv (give a run directory or a metrics CSV file)")
    return path


# What `curves` can plot the evaluations against: the column of metrics.csv, and the axis label.
CURVE_AXES = {
    "env_steps": "env steps (per seed)",
    "updates": "gradient updates (per seed)",
    "wall_time": "wall clock of the run (s, compilation included)",
}


def evaluation_series(sources: Sequence[str | Path], x: str = "env_steps") -> dict[str, Any]:
    """Every evaluation in `sources`' metrics, grouped by env steps: mean and population std of the
    return over seeds, and how many seeds walked (`eval_walking_rate` >=
    `retd3_jax.envs.walking.WALKING_RATE_TO_WALK`). The seeds of different sources are different agents even where
    their numbers coincide (two runs of seed 0). With the columns in the files, also each evaluation's
    gradient updates so far (the sum of the seed's `updates` up to it) and the run's `wall_time`,
    means over the seeds; `x` names the one the curve is drawn against, which then must be there."""
    if x not in CURVE_AXES:
        raise ValueError(f"--x must be one of {list(CURVE_AXES)}, got {x!r}")
    required = ("env_steps", "seed", "eval_return", "eval_walking_rate") + ((x,) if x != "env_steps" else ())
    paths = [metrics_path(s) for s in sources]
    by_steps: dict[int, list[tuple]] = {}
    has = {"updates": True, "wall_time": True}
    for i, (source, path) in enumerate(zip(sources, paths)):
        rows = read_metrics(path)
        missing = [c for c in required if rows and c not in rows[0]]
        if missing:
            raise ValueError(f"{source}: not a training metrics file with per-episode walking rates "
                             f"(no {', '.join(missing)} column)")
        for column in has:
            has[column] = has[column] and bool(rows) and column in rows[0]
        updates: dict[int, float] = {}
        for r in sorted(rows, key=lambda r: r["env_steps"]):
            seed = int(r["seed"])
            updates[seed] = updates.get(seed, 0.0) + (r["updates"] if np.isfinite(r.get("updates", math.nan)) else 0.0)
            if np.isfinite(r.get("eval_return", math.nan)):
                by_steps.setdefault(int(r["env_steps"]), []).append(
                    (i, seed, r["eval_return"], r["eval_walking_rate"], updates[seed], r.get("wall_time", math.nan)))
    if not by_steps:
        raise ValueError(f"no evaluations yet in {' '.join(map(str, sources))}")
    steps = sorted(by_steps)
    per = [sorted(by_steps[s]) for s in steps]
    out = {
        "sources": [str(p) for p in paths],
        "x": x,
        "env_steps": steps,
        "mean": [float(np.mean([e[2] for e in p])) for p in per],
        "std": [float(np.std([e[2] for e in p])) for p in per],
        "n_seeds": [len(p) for p in per],
        "walking": [int(sum(walking.seed_walks(e[3]) for e in p)) for p in per],
        "per_seed": [[{"source": e[0], "seed": e[1], "eval_return": float(e[2]), "walking_rate": float(e[3]),
                       "walking": walking.seed_walks(e[3])} for e in p] for p in per],
    }
    for column, index in (("updates", 4), ("wall_time", 5)):
        if has[column]:
            out[column] = [float(np.mean([e[index] for e in p])) for p in per]
    return out


def curves_figure(series: dict[str, dict[str, Any]], out: Path) -> Path:
    """Evaluation return (mean ± std over seeds) and the share of seeds walking, against env steps,
    gradient updates or wall clock (each series' `x`)."""
    plt = pyplot()
    x = next(iter(series.values()))["x"]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), dpi=100, sharex=True,
                                      gridspec_kw={"height_ratios": [3, 1.2]})
    for label, c in series.items():
        _band(top, c[x], c["mean"], c["std"], label, marker="o")
        bottom.plot(c[x], np.asarray(c["walking"]) / np.asarray(c["n_seeds"]), marker="o", ms=3, label=label)
    top.set_ylabel("evaluation return")
    top.set_title("evaluation return, mean ± std over seeds")
    bottom.set_ylabel("share walking")
    bottom.set_title(f"share of seeds walking (walking rate >= {walking.WALKING_RATE_TO_WALK:g}: evaluation episodes meeting the walking standard)", fontsize=9)
    bottom.set_ylim(-0.05, 1.05)
    bottom.set_xlabel(CURVE_AXES[x])
    if x != "wall_time":
        bottom.xaxis.set_major_formatter(lambda v, _: f"{v / 1e6:g}M" if v >= 1e6 else f"{v / 1e3:g}k")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    top.legend(fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def curves_markdown(series: dict[str, dict[str, Any]]) -> str:
    x = next(iter(series.values()))["x"]
    heading, number = {"env_steps": ("", ""), "updates": (" updates |", "{:,.0f}"),
                       "wall_time": (" wall clock (s) |", "{:.1f}")}[x]
    lines = [f"| run | env steps |{heading} return (mean ± std) | per seed | walking |",
             "|---|---:|" + ("---:|" if heading else "") + "---|---|---:|"]
    for label, c in series.items():
        for i, steps in enumerate(c["env_steps"]):
            each = ", ".join(f"{e['eval_return']:.0f}" for e in c["per_seed"][i])
            at = f" {number.format(c[x][i])} |" if heading else ""
            lines.append(f"| {label} | {steps:,} |{at} {c['mean'][i]:.0f} ± {c['std'][i]:.0f} | {each} | "
                         f"{c['walking'][i]}/{c['n_seeds'][i]} |")
    return "\n".join(lines) + "\n"


def make_curves(series: dict[str, Sequence[str | Path]], out: str | Path, x: str = "env_steps") -> str:
    """`out` (PNG) of each label's pooled evaluations against `x` (a key of `CURVE_AXES`), its
    numbers beside it (.json) and its table (.md); returns the table."""
    out = Path(out)
    data = {label: evaluation_series(paths, x) for label, paths in series.items()}
    curves_figure(data, out)
    out.with_suffix(".json").write_text(json.dumps(json_safe(data), indent=1) + "\n")
    table = curves_markdown(data)
    out.with_suffix(".md").write_text(table)
    return table


# ------------------------------------------------------------------------------------------------
# Everything
# ------------------------------------------------------------------------------------------------


def json_safe(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def _labelled_runs(run_dirs: Sequence[str | Path], mode: str, with_final_eval: bool = True) -> tuple[list[Run], str]:
    """The runs, loaded, ordered (by N for ablate-n) and labelled, and the mode ("auto" resolved)."""
    runs = [load_run(p, with_final_eval) for p in run_dirs]
    if not runs:
        raise ValueError("no runs to plot")
    if mode == "auto":
        mode = detect_mode(runs)
    if mode not in ("compare", "ablate-n"):
        raise ValueError(f"mode must be compare, ablate-n or auto, got {mode!r}")
    if mode == "ablate-n":
        runs.sort(key=lambda r: r.n_critics)
    assign_labels(runs, mode)
    return runs, mode


def make_all(run_dirs: Sequence[str | Path], out: str | Path, mode: str = "auto", render: bool = True,
             gait_steps: Sequence[int] | None = None, gait_count: int = 4, gait_frames: int = 8,
             gait_seconds: float = 1.0, video: bool = True, bootstrap=None, reference: str | None = None,
             all_pairs: bool = False) -> dict[str, Any]:
    """Every figure and table of `run_dirs` (finished runs) into `out`, the statistics
    (`write_stats`; `bootstrap` a `retd3_jax.stats.Bootstrap`) included; returns
    {"mode", "runs", "files", "skipped_render"}."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs, mode = _labelled_runs(run_dirs, mode)

    data: dict[str, Any] = {"mode": mode, "runs": {r.label: str(r.path) for r in runs}}
    files = reward_figures(runs, out, data) + trace_figures(runs, out, data)
    rows = table_rows(runs, mode)
    files += bar_figures(rows, out, data, mode)
    (out / "table.md").write_text(table_markdown(rows, mode))
    (out / "table.json").write_text(json.dumps(json_safe({"mode": mode, "converge_tolerance": CONVERGE_TOLERANCE,
                                                           "rows": rows}), indent=2) + "\n")
    files += [out / "table.md", out / "table.json"]
    files += write_stats(runs, out, bootstrap, reference, all_pairs)
    skipped = None
    if render:
        from retd3_jax.render import gl_unavailable

        skipped = gl_unavailable()
        if skipped is None:
            files += gait_figures(runs, out, data, gait_steps, gait_count, gait_frames, gait_seconds, video)
        else:
            print(f"gait figures skipped: {skipped}")
    (out / "figure_data.json").write_text(json.dumps(json_safe(data), indent=1) + "\n")
    files.append(out / "figure_data.json")
    return {"mode": mode, "runs": [str(r.path) for r in runs], "files": [str(f) for f in files],
            "skipped_render": skipped}
