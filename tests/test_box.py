"""``SphereBox``: the finite surface. Each piece checked against sampling, not against its own formula:
the signed distance of a point and of a sphere, the values along a trajectory, the steady state, the
repulsion direction, the sublevel bound, the stored energy and the bad arguments."""

from __future__ import annotations

import numpy as np
import pytest

from cerg_gym import ConfigError, SphereBox
from cerg_gym.constraints.box import box_outward, box_signed_distance
from cerg_gym.controllers import JointPD
from cerg_gym.envs import panda_model as pm
from cerg_gym.prediction import ReferencePredictor
from cerg_gym.robot import PointRef

PANDA_LAW = JointPD(kp=[600, 600, 600, 600, 250, 150, 50], kd=[50, 50, 50, 50, 20, 20, 10])


def _rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _random_box(rng):
    return rng.uniform(-0.5, 0.5, 3), _rotation(rng), rng.uniform(0.02, 0.4, 3)


def _box_samples(centre, axes, half, rng, count=40000):
    """Points of the box: its volume, its faces and its edges (each coordinate set to +-half in turn)."""
    unit = rng.uniform(-1.0, 1.0, (count, 3))
    faces = unit.copy()
    axis = rng.integers(0, 3, count)
    faces[np.arange(count), axis] = np.sign(faces[np.arange(count), axis])
    edges = faces.copy()
    edges[np.arange(count), (axis + 1) % 3] = np.sign(edges[np.arange(count), (axis + 1) % 3])
    local = np.vstack([unit, faces, edges]) * half
    return centre + local @ axes


@pytest.mark.parametrize("seed", range(6))
def test_the_signed_distance_of_a_point_is_the_distance_to_the_sampled_box(seed):
    """Outside: no point of the box is closer than ``sd``, and the sampled box comes within its sampling
    resolution of it. Inside: ``-sd`` is the distance to the nearest face."""
    rng = np.random.default_rng(seed)
    centre, axes, half = _random_box(rng)
    box = _box_samples(centre, axes, half, rng)
    resolution = 2.5 * np.max(half) / np.sqrt(len(box) / 3) ** 0.5  # generous: ~ the faces' sample spacing
    points = centre + (rng.uniform(-2.0, 2.0, (200, 3)) * half) @ axes
    distance = box_signed_distance(points, centre, axes, half)
    local = (points - centre) @ axes.T
    inside = np.all(np.abs(local) <= half, axis=1)
    assert inside.any() and (~inside).any()
    np.testing.assert_array_equal(distance <= 0.0, inside)
    for point, value, is_inside in zip(points, distance, inside):
        nearest = np.min(np.linalg.norm(box - point, axis=1))
        if is_inside:
            face_distance = np.min(np.concatenate([half - (point - centre) @ axes.T, half + (point - centre) @ axes.T]))
            assert -value == pytest.approx(face_distance, abs=1e-12)
        else:
            assert nearest >= value - 1e-12  # nothing of the box is closer
            assert nearest <= value + resolution


@pytest.mark.parametrize("seed", range(4))
def test_a_sphere_overlaps_the_box_exactly_when_its_depth_is_positive(seed):
    """A sphere's depth ``r - sd``: where it is positive some point of the sphere is in the box, where it is
    negative none is, and the sphere moved ``depth`` (plus a hair) along the outward direction is clear."""
    rng = np.random.default_rng(100 + seed)
    centre, axes, half = _random_box(rng)
    directions = rng.normal(size=(3000, 3))
    ball = directions / np.linalg.norm(directions, axis=1, keepdims=True) * rng.uniform(0, 1, (3000, 1)) ** (1 / 3)
    ball = np.vstack([ball, directions / np.linalg.norm(directions, axis=1, keepdims=True)])  # and its surface
    checked = {True: 0, False: 0}
    for _ in range(150):
        point = centre + rng.uniform(-1.6, 1.6, 3) * np.max(half)
        radius = rng.uniform(0.0, 0.3)
        depth = radius - float(box_signed_distance(point, centre, axes, half))
        if abs(depth) < 0.01:
            continue  # too close to tell by sampling
        local = (point + radius * ball - centre) @ axes.T
        touches = bool(np.any(np.all(np.abs(local) <= half, axis=1)))
        assert touches == (depth > 0), (point, radius, depth)
        checked[depth > 0] += 1
        if depth > 0:
            moved = point + (depth + 1e-9) * box_outward(point, centre, axes, half)
            local = (moved + radius * ball - centre) @ axes.T
            assert not np.any(np.all(np.abs(local) < half, axis=1))
    assert checked[True] > 10 and checked[False] > 10


@pytest.fixture(scope="module")
def panda():
    return pm.build_panda_robot()


def _panda_box(**kwargs) -> SphereBox:
    spheres = ((pm.TCP, 0.02), (PointRef("panda_hand", (0.0, 0.05, 0.02)), 0.06), (PointRef("panda_link5"), 0.08),
               (PointRef("panda_link7", (0.0, 0.0, 0.1)), 0.0))
    turn = np.array([[np.cos(0.4), np.sin(0.4), 0.0], [-np.sin(0.4), np.cos(0.4), 0.0], [0.0, 0.0, 1.0]])
    arguments = dict(centre=(0.4, 0.0, 0.55), half_extents=(0.1, 0.3, 0.06), axes=tuple(map(tuple, turn)),
                     scale=0.05, name="box")
    arguments.update(kwargs)
    return SphereBox(spheres, **arguments)


def test_values_steady_state_and_depths_follow_the_spheres(panda):
    rng = np.random.default_rng(3)
    box = _panda_box()
    predictor = ReferencePredictor(panda, PANDA_LAW, 0.002, 40, box.points)
    q = pm.Q_HOME + rng.normal(0.0, 0.3, panda.n)
    trajectory = predictor.predict(q, rng.normal(0.0, 0.5, panda.n), q + 0.2)
    values = box.values(panda, trajectory)
    assert values.shape == (41, 4)
    for sample in (0, 17, 40):
        centres = np.array([panda.position(trajectory.q[sample], point) for point in box.points])
        local = (centres - np.array(box.centre)) @ np.array(box.axes).T
        outside = np.linalg.norm(np.maximum(np.abs(local) - box.half_extents, 0.0), axis=1)
        inside = np.minimum(np.max(np.abs(local) - box.half_extents, axis=1), 0.0)
        np.testing.assert_allclose(values[sample], (box.radii - (outside + inside)) / 0.05, atol=1e-12)
    np.testing.assert_allclose(box.steady_state(panda, q), box.depths(panda, q) / 0.05, atol=1e-15)
    assert box.labels(panda)[1] == "box[panda_hand#1]"


def test_the_repulsion_moves_every_sphere_out_of_the_box(panda):
    """A small step of ``v`` along a component's repulsion lowers that component (first order)."""
    rng = np.random.default_rng(4)
    box = _panda_box()
    lowered = 0
    for _ in range(20):
        v = np.clip(pm.Q_HOME + rng.normal(0.0, 0.5, panda.n), panda.q_lower, panda.q_upper)
        rows = box.repulsion(panda, v)
        assert rows.shape == (4, panda.n)
        np.testing.assert_allclose(np.linalg.norm(rows, axis=1), 1.0)
        for i, row in enumerate(rows):
            before = box.steady_state(panda, v)[i]
            after = box.steady_state(panda, v + 1e-5 * row)[i]
            assert after < before
            lowered += 1
    assert lowered == 80


def test_the_sublevel_bound_holds_over_sampled_sublevel_sets(panda):
    """Configurations sampled inside ``{V(x, v) <= E}`` (on its boundary too) never exceed the bound."""
    rng = np.random.default_rng(5)
    box = _panda_box()
    kp = np.array(PANDA_LAW.kp)
    tight = 0.0
    for _ in range(10):
        v = np.clip(pm.Q_HOME + rng.normal(0.0, 0.4, panda.n), panda.q_lower, panda.q_upper)
        energy = float(rng.uniform(0.01, 2.0))
        bound = box.sublevel(panda, PANDA_LAW, v).at(energy)
        assert np.allclose(box.terminal(panda, PANDA_LAW, v, energy), bound)
        directions = rng.normal(size=(200, panda.n))
        scale = np.sqrt(2.0 * energy / np.sum(kp * directions ** 2, axis=1))  # onto 1/2 d' Kp d = E
        for d in directions * (scale * rng.uniform(0.5, 1.0, 200) ** (1 / panda.n))[:, None]:
            values = box.steady_state(panda, v + d)  # the values at q = v + d: they read q alone
            assert np.all(values <= bound + 1e-12)
            tight = max(tight, float(np.max((values - box.steady_state(panda, v)) / (bound - box.steady_state(panda, v)))))
    assert 0.0 < tight <= 1.0


def test_a_stiff_box_stores_the_deepest_spheres_spring_energy(panda):
    box = _panda_box(stiffness=1000.0)
    assert _panda_box().stored_energy(panda, pm.Q_HOME) == 0.0
    depth = max(float(np.max(box.depths(panda, pm.Q_HOME))), 0.0)
    assert box.stored_energy(panda, pm.Q_HOME) == pytest.approx(0.5 * 1000.0 * depth ** 2)
    inside = _panda_box(centre=tuple(panda.position(pm.Q_HOME, pm.TCP)), stiffness=1000.0)
    assert inside.stored_energy(panda, pm.Q_HOME) > 0.0


@pytest.mark.parametrize("kwargs, match", [
    (dict(spheres=()), "at least one sphere"),
    (dict(spheres=((pm.TCP, -0.1),)), "radius"),
    (dict(centre=(0.0, np.nan, 0.0)), "centre"),
    (dict(half_extents=(0.1, 0.0, 0.1)), "half_extents"),
    (dict(axes=((1.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0))), "rotation"),
    (dict(axes=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0))), "right-handed"),
    (dict(scale=0.0), "scale"),
    (dict(stiffness=-1.0), "stiffness"),
])
def test_a_box_rejects_bad_arguments(kwargs, match):
    arguments = dict(spheres=((pm.TCP, 0.01),), centre=(0.5, 0.0, 0.3), half_extents=(0.1, 0.1, 0.1))
    arguments.update(kwargs)
    with pytest.raises(ConfigError, match=match):
        SphereBox(**arguments)


def test_the_stored_energy_reads_only_the_spheres_named():
    """``stiffness_spheres``: a sphere larger than its part that overlaps the box counts nothing when the
    stiffness is read at another sphere; errors name the value."""
    robot = pm.build_panda_robot()
    q = pm.Q_HOME
    tcp = robot.position(q, pm.TCP)
    spheres = ((pm.TCP, 0.01), (PointRef(pm.FLANGE_FRAME), 0.01))
    # a box whose face lies 5 mm into the TCP's sphere, far from the flange's
    box = dict(centre=tuple(tcp + np.array([0.0, 0.0, -0.5 - 0.005])), half_extents=(0.5, 0.5, 0.5), stiffness=1e5)
    every = SphereBox(spheres, **box)
    assert every.stored_energy(robot, q) == pytest.approx(0.5 * 1e5 * 0.005**2, rel=1e-6)
    assert SphereBox(spheres, stiffness_spheres=(0,), **box).stored_energy(robot, q) == every.stored_energy(robot, q)
    assert SphereBox(spheres, stiffness_spheres=(1,), **box).stored_energy(robot, q) == 0.0
    for bad in ((), (2,), (0, 0), (True,), (-1,)):
        with pytest.raises(ConfigError, match="stiffness_spheres"):
            SphereBox(spheres, stiffness_spheres=bad, **box)
