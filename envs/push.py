"""``cerg_gym/PandaPush-v0``: the Panda pushes a Jenga tower along a table (paper Sec. 5.3, "Pushing").

The task reproduces the paper's energy-sensitive experiment: push a stacked Jenga tower a set distance
along the table without toppling it. The robot-facing face of the tower is the soft surface; the
closed-loop energy allowed while touching it is ``E_max``.

Scene (world frame: the robot base at the origin, ``x`` forward, ``z`` up; all lengths in metres)
-----------------------------------------------------------------------------------------------
Built by :mod:`cerg_gym.envs.push_scene`.

* Table: top at ``z = 0`` (the height of the robot's mounting flange), 0.75 m above the floor.
* Tower: ``levels`` levels of three blocks, alternating orientation, centred at ``TOWER_XY``. Level 1
  (the bottom) and every odd level lie across the push direction (long axis along ``y``); even levels
  lie along it. Blocks are real Jenga blocks: 1.5 x 2.5 x 7.5 cm, hardwood of density 650 kg/m^3
  (18.3 g each; the 12-level default tower weighs 0.66 kg), each a MuJoCo box geom on its own free
  joint. Neighbouring blocks of a level are ``BLOCK_GAP`` apart (real blocks are not all the same size,
  so they do not touch side by side).
* Pusher: a massless rigid rod (capsule, radius ``ROD_RADIUS``) along the flange's ``z`` axis ending in a
  sphere of radius ``PUSHER_RADIUS`` whose centre is ``PUSHER_LENGTH`` beyond the flange: the point
  :data:`PUSHER`, and the origin of the governor's tool frame ``"pusher"``
  (:func:`cerg_gym.envs.panda_tool.panda_robot_with_tool`, a massless link: the arm's ``M`` and ``g`` are the
  bare Panda's; a 3D-printed or carbon rod of a few grams would shift gravity by < 0.05 N m). During the push the
  rod points ``PUSH_PITCH`` below the horizontal, like a cue, so the hand stays clear of the table and the
  tower; whatever the rod's angle, the sphere meets the vertical face with a horizontal normal.

Contact parameters (documented choices, not fitted to an outcome)
-----------------------------------------------------------------
* Friction (``condim = 3``: sliding friction): block on block ``WOOD_FRICTION = 0.4``
  (wood on wood, 0.3-0.5); block on table ``TABLE_FRICTION = 0.25`` (a smooth laminated table top; the
  table geom has contact ``priority`` so its value, not MuJoCo's default maximum, applies); pusher on
  block ``PUSHER_FRICTION = 0.3`` (a hard plastic tip, also by ``priority``).
* Why the table is smoother than the blocks: pushing level ``k`` of ``N`` moves the *whole* tower only
  if no interface above the table slips first, i.e. ``mu_table / mu_wood < (N - k + 1) / N``
  (quasi-static; the weight above an interface presses it). With equal friction everywhere any push
  above level 1 shears the tower, so the task could not be done. The defaults give
  ``0.25 / 0.4 = 0.63 < 10 / 12``. Quasi-static tipping needs ``mu_table h > d / 2`` (push height
  ``h``, footprint ``d = 7.5 cm``): ``0.25 * 3.75 cm`` is far below ``3.75 cm``. So a slow push
  slides the tower; a fast one (an impact) can topple it, which is the paper's point.
* Friction cones: elliptic, ``impratio = 10``. MuJoCo's default pyramidal cones let the interfaces under
  a pushed level creep although Coulomb friction holds them: pushing level 3 at 5 cm/s for 6 cm left
  the bottom level 16 mm behind the top (a shear this geometry forbids); elliptic cones with friction
  ten times stiffer than the normal direction cut the lag to 2-3 mm.
* Stiffness: ``solref = (0.005, 1)`` (5 ms time constant, critically damped; five physics steps, above
  MuJoCo's 2-step minimum) and ``solimp = (0.95, 0.99, 0.001)``: wood is stiff, and with the default
  ``(0.02, 1)`` a 12-level tower sinks 4.5 mm under its own weight; these keep it to 0.2 mm. MuJoCo scales
  a contact's stiffness by the effective mass of its bodies, and a block weighs 18 g: the pusher on a block
  gives 1.34e4 N/m at first touch (measured quasi-statically, tests/test_surface_stiffness.py), by MuJoCo's
  formula about 7.3e4 N/m from 1 mm on (not reached: the tower moves first). Pressed slowly, the tower
  creeps on MuJoCo's soft friction (17 um in 0.6 s at 0.14 N, 0.5 mm at 0.8 N).
* The physics step is 1 ms (semi-implicit Euler, as the arm); a standing tower stays put at this step
  (tests/test_panda_push.py checks 3 s untouched, with and without sleeping).

Soft surface and its limitation
-------------------------------
The soft constraint is :class:`cerg_gym.constraints.HalfSpace` ``s(q) = x_pusher(q) - x_contact <= 0``
with normal ``+x`` (pointing into the tower), where ``x_contact`` is the sphere centre's ``x`` when it
touches the tower's *initial* near face. The governor's constraints are frozen, so the plane stays at the
initial face while the tower moves away. This is conservative: the tower can only be pushed away from the
robot, so every real contact has ``s >= 0``; the price is that after a push of ``d`` the governor counts
the whole gap ``0 <= s <= d`` as contact (the energy limit applies there too), and the soft field's depth
``delta_s`` must exceed the push distance (the default is ``push_distance + 0.02 m``) or ``v`` could not
follow the tower. The force that pressing against an immovable face could build is then bounded by
``E_max``, not by ``delta_s``: ``V <= E_max`` caps the spring energy ``1/2 F^2 / k``.

The face is declared without a ``stiffness``: its ``s`` is measured from the face where it started, so once
the tower has moved ``1/2 k s^2`` would count the push distance, not a penetration. What the tower stores is
small because the force on it is: the tower slides rather than letting the pusher build force, and the
governed push presses with at most 1.9 N (0.13 mm deep), which the pusher's contact (1.34e4 N/m at first
touch, stiffer deeper) stores as at most ``F^2 / (2 k)`` = 0.13 mJ, 0.4 % of ``E_max``. The tower's
rocking, a gravity storage no stiffness describes, gives back up to 0.13 % of ``W``
(``tests/test_contact.py``).

The soft field acts on the pusher sphere alone; the rest of the arm is covered by ``tower_arm``, a
:class:`~cerg_gym.constraints.SphereBox` contact sentinel over spheres holding every collision geom from
link 2 to the fingers and the rod (:func:`cerg_gym.envs.cover.sphere_cover`) against the box the tower
stays in (:data:`TOWER_REGION_DEPTH`, :data:`TOWER_REGION_HALF_WIDTH`; from the near face on, one block
above the top): whenever any of those parts may reach it (the hand coming down on the tower's top, say),
the energy condition applies as for the pusher. The box, not the face's infinite plane: the hand's
spheres (up to 5.7 cm radius) are past that plane, above the tower, while the pusher is still
centimetres away, and with a plane sentinel the approach ran under the energy limit (from the distant start
the pusher did not touch in 1000 steps). Assumption: the tower stays in the box (it is pushed away from the
robot; a tower fallen sideways still lies in it).

Controller and constraints
--------------------------
``controller="joint"`` (default; see :class:`cerg_gym.envs.panda_base.PandaTaskEnv`): joint PD + gravity (paper
eq. 4), each damping torque clipped (``panda_bounded_damping``; ``"joint_pd"`` unclipped), with Franka's
joint-impedance example gains, :data:`cerg_gym.envs.panda_control.PANDA_KP` and ``PANDA_KD``
(``Kp = [600, 600, 600, 600, 250, 150, 50] N m/rad``, ``Kd = [50, 50, 50, 50, 20, 20, 10] N m s/rad``;
the damping and step-size analysis is there). The governor predicts at the plant's 1 ms step over the Panda
tasks' 0.6 s horizon (:data:`cerg_gym.envs.panda_control.PANDA_GOVERNOR_DEFAULTS`: three time constants of the slowest
closed-loop pole, joint 7 at about 5 1/s; at 2 ms the pusher path differed from the plant's by 1.4 mm
after a hard 0.6 s transient).
``controller="cartesian_impedance"``: the paper's ungoverned baseline on the pusher frame, with one of the
two tunings of :data:`IMPEDANCE` selected by ``impedance=``: ``"gentle"`` (default), tuned for gentle
pushing, or ``"slow"``, a slower tuning (the paper: the gentle one violates joint speed limits from distant
starts; the slower one fails to transition smoothly and topples the tower).
Hard constraints: joint range, joint speed and actuator torque (Franka's published limits).

Observation (23,), float64
--------------------------
``q`` [rad] (7), ``qd`` [rad/s] (7), pusher sphere centre [m] (3, world), tower displacement: the mean
block position minus its value at reset [m] (3), tilt of the top level's middle block from vertical [rad]
(1), block separation: the largest horizontal offset of a block from where the tower's mean motion
would have taken it [m] (1), robot-tower normal force [N] (1: the sum over the contacts of any robot geom
with any block, in the last physics step). Positions are read from ``qpos``, so the whole vector describes
the state at the end of the step.

Reward (per step; ``d`` the tower's displacement along ``+x``, ``D`` the push distance)
-----------------------------------------------------------------------------------------
``2 clip(d / D, 0, 1) - min(|p - c| / 0.1 m, 1) - tilt / tilt_limit + 1[success] - 10 [failed]``,
where ``p`` is the pusher point and ``c`` the point where it touches the tower's *current* near face at
the push height: progress, a reaching term that vanishes in contact, a tilt penalty, and a bonus or a
penalty at the end states. Success: ``d >= D`` with the tower standing. Failure (``terminated``): the top
block tilts more than ``tilt_limit`` (toppling; the tipping angle of a 12-level tower is 23 degrees) or a
block is more than ``separation_limit`` out of place (the tower sheared or a block was pushed out).

Start states (``reset(options={"start": ...})``, default the constructor's ``start``)
------------------------------------------------------------------------------------
``"nominal"``: Franka's ready pose :data:`cerg_gym.envs.panda_model.Q_HOME`; ``"distant"``: :data:`Q_DISTANT`,
the arm turned 110 degrees away from the tower, from which an unfiltered controller has a long way to go (the
paper's impedance controller violated joint speed limits from such starts). Either is perturbed uniformly by
``start_noise`` rad per joint (default :data:`~cerg_gym.envs.base.START_NOISE`). Blocks get a uniform horizontal jitter of
``block_jitter`` m. All randomness comes from ``self.np_random``.

:class:`cerg_gym.envs.policies.push.ScriptedPushPolicy` (``cerg_gym.envs.policies.scripted_policy(env)``)
turns Cartesian waypoints into joint references with :func:`~cerg_gym.envs.kinematics.solve_ik`: approach
the face, push *through* it (the reference lies beyond the face, so the arm pushes), then back off.
"""

from __future__ import annotations

import math
from types import MappingProxyType

import gymnasium as gym
import numpy as np

from cerg_gym.constraints import HalfSpace, SphereBox
from cerg_gym.errors import ConfigError
from cerg_gym.envs import panda_model as pm
from cerg_gym.envs.base import START_MODES, START_NOISE, Scene
from cerg_gym.envs.kinematics import START_MARGIN
from cerg_gym.envs.tower import BLOCK_GAP, BLOCK_HEIGHT, BLOCK_WIDTH, TowerState, block_layout
from cerg_gym.envs.cover import keep_above, sphere_cover
from cerg_gym.envs.panda_base import PandaTaskEnv
from cerg_gym.envs.panda_control import cartesian_impedance
from cerg_gym.envs.panda_tool import panda_robot_with_tool
# the scene (its constants, push_spec), its public names importable from here too
from cerg_gym.envs.push_scene import (  # noqa: F401
    CONTACT_SOLIMP, CONTACT_SOLREF, IMPRATIO, PUSHER, PUSHER_FRICTION, PUSHER_LENGTH, PUSHER_RADIUS, ROD_RADIUS,
    SLEEP_TOLERANCE, TABLE_CENTRE_X, TABLE_FRICTION, TABLE_HEIGHT, TABLE_SIZE, TABLE_TOP, TOOL_BODY, TOWER_XY,
    push_spec,
)

# ---------------------------------------------------------------------------------------------- the push
PUSH_PITCH = np.radians(70.0)  # [rad], the rod's angle below the horizontal while pushing
# The box the tower stays in, the sentinel's (module docstring): from its near face 0.5 m on (the far
# table edge is 0.35 m beyond the face), 0.25 m to either side of its axis (its 18 cm fallen sideways
# reaches 0.22 m) and one block above its top (nothing lifts a block).
TOWER_REGION_DEPTH = 0.5  # [m], along x from the face
TOWER_REGION_HALF_WIDTH = 0.25  # [m], along y


# The arm turned away from the tower, elbow up: far from every push pose in joint space.
Q_DISTANT = np.array([-1.9, -0.3, 0.0, -1.6, 0.0, 1.4, 0.785])
Q_DISTANT.setflags(write=False)



def push_axis(pitch: float = PUSH_PITCH) -> np.ndarray:
    """The rod's world direction while pushing: towards ``+x``, ``pitch`` [rad] below the horizontal."""
    return np.array([np.cos(pitch), 0.0, -np.sin(pitch)])


# The Cartesian impedance baselines (controller="cartesian_impedance", impedance=...) on the pusher frame,
# the sphere's centre. Pushing needs little force: the tower slides at 0.25 * 0.66 kg * 9.81 = 1.6 N, and the
# push reference lies 3 cm beyond where the face ends up, so even 100 N/m pushes with 3 N at the end.
# * "gentle" (default): Franka's example defaults, 200 N/m and 10 N m/rad, translationally overdamped
#   (ratio 2 on 6 kg, 139 N s/m) so that the sphere creeps onto the face: critically damped, the scripted
#   approach from the nominal start exceeds joint 6's speed limit by 22 %.
# * "slow": the gentle tuning slowed down until the scripted policy from the distant start keeps within the
#   joint speed limits, as the paper's slower tuning was meant to: half the stiffness (100 N/m), damping
#   ratio 3 translationally (147 N s/m) and rotationally (13.4 N m s/rad).
IMPEDANCE = MappingProxyType({
    "gentle": cartesian_impedance(TOOL_BODY, 200.0, 10.0, translational_ratio=2.0),
    "slow": cartesian_impedance(TOOL_BODY, 100.0, 10.0, translational_ratio=3.0, rotational_ratio=3.0),
})


# ---------------------------------------------------------------------------------------------- the env
class PandaPushEnv(PandaTaskEnv):
    """The Panda pushes a Jenga tower along a table. See the module docstring for the scene, spaces,
    reward and the soft surface.

    Args:
        levels: tower levels, an integer in [3, 18] (a new Jenga tower has 18).
        push_level: the level pushed (1 = bottom), odd (its blocks lie across the push), <= ``levels``,
            and high enough for the pusher sphere to clear the table.
        push_distance: ``D`` [m] > 0, how far the tower must move along ``+x``.
        E_max: contact energy limit [J] > 0. Default 0.03 J: below the energy that tips the default
            12-level tower over its far edge, ``m g (sqrt(H^2 + d^2) - H) / 2 = 0.048 J`` (0.66 kg,
            ``H = 0.18 m``, ``d = 0.075 m``), so even a complete transfer of the robot's contact
            energy into rotation could not topple it.
        tilt_limit: top-block tilt [rad] in (0, pi/2) counted as toppling (default 10 degrees).
        separation_limit: block displacement [m] > 0 relative to the tower counted as separation.
        start: ``"nominal"`` or ``"distant"`` (overridable per reset with ``options={"start": ...}``).
        start_noise: half-width [rad] >= 0 of the uniform perturbation of the start (0: exact).
        block_jitter: half-width [m] in [0, BLOCK_GAP / 2] of the horizontal jitter of every block.
        sleep: let MuJoCo put bodies at rest to sleep (its island sleeping, ``SLEEP_TOLERANCE``): a tower
            nobody touches is frozen until a contact wakes it, which makes free motion about 4 times
            faster. ``False`` simulates every block at every step (the stability test uses both).
        controller, impedance, render_mode, width, height: see :class:`cerg_gym.envs.panda_base.PandaTaskEnv`
            (tunings: :data:`IMPEDANCE`, ``"gentle"`` by default).
    """

    IMPEDANCE = IMPEDANCE
    DEFAULT_IMPEDANCE = "gentle"
    CAMERA = "side"

    def __init__(
        self,
        levels: int = 12,
        push_level: int = 3,
        push_distance: float = 0.05,
        E_max: float = 0.03,
        tilt_limit: float = np.radians(10.0),
        separation_limit: float = 0.01,
        start: str = "nominal",
        start_noise: float = START_NOISE,
        block_jitter: float = 2e-4,
        sleep: bool = True,
        **kwargs,
    ) -> None:
        if isinstance(levels, bool) or not isinstance(levels, (int, np.integer)) or not 3 <= levels <= 18:
            raise ConfigError(f"levels must be an integer in [3, 18], got {levels!r}")
        if isinstance(push_level, bool) or not isinstance(push_level, (int, np.integer)):
            raise ConfigError(f"push_level must be an integer, got {push_level!r}")
        push_height = TABLE_TOP + (push_level - 0.5) * BLOCK_HEIGHT
        if not (1 <= push_level <= levels and push_level % 2 == 1 and push_height - PUSHER_RADIUS >= 0.005):
            raise ConfigError(
                f"push_level must be odd (blocks across the push), in [1, levels={levels}] and put the pusher "
                f"sphere (radius {PUSHER_RADIUS} m) at least 5 mm above the table; got {push_level!r} "
                f"(push height {push_height:.4f} m)"
            )
        for name, value in (("push_distance", push_distance), ("E_max", E_max), ("separation_limit", separation_limit)):
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be > 0, got {value!r}")
        if not 0 < tilt_limit < np.pi / 2:
            raise ConfigError(f"tilt_limit must be in (0, pi/2) [rad], got {tilt_limit!r}")
        if start not in START_MODES:
            raise ConfigError(f"start must be one of {START_MODES}, got {start!r}")
        if not (np.isfinite(start_noise) and start_noise >= 0):
            raise ConfigError(f"start_noise must be >= 0 [rad], got {start_noise!r}")
        if not 0 <= block_jitter <= BLOCK_GAP / 2:
            raise ConfigError(f"block_jitter must be in [0, {BLOCK_GAP / 2}] [m], got {block_jitter!r}")
        self.levels, self.push_level = int(levels), int(push_level)
        self.push_distance = float(push_distance)
        self.push_height = float(push_height)
        self.tilt_limit, self.separation_limit = float(tilt_limit), float(separation_limit)
        self.start, self.start_noise, self.block_jitter = start, float(start_noise), float(block_jitter)
        self.sleep = bool(sleep)
        self._E_max = float(E_max)
        # the near face of the tower (the y-long levels stand out by BLOCK_GAP) as far forward as the blocks'
        # jitter can put it, and where the pusher sphere's centre is when it touches it
        self.face_x = TOWER_XY[0] - 1.5 * BLOCK_WIDTH - BLOCK_GAP - self.block_jitter
        # scale 5 cm: the dimensionless soft margin is 1 at 5 cm from the face
        self.face = HalfSpace(
            PUSHER, normal=(1.0, 0.0, 0.0), offset=self.face_x - PUSHER_RADIUS, scale=0.05, name="tower_face"
        )
        self._layout = block_layout(self.levels, TOWER_XY, TABLE_TOP)
        super().__init__(**kwargs)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(23,), dtype=np.float64)
        self._tower0 = np.zeros((self.n_blocks, 3))
        self._state = TowerState(np.zeros(3), 0.0, 0.0)

    # ------------------------------------------------------------------ scene
    @property
    def n_blocks(self) -> int:
        return 3 * self.levels

    def _build(self) -> Scene:
        model = pm.compile_panda(push_spec(self._layout, self.sleep, self._size, self.CAMERA))
        self._pusher_site = model.site("pusher").id
        self._block_bodies = np.array([model.body(name).id for name, _, _ in self._layout])
        self._block_qpos = np.array([model.joint(name).qposadr[0] for name, _, _ in self._layout])
        self._block_position_index = self._block_qpos[:, None] + np.arange(3)  # each block's x, y, z in qpos
        self._top_qpos = int(self._block_qpos[3 * (self.levels - 1) + 1])  # the top level's middle block
        robot = panda_robot_with_tool(model, TOOL_BODY, frame=pm.FLANGE_FRAME, tip=PUSHER.offset)
        # delta_s must exceed the push distance because the face plane stays where the tower started
        # (module docstring)
        # every other part of the arm and the rod that could reach the tower: a contact sentinel on the box
        # the tower stays in (module docstring); the outside of a box is not convex, so the rod is covered too
        cover = sphere_cover(model)
        top = TABLE_TOP + (self.levels + 1) * BLOCK_HEIGHT
        self.face_arm = SphereBox(
            sphere_cover(model, tools={TOOL_BODY: pm.FLANGE_FRAME}),
            centre=(self.face_x + TOWER_REGION_DEPTH / 2, TOWER_XY[1], (top + TABLE_TOP) / 2),
            half_extents=(TOWER_REGION_DEPTH / 2, TOWER_REGION_HALF_WIDTH, (top - TABLE_TOP) / 2),
            scale=self.face.scale, name="tower_arm",  # the face's own scale: one surface, one margin per metre
        )
        # the table top, forbidden to the arm and the pusher's sphere (the rod lies in the hull of the hand's
        # spheres and the sphere); its plane also holds the floor below
        self.table = keep_above(cover + ((PUSHER, PUSHER_RADIUS),), TABLE_TOP, "table")
        return self._panda_scene(
            model, robot, (self.face, self.face_arm), self._E_max,
            soft_geoms=np.flatnonzero(np.isin(model.geom_bodyid, self._block_bodies)), regions=(self.table,),
            delta_s=self.push_distance + 0.02,
        )

    # ------------------------------------------------------------------ state
    # Read from qpos, not from MuJoCo's xpos: after mj_step the position-dependent arrays still describe
    # the state before the integration, while qpos (and measured_state) are the state after it.
    def pusher_position(self) -> np.ndarray:
        """World position [m] of the pusher sphere's centre at the measured ``q``; shape (3,)."""
        q, _ = self.measured_state()
        return self.safety_spec.robot.position(q, PUSHER)

    def block_positions(self) -> np.ndarray:
        """World positions [m] of the block centres, bottom level first; shape (3 levels, 3)."""
        return self.data.qpos[self._block_position_index]

    def tower_state(self) -> TowerState:
        """Displacement, top tilt and block separation of the tower now (see :class:`TowerState`)."""
        return TowerState.measure(self.block_positions(), self._tower0, self.data.qpos[self._top_qpos + 3 : self._top_qpos + 7])

    def contact_point(self, state: TowerState | None = None) -> np.ndarray:
        """Where the pusher centre touches the tower's *current* near face at the push height [m], from
        ``state`` (default: now); shape (3,)."""
        displacement = (self.tower_state() if state is None else state).displacement
        return np.array(
            [self.face_x + displacement[0] - PUSHER_RADIUS, TOWER_XY[1] + displacement[1], self.push_height]
        )

    # ------------------------------------------------------------------ task hooks
    def _initial_state(self, options):
        start = self._start_name(options, default=self.start)
        rng = self.np_random
        robot = self.safety_spec.robot
        q = (pm.Q_HOME if start == "nominal" else Q_DISTANT) + rng.uniform(-self.start_noise, self.start_noise,
                                                                             size=robot.n)
        q = np.clip(q, robot.q_lower + START_MARGIN, robot.q_upper - START_MARGIN)
        for address, (_, centre, _) in zip(self._block_qpos, self._layout):
            jitter = rng.uniform(-self.block_jitter, self.block_jitter, size=2)
            self.data.qpos[address : address + 3] = centre + np.append(jitter, 0.0)
            self.data.qpos[address + 3 : address + 7] = (1.0, 0.0, 0.0, 0.0)
        self._tower0 = self.block_positions()
        self._state = self.tower_state()  # the tower as placed (no displacement, tilt or separation)
        return q, np.zeros(robot.n)

    def _physics_steps(self, steps) -> None:
        """The tower's state after the step, measured once for the reward, the info and the observation."""
        self._state = self.tower_state()

    def _observation(self):
        q, qd = self.measured_state()
        state = self._state
        return np.concatenate(
            (q, qd, self.pusher_position(), state.displacement, (state.tilt, state.separation, self.last_contact.force))
        )

    def _reward(self):
        state = self._state
        failed = state.tilt > self.tilt_limit or state.separation > self.separation_limit
        pushed = float(state.displacement[0])
        progress = min(max(pushed / self.push_distance, 0.0), 1.0)  # in floats: np.clip costs microseconds
        success = (not failed) and pushed >= self.push_distance
        reach = min(math.dist(self.pusher_position().tolist(), self.contact_point(state).tolist()) / 0.1, 1.0)
        reward = 2.0 * progress - reach - state.tilt / self.tilt_limit + (1.0 if success else 0.0)
        reward -= 10.0 if failed else 0.0
        return reward, success, failed

    def _task_info(self):
        """``info["tower"]``: ``displacement`` [m] (3,), ``tilt`` [rad], ``separation`` [m], and whether the
        tower counts as ``toppled`` or ``separated``."""
        state = self._state
        return {
            "tower": {
                "displacement": state.displacement.copy(),
                "tilt": state.tilt,
                "separation": state.separation,
                "toppled": state.tilt > self.tilt_limit,
                "separated": state.separation > self.separation_limit,
            }
        }
