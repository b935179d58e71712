"""The one capability registry: is there a fast path for this law and these constraints, and if not, why not.

Every choice between a compiled (or native) path and the readable one is made here, by the questions below;
no other module asks what exact class a law or a constraint is. A part that sends a spec to a slower path
is named in the :class:`PathChoice`'s ``reason`` and, where the caller asks, in a :class:`SlowPathWarning`.

* :func:`margin_path`: the fused margins (:class:`cerg_gym.margins.fused.FusedMargin`) reduce a constraint
  list when numba is importable, the law is a :class:`~cerg_gym.controllers.GovernedLaw` (they read only
  its sublevel slopes and torque bound, through its readable methods) and every constraint's own class
  defines :meth:`~cerg_gym.constraints.Constraint.compiled` (its compiled form). A subclass that does not
  define it again may have changed the readable methods the compiled form reproduces, so it takes the
  readable path.
* :func:`chain_law`, :func:`rollout_law`, :func:`native_plant_law`: the laws the chain kernel, the MuJoCo
  rollout predictor and the env's native plant compute themselves (their formulas are written there): the
  chain kernel :class:`~cerg_gym.controllers.JointPD` and :class:`~cerg_gym.controllers.EndEffectorPD`, the
  other two :class:`~cerg_gym.controllers.JointPD`, each exactly that class (a subclass may change its
  torque).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Sequence

from cerg_gym.compiled import AVAILABLE
from cerg_gym.constraints import Constraint
from cerg_gym.controllers import ControllerLaw, EndEffectorPD, GovernedLaw, JointPD

__all__ = ["PathChoice", "SlowPathWarning", "chain_law", "margin_path", "native_plant_law", "rollout_law",
           "warn_slow"]

# the laws each native path computes, by exact class (its own formulas are written in that path)
_CHAIN_LAWS = (JointPD, EndEffectorPD)
_ROLLOUT_LAWS = (JointPD,)
_NATIVE_PLANT_LAWS = (JointPD,)


class SlowPathWarning(UserWarning):
    """A law or constraint runs on the readable path where a compiled or native one exists for its base class
    (a subclass may change what the compiled code computes), or has no compiled form at all; the message
    names it."""


@dataclass(frozen=True)
class PathChoice:
    """Whether a fast path applies (``fast``), and when it does not, the part that stops it (``reason``, naming
    the law or constraint; ``None`` when fast). ``bool(choice)`` is ``fast``."""

    fast: bool
    reason: str | None = None

    def __bool__(self) -> bool:
        return self.fast


def _exactly(thing: object, classes: tuple[type, ...]) -> bool:
    return type(thing) in classes


def _subclass_reason(thing: object, classes: tuple[type, ...], path: str) -> str:
    for base in classes:
        if isinstance(thing, base):
            return (f"{type(thing).__name__} is a subclass of {base.__name__}, which the {path} computes as "
                    f"{base.__name__}'s own")
    names = " or ".join(base.__name__ for base in classes)
    return f"the {path} computes a {names} law exactly, not {type(thing).__name__}"


def _law_choice(law: ControllerLaw, classes: tuple[type, ...], path: str) -> PathChoice:
    if _exactly(law, classes):
        return PathChoice(True)
    return PathChoice(False, _subclass_reason(law, classes, path))


def chain_law(law: ControllerLaw) -> PathChoice:
    """Whether the compiled chain kernel (:class:`cerg_gym.prediction.chain.ChainPredictor`) computes ``law``
    (the robot's own checks are the predictor's)."""
    if not AVAILABLE:
        return PathChoice(False, "numba is not importable here")
    return _law_choice(law, _CHAIN_LAWS, "chain kernel")


def rollout_law(law: ControllerLaw) -> PathChoice:
    """Whether the MuJoCo rollout predictor (:class:`cerg_gym.prediction.rollout.RolloutPredictor`) computes
    ``law``."""
    return _law_choice(law, _ROLLOUT_LAWS, "rollout predictor")


def native_plant_law(law: ControllerLaw) -> PathChoice:
    """Whether an env's native plant (MuJoCo actuators, ``cerg_gym.envs.native``) runs ``law``."""
    return _law_choice(law, _NATIVE_PLANT_LAWS, "native plant")


def _defines_compiled(constraint: Constraint) -> bool:
    return "compiled" in type(constraint).__dict__


def margin_path(law: ControllerLaw | None, constraints: Sequence[Constraint]) -> PathChoice:
    """Whether the fused margins reduce ``constraints`` under ``law`` (module docstring; ``law=None``: their
    values along samples alone, a measurement); the reason names the first part that stops them."""
    if not AVAILABLE:
        return PathChoice(False, "numba is not importable here")
    if law is not None and not isinstance(law, GovernedLaw):
        return PathChoice(False, f"{type(law).__name__} is not a GovernedLaw: it has no sublevel bounds")
    if not constraints:
        return PathChoice(False, "there are no constraints to fuse")
    for constraint in constraints:
        if not _defines_compiled(constraint):
            kind = type(constraint).__name__
            inherited = type(constraint).compiled is not Constraint.compiled
            why = (f"{kind} is a subclass that does not define its own compiled form (its base's may compute "
                   "something else)" if inherited else f"{kind} has no compiled form (Constraint.compiled)")
            return PathChoice(False, f"constraint {getattr(constraint, 'name', kind)!r}: {why}")
    return PathChoice(True)


def warn_slow(choice: PathChoice, what: str, stacklevel: int = 3) -> None:
    """A :class:`SlowPathWarning` that ``what`` takes the readable path, and why, unless ``choice`` is fast or
    the reason is numba's absence (said once by the package's own docs, not per call)."""
    if choice.fast or choice.reason == "numba is not importable here":
        return
    warnings.warn(f"{what} takes the readable path (slower): {choice.reason}", SlowPathWarning,
                  stacklevel=stacklevel + 1)
