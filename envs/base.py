"""The shared machinery of the contact tasks: a MuJoCo plant driven by the governor's controller law.

Modelled on Gymnasium's ``MujocoEnv``: a subclass builds its scene once (``_build`` returns a
:class:`Scene`), the control step is derived from the physics step and ``frame_skip``, and the arm's state
is set through the public :meth:`ArmContactEnv.set_state`.

Every task is an arm whose action is the joint reference ``v`` of its controller law. At each physics
step the law computes the torque from the measured state (with the governor's Pinocchio model for
gravity, as a real controller would), the plant saturates it at the torque limits, and MuJoCo steps.
Over the physics steps of one env step the env measures what docs/design.md §6 defines for ``info["safety"]``.

A task subclass builds its scene and says what contact, reward and success mean.
"""

from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass, field
from types import MappingProxyType

import gymnasium as gym
import mujoco
import numpy as np

from cerg_gym.constraints import Constraint, HalfSpace, SphereHalfSpace
from cerg_gym.controllers import ControllerLaw
from cerg_gym.checks import check_action
from cerg_gym.errors import ConfigError
from cerg_gym.info import SafetyInfo, safety_info
from cerg_gym.metrics import hard_violations
from cerg_gym.prediction import Trajectory
from cerg_gym.robot import RobotModel
from cerg_gym.spec import SafetySpec


_DIVERGENCE_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQPOS)


@dataclass(frozen=True)
class Contact:
    """Contact with the task's soft surfaces during one physics step: ``force`` [N] is the normal
    force the surface exerts on the robot (0 when not touching)."""

    touching: bool
    force: float


NO_CONTACT = Contact(False, 0.0)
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
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    robot: RobotModel
    law: ControllerLaw
    hard: tuple[Constraint, ...]
    soft: tuple[HalfSpace | SphereHalfSpace, ...]
    E_max: float
    frame_skip: int
    governor_defaults: dict = field(default_factory=dict)
    robot_geoms: np.ndarray = field(default_factory=lambda: _NO_GEOMS)
    soft_geoms: np.ndarray = field(default_factory=lambda: _NO_GEOMS)

    def safety_spec(self) -> SafetySpec:
        """The spec, with the control step derived from the physics step and ``frame_skip``."""
        if isinstance(self.frame_skip, bool) or not isinstance(self.frame_skip, int) or self.frame_skip < 1:
            raise ConfigError(f"frame_skip must be an integer >= 1, got {self.frame_skip!r}")
        physics_dt = float(self.model.opt.timestep)
        return SafetySpec(self.robot, self.law, tuple(self.hard), tuple(self.soft), self.E_max,
                          control_dt=self.frame_skip * physics_dt, physics_dt=physics_dt,
                          governor_defaults=dict(self.governor_defaults))


class ArmContactEnv(gym.Env):
    """Base of the tasks. Subclasses return their :class:`Scene` from ``_build`` and implement the task
    hooks below. Any robot contact with an object the task did not declare soft (a hard region such as a
    table, or anything nobody declared) is measured as ``undeclared_contact`` and counts as a hard
    violation.

    Args:
        render_mode: ``None`` or ``"rgb_array"`` (offscreen; ``MUJOCO_GL=egl`` on a headless machine).
        width, height: rendered image size [px].
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, *, render_mode: str | None = None, width: int = 480, height: int = 360) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ConfigError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self._size = (int(width), int(height))
        self._renderer: mujoco.Renderer | None = None
        scene = self._build()
        self.model, self.data, self.frame_skip = scene.model, scene.data, scene.frame_skip
        self._robot_geoms = np.asarray(scene.robot_geoms, dtype=np.int64)
        self._soft_geoms = np.asarray(scene.soft_geoms, dtype=np.int64)
        self._safety_spec = spec = scene.safety_spec()
        model = self.model
        self.metadata = {**self.metadata, "render_fps": round(1.0 / spec.control_dt)}
        robot = spec.robot
        joint_ids = [model.joint(name).id for name in robot.joint_names]
        self._qpos_index = np.array([model.jnt_qposadr[j] for j in joint_ids])
        self._qvel_index = np.array([model.jnt_dofadr[j] for j in joint_ids])
        self._points = tuple(dict.fromkeys(point for c in spec.constraints() for point in c.points))
        self.action_space = gym.spaces.Box(robot.q_lower.copy(), robot.q_upper.copy(), dtype=np.float64)
        self._v = np.zeros(robot.n)
        self.last_safety: dict = {}
        # per geom: on the robot, on a soft surface (one lookup per contact instead of set tests)
        self._is_robot_geom = np.zeros(model.ngeom, dtype=bool)
        self._is_robot_geom[self._robot_geoms] = True
        self._is_soft_geom = np.zeros(model.ngeom, dtype=bool)
        self._is_soft_geom[self._soft_geoms] = True

    # ------------------------------------------------------------------ task hooks
    @abstractmethod
    def _build(self) -> Scene:
        """The task's plant and what the filter must know of it."""

    @abstractmethod
    def _initial_state(self, options: dict) -> tuple[np.ndarray, np.ndarray]:
        """Start configuration and speed of the arm (using ``self.np_random``); also place objects."""

    @abstractmethod
    def _contact(self) -> Contact:
        """Contact with the soft surfaces in the current ``self.data`` (after a physics step)."""

    @abstractmethod
    def _observation(self) -> np.ndarray:
        """The observation vector (documented per task)."""

    @abstractmethod
    def _reward(self) -> tuple[float, bool, bool]:
        """``(reward, success, failed)`` after an env step; ``failed`` terminates the episode."""

    def _task_info(self) -> dict:
        """Task-specific entries of ``info`` after an env step (e.g. the tower's state)."""
        return {}

    def _apply_external(self) -> None:
        """Forces not modelled by MuJoCo contacts (the RR wall); called before every physics step."""

    # ------------------------------------------------------------------ public state
    @property
    def safety_spec(self) -> SafetySpec:
        """What the filter needs to know about this task (the robot model, the law the plant runs, the
        constraints, ``E_max``, the time steps)."""
        return self._safety_spec

    def set_safety_spec(self, spec: SafetySpec) -> None:
        """Replace the task's spec (an experiment's: another law for the plant, fewer surfaces for the filter)
        by one for the same arm and time steps; a filter built afterwards reads it."""
        mine = self._safety_spec
        if spec.robot.joint_names != mine.robot.joint_names or (spec.control_dt, spec.physics_dt) != (
                mine.control_dt, mine.physics_dt):
            raise ConfigError(f"a new safety spec must keep the arm {mine.robot.joint_names} and the time steps "
                              f"{mine.control_dt}, {mine.physics_dt}; got {spec.robot.joint_names}, "
                              f"{spec.control_dt}, {spec.physics_dt}")
        self._safety_spec = spec

    @property
    def dt(self) -> float:
        """The control step [s]: ``frame_skip`` physics steps."""
        return self.frame_skip * float(self.model.opt.timestep)

    def set_state(self, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        """Put the arm at ``q`` [rad] with speeds ``qd`` [rad/s] (default at rest), shapes (n,), the rest of
        the scene as it is, and recompute MuJoCo's derived quantities (``mj_forward``)."""
        robot = self._safety_spec.robot
        self.data.qpos[self._qpos_index] = robot.check_q(q, "q")
        self.data.qvel[self._qvel_index] = np.zeros(robot.n) if qd is None else robot.check_q(qd, "qd")
        mujoco.mj_forward(self.model, self.data)

    @property
    def robot_geoms(self) -> np.ndarray:
        """Ids of the robot's (and its tool's) MuJoCo geoms; shape (k,), a copy (empty: no MuJoCo contact)."""
        return self._robot_geoms.copy()

    @property
    def soft_geoms(self) -> np.ndarray:
        """Ids of the geoms of the declared soft surfaces; shape (m,), a copy."""
        return self._soft_geoms.copy()

    @property
    def arm_dof_indices(self) -> np.ndarray:
        """MuJoCo's dof indices of the arm's joints (into ``qvel`` and the ``dof_*`` arrays), in the robot
        model's joint order; shape (n,), a copy."""
        return self._qvel_index.copy()

    def measured_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions [rad] and speeds [rad/s] of the arm; shapes (n,), (n,)."""
        return self.data.qpos[self._qpos_index].copy(), self.data.qvel[self._qvel_index].copy()

    @property
    def applied_reference(self) -> np.ndarray:
        """The reference ``v`` [rad] the controller tracked during the last step; shape (n,)."""
        return self._v.copy()

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        q, qd = self._initial_state(dict(options or {}))
        self.set_state(q, qd)
        self._v = np.array(q, dtype=float)
        self.last_safety = self._measure_still()
        self._last_observation = self._observation()
        return self._last_observation.copy(), {"safety": self.last_safety}

    def step(self, action):
        v = check_action(action, self.action_space.shape)
        self._v = v
        spec = self.safety_spec
        robot, law = spec.robot, spec.law
        n, steps = robot.n, self.frame_skip
        qs, qds, us = np.empty((steps, n)), np.empty((steps, n)), np.empty((steps, n))
        energies, forces, touching = np.empty(steps), np.empty(steps), np.zeros(steps, dtype=bool)
        undeclared, undeclared_force = np.zeros(steps, dtype=bool), np.zeros(steps)
        diverged_before = self._divergence_warnings()
        for k in range(steps):
            q, qd = self.measured_state()
            u = law.torque(robot, q, qd, v)
            self.data.ctrl[:n] = u  # the actuators' ctrlrange saturates at the torque limits
            self._apply_external()
            mujoco.mj_step(self.model, self.data)
            contact = self._contact()
            strike = self.undeclared_contact()
            undeclared[k], undeclared_force[k] = strike.touching, strike.force
            qs[k], qds[k] = self.measured_state()
            us[k] = u
            energies[k] = law.energy(robot, qs[k], qds[k], v)
            forces[k], touching[k] = contact.force, contact.touching
        # MuJoCo resets a diverged state to qpos0 and counts a warning: that step is no physics either
        diverged = self._divergence_warnings() > diverged_before
        if diverged or not (np.all(np.isfinite(qs)) and np.all(np.isfinite(qds)) and np.all(np.isfinite(us))):
            # an unstable simulation ends the episode; the agent sees the last real observation, no NaN
            info = {"safety": self.last_safety, "is_success": False, "unstable": True}
            return self._last_observation.copy(), 0.0, False, True, info
        self.last_safety = self._measure(qs, qds, us, energies, forces, touching, undeclared, undeclared_force)
        reward, success, failed = self._reward()
        info = {"safety": self.last_safety, "is_success": bool(success), "unstable": False, **self._task_info()}
        self._last_observation = self._observation()
        return self._last_observation.copy(), float(reward), bool(failed), False, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, height=self._size[1], width=self._size[0])
        self._renderer.update_scene(self.data, camera=self._camera())
        return self._renderer.render()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _divergence_warnings(self) -> int:
        return sum(int(self.data.warning[w].number) for w in _DIVERGENCE_WARNINGS)

    def _camera(self) -> int | str:
        return -1

    # ------------------------------------------------------------------ measurement
    def undeclared_contact(self) -> Contact:
        """Contact of the robot (``self._robot_geoms``) with any geom that is not one of the task's soft
        surfaces (``self._soft_geoms``) in the current ``self.data``: touching, and the sum of the normal
        forces [N]."""
        count = self.data.ncon
        if count == 0 or not self._robot_geoms.size:
            return NO_CONTACT
        geom1, geom2 = self.data.contact.geom1[:count], self.data.contact.geom2[:count]
        robot1, robot2 = self._is_robot_geom[geom1], self._is_robot_geom[geom2]
        other = np.where(robot1, geom2, geom1)
        indices = np.flatnonzero((robot1 != robot2) & ~self._is_soft_geom[other])
        if indices.size == 0:
            return NO_CONTACT
        wrench, force = np.zeros(6), 0.0
        for index in indices:
            mujoco.mj_contactForce(self.model, self.data, int(index), wrench)
            force += wrench[0]
        return Contact(True, float(force))

    def _measure(self, qs, qds, us, energies, forces, touching, undeclared, undeclared_force) -> SafetyInfo:
        spec = self.safety_spec
        robot = spec.robot
        points = {p: np.array([robot.position(q, p) for q in qs]) for p in self._points}
        samples = Trajectory(qs, qds, us, MappingProxyType(points), spec.physics_dt)
        worst, names = hard_violations(robot, spec.hard, samples)
        in_contact = bool(np.any(touching))
        return safety_info(
            energy=float(energies.max()),
            energy_limit=spec.E_max,
            in_contact=in_contact,
            contact_force=float(forces.max()),
            energy_in_contact=float(energies[touching].max()) if in_contact else 0.0,
            hard_violation=worst,
            violated=names,
            speed_ratio=float(np.max(np.abs(qds) / robot.qd_max)),
            torque_ratio=float(np.max(np.abs(us) / robot.tau_max)),
            undeclared_contact=bool(np.any(undeclared)),
            undeclared_force=float(undeclared_force.max()),
        )

    def _measure_still(self) -> SafetyInfo:
        q, qd = self.measured_state()
        u = self.safety_spec.law.torque(self.safety_spec.robot, q, qd, self._v)
        contact = self._contact()
        strike = self.undeclared_contact()
        energy = self.safety_spec.law.energy(self.safety_spec.robot, q, qd, self._v)
        return self._measure(
            q[None], qd[None], u[None], np.array([energy]), np.array([contact.force]), np.array([contact.touching]),
            np.array([strike.touching]), np.array([strike.force]),
        )
