"""The navigation field ``rho(v, r) = rho_att + rho_h + rho_s``: *where* ``v`` may go (paper Sec. 3-4).

``rho_att`` (eq. 8) points from ``v`` to ``r`` with norm at most one; ``rho_h`` (eq. 9) pushes ``v`` back
from the steady-state boundary of each hard constraint; ``rho_s`` (eq. 18) lets ``v`` sink into a soft
surface but no deeper than ``delta_s``, where it cancels a unit attraction, nor deeper than the contact
energy budget allows (``energy_weight``, see ``GovernorConfig.energy_repulsion``).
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


# The soft field turns the tool's frame as little as the arm allows: with this many joints or more it can
# move the tool's point along a surface's normal with the frame's orientation held
HOLDING_ORIENTATION_JOINTS = 6


def sinking_direction(robot: RobotModel, surface: HalfSpace, v: np.ndarray) -> np.ndarray:
    """The unit joint direction in which the soft field moves ``v`` out of ``surface`` (eq. 18); shape (n,).

    The pseudo-inverse of the tool point's position Jacobian (ERG_Robot's, ``HalfSpace.repulsion``) on an arm
    of fewer than :data:`HOLDING_ORIENTATION_JOINTS` joints. On one with as many or more, that of the point's
    position and its frame's angular Jacobian stacked, against the normal and no rotation: ``v`` sinks
    into the surface by translating the tool, not turning it. Why: a reference that holds the tool's
    orientation (a pushing or a wiping waypoint) differs from a turned ``v`` in joints the contact leaves
    free, so ``v`` would slide there under the attraction, and the PD's lag behind a moving ``v`` would
    spend the contact energy budget (measured on the push: 300 ticks at the face with ``W`` near ``E_c``
    and 0.5-0.9 N, against none; docs/contact.md, "What it costs").
    """
    if robot.n < HOLDING_ORIENTATION_JOINTS:
        return surface.repulsion(robot, v)[0]
    point, frame = robot.point_and_frame_jacobians(v, surface.point)
    jacobian = np.vstack([point, frame[3:]])
    direction = minimum_norm_solution(jacobian, np.concatenate([np.asarray(surface.normal), np.zeros(3)]))
    norm = math.sqrt(float(direction @ direction))
    return -direction / norm if norm > 1e-12 else np.zeros(robot.n)  # unit_rows' zero for a zero step


# the smallest squared Cholesky pivot of J J', relative to its largest, below which minimum_norm_solution takes
# the pseudo-inverse: the solve squares J's condition number, so at 1e-12 (J's at 1e6) its direction is still
# pinv's to about 1e-10 (measured on random 6x7 Jacobians: 2e-14 at 1e2, 4e-10 at 1e6, 0.37 at rank 5)
WELL_CONDITIONED = 1e-12


def minimum_norm_solution(jacobian: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``pinv(J) target``, the smallest joint step that moves as ``target`` asks, for a wide ``J`` (k, n),
    ``k <= n``: ``J' (J J')^-1 target`` by a Cholesky factor where ``J J'`` is well conditioned (a fifth of
    the pseudo-inverse's SVD; equal to it to rounding, not bit for bit), the pseudo-inverse itself where it
    is not (near a singular configuration, where pinv's cut-off keeps the direction meaningful)."""
    gram = jacobian @ jacobian.T
    try:
        factor = np.linalg.cholesky(gram)
    except np.linalg.LinAlgError:
        return np.linalg.pinv(jacobian) @ target
    pivots = np.diagonal(factor) ** 2
    if not pivots.min() >= WELL_CONDITIONED * pivots.max():
        return np.linalg.pinv(jacobian) @ target
    return jacobian.T @ np.linalg.solve(gram, target)


def soft_repulsion(robot: RobotModel, surfaces: Sequence[HalfSpace], v: np.ndarray, delta_s: float,
                   energy_weight: float = 0.0) -> np.ndarray:
    """``rho_s = sum_j max(s_j(v) / delta_s, energy_weight) * unit_j(v)`` over the surfaces with ``s_j(v) > 0``
    (eq. 18, ``s_j`` in metres, ``unit_j`` by :func:`sinking_direction`); shape (n,).

    Zero while ``f(v)`` is outside every surface; unit norm at depth ``delta_s``. ``energy_weight`` >= 0 is
    the energy term (:func:`energy_weight`), so that a sunk ``v`` rests where ``W`` is well inside ``E_c``.
    """
    field = np.zeros(robot.n)
    for surface in surfaces:
        depth = surface.distance(robot, v)
        if depth > 0:
            field += max(depth / delta_s, energy_weight) * sinking_direction(robot, surface, v)
    return field


def energy_weight(energy: float, limit: float, start: float) -> float:
    """The soft field's energy term (``soft_repulsion``): ``max(2 (W / E_c - start) / (1 - start), 0)`` for the
    energy ``W`` [J] against the contact limit ``E_c`` [J], ``start`` in (0, 1): zero up to the fraction
    ``start`` of ``E_c``, unit strength (which holds a unit attraction) halfway from there to ``E_c``, twice
    that at ``E_c``; so a sunk ``v`` comes to rest with ``W`` at most halfway, where the energy margin
    still lets it move along the surface. 2 when no energy is allowed in contact at all (``E_c <= 0``)."""
    if not limit > 0:
        return 2.0
    return max(2.0 * (energy / limit - start) / (1.0 - start), 0.0)
