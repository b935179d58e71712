"""``ReferencePredictor``: the readable oracle, symplectic Euler on Pinocchio, one Python step at a time."""

from __future__ import annotations

from types import MappingProxyType

import numpy as np

from cerg_gym.prediction.base import Predictor, Trajectory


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
