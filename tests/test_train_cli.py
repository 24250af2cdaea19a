"""train.py end to end on the CPU: flags, every artefact of a run, kill-and-resume, bad checkpoints."""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import train
from retd3_jax import config, envs, evaluation, launch, policy_file, robot, rundir, runner
from retd3_jax.pybullet_sim import zero_actor_params

ROOT = Path(__file__).resolve().parent.parent
# Small enough for a CPU: 8 envs, tiny networks, 100-step episodes.
SMALL_COMMON = [
    "--num-envs", "8", "--hidden", "32", "32", "--eval-episodes", "1", "--steps-per-chunk", "16",
    "--env-config", '{"episode_length": 100}', "--no-progress",
]
SMALL = SMALL_COMMON + ["--buffer-size", "4000", "--batch-size", "64", "--learning-starts", "200"]  # off-policy


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--num-envs", "0"], "--num-envs"),
        (["--total-steps", "-5"], "--total-steps"),
        (["--total-steps", "2200000000"], "--total-steps"),  # beyond the device's int32 step counter
        (["--n-critics", "1"], "--n-critics"),
        (["--algo", "ppo2"], "--algo"),
        (["--batch-size", "512", "--buffer-size", "256"], "--batch-size"),
        (["--algo", "td3", "--n-critics", "3"], "--n-critics"),
        (["--env-config", '{"episode_lenght": 5}'], "episode_lenght"),
        (["--env-config", "not json"], "--env-config"),
        (["--preset", "turbo"], "--preset"),
        (["--algo", "ppo", "--preset", "fast"], "--preset"),
        (["--algo", "ppo", "--critic-layer-norm"], "--critic-layer-norm"),
        (["--algo", "ppo", "--critic-hidden", "64"], "--critic-hidden"),
        (["--critic-hidden", "64", "0"], "--critic-hidden"),
        (["--preset", "fast", "--buffer-size", "1000"], "--batch-size"),  # its batch of 32768 needs the room
        (["--algo", "sac", "--n-critics", "4"], "--n-critics"),
        (["--algo", "ddpg", "--n-critics", "2"], "--n-critics"),
        (["--algo", "ppo", "--num-envs", "3", "--ppo-unroll-length", "5", "--ppo-num-minibatches", "4"],
         "--ppo-num-minibatches"),
        (["--gamma", "1.5"], "--gamma"),
        (["--tau", "2"], "--tau"),
        (["--critic-lr", "0"], "--critic-lr"),
        (["--algo", "sac", "--alpha", "-1"], "--alpha"),
        (["--start-states", "random"], "--start-states"),
        (["--algo", "ppo", "--overlap-learning"], "--overlap-learning"),
        (["--overlap-learning", "--updates-per-step", "3"], "--policy-delay"),
        (["--learning-starts", "-1"], "--learning-starts"),
        # A key the chosen algorithm does not read is refused, not ignored.
        (["--algo", "ppo", "--critic-lr", "1e-3"], "--critic-lr is read only by"),
        (["--algo", "ppo", "--batch-size", "1024"], "--batch-size is read only by"),
        (["--algo", "td3", "--ppo-clip-eps", "0.3"], "--ppo-clip-eps is read only by ppo"),
        (["--algo", "td3", "--alpha", "0.1"], "--alpha is read only by sac"),
        (["--algo", "sac", "--target-noise", "0.3"], "--target-noise is read only by"),
        (["--algo", "ddpg", "--target-noise-clip", "0.3"], "--target-noise-clip is read only by"),
        (["--algo", "sac", "--exploration-noise", "0.3"], "--exploration-noise is read only by"),
        (["--algo", "ppo", "--action-ramp", "1e6"], "--action-ramp is read only by"),
        (["--action-ramp-start", "1.5"], "--action-ramp-start"),
        (["--action-ramp", "-1"], "--action-ramp"),
        (["--eval-episodes", "0"], "--eval-episodes"),
        (["--hidden", "32", "0"], "--hidden"),
        (["--seeds", "1", "1"], "--seeds"),
        (["--num-envs", "2.5"], "--num-envs"),
        # Non-finite numbers, which pass a `< 0` check, are refused wherever they enter.
        (["--actor-lr", "nan"], "--actor-lr"),
        (["--tau", "nan"], "--tau"),
        (["--exploration-noise", "inf"], "--exploration-noise"),
        (["--algo", "ppo", "--ppo-gae-lambda", "nan"], "--ppo-gae-lambda"),
        (["--env-config", '{"action_scale": NaN}'], "'action_scale' must be finite"),
        (["--env-config", '{"reward": {"velocity_cap": Infinity}}'], "'reward.velocity_cap' must be finite"),
    ],
)
def test_bad_flags_are_refused_naming_the_flag(argv, message, capsys, tmp_path):
    try:
        rc = train.main(argv + ["--logdir", str(tmp_path)])
    except SystemExit as e:  # argparse's own refusals
        rc = e.code
    assert rc == 2
    assert message in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing was started


def test_the_flags_are_the_config_fields():
    # train.py's flags are built from RunConfig's fields: one each, with its help, none besides
    # the process's own.
    p = train.parser()
    dests = {a.dest for a in p._actions if a.dest != "help"}
    assert dests == set(config.FIELDS) | set(train.PROCESS_FLAGS)
    for action in p._actions:
        if action.dest in config.FIELDS:
            assert action.default is None and action.help == config.FIELDS[action.dest].metadata["help"].replace("%", "%%")
            assert config.flag(action.dest) in action.option_strings
    assert p.parse_args(["--num-envs", "1e3", "--seeds", "0", "1"]).num_envs == 1000
    args = vars(p.parse_args([]))
    assert config.resolve_config({k: v for k, v in args.items() if k not in train.PROCESS_FLAGS}) == config.resolve_config({})


def test_every_number_of_a_saved_config_is_checked_naming_its_flag():
    good = config.resolve_config({})
    config.validate(good)
    for key, bad in (("critic_lr", float("nan")), ("gamma", float("inf")), ("num_envs", True), ("total_steps", 2.0),
                     ("seeds", []), ("start_states", "random"), ("progress", "yes"), ("critic_layer_norm", 1),
                     ("critic_hidden", [16, -1]), ("critic_hidden", 64), ("hidden", [])):
        with pytest.raises(ValueError, match=config.flag(key)):
            config.validate(dict(good, **{key: bad}))
    with pytest.raises(ValueError, match="unknown config keys"):
        config.validate(dict(good, learning_rate=1e-3))
    # make() refuses what --env-config refuses.
    with pytest.raises(ValueError, match="'action_scale' must be finite"):
        envs.make("LaikagoWalk", action_scale=float("nan"))


def test_int32_guard_counts_ppo_chunks_as_whole_rollouts():
    # A PPO chunk is whole rollouts (here 1e9 transitions), so a run may overshoot by that much.
    ppo = {"algo": "ppo", "num_envs": 100_000, "ppo_unroll_length": 10_000}
    config.resolve_config({**ppo, "total_steps": 1_000_000_000})  # 1e9 + one 1e9 chunk fits in int32
    with pytest.raises(ValueError, match="--total-steps"):
        config.resolve_config({**ppo, "total_steps": 1_200_000_000})


def test_presets_resolve_to_documented_sizes():
    paper = config.resolve_config({"preset": "paper"})
    assert (paper["num_envs"], paper["batch_size"], paper["updates_per_step"]) == (1, 256, 1)
    assert (paper["critic_lr"], paper["actor_lr"], paper["gamma"], paper["tau"]) == (3e-3, 3e-4, 0.99, 0.005)
    assert (paper["n_critics"], paper["buffer_size"], paper["total_steps"]) == (4, 1_000_000, 1_000_000)
    # Table 3's one gradient update per env step holds at any --num-envs, unless given otherwise.
    wide = config.resolve_config({"preset": "paper", "num_envs": 1024})
    assert (wide["num_envs"], wide["batch_size"], wide["updates_per_step"]) == (1024, 256, 1024)
    assert config.resolve_config({"preset": "paper", "num_envs": 1024, "updates_per_step": 8})["updates_per_step"] == 8
    big = config.resolve_config({"num_envs": 4096})
    assert big["batch_size"] == 4096
    # The parallel preset keeps gradient samples per collected transition at REPLAY_RATIO.
    assert big["batch_size"] * big["updates_per_step"] == config.REPLAY_RATIO * 4096
    assert config.resolve_config({"algo": "td3"})["n_critics"] == 2
    # The parallel preset's learning defaults (docs/training.md has the H100 runs behind them).
    default = config.resolve_config({})
    assert (default["critic_lr"], default["total_steps"]) == (3e-4, 5_000_000)
    assert default["eval_every"] == 500_000 and default["checkpoint_every"] == 500_000
    assert paper["eval_every"] == 100_000 and paper["checkpoint_every"] == 100_000
    sac, ddpg = config.resolve_config({"algo": "sac"}), config.resolve_config({"algo": "ddpg"})
    assert (sac["n_critics"], sac["policy_delay"], sac["alpha"]) == (2, 1, 0.2)
    assert (ddpg["n_critics"], ddpg["policy_delay"]) == (1, 1)
    # Shared hyperparameters are equal across algorithms unless the algorithm defines them.
    for name in ("critic_lr", "actor_lr", "gamma", "tau", "batch_size", "hidden"):
        assert sac[name] == ddpg[name] == default[name], name
    # The critics are the paper's unless asked: as wide as the actor, no LayerNorm, in every preset but fast.
    for cfg in (default, paper, sac, ddpg):
        assert (cfg["critic_hidden"], cfg["critic_layer_norm"]) == ([], False)
        agent = config.train_config(cfg).agent
        assert (agent.critics_hidden, agent.critic_layer_norm) == (tuple(cfg["hidden"]), False)


def _fast_preset_table() -> dict[str, str]:
    """{flag: value} of the fast preset's table in docs/training.md: the bold part of its last column."""
    section = (ROOT / "docs" / "training.md").read_text().split("### The fast preset (FastTD3-style)\n")[1]
    rows = {}
    for line in section.split("\n#")[0].splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        flag = re.fullmatch(r"`(--[a-z-]+)`", cells[0]) if len(cells) == 4 else None
        if flag:
            rows[flag.group(1)] = re.search(r"\*\*(.+?)\*\*", cells[3]).group(1)
    return rows


def _doc_value(text: str, num_envs: int):
    if text in ("on", "off"):
        return text == "on"
    per_env = re.fullmatch(r"(\d+) x `--num-envs`", text)
    if per_env:
        return int(per_env.group(1)) * num_envs
    if re.fullmatch(r"\d+M", text):
        return int(text[:-1]) * 1_000_000
    if re.fullmatch(r"\d+( \d+)+", text):
        return [int(v) for v in text.split()]
    return int(text) if text.isdigit() else float(text)


def test_the_fast_preset_is_what_docs_training_md_says():
    fast = config.resolve_config({"preset": "fast"})
    table = _fast_preset_table()
    key_of = {config.flag(k): k for k in config.FIELDS}
    documented = {key_of[f]: _doc_value(v, fast["num_envs"]) for f, v in table.items()}
    # Every value the preset sets (and the buffer it derives) is in the table, as resolved.
    assert set(config.PRESET_VALUES["fast"]) | {"buffer_size"} <= set(documented)
    assert {k: fast[k] for k in documented} == documented
    assert (fast["num_envs"], fast["batch_size"], fast["updates_per_step"]) == (1024, 32768, 8)
    assert fast["buffer_size"] == 10 * 1024 * 1024 and fast["critic_layer_norm"] is False
    # The algorithm stays --algo's: RE-TD3 with N = 4, or TD3's pair, SAC's and DDPG's policy delay 1.
    assert (fast["algo"], fast["n_critics"], fast["policy_delay"]) == ("retd3", 4, 2)
    td3, sac = config.resolve_config({"preset": "fast", "algo": "td3"}), config.resolve_config({"preset": "fast", "algo": "sac"})
    assert (td3["n_critics"], td3["policy_delay"], sac["policy_delay"]) == (2, 2, 1)
    agent = config.train_config(fast).agent
    assert (agent.hidden, agent.critics_hidden, agent.gamma, agent.tau) == ((512, 256, 128), (1024, 512, 256), 0.97, 0.1)
    # The buffer follows --num-envs (10240 transitions each) unless given; batch and updates stay.
    wide = config.resolve_config({"preset": "fast", "num_envs": 4096})
    assert (wide["buffer_size"], wide["batch_size"], wide["updates_per_step"]) == (10240 * 4096, 32768, 8)
    assert config.resolve_config({"preset": "fast", "buffer_size": 2_000_000})["buffer_size"] == 2_000_000
    assert config.resolve_config({"preset": "fast", "critic_layer_norm": True})["critic_layer_norm"] is True
    p = train.parser()
    assert p.parse_args(["--critic-layer-norm"]).critic_layer_norm is True
    assert p.parse_args(["--no-critic-layer-norm"]).critic_layer_norm is False
    assert p.parse_args(["--critic-hidden", "64", "32"]).critic_hidden == [64, 32]


def test_a_run_saved_before_the_critic_options_resumes_with_the_papers_critics(tmp_path):
    old = {k: v for k, v in config.resolve_config({}).items() if k not in ("critic_hidden", "critic_layer_norm")}
    (tmp_path / "config.json").write_text(json.dumps(old))
    cfg = rundir.load_run_config(tmp_path, {})
    assert (cfg["critic_hidden"], cfg["critic_layer_norm"]) == ([], False)
    assert config.train_config(cfg).agent.critics_hidden == (256, 256)
    with pytest.raises(rundir.RunError, match="--critic-layer-norm"):
        rundir.load_run_config(tmp_path, {"critic_layer_norm": True})


def test_a_run_or_policy_saved_before_the_model_options_keeps_the_model_it_trained_under(tmp_path):
    # Stored before the env had `solver` and `contact` (or only `solver`): 2 Newton iterations and
    # MuJoCo's default contact, not today's default model, on resume and on replay.
    cfg = config.resolve_config({"env": {"solver": {"iterations": 8}, "contact": {"solref": [0.008, 1.0]}}})
    for dropped in (("solver", "contact"), ("contact",)):
        old = dict(cfg, env={k: v for k, v in cfg["env"].items() if k not in dropped})
        (tmp_path / "config.json").write_text(json.dumps(old))
        env = rundir.load_run_config(tmp_path, {})["env"]
        assert env["contact"]["solref"] == [0.02, 1.0]
        assert env["solver"]["iterations"] == (2 if "solver" in dropped else 8)
        spec = policy_file.task_spec(old["env"])
        policy = policy_file.load(policy_file.save(tmp_path / "p.npz", zero_actor_params(), spec))
        assert policy.spec["env_config"]["contact"] == {"solref": [0.02, 1.0]}
        assert policy.spec["env_config"]["solver"]["iterations"] == env["solver"]["iterations"]
        policy.spec["env_config"]["contact"]["solref"][0] = env["contact"]["solref"][0] = 9.0
    # Stored with them: as stored.
    (tmp_path / "config.json").write_text(json.dumps(cfg))
    assert rundir.load_run_config(tmp_path, {})["env"] == cfg["env"]
    policy = policy_file.load(policy_file.save(tmp_path / "p.npz", zero_actor_params(), policy_file.task_spec(cfg["env"])))
    assert policy.spec["env_config"] == cfg["env"]
    assert robot.MODEL_BEFORE_OPTIONS["contact"]["solref"] == [0.02, 1.0]  # the fills were copies


def test_the_fast_preset_trains_at_toy_size_with_layer_norm_critics_and_exports_a_policy_that_loads(tmp_path):
    from retd3_jax import q_bias
    from retd3_jax.agents import off_policy

    small = list(SMALL)
    del small[small.index("--learning-starts"):small.index("--learning-starts") + 2]  # the preset's 0
    rc = train.main(small + ["--preset", "fast", "--critic-hidden", "48", "32", "--critic-layer-norm",
                             "--total-steps", "512", "--eval-every", "512", "--checkpoint-every", "512",
                             "--logdir", str(tmp_path), "--run-name", "fast"])
    assert rc == 0
    run = tmp_path / "fast"
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["preset"] == "fast" and cfg["algo"] == "retd3" and cfg["n_critics"] == 4
    assert (cfg["gamma"], cfg["tau"], cfg["exploration_noise"], cfg["updates_per_step"], cfg["learning_starts"]) == (
        0.97, 0.1, 0.5, 8, 0)
    assert (cfg["num_envs"], cfg["batch_size"], cfg["buffer_size"]) == (8, 64, 4000)  # the toy sizes given
    assert (cfg["hidden"], cfg["critic_hidden"], cfg["critic_layer_norm"]) == ([32, 32], [48, 32], True)
    assert rundir.load_run_config(run, {}) == cfg  # it resumes as saved
    with (run / "metrics.csv").open() as f:
        losses = [float(r["critic_loss"]) for r in csv.DictReader(f) if r["critic_loss"] not in ("", "nan")]
    assert losses and all(np.isfinite(losses))
    # The checkpoint restores into LayerNorm critics of the asked widths, whose scales trained.
    agents = q_bias.RunAgents(run)
    try:
        agent = agents.agent(agents.steps()[-1])
    finally:
        agents.close()
    critic = agent.critic_params["params"]["members"]["mlp"]
    assert set(critic) == {"hidden_0", "norm_0", "hidden_1", "norm_1", "out"}
    assert critic["hidden_0"]["kernel"].shape == (1, 4, 49, 48) and critic["norm_1"]["scale"].shape == (1, 4, 32)
    assert float(jnp.abs(critic["norm_0"]["scale"] - 1).max()) > 1e-4
    q = q_bias.critic_q_fn(agent.config, 12)(jax.tree.map(lambda p: p[0], q_bias.critic_inputs(agent, "online")),
                                            jnp.zeros((3, 37)), jnp.zeros((3, 12)))
    assert q.shape == (4, 3) and bool(jnp.all(jnp.isfinite(q)))
    # The policy file is the actor's dense layers (no LayerNorm there), loads with NumPy alone and
    # acts as the checkpoint's actor on raw observations.
    policy = policy_file.load(run)
    assert [kernel.shape for kernel, _ in policy.layers] == [(37, 32), (32, 32), (32, 12)]
    policy_file.check_spec(policy.spec, policy_file.task_spec(envs.make("LaikagoWalk", episode_length=100).config))
    obs = np.random.default_rng(0).standard_normal((5, 37)).astype(np.float32)
    deployed = jax.tree.map(lambda p: p[0], agent.deployed_actor())
    np.testing.assert_allclose(policy(obs), off_policy.act_deterministic(deployed, obs), rtol=1e-5, atol=1e-5)


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    logdir = tmp_path_factory.mktemp("runs")
    rc = train.main(SMALL + ["--total-steps", "1024", "--eval-every", "512", "--checkpoint-every", "512",
                             "--seeds", "0", "1", "--snapshots", "--logdir", str(logdir), "--run-name", "r"],
                    started=time.time() - 1.0)  # as if the process had spent a second importing
    assert rc == 0
    return logdir / "r"


def test_a_run_writes_every_artefact(finished_run):
    run = finished_run
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["algo"] == "retd3" and cfg["n_critics"] == 4 and cfg["seeds"] == [0, 1]
    with (run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert {r["seed"] for r in rows} == {"0", "1"}
    for column in ("env_steps", "steps_per_sec", "critic_loss", "actor_loss", "q_mean", "episode_return",
                   "step_reward_velocity", "step_reward_orientation", "step_reward_energy", "step_com_height",
                   "step_y_deviation", "eval_return", "eval_com_band", "eval_y_deviation"):
        assert column in rows[0], column
    assert np.isfinite(float(rows[-1]["critic_loss"])) and float(rows[-1]["steps_per_sec"]) > 0
    assert any(p.name.startswith("events") for p in (run / "tb").iterdir())
    assert [p.name for p in (run / "checkpoints").iterdir() if p.name.isdigit()]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["env_steps"] >= 1024 and len(summary["per_seed"]) == 2
    for key in ("eval_return", "eval_com_band", "eval_y_deviation", "wall_clock_s"):
        assert np.isfinite(summary[key]), key
    # Per-episode walking rates land in metrics.csv at every evaluation and in the summary; an
    # untrained actor for 100 steps walks a few metres at most, never 6 m.
    rates = [float(r["eval_walking_rate"]) for r in rows if r["eval_return"]]
    assert len(rates) == 4 and rates == [0.0] * 4
    assert [r["eval_walking_rate"] for r in rows if not r["eval_return"]] == [""] * (len(rows) - 4)
    for seed, p in zip((0, 1), summary["per_seed"]):
        assert p["seed"] == seed and p["eval_walking_rate"] == 0.0
        assert p["time_to_walk_env_steps"] is None and p["time_to_walk_s"] is None
    assert summary["walking_seeds"] == 0 and summary["time_to_walk_env_steps"] is None
    assert summary["eval_episodes"] == 1
    assert "walking (>= 90 % of 1 episodes): 0 of 2 seeds; none reached it" in rundir.format_summary(summary)
    # The final evaluation is the loop's last one (same params, same keys), and the summary says
    # where the process's wall clock went.
    last = {int(r["seed"]): r for r in rows if r["eval_return"] and int(r["env_steps"]) == summary["env_steps"]}
    assert [float(last[s]["eval_return"]) for s in (0, 1)] == pytest.approx([p["eval_return"] for p in summary["per_seed"]])
    seconds = summary["seconds"]
    assert set(seconds) == {"build", "init", "compile", "train", "evaluate", "checkpoint", "finish"}
    assert all(v >= 0 for v in seconds.values()) and seconds["compile"] > 0 and seconds["train"] > 0
    assert sum(seconds.values()) <= summary["wall_clock_s"] + 1e-3
    # Nothing large goes untimed (on the GPU 4.5 s of 15 once did: the keys and the checkpoint
    # manager, 30 %). The untimed glue between phases grows with load: 18 % of this run with two
    # other processes busy on a 2-core CPU.
    assert sum(seconds.values()) >= 0.75 * summary["wall_clock_s"], (seconds, summary["wall_clock_s"])
    # The launch's timeline keeps its causal order: what waits for what is read from it.
    t = summary["timeline_s"]
    assert t["built"] <= t["chunk lowered"] <= t["chunk compiled"] <= t["training starts"], t
    assert t["training starts"] <= t["first chunk done"] <= t["training done"] <= summary["wall_clock_s"], t
    assert t["chunk lowered"] <= t["init compiled"] <= t["init ran"] <= t["training starts"], t
    assert t["chunk lowered"] <= t["evaluation compiled"] <= t["training done"], t
    # the evaluation is traced only once the log is open: both hold the GIL, and training waits for the log
    assert t["chunk lowered"] <= t["metrics log opened"] <= t["evaluation lowered"] <= t["evaluation compiled"], t
    assert t["metrics log opened"] <= t["training starts"], t
    assert summary["startup_s"] >= 1.0  # counted from the process start it was given
    assert (run / "reward_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    traces = np.load(run / "final_eval.npz")
    assert traces["metric_com_height"].shape[:2] == (2, 1)
    # The exported policy loads with NumPy alone, carries the task spec, and acts like the actor.
    policy = policy_file.load(run)
    env = envs.make("LaikagoWalk", episode_length=100)
    policy_file.check_spec(policy.spec, policy_file.task_spec(env.config))
    assert policy.spec["seed"] == 0 and policy.spec["algo"] == "retd3"
    a = policy(np.zeros((3, 37), np.float32))
    assert a.shape == (3, 12) and np.all(np.abs(a) <= 1)
    other = policy_file.load(run / "policy_seed1.npz")
    assert not np.allclose(other(np.ones(37)), policy(np.ones(37)))  # independent seeds
    # --snapshots: every seed's policy at every evaluation; the last ones are the final policies.
    eval_steps = sorted({int(r["env_steps"]) for r in rows if r["eval_return"]})
    assert len(eval_steps) == 2
    names = sorted(p.name for p in (run / "snapshots").iterdir())
    assert names == sorted(f"policy_seed{s}_{e:010d}.npz" for s in (0, 1) for e in eval_steps)
    last = policy_file.load(run / "snapshots" / f"policy_seed1_{eval_steps[-1]:010d}.npz")
    np.testing.assert_array_equal(last(np.ones(37)), other(np.ones(37)))
    first = policy_file.load(run / "snapshots" / f"policy_seed1_{eval_steps[0]:010d}.npz")
    assert first.spec["env_steps"] == eval_steps[0] and not np.allclose(first(np.ones(37)), last(np.ones(37)))


@pytest.mark.parametrize("algo, columns", [("sac", ["alpha"]), ("ddpg", []),
                                           ("ppo", ["entropy", "approx_kl", "policy_std"])])
def test_every_baseline_trains_end_to_end_through_train_py(algo, columns, tmp_path, capsys, monkeypatch):
    # Their compiler options reach XLA (the CPU ignores them); --overlap-learning adds the stream's.
    fast = ["--fast-compile", "--overlap-learning"] if algo == "ddpg" else []
    options_used = []
    compile_lowered = jax.stages.Lowered.compile

    def recording_compile(self, compiler_options=None, **kwargs):
        options_used.append(compiler_options)
        return compile_lowered(self, compiler_options, **kwargs)

    monkeypatch.setattr(jax.stages.Lowered, "compile", recording_compile)
    small = SMALL if algo != "ppo" else SMALL_COMMON + ["--ppo-unroll-length", "16"]  # only the flags it reads
    rc = train.main(small + fast + ["--algo", algo, "--total-steps", "512", "--eval-every", "256",
                                    "--checkpoint-every", "512", "--logdir", str(tmp_path), "--run-name", algo])
    assert rc == 0
    assert ("(--fast-compile)" in capsys.readouterr().out) == bool(fast)
    # init, the training chunk (always with concurrent CUDA graphs) and the evaluation; with
    # --fast-compile only the chunk keeps autotuning
    chunk_options = launch.chunk_compiler_options(launch.FAST_COMPILE_OPTIONS if fast else None)
    expected = [chunk_options] + 2 * [launch.FAST_COMPILE_SIDE_OPTIONS if fast else None]
    assert sorted(map(str, options_used)) == sorted(map(str, expected))
    run = tmp_path / algo
    with (run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    for column in ["critic_loss", "actor_loss", "q_mean", "episode_return", "eval_return", *columns]:
        assert column in rows[0], column
    assert all(np.isfinite(float(r["critic_loss"])) for r in rows if r["critic_loss"] not in ("", "nan"))
    assert json.loads((run / "config.json").read_text())["overlap_learning"] == bool(fast)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["algo"] == algo and summary["env_steps"] >= 512 and np.isfinite(summary["eval_return"])
    policy = policy_file.load(run)
    assert policy.spec["algo"] == algo and policy(np.zeros(37)).shape == (12,)
    assert [p.name for p in (run / "checkpoints").iterdir() if p.name.isdigit()]


def test_a_seed_trains_and_evaluates_alike_whatever_seeds_run_beside_it():
    init_both, eval_both = evaluation.seed_keys([0, 1])
    init_alone, eval_alone = evaluation.seed_keys([1])
    np.testing.assert_array_equal(init_both[1], init_alone[0])
    np.testing.assert_array_equal(eval_both[1], eval_alone[0])
    assert not np.array_equal(eval_both[0], eval_both[1])
    assert not np.array_equal(eval_alone[0], init_alone[0])  # evaluation starts are not training's


def test_learning_sweep_tabulates_the_runs_evaluations(finished_run, tmp_path):
    from bench import learning_sweep

    curve = learning_sweep.eval_curve(finished_run / "metrics.csv")
    with (finished_run / "metrics.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r["eval_return"]]
    assert [c["env_steps"] for c in curve] == sorted({int(r["env_steps"]) for r in rows})
    last = [float(r["eval_return"]) for r in rows if int(r["env_steps"]) == curve[-1]["env_steps"]]
    assert curve[-1]["eval_return"] == pytest.approx(np.mean(last))  # mean over the two seeds
    assert curve[-1]["wall_time"] > curve[0]["wall_time"] > 0
    # A sweep of one failing run still writes sweep.json, keeps only the KEEP files, and fails.
    rc = learning_sweep.main(["--out", str(tmp_path), "--run", "bad", "--num-envs 0"])
    assert rc == 1
    result = json.loads((tmp_path / "sweep.json").read_text())
    assert result[0]["name"] == "bad" and result[0]["rc"] == 2 and result[0]["curve"] == []
    # Side by side: every run is recorded, each with its own log naming its error.
    rc = learning_sweep.main(["--out", str(tmp_path / "p"), "--parallel", "2",
                              "--run", "envs", "--num-envs 0", "--run", "algo", "--algo nope"])
    assert rc == 1
    result = json.loads((tmp_path / "p" / "sweep.json").read_text())
    assert sorted(r["name"] for r in result) == ["algo", "envs"] and all(r["rc"] == 2 for r in result)
    assert "--num-envs" in (tmp_path / "p" / "envs.log").read_text()
    assert "--algo" in (tmp_path / "p" / "algo.log").read_text()
    assert learning_sweep.kept("policy.npz", []) and not learning_sweep.kept("checkpoints", ["--snapshots"])
    assert learning_sweep.kept("snapshots", ["--snapshots"]) and not learning_sweep.kept("snapshots", [])
    # A later sweep into the same folder adds its runs to the record instead of replacing it.
    assert learning_sweep.main(["--out", str(tmp_path / "p"), "--run", "envs", "--num-envs -1"]) == 1
    result = json.loads((tmp_path / "p" / "sweep.json").read_text())
    assert sorted(r["name"] for r in result) == ["algo", "envs"]


def test_overlap_learning_is_a_setting_a_resume_may_change(finished_run):
    assert json.loads((finished_run / "config.json").read_text())["overlap_learning"] is False
    assert rundir.load_run_config(finished_run, {"overlap_learning": None})["overlap_learning"] is False
    assert rundir.load_run_config(finished_run, {"overlap_learning": True})["overlap_learning"] is True
    assert train.parser().parse_args(["--no-overlap-learning"]).overlap_learning is False
    assert train.parser().parse_args([]).overlap_learning is None  # the saved or default setting
    with pytest.raises(rundir.RunError, match="--num-envs"):
        rundir.load_run_config(finished_run, {"num_envs": 16})


def test_an_existing_run_is_not_overwritten(finished_run, capsys):
    with pytest.raises(rundir.RunError, match="already holds a run"):
        runner.run(config.resolve_config({}), finished_run)


def test_a_run_keeps_its_whole_env_config_when_env_defaults_change(tmp_path, monkeypatch):
    cfg = config.resolve_config({"env": {"episode_length": 100}})
    assert cfg["env"] == envs.resolved_config(episode_length=100)
    assert cfg["env"]["action_scale"] == envs.default_config().action_scale  # stored, not just the override
    run = tmp_path / "r"
    run.mkdir()
    (run / "config.json").write_text(json.dumps(cfg))
    (tmp_path / "old").mkdir()  # a run saved before whole env configs were stored
    (tmp_path / "old" / "config.json").write_text(json.dumps(dict(cfg, env={"episode_length": 100})))

    from retd3_jax.envs import laikago

    original = laikago.default_config

    def newer_defaults():
        c = original()
        c.action_scale = 0.3
        return c

    monkeypatch.setattr(laikago, "default_config", newer_defaults)
    resumed = rundir.load_run_config(run, {})
    assert resumed["env"]["action_scale"] == cfg["env"]["action_scale"] != 0.3
    assert rundir.load_run_config(tmp_path / "old", {})["env"]["action_scale"] == 0.3  # it only ever had overrides
    # The same --env-config again is no conflict; another one is.
    assert rundir.load_run_config(run, {"env": {"episode_length": 100}})["env"] == cfg["env"]
    with pytest.raises(rundir.RunError, match="--env-config"):
        rundir.load_run_config(run, {"env": {"episode_length": 50}})


def test_start_states_are_a_run_setting_that_resume_keeps(tmp_path):
    assert config.resolve_config({})["start_states"] == "fixed"
    with pytest.raises(ValueError, match="--start-states"):
        config.resolve_config({"start_states": "random"})
    cfg = config.resolve_config({"start_states": "fresh"})
    run = tmp_path / "r"
    run.mkdir()
    (run / "config.json").write_text(json.dumps(cfg))
    assert rundir.load_run_config(run, {})["start_states"] == "fresh"
    with pytest.raises(rundir.RunError, match="--start-states: run has 'fresh', asked for 'fixed'"):
        rundir.load_run_config(run, {"start_states": "fixed"})
    # Runs saved before the setting existed resume with fixed starts, as nearly all of them trained ...
    (run / "config.json").write_text(json.dumps({k: v for k, v in cfg.items() if k != "start_states"}))
    assert rundir.load_run_config(run, {})["start_states"] == "fixed"
    # ... or fresh, as the checkpoints of a run that trained so need.
    assert rundir.load_run_config(run, {"start_states": "fresh"})["start_states"] == "fresh"


def _checkpoint_steps(run: Path) -> list[int]:
    d = run / "checkpoints"
    return sorted(int(p.name) for p in d.iterdir() if p.name.isdigit()) if d.exists() else []


def test_keep_checkpoints_0_keeps_every_one_and_a_resume_may_change_it(tmp_path, capsys):
    from retd3_jax import q_bias

    run = tmp_path / "k"
    argv = SMALL + ["--total-steps", "640", "--checkpoint-every", "128", "--eval-every", "640"]
    assert train.main(argv + ["--keep-checkpoints", "0", "--logdir", str(tmp_path), "--run-name", "k"]) == 0
    assert _checkpoint_steps(run) == [128, 256, 384, 512, 640]
    agents = q_bias.RunAgents(run)  # what a bias curve over training reads
    try:
        assert agents.steps() == [128, 256, 384, 512, 640]
    finally:
        agents.close()
    assert train.main(["--resume", str(run), "--total-steps", "896", "--keep-checkpoints", "2", "--no-progress"]) == 0
    assert _checkpoint_steps(run) == [768, 896]
    assert json.loads((run / "config.json").read_text())["keep_checkpoints"] == 2
    assert train.main(SMALL + ["--keep-checkpoints", "-1", "--logdir", str(tmp_path), "--run-name", "bad"]) == 2
    assert "--keep-checkpoints must be an integer >= 0, got -1" in capsys.readouterr().err


def test_a_killed_run_resumes_from_its_last_checkpoint(tmp_path):
    run = tmp_path / "k"
    cmd = [sys.executable, str(ROOT / "train.py"), *SMALL, "--total-steps", "100000", "--eval-every", "100000",
           "--checkpoint-every", "256", "--seeds", "0", "1", "--logdir", str(tmp_path), "--run-name", "k"]
    # Same shapes as `finished_run`, so the subprocess finds its programs in the compilation cache.
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=os.environ.copy())
    deadline = time.time() + 600
    try:
        while len(_checkpoint_steps(run)) < 2 and time.time() < deadline and proc.poll() is None:
            time.sleep(0.5)
    finally:
        proc.send_signal(signal.SIGKILL)  # no chance to clean up: the worst case
        err = proc.communicate()[1].decode()
    steps = _checkpoint_steps(run)
    assert len(steps) >= 1, err[-2000:]
    last = steps[-1]

    target = last + 256
    rc = train.main(["--resume", str(run), "--total-steps", str(target), "--no-progress"])
    assert rc == 0
    summary = json.loads((run / "summary.json").read_text())
    assert last < summary["env_steps"] <= target + 128
    assert summary["startup_s"] is None  # called as a function: no process start to count from
    with (run / "metrics.csv").open() as f:
        env_steps = [int(r["env_steps"]) for r in csv.DictReader(f)]
    seed0 = env_steps[::2]  # rows alternate seed 0, seed 1
    assert env_steps[1::2] == seed0
    assert seed0 == sorted(seed0) and len(seed0) == len(set(seed0))  # no duplicated rows
    assert seed0[0] == 128 and seed0[-1] == summary["env_steps"]  # none lost before the checkpoint


def test_a_crash_in_the_loop_saves_the_state_with_its_metrics_closes_everything_and_resumes(tmp_path, monkeypatch,
                                                                                         capsys):
    run = tmp_path / "c"
    closed = []
    real_export, real_ckpt_close, real_log_close = rundir.export_policies, rundir.Checkpoints.close, rundir.MetricsLog.close

    def export_then_fail(cfg, env, actor_params, env_steps, *args):
        if int(np.asarray(env_steps)[0]) == 3 * 128:  # the third chunk's snapshots: say the disk filled up
            raise OSError(28, "No space left on device")
        return real_export(cfg, env, actor_params, env_steps, *args)

    monkeypatch.setattr(runner, "CHECKPOINT_AFTER_S", float("inf"))  # only the crash saves
    monkeypatch.setattr(rundir, "export_policies", export_then_fail)
    monkeypatch.setattr(rundir.Checkpoints, "close", lambda self: (closed.append("checkpoints"), real_ckpt_close(self)))
    monkeypatch.setattr(rundir.MetricsLog, "close", lambda self: (closed.append("log"), real_log_close(self)))
    # Same shapes as `finished_run`, whose programs are in the compilation cache.
    rc = train.main(SMALL + ["--total-steps", "100000", "--eval-every", "128", "--checkpoint-every", "100000",
                             "--snapshots", "--seeds", "0", "1", "--logdir", str(tmp_path), "--run-name", "c"])
    assert rc == 2
    assert _checkpoint_steps(run) == [384]  # no periodic checkpoint was due: the crash saved this one ...
    assert _metrics_steps(run) == [128, 256, 384]  # ... with its metrics row, evaluation included
    with (run / "metrics.csv").open() as f:
        assert [r["eval_return"] != "" for r in csv.DictReader(f)] == [True] * 6
    err = capsys.readouterr().err
    assert (f"training failed after 384 env steps; the last checkpoint is at 384 env steps. "
            f"Continue with: python train.py --resume {run}") in err
    assert "train.py: error: [Errno 28] No space left on device" in err and "Traceback" not in err
    assert "checkpoints" in closed and "log" in closed  # no orbax threads, no open event file
    monkeypatch.setattr(rundir, "export_policies", real_export)
    assert train.main(["--resume", str(run), "--total-steps", "640", "--no-progress"]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["env_steps"] == 640
    assert _metrics_steps(run) == [128, 256, 384, 512, 640]  # none lost, none twice


def test_metrics_that_cannot_be_written_keep_their_chunk_out_of_the_checkpoints(tmp_path, monkeypatch, capsys):
    real_add = rundir.MetricsLog.add

    def full_disk_from_384(self, env_steps, *args):
        if env_steps >= 384:
            raise OSError(28, "No space left on device")
        return real_add(self, env_steps, *args)

    monkeypatch.setattr(runner, "CHECKPOINT_AFTER_S", float("inf"))
    monkeypatch.setattr(rundir.MetricsLog, "add", full_disk_from_384)
    run = tmp_path / "m"
    assert train.main(SMALL + ["--total-steps", "100000", "--eval-every", "100000", "--checkpoint-every", "256",
                               "--seeds", "0", "1", "--logdir", str(tmp_path), "--run-name", "m"]) == 2
    err = capsys.readouterr().err
    assert "training failed, and writing its metrics failed too (OSError: [Errno 28] No space left on device)" in err
    assert f"training failed; the last checkpoint is at 256 env steps. Continue with: python train.py --resume {run}" in err
    assert _checkpoint_steps(run) == [256] and _metrics_steps(run) == [128, 256]


def test_a_logdir_that_is_a_file_is_refused_with_a_message(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    assert train.main(SMALL + ["--logdir", str(tmp_path / "file"), "--run-name", "r"]) == 2
    assert "cannot make the run directory" in capsys.readouterr().err


def test_bad_checkpoints_are_clear_errors(finished_run, tmp_path, capsys, monkeypatch):
    run = tmp_path / "copy"
    shutil.copytree(finished_run, run)

    def no_compiling(lowered, *args, **kwargs):
        raise AssertionError(f"compiled {lowered} before refusing the checkpoint")

    # Each refusal comes before compilation, which on a GPU takes tens of seconds (and minutes here).
    monkeypatch.setattr(jax.stages.Lowered, "compile", no_compiling)
    # Other flags than the saved run's: refused before anything loads.
    assert train.main(["--resume", str(run), "--n-critics", "3"]) == 2
    assert "incompatible" in capsys.readouterr().err
    # A config edited to other network sizes no longer fits the stored arrays.
    cfg = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps(dict(cfg, hidden=[16, 16])))
    assert train.main(["--resume", str(run), "--total-steps", "5000"]) == 2
    err = capsys.readouterr().err
    assert "does not fit" in err and "--start-states fresh" not in err  # the hint is for old configs only
    # A config from before start_states existed: fixed starts are assumed, and the error says so.
    (run / "config.json").write_text(json.dumps({k: v for k, v in cfg.items() if k != "start_states"} | {"hidden": [16, 16]}))
    assert train.main(["--resume", str(run), "--total-steps", "5000"]) == 2
    assert "resume it with --start-states fresh" in capsys.readouterr().err
    (run / "config.json").write_text(json.dumps(cfg))
    # Corrupt array data. In a process of its own: orbax's failed reads leave coroutines on its
    # event loop until the interpreter exits, and their warnings there once broke pytest's teardown.
    for p in (run / "checkpoints").rglob("*"):
        if p.is_file() and p.stat().st_size > 1000:
            p.write_bytes(b"garbage" * 10)
    before = (run / "config.json").read_text()
    resumed = subprocess.run([sys.executable, str(ROOT / "train.py"), "--resume", str(run), "--total-steps", "5000"],
                             cwd=ROOT, capture_output=True, text=True, timeout=600, env=os.environ.copy())
    assert resumed.returncode == 2 and "corrupt" in resumed.stderr, resumed.stderr[-2000:]
    assert "compiled the training chunk" not in resumed.stdout  # refused before compiling
    assert (run / "config.json").read_text() == before  # a refused resume leaves the run as it was
    # No checkpoint at all.
    shutil.rmtree(run / "checkpoints")
    assert train.main(["--resume", str(run), "--total-steps", "5000"]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    assert train.main(["--resume", str(tmp_path / "nowhere")]) == 2
    assert "no config.json" in capsys.readouterr().err


def test_train_py_as_a_script_leaves_every_file_complete(tmp_path):
    # As a script train.py ends with os._exit (no interpreter teardown): nothing may be lost by it.
    cmd = [sys.executable, str(ROOT / "train.py"), *SMALL, "--total-steps", "1024", "--eval-every", "512",
           "--checkpoint-every", "512", "--seeds", "0", "1", "--logdir", str(tmp_path), "--run-name", "s"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900, env=os.environ.copy())
    assert proc.returncode == 0, proc.stderr[-2000:]
    run = tmp_path / "s"
    summary = json.loads((run / "summary.json").read_text())
    assert summary["env_steps"] >= 1024 and summary["startup_s"] > 0
    assert proc.stdout.rstrip().splitlines()[-1].startswith("run directory")  # stdout flushed to its end
    with (run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * summary["env_steps"] // 128  # a row per report (16 steps x 8 envs) and seed
    # TensorBoard's event file holds the last report's scalars, the evaluation's among them.
    events = b"".join(p.read_bytes() for p in (run / "tb").iterdir() if p.name.startswith("events"))
    assert b"eval_return" in events and b"critic_loss" in events
    assert _checkpoint_steps(run)[-1] == summary["env_steps"]
    assert policy_file.load(run / policy_file.POLICY_FILENAME) is not None
    assert (run / "reward_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _launch(tmp_path: Path, name: str) -> subprocess.Popen:
    """train.py in a subprocess, long enough to be stopped; same shapes as `finished_run`, so it
    finds its programs in the compilation cache."""
    cmd = [sys.executable, str(ROOT / "train.py"), *SMALL, "--total-steps", "100000", "--eval-every", "100000",
           "--checkpoint-every", "256", "--seeds", "0", "1", "--logdir", str(tmp_path), "--run-name", name]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=os.environ.copy())


def _wait_for(condition, proc: subprocess.Popen, timeout: float = 600) -> None:
    deadline = time.time() + timeout
    while not condition() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert condition(), "the run ended or timed out first"


def _metrics_steps(run: Path) -> list[int]:
    with (run / "metrics.csv").open() as f:
        return [int(r["env_steps"]) for r in csv.DictReader(f)][::2]  # rows alternate seed 0, seed 1


@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_stops_after_the_chunk_with_its_checkpoint_and_policy(tmp_path, signum, code):
    run = tmp_path / "t"
    proc = _launch(tmp_path, "t")
    _wait_for(lambda: _checkpoint_steps(run), proc)
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == code, err[-2000:]
    assert f"{signal.Signals(signum).name}: stopping after the current chunk" in err
    stopped = [line for line in out.splitlines() if line.startswith("stopped after")]
    assert stopped and "--resume" in stopped[0] and "policy.npz" in stopped[0], out[-2000:]
    steps = int(stopped[0].split()[2].replace(",", ""))
    # The state at the stop is saved (not only the last periodic one), its row is in the log, and
    # its policy is exported.
    assert _checkpoint_steps(run)[-1] == steps and f"last checkpoint at {steps:,} env steps" in stopped[0]
    assert _metrics_steps(run)[-1] == steps
    assert policy_file.load(run / policy_file.POLICY_FILENAME).spec["env_steps"] == steps


def test_ctrl_c_twice_stops_at_once_and_the_run_continues(tmp_path):
    run = tmp_path / "i"
    proc = _launch(tmp_path, "i")
    _wait_for(lambda: len(_checkpoint_steps(run)) >= 1, proc)
    proc.send_signal(signal.SIGINT)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err, err[-2000:]
    stopped = [line for line in out.splitlines() if line.startswith("stopped")]
    assert stopped and f"--resume {run}" in stopped[0], out[-2000:]
    last = _checkpoint_steps(run)[-1]
    assert f"last checkpoint at {last:,} env steps" in stopped[0]
    assert train.main(["--resume", str(run), "--total-steps", str(last + 256), "--no-progress"]) == 0
    seed0 = _metrics_steps(run)
    assert seed0 == sorted(set(seed0)) and seed0[0] == 128  # nothing duplicated, nothing lost before the checkpoint


def test_a_run_stopped_while_compiling_trains_again_under_its_name(tmp_path, capsys):
    run = tmp_path / "c"
    proc = _launch(tmp_path, "c")
    _wait_for(lambda: (run / "config.json").is_file(), proc)  # written first, before the env is built
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err, err[-2000:]
    assert f"stopped before training began; no checkpoint yet, so --resume trains it again from the start. " \
           f"Continue with: python train.py --resume {run}" in out
    assert not _checkpoint_steps(run)
    # Relaunching the same name points at --resume, and --resume trains it from the start.
    assert train.main(SMALL + ["--logdir", str(tmp_path), "--run-name", "c"]) == 2
    assert "stopped before its first checkpoint; pass --resume" in capsys.readouterr().err
    assert train.main(["--resume", str(run), "--total-steps", "256", "--no-progress"]) == 0
    assert "has no checkpoint yet: training it again from the start" in capsys.readouterr().out
    assert _metrics_steps(run) == [128, 256]
    assert json.loads((run / "summary.json").read_text())["env_steps"] == 256


def test_cpu_deadlock_guard_pins_large_cpu_batches_to_one_core():
    # In a fresh process (the guard changes the process's CPU affinity, and must run before JAX
    # computes anything): above CPU_SAFE_BATCH on a CPU-only JAX it pins to one core, below it not.
    code = ("import os, train; pinned = train.avoid_cpu_deadlock({n}); "
            "print(pinned, len(os.sched_getaffinity(0)))")
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    cores = len(os.sched_getaffinity(0))
    for n, expected in ((train.CPU_SAFE_BATCH, f"False {cores}"), (train.CPU_SAFE_BATCH + 1, "True 1")):
        out = subprocess.run([sys.executable, "-c", code.format(n=n)], cwd=ROOT, env=env, capture_output=True,
                             text=True, check=True).stdout.split("\n")[-2]
        assert out == expected, (n, out)


def test_observation_normalisation_is_on_but_for_the_paper_presets_off_policy_runs_and_kept_by_a_resume(tmp_path):
    for algo in ("retd3", "td3", "sac", "ddpg", "ppo"):
        assert config.resolve_config({"algo": algo})["normalize_observations"] is True
        assert config.resolve_config({"algo": algo, "preset": "paper"})["normalize_observations"] is (algo == "ppo")
        assert config.resolve_config({"algo": algo, "normalize_observations": False})["normalize_observations"] is False
    assert config.train_config(config.resolve_config({})).agent.normalize_observations
    assert not config.train_config(config.resolve_config({"preset": "paper"})).agent.normalize_observations
    assert not config.ppo_config(config.resolve_config({"algo": "ppo", "normalize_observations": False})).ppo.normalize_observations
    p = train.parser()
    assert p.parse_args(["--normalize-observations"]).normalize_observations is True
    assert p.parse_args(["--no-normalize-observations"]).normalize_observations is False
    with pytest.raises(ValueError, match="--normalize-observations"):
        config.validate(dict(config.resolve_config({}), normalize_observations="yes"))
    # A run saved before the option existed trained as its learner's default did.
    for algo, default in (("td3", False), ("ppo", True)):
        old = {k: v for k, v in config.resolve_config({"algo": algo}).items() if k != "normalize_observations"}
        (tmp_path / algo).mkdir()
        (tmp_path / algo / "config.json").write_text(json.dumps(old))
        assert rundir.load_run_config(tmp_path / algo, {})["normalize_observations"] is default
    with pytest.raises(rundir.RunError, match="--normalize-observations"):
        rundir.load_run_config(tmp_path / "td3", {"normalize_observations": True})
    assert rundir.load_run_config(tmp_path / "td3", {"normalize_observations": False})["normalize_observations"] is False
