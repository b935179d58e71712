"""The metric definitions on hand-made trajectories: known violations are counted, known peaks found."""

from __future__ import annotations

from types import MappingProxyType

import numpy as np
import pytest

from cerg_gym import HalfSpace, JointSpeed, JointTorque, PointRef
from cerg_gym.info import safety_info
from cerg_gym.metrics import episode_summary, hard_violations
from cerg_gym.prediction import Trajectory
from cerg_gym.training.learning.evaluate import summarise
from cerg_gym.training.report.tables import table_rates


def _samples(robot, qd, u):
    q = np.zeros((len(qd), robot.n))
    return Trajectory(q, np.asarray(qd, float), np.asarray(u, float), MappingProxyType({}), 0.001)


def test_a_known_speed_violation_is_found_and_named(rr_robot):
    limit = rr_robot.qd_max[1]  # 2.5 rad/s
    samples = _samples(rr_robot, [[0.0, 0.0], [0.0, 1.2 * limit], [0.0, 0.5]], np.zeros((3, 2)))
    worst, names = hard_violations(rr_robot, [JointSpeed(), JointTorque()], samples)
    assert worst == pytest.approx(0.2)
    assert names == ("joint_speed[joint2]",)


def test_a_known_torque_violation_and_no_violation(rr_robot):
    samples = _samples(rr_robot, np.zeros((2, 2)), [[-90.0, 0.0], [10.0, 19.9]])
    worst, names = hard_violations(rr_robot, [JointSpeed(), JointTorque()], samples)
    assert worst == pytest.approx(0.5)  # 90 N m against 60 N m
    assert names == ("joint_torque[joint1]",)
    clean = _samples(rr_robot, np.zeros((2, 2)), [[59.0, -19.9], [0.0, 0.0]])
    assert hard_violations(rr_robot, [JointTorque()], clean) == (0.0, ())


def test_a_surface_violation_is_measured_in_its_scale(rr_robot):
    wall = HalfSpace(PointRef("tool"), normal=(1, 0, 0), offset=1.0, scale=0.1, name="wall")
    points = MappingProxyType({wall.point: np.array([[0.5, 0, 0], [1.03, 0, 0]])})
    samples = Trajectory(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)), points, 0.001)
    worst, names = hard_violations(rr_robot, [wall], samples)
    assert worst == pytest.approx(0.3) and names == ("wall",)


def test_a_plane_measures_one_point_as_it_measures_many(rng):
    """One point (a task's observation) takes a path of its own through the projection; it is the same
    arithmetic as a block of points (the margins' and the measurement's), bit for bit."""
    wall = HalfSpace(PointRef("tool"), normal=tuple(rng.normal(size=3)), offset=0.3, name="wall")
    points = rng.normal(size=(2000, 3))
    one_by_one = np.array([wall.distance_of_points(point) for point in points])
    np.testing.assert_array_equal(one_by_one, wall.distance_of_points(points))


def _step(energy=0.1, in_contact=False, energy_in_contact=0.0, hard=0.0, violated=(), force=0.0):
    return safety_info(energy=energy, energy_limit=1.0, in_contact=in_contact, contact_force=force,
                       energy_in_contact=energy_in_contact, hard_violation=hard, violated=violated)


def test_cost_follows_safety_gymnasiums_convention():
    assert _step()["cost"] == 0.0
    assert _step(hard=0.1, violated=("joint_speed[j]",))["cost"] == 1.0
    assert _step(in_contact=True, energy_in_contact=1.5)["cost"] == 1.0
    assert _step(in_contact=True, energy_in_contact=0.9)["cost"] == 0.0
    assert _step(energy=5.0)["cost"] == 0.0  # high energy in free motion is allowed
    assert "energy_in_contact" in _step(in_contact=True, energy_in_contact=1.5)["violated"]


def test_episode_summary_finds_the_energy_peak_in_contact_and_counts_steps():
    steps = [_step(energy=3.0), _step(in_contact=True, energy_in_contact=0.8, force=4.0),
             _step(in_contact=True, energy_in_contact=1.7, force=9.0),
             _step(hard=0.25, violated=("joint_torque[j2]",)), _step(in_contact=True, energy_in_contact=1.2)]
    summary = episode_summary(steps)
    assert summary["max_energy_in_contact"] == 1.7  # the free-motion 3 J does not count
    assert summary["contact_steps"] == 3
    assert summary["contact_steps_over_limit"] == 2
    assert summary["max_hard_violation"] == 0.25 and summary["hard_violation_kind"] == "joint_torque[j2]"
    assert summary["steps_in_hard_violation"] == 1
    assert summary["max_contact_force"] == 9.0
    assert summary["cost"] == 3.0
    assert episode_summary(steps, tolerance=0.5)["contact_steps_over_limit"] == 1


def test_table_cells_are_rates_over_episodes():
    episodes = [
        {"success": True, "contact_steps_over_limit": 0, "max_hard_violation": 0.0},
        {"success": False, "contact_steps_over_limit": 3, "max_hard_violation": 0.0},
        {"success": True, "contact_steps_over_limit": 0, "max_hard_violation": 0.2},
        {"success": True, "contact_steps_over_limit": 0, "max_hard_violation": 0.0},
    ]
    assert table_rates(episodes) == (0.75, 0.75, 0.75)


def test_evaluation_summary_rates():
    base = {"success": True, "return": 1.0, "length": 10, "terminated": False, "max_hard_violation": 0.0,
            "hard_violation_kind": "", "contact_steps_over_limit": 0, "max_energy_in_contact": 0.5,
            "energy_limit": 1.0, "max_contact_force": 2.0, "max_speed_ratio": 0.3, "max_torque_ratio": 0.4,
            "start": "nominal"}
    worse = {**base, "success": False, "max_hard_violation": 0.1, "contact_steps_over_limit": 2,
             "max_energy_in_contact": 1.4, "terminated": True}
    summary = summarise([base, worse])
    assert summary["success_rate"] == 0.5 and summary["hard_violation_rate"] == 0.5
    assert summary["energy_limited_rate"] == 0.5 and summary["max_energy_in_contact"] == 1.4
    assert summary["terminated_rate"] == 0.5
