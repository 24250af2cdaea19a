"""The benchmarks of bench/ run end to end at toy size on the CPU and write sane JSON.

They test the benchmarks' plumbing, not their timings: the numbers must exist and be positive and
consistent, never of any size.
"""

from __future__ import annotations

import json
import math

import pytest

from bench import env_throughput
from retd3_jax import envs


def _positive(x):
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def test_env_throughput_toy_cpu(tmp_path, capsys):
    bench = env_throughput
    out = tmp_path / "bench.json"
    batch, steps, repeats = 8, 5, 2
    # Three functions (reset, env rollout, raw rollout), each compiled once, two at a time, at XLA
    # optimization level 0 (compiles about 3x faster on the CPU; the numbers are not looked at).
    bench.main(["--num-envs", str(batch), "--steps", str(steps), "--repeats", str(repeats),
                "--compile-workers", "2", "--fast-compile", "--json", str(out)])

    report = json.loads(out.read_text())
    meta = report["meta"]
    assert meta["platform"] and meta["device_kind"] and meta["jax"]
    assert meta["substeps"] == 5 and meta["steps"] == steps and meta["repeats"] == repeats
    assert _positive(meta["compile_total_s"]) and meta["fast_compile"] is True

    (row,) = report["results"]
    assert "error" not in row, row.get("error")
    assert row["num_envs"] == batch
    for kind in ("env", "raw"):
        entry = row[kind]
        assert len(entry["times_s"]) == repeats and all(_positive(t) for t in entry["times_s"])
        for key in ("median_s", "control_steps_per_s", "physics_steps_per_s", "compile_s", "lower_s", "warmup_s"):
            assert _positive(entry[key]), (kind, key, entry[key])
        assert math.isclose(entry["control_steps_per_s"], batch * steps / entry["median_s"], rel_tol=1e-9)
        assert math.isclose(entry["physics_steps_per_s"], 5 * entry["control_steps_per_s"], rel_tol=1e-9)
    assert _positive(row["ratio_env_over_raw"])
    assert math.isclose(row["ratio_env_over_raw"],
                        row["env"]["control_steps_per_s"] / row["raw"]["control_steps_per_s"], rel_tol=1e-9)
    assert row["env_nonfinite_last_step"] == 0.0
    assert row["peak_bytes_in_use"] is None or row["peak_bytes_in_use"] > 0
    assert report["variants"] == [] and report["profile"] == []

    table = capsys.readouterr().out.strip().splitlines()
    assert table[-1].startswith(f"| {batch} |")  # the table is printed last


def test_env_throughput_on_a_terrain_from_env_config_toy_cpu(tmp_path, capsys):
    out = tmp_path / "rough.json"
    rough = {"terrain": {"kind": "rough", "rough": {"relief": 0.05}}}
    env_throughput.main(["--num-envs", "4", "--steps", "3", "--repeats", "1", "--fast-compile",
                         "--env-config", json.dumps(rough), "--json", str(out)])
    report = json.loads(out.read_text())
    assert report["meta"]["env_config"] == rough
    flat = env_throughput.describe_model(env_throughput.load_model())
    # env and raw both step the terrain's model: the shipped scene plus a heightfield
    assert report["meta"]["model"]["heightfields"] == 1 and flat["heightfields"] == 0
    (row,) = report["results"]
    assert "error" not in row, row.get("error")
    assert _positive(row["env"]["control_steps_per_s"]) and _positive(row["raw"]["control_steps_per_s"])
    assert row["env_nonfinite_last_step"] == 0.0
    capsys.readouterr()
    for bad, says in (("[1]", "JSON object"), ('{"terain": {}}', "'terain'"), ("{not json", "not valid JSON"), ("robustt", f"one of {sorted(envs.NAMED_CONFIGS)}"),
                      ('{"terrain": {"kind": "rough", "rough": {"relief": -1}}}', "terrain.rough.relief")):
        with pytest.raises(SystemExit):
            env_throughput.parse_args(["--env-config", bad])
        err = capsys.readouterr().err
        assert "--env-config" in err and says in err, err


def test_pybullet_versus_mjx_throughput_toy_cpu(tmp_path):
    from bench import pybullet_throughput

    out = tmp_path / "pb.json"
    result = pybullet_throughput.main(["--steps", "30", "--mjx-envs", "2", "--scan-steps", "3", "--repeats", "1",
                                       "--json", str(out)])
    assert json.loads(out.read_text()) == json.loads(json.dumps(result))
    bullet, (mjx,) = result["pybullet"], result["mjx"]
    assert bullet["steps"] == 30 and _positive(bullet["steps_per_s"])
    assert mjx["num_envs"] == 2 and _positive(mjx["steps_per_s"]) and _positive(mjx["compile_s"])
    assert math.isclose(mjx["vs_pybullet"], mjx["steps_per_s"] / bullet["steps_per_s"])
    assert math.isclose(result["pybullet_hours_for_paper_steps"], 1e6 / bullet["steps_per_s"] / 3600)


def test_brax_peer_sac_runs_on_our_env_toy_cpu(tmp_path):
    # Brax's SAC needs the bench-only device_put_replicated shim on our JAX; this keeps the peer
    # benchmark runnable (its numbers come from the GPU, docs/benchmarks.md).
    from bench import brax_peer

    out = tmp_path / "brax.json"
    result = brax_peer.main(["--algo", "sac", "--num-envs", "4", "--batch-size", "32", "--updates-per-step", "1",
                             "--total-steps", "400", "--learning-starts", "64", "--hidden", "16", "16",
                             "--episode-length", "30", "--eval-envs", "2", "--num-evals", "3", "--json", str(out),
                             "--profile-report", "3", "--profile-json", str(tmp_path / "profile.json")])
    written = json.loads(out.read_text())
    assert written["algo"] == "brax_sac" and written["finished"] is True
    # the window from the 2nd to the 3rd report: one training epoch and one evaluation, traced
    profile = json.loads((tmp_path / "profile.json").read_text())
    assert profile["env_steps_in_window"] == result["reports"][2][1] - result["reports"][1][1] > 0
    assert profile["kernels"] > 0 and sum(m["kernels"] for m in profile["modules"].values()) == profile["kernels"]
    # the training epoch alone, and its env steps under the scope our training loop uses
    epoch = profile["training_epoch"]
    assert epoch["module"] in profile["modules"] and 0 < epoch["kernels"] <= profile["kernels"]
    assert epoch["hlo_file"] is None  # no --hlo-dump: phases from the trace alone
    assert written["eval_env"] == "stand-in, no physics"  # the profiled run's evaluation simulates nothing
    with pytest.raises(SystemExit):
        brax_peer.main(["--num-evals", "3", "--profile-report", "4", "--profile-json", str(tmp_path / "p.json")])
    times = [t for t, _, _ in result["reports"]]
    assert times == sorted(times) and 0 < times[-1] <= result["wall_clock_s"]
    steps = [s for _, s, _ in result["reports"]]
    assert len(steps) == 3 and steps[0] == 0 and steps[-1] >= 400
    assert _positive(result["env_steps_per_s"]) and _positive(result["wall_clock_s"])
    # Brax's own training clock is what is compared (evaluation excluded), read from its metrics
    assert result["env_steps_per_s"] == result["brax_training_sps"]
    assert len(result["brax_timings"]) == 3 and _positive(result["brax_timings"][2]["training/sps"])
    assert math.isfinite(result["final_eval_reward"])


def test_our_evaluation_of_a_peer_runs_train_py_episodes_with_the_peers_actions():
    import jax
    import numpy as np

    from bench import brax_peer
    from retd3_jax import envs
    from retd3_jax.agents import off_policy
    from retd3_jax.evaluation import eval_summary, evaluation_key, make_evaluate

    env = envs.make("LaikagoWalk", episode_length=5)
    agent = off_policy.init_agent(jax.random.PRNGKey(0), env.observation_size, env.action_size,
                                  off_policy.AgentConfig(hidden=(8, 8)))
    key = evaluation_key(3)
    ours = jax.jit(make_evaluate(env, 2, 5))(agent.actor_params, key)
    traced = []

    def peer_policy(params, obs):  # our actor as "the peer's policy", noting that it was asked
        traced.append(obs.shape)
        return off_policy.act_deterministic(params, obs)

    peer = brax_peer.policy_evaluation(env, 2, 5, peer_policy)(agent.actor_params, key)
    assert traced == [(env.observation_size,)]  # the episodes took their actions from it (one obs per episode)
    for a, b in zip(jax.tree.leaves(ours), jax.tree.leaves(peer)):  # the very episodes train.py's evaluation runs
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))

    # the row OurEvaluation.run_evaluation writes, as train.py's metrics.csv has it for one seed
    row = brax_peer.walking_summary(peer, 5)
    (train_row,) = eval_summary(jax.tree.map(lambda x: x[None], ours), 5)
    assert row == pytest.approx(train_row) and set(row) == set(train_row)
    assert row["eval_return"] == pytest.approx(float(np.mean(peer.returns))) and row["eval_length"] == 5.0
    assert row["eval_walking_rate"] == 0.0  # 5 steps walk nowhere


def test_brax_ppo_judged_by_our_evaluation_writes_train_py_metrics_toy_cpu(tmp_path):
    import csv

    from brax.training import acting

    from bench import brax_peer

    evaluator = acting.Evaluator
    metrics, info = tmp_path / "run" / "metrics.csv", tmp_path / "info.json"
    result = brax_peer.main(["--algo", "ppo", "--num-envs", "4", "--ppo-minibatches", "2", "--unroll-length", "5",
                             "--ppo-epochs", "1", "--hidden", "8", "--total-steps", "80", "--walk-eval-every", "40",
                             "--eval-episodes", "2", "--episode-length", "20", "--seed", "3", "--metrics-csv",
                             str(metrics), "--info-json", str(info), "--json", str(tmp_path / "brax.json")])
    assert acting.Evaluator is evaluator  # Brax's own evaluator is back
    with metrics.open() as f:
        rows = list(csv.DictReader(f))
    # reports at 0 and after each 40-step epoch; 2 trajectories x 5 steps x 2 minibatches per training step
    assert [int(r["env_steps"]) for r in rows] == [0, 40, 80] and {r["seed"] for r in rows} == {"3"}
    assert [float(r["updates"]) for r in rows] == [0.0, 4.0, 4.0]  # 2 training steps x 2 minibatches x 1 epoch
    assert rows[0]["steps_per_sec"] == "" and float(rows[-1]["steps_per_sec"]) > 0
    for r in rows:
        assert 0.0 <= float(r["eval_walking_rate"]) <= 1.0 and 0 < float(r["eval_length"]) <= 20
    # what Brax reported as its evaluation reward is our evaluation's return
    assert [rep[2] for rep in result["reports"]] == pytest.approx([float(r["eval_return"]) for r in rows])
    assert result["eval_env"] == "ours, 2 episodes" and result["brax"]["num_minibatches"] == 2
    assert json.loads(info.read_text())["peak_bytes_in_use"] is None  # the CPU keeps no allocator stats
    with pytest.raises(SystemExit, match="--updates-per-step"):
        brax_peer.parse_args(["--algo", "ppo", "--updates-per-step", "4"])


def test_brax_peer_settings_cite_playground_and_flags_override_them():
    from bench import brax_peer

    ppo = brax_peer.resolve_settings(brax_peer.parse_args(["--algo", "ppo", "--settings", "playground"]))
    assert (ppo["num_envs"], ppo["batch_size"], ppo["num_minibatches"], ppo["unroll_length"]) == (8192, 256, 32, 20)
    assert (ppo["num_updates_per_batch"], ppo["discounting"], ppo["entropy_cost"]) == (4, 0.97, 1e-2)
    assert ppo["policy_hidden"] == ppo["value_hidden"] == (512, 256, 128) and ppo["normalize_observations"]
    sac = brax_peer.resolve_settings(brax_peer.parse_args(["--algo", "sac", "--settings", "playground", "--num-envs", "64"]))
    assert (sac["num_envs"], sac["batch_size"], sac["grad_updates_per_step"], sac["learning_rate"]) == (64, 512, 8, 1e-3)
    matched = brax_peer.resolve_settings(brax_peer.parse_args(["--algo", "ppo", "--num-envs", "64", "--hidden", "32"]))
    assert matched["batch_size"] == 8 and matched["policy_hidden"] == (32,)  # num_envs / minibatches, as ours
    assert brax_peer.updates_at(sac, "sac", 64 * 200) == (200 - 8192 // 64) * 8  # none during the replay prefill
    assert brax_peer.updates_at(ppo, "ppo", 2 * 256 * 20 * 32) == 2 * 4 * 32
    # reports no closer than Brax's epochs: PPO 10 training steps of 163,840 env steps, SAC one batched env step
    assert brax_peer.evaluations_every(ppo, "ppo", 20_000_000, 250_000) == (14, 1_638_400)
    assert brax_peer.evaluations_every(sac, "sac", 1_008_192, 100_000) == (11, 100_032)  # 8192 prefill steps first


def test_brax_peer_reads_the_training_epoch_from_the_largest_dumped_module_that_steps_the_env(tmp_path):
    from bench import brax_peer
    from bench.brax_peer import training_op_names

    line = '  %loop_fusion.{i} = f32[4]{{0}} fusion(f32[4]{{0}} %p), kind=kLoop, metadata={{op_name="{name}"}}\n'
    (tmp_path / "module_0001.jit__fun.sm_9.0_gpu_after_optimizations.txt").write_text(
        line.format(i=1, name="jit(_fun)/env_step/add"))  # the prefill: steps the env, smaller
    (tmp_path / "module_0002.jit__fun.sm_9.0_gpu_after_optimizations.txt").write_text(
        line.format(i=1, name="jit(_fun)/env_step/mul") + line.format(i=2, name="jit(_fun)/sgd_step/dot") * 3)
    (tmp_path / "module_0003.jit__fun.sm_9.0_gpu_after_optimizations.txt").write_text(
        line.format(i=1, name="jit(_fun)/init/iota") * 9)  # larger, but no env step
    (tmp_path / "module_0004.jit__fun.before_optimizations.txt").write_text(line.format(i=1, name="x") * 20)
    names, chosen = training_op_names(str(tmp_path), "jit__fun")
    assert chosen == "module_0002.jit__fun.sm_9.0_gpu_after_optimizations.txt"
    assert names["loop_fusion_1"] == "jit(_fun)/env_step/mul" and names["loop_fusion_2"] == "jit(_fun)/sgd_step/dot"
    assert training_op_names(str(tmp_path), "jit_other") == ({}, None)
    assert training_op_names(None, "jit__fun") == ({}, None)
    with pytest.raises(SystemExit):  # a dump only means something with a profile
        brax_peer.main(["--hlo-dump", str(tmp_path)])


def test_brax_peer_keeps_the_reports_of_a_run_cut_off(tmp_path, monkeypatch):
    # On the GPU the peer runs under a timeout; what it reported before being stopped must be on disk.
    from brax.training.agents.sac import train as sac_train

    from bench import brax_peer

    def train_cut_off(progress_fn, **_):
        for step, sps in ((0, None), (4096, 10.0), (8192, 500.0), (12288, 700.0)):
            progress_fn(step, {"eval/episode_reward": 1.0 + step, **({"training/sps": sps} if sps else {})})
        raise KeyboardInterrupt  # what the timeout's signal looks like from inside

    monkeypatch.setattr(sac_train, "train", train_cut_off)
    out = tmp_path / "brax.json"
    with pytest.raises(KeyboardInterrupt):
        brax_peer.main(["--algo", "sac", "--num-envs", "4", "--json", str(out)])
    written = json.loads(out.read_text())
    assert written["finished"] is False
    assert [s for _, s, _ in written["reports"]] == [0, 4096, 8192, 12288] and written["final_eval_reward"] == 12289.0
    # the first training epoch (10 steps/s: it compiled) is left out of the median
    assert written["env_steps_per_s"] == written["brax_training_sps"] == 600.0
    assert written["between_reports_env_steps_per_s"] > 0


def test_train_throughput_toy_cpu(tmp_path):
    from bench import train_throughput

    out = tmp_path / "train.json"
    # the toy run of tests/test_train_cli.py (its SMALL flags): the same programs, compiled once for both
    train_args = ("--buffer-size 4000 --batch-size 64 --learning-starts 200 --hidden 32 32 --steps-per-chunk 16 "
                  "--env-config '{\"episode_length\": 100}' --updates-per-step 2")
    (r,) = train_throughput.main(["--algo", "retd3", "--num-envs", "8", "--total-steps", "512", "--eval-every", "256",
                                  "--eval-episodes", "1", "--train-args", train_args, "--json", str(out)])
    assert json.loads(out.read_text()) == [json.loads(json.dumps(r))]
    assert r["algo"] == "retd3" and r["num_envs"] == 8 and r["total_steps"] >= 512
    assert (r["batch_size"], r["updates_per_step"]) == (64, 2)  # --train-args reach the run, not the preset's 256
    for key in ("env_steps_per_s", "s_per_1M_steps", "wall_clock_s", "compile_s", "startup_s"):
        assert _positive(r[key]), key
    assert math.isclose(r["s_per_1M_steps"], 1e6 / r["env_steps_per_s"])
    assert math.isfinite(r["final_eval_return"]) and len(r["eval_curve"]) == 2
    assert r["device"] == "cpu" and r["peak_device_memory_gb"] is None  # the CPU keeps no allocator stats
    assert r["walking_at_env_steps"] is None  # 512 toy steps do not walk


def test_env_throughput_tables_print_errors_in_place_and_skip_empty_sections(capsys):
    bench = env_throughput
    bench._print_table(["envs", "rate"], [], lambda e: [e["n"], e["rate"]])
    assert capsys.readouterr().out == ""
    bench._print_table(["envs", "rate"], [{"n": 8, "rate": 1.5}, {"error": "out of memory"}], lambda e: [e["n"], e["rate"]])
    assert capsys.readouterr().out.splitlines() == ["", "| envs | rate |", "|---|---:|", "| 8 | 1.5 |", "| error: out of memory |"]


def test_brax_peer_ppo_batch_matches_ours_and_refuses_what_brax_would_assert_on():
    from bench.brax_peer import ppo_batch_size

    assert ppo_batch_size(4096, 8) == 512  # each env's unroll once per epoch, as our PPO
    assert ppo_batch_size(4096, 8, 1024) == 1024
    with pytest.raises(SystemExit, match="--num-envs 4096"):
        ppo_batch_size(4096, 8, 256)  # 256 x 8 = 2048: the batch that made Brax assert on the H100
    with pytest.raises(SystemExit, match="--ppo-minibatches"):
        ppo_batch_size(4, 8)
    with pytest.raises(SystemExit, match="--batch-size"):
        ppo_batch_size(4096, 8, 100)


def test_compile_time_toy_cpu(tmp_path):
    from bench import compile_time

    out = tmp_path / "compile.json"
    r = compile_time.main(["--num-envs", "4", "--seeds", "0", "1", "--eval-episodes", "1", "--buffer-size", "1024",
                           "--steps-per-chunk", "4", "--json", str(out)])
    assert json.loads(out.read_text()) == json.loads(json.dumps(r))
    assert r["num_envs"] == 4 and r["seeds"] == 2
    parts = [f"{f}_{p}_s" for f in ("init", "train_chunk", "evaluate") for p in ("lower", "compile")]
    assert all(_positive(r[k]) for k in parts)
    assert math.isclose(r["lower_total_s"] + r["compile_total_s"], sum(r[k] for k in parts))
    runs = [f"{f}_{n}_run_s" for f in ("init", "train_chunk", "evaluate") for n in ("first", "second")]
    assert all(_positive(r[k]) for k in runs)
    assert "startup" not in r  # only with --startup

    lowered = compile_time.main(["--num-envs", "4", "--seeds", "0", "--eval-episodes", "1", "--buffer-size", "1024",
                                 "--steps-per-chunk", "4", "--lower-only", "--program-sizes", "--startup"])
    assert lowered["lower_only"] and lowered["seeds"] == 1
    # the time before the run, timed in a fresh interpreter: its parts add up to its total
    startup = lowered["startup"]
    assert startup["platform"] == "cpu" and all(_positive(startup[k]) for k in ("import_jax_s", "import_rest_s"))
    assert startup["total_s"] == pytest.approx(startup["import_jax_s"] + startup["backend_s"] + startup["import_rest_s"])
    # the chunk holds the env step, which holds MJX's substeps
    sizes = [lowered[f"{k}_stablehlo_lines"] for k in ("train_chunk", "env_step", "mjx_substeps")]
    assert sizes[0] > sizes[1] > sizes[2] > 1000, sizes
    assert all(_positive(lowered[f"{f}_lower_s"]) for f in ("init", "train_chunk", "evaluate"))
    assert not any(k.endswith(("_compile_s", "_run_s")) for k in lowered)


def test_update_cost_times_ours_and_brax_sac_on_the_same_batches_toy_cpu(tmp_path):
    from bench import update_cost

    out = tmp_path / "update_cost.json"
    result = update_cost.main(["--batch-size", "16", "--updates", "2", "--repeats", "2", "--hidden", "8", "8",
                               "--learners", "retd3", "sac", "brax_sac", "--json", str(out)])
    assert json.loads(out.read_text())["results"].keys() == {"retd3", "sac", "brax_sac"}
    for r in result["results"].values():
        assert r["finite"] and len(r["times_s"]) == 2 and _positive(r["ms_per_update"])
        assert math.isclose(r["ms_per_update"], 1e3 * r["median_s"] / 2)
        # the updates' scan is a loop of the compiled module, with kernels in its body
        assert r["loop_kernels"] and max(c["kernels"] for c in r["loop_kernels"]) > 0
    assert result["results"]["brax_sac"]["time_ratio_to_brax_sac"] == 1.0
    with pytest.raises(SystemExit):
        update_cost.main(["--updates", "0"])


def test_loop_kernel_counts_tells_integer_work_from_arithmetic():
    import jax
    import jax.numpy as jnp

    from bench.update_cost import loop_kernel_counts

    def body(carry, _):
        x, i = carry
        return (jnp.tanh(x @ x), i * 3 + 1), None  # a float dot + elementwise; an independent integer op

    def run(x, i):
        return jax.lax.scan(body, (x, i), None, length=5)[0]

    x, i = jnp.ones((8, 8)), jnp.zeros((), jnp.int32)
    counts = loop_kernel_counts(jax.jit(run).lower(x, i).compile().as_text())
    assert len(counts) == 1, counts
    assert counts[0]["kernels"] >= 2 and 1 <= counts[0]["integer_kernels"] < counts[0]["kernels"], counts
    assert loop_kernel_counts(jax.jit(lambda x: x @ x).lower(x).compile().as_text()) == []  # no loop


def test_brax_shim_arrays_carry_the_sharding_brax_pmap_returns():
    # Any other sharding makes Brax's jitted evaluator compile again when it meets pmap outputs
    # (measured: at its 2nd and 3rd evaluation, about 15 s each on an H200).
    import jax

    from bench import brax_peer

    brax_peer.install_device_put_replicated_shim()
    replicated = jax.device_put_replicated({"w": jax.numpy.ones(3)}, jax.local_devices())
    assert replicated["w"].shape == (jax.local_device_count(), 3)
    through_pmap = jax.pmap(lambda t: t, axis_name="i")(replicated)
    assert replicated["w"].sharding == through_pmap["w"].sharding


def test_profile_chunk_puts_kernels_in_their_named_phases_toy_cpu(tmp_path):
    from bench import profile_chunk

    out = tmp_path / "profile.json"
    result = profile_chunk.main(["--num-envs", "8", "--buffer-size", "2000", "--steps-per-chunk", "4", "--json", str(out)])
    assert json.loads(out.read_text())["kernels"] == result["kernels"] > 0
    assert result["updates_in_chunk"] == 4 * result["updates_per_step"]  # the traced chunk learned at every step
    # On the CPU the trace has XLA's thunks; the env's and the learner's carry their scopes' names.
    assert result["phases"]["env_step"]["kernel_s"] > 0 and result["phases"]["learn"]["kernel_s"] > 0
    assert 0 < result["busy_s"] and _positive(result["wall_s"])
    with pytest.raises(SystemExit):
        profile_chunk.main(["--num-envs", "0"])


def test_profile_phase_of_a_kernel_comes_from_its_hlo_name_stack():
    from bench.profile_chunk import busy_time, by_stream, hlo_op_names, idle_before, other_after, phase_of, summarise

    hlo = ('  %loop_fusion.3 = f32[4]{0} fusion(f32[4]{0} %p), kind=kLoop, calls=%f, '
           'metadata={op_name="jit(multi_chunk)/while/body/learn/critic_update/add"}\n'
           '  %gemm.1 = f32[4]{0} custom-call(f32[4]{0} %p), metadata={op_name="jit(multi_chunk)/while/body/env_step/dot"}\n')
    names = hlo_op_names(hlo)
    assert phase_of({"name": "loop_fusion_3", "args": {}}, names) == "critic_update"  # innermost scope wins
    assert phase_of({"name": "sm90_gemm", "args": {"hlo_op": "gemm.1"}}, names) == "env_step"
    assert phase_of({"name": "memcpy32_post", "args": {}}, names) == "other"
    # overlapping kernels count once: [0, 10] U [5, 12] U [20, 21]
    assert busy_time([{"ts": 0, "dur": 10}, {"ts": 5, "dur": 7}, {"ts": 20, "dur": 1}]) == 13
    # each gap goes to the kernel that ends it: 12 -> 20 to "b", 21 -> 30 to "a"; none before the first
    timeline = [{"ts": 30, "dur": 2}, {"ts": 0, "dur": 10}, {"ts": 5, "dur": 7}, {"ts": 20, "dur": 1}]
    assert idle_before(timeline, ["a", "a", "b", "b"]) == {"b": 8, "a": 9}
    # unnamed kernels are placed after the named one before them: 0 "a", 5 other, 20 "b", 30 other
    assert other_after(timeline, ["other", "a", "other", "b"]) == {"a": 1, "b": 1}
    # two streams: the learner's kernel [5, 12] runs beside the env's [0, 10] for 5 us
    # the learner's kernel ran as a node of a CUDA graph, the env's as lone launches
    streams = [{"ts": 0, "dur": 10, "tid": 7, "name": "env"},
               {"ts": 5, "dur": 7, "tid": 9, "name": "learn", "args": {"cuda_graph_id": "5"}},
               {"ts": 20, "dur": 1, "tid": 7, "name": "env"}]
    per_stream = by_stream(streams, ["env_step", "learn", "env_step"])
    assert {k: (v["kernels"], v["graph_kernels"], v["phases"]) for k, v in per_stream.items()} == {
        "7": (2, 0, {"env_step": 2}), "9": (1, 1, {"learn": 1})}
    assert per_stream["7"]["kernel_s"] == pytest.approx(11e-6) and per_stream["9"]["kernel_s"] == pytest.approx(7e-6)
    summary = summarise(streams, 30e-6, {})
    assert summary["busy_s"] == pytest.approx(13e-6) and summary["concurrent_s"] == pytest.approx(5e-6)


def test_profile_host_calls_leave_out_device_kernels_and_python_frames():
    from bench.profile_chunk import host_api_calls

    trace = {"traceEvents": [
        {"ph": "M", "name": "process_name", "pid": 1, "args": {"name": "/device:GPU:0"}},
        {"ph": "M", "name": "process_name", "pid": 2, "args": {"name": "/host:CPU"}},
        {"ph": "X", "pid": 1, "tid": 7, "name": "loop_fusion", "ts": 0, "dur": 5},
        {"ph": "X", "pid": 2, "tid": 3, "name": "cuLaunchKernel", "ts": 0, "dur": 4},
        {"ph": "X", "pid": 2, "tid": 3, "name": "cuLaunchKernel", "ts": 9, "dur": 2},
        {"ph": "X", "pid": 2, "tid": 3, "name": "cuStreamSynchronize", "ts": 20, "dur": 30},
        {"ph": "X", "pid": 2, "tid": 3, "name": "$train.py:12 main", "ts": 0, "dur": 99},
    ]}
    calls = host_api_calls(trace)
    assert calls["events"] == 3
    assert calls["top"] == [{"name": "cuStreamSynchronize", "total_ms": 0.03, "count": 1},
                            {"name": "cuLaunchKernel", "total_ms": 0.006, "count": 2}]


def test_run_gpu_runs_the_stages_picked_records_them_and_skips_those_done_on_a_rerun(tmp_path):
    import os
    import subprocess

    from bench.common import ROOT

    # a stand-in interpreter: records each benchmark's arguments, writes its result file, fails where asked
    fake = tmp_path / "python"
    fake.write_text('#!/bin/sh\necho "$@" >> "$CALLS"\n'
                    'case " $* " in *" $FAIL "*) exit 3;; esac\n'
                    'while [ $# -gt 0 ]; do case $1 in --json|--out) echo "{}" > "$2";; esac; shift; done\n')
    fake.chmod(0o755)
    out, calls = tmp_path / "results", tmp_path / "calls.txt"
    env = dict(os.environ, PYTHON=str(fake), CALLS=str(calls), NUM_ENVS="64", FAIL="bench.brax_peer")

    def run(*stages):
        return subprocess.run(["bash", "bench/run_gpu.sh", str(out), *stages], capture_output=True, text=True,
                              env=env, timeout=60, cwd=ROOT)

    proc = run("compile_time", "train_td3", "brax_sac")
    assert proc.returncode == 0, proc.stderr
    lines = calls.read_text().splitlines()
    assert lines == [f"-m bench.compile_time --num-envs 64 --startup --json {out}/compile_time.json",
                     f"-m bench.train_throughput --algo td3 --num-envs 64 --total-steps 2000000 --eval-every 1000000 "
                     f"--json {out}/train_td3.json",
                     f"-m bench.brax_peer --algo sac --settings matched --num-envs 64 --batch-size 4096 "
                     f"--updates-per-step 16 --total-steps 5e6 --num-evals 10 --json {out}/brax_sac.json"]
    assert (out / "compile_time.json").is_file() and (out / "compile_time.log").is_file()
    ledger = (out / "stages.txt").read_text()
    assert "compile_time: rc 0, " in ledger and "brax_sac: rc 3, " in ledger
    # again: the stages that ended well are skipped, the failed one runs again
    proc = run("compile_time", "train_td3", "brax_sac")
    assert calls.read_text().splitlines()[3:] == [lines[2]]
    assert "compile_time: done already" in proc.stdout
    proc = run("no_such_stage")
    assert proc.returncode == 2 and "unknown stage no_such_stage" in proc.stderr
    assert len(calls.read_text().splitlines()) == 4
    # without stages: all of them, in order, but for those done
    env["FAIL"] = "nothing"
    run()
    called = calls.read_text().splitlines()[4:]
    assert [line.split()[1] for line in called] == ["bench.env_throughput", "bench.env_throughput",
                                                    *["bench.train_throughput"] * 3,
                                                    "bench.brax_peer", "bench.brax_peer", "bench.time_to_walk"]
    assert '--env-config {"terrain": {"kind": "rough"}}' in called[1]
    assert "--algo retd3 --num-envs 1024 4096 16384 " in called[2]


def test_brax_ppo_rates_are_corrected_for_the_epochs_brax_counts_but_does_not_time():
    """Brax's PPO times one training epoch and counts num_resets_per_eval epochs of env steps; the
    peer divides that back out (Playground's 10), and nothing for SAC or the matched settings."""
    import inspect
    import re

    from brax.training.agents.ppo import train as brax_ppo_train

    from bench import brax_peer

    source = inspect.getsource(brax_ppo_train)
    sps = source[source.index("sps = ("):source.index("'training/sps'")]
    assert re.search(r"max\(num_resets_per_eval, 1\)", sps) and "epoch_training_time" in sps
    playground = brax_peer.resolve_settings(brax_peer.parse_args(["--algo", "ppo", "--settings", "playground"]))
    assert brax_peer.sps_overcount(playground, "ppo") == 10
    matched = brax_peer.resolve_settings(brax_peer.parse_args(["--algo", "ppo"]))
    assert brax_peer.sps_overcount(matched, "ppo") == 1
    sac = brax_peer.resolve_settings(brax_peer.parse_args(["--algo", "sac", "--settings", "playground"]))
    assert brax_peer.sps_overcount(sac, "sac") == 1
