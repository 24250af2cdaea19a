"""bench/plots.py: each figure reads the JSON its benchmark writes, draws a PNG, and refuses what it cannot read."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from bench import plots

PNG = b"\x89PNG\r\n\x1a\n"


def _write(tmp_path: Path, name: str, data) -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


def _env_throughput(device="NVIDIA H100 80GB HBM3"):
    """bench/env_throughput.py's shape: meta, and per size the env's and raw mjx.step's rates."""
    return {"meta": {"device_kind": device, "device": "cuda:0"},
            "results": [{"num_envs": n, "env": {"control_steps_per_s": 1000.0 * n},
                         "raw": {"control_steps_per_s": 1500.0 * n}} for n in (1024, 4096)]
            + [{"num_envs": 16384, "error": "RESOURCE_EXHAUSTED"}]}


def _csv(png: Path) -> dict[tuple[str, int], float]:
    with png.with_suffix(".csv").open() as f:
        rows = list(csv.DictReader(f))
    assert set(rows[0]) == {"series", "num_envs", "env_steps_per_s", "source_file"}
    return {(r["series"], int(r["num_envs"])): float(r["env_steps_per_s"]) for r in rows}


def test_throughput_reads_all_three_shapes_and_writes_an_exact_csv(tmp_path, capsys):
    env = _write(tmp_path, "env.json", _env_throughput())
    train = _write(tmp_path, "train.json", [{"algo": "retd3", "n_critics": 4, "num_envs": 1024, "env_steps_per_s": 2.5e5,
                                             "device": "NVIDIA H100 80GB HBM3"}])
    brax = _write(tmp_path, "brax.json", {"algo": "brax_sac", "num_envs": 4096, "env_steps_per_s": 123456.5,
                                          "device": "NVIDIA H100 80GB HBM3"})
    out = tmp_path / "plots" / "throughput.png"
    points = plots.main(["throughput", "--out", str(out), str(env), str(train), str(brax)])
    assert out.read_bytes()[:8] == PNG
    assert _csv(out) == {("LaikagoWalk env", 1024): 1.024e6, ("LaikagoWalk env", 4096): 4.096e6,
                         ("raw mjx.step", 1024): 1.536e6, ("raw mjx.step", 4096): 6.144e6,
                         ("ours RE-TD3 N=4 (train)", 1024): 2.5e5, ("Brax SAC (train)", 4096): 123456.5}
    assert len(points) == 6
    printed = capsys.readouterr().out
    assert "skipping LaikagoWalk env at num_envs=16384" in printed and "mixed devices" not in printed


def test_throughput_labels_estimates_overlap_and_merges_series_across_files(tmp_path, capsys):
    brax = _write(tmp_path, "b.json", [{"algo": "brax_ppo", "num_envs": 4096, "env_steps_per_s": 7.0, "estimated": True},
                                       {"algo": "brax_sac", "num_envs": 4096, "env_steps_per_s": 5.0}])
    plots.main(["throughput", "--out", str(tmp_path / "t.png"), str(brax)])
    assert _csv(tmp_path / "t.png") == {("Brax PPO (train, estimated)", 4096): 7.0, ("Brax SAC (train)", 4096): 5.0}
    assert "(bars)" in capsys.readouterr().out  # one size: bars

    runs = _write(tmp_path, "r.json", [{"algo": "retd3", "num_envs": 4096, "env_steps_per_s": 3.0, "overlap_learning": True},
                                       {"algo": "retd3", "num_envs": 4096, "env_steps_per_s": 2.0, "overlap_learning": False},
                                       {"num_envs": 1024, "env_steps_per_s": 1.0}])
    plots.main(["throughput", "--out", str(tmp_path / "o.png"), str(runs)])
    assert _csv(tmp_path / "o.png") == {("ours RE-TD3 N=4 (train, overlap)", 4096): 3.0,
                                        ("ours RE-TD3 N=4 (train)", 4096): 2.0, ("ours RE-TD3 N=4 (train)", 1024): 1.0}
    assert "(lines)" in capsys.readouterr().out

    a = _write(tmp_path, "a.json", [{"algo": "td3", "num_envs": 2048, "env_steps_per_s": 2.0, "device": "cpu"}])
    b = _write(tmp_path, "c.json", [{"algo": "td3", "num_envs": 512, "env_steps_per_s": 1.0, "device": "NVIDIA H100"}])
    points = plots.main(["throughput", "--out", str(tmp_path / "m.png"), str(a), str(b)])
    assert [(p["series"], p["num_envs"]) for p in points] == [("ours TD3 (train)", 512), ("ours TD3 (train)", 2048)]
    assert "different devices" in capsys.readouterr().out


def test_throughput_refuses_unknown_shapes_missing_and_broken_files_by_name(tmp_path):
    bad = _write(tmp_path, "weird.json", {"hello": [1, 2, 3]})
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    for path in (bad, tmp_path / "nope.json", broken):
        with pytest.raises(SystemExit, match=path.name):
            plots.main(["throughput", "--out", str(tmp_path / "t.png"), str(path)])
    none = _write(tmp_path, "none.json", [{"algo": "brax_ppo", "num_envs": 1024, "env_steps_per_s": None}])
    with pytest.raises(SystemExit, match="no points"):
        plots.main(["throughput", "--out", str(tmp_path / "t.png"), str(none)])


def _summary(timeline: bool) -> dict:
    """A train.py summary.json's launch entries: phases, and the timeline of the launch's events."""
    out = {"wall_clock_s": 30.0, "startup_s": 4.0,
           "seconds": {"build": 2.0, "init": 1.0, "compile": 12.0, "train": 12.0, "evaluate": 1.5, "checkpoint": 0.5,
                       "finish": 0.8}}
    if timeline:
        out["timeline_s"] = {"built": 2.0, "chunk lowered": 7.0, "init compiled": 8.0, "init ran": 9.5,
                             "metrics log opened": 9.0, "evaluation lowered": 10.0, "chunk compiled": 14.0,
                             "evaluation compiled": 15.0, "training starts": 14.5, "first chunk done": 15.5,
                             "training done": 28.0}
    return out


@pytest.mark.parametrize("timeline", [True, False])
def test_launch_cuts_each_run_at_its_timeline_or_its_phases(tmp_path, timeline):
    summary = _summary(timeline)
    segs = plots.segments_of(summary)
    # contiguous, in order, from the process's start
    assert segs[0][:3] == ("before the run", 0.0, 4.0)
    assert all(a[2] == pytest.approx(b[1]) for a, b in zip(segs, segs[1:]))
    assert all(end >= start for _, start, end, _ in segs)
    if timeline:  # to the end of the summary's wall clock
        assert segs[-1][2] == pytest.approx(4.0 + 30.0)
        assert [s[0] for s in segs][1:4] == ["build", "trace + lower the chunk", "compile the chunk"]
        assert segs[3][1:3] == (4.0 + 7.0, 4.0 + 14.0)
    else:  # the phases, one after the other: what they leave untimed is missing at the end
        assert segs[-1][2] == pytest.approx(4.0 + sum(summary["seconds"].values()))
    out = tmp_path / "launch.png"
    path = _write(tmp_path, "summary.json", summary)
    runs = plots.main(["launch", f"a=b={path}", "--out", str(out)])
    assert [label for label, _ in runs] == ["a=b"] and out.read_bytes()[:8] == PNG


def test_launch_refuses_what_is_not_a_summary(tmp_path):
    not_a_summary = _write(tmp_path, "x.json", {})
    out = tmp_path / "launch.png"
    for bad, message in ((["no-label.json"], "LABEL=JSON"), ([f"x={not_a_summary}"], "not a train.py summary.json"),
                         ([f"x={tmp_path / 'missing.json'}"], "no such file")):
        with pytest.raises(SystemExit, match=message):
            plots.main(["launch", *bad, "--out", str(out)])


def _profile(tmp_path: Path, brax: bool) -> Path:
    """A profile as bench/profile_chunk.py (ours) or brax_peer.py --profile-report writes it, its
    phases summarised by profile_chunk.summarise from kernel events named by their HLO scopes."""
    from bench.profile_chunk import hlo_op_names, summarise

    hlo = ('  %fusion.1 = f32[4]{0} fusion(f32[4]{0} %p), metadata={op_name="jit(f)/env_step/add"}\n'
           '  %fusion.2 = f32[4]{0} fusion(f32[4]{0} %p), metadata={op_name="jit(f)/learn/critic_update/dot"}\n')
    # per batched step: env 3 us, 1 us idle before the learner's 4 us, 2 us idle before the next env kernel
    events = [{"name": name, "ts": t, "dur": d, "args": {}}
              for step in range(2) for name, t, d in (("fusion_1", 10 * step, 3), ("fusion_2", 10 * step + 4, 4))]
    summary = summarise(events, 20e-6, hlo_op_names(hlo))
    data = ({"training_epoch": summary, "batched_env_steps_in_window": 2} if brax
            else {**summary, "steps_per_chunk": 2})
    return _write(tmp_path, f"{'brax' if brax else 'ours'}.json", data)


def test_profile_splits_each_loop_into_env_and_the_rest_kernels_and_idle(tmp_path):
    ours, brax = _profile(tmp_path, brax=False), _profile(tmp_path, brax=True)
    out = tmp_path / "profile.png"
    bars = plots.main(["profile", f"ours, N = 4={ours}", f"Brax={brax}", "--out", str(out)])
    assert list(bars) == ["ours, N = 4", "Brax"] and out.read_bytes()[:8] == PNG
    # 3 us of env kernels per step; the 2 us gap before the second env kernel, over 2 steps; the
    # learner's 4 us and the 1 us before each of its kernels
    expected = {"env step: kernels": 3e-3, "env step: GPU idle": 1e-3, "the rest: kernels": 4e-3,
                "the rest: GPU idle": 1e-3}
    for parts in bars.values():
        assert parts == pytest.approx(expected)
    no_idle = _write(tmp_path, "old.json", {"phases": {"env_step": {"kernel_s": 1.0}}, "steps_per_chunk": 2})
    for bad in (["no-label.json"], [f"x={tmp_path / 'missing.json'}"], [f"x={no_idle}"]):
        with pytest.raises(SystemExit):
            plots.main(["profile", *bad, "--out", str(out)])


def _ttw_record(learner, num_envs, seed, walk_s, steps, peak_gib=1.0, mode="cold"):
    """One line of bench/time_to_walk.py's output (the fields its summary reads)."""
    walked = walk_s is not None
    return {"learner": learner, "mode": mode, "seed": seed, "num_envs": num_envs, "num_envs_run": num_envs,
            "walked": walked, "walk_s": walk_s, "env_steps_to_walk": steps if walked else None,
            "updates_to_walk": None, "env_steps_per_s": 1000.0, "peak_gpu_bytes": peak_gib * 2**30,
            "device": "NVIDIA H100 80GB HBM3"}


def test_time_to_walk_draws_each_learner_against_num_envs_with_its_numbers(tmp_path, capsys):
    lines = [_ttw_record("retd3", 512, s, t, n) for s, t, n in ((0, 100.0, 2e6), (1, 120.0, 3e6), (2, None, None))]
    lines += [_ttw_record("retd3", 4096, s, t, n, 4.0) for s, t, n in ((0, 60.0, 8e6), (1, 80.0, 9e6), (2, 70.0, 1e7))]
    lines += [_ttw_record("brax_sac", 128, 0, None, None, 0.5)]
    results = tmp_path / "ttw.jsonl"
    results.write_text("\n".join(json.dumps(r) for r in lines) + "\n")
    out = tmp_path / "ttw.png"
    rows = plots.main(["time-to-walk", str(results), "--out", str(out)])
    assert out.read_bytes()[:8] == PNG
    with out.with_suffix(".csv").open() as f:
        table = {(r["learner"], int(r["num_envs"])): r for r in csv.DictReader(f)}
    assert set(table) == {("retd3", 512), ("retd3", 4096), ("brax_sac", 128)}
    small, big = table["retd3", 512], table["retd3", 4096]
    # 100, 120, never: the median is 120, the slowest seed never walked (no maximum)
    assert (small["walked"], float(small["walk_s_median"]), small["walk_s_max"]) == ("2", 120.0, "")
    assert float(big["walk_s_median"]) == 70.0 and float(big["env_steps_to_walk_max"]) == 1e7
    assert float(big["peak_gpu_gb"]) == 4.0 and table["brax_sac", 128]["walk_s_median"] == ""
    assert len(rows) == 3 and str(out.with_suffix(".csv")) in capsys.readouterr().out


def test_time_to_walk_refuses_what_is_not_its_output(tmp_path):
    with pytest.raises(SystemExit, match="no such file"):
        plots.main(["time-to-walk", str(tmp_path / "missing.jsonl"), "--out", str(tmp_path / "x.png")])
    other = _write(tmp_path / "", "env.summary.json", _env_throughput())
    with pytest.raises(SystemExit, match="not a bench/time_to_walk.py summary"):
        plots.main(["time-to-walk", str(other), "--out", str(tmp_path / "x.png")])
