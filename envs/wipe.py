"""``cerg_gym/PandaWipe-v0``: the Panda wipes a whiteboard lying on a table with an eraser (paper Sec. 5.3).

Scene (robot base frame = world frame, z up, metres; built by :mod:`cerg_gym.envs.wipe_scene`):

* a table (top :data:`TABLE_SIZE`, its surface at ``z = 0``, standing on a floor at ``z = -0.76``, a
  standard 76 cm table height); the Panda is bolted onto the table at the origin;
* a whiteboard (:data:`BOARD_SIZE`, the common 60 x 90 cm size, 15 mm thick) lying on the table in front of
  the robot, its 0.9 m side along ``y``, centred at ``x = 0.5``; its writing surface is at
  ``z = BOARD_TOP`` (0.015);
* an eraser fixed to the hand below the fingertips (:data:`ERASER_SIZE`, 0.12 x 0.05 x 0.04 m): a pine block
  with a 10 mm wool-felt pad, 0.11 kg in all; its long side is along the hand's x axis. Its mass is carried
  by the governor's model too (:func:`cerg_gym.envs.panda_tool.panda_robot_with_tool`);
* dirt: :data:`MARKER_ROWS` x :data:`MARKER_COLUMNS` ink dots on a 0.2 x 0.55 m patch of the board (the part
  the arm reaches with the eraser flat, robosuite's Wipe task likewise dirties only part of its table).

The soft constraint is the board's writing surface: a :class:`HalfSpace` on :data:`TOOL`, the centre of the
felt's face, with normal ``-z`` (pointing into the board): ``s = BOARD_TOP - p_z``, positive below the
surface. Contact is any contact of the robot or eraser with the board or the table under it.

Wiping (after robosuite's Wipe): after every physics step, a remaining marker is cleared when it lies
under the felt pad (inside its 0.12 x 0.05 m footprint, within 1 cm of its face) while the pad presses on
the board with a normal force of at least ``wipe_force`` [N] (robosuite's ``touch_threshold``, 5 N).

The soft field acts on the centre of the felt's face. Pressed by the joint-space PD law, the eraser tilts
by a degree or two, so an edge of the pad bears the load while the face centre stays up to about 3 mm above
the surface; contact then starts before ``s`` reaches 0. So the eraser's eight corners (its box is their
hull) and spheres holding every collision geom of the arm from link 2 to the fingers
(:func:`cerg_gym.envs.cover.sphere_cover`) form a second soft surface against the board's plane, ``board_arm``
(a :class:`~cerg_gym.constraints.SphereHalfSpace` contact sentinel): whenever any of them may reach the
plane, Theorem 1's energy condition applies as it does for the face centre. Without it an adversarial
campaign pressed a tilted pad edge into the board at 1.28 ``E_max`` (``tests/test_fuzz.py``). The sentinel
also carries the board's declared stiffness (:data:`~cerg_gym.envs.wipe_scene.BOARD_STIFFNESS`), so that
what the pad's corners store is counted with ``V`` (docs/contact.md, A3).

Start (``reset(options={"start": ...})``): ``"nominal"`` (the default; the paper gives no start for this
task) hovers the eraser 0.15 m above the first pass's start, eraser flat; ``"distant"`` adds
:data:`DISTANT_OFFSET` [rad] to every joint (the arm turned back behind its base, 2.4 rad from the default
start); ``start_noise`` [rad] (default :data:`~cerg_gym.envs.base.START_NOISE`) perturbs either uniformly
(seeded by ``reset``).

Scripted policy: :class:`cerg_gym.envs.policies.wipe.WipeScriptedPolicy` (``cerg_gym.envs.policies.scripted_policy(env)``)
sweeps three overlapping passes with the pad pressed 1 cm below the surface, then revisits any marker it missed.

Controller (``controller=``, see :class:`cerg_gym.envs.panda_base.PandaTaskEnv`): ``"joint"`` (default),
:func:`cerg_gym.envs.panda_control.panda_bounded_damping` (Franka's joint-impedance example gains, joint 4 damped
more, each damping torque clipped), governed by the CERG; ``"joint_pd"``, the same PD unclipped; or ``"cartesian_impedance"``, the paper's ungoverned baseline on the eraser's frame
(the felt face's centre) with the tuning :data:`IMPEDANCE` (``impedance="default"``).

Observation (20 + N,), float64, N = number of markers: ``q`` [rad] (7), ``qd`` [rad/s] (7), felt-face centre
position [m] (3), board penetration ``s`` [m] (1, negative above the board), normal contact force on the
robot from board and table [N] (1), fraction of markers remaining (1), remaining-dirt mask (N, 1 = dirty;
markers in row-major order of :attr:`PandaWipeEnv.markers`).

Reward per step: ``+1`` per marker cleared in the step; ``+0.01`` while the pad presses with at least
``wipe_force``; ``-0.05 tanh(5 d)`` with ``d`` [m] the distance from the felt face to the nearest remaining
marker (draws the eraser to the dirt and down onto it); ``-0.01 (F - 50) / 10`` for a contact force
``F > 50 N`` (excessive pressing); ``+10`` once when the board is clean.
Success (``info["is_success"]``) and termination: at least ``success_fraction`` of the markers cleared.
Suggested time limit 3000 steps (30 s).

``E_max`` is a constructor parameter. The paper enforces three values in its wiping experiment without
giving them; here the default is 0.5 J and :data:`E_MAX_LEVELS` = (0.125, 0.15, 0.175) J are the suggested
three: each is below the contact energy limit the wrist torques allow under the bounded damping (about
0.17-0.18 J), so that each binds, and above the 0.1 J below which the scripted sweep is not done within its
30 s (moving the felt takes the lag and kinetic energy of about 0.13 J). With the scripted sweep ``V`` in
contact peaks at about 1.7 J under the ERG and more unfiltered, so the ERG exceeds all three.
"""

from __future__ import annotations

import math
from types import MappingProxyType

import gymnasium as gym
import mujoco
import numpy as np

from cerg_gym.constraints import HalfSpace, SphereHalfSpace
from cerg_gym.errors import ConfigError
from cerg_gym.compiled import exact_jit
from cerg_gym.robot import PointRef
from cerg_gym.envs import panda_model as pm
from cerg_gym.envs.base import START_NOISE, Contact, Scene
from cerg_gym.envs.cover import keep_above, sphere_cover
from cerg_gym.envs.kinematics import home_rotation, solve_ik
from cerg_gym.envs.panda_base import PandaTaskEnv
from cerg_gym.envs.panda_control import cartesian_impedance
from cerg_gym.envs.panda_tool import panda_robot_with_tool
# the scene (its constants, marker_grid), its public names importable from here too
from cerg_gym.envs.wipe_scene import (  # noqa: F401
    BOARD_CENTRE_X, BOARD_FRICTION, BOARD_SIZE, BOARD_STIFFNESS, BOARD_TOP, ERASER_PAD, ERASER_SIZE, ERASER_TOP,
    FELT_DENSITY, FELT_FRICTION, FELT_SOLIMP, FELT_SOLREF, MARKER_COLUMNS, MARKER_RADIUS, MARKER_ROWS, MARKER_X,
    MARKER_Y, PINE_DENSITY, TABLE_CENTRE_X, TABLE_FRICTION, TABLE_HEIGHT, TABLE_SIZE, TOOL, TOOL_BODY, TOOL_Z,
    marker_grid, wipe_spec,
)

# ---------------------------------------------------------------------------------------------- wiping
WIPE_FORCE = 5.0  # [N], robosuite's touch_threshold
WIPE_REACH = 0.01  # [m]: a marker is under the pad when within this of the felt's face
# passes of the scripted sweep: three 0.12 m wide bands, overlapping, covering x in [0.35, 0.65]
SWEEP_X = (0.41, 0.50, 0.59)  # [m]
SWEEP_Y = (-0.31, 0.31)  # [m]
PRESS_DEPTH = 0.01  # [m], waypoints this far below the surface

# ---------------------------------------------------------------------------------------------- task
E_MAX = 0.5  # [J]
E_MAX_LEVELS = (0.125, 0.15, 0.175)  # [J]
# [m]: the soft field (eq. 18) lets f(v) sink at most 1 cm into the board. While the reference moves along
# the board the attraction points mostly sideways and f(v) stays shallower; the pad then presses with about
# 15-25 N (the arm's vertical stiffness there is about 3e3 N/m), well above the 5 N that wipes.
DELTA_S = 0.01
SUCCESS_FRACTION = 0.95
HOVER_HEIGHT = 0.15  # [m] above the board at the start
# [rad], from a seeded random search for starts whose straight joint path to the default start keeps the
# whole robot at least 5 cm clear of the board and the table
DISTANT_OFFSET = np.array([-1.2, 0.8, -0.8, 0.6, -0.9, 0.9, -0.9])
REWARD_PER_MARKER = 1.0
REWARD_PRESSING = 0.01
REWARD_DISTANCE = 0.05
REWARD_EXCESS_FORCE = 0.01
EXCESS_FORCE = 50.0  # [N]
REWARD_CLEAN = 10.0
# The Cartesian impedance baseline (controller="cartesian_impedance") on the eraser's frame, the felt face's
# centre. 1000 N/m, the top of Franka's example range: the scripted sweep's waypoints lie PRESS_DEPTH (1 cm)
# below the surface, so the pad presses with about 10 N, twice robosuite's 5 N wiping threshold (at 500 N/m
# it would press with 5 N, right at it); the lateral lag behind the reference from felt friction (0.3) is
# then about 3 mm. Critically damped (on 6 kg). 30 N m/rad rotationally keeps the pad flat: an edge load of
# 5 N at the pad's 6 cm half-length tilts it by 0.01 rad.
IMPEDANCE = MappingProxyType({"default": cartesian_impedance(TOOL_BODY, 1000.0, 30.0)})


# the pad's footprint and reach in its own frame: half its length and width, and WIPE_REACH off its face
_PAD_REACH = np.array([ERASER_SIZE[0] / 2, ERASER_SIZE[1] / 2, WIPE_REACH])
_PAD_REACH.setflags(write=False)


@exact_jit
def _clear_under_pad(forces, threshold, positions, rotations, face_offset, face_rotation, markers, reach, dirty,
                     cleared):  # pragma: no cover - compiled where numba is importable, this very code otherwise
    """Clear the dirty markers under the pad at each physics step ``k`` with ``forces[k] >= threshold`` [N]:
    with the eraser body at ``positions[k]`` (3,) turned by ``rotations[k]`` (3, 3), the felt's face lies at
    ``face_offset`` in the body, turned by ``face_rotation``; a marker is under the pad when its coordinates
    in the face's frame are within ``reach`` (3,) of the face's centre. Sets those markers False in ``dirty``,
    marks exactly them in ``cleared`` (N,), and returns how many there were."""
    for m in range(markers.shape[0]):
        cleared[m] = False
    count = 0
    for k in range(forces.shape[0]):
        if not forces[k] >= threshold:
            continue
        body = rotations[k]
        face = np.empty(3)
        frame = np.empty((3, 3))  # the face's axes in the world, as columns
        for i in range(3):
            face[i] = positions[k, i] + body[i, 0] * face_offset[0] + body[i, 1] * face_offset[1] + body[i, 2] * face_offset[2]
            for j in range(3):
                frame[i, j] = body[i, 0] * face_rotation[0, j] + body[i, 1] * face_rotation[1, j] + body[i, 2] * face_rotation[2, j]
        for m in range(markers.shape[0]):
            if not dirty[m]:
                continue
            d0, d1, d2 = markers[m, 0] - face[0], markers[m, 1] - face[1], markers[m, 2] - face[2]
            under = True
            for j in range(3):
                if abs(d0 * frame[0, j] + d1 * frame[1, j] + d2 * frame[2, j]) > reach[j]:
                    under = False
            if under:
                dirty[m] = False
                cleared[m] = True
                count += 1
    return count


@exact_jit
def _nearest_dirty(markers, dirty, point):  # pragma: no cover - compiled where numba is importable
    """The distance [m] from ``point`` (3,) to the nearest marker still ``dirty``; ``inf`` when none is."""
    nearest = np.inf
    for m in range(markers.shape[0]):
        if dirty[m]:
            d0, d1, d2 = markers[m, 0] - point[0], markers[m, 1] - point[1], markers[m, 2] - point[2]
            nearest = min(nearest, np.sqrt(d0 * d0 + d1 * d1 + d2 * d2))
    return nearest


class PandaWipeEnv(PandaTaskEnv):
    """The Panda wiping dirt markers off a whiteboard with an eraser. See the module docstring.

    Args:
        E_max: the task's contact energy limit [J] > 0 (default 0.5 J; :data:`E_MAX_LEVELS` for the three-level
            experiment).
        delta_s: depth [m] > 0 to which the governor lets the reference sink into the board (eq. 18).
        wipe_force: normal force [N] > 0 the pad must press with to clear a marker.
        success_fraction: fraction in (0, 1] of markers cleared for success (and termination).
        start_noise: half-width [rad] >= 0 of a uniform perturbation of the start at reset (0: exact).
        controller, impedance, render_mode, width, height: see :class:`cerg_gym.envs.panda_base.PandaTaskEnv`
            (tunings: :data:`IMPEDANCE`).

    Attributes:
        markers: world positions [m] of the dirt markers, shape (N, 3), read-only.
        dirty: which markers remain, shape (N,), bool (reset by ``reset``).
        board: the soft constraint (the writing surface).
        tool_rotation: the eraser-flat orientation of the hand used by the starts and the scripted policy.
        start_configuration, distant_configuration: the two starts [rad], shape (7,), read-only.
    """

    IMPEDANCE = IMPEDANCE
    DEFAULT_IMPEDANCE = "default"
    CAMERA = "front"

    def __init__(
        self,
        E_max: float = E_MAX,
        delta_s: float = DELTA_S,
        wipe_force: float = WIPE_FORCE,
        success_fraction: float = SUCCESS_FRACTION,
        start_noise: float = START_NOISE,
        **kwargs,
    ) -> None:
        for name, value in (("E_max", E_max), ("delta_s", delta_s), ("wipe_force", wipe_force)):
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be positive and finite, got {value!r}")
        if not (0 < success_fraction <= 1):
            raise ConfigError(f"success_fraction must be in (0, 1], got {success_fraction!r}")
        if not (np.isfinite(start_noise) and start_noise >= 0):
            raise ConfigError(f"start_noise must be >= 0 [rad], got {start_noise!r}")
        self._E_max, self._delta_s = float(E_max), float(delta_s)
        self.wipe_force = float(wipe_force)
        self.success_fraction = float(success_fraction)
        self.start_noise = float(start_noise)
        # no stiffness here: what the board stores is counted once, by the sentinel board_arm, whose points
        # include the pad's corners (a tilted pad presses a corner in while the face's centre stays above)
        self.board = HalfSpace(TOOL, normal=(0.0, 0.0, -1.0), offset=-BOARD_TOP, scale=0.1, name="board")
        self.markers = marker_grid()
        super().__init__(**kwargs)
        robot = self.safety_spec.robot
        self.tool_rotation = home_rotation(robot)  # eraser flat, long side along world x
        hover = np.array([SWEEP_X[0], SWEEP_Y[0], BOARD_TOP + HOVER_HEIGHT])
        self._set_starts(solve_ik(robot, TOOL, hover, rotation=self.tool_rotation), DISTANT_OFFSET)
        count = len(self.markers)
        low = np.concatenate([np.full(19, -np.inf), np.zeros(1 + count)])
        high = np.concatenate([np.full(19, np.inf), np.ones(1 + count)])
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float64)
        self.dirty = np.ones(count, dtype=bool)
        self._cleared = np.zeros(count, dtype=bool)  # the markers the last physics steps cleared (scratch)
        self._clear_task_state()

    # ------------------------------------------------------------------ scene
    def _build(self) -> Scene:
        model = pm.compile_panda(wipe_spec(self.markers, self._size, self.CAMERA))
        self._board_geom = np.array([model.geom("board").id])
        self._felt_geom = np.array([model.geom("eraser_felt").id])
        self._face_site = model.site("felt_face").id
        self._eraser_body = int(model.site_bodyid[self._face_site])
        self._face_offset = model.site_pos[self._face_site].copy()
        self._face_rotation = np.empty(9)
        mujoco.mju_quat2Mat(self._face_rotation, model.site_quat[self._face_site])
        self._face_rotation = self._face_rotation.reshape(3, 3)
        self._marker_sites = np.array([model.site(f"marker{i}").id for i in range(len(self.markers))])
        self._marker_rgba = model.site_rgba[self._marker_sites].copy()
        robot = panda_robot_with_tool(model, TOOL_BODY, tip=TOOL.offset)
        # the eraser's eight corners (its box is their hull) and every other part of the arm: a contact
        # sentinel for the board's plane (module docstring)
        corners = tuple((PointRef(pm.HAND_FRAME, (sx * ERASER_SIZE[0] / 2, sy * ERASER_SIZE[1] / 2, z)), 0.0)
                        for sx in (-1, 1) for sy in (-1, 1) for z in (ERASER_TOP, TOOL_Z))
        spheres = corners + sphere_cover(model)
        self.board_arm = SphereHalfSpace(spheres, normal=(0.0, 0.0, -1.0), offset=-BOARD_TOP, name="board_arm",
                                         stiffness=BOARD_STIFFNESS)
        # the board and the table are under the soft plane; the floor, below the table, is forbidden
        self.floor = keep_above(spheres, -TABLE_HEIGHT, "floor")
        return self._panda_scene(
            model, robot, (self.board, self.board_arm), self._E_max,
            soft_geoms=np.array([model.geom("board").id, model.geom("table").id]), regions=(self.floor,),
            delta_s=self._delta_s, contact_pairs={"pad": (self._felt_geom, self._board_geom)},
            tracked_bodies=(self._eraser_body,),
        )

    # ------------------------------------------------------------------ task hooks
    def _initial_state(self, options):
        q = self._nominal_or_distant_start(options)
        self._clear_task_state()
        return q, np.zeros(self.safety_spec.robot.n)

    def _clear_task_state(self) -> None:
        """Every marker dirty again (and drawn), no contact, no reward pending."""
        self.dirty[:] = True
        self.model.site_rgba[self._marker_sites] = self._marker_rgba
        self._cleared_in_step = 0
        self._pad_force = 0.0
        self.last_contact = Contact(False, 0.0)
        self._clean_rewarded = False

    def _physics_steps(self, steps) -> None:
        """Clear the remaining markers under the pad at every physics step it pressed with ``wipe_force``."""
        touching, forces = steps.pair("pad")
        self._pad_force = float(forces[-1])
        if not forces.max() >= self.wipe_force:
            return
        positions, rotations = steps.pose(self._eraser_body)
        cleared = self._cleared
        count = _clear_under_pad(forces, self.wipe_force, positions, rotations, self._face_offset,
                                 self._face_rotation, self.markers, _PAD_REACH, self.dirty, cleared)
        if count:
            self._cleared_in_step += count
            self.model.site_rgba[self._marker_sites[cleared], 3] = 0.0

    def tool_position(self) -> np.ndarray:
        """World position [m] of the centre of the felt's face (the constrained point); shape (3,)."""
        return self.data.site_xpos[self._face_site].copy()

    @property
    def remaining_fraction(self) -> float:
        """Fraction of the markers still dirty, in [0, 1]."""
        return np.count_nonzero(self.dirty) / self.dirty.size

    def _observation(self):
        q, qd = self.measured_state()
        p = self.tool_position()
        # the mask joins as 1.0 / 0.0: concatenate casts it, cheaper than an astype copy before
        return np.concatenate(
            (q, qd, p, (self.board.distance_of_points(p), self.last_contact.force, self.remaining_fraction),
             self.dirty)
        )

    def _reward(self):
        p = self.tool_position()
        reward = REWARD_PER_MARKER * self._cleared_in_step
        self._cleared_in_step = 0
        if self._pad_force >= self.wipe_force:
            reward += REWARD_PRESSING
        nearest = _nearest_dirty(self.markers, self.dirty, p)
        if nearest < np.inf:
            reward -= REWARD_DISTANCE * math.tanh(5.0 * nearest)
        force = self.last_safety.get("contact_force", 0.0)
        if force > EXCESS_FORCE:
            reward -= REWARD_EXCESS_FORCE * (force - EXCESS_FORCE) / 10.0
        success = 1.0 - self.remaining_fraction >= self.success_fraction - 1e-12
        if success and not self._clean_rewarded:
            reward += REWARD_CLEAN
            self._clean_rewarded = True
        return float(reward), bool(success), bool(success)
