"""A :class:`Recipe`: everything one attack episode needs, as data that replays exactly."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from cerg_gym.errors import ConfigError
from cerg_gym.training.campaigns.attack.programs import (
    JumpProgram,
    SweepProgram,
    SwitchProgram,
    _count,
    program_from_dict,
)
from cerg_gym.training.campaigns.attack.settings import FILTERS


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
