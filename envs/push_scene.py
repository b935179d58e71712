"""The scene of ``cerg_gym/PandaPush-v0`` (:mod:`cerg_gym.envs.push`): the table, the Jenga tower on it
and the pusher on the flange, as their constants and contact parameters and the MuJoCo spec that builds them.

World frame: the robot base at the origin, ``x`` forward, ``z`` up, metres; the push's module docstring
describes the scene and why its contact parameters are what they are.
"""

from __future__ import annotations

from typing import Sequence

import mujoco

from cerg_gym.robot import PointRef
from cerg_gym.envs import panda_model as pm
from cerg_gym.envs.plant_sensors import add_plant_sensors
from cerg_gym.envs.staging import add_stage, add_table, colour_robot
from cerg_gym.envs.tower import Block, add_tower

# ---------------------------------------------------------------------------------------------- contact, table, pusher
TABLE_FRICTION = 0.25  # block on the (laminated) table
PUSHER_FRICTION = 0.3  # pusher tip on a block
# Contact of every block (and the pusher, the table): the push module's docstring says why. Measured (tests/
# test_surface_stiffness.py): the pusher on a block 1.34e4 N/m at first touch (MuJoCo scales the stiffness by
# the 18 g block's mass), by MuJoCo's formula 7.3e4 N/m from 1 mm on (not reached: the tower moves first);
# the 12-level tower sinks 0.19 mm under its weight (4.5 mm with MuJoCo's default contact).
CONTACT_SOLREF = (0.005, 1.0)  # (time constant [s], damping ratio)
CONTACT_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)  # MuJoCo's impedance (d0, dwidth, width [m], midpoint, power)
IMPRATIO = 10.0  # MuJoCo's frictional-to-normal impedance ratio, with elliptic friction cones
SLEEP_TOLERANCE = 1e-4  # [m/s], speeds below which a body at rest may be put to sleep (MuJoCo's default 1e-3)

TABLE_TOP = 0.0  # [m]: the robot's base, as cerg_gym.envs.staging.add_table puts it
TABLE_HEIGHT = 0.75  # [m], table top above the floor
TABLE_SIZE = (1.3, 1.2, 0.04)  # [m], top x, y, thickness
TABLE_CENTRE_X = 0.35  # [m]
TOWER_XY = (0.65, 0.0)  # [m], tower centre on the table

PUSHER_LENGTH = 0.16  # [m], flange to the centre of the pusher sphere, along the flange z axis
PUSHER_RADIUS = 0.01  # [m]
ROD_RADIUS = 0.006  # [m]
PUSHER = PointRef(pm.FLANGE_FRAME, (0.0, 0.0, PUSHER_LENGTH))
TOOL_BODY = "pusher"  # the MuJoCo body of the pusher and the governor's tool frame (at PUSHER)


def push_spec(layout: Sequence[Block], sleep: bool, size: tuple[int, int], camera: str) -> mujoco.MjSpec:
    """The push's spec, not compiled: the Panda with the pusher on its flange, the table, the tower's blocks
    (``layout``, :func:`~cerg_gym.envs.tower.block_layout`'s), the stage (its camera ``camera``, images of
    ``size`` [px]) and the native plant's sensors (the blocks soft); ``sleep`` lets MuJoCo put bodies at rest
    to sleep (:data:`SLEEP_TOLERANCE`)."""
    spec = pm.build_panda_spec()
    spec.modelname = "panda_push"
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = IMPRATIO
    if sleep:
        spec.option.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)
        spec.option.sleep_tolerance = SLEEP_TOLERANCE
    colour_robot(spec)
    contact = dict(solref=list(CONTACT_SOLREF), solimp=list(CONTACT_SOLIMP), condim=3)
    add_table(spec, TABLE_SIZE, TABLE_CENTRE_X, TABLE_HEIGHT, rgba=(0.85, 0.85, 0.82, 1.0),
              friction=[TABLE_FRICTION, 0.005, 0.0001], priority=1, **contact)
    add_tower(spec, layout, **contact)
    tool = spec.body(pm.FLANGE_FRAME).add_body(name=TOOL_BODY, pos=[0.0, 0.0, 0.0])
    pusher = dict(contype=pm.ROBOT_CONTYPE, conaffinity=pm.ROBOT_CONAFFINITY, density=0.0, mass=0.0,
                  friction=[PUSHER_FRICTION, 0.005, 0.0001], priority=2, rgba=[0.2, 0.2, 0.22, 1.0], **contact)
    tool.add_geom(name="pusher_rod", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[ROD_RADIUS, 0, 0],
                  fromto=[0, 0, 0, 0, 0, PUSHER_LENGTH - PUSHER_RADIUS], **pusher)
    tool.add_geom(name="pusher_tip", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[PUSHER_RADIUS, 0, 0],
                  pos=[0, 0, PUSHER_LENGTH], **pusher)
    tool.add_site(name="pusher", pos=[0, 0, PUSHER_LENGTH], size=[0.004, 0, 0], rgba=[1, 0.2, 0.1, 1])
    add_stage(spec, size, camera, camera_pos=[0.75, -1.25, 0.5], camera_target=[0.4, 0.0, 0.15],
              floor_z=TABLE_TOP - TABLE_HEIGHT)
    add_plant_sensors(spec, pm.BASE_BODY, soft_geoms=[spec.geom(name) for name, _, _ in layout])
    return spec
