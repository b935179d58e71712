"""The safety specification an environment publishes for the filter (docs/design.md §5).

An env owns its robot model, controller law, constraints, ``E_max`` and control step; the wrapper reads
this object instead of knowing anything about the task.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Mapping, Sequence

from cerg_gym.config import GovernorConfig
from cerg_gym.constraints import Constraint, SoftSurface, points_of
from cerg_gym.controllers import ControllerLaw
from cerg_gym.errors import ConfigError
from cerg_gym.robot import PointRef, RobotModel


@dataclass(frozen=True)
class SafetySpec:
    """What a task tells the governor.

    Attributes:
        robot: the governor's model, built from ``robot.source``, the file the plant was compiled from.
        law: the controller law the plant runs.
        hard: hard constraints (joint range, speed, torque, forbidden surfaces).
        soft: soft surfaces that may be touched with ``V <= E_max``: the tool's ``HalfSpace`` first, then any
            ``SphereHalfSpace`` or ``SphereBox`` sentinels of other robot parts that may touch the same surface.
        E_max: the task's contact energy limit [J].
        control_dt: time the env holds one action [s].
        physics_dt: the plant's physics step [s].
        governor_defaults: the task's governor settings (``delta_s``, ``horizon``, ...) applied over
            ``GovernorConfig``'s defaults; the caller's overrides win.
    """

    robot: RobotModel
    law: ControllerLaw
    hard: tuple[Constraint, ...]
    soft: tuple[SoftSurface, ...]
    E_max: float
    control_dt: float
    physics_dt: float
    governor_defaults: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (self.E_max > 0 and self.E_max < float("inf")):
            raise ConfigError(f"E_max must be > 0 [J] and finite, got {self.E_max!r}")
        if not self.physics_dt > 0 or not self.control_dt >= self.physics_dt:
            raise ConfigError(f"need control_dt >= physics_dt > 0, got {self.control_dt!r}, {self.physics_dt!r}")

    def governor_config(self, config: GovernorConfig | None = None, **overrides) -> GovernorConfig:
        """The governor's parameters for this task.

        Without ``config``: ``GovernorConfig``'s defaults, then this task's ``E_max``, ``dt =
        control_dt`` and ``governor_defaults``. An explicit ``config`` is taken as given (its ``E_max``
        and ``dt`` included). ``overrides`` that are not ``None`` win over both. The tick is checked
        against the physics step.
        """
        if config is None:
            config = GovernorConfig(E_max=self.E_max, dt=self.control_dt, **self.governor_defaults)
        result = replace(config, **{k: v for k, v in overrides.items() if v is not None})
        result.check_physics_step(self.physics_dt)
        return result

    def constraints(self) -> Sequence[Constraint]:
        return self.hard + self.soft

    @property
    def points(self) -> tuple[PointRef, ...]:
        """The robot points the constraints read, each once, in order (:func:`cerg_gym.constraints.points_of`):
        what the env measures and a governor of every mode records at most."""
        return points_of(self.constraints())
