"""The walking standard's sensitivity tables (`python -m retd3_jax.experiments sensitivity`): known
episodes give known counts per variant, final_eval.npz traces give the episodes' measures, the
episodes CSV reproduces its tables, bad flags are refused, and the open-loop generator, evaluated
as the training's final evaluation, fails the standard."""

from __future__ import annotations

import csv
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from retd3_jax import config, envs, experiments, rundir, sensitivity
from retd3_jax.envs import walking
from retd3_jax.evaluation import make_multi_seed_evaluate, seed_keys

# One learner, three seeds of 10 episodes (length, distance, max |y|, COM band): seed 0 sits exactly
# on the standard's thresholds (they are inclusive); seed 1 has one episode 0.4 m off the line with
# a 4.5 cm band; seed 2 falls one step short in two episodes, so it never walks (8 of 10).
ON_THE_LINE = (600, 6.0, 0.3, 0.04)
GOOD = (600, 7.5, 0.1, 0.02)
ODD = (600, 7.5, 0.4, 0.045)
SHORT = (599, 8.0, 0.05, 0.01)
FAST = (600, 8.0, 0.05, 0.01)
LEARNER = {0: [ON_THE_LINE] * 10, 1: [GOOD] * 9 + [ODD], 2: [FAST] * 8 + [SHORT] * 2}
GENERATOR_LIKE = {0: [(600, 3.9, 1.1, 0.023)] * 16, 1: [(600, 3.8, 1.2, 0.021)] * 16}
# (thresholds, seeds walking, share of the 30 episodes passing) of LEARNER
EXPECTED = [
    ("standard", 2, 27 / 30),
    ("distance >= 4.0 m", 2, 27 / 30), ("distance >= 5.0 m", 2, 27 / 30), ("distance >= 7.0 m", 1, 17 / 30),
    ("max |y| <= 0.2 m", 1, 17 / 30), ("max |y| <= 0.5 m", 2, 27 / 30), ("max |y| <= 1.0 m", 2, 27 / 30),
    ("COM band <= 3 cm", 1, 17 / 30), ("COM band <= 5 cm", 2, 27 / 30), ("COM band <= 6 cm", 2, 27 / 30),
    ("max |y| <= 0.5 m and COM band <= 5 cm", 2, 28 / 30),
]


def _rows(label: str, seeds: dict[int, list[tuple]]) -> list[dict]:
    return [{"learner": label, "seed": seed, "episode": e, "length": length, "forward_distance": distance,
             "max_abs_y": y, "com_band": band, "ret": 100.0 + e}
            for seed, episodes in seeds.items() for e, (length, distance, y, band) in enumerate(episodes)]


def _write_csv(path: Path, rows: list[dict]) -> Path:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=sensitivity.EPISODE_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    return path


def _read_table(out: Path) -> list[dict[str, str]]:
    with (out / sensitivity.TABLE_FILE).open() as f:
        return list(csv.DictReader(f))


def test_known_episodes_give_the_expected_counts_per_variant(tmp_path, capsys):
    episodes_csv = _write_csv(tmp_path / "episodes.csv", _rows("gen", GENERATOR_LIKE) + _rows("learner", LEARNER))
    out = tmp_path / "out"
    assert experiments.main(["sensitivity", "--episodes", str(episodes_csv), "--out", str(out)]) == 0
    table = _read_table(out)
    assert list(table[0]) == ["thresholds", "gen_seeds_walking", "gen_episodes_passing",
                              "learner_seeds_walking", "learner_episodes_passing"]
    assert [r["thresholds"] for r in table] == [name for name, _, _ in EXPECTED]
    for row, (name, seeds, share) in zip(table, EXPECTED):
        assert (int(row["learner_seeds_walking"]), float(row["learner_episodes_passing"])) == (seeds, round(share, 3)), name
        assert (row["gen_seeds_walking"], row["gen_episodes_passing"]) == ("0", "0.0"), name  # fails every variant
    md = (out / sensitivity.MARKDOWN_FILE).read_text()
    assert md in capsys.readouterr().out
    assert "| thresholds | gen | learner |" in md
    assert "| standard | 0 (0 %) | 2 (90 %) |" in md
    assert "| max \\|y\\| <= 0.5 m and COM band <= 5 cm | 0 (0 %) | 2 (93 %) |" in md
    assert "| distance >= 7.0 m | 0 (0 %) | 1 (57 %) |" in md


def test_a_shorter_episode_length_lets_the_short_episodes_walk(tmp_path):
    # Judged for 599-step episodes, seed 2's two short episodes pass too: 10 of 10, and it walks.
    episodes = {"learner": _rows("learner", LEARNER)}
    table = sensitivity.sensitivity_table(episodes, walking.WALKING_STANDARD.for_length(599))
    assert (table[0]["learner_seeds_walking"], table[0]["learner_episodes_passing"]) == (3, round(29 / 30, 3))


def _final_eval(run_dir: Path, seeds: list[int], lengths, distance, y, com, returns=None) -> Path:
    """A final_eval.npz of [seeds, episodes, steps] traces; frozen (repeated) values after a fall."""
    lengths = np.asarray(lengths)
    steps = np.arange(np.shape(distance)[-1])
    alive = (steps < lengths[..., None]).astype(np.float32)
    returns = np.zeros(lengths.shape) if returns is None else np.asarray(returns)
    run_dir.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(run_dir / "final_eval.npz", seeds=np.array(seeds), returns=returns, lengths=lengths,
                        rewards=np.zeros(alive.shape), alive=alive, metric_com_height=np.asarray(com),
                        metric_y_deviation=np.asarray(y), metric_forward_distance=np.asarray(distance))
    return run_dir


# Two seeds, one 4-step episode each: seed 3 walks (6.5 m, |y| 0.25 m, 3 cm band); seed 5 falls after
# 3 steps and its frozen last step (8 m, 2 m off the line, 50 cm band) does not count.
TRACES = dict(lengths=[[4], [3]],
              distance=[[[1.0, 3.0, 5.0, 6.5]], [[2.0, 4.0, 6.2, 8.0]]],
              y=[[[0.0, -0.1, 0.2, -0.25]], [[0.0, 0.1, 0.1, 2.0]]],
              com=[[[0.40, 0.42, 0.41, 0.43]], [[0.40, 0.41, 0.40, 0.90]]],
              returns=[[12.3456], [7.891]])


def test_runs_final_eval_traces_give_the_episodes_and_the_csv_reproduces_the_tables(tmp_path, capsys):
    a = _final_eval(tmp_path / "runs" / "a", [3, 5], **TRACES)
    b = _final_eval(tmp_path / "runs" / "b", [0], lengths=[[4]], distance=[[[1.0, 2.0, 3.0, 4.123456]]],
                    y=[[[0.0, 0.0, 0.0, 0.0]]], com=[[[0.4, 0.4, 0.4, 0.4]]])
    out = tmp_path / "out"
    assert experiments.main(["sensitivity", "--runs", f"A={a}", str(b), "--out", str(out)]) == 0
    with (out / sensitivity.EPISODES_FILE).open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == list(sensitivity.EPISODE_COLUMNS)
    assert rows == [
        {"learner": "A", "seed": "3", "episode": "0", "length": "4", "forward_distance": "6.5", "max_abs_y": "0.25",
         "com_band": "0.03", "ret": "12.35"},
        {"learner": "A", "seed": "5", "episode": "0", "length": "3", "forward_distance": "6.2", "max_abs_y": "0.1",
         "com_band": "0.01", "ret": "7.89"},
        {"learner": "b", "seed": "0", "episode": "0", "length": "4", "forward_distance": "4.1235", "max_abs_y": "0.0",
         "com_band": "0.0", "ret": "0.0"},
    ]
    table = _read_table(out)
    # The standard for the traces' 4 steps: seed 3 walks, seed 5 is short; b is 4.1 m only.
    assert table[0] == {"thresholds": "standard", "A_seeds_walking": "1", "A_episodes_passing": "0.5",
                        "b_seeds_walking": "0", "b_episodes_passing": "0.0"}
    assert table[1]["b_seeds_walking"] == "1"  # distance >= 4 m
    # The episodes CSV alone gives the same tables (and the same episodes back).
    again = tmp_path / "again"
    assert experiments.main(["sensitivity", "--episodes", str(out / sensitivity.EPISODES_FILE),
                             "--episode-length", "4", "--out", str(again)]) == 0
    for name in (sensitivity.EPISODES_FILE, sensitivity.TABLE_FILE, sensitivity.MARKDOWN_FILE):
        assert (again / name).read_text() == (out / name).read_text(), name
    # Without --episode-length it judges 600-step episodes, which these 4-step ones are not.
    assert experiments.main(["sensitivity", "--episodes", str(out / sensitivity.EPISODES_FILE), "--out",
                             str(tmp_path / "long")]) == 0
    assert {r["A_seeds_walking"] for r in _read_table(tmp_path / "long")} == {"0"}


@pytest.mark.parametrize("args, message", [
    (["--runs", "{tmp}/missing"], "--runs {tmp}/missing: no final_eval.npz there"),
    (["--runs", "x={tmp}/a", "x={tmp}/b"], "--runs: label 'x' given twice"),
    (["--runs", "{tmp}/a", "{tmp}/other/a"], "--runs: label 'a' given twice"),
    (["--runs", "generator={tmp}/a", "--generator"], "--runs: label 'generator' is --generator's"),
    (["--runs", "{tmp}/a", "{tmp}/short"], "--runs: the runs' episodes differ in length (a 4, short 2 steps)"),
    (["--episodes", "{tmp}/episodes.csv", "--generator"], "--generator: needs --runs"),
    (["--episodes", "{tmp}/nothing.csv"], "--episodes {tmp}/nothing.csv: no such file"),
    (["--episodes", "{tmp}/a/final_eval.npz"], "--episodes {tmp}/a/final_eval.npz:"),
    (["--episodes", "{tmp}/bad.csv"], "--episodes {tmp}/bad.csv: no column com_band, ret"),
    (["--episodes", "{tmp}/episodes.csv", "--episode-length", "0"], "--episode-length: must be positive"),
    (["--runs", "{tmp}/a", "--env-config", "{{}}"], "--env-config: only with --generator"),
    (["--runs", "{tmp}/a", "--generator"], "--generator: {tmp}/a, the first of --runs, has no config.json"),
])
def test_bad_flags_are_refused_with_the_flag_named(tmp_path, capsys, args, message):
    _final_eval(tmp_path / "a", [0], **{k: v[:1] for k, v in TRACES.items()})
    _final_eval(tmp_path / "b", [0], **{k: v[:1] for k, v in TRACES.items()})
    _final_eval(tmp_path / "other" / "a", [0], **{k: v[:1] for k, v in TRACES.items()})
    _final_eval(tmp_path / "short", [0], lengths=[[2]], distance=[[[0.0, 1.0]]], y=[[[0.0, 0.0]]], com=[[[0.4, 0.4]]])
    _write_csv(tmp_path / "episodes.csv", _rows("learner", LEARNER))
    (tmp_path / "bad.csv").write_text("learner,seed,episode,length,forward_distance,max_abs_y\nx,0,0,600,7,0.1\n")
    out = tmp_path / "out"
    assert experiments.main(["sensitivity", *(a.format(tmp=tmp_path) for a in args), "--out", str(out)]) == 2
    assert f"experiments: error: {message.format(tmp=tmp_path)}" in capsys.readouterr().err
    assert not out.exists()


def test_neither_runs_nor_episodes_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        experiments.main(["sensitivity", "--out", str(tmp_path)])
    assert stop.value.code == 2
    assert "one of the arguments --runs --episodes is required" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        experiments.main(["sensitivity", "--runs", str(tmp_path), "--episodes", "x.csv", "--out", str(tmp_path)])
    assert "--episodes: not allowed with argument --runs" in capsys.readouterr().err


def test_the_generators_env_is_the_runs_with_the_overrides_on_top():
    saved = {k: v for k, v in envs.resolved_config(episode_length=300).items() if k not in ("solver", "contact")}
    env = sensitivity.run_env(saved)
    # Saved before the model options: the model it trained under, not today's default.
    assert env["episode_length"] == 300 and env["contact"]["solref"] == [0.02, 1.0]
    assert env["solver"]["iterations"] == 2 != envs.resolved_config()["solver"]["iterations"]
    env = sensitivity.run_env(envs.resolved_config(episode_length=300), {"solver": {"iterations": 8}})
    assert env["solver"]["iterations"] == 8 and env["episode_length"] == 300
    assert env["contact"] == envs.resolved_config()["contact"]


EPISODE = 20  # toy episodes: the generator stands them, and walks nowhere near 6 m in 0.4 s


def test_the_generator_is_the_final_evaluation_of_a_zero_action_and_fails_the_standard(tmp_path, capsys):
    cfg = config.resolve_config({"algo": "td3", "seeds": [0, 1], "eval_episodes": 2,
                                 "env": {"episode_length": EPISODE}})
    run = tmp_path / "td3"
    run.mkdir()
    rundir.write_config(run, cfg)
    # The learner: seed 0 walks 7 m straight in both episodes, seed 1 in neither (9 cm band).
    distance = np.broadcast_to(np.linspace(0.0, 7.0, EPISODE), (2, 2, EPISODE))
    com = np.broadcast_to(np.linspace(0.40, 0.41, EPISODE), (2, 2, EPISODE)).copy()
    com[1, :, -1] = 0.49
    _final_eval(run, [0, 1], np.full((2, 2), EPISODE), distance, np.zeros((2, 2, EPISODE)), com)
    out = tmp_path / "out"
    assert experiments.main(["sensitivity", "--runs", str(run), "--generator", "--out", str(out)]) == 0
    with (out / sensitivity.EPISODES_FILE).open() as f:
        rows = list(csv.DictReader(f))
    generator = [r for r in rows if r["learner"] == "generator"]
    assert [(r["seed"], r["episode"]) for r in generator] == [("0", "0"), ("0", "1"), ("1", "0"), ("1", "1")]
    assert [(r["learner"], r["seed"], r["forward_distance"], r["com_band"]) for r in rows[4:]] == [
        ("td3", "0", "7.0", "0.01"), ("td3", "0", "7.0", "0.01"), ("td3", "1", "7.0", "0.09"), ("td3", "1", "7.0", "0.09")]
    # It stands the whole episode, but nowhere near the distance: it fails the standard and every variant.
    assert all(r["length"] == str(EPISODE) and abs(float(r["forward_distance"])) < 1.0 for r in generator)
    table = _read_table(out)
    assert list(table[0])[1:3] == ["generator_seeds_walking", "generator_episodes_passing"]  # first
    assert all(r["generator_seeds_walking"] == "0" and r["generator_episodes_passing"] == "0.0" for r in table)
    assert (table[0]["td3_seeds_walking"], table[0]["td3_episodes_passing"]) == ("1", "0.5")
    # Its episodes are the training's final evaluation (same function, env, seeds, episodes and
    # start-state keys) of an actor whose action is 0 everywhere.
    env = envs.make("LaikagoWalk", **cfg["env"])
    hidden = 4
    zero_actor = {"params": {"mlp": {
        "hidden_0": {"kernel": jnp.zeros((2, env.observation_size, hidden)), "bias": jnp.zeros((2, hidden))},
        "out": {"kernel": jnp.zeros((2, hidden, env.action_size)), "bias": jnp.zeros((2, env.action_size))}}}}
    evaluate = jax.jit(make_multi_seed_evaluate(env, cfg["eval_episodes"], EPISODE))
    expected = sensitivity.episode_rows("generator", [0, 1], evaluate(zero_actor, seed_keys([0, 1])[1]))
    assert [{k: str(v) for k, v in r.items()} for r in expected] == generator
