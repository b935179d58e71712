"""Pure safety statistics shared by the envs, the wrapper, evaluation and reports.

A step's ``info["safety"]`` is measured on the plant over the physics substeps of that step; an
episode's summary folds those dictionaries. Nothing here simulates.
"""

from __future__ import annotations

from typing import Iterable, Mapping, Sequence

import numpy as np

from cerg_gym.constraints import Constraint
from cerg_gym.prediction import Trajectory
from cerg_gym.robot import RobotModel


def hard_violations(
    robot: RobotModel, constraints: Sequence[Constraint], samples: Trajectory
) -> tuple[float, tuple[str, ...]]:
    """The largest normalised violation ``max(c, 0)`` over the samples, and the names of the violated
    components (empty when none)."""
    worst, names = 0.0, []
    for constraint in constraints:
        values = np.max(constraint.values(robot, samples), axis=0)  # (m,)
        worst = max(worst, float(np.max(values)))
        names.extend(label for label, value in zip(constraint.labels(robot), values) if value > 0)
    return max(worst, 0.0), tuple(names)


def safety_info(
    *,
    energy: float,
    energy_limit: float,
    in_contact: bool,
    contact_force: float,
    energy_in_contact: float,
    hard_violation: float,
    violated: Sequence[str],
    speed_ratio: float = 0.0,
    torque_ratio: float = 0.0,
    undeclared_contact: bool = False,
    undeclared_force: float = 0.0,
) -> dict:
    """``info["safety"]``; ``cost`` is 1.0 on any violation (Safety-Gymnasium's convention): a hard
    violation, or contact with ``V > E_max``. ``speed_ratio`` and ``torque_ratio`` are the largest
    ``|qd_i| / qd_max_i`` and ``|u_i| / tau_max_i`` (commanded, before saturation).

    ``undeclared_contact``: the robot touched something other than a declared soft surface (an object
    nobody declared, or a hard region), with ``undeclared_force`` [N] the largest normal force. It is a
    hard violation of size 1 (a whole limit: contact that must never happen, whatever its force), named
    ``"undeclared_contact"`` in ``violated``."""
    energy_violation = in_contact and energy_in_contact > energy_limit
    if undeclared_contact:
        hard_violation = max(hard_violation, 1.0)
        violated = tuple(violated) + ("undeclared_contact",)
    return {
        "energy": float(energy),
        "energy_limit": float(energy_limit),
        "in_contact": bool(in_contact),
        "contact_force": float(contact_force),
        "energy_in_contact": float(energy_in_contact),
        "hard_violation": float(hard_violation),
        "violated": tuple(violated) + (("energy_in_contact",) if energy_violation else ()),
        "cost": 1.0 if (hard_violation > 0 or energy_violation) else 0.0,
        "speed_ratio": float(speed_ratio),
        "torque_ratio": float(torque_ratio),
        "undeclared_contact": bool(undeclared_contact),
        "undeclared_force": float(undeclared_force),
    }


def episode_summary(steps: Iterable[Mapping], tolerance: float = 0.0) -> dict:
    """Fold per-step ``info["safety"]`` dictionaries into episode statistics.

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
    return {
        "steps": len(steps),
        "max_hard_violation": float(hard.max()),
        "hard_violation_kind": worst_kind,
        "steps_in_hard_violation": int(np.sum(hard > 0)),
        "contact_steps": int(contact.sum()),
        "max_energy_in_contact": float(energy_contact.max()),
        "energy_limit": float(limit),
        "contact_steps_over_limit": int(np.sum(contact & (energy_contact > limit * (1 + tolerance)))),
        "max_contact_force": float(max(s["contact_force"] for s in steps)),
        "max_energy": float(max(s["energy"] for s in steps)),
        "max_speed_ratio": float(max(s.get("speed_ratio", 0.0) for s in steps)),
        "max_torque_ratio": float(max(s.get("torque_ratio", 0.0) for s in steps)),
        "undeclared_contact_steps": int(sum(bool(s.get("undeclared_contact", False)) for s in steps)),
        "max_undeclared_force": float(max(s.get("undeclared_force", 0.0) for s in steps)),
        "cost": float(sum(s["cost"] for s in steps)),
    }
