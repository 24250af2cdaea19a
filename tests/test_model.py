"""The MJCF against the URDF that PyBullet simulates: kinematics, masses, inertias, limits, standing."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pybullet as p
import pytest

from retd3_jax import convert_urdf, robot


@pytest.fixture(scope="module")
def mj():
    m = mujoco.MjModel.from_xml_path(str(robot.SCENE_XML))
    return m, mujoco.MjData(m)


@pytest.fixture(scope="module")
def bullet():
    client = p.connect(p.DIRECT)
    body = p.loadURDF(str(convert_urdf.default_urdf_path()), physicsClientId=client)
    joints = {p.getJointInfo(body, j, physicsClientId=client)[1].decode(): j for j in range(p.getNumJoints(body, physicsClientId=client))}
    links = {p.getJointInfo(body, j, physicsClientId=client)[12].decode(): j for j in range(p.getNumJoints(body, physicsClientId=client))}
    yield client, body, joints, links
    p.disconnect(client)


def test_names_match_the_urdf(mj):
    m, _ = mj
    urdf = ET.parse(convert_urdf.default_urdf_path()).getroot()
    urdf_links = {l.get("name") for l in urdf.findall("link")}
    urdf_joints = {j.get("name") for j in urdf.findall("joint") if j.get("type") != "fixed"}
    bodies = {m.body(i).name for i in range(1, m.nbody)}
    joints = {m.joint(i).name for i in range(1, m.njnt)}
    assert bodies == urdf_links
    assert joints == urdf_joints == set(robot.JOINT_NAMES)
    # qpos order = robot.JOINT_NAMES order, and each actuator drives its namesake joint.
    assert [m.joint(i).name for i in range(1, m.njnt)] == list(robot.JOINT_NAMES)
    assert [m.joint(m.actuator(i).trnid[0]).name for i in range(m.nu)] == list(robot.JOINT_NAMES)
    assert m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE and m.body_parentid[m.body("chassis").id] == 0


def test_toe_forward_kinematics_match_pybullet(mj, bullet):
    m, d = mj
    client, body, joints, links = bullet
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(25):
        q = rng.uniform(-2.0, 2.0, 12)
        for i, name in enumerate(robot.JOINT_NAMES):
            p.resetJointState(body, joints[name], q[i], physicsClientId=client)
        p.resetBasePositionAndOrientation(body, [0, 0, 0], [0, 0, 0, 1], physicsClientId=client)
        d.qpos[:] = 0
        d.qpos[3] = 1
        d.qpos[7:] = q
        mujoco.mj_kinematics(m, d)
        for toe in robot.TOE_LINKS:
            bullet_pos = np.array(p.getLinkState(body, links[toe], computeForwardKinematics=1, physicsClientId=client)[4])
            worst = max(worst, np.abs(bullet_pos - d.xpos[m.body(toe).id]).max())
    assert worst < 1e-3, f"toe FK differs from PyBullet by {worst:.2e} m"


def test_masses_and_inertias_are_pybullets(mj, bullet):
    m, _ = mj
    client, body, _, links = bullet
    assert m.body_subtreemass[m.body("chassis").id] == pytest.approx(25.567, abs=1e-6)
    urdf = ET.parse(convert_urdf.default_urdf_path()).getroot()
    for link in urdf.findall("link"):
        name = link.get("name")
        urdf_mass = float(link.find("inertial/mass").get("value"))
        assert m.body_mass[m.body(name).id] == pytest.approx(urdf_mass, rel=1e-9), name
        info = p.getDynamicsInfo(body, links.get(name, -1), physicsClientId=client)
        # PyBullet recomputes inertia from collision shapes; the MJCF must carry those, not the URDF's.
        np.testing.assert_allclose(m.body_inertia[m.body(name).id], info[2], rtol=1e-6, err_msg=name)
        np.testing.assert_allclose(m.body_ipos[m.body(name).id], info[3], atol=1e-9, err_msg=name)
    legs = sum(m.body_subtreemass[m.body(f"{leg}_hip_motor").id] for leg in robot.LEGS)
    assert legs == pytest.approx(11.852, abs=1e-6)


def test_joint_limits_are_the_papers_ranges(mj):
    m, _ = mj
    lower, upper = robot.urdf_joint_limits()
    assert np.all(m.jnt_limited[1:]) and np.all(m.actuator_ctrllimited)
    np.testing.assert_allclose(m.jnt_range[1:, 0], lower, atol=1e-8)
    np.testing.assert_allclose(m.jnt_range[1:, 1], upper, atol=1e-8)
    # Back in SDK angles, the ranges are the paper's Table 2 (knee read as -154.5..-52.5: docs/model.md).
    sdk = np.sort(np.stack([robot.urdf_to_sdk(m.jnt_range[1:, 0]), robot.urdf_to_sdk(m.jnt_range[1:, 1])]), axis=0)
    deg = np.degrees(sdk).T.reshape(4, 3, 2)
    np.testing.assert_allclose(deg, np.broadcast_to([[-46, 46], [-60, 240], [-154.5, -52.5]], (4, 3, 2)), atol=1e-6)
    # The standing pose is inside the limits.
    home = robot.sdk_to_urdf(robot.INIT_SDK_ANGLES)
    assert np.all(home > lower) and np.all(home < upper)


def test_pd_actuators_are_pybullets_gains(mj):
    m, _ = mj
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], robot.KP)
    np.testing.assert_allclose(m.actuator_biasprm[:, 1], -robot.KP)
    np.testing.assert_allclose(m.actuator_biasprm[:, 2], -robot.KD)
    np.testing.assert_allclose(m.actuator_forcerange, np.tile([-robot.TORQUE_LIMIT, robot.TORQUE_LIMIT], (12, 1)))
    assert m.opt.timestep == robot.SIM_DT


def test_only_toes_collide_with_the_floor(mj):
    m, d = mj
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    d.qpos[2] -= 0.01  # press into the floor a little
    mujoco.mj_forward(m, d)
    pairs = {tuple(sorted((m.geom(c.geom1).name, m.geom(c.geom2).name))) for c in d.contact[: d.ncon]}
    assert pairs == {tuple(sorted(("floor", t))) for t in robot.TOE_LINKS}


def test_home_pose_stands_under_pd_for_two_seconds(mj):
    m, d = mj
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    start = d.qpos[:3].copy()
    for _ in range(int(2.0 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    rpy = robot.quat_to_rpy(d.qpos[3:7])
    assert 0.45 < d.qpos[2] < 0.50, d.qpos[2]  # PyBullet stands this pose at 0.479 m
    assert np.linalg.norm(d.qpos[:2] - start[:2]) < 0.01
    assert np.abs(rpy[:2]).max() < 0.02
    assert np.abs(d.qvel).max() < 0.05


def test_converter_reproduces_the_committed_files(tmp_path):
    convert_urdf.convert(convert_urdf.default_urdf_path(), tmp_path)
    (tmp_path / "scene.xml").write_text(convert_urdf._scene_xml(convert_urdf.home_base_height(tmp_path / "laikago.xml") + 0.001))
    for name in ("laikago.xml", "scene.xml"):
        assert (tmp_path / name).read_text() == (robot.MODEL_DIR / name).read_text(), name


def test_rotations_match_mujoco():
    rng = np.random.default_rng(1)
    for _ in range(10):
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        vec = rng.normal(size=3)
        expected = np.zeros(3)
        conj = quat * np.array([1, -1, -1, -1])
        mujoco.mju_rotVecQuat(expected, vec, conj)
        np.testing.assert_allclose(robot.rotate_world_to_body(quat, vec), expected, atol=1e-12)
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, quat)
        roll, pitch, yaw = robot.quat_to_rpy(quat)
        R = mat.reshape(3, 3)
        assert np.isclose(pitch, -np.arcsin(R[2, 0]), atol=1e-9)
        assert np.isclose(yaw, np.arctan2(R[1, 0], R[0, 0]), atol=1e-9)
        assert np.isclose(roll, np.arctan2(R[2, 1], R[2, 2]), atol=1e-9)
