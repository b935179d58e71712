"""The scene of ``cerg_gym/PandaWipe-v0`` (:mod:`cerg_gym.envs.wipe`): the table, the whiteboard on it, the
eraser on the hand and the dirt markers, as their constants and the MuJoCo spec that builds them.

Robot base frame = world frame, z up, metres; the wipe's module docstring describes the scene.
"""

from __future__ import annotations

import mujoco
import numpy as np

from cerg_gym.robot import PointRef
from cerg_gym.envs import panda_model as pm
from cerg_gym.envs.plant_sensors import add_plant_sensors
from cerg_gym.envs.staging import add_stage, add_table, colour_robot

# ---------------------------------------------------------------------------------------------- the table, board and eraser
TABLE_HEIGHT = 0.76  # [m], floor to table top
TABLE_SIZE = (1.2, 1.6, 0.04)  # [m], top x, y, thickness; its surface is z = 0
TABLE_CENTRE_X = 0.35  # [m]: the robot stands 0.25 m from the table's back edge
BOARD_SIZE = (0.6, 0.9, 0.015)  # [m], x, y, thickness (a 60 x 90 cm whiteboard)
BOARD_CENTRE_X = 0.5  # [m]
BOARD_TOP = BOARD_SIZE[2]  # [m], the writing surface
# Friction: wool felt on a melamine (lacquered) whiteboard 0.3 (textile on smooth plastic, 0.2-0.4); the
# board on the wooden table 0.5 (it lies flat and never moves: it is fixed, like a clamped board).
FELT_FRICTION = (0.3, 0.005, 0.0001)
BOARD_FRICTION = (0.3, 0.005, 0.0001)
TABLE_FRICTION = (0.5, 0.005, 0.0001)
# Eraser: pine block (500 kg/m^3) 0.12 x 0.05 x 0.03 m with a wool-felt pad (300 kg/m^3, pressed felt)
# 0.12 x 0.05 x 0.01 m: 0.090 + 0.018 = 0.108 kg. It hangs from the fingertips (0.113 m along the hand z axis).
ERASER_SIZE = (0.12, 0.05, 0.04)  # [m], along the hand's x, y, z
ERASER_PAD = 0.01  # [m], felt thickness
ERASER_TOP = 0.113  # [m] along the hand z axis
PINE_DENSITY = 500.0  # [kg/m^3]
FELT_DENSITY = 300.0  # [kg/m^3]
TOOL_Z = ERASER_TOP + ERASER_SIZE[2]  # [m] along the hand z axis: the felt's face
TOOL = PointRef(pm.HAND_FRAME, (0.0, 0.0, TOOL_Z))
TOOL_BODY = "eraser"  # the MuJoCo body and the governor's tool frame (at TOOL)
# Contact of the felt with the board (and the table: the felt's priority makes its parameters the pair's):
# MuJoCo soft contact with a 50 ms time constant (critically damped) and impedance 0.9-0.95 over 2 mm.
# Measured quasi-statically on this scene (the arm's PD holding the pad on the board, a force ramped at the
# face; tests/test_surface_stiffness.py), the normal force per depth of the deepest corner is, per corner in
# contact, 4.1e5 N/m at first touch rising through the impedance's width to 9.0e5 N/m from 2 mm on: the pad
# flat (four corners) 1.6e6 N/m to 0.4 mm, 2.1e6 at 0.9 mm, 3.58e6 from 2 mm (7000 N) on; on an edge (two)
# 7.5e5; on a corner (one) 4.2e5; the same on the table. Stiffer than the pressed wool felt it stands for
# (E ~ 1.3 MPa over 0.006 m^2 and 10 mm: 7.8e5 N/m) by up to 4.6 times, and rigid next to the arm's own
# vertical stiffness there (about 3e3 N/m), which sets the pressing force. So stiff with friction 0.3
# because MuJoCo's pyramidal cone scales a contact's normal stiffness by 2 / (mu^2 (1 + mu^2)), 20 here,
# besides 1 / ((1 - 0.95) * 0.05^2 s^2) times the eraser's effective mass (1 / body_invweight0, 5.5 kg).
FELT_SOLREF = (0.05, 1.0)
FELT_SOLIMP = (0.9, 0.95, 0.002, 0.5, 2.0)
# [N/m]: the board's declared stiffness (A3 of docs/contact.md), on the sentinel board_arm, whose deepest
# point is the pad's deepest corner: an upper bound of the pad's measured force per depth at every depth (at
# most 3.58e6 N/m, flat from 2 mm on), so 1/2 k d^2 bounds what its four corners store, pressed flat or
# tilted; also of the pine block's four corners (default contact, 2.7e5 N/m each) and of each other part
# that reaches the board: links 7-5 (4.4-6.9e5 N/m) and the hand (4.6e5), one contact each, a finger box
# (3.9e5 a contact, up to four). Over the table, 15 mm below the board's plane, it overcounts by far.
# Measured to 5.6 mm (20 kN flat); the scripted sweep dug a corner of the tilted pad 3.1 mm in unfiltered
# (V up to 21 J in contact), 0.064 mm under the CERG: dynamically, deeper than the force alone would press
# it, and the contact gives that back as it recovers, which this declaration counts.
BOARD_STIFFNESS = 3.6e6

# ---------------------------------------------------------------------------------------------- dirt
MARKER_ROWS = 5  # along x
MARKER_COLUMNS = 12  # along y
MARKER_X = (0.40, 0.60)  # [m], first and last row
MARKER_Y = (-0.275, 0.275)  # [m], first and last column
MARKER_RADIUS = 0.012  # [m], drawn only


def marker_grid() -> np.ndarray:
    """World positions [m] of the dirt markers on the board's surface, row-major (x rows, y columns);
    shape (MARKER_ROWS * MARKER_COLUMNS, 3)."""
    xs = np.linspace(*MARKER_X, MARKER_ROWS)
    ys = np.linspace(*MARKER_Y, MARKER_COLUMNS)
    grid = np.array([[x, y, BOARD_TOP] for x in xs for y in ys])
    grid.setflags(write=False)
    return grid


def wipe_spec(markers: np.ndarray, size: tuple[int, int], camera: str) -> mujoco.MjSpec:
    """The wipe's spec, not compiled: the Panda with the eraser on its hand, the table, the board, a site per
    dirt marker at ``markers`` [m] (N, 3), the stage (its camera ``camera``, images of ``size`` [px]) and the
    native plant's sensors (the board and the table soft, the felt-on-board pair ``"pad"``, the eraser
    tracked)."""
    spec = pm.build_panda_spec()
    spec.modelname = "panda_wipe"
    colour_robot(spec)
    eraser = spec.body(pm.HAND_FRAME).add_body(name=TOOL_BODY, pos=[0.0, 0.0, 0.0])
    length, width, height = ERASER_SIZE
    block = height - ERASER_PAD
    eraser.add_geom(
        name="eraser_block", type=mujoco.mjtGeom.mjGEOM_BOX, size=[length / 2, width / 2, block / 2],
        pos=[0.0, 0.0, ERASER_TOP + block / 2], density=PINE_DENSITY, rgba=[0.72, 0.55, 0.35, 1.0],
        contype=pm.ROBOT_CONTYPE, conaffinity=pm.ROBOT_CONAFFINITY,
    )
    eraser.add_geom(
        name="eraser_felt", type=mujoco.mjtGeom.mjGEOM_BOX, size=[length / 2, width / 2, ERASER_PAD / 2],
        pos=[0.0, 0.0, TOOL_Z - ERASER_PAD / 2], density=FELT_DENSITY, rgba=[0.2, 0.2, 0.22, 1.0],
        friction=list(FELT_FRICTION), solref=list(FELT_SOLREF), solimp=list(FELT_SOLIMP),
        priority=1,  # the felt's contact parameters win over the board's: the pad sets the compliance
        contype=pm.ROBOT_CONTYPE, conaffinity=pm.ROBOT_CONAFFINITY,
    )
    eraser.add_site(name="felt_face", pos=[0.0, 0.0, TOOL_Z], size=[0.004, 0.0, 0.0], rgba=[1, 1, 0, 1])

    add_table(spec, TABLE_SIZE, TABLE_CENTRE_X, TABLE_HEIGHT, friction=list(TABLE_FRICTION))
    board_x, board_y, board_z = BOARD_SIZE
    spec.worldbody.add_geom(
        name="board", type=mujoco.mjtGeom.mjGEOM_BOX, size=[board_x / 2, board_y / 2, board_z / 2],
        pos=[BOARD_CENTRE_X, 0.0, board_z / 2], rgba=[0.96, 0.96, 0.94, 1.0], friction=list(BOARD_FRICTION),
    )
    # markers are sites (drawn, never colliding; the compiler would discard collision-free geoms)
    for index, position in enumerate(markers):
        spec.worldbody.add_site(
            name=f"marker{index}", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[MARKER_RADIUS, 0.0005, 0.0],
            pos=[position[0], position[1], BOARD_TOP + 0.0005], rgba=[0.1, 0.2, 0.65, 1.0],
        )
    add_stage(
        spec, size, camera, camera_pos=[1.45, -0.95, 0.85], camera_target=[0.42, 0.0, 0.1],
        floor_z=-TABLE_HEIGHT,
    )
    add_plant_sensors(spec, pm.BASE_BODY, soft_geoms=[spec.geom("board"), spec.geom("table")],
                      pairs={"pad": (spec.geom("eraser_felt"), spec.geom("board"))}, tracked=[eraser])
    return spec
