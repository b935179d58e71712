"""The base of every constraint: ``c(q, qd, u) <= 0`` with ``m`` dimensionless components.

A constraint gives ``values`` along a predicted trajectory (the margins reduce them), its steady state
``h_ss(v)`` and the repulsion directions (the navigation field, eqs. 9 and 18), and its
:class:`SublevelBound`: an upper bound of its values over the sublevel sets ``{x : V(x, v) <= E}``, affine in
``sqrt(E)`` (the terminal closure of a finite horizon, and the certification in contact:
``docs/contact.md``).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from cerg_gym.robot import PointRef, RobotModel

if TYPE_CHECKING:
    from cerg_gym.controllers import GovernedLaw
    from cerg_gym.prediction import Trajectory


def unit_rows(rows: np.ndarray) -> np.ndarray:
    """``rows`` (..., k) scaled to unit norm along the last axis; zero rows stay zero."""
    norms = np.linalg.norm(rows, axis=-1, keepdims=True)
    return np.divide(rows, norms, out=np.zeros_like(rows), where=norms > 1e-12)


@dataclass(frozen=True, eq=False)
class SublevelBound:
    """``c <= offset + slope sqrt(E)`` for every state of the sublevel set ``{x : V(x, v) <= E}``, component
    by component (every bound of this package is affine in ``sqrt(E)``).

    Attributes:
        offset: the bound at ``E = 0``, i.e. at the equilibrium ``x = [v; 0]``; shape (m,).
        slope: its growth per ``sqrt(E)`` [1/sqrt(J)], >= 0; shape (m,).
    """

    offset: np.ndarray
    slope: np.ndarray

    def at(self, energy: float) -> np.ndarray:
        """The bound over ``{V <= energy}``; shape (m,). A negative energy counts as 0, NaN stays NaN."""
        return self.offset + self.slope * math.sqrt(max(energy, 0.0))

    def energy_limits(self, limit: float) -> np.ndarray:
        """Per component, the largest ``E`` [J] whose bound is ``<= limit``: ``((limit - offset) / slope)^2``,
        ``+inf`` for a component that does not grow, 0 where the equilibrium itself exceeds ``limit``;
        shape (m,)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            root = np.where(self.slope > 0, (limit - self.offset) / self.slope, np.inf)
        return np.where(self.offset > limit, 0.0, root * root)


def concatenate_bounds(bounds) -> SublevelBound:
    """One :class:`SublevelBound` of several constraints' components, in order."""
    bounds = list(bounds)
    return SublevelBound(np.concatenate([b.offset for b in bounds]), np.concatenate([b.slope for b in bounds]))


class Constraint(ABC):
    """A constraint ``c(q, qd, u) <= 0`` with ``m`` dimensionless components."""

    name: str

    @abstractmethod
    def labels(self, robot: RobotModel) -> tuple[str, ...]:
        """One readable name per component."""

    @abstractmethod
    def values(self, robot: RobotModel, trajectory: Trajectory) -> np.ndarray:
        """Dimensionless values along the trajectory; shape (N + 1, m)."""

    @abstractmethod
    def steady_state(self, robot: RobotModel, v: np.ndarray) -> np.ndarray:
        """Values at the equilibrium ``(q, qd, u) = (v, 0, g(v))``; shape (m,)."""

    @abstractmethod
    def repulsion(self, robot: RobotModel, v: np.ndarray) -> np.ndarray:
        """Unit joint-space directions into the admissible set, one per component; shape (m, n)."""

    @abstractmethod
    def sublevel(self, robot: RobotModel, law: GovernedLaw, v: np.ndarray) -> SublevelBound:
        """The bound of the values over the sublevel sets ``{x : V(x, v) <= E}`` (shapes (m,))."""

    def terminal(self, robot: RobotModel, law: GovernedLaw, v: np.ndarray, energy: float) -> np.ndarray:
        """Upper bound of the values over ``{x : V(x, v) <= energy}``; shape (m,)."""
        return self.sublevel(robot, law, v).at(energy)

    def check(self, robot: RobotModel, law: GovernedLaw) -> None:
        """Raise ``ModelError`` if the constraint cannot be evaluated or closed for this robot and law."""

    @property
    def points(self) -> tuple[PointRef, ...]:
        """The robot points whose predicted positions the constraint reads (none for joint constraints)."""
        return ()


