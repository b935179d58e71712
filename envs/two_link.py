"""``cerg_gym/TwoLinkWall-v0``: the RR arm against a soft wall (paper Sec. 5.1).

The arm (``assets/two_link.urdf``, loaded by MuJoCo and Pinocchio alike) moves in the vertical x-z
plane from ``q0 = [pi/2, pi/5]``; the task reference ``r = [pi/4, -pi/3]`` puts the tool at
``[1.19, 0.57]``, beyond the soft wall ``p_x <= 1``. The wall is the unidirectional spring-damper of
eq. 19 in Hunt-Crossley form, ``F = max(0, K s + B s s_dot)`` along ``-x`` while ``s = p_x - 1 > 0``:
the damping grows with depth so the force is continuous at first touch and the wall never pulls. The
paper gives no ``K`` or ``B``; ``K = 2000 N/m`` (a stiff foam panel, 125 times the end-effector
controller's 16 N/m) and ``B = 2000 N s/m^2`` are this project's choice. The wall is passive with storage
``1/2 K s^2`` (the damping term only dissipates; the clamp at 0 drops stored energy without returning
it), which the soft constraint declares as its ``stiffness`` so the governor counts it with ``V``.

Controllers (``controller=``): ``"joint"``, joint PD + gravity with ``Kp = 16 N m/rad``,
``Kd = 10 N m s/rad``, joint 2's damping torque clipped at 3 N m (0.3 rad/s, :class:`BoundedDampingPD`);
``"joint_pd"``, the same PD unclipped (the paper's); ``"end_effector"``, Cartesian PD + gravity with ``kp = 16 N/m``,
``kd = 10 N m s/rad`` (the paper's gains).

Observation (8,): ``q`` [rad] (2), ``qd`` [rad/s] (2), tool position ``p_x, p_z`` [m] (2), wall
penetration ``s`` [m] (1, negative outside), wall force [N] (1).
Reward: ``-|p - f(r)|`` [m], the tool's distance to the task reference's tool position.
Success: the tool within 0.25 m of ``f(r)`` (the wall keeps it 0.19 m away at best) and at rest.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np

from cerg_gym.constraints import HalfSpace, JointSpeed, JointTorque
from cerg_gym.bounded_damping import BoundedDampingPD
from cerg_gym.controllers import EndEffectorPD, JointPD
from cerg_gym.errors import ConfigError
from cerg_gym.robot import PointRef, RobotModel
from cerg_gym.envs.base import START_NOISE, ArmContactEnv, Contact, Scene

URDF_PATH = Path(__file__).parent / "assets" / "two_link.urdf"
Q_START = np.array([np.pi / 2, np.pi / 5])
Q_TASK = np.array([np.pi / 4, -np.pi / 3])
TOOL = PointRef("tool")
WALL_X = 1.0  # [m]
PHYSICS_DT = 0.001  # [s]
FRAME_SKIP = 10  # physics steps per action: a 10 ms control step


# delta_s: 0.1 m of reference depth gives F_ss = 1.6 N with kp = 16 N/m (eq. 20). A 1.5 s horizon
# lets the slow joint-1 mode (time constant about 1 s) settle before the terminal closure. Both laws
# predict at the physics step (the chain kernel computes both), so prediction and plant coincide in free
# motion: at 2 ms the end-effector law's free-motion certificate held only to discretisation error, and a
# held v went uncertified for a few ticks before the first touch (3 in the 60 s episode, peak force 5.8 N
# against 3.1 N at 1 ms).
# No robustness margin (the paper's governor): the wall's spring energy, which it gives back after an
# impact, is counted exactly from its stiffness (the wall HalfSpace's ``stiffness``: 1/2 K s^2 is the
# storage of eq. 19's Hunt-Crossley force, whose damping only dissipates).
TWO_LINK_GOVERNOR = {
    "joint": {"delta_s": 0.1, "horizon": 1.5, "prediction_dt": PHYSICS_DT},
    "joint_pd": {"delta_s": 0.1, "horizon": 1.5, "prediction_dt": PHYSICS_DT},
    "end_effector": {"delta_s": 0.1, "horizon": 1.5, "prediction_dt": PHYSICS_DT},
}


def build_two_link_robot() -> RobotModel:
    """The governor's model of the RR arm, from the same URDF as the plant."""
    return RobotModel.from_urdf(URDF_PATH)


# The joint law's damping clip [rad/s] (BoundedDampingPD, docs/contact.md "The bounded-damping law"). Joint 2's
# plain damping worst case (kd^2 (M^-1)_22 = 890 in the torque bound's slope squared) held the contact energy
# limit at 0.09-0.10 J (its 20 N m), below the 0.175 J of pressing 0.1 m deep (E_ss): v rested at 0.062 m.
# Clipped at 1 rad/s (10 N m of its 20 in the bound's offset) the limit at the contact pose was 0.14 J and v
# rested at 0.077 m; at 0.3 rad/s (3 N m) the torque allows more than the joint's speed limit, 0.35 J, which
# binds, and v rests at delta_s. Joint 1 is not clipped: its damping is a small part of its bound (60 N m
# against |g| up to 42 N m), and a clip's kd w in the offset would cost more than it saves.
TWO_LINK_DAMPING_SPEED = (np.inf, 0.3)
CONTROLLERS = ("joint", "joint_pd", "end_effector")


def two_link_law(controller: str):
    """The controller laws for the RR arm, the paper's gains: ``"joint"`` (joint PD + gravity, its damping
    clipped at :data:`TWO_LINK_DAMPING_SPEED`), ``"joint_pd"`` (the paper's plain joint PD) or
    ``"end_effector"``."""
    if controller == "joint":
        return BoundedDampingPD(kp=16.0, kd=10.0, damping_speed=TWO_LINK_DAMPING_SPEED)
    if controller == "joint_pd":
        return JointPD(kp=16.0, kd=10.0)
    if controller == "end_effector":
        return EndEffectorPD(point=TOOL, kp=16.0, kd=10.0)
    raise ConfigError(f"controller must be one of {CONTROLLERS}, got {controller!r}")


class TwoLinkWallEnv(ArmContactEnv):
    """The RR arm reaching past a soft wall. See the module docstring for spaces and reward.

    Args:
        controller: one of :data:`CONTROLLERS` (:func:`two_link_law`).
        wall_stiffness: ``K`` [N/m] > 0; wall_damping: ``B`` [N s/m^2] >= 0.
        E_max: the task's contact energy limit [J] > 0.
        start_noise: half-width [rad] of a uniform perturbation of ``q0`` at reset (default
            :data:`~cerg_gym.envs.base.START_NOISE`; 0: the paper's start). The only reset option is
            ``start="nominal"``.
    """

    DECLARATION_SAMPLES = 0  # tested with 2000 samples instead (tests/test_declared.py)

    def __init__(
        self,
        controller: str = "joint",
        wall_stiffness: float = 2000.0,
        wall_damping: float = 2000.0,
        E_max: float = 0.5,
        start_noise: float = START_NOISE,
        **kwargs,
    ) -> None:
        if not (0 < wall_stiffness < np.inf and 0 <= wall_damping < np.inf):
            raise ConfigError(f"need K > 0 and B >= 0, got K={wall_stiffness!r}, B={wall_damping!r}")
        if controller not in TWO_LINK_GOVERNOR:
            raise ConfigError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
        if not start_noise >= 0:
            raise ConfigError(f"start_noise must be >= 0 [rad], got {start_noise!r}")
        self.controller = controller
        self.wall_stiffness, self.wall_damping = float(wall_stiffness), float(wall_damping)
        self._E_max = float(E_max)
        self.start_noise = float(start_noise)
        # the governor counts the spring energy the wall holds, 1/2 K s^2, with V (docs/contact.md)
        self.wall = HalfSpace(TOOL, normal=(1.0, 0.0, 0.0), offset=WALL_X, name="wall", stiffness=self.wall_stiffness)
        super().__init__(**kwargs)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(8,), dtype=np.float64)
        self.task_reference = Q_TASK.copy()
        self._target = self.safety_spec.robot.position(Q_TASK, TOOL)
        self._force = 0.0

    def _build(self) -> Scene:
        robot = build_two_link_robot()
        spec = mujoco.MjSpec.from_file(str(URDF_PATH))
        spec.compiler.discardvisual = False  # the URDF importer drops contype-0 geoms otherwise
        spec.option.timestep = PHYSICS_DT
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
        for joint in spec.joints:  # the paper's hinges have no stops: the URDF's +-pi bounds the actions only
            joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        link2 = spec.body("link2")
        link2.add_site(name="tool", pos=[0.5, 0, 0], size=[0.03, 0, 0], rgba=[0.9, 0.2, 0.2, 1])
        for body, length, rgba in (("link1", 1.0, [0.3, 0.4, 0.8, 1]), ("link2", 0.5, [0.3, 0.7, 0.5, 1])):
            spec.body(body).add_geom(
                type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0, length, 0, 0], size=[0.03, 0, 0],
                rgba=rgba, contype=0, conaffinity=0, mass=0,
            )
        spec.worldbody.add_geom(  # the wall is drawn; its force is eq. 19, applied in _apply_external
            type=mujoco.mjtGeom.mjGEOM_BOX, pos=[WALL_X + 0.05, 0, 0.5], size=[0.05, 0.3, 1.2],
            rgba=[0.8, 0.6, 0.3, 0.5], contype=0, conaffinity=0,
        )
        spec.worldbody.add_camera(name="side", pos=[0.4, -3.6, 0.5], xyaxes=[1, 0, 0, 0, 0, 1])
        spec.worldbody.add_light(pos=[0.4, -3.0, 3.0], dir=[0, 0.6, -0.8], diffuse=[0.8, 0.8, 0.8])
        spec.worldbody.add_geom(  # backdrop behind the plane of motion, for contrast
            type=mujoco.mjtGeom.mjGEOM_PLANE, pos=[0.4, 0.5, 0.5], quat=[0.7071068, 0.7071068, 0, 0],
            size=[3, 3, 0.1], rgba=[0.92, 0.92, 0.92, 1], contype=0, conaffinity=0,
        )
        for joint, limit in zip(robot.joint_names, robot.tau_max):
            spec.add_actuator(name=joint, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                              ctrllimited=True, ctrlrange=[-limit, limit])
        model = spec.compile()
        self._tool_site = model.site("tool").id
        return Scene(
            model=model,
            data=mujoco.MjData(model),
            robot=robot,
            law=two_link_law(self.controller),
            hard=(JointSpeed(), JointTorque()),
            soft=(self.wall,),
            E_max=self._E_max,
            frame_skip=FRAME_SKIP,
            governor_defaults=TWO_LINK_GOVERNOR[self.controller],
        )

    def _tool_state(self) -> tuple[np.ndarray, np.ndarray]:
        jacobian = np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, self.data, jacobian, None, self._tool_site)
        return self.data.site_xpos[self._tool_site].copy(), jacobian

    def _wall_force(self) -> tuple[float, np.ndarray]:
        """Eq. 19 at the current state: the force magnitude [N] and the tool Jacobian (3, nv). The env keeps
        ``data``'s position stage current between physics steps (``mj_step1``), so the site and its Jacobian
        are the current state's."""
        position, jacobian = self._tool_state()
        depth = position[0] - WALL_X
        if depth <= 0:
            return 0.0, jacobian
        depth_rate = jacobian[0] @ self.data.qvel
        return max(0.0, self.wall_stiffness * depth + self.wall_damping * depth * depth_rate), jacobian

    def _apply_external(self) -> None:
        force, jacobian = self._wall_force()
        self._force = force
        self.data.qfrc_applied[:] = jacobian.T @ np.array([-force, 0.0, 0.0])

    def _contact(self) -> Contact:
        depth = self.data.site_xpos[self._tool_site][0] - WALL_X
        return Contact(touching=bool(depth > 0), force=self._force if depth > 0 else 0.0)

    def _initial_state(self, options):
        self._start_name(options, allowed=("nominal",))
        noise = self.np_random.uniform(-self.start_noise, self.start_noise, size=2) if self.start_noise else 0.0
        self._force = 0.0
        self.data.qfrc_applied[:] = 0.0
        return Q_START + noise, np.zeros(2)

    def _observation(self):
        q, qd = self.measured_state()
        p = self.data.site_xpos[self._tool_site]
        return np.concatenate([q, qd, [p[0], p[2], p[0] - WALL_X, self._force]])

    def _reward(self):
        p = self.data.site_xpos[self._tool_site]
        distance = float(np.linalg.norm(p - self._target))
        _, qd = self.measured_state()
        success = distance < 0.25 and float(np.linalg.norm(qd)) < 0.05
        return -distance, success, False

    def _camera(self):
        return "side"
