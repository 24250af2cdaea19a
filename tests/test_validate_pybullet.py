"""The PyBullet replay (retd3_jax/pybullet_sim.py, validate_pybullet.py) against the MJX env.

Tolerances are the gaps measured in docs/sim2sim.md with about a factor of two of margin; the MJX
step is compiled once for the whole module (about 20-30 s on CPU).
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

from retd3_jax import policy_file, robot
from retd3_jax.envs import walking
from retd3_jax.envs.laikago import default_config
from retd3_jax.pybullet_sim import LaikagoBullet, zero_actor_params

ROOT = Path(__file__).resolve().parents[1]
VALIDATOR = ROOT / "validate_pybullet.py"

# Zero-residual gait, 300 control steps, seeds 0-2, the default model (docs/sim2sim.md): measured
# |PyBullet - MJX| per episode at most 0.058 m forward distance (of 1.2 m), 0.46 mm COM mean, 3.5 mm
# COM band, 19 % energy per step (PyBullet's explicit PD at 4 ms spends more) and 6.1 % return (the
# default r_v's drift penalty charges each simulator's own sideways sway); all survive in both
# (2026-12-25). The tolerances are about twice those.
GAIT_STEPS = 300
GAIT_SEEDS = 3
TOL_DISTANCE = 0.10  # m
TOL_COM_MEAN = 0.002  # m: the stiffer toe contact puts MJX's COM at PyBullet's (4 mm lower under MuJoCo's default)
TOL_COM_BAND = 0.008  # m
TOL_ENERGY_REL = 0.40
TOL_RETURN_REL = 0.10
# `python train.py --algo ppo --num-envs 512` at 5M env steps, seed 0 (tests/test_walking.py).
DEFAULT_POLICY = ROOT / "tests" / "data" / "default_policy.npz"


def _load_validator():
    spec = importlib.util.spec_from_file_location("validate_pybullet", VALIDATOR)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


vp = _load_validator()


def _measured_config():
    """The default env with the 2 Hz generator the tolerances above were measured with. At the 3 Hz
    default the open-loop gait drifts more in MJX and runs 6 % faster there (100 episodes: 3.18 m
    in PyBullet against 3.37 m in MJX; docs/sim2sim.md)."""
    config = default_config()
    config.generator.frequency = 2.0
    return config


@pytest.fixture(scope="module")
def env_config():
    return _measured_config().to_dict()


@pytest.fixture(scope="module")
def mjx(env_config):
    replay = vp.MjxReplay(env_config)
    replay.compile()
    return replay


@pytest.fixture(scope="module")
def bullet(env_config):
    sim = LaikagoBullet(env_config)
    yield sim
    sim.close()


@pytest.fixture(scope="module")
def zero_policy(tmp_path_factory):
    path = tmp_path_factory.mktemp("zero") / "policy.npz"
    return policy_file.save(path, zero_actor_params(), policy_file.task_spec(_measured_config()))


def _cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(VALIDATOR), *args], capture_output=True, text=True, cwd=ROOT, timeout=timeout
    )


def test_initial_observation_matches_mjx(mjx, bullet):
    for seed in range(3):
        obs_mjx = mjx.reset(seed)
        obs_bullet = bullet.reset(joint_angles=mjx.initial_joint_angles())
        # float32 rounding of the same state: 1.2e-7 measured.
        np.testing.assert_allclose(obs_bullet, obs_mjx, atol=1e-5, err_msg=f"seed {seed}")
        assert obs_mjx[24:28].sum() >= 2  # the pose stands on its toes in both


def test_observation_of_an_arbitrary_state_matches_mjx_env(mjx, bullet):
    """Joint order, quaternion order, SDK signs and toe heights read from PyBullet equal the MJX env's
    `_observation` of the same tilted, moving state (acceleration excluded: it needs a step)."""
    p, c = bullet._p, bullet.client
    env = mjx.env
    model = env.mj_model
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    lower, upper = robot.urdf_joint_limits()
    for _ in range(3):
        quat = np.array([1.0, *rng.normal(scale=0.15, size=3)])
        quat /= np.linalg.norm(quat)
        joints = rng.uniform(lower, upper)
        joint_vel = rng.normal(scale=2.0, size=12)
        base = np.array([0.3, -0.2, 0.45])
        data.qpos[:] = np.concatenate([base, quat, joints])
        data.qvel[:] = np.concatenate([rng.normal(size=6), joint_vel])
        mujoco.mj_forward(model, data)
        view = SimpleNamespace(qpos=data.qpos.copy(), qvel=data.qvel.copy(), xpos=data.xpos.copy())
        expected = np.asarray(env._observation(view, np.zeros(3)))

        bullet.reset(joint_angles=joints)
        w, x, y, z = quat
        p.resetBasePositionAndOrientation(bullet.body, base.tolist(), [x, y, z, w], physicsClientId=c)
        for j, angle, vel in zip(bullet.joints, joints, joint_vel):
            p.resetJointState(bullet.body, j, float(angle), float(vel), physicsClientId=c)
        got = bullet.observation(np.zeros(3))
        np.testing.assert_allclose(got[:34], expected[:34], atol=2e-5)
        assert bullet.com_height() == pytest.approx(data.subtree_com[model.body(robot.BASE_LINK).id, 2], abs=1e-6)


def test_initial_noise_has_the_env_distribution(bullet):
    rng = np.random.default_rng(0)
    draws = np.stack([bullet.initial_joint_angles(rng) for _ in range(400)]) - bullet.home[7:]
    noise = default_config().init_joint_noise
    assert np.all(np.abs(draws) <= noise + 1e-12)
    # uniform on [-noise, noise]: mean 0, std noise / sqrt(3)
    assert np.abs(draws.mean(axis=0)).max() < 0.2 * noise
    np.testing.assert_allclose(draws.std(axis=0), noise / np.sqrt(3), rtol=0.15)


def test_zero_residual_gait_agrees_between_simulators(mjx, zero_policy, env_config, tmp_path):
    policy, config = vp.load_policy(zero_policy)
    assert config == env_config
    report = vp.validate(policy, config, episodes=GAIT_SEEDS, steps=GAIT_STEPS, seed=0, mjx=mjx, log=lambda s: None)
    for episode in report["episodes"]:
        pb, mj, gap = episode["pybullet"], episode["mjx"], episode["gap"]
        where = f"seed {episode['seed']}: pybullet {pb} mjx {mj}"
        assert pb["survived"] and mj["survived"], where
        assert abs(gap["forward_distance"]) < TOL_DISTANCE, where
        assert pb["forward_distance"] > 0.8 and mj["forward_distance"] > 0.8, where  # both actually walk
        assert abs(gap["com_mean"]) < TOL_COM_MEAN, where
        assert abs(gap["com_band"]) < TOL_COM_BAND, where
        assert abs(gap["energy_per_step"]) < TOL_ENERGY_REL * mj["energy_per_step"], where
        assert abs(gap["return"]) < TOL_RETURN_REL * abs(mj["return"]), where
    # 300 steps are not the whole episode (and the bare generator's gait fails the standard anyway):
    # no episode walks in either simulator, so they agree on every verdict.
    assert not any(e[s]["walks"] for e in report["episodes"] for s in ("pybullet", "mjx"))
    assert report["walking"]["rate"] == {"pybullet": 0.0, "mjx": 0.0}
    assert report["walking"]["same_verdict"] == 1.0
    speed_gaps = [abs(e["pybullet"]["forward_speed"] - e["mjx"]["forward_speed"]) / e["mjx"]["forward_speed"]
                  for e in report["episodes"]]
    assert report["walking"]["forward_speed_gap"] == pytest.approx(np.mean(speed_gaps))
    # The report survives the trip through JSON and the plot renders.
    report["policy"] = str(zero_policy)
    out = tmp_path / "report.json"
    out.write_text(json.dumps(vp._finite(report)))
    assert json.loads(out.read_text())["episodes"][0]["mjx"]["steps"] == GAIT_STEPS
    vp.write_plot(report, tmp_path / "gap.png")
    assert (tmp_path / "gap.png").stat().st_size > 10_000
    table = vp.format_table(report)
    assert "forward distance" in table and "gap (PB-MJX)" in table
    assert f"same walking verdict in both: {GAIT_SEEDS}/{GAIT_SEEDS} episodes (100 %)" in table
    assert f"walks (episodes){'0/' + str(GAIT_SEEDS):>22s}" in table


def _summary(**changes):
    """An episode summary exactly at the walking standard's thresholds (it walks), with `changes`."""
    std = walking.WALKING_STANDARD
    base = dict(steps=std.episode_length, forward_distance=std.min_forward_distance, y_max_abs=std.max_y_deviation,
                com_band=std.max_com_band, forward_speed=1.0)
    return {**base, **changes}


def test_each_episode_is_judged_by_the_tasks_standard():
    std = walking.WALKING_STANDARD
    assert vp._judged(_summary(), std)["walks"]
    for key, beyond in (("steps", std.episode_length - 1), ("forward_distance", std.min_forward_distance - 0.01),
                        ("y_max_abs", std.max_y_deviation + 0.01), ("com_band", std.max_com_band + 0.001),
                        ("com_band", float("nan"))):
        assert not vp._judged(_summary(**{key: beyond}), std)["walks"], key
    # An env configured with longer episodes needs the whole of them.
    assert not vp._judged(_summary(), std.for_length(std.episode_length + 1))["walks"]


def test_walking_summary_counts_rates_agreement_and_speed_gap():
    std = walking.WALKING_STANDARD
    pairs = [  # (pybullet, mjx) summaries of four episodes
        (_summary(forward_speed=0.9), _summary(forward_speed=1.0)),  # both walk, 10 % slower in PyBullet
        (_summary(y_max_abs=0.5, forward_speed=1.2), _summary(forward_speed=1.0)),  # drifts in PyBullet only
        (_summary(steps=100, forward_speed=0.1), _summary(steps=100, forward_speed=0.2)),  # falls in both
        (_summary(forward_speed=0.3), _summary(com_band=0.1, forward_speed=0.0)),  # MJX made no progress
    ]
    episodes = []
    for pb, mj in pairs:
        pb, mj = vp._judged(pb, std), vp._judged(mj, std)
        episodes.append({"pybullet": pb, "mjx": mj, "same_verdict": pb["walks"] == mj["walks"],
                         "gap": {"forward_speed_rel": vp._speed_gap(pb, mj)}})
    out = vp._walking_summary(episodes, ["pybullet", "mjx"], std)
    assert out["rate"] == {"pybullet": 0.5, "mjx": 0.5}
    assert out["seed_walks"] == {"pybullet": False, "mjx": False}
    assert out["same_verdict"] == 0.5  # episodes 0 and 2
    assert np.isnan(episodes[3]["gap"]["forward_speed_rel"])
    assert out["forward_speed_gap"] == pytest.approx((0.1 + 0.2 + 0.5) / 3)  # NaN left out
    assert out["standard"]["min_forward_distance"] == std.min_forward_distance
    only_pybullet = vp._walking_summary(episodes, ["pybullet"], std)
    assert "same_verdict" not in only_pybullet and only_pybullet["rate"] == {"pybullet": 0.5}


@pytest.mark.slow
@pytest.mark.skipif(not DEFAULT_POLICY.is_file(), reason=f"no trained default policy at {DEFAULT_POLICY}")
def test_a_trained_default_policy_walks_in_both_simulators():
    policy, config = vp.load_policy(DEFAULT_POLICY)
    report = vp.validate(policy, config, episodes=1, seed=0, log=lambda s: None)
    (episode,) = report["episodes"]
    assert episode["pybullet"]["walks"] and episode["mjx"]["walks"], episode
    assert report["walking"]["rate"] == {"pybullet": 1.0, "mjx": 1.0} and report["walking"]["same_verdict"] == 1.0
    # Seed 0 of the replays in docs/sim2sim.md: 1.03 m/s in PyBullet, 1.07 m/s in MJX.
    assert report["walking"]["forward_speed_gap"] < 0.10


def test_main_writes_json_and_plot(mjx, zero_policy, tmp_path, capsys):
    out, plot = tmp_path / "r.json", tmp_path / "r.png"
    rc = vp.main(["--policy", str(zero_policy.parent), "--steps", "20", "--json", str(out), "--plot", str(plot)], mjx=mjx)
    assert rc == 0
    report = json.loads(out.read_text())
    episode = report["episodes"][0]
    for sim in ("pybullet", "mjx"):
        for key in ("return", "reward_velocity", "reward_orientation", "reward_energy", "survived", "fell_at_step",
                    "forward_distance", "forward_speed", "com_band", "com_mean", "y_max_abs", "energy"):
            assert key in episode[sim], (sim, key)
        assert episode[sim]["walks"] is False  # 20 steps are not the whole episode
    assert report["walking"]["rate"] == {"pybullet": 0.0, "mjx": 0.0} and report["walking"]["same_verdict"] == 1.0
    assert plot.stat().st_size > 0
    printed = capsys.readouterr().out
    assert "episode 1/1" in printed and "pybullet" in printed and "mjx" in printed


def test_mjx_model_swaps_only_the_mjx_physics_and_several_policies_compile_once(mjx, zero_policy, tmp_path, capsys):
    default_out, stiff_out = tmp_path / "default.json", tmp_path / "stiff.json"
    assert vp.main(["--policy", str(zero_policy), "--steps", "30", "--json", str(default_out)], mjx=mjx) == 0
    second = tmp_path / "second" / "policy.npz"
    second.parent.mkdir()
    second.write_bytes(zero_policy.read_bytes())
    capsys.readouterr()
    assert vp.main(["--policy", str(zero_policy), str(second.parent), "--steps", "30", "--episodes", "2", "--no-traces",
                    "--mjx-model", '{"contact": {"solref": [0.008, 1]}}', "--json", str(stiff_out)]) == 0
    assert capsys.readouterr().out.count("compiling the MJX env") == 1
    default, stiff = json.loads(default_out.read_text()), json.loads(stiff_out.read_text())
    assert [r["policy"] for r in stiff["policies"]] == [str(zero_policy), str(second)]
    pooled = stiff["all_policies"]
    assert (pooled["policies"], pooled["episodes"], pooled["same_verdict"]) == (2, 4, 1.0)
    assert pooled["policies_walking"] == {"pybullet": 0, "mjx": 0}  # 30 steps are not the whole episode
    first = stiff["policies"][0]
    assert first["mjx_model"]["contact"] == {"solref": [0.008, 1]}
    assert first["mjx_model"]["solver"] == default["env_config"]["solver"]
    assert "mjx_model" not in default and "traces" not in first["episodes"][0] and "traces" in default["episodes"][0]
    # The same policy from the same seeds: the same episodes, whichever file it came from.
    assert stiff["policies"][1]["episodes"][0]["mjx"] == first["episodes"][0]["mjx"]
    assert first["episodes"][0]["pybullet"] == default["episodes"][0]["pybullet"]  # PyBullet is untouched
    # A stiffer toe contact sinks less: MJX's base rides higher (about 1.5 mm standing).
    assert first["episodes"][0]["mjx"]["com_mean"] > default["episodes"][0]["mjx"]["com_mean"] + 5e-4
    with pytest.raises(SystemExit) as exit_info:
        vp.main(["--policy", str(zero_policy), str(second), "--plot", str(tmp_path / "p.png")])
    assert exit_info.value.code == 2 and "--plot, --frames and --gui take one --policy" in capsys.readouterr().err
    for bad, message in (('{"action_scale": 0.1}', "--mjx-model takes a JSON object of solver and contact only"),
                         ("{solver", "--mjx-model is not JSON")):
        with pytest.raises(SystemExit) as exit_info:
            vp.main(["--policy", str(zero_policy), "--mjx-model", bad])
        assert exit_info.value.code == 2 and message in capsys.readouterr().err
    assert vp.main(["--policy", str(zero_policy), "--mjx-model", '{"contact": {"solref": [0.001, 1]}}']) == 2
    assert "--mjx-model: LaikagoWalk config 'contact.solref' must be" in capsys.readouterr().err


def _save_with(path: Path, **changes) -> Path:
    config = default_config()
    for key, value in changes.get("config", {}).items():
        config[key].update(value) if isinstance(value, dict) else config.__setitem__(key, value)
    spec = policy_file.task_spec(config)
    spec.update(changes.get("spec", {}))
    params = zero_actor_params(obs_size=spec["obs_size"], hidden=(8,))
    return policy_file.save(path, params, spec)


def test_spec_mismatches_are_refused(tmp_path):
    # A spec that contradicts its own env config (here: the generator) is refused ...
    other_gen = _save_with(tmp_path / "gen" / "policy.npz", spec={"generator": {**policy_file.task_spec(
        default_config())["generator"], "frequency": 1.5}})
    with pytest.raises(policy_file.PolicyFileError, match=r"generator: policy has .*'frequency': 1.5"):
        vp.load_policy(other_gen)
    # ... while a policy trained with other env settings replays under them.
    trained = _save_with(tmp_path / "scale25" / "policy.npz", config={"action_scale": 0.25, "generator": {"frequency": 1.5}})
    _, env_config = vp.load_policy(trained)
    assert env_config["action_scale"] == 0.25 and env_config["generator"]["frequency"] == 1.5
    other_gain = _save_with(tmp_path / "gain" / "policy.npz", spec={"kp": robot.KP * 2})
    with pytest.raises(policy_file.PolicyFileError, match="kp: policy has"):
        vp.load_policy(other_gain)
    other_obs = _save_with(tmp_path / "obs" / "policy.npz", spec={"obs_size": 36})
    with pytest.raises(policy_file.PolicyFileError, match="obs_size: policy has 36, simulator has 37"):
        vp.load_policy(other_obs)
    reordered = _save_with(tmp_path / "order" / "policy.npz", spec={"joint_names": list(reversed(robot.JOINT_NAMES))})
    with pytest.raises(policy_file.PolicyFileError, match="joint_names"):
        vp.load_policy(reordered)
    # A reward scale is not part of what an action means: accepted, and used for the report.
    rescaled = _save_with(tmp_path / "scale" / "policy.npz", config={"reward": {"velocity_scale": 100.0}})
    assert vp.load_policy(rescaled)[1]["reward"]["velocity_scale"] == 100.0


def test_cli_refuses_a_missing_file(tmp_path):
    result = _cli("--policy", str(tmp_path / "nowhere"), "--no-mjx")
    assert result.returncode == 2, result
    assert "refused" in result.stderr and "no policy file" in result.stderr, result.stderr
    assert "Traceback" not in result.stderr


def test_corrupt_and_mismatched_files_are_clear_errors(tmp_path, capsys):
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"this is not a zip archive" * 10)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(_save_with(tmp_path / "ok" / "policy.npz").read_bytes()[:300])
    other_gen = _save_with(tmp_path / "gen" / "policy.npz", spec={"generator": {"frequency": 1.5}})
    for path, message in ((corrupt, "not a readable policy file"), (truncated, "not a readable policy file"),
                          (other_gen.parent, "generator: policy has")):
        assert vp.main(["--policy", str(path), "--no-mjx"]) == 2
        err = capsys.readouterr().err
        assert "refused" in err and message in err, err


def test_pybullet_only_run_with_frames(zero_policy, tmp_path, capsys):
    frames, out = tmp_path / "frames", tmp_path / "r.json"
    assert vp.main(["--policy", str(zero_policy), "--no-mjx", "--steps", "12", "--frames", str(frames), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "episode 1/1" in printed
    written = sorted(frames.glob("*.png"))
    if "rendering failed" in printed:  # allowed to degrade, but it must say so
        assert not written
    else:
        assert len(written) == vp.FRAMES_PER_EPISODE
    report = json.loads(out.read_text())
    assert "mjx" not in report["episodes"][0] and report["episodes"][0]["pybullet"]["steps"] == 12


def test_frame_writer_degrades_with_a_message(tmp_path, capsys):
    class Broken:
        def render(self):
            raise RuntimeError("no renderer here")

    frames = vp.FrameWriter(tmp_path / "frames", steps=10)
    frames(Broken(), 0, 0)
    frames(Broken(), 0, 9)
    assert not frames.enabled and not frames.written
    assert capsys.readouterr().out.count("rendering failed (RuntimeError: no renderer here)") == 1
