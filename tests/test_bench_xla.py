"""bench/xla_pass_times.py: XLA's own compile log, summed per module (CPU here, the GPU's log alike)."""

from __future__ import annotations

import gzip
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bench import xla_pass_times

ROOT = Path(__file__).resolve().parent.parent


def test_a_real_compile_log_gives_passes_and_timers_of_the_module_asked_for(tmp_path):
    code = ("import jax, jax.numpy as jnp\n"
            "def big_one(x):\n    return jnp.tanh(x @ x.T).sum()\n"
            "jax.jit(big_one).lower(jnp.ones((16, 16))).compile()\n"
            "jax.jit(lambda x: x + 1).lower(jnp.ones(3)).compile()\n")
    env = dict(os.environ, JAX_PLATFORMS="cpu", TF_CPP_MIN_LOG_LEVEL="0",
               TF_CPP_VMODULE="hlo_pass_pipeline=1,cpu_compiler=1", JAX_ENABLE_COMPILATION_CACHE="false")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    log = tmp_path / "xla.log.gz"
    with gzip.open(log, "wt") as f:
        f.write(proc.stderr)
    out = tmp_path / "passes.json"
    result = xla_pass_times.main([str(log), "--module", "jit_big_one", "--json", str(out)])
    assert json.loads(out.read_text()) == result
    names = {p["name"] for p in result["passes"]}
    assert "dce" in names and all(p["seconds"] >= 0 and p["calls"] >= 1 for p in result["passes"])
    labels = {t["label"] for t in result["timers"]}
    assert any("Running HLO passes on []" in label for label in labels), labels
    # The other module's lines are not counted in this one's.
    everything = xla_pass_times.summarize(proc.stderr.splitlines(), module=None)
    count = {p["name"]: p["calls"] for p in result["passes"]}
    assert sum(p["calls"] for p in everything["passes"]) > sum(count.values())


def test_timers_count_for_the_module_their_label_names_whatever_thread_logged_them():
    lines = [
        "I1221 21:03:32.000001    100 hlo_pass_pipeline.cc:303] Running HLO pass pipeline on module jit_a: opt",
        "I1221 21:03:32.000002    100 hlo_pass_pipeline.cc:206] HLO pass: fusion time: 2.5 s (2500000 us) (cumulative: 1 s)",
        # another thread, compiling one kernel of jit_a, names no module but in its label
        "I1221 21:03:32.000003    200 nvptx_compiler.cc:600] NVPTXCompiler::CompileTargetBinary - PtxToCubin for jit_a "
        "time: 30 ms (30000 us) (cumulative: 1 s, max: 1 s, #called: 2)",
        "I1221 21:03:32.000004    300 nvptx_compiler.cc:600] NVPTXCompiler::CompileTargetBinary - PtxToCubin for jit_b "
        "time: 70 ms (70000 us) (cumulative: 1 s, max: 1 s, #called: 3)",
        "I1221 21:03:32.000005    200 nvptx_compiler.cc:600] NVPTXCompiler::CompileTargetBinary - PtxToCubin for jit_a "
        "time: 10 ms (10000 us) (cumulative: 1 s, max: 1 s, #called: 4)",
        "I1221 21:03:32.000006    100 gpu_compiler.cc:900] GpuCompiler::RunHloPasses for jit_a time: 3 s (3000000 us)",
        "not a log line",
    ]
    a = xla_pass_times.summarize(lines, module="jit_a")
    assert a["passes"] == [{"name": "fusion", "seconds": 2.5, "calls": 1}]
    timers = {t["label"]: (t["seconds"], t["calls"]) for t in a["timers"]}
    assert timers == {"NVPTXCompiler::CompileTargetBinary - PtxToCubin": (pytest.approx(0.04), 2),
                      "GpuCompiler::RunHloPasses": (3.0, 1)}
    b = xla_pass_times.summarize(lines, module="jit_b")
    assert b["passes"] == [] and [t["calls"] for t in b["timers"]] == [1]


def test_a_log_without_xla_lines_is_a_clear_error(tmp_path):
    log = tmp_path / "plain.log"
    log.write_text("nothing from XLA here\n")
    with pytest.raises(SystemExit, match="TF_CPP_VMODULE"):
        xla_pass_times.main([str(log)])
    with pytest.raises(SystemExit):
        xla_pass_times.main([str(log), "--top", "0"])
