"""The chain kernel's compiled kinematics helpers (:mod:`cerg_gym.prediction.chain_kernel`): ``sin`` and ``cos``
of one angle from one argument reduction, and the world position of a point on the chain at one
configuration. A change here recompiles the kernels that call them (:func:`cerg_gym.compiled.recompile_with`)."""

from __future__ import annotations

import numpy as np

from cerg_gym.compiled import fast_jit as _jit


# sin and cos of one angle from one argument reduction (fdlibm's: pi/2 in 33-bit parts, so j * part is
# exact for |j| < 2^20) and fdlibm's polynomials on [-pi/4, pi/4] (__kernel_sin, __kernel_cos): within
# 1 ulp of the library's for |x| < 100, 2 ulp below _SINCOS_LIMIT; beyond it, and for inf and nan, the
# library's functions. Inlined, with one predictable branch, it overlaps with the work around it.
_SINCOS_LIMIT = 1.0e5
_TWO_OVER_PI = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
_PIO2_3T = 8.47842766036889956997e-32
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11


@_jit(inline="always")
def _sincos(x):  # pragma: no cover
    """``(cos x, sin x)``."""
    if not abs(x) < _SINCOS_LIMIT:
        return np.cos(x), np.sin(x)
    j = np.floor(x * _TWO_OVER_PI + 0.5)
    r = (((x - j * _PIO2_1) - j * _PIO2_2) - j * _PIO2_3) - j * _PIO2_3T
    z = r * r
    sine = r + (z * r) * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    half = 0.5 * z
    w = 1.0 - half
    cosine = w + (((1.0 - w) - half) + (z * z) * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6))))))
    # x = j pi/2 + r: swap for odd j, then the signs (no branch: the quadrant varies from joint to joint)
    quadrant = int(j) & 3
    odd = quadrant & 1
    first = sine if odd else cosine
    second = cosine if odd else sine
    return first * (1.0 - ((quadrant + 1) & 2)), second * (1.0 - (quadrant & 2))


@_jit
def _point_at(parent, placement_rotation, placement_translation, joint, offset, q):  # pragma: no cover
    """World position of the point ``offset`` in joint ``joint``'s (turned) frame at ``q``: the rollout's
    kinematics, base out, for that joint's path alone."""
    n = q.shape[0]
    rot = np.empty((n, 3, 3))
    org = np.empty((n, 3))
    for i in range(joint + 1):  # a parent's index is below its child's
        c, s = _sincos(q[i])
        local = np.empty((3, 3))
        for a in range(3):  # L = P_i Rz(q_i)
            local[a, 0] = c * placement_rotation[i, a, 0] + s * placement_rotation[i, a, 1]
            local[a, 1] = c * placement_rotation[i, a, 1] - s * placement_rotation[i, a, 0]
            local[a, 2] = placement_rotation[i, a, 2]
        p = parent[i]
        for a in range(3):
            if p < 0:
                org[i, a] = placement_translation[i, a]
                for b in range(3):
                    rot[i, a, b] = local[a, b]
            else:
                org[i, a] = org[p, a] + (rot[p, a, 0] * placement_translation[i, 0]
                                         + rot[p, a, 1] * placement_translation[i, 1]
                                         + rot[p, a, 2] * placement_translation[i, 2])
                for b in range(3):
                    rot[i, a, b] = rot[p, a, 0] * local[0, b] + rot[p, a, 1] * local[1, b] + rot[p, a, 2] * local[2, b]
    position = np.empty(3)
    for a in range(3):
        position[a] = (org[joint, a] + rot[joint, a, 0] * offset[0] + rot[joint, a, 1] * offset[1]
                       + rot[joint, a, 2] * offset[2])
    return position
