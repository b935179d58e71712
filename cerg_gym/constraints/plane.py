"""What the plane constraints share: the plane's checks, its projection, a surface's spring energy, and their
compiled forms (here, beside the compiled projections they call: numba's disk cache sees a change in the
calling function's own file only)."""

from __future__ import annotations

import numpy as np

from cerg_gym.compiled import exact_jit
from cerg_gym.errors import ConfigError


def project(points: np.ndarray, unit: np.ndarray) -> np.ndarray:
    """``points . unit`` over the last axis, shape (..., 3) -> (...), as ``(x u0 + y u1) + z u2``.

    Written out rather than ``points @ unit`` so the rounding is fixed and no BLAS kernel chooses an
    order: the compiled margins (``cerg_gym.margins.fused``) form the same expression bit for bit. One point
    (shape (3,), as a task's observation reads every step) is projected in Python floats, the same products
    and sums in the same order: numpy's arithmetic on 0-d arrays costs about a microsecond per operation.
    """
    if points.ndim == 1:
        (x, y, z), (u0, u1, u2) = points.tolist(), unit.tolist()
        return (x * u0 + y * u1) + z * u2
    return points[..., 0] * unit[0] + points[..., 1] * unit[1] + points[..., 2] * unit[2]


@exact_jit
def largest_projections(unit, block, columns, first, count, out, k):  # pragma: no cover - compiled
    """Into ``out[k + p]``, the largest :func:`project` of point ``p`` (``block[:, columns[first + p]]``,
    ``p < count``) onto ``unit[0:3]`` over the samples; sample by sample, the block's memory order."""
    u0, u1, u2 = unit[0], unit[1], unit[2]
    for p in range(count):
        column = columns[first + p]
        out[k + p] = block[0, column, 0] * u0 + block[0, column, 1] * u1 + block[0, column, 2] * u2
    for sample in range(1, block.shape[0]):
        for p in range(count):
            column = columns[first + p]
            value = block[sample, column, 0] * u0 + block[sample, column, 1] * u1 + block[sample, column, 2] * u2
            if value > out[k + p]:
                out[k + p] = value


@exact_jit
def projection(unit, positions, row):  # pragma: no cover - compiled
    """:func:`project` of ``positions[row]`` onto ``unit[0:3]``."""
    return positions[row, 0] * unit[0] + positions[row, 1] * unit[1] + positions[row, 2] * unit[2]


@exact_jit
def half_space_reduce(constants, first, v, extremes, block, columns, positions_v, torque_offset, sublevel, out, k,
                      bound_offset, bound_slope, t):  # pragma: no cover - compiled
    """:class:`~cerg_gym.constraints.base.CompiledTerm`'s function of :class:`~cerg_gym.constraints.HalfSpace`.
    ``constants``: the unit normal (3), ``offset`` [m], ``scale`` [m], the law's displacement slope of the
    point [m/sqrt(J)]."""
    plane, scale = constants[3], constants[4]
    largest_projections(constants, block, columns, first, 1, out, k)
    out[k] = -((out[k] - plane) / scale)
    if sublevel:
        bound_offset[t] = (projection(constants, positions_v, first) - plane) / scale
        bound_slope[t] = constants[5] / scale


@exact_jit
def sphere_half_space_reduce(constants, first, v, extremes, block, columns, positions_v, torque_offset, sublevel,
                             out, k, bound_offset, bound_slope, t):  # pragma: no cover - compiled
    """:class:`~cerg_gym.constraints.base.CompiledTerm`'s function of
    :class:`~cerg_gym.constraints.SphereHalfSpace`. ``constants``: the unit normal (3), ``offset`` [m],
    ``scale`` [m], the ``m`` radii [m], the law's ``m`` displacement slopes [m/sqrt(J)]."""
    plane, scale = constants[3], constants[4]
    m = (constants.shape[0] - 5) // 2
    largest_projections(constants, block, columns, first, m, out, k)
    for p in range(m):
        out[k + p] = -((out[k + p] + constants[5 + p] - plane) / scale)
    if sublevel:
        for p in range(m):
            bound_offset[t + p] = (projection(constants, positions_v, first + p) + constants[5 + p] - plane) / scale
            bound_slope[t + p] = constants[5 + m + p] / scale


def set_plane(surface) -> None:
    """Check a plane constraint's ``normal``, ``offset`` [m] and ``scale`` [m] (errors name the class) and
    store the normalised normal in ``normal`` (a tuple) and ``_unit`` (a read-only array)."""
    kind = type(surface).__name__
    normal = np.asarray(surface.normal, dtype=float)
    if normal.shape != (3,) or not np.all(np.isfinite(normal)) or np.linalg.norm(normal) < 1e-9:
        raise ConfigError(f"{kind} normal must be a non-zero finite 3-vector, got {surface.normal!r}")
    if not np.isfinite(surface.offset):
        raise ConfigError(f"{kind} offset must be finite [m], got {surface.offset!r}")
    if not surface.scale > 0:
        raise ConfigError(f"{kind} scale must be > 0 [m], got {surface.scale!r}")
    set_stiffness(surface)
    unit = normal / np.linalg.norm(normal)
    unit.setflags(write=False)
    object.__setattr__(surface, "normal", tuple(float(x) for x in unit))
    object.__setattr__(surface, "offset", float(surface.offset))
    object.__setattr__(surface, "_unit", unit)


def set_stiffness(surface) -> None:
    """Check a soft surface's ``stiffness`` (``None`` or positive finite [N/m]; the error names the class)
    and store it as a float."""
    stiffness = surface.stiffness
    if stiffness is not None and (isinstance(stiffness, bool) or not (np.isfinite(stiffness) and stiffness > 0)):
        raise ConfigError(f"{type(surface).__name__} stiffness must be None or a positive finite stiffness [N/m], "
                          f"got {stiffness!r}")
    object.__setattr__(surface, "stiffness", None if stiffness is None else float(stiffness))


def spring_energy(stiffness: float | None, depth: float) -> float:
    """``1/2 k max(depth, 0)^2`` [J]: what a surface of stiffness ``k`` [N/m] (``None``: none counted)
    stores when pressed ``depth`` [m] in."""
    if stiffness is None or not depth > 0:
        return 0.0
    return 0.5 * stiffness * depth * depth
