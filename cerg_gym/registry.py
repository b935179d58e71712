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
* :func:`chain_law`, :func:`rollout_law`, :func:`native_plant_law`: a law runs on the compiled chain kernel
  when its own class defines :meth:`~cerg_gym.controllers.GovernedLaw.chain_form` (its terms in the
  kernel's law family), on the MuJoCo rollout predictor and an env's native plant when its own class
  defines :meth:`~cerg_gym.controllers.GovernedLaw.native_form` (its form as MuJoCo actuators). A subclass
  that does not define the form again may have changed the torque, so it takes the readable path.

A form "defined by the class itself" is the one rule for laws and constraints alike: the registry never
asks which class a law or constraint is, only whether its class declares the compiled form it would run as.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Sequence

from cerg_gym.compiled import AVAILABLE
from cerg_gym.constraints import Constraint
from cerg_gym.controllers import ControllerLaw, GovernedLaw

__all__ = ["PathChoice", "SlowPathWarning", "chain_law", "margin_path", "native_plant_law", "rollout_law",
           "warn_slow"]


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


def _declares(thing: object, form: str, base: type) -> bool:
    """Whether ``thing``'s own class defines ``form`` (not inherits it), overriding ``base``'s default."""
    return form in type(thing).__dict__ and getattr(type(thing), form) is not getattr(base, form)


def _form_reason(thing: object, form: str, base: type, what: str) -> str:
    kind = type(thing).__name__
    if getattr(type(thing), form, None) is not getattr(base, form, None):
        return (f"{kind} is a subclass that does not define its own {what} (``{form}``; its base's may compute "
                f"something else)")
    return f"{kind} has no {what} (``{form}``)"


def _law_choice(law: ControllerLaw, form: str, path: str) -> PathChoice:
    if not isinstance(law, GovernedLaw):
        return PathChoice(False, f"{type(law).__name__} is not a GovernedLaw: the {path} does not take it")
    if _declares(law, form, GovernedLaw):
        return PathChoice(True)
    return PathChoice(False, _form_reason(law, form, GovernedLaw, f"form in the {path}"))


def chain_law(law: ControllerLaw) -> PathChoice:
    """Whether the compiled chain kernel (:class:`cerg_gym.prediction.chain.ChainPredictor`) computes ``law``:
    its own class defines ``chain_form`` (the robot's own checks are the predictor's)."""
    if not AVAILABLE:
        return PathChoice(False, "numba is not importable here")
    return _law_choice(law, "chain_form", "chain kernel")


def rollout_law(law: ControllerLaw) -> PathChoice:
    """Whether the MuJoCo rollout predictor (:class:`cerg_gym.prediction.rollout.RolloutPredictor`) computes
    ``law``: its own class defines ``native_form``."""
    return _law_choice(law, "native_form", "rollout predictor")


def native_plant_law(law: ControllerLaw) -> PathChoice:
    """Whether an env's native plant (MuJoCo actuators, ``cerg_gym.envs.native``) runs ``law``: its own class
    defines ``native_form``."""
    return _law_choice(law, "native_form", "native plant")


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
        if not _declares(constraint, "compiled", Constraint):
            name = getattr(constraint, "name", type(constraint).__name__)
            return PathChoice(False, f"constraint {name!r}: "
                                     f"{_form_reason(constraint, 'compiled', Constraint, 'compiled form')}")
    return PathChoice(True)


def warn_slow(choice: PathChoice, what: str, stacklevel: int = 3) -> None:
    """A :class:`SlowPathWarning` that ``what`` takes the readable path, and why, unless ``choice`` is fast or
    the reason is numba's absence (said once by the package's own docs, not per call)."""
    if choice.fast or choice.reason == "numba is not importable here":
        return
    warnings.warn(f"{what} takes the readable path (slower): {choice.reason}", SlowPathWarning,
                  stacklevel=stacklevel + 1)
