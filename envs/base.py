"""The shared machinery of the contact tasks: a MuJoCo plant driven by the governor's controller law.

Every task is an arm whose action is the joint reference ``v`` of its controller law. At each physics
step the law computes the torque from the measured state (with the governor's Pinocchio model for
gravity, as a real controller would), the plant saturates it at the torque limits, and MuJoCo steps.
Over the physics steps of one env step the env measures what DESIGN §4 asks for ``info["safety"]``.

A task subclass builds its scene and says what contact, reward and success mean.
"""

from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass
from types import MappingProxyType

import gymnasium as gym
import mujoco
import numpy as np

from cerg_gym.errors import ConfigError, InputError
from cerg_gym.metrics import hard_violations, safety_info
from cerg_gym.prediction import Trajectory
from cerg_gym.spec import SafetySpec


_DIVERGENCE_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQPOS)


@dataclass(frozen=True)
class Contact:
    """Contact with the task's soft surfaces during one physics step: ``force`` [N] is the normal
    force the surface exerts on the robot (0 when not touching)."""

    touching: bool
    force: float


NO_CONTACT = Contact(False, 0.0)


class ArmContactEnv(gym.Env):
    """Base of the tasks. Subclasses set ``self.model``, ``self.data`` and ``self._safety_spec`` in
    ``_build`` and implement the task hooks below; a task whose robot touches MuJoCo geoms also sets
    ``self._robot_geoms`` (the robot's and its tool's geom ids) and ``self._soft_geoms`` (those of its
    soft surfaces). Any other contact of the robot, with an object the task did not declare soft (a
    hard region such as a table, or anything nobody declared), is measured as ``undeclared_contact``
    and counts as a hard violation.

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
        self._robot_geoms = np.zeros(0, dtype=np.int64)
        self._soft_geoms = np.zeros(0, dtype=np.int64)
        self._build()
        spec = self.safety_spec
        model = self.model
        if abs(model.opt.timestep - spec.physics_dt) > 1e-12:
            raise ConfigError(f"physics step {model.opt.timestep} differs from the spec's {spec.physics_dt}")
        ratio = spec.control_dt / spec.physics_dt
        if abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError(f"control_dt {spec.control_dt} is not a whole multiple of the physics step")
        self.frame_skip = round(ratio)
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
    def _build(self) -> None:
        """Create ``self.model``, ``self.data`` and ``self._safety_spec``."""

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

    def scripted_policy(self):
        """A callable ``obs -> joint reference`` reaching the paper's references for this task."""
        raise NotImplementedError(f"{type(self).__name__} has no scripted policy")

    def _apply_external(self) -> None:
        """Forces not modelled by MuJoCo contacts (the RR wall); called before every physics step."""

    # ------------------------------------------------------------------ public state
    @property
    def safety_spec(self) -> SafetySpec:
        """What the filter needs to know about this task (DESIGN §4)."""
        return self._safety_spec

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
        self.data.qpos[self._qpos_index] = q
        self.data.qvel[self._qvel_index] = qd
        mujoco.mj_forward(self.model, self.data)
        self._v = np.array(q, dtype=float)
        self.last_safety = self._measure_still()
        self._last_observation = self._observation()
        return self._last_observation.copy(), {"safety": self.last_safety}

    def step(self, action):
        v = self._check_action(action)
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
            self.last_safety = {**self.last_safety, "unstable": True}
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
    def _check_action(self, action) -> np.ndarray:
        array = np.asarray(action)
        if array.shape != self.action_space.shape:
            raise InputError(f"action must have shape {self.action_space.shape}, got shape {array.shape}: {action!r}")
        if not np.issubdtype(array.dtype, np.number) or np.issubdtype(array.dtype, np.complexfloating):
            raise InputError(f"action must be a real numeric array, got dtype {array.dtype}")
        array = array.astype(float)
        if not np.all(np.isfinite(array)):
            raise InputError(f"action must be finite, got {array}")
        return array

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

    def _measure(self, qs, qds, us, energies, forces, touching, undeclared, undeclared_force) -> dict:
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

    def _measure_still(self) -> dict:
        q, qd = self.measured_state()
        u = self.safety_spec.law.torque(self.safety_spec.robot, q, qd, self._v)
        contact = self._contact()
        strike = self.undeclared_contact()
        energy = self.safety_spec.law.energy(self.safety_spec.robot, q, qd, self._v)
        return self._measure(
            q[None], qd[None], u[None], np.array([energy]), np.array([contact.force]), np.array([contact.touching]),
            np.array([strike.touching]), np.array([strike.force]),
        )
