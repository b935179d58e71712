"""The shared machinery of the contact tasks: a MuJoCo plant driven by the governor's controller law.

Modelled on Gymnasium's ``MujocoEnv``: a subclass builds its scene once (``_build`` returns a
:class:`Scene`), the control step is derived from the physics step and ``frame_skip``, and the arm's state
is set through the public :meth:`ArmContactEnv.set_state`.

Every task is an arm whose action is the joint reference ``v`` of its controller law. An env step runs on
one of two paths with the same physics and the same measurement (docs/design.md §5):

* the native plant (:mod:`cerg_gym.envs.native`), where the scene compiled its sensors and the law has a
  native form (``GovernedLaw.native_form``: ``JointPD``, ``BoundedDampingPD``): the law and its gravity compensation are MuJoCo's actuators, the env step is one
  ``mujoco.rollout``, and the measurement reads sensors, with no Python per physics step;
* the Python path otherwise (another law, such as the impedance baseline, or a task with forces of its own):
  at each physics step the law computes the torque from the measured state (with the governor's Pinocchio
  model for gravity, as a real controller would), the plant saturates it at the torque limits, and MuJoCo
  steps as ``mj_step`` split in its two halves: ``mj_step2`` (actuation, constraint forces, integration)
  with the torque of the current state, the contacts and their forces read, then ``mj_step1`` (kinematics,
  mass matrix, collisions) of the new state, which :class:`cerg_gym.envs.plant.PlantRecorder` records and
  the next torque reads. The result is ``mj_step``'s (MuJoCo documents the split as equivalent for the
  Euler integrator the tasks use).

Either way ``info["safety"]`` is what docs/design.md §6 defines, measured on the plant itself over the
step's physics steps, and between env steps ``data``'s position and velocity stages are current:
observations read the state they observe.

A task subclass builds its scene and says what reward and success mean; it reads the soft contact of the
last physics step as ``last_contact`` and each physics step in its ``_physics_steps`` hook.

The scene a task builds is :class:`~cerg_gym.envs.scene.Scene`, an env step's physics and measurement on
either path the base :class:`~cerg_gym.envs.plant_step.PlantStep`; both names are importable from here too.
"""

from __future__ import annotations

import warnings
from abc import abstractmethod
from dataclasses import replace
from typing import ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from cerg_gym.checks import check_action
from cerg_gym.errors import ConfigError, InputError
from cerg_gym.envs.arm import DeclarationWarning, check_declarations, check_plant
from cerg_gym.envs.contact import Contact, SurfaceContact, geom_mask
from cerg_gym.registry import native_plant_law
from cerg_gym.envs.native import NativePlant, NativeSteps
from cerg_gym.envs.plant import PlantRecorder, TrackedSteps, as_slice
from cerg_gym.envs.plant_sensors import has_plant_sensors, python_path_plant
from cerg_gym.envs.plant_step import PlantStep
from cerg_gym.envs.scene import Scene
from cerg_gym.spec import SafetySpec


_DIVERGENCE_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQPOS)
_DIVERGENCE_INDEX = tuple(int(w) for w in _DIVERGENCE_WARNINGS)


# Every task's reset option ``start``: its nominal start or a distant one (a task may have only the first).
START_MODES = ("nominal", "distant")
# Default half-width [rad] of the uniform perturbation of every joint of the start, seeded by reset(seed=...):
# two seeds give two episodes. 0 gives the paper's exact starts.
START_NOISE = 0.02


class ArmContactEnv(PlantStep, gym.Env):
    """Base of the tasks. Subclasses return their :class:`Scene` from ``_build`` and implement the task
    hooks below. Any robot contact with an object the task did not declare soft (a hard region such as a
    table, or anything nobody declared) is measured as ``undeclared_contact`` and counts as a hard
    violation.

    Args:
        render_mode: ``None`` or ``"rgb_array"`` (offscreen; ``MUJOCO_GL=egl`` on a headless machine).
        width, height: rendered image size [px].
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}
    # configurations cerg_gym.envs.arm.check_declarations samples when the env is built (0: not checked); a
    # task of this package sets 0, its declarations being tested with 2000 samples (tests/test_declared.py)
    DECLARATION_SAMPLES: ClassVar[int] = 300

    def __init__(self, *, render_mode: str | None = None, width: int = 480, height: int = 360) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ConfigError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self._size = (int(width), int(height))
        self._renderer: mujoco.Renderer | None = None
        scene = self._build()
        self.model, self.data, self.frame_skip = scene.model, scene.data, scene.frame_skip
        self._warning_counts = self.data.warning.number  # a view of the data's warning counters
        check_plant(scene.model, scene.robot)  # ModelError naming what differs from the governor's model
        self._robot_geoms = np.asarray(scene.robot_geoms, dtype=np.int64)
        self._soft_geoms = np.asarray(scene.soft_geoms, dtype=np.int64)
        self._safety_spec = spec = scene.safety_spec()
        model = self.model
        self.metadata = {**self.metadata, "render_fps": round(1.0 / spec.control_dt)}
        robot = spec.robot
        joint_ids = [model.joint(name).id for name in robot.joint_names]
        self._qpos_index = np.array([model.jnt_qposadr[j] for j in joint_ids])
        self._qvel_index = np.array([model.jnt_dofadr[j] for j in joint_ids])
        # the arm's coordinates as slices of the data's own arrays where they are consecutive (they are on
        # every arm here): a slice and a copy cost less than gathering by index, and measured_state runs
        # several times per step
        self._qpos_view, self._qvel_view = self.data.qpos, self.data.qvel
        self._qpos_at, self._qvel_at = as_slice(self._qpos_index), as_slice(self._qvel_index)
        self._points = spec.points
        self._recorder = PlantRecorder(model, robot, self._points, capacity=self.frame_skip)
        if model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:
            raise ConfigError("the tasks step MuJoCo as mj_step2 + mj_step1, which the RK4 integrator does not allow")
        # the state mj_step1 was last run on: a step that finds data changed (a test or a user writing qpos
        # directly) runs it again, so a physics step never reads another state's kinematics
        self._stepped_qpos, self._stepped_qvel = np.empty(0), np.empty(0)
        self.action_space = gym.spaces.Box(robot.q_lower.copy(), robot.q_upper.copy(), dtype=np.float64)
        self._v = np.zeros(robot.n)
        self.last_safety: dict = {}
        # the task's own contact with its soft surfaces (its _contact reads it); any other robot contact is undeclared
        self._soft_contact = SurfaceContact(model, self._soft_geoms, self._robot_geoms)
        others = np.flatnonzero(~geom_mask(model, self._robot_geoms) & ~geom_mask(model, self._soft_geoms))
        self._undeclared = SurfaceContact(model, others, self._robot_geoms)  # the same measure, other geoms
        pairs = {name: SurfaceContact(model, np.asarray(second), np.asarray(first))
                 for name, (first, second) in scene.contact_pairs.items()}
        self._tracked = TrackedSteps(scene.tracked_bodies, pairs, self.frame_skip)
        self._samples = self._recorder
        self.last_contact = Contact(False, 0.0)
        # the native plant (one rollout per env step) where the scene compiled its sensors, built once per spec
        # whose law it runs (cerg_gym.registry.native_plant_law); used when the task adds no Python forces or
        # contact model of its own
        self._sensed = has_plant_sensors(model)
        if self._sensed and set(pairs) != set(NativePlant.sensed_pairs(model)):
            raise ConfigError(f"the scene's contact pairs {sorted(pairs)} are not those its plant sensors "
                              f"measure {sorted(NativePlant.sensed_pairs(model))}")
        self._undeclared_geoms = others
        self._native = self._native_plant_for(spec)
        self._native_on = False
        self.native_plant = self.native_plant_available
        self._hard_meter = None  # (spec, HardConstraintMeter of its hard constraints), built on first use
        if self.DECLARATION_SAMPLES:
            problems = check_declarations(self, samples=self.DECLARATION_SAMPLES)
            if problems:
                warnings.warn(DeclarationWarning(
                    f"{type(self).__name__}: {len(problems)} contact(s) the governor cannot see, e.g. {problems[0]}; "
                    "declare the surface over the whole arm (a SphereHalfSpace sentinel over "
                    "cerg_gym.envs.cover.sphere_cover) or the object as a forbidden region "
                    "(cerg_gym.envs.cover.keep_above)"), stacklevel=2)

    # ------------------------------------------------------------------ task hooks
    @abstractmethod
    def _build(self) -> Scene:
        """The task's plant and what the filter must know of it."""

    @abstractmethod
    def _initial_state(self, options: dict) -> tuple[np.ndarray, np.ndarray]:
        """Start configuration and speed of the arm (using ``self.np_random``); also place objects."""

    def _contact(self) -> Contact:
        """Contact with the soft surfaces in the current ``self.data`` (after ``mj_step2``): MuJoCo's contacts
        of the robot's geoms with the soft geoms. A task with another contact model (the RR's wall force)
        overrides it, and then runs on the Python path."""
        return self._soft_contact(self.data)

    def _physics_steps(self, steps: TrackedSteps | NativeSteps) -> None:
        """What the task does with each physics step of an env step, after the step (the wipe clears the
        markers its pad pressed on): ``steps.pose(body)`` of a tracked body and ``steps.pair(name)`` of a
        contact pair, arrays over the physics steps; ``self.last_contact`` is the soft contact of the last."""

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

    def _start_name(self, options: dict, allowed: tuple[str, ...] = START_MODES, default: str = "nominal") -> str:
        """The reset option ``start`` (``default`` when absent), checked: an unknown option or start is an
        :class:`InputError` naming it and what the task has."""
        unknown = sorted(set(options) - {"start"})
        if unknown:
            raise InputError(f"unknown reset options {unknown}; the only one is 'start' in {allowed}")
        start = options.get("start", default)
        if start not in allowed:
            raise InputError(f"reset option start must be one of {allowed} for {type(self).__name__}, got {start!r}")
        return start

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
        self.native_plant = False  # the old spec's plant gives the motors back before the new one is built
        self._safety_spec = spec
        if spec.points != self._points:  # measure the new spec's points (a constraint on another point)
            self._points = spec.points
            self._samples = self._recorder = PlantRecorder(self.model, spec.robot, self._points,
                                                           capacity=self.frame_skip)
        self._native = self._native_plant_for(spec)
        self.native_plant = self.native_plant_available

    def set_energy_limit(self, E_max: float) -> None:
        """Make ``E_max`` [J] the task's contact energy limit: its spec's, the one owner of the limit, so that
        ``info["safety"]`` and ``cost`` measure against it and a filter built afterwards enforces it (a
        wrapper given its own limit sets it here). The plant and the native plant are unchanged."""
        self._safety_spec = replace(self._safety_spec, E_max=E_max)  # SafetySpec checks the value

    def _native_plant_for(self, spec: SafetySpec) -> NativePlant | None:
        """The native plant of ``spec`` (its robot and law, fixed for the plant's life), or ``None`` where the
        scene has no plant sensors or the native plant cannot run the law."""
        if not (self._sensed and native_plant_law(spec.law)):
            return None
        return NativePlant(self.model, self.data, spec.robot, spec.law, self._points, self._soft_geoms,
                           self._undeclared_geoms, capacity=self.frame_skip)

    @property
    def native_plant_available(self) -> bool:
        """Whether the native plant can run this env now: the scene compiled its sensors, the native plant runs
        the plant's law (:func:`cerg_gym.registry.native_plant_law`), and the task adds no Python forces or
        contact model of its own."""
        return (self._native is not None
                and type(self)._apply_external is ArmContactEnv._apply_external
                and type(self)._contact is ArmContactEnv._contact)

    @property
    def native_plant(self) -> bool:
        """Whether env steps run on the native plant (:mod:`cerg_gym.envs.native`: the law as MuJoCo actuators,
        one ``mujoco.rollout`` per env step, sensors) rather than the Python path; the same physics and
        measurement either way (tests/test_plant_measurement.py)."""
        return self._native_on

    @native_plant.setter
    def native_plant(self, on: bool) -> None:
        if on and not self.native_plant_available:
            reason = native_plant_law(self._safety_spec.law).reason
            raise ConfigError(f"{type(self).__name__} cannot run on the native plant: it needs the scene's plant "
                              f"sensors (cerg_gym.envs.native.add_plant_sensors), a law it runs"
                              f"{f' ({reason})' if reason else ''} and no task forces or contact model")
        native = self._native
        if native is not None:
            if on:
                native.enable()
            else:
                native.disable()
            # MuJoCo computes the sensors at every step: only the native plant reads them
            sensors = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
            self.model.opt.disableflags = (self.model.opt.disableflags & ~sensors) if on else (
                self.model.opt.disableflags | sensors)
        elif self._sensed:  # a law the native plant does not run: the scene as the Python path steps it
            python_path_plant(self.model, self._safety_spec.robot)
        self._native_on = bool(on)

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
        self._stepped_qpos, self._stepped_qvel = self.data.qpos.copy(), self.data.qvel.copy()

    @property
    def robot_geoms(self) -> np.ndarray:
        """Ids of the robot's (and its tool's) MuJoCo geoms; shape (k,), a copy (empty: no MuJoCo contact)."""
        return self._robot_geoms.copy()

    @property
    def soft_geoms(self) -> np.ndarray:
        """Ids of the geoms of the declared soft surfaces; shape (m,), a copy."""
        return self._soft_geoms.copy()

    @property
    def arm_qpos_indices(self) -> np.ndarray:
        """MuJoCo's ``qpos`` indices of the arm's joints, in the robot model's joint order; shape (n,), a copy."""
        return self._qpos_index.copy()

    @property
    def arm_dof_indices(self) -> np.ndarray:
        """MuJoCo's dof indices of the arm's joints (into ``qvel`` and the ``dof_*`` arrays), in the robot
        model's joint order; shape (n,), a copy."""
        return self._qvel_index.copy()

    def measured_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions [rad] and speeds [rad/s] of the arm; shapes (n,), (n,)."""
        return self._qpos_view[self._qpos_at].copy(), self._qvel_view[self._qvel_at].copy()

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
        return self._last_observation.copy(), {"safety": self.last_safety, "cost": self.last_safety["cost"]}

    def step(self, action):
        v = check_action(action, self.action_space.shape)
        self._v = v
        diverged_before = self._divergence_warnings()
        if self.native_plant:
            us, forces, touching, undeclared, undeclared_force = self._advance_native(v)
        else:
            us, forces, touching, undeclared, undeclared_force = self._advance_python(v)
        samples = self._samples
        # MuJoCo resets a diverged state to qpos0 and counts a warning: that step is no physics either
        diverged = self._divergence_warnings() > diverged_before
        count = samples.count
        if samples.reduced:  # the native plant's compiled pass checked every value
            finite = samples.finite
        else:
            finite = (np.all(np.isfinite(samples.q[:count])) and np.all(np.isfinite(samples.qd[:count]))
                      and np.all(np.isfinite(us)))
        if diverged or not finite:
            # an unstable simulation ends the episode; the agent sees the last real observation, no NaN
            info = {"safety": self.last_safety, "cost": self.last_safety["cost"], "is_success": False, "unstable": True}
            return self._last_observation.copy(), 0.0, False, True, info
        self.last_safety = self._measure(us, forces, touching, undeclared, undeclared_force)
        reward, success, failed = self._reward()
        # "cost" at the top, where Safety-Gymnasium's Gymnasium-compatible API and cost-aware RL code read it
        info = {"safety": self.last_safety, "cost": self.last_safety["cost"], "is_success": bool(success),
                "unstable": False, **self._task_info()}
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
        counts, (acceleration, velocity, position) = self._warning_counts, _DIVERGENCE_INDEX
        return int(counts[acceleration]) + int(counts[velocity]) + int(counts[position])

    def _camera(self) -> int | str:
        return -1
