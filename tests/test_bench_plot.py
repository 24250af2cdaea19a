"""bench/plot_throughput.py: reads the three benchmark JSON shapes, writes a PNG and an exact CSV."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from bench import plot_throughput

DATA = Path(__file__).resolve().parent.parent / "docs" / "data"
ENV_JSON = DATA / "env_throughput_h100.json"
TRAIN_JSON = DATA / "train_throughput_h100.json"


def _brax(tmp_path: Path, records) -> Path:
    path = tmp_path / "brax_sac.json"
    path.write_text(json.dumps(records))
    return path


def _csv(png: Path) -> dict[tuple[str, int], float]:
    with png.with_suffix(".csv").open() as f:
        rows = list(csv.DictReader(f))
    assert set(rows[0]) == {"series", "num_envs", "env_steps_per_s", "source_file"}
    return {(r["series"], int(r["num_envs"])): float(r["env_steps_per_s"]) for r in rows}


def test_real_files_and_brax_peer(tmp_path, capsys):
    brax = _brax(tmp_path, {"algo": "brax_sac", "num_envs": 4096, "env_steps_per_s": 123456.5,
                            "device": "NVIDIA H100 80GB HBM3"})
    out = tmp_path / "plots" / "throughput.png"
    points = plot_throughput.main(["--out", str(out), str(ENV_JSON), str(TRAIN_JSON), str(brax)])

    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = _csv(out)
    assert len(points) == len(table)
    env, train = json.loads(ENV_JSON.read_text()), json.loads(TRAIN_JSON.read_text())
    assert {s for s, _ in table} == {"LaikagoWalk env", "raw mjx.step", "ours RE-TD3 N=4 (train)", "Brax SAC (train)"}
    for r in env["results"]:
        assert table[("LaikagoWalk env", r["num_envs"])] == r["env"]["control_steps_per_s"]
        assert table[("raw mjx.step", r["num_envs"])] == r["raw"]["control_steps_per_s"]
    for r in train:
        assert table[("ours RE-TD3 N=4 (train)", r["num_envs"])] == r["env_steps_per_s"]
    assert table[("Brax SAC (train)", 4096)] == 123456.5
    assert "mixed devices" not in capsys.readouterr().out


def test_an_estimated_peer_rate_is_labelled_as_such(tmp_path):
    brax = _brax(tmp_path, [{"algo": "brax_ppo", "num_envs": 4096, "env_steps_per_s": 7.0, "estimated": True},
                            {"algo": "brax_sac", "num_envs": 4096, "env_steps_per_s": 5.0}])
    out = tmp_path / "t.png"
    plot_throughput.main(["--out", str(out), str(brax)])
    assert _csv(out) == {("Brax PPO (train, estimated)", 4096): 7.0, ("Brax SAC (train)", 4096): 5.0}


def test_merges_series_across_files_and_warns_on_mixed_devices(tmp_path, capsys):
    a = tmp_path / "a.json"
    b = tmp_path / "b.json"
    a.write_text(json.dumps([{"algo": "td3", "num_envs": 2048, "env_steps_per_s": 2.0, "device": "cpu"}]))
    b.write_text(json.dumps([{"algo": "td3", "num_envs": 512, "env_steps_per_s": 1.0, "device": "NVIDIA H100"}]))
    points = plot_throughput.main(["--out", str(tmp_path / "t.png"), str(a), str(b)])
    assert [(p["series"], p["num_envs"]) for p in points] == [("ours TD3 (train)", 512), ("ours TD3 (train)", 2048)]
    assert "different devices" in capsys.readouterr().out


def test_unrecognised_shape_and_missing_file(tmp_path):
    bad = tmp_path / "weird.json"
    bad.write_text(json.dumps({"hello": [1, 2, 3]}))
    with pytest.raises(SystemExit, match="weird.json"):
        plot_throughput.main(["--out", str(tmp_path / "t.png"), str(bad)])
    with pytest.raises(SystemExit, match="nope.json"):
        plot_throughput.main(["--out", str(tmp_path / "t.png"), str(tmp_path / "nope.json")])
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    with pytest.raises(SystemExit, match="broken.json"):
        plot_throughput.main(["--out", str(tmp_path / "t.png"), str(broken)])


def test_none_rate_is_skipped(tmp_path, capsys):
    brax = _brax(tmp_path, [{"algo": "brax_ppo", "num_envs": 1024, "env_steps_per_s": None},
                            {"algo": "brax_ppo", "num_envs": 4096, "env_steps_per_s": 5e5}])
    out = tmp_path / "t.png"
    points = plot_throughput.main(["--out", str(out), str(brax)])
    assert [(p["series"], p["num_envs"]) for p in points] == [("Brax PPO (train)", 4096)]
    assert _csv(out) == {("Brax PPO (train)", 4096): 5e5}
    assert "skipping Brax PPO (train) at num_envs=1024" in capsys.readouterr().out


def test_points_at_one_size_are_drawn_as_bars_and_several_sizes_as_lines(tmp_path, capsys):
    one = _brax(tmp_path, [{"algo": "brax_sac", "num_envs": 4096, "env_steps_per_s": 5.0},
                           {"algo": "retd3", "num_envs": 4096, "env_steps_per_s": 6.0}])
    out = tmp_path / "bars.png"
    plot_throughput.main(["--out", str(out), str(one)])
    assert "(bars)" in capsys.readouterr().out and out.read_bytes()[:4] == b"\x89PNG"
    plot_throughput.main(["--out", str(tmp_path / "lines.png"), str(TRAIN_JSON)])
    assert "(lines)" in capsys.readouterr().out
