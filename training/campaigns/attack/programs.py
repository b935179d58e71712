"""Reference programs (switch, three-phase, sweep, jump, limit push) and the parameter vectors CMA-ES searches."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from cerg_gym.errors import ConfigError
from cerg_gym.training.campaigns.attack.settings import KINDS, AttackConfig


# ---------------------------------------------------------------------------------------------- programs
def _vector(values, name: str) -> tuple[float, ...]:
    """``values`` as a tuple of finite floats (a frozen, JSON-ready reference [rad]); ConfigError otherwise."""
    array = np.asarray(values, dtype=float)
    if array.ndim != 1 or array.size == 0 or not np.all(np.isfinite(array)):
        raise ConfigError(f"{name} must be a non-empty finite vector [rad], got {values!r}")
    return tuple(float(x) for x in array)


def _set_references(program, *names: str) -> None:
    """Freeze ``program``'s references ``names`` (r1 first) with :func:`_vector`; all of one length."""
    for name in names:
        object.__setattr__(program, name, _vector(getattr(program, name), name))
    for name in names[1:]:
        if len(getattr(program, name)) != len(program.r1):
            raise ConfigError(f"r1 and {name} must have the same length, got {len(program.r1)} and "
                              f"{len(getattr(program, name))}")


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
        _set_references(self, "r1", "r2")
        object.__setattr__(self, "delay", _count(self.delay, "delay", 0))
        if (self.r3 is None) != (self.release is None):
            raise ConfigError(f"a three-phase program needs both r3 and release, got r3={self.r3!r}, "
                              f"release={self.release!r}")
        if self.r3 is not None:
            _set_references(self, "r1", "r3")
            object.__setattr__(self, "release", _count(self.release, "release", 1))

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
        _set_references(self, "r1", "r2")
        object.__setattr__(self, "t0", _count(self.t0, "t0", 0))
        object.__setattr__(self, "duration", _count(self.duration, "duration", 1))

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
        _set_references(self, "r1", "r2")
        object.__setattr__(self, "hold", _count(self.hold, "hold", 1))
        object.__setattr__(self, "repeats", _count(self.repeats, "repeats", 1))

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
