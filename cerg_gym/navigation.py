"""The navigation field ``rho(v, r) = rho_att + rho_h + rho_s``: *where* ``v`` may go (paper Sec. 3-4).

``rho_att`` (eq. 8) points from ``v`` to ``r`` with norm at most one; ``rho_h`` (eq. 9) pushes ``v`` back
from the steady-state boundary of each hard constraint; ``rho_s`` (eq. 18) lets ``v`` sink into a soft
surface but no deeper than ``delta_s``, where it cancels a unit attraction.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from cerg_gym.constraints import Constraint, HalfSpace
from cerg_gym.robot import RobotModel


def attraction(v: np.ndarray, r: np.ndarray, eta: float) -> np.ndarray:
    """``rho_att = (r - v) / max(|r - v|, eta)`` (eq. 8), dimensionless, norm <= 1; shape (n,)."""
    error = r - v
    return error / max(math.sqrt(float(error @ error)), eta)  # |r - v|, as np.linalg.norm computes it


def hard_repulsion(
    robot: RobotModel, constraints: Sequence[Constraint], v: np.ndarray, zeta: float, delta_h: float
) -> np.ndarray:
    """``rho_h = sum_i max((zeta + h_ss,i(v)) / (zeta - delta_h), 0) * unit_i(v)`` (eq. 9); shape (n,).

    Each component is active within ``zeta`` of its steady-state boundary and reaches unit norm at
    ``h_ss = -delta_h``, so a unit attraction cannot push ``v`` closer than ``delta_h``.
    """
    field = np.zeros(robot.n)
    for constraint in constraints:
        weight = np.maximum((zeta + constraint.steady_state(robot, v)) / (zeta - delta_h), 0.0)  # (m,)
        if (weight > 0).any():
            field += weight @ constraint.repulsion(robot, v)
    return field


def soft_repulsion(robot: RobotModel, surfaces: Sequence[HalfSpace], v: np.ndarray, delta_s: float) -> np.ndarray:
    """``rho_s = sum_j max(s_j(v) / delta_s, 0) * unit_j(v)`` (eq. 18), ``s_j`` in metres; shape (n,).

    Zero while ``f(v)`` is outside every surface; unit norm at depth ``delta_s``.
    """
    field = np.zeros(robot.n)
    for surface in surfaces:
        depth = surface.distance(robot, v)
        if depth > 0:
            field += (depth / delta_s) * surface.repulsion(robot, v)[0]
    return field
