"""How much the walking standard's verdicts hang on its thresholds: every final evaluation episode
of some learners judged against the standard and against each threshold varied alone.

    python -m retd3_jax.experiments sensitivity --runs RE-TD3=runs/retd3 runs/td3 --generator --out tables/
    python -m retd3_jax.experiments sensitivity --episodes tables/final_episodes.csv --out tables/

Each run directory's final_eval.npz (`retd3_jax.rundir`) gives, per seed and episode, what
`evaluation.episode_measures` measures: length, forward distance at the last step, max |y| and
the COM band (max - min height) over the steps that happened, return. `--generator` adds the
open-loop generator (a zero residual action), evaluated as the training's final evaluation is:
the first run's env config (`--env-config` overrides on top), seeds, episode count and
start-state keys.

Then, for every variant of `walking.WALKING_STANDARD` (distance >= 4 / 5 / 7 m, max |y| <= 0.2 /
0.5 / 1.0 m, COM band <= 3 / 5 / 6 cm, and max |y| <= 0.5 m with band <= 5 cm; each varied alone,
the others at the standard), each learner's seeds walking (`walking.seed_walks` of the share of
the seed's episodes that pass) and the share of all its episodes that pass. The tables are
computed from the episodes as final_episodes.csv holds them (rounded), so `--episodes` on that
file gives the same tables.

  final_episodes.csv         learner, seed, episode, length, forward_distance, max_abs_y, com_band, ret
  standard_sensitivity.csv   thresholds, then <learner>_seeds_walking, <learner>_episodes_passing
  standard_sensitivity.md    the same as a table: a row per variant, "seeds (share of episodes %)"
"""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from retd3_jax import evaluation
from retd3_jax.envs import walking

GENERATOR = "generator"  # the open-loop generator's label
EPISODES_FILE = "final_episodes.csv"
TABLE_FILE = "standard_sensitivity.csv"
MARKDOWN_FILE = "standard_sensitivity.md"
# final_episodes.csv's measures: (column, evaluation.episode_measures key, decimals written)
MEASURES = (("length", "length", 0), ("forward_distance", "forward_distance", 4), ("max_abs_y", "y_deviation", 4),
            ("com_band", "com_band", 4), ("ret", "return", 2))
EPISODE_COLUMNS = ("learner", "seed", "episode", *(column for column, _, _ in MEASURES))
# The final evaluation's arrays these tables read (final_eval.npz; rundir.write_final_artefacts)
NPZ_KEYS = ("seeds", "returns", "lengths", "alive", "metric_com_height", "metric_y_deviation",
            "metric_forward_distance")
# The thresholds each varied alone (the standard's own: 6 m, 0.3 m, 4 cm)
DISTANCES = (4.0, 5.0, 7.0)  # m, min_forward_distance
Y_DEVIATIONS = (0.2, 0.5, 1.0)  # m, max_y_deviation
COM_BANDS = (0.03, 0.05, 0.06)  # m, max_com_band
Y_AND_BAND = (0.5, 0.05)  # both at once: the limits of the earlier 4 m standard

Episodes = dict[str, list[dict[str, Any]]]  # learner -> its final_episodes.csv rows, in order


def _rounded(value: float, decimals: int) -> float | int:
    """A measure as final_episodes.csv holds it (decimals 0: an integer, the length)."""
    return int(value) if decimals == 0 else round(value, decimals)


def _cm(metres: float) -> str:
    return f"{metres * 100:g} cm"


def variants(standard: walking.WalkingStandard = walking.WALKING_STANDARD) -> list[tuple[str, walking.WalkingStandard]]:
    """(label, standard) of the standard and of each variant, in the table's order."""
    def vary(**thresholds: float) -> walking.WalkingStandard:
        return dataclasses.replace(standard, **thresholds)

    y, band = Y_AND_BAND
    return [("standard", standard),
            *((f"distance >= {v} m", vary(min_forward_distance=v)) for v in DISTANCES),
            *((f"max |y| <= {v} m", vary(max_y_deviation=v)) for v in Y_DEVIATIONS),
            *((f"COM band <= {_cm(v)}", vary(max_com_band=v)) for v in COM_BANDS),
            (f"max |y| <= {y} m and COM band <= {_cm(band)}", vary(max_y_deviation=y, max_com_band=band))]


# ------------------------------------------------------------------------------------------------
# Episodes: from evaluations, run directories and final_episodes.csv
# ------------------------------------------------------------------------------------------------


def episode_rows(label: str, seeds: Sequence[int], result: evaluation.EvalResult) -> list[dict[str, Any]]:
    """final_episodes.csv's rows of one learner's evaluation ([seeds, episodes] arrays), rounded."""
    m = evaluation.episode_measures(result)
    rows = []
    for i, seed in enumerate(seeds):
        for e in range(m["length"].shape[1]):
            rows.append({"learner": label, "seed": int(seed), "episode": e,
                         **{column: _rounded(float(m[key][i, e]), decimals) for column, key, decimals in MEASURES}})
    return rows


def read_final_eval(run_dir: Path) -> tuple[list[int], evaluation.EvalResult]:
    """(seeds, the final evaluation) of a run directory's final_eval.npz; ValueError naming --runs."""
    path = Path(run_dir) / "final_eval.npz"
    if not path.is_file():
        raise ValueError(f"--runs {run_dir}: no final_eval.npz there (a finished run directory has one)")
    with np.load(path) as f:
        missing = [k for k in NPZ_KEYS if k not in f.files]
        if missing:
            raise ValueError(f"--runs {run_dir}: final_eval.npz has no {', '.join(missing)}")
        d = {k: f[k] for k in f.files}
    metrics = {k.removeprefix("metric_"): v for k, v in d.items() if k.startswith("metric_")}
    return ([int(s) for s in d["seeds"]],
            evaluation.EvalResult(returns=d["returns"], lengths=d["lengths"], rewards=d.get("rewards"), alive=d["alive"],
                                  metrics=metrics))


def read_runs(runs: dict[str, Path], episode_length: int | None = None) -> tuple[Episodes, int]:
    """(the episodes of every run, by label; the steps an episode must last to walk:
    `episode_length`, or by default the steps the runs' episodes ran, their traces' length);
    ValueError naming --runs if that differs between the runs."""
    episodes, lengths = {}, {}
    for label, run_dir in runs.items():
        seeds, result = read_final_eval(run_dir)
        episodes[label] = episode_rows(label, seeds, result)
        lengths[label] = int(np.shape(result.alive)[-1])
    if episode_length is None and len(set(lengths.values())) > 1:
        raise ValueError("--runs: the runs' episodes differ in length ("
                         + ", ".join(f"{k} {v}" for k, v in lengths.items())
                         + " steps); --episode-length says which the standard asks for")
    return episodes, episode_length or next(iter(lengths.values()))


def zero_action(action_size: int):
    """The policy of the open-loop generator alone: a zero residual on every joint."""
    import jax.numpy as jnp

    def policy(_params, obs):
        return jnp.zeros((*obs.shape[:-1], action_size), obs.dtype)

    return policy


def run_env(saved: dict[str, Any], overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The whole env config of a run whose config.json holds the env config `saved`, with
    `overrides` on top. A run saved before the model options keeps the model it trained under."""
    from retd3_jax import envs, robot

    return envs.resolved_config(robot.with_model_before_options(saved), **(overrides or {}))


def generator_evaluation(run_dir: Path, env_overrides: dict[str, Any] | None = None,
                         ) -> tuple[list[int], evaluation.EvalResult]:
    """(seeds, evaluation) of the zero-action policy under the config of the run in `run_dir`
    (its env with `env_overrides` on top): the training's final evaluation
    (`evaluation.make_multi_seed_evaluate` with the run's env, seeds, episode count and
    evaluation keys), with only the policy changed."""
    import jax
    import jax.numpy as jnp

    from retd3_jax import envs

    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise ValueError(f"--generator: {run_dir}, the first of --runs, has no config.json to evaluate it under")
    cfg = json.loads(path.read_text())
    env = envs.make("LaikagoWalk", **run_env(cfg.get("env", {}), env_overrides))
    seeds = [int(s) for s in cfg["seeds"]]
    evaluate = jax.jit(evaluation.make_multi_seed_evaluate(env, int(cfg["eval_episodes"]), env.config.episode_length,
                                                           policy=zero_action(env.action_size)))
    _, eval_keys = evaluation.seed_keys(seeds)
    return seeds, evaluate(jnp.zeros(len(seeds)), eval_keys)  # one (unread) parameter per seed


def read_episodes(path: Path) -> Episodes:
    """The episodes of a final_episodes.csv, by learner in the order they first appear;
    ValueError naming --episodes if the file is missing, lacks a column or holds no rows."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"--episodes {path}: no such file")
    try:
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            columns, lines = reader.fieldnames or [], list(reader)
    except UnicodeDecodeError as e:
        raise ValueError(f"--episodes {path}: not a CSV file ({e.reason} at byte {e.start})") from None
    missing = [c for c in EPISODE_COLUMNS if c not in columns]
    if missing:
        raise ValueError(f"--episodes {path}: no column {', '.join(missing)} (expected {','.join(EPISODE_COLUMNS)})")
    episodes: Episodes = {}
    for line, r in enumerate(lines, start=2):
        try:
            row = {"learner": r["learner"], "seed": int(r["seed"]), "episode": int(r["episode"]),
                   **{c: _rounded(float(r[c]), decimals) for c, _, decimals in MEASURES}}
        except (TypeError, ValueError) as e:
            raise ValueError(f"--episodes {path}, line {line}: {e}") from None
        episodes.setdefault(row["learner"], []).append(row)
    if not episodes:
        raise ValueError(f"--episodes {path}: no episodes in it")
    return episodes


def write_episodes(episodes: Episodes, path: Path) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=EPISODE_COLUMNS)
        writer.writeheader()
        for rows in episodes.values():
            writer.writerows(rows)


# ------------------------------------------------------------------------------------------------
# The verdicts
# ------------------------------------------------------------------------------------------------


def judge(rows: Sequence[dict[str, Any]], standard: walking.WalkingStandard) -> tuple[int, float]:
    """(seeds walking, share of all episodes passing) of one learner's episodes under `standard`."""
    column = {c: np.array([r[c] for r in rows], dtype=np.float64) for c in ("seed", *(c for c, _, _ in MEASURES))}
    passed = walking.episodes_walk(column["length"], column["forward_distance"], column["max_abs_y"],
                                   column["com_band"], standard)
    seeds_walking = sum(walking.seed_walks(walking.walking_rate(passed[column["seed"] == s]))
                        for s in np.unique(column["seed"]))
    return int(seeds_walking), float(np.mean(passed))


def sensitivity_table(episodes: Episodes, standard: walking.WalkingStandard) -> list[dict[str, Any]]:
    """standard_sensitivity.csv's rows: per variant of `standard`, each learner's seeds walking and
    share of episodes passing (3 decimals)."""
    table = []
    for name, varied in variants(standard):
        row: dict[str, Any] = {"thresholds": name}
        for label, rows in episodes.items():
            seeds_walking, share = judge(rows, varied)
            row[f"{label}_seeds_walking"] = seeds_walking
            row[f"{label}_episodes_passing"] = round(share, 3)
        table.append(row)
    return table


def sensitivity_markdown(table: Sequence[dict[str, Any]], episodes: Episodes, standard: walking.WalkingStandard) -> str:
    def escaped(text: str) -> str:  # a | inside a cell would end it
        return text.replace("|", "\\|")

    sizes = {label: f"{len({r['seed'] for r in rows})} seeds, {len(rows)} episodes" for label, rows in episodes.items()}
    sizes_text = (f"Every learner: {next(iter(sizes.values()))}" if len(set(sizes.values())) == 1
                  else "; ".join(f"{label}: {text}" for label, text in sizes.items()))
    lines = [f"Seeds walking (a seed walks when >= {walking.WALKING_RATE_TO_WALK * 100:g} % of its episodes pass) and, "
             "in brackets, the share of all the learner's episodes that pass; each threshold varied alone, the others "
             f"at the standard ({standard.episode_length} steps, >= {standard.min_forward_distance:g} m, max |y| <= "
             f"{standard.max_y_deviation:g} m, COM band <= {_cm(standard.max_com_band)}). {sizes_text}.",
             "", "| thresholds | " + " | ".join(escaped(label) for label in episodes) + " |",
             "|---|" + "---:|" * len(episodes)]
    for row in table:
        cells = [f"{row[f'{label}_seeds_walking']} ({100 * row[f'{label}_episodes_passing']:.0f} %)" for label in episodes]
        lines.append(f"| {escaped(row['thresholds'])} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_sensitivity(episodes: Episodes, out: Path, episode_length: int) -> str:
    """final_episodes.csv, standard_sensitivity.csv and standard_sensitivity.md of `episodes` into
    `out`, judged by the standard for episodes of `episode_length` steps; the markdown table."""
    standard = walking.WALKING_STANDARD.for_length(episode_length)
    out.mkdir(parents=True, exist_ok=True)
    write_episodes(episodes, out / EPISODES_FILE)
    table = sensitivity_table(episodes, standard)
    with (out / TABLE_FILE).open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(table[0]))
        writer.writeheader()
        writer.writerows(table)
    markdown = sensitivity_markdown(table, episodes, standard)
    (out / MARKDOWN_FILE).write_text(markdown)
    return markdown
