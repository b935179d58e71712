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
from typing import TYPE_CHECKING, Callable

import numpy as np

from cerg_gym.compiled import AVAILABLE as COMPILED, exact_jit
from cerg_gym.errors import ConfigError
from cerg_gym.robot import PointRef, RobotModel

if TYPE_CHECKING:
    from cerg_gym.controllers import GovernedLaw
    from cerg_gym.prediction import Trajectory


def unit_rows(rows: np.ndarray) -> np.ndarray:
    """``rows`` (..., k) scaled to unit norm along the last axis; zero rows stay zero."""
    norms = np.linalg.norm(rows, axis=-1, keepdims=True)
    return np.divide(rows, norms, out=np.zeros_like(rows), where=norms > 1e-12)


@exact_jit
def _energy_limits(offset, slope, knee, after, knees, limit, out):  # pragma: no cover - compiled
    """:meth:`SublevelBound.energy_limits`, element by element, its numpy expression's operations."""
    for j in range(offset.shape[0]):
        root = (limit - offset[j]) / slope[j] if slope[j] > 0 else np.inf
        if knees and root > knee[j]:
            at_knee = offset[j] + slope[j] * knee[j]
            root = knee[j] + ((limit - at_knee) / after[j] if after[j] > 0 else np.inf)
        out[j] = 0.0 if offset[j] > limit else root * root


@dataclass(frozen=True, eq=False)
class SublevelBound:
    """``c <= offset + slope sqrt(E)`` for every state of the sublevel set ``{x : V(x, v) <= E}``, component
    by component; a component with a ``knee`` has the slope ``slope_after`` beyond it:
    ``c <= offset + slope min(sqrt(E), knee) + slope_after max(sqrt(E) - knee, 0)`` (the smaller of two bounds
    affine in ``sqrt(E)``, which cross at ``knee``: ``BoundedDampingPD``'s torque).

    Attributes:
        offset: the bound at ``E = 0``, i.e. at the equilibrium ``x = [v; 0]``; shape (m,).
        slope: its growth per ``sqrt(E)`` [1/sqrt(J)], >= 0; shape (m,).
        knee: ``None`` (no component has one), or where the slope changes [sqrt(J)], ``inf`` for a component
            without; shape (m,).
        slope_after: with ``knee``, the slope beyond it (``0 <= slope_after <= slope``); shape (m,).
    """

    offset: np.ndarray
    slope: np.ndarray
    knee: np.ndarray | None = None
    slope_after: np.ndarray | None = None

    def at(self, energy: float) -> np.ndarray:
        """The bound over ``{V <= energy}``; shape (m,). A negative energy counts as 0, NaN stays NaN."""
        root = math.sqrt(max(energy, 0.0))
        if self.knee is None:
            return self.offset + self.slope * root
        beyond = self.slope_after * np.maximum(root - self.knee, 0.0)
        return self.offset + self.slope * np.minimum(root, self.knee) + beyond

    def energy_limits(self, limit: float) -> np.ndarray:
        """Per component, the largest ``E`` [J] whose bound is ``<= limit``: ``((limit - offset) / slope)^2``
        (beyond a knee, ``(knee + (limit - bound at the knee) / slope_after)^2``), ``+inf`` for a component that
        does not grow, 0 where the equilibrium itself exceeds ``limit``; shape (m,). Compiled where numba is
        (read at every governor evaluation in contact), the same operations element by element."""
        if COMPILED:
            out = np.empty(self.offset.shape)
            knee = self.knee if self.knee is not None else self.offset  # not read without knees
            after = self.slope_after if self.slope_after is not None else self.offset
            _energy_limits(self.offset, self.slope, knee, after, self.knee is not None, float(limit), out)
            return out
        with np.errstate(divide="ignore", invalid="ignore"):
            root = np.where(self.slope > 0, (limit - self.offset) / self.slope, np.inf)
            if self.knee is not None:
                at_knee = self.offset + self.slope * self.knee  # inf - inf where no knee: not taken
                beyond = self.knee + np.where(self.slope_after > 0, (limit - at_knee) / self.slope_after, np.inf)
                root = np.where(root > self.knee, beyond, root)
        return np.where(self.offset > limit, 0.0, root * root)


def points_of(constraints) -> tuple[PointRef, ...]:
    """The robot points ``constraints`` read (``Constraint.points``), each once, in order: what a predictor
    records for a governor, and what an env measures for its spec (``SafetySpec.points``)."""
    return tuple(dict.fromkeys(point for constraint in constraints for point in constraint.points))


def concatenate_bounds(bounds) -> SublevelBound:
    """One :class:`SublevelBound` of several constraints' components, in order."""
    bounds = list(bounds)
    offset, slope = np.concatenate([b.offset for b in bounds]), np.concatenate([b.slope for b in bounds])
    if all(b.knee is None for b in bounds):
        return SublevelBound(offset, slope)
    knee = np.concatenate([np.full(b.offset.shape, np.inf) if b.knee is None else b.knee for b in bounds])
    after = np.concatenate([np.zeros(b.offset.shape) if b.knee is None else b.slope_after for b in bounds])
    return SublevelBound(offset, slope, knee, after)


@dataclass(frozen=True, eq=False)
class CompiledTerm:
    """A constraint's compiled form: its constants and the compiled function the fused margins call
    (:class:`cerg_gym.margins.fused.FusedMargin`, one call per constraint, in the list's order).

    The function reduces the constraint over a finite prediction exactly as its readable methods do
    (``values`` reduced to their largest over the samples, then ``sublevel``), the same IEEE operations in
    the same order, so that the two forms agree bit for bit. Its arguments, the same for every constraint::

        function(constants, first, v, extremes, block, columns, positions_v, torque_offset, sublevel,
                 out, k, bound_offset, bound_slope, t)

    * ``constants`` (c,): this term's :attr:`constants`;
    * ``first``: where this term's :attr:`points` start in ``columns`` and ``positions_v``;
    * ``v`` (n,): the reference [rad];
    * ``extremes`` (2, 3n): the smallest, then the largest ``q``, ``qd``, ``u`` over the samples;
    * ``block`` (K, P, 3): the samples' recorded positions [m]; point ``p`` of this term is
      ``block[:, columns[first + p]]``;
    * ``positions_v`` (points, 3): the points' positions at ``v`` [m] (filled only when ``sublevel``);
    * ``torque_offset`` (n,): the law's torque bound at ``v``, ``GovernedLaw.torque_bound(robot, v)[0]``
      [N m] (filled only when :attr:`reads_torque_offset` and ``sublevel``);
    * ``out``: from index ``k``, minus each component's largest value along the samples;
    * ``bound_offset``, ``bound_slope``: when ``sublevel``, from index ``t``, the components'
      :class:`SublevelBound` at ``v``.

    It writes one entry per component into each and returns nothing; NaN may be written (the caller reads it
    as the worst). The terminal closure ``offset + slope sqrt(E)`` is the fused margin's, one pass over
    every bound.

    Attributes:
        function: the compiled reduction (:func:`cerg_gym.compiled.exact_jit`).
        constants: its constants, 1-D float64, read-only (the layout is the constraint's own, documented
            beside its function).
        points: the robot points it reads (block columns and positions at ``v``), in order.
        placed_alone: its points at ``v`` by :meth:`RobotModel.position`, one call each (the readable form's
            own call); else by one :meth:`RobotModel.positions` for every such point of the list.
        reads_torque_offset: whether it reads ``torque_offset``.
        bound_knees: ``None``, or its components' :attr:`SublevelBound.knee` and ``slope_after`` (constants of
            the robot and the law, shapes (m,)): the fused margin applies them in the terminal closure and the
            bound it returns.
    """

    function: Callable
    constants: np.ndarray
    points: tuple[PointRef, ...] = ()
    placed_alone: bool = False
    reads_torque_offset: bool = False
    bound_knees: tuple[np.ndarray, np.ndarray] | None = None

    def __post_init__(self) -> None:
        constants = np.ascontiguousarray(self.constants, dtype=float)
        if constants.ndim != 1:
            raise ConfigError(f"a compiled term's constants are one-dimensional, got shape {constants.shape}")
        constants.setflags(write=False)
        object.__setattr__(self, "constants", constants)
        object.__setattr__(self, "points", tuple(self.points))


class Constraint(ABC):
    """A constraint ``c(q, qd, u) <= 0`` with ``m`` dimensionless components.

    Besides its readable methods, a constraint may carry its compiled form (:meth:`compiled`); the fused
    margins then reduce it in compiled code (:mod:`cerg_gym.registry` decides, and says why not).
    """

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

    def compiled(self, robot: RobotModel, law: GovernedLaw) -> CompiledTerm | None:
        """Its compiled form under ``law``: a class that has one defines this method and returns its
        :class:`CompiledTerm` (this base's ``None``: no compiled form, the readable path). Only the class that
        defines this method is compiled: a subclass that changes the readable methods must define its own
        (:mod:`cerg_gym.registry` checks)."""
        return None


class SoftSurface(Constraint):
    """A constraint usable as a soft surface: besides the constraint, the energy it stores when pressed."""

    stiffness: float | None

    @abstractmethod
    def stored_energy(self, robot: RobotModel, q: np.ndarray) -> float:
        """Energy [J] the surface holds at ``q`` by its ``stiffness`` (0 when it is ``None``)."""


