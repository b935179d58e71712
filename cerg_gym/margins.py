"""Dynamic safety margins: *how fast* ``v`` may move (paper eqs. 10, 15, Theorem 1).

``Delta_h`` and ``Delta_s`` are trajectory-based: the smallest margin ``-c`` over the predicted
trajectory, closed at the horizon by the bound of ``c`` over the sublevel set ``{V <= V(x_N, v)}``
that the rest of the (infinite) prediction cannot leave. ``Delta_E`` needs no prediction because ``V``
does not grow while ``v`` is constant.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from cerg_gym.constraints import Constraint
from cerg_gym.controllers import ControllerLaw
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
    law: ControllerLaw,
    constraints: Sequence[Constraint],
    trajectory: Trajectory,
    v: np.ndarray,
    terminal_energy: float | None,
    kappa: float,
) -> Margin:
    """``kappa * inf_tau(-c(x_hat(tau)))`` (eqs. 10 and 15) over every component of ``constraints``.

    ``terminal_energy`` is ``V(x_N, v)``; ``None`` skips the terminal closure (not the paper's guarantee).
    Vectorised over the whole trajectory: each constraint gives its per-component maxima (or, when the
    prediction holds a non-finite value, its full (N + 1, m) values, of which any non-finite column
    counts as the worst violation); one ``argmin`` over all candidates picks the binding component,
    the first in the order constraint by constraint, predicted samples before the terminal closure.
    """
    if not constraints:
        return Margin(np.inf, "", False)
    finite = trajectory.extremes.finite
    blocks: list[tuple[np.ndarray, Constraint, bool]] = []
    for constraint in constraints:
        if finite:
            along = -constraint.maxima(robot, trajectory)  # (m,)
        else:  # a diverged prediction certifies nothing: NaN or inf counts as the worst violation
            values = constraint.values(robot, trajectory)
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


def energy_margin(energy: float, E_max: float, kappa: float) -> float:
    """``Delta_E = kappa_E (E_max - V) / E_max`` (Theorem 1, normalised by ``E_max``) [rad/s]."""
    return kappa * (E_max - energy) / E_max


def compose(delta_hard: float, delta_soft: float, delta_energy: float) -> float:
    """``Delta = min(Delta_h, max(Delta_s, Delta_E))`` (Theorem 1): hard AND (no contact OR low energy)."""
    return min(delta_hard, max(delta_soft, delta_energy))
