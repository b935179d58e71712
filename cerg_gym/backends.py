"""The seam between the governor and its accelerators: which predictor and which margin reduction it runs.

A :class:`~cerg_gym.governor.Governor` never chooses these itself; it is given :class:`Backends`, two
factories (the defaults here, :data:`DEFAULT`):

* :func:`make_predictor`: the predictor ``GovernorConfig.predictor`` asks for. ``"auto"`` takes the
  fastest that computes the law exactly: the compiled :class:`~cerg_gym.prediction.chain.ChainPredictor`
  (JointPD or EndEffectorPD on a tree of revolute joints), else the native
  :class:`~cerg_gym.prediction.rollout.RolloutPredictor` (JointPD on a robot built from a file: trees,
  prismatic joints), else the readable
  :class:`~cerg_gym.prediction.reference.ReferencePredictor`, which computes any law.
* :func:`make_margin`: the reduction of a constraint list to its margin and sublevel bound, the compiled
  :class:`~cerg_gym.margins.fused.FusedMargin` where it applies (every constraint with its compiled form,
  under any governed law), else :class:`ReadableMargin`, the same numbers constraint by constraint.

Which applies is :mod:`cerg_gym.registry`'s answer; where a part sends a spec to the readable path, a
:class:`SlowPathWarning` names it.

Both native predictors are kept: the chain kernel is the fast one (about 3x MuJoCo's step), the rollout
covers the JointPD robots the kernel refuses (a prismatic joint, a tree out of order) without a Python loop
per step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol, Sequence

import numpy as np

from cerg_gym import registry
from cerg_gym.config import GovernorConfig
from cerg_gym.constraints import Constraint, SublevelBound
from cerg_gym.controllers import ControllerLaw, GovernedLaw
from cerg_gym.errors import ConfigError, ModelError
from cerg_gym.margins.dsm import Margin, sublevel_bounds, trajectory_margin
from cerg_gym.margins.fused import FusedMargin
from cerg_gym.prediction import Predictor, ReferencePredictor, Trajectory
from cerg_gym.prediction.chain import ChainPredictor
from cerg_gym.prediction.rollout import RolloutPredictor
from cerg_gym.registry import SlowPathWarning  # noqa: F401  (re-exported: the seam's warning)
from cerg_gym.robot import PointRef, RobotModel


class MarginBackend(Protocol):
    """Reduces a fixed constraint list: ``(trajectory, v, terminal_energy, kappa, bound)`` to the margin
    ``kappa * inf(-c)`` over the trajectory and the terminal closure at ``terminal_energy`` (``None``: no
    closure) and, with ``bound``, the components' :class:`SublevelBound` at ``v``."""

    def __call__(self, trajectory: Trajectory, v: np.ndarray, terminal_energy: float | None, kappa: float,
                 bound: bool = False) -> tuple[Margin, SublevelBound | None]: ...


class ReadableMargin:
    """:class:`MarginBackend` constraint by constraint (:func:`~cerg_gym.margins.dsm.trajectory_margin`,
    :func:`~cerg_gym.margins.dsm.sublevel_bounds`): any law, any constraint."""

    def __init__(self, robot: RobotModel, law: ControllerLaw, constraints: Sequence[Constraint]) -> None:
        self.robot, self.law, self.constraints = robot, law, tuple(constraints)

    def __call__(self, trajectory, v, terminal_energy, kappa, bound=False):
        margin = trajectory_margin(self.robot, self.law, self.constraints, trajectory, v, terminal_energy, kappa)
        return margin, (sublevel_bounds(self.robot, self.law, self.constraints, v) if bound else None)


class CompiledMargin:
    """:class:`MarginBackend` by :class:`FusedMargin`, with :class:`ReadableMargin` for a prediction that is
    not finite (where a non-finite value must count as the worst violation, sample by sample)."""

    def __init__(self, robot: RobotModel, law: GovernedLaw, constraints: Sequence[Constraint]) -> None:
        self.fused = FusedMargin(robot, law, constraints)
        self.readable = ReadableMargin(robot, law, constraints)

    def __call__(self, trajectory, v, terminal_energy, kappa, bound=False):
        result = self.fused(trajectory, v, terminal_energy, kappa, bound)
        return self.readable(trajectory, v, terminal_energy, kappa, bound) if result is None else result


def make_margin(robot: RobotModel, law: ControllerLaw, constraints: Sequence[Constraint]) -> MarginBackend:
    """The margin backend of ``constraints`` under ``law``: :class:`CompiledMargin` where
    :func:`cerg_gym.registry.margin_path` allows it, else :class:`ReadableMargin`, with a
    :class:`SlowPathWarning` naming the part that is the reason."""
    choice = registry.margin_path(law, constraints)
    if choice:
        return CompiledMargin(robot, law, constraints)
    if constraints:
        registry.warn_slow(choice, "the margin of these constraints")
    return ReadableMargin(robot, law, constraints)


def make_predictor(robot: RobotModel, law: ControllerLaw, config: GovernorConfig, points: Sequence[PointRef],
                   nthread: int | None = 1) -> Predictor:
    """The predictor ``config.predictor`` asks for, at ``config.prediction_dt`` over ``config.horizon``,
    recording ``points``. ``"chain"`` and ``"rollout"`` insist on that native predictor (the laws each computes:
    :func:`cerg_gym.registry.chain_law`, :func:`~cerg_gym.registry.rollout_law`), ``"reference"`` takes the
    readable one, ``"auto"`` the fastest that applies (module docstring), with a :class:`SlowPathWarning`
    when the law is the reason it takes the readable one. ``nthread`` is the native predictors' thread count
    for ``predict_batch``."""
    dt, steps = config.prediction_dt, config.prediction_steps
    chained, rolled = registry.chain_law(law), registry.rollout_law(law)
    if config.predictor == "chain" and not chained:
        raise ConfigError(f"the chain predictor cannot take {law!r}: {chained.reason}")
    if config.predictor == "rollout" and not rolled:
        raise ConfigError(f"the rollout predictor cannot take {law!r}: {rolled.reason}")
    if config.predictor == "rollout" and robot.source is None:
        raise ConfigError("the rollout predictor compiles the robot's file, and this robot has none (robot.source)")
    if config.predictor == "chain":
        return ChainPredictor(robot, law, dt, steps, points, nthread=nthread)
    if config.predictor == "auto" and chained:
        try:
            return ChainPredictor(robot, law, dt, steps, points, nthread=nthread)
        except ModelError:  # not a revolute chain: the next predictor down
            pass
    if config.predictor == "rollout" or (config.predictor == "auto" and rolled and robot.source is not None):
        return RolloutPredictor(robot, law, dt, steps, points, nthread=nthread)
    if config.predictor == "auto":
        registry.warn_slow(chained, "the prediction")
    return ReferencePredictor(robot, law, dt, steps, points)


@dataclass(frozen=True)
class Backends:
    """The factories a governor builds its accelerators with.

    Attributes:
        predictor: ``(robot, law, config, points) -> Predictor`` (default :func:`make_predictor`).
        margin: ``(robot, law, constraints) -> MarginBackend`` (default :func:`make_margin`;
            :class:`ReadableMargin` forces the readable path).
    """

    predictor: Callable[..., Predictor] = make_predictor
    margin: Callable[[RobotModel, ControllerLaw, Sequence[Constraint]], MarginBackend] = make_margin


DEFAULT = Backends()
