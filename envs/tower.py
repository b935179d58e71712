"""The push task's Jenga tower: the blocks, their layout, and the tower's state relative to reset."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import mujoco
import numpy as np

BLOCK_LENGTH, BLOCK_WIDTH, BLOCK_HEIGHT = 0.075, 0.025, 0.015  # [m], a real Jenga block
WOOD_DENSITY = 650.0  # [kg/m^3], maple / alder
BLOCK_GAP = 0.0005  # [m] between neighbouring blocks of a level
WOOD_FRICTION = 0.4  # block on block

Block = tuple[str, np.ndarray, np.ndarray]  # name, centre [m] (3,), half-sizes [m] (3,)


def block_layout(levels: int, centre_xy: Sequence[float], base_z: float) -> list[Block]:
    """Every block of a tower of ``levels`` levels of three, standing on ``z = base_z`` [m] around
    ``centre_xy`` [m], bottom level first. Levels 1, 3, ... (1-based) lie across ``x`` (the push direction,
    long axis along ``y``), the others along it; neighbours ``BLOCK_GAP`` apart."""
    pitch = BLOCK_WIDTH + BLOCK_GAP
    blocks = []
    for level in range(levels):
        z = base_z + (level + 0.5) * BLOCK_HEIGHT
        across = level % 2 == 0
        for index in range(3):
            offset = (index - 1) * pitch
            if across:
                centre = np.array([centre_xy[0] + offset, centre_xy[1], z])
                half = np.array([BLOCK_WIDTH, BLOCK_LENGTH, BLOCK_HEIGHT]) / 2
            else:
                centre = np.array([centre_xy[0], centre_xy[1] + offset, z])
                half = np.array([BLOCK_LENGTH, BLOCK_WIDTH, BLOCK_HEIGHT]) / 2
            blocks.append((f"block_{level + 1}_{index}", centre, half))
    return blocks


def add_tower(spec: mujoco.MjSpec, layout: Sequence[Block], **contact: object) -> None:
    """Each block of ``layout`` as a wooden box geom (and body, and free joint) of its name, with the geom
    attributes ``contact`` (solref, solimp, condim)."""
    for number, (name, centre, half) in enumerate(layout):
        body = spec.worldbody.add_body(name=name, pos=centre)
        body.add_freejoint(name=name)
        shade = 0.04 * ((number * 7) % 3)  # varied wood tones make the block boundaries visible
        body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=half, density=WOOD_DENSITY,
                      friction=[WOOD_FRICTION, 0.005, 0.0001], rgba=[0.80 - shade, 0.62 - shade, 0.40, 1.0],
                      **contact)


@dataclass(frozen=True)
class TowerState:
    """The tower's state relative to reset.

    Attributes:
        displacement: mean block position minus its value at reset [m], shape (3,).
        tilt: the top level's middle block's angle from vertical [rad].
        separation: the largest horizontal offset [m] of a block from its reset position moved by the
            tower's mean displacement.
    """

    displacement: np.ndarray
    tilt: float
    separation: float

    @classmethod
    def measure(cls, positions: np.ndarray, at_reset: np.ndarray, top_quaternion: np.ndarray) -> TowerState:
        """From the block centres now and at reset [m], both (k, 3), and the top block's unit quaternion
        ``(w, x, y, z)``."""
        moved = positions - at_reset
        displacement = moved.sum(axis=0) / len(moved)  # the mean, as numpy's mean forms it, without its wrapper
        horizontal = (moved - displacement)[:, :2]
        # the largest norm as the root of the largest square (the root is monotonic): one root, not one per block
        separation = math.sqrt(float((horizontal * horizontal).sum(axis=1).max()))
        _, qx, qy, _ = np.asarray(top_quaternion, dtype=float).tolist()  # Python floats: measured every env step
        # the z-z entry of the block's rotation matrix, from its unit quaternion
        tilt = math.acos(min(max(1.0 - 2.0 * (qx * qx + qy * qy), -1.0), 1.0))
        return cls(displacement, tilt, separation)
