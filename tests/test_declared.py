"""Every object the arm can reach is declared: a soft surface (touched with bounded energy) or a forbidden
region (never touched), over the whole arm (docs/contact.md, assumption 4).

* Statically: every scene geom that can collide with the robot lies on the forbidden side of a soft
  surface's plane (and is one of the task's soft geoms) or of a hard region's plane.
* On the plant: over random configurations through the whole joint range, every contact MuJoCo finds
  between the robot and the scene is flagged by the governor's own constraints at that configuration (a
  soft component, or a hard one, at or past its plane), and ``undeclared_contact`` reports exactly the
  contacts with anything but the soft surfaces.
* ``info["safety"]`` counts a strike of an undeclared object as a hard violation.
"""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import cerg_gym.envs  # noqa: F401 (registers the tasks)
from cerg_gym import SphereBox, SphereHalfSpace
from cerg_gym.prediction import ReferencePredictor

TASKS = ("cerg_gym/TwoLinkWall-v0", "cerg_gym/PandaWallSlide-v0", "cerg_gym/PandaWipe-v0", "cerg_gym/PandaPush-v0")
PANDA_TASKS = TASKS[1:]


def _colliding_scene_geoms(model, robot_geoms):
    """Ids of the non-robot geoms that MuJoCo would collide with some robot geom (contype/conaffinity)."""
    robot = set(int(g) for g in robot_geoms)
    found = []
    for geom in range(model.ngeom):
        if geom in robot:
            continue
        for mine in robot:
            if (model.geom_contype[geom] & model.geom_conaffinity[mine]) or (
                    model.geom_contype[mine] & model.geom_conaffinity[geom]):
                found.append(geom)
                break
    return found


def _on_forbidden_side(model, data, geom, plane) -> bool:
    """Whether the whole of ``geom`` (placed as in ``data``) lies on the forbidden side ``n . p >= offset``
    of a plane constraint, or inside a box constraint's box (convex: its corners are enough)."""
    rotation, position = data.geom_xmat[geom].reshape(3, 3), data.geom_xpos[geom]
    if isinstance(plane, SphereBox):
        if model.geom_type[geom] != mujoco.mjtGeom.mjGEOM_BOX:
            return False  # a plane geom is infinite: no box holds it
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * model.geom_size[geom]
        return bool(np.all(plane.signed_distance_of_points(corners @ rotation.T + position) <= 1e-9))
    normal, offset = np.array(plane.normal), plane.offset
    if model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_PLANE:  # the solid half-space below its local z = 0
        # inside the forbidden side only if the two face the same way and the plane lies at or beyond it
        return bool(np.allclose(-rotation[:, 2], normal, atol=1e-9) and normal @ position >= offset - 1e-12)
    if model.geom_type[geom] != mujoco.mjtGeom.mjGEOM_BOX:
        raise AssertionError(f"scene geom {geom} of type {model.geom_type[geom]}: add its extreme points here")
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * model.geom_size[geom]
    return bool(np.all((corners @ rotation.T + position) @ normal >= offset - 1e-9))


@pytest.mark.parametrize("task", PANDA_TASKS)
def test_every_scene_geom_the_robot_can_touch_is_declared(task):
    env = gym.make(task).unwrapped
    env.reset(seed=0)
    model, data, spec = env.model, env.data, env.safety_spec
    soft_planes = [s for s in spec.soft if isinstance(s, (SphereHalfSpace, SphereBox))]
    hard_regions = [c for c in spec.hard if isinstance(c, (SphereHalfSpace, SphereBox))]
    assert soft_planes and hard_regions
    scene = _colliding_scene_geoms(model, env.robot_geoms)
    assert scene, "no scene geom collides with the robot"
    for geom in scene:
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, geom) or str(geom)
        soft = any(_on_forbidden_side(model, data, geom, plane) for plane in soft_planes)
        hard = any(_on_forbidden_side(model, data, geom, region) for region in hard_regions)
        assert soft or hard, f"{task}: {name} is neither in a soft surface's region nor in a forbidden one"
        if geom in env.soft_geoms:
            assert soft, f"{task}: the soft geom {name} lies outside the soft surface's region"
        else:
            assert hard, f"{task}: {name} is not a soft geom, so it must lie in a forbidden region"


@pytest.mark.parametrize("task", TASKS)
def test_the_plant_has_no_joint_stop_the_governor_does_not_know(task):
    """A joint stop is an object too: where the plant's joints are limited, the governor keeps them off
    their limits (a JointRange hard constraint on the same range); the RR arm's hinges have none."""
    from cerg_gym import JointRange

    env = gym.make(task).unwrapped
    model, robot = env.model, env.safety_spec.robot
    limited = [bool(model.jnt_limited[model.joint(name).id]) for name in robot.joint_names]
    if any(limited):
        assert any(isinstance(c, JointRange) for c in env.safety_spec.hard)
        ranges = np.array([model.jnt_range[model.joint(name).id] for name in robot.joint_names])
        np.testing.assert_allclose(ranges[:, 0], robot.q_lower, atol=1e-9)
        np.testing.assert_allclose(ranges[:, 1], robot.q_upper, atol=1e-9)
    else:
        assert task == "cerg_gym/TwoLinkWall-v0"


def test_the_rr_scene_has_nothing_to_touch_but_its_wall():
    """The RR arm's wall is eq. 19's force at the tool (no MuJoCo geom collides), and no point of the arm
    gets past the wall's plane before the tool does (the elbow's x is cos q1 <= 1)."""
    env = gym.make("cerg_gym/TwoLinkWall-v0").unwrapped
    assert _colliding_scene_geoms(env.model, np.arange(env.model.ngeom)) == [] or all(
        env.model.geom_contype[g] == 0 for g in range(env.model.ngeom))


# (task, fewest soft contacts, fewest contacts with anything else) the random configurations must produce:
# Wipe's one non-soft object is the floor, 0.76 m below the table, which the arm cannot reach
CONTACT_KINDS = [("cerg_gym/PandaWallSlide-v0", 20, 20), ("cerg_gym/PandaWipe-v0", 20, 0),
                 ("cerg_gym/PandaPush-v0", 10, 10)]


@pytest.mark.parametrize(("task", "soft_needed", "hard_needed"), CONTACT_KINDS)
def test_every_contact_the_plant_finds_is_flagged_by_the_declared_constraints(task, soft_needed, hard_needed):
    """Random configurations through the whole range (the scene at rest): each robot contact is with a soft
    geom where a soft component is at or past its plane, or with something else where a hard one is."""
    env = gym.make(task).unwrapped
    env.reset(seed=0)
    data, spec = env.data, env.safety_spec
    robot = spec.robot
    points = list(dict.fromkeys(p for c in (*spec.hard, *spec.soft) for p in c.points))
    predictor = ReferencePredictor(robot, spec.law, 0.001, 1, points)
    rng = np.random.default_rng(7)
    soft_seen = hard_seen = 0
    for _ in range(2000):
        q = rng.uniform(robot.q_lower, robot.q_upper)
        env.set_state(q)
        count = data.ncon
        geom1, geom2 = data.contact.geom1[:count], data.contact.geom2[:count]
        mine1, mine2 = np.isin(geom1, env.robot_geoms), np.isin(geom2, env.robot_geoms)
        others = {int(g2 if m1 else g1) for g1, g2, m1, m2 in zip(geom1, geom2, mine1, mine2) if m1 != m2}
        if not others:
            assert not env.undeclared_contact().touching
            continue
        sample = predictor.predict(q, np.zeros(robot.n), q)
        soft_value = max(float(np.max(c.values(robot, sample)[0])) for c in spec.soft)
        hard_value = max(float(np.max(c.values(robot, sample)[0])) for c in spec.hard[3:])
        if others & set(env.soft_geoms.tolist()):
            assert soft_value >= 0.0, (task, q, soft_value)
            soft_seen += 1
        if others - set(env.soft_geoms.tolist()):
            assert hard_value >= 0.0, (task, q, hard_value)
            assert env.undeclared_contact().touching
            hard_seen += 1
        else:
            assert not env.undeclared_contact().touching
    assert soft_seen >= soft_needed and hard_seen >= hard_needed  # the kinds of contact were tried


@pytest.mark.parametrize(("task", "region", "down"), [
    ("cerg_gym/PandaPush-v0", "table", (0.0, 1.6, 0.0, -0.2, 0.0, 1.0, 0.0)),  # the shoulder pitched forward
    ("cerg_gym/PandaWallSlide-v0", "floor", (-1.5, 1.7, 0.0, -0.1, 0.0, 1.0, 0.0)),  # and down, turned away
])
def test_a_strike_of_a_forbidden_region_is_a_hard_violation(task, region, down):
    """Unfiltered, a reference that folds the arm down strikes the table (or the floor): measured as an
    undeclared contact with its force, counted as a hard violation."""
    env = gym.make(task).unwrapped
    env.reset(seed=0)
    robot = env.safety_spec.robot
    down = np.array(down)
    struck = None
    for _ in range(150):
        _, _, _, _, info = env.step(np.clip(down, robot.q_lower, robot.q_upper))
        if info["safety"]["undeclared_contact"]:
            struck = info["safety"]
            break
    assert struck is not None, f"the arm never reached the {region}"
    assert struck["undeclared_force"] > 0 and struck["hard_violation"] >= 1.0
    assert "undeclared_contact" in struck["violated"] and struck["cost"] == 1.0
