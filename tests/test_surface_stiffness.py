"""The soft surfaces are as stiff as their declarations and the scenes' comments say (docs/contact.md, A3).

Measured on each task's own MuJoCo scene, quasi-statically: the arm's PD law holds the pose that touches the
surface (the Python path, the law's torque into the motors) while a force ramps at the tool's point into the
surface and is held until the arm is at rest; then the normal force of the robot's contacts with the surface
[N] against the deepest of their penetrations [m]. A surface declared with a ``stiffness`` ``k`` must push at
most ``k d`` at depth ``d``, so that ``1/2 k d^2`` bounds what it stores; the constraint that carries ``k``
must read ``d`` from the geometry the way MuJoCo does.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import cerg_gym.envs  # noqa: F401 (registers the tasks)
from cerg_gym.envs import kinematics as ik
from cerg_gym.envs import panda_model as pm
from cerg_gym.envs import push as pu
from cerg_gym.envs import push_scene
from cerg_gym.envs import wall_slide as ws
from cerg_gym.envs import wipe as wp
from cerg_gym.envs.two_link import TOOL as RR_TOOL
from cerg_gym.envs.two_link import WALL_X as RR_WALL_X

AT_REST = 5e-3  # [rad/s]: the largest joint speed of a settled press


@dataclass(frozen=True)
class Pressed:
    """One settled press: the external force [N], the contacts' summed normal force [N], the deepest
    contact's penetration [m], how many contacts, the declaring constraint's deepest depth [m] and the
    largest joint speed [rad/s]."""

    applied: float
    force: float
    depth: float
    contacts: int
    declared_depth: float
    speed: float

    @property
    def stiffness(self) -> float:
        """Normal force per depth [N/m]."""
        return self.force / self.depth


@pytest.fixture(scope="module")
def wall():
    env = gym.make("cerg_gym/PandaWallSlide-v0").unwrapped
    env.reset(seed=0)
    return env


@pytest.fixture(scope="module")
def wipe():
    env = gym.make("cerg_gym/PandaWipe-v0").unwrapped
    env.reset(seed=0)
    return env


@pytest.fixture(scope="module")
def push():
    env = gym.make("cerg_gym/PandaPush-v0", sleep=False, block_jitter=0.0).unwrapped
    env.reset(seed=0)
    return env


def _contact(env, surface: np.ndarray) -> tuple[float, float, int]:
    """The robot's contacts with the geoms ``surface`` in ``env.data``: summed normal force [N], deepest
    penetration [m], count."""
    model, data = env.model, env.data
    robot, surface = set(env.robot_geoms.tolist()), set(np.asarray(surface).tolist())
    wrench, force, depth, count = np.zeros(6), 0.0, 0.0, 0
    for index in range(data.ncon):
        contact = data.contact[index]
        pair = {int(contact.geom1), int(contact.geom2)}
        if pair & robot and pair & surface:
            mujoco.mj_contactForce(model, data, index, wrench)
            force, depth, count = force + wrench[0], max(depth, -contact.dist), count + 1
    return force, depth, count


def _press(env, v, body, point, direction, forces, surface, declared, settle=400) -> list[Pressed]:
    """Hold ``v`` [rad] with the law and push with each force of ``forces`` [N] along ``direction`` at
    ``point`` (in ``body``'s frame), ramped over the first half of ``settle`` physics steps from the last; the
    settled press of each. ``declared`` is the soft constraint whose depth is reported."""
    model, data = env.model, env.data
    robot, law = env.safety_spec.robot, env.safety_spec.law
    env.native_plant = False
    env.set_state(v)
    body_id, direction = model.body(body).id, np.asarray(direction, dtype=float)
    pressed, previous = [], 0.0
    for target in forces:
        for step in range(settle):
            force = previous + (target - previous) * min(1.0, 2.0 * (step + 1) / settle)
            q, qd = env.measured_state()
            data.ctrl[: robot.n] = law.torque(robot, q, qd, v)
            data.qfrc_applied[:] = 0.0
            at = data.xpos[body_id] + data.xmat[body_id].reshape(3, 3) @ np.asarray(point)
            mujoco.mj_applyFT(model, data, force * direction, np.zeros(3), at, body_id, data.qfrc_applied)
            mujoco.mj_step(model, data)
        previous = target
        mujoco.mj_forward(model, data)  # the settled state's contacts
        total, depth, count = _contact(env, surface)
        q, qd = env.measured_state()
        # a sentinel's deepest sphere, or a half-space's plane distance
        read = np.max(declared.depths(robot, q)) if hasattr(declared, "depths") else declared.distance(robot, q)
        pressed.append(Pressed(target, total, depth, count, float(read), float(np.max(np.abs(qd)))))
    data.qfrc_applied[:] = 0.0
    return pressed


def _wall_touch(env, height=0.59, y=0.0, above=False):
    """The joint configuration with the probe pointing down and its ball touching the wall's face at
    ``(height, y)``, or resting on its top (``above``)."""
    robot = env.safety_spec.robot
    if above:
        point = [ws.WALL_X + 0.05, y, ws.WALL_HEIGHT + ws.PROBE_TIP_RADIUS]
    else:
        point = [ws.WALL_X - ws.PROBE_TIP_RADIUS, y, height]
    return ik.solve_ik(robot, ws.TOOL, point, rotation=ik.home_rotation(robot))


# ---------------------------------------------------------------------------------------------- the wall slide
def test_the_wall_is_as_stiff_as_declared_at_every_depth_and_its_sentinel_reads_the_depth(wall):
    """The ball on the wall's face, 1 N to 3000 N: 8.9e4 N/m at first touch rising to 1.975e5 N/m from 1 mm
    on and linear to 15 mm (the module's comment), below the declared WALL_STIFFNESS everywhere and within
    3 % of it beyond the impedance's width; the sentinel that declares it reads the ball's penetration."""
    assert wall.wall_arm.stiffness == ws.WALL_STIFFNESS and wall.wall.stiffness is None  # counted once
    surface = np.array([wall.model.geom("wall").id])
    pressed = _press(wall, _wall_touch(wall), ws.TOOL_BODY, ws.TOOL.offset, (1.0, 0.0, 0.0),
                     (1.0, 5.0, 20.0, 100.0, 200.0, 400.0, 1000.0, 3000.0), surface, wall.wall_arm, settle=600)
    for p in pressed:
        assert p.speed < AT_REST and p.contacts == 1, p
        assert p.force == pytest.approx(p.applied, rel=0.02), p  # the wall, not the arm, carries the push
        assert p.stiffness <= ws.WALL_STIFFNESS, p
        assert p.declared_depth == pytest.approx(p.depth, abs=1e-7), p
    assert 8.6e4 < pressed[0].stiffness < 9.2e4  # first touch
    deep = [p for p in pressed if p.depth > 1.0e-3]
    assert [p.applied for p in deep] == [200.0, 400.0, 1000.0, 3000.0] and deep[-1].depth > 0.015
    assert all(p.stiffness > 0.97 * ws.WALL_STIFFNESS for p in deep)  # the bound is tight, and linear there
    # the comment's ratio to the arm's own Cartesian stiffness along the normal there (about 1.2e3 N/m)
    robot, law = wall.safety_spec.robot, wall.safety_spec.law
    jacobian = robot.jacobian(_wall_touch(wall), ws.TOOL)[0]
    arm = 1.0 / float(jacobian @ (jacobian / law.kp))
    assert 1.1e3 < arm < 1.3e3
    assert 70 < pressed[0].stiffness / arm and deep[-1].stiffness / arm < 170


def test_the_wall_top_is_as_stiff_as_its_face_where_the_balls_plane_distance_is_no_depth(wall):
    """The ball pressed down on the wall's top: the same stiffness as on the face; the sentinel reads the
    penetration, while the ball's half-space (the plane of the face) reads 7 cm, no penetration at all."""
    surface = np.array([wall.model.geom("wall").id])
    forces = (5.0, 100.0, 400.0)
    top = _press(wall, _wall_touch(wall, y=-0.2, above=True), ws.TOOL_BODY, ws.TOOL.offset, (0.0, 0.0, -1.0),
                 forces, surface, wall.wall_arm)
    plane = _press(wall, _wall_touch(wall, y=-0.2, above=True), ws.TOOL_BODY, ws.TOOL.offset, (0.0, 0.0, -1.0),
                   forces[-1:], surface, wall.wall)[0].declared_depth
    face = _press(wall, _wall_touch(wall, y=-0.2), ws.TOOL_BODY, ws.TOOL.offset, (1.0, 0.0, 0.0), forces, surface,
                  wall.wall_arm)
    for on_top, on_face in zip(top, face):
        assert on_top.speed < AT_REST and on_top.contacts == 1
        assert on_top.stiffness == pytest.approx(on_face.stiffness, rel=0.02)
        assert on_top.declared_depth == pytest.approx(on_top.depth, abs=1e-7)
    assert plane == pytest.approx(0.07, abs=1e-3)  # 5 cm onto the top, 2 cm of the ball's radius


def test_an_unfiltered_arm_rides_over_the_wall_rather_than_into_it():
    """Why the wall's plane distance is no penetration, and how deep an unfiltered arm gets: from the paper's
    start the unfiltered plain PD slams the ball into the face, 17 mm deep at most (the impact, at far less
    force than that depth holds statically), then rides over the top, the ball's centre 4.5 cm and more past
    the face's plane while it rests on the top under a millimetre deep. (Under the bounded damping, less
    damped above its clip speeds, the unfiltered impact reaches 26 mm, past the 15 mm the declared stiffness
    was measured to: an unfiltered arm is outside what the declaration covers; a governed one stays far
    inside, its energy in contact under E_c.)"""
    wall = gym.make("cerg_gym/PandaWallSlide-v0", controller="joint_pd").unwrapped
    wall.native_plant = wall.native_plant_available
    observation, _ = wall.reset(seed=0)
    surface = np.array([wall.model.geom("wall").id])
    impact = []
    for _ in range(300):
        observation, _, _, _, info = wall.step(wall.task_reference)
        impact.append(_contact(wall, surface))
    force, deepest, _ = max(impact, key=lambda contact: contact[1])
    assert 0.015 < deepest < 0.018 and force < 0.2 * ws.WALL_STIFFNESS * deepest
    ball = wall.tool_position()
    assert observation[17] > 0.045  # the ball's plane distance s [m]
    assert ball[2] == pytest.approx(ws.WALL_HEIGHT + ws.PROBE_TIP_RADIUS, abs=1e-3)  # on the top
    assert 0.0 < impact[-1][1] < 1e-3 and info["safety"]["contact_force"] > 20.0


def test_what_the_wall_gives_back_is_counted_by_its_declared_stiffness(wall):
    """A3 on the plant: the ball thrown at the wall at 0.1-1 m/s with ``v`` where it touches. From any
    instant, the work the contact does on the arm afterwards is at most what the sentinel counts at that
    instant, ``1/2 k d^2``; the wall does give energy back (so without the stiffness this fails)."""
    robot, law = wall.safety_spec.robot, wall.safety_spec.law
    model, data = wall.model, wall.data
    wall.reset(seed=0)
    wall.native_plant = False
    start = ik.solve_ik(robot, ws.TOOL, [ws.WALL_X - ws.PROBE_TIP_RADIUS - 1e-4, 0.0, 0.59],
                        rotation=ik.home_rotation(robot))
    returned = []
    for speed in (0.1, 0.3, 1.0):
        wall.set_state(start, np.linalg.pinv(robot.jacobian(start, ws.TOOL)) @ np.array([speed, 0.0, 0.0]))
        work, works, stored = 0.0, [0.0], [0.0]
        for _ in range(250):
            q, qd = wall.measured_state()
            data.ctrl[: robot.n] = law.torque(robot, q, qd, start)
            mujoco.mj_step(model, data)
            work += model.opt.timestep * float(0.5 * (qd + data.qvel[: robot.n]) @ data.qfrc_constraint[: robot.n])
            works.append(work)
            stored.append(wall.wall_arm.stored_energy(robot, wall.measured_state()[0]))
        works, stored = np.array(works), np.array(stored)
        given_back = np.maximum.accumulate(works[::-1])[::-1] - works  # from each instant on
        assert np.all(given_back <= stored + 1e-5), float(np.max(given_back - stored))
        returned.append(float(given_back.max()))
    # under the bounded damping 0.14 mJ at 0.1 m/s, 9.6 mJ at 1 m/s (the plain PD: 0.06 and 25 mJ)
    assert returned[0] > 0 and returned[-1] > 5e-3


# ---------------------------------------------------------------------------------------------- the wipe
def _pad_pose(env, tilt_axis=None, angle=0.0):
    """The joint configuration with the eraser's lowest corner on the board at (0.5, 0), the pad flat or
    turned by ``angle`` [rad] about ``tilt_axis`` (in the pad's frame)."""
    robot, rotation = env.safety_spec.robot, env.tool_rotation
    if tilt_axis is not None:
        quaternion, turn = np.zeros(4), np.zeros(9)
        mujoco.mju_axisAngle2Quat(quaternion, np.asarray(tilt_axis, dtype=float) / np.linalg.norm(tilt_axis), angle)
        mujoco.mju_quat2Mat(turn, quaternion)
        rotation = rotation @ turn.reshape(3, 3)
    half = np.array(wp.ERASER_SIZE[:2]) / 2
    lowest = min((rotation @ [sx * half[0], sy * half[1], 0.0])[2] for sx in (-1, 1) for sy in (-1, 1))
    return ik.solve_ik(robot, wp.TOOL, [0.5, 0.0, wp.BOARD_TOP - lowest + 1e-6], rotation=rotation)


def test_the_felt_pad_is_as_stiff_as_declared_flat_on_an_edge_and_on_a_corner(wipe):
    """The felt pressed into the board: per corner in contact 4.1e5 N/m at first touch; flat (four corners)
    1.6e6 N/m rising to 3.58e6 N/m from 2 mm on, on an edge (two) 7.5e5, on a corner (one) 4.2e5 (the
    scene's comment); never above the declared BOARD_STIFFNESS per depth of the deepest corner, which the
    sentinel reads."""
    assert wipe.board_arm.stiffness == wp.BOARD_STIFFNESS and wipe.board.stiffness is None  # counted once
    surface = wipe.soft_geoms
    flat = _press(wipe, _pad_pose(wipe), wp.TOOL_BODY, wp.TOOL.offset, (0.0, 0.0, -1.0),
                  (1.0, 20.0, 200.0, 2000.0, 10000.0), surface, wipe.board_arm, settle=600)
    edge = _press(wipe, _pad_pose(wipe, (1.0, 0.0, 0.0), np.radians(10.0)), wp.TOOL_BODY, wp.TOOL.offset,
                  (0.0, 0.0, -1.0), (20.0, 100.0), surface, wipe.board_arm)
    corner = _press(wipe, _pad_pose(wipe, (1.0, 1.0, 0.0), np.radians(10.0)), wp.TOOL_BODY, wp.TOOL.offset,
                    (0.0, 0.0, -1.0), (5.0, 20.0), surface, wipe.board_arm)
    for p, corners in [(p, 4) for p in flat] + [(p, 2) for p in edge] + [(p, 1) for p in corner]:
        assert p.speed < AT_REST and p.contacts == corners, p
        assert p.stiffness <= wp.BOARD_STIFFNESS, p
        assert p.declared_depth == pytest.approx(p.depth, abs=2e-7), p
    assert 1.55e6 < flat[1].stiffness < 1.7e6 and 1.55e6 < flat[2].stiffness < 1.7e6  # to 0.1 mm and more
    assert flat[-1].depth > 2.5e-3 and flat[-1].stiffness > 0.98 * wp.BOARD_STIFFNESS  # the bound is tight
    assert 6.5e5 < edge[0].stiffness < 8.5e5 and 3.8e5 < corner[-1].stiffness < 4.6e5


def test_the_felt_on_the_table_is_as_stiff_as_on_the_board_and_the_sentinel_overcounts_it(wipe):
    """Off the board the felt presses the table with the same stiffness (its contact parameters win); the
    board's plane lies 15 mm above the table, so the sentinel counts 15 mm more than the penetration."""
    robot = wipe.safety_spec.robot
    on_table = ik.solve_ik(robot, wp.TOOL, [0.4, 0.55, 1e-6], rotation=wipe.tool_rotation)
    table = _press(wipe, on_table, wp.TOOL_BODY, wp.TOOL.offset, (0.0, 0.0, -1.0), (20.0, 200.0), wipe.soft_geoms,
                   wipe.board_arm)
    board = _press(wipe, _pad_pose(wipe), wp.TOOL_BODY, wp.TOOL.offset, (0.0, 0.0, -1.0), (20.0, 200.0),
                   wipe.soft_geoms, wipe.board_arm)
    for on_table, on_board in zip(table, board):
        assert on_table.speed < AT_REST and on_table.contacts == 4
        assert on_table.stiffness == pytest.approx(on_board.stiffness, rel=0.02)
        assert on_table.declared_depth >= on_table.depth + wp.BOARD_TOP - 1e-6


# ---------------------------------------------------------------------------------------------- the push
def test_the_pusher_contact_is_as_stiff_as_the_push_says_and_the_tower_moves_before_it_stores_much(push):
    """The pusher pressed slowly on the tower's face at the push level: its contact gives 1.34e4 N/m (the
    push module's comment), and the tower creeps off before the contact builds a force worth storing:
    ``F^2 / (2 k)`` stays below 1 % of the task's ``E_max``; the face's half-space is declared without a
    stiffness (its ``s`` counts the tower's motion too)."""
    assert push.face.stiffness is None and push.face_arm.stiffness is None
    robot = push.safety_spec.robot
    touch = np.array([push.face_x - pu.PUSHER_RADIUS, pu.TOWER_XY[1], push.push_height])
    v = ik.solve_ik(robot, pu.PUSHER, touch - [3e-4, 0.0, 0.0], pm.Q_HOME, axis=pu.push_axis(), posture=pm.Q_HOME)
    pressed = _press(push, v, pu.TOOL_BODY, pu.PUSHER.offset, (1.0, 0.0, 0.0), (0.5, 1.0, 2.0), push.soft_geoms,
                     push.face, settle=600)  # the soft geoms: the blocks
    for p in pressed:
        assert p.contacts == 1, p
        assert 1.25e4 < p.stiffness < 1.45e4, p
        assert p.force ** 2 / (2 * p.stiffness) < 0.01 * push.safety_spec.E_max, p
    moved = push.tower_state().displacement[0]
    assert moved > 1e-4 and pressed[-1].declared_depth > pressed[-1].depth + 1e-4  # s counts the tower's motion


def _sunk(env) -> float:
    """How far [m] the tower's top level sinks in 0.5 s, untouched, from where its blocks were placed."""
    env.reset(seed=0)
    placed = env.block_positions()[-3:, 2].copy()
    for _ in range(50):
        env.step(env.measured_state()[0])
    return float(np.mean(placed - env.block_positions()[-3:, 2]))


def test_the_tower_sinks_under_its_weight_as_little_as_the_scene_says(push, monkeypatch):
    """0.19 mm with the scene's contact, 4.5 mm with MuJoCo's default (push_scene's comment)."""
    assert 1.6e-4 < _sunk(push) < 2.2e-4
    monkeypatch.setattr(push_scene, "CONTACT_SOLREF", (0.02, 1.0))
    monkeypatch.setattr(push_scene, "CONTACT_SOLIMP", (0.9, 0.95, 0.001, 0.5, 2.0))
    default = gym.make("cerg_gym/PandaPush-v0", sleep=False, block_jitter=0.0).unwrapped
    assert 4.2e-3 < _sunk(default) < 4.8e-3


# ---------------------------------------------------------------------------------------------- the RR wall
def test_the_rr_wall_applies_exactly_its_declared_stiffness():
    """The RR wall's force is eq. 19 computed in Python: pressed from 0.5 N to 400 N (0.25 mm to 0.2 m deep),
    the plant applies ``J' (-K s)`` and the arm at rest balances exactly that force, ``K`` the wall's
    declared stiffness."""
    env = gym.make("cerg_gym/TwoLinkWall-v0").unwrapped
    env.reset(seed=0)
    robot, model, data = env.safety_spec.robot, env.model, env.data
    assert env.wall.stiffness == env.wall_stiffness == 2000.0
    link, site = model.body("link2").id, model.site("tool").id
    v = np.array([1.2, -0.9])
    for _ in range(50):  # Newton on joint 1: the tool on the wall
        v[0] += (RR_WALL_X - robot.position(v, RR_TOOL)[0]) / robot.jacobian(v, RR_TOOL)[0, 0]
    env.set_state(v)
    depths = []
    for push_force in (0.5, 5.0, 50.0, 400.0):
        for _ in range(300):
            data.xfrc_applied[link, :3] = (push_force, 0.0, 0.0)
            data.xfrc_applied[link, 3:] = np.cross(data.site_xpos[site] - data.xipos[link], (push_force, 0.0, 0.0))
            env.step(v)
        assert np.max(np.abs(data.qvel)) < 1e-3
        env._apply_external()  # what the plant applies at each physics step, here at the settled state
        depth = data.site_xpos[site][0] - RR_WALL_X
        jacobian = np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, data, jacobian, None, site)
        assert env._force == pytest.approx(env.wall_stiffness * depth, rel=1e-4)  # K s (+ B s s_dot, at rest)
        np.testing.assert_allclose(data.qfrc_applied, jacobian.T @ np.array([-env._force, 0.0, 0.0]), atol=1e-12)
        # the wall's force from the arm's balance alone: actuators + push - bias = J_x' F_wall
        rest = data.qfrc_actuator + jacobian.T @ np.array([push_force, 0.0, 0.0]) - data.qfrc_bias
        balanced = float(np.linalg.lstsq(jacobian[0][:, None], rest, rcond=None)[0][0])
        assert balanced == pytest.approx(env.wall_stiffness * depth, rel=1e-3, abs=5e-3)  # [N]
        depths.append(depth)
    data.xfrc_applied[:] = 0.0
    assert depths[0] < 3e-4 and depths[-1] > 0.19
