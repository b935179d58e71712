"""Whole-arm contact: the spheres that stand for the robot's parts, and the sentinel built from them.

The governor knows each task's tool point; a part of the arm that touches the surface instead is covered
by a :class:`SphereHalfSpace` over :func:`cerg_gym.envs.cover.sphere_cover`. These tests check the cover
against MuJoCo's own geometry and kinematics, the constraint's algebra, and that a sentinel enters the
margins but not the soft field.
"""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import cerg_gym.envs  # noqa: F401  (registers the tasks)
from cerg_gym import ConfigError, GovernorConfig, HalfSpace, PointRef, SphereBox, SphereHalfSpace
from cerg_gym.governor import Governor
from cerg_gym.navigation import soft_repulsion
from cerg_gym.prediction import ReferencePredictor
from cerg_gym.envs.cover import ARM_BODIES, sphere_cover

TASKS = ("cerg_gym/PandaWallSlide-v0", "cerg_gym/PandaWipe-v0", "cerg_gym/PandaPush-v0")


@pytest.fixture(scope="module")
def wall_env():
    env = gym.make("cerg_gym/PandaWallSlide-v0").unwrapped
    env.reset(seed=0)
    yield env
    env.close()


def _geom_points(model: mujoco.MjModel, geom: int, rng: np.random.Generator) -> np.ndarray:
    """Points of a geom's collision shape in its own frame: a mesh's vertices (MuJoCo collides their hull)
    and random convex combinations of them; a box's corners and points inside it; points on and in a
    sphere or a capsule."""
    kind, size = model.geom_type[geom], model.geom_size[geom]
    if kind == mujoco.mjtGeom.mjGEOM_MESH:
        mesh = model.geom_dataid[geom]
        start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        vertices = model.mesh_vert[start:start + count].astype(float)
        weights = rng.dirichlet(np.full(4, 0.3), size=2000)  # mostly near the hull's faces and edges
        inside = np.einsum("kc,kcd->kd", weights, vertices[rng.integers(0, count, (2000, 4))])
        return np.vstack([vertices, inside])
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        return np.vstack([signs, rng.uniform(-1, 1, (500, 3))]) * size
    directions = rng.normal(size=(2000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return directions * size[0]
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        along = rng.uniform(-1.0, 1.0, (2000, 1)) * np.array([0.0, 0.0, size[1]])
        return along + directions * size[0]
    raise AssertionError(f"geom type {kind} not expected on the arm")


# the tools of the tasks, each fixed to a link: covered in that link's frame
TOOLS = {"cerg_gym/PandaWallSlide-v0": {"probe": "panda_hand"}, "cerg_gym/PandaWipe-v0": {"eraser": "panda_hand"},
         "cerg_gym/PandaPush-v0": {"pusher": "panda_link8"}}


@pytest.mark.parametrize("task", TASKS)
def test_the_cover_contains_every_collision_point_of_the_arm_and_its_tool(task):
    """Every vertex of every collision mesh, points inside each mesh's hull, each box's corners and inside,
    points on each sphere and capsule: each in some sphere of the cover (placed in the body's frame, a
    tool's through its link's)."""
    env = gym.make(task).unwrapped
    model, rng = env.model, np.random.default_rng(2)
    tools = TOOLS[task]
    cover = sphere_cover(model, tools=tools)
    checked = 0
    for name in ARM_BODIES + tuple(tools):
        frame = tools.get(name, name)
        spheres = [(np.array(point.offset), radius) for point, radius in cover if point.frame == frame]
        assert spheres, f"no sphere on {name}"
        centres = np.array([c for c, _ in spheres])
        radii = np.array([r for _, r in spheres])
        body = model.body(name).id
        to_frame = np.eye(4)  # the tool body's pose in its link (identity for a link itself)
        while model.body(body).name != frame:
            pose = np.eye(4)
            mujoco.mju_quat2Mat(rotation := np.empty(9), model.body_quat[body])
            pose[:3, :3], pose[:3, 3] = rotation.reshape(3, 3), model.body_pos[body]
            to_frame, body = pose @ to_frame, model.body_parentid[body]
        for geom in np.flatnonzero(model.geom_bodyid == model.body(name).id):
            rotation = np.empty(9)
            mujoco.mju_quat2Mat(rotation, model.geom_quat[geom])
            points = _geom_points(model, geom, rng) @ rotation.reshape(3, 3).T + model.geom_pos[geom]  # body frame
            points = points @ to_frame[:3, :3].T + to_frame[:3, 3]
            distance = np.linalg.norm(points[:, None, :] - centres[None, :, :], axis=-1)  # (k, spheres)
            assert np.all(np.any(distance <= radii[None, :], axis=1)), f"a point of geom {geom} ({name}) is uncovered"
            checked += len(points)
    assert checked > 10000
    env.close()


def test_the_cover_is_tighter_than_the_geoms_bounding_boxes(wall_env):
    """Per link, the largest sphere is smaller than the circumscribed sphere of the link's pieces cut from
    MuJoCo's bounding box (the cover before): the hull clipped to each slab, not the slab's box."""
    model = wall_env.model
    cover = sphere_cover(model)
    for name in ARM_BODIES[:7]:  # the links and the hand: one mesh each
        geom = int(np.flatnonzero(model.geom_bodyid == model.body(name).id)[0])
        half = np.sort(model.geom_aabb[geom, 3:])
        pieces = int(np.ceil(half[2] / half[1] - 1e-9))
        boxed = float(np.linalg.norm([half[0], half[1], half[2] / pieces]))
        largest = max(radius for point, radius in cover if point.frame == name)
        assert largest < 0.95 * boxed, (name, largest, boxed)


def test_a_tool_not_fixed_to_its_link_is_refused(wall_env):
    with pytest.raises(ConfigError, match="not fixed"):
        sphere_cover(wall_env.model, tools={"probe": "panda_link2"})


def test_the_cover_moves_with_the_plant(wall_env, rng):
    """The governor (Pinocchio) places every sphere where MuJoCo's kinematics puts it."""
    model, robot = wall_env.model, wall_env.safety_spec.robot
    data = mujoco.MjData(model)
    cover = sphere_cover(model)
    worst = 0.0
    for _ in range(5):
        q = rng.uniform(robot.q_lower, robot.q_upper)
        data.qpos[:robot.n] = q
        mujoco.mj_kinematics(model, data)
        governor_positions = robot.positions(q, [point for point, _ in cover])
        for (point, _), position in zip(cover, governor_positions):
            body = model.body(point.frame).id
            plant = data.xpos[body] + data.xmat[body].reshape(3, 3) @ np.array(point.offset)
            worst = max(worst, float(np.abs(plant - position).max()))
    assert worst < 1e-9


@pytest.mark.parametrize("task", TASKS)
def test_each_panda_task_has_a_sentinel_for_its_surface(task):
    env = gym.make(task).unwrapped
    try:
        tool, *rest = env.safety_spec.soft
        assert isinstance(tool, HalfSpace) and len(rest) == 1 and isinstance(rest[0], (SphereHalfSpace, SphereBox))
        sentinel = rest[0]
        if isinstance(sentinel, SphereHalfSpace):  # a plane: the tool's hull lies between the spheres
            assert np.allclose(sentinel.normal, tool.normal)
            assert len(sentinel.spheres) >= len(sphere_cover(env.model))
        else:  # a box, whose outside is not convex: the tool itself is covered
            assert set(sentinel.spheres) >= set(sphere_cover(env.model, tools=TOOLS[task]))
    finally:
        env.close()


def test_sphere_half_space_values_follow_the_spheres(wall_env, rng):
    robot, law = wall_env.safety_spec.robot, wall_env.safety_spec.law
    spheres = ((PointRef("panda_hand", (0.0, 0.05, 0.02)), 0.03), (PointRef("panda_link6"), 0.1))
    constraint = SphereHalfSpace(spheres, normal=(2.0, 0.0, 0.0), offset=0.2, scale=0.05, name="probe_plane")
    q = wall_env.task_reference
    predictor = ReferencePredictor(robot, law, 0.002, 50, constraint.points)
    trajectory = predictor.predict(q, rng.normal(0.0, 0.3, robot.n), q + 0.1)
    values = constraint.values(robot, trajectory)
    for k in (0, 25, 50):
        expected = [(robot.position(trajectory.q[k], p)[0] + r - 0.2) / 0.05 for p, r in spheres]
        np.testing.assert_allclose(values[k], expected, atol=1e-12)
    np.testing.assert_allclose(constraint.steady_state(robot, q), constraint.depths(robot, q) / 0.05)
    # the terminal closure bounds the values over sampled states of the sublevel set {V <= E}
    energy = 0.2
    bound = constraint.terminal(robot, law, q, energy)
    for _ in range(200):
        offset = rng.normal(size=robot.n)
        offset *= np.sqrt(2 * energy * rng.uniform()) / np.sqrt(offset @ (np.array(law.kp) * offset))
        assert np.all(constraint.steady_state(robot, q + offset) <= bound + 1e-12)
    assert constraint.labels(robot) == ("probe_plane[panda_hand#0]", "probe_plane[panda_link6#1]")


@pytest.mark.parametrize(
    "kwargs",
    [
        {"spheres": ()},
        {"spheres": ((PointRef("panda_hand"), -0.01),)},
        {"spheres": ((PointRef("panda_hand"), True),)},
        {"spheres": (("panda_hand", 0.01),)},
        {"normal": (0.0, 0.0, 0.0)},
        {"offset": float("nan")},
        {"scale": 0.0},
    ],
)
def test_sphere_half_space_rejects_bad_arguments(kwargs):
    arguments = {"spheres": ((PointRef("panda_hand"), 0.01),), "normal": (1.0, 0.0, 0.0), "offset": 0.2}
    arguments.update(kwargs)
    with pytest.raises(ConfigError, match="SphereHalfSpace"):
        SphereHalfSpace(**arguments)


def test_a_sentinel_sets_the_margin_but_not_the_soft_field(wall_env):
    """At the task's contact pose the wrist is past the wall's plane (above the wall): the sentinel makes
    ``Delta_s`` negative, so the energy condition binds, while the field is that of the tool alone."""
    spec = wall_env.safety_spec
    robot = spec.robot
    tool, sentinel = spec.soft
    v = wall_env.task_reference
    assert sentinel.depths(robot, v).max() > 0.0
    config = spec.governor_config()
    with_sentinel = Governor(robot, spec.law, spec.hard, (tool, sentinel), config)
    tool_only = Governor(robot, spec.law, spec.hard, (tool,), config)
    reference = v + 0.1  # the field sinks the tool at v; the wrist's spheres are past the plane there too
    field_with = with_sentinel.field(v, reference)
    field_without = tool_only.field(v, reference)
    np.testing.assert_array_equal(field_with, field_without)
    assert np.linalg.norm(soft_repulsion(robot, (tool,), v, 0.01)) > 0  # the tool's field does act at v
    start = wall_env.start_configuration  # the tool 18 cm in front of the wall, the wrist clear of it too
    q_near = start + 0.5 * (v - start)
    zero = np.zeros(robot.n)
    a, b = with_sentinel.evaluate(q_near, zero, q_near), tool_only.evaluate(q_near, zero, q_near)
    assert a.delta_soft <= b.delta_soft
    assert a.delta_hard == b.delta_hard


@pytest.mark.slow  # 13 s: make test-slow
def test_the_robustness_margin_takes_kappa_times_margin_off_every_term(wall_env):
    spec = wall_env.safety_spec
    robot = spec.robot
    base = spec.governor_config()
    q = wall_env.start_configuration
    zero = np.zeros(robot.n)
    v = q + 0.02  # V > 0
    plain = Governor(robot, spec.law, spec.hard, spec.soft, base).evaluate(q, zero, v)
    margin = 0.05
    robust = Governor(robot, spec.law, spec.hard, spec.soft, GovernorConfig(**{**base.__dict__, "margin": margin}))
    ev = robust.evaluate(q, zero, v)
    assert ev.delta_hard == pytest.approx(plain.delta_hard - base.kappa_h * margin, abs=1e-12)
    assert ev.delta_soft == pytest.approx(plain.delta_soft - base.kappa_s * margin, abs=1e-12)
    # the contact energy limit becomes (1 - margin) E_max, or what the hard limits allow at -margin, less
    # than without the margin (every bound grows with the energy)
    reduced = (1 - margin) * base.E_max
    assert ev.energy > 0
    assert ev.contact_energy_limit <= min(reduced, plain.contact_energy_limit)
    assert ev.contact_energy_limit < plain.contact_energy_limit  # the hard limits set it here (tests/test_contact.py)
    limit = ev.contact_energy_limit
    assert ev.delta_energy == pytest.approx(base.kappa_E * (limit - ev.energy) / limit, abs=1e-12)


def test_the_soft_field_sinks_the_tool_without_turning_it_on_the_panda(wall_env, rr_robot, rng):
    """On a 7-joint arm the soft field's direction moves the tool point straight along the surface's
    normal (outwards) with no angular velocity of its frame; on the 2-joint arm it is the point's
    pseudo-inverse direction (HalfSpace.repulsion), which is all such an arm can do."""
    from cerg_gym.navigation import sinking_direction

    robot = wall_env.safety_spec.robot
    tool = wall_env.safety_spec.soft[0]
    for _ in range(5):
        v = np.clip(wall_env.start_configuration + rng.normal(0.0, 0.3, robot.n), robot.q_lower, robot.q_upper)
        direction = sinking_direction(robot, tool, v)
        assert np.linalg.norm(direction) == pytest.approx(1.0)
        velocity = robot.jacobian(v, tool.point) @ direction
        np.testing.assert_allclose(velocity / np.linalg.norm(velocity), -np.array(tool.normal), atol=1e-9)
        np.testing.assert_allclose(robot.frame_jacobian(v, tool.point.frame)[3:] @ direction, 0.0, atol=1e-9)
    wall = HalfSpace(PointRef("tool"), normal=(1.0, 0.0, 0.0), offset=1.0, name="wall")
    v = np.array([0.7, -0.9])
    np.testing.assert_array_equal(sinking_direction(rr_robot, wall, v), wall.repulsion(rr_robot, v)[0])
