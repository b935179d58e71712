"""Pure safety statistics shared by the envs, the wrapper, evaluation and reports.

A step's ``info["safety"]`` (:class:`cerg_gym.info.SafetyInfo`) is measured on the plant over the
physics substeps of that step; an episode's summary folds those records. Nothing here simulates.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from cerg_gym.constraints import Constraint
from cerg_gym.info import EpisodeSafetyInfo, SafetyInfo
from cerg_gym.prediction import Trajectory
from cerg_gym.robot import RobotModel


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
