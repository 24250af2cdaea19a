"""The tuning budget: every learner trained at a few learning rates on the same seeds and env steps,
and the rate each one does best at.

    python -m retd3_jax.experiments tune --out exp/ --algos retd3 td3 sac ppo ddpg --learning-rates 1e-4 3e-4 1e-3
    python -m retd3_jax.experiments tune-table --runs exp/ runs/td3 ... --seeds 0 1 2 --out tables/
    python -m retd3_jax.experiments tune-table --runs exp/ ... --at-steps 3.5e6    # every run at one budget

A run's learning rate is the one Adam rate the sweep sets: PPO's (`actor_lr`, which trains its
policy and value networks together), or the off-policy learners' actor and critic rates set to one
value (a run whose two rates differ is not on this axis and is refused). A learner is an algorithm
(with its N for RE-TD3 and its ablations, when more than one N is among the runs).

Each learner's best rate: the highest IQM walking rate over the seeds, ties broken by the IQM final
evaluation return. Where that is not the default rate, P(best > default) on both scores says whether
the seeds can tell the two apart (`retd3_jax.stats.verdict`). The comparison is fair only at equal
budgets, so runs with different seeds, or env steps more than 5 % apart (PPO's whole rollouts put
its evaluations a little off the off-policy grid), are refused: `--seeds` in `tune-table` picks
the shared seeds out of runs trained with more, and `--at-steps` scores every run, finished or cut
off, at its last evaluation by that many env steps.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from retd3_jax import figures, stats

DEFAULT_LEARNING_RATE = 3e-4  # config.py's default actor and critic rates, and PPO's
STEPS_TOLERANCE = 0.05  # env steps of equal budgets: PPO's whole rollouts and the evaluation grid differ by less
# The two scores (the evaluation at the budget, which is the final one unless --at-steps cuts it short).
SCORES = (figures.SeedMetric("final_return", "evaluation return", True, ".0f"),
          figures.SeedMetric("walking_rate", "walking rate", True, ".2f"))


def rate_text(lr: float) -> str:
    """A learning rate as people write it: 3e-4, 1e-3, 2.5e-4."""
    exponent = math.floor(math.log10(lr))
    mantissa = round(lr / 10 ** exponent, 3)
    if mantissa >= 10:  # 9.9996e-4 rounds up to 1e-3
        mantissa, exponent = mantissa / 10, exponent + 1
    return f"{mantissa:g}e{exponent}"


def learning_rate(run: figures.Run) -> float:
    """The run's learning rate on the sweep's axis; ValueError naming the run if it has none."""
    actor = float(run.config["actor_lr"])
    if run.algo == "ppo":
        return actor
    critic = float(run.config["critic_lr"])
    if not math.isclose(actor, critic, rel_tol=1e-9):
        raise ValueError(f"{run.path}: actor rate {rate_text(actor)} and critic rate {rate_text(critic)} differ; the sweep sets both "
                         "to one value")
    return actor


def restrict(run: figures.Run, seeds: Sequence[int]) -> figures.Run:
    """`run` with only `seeds` (its summary's per-seed results and its metrics.csv rows);
    ValueError naming the run and the seeds it lacks."""
    missing = sorted(set(seeds) - set(run.seeds))
    if missing:
        raise ValueError(f"{run.path}: no seed {', '.join(map(str, missing))} (it has {run.seeds})")
    keep = [run.seeds.index(s) for s in seeds]
    summary = dict(run.summary, per_seed=[run.summary["per_seed"][i] for i in keep])
    rows = [r for r in run.rows if int(r["seed"]) in set(seeds)] if run.rows and "seed" in run.rows[0] else run.rows
    return dataclasses.replace(run, config=dict(run.config, seeds=list(seeds)), summary=summary, rows=rows)


def scored_at(run_dir: str | Path, steps: float) -> figures.Run:
    """The run in `run_dir`, finished or not, scored at its last evaluation at or before `steps` env
    steps: that evaluation's return, walking rate and gait become the seeds' final scores, as if
    training had ended there. ValueError naming the run if that evaluation is more than
    STEPS_TOLERANCE short of `steps` (the run stopped too early for this budget)."""
    run_dir = Path(run_dir)
    config = json.loads((run_dir / "config.json").read_text())
    rows = figures.read_metrics(run_dir / "metrics.csv")
    evaluated = [r for r in rows if math.isfinite(r.get("eval_return", math.nan)) and r["env_steps"] <= steps]
    at = max((r["env_steps"] for r in evaluated), default=0.0)
    if at < (1 - STEPS_TOLERANCE) * steps:
        raise ValueError(f"{run_dir}: its last evaluation by {steps:,.0f} env steps is at {at:,.0f}; it stopped too early "
                         "for this budget")
    per_seed = []
    for seed in config["seeds"]:
        row = next((r for r in evaluated if r["env_steps"] == at and int(r["seed"]) == int(seed)), None)
        if row is None:
            raise ValueError(f"{run_dir}: no evaluation of seed {seed} at {at:,.0f} env steps")
        per_seed.append({k: row[k] for k in ("eval_return", figures.WALKING_RATE,
                                             *(key for key, _ in figures.GAIT_KEYS.values())) if k in row})
    summary = {"env_steps": int(at), "per_seed": per_seed}
    return figures.Run(run_dir, config, summary, [r for r in rows if r["env_steps"] <= at], {})


def _learner_labels(runs: Sequence[figures.Run]) -> list[str]:
    n_per_algo = {a: {r.n_critics for r in runs if r.algo == a} for a in {r.algo for r in runs}}
    return [figures.DISPLAY.get(r.algo, r.algo.upper()) + (f" (N={r.n_critics})" if len(n_per_algo[r.algo]) > 1 else "")
            for r in runs]


def tuning_report(runs: Sequence[figures.Run], bootstrap: stats.Bootstrap = stats.Bootstrap(),
                  default: float = DEFAULT_LEARNING_RATE) -> dict[str, Any]:
    """Per learner and learning rate: the seeds' final returns and walking rates with their IQM and
    interval; the best rate; where it is not `default`, P(best > default) on each score; and each
    learner at its best rate against the reference (RE-TD3 if there, else the first) at its best."""
    if not runs:
        raise ValueError("no runs to tabulate")
    first = runs[0]
    for r in runs[1:]:
        if r.seeds != first.seeds:
            raise ValueError(f"unequal budgets: {r.path} has seeds {r.seeds}, {first.path} {first.seeds} "
                             "(tune-table --seeds picks shared seeds)")
    steps = [int(r.summary["env_steps"]) for r in runs]
    if min(steps) < (1 - STEPS_TOLERANCE) * max(steps):
        short = runs[steps.index(min(steps))]
        raise ValueError(f"unequal budgets: {short.path} stopped at {min(steps):,} env steps, others ran to "
                         f"{max(steps):,} (tune-table --at-steps scores every run at one budget)")
    learners: dict[str, dict[str, Any]] = {}
    for label, r in zip(_learner_labels(runs), runs):
        lr = learning_rate(r)
        entry = learners.setdefault(label, {"rates": {}})
        key = rate_text(lr)
        if key in entry["rates"]:
            raise ValueError(f"two runs of {label} at learning rate {key}: {entry['rates'][key]['run']} and {r.path}")
        scores = figures.seed_scores(r)
        missing = [m.key for m in SCORES if m.key not in scores]
        if missing:
            raise ValueError(f"{r.path}: no {', '.join(missing)} (a run without walking-rate evaluations)")
        entry["rates"][key] = {"lr": lr, "run": str(r.path), "env_steps": int(r.summary["env_steps"]),
                               "per_seed": {m.key: scores[m.key].tolist() for m in SCORES},
                               "iqm": {m.key: stats.iqm_interval(scores[m.key], bootstrap, f"{label} at {key}: {m.key}")
                                       for m in SCORES}}
    for label, entry in learners.items():
        entry["rates"] = dict(sorted(entry["rates"].items(), key=lambda kv: kv[1]["lr"]))
        best = max(entry["rates"], key=lambda k: tuple(entry["rates"][k]["iqm"][m.key].point for m in SCORES[::-1]))
        entry["best"] = best
        default_key = rate_text(default)
        entry["verdicts"] = {}
        if best != default_key and default_key in entry["rates"]:
            b, d = entry["rates"][best]["per_seed"], entry["rates"][default_key]["per_seed"]
            entry["verdicts"] = {m.key: stats.verdict(f"{label} at {best}", b[m.key], f"{label} at {default_key}",
                                                      d[m.key], bootstrap) for m in SCORES}
    reference = next((label for label in learners if label.startswith("RE-TD3")), next(iter(learners)))
    ref = learners[reference]
    at_best = {label: {m.key: stats.verdict(f"{label} at {e['best']}", e["rates"][e["best"]]["per_seed"][m.key],
                                            f"{reference} at {ref['best']}",
                                            ref["rates"][ref["best"]]["per_seed"][m.key], bootstrap) for m in SCORES}
               for label, e in learners.items() if label != reference}
    return {"bootstrap": bootstrap.as_dict(), "default": rate_text(default), "seeds": first.seeds,
            "env_steps": sorted(set(steps)), "learners": learners, "reference": reference, "at_best": at_best}


def _verdict_json(v: stats.Verdict) -> dict[str, Any]:
    return {"p": v.estimate.as_dict(), "better": v.better, "text": v.text}


def tuning_json(report: dict[str, Any]) -> dict[str, Any]:
    learners = {
        label: dict(e, rates={k: dict(v, iqm={m: est.as_dict() for m, est in v["iqm"].items()}) for k, v in e["rates"].items()},
                    verdicts={m: _verdict_json(v) for m, v in e["verdicts"].items()})
        for label, e in report["learners"].items()}
    at_best = {label: {m: _verdict_json(v) for m, v in per.items()} for label, per in report["at_best"].items()}
    return figures.json_safe(dict(report, learners=learners, at_best=at_best))


def tuning_markdown(report: dict[str, Any]) -> str:
    rates = [k for _, k in sorted({(v["lr"], k) for e in report["learners"].values() for k, v in e["rates"].items()})]
    level = f"{100 * report['bootstrap']['confidence']:g} %"
    lines = []
    for m in SCORES:
        lines += [f"{m.title}, IQM [{level} CI] over seeds {' '.join(map(str, report['seeds']))}, at "
                  f"{_steps_text(report)} env steps (**bold**: the learner's best rate):", "",
                  "| learner | " + " | ".join(f"lr {k}" + (" (default)" if k == report["default"] else "") for k in rates) + " |",
                  "| --- |" + " --- |" * len(rates)]
        for label, e in report["learners"].items():
            cells = []
            for k in rates:
                v = e["rates"].get(k)
                text = "not run" if v is None else v["iqm"][m.key].text(m.fmt)
                cells.append(f"**{text}**" if k == e["best"] else text)
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        lines.append("")
    lines.append("Best rate against the default, per learner:")
    lines.append("")
    for label, e in report["learners"].items():
        if e["best"] == report["default"]:
            lines.append(f"- {label}: the default, {e['best']}, is its best rate.")
        elif not e["verdicts"]:
            lines.append(f"- {label}: best at {e['best']}; the default was not run.")
        else:
            lines.append(f"- {label}: best at {e['best']}. " + " ".join(
                f"{m.title}: {e['verdicts'][m.key].text}." for m in SCORES))
    if report["at_best"]:
        lines += ["", f"Each learner at its best rate against {report['reference']} at its best:", ""]
        lines += [f"- {m.title}: {per[m.key].text}." for per in report["at_best"].values() for m in SCORES]
    b = report["bootstrap"]
    lines += ["", f"Best rate: the highest IQM walking rate, ties broken by the IQM evaluation return. IQM "
                  f"(below 4 seeds, the mean) and {level} stratified bootstrap intervals over seeds (rliable; "
                  f"{b['reps']:,} replications, bootstrap seed {b['seed']}). Scores: each seed's evaluation at the "
                  f"budget ({figures.WALKING_RATE}: the fraction of its episodes that meet the walking standard). "
                  "Learning rate: actor and critic Adam rates together for the off-policy learners; PPO's one rate."]
    return "\n".join(lines) + "\n"


def _steps_text(report: dict[str, Any]) -> str:
    steps = report["env_steps"]
    return f"{steps[0]:,}" if len(steps) == 1 else f"{steps[0]:,}-{steps[-1]:,}"


def tuning_figure(report: dict[str, Any], path: Path) -> Path:
    """Each score against the learning rate: a line through each learner's IQMs, its seeds as dots."""
    plt = figures.pyplot()
    fig, axes = plt.subplots(1, len(SCORES), figsize=(5.5 * len(SCORES), 4.0), dpi=100, squeeze=False)
    for ax, m in zip(axes[0], SCORES):
        for i, (label, e) in enumerate(report["learners"].items()):
            colour = f"C{i}"
            lrs = [v["lr"] for v in e["rates"].values()]
            ax.plot(lrs, [v["iqm"][m.key].point for v in e["rates"].values()], "-o", color=colour, label=label)
            for v in e["rates"].values():
                seeds = np.asarray(v["per_seed"][m.key], float)
                jitter = v["lr"] * np.exp(0.06 * (i - len(report["learners"]) / 2))  # learners side by side
                ax.scatter(np.full(seeds.shape, jitter), seeds, s=10, color=colour, alpha=0.45)
        ax.axvline(float(report["default"]), color="0.6", ls=":", lw=1)
        ax.set(xscale="log", xlabel="learning rate", ylabel=m.title,
               title=f"{m.title} at {report['env_steps'][-1] / 1e6:.3g}M env steps")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize="small")
    fig.suptitle(f"tuning budget: IQM over seeds {' '.join(map(str, report['seeds']))} (dots: seeds; dotted: default)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def write_tuning(run_dirs: Sequence[str | Path], out: str | Path, bootstrap: stats.Bootstrap = stats.Bootstrap(),
                 seeds: Sequence[int] | None = None, at_steps: float | None = None) -> list[Path]:
    """tuning.md, tuning.json and tuning.png of the runs `run_dirs` (finished ones; with `at_steps`,
    any, each scored at that budget by `scored_at`; with `seeds`, only those seeds of each) into `out`."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if at_steps is None:
        runs = [figures.load_run(d, with_final_eval=False) for d in run_dirs]
    else:
        runs = [scored_at(d, at_steps) for d in run_dirs]
    if seeds is not None:
        runs = [restrict(r, seeds) for r in runs]
    report = tuning_report(runs, bootstrap)
    (out / "tuning.md").write_text(tuning_markdown(report))
    (out / "tuning.json").write_text(json.dumps(tuning_json(report), indent=1) + "\n")
    return [tuning_figure(report, out / "tuning.png"), out / "tuning.md", out / "tuning.json"]
