"""The base of the Panda tasks: which controller the plant runs, the safety scene, the camera, the starts."""

from __future__ import annotations

from types import MappingProxyType
from typing import ClassVar, Mapping

import mujoco
import numpy as np

from cerg_gym.constraints import Constraint, JointRange, JointSpeed, JointTorque, SoftSurface
from cerg_gym.controllers import ControllerLaw
from cerg_gym.envs.base import ArmContactEnv, Scene
from cerg_gym.envs.kinematics import START_MARGIN
from cerg_gym.envs.contact import robot_geoms
from cerg_gym.envs.panda_control import (CONTROLLERS, FRAME_SKIP, PANDA_GOVERNOR_DEFAULTS, panda_bounded_damping,
                                          panda_joint_pd)
from cerg_gym.errors import ConfigError
from cerg_gym.impedance import CartesianImpedance
from cerg_gym.robot import RobotModel

class PandaTaskEnv(ArmContactEnv):
    """Base of the Panda tasks: the controller the plant runs, the safety spec, the camera, the start.

    Args:
        controller: the law the plant runs, one of :data:`CONTROLLERS`:

            * ``"joint"`` (default): :func:`~cerg_gym.envs.panda_control.panda_bounded_damping`, joint PD +
              gravity (paper eq. 4) with each joint's damping torque clipped
              (:class:`~cerg_gym.controllers.BoundedDampingPD`), the controller the CERG and the ERG govern
              (``CERGWrapper`` filters its reference);
            * ``"joint_pd"``: :func:`~cerg_gym.envs.panda_control.panda_joint_pd`, the same PD unclipped;
            * ``"cartesian_impedance"``: :class:`cerg_gym.impedance.CartesianImpedance` (Albu-Schaeffer,
              Ott and Hirzinger 2003, null-space posture), the paper's hardware baseline. Its reference is
              the same joint reference ``v`` (the action): the pose target is the pose of the task's tool
              frame at ``v``, the null-space posture is ``v``. It cannot be governed: the CERG closes the
              joint range at its horizon with the law's joint-offset bound, which this law does not have,
              so a ``CERGWrapper`` (``Governor``) on such an env raises
              :class:`cerg_gym.errors.ModelError`. Use it unfiltered, as the baseline.

            Either way the plant saturates the torque at Franka's limits, steps at 1 ms and holds each
            action for :data:`~cerg_gym.envs.panda_control.FRAME_SKIP` steps (10 ms);
            ``safety_spec.law`` is the law the plant runs, so
            ``info["safety"]["energy"]`` is that law's own Lyapunov function: for the impedance
            ``1/2 qd' M qd + 1/2 e' K e + 1/2 (q - v)' Kn (q - v)`` (kinetic energy plus its virtual
            Cartesian and null-space springs), compared with the same task ``E_max``.
        impedance: the name of one of the task's tunings :attr:`IMPEDANCE` (only with
            ``controller="cartesian_impedance"``); ``None`` takes the task's :attr:`DEFAULT_IMPEDANCE`.
        render_mode, width, height: see :class:`cerg_gym.envs.base.ArmContactEnv`.

    Attributes:
        controller: the controller's name, as given.
        impedance: the impedance tuning's name, or ``None`` with the joint controller.

    Subclasses set the class attributes :attr:`IMPEDANCE` (name -> :class:`CartesianImpedance`, each on
    the task's tool frame), :attr:`DEFAULT_IMPEDANCE` and :attr:`CAMERA`, build the scene in ``_build``
    and return its scene from :meth:`_panda_scene`.
    """

    DECLARATION_SAMPLES = 0  # tested with 2000 samples instead (tests/test_declared.py)

    IMPEDANCE: ClassVar[Mapping[str, CartesianImpedance]] = MappingProxyType({})
    DEFAULT_IMPEDANCE: ClassVar[str] = ""
    CAMERA: ClassVar[str] = ""

    def __init__(self, *, controller: str = "joint", impedance: str | None = None, **kwargs) -> None:
        if controller not in CONTROLLERS:
            raise ConfigError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
        if controller == "cartesian_impedance":
            name = self.DEFAULT_IMPEDANCE if impedance is None else impedance
            if name not in self.IMPEDANCE:
                raise ConfigError(
                    f"impedance must be one of {tuple(self.IMPEDANCE)} for {type(self).__name__}, got {impedance!r}"
                )
            law: ControllerLaw = self.IMPEDANCE[name]
        elif impedance is not None:
            raise ConfigError(
                f"impedance selects a tuning of controller='cartesian_impedance'; got impedance={impedance!r} "
                f"with controller={controller!r}"
            )
        else:
            name, law = None, (panda_bounded_damping() if controller == "joint" else panda_joint_pd())
        self.controller, self.impedance, self._law = controller, name, law
        super().__init__(**kwargs)

    def _panda_scene(
        self,
        model: mujoco.MjModel,
        robot: RobotModel,
        soft: tuple[SoftSurface, ...],
        E_max: float,
        *,
        soft_geoms: np.ndarray,
        regions: tuple[Constraint, ...] = (),
        contact_pairs: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
        tracked_bodies: tuple[int, ...] = (),
        **governor_defaults: object,
    ) -> Scene:
        """The task's scene: the compiled ``model`` (stepped at its own ``opt.timestep``, :data:`PHYSICS_DT`,
        :data:`FRAME_SKIP` steps per action), the selected law on ``robot``, Franka's joint range, speed and
        torque limits and the scene's forbidden ``regions`` (:func:`~cerg_gym.envs.cover.keep_above`) as hard
        constraints, ``soft`` surfaces (MuJoCo geoms ``soft_geoms``), ``E_max`` [J], and
        :data:`~cerg_gym.envs.panda_control.PANDA_GOVERNOR_DEFAULTS` updated by ``governor_defaults``."""
        self._law.check_robot(robot)  # the impedance's tool frame is in the model
        return Scene(
            model=model,
            data=mujoco.MjData(model),
            robot=robot,
            law=self._law,
            hard=(JointRange(), JointSpeed(), JointTorque(), *regions),
            soft=tuple(soft),
            E_max=E_max,
            frame_skip=FRAME_SKIP,
            governor_defaults={**PANDA_GOVERNOR_DEFAULTS, **governor_defaults},
            robot_geoms=robot_geoms(model),
            soft_geoms=np.asarray(soft_geoms, dtype=np.int64),
            contact_pairs=dict(contact_pairs or {}),
            tracked_bodies=tuple(tracked_bodies),
        )

    def _camera(self):
        return self.CAMERA

    def _set_starts(self, start: np.ndarray, distant_offset: np.ndarray) -> None:
        """Set the read-only starts [rad] (n,) of :meth:`_nominal_or_distant_start`: ``start_configuration``
        is ``start``, ``distant_configuration`` is ``start + distant_offset`` kept :data:`START_MARGIN`
        inside the joint range."""
        robot = self.safety_spec.robot
        self.start_configuration = np.array(start, dtype=float)
        self.start_configuration.setflags(write=False)
        self.distant_configuration = np.clip(
            self.start_configuration + distant_offset, robot.q_lower + START_MARGIN, robot.q_upper - START_MARGIN
        )
        self.distant_configuration.setflags(write=False)

    def _nominal_or_distant_start(self, options: dict) -> np.ndarray:
        """The start [rad] (n,) for the reset option ``start``: ``"nominal"`` (default,
        ``self.start_configuration``) or ``"distant"`` (``self.distant_configuration``), perturbed uniformly by
        ``self.start_noise`` [rad] (``self.np_random``) and kept :data:`START_MARGIN` inside the joint range.
        Raises :class:`InputError` naming an unknown start."""
        start = self._start_name(options)
        q = (self.start_configuration if start == "nominal" else self.distant_configuration).copy()
        robot = self.safety_spec.robot
        if self.start_noise > 0:
            q = q + self.np_random.uniform(-self.start_noise, self.start_noise, size=robot.n)
        return np.clip(q, robot.q_lower + START_MARGIN, robot.q_upper - START_MARGIN)
