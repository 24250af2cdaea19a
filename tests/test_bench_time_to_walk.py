"""bench/time_to_walk.py: the stop rule, the per-seed results, the summary over seeds and the restart.

A toy learner (a real process writing metrics.csv as train.py does, one report every 0.2 s, each
seed walking from a given env step on) stands in for training where the logic is tested; one real
train.py run at toy size checks that the learners' commands and train.py's files fit together.
"""

from __future__ import annotations

import json
import math
import shlex
import sys
import textwrap
from pathlib import Path

import pytest

from bench import time_to_walk

TOY_LEARNER = textwrap.dedent(
    """
    import argparse, csv, json, os, signal, sys, time
    p = argparse.ArgumentParser()
    for name in ("--metrics", "--cache", "--info", "--log"):
        p.add_argument(name)
    p.add_argument("--seeds", type=int, nargs="+")
    p.add_argument("--pass-at", type=int, nargs="+")  # -1: never walks
    p.add_argument("--total", type=int)
    p.add_argument("--every", type=int)
    a = p.parse_args()
    with open(a.log, "a") as f:
        f.write(json.dumps({"seeds": a.seeds, "cache_files": sorted(os.listdir(a.cache))}) + "\\n")
    open(os.path.join(a.cache, "compiled"), "w").close()
    stopped = []
    signal.signal(signal.SIGTERM, lambda *_: stopped.append(True))
    rows, start, steps, report = [], time.time(), 0, 0
    while steps < a.total and not stopped:
        time.sleep(0.2)
        steps += a.every
        report += 1
        for seed, at in zip(a.seeds, a.pass_at):
            rows.append({"env_steps": steps, "seed": seed, "wall_time": time.time() - start,
                         "steps_per_sec": 10.0 if report == 1 else 2000.0, "updates": 10,
                         "eval_return": 1.0, "eval_walking_rate": 1.0 if 0 <= at <= steps else 0.5})
        with open(a.metrics + ".tmp", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        os.replace(a.metrics + ".tmp", a.metrics)
    with open(a.info, "w") as f:
        json.dump({"device": "toy", "peak_bytes_in_use": 2**30}, f)
    with open(a.log, "a") as f:
        f.write(json.dumps({"stopped_at": steps, "by_signal": bool(stopped)}) + "\\n")
    sys.exit(130 if stopped else 0)
    """
)


@pytest.fixture
def toy(tmp_path, monkeypatch):
    """Registers the learner "toy" (seed s walks from pass_at[s] env steps on); returns its launch log."""
    script, log = tmp_path / "toy_learner.py", tmp_path / "launches.jsonl"
    script.write_text(TOY_LEARNER)
    pass_at = {0: 300, 1: 500, 3: 200}  # seed 2 never walks

    def build(args, seeds, run_dir, cache, info):
        scale = (args.num_envs or 4) // 4  # with --num-envs 8 every seed walks twice as late
        settings = ["--pass-at", *(str(pass_at.get(s, -1) * scale if s in pass_at else -1) for s in seeds),
                    "--total", str(args.total_steps),
                    "--every", str(args.eval_every)]
        paths = ["--seeds", *map(str, seeds), "--metrics", str(run_dir / "metrics.csv"), "--cache", str(cache),
                 "--info", str(info), "--log", str(log)]
        return settings, paths, [sys.executable, str(script), *settings, *paths]

    monkeypatch.setitem(time_to_walk.LEARNERS, "toy", build)
    return log


def _launches(log: Path) -> list[dict]:
    return [json.loads(line) for line in log.read_text().splitlines()] if log.is_file() else []


def _results(out: Path) -> dict[tuple[str, int], dict]:
    return {(r["mode"], r["seed"]): r for r in time_to_walk.read_results(out)}


def test_a_process_stops_once_all_its_seeds_walk_and_each_seed_gets_its_own_time(tmp_path, toy):
    out = tmp_path / "ttw.jsonl"
    time_to_walk.main(["--out", str(out), "--learners", "toy", "--seeds", "0", "1", "--seeds-per-process", "2",
                       "--total-steps", "5000", "--eval-every", "100"])
    launch, end = _launches(toy)
    assert launch["seeds"] == [0, 1] and launch["cache_files"] == []  # one process, a cold cache
    # stopped by the rule at the first report where seed 1 (the later one) walked, give or take a report
    assert end["by_signal"] and 500 <= end["stopped_at"] <= 800
    results = _results(out)
    first, second = results["cold", 0], results["cold", 1]
    assert (first["env_steps_to_walk"], second["env_steps_to_walk"]) == (300, 500)
    assert (first["updates_to_walk"], second["updates_to_walk"]) == (30, 50)  # 10 per report until then
    assert first["walked"] and second["walked"] and first["stopped"] == "walked" == second["stopped"]
    # launch -> the report on disk, counted from before the process started, so after the run's own clock
    assert 0 < first["walk_run_clock_s"] < first["walk_s"] < second["walk_s"] < first["process_s"]
    assert second["walk_s"] - first["walk_s"] == pytest.approx(second["walk_run_clock_s"] - first["walk_run_clock_s"],
                                                               abs=0.15)
    assert first["env_steps_per_s"] == 2000.0  # the first report (10: it compiled) is left out
    assert first["peak_gpu_bytes"] == 2**30 and first["device"] == "toy" and first["seeds_in_process"] == 2
    assert [e[0] for e in first["evaluations"]] == list(range(100, end["stopped_at"] + 1, 100))
    assert "note" not in first


def test_summary_takes_median_and_range_over_seeds_and_counts_a_seed_that_never_walks(tmp_path, toy, capsys):
    out = tmp_path / "ttw.jsonl"
    summary = time_to_walk.main(["--out", str(out), "--learners", "toy", "--seeds", "0", "1", "2",
                                 "--total-steps", "800", "--eval-every", "100"])
    assert [launch["seeds"] for launch in _launches(toy) if "seeds" in launch] == [[0], [1], [2]]
    results = _results(out)
    never = results["cold", 2]
    assert not never["walked"] and never["walk_s"] is None and never["env_steps_run"] == 800
    assert never["stopped"] is None and never["exit_code"] == 0  # it ran to --total-steps
    (row,) = summary
    assert (row["learner"], row["mode"], row["seeds"], row["walked"]) == ("toy", "cold", 3, 2)
    # 300, 500, never: the median is the middle one; the maximum is none, as one seed never walked
    assert row["env_steps_to_walk"] == {"median": 500, "min": 300, "max": None}
    assert row["walk_s"]["median"] == results["cold", 1]["walk_s"] and row["walk_s"]["max"] is None
    assert row["peak_gpu_gb"] == 1.0
    assert json.loads(out.with_suffix(".summary.json").read_text()) == summary
    table = capsys.readouterr().out
    assert "| toy | default | cold | 2/3 | " in table and "never" in table
    assert time_to_walk.spread([]) == {"median": None, "min": None, "max": None}
    assert time_to_walk.spread([None, None, 4.0]) == {"median": None, "min": 4.0, "max": None}


def test_a_rerun_skips_what_out_holds_and_refuses_other_settings(tmp_path, toy):
    out = tmp_path / "ttw.jsonl"
    common = ["--out", str(out), "--learners", "toy", "--total-steps", "2000", "--eval-every", "100"]
    time_to_walk.main(common + ["--seeds", "0"])
    assert len([x for x in _launches(toy) if "seeds" in x]) == 1
    time_to_walk.main(common + ["--seeds", "0", "3"])  # seed 0 is in --out: only seed 3 runs
    assert [x["seeds"] for x in _launches(toy) if "seeds" in x] == [[0], [3]]
    assert sorted(_results(out)) == [("cold", 0), ("cold", 3)]
    with pytest.raises(SystemExit, match="other settings"):
        time_to_walk.main(["--out", str(out), "--learners", "toy", "--total-steps", "3000", "--eval-every", "100",
                           "--seeds", "0"])
    summary = time_to_walk.main(["--out", str(out), "--summary-only"])
    assert summary[0]["seeds"] == 2 and len(_launches(toy)) == 4  # two launches, each with its end


def test_warm_runs_on_the_cache_its_cold_run_filled(tmp_path, toy):
    out = tmp_path / "ttw.jsonl"
    time_to_walk.main(["--out", str(out), "--learners", "toy", "--seeds", "3", "--total-steps", "2000",
                       "--eval-every", "100", "--warm"])
    cold, warm = (x for x in _launches(toy) if "seeds" in x)
    assert cold["cache_files"] == [] and warm["cache_files"] == ["compiled"]
    results = _results(out)
    assert results["cold", 3]["walked"] and results["warm", 3]["walked"]
    assert results["warm", 3]["env_steps_to_walk"] == 200


def test_a_num_envs_sweep_runs_each_size_apart_and_keeps_them_apart(tmp_path, toy, capsys):
    out = tmp_path / "ttw.jsonl"
    common = ["--out", str(out), "--learners", "toy", "--seeds", "0", "--total-steps", "3000", "--eval-every", "100"]
    summary = time_to_walk.main(common + ["--num-envs", "4", "8"])
    assert len([x for x in _launches(toy) if "seeds" in x]) == 2  # one cold process per size
    assert sorted(p.name for p in (tmp_path / "ttw_runs").iterdir()) == ["toy_n4_seeds0", "toy_n8_seeds0"]
    by_envs = {r["num_envs"]: r for r in time_to_walk.read_results(out)}
    assert by_envs[4]["env_steps_to_walk"] == 300 and by_envs[8]["env_steps_to_walk"] == 600
    assert [(r["num_envs"], r["env_steps_to_walk"]["median"]) for r in summary] == [(4, 300), (8, 600)]
    assert "| toy | 8 | cold | 1/1 |" in capsys.readouterr().out
    time_to_walk.main(common + ["--num-envs", "8", "16"])  # 8 is in --out already: only 16 runs
    assert len([x for x in _launches(toy) if "seeds" in x]) == 3
    # A result written before records carried num_envs is read from its settings.
    assert time_to_walk.envs_of({"settings": ["--algo", "td3", "--num-envs", "512"]}) == 512
    assert time_to_walk.envs_of({"settings": ["--algo", "td3"]}) is None


def test_bad_flags_are_refused_by_name(tmp_path, capsys):
    for bad, flag in ((["--eval-every", "0"], "--eval-every"), (["--walk-rate", "1.5"], "--walk-rate"),
                      (["--seeds", "1", "1"], "--seeds"), (["--num-envs", "512", "512"], "--num-envs"),
                      (["--num-envs", "0"], "--num-envs")):
        with pytest.raises(SystemExit):
            time_to_walk.main(["--out", str(tmp_path / "x.jsonl"), *bad])
        assert flag in capsys.readouterr().err


def test_the_learners_commands_are_valid_for_train_py_and_brax_peer(tmp_path):
    sys.path.insert(0, str(time_to_walk.ROOT))
    import train

    from bench import brax_peer

    ns = type("Args", (), dict(total_steps=1000, eval_every=100, eval_episodes=16, num_envs=64,
                               train_args="--batch-size 256", peer_args="--num-envs 16"))()
    for name in ("retd3", "td3", "sac", "ppo"):
        settings, paths, cmd = time_to_walk.LEARNERS[name](ns, [0, 1], tmp_path / "run", tmp_path / "cache",
                                                           tmp_path / "info.json")
        parsed = train.parser().parse_args(settings + paths)
        assert (parsed.algo, parsed.seeds, parsed.num_envs, parsed.batch_size) == (name, [0, 1], 64, 256)
        assert (parsed.eval_every, parsed.eval_episodes, parsed.compile_cache) == (100, 16, str(tmp_path / "cache"))
        assert cmd[:4] == [sys.executable, "-m", "bench.common", "train"] and cmd[5:] == settings + paths
        assert not any(str(tmp_path) in s for s in settings)  # the settings name no file of this run
    for name, algo in (("brax_ppo", "ppo"), ("brax_sac", "sac")):
        build = time_to_walk.LEARNERS[name]
        settings, paths, cmd = build(ns, [3], tmp_path / "run", tmp_path / "cache", tmp_path / "info.json")
        parsed = brax_peer.parse_args(settings + paths)
        assert (parsed.algo, parsed.settings, parsed.seed, parsed.num_envs_used) == (algo, "playground", 3, 16)
        assert (parsed.walk_eval_every, parsed.eval_episodes, parsed.total_steps) == (100, 16, 1000)
        assert cmd[1:3] == ["-m", "bench.brax_peer"] and build.one_seed_per_process


def test_a_real_train_py_run_at_toy_size(tmp_path):
    out = tmp_path / "ttw.jsonl"
    train_args = ("--buffer-size 2048 --env-config '{\"episode_length\": 50}' --hidden 16 16 --batch-size 24 "
                  "--updates-per-step 6")
    (row,) = time_to_walk.main(["--out", str(out), "--learners", "td3", "--seeds", "0", "--num-envs", "8",
                                "--total-steps", "512", "--eval-every", "256", "--eval-episodes", "2",
                                "--train-args", train_args])
    (r,) = time_to_walk.read_results(out)
    assert r["settings"][-len(shlex.split(train_args)):] == shlex.split(train_args)  # --train-args reach train.py
    assert r["exit_code"] == 0 and r["stopped"] is None and r["env_steps_run"] >= 512  # whole chunks
    assert not r["walked"] and r["walk_s"] is None  # 50-step toy episodes cannot walk 6 m
    assert len(r["evaluations"]) == 2 and r["evaluations"][-1][0] == r["env_steps_run"]
    assert r["env_steps_per_s"] > 0 and math.isfinite(r["env_steps_per_s"])
    assert r["device"] == "cpu" and r["peak_gpu_bytes"] is None
    assert r["num_envs"] == 8 and r["num_envs_run"] == 8  # as asked, and as train.py's config.json says
    assert (row["seeds"], row["walked"]) == (1, 0)
