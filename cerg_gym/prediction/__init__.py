"""Closed-loop trajectory prediction from ``(x, v)`` with constant ``v`` (paper eq. 11).

The predictor integrates the prestabilised arm ``M qdd + C qd + g = u(q, qd, v)`` with symplectic
(semi-implicit) Euler, ``qd+ = qd + dt qdd(q, qd)``, ``q+ = q + dt qd+`` — the scheme MuJoCo's ``Euler``
integrator uses, so with the plant's step the prediction reproduces the simulated free motion.

``ReferencePredictor`` is the readable oracle on Pinocchio: a Python loop with one ``aba`` per step.
Faster predictors implement the same ``Predictor`` interface and are tested against it.
"""

from cerg_gym.prediction.base import BlockPoints, Extremes, PredictionStream, Predictor, Trajectory
from cerg_gym.prediction.reference import ReferencePredictor

__all__ = ["BlockPoints", "Extremes", "PredictionStream", "Predictor", "ReferencePredictor", "Trajectory"]
