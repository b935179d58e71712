"""Closed-loop trajectory prediction from ``(x, v)`` with constant ``v`` (paper eq. 11).

The predictor integrates the prestabilised arm ``M qdd + C qd + g = u(q, qd, v)`` with symplectic
(semi-implicit) Euler, ``qd+ = qd + dt qdd(q, qd)``, ``q+ = q + dt qd+`` — the scheme MuJoCo's ``Euler``
integrator uses, so with the plant's step the prediction reproduces the simulated free motion.

``ReferencePredictor`` is the readable oracle on Pinocchio: a Python loop with one ``aba`` per step.
Faster predictors implement the same ``Predictor`` interface and are tested against it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
import math
from dataclasses import dataclass, field
from types import MappingProxyType
from collections.abc import Iterator, Mapping

import numpy as np

from cerg_gym.controllers import ControllerLaw
from cerg_gym.errors import ConfigError, InputError
from cerg_gym.robot import PointRef, RobotModel


@dataclass(frozen=True, eq=False)
class Extremes:
    """Per-joint extremes over a trajectory's samples, for constraints evaluated in one reduction.

    Attributes:
        finite: every recorded value (q, qd, u, points) is finite; when not, the extremes are undefined
            and a diverged prediction must certify nothing.
        q_min, q_max [rad], qd_min, qd_max [rad/s], u_min, u_max [N m]: shapes (n,).
        packed: the same numbers as one array (2, 3n), row 0 the minima and row 1 the maxima of
            ``q``, ``qd``, ``u`` (the layout the chain kernel fills), when the predictor has it; ``None``
            otherwise.
    """

    finite: bool
    q_min: np.ndarray
    q_max: np.ndarray
    qd_min: np.ndarray
    qd_max: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    packed: np.ndarray | None = None


class BlockPoints(Mapping):
    """A trajectory's read-only ``points`` mapping over one block (N + 1, P, 3) of recorded positions:
    each value is the view ``block[:, i]``, made when asked for, so a prediction that no constraint reads
    point by point (the compiled margins read the block) costs no per-point work.

    Args:
        block: the recorded positions, shape (N + 1, P, 3).
        index: each point's column in ``block``, in recording order (shared by a predictor's trajectories).
    """

    __slots__ = ("_block", "_index")

    def __init__(self, block: np.ndarray, index: Mapping[PointRef, int]) -> None:
        self._block, self._index = block, index

    def __getitem__(self, point: PointRef) -> np.ndarray:
        return self._block[:, self._index[point]]

    def __iter__(self):
        return iter(self._index)

    def __len__(self) -> int:
        return len(self._index)


@dataclass(frozen=True)
class Trajectory:
    """A predicted trajectory: ``N + 1`` samples, the first one the initial state.

    Attributes:
        q: joint positions [rad], shape (N + 1, n).
        qd: joint speeds [rad/s], shape (N + 1, n).
        u: commanded torques [N m] of the law at each sample, shape (N + 1, n).
        points: world positions [m] of the requested points, each shape (N + 1, 3).
        dt: time between samples [s].
        energy: the law's Lyapunov function ``V(x_k, v)`` [J] at each sample, shape (N + 1,), where the
            predictor computes it alongside the dynamics (``None`` otherwise: ask the law).
        known_extremes: :class:`Extremes` the predictor computed alongside (``None``: computed on first
            use of :attr:`extremes`).
        point_block: every point's positions in one array (N + 1, P, 3), in the order of ``points``, of
            which the mapping's arrays are views, where the predictor records them so (``None``
            otherwise); lets compiled margins read all points without stacking them.
    """

    q: np.ndarray
    qd: np.ndarray
    u: np.ndarray
    points: Mapping[PointRef, np.ndarray]
    dt: float
    energy: np.ndarray | None = None
    known_extremes: Extremes | None = field(default=None, repr=False, compare=False)
    point_block: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def extremes(self) -> Extremes:
        """Per-joint extremes of ``q``, ``qd``, ``u`` over the samples and whether all is finite."""
        if self.known_extremes is None:
            arrays = (self.q, self.qd, self.u, *self.points.values())
            # a sum is finite only if every term is (an overflowing finite sum reads as not finite: the
            # caller then takes its exact per-sample path)
            finite = all(math.isfinite(float(np.sum(array))) for array in arrays)
            extremes = Extremes(
                finite, self.q.min(axis=0), self.q.max(axis=0), self.qd.min(axis=0), self.qd.max(axis=0),
                self.u.min(axis=0), self.u.max(axis=0),
            )
            object.__setattr__(self, "known_extremes", extremes)  # a cache: the trajectory is read-only
        return self.known_extremes


class Predictor(ABC):
    """Predicts the closed loop of ``law`` on ``robot`` for ``steps`` steps of ``dt``, recording the
    positions of ``points``."""

    def __init__(self, robot: RobotModel, law: ControllerLaw, dt: float, steps: int, points=()) -> None:
        if not dt > 0:
            raise ConfigError(f"prediction dt must be > 0 [s], got {dt!r}")
        if not (isinstance(steps, int) and steps >= 1):
            raise ConfigError(f"prediction steps must be an integer >= 1, got {steps!r}")
        self.robot, self.law, self.dt, self.steps = robot, law, float(dt), steps
        self.points = tuple(dict.fromkeys(points))

    @abstractmethod
    def predict(self, q: np.ndarray, qd: np.ndarray, v: np.ndarray) -> Trajectory:
        """The trajectory from ``(q, qd)`` under the constant reference ``v``; shapes (n,)."""

    def predict_batch(self, qs: np.ndarray, qds: np.ndarray, vs: np.ndarray) -> list[Trajectory]:
        """One trajectory per row of ``qs``, ``qds`` [rad, rad/s] and ``vs`` [rad], shapes (B, n); row ``b``
        equals ``predict(qs[b], qds[b], vs[b])``. This default predicts one by one; native predictors run
        the batch in one call (and on threads)."""
        qs, qds, vs = (np.asarray(x, dtype=float) for x in (qs, qds, vs))
        if qs.ndim != 2 or not qs.shape == qds.shape == vs.shape:
            raise InputError(f"qs, qds and vs must have one shape (B, n), got {qs.shape}, {qds.shape} and {vs.shape}")
        return [self.predict(q, qd, v) for q, qd, v in zip(qs, qds, vs)]

    def predict_each(self, qs: np.ndarray, qds: np.ndarray, vs: np.ndarray) -> Iterator[tuple[int, Trajectory]]:
        """:meth:`predict_batch` as ``(row, trajectory)`` pairs, each as soon as it is ready: a threaded
        predictor yields in the order rows finish, so the caller's work on one overlaps the prediction
        of the others. Every row is yielded once. This default yields the batch's rows in order."""
        yield from enumerate(self.predict_batch(qs, qds, vs))


class ReferencePredictor(Predictor):
    """Symplectic Euler on Pinocchio, one Python iteration per step (the oracle)."""

    def predict(self, q, qd, v):
        robot, law, dt, steps = self.robot, self.law, self.dt, self.steps
        qs = np.empty((steps + 1, robot.n))
        qds = np.empty_like(qs)
        us = np.empty_like(qs)
        qs[0], qds[0] = q, qd
        for k in range(steps):
            us[k] = law.torque(robot, qs[k], qds[k], v)
            qds[k + 1] = qds[k] + dt * robot.forward_dynamics(qs[k], qds[k], us[k])
            qs[k + 1] = qs[k] + dt * qds[k + 1]
        us[steps] = law.torque(robot, qs[steps], qds[steps], v)
        points = {p: np.array([robot.position(x, p) for x in qs]) for p in self.points}
        return Trajectory(qs, qds, us, MappingProxyType(points), dt)
