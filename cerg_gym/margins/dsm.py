"""Dynamic safety margins: *how fast* ``v`` may move (paper eqs. 10, 15, Theorem 1; ``docs/contact.md``).

``Delta_h`` and ``Delta_s`` are trajectory-based: the smallest margin ``-c`` over the predicted
trajectory, closed at the horizon by the bound of ``c`` over the sublevel set ``{V <= V(x_N, v)}``
that the rest of the (infinite) prediction cannot leave. ``Delta_E`` needs no prediction because ``V``
plus the energy a passive surface stores, ``W``, does not grow while ``v`` is constant. The prediction
knows no contact, so where the arm may touch the hard constraints are certified instead on the sublevel
set ``{V <= W}``, which no passive contact can leave: ``W`` must stay below the energy the hard limits
allow at ``v`` (``energy_capacity``) as well as below ``E_max`` (``docs/contact.md``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from cerg_gym.constraints import Constraint, SublevelBound, concatenate_bounds
from cerg_gym.controllers import GovernedLaw
from cerg_gym.prediction import Trajectory
from cerg_gym.robot import RobotModel


@dataclass(frozen=True)
class Margin:
    """A dynamic safety margin and the component that sets it.

    Attributes:
        value: ``kappa * min(-c)`` [rad/s]; ``+inf`` when there are no constraints.
        binding: label of the smallest component (``""`` when there are none).
        at_terminal: whether the terminal closure, not a predicted sample, set the minimum.
    """

    value: float
    binding: str
    at_terminal: bool = False


def trajectory_margin(
    robot: RobotModel,
    law: GovernedLaw,
    constraints: Sequence[Constraint],
    trajectory: Trajectory,
    v: np.ndarray,
    terminal_energy: float | None,
    kappa: float,
) -> Margin:
    """``kappa * inf_tau(-c(x_hat(tau)))`` (eqs. 10 and 15) over every component of ``constraints``.

    ``terminal_energy`` is ``V(x_N, v)``; ``None`` skips the terminal closure (not the paper's guarantee).
    Vectorised over the whole trajectory: each constraint's (N + 1, m) values, of which a column holding
    a non-finite value counts as the worst violation (a diverged prediction certifies nothing); one
    ``argmin`` over all candidates picks the binding component, the first in the order constraint by
    constraint, predicted samples before the terminal closure.
    """
    if not constraints:
        return Margin(np.inf, "", False)
    blocks: list[tuple[np.ndarray, Constraint, bool]] = []
    for constraint in constraints:
        values = constraint.values(robot, trajectory)  # (N + 1, m)
        along = np.where(np.all(np.isfinite(values), axis=0), -np.max(values, axis=0), -np.inf)
        blocks.append((along, constraint, False))
        if terminal_energy is not None:
            blocks.append((-constraint.terminal(robot, law, v, terminal_energy), constraint, True))
    margins = np.concatenate([block[0] for block in blocks])
    margins = np.where(np.isnan(margins), -np.inf, margins)
    index = int(np.argmin(margins))
    ends = np.cumsum([block[0].shape[0] for block in blocks])
    which = int(np.searchsorted(ends, index, side="right"))  # the block holding the index
    _, constraint, is_terminal = blocks[which]
    component = index - (int(ends[which - 1]) if which else 0)
    return Margin(kappa * float(margins[index]), constraint.labels(robot)[component], is_terminal)


def sublevel_bounds(
    robot: RobotModel, law: GovernedLaw, constraints: Sequence[Constraint], v: np.ndarray
) -> SublevelBound:
    """Every component's :class:`SublevelBound` at ``v``, constraint by constraint (labels in the order of
    ``Constraint.labels``)."""
    return concatenate_bounds(constraint.sublevel(robot, law, v) for constraint in constraints)


def energy_capacity(bound: SublevelBound, labels: Sequence[str], margin: float = 0.0) -> tuple[float, str]:
    """The largest energy [J] whose sublevel set keeps every component ``<= -margin``, and the label of the
    component that sets it (``+inf`` and ``""`` when none does)."""
    if not labels:
        return np.inf, ""
    limits = bound.energy_limits(-margin)
    index = int(np.argmin(limits))
    return float(limits[index]), labels[index] if np.isfinite(limits[index]) else ""


def energy_margin(energy: float, limit: float, kappa: float) -> float:
    """``Delta_E = kappa_E (E_c - W) / E_c`` [rad/s]: Theorem 1's energy margin as the fraction of the
    contact budget left. ``energy`` is ``W``, ``V`` plus what the soft surfaces store, and ``limit`` the
    contact energy limit ``E_c`` [J]: ``E_max``, or less where the hard limits allow less
    (``energy_capacity``); ``-inf`` when no energy at all is allowed (``E_c <= 0``)."""
    if not limit > 0:
        return -np.inf
    return kappa * (limit - energy) / limit


def compose(delta_hard: float, delta_soft: float, delta_energy: float) -> float:
    """``Delta = max(min(Delta_h, Delta_s), Delta_E)``: (hard AND no contact, on the prediction) OR (energy
    below the contact limit, hard limits included). The contact-free prediction certifies free motion only;
    in contact ``Delta_E >= 0`` certifies the hard constraints too, over the sublevel set ``{V <= W}``
    (``docs/contact.md``). It is Theorem 1's ``min(Delta_h, max(Delta_s, Delta_E)) = max(min(Delta_h,
    Delta_s), min(Delta_h, Delta_E))`` with the second ``Delta_h``, which a contact voids, replaced by the
    sublevel bound inside ``Delta_E``."""
    return max(min(delta_hard, delta_soft), delta_energy)
