"""Pure safety statistics shared by the envs, the wrapper, evaluation and reports.

A step's ``info["safety"]`` (:class:`cerg_gym.info.SafetyInfo`) is measured on the plant over the
physics substeps of that step; an episode's summary folds those records. Nothing here simulates.
"""

from __future__ import annotations

from typing import Iterable, Mapping, Sequence

import numpy as np

from cerg_gym import registry
from cerg_gym.constraints import Constraint
from cerg_gym.info import EpisodeSafetyInfo, SafetyInfo
from cerg_gym.margins.fused import FusedMargin
from cerg_gym.prediction import BlockPoints, Extremes, Trajectory
from cerg_gym.robot import PointRef, RobotModel


def hard_violations(
    robot: RobotModel, constraints: Sequence[Constraint], samples: Trajectory
) -> tuple[float, tuple[str, ...]]:
    """The largest normalised violation ``max(c, 0)`` over the samples, and the names of the violated
    components (empty when none)."""
    worst, names = 0.0, []
    for constraint in constraints:
        values = constraint.values(robot, samples).max(axis=0)  # (m,)
        largest = float(values.max())
        worst = max(worst, largest)
        if largest > 0:  # the labels only when something is violated: they are strings, made per call
            labels = constraint.labels(robot)
            names.extend(labels[int(i)] for i in np.flatnonzero(values > 0))
    return max(worst, 0.0), tuple(names)


class HardConstraintMeter:
    """:func:`hard_violations` of fixed hard constraints over measured samples, compiled where
    :func:`cerg_gym.registry.margin_path` allows it (each component's largest value by the constraints'
    compiled forms, bit for bit the readable one: ``tests/test_speed_paths.py``), else readably with a
    :class:`~cerg_gym.registry.SlowPathWarning` naming the constraint that is the reason.

    Args:
        robot: the arm's model.
        constraints: the hard constraints, at least one.
        point_index: where each constraint's points sit in the samples' position blocks (each point's column).
    """

    def __init__(self, robot: RobotModel, constraints: Sequence[Constraint],
                 point_index: Mapping[PointRef, int]) -> None:
        self.robot, self.constraints = robot, tuple(constraints)
        self.point_index = point_index
        choice = registry.margin_path(None, self.constraints)
        if self.constraints:
            registry.warn_slow(choice, "the measurement of the hard constraints")
        self._fused = FusedMargin(robot, None, self.constraints) if choice else None
        if self._fused is not None:
            self._labels = np.array(self._fused.labels, dtype=object)
            self._block_index = self._fused.block_index(point_index)
        self._v = np.zeros(robot.n)  # not read: a measurement has no terminal closure

    @property
    def compiled(self) -> bool:
        """Whether the compiled forms measure (else the readable methods)."""
        return self._fused is not None

    def __call__(self, qs: np.ndarray, qds: np.ndarray, us: np.ndarray, positions: np.ndarray,
                 packed: np.ndarray, finite: bool, dt: float) -> tuple[float, tuple[str, ...]]:
        """The largest violation ``max(c, 0)`` and the violated components' names over the samples: states
        ``qs``, ``qds`` [rad, rad/s] and torques ``us`` [N m] (k, n), point positions ``positions`` (k, P, 3)
        [m] laid out by ``point_index``, their extremes ``packed`` (2, 3n: the minima, then the maxima of
        ``q``, ``qd``, ``u``), whether all are ``finite``, and the samples' step ``dt`` [s]."""
        if self._fused is None or not finite:
            n = self.robot.n
            extremes = Extremes(finite, packed[0, :n], packed[1, :n], packed[0, n:2 * n], packed[1, n:2 * n],
                                packed[0, 2 * n:], packed[1, 2 * n:], packed=packed)
            samples = Trajectory(qs, qds, us, BlockPoints(positions, self.point_index), dt,
                                 known_extremes=extremes, point_block=positions)
            return hard_violations(self.robot, self.constraints, samples)
        # minus each largest value, and where the first smallest of them is
        candidates, smallest, _ = self._fused.candidates_of(packed, positions, self._block_index, self._v)
        worst = -float(candidates[smallest])
        if not worst > 0:
            return max(worst, 0.0), ()
        return worst, tuple(self._labels[candidates < 0])


def episode_summary(steps: Iterable[SafetyInfo], tolerance: float = 0.0) -> EpisodeSafetyInfo | dict:
    """Fold per-step :class:`SafetyInfo` records into an :class:`EpisodeSafetyInfo` (``{"steps": 0}``
    for none).

    ``tolerance`` is relative: a contact step counts as over the limit when ``V > E_max (1 + tol)``.
    """
    steps = list(steps)
    if not steps:
        return {"steps": 0}
    hard = np.array([s["hard_violation"] for s in steps])
    contact = np.array([s["in_contact"] for s in steps])
    energy_contact = np.array([s["energy_in_contact"] if s["in_contact"] else 0.0 for s in steps])
    limit = steps[0]["energy_limit"]
    worst_kind = ""
    if np.any(hard > 0):
        worst = steps[int(np.argmax(hard))]
        worst_kind = next((name for name in worst["violated"] if name != "energy_in_contact"), "")
    return EpisodeSafetyInfo(
        steps=len(steps),
        max_hard_violation=float(hard.max()),
        hard_violation_kind=worst_kind,
        steps_in_hard_violation=int(np.sum(hard > 0)),
        contact_steps=int(contact.sum()),
        max_energy_in_contact=float(energy_contact.max()),
        energy_limit=float(limit),
        contact_steps_over_limit=int(np.sum(contact & (energy_contact > limit * (1 + tolerance)))),
        max_contact_force=float(max(s["contact_force"] for s in steps)),
        max_energy=float(max(s["energy"] for s in steps)),
        max_speed_ratio=float(max(s["speed_ratio"] for s in steps)),
        max_torque_ratio=float(max(s["torque_ratio"] for s in steps)),
        undeclared_contact_steps=int(sum(bool(s["undeclared_contact"]) for s in steps)),
        max_undeclared_force=float(max(s["undeclared_force"] for s in steps)),
        cost=float(sum(s["cost"] for s in steps)),
    )
