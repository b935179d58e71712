"""The Panda is one robot in both simulators: the MuJoCo plant and the Pinocchio governor model agree.

Real models, no mocks: both load the URDF written by ``cerg_gym.envs.panda_model.panda_urdf_path``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest

from cerg_gym.robot import PointRef
from cerg_gym.envs import panda_model as pm

# Franka Emika, "Robot and interface specifications" (Franka Control Interface documentation).
PUBLISHED_Q_LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
PUBLISHED_Q_UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
PUBLISHED_TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
PUBLISHED_QD_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])

TOL = 1e-8
N_CONFIGS = 50


@pytest.fixture(scope="module")
def robot():
    return pm.build_panda_robot()


@pytest.fixture(scope="module")
def plant():
    model = pm.compile_panda()
    return model, mujoco.MjData(model)


def _configurations(robot, count=N_CONFIGS, seed=20240611):
    rng = np.random.default_rng(seed)
    return rng.uniform(robot.q_lower, robot.q_upper, size=(count, robot.n))


def _forward(plant, q, qd=None, tau=None):
    model, data = plant
    data.qpos[:] = q
    data.qvel[:] = 0.0 if qd is None else qd
    data.ctrl[:] = 0.0 if tau is None else tau
    mujoco.mj_forward(model, data)
    return data


# ------------------------------------------------------------------------------------------------ the file
def test_urdf_is_cached_self_contained_and_has_fixed_fingers():
    path = pm.panda_urdf_path()
    assert path.is_file()
    assert pm.panda_urdf_path() == path
    text = path.read_text()
    assert "package://" not in text
    robot = ET.parse(path).getroot()
    meshes = [mesh.get("filename") for mesh in robot.iter("mesh")]
    assert meshes, "the Panda URDF has meshes"
    for filename in meshes:
        assert Path(filename).is_absolute() and filename.endswith(".stl") and Path(filename).is_file(), filename
    joints = {joint.get("name"): joint for joint in robot.iter("joint")}
    for finger in pm.FINGER_JOINTS:
        assert joints[finger].get("type") == "fixed"
    assert [name for name, joint in joints.items() if joint.get("type") != "fixed"] == list(pm.ARM_JOINTS)
    assert not list(robot.iter("dynamics"))


def test_cache_file_is_written_once_atomically(tmp_path, monkeypatch):
    monkeypatch.setenv("CERG_GYM_CACHE_DIR", str(tmp_path))
    first = pm.panda_urdf_path()
    assert first.parent == tmp_path
    stamp = first.stat().st_mtime_ns
    second = pm.panda_urdf_path()
    assert second == first and second.stat().st_mtime_ns == stamp
    assert [p.name for p in tmp_path.iterdir()] == [first.name], "no temporary files are left behind"


# ------------------------------------------------------------------------------------------------ the limits
def test_seven_dof_with_published_limits_and_armature(robot, plant):
    model, _ = plant
    assert robot.n == 7 and robot.joint_names == pm.ARM_JOINTS
    assert model.nq == model.nv == model.nu == 7
    assert [model.joint(i).name for i in range(model.njnt)] == list(pm.ARM_JOINTS)

    np.testing.assert_array_equal(pm.TORQUE_LIMITS, PUBLISHED_TAU_MAX)
    np.testing.assert_array_equal(pm.SPEED_LIMITS, PUBLISHED_QD_MAX)
    np.testing.assert_array_equal(robot.tau_max, PUBLISHED_TAU_MAX)
    np.testing.assert_array_equal(robot.qd_max, PUBLISHED_QD_MAX)
    np.testing.assert_array_equal(robot.q_lower, PUBLISHED_Q_LOWER)
    np.testing.assert_array_equal(robot.q_upper, PUBLISHED_Q_UPPER)
    np.testing.assert_array_equal(model.jnt_range, np.column_stack([PUBLISHED_Q_LOWER, PUBLISHED_Q_UPPER]))
    assert np.all(model.jnt_limited)

    np.testing.assert_array_equal(robot.armature, np.full(7, 0.1))
    np.testing.assert_array_equal(model.dof_armature, np.full(7, 0.1))
    np.testing.assert_array_equal(model.dof_damping, np.zeros(7))
    np.testing.assert_array_equal(model.dof_frictionloss, np.zeros(7))
    np.testing.assert_array_equal(model.jnt_stiffness, np.zeros(7))

    np.testing.assert_array_equal(model.actuator_ctrlrange, np.column_stack([-PUBLISHED_TAU_MAX, PUBLISHED_TAU_MAX]))
    assert np.all(model.actuator_ctrllimited)
    np.testing.assert_array_equal(model.actuator_gear[:, 0], np.ones(7))
    np.testing.assert_array_equal(model.actuator_trnid[:, 0], np.arange(7))
    assert np.all(model.actuator_gaintype == mujoco.mjtGain.mjGAIN_FIXED)
    assert np.all(model.actuator_biastype == mujoco.mjtBias.mjBIAS_NONE)

    assert model.opt.timestep == 0.001
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    np.testing.assert_array_equal(model.opt.gravity, [0.0, 0.0, -9.81])
    np.testing.assert_array_equal(robot.model.gravity.linear, [0.0, 0.0, -9.81])

    assert np.all((pm.Q_HOME > robot.q_lower) & (pm.Q_HOME < robot.q_upper))


def test_plant_saturates_torques_at_the_limits(plant):
    data = _forward(plant, pm.Q_HOME, tau=3.0 * PUBLISHED_TAU_MAX * np.array([1, -1, 1, -1, 1, -1, 1]))
    np.testing.assert_array_equal(np.abs(data.qfrc_actuator), PUBLISHED_TAU_MAX)


# ------------------------------------------------------------------------------------------------ agreement
def test_flange_and_tcp_at_zero_configuration(robot, plant):
    """Independent check of the frames: at q = 0 the Panda's flange is at (0.088, 0, 0.926) m."""
    data = _forward(plant, np.zeros(7))
    flange = np.array([0.088, 0.0, 0.333 + 0.316 + 0.384 - 0.107])
    tcp = flange - np.array([0.0, 0.0, 0.1034])
    np.testing.assert_allclose(data.site(pm.FLANGE_SITE).xpos, flange, atol=1e-12)
    np.testing.assert_allclose(data.site(pm.TCP_SITE).xpos, tcp, atol=1e-12)
    np.testing.assert_allclose(robot.position(np.zeros(7), pm.FLANGE), flange, atol=1e-12)
    np.testing.assert_allclose(robot.position(np.zeros(7), pm.TCP), tcp, atol=1e-12)


def test_same_total_mass_including_hand_and_fingers(robot, plant):
    model, _ = plant
    moving = [i for i in range(model.nbody) if model.body_weldid[i] != 0]
    pin_mass = sum(robot.model.inertias[j].mass for j in range(1, robot.model.njoints))
    assert abs(model.body_mass[moving].sum() - pin_mass) < 1e-12
    assert abs(pin_mass - (16.062132 + 0.73 + 2 * 0.015)) < 1e-9  # links 1-7, hand, two fingers


def test_mujoco_and_pinocchio_agree(robot, plant):
    model, _ = plant
    flange_site, tcp_site = model.site(pm.FLANGE_SITE).id, model.site(pm.TCP_SITE).id
    errors = dict.fromkeys(("fk", "jacobian", "mass", "gravity"), 0.0)
    mass = np.zeros((7, 7))
    jacp = np.zeros((3, 7))
    for q in _configurations(robot):
        data = _forward(plant, q)
        for site, point in ((flange_site, pm.FLANGE), (tcp_site, pm.TCP)):
            errors["fk"] = max(errors["fk"], np.abs(data.site_xpos[site] - robot.position(q, point)).max())
            mujoco.mj_jacSite(model, data, jacp, None, site)
            errors["jacobian"] = max(errors["jacobian"], np.abs(jacp - robot.jacobian(q, point)).max())
        mujoco.mj_fullM(model, data, mass)
        errors["mass"] = max(errors["mass"], np.abs(mass - robot.mass(q)).max())
        errors["gravity"] = max(errors["gravity"], np.abs(data.qfrc_bias - robot.gravity(q)).max())
    print(f"max |MuJoCo - Pinocchio| over {N_CONFIGS} configurations: {errors}")
    for name, error in errors.items():
        assert error < TOL, f"{name} differs by {error:.3e}"


def test_offset_tool_point_agrees(robot):
    """A point offset from a frame (an eraser on the hand, say): PointRef offsets match a MuJoCo site."""
    offset = (0.03, -0.02, 0.05)
    spec = pm.build_panda_spec()
    spec.body(pm.HAND_BODY).add_site(name="tool", pos=list(offset))
    model = pm.compile_panda(spec)
    data = mujoco.MjData(model)
    site, point = model.site("tool").id, PointRef(pm.HAND_BODY, offset)
    jacp = np.zeros((3, 7))
    worst_p = worst_j = 0.0
    for q in _configurations(robot, count=20, seed=5):
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        mujoco.mj_jacSite(model, data, jacp, None, site)
        worst_p = max(worst_p, np.abs(data.site_xpos[site] - robot.position(q, point)).max())
        worst_j = max(worst_j, np.abs(jacp - robot.jacobian(q, point)).max())
    assert worst_p < TOL and worst_j < TOL, (worst_p, worst_j)


def test_velocity_terms_and_forward_dynamics_agree(robot, plant):
    rng = np.random.default_rng(7)
    worst_bias = worst_qdd = 0.0
    for q in _configurations(robot, count=20, seed=11):
        qd = rng.uniform(-PUBLISHED_QD_MAX, PUBLISHED_QD_MAX)
        tau = rng.uniform(-PUBLISHED_TAU_MAX, PUBLISHED_TAU_MAX)
        data = _forward(plant, q, qd, tau)
        worst_bias = max(worst_bias, np.abs(data.qfrc_bias - robot.bias(q, qd)).max())
        worst_qdd = max(worst_qdd, np.abs(data.qacc - robot.forward_dynamics(q, qd, tau)).max())
    assert worst_bias < TOL, f"C qd + g differs by {worst_bias:.3e}"
    assert worst_qdd < 1e-7, f"forward dynamics differ by {worst_qdd:.3e} rad/s^2"


# ------------------------------------------------------------------------------------------------ contacts
def test_robot_does_not_collide_with_itself(robot, plant):
    model, _ = plant
    for q in _configurations(robot, seed=3):
        data = _forward(plant, q)
        assert data.ncon == 0, f"self-contact at q = {q}"


def test_scene_geoms_collide_with_the_robot():
    spec = pm.build_panda_spec()
    model0 = pm.compile_panda(spec.copy())
    data0 = mujoco.MjData(model0)
    data0.qpos[:] = pm.Q_HOME
    mujoco.mj_forward(model0, data0)
    hand = data0.body(pm.HAND_BODY).xpos.copy()
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05, 0.05, 0.05], pos=hand)
    model = pm.compile_panda(spec)
    data = mujoco.MjData(model)
    data.qpos[pm.arm_qpos_indices(model)] = pm.Q_HOME
    mujoco.mj_forward(model, data)
    assert data.ncon > 0
    robot_bodies = {model.body(name).id for name in (pm.HAND_BODY, "panda_leftfinger", "panda_rightfinger")}
    touching = {int(model.geom_bodyid[g]) for g in data.contact.geom[: data.ncon].ravel()}
    assert touching & robot_bodies, f"contacts between bodies {touching}"


# ------------------------------------------------------------------------------------------------ shared task helpers
def test_a_tool_is_one_fixed_link_whose_frame_is_its_working_point(plant):
    """``panda_tool.panda_robot_with_tool``: the tool's mass and inertia move into the governor's model (as a
    link of a derived URDF, the model's ``source``); the link's frame sits at the tip, oriented as its parent;
    a massless tool adds a frame and no inertia."""
    from cerg_gym.envs.panda_tool import panda_robot_with_tool

    spec = pm.build_panda_spec()
    heavy = spec.body(pm.HAND_BODY).add_body(name="weight")
    heavy.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.02, 0.03, 0.04], pos=[0.01, 0.0, 0.15], mass=0.3,
                   contype=pm.ROBOT_CONTYPE, conaffinity=pm.ROBOT_CONAFFINITY)
    light = spec.body(pm.FLANGE_FRAME).add_body(name="marker")
    light.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.01, 0, 0], pos=[0, 0, 0.1], mass=0.0, density=0.0,
                   contype=pm.ROBOT_CONTYPE, conaffinity=pm.ROBOT_CONAFFINITY)
    model = pm.compile_panda(spec)
    data = mujoco.MjData(model)
    bare = pm.build_panda_robot()
    weighted = panda_robot_with_tool(model, "weight", tip=(0.0, 0.0, 0.2))
    marked = panda_robot_with_tool(model, "marker", frame=pm.FLANGE_FRAME, tip=(0.0, 0.0, 0.1))
    assert "<inertial>" not in Path(marked.source).read_text().split('name="marker"')[1].split("</link>")[0]
    for q in _configurations(bare, count=5):
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        mass = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, mass)
        np.testing.assert_allclose(weighted.mass(q), mass, atol=TOL)
        np.testing.assert_allclose(weighted.gravity(q), data.qfrc_bias, atol=TOL)
        np.testing.assert_allclose(marked.mass(q), bare.mass(q), atol=1e-12)
        rotation, position = weighted.frame_pose(q, "weight")
        np.testing.assert_allclose(position, bare.position(q, PointRef(pm.HAND_BODY, (0.0, 0.0, 0.2))), atol=1e-12)
        np.testing.assert_allclose(rotation, bare.frame_pose(q, pm.HAND_BODY)[0], atol=1e-12)
        np.testing.assert_allclose(marked.frame_pose(q, "marker")[1],
                                   bare.position(q, PointRef(pm.FLANGE_FRAME, (0.0, 0.0, 0.1))), atol=1e-12)


def test_ik_meets_position_orientation_and_axis_tasks_and_refuses_both(robot):
    from cerg_gym.errors import InputError
    from cerg_gym.envs import kinematics as pt

    tcp = pm.TCP
    home_rotation = pt.home_rotation(robot)
    target = robot.position(pm.Q_HOME, tcp) + np.array([0.1, -0.1, -0.05])
    q = pt.solve_ik(robot, tcp, target, rotation=home_rotation)
    np.testing.assert_allclose(robot.position(q, tcp), target, atol=1e-7)
    np.testing.assert_allclose(robot.frame_pose(q, tcp.frame)[0], home_rotation, atol=1e-7)
    axis = np.array([1.0, 0.0, -1.0]) / np.sqrt(2.0)
    q = pt.solve_ik(robot, tcp, target, axis=axis)
    np.testing.assert_allclose(robot.frame_pose(q, tcp.frame)[0][:, 2], axis, atol=1e-7)
    assert np.all(q >= robot.q_lower + pt.START_MARGIN) and np.all(q <= robot.q_upper - pt.START_MARGIN)
    with pytest.raises(InputError, match="not both"):
        pt.solve_ik(robot, tcp, target, rotation=home_rotation, axis=axis)
