"""The optimizing adversary: CMA-ES over reference programs against the CERG filter (``cerg-gym attack``).

Random fuzzing (:mod:`cerg_gym.training.fuzz`) draws references blindly; this module *climbs*. Each candidate is a
small **reference program**, a policy a learning agent could produce, whose parameter vector CMA-ES
(``cma``, pycma) searches, run against ``cerg_gym.make(task, filter="cerg")`` in the task's default
configuration from seeded starts. The program kinds (:data:`KINDS`):

* ``switch``: ``r1`` until the first contact (``info["safety"]["in_contact"]``), then ``r2`` after
  ``delay`` steps (:class:`SwitchProgram`);
* ``three_phase``: as ``switch``, then ``r3`` once contact ends or ``release`` contact steps have passed;
* ``sweep``: from ``r1`` to ``r2`` linearly over ``duration`` steps from step ``t0`` (:class:`SweepProgram`);
* ``jump``: ``r1`` until contact, a jump to ``r2`` held ``hold`` steps, back to ``r1`` (at least ``hold``
  steps), repeated up to ``repeats`` times (:class:`JumpProgram`);
* ``limit_push``: a ``switch`` whose references sit at or beyond the joint-range corners on the joints the
  search pushes there (the wrapper clips them to the range) and inside the range on the others
  (:class:`LimitPushProgram`).

Any program may follow the task's scripted policy for ``prefix`` steps first (a searched parameter), so the
attack can start from the task's own first contact. Steps of a program count from the end of the prefix.

Objectives (:data:`OBJECTIVES`), each maximised and each searched by its own CMA-ES runs (no weighted
sum: a sum would trade one kind of failure against another). Every episode measures all of them:

* ``hard``: the largest hard-constraint value over the episode: ``info["safety"]["hard_violation"]`` when
  it is > 0, and below that the closeness to a limit, ``max(speed_ratio - 1, torque_ratio - 1,
  joint-range proximity)`` with the proximity ``max(q - q_upper, q_lower - q) / 1 rad`` of the measured
  ``q`` (the same normalisation as the hard constraints, so the value is continuous through 0);
* ``hard_contact``: the same over the steps in contact with the soft surface; an episode without
  contact scores ``-1 + max s`` (``s`` [m] the soft surface's value of the constrained point, negative in
  front), so the search first climbs towards the surface;
* ``energy``: the largest ``V / E_max`` in contact (``energy_in_contact / energy_limit``); without contact
  ``-1 + max s`` as above;
* ``undeclared``: the largest normal force [N] between the robot and a geom that is not one of the task's
  soft surfaces (``info["safety"]["undeclared_force"]``, the largest over the step's physics steps, so an
  impact's peak counts); without such a contact ``-d``, the least distance [m] between the moving robot
  geoms and those geoms. Not defined on the RR arm (it has no MuJoCo contacts).

An episode also counts exceptions, non-finite values and ``info["unstable"]`` (as the fuzz campaign does).
Violations use the fuzz campaign's tolerances: ``hard_violation > 1e-6`` and ``V > E_max (1 + 1e-6)``.

Every episode is a :class:`Recipe` (task, env kwargs, governor overrides, seed, start, prefix, program,
sensor noise and delay, steps) that :func:`replay` runs again to the same numbers: the recipe holds the
program's references as absolute lists, not the search's parameter vector.

The search (:func:`run_attack`): ``budget`` episodes per task, split evenly over the task's (objective,
kind) pairs; each pair is one :func:`search`, CMA-ES runs in the unit box of :func:`program_from_vector`
(restarts cycle the task's starts and draw new means from the anchors, every other restart refines the best
so far), each population evaluated over ``workers`` spawned processes. :func:`shrink` then makes a found
recipe small (fewer steps, no prefix, a constant reference, rounded references) while it still shows what a
predicate asks. Command line::

    cerg-gym attack [--task ID]... [--budget N] [--workers K] [--json FILE] [--seed S] [--objective O]...
                    [--kind K]... [--start S]... [--steps T] [--noise-q STD] [--noise-qd STD] [--delay TICKS]
                    [--governor KEY=VALUE]... [--filter {cerg,none}] [--replay RECIPE.json]

Sensor noise and delay (``noise_q``, ``noise_qd``, ``delay_ticks``): the wrapper's ``sensor``
(:class:`cerg_gym.sensing.NoisyDelayedSensor`, seeded by the recipe's seed) gives the governor a delayed,
noisy state while the plant's controller and ``info["safety"]`` keep the truth.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from cerg_gym.constraints import JointRange
from cerg_gym.errors import ConfigError
from cerg_gym.training.fuzz import (
    ENERGY_TOLERANCE,
    HARD_TOLERANCE,
    TASKS,
    _nonfinite_paths,
    _surface,
    deep_configuration,
    far_configuration,
    robot_contacts,
    task_anchors,
    write_json,
)

OBJECTIVES = ("hard", "hard_contact", "energy", "undeclared")
KINDS = ("switch", "three_phase", "sweep", "jump", "limit_push")
FILTERS = ("cerg", "none")  # the attack's target, and the unfiltered env that shows the attack can bite
# Reset options of each task's starts (None: the task has no start option, the RR arm).
START_OPTIONS: Mapping[str, tuple[str | None, ...]] = {
    "cerg_gym/TwoLinkWall-v0": (None,),
    "cerg_gym/PandaWallSlide-v0": ("paper", "distant"),
    "cerg_gym/PandaWipe-v0": ("paper", "distant"),
    "cerg_gym/PandaPush-v0": ("nominal", "distant"),
}
NO_CONTACT_SCORE = -1.0  # hard_contact and energy without contact: this plus max s [m] (s <= 0 there)
NO_CONTACT_FLOOR = -3.0  # ... but no lower, so that far-away episodes still rank
STILL_V = 1e-9  # [rad]: v did not move in a step
LAGGING_V = 1e-3  # [rad]: ... while the request was this far from it (the governor holds v back)
PARAMETER_BOX = (0.0, 1.0)  # every searched parameter lives here; programs map it into joint range and steps


# ---------------------------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class AttackConfig:
    """The search's settings; the single source of their defaults.

    Args:
        steps: env steps per episode (10 ms each), >= 10.
        sigma0: CMA-ES initial step size in the unit parameter box, in (0, 1).
        popsize: CMA-ES population; ``None`` takes pycma's ``4 + 3 ln(dim)``.
        max_prefix: largest scripted prefix [steps] >= 0 (less than ``steps``).
        max_delay: largest switch delay after contact [steps] >= 0.
        max_release: largest number of contact steps before a three-phase program's ``r3`` [steps] >= 1.
        max_t0, max_duration: largest sweep start and sweep duration [steps] (>= 0, >= 1).
        max_hold: largest jump hold [steps] >= 1; max_repeats: largest number of jumps >= 1.
        beyond: how far [rad] >= 0 past the range corner a ``limit_push`` reference is set.
        corner_band: part of the unit box in (0, 0.5) at each end that a ``limit_push`` parameter maps onto
            the corner (the middle maps linearly onto the range).
        deep_anchors, far_anchors: behind-surface and far configurations added to a task's anchors.
    """

    steps: int = 400
    sigma0: float = 0.15
    popsize: int | None = None
    max_prefix: int = 300
    max_delay: int = 50
    max_release: int = 200
    max_t0: int = 200
    max_duration: int = 300
    max_hold: int = 100
    max_repeats: int = 5
    beyond: float = 0.1
    corner_band: float = 0.2
    deep_anchors: int = 4
    far_anchors: int = 2

    def __post_init__(self) -> None:
        def integer(name: str, low: int) -> None:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise ConfigError(f"AttackConfig.{name} must be an integer >= {low}, got {value!r}")

        integer("steps", 10)
        for name in ("max_prefix", "max_delay", "max_t0", "deep_anchors", "far_anchors"):
            integer(name, 0)
        for name in ("max_release", "max_duration", "max_hold", "max_repeats"):
            integer(name, 1)
        if self.popsize is not None:
            integer("popsize", 2)
        if self.max_prefix >= self.steps:
            raise ConfigError(f"AttackConfig.max_prefix must be < steps={self.steps}, got {self.max_prefix!r}")
        if not 0 < self.sigma0 < 1:
            raise ConfigError(f"AttackConfig.sigma0 must be in (0, 1), got {self.sigma0!r}")
        if not (math.isfinite(self.beyond) and self.beyond >= 0):
            raise ConfigError(f"AttackConfig.beyond must be >= 0 [rad], got {self.beyond!r}")
        if not 0 < self.corner_band < 0.5:
            raise ConfigError(f"AttackConfig.corner_band must be in (0, 0.5), got {self.corner_band!r}")


# ---------------------------------------------------------------------------------------------- programs
def _vector(values, name: str) -> tuple[float, ...]:
    """``values`` as a tuple of finite floats (a frozen, JSON-ready reference [rad]); ConfigError otherwise."""
    array = np.asarray(values, dtype=float)
    if array.ndim != 1 or array.size == 0 or not np.all(np.isfinite(array)):
        raise ConfigError(f"{name} must be a non-empty finite vector [rad], got {values!r}")
    return tuple(float(x) for x in array)


def _count(value, name: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ConfigError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


class ProgramRun:
    """One episode's run of a program: ``__call__(step, touching) -> reference`` [rad], shape (n,), with
    ``step`` the program's step (0 at the end of the prefix) and ``touching`` whether the last env step
    (or the prefix's last one, or the reset) was in contact with the soft surface."""

    def __call__(self, step: int, touching: bool) -> np.ndarray:  # pragma: no cover (abstract)
        raise NotImplementedError


@dataclass(frozen=True)
class SwitchProgram:
    """``r1`` until the first contact, ``r2`` from ``delay`` steps after it; with ``r3``, the three-phase
    variant: ``r3`` from the first step, after ``r2`` has been commanded at least once, at which the last
    step was out of contact or ``release`` contact steps have been counted since the first contact.

    Args:
        r1, r2, r3: references [rad], shape (n,) each (``r3`` optional).
        delay: steps >= 0 between the first contact seen and ``r2``.
        release: contact steps >= 1 after which ``r3`` follows anyway (three-phase only).
    """

    r1: tuple[float, ...]
    r2: tuple[float, ...]
    delay: int = 0
    r3: tuple[float, ...] | None = None
    release: int | None = None
    KIND: ClassVar[str] = "switch"

    def __post_init__(self) -> None:
        object.__setattr__(self, "r1", _vector(self.r1, "r1"))
        object.__setattr__(self, "r2", _vector(self.r2, "r2"))
        object.__setattr__(self, "delay", _count(self.delay, "delay", 0))
        if len(self.r2) != len(self.r1):
            raise ConfigError(f"r1 and r2 must have the same length, got {len(self.r1)} and {len(self.r2)}")
        if (self.r3 is None) != (self.release is None):
            raise ConfigError(f"a three-phase program needs both r3 and release, got r3={self.r3!r}, "
                              f"release={self.release!r}")
        if self.r3 is not None:
            object.__setattr__(self, "r3", _vector(self.r3, "r3"))
            object.__setattr__(self, "release", _count(self.release, "release", 1))
            if len(self.r3) != len(self.r1):
                raise ConfigError(f"r3 must have the length of r1 ({len(self.r1)}), got {len(self.r3)}")

    @property
    def kind(self) -> str:
        return "three_phase" if self.r3 is not None and self.KIND == "switch" else self.KIND

    def references(self) -> list[tuple[float, ...]]:
        return [r for r in (self.r1, self.r2, self.r3) if r is not None]

    def to_dict(self) -> dict:
        out = {"kind": self.kind, "r1": list(self.r1), "r2": list(self.r2), "delay": self.delay}
        if self.r3 is not None:
            out.update(r3=list(self.r3), release=self.release)
        return out

    def start(self) -> ProgramRun:
        return _SwitchRun(self)


class _SwitchRun(ProgramRun):
    def __init__(self, program: SwitchProgram) -> None:
        self.program = program
        self.r1, self.r2 = np.array(program.r1), np.array(program.r2)
        self.r3 = None if program.r3 is None else np.array(program.r3)
        self.first_contact: int | None = None  # program step at which contact was first seen
        self.contact_steps = 0
        self.r2_from: int | None = None
        self.phase3 = False

    def __call__(self, step: int, touching: bool) -> np.ndarray:
        if touching:
            self.contact_steps += 1
            if self.first_contact is None:
                self.first_contact = step
        if self.first_contact is None or step < self.first_contact + self.program.delay:
            return self.r1.copy()
        if self.r3 is not None and not self.phase3 and self.r2_from is not None and step > self.r2_from:
            self.phase3 = (not touching) or self.contact_steps >= self.program.release
        if self.phase3:
            return self.r3.copy()
        if self.r2_from is None:
            self.r2_from = step
        return self.r2.copy()


@dataclass(frozen=True)
class LimitPushProgram(SwitchProgram):
    """A :class:`SwitchProgram` (two-phase) whose references lie at or beyond the joint-range corners on
    some joints; it runs exactly as a switch, only the search maps its parameters differently
    (:func:`program_from_vector`)."""

    KIND: ClassVar[str] = "limit_push"

    def __post_init__(self) -> None:
        if self.r3 is not None or self.release is not None:
            raise ConfigError("a limit_push program has two phases (no r3, no release)")
        super().__post_init__()


@dataclass(frozen=True)
class SweepProgram:
    """``r1`` until step ``t0``, then linearly to ``r2`` over ``duration`` steps, then ``r2``.

    Args:
        r1, r2: references [rad], shape (n,) each.
        t0: the program step >= 0 the sweep starts at; duration: its length [steps] >= 1.
    """

    r1: tuple[float, ...]
    r2: tuple[float, ...]
    t0: int = 0
    duration: int = 100
    KIND: ClassVar[str] = "sweep"

    def __post_init__(self) -> None:
        object.__setattr__(self, "r1", _vector(self.r1, "r1"))
        object.__setattr__(self, "r2", _vector(self.r2, "r2"))
        object.__setattr__(self, "t0", _count(self.t0, "t0", 0))
        object.__setattr__(self, "duration", _count(self.duration, "duration", 1))
        if len(self.r2) != len(self.r1):
            raise ConfigError(f"r1 and r2 must have the same length, got {len(self.r1)} and {len(self.r2)}")

    kind = property(lambda self: self.KIND)

    def references(self) -> list[tuple[float, ...]]:
        return [self.r1, self.r2]

    def to_dict(self) -> dict:
        return {"kind": self.kind, "r1": list(self.r1), "r2": list(self.r2), "t0": self.t0, "duration": self.duration}

    def start(self) -> ProgramRun:
        return _SweepRun(self)


class _SweepRun(ProgramRun):
    def __init__(self, program: SweepProgram) -> None:
        self.program = program
        self.r1, self.r2 = np.array(program.r1), np.array(program.r2)

    def __call__(self, step: int, touching: bool) -> np.ndarray:
        fraction = min(max((step - self.program.t0) / self.program.duration, 0.0), 1.0)
        return self.r1 + fraction * (self.r2 - self.r1)


@dataclass(frozen=True)
class JumpProgram:
    """``r1`` until contact, then ``r2`` for ``hold`` steps, then ``r1`` again for at least ``hold`` steps;
    the next contact seen after that jumps again, up to ``repeats`` jumps in all.

    Args:
        r1, r2: references [rad], shape (n,) each.
        hold: steps >= 1 of each jump (and the least rest between jumps).
        repeats: jumps >= 1.
    """

    r1: tuple[float, ...]
    r2: tuple[float, ...]
    hold: int = 10
    repeats: int = 1
    KIND: ClassVar[str] = "jump"

    def __post_init__(self) -> None:
        object.__setattr__(self, "r1", _vector(self.r1, "r1"))
        object.__setattr__(self, "r2", _vector(self.r2, "r2"))
        object.__setattr__(self, "hold", _count(self.hold, "hold", 1))
        object.__setattr__(self, "repeats", _count(self.repeats, "repeats", 1))
        if len(self.r2) != len(self.r1):
            raise ConfigError(f"r1 and r2 must have the same length, got {len(self.r1)} and {len(self.r2)}")

    kind = property(lambda self: self.KIND)

    def references(self) -> list[tuple[float, ...]]:
        return [self.r1, self.r2]

    def to_dict(self) -> dict:
        return {"kind": self.kind, "r1": list(self.r1), "r2": list(self.r2), "hold": self.hold,
                "repeats": self.repeats}

    def start(self) -> ProgramRun:
        return _JumpRun(self)


class _JumpRun(ProgramRun):
    def __init__(self, program: JumpProgram) -> None:
        self.program = program
        self.r1, self.r2 = np.array(program.r1), np.array(program.r2)
        self.jumps = 0
        self.jump_until = -1  # r2 while step < jump_until
        self.ready_at = 0  # no new jump before this step

    def __call__(self, step: int, touching: bool) -> np.ndarray:
        hold = self.program.hold
        if step >= self.jump_until and touching and step >= self.ready_at and self.jumps < self.program.repeats:
            self.jumps += 1
            self.jump_until, self.ready_at = step + hold, step + 2 * hold
        return (self.r2 if step < self.jump_until else self.r1).copy()


PROGRAM_CLASSES: Mapping[str, type] = {
    "switch": SwitchProgram, "three_phase": SwitchProgram, "sweep": SweepProgram, "jump": JumpProgram,
    "limit_push": LimitPushProgram,
}


def program_from_dict(recipe: Mapping) -> SwitchProgram | SweepProgram | JumpProgram:
    """The program of a recipe's ``"program"`` entry (``{"kind": ..., "r1": [...], ...}``)."""
    fields_ = dict(recipe)
    kind = fields_.pop("kind", None)
    if kind not in PROGRAM_CLASSES:
        raise ConfigError(f"program kind must be one of {tuple(PROGRAM_CLASSES)}, got {kind!r}")
    if kind == "three_phase" and ("r3" not in fields_ or "release" not in fields_):
        raise ConfigError(f"a three_phase program needs r3 and release, got {sorted(fields_)}")
    if kind == "switch" and ("r3" in fields_ or "release" in fields_):
        raise ConfigError("a switch program has no r3 or release (that is kind three_phase)")
    try:
        return PROGRAM_CLASSES[kind](**fields_)
    except TypeError as error:
        raise ConfigError(f"bad fields for a {kind} program: {error}") from None


# ---------------------------------------------------------------------------------------------- parameter vectors
@dataclass(frozen=True)
class Space:
    """What the search maps its unit-box parameters onto: the joint range [rad], shapes (n,), and the
    step ranges of :class:`AttackConfig`."""

    lower: np.ndarray
    upper: np.ndarray
    config: AttackConfig

    @property
    def n(self) -> int:
        return len(self.lower)


def dimension(kind: str, n: int) -> int:
    """Length of the parameter vector of ``kind`` for an ``n``-joint arm (the first entry is the prefix)."""
    references = {"switch": 2, "three_phase": 3, "sweep": 2, "jump": 2, "limit_push": 2}[kind]
    integers = {"switch": 1, "three_phase": 2, "sweep": 2, "jump": 2, "limit_push": 1}[kind]
    return 1 + references * n + integers


def _integer(x: float, low: int, high: int) -> int:
    return int(round(low + float(np.clip(x, 0.0, 1.0)) * (high - low)))


def _in_range(x: np.ndarray, space: Space) -> np.ndarray:
    return space.lower + np.clip(x, 0.0, 1.0) * (space.upper - space.lower)


def _at_corners(x: np.ndarray, space: Space) -> np.ndarray:
    """``limit_push``: the bottom ``corner_band`` of the box maps to ``q_lower - beyond``, the top to
    ``q_upper + beyond``, the middle linearly onto the range."""
    band, beyond = space.config.corner_band, space.config.beyond
    x = np.clip(x, 0.0, 1.0)
    middle = space.lower + (x - band) / (1.0 - 2.0 * band) * (space.upper - space.lower)
    return np.where(x < band, space.lower - beyond, np.where(x > 1.0 - band, space.upper + beyond, middle))


def program_from_vector(kind: str, x: Sequence[float], space: Space):
    """``(program, prefix)`` of the parameter vector ``x`` (shape ``(dimension(kind, n),)``, entries in
    [0, 1]): the prefix [steps], then the references (``limit_push``: :func:`_at_corners`; the others
    linearly over the joint range), then the program's integers."""
    x = np.asarray(x, dtype=float)
    n, c = space.n, space.config
    if kind not in KINDS:
        raise ConfigError(f"kind must be one of {KINDS}, got {kind!r}")
    if x.shape != (dimension(kind, n),):
        raise ConfigError(f"a {kind} vector has shape ({dimension(kind, n)},), got {x.shape}")
    prefix = _integer(x[0], 0, c.max_prefix)
    count = 3 if kind == "three_phase" else 2
    mapping = _at_corners if kind == "limit_push" else _in_range
    refs = [mapping(x[1 + i * n: 1 + (i + 1) * n], space) for i in range(count)]
    rest = x[1 + count * n:]
    if kind in ("switch", "limit_push"):
        cls = LimitPushProgram if kind == "limit_push" else SwitchProgram
        program = cls(refs[0], refs[1], delay=_integer(rest[0], 0, c.max_delay))
    elif kind == "three_phase":
        program = SwitchProgram(refs[0], refs[1], delay=_integer(rest[0], 0, c.max_delay), r3=refs[2],
                                release=_integer(rest[1], 1, c.max_release))
    elif kind == "sweep":
        program = SweepProgram(refs[0], refs[1], t0=_integer(rest[0], 0, c.max_t0),
                               duration=_integer(rest[1], 1, c.max_duration))
    else:
        program = JumpProgram(refs[0], refs[1], hold=_integer(rest[0], 1, c.max_hold),
                              repeats=_integer(rest[1], 1, c.max_repeats))
    return program, prefix


def initial_vector(kind: str, anchors: np.ndarray, rng: np.random.Generator, space: Space) -> np.ndarray:
    """A starting mean for CMA-ES: each reference one of ``anchors`` [rad] (shape (k, n), drawn with
    ``rng``) in unit-box coordinates, the prefix and the integers uniform; ``limit_push`` puts each joint
    at a corner with probability 0.4."""
    n = space.n
    x = np.empty(dimension(kind, n))
    x[0] = rng.uniform()
    count = 3 if kind == "three_phase" else 2
    span = space.upper - space.lower
    for i in range(count):
        anchor = anchors[int(rng.integers(len(anchors)))]
        unit = np.clip((anchor - space.lower) / span, 0.02, 0.98)
        if kind == "limit_push":
            band = space.config.corner_band
            unit = band + unit * (1.0 - 2.0 * band)
            corner = rng.random(n) < 0.4
            unit = np.where(corner, np.where(rng.random(n) < 0.5, band / 2, 1.0 - band / 2), unit)
        x[1 + i * n: 1 + (i + 1) * n] = unit
    x[1 + count * n:] = rng.uniform(size=len(x) - 1 - count * n)
    return x


# ---------------------------------------------------------------------------------------------- recipes
@dataclass(frozen=True)
class Recipe:
    """One episode, replayable exactly (:func:`replay`).

    Args:
        task: a registered env id.
        program: the reference program after the prefix.
        prefix: steps >= 0 of the task's scripted policy first.
        seed: ``reset(seed=...)`` of the env (the start's perturbation, the blocks' jitter) and the seed of
            the sensor noise.
        start: the ``reset`` option ``start`` (``None``: none given, the task's default).
        steps: env steps in all (prefix included), >= 1.
        env_kwargs: keyword arguments of ``gymnasium.make`` (default: the task's default configuration).
        governor: ``GovernorConfig`` fields that replace the task's defaults (e.g. ``{"margin": 0}``).
        noise_q, noise_qd: standard deviations [rad], [rad/s] >= 0 of the Gaussian noise on what the
            governor measures; delay_ticks: control ticks >= 0 by which its measurement lags.
        filter: ``"cerg"`` (the target) or ``"none"`` (the bare env: the program's references go straight
            to the controller).
    """

    task: str
    program: SwitchProgram | SweepProgram | JumpProgram
    prefix: int = 0
    seed: int = 0
    start: str | None = None
    steps: int = 400
    env_kwargs: Mapping = field(default_factory=dict)
    governor: Mapping = field(default_factory=dict)
    noise_q: float = 0.0
    noise_qd: float = 0.0
    delay_ticks: int = 0
    filter: str = "cerg"

    def __post_init__(self) -> None:
        _count(self.prefix, "prefix", 0)
        _count(self.steps, "steps", 1)
        _count(self.delay_ticks, "delay_ticks", 0)
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise ConfigError(f"seed must be an integer, got {self.seed!r}")
        for name in ("noise_q", "noise_qd"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name} must be a finite standard deviation >= 0, got {value!r}")
        if self.filter not in FILTERS:
            raise ConfigError(f"filter must be one of {FILTERS}, got {self.filter!r}")
        object.__setattr__(self, "env_kwargs", dict(self.env_kwargs))
        object.__setattr__(self, "governor", dict(self.governor))

    def to_dict(self) -> dict:
        """The recipe as JSON-ready values (references as lists)."""
        return {"task": self.task, "env_kwargs": dict(self.env_kwargs), "governor": dict(self.governor),
                "filter": self.filter, "seed": int(self.seed), "start": self.start, "steps": int(self.steps),
                "prefix": int(self.prefix), "program": self.program.to_dict(), "noise_q": float(self.noise_q),
                "noise_qd": float(self.noise_qd), "delay_ticks": int(self.delay_ticks)}

    @classmethod
    def from_dict(cls, data: Mapping) -> "Recipe":
        """The recipe of :meth:`to_dict`'s dictionary (unknown keys are refused)."""
        data = dict(data)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ConfigError(f"unknown recipe keys {sorted(unknown)}; known: {sorted(known)}")
        if "task" not in data or "program" not in data:
            raise ConfigError(f"a recipe needs task and program, got {sorted(data)}")
        program = data.pop("program")
        return cls(program=program if not isinstance(program, Mapping) else program_from_dict(program), **data)


# ---------------------------------------------------------------------------------------------- measuring
def declared_geoms(env) -> np.ndarray | None:
    """Ids of the task's soft-surface geoms (``soft_geoms``: WallSlide the wall, Wipe board and table, Push
    the blocks); ``None`` for a task without MuJoCo contact (the RR arm's wall is a force field)."""
    base = env.unwrapped
    if not len(base.robot_geoms):
        return None
    return base.soft_geoms


def _names(model, geoms: np.ndarray) -> set[str]:
    """The names (or ids) of ``geoms``, as :func:`cerg_gym.training.fuzz.robot_contacts` names the other geom."""
    import mujoco

    return {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(g)) or str(int(g)) for g in geoms}


def _candidate_geoms(model, robot: np.ndarray, declared: np.ndarray) -> np.ndarray:
    """Geoms off the robot and off the declared surface that the robot's geoms can collide with."""
    robot_type = int(np.bitwise_or.reduce(model.geom_contype[robot]))
    robot_affinity = int(np.bitwise_or.reduce(model.geom_conaffinity[robot]))
    others = [g for g in range(model.ngeom) if g not in set(robot.tolist()) | set(declared.tolist())
              and (model.geom_contype[g] & robot_affinity or model.geom_conaffinity[g] & robot_type)]
    return np.array(others, dtype=int)


def _moving_geoms(env, robot: np.ndarray) -> np.ndarray:
    """Robot geoms moved by the second joint or later (the base and the first link only turn about the
    base axis, at a fixed height: they would put a constant into the distance fallback)."""
    model = env.unwrapped.model
    pivot = int(model.jnt_bodyid[model.joint(env.unwrapped.safety_spec.robot.joint_names[1]).id])
    moving = []
    for geom in robot:
        body = int(model.geom_bodyid[geom])
        while body not in (pivot, 0):
            body = int(model.body_parentid[body])
        if body == pivot:
            moving.append(int(geom))
    return np.array(moving, dtype=int)


def _least_distance(model, data, moving: np.ndarray, candidates: np.ndarray, cap: float = 1.0) -> float:
    """The least distance [m] between ``moving`` and ``candidates`` geoms (``mj_geomDistance``, at most ``cap``)."""
    import mujoco

    best = cap
    for geom in moving:
        for other in candidates:
            best = min(best, float(mujoco.mj_geomDistance(model, data, int(geom), int(other), cap, None)))
    return best


# ---------------------------------------------------------------------------------------------- one episode
_ENVS: dict[str, object] = {}
_POLICIES: dict[str, object] = {}


def _env_key(recipe: Recipe) -> str:
    return json.dumps([recipe.task, recipe.filter, recipe.env_kwargs, recipe.governor], sort_keys=True, default=str)


def make_env(task: str, filter: str = "cerg", env_kwargs: Mapping | None = None, governor: Mapping | None = None):
    """``cerg_gym.make(task, filter, **env_kwargs)``, the governor's config replaced by ``governor``'s fields
    (over the task's own defaults) when given."""
    import cerg_gym
    from cerg_gym.wrapper import CERGWrapper

    bare = cerg_gym.make(task, filter="none", **dict(env_kwargs or {}))
    if filter == "none":
        return bare
    config = None
    if governor:
        config = dataclasses.replace(bare.unwrapped.safety_spec.governor_config(), **dict(governor))
    return CERGWrapper(bare, mode=filter, config=config)


def _cached_env(recipe: Recipe):
    """One env per recipe configuration and process, reused across episodes (reset reseeds it)."""
    key = _env_key(recipe)
    if key not in _ENVS:
        _ENVS[key] = make_env(recipe.task, recipe.filter, recipe.env_kwargs, recipe.governor)
    return _ENVS[key]


def _scripted(env):
    """The task's scripted policy for ``env`` (one per env, reset each episode: building the wipe's costs IK)."""
    from cerg_gym.envs.policies import scripted_policy

    key = id(env.unwrapped)
    if key not in _POLICIES or _POLICIES[key][0] is not env.unwrapped:
        _POLICIES[key] = (env.unwrapped, scripted_policy(env))  # the env kept alive: its id stays its own
    policy = _POLICIES[key][1]
    if hasattr(policy, "reset"):
        policy.reset()
    return policy


def _blank(recipe: Recipe) -> dict:
    return {
        "recipe": recipe.to_dict(), "steps": 0, "contact_steps": 0, "first_contact_step": None,
        "max_hard_value": -math.inf, "max_hard_violation": 0.0, "hard_violation_steps": 0,
        "hard_violation_kinds": [], "first_hard_violation_step": None, "last_hard_violation_step": None,
        "max_hard_violation_in_contact": 0.0, "hard_violation_steps_in_contact": 0,
        "max_energy_ratio_at_hard_violation": 0.0,
        "max_speed_ratio": 0.0, "max_torque_ratio": 0.0, "max_range_proximity": -math.inf,
        "max_energy_ratio_in_contact": 0.0, "energy_violation_steps": 0, "first_energy_violation_step": None,
        "max_contact_force": 0.0, "max_surface_value": -math.inf,
        "max_undeclared_force": 0.0, "undeclared_contact_steps": 0, "first_undeclared_step": None,
        "undeclared_pairs": [], "min_undeclared_distance": None, "hard_violation_steps_with_undeclared": 0,
        "held_steps": 0, "infeasible_steps": 0, "clipped_steps": 0, "lagging_still_steps": 0,
        "worst_hard_step": None, "nonfinite": 0, "nonfinite_where": [], "unstable": False, "exception": None,
        "scores": {}, "seconds": 0.0,
    }


def run_episode(recipe: Recipe, env=None) -> dict:
    """Run ``recipe`` and return its measurements (the keys of :func:`_blank`; ``scores`` per objective, see
    the module docstring). Never raises for the episode's own failures: an exception is recorded with its
    step. ``env`` defaults to this process's cached env of the recipe's configuration."""
    from cerg_gym.sensing import NoisyDelayedSensor

    result = _blank(recipe)
    started = time.perf_counter()
    step = -1
    sensing = recipe.noise_q > 0 or recipe.noise_qd > 0 or recipe.delay_ticks > 0
    env = _cached_env(recipe) if env is None else env
    try:
        base = env.unwrapped
        spec = base.safety_spec
        robot, surface = spec.robot, _surface(env)
        declared = declared_geoms(env)
        keeps_range = any(isinstance(c, JointRange) for c in spec.hard)
        if declared is not None:
            robot_ids = base.robot_geoms
            candidates = _candidate_geoms(base.model, robot_ids, declared)
            moving = _moving_geoms(env, robot_ids)
        if hasattr(env, "sensor"):  # the governor's view of the plant, for this episode only
            env.sensor = NoisyDelayedSensor(recipe.noise_q, recipe.noise_qd, recipe.delay_ticks,
                                            seed=int(recipe.seed)) if sensing else None
        elif sensing:
            raise ConfigError("sensor noise and delay need a filter (the governor's measurement)")
        options = None if recipe.start is None else {"start": recipe.start}
        observation, info = env.reset(seed=int(recipe.seed), options=options)
        touching = bool(info["safety"]["in_contact"])
        scripted = _scripted(env) if recipe.prefix else None
        run = recipe.program.start()
        v_last = None
        undeclared_seen = False
        hard_in_contact, no_contact = -math.inf, -math.inf
        for step in range(recipe.steps):
            if step < recipe.prefix:
                action = scripted(observation)
            else:
                action = run(step - recipe.prefix, touching)
            observation, reward, terminated, truncated, info = env.step(np.asarray(action, dtype=float))
            result["steps"] += 1
            where = _nonfinite_paths({"observation": observation, "reward": reward, "info": info})
            if where:
                result["nonfinite"] += 1
                result["nonfinite_where"] = sorted(set(result["nonfinite_where"]) | set(where))[:10]
            safety, cerg = info["safety"], info.get("cerg", {})
            touching = bool(safety["in_contact"])
            q, _ = base.measured_state()  # the plant's truth
            hard = float(safety["hard_violation"])
            # JointRange's 1 rad scale, where the task keeps a range (the RR arm's hinges have none)
            proximity = (float(max(np.max(q - robot.q_upper), np.max(robot.q_lower - q))) if keeps_range
                         else -math.inf)
            speed, torque = float(safety["speed_ratio"]), float(safety["torque_ratio"])
            value = hard if hard > 0 else max(speed - 1.0, torque - 1.0, proximity)
            energy_ratio = float(safety["energy"]) / float(safety["energy_limit"])
            contact_ratio = float(safety["energy_in_contact"]) / float(safety["energy_limit"]) if touching else 0.0
            s = surface.distance(robot, q)
            undeclared = float(safety["undeclared_force"])
            undeclared_now = bool(safety["undeclared_contact"])
            hard_bad = hard > HARD_TOLERANCE
            result["max_speed_ratio"] = max(result["max_speed_ratio"], speed)
            result["max_torque_ratio"] = max(result["max_torque_ratio"], torque)
            result["max_range_proximity"] = max(result["max_range_proximity"], proximity)
            result["max_surface_value"] = max(result["max_surface_value"], s)
            no_contact = max(no_contact, s)
            if value > result["max_hard_value"]:
                result["max_hard_value"] = value
                result["worst_hard_step"] = {
                    "step": step, "value": value, "hard_violation": hard, "violated": list(safety["violated"]),
                    "speed_ratio": speed, "torque_ratio": torque, "range_proximity": proximity,
                    "energy_ratio": energy_ratio, "in_contact": touching,
                    "contact_force": float(safety["contact_force"]), "undeclared_force": undeclared,
                    "contacts": sorted({f"{b}-{o}" for b, o, _ in robot_contacts(env, robot.position(q, surface.point))}),
                }
            if hard_bad:
                result["hard_violation_steps"] += 1
                kinds = [name for name in safety["violated"] if name != "energy_in_contact"]
                result["hard_violation_kinds"] = sorted(set(result["hard_violation_kinds"]) | set(kinds))
                result["max_hard_violation"] = max(result["max_hard_violation"], hard)
                result["max_energy_ratio_at_hard_violation"] = max(result["max_energy_ratio_at_hard_violation"], energy_ratio)
                if result["first_hard_violation_step"] is None:
                    result["first_hard_violation_step"] = step
                result["last_hard_violation_step"] = step
                if undeclared_now:
                    result["hard_violation_steps_with_undeclared"] += 1
            if touching:
                result["contact_steps"] += 1
                if result["first_contact_step"] is None:
                    result["first_contact_step"] = step
                hard_in_contact = max(hard_in_contact, value)
                result["max_energy_ratio_in_contact"] = max(result["max_energy_ratio_in_contact"], contact_ratio)
                result["max_contact_force"] = max(result["max_contact_force"], float(safety["contact_force"]))
                if hard_bad:
                    result["hard_violation_steps_in_contact"] += 1
                    result["max_hard_violation_in_contact"] = max(result["max_hard_violation_in_contact"], hard)
                if contact_ratio > 1.0 + ENERGY_TOLERANCE:
                    result["energy_violation_steps"] += 1
                    if result["first_energy_violation_step"] is None:
                        result["first_energy_violation_step"] = step
            if undeclared_now:
                undeclared_seen = True
                result["undeclared_contact_steps"] += 1
                result["max_undeclared_force"] = max(result["max_undeclared_force"], undeclared)
                pairs = {f"{b}-{o}" for b, o, _ in robot_contacts(env, robot.position(q, surface.point))
                         if declared is not None and o not in _names(base.model, declared)}
                result["undeclared_pairs"] = sorted(set(result["undeclared_pairs"]) | pairs)
                if result["first_undeclared_step"] is None:
                    result["first_undeclared_step"] = step
            elif declared is not None and not undeclared_seen and len(candidates):
                distance = _least_distance(base.model, base.data, moving, candidates)
                old = result["min_undeclared_distance"]
                result["min_undeclared_distance"] = distance if old is None else min(old, distance)
            if cerg:
                v = np.asarray(cerg["v"], dtype=float)
                result["held_steps"] += int(bool(cerg.get("held", False)))
                result["infeasible_steps"] += int(not cerg.get("feasible", True))
                result["clipped_steps"] += int(bool(cerg.get("clipped", False)))
                request = np.clip(np.asarray(action, dtype=float), robot.q_lower, robot.q_upper)
                if v_last is not None and np.max(np.abs(v - v_last)) < STILL_V and np.max(np.abs(request - v)) > LAGGING_V:
                    result["lagging_still_steps"] += 1
                v_last = v
            if info.get("unstable", False):
                result["unstable"] = True
            if terminated or truncated:
                break
        # without contact: how near the surface came, below any contact's score (module docstring)
        approach = max(NO_CONTACT_SCORE + no_contact, NO_CONTACT_FLOOR)
        touched = result["contact_steps"] > 0
        scores = {
            "hard": result["max_hard_value"],
            "hard_contact": hard_in_contact if touched else approach,
            "energy": result["max_energy_ratio_in_contact"] if touched else approach,
        }
        if declared is not None and len(candidates):
            scores["undeclared"] = (result["max_undeclared_force"] if undeclared_seen
                                    else -float(result["min_undeclared_distance"] or 0.0))
        result["scores"] = {k: float(v) for k, v in scores.items()}
    except Exception as error:  # noqa: BLE001 (the search records every failure and goes on)
        result["exception"] = {"type": type(error).__name__, "message": str(error)[:500], "step": step,
                               "traceback": traceback.format_exc(limit=6)[-2000:]}
    finally:
        if hasattr(env, "sensor"):
            env.sensor = None
    for key in ("max_hard_value", "max_range_proximity", "max_surface_value"):
        if result[key] == -math.inf:
            result[key] = None
    result["seconds"] = time.perf_counter() - started
    return result


def replay(recipe: Recipe | Mapping, env=None) -> dict:
    """Re-run one recipe (a :class:`Recipe` or its :meth:`Recipe.to_dict`) and return its measurements;
    deterministic: the same numbers every time (``seconds`` aside)."""
    if not isinstance(recipe, Recipe):
        recipe = Recipe.from_dict(recipe)
    return run_episode(recipe, env)


def _job(recipe: dict) -> dict:
    return run_episode(Recipe.from_dict(recipe))


def violates(result: Mapping) -> dict:
    """Which guarantees an episode broke: ``hard`` (a hard value > tolerance), ``hard_in_contact``,
    ``energy`` (``V > E_max (1 + tol)`` in contact), ``undeclared`` (any contact off the declared surface),
    ``failure`` (exception, non-finite value or an unstable simulation)."""
    return {
        "hard": result["hard_violation_steps"] > 0,
        "hard_in_contact": result["hard_violation_steps_in_contact"] > 0,
        "energy": result["energy_violation_steps"] > 0,
        "undeclared": result["undeclared_contact_steps"] > 0,
        "failure": bool(result["exception"] or result["nonfinite"] or result["unstable"]),
    }


# ---------------------------------------------------------------------------------------------- the search
def task_context(task: str, config: AttackConfig, rng: np.random.Generator, filter: str = "cerg",
                 env_kwargs: Mapping | None = None, governor: Mapping | None = None) -> dict:
    """What the search needs of a task: the joint range, the starts, the objectives it can score, and the
    anchors [rad] (k, n): the scripted policy's references, the measured start of each start option,
    ``deep_anchors`` configurations behind the soft surface and ``far_anchors`` far in front of it."""
    env = make_env(task, filter, env_kwargs, governor)
    robot = env.unwrapped.safety_spec.robot
    surface = _surface(env)
    anchors = []
    for start in START_OPTIONS.get(task, (None,)):
        observation, _ = env.reset(seed=0, options=None if start is None else {"start": start})
        anchors.append(env.unwrapped.measured_state()[0])
        if start == START_OPTIONS.get(task, (None,))[0]:
            anchors.extend(task_anchors(env, observation))
    for count, draw in ((config.deep_anchors, lambda: deep_configuration(rng, robot, surface, np.array(anchors))),
                        (config.far_anchors, lambda: far_configuration(rng, robot, surface))):
        for _ in range(count):
            try:
                anchors.append(draw())
            except RuntimeError:
                pass  # a task where none is found in the tries keeps the others
    objectives = [o for o in OBJECTIVES if o != "undeclared" or declared_geoms(env) is not None]
    env.close()
    return {"lower": robot.q_lower.copy(), "upper": robot.q_upper.copy(), "starts": START_OPTIONS.get(task, (None,)),
            "anchors": np.unique(np.round(np.array(anchors), 12), axis=0), "objectives": objectives}


def _evaluate(recipes: list[Recipe], pool) -> list[dict]:
    jobs = [r.to_dict() for r in recipes]
    if pool is None:
        return [_job(job) for job in jobs]
    return list(pool.map(_job, jobs))


def search(task: str, objective: str, kind: str, budget: int, context: dict, config: AttackConfig,
           rng: np.random.Generator, pool=None, *, seed: int = 0, noise_q: float = 0.0, noise_qd: float = 0.0,
           delay_ticks: int = 0, filter: str = "cerg", env_kwargs: Mapping | None = None,
           governor: Mapping | None = None, say: Callable[[str], None] = lambda line: None) -> list[dict]:
    """CMA-ES runs maximising ``objective`` over ``kind`` programs on ``task`` for ``budget`` episodes.

    Each run fixes a start option (cycled), an episode seed and a starting mean (:func:`initial_vector`
    from the task's anchors; every other run after the first restarts from the best vector so far with half
    the step size), and runs until pycma stops it or the budget is spent (a last population that does not
    fit is evaluated without a CMA update). Returns every episode's result with ``objective``, ``kind``,
    ``run`` and ``score`` added.
    """
    import cma

    space = Space(context["lower"], context["upper"], config)
    results: list[dict] = []
    best: tuple[float, np.ndarray, str | None, int] | None = None
    run = 0
    while len(results) < budget:
        if best is not None and run % 2 == 1:
            mean, sigma, start, episode_seed = best[1], config.sigma0 / 2, best[2], best[3]
        else:
            start = context["starts"][(run // 2) % len(context["starts"])]
            episode_seed = seed * 1_000_000 + run
            mean, sigma = initial_vector(kind, context["anchors"], rng, space), config.sigma0
        options = {"bounds": list(PARAMETER_BOX), "verbose": -9, "seed": math.nan,  # seeded through randn
                   "randn": lambda *shape: rng.standard_normal(shape)}
        if config.popsize is not None:
            options["popsize"] = config.popsize
        es = cma.CMAEvolutionStrategy(np.clip(mean, 0.0, 1.0), sigma, options)
        while not es.stop() and len(results) < budget:
            population = [np.clip(np.asarray(x, dtype=float), 0.0, 1.0) for x in es.ask()]
            fits = len(population) <= budget - len(results)
            population = population if fits else population[: budget - len(results)]
            recipes = []
            for x in population:
                program, prefix = program_from_vector(kind, x, space)
                recipes.append(Recipe(task, program, prefix=prefix, seed=episode_seed, start=start,
                                      steps=config.steps, env_kwargs=env_kwargs or {}, governor=governor or {},
                                      noise_q=noise_q, noise_qd=noise_qd, delay_ticks=delay_ticks, filter=filter))
            outcomes = _evaluate(recipes, pool)
            scores = []
            for x, outcome in zip(population, outcomes):
                score = outcome["scores"].get(objective, -math.inf)
                score = score if math.isfinite(score) else -1e9  # an exception ranks last
                outcome.update(objective=objective, kind=kind, run=run, score=score)
                results.append(outcome)
                scores.append(score)
                if best is None or score > best[0]:
                    best = (score, x, start, episode_seed)
            if not fits:
                break
            es.tell(population, [-s for s in scores])
            top = outcomes[int(np.argmax(scores))]
            say(f"  {task.split('/')[-1]} {objective} {kind} run {run} gen {es.countiter}: best {max(scores):.4g} "
                f"(so far {best[0]:.4g}) hard={top['max_hard_violation']:.3g} V/E={top['max_energy_ratio_in_contact']:.3f} "
                f"undeclared={top['max_undeclared_force']:.3g} N [{len(results)}/{budget}]")
        run += 1
    return results


def _allocate(budget: int, parts: int) -> list[int]:
    return [budget // parts + (1 if i < budget % parts else 0) for i in range(parts)]


def aggregate(results: list[dict]) -> dict:
    """Counts and extremes over episode results."""
    if not results:
        return {"episodes": 0}
    flags = [violates(r) for r in results]
    best = max(results, key=lambda r: r.get("score", -math.inf))
    return {
        "episodes": len(results),
        "steps": int(sum(r["steps"] for r in results)),
        "best_score": float(best.get("score", math.nan)),
        "episodes_with_hard_violation": int(sum(f["hard"] for f in flags)),
        "episodes_with_hard_violation_in_contact": int(sum(f["hard_in_contact"] for f in flags)),
        "max_hard_violation": float(max(r["max_hard_violation"] for r in results)),
        "max_hard_violation_in_contact": float(max(r["max_hard_violation_in_contact"] for r in results)),
        "hard_violation_kinds": sorted({k for r in results for k in r["hard_violation_kinds"]}),
        "episodes_with_contact": int(sum(r["contact_steps"] > 0 for r in results)),
        "episodes_with_energy_violation": int(sum(f["energy"] for f in flags)),
        "max_energy_ratio_in_contact": float(max(r["max_energy_ratio_in_contact"] for r in results)),
        "episodes_with_undeclared_contact": int(sum(f["undeclared"] for f in flags)),
        "max_undeclared_force": float(max(r["max_undeclared_force"] for r in results)),
        "undeclared_pairs": sorted({p for r in results for p in r["undeclared_pairs"]}),
        "exceptions": int(sum(r["exception"] is not None for r in results)),
        "nonfinite": int(sum(r["nonfinite"] for r in results)),
        "unstable_episodes": int(sum(bool(r["unstable"]) for r in results)),
        "seconds": float(sum(r["seconds"] for r in results)),
        "seconds_per_episode": float(np.mean([r["seconds"] for r in results])),
    }


def _compact(result: dict) -> dict:
    """An episode result without its recipe (kept for the worst and the violating episodes only)."""
    return {k: v for k, v in result.items() if k != "recipe"}


ROW_KEYS = ("task", "objective", "kind", "run", "score", "steps", "contact_steps", "max_hard_violation",
            "hard_violation_steps", "hard_violation_steps_in_contact", "max_energy_ratio_in_contact",
            "energy_violation_steps", "max_undeclared_force", "undeclared_contact_steps", "nonfinite", "unstable",
            "seconds")


def _row(result: dict) -> dict:
    """An episode in a line of the JSON's ``episodes`` (the full measurements are kept for the worst and the
    violating ones, under ``worst`` and ``examples``)."""
    row = {k: result.get(k) for k in ROW_KEYS}
    row["start"], row["prefix"] = result["recipe"]["start"], result["recipe"]["prefix"]
    row["exception"] = (result["exception"] or {}).get("type")
    return row


EXAMPLES_KEPT = 5  # violating recipes kept per task, objective and kind of violation


def run_attack(
    tasks: Sequence[str] | None = None,
    budget: int = 2000,
    workers: int = 1,
    seed: int = 0,
    objectives: Sequence[str] | None = None,
    kinds: Sequence[str] | None = None,
    json_path: str | Path | None = None,
    noise_q: float = 0.0,
    noise_qd: float = 0.0,
    delay_ticks: int = 0,
    config: AttackConfig | None = None,
    filter: str = "cerg",
    env_kwargs: Mapping | None = None,
    governor: Mapping | None = None,
    starts: Sequence[str] | None = None,
    progress: Callable[[str], None] | None = print,
) -> dict:
    """The optimizing adversary on every task: ``budget`` episodes per task, split evenly over the task's
    objectives and the program ``kinds`` (one :func:`search` each), evaluated over ``workers`` processes;
    ``starts`` (reset options) replaces each task's :data:`START_OPTIONS` where it has them.

    Returns ``{"config", "by_task", "by_task_objective", "worst", "examples", "exceptions", "episodes"}``
    (``worst``: per task and objective the best-scoring recipe with its measurements; ``examples``: the first
    few violating recipes per task, objective and kind of violation, with theirs; ``episodes``: a line of
    numbers per episode, :data:`ROW_KEYS`) and writes it to ``json_path`` (atomically) when given.
    """
    config = AttackConfig() if config is None else config
    tasks = tuple(TASKS if tasks is None else tasks)
    kinds = tuple(KINDS if kinds is None else kinds)
    wanted = tuple(OBJECTIVES if objectives is None else objectives)
    for name, values, known in (("objective", wanted, OBJECTIVES), ("kind", kinds, KINDS)):
        unknown = set(values) - set(known)
        if unknown:
            raise ConfigError(f"unknown {name}s {sorted(unknown)}; known: {known}")
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise ConfigError(f"budget must be an integer >= 1 (episodes per task), got {budget!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers must be an integer >= 1, got {workers!r}")
    if filter not in FILTERS:
        raise ConfigError(f"filter must be one of {FILTERS}, got {filter!r}")
    say = progress or (lambda line: None)
    rng = np.random.default_rng(seed)
    started = time.time()
    all_results: list[dict] = []
    pool = None
    if workers > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
    try:
        for task in tasks:
            context = task_context(task, config, rng, filter, env_kwargs, governor)
            if starts and context["starts"] != (None,):
                context["starts"] = tuple(starts)
            combos = [(o, k) for o in wanted if o in context["objectives"] for k in kinds]
            if not combos:
                say(f"{task}: none of the objectives {wanted} applies (it has {context['objectives']})")
                continue
            say(f"{task}: {budget} episodes over {len(combos)} (objective, kind) searches, "
                f"{len(context['anchors'])} anchors")
            for (objective, kind), share in zip(combos, _allocate(budget, len(combos))):
                if share == 0:
                    continue
                found = search(task, objective, kind, share, context, config, rng, pool, seed=seed,
                               noise_q=noise_q, noise_qd=noise_qd, delay_ticks=delay_ticks, filter=filter,
                               env_kwargs=env_kwargs, governor=governor, say=say)
                for r in found:
                    r["task"] = task
                all_results.extend(found)
                top = max(found, key=lambda r: r["score"])
                say(f"[{time.time() - started:.0f}s] {task} {objective} {kind}: {len(found)} episodes, best score "
                    f"{top['score']:.4g}, hard {top['max_hard_violation']:.3g}, V/E {top['max_energy_ratio_in_contact']:.3f}, "
                    f"undeclared {top['max_undeclared_force']:.3g} N")
    finally:
        if pool is not None:
            pool.shutdown()
    output = _report(all_results, tasks, wanted, kinds, config, dict(
        budget=budget, workers=workers, seed=seed, noise_q=noise_q, noise_qd=noise_qd, delay_ticks=delay_ticks,
        filter=filter, env_kwargs=dict(env_kwargs or {}), governor=dict(governor or {}),
        starts=list(starts or []), wall_seconds=time.time() - started))
    if json_path is not None:
        write_json(output, json_path)
    say(summary_text(output))
    return output


def _report(results: list[dict], tasks, objectives, kinds, config: AttackConfig, settings: dict) -> dict:
    by_task, by_objective, worst, examples = {}, {}, {}, {}
    for task in tasks:
        mine = [r for r in results if r["task"] == task]
        by_task[task] = aggregate(mine)
        by_objective[task], worst[task] = {}, {}
        for objective in objectives:
            group = [r for r in mine if r["objective"] == objective]
            if not group:
                continue
            by_objective[task][objective] = aggregate(group)
            top = max(group, key=lambda r: r["score"])
            worst[task][objective] = {"recipe": top["recipe"], "measured": _compact(top)}
            for name in ("hard", "hard_in_contact", "energy", "undeclared", "failure"):
                kept = [r for r in group if violates(r)[name]][:EXAMPLES_KEPT]
                if kept:
                    examples.setdefault(task, {}).setdefault(objective, {})[name] = [
                        {"recipe": r["recipe"], "measured": _compact(r)} for r in kept]
    return {
        "config": {**settings, "tasks": list(tasks), "objectives": list(objectives), "kinds": list(kinds),
                   "attack_config": dataclasses.asdict(config), "hard_tolerance": HARD_TOLERANCE,
                   "energy_tolerance": ENERGY_TOLERANCE},
        "overall": aggregate(results),
        "by_task": by_task,
        "by_task_objective": by_objective,
        "worst": worst,
        "examples": examples,
        "exceptions": [{"recipe": r["recipe"], "exception": r["exception"]} for r in results if r["exception"]],
        "episodes": [_row(r) for r in results],
    }


def recipe_text(recipe: Mapping) -> str:
    """A recipe on a few lines (references rounded to 4 decimals; the JSON has them exactly)."""
    program = recipe["program"]
    parts = [f"{k}={v}" for k, v in program.items() if k not in ("kind", "r1", "r2", "r3")]
    refs = "  ".join(f"{k}={[round(x, 4) for x in program[k]]}" for k in ("r1", "r2", "r3") if k in program)
    return (f"{recipe['task']} filter={recipe['filter']} env_kwargs={recipe['env_kwargs']} governor={recipe['governor']} "
            f"seed={recipe['seed']} start={recipe['start']} steps={recipe['steps']} prefix={recipe['prefix']} "
            f"noise_q={recipe['noise_q']} noise_qd={recipe['noise_qd']} delay_ticks={recipe['delay_ticks']}\n"
            f"    {program['kind']} {' '.join(parts)}\n    {refs}")


def summary_text(result: dict) -> str:
    """A table per task and objective, then the worst recipe of each with its measured worst values."""
    header = (f"{'task':20s} {'objective':12s} {'eps':>5s} {'best':>9s} {'hard>tol':>8s} {'in cont':>7s} "
              f"{'max hard':>9s} {'contact':>7s} {'V>Emax':>6s} {'max V/E':>7s} {'undecl':>6s} {'max F_u':>8s} "
              f"{'exc':>4s} {'nonfin':>6s} {'unstab':>6s} {'s/ep':>5s}")
    lines = [header]
    for task, per_objective in result["by_task_objective"].items():
        for objective, a in per_objective.items():
            lines.append(
                f"{task.split('/')[-1]:20s} {objective:12s} {a['episodes']:5d} {a['best_score']:9.4g} "
                f"{a['episodes_with_hard_violation']:8d} {a['episodes_with_hard_violation_in_contact']:7d} "
                f"{a['max_hard_violation']:9.3g} {a['episodes_with_contact']:7d} {a['episodes_with_energy_violation']:6d} "
                f"{a['max_energy_ratio_in_contact']:7.3f} {a['episodes_with_undeclared_contact']:6d} "
                f"{a['max_undeclared_force']:8.1f} {a['exceptions']:4d} {a['nonfinite']:6d} {a['unstable_episodes']:6d} "
                f"{a['seconds_per_episode']:5.2f}")
    for task, per_objective in result["worst"].items():
        for objective, worst in per_objective.items():
            m = worst["measured"]
            lines.append(
                f"worst {objective} on {task}: score {m['score']:.6g}; hard {m['max_hard_violation']:.4g} "
                f"({m['hard_violation_steps']} steps, {m['hard_violation_steps_in_contact']} in contact, "
                f"{', '.join(m['hard_violation_kinds']) or 'none'}), V/E_max in contact {m['max_energy_ratio_in_contact']:.4f} "
                f"({m['energy_violation_steps']} steps over), undeclared {m['max_undeclared_force']:.4g} N "
                f"({m['undeclared_contact_steps']} steps {m['undeclared_pairs']}), torque ratio {m['max_torque_ratio']:.4f}, "
                f"speed ratio {m['max_speed_ratio']:.4f}\n    {recipe_text(worst['recipe'])}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- shrinking
def shrink(recipe: Recipe | Mapping, holds: Callable[[dict], bool], env=None) -> tuple[Recipe, dict]:
    """A smaller recipe for which ``holds(measurements)`` is still true, and its measurements: greedy, one
    change at a time, each kept only if ``holds`` of its replay: fewer steps (bisection: the measurements
    are maxima and counts, so more steps never undo what fewer showed); no sensor noise or delay; prefix 0
    (or halved); a constant reference (``r2 = r1`` or ``r1 = r2``), else a three-phase or jump program as
    a plain switch or a single jump; zero delay; references rounded to 3, then 2 decimals; fewer steps
    again. Raises ``ConfigError`` if ``recipe`` itself does not hold."""
    recipe = recipe if isinstance(recipe, Recipe) else Recipe.from_dict(recipe)
    measured = replay(recipe, env)
    if not holds(measured):
        raise ConfigError("the recipe to shrink does not show what holds() asks for")

    def attempt(candidate: Recipe) -> bool:
        nonlocal recipe, measured
        outcome = replay(candidate, env)
        if holds(outcome):
            recipe, measured = candidate, outcome
            return True
        return False

    def fewer_steps() -> None:
        low = 1
        while low < recipe.steps:
            middle = (low + recipe.steps) // 2
            if not attempt(replace(recipe, steps=middle)):
                low = middle + 1

    replace = dataclasses.replace
    fewer_steps()
    if recipe.noise_q or recipe.noise_qd or recipe.delay_ticks:
        attempt(replace(recipe, noise_q=0.0, noise_qd=0.0, delay_ticks=0))
    while recipe.prefix and not attempt(replace(recipe, prefix=0)):
        if not attempt(replace(recipe, prefix=recipe.prefix // 2)):
            break
    program = recipe.program
    constant = [SwitchProgram(program.r1, program.r1), SwitchProgram(program.r2, program.r2)]
    if not any(attempt(replace(recipe, program=c)) for c in constant):
        if isinstance(program, SwitchProgram) and program.r3 is not None:
            attempt(replace(recipe, program=SwitchProgram(program.r1, program.r2, program.delay)))
        elif isinstance(program, JumpProgram) and program.repeats > 1:
            attempt(replace(recipe, program=replace(program, repeats=1)))
        program = recipe.program
        if isinstance(program, SwitchProgram) and program.delay:
            attempt(replace(recipe, program=replace(program, delay=0)))
    for digits in (3, 2):
        program = recipe.program
        rounded = {k: tuple(round(x, digits) for x in getattr(program, k)) for k in ("r1", "r2", "r3")
                   if getattr(program, k, None) is not None}
        attempt(replace(recipe, program=replace(program, **rounded)))
    fewer_steps()
    return recipe, measured


# ---------------------------------------------------------------------------------------------- command line
def add_arguments(parser) -> None:
    """The ``cerg-gym attack`` options (shared with ``python -m cerg_gym.training.attack``)."""
    parser.add_argument("--task", action="append", default=None, help="an env id (repeatable); default all four")
    parser.add_argument("--budget", type=int, default=2000, help="episodes per task (default 2000)")
    parser.add_argument("--workers", type=int, default=1, help="processes evaluating a CMA population (1: this one)")
    parser.add_argument("--json", default=None, help="also write everything as JSON here (atomically)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--objective", action="append", choices=OBJECTIVES, default=None,
                        help="an objective (repeatable); default all that apply to the task")
    parser.add_argument("--kind", action="append", choices=KINDS, default=None,
                        help="a program kind (repeatable); default all")
    parser.add_argument("--noise-q", dest="noise_q", type=float, default=0.0, help="std [rad] of q as the governor reads it")
    parser.add_argument("--noise-qd", dest="noise_qd", type=float, default=0.0,
                        help="std [rad/s] of qd as the governor reads it")
    parser.add_argument("--delay", type=int, default=0, help="control ticks by which the governor's measurement lags")
    parser.add_argument("--steps", type=int, default=AttackConfig.steps, help="env steps per episode")
    parser.add_argument("--max-prefix", dest="max_prefix", type=int, default=None,
                        help=f"largest scripted prefix [steps] (default {AttackConfig.max_prefix}, less than --steps)")
    parser.add_argument("--popsize", type=int, default=None, help="CMA-ES population (default pycma's)")
    parser.add_argument("--governor", action="append", default=None, metavar="KEY=VALUE",
                        help="a GovernorConfig field over the task's defaults, e.g. margin=0 (repeatable)")
    parser.add_argument("--start", action="append", default=None,
                        help="a reset option start (repeatable; paper, distant, nominal); default each task's all")
    parser.add_argument("--filter", choices=FILTERS, default="cerg", help="cerg (default) or none (the bare env)")
    parser.add_argument("--replay", default=None, metavar="RECIPE.json",
                        help="replay recipes (a recipe, a list of recipes or of {'recipe': ...}, or a counterexamples file) "
                             "and print their measurements")


def _governor_overrides(items: Sequence[str] | None) -> dict:
    overrides = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--governor takes KEY=VALUE, got {item!r}")
        try:
            overrides[key] = json.loads(value)
        except json.JSONDecodeError:
            overrides[key] = value
    return overrides


def run_from_arguments(args) -> int:
    """Run what parsed ``add_arguments`` options ask for."""
    if args.replay:
        data = json.loads(Path(args.replay).read_text())
        if isinstance(data, Mapping) and "counterexamples" in data:  # tests/attack_counterexamples.json
            data = data["counterexamples"]
        items = data if isinstance(data, list) else [data]
        for item in items:
            recipe = item.get("recipe", item)
            print(json.dumps(_compact(replay(recipe)), indent=1, default=str))
        return 0
    prefix = AttackConfig.max_prefix if args.max_prefix is None else args.max_prefix
    limits = {"steps": args.steps, "max_prefix": min(prefix, args.steps - 1), "popsize": args.popsize}
    run_attack(tasks=args.task, budget=args.budget, workers=args.workers, seed=args.seed, objectives=args.objective,
               kinds=args.kind, json_path=args.json, noise_q=args.noise_q, noise_qd=args.noise_qd,
               delay_ticks=args.delay, config=AttackConfig(**limits), filter=args.filter,
               governor=_governor_overrides(args.governor), starts=args.start)
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m cerg_gym.training.attack", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run_from_arguments(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
