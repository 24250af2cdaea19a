"""The experiment runner, its figures and tables, and the gait rendering, on a toy CPU experiment.

One toy `compare` (RE-TD3 N=4 and TD3, 2 seeds) and one toy `ablate-n` (N = 2 and 4, into the same
directory, so N = 4 is reused) are trained once for the module; the tests check the files against
the run directories they were drawn from.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest
from PIL import Image, ImageSequence

from retd3_jax import config, envs, experiments, figures, render, runner

# Toy size: 4 envs, 16x16 networks, 40-step episodes, 320 env steps, an evaluation every 80.
TOY = [
    "--num-envs", "4", "--hidden", "16", "16", "--env-config", '{"episode_length": 40}', "--total-steps", "320",
    "--learning-starts", "64", "--batch-size", "32", "--buffer-size", "2000", "--eval-every", "80",
    "--eval-episodes", "1", "--checkpoint-every", "320", "--steps-per-chunk", "20", "--seeds", "0", "1",
    "--no-progress",
]
EPISODE = 40
FRAMES = 4
BOOTSTRAP = ["--bootstrap-reps", "200"]  # toy tables: fewer bootstrap replications than the default


class Spy:
    """Wraps runner.run: records every call, and calls through unless told to fail."""

    def __init__(self, real, fail=False):
        self.real, self.fail, self.calls = real, fail, []

    def __call__(self, cfg, run_dir, resume=False):
        self.calls.append({"cfg": dict(cfg), "run_dir": Path(run_dir), "resume": resume})
        if self.fail:
            raise AssertionError(f"runner.run was called for {run_dir}")
        return self.real(cfg, run_dir, resume=resume)


@pytest.fixture(scope="module")
def exp(tmp_path_factory):
    out = tmp_path_factory.mktemp("exp")
    mp = pytest.MonkeyPatch()
    spy = Spy(runner.run)
    mp.setattr(runner, "run", spy)
    try:
        rc = experiments.main(["compare", "--algos", "retd3", "td3", "--out", str(out), *TOY,
                               "--gait-count", "2", "--gait-frames", str(FRAMES), *BOOTSTRAP])
        compare_calls = list(spy.calls)
        spy.calls.clear()
        rc_ablate = experiments.main(["ablate-n", "--n-values", "2", "4", "--out", str(out), *TOY,
                                      "--gait-count", "1", "--gait-frames", str(FRAMES), "--no-video", *BOOTSTRAP])
        ablate_calls = list(spy.calls)
    finally:
        mp.undo()
    assert rc == 0 and rc_ablate == 0
    return {"out": out, "compare_calls": compare_calls, "ablate_calls": ablate_calls,
            "compare": out / "figures" / "compare", "ablate": out / "figures" / "ablate-n"}


def _csv(run_dir: Path) -> list[dict[str, str]]:
    with (run_dir / "metrics.csv").open() as f:
        return list(csv.DictReader(f))


def _summary(run_dir: Path) -> dict:
    return json.loads((run_dir / "summary.json").read_text())


def _eval_rows(run_dir: Path, seed: int) -> list[tuple[int, float]]:
    return sorted((int(r["env_steps"]), float(r["eval_return"])) for r in _csv(run_dir)
                  if r["seed"] == str(seed) and r["eval_return"] not in ("", "nan"))


def _needs_gl():
    reason = render.gl_unavailable()
    if reason:
        pytest.skip(f"no OpenGL backend for offscreen rendering here: {reason}")


def _nonblank(path: Path) -> np.ndarray:
    img = np.asarray(Image.open(path).convert("RGB"), dtype=float)
    assert img.shape[0] > 50 and img.shape[1] > 50, path
    assert img.std() > 10, f"{path} looks blank (pixel std {img.std():.1f})"
    return img


# --- training ------------------------------------------------------------------------------------


def test_compare_trains_one_directory_per_algorithm_with_the_flags(exp):
    out = exp["out"]
    assert [c["run_dir"].name for c in exp["compare_calls"]] == ["retd3_n4", "td3"]
    assert all(not c["resume"] for c in exp["compare_calls"])
    for name, algo, n in (("retd3_n4", "retd3", 4), ("td3", "td3", 2)):
        cfg = json.loads((out / name / "config.json").read_text())
        assert (cfg["algo"], cfg["n_critics"]) == (algo, n)
        # The pass-through flags reached the runner.
        assert cfg["seeds"] == [0, 1] and cfg["num_envs"] == 4 and cfg["hidden"] == [16, 16]
        assert cfg["env"] == envs.resolved_config(episode_length=EPISODE) and cfg["total_steps"] == 320 and cfg["batch_size"] == 32
        assert cfg["snapshots"] is True  # on by default in experiments
        s = _summary(out / name)
        assert s["env_steps"] == 320 and [p["eval_return"] for p in s["per_seed"]]
        assert sorted(p.name for p in (out / name / "snapshots").iterdir()) == sorted(
            f"policy_seed{seed}_{steps:010d}.npz" for seed in (0, 1) for steps in (80, 160, 240, 320))


def test_ablate_n_reuses_the_shared_run_and_trains_the_rest(exp):
    # N=4 was already trained by compare into the same --out: skipped, not retrained.
    assert [c["run_dir"].name for c in exp["ablate_calls"]] == ["retd3_n2"]
    assert json.loads((exp["out"] / "retd3_n2" / "config.json").read_text())["n_critics"] == 2


def test_skip_existing_really_skips(exp, monkeypatch, capsys):
    out = exp["out"]
    stamps = {p: p.stat().st_mtime_ns for name in ("retd3_n4", "td3") for p in (out / name).rglob("*") if p.is_file()}
    spy = Spy(runner.run, fail=True)
    monkeypatch.setattr(runner, "run", spy)
    rc = experiments.main(["compare", "--algos", "retd3", "td3", "--out", str(out), *TOY, "--no-plot"])
    assert rc == 0 and spy.calls == []
    printed = capsys.readouterr().out
    assert f"{out / 'retd3_n4'}: skip (finished: summary.json)" in printed
    assert f"{out / 'td3'}: skip (finished: summary.json)" in printed
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps  # nothing in the runs was touched


def test_a_directory_of_another_config_is_refused(exp, monkeypatch, capsys):
    spy = Spy(runner.run, fail=True)
    monkeypatch.setattr(runner, "run", spy)
    argv = ["compare", "--algos", "retd3", "td3", "--out", str(exp["out"]), *TOY, "--total-steps", "400"]
    assert experiments.main(argv) == 2 and spy.calls == []
    err = capsys.readouterr().err
    assert "--total-steps: directory has 320, experiment asks for 400" in err


def test_env_configs_compare_leaf_by_leaf_also_for_runs_that_saved_only_overrides(exp):
    run_dir = exp["out"] / "td3"
    cfg = json.loads((run_dir / "config.json").read_text())
    assert cfg["env"] == envs.resolved_config(episode_length=40)  # stored whole
    assert experiments.run_state(run_dir, cfg) == "done"
    older = dict(cfg, env={"episode_length": 40})  # how runs before 2026-12-15 stored it
    # ... under the MJX model of then, which an experiment asks for with newton2_soft
    cheap = dict(cfg, env=envs.resolved_config(cfg["env"], **envs.NAMED_CONFIGS["newton2_soft"]))
    assert experiments._differences(older, cheap) == []
    assert sorted(d.split(" = ")[0] for d in experiments._differences(older, cfg)) == [
        f"--env-config: directory has {k}" for k in ("contact.solref", "solver.iterations", "solver.ls_iterations")]
    other = dict(cheap, env=envs.resolved_config(cheap["env"], reward={"velocity_cap": 0.3}))
    cap = cfg["env"]["reward"]["velocity_cap"]
    assert experiments._differences(older, other) == [f"--env-config: directory has reward.velocity_cap = {cap!r}, asked for 0.3"]
    broken = dict(cfg, env={"no_such_key": 1})
    (message,) = experiments._differences(broken, cfg)
    assert message.startswith("--env-config: the directory's env config is no longer valid") and "no_such_key" in message


def test_cut_off_runs_resume_or_restart(exp, tmp_path, monkeypatch):
    out = tmp_path / "exp"
    # td3: cut off after its checkpoint (summary.json missing) -> resumed with its own config;
    # retd3_n4: cut off before any checkpoint (config.json only) -> cleared and started again.
    shutil.copytree(exp["out"] / "td3", out / "td3")
    (out / "td3" / "summary.json").unlink()
    (out / "retd3_n4").mkdir(parents=True)
    shutil.copy(exp["out"] / "retd3_n4" / "config.json", out / "retd3_n4" / "config.json")
    (out / "retd3_n4" / "metrics.csv").write_text("env_steps,seed\n20,0\n")
    saved = json.loads((out / "td3" / "config.json").read_text())

    calls = []

    def fake_run(cfg, run_dir, resume=False):
        run_dir = Path(run_dir)
        calls.append((run_dir.name, resume, dict(cfg), sorted(p.name for p in run_dir.iterdir()) if run_dir.exists() else []))
        return {"env_steps": cfg["total_steps"]}

    monkeypatch.setattr(runner, "run", fake_run)
    rc = experiments.main(["compare", "--algos", "retd3", "td3", "--out", str(out), *TOY, "--no-plot"])
    assert rc == 0
    (n1, resume1, cfg1, files1), (n2, resume2, cfg2, files2) = calls
    assert (n1, resume1) == ("retd3_n4", False) and files1 == []  # the stale partial run is gone
    assert (n2, resume2) == ("td3", True) and cfg2 == saved


def test_unknown_algorithm_is_refused_before_anything_trains(tmp_path, monkeypatch, capsys):
    spy = Spy(runner.run, fail=True)
    monkeypatch.setattr(runner, "run", spy)
    rc = experiments.main(["compare", "--algos", "retd3", "nosuchalgo", "--out", str(tmp_path / "e"), *TOY])
    assert rc == 2 and spy.calls == []
    assert "nosuchalgo" in capsys.readouterr().err
    assert not (tmp_path / "e").exists()


def test_dry_run_lists_the_plan(exp, capsys):
    rc = experiments.main(["ablate-n", "--n-values", "2", "3", "4", "--out", str(exp["out"]), *TOY, "--dry-run"])
    assert rc == 0
    lines = capsys.readouterr().out.splitlines()
    assert any(l.endswith("retd3_n2: skip (finished: summary.json)") for l in lines)
    assert any(l.endswith("retd3_n3: train") for l in lines)
    assert not (exp["out"] / "retd3_n3").exists()


# --- tables ----------------------------------------------------------------------------------------


def test_compare_table_has_the_runs_numbers_and_the_papers(exp):
    out = exp["out"]
    table = json.loads((exp["compare"] / "table.json").read_text())
    rows = {r["run"]: r for r in table["rows"]}
    assert set(rows) == {"retd3_n4", "td3"}
    md = (exp["compare"] / "table.md").read_text()
    for name, label, paper_reward in (("retd3_n4", "RE-TD3", 3300), ("td3", "TD3", 2500)):
        s, row = _summary(out / name), rows[name]
        per_seed = [p["eval_return"] for p in s["per_seed"]]
        assert row["label"] == label and row["seeds"] == [0, 1]
        assert row["final_return"]["mean"] == pytest.approx(np.mean(per_seed))
        assert row["final_return"]["mean"] == pytest.approx(s["eval_return"])
        assert row["final_return"]["std"] == pytest.approx(s["eval_return_std"])
        assert row["com_band_m"]["mean"] == pytest.approx(s["eval_com_band"])
        assert row["y_deviation_m"]["mean"] == pytest.approx(s["eval_y_deviation"])
        assert row["paper"]["reward"] == paper_reward
        # The markdown shows the same numbers.
        line = next(l for l in md.splitlines() if l.startswith(f"| {label} |"))
        assert f"{s['eval_return']:.1f} ± {s['eval_return_std']:.1f}" in line
        assert f"{100 * s['eval_com_band']:.2f} ± {100 * s['eval_com_band_std']:.2f}" in line
    assert rows["retd3_n4"]["paper"]["com_band_m"] == 0.02 and rows["td3"]["paper"]["y_deviation_m"] == 0.5


def test_steps_to_converge_definition():
    f = figures.steps_to_converge
    steps = [10, 20, 30, 40, 50]
    assert f(steps, [0, 50, 100, 95, 100]) == 30  # 95 >= 90: stays within 10% from step 30
    assert f(steps, [0, 100, 50, 95, 100]) == 40  # the dip at 30 resets it
    assert f(steps, [0, 10, 20, 30, 100]) == 50  # only the last evaluation
    assert f(steps, [350, 63, 62, 64, 63]) == 10  # never below 90% of the final value
    assert f(steps, [-100, -50, -21, -19, -20]) == 30  # negative final F: threshold F - 0.1|F| = -22
    assert math.isnan(f([], []))


def test_table_steps_to_converge_come_from_metrics_csv(exp):
    table = json.loads((exp["compare"] / "table.json").read_text())
    for row in table["rows"]:
        run_dir = exp["out"] / row["run"]
        want = []
        for seed in (0, 1):
            ev = _eval_rows(run_dir, seed)
            assert [s for s, _ in ev] == [80, 160, 240, 320]
            want.append(figures.steps_to_converge([s for s, _ in ev], [r for _, r in ev]))
        assert row["steps_to_converge"]["per_seed"] == want
        assert row["steps_to_converge"]["mean"] == pytest.approx(np.mean(want))


def test_ablation_table_is_over_n(exp):
    table = json.loads((exp["ablate"] / "table.json").read_text())
    assert table["mode"] == "ablate-n"
    assert [r["n_critics"] for r in table["rows"]] == [2, 4]
    for row in table["rows"]:
        s = _summary(exp["out"] / row["run"])
        assert row["final_return"]["mean"] == pytest.approx(s["eval_return"])
        assert row["paper"]["is_paper_best"] == (row["n_critics"] == 4)
    md = (exp["ablate"] / "table.md").read_text()
    best = max(table["rows"], key=lambda r: r["final_return"]["mean"])["n_critics"]
    assert f"Best N here (highest mean final reward): {best}; the paper's: 4." in md
    data = json.loads((exp["ablate"] / "figure_data.json").read_text())
    assert data["final_return_vs_n"]["n"] == [2, 4]
    assert set(data["reward_vs_steps"]) == {"N=2", "N=4"}


# --- statistics over seeds ------------------------------------------------------------------------


def test_stats_tables_of_the_experiments(exp):
    for folder, reference, other in ((exp["compare"], "RE-TD3", "TD3"), (exp["ablate"], "N=4", "N=2")):
        report = json.loads((folder / "stats.json").read_text())
        assert report["reference"] == reference and report["bootstrap"] == {"reps": 200, "seed": 0, "confidence": 0.95}
        for label, entry in report["learners"].items():
            run_dir = exp["out"] / entry["run"]
            per_seed = [p["eval_return"] for p in _summary(run_dir)["per_seed"]]
            assert entry["per_seed"]["final_return"] == pytest.approx(per_seed)
            iqm = entry["iqm"]["final_return"]
            assert iqm["point"] == pytest.approx(np.mean(per_seed))  # 2 seeds: nothing to trim
            assert min(per_seed) <= iqm["low"] <= iqm["point"] <= iqm["high"] <= max(per_seed)
            # The walking scores exist exactly when the runs record a walking rate.
            records_rate = "eval_walking_rate" in _csv(run_dir)[0]
            assert ("walking_rate" in entry["iqm"]) == records_rate == ("steps_to_walk" in entry["iqm"])
        (verdict,) = report["improvement"]["final_return"].values()
        assert (verdict["a"], verdict["b"]) == (other, reference)
        assert verdict["text"].count(f"P({other} > {reference})") + verdict["text"].count(f"P({reference} > {other})") == 1
        md = (folder / "stats.md").read_text()
        assert f"| {other} | " in md and f"- final evaluation return: {verdict['text']}" in md
        _nonblank(folder / "iqm_intervals.png")
        _nonblank(folder / "performance_profiles.png")


def _write_run(run_dir: Path, algo: str, n_critics: int, returns: list[float], rates: dict[int, list[float]] | None,
               rate_in_summary: bool = True) -> Path:
    """A finished run's config.json, summary.json and metrics.csv (evaluations at the steps of
    `rates`, each with every seed's walking rate; None: a run without walking rates)."""
    run_dir.mkdir(parents=True)
    seeds = list(range(len(returns)))
    (run_dir / "config.json").write_text(json.dumps({"algo": algo, "n_critics": n_critics, "seeds": seeds}))
    steps = sorted(rates) if rates else [1000, 2000, 3000]
    per_seed = [{"eval_return": r} for r in returns]
    if rates and rate_in_summary:
        for p, rate in zip(per_seed, rates[steps[-1]]):
            p["eval_walking_rate"] = rate
    (run_dir / "summary.json").write_text(json.dumps({"env_steps": steps[-1], "wall_clock_s": 1.0, "per_seed": per_seed}))
    with (run_dir / "metrics.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_steps", "seed", "eval_return"] + (["eval_walking_rate"] if rates else []))
        for step in steps:
            for seed in seeds:
                w.writerow([step, seed, returns[seed]] + ([rates[step][seed]] if rates else []))
    return run_dir


def test_stats_tables_the_gait_lower_is_better(tmp_path):
    # TD3's seeds keep a 2 cm COM band and 0.1 m of drift, RE-TD3's 4 cm and 0.5 m: TD3 is better on both.
    # RE-TD3 walks farther (8 m against 6 m): farther is better.
    runs = []
    for name, algo, n, band, y, x in (("retd3_n4", "retd3", 4, 0.04, 0.5, 8.0), ("td3", "td3", 2, 0.02, 0.1, 6.0)):
        run = _write_run(tmp_path / "exp" / name, algo, n, [100.0 + i for i in range(6)], None)
        summary = json.loads((run / "summary.json").read_text())
        for i, p in enumerate(summary["per_seed"]):
            p.update(eval_com_band=band + 0.001 * i, eval_y_deviation=y + 0.01 * i, eval_forward_distance=x + 0.1 * i)
        (run / "summary.json").write_text(json.dumps(summary))
        runs.append(run)
    out = tmp_path / "stats"
    assert experiments.main(["stats", "--runs", str(tmp_path / "exp"), "--out", str(out), *BOOTSTRAP]) == 0
    report = json.loads((out / "stats.json").read_text())
    assert report["learners"]["TD3"]["per_seed"]["com_band"] == pytest.approx([2.0 + 0.1 * i for i in range(6)])
    for key in ("com_band", "y_deviation"):
        verdict = report["improvement"][key]["TD3"]
        assert verdict["better"] == "TD3" and verdict["p"]["point"] == 1.0
    assert report["improvement"]["forward_distance"]["TD3"]["better"] == "RE-TD3"
    assert report["learners"]["RE-TD3"]["per_seed"]["forward_distance"] == pytest.approx([8.0 + 0.1 * i for i in range(6)])
    md = (out / "stats.md").read_text()
    assert "| forward distance (m) IQM [95 % CI] | COM band (cm) IQM [95 % CI] | max \\|y\\| (m) IQM [95 % CI] |" in md
    assert "- COM band (cm): TD3 > RE-TD3: P(TD3 > RE-TD3) = 1.00" in md
    assert "for env steps to walk, COM band (cm), max |y| (m): lower" not in md  # no walking rate: no such column
    assert "for COM band (cm), max |y| (m): lower" in md


def test_stats_command_on_known_runs(tmp_path, capsys):
    # RE-TD3: seeds 0-6 walk from 2,000 env steps, seeds 7-9 never (rate 0.5); TD3 dominates it
    # on every score; SAC has RE-TD3's returns, in another order, and no walking rate.
    retd3_rates = {1000: [0.2] * 10, 2000: [0.95] * 7 + [0.5] * 3, 3000: [1.0] * 7 + [0.5] * 3}
    runs = [
        _write_run(tmp_path / "exp" / "retd3_n4", "retd3", 4, [100.0 + i for i in range(10)], retd3_rates),
        _write_run(tmp_path / "exp" / "td3", "td3", 2, [200.0 + i for i in range(10)],
                   {s: [1.0] * 10 for s in (1000, 2000, 3000)}, rate_in_summary=False),  # metrics.csv only
        _write_run(tmp_path / "exp" / "sac", "sac", 2, [109.0 - i for i in range(10)], None),
    ]
    out = tmp_path / "stats"
    rc = experiments.main(["stats", "--runs", str(tmp_path / "exp"), "--out", str(out), "--all-pairs", *BOOTSTRAP])
    assert rc == 0
    report = json.loads((out / "stats.json").read_text())
    assert report["reference"] == "RE-TD3"
    re, td3, sac = (report["learners"][k] for k in ("RE-TD3", "TD3", "SAC"))
    assert re["iqm"]["final_return"]["point"] == pytest.approx(104.5)  # mean of 102..107
    assert re["iqm"]["walking_rate"]["point"] == pytest.approx((0.5 + 5 * 1.0) / 6)
    assert re["per_seed"]["steps_to_walk"] == [2000.0] * 7 + [None] * 3  # null: never walked
    assert re["walked"] == 7 and re["iqm"]["steps_to_walk"]["censored"] == 3
    # Censored at the budget, 3,000: the middle six of [2000 x 7, 3000 x 3] are [2000 x 5, 3000].
    assert re["iqm"]["steps_to_walk"]["point"] == pytest.approx((5 * 2000 + 3000) / 6)
    assert td3["per_seed"]["walking_rate"] == [1.0] * 10 and td3["per_seed"]["steps_to_walk"] == [1000.0] * 10
    assert set(sac["iqm"]) == {"final_return"}
    imp = report["improvement"]
    for key in ("final_return", "steps_to_walk"):
        assert imp[key]["TD3"]["p"] == {"point": 1.0, "low": 1.0, "high": 1.0} and imp[key]["TD3"]["better"] == "TD3"
    # Walking rates 1.0 x 10 against 1.0 x 7 and 0.5 x 3: ties count half, (7 / 2 + 3) / 10.
    assert imp["walking_rate"]["TD3"]["p"]["point"] == pytest.approx(0.65) and imp["walking_rate"]["TD3"]["better"] == "TD3"
    assert imp["final_return"]["SAC"]["p"]["point"] == 0.5 and imp["final_return"]["SAC"]["better"] is None
    assert set(imp["walking_rate"]) == {"TD3"}  # SAC has no walking rate
    pairs = {(v["a"], v["b"]): v for v in report["pairs"]["final_return"]}
    assert set(pairs) == {("RE-TD3", "SAC"), ("RE-TD3", "TD3"), ("SAC", "TD3")}  # the runs' order: by name
    assert pairs[("SAC", "TD3")]["better"] == "TD3" and pairs[("SAC", "TD3")]["p"]["point"] == 0.0
    assert pairs[("SAC", "TD3")]["text"] == "TD3 > SAC: P(TD3 > SAC) = 1.00 [1.00, 1.00] (95 % CI, 10 vs 10 seeds)"
    md = (out / "stats.md").read_text()
    iqm_table, improvement_table = md.split("P(learner > RE-TD3)")
    rows = {l.split(" | ")[0][2:]: l for l in iqm_table.splitlines() if l.startswith("| ")}
    assert rows["RE-TD3"].startswith("| RE-TD3 | 10 | 3,000 | 104 [")
    assert "| ≥ 2,167 [" in rows["RE-TD3"] and rows["RE-TD3"].endswith("(7/10) |")  # a lower bound
    assert rows["SAC"].startswith("| SAC | 10 | 3,000 | 104 [") and rows["SAC"].endswith("| n/a | n/a |")
    rows = {l.split(" | ")[0][2:]: l for l in improvement_table.splitlines() if l.startswith("| ")}
    assert "RE-TD3" not in rows
    assert rows["TD3"].startswith("| TD3 | 1.00 [1.00, 1.00] **TD3** | 0.65 [")
    assert rows["TD3"].endswith("**TD3** | 1.00 [1.00, 1.00] **TD3** |")
    assert rows["SAC"].startswith("| SAC | 0.50 [") and rows["SAC"].endswith("not separated | n/a | n/a |")
    assert "- final evaluation return: TD3 > SAC: P(TD3 > SAC)" in md  # a pair without the reference
    assert md in capsys.readouterr().out
    _nonblank(out / "iqm_intervals.png")
    _nonblank(out / "performance_profiles.png")
    profile = report["performance_profiles"]["final_return"]
    assert profile["profiles"]["TD3"]["fraction"][0] == 1.0 and profile["profiles"]["RE-TD3"]["fraction"][-1] == 0.0
    # Another reference, as labelled in the tables.
    rc = experiments.main(["stats", "--runs", *map(str, runs), "--out", str(tmp_path / "s2"), "--reference", "SAC",
                           *BOOTSTRAP])
    assert rc == 0 and set(json.loads((tmp_path / "s2" / "stats.json").read_text())["improvement"]["final_return"]) == {
        "RE-TD3", "TD3"}


@pytest.mark.parametrize("args, message", [
    (["--reference", "PPO"], "--reference 'PPO': not one of the runs' labels ['RE-TD3']"),
    (["--bootstrap-reps", "0"], "--bootstrap-reps: bootstrap reps must be a positive integer"),
    (["--bootstrap-seed", "-1"], "--bootstrap-seed: bootstrap seed must be an integer in"),
])
def test_stats_command_refuses_bad_flags(tmp_path, capsys, args, message):
    run = _write_run(tmp_path / "retd3_n4", "retd3", 4, [1.0, 2.0], None)
    assert experiments.main(["stats", "--runs", str(run), "--out", str(tmp_path / "s"), *args]) == 2
    assert message in capsys.readouterr().err


# --- the tuning budget ------------------------------------------------------------------------------


def _write_tuned(run_dir: Path, algo: str, lr: float, returns: list[float], rates: list[float], n_critics: int = 2,
                 critic_lr: float | None = None) -> Path:
    """A finished run at learning rate `lr` (PPO: actor_lr alone) whose final evaluation gave each
    seed `returns` and walking `rates`, evaluated at 1,000-3,000 env steps."""
    _write_run(run_dir, algo, n_critics, returns, {1000: [0.0] * len(rates), 2000: [0.0] * len(rates), 3000: rates})
    config = json.loads((run_dir / "config.json").read_text())
    config["actor_lr"] = lr
    config["critic_lr"] = lr if critic_lr is None else critic_lr
    if algo == "ppo" and critic_lr is None:
        config["critic_lr"] = 3e-4  # unused by PPO: its one rate is actor_lr
    (run_dir / "config.json").write_text(json.dumps(config))
    return run_dir


def test_tune_plans_one_run_per_algorithm_and_rate():
    args = experiments.parser().parse_args(["tune", "--out", "x", "--algos", "retd3", "ppo", "--learning-rates",
                                            "1e-4", "1e-3", *TOY])
    planned = dict(experiments.plan(args))
    assert list(planned) == ["retd3_n4_lr1e-4", "retd3_n4_lr1e-3", "ppo_lr1e-4", "ppo_lr1e-3"]
    assert planned["retd3_n4_lr1e-3"]["actor_lr"] == planned["retd3_n4_lr1e-3"]["critic_lr"] == 1e-3
    assert planned["ppo_lr1e-4"]["actor_lr"] == 1e-4
    assert not planned["retd3_n4_lr1e-4"]["snapshots"]  # no gait figures to draw
    assert planned["ppo_lr1e-4"]["num_envs"] == 4 and planned["ppo_lr1e-4"]["seeds"] == [0, 1]


def test_a_shared_flag_goes_to_the_learners_that_read_it():
    args = experiments.parser().parse_args(["compare", "--out", "x", "--algos", "td3", "ppo", *TOY,
                                            "--ppo-clip-eps", "0.3", "--critic-lr", "1e-3"])
    planned = dict(experiments.plan(args))
    assert planned["td3"]["batch_size"] == 32 and planned["td3"]["critic_lr"] == 1e-3
    assert planned["td3"]["ppo_clip_eps"] == config.defaults()["ppo_clip_eps"]
    assert planned["ppo"]["ppo_clip_eps"] == 0.3
    assert planned["ppo"]["critic_lr"] == config.PARALLEL_CRITIC_LR  # PPO's one rate is --actor-lr
    # ... and one that none of them reads, or an --algo-config key its learner ignores, is refused
    for argv, message in [(["--algos", "ppo", "--critic-lr", "1e-3"], "--critic-lr is read by none"),
                          (["--algos", "td3", "--algo-config", '{"td3": {"alpha": 0.1}}'], "--alpha is read only by sac")]:
        with pytest.raises(experiments.ExperimentError, match=message):
            experiments.plan(experiments.parser().parse_args(["compare", "--out", "x", *argv]))


@pytest.mark.parametrize("args, message", [
    (["--actor-lr", "1e-3"], "--actor-lr: tune sets the learning rates itself (--learning-rates)"),
    (["--learning-rates", "1e-3", "0"], "--learning-rates: every rate must be positive"),
    (["--learning-rates", "1e-3", "0.001"], "two runs would share the directory 'td3_lr1e-3'"),
])
def test_tune_refuses_bad_flags_before_training(tmp_path, monkeypatch, capsys, args, message):
    monkeypatch.setattr(runner, "run", Spy(runner.run, fail=True))
    assert experiments.main(["tune", "--algos", "td3", "--out", str(tmp_path / "e"), *TOY, *args]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "e").exists()


def test_tune_trains_every_rate_then_tabulates(tmp_path, monkeypatch, capsys):
    # The runner is replaced by one that writes a finished run whose scores follow the rate:
    # TD3 walks best at 1e-3, PPO at the default.
    scores = {("td3", 1e-4): (100.0, 0.0), ("td3", 3e-4): (200.0, 0.25), ("td3", 1e-3): (300.0, 1.0),
              ("ppo", 1e-4): (100.0, 0.5), ("ppo", 3e-4): (150.0, 0.75), ("ppo", 1e-3): (120.0, 0.5)}
    calls = []

    def fake_run(cfg, run_dir, resume=False):
        calls.append(Path(run_dir).name)
        ret, rate = scores[(cfg["algo"], cfg["actor_lr"])]
        _write_tuned(Path(run_dir), cfg["algo"], cfg["actor_lr"], [ret + i for i in range(4)], [rate] * 4)
        return {}

    monkeypatch.setattr(runner, "run", fake_run)
    out = tmp_path / "e"
    assert experiments.main(["tune", "--algos", "td3", "ppo", "--out", str(out), *TOY, "--seeds", "0", "1", "2", "3",
                             *BOOTSTRAP]) == 0
    assert calls == ["td3_lr1e-4", "td3_lr3e-4", "td3_lr1e-3", "ppo_lr1e-4", "ppo_lr3e-4", "ppo_lr1e-3"]
    report = json.loads((out / "figures" / "tune" / "tuning.json").read_text())
    assert report["learners"]["TD3"]["best"] == "1e-3" and report["learners"]["PPO"]["best"] == "3e-4"
    assert report["learners"]["TD3"]["verdicts"]["walking_rate"]["better"] == "TD3 at 1e-3"
    assert report["learners"]["PPO"]["verdicts"] == {}
    assert (out / "figures" / "tune" / "tuning.md").read_text() in capsys.readouterr().out
    _nonblank(out / "figures" / "tune" / "tuning.png")


def test_tune_table_on_known_runs(tmp_path, capsys):
    exp = tmp_path / "exp"
    # RE-TD3: 1e-3 and the default walk alike (rates tie), 1e-3 has the higher returns: it is best,
    # and not separated from the default on the walking rate. Seed 3 of the default run is dropped
    # by --seeds (it was trained with four).
    _write_tuned(exp / "retd3_lr1e-4", "retd3", 1e-4, [50.0, 60.0, 70.0], [0.0, 0.0, 0.0], n_critics=4)
    _write_tuned(exp / "retd3_lr3e-4", "retd3", 3e-4, [100.0, 110.0, 120.0, 999.0], [1.0, 0.5, 1.0, 0.0], n_critics=4)
    _write_tuned(exp / "retd3_lr1e-3", "retd3", 1e-3, [130.0, 140.0, 150.0], [1.0, 1.0, 0.5], n_critics=4)
    _write_tuned(exp / "ppo_lr1e-3", "ppo", 1e-3, [10.0, 20.0, 30.0], [0.25, 0.25, 0.25])
    out = tmp_path / "t"
    rc = experiments.main(["tune-table", "--runs", str(exp), "--seeds", "0", "1", "2", "--out", str(out), *BOOTSTRAP])
    assert rc == 0
    report = json.loads((out / "tuning.json").read_text())
    re = report["learners"]["RE-TD3"]
    assert list(re["rates"]) == ["1e-4", "3e-4", "1e-3"] and re["best"] == "1e-3"
    assert re["rates"]["3e-4"]["per_seed"]["final_return"] == [100.0, 110.0, 120.0]
    assert re["rates"]["1e-3"]["iqm"]["final_return"]["point"] == pytest.approx(140.0)
    assert re["rates"]["1e-3"]["iqm"]["walking_rate"]["point"] == pytest.approx(2.5 / 3)
    assert re["verdicts"]["walking_rate"]["better"] is None  # the same rates, in another order
    assert re["verdicts"]["final_return"]["p"]["point"] == 1.0
    assert report["learners"]["PPO"]["best"] == "1e-3" and report["learners"]["PPO"]["verdicts"] == {}
    assert report["reference"] == "RE-TD3"
    assert report["at_best"]["PPO"]["final_return"]["better"] == "RE-TD3 at 1e-3"  # 130-150 against 10-30
    md = (out / "tuning.md").read_text()
    assert "- walking rate: PPO at 1e-3 and RE-TD3 at 1e-3 not separated" not in md  # 0.25 x 3 against 1, 1, 0.5
    assert "- walking rate: RE-TD3 at 1e-3 > PPO at 1e-3: P(RE-TD3 at 1e-3 > PPO at 1e-3) = 1.00" in md
    assert "| learner | lr 1e-4 | lr 3e-4 (default) | lr 1e-3 |" in md
    assert "| PPO | not run | not run | **0.25 [0.25, 0.25]** |" in md
    assert "- PPO: best at 1e-3; the default was not run." in md
    assert "- RE-TD3: best at 1e-3. evaluation return: RE-TD3 at 1e-3 > RE-TD3 at 3e-4" in md
    _nonblank(out / "tuning.png")


def _cut_off(run_dir: Path, after: int) -> Path:
    """`run_dir` as if killed after its evaluation at `after` env steps: no summary.json, no later rows."""
    (run_dir / "summary.json").unlink()
    rows = _csv(run_dir)
    with (run_dir / "metrics.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(r for r in rows if int(r["env_steps"]) <= after)
    return run_dir


def test_tune_table_scores_cut_off_runs_at_one_budget(tmp_path, capsys):
    # Both runs were evaluated at 1,000 and 2,000 env steps: at 2,000 TD3 walks at 1e-3 (rate 1.0)
    # and not at 1e-4 (0.5). The 1e-3 run was killed after that evaluation; the other finished at 3,000.
    exp = tmp_path / "exp"
    fast = _write_tuned(exp / "td3_lr1e-3", "td3", 1e-3, [5.0, 6.0, 7.0], [0.0] * 3)
    _write_run_rates_at(fast, 2000, [1.0, 1.0, 1.0], returns=[50.0, 60.0, 70.0])
    _cut_off(fast, 2000)
    slow = _write_tuned(exp / "td3_lr1e-4", "td3", 1e-4, [500.0] * 3, [1.0] * 3)
    _write_run_rates_at(slow, 2000, [0.5, 0.5, 0.5], returns=[10.0, 20.0, 30.0])
    # 2,050 is within 5 % of the 2,000 evaluation; without --at-steps the cut-off run is not finished.
    rc = experiments.main(["tune-table", "--runs", str(exp), "--at-steps", "2050", "--out", str(tmp_path / "t"), *BOOTSTRAP])
    assert rc == 0
    report = json.loads((tmp_path / "t" / "tuning.json").read_text())
    td3 = report["learners"]["TD3"]
    assert report["env_steps"] == [2000] and td3["best"] == "1e-3"
    assert td3["rates"]["1e-3"]["per_seed"] == {"final_return": [50.0, 60.0, 70.0], "walking_rate": [1.0, 1.0, 1.0]}
    assert td3["rates"]["1e-4"]["iqm"]["final_return"]["point"] == pytest.approx(20.0)
    assert experiments.main(["tune-table", "--runs", str(exp), "--out", str(tmp_path / "t2"), *BOOTSTRAP]) == 0
    assert f"not finished, left out: {fast}" in capsys.readouterr().out


def _write_run_rates_at(run_dir: Path, step: int, rates: list[float], returns: list[float]) -> None:
    rows = _csv(run_dir)
    for r in rows:
        if int(r["env_steps"]) == step:
            r["eval_walking_rate"], r["eval_return"] = rates[int(r["seed"])], returns[int(r["seed"])]
    with (run_dir / "metrics.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def test_tune_table_refuses_unequal_or_off_axis_runs(tmp_path, capsys):
    a = _write_tuned(tmp_path / "a", "td3", 1e-4, [1.0, 2.0, 3.0], [0.0] * 3)
    b = _write_tuned(tmp_path / "b", "td3", 1e-3, [1.0, 2.0, 3.0, 4.0], [0.0] * 4)
    c = _write_tuned(tmp_path / "c", "td3", 1e-3, [1.0, 2.0, 3.0], [0.0] * 3, critic_lr=3e-4)
    d = _write_tuned(tmp_path / "d", "td3", 1e-4, [1.0, 2.0, 3.0], [0.0] * 3)
    e = _cut_off(_write_tuned(tmp_path / "e", "sac", 1e-3, [1.0, 2.0, 3.0], [0.0] * 3), 2000)
    f = _write_tuned(tmp_path / "f", "sac", 1e-3, [1.0, 2.0, 3.0], [0.0] * 3)
    summary = json.loads((f / "summary.json").read_text())
    (f / "summary.json").write_text(json.dumps(dict(summary, env_steps=2000)))
    for runs, extra, message in (
            ([a, e], ["--at-steps", "3000"], f"{e}: its last evaluation by 3,000 env steps is at 2,000; it stopped too early"),
            ([a, f], [], f"unequal budgets: {f} stopped at 2,000 env steps, others ran to 3,000"),
            ([a], ["--at-steps", "0"], "--at-steps: must be positive"),
            ([a, b], [], "unequal budgets: " + str(b) + " has seeds [0, 1, 2, 3]"),
            ([a, b], ["--seeds", "0", "3"], f"{a}: no seed 3 (it has [0, 1, 2])"),
            ([a, c], [], f"{c}: actor rate 1e-3 and critic rate 3e-4 differ"),
            ([a, d], [], f"two runs of TD3 at learning rate 1e-4: {a} and {d}")):
        rc = experiments.main(["tune-table", "--runs", *map(str, runs), "--out", str(tmp_path / "t"), *extra, *BOOTSTRAP])
        assert rc == 2
        assert message in capsys.readouterr().err


# --- Q-estimation bias from the runs' checkpoints ----------------------------------------------------


def test_q_bias_of_the_runs_checkpoints(exp, tmp_path, capsys):
    from retd3_jax import q_bias

    # The restored policy rolled out from the evaluation's keys is the final evaluation's episode.
    run = q_bias.RunAgents(exp["out"] / "retd3_n4")
    try:
        assert run.steps() == [320]
        agent = run.agent(320)
        traj = jax.jit(q_bias.make_rollout(run.env, EPISODE))(agent.deployed_actor(), run.keys(1).reshape(-1, 2))
    finally:
        run.close()
    fe = np.load(exp["out"] / "retd3_n4" / "final_eval.npz")
    np.testing.assert_allclose(np.asarray(traj.reward).sum(-1), fe["returns"][:, 0], rtol=1e-4)
    np.testing.assert_array_equal(np.asarray(traj.alive).sum(-1), fe["lengths"][:, 0])

    out = tmp_path / "bias"
    assert q_bias.main([str(exp["out"] / "retd3_n4"), str(exp["out"] / "td3"), "--out", str(out),
                        "--tail", "extend", "--tolerance", "0.5"]) == 0
    results = json.loads((out / "q_bias.json").read_text())
    assert [(r["algo"], r["n_critics"]) for r in results] == [("retd3", 4), ("td3", 2)]
    for r in results:
        assert r["horizon"] == 69 and r["rollout_length"] == EPISODE + 69 - 1 and r["episodes"] == 1
        (c,) = r["checkpoints"]
        # Every alive state of the evaluated episode is measured (the tail rolls on past it).
        lengths = np.load(Path(r["run"]) / "final_eval.npz")["lengths"][:, 0]
        assert c["env_steps"] == 320 and c["states"] >= lengths.sum() > 0
        for p in c["per_seed"]:
            critics = [p["bias"][f"critic_{i}"] for i in range(r["n_critics"])]
            assert p["bias"]["mean"] == pytest.approx(np.mean(critics), abs=1e-4)
            assert p["bias"]["target"] <= p["bias"]["mean"] + 1e-6  # a pair's min is below the ensemble mean
    table = (out / "q_bias.md").read_text()
    assert "| RE-TD3 (N=4) | 320 | 2 |" in table
    verdicts = table.split("Less biased at the last checkpoint than TD3")[1].strip().splitlines()[2:]
    assert len(verdicts) == 1 and "RE-TD3 (N=4)" in verdicts[0] and "(95 % CI, 2 vs 2 seeds)" in verdicts[0]
    _nonblank(out / "q_bias.png")

    # Runs measured apart (one per machine, say) make the same table once merged.
    parts = [tmp_path / "a.json", tmp_path / "b.json"]
    for part, result in zip(parts, results):
        part.write_text(json.dumps([result]))
    assert q_bias.main(["--merge", *map(str, parts), "--out", str(tmp_path / "merged")]) == 0
    assert json.loads((tmp_path / "merged" / "q_bias.json").read_text()) == results
    assert (tmp_path / "merged" / "q_bias.md").read_text() == (out / "q_bias.md").read_text()
    parts[1].write_text(json.dumps([{**results[1], "tail": "truncate"}]))
    assert q_bias.main(["--merge", *map(str, parts), "--out", str(tmp_path / "mixed")]) == 2
    assert "differ in tail (extend, truncate)" in capsys.readouterr().err
    parts[1].write_text(json.dumps({"runs": []}))
    assert q_bias.main(["--merge", str(parts[1]), "--out", str(tmp_path / "mixed")]) == 2
    assert "not a q_bias.json" in capsys.readouterr().err


# --- figure data -----------------------------------------------------------------------------------


def test_curve_data_equals_metrics_csv(exp):
    data = json.loads((exp["compare"] / "figure_data.json").read_text())
    assert data["runs"] == {"RE-TD3": str(exp["out"] / "retd3_n4"), "TD3": str(exp["out"] / "td3")}
    for label, name in (("RE-TD3", "retd3_n4"), ("TD3", "td3")):
        rows = _csv(exp["out"] / name)
        evals = [r for r in rows if r["eval_return"] not in ("", "nan")]
        steps = sorted({int(r["env_steps"]) for r in evals})
        curve = data["reward_vs_steps"][label]
        assert curve["env_steps"] == steps
        for i, s in enumerate(steps):
            vals = [float(r["eval_return"]) for r in evals if int(r["env_steps"]) == s]
            assert len(vals) == 2
            assert curve["mean"][i] == pytest.approx(np.mean(vals))
            assert curve["std"][i] == pytest.approx(np.std(vals))
        t = data["reward_vs_time"][label]
        assert t["wall_time"] == pytest.approx([np.mean([float(r["wall_time"]) for r in evals if int(r["env_steps"]) == s])
                                                for s in steps])
        assert t["mean"] == curve["mean"]
        assert np.all(np.diff(t["wall_time"]) > 0)


def test_episode_traces_equal_final_eval(exp):
    data = json.loads((exp["compare"] / "figure_data.json").read_text())
    for label, name in (("RE-TD3", "retd3_n4"), ("TD3", "td3")):
        fe = np.load(exp["out"] / name / "final_eval.npz")
        alive = fe["alive"][0, 0] > 0
        for metric in ("com_height", "y_deviation"):
            trace = data[metric][label]
            assert trace["seed"] == 0 and trace["episode"] == 0
            np.testing.assert_allclose(trace["value"], fe[f"metric_{metric}"][0, 0][alive], rtol=1e-6)
            assert trace["time_s"][0] == pytest.approx(0.02) and len(trace["time_s"]) == alive.sum()
        # The COM height is a real height, and the trace moves.
        assert 0.25 < np.mean(data["com_height"][label]["value"]) < 0.6
        assert np.ptp(data["com_height"][label]["value"]) > 1e-3
        band = data["com_band"][label]
        assert band["mean"] == pytest.approx(_summary(exp["out"] / name)["eval_com_band"])


def test_pngs_exist_and_are_not_blank(exp):
    for folder, names in ((exp["compare"], ["reward_vs_steps", "reward_vs_time", "com_height", "com_band", "y_deviation"]),
                          (exp["ablate"], ["reward_vs_steps", "reward_vs_time", "com_height", "com_band",
                                           "y_deviation", "final_return_vs_n"])):
        for n in names:
            _nonblank(folder / f"{n}.png")


# --- plot --------------------------------------------------------------------------------------------


def test_plot_redraws_the_same_numbers_from_run_directories(exp, tmp_path, monkeypatch):
    spy = Spy(runner.run, fail=True)
    monkeypatch.setattr(runner, "run", spy)
    out = tmp_path / "figs"
    rc = experiments.main(["plot", "--runs", str(exp["out"] / "retd3_n4"), str(exp["out"] / "td3"),
                           "--out", str(out), "--no-render", *BOOTSTRAP])
    assert rc == 0 and spy.calls == []
    assert json.loads((out / "table.json").read_text()) == json.loads((exp["compare"] / "table.json").read_text())
    # The bootstrap is seeded: the same intervals, to the last digit.
    assert (out / "stats.json").read_text() == (exp["compare"] / "stats.json").read_text()
    redrawn = json.loads((out / "figure_data.json").read_text())
    original = json.loads((exp["compare"] / "figure_data.json").read_text())
    assert redrawn["reward_vs_steps"] == original["reward_vs_steps"]
    _nonblank(out / "reward_vs_steps.png")
    assert not (out / "gait").exists()


def test_plot_of_a_whole_directory_picks_the_mode(exp, tmp_path):
    # Three runs of two algorithms -> compare, RE-TD3 runs told apart by N.
    rc = experiments.main(["plot", "--runs", str(exp["out"]), "--out", str(tmp_path / "all"), "--no-render", *BOOTSTRAP])
    assert rc == 0
    table = json.loads((tmp_path / "all" / "table.json").read_text())
    assert table["mode"] == "compare"
    assert sorted(r["label"] for r in table["rows"]) == ["RE-TD3 (N=2)", "RE-TD3 (N=4)", "TD3"]
    # Two N of one algorithm -> ablate-n; default output beside the runs.
    for name in ("retd3_n2", "retd3_n4"):
        shutil.copytree(exp["out"] / name, tmp_path / "copy" / name)
    rc = experiments.main(["plot", "--runs", str(tmp_path / "copy" / "retd3_n2"), str(tmp_path / "copy" / "retd3_n4"),
                           "--no-render", *BOOTSTRAP])
    assert rc == 0
    table = json.loads((tmp_path / "copy" / "figures" / "ablate-n" / "table.json").read_text())
    assert table["mode"] == "ablate-n" and [r["n_critics"] for r in table["rows"]] == [2, 4]


# --- gait snapshots and video -----------------------------------------------------------------------


def test_gait_filmstrips_show_the_evaluated_snapshots(exp):
    _needs_gl()
    data = json.loads((exp["compare"] / "figure_data.json").read_text())
    for label, name in (("RE-TD3", "retd3_n4"), ("TD3", "td3")):
        gait = data["gait"][label]
        assert gait["seed"] == 0
        evals = dict(_eval_rows(exp["out"] / name, 0))
        assert sorted(map(int, gait["snapshots"])) == [80, 320]  # 2 spread over 80..320
        for steps, info in gait["snapshots"].items():
            path = Path(info["path"])
            assert path == exp["compare"] / "gait" / name / f"gait_{int(steps):010d}.png"
            # The rollout drawn is the evaluation episode of that snapshot (eval_episodes 1).
            assert info["episode_return"] == pytest.approx(evals[int(steps)], rel=1e-3)
            img = _nonblank(path)
            w = render.DEFAULT_SIZE[0]
            assert img.shape[1] == FRAMES * w
            top = img.shape[0] - render.DEFAULT_SIZE[1] - 16  # title above, labels below
            first, last = img[top:top + 200, :w], img[top:top + 200, (FRAMES - 1) * w:]
            assert np.abs(first - last).mean() > 0.5, "the robot did not move between the first and last frame"
    ab = json.loads((exp["ablate"] / "figure_data.json").read_text())["gait"]
    assert set(ab) == {"N=2", "N=4"} and all(len(g["snapshots"]) == 1 and "video" not in g for g in ab.values())


def test_rollout_video_is_the_final_evaluation_episode(exp):
    _needs_gl()
    data = json.loads((exp["compare"] / "figure_data.json").read_text())
    for label, name in (("RE-TD3", "retd3_n4"), ("TD3", "td3")):
        video = data["gait"][label]["video"]
        fe = np.load(exp["out"] / name / "final_eval.npz")
        assert video["episode_return"] == pytest.approx(float(fe["returns"][0, 0]), rel=1e-3)
        assert video["episode_length"] == int(fe["lengths"][0, 0])
        path = Path(video["path"])
        assert path.parent == exp["compare"] / "gait" / name and path.suffix in (".mp4", ".gif")
        expected_frames = len(range(0, video["episode_length"] + 1, 2))
        assert video["frames"] == expected_frames
        if path.suffix == ".gif":
            with Image.open(path) as gif:
                frames = [np.asarray(f.convert("RGB"), float) for f in ImageSequence.Iterator(gif)]
            assert len(frames) == expected_frames
            assert frames[0].std() > 10 and np.abs(frames[0] - frames[-1]).mean() > 0.5
        else:
            assert path.stat().st_size > 1000


def test_write_video_falls_back_to_gif_without_ffmpeg(tmp_path, monkeypatch):
    monkeypatch.setattr(render.shutil, "which", lambda name: None)
    frames = [np.full((24, 32, 3), v, np.uint8) for v in (0, 120, 240)]
    path = render.write_video(frames, tmp_path / "v", fps=25)
    assert path == tmp_path / "v.gif"
    with Image.open(path) as gif:
        got = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(gif)]
    assert [int(g.mean()) for g in got] == [0, 120, 240]


# --- curves of runs in progress or of metrics files ------------------------------------------------

EVAL_COLUMNS = ["env_steps", "seed", "episode_return", "eval_return", "eval_walking_rate"]


def _write_metrics(path: Path, rows: list[list]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(EVAL_COLUMNS)
        w.writerows(rows)
    return path


WALK = [0.9375]  # walking rate: 15 of 16 episodes walked, at least 90 %
DRIFT = [0.875]  # 14 of 16: short of 90 %


def test_curves_pool_sources_and_count_walking_seeds(tmp_path, capsys):
    a = _write_metrics(tmp_path / "a.csv", [[500, 0, 10.0, "", ""],  # a report without an evaluation
                                            [1000, 0, 20.0, 100.0, *WALK], [1000, 1, 21.0, 300.0, *DRIFT],
                                            [2000, 0, 30.0, 400.0, *WALK], [2000, 1, 31.0, 500.0, *WALK]])
    b = _write_metrics(tmp_path / "b.csv", [[1000, 0, 5.0, 200.0, *WALK]])  # seed 0 again: another agent
    c = _write_metrics(tmp_path / "c.csv", [[1000, 0, 5.0, 50.0, 0.0]])  # no episode walked
    out = tmp_path / "figs" / "curves.png"
    rc = experiments.main(["curves", "--series", f"pooled={a},{b}", str(c), "--out", str(out)])
    assert rc == 0
    data = json.loads(out.with_suffix(".json").read_text())
    assert list(data) == ["pooled", "c"]  # the default label is the file's stem
    pooled = data["pooled"]
    assert pooled["env_steps"] == [1000, 2000] and pooled["n_seeds"] == [3, 2] and pooled["walking"] == [2, 2]
    assert pooled["mean"] == pytest.approx([200.0, 450.0])
    assert pooled["std"] == pytest.approx([float(np.std([100, 300, 200])), 50.0])  # population std
    assert [(e["source"], e["seed"]) for e in pooled["per_seed"][0]] == [(0, 0), (0, 1), (1, 0)]
    assert [e["walking_rate"] for e in pooled["per_seed"][0]] == [0.9375, 0.875, 0.9375]
    assert data["c"]["walking"] == [0] and data["c"]["mean"] == [50.0]
    table = out.with_suffix(".md").read_text()
    assert "| pooled | 1,000 | 200 ± 82 | 100, 300, 200 | 2/3 |" in table
    assert "| c | 1,000 | 50 ± 0 | 50 | 0/1 |" in table
    assert table in capsys.readouterr().out
    _nonblank(out)


def test_curves_against_updates_and_wall_clock_sum_each_seeds_updates(tmp_path, capsys):
    columns = ["env_steps", "seed", "eval_return", "eval_walking_rate", "updates", "wall_time"]
    path = tmp_path / "m.csv"
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        w.writerows([[500, 0, "", "", 10, 4.0], [500, 1, "", "", 10, 4.0],  # chunks without an evaluation
                     [1000, 0, 100.0, *WALK, 20, 6.0], [1000, 1, 300.0, *DRIFT, 20, 6.0],
                     [2000, 1, 500.0, *WALK, 40, 9.0], [2000, 0, 400.0, *WALK, 40, 9.0]])
    for x, expected in [("updates", [30.0, 70.0]), ("wall_time", [6.0, 9.0])]:
        out = tmp_path / f"{x}.png"
        assert experiments.main(["curves", "--series", f"run={path}", "--x", x, "--out", str(out)]) == 0
        curve = json.loads(out.with_suffix(".json").read_text())["run"]
        assert curve["x"] == x and curve[x] == pytest.approx(expected)
        assert curve["updates"] == pytest.approx([30.0, 70.0]) and curve["mean"] == pytest.approx([200.0, 450.0])
        _nonblank(out)
    assert "| run | 2,000 | 70 | 450 ± 50 | 400, 500 | 2/2 |" in (tmp_path / "updates.md").read_text()
    assert "| run | 1,000 | 6.0 | 200 ± 100 | 100, 300 | 1/2 |" in (tmp_path / "wall_time.md").read_text()
    # A file without the column cannot be drawn against it; the parser offers what figures can draw.
    old = _write_metrics(tmp_path / "old.csv", [[1000, 0, 1.0, 2.0, *WALK]])
    assert experiments.main(["curves", "--series", str(old), "--x", "updates", "--out", str(tmp_path / "o.png")]) == 2
    assert "(no updates column)" in capsys.readouterr().err
    curves = next(a for a in experiments.parser()._subparsers._group_actions[0].choices["curves"]._actions
                  if a.dest == "x")
    assert curves.choices == list(figures.CURVE_AXES)


def test_curves_of_a_run_still_training_are_its_evaluations(exp, tmp_path):
    running = tmp_path / "running"
    shutil.copytree(exp["out"] / "retd3_n4", running)
    (running / "summary.json").unlink()  # as while it trains
    out = tmp_path / "curves.png"
    assert experiments.main(["curves", "--series", f"RE-TD3={running}", "--out", str(out)]) == 0
    curve = json.loads(out.with_suffix(".json").read_text())["RE-TD3"]
    by_seed = {seed: dict(_eval_rows(running, seed)) for seed in (0, 1)}
    assert curve["env_steps"] == sorted(by_seed[0]) == [80, 160, 240, 320]
    for i, steps in enumerate(curve["env_steps"]):
        returns = [by_seed[seed][steps] for seed in (0, 1)]
        assert [e["eval_return"] for e in curve["per_seed"][i]] == pytest.approx(returns)
        assert curve["mean"][i] == pytest.approx(np.mean(returns))


@pytest.mark.parametrize("args, message", [
    (["--series", "{missing}"], "no metrics.csv"),
    (["--series", "{empty}"], "no evaluations yet"),
    (["--series", "x={empty}", "x={a}"], "given twice"),
    (["--series", "{other}"], "(no seed, eval_return, eval_walking_rate column)"),
    (["--series", "{old}"], "(no eval_walking_rate column)"),
    (["--series", "{a}", "--out", "{tmp}/curves.pdf"], "must end in .png"),
])
def test_curves_refuse_bad_input_with_a_message(tmp_path, capsys, args, message):
    paths = {"missing": tmp_path / "nowhere", "a": _write_metrics(tmp_path / "a.csv", [[1000, 0, 1.0, 2.0, *WALK]]),
             "empty": _write_metrics(tmp_path / "empty.csv", [[500, 0, 10.0, "", ""]]), "tmp": tmp_path,
             "other": tmp_path / "other.csv", "old": tmp_path / "old.csv"}
    paths["other"].write_text("env_steps,loss\n1,2\n")
    # metrics of a run that recorded only means over its episodes: no rate to judge seeds by
    paths["old"].write_text("env_steps,seed,eval_return,eval_length,eval_forward_distance\n1000,0,2.0,600,5.0\n")
    argv = ["curves", *[a.format(**paths) for a in args]]
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "c.png")]
    assert experiments.main(argv) == 2
    assert message in capsys.readouterr().err
