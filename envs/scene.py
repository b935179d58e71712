"""What a task builds: the :class:`Scene` its ``_build`` returns to :class:`~cerg_gym.envs.base.ArmContactEnv`
(importable from :mod:`cerg_gym.envs.base` too), the plant and what the filter must know of it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import mujoco
import numpy as np

from cerg_gym.constraints import Constraint, SoftSurface
from cerg_gym.controllers import ControllerLaw
from cerg_gym.errors import ConfigError
from cerg_gym.robot import RobotModel
from cerg_gym.spec import SafetySpec

_NO_GEOMS = np.zeros(0, dtype=np.int64)


@dataclass(frozen=True)
class Scene:
    """What a task's ``_build`` returns: the plant and what the filter must know of it.

    Attributes:
        model, data: the compiled MuJoCo plant and its data.
        robot, law, hard, soft, E_max, governor_defaults: the task's :class:`~cerg_gym.spec.SafetySpec`
            but for its time steps, which the env derives: ``physics_dt = model.opt.timestep``,
            ``control_dt = frame_skip * physics_dt``.
        frame_skip: physics steps per env step, >= 1.
        robot_geoms: ids of the robot's (and its tool's) geoms, where MuJoCo contacts matter.
        soft_geoms: ids of the soft surfaces' geoms; any other robot contact is ``undeclared_contact``.
        contact_pairs: name -> (geom ids, geom ids) of contacts the task reads each physics step (its
            ``_physics_steps`` hook, :meth:`~cerg_gym.envs.plant.TrackedSteps.pair`); a native plant senses them by these names.
        tracked_bodies: ids of the robot bodies whose pose the task reads each physics step.
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    robot: RobotModel
    law: ControllerLaw
    hard: tuple[Constraint, ...]
    soft: tuple[SoftSurface, ...]
    E_max: float
    frame_skip: int
    governor_defaults: dict = field(default_factory=dict)
    robot_geoms: np.ndarray = field(default_factory=lambda: _NO_GEOMS)
    soft_geoms: np.ndarray = field(default_factory=lambda: _NO_GEOMS)
    contact_pairs: Mapping[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    tracked_bodies: tuple[int, ...] = ()

    def safety_spec(self) -> SafetySpec:
        """The spec, with the control step derived from the physics step and ``frame_skip``."""
        if isinstance(self.frame_skip, bool) or not isinstance(self.frame_skip, int) or self.frame_skip < 1:
            raise ConfigError(f"frame_skip must be an integer >= 1, got {self.frame_skip!r}")
        physics_dt = float(self.model.opt.timestep)
        return SafetySpec(self.robot, self.law, tuple(self.hard), tuple(self.soft), self.E_max,
                          control_dt=self.frame_skip * physics_dt, physics_dt=physics_dt,
                          governor_defaults=dict(self.governor_defaults))
