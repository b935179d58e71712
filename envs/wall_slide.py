"""``cerg_gym/PandaWallSlide-v0``: the Panda presses a probe against a soft wall (paper Sec. 5.2).

Scene (robot base frame = world frame, z up, metres):

* the Panda of :mod:`cerg_gym.envs.panda_model`, bolted to the floor at the origin, holding a ball-tipped probe
  (:data:`PROBE_ROD_LENGTH`, :data:`PROBE_TIP_RADIUS`) along the hand's z axis;
* a low wall panel (a MuJoCo box, :data:`WALL_SIZE`: 0.1 m thick, 1 m wide, 0.62 m high) standing on the
  floor with its face at ``x = 0.2`` (:data:`WALL_X`). Its top (:data:`WALL_HEIGHT`) lies between the probe tip and the
  fingertips, so in the task's poses only the probe can touch it (the Panda's wrist and link 6 reach
  further forward than any point on the tool axis and would otherwise hit a full-height wall first);
* a floor, two lights and the camera ``"side"`` for ``render_mode="rgb_array"``.

The soft constraint is the paper's ``p_x <= 0.2``: the probe's ball may touch the wall face but not cross
it. The constrained point :data:`TOOL` is the ball's centre, so the :class:`HalfSpace` is
``p_x(centre) - (0.2 - PROBE_TIP_RADIUS) <= 0``, which is zero exactly at first touch whatever the
tool's orientation. The task reference ``r`` (:attr:`PandaWallSlideEnv.task_reference`) is the joint
configuration that puts the ball centre at the paper's end-effector reference ``[0.3, 0, 0.59]`` with the
probe pointing straight down, found by :func:`solve_ik` from ``Q_HOME``: the ball would be 0.12 m past
the face. The governor's soft field lets ``f(v)`` sink ``delta_s`` (1 cm) into the wall, which presses the
ball on it with about 10-20 N (the arm's Cartesian stiffness there is about 1.2e3 N/m).

The soft field acts on the ball alone, but the rest of the arm is covered too: ``wall_arm``, a
:class:`~cerg_gym.constraints.SphereBox` over spheres holding every collision geom from link 2 to the
fingers and the probe's (:func:`cerg_gym.envs.cover.sphere_cover`) against the wall's own box, is a second
soft surface, a contact sentinel: whenever any of those parts may reach the wall, Theorem 1's energy
condition ``V <= E_max`` applies as it does for the ball. The box is the wall, not its plane: at the task
pose the wrist is past the plane ``x = 0.2`` above the 0.62 m high wall, and a plane sentinel applied the
energy limit over the whole approach (free-motion energy 0.2-0.4 J where ERG's reached 2.8 J). An adversarial
campaign without the sentinel drove the hand into the wall face at 3.3 ``E_max`` (``tests/test_fuzz.py``).
The sentinel also carries the wall's declared stiffness (:data:`WALL_STIFFNESS`), so that the energy the wall
stores is counted with ``V`` (docs/contact.md, A3). The unfiltered arm, slamming into the wall, rides over
its top (the ball 0.5 mm deep in the top face while ``p_x`` is 10-12 cm past the face's plane).

Start (``reset(options={"start": ...})``): ``"nominal"`` (default) is ``r`` with joint 1 turned by
``-pi/2``, the probe at ``[0.0, -0.3, 0.59]`` in free motion, as in the paper; the arm swings towards the
wall, touches it at about ``y = -0.23`` and slides along it towards ``y = 0``. ``"distant"`` adds a fixed
offset (:data:`DISTANT_OFFSET`) to every joint, a start far from the wall and from ``r``. Either is
perturbed uniformly by ``start_noise`` [rad] per joint (default
:data:`~cerg_gym.envs.base.START_NOISE`, seeded by ``reset(seed=...)``; 0 for the paper's exact start).

Controller (``controller=``, see :class:`cerg_gym.envs.panda_base.PandaTaskEnv`): ``"joint"`` (default),
:func:`cerg_gym.envs.panda_control.panda_bounded_damping`, joint PD + gravity with Franka's joint-impedance example
gains (joint 4 damped more), each damping torque clipped, governed by the CERG; ``"joint_pd"`` unclipped; or ``"cartesian_impedance"``, the paper's ungoverned baseline
on the probe's frame (the ball centre) with the tuning :data:`IMPEDANCE` (``impedance="default"``).

Observation (19,), float64: ``q`` [rad] (7), ``qd`` [rad/s] (7), probe centre position [m] (3), wall
penetration ``s`` [m] (1, negative outside: the half-space value of the ball), normal wall force [N] (1).

Reward: ``-|p - f(r)|`` [m], the distance of the probe centre from the paper's reference point (like the
RR task); the wall keeps it at least 0.12 m away, near ``[0.18, 0, 0.59]`` at best.
Success (``info["is_success"]``): the ball touches the wall within :data:`SUCCESS_RADIUS` of
``[0.18, 0, 0.59]`` (the reference pushed back onto the wall) with the arm at rest (``|qd| < 0.05 rad/s``).
Nothing terminates the episode early; suggested time limit 1000 steps (10 s).

What the Panda tasks share is in modules of its own: the controllers (:mod:`cerg_gym.envs.panda_control`),
the tool in the governor's model (:mod:`cerg_gym.envs.panda_tool`), inverse kinematics
(:mod:`cerg_gym.envs.kinematics`), staging (:mod:`cerg_gym.envs.staging`), contact measurement
(:mod:`cerg_gym.envs.contact`), the whole-arm cover (:mod:`cerg_gym.envs.cover`) and the base class
(:mod:`cerg_gym.envs.panda_base`).
"""

from __future__ import annotations

import math
from types import MappingProxyType

import gymnasium as gym
import mujoco
import numpy as np

from cerg_gym.constraints import HalfSpace, SphereBox
from cerg_gym.errors import ConfigError
from cerg_gym.robot import PointRef
from cerg_gym.envs import panda_model as pm
from cerg_gym.envs.native import add_plant_sensors
from cerg_gym.envs.base import START_NOISE, Contact, Scene
from cerg_gym.envs.cover import keep_above, sphere_cover
from cerg_gym.envs.kinematics import home_rotation, solve_ik
from cerg_gym.envs.panda_base import PandaTaskEnv
from cerg_gym.envs.panda_control import cartesian_impedance
from cerg_gym.envs.panda_tool import panda_robot_with_tool
from cerg_gym.envs.staging import add_stage, colour_robot

SPEED_AT_REST = 0.05  # [rad/s]: |qd| below this counts as at rest
# Handbook densities [kg/m^3]: aluminium, POM (acetal).
ALUMINIUM_DENSITY = 2700.0
POM_DENSITY = 1410.0

# ---------------------------------------------------------------------------------------------- the task
# Probe: an aluminium rod (radius 5 mm) from between the fingers to a POM (acetal) ball of 40 mm diameter
# whose centre is PROBE_TIP_Z along the hand's z axis. Fingertips are 0.113 m from the hand frame
# (collision boxes of the URDF), the TCP 0.1034 m.
PROBE_ROD_RADIUS = 0.005  # [m]
PROBE_TIP_RADIUS = 0.020  # [m]
PROBE_ROD_START = 0.09  # [m] along the hand z axis (between the fingers)
PROBE_TIP_Z = 0.22  # [m] along the hand z axis
PROBE_ROD_LENGTH = PROBE_TIP_Z - PROBE_ROD_START
TOOL = PointRef(pm.HAND_FRAME, (0.0, 0.0, PROBE_TIP_Z))
TOOL_BODY = "probe"  # the MuJoCo body and the governor's tool frame (at TOOL)
WALL_X = 0.2  # [m], the paper's p_x <= 0.2
EE_REFERENCE = np.array([0.3, 0.0, 0.59])  # [m], the paper's f(r)
_EE_REFERENCE_POINT = tuple(EE_REFERENCE.tolist())
WALL_THICKNESS = 0.10  # [m]
WALL_WIDTH = 1.0  # [m], along y
WALL_HEIGHT = 0.62  # [m]: 3 cm above the ball centre at the reference, 7.7 cm below the fingertips
WALL_SIZE = (WALL_THICKNESS, WALL_WIDTH, WALL_HEIGHT)
# POM ball on a painted panel: Coulomb friction 0.3 (acetal on painted wood or steel, 0.2-0.4 in engineering
# tables); torsional and rolling friction negligible. MuJoCo takes the larger of two geoms' friction, and the
# probe's geoms keep its default 1, so the ball's contact has 1 (with which the stiffness below is measured).
WALL_FRICTION = (0.3, 0.001, 0.0001)
# MuJoCo's default soft contact, written out: time constant 20 ms, critically damped, impedance 0.9-0.95
# over the first millimetre. Measured quasi-statically on this scene (the arm's PD holding the touching pose,
# a force ramped at the ball's centre; tests/test_surface_stiffness.py), the ball's normal force per depth is
# 8.9e4 N/m at first touch, rising through the impedance's width to 1.98e5 N/m at 1 mm and constant from
# there (linear: 400 N at 2 mm, 3000 N at 15 mm), on the face and on the top alike. A stiff panel under a
# plastic ball: 75-165 times the arm's own Cartesian stiffness there (about 1.2e3 N/m), so the arm, not the
# wall, sets the contact force, and a critically damped one (no bounce). MuJoCo scales a contact's
# stiffness by the body's effective mass: at saturation it is 1 / ((1 - 0.95) * 0.02^2 s^2) times
# 1 / body_invweight0 (the probe's 3.95 kg; the contact's friction is MuJoCo's larger of the two geoms',
# the probe's default 1, with which the pyramidal cone's factor is 1). The arm's own bodies are heavier
# and meet the wall stiffer per depth: 3.9e5 N/m a finger box, 4.6e5 the hand, 4.3-6.9e5 links 7-5,
# 1.4-2.0e6 links 4-3, 1.6e8 link 2 near the shoulder (per contact).
WALL_SOLREF = (0.02, 1.0)
WALL_SOLIMP = (0.9, 0.95, 0.001, 0.5, 2.0)
# [N/m]: the wall's declared stiffness (A3 of docs/contact.md), an upper bound of the probe's measured
# 1.975e5 N/m at every depth to 15 mm (3000 N), where the rod starts to touch the face too: deeper, the pair
# gives more (2.1e5 N/m at 16.6 mm, 2.55e5 at 19.6 mm), and 1/2 k d^2 bounds what it stores to about 17 mm.
# Pressing, the unfiltered PD drove the wall at most 0.5 mm deep (up to 320 N, over several parts); thrown
# at it, the ball sinks further than its force would press it (5.6 mm at 1 m/s; from the paper's start the
# unfiltered arm slams it 17 mm in at 80-320 N, then the contact pushes it out over some 50 ms and the arm
# rides over the top, the ball 0.5 mm deep in the top face while its plane distance reads 10-12 cm).
# Declared on the sentinel, whose depth is the ball's own penetration on the face and on the top. Not an
# upper bound for the arm's heavier bodies (above), which the sentinel counts only through their spheres'
# depth.
WALL_STIFFNESS = 2.0e5
DELTA_S = 0.01  # [m]: the soft field lets f(v) sink 1 cm into the wall
# [J]: above the energy of steady pressing (1/2 F^2 / k, about 0.1 J at 10-20 N), below what the ERG brings
# into contact from the paper's start (2.6 J): the limit binds while the probe is on the wall.
E_MAX = 1.0
SUCCESS_RADIUS = 0.05  # [m]
START_TURN = -np.pi / 2  # [rad], joint 1 at the start relative to the task reference
# The distant start [rad] relative to the paper's start: the arm turned further away, elbow and wrist bent,
# 3.2 rad from r. Picked from a seeded random search for starts whose straight joint path to r keeps every
# part of the robot but the probe at least 5 cm clear of the wall (the governor knows only the ball).
DISTANT_OFFSET = np.array([-1.05, 0.7, 0.95, 0.75, -0.1, -0.7, 0.9])
# The Cartesian impedance baseline (controller="cartesian_impedance") on the probe's frame, the ball centre.
# 200 N/m (Franka's example default): the reference's pose lies 0.12 m behind the wall face, so the ball
# presses with about 24 N at rest, like the joint PD governed by the CERG (10-20 N) and a sixth of the
# unfiltered joint PD's; critically damped (on 6 kg). 10 N m/rad (Franka's default) rotationally: the start
# has the hand turned 90 degrees about the probe axis from the reference (with 30 N m/rad that turn alone
# stores 37 J and drives joint 7 past its speed limit); the probe then stays vertical on the wall (the
# friction acts at the frame's origin).
IMPEDANCE = MappingProxyType({"default": cartesian_impedance(TOOL_BODY, 200.0, 10.0)})


class PandaWallSlideEnv(PandaTaskEnv):
    """The Panda pressing a probe onto the soft wall ``p_x <= 0.2``. See the module docstring.

    Args:
        E_max: the task's contact energy limit [J] > 0.
        delta_s: depth [m] > 0 to which the governor lets the reference sink into the wall (eq. 18).
        start_noise: half-width [rad] >= 0 of a uniform perturbation of the start at reset (0: exact).
        controller, impedance, render_mode, width, height: see :class:`cerg_gym.envs.panda_base.PandaTaskEnv`
            (tunings: :data:`IMPEDANCE`).

    Attributes:
        task_reference: the paper's reference ``r`` [rad], shape (7,), read-only (IK of ``[0.3, 0, 0.59]``).
        start_configuration, distant_configuration: the two starts [rad], shape (7,), read-only.
        goal: ``f(r)`` pushed back onto the wall [m], shape (3,): where success is judged.
        wall: the soft constraint.
    """

    IMPEDANCE = IMPEDANCE
    DEFAULT_IMPEDANCE = "default"
    CAMERA = "side"

    def __init__(self, E_max: float = E_MAX, delta_s: float = DELTA_S, start_noise: float = START_NOISE, **kwargs) -> None:
        if not (np.isfinite(E_max) and E_max > 0):
            raise ConfigError(f"E_max must be a positive finite energy [J], got {E_max!r}")
        if not (np.isfinite(delta_s) and delta_s > 0):
            raise ConfigError(f"delta_s must be a positive finite depth [m], got {delta_s!r}")
        if not (np.isfinite(start_noise) and start_noise >= 0):
            raise ConfigError(f"start_noise must be >= 0 [rad], got {start_noise!r}")
        self._E_max, self._delta_s, self.start_noise = float(E_max), float(delta_s), float(start_noise)
        # no stiffness here: what the wall stores is counted once, by the sentinel wall_arm, whose spheres hold
        # the ball exactly (WALL_STIFFNESS)
        self.wall = HalfSpace(TOOL, normal=(1.0, 0.0, 0.0), offset=WALL_X - PROBE_TIP_RADIUS, scale=0.1, name="wall")
        super().__init__(**kwargs)
        robot = self.safety_spec.robot
        self.task_reference = solve_ik(robot, TOOL, EE_REFERENCE, rotation=home_rotation(robot))
        self.task_reference.setflags(write=False)
        start = self.task_reference.copy()
        start[0] += START_TURN
        self._set_starts(start, DISTANT_OFFSET)
        self._goal_point = (WALL_X - PROBE_TIP_RADIUS, float(EE_REFERENCE[1]), float(EE_REFERENCE[2]))
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(19,), dtype=np.float64)
        self.last_contact = Contact(False, 0.0)

    # ------------------------------------------------------------------ scene
    def _build(self) -> Scene:
        spec = pm.build_panda_spec()
        spec.modelname = "panda_wall_slide"
        colour_robot(spec)
        probe = spec.body(pm.HAND_FRAME).add_body(name=TOOL_BODY, pos=[0.0, 0.0, 0.0])
        probe.add_geom(
            name="probe_rod", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[PROBE_ROD_RADIUS, 0.0, 0.0],
            fromto=[0.0, 0.0, PROBE_ROD_START, 0.0, 0.0, PROBE_TIP_Z - PROBE_TIP_RADIUS],
            density=ALUMINIUM_DENSITY, rgba=[0.75, 0.75, 0.78, 1.0],
            contype=pm.ROBOT_CONTYPE, conaffinity=pm.ROBOT_CONAFFINITY,
        )
        probe.add_geom(
            name="probe_tip", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[PROBE_TIP_RADIUS, 0.0, 0.0],
            pos=[0.0, 0.0, PROBE_TIP_Z], density=POM_DENSITY, rgba=[0.85, 0.2, 0.15, 1.0],
            contype=pm.ROBOT_CONTYPE, conaffinity=pm.ROBOT_CONAFFINITY,
        )
        probe.add_site(name="probe_tip", pos=[0.0, 0.0, PROBE_TIP_Z], size=[0.004, 0.0, 0.0], rgba=[1, 1, 0, 1])
        half = np.array(WALL_SIZE) / 2
        spec.worldbody.add_geom(
            name="wall", type=mujoco.mjtGeom.mjGEOM_BOX, size=half.tolist(),
            pos=[WALL_X + half[0], 0.0, half[2]], rgba=[0.78, 0.66, 0.48, 1.0],
            friction=list(WALL_FRICTION), solref=list(WALL_SOLREF), solimp=list(WALL_SOLIMP),
        )
        add_stage(spec, self._size, self.CAMERA, camera_pos=[-0.45, -1.35, 1.05], camera_target=[0.15, -0.1, 0.5])
        add_plant_sensors(spec, pm.BASE_BODY, soft_geoms=[spec.geom("wall")])
        model = pm.compile_panda(spec)
        self._tip_site = model.site("probe_tip").id
        robot = panda_robot_with_tool(model, TOOL_BODY, tip=TOOL.offset)
        # every other part of the arm and the probe that could reach the wall itself: a contact sentinel on
        # the wall's box (module docstring); the outside of a box is not convex, so the probe is covered too
        cover = sphere_cover(model)
        spheres = sphere_cover(model, tools={TOOL_BODY: pm.HAND_FRAME})
        # what the wall stores is read at the ball's sphere alone, which holds the ball exactly: the others are
        # larger than their parts, and counted at this stiffness a sphere of the rod 0.8 mm into the box, the
        # rod itself clear, held the governor's budget over E_c for good (tests/test_fuzz.py)
        ball = tuple(i for i, (point, _) in enumerate(spheres) if point == TOOL)
        self.wall_arm = SphereBox(spheres, centre=(WALL_X + half[0], 0.0, half[2]), half_extents=tuple(half),
                                  name="wall_arm", stiffness=WALL_STIFFNESS, stiffness_spheres=ball)
        # the floor, the one other object the arm can reach: forbidden to the arm and the probe's ball (the
        # rod lies in the hull of the hand's spheres and the ball, and a plane's far side is convex)
        self.floor = keep_above(cover + ((TOOL, PROBE_TIP_RADIUS),), 0.0, "floor")
        return self._panda_scene(
            model, robot, (self.wall, self.wall_arm), self._E_max, soft_geoms=np.array([model.geom("wall").id]),
            regions=(self.floor,), delta_s=self._delta_s,
        )

    # ------------------------------------------------------------------ task hooks
    def _initial_state(self, options):
        q = self._nominal_or_distant_start(options)
        self.last_contact = Contact(False, 0.0)
        return q, np.zeros(self.safety_spec.robot.n)

    @property
    def goal(self) -> np.ndarray:
        """Where the task succeeds [m]: the reference pushed back onto the wall, where the probe's ball centre
        gets closest to f(r); shape (3,)."""
        return np.array(self._goal_point)

    def tool_position(self) -> np.ndarray:
        """World position [m] of the probe's ball centre (the constrained point); shape (3,)."""
        return self.data.site_xpos[self._tip_site].copy()

    def _observation(self):
        q, qd = self.measured_state()
        p = self.tool_position()
        penetration = self.wall.distance_of_points(p)
        return np.concatenate((q, qd, p, (penetration, self.last_contact.force)))

    def _reward(self):
        p = self.tool_position().tolist()  # Python floats: math.dist over a numpy array makes a scalar per item
        at_goal = math.dist(p, self._goal_point) < SUCCESS_RADIUS and self.last_contact.touching
        success = at_goal and math.hypot(*self.measured_state()[1].tolist()) < SPEED_AT_REST
        return -math.dist(p, _EE_REFERENCE_POINT), success, False
