"""How a run ends when it does not end normally: signals while it launches, a checkpoint that
cannot be saved, non-finite physics, broken policy files; and the progress bar between chunks.

The runs are the toy size of tests/test_train_cli.py (same shapes, so they share its compiled
programs through the persistent compilation cache).
"""

from __future__ import annotations

import csv
import importlib
import importlib.util
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import jax
import numpy as np
import pytest

import train
from retd3_jax import policy_file, rundir, runner
from retd3_jax.envs.laikago import default_config
from retd3_jax.pybullet_sim import zero_actor_params

ROOT = Path(__file__).resolve().parent.parent
SMALL = [
    "--num-envs", "8", "--buffer-size", "4000", "--batch-size", "64", "--learning-starts", "200",
    "--hidden", "32", "32", "--eval-episodes", "1", "--steps-per-chunk", "16",
    "--env-config", '{"episode_length": 100}', "--no-progress", "--seeds", "0", "1",
]  # 128 env steps per chunk and seed


def _checkpoint_steps(run: Path) -> list[int]:
    d = run / "checkpoints"
    return sorted(int(p.name) for p in d.iterdir() if p.name.isdigit()) if d.exists() else []


def _metrics_steps(run: Path) -> list[int]:
    with (run / "metrics.csv").open() as f:
        return [int(r["env_steps"]) for r in csv.DictReader(f)][::2]  # rows alternate seed 0, seed 1


def test_sigterm_while_building_ends_the_run_cleanly(tmp_path, capsys):
    run = tmp_path / "b"
    cmd = [sys.executable, str(ROOT / "train.py"), *SMALL, "--total-steps", "100000", "--logdir", str(tmp_path),
           "--run-name", "b"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=os.environ.copy())
    deadline = time.time() + 300
    while not (run / "config.json").is_file() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)  # the env is being built: the handlers are in place already
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 143, err[-2000:]
    assert "Traceback" not in err, err[-2000:]
    assert "SIGTERM: stopping before training begins" in err
    assert (f"stopped before training began; no checkpoint yet, so --resume trains it again from the start. "
            f"Continue with: python train.py --resume {run}") in out, (out, err)
    assert not _checkpoint_steps(run) and (run / "config.json").is_file()
    if (run / "metrics.csv").exists():  # opened beside the compile: a header, never an empty file
        assert (run / "metrics.csv").read_text().splitlines()[0] == "env_steps,seed"
    assert train.main(SMALL + ["--logdir", str(tmp_path), "--run-name", "b"]) == 2
    assert "stopped before its first checkpoint; pass --resume" in capsys.readouterr().err


def test_a_signal_while_compiling_ends_the_run_cleanly(tmp_path, monkeypatch, capsys):
    compile_lowered = jax.stages.Lowered.compile

    def signalled_compile(self, *args, **kwargs):
        if threading.current_thread() is threading.main_thread():  # the training chunk's compile
            os.kill(os.getpid(), signal.SIGINT)
        return compile_lowered(self, *args, **kwargs)

    monkeypatch.setattr(jax.stages.Lowered, "compile", signalled_compile)
    handler_before = signal.getsignal(signal.SIGINT)  # pytest's default, or SIG_IGN in an xdist worker
    assert train.main(SMALL + ["--total-steps", "100000", "--logdir", str(tmp_path), "--run-name", "c"]) == 130
    out, err = capsys.readouterr()
    assert ("SIGINT: stopping before training begins; an XLA compile under way finishes first (up to a minute or "
            "two on a CPU), then the run ends") in err
    assert "stopped before training began; no checkpoint yet" in out and "compiled the training chunk" not in out
    run = tmp_path / "c"
    assert not _checkpoint_steps(run) and json.loads((run / "config.json").read_text())["num_envs"] == 8
    assert signal.getsignal(signal.SIGINT) is handler_before  # the process's handlers are back


def test_a_signal_during_an_import_waits_for_the_import_to_finish(tmp_path, monkeypatch):
    # A KeyboardInterrupt raised inside an extension module's initialisation becomes "ImportError:
    # initialization failed" (tensorstore, which orbax imports once the run directory exists); a
    # module signalled in its own top-level code stands in for it.
    (tmp_path / "signalled_module.py").write_text(
        "import os, signal\nos.kill(os.getpid(), signal.SIGINT)\nfor _ in range(1000):\n    pass\nfinished = True\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    stop = runner._Stop()
    stop.install()
    try:
        try:
            module = importlib.import_module("signalled_module")
        except KeyboardInterrupt:
            pytest.fail("the signal stopped the import half way")
        assert module.finished and stop.signal == signal.SIGINT
        with pytest.raises(KeyboardInterrupt):  # the stop comes once launching goes on
            stop.enter("train")
        with pytest.raises(KeyboardInterrupt):  # outside an import, a launch-time signal stops at once
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):
                pass
    finally:
        stop.uninstall()
        sys.modules.pop("signalled_module", None)


def test_a_checkpoint_comes_after_two_minutes_and_non_finite_steps_fail_the_run(tmp_path, monkeypatch, capsys):
    # Every chunk end is "two minutes after the last save" here: checkpoints at 128 and 256 (orbax
    # keeps two), though --checkpoint-every allows none before the final one at 384.
    monkeypatch.setattr(runner, "CHECKPOINT_AFTER_S", 0.0)
    saved = []
    real_save = rundir.Checkpoints.save
    monkeypatch.setattr(rundir.Checkpoints, "save", lambda self, ts, step, host: (saved.append(step),
                                                                                   real_save(self, ts, step, host)))
    # The chunk ending at 256 env steps reports a quarter of its steps non-finite, as the env
    # does where the physics diverges.
    real_row = runner._train_row

    def diverged_at_256(metrics, s):
        row = real_row(metrics, s)
        if int(metrics["env_steps"][s]) == 256:
            row["step_nonfinite"] = 0.25
        return row

    monkeypatch.setattr(runner, "_train_row", diverged_at_256)
    rc = train.main(SMALL + ["--total-steps", "384", "--checkpoint-every", "100000", "--eval-every", "100000",
                             "--logdir", str(tmp_path), "--run-name", "n"])
    out, err = capsys.readouterr()
    assert rc == 3
    assert saved == [128, 256, 384] and _checkpoint_steps(tmp_path / "n") == [256, 384]
    summary = json.loads((tmp_path / "n" / "summary.json").read_text())
    # 0.25 of the chunk's 128 env steps, in each of the two seeds
    assert summary["nonfinite_env_steps"] == 64 and summary["nonfinite_first_env_steps"] == 256
    assert ("NON-FINITE STEPS       64 env steps had non-finite physics (first in the report at 256 env steps; "
            "metrics.csv step_nonfinite)") in out
    assert ("train.py: error: 64 env steps had non-finite physics, the first in the report at 256 env steps "
            "(see the summary)") in err
    assert "Exit status" in train.__doc__ and "3 when the run finished but some env steps had non-finite" in train.__doc__


def test_non_finite_steps_are_counted_from_the_metrics_rows():
    rows = [{"env_steps": "128", "seed": "0", "step_nonfinite": "0.0"},
            {"env_steps": "128", "seed": "1", "step_nonfinite": ""},
            {"env_steps": "384", "seed": "0", "step_nonfinite": "0.5"},  # a report of 256 env steps
            {"env_steps": "384", "seed": "1", "step_nonfinite": "0.001"}]  # under one step rounds up to one
    assert rundir.nonfinite_steps(rows) == (128 + 1, 384)
    assert rundir.nonfinite_steps(rows[:2]) == (0, None)


def test_a_metrics_log_without_rows_has_its_header(tmp_path):
    log = rundir.MetricsLog(tmp_path, None)
    log.close()
    assert (tmp_path / "metrics.csv").read_text().splitlines() == ["env_steps,seed"]
    with (tmp_path / "metrics.csv").open() as f:
        assert list(csv.DictReader(f)) == []


def test_a_checkpoint_that_cannot_be_saved_is_one_line_and_the_last_one_stays(tmp_path, monkeypatch, capsys):
    import orbax.checkpoint as ocp

    real_save = ocp.CheckpointManager.save
    long_error = "RESOURCE_EXHAUSTED: Error writing local file: No space left on device\n" + "  at orbax ...\n" * 300

    def full_disk_after_256(self, step, *args, **kwargs):
        if step > 256:
            (Path(self.directory) / f"{step}.orbax-checkpoint-tmp-1").mkdir()  # what orbax leaves behind
            raise ValueError(long_error)
        return real_save(self, step, *args, **kwargs)

    monkeypatch.setattr(ocp.CheckpointManager, "save", full_disk_after_256)
    monkeypatch.setattr(runner, "CHECKPOINT_AFTER_S", float("inf"))
    run = tmp_path / "d"
    rc = train.main(SMALL + ["--total-steps", "100000", "--eval-every", "100000", "--checkpoint-every", "256",
                             "--logdir", str(tmp_path), "--run-name", "d"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.strip().splitlines() == [
        f"training failed; the last checkpoint is at 256 env steps. Continue with: python train.py --resume {run}",
        f"train.py: error: saving checkpoint 512 in {(run / 'checkpoints').absolute()} failed (ValueError: "
        "RESOURCE_EXHAUSTED: Error writing local file: No space left on device)",
    ]
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["256"]  # the failed save's files are gone
    assert _metrics_steps(run)[-1] == 512  # a resume drops the rows past its checkpoint


# --- policy files ---------------------------------------------------------------------------------
def _validator():
    spec = importlib.util.spec_from_file_location("validate_pybullet", ROOT / "validate_pybullet.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _write_policy(path: Path, change=None) -> Path:
    params = zero_actor_params(hidden=(8,))
    if change is not None:
        change(params["params"]["mlp"])
    return policy_file.save(path, params, policy_file.task_spec(default_config()))


@pytest.mark.parametrize("name, make, message", [
    ("empty.npz", lambda p: p.write_bytes(b""), "is not a readable policy file (EOFError"),
    ("bias.npz", lambda p: _write_policy(p, lambda mlp: mlp["hidden_0"].update(bias=np.zeros(5, np.float32))),
     "layer 0 has kernel (37, 8) and bias (5,); expected (inputs, outputs) and (outputs,)"),
    ("nan.npz", lambda p: _write_policy(p, lambda mlp: mlp["out"]["kernel"].__setitem__((0, 0), np.nan)),
     "layer 1 holds 1 non-finite weight(s) (NaN or inf)"),
])
def test_a_broken_policy_file_is_one_line_and_rc_2(tmp_path, capsys, name, make, message):
    path = tmp_path / name
    make(path)
    with pytest.raises(policy_file.PolicyFileError, match=message.replace("(", r"\(").replace(")", r"\)")):
        policy_file.load(path)
    assert _validator().main(["--policy", str(path), "--no-mjx"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"validate_pybullet: refused: {path}") and message in err and "\n" not in err


# --- progress -------------------------------------------------------------------------------------
def test_the_bar_moves_between_chunks_and_shows_one_rate_after_a_resume(monkeypatch):
    now = [1000.0]
    monkeypatch.setattr(runner.time, "time", lambda: now[0])
    bar = runner._progress(enabled=True, total=10_000, start=4_000)  # resumed at 4,000 env steps
    try:
        bar.tick()  # no chunk measured yet: the bar stays, its clock runs
        assert bar.bar.n == 4_000
        now[0] += 10
        bar.update(5_000, 2_000.0, 100.0, float("nan"), float("nan"))  # 1,000 env steps in 10 s
        assert bar.bar.postfix == "2,000 steps/s, 00:50 left, eval -, train ep -"
        now[0] += 4
        bar.tick()  # 4 s into the next chunk, at the last one's rate
        assert bar.bar.n == 5_400
        now[0] += 60
        bar.tick()  # never up to the chunk's end before it is there
        assert bar.bar.n == 5_999
        bar.update(6_000, 1_000.0, 50.0, 88.0, 41.25)
        assert bar.bar.n == 6_000 and bar.bar.postfix == "1,000 steps/s, 01:20 left, eval 88.0, train ep 41.2"
        bar.update(7_000, 1_000.0, 50.0, 90.0, float("nan"))  # no episode ended: the last return stays
        assert bar.bar.postfix.endswith("eval 90.0, train ep 41.2")
        text = str(bar.bar)
        assert text.count("steps/s") == 1 and "step/s" not in text.replace("steps/s", "") and "?" not in text
    finally:
        bar.close()
