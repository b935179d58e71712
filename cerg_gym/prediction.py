"""Closed-loop trajectory prediction from ``(x, v)`` with constant ``v`` (paper eq. 11).

The predictor integrates the prestabilised arm ``M qdd + C qd + g = u(q, qd, v)`` with symplectic
(semi-implicit) Euler, ``qd+ = qd + dt qdd(q, qd)``, ``q+ = q + dt qd+`` — the scheme MuJoCo's ``Euler``
integrator uses, so with the plant's step the prediction reproduces the simulated free motion.

``ReferencePredictor`` is the readable oracle on Pinocchio: a Python loop with one ``aba`` per step.
Faster predictors implement the same ``Predictor`` interface and are tested against it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping

import numpy as np

from cerg_gym.controllers import ControllerLaw
from cerg_gym.errors import ConfigError
from cerg_gym.robot import PointRef, RobotModel


@dataclass(frozen=True)
class Trajectory:
    """A predicted trajectory: ``N + 1`` samples, the first one the initial state.

    Attributes:
        q: joint positions [rad], shape (N + 1, n).
        qd: joint speeds [rad/s], shape (N + 1, n).
        u: commanded torques [N m] of the law at each sample, shape (N + 1, n).
        points: world positions [m] of the requested points, each shape (N + 1, 3).
        dt: time between samples [s].
    """

    q: np.ndarray
    qd: np.ndarray
    u: np.ndarray
    points: Mapping[PointRef, np.ndarray]
    dt: float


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
