"""A compiled closed-loop kernel: symplectic Euler of joint PD + gravity on a revolute chain (DESIGN §5).

The kernel integrates ``M(q) qdd + C(q, qd) qd + g(q) = u``, ``u = -Kp (q - v) - Kd qd + g(q)`` with
the reference predictor's scheme (eq. 11), ``qd+ = qd + dt qdd``, ``q+ = q + dt qd+``, for a fixed-base
tree of revolute joints (every parent index below its child's), entirely in compiled code: no Python
work per step. Gravity compensation cancels ``g`` in the dynamics, so each step solves
``M qdd = -Kp (q - v) - Kd qd - C qd``; ``g(q)`` is still computed for the recorded torque ``u``.

Everything is computed in world coordinates, joint by joint, from the parameters Pinocchio's model
holds (joint placements, unit axes, masses, centres of mass, rotational inertias, armature):

* kinematics: ``R_i = R_parent P_i Rz(q_i)``, joint origin ``o_i``, world axis ``z_i`` (the third
  column of ``R_i``), centre of mass ``c_i``, world inertia about it ``I_i = R_i Ib_i R_i'``; each joint
  frame is first turned so that its axis is its local ``z`` (``fast_prediction.chain_parameters``);
* ``C qd`` and ``g``: recursive Newton-Euler with ``qdd = 0`` (velocity products only) and a separate
  weight pass, ``tau_i = z_i . sum over the subtree of (moment about o_i)``;
* ``M``: composite rigid bodies: the momentum of subtree ``j`` rotating about ``z_j`` at unit speed,
  projected on every ancestor axis, plus the armature on the diagonal; a Cholesky solve gives ``qdd``;
* the Lyapunov function of the law, ``V = 1/2 qd' M qd + 1/2 (q - v)' Kp (q - v)`` (eq. 5), and the
  world positions of requested points, at every sample.

One row per sample ``k = 0 .. N``: ``q`` (n), ``qd`` (n), ``u`` (n), ``V`` (1), then 3 per point. A
non-finite sample (a diverging prediction) and every later one are ``nan``.

``numba`` compiles the kernel (cached on disk next to this file); without it ``AVAILABLE`` is False and
callers fall back to another predictor. Functions release the GIL, so threads run batches in parallel.
"""

from __future__ import annotations

import numpy as np

try:  # an optional accelerator: the package works (more slowly) without it
    import numba

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = None
    AVAILABLE = False


def _jit(function):
    if not AVAILABLE:
        return function
    # "contract" lets LLVM fuse a * b + c into one FMA (about 10 % faster, differences ~1e-15); none of
    # the flags that assume finite values, so a diverging prediction is still seen as non-finite
    return numba.njit(cache=True, nogil=True, fastmath={"contract"}, error_model="numpy")(function)


@_jit
def _rollout(parent, placement_rotation, placement_translation, mass, lever, inertia, armature,
             gravity, kp, kd, point_joint, point_offset, q0, qd0, v, dt, out, extremes):  # pragma: no cover
    """Fill ``out`` (N + 1, 3n + 1 + 3P) with the trajectory from ``(q0, qd0)`` under constant ``v``, and
    ``extremes`` (2, 3n) with the smallest and largest ``q``, ``qd``, ``u`` over the samples."""
    n = q0.shape[0]
    rows = out.shape[0]
    npoints = point_joint.shape[0]
    rot = np.empty((n, 3, 3))
    org = np.empty((n, 3))
    zax = np.empty((n, 3))
    com = np.empty((n, 3))
    inw = np.empty((n, 3, 3))
    omega = np.empty((n, 3))
    alpha = np.empty((n, 3))
    acc_o = np.empty((n, 3))
    force = np.empty((n, 3))  # every per-body array is overwritten before it is read, each step
    moment = np.empty((n, 3))
    weight_moment = np.empty((n, 3))
    weight_force = np.empty((n, 3))
    cmass = np.empty(n)
    cfirst = np.empty((n, 3))
    csecond = np.empty((n, 3, 3))
    cinertia = np.empty((n, 3, 3))
    mm = np.empty((n, n))
    bias = np.empty(n)
    grav = np.empty(n)
    rhs = np.empty(n)
    inverse_diagonal = np.empty(n)
    q = q0.copy()
    qd = qd0.copy()
    local = np.empty((3, 3))
    tmp = np.empty((3, 3))
    mom = np.empty(3)
    lin = np.empty(3)
    for k in range(rows):
        # ---------------------------------------------------------------- kinematics
        for i in range(n):
            p = parent[i]
            c, s = np.cos(q[i]), np.sin(q[i])
            # P_i Rz(q_i): columns x and y turn, z (the joint axis) stays
            for a in range(3):
                px, py = placement_rotation[i, a, 0], placement_rotation[i, a, 1]
                local[a, 0] = c * px + s * py
                local[a, 1] = c * py - s * px
                local[a, 2] = placement_rotation[i, a, 2]
            if p < 0:
                for a in range(3):
                    org[i, a] = placement_translation[i, a]
                    for b in range(3):
                        rot[i, a, b] = local[a, b]
            else:
                for a in range(3):
                    org[i, a] = (org[p, a] + rot[p, a, 0] * placement_translation[i, 0]
                                 + rot[p, a, 1] * placement_translation[i, 1]
                                 + rot[p, a, 2] * placement_translation[i, 2])
                    for b in range(3):
                        rot[i, a, b] = rot[p, a, 0] * local[0, b] + rot[p, a, 1] * local[1, b] + rot[p, a, 2] * local[2, b]
            for a in range(3):
                zax[i, a] = rot[i, a, 2]
                com[i, a] = org[i, a] + rot[i, a, 0] * lever[i, 0] + rot[i, a, 1] * lever[i, 1] + rot[i, a, 2] * lever[i, 2]
            # world inertia about the centre of mass: R Ib R'
            for a in range(3):
                for b in range(3):
                    tmp[a, b] = rot[i, a, 0] * inertia[i, 0, b] + rot[i, a, 1] * inertia[i, 1, b] + rot[i, a, 2] * inertia[i, 2, b]
            for a in range(3):
                for b in range(a, 3):
                    value = tmp[a, 0] * rot[i, b, 0] + tmp[a, 1] * rot[i, b, 1] + tmp[a, 2] * rot[i, b, 2]
                    inw[i, a, b] = value
                    inw[i, b, a] = value

        # ---------------------------------------------------------------- velocity products (RNEA, qdd = 0)
        for i in range(n):
            p = parent[i]
            if p < 0:
                for a in range(3):
                    omega[i, a] = zax[i, a] * qd[i]
                    alpha[i, a] = 0.0
                    acc_o[i, a] = 0.0
            else:
                wx, wy, wz = omega[p, 0], omega[p, 1], omega[p, 2]
                dx, dy, dz = org[i, 0] - org[p, 0], org[i, 1] - org[p, 1], org[i, 2] - org[p, 2]
                # w x d, then w x (w x d)
                ux, uy, uz = wy * dz - wz * dy, wz * dx - wx * dz, wx * dy - wy * dx
                ex, ey, ez = alpha[p, 0], alpha[p, 1], alpha[p, 2]
                acc_o[i, 0] = acc_o[p, 0] + (ey * dz - ez * dy) + (wy * uz - wz * uy)
                acc_o[i, 1] = acc_o[p, 1] + (ez * dx - ex * dz) + (wz * ux - wx * uz)
                acc_o[i, 2] = acc_o[p, 2] + (ex * dy - ey * dx) + (wx * uy - wy * ux)
                zx, zy, zz = zax[i, 0], zax[i, 1], zax[i, 2]
                alpha[i, 0] = ex + (wy * zz - wz * zy) * qd[i]
                alpha[i, 1] = ey + (wz * zx - wx * zz) * qd[i]
                alpha[i, 2] = ez + (wx * zy - wy * zx) * qd[i]
                omega[i, 0] = wx + zx * qd[i]
                omega[i, 1] = wy + zy * qd[i]
                omega[i, 2] = wz + zz * qd[i]
        for i in range(n):
            m = mass[i]
            rx, ry, rz = com[i, 0] - org[i, 0], com[i, 1] - org[i, 1], com[i, 2] - org[i, 2]
            wx, wy, wz = omega[i, 0], omega[i, 1], omega[i, 2]
            ex, ey, ez = alpha[i, 0], alpha[i, 1], alpha[i, 2]
            ux, uy, uz = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx
            acx = acc_o[i, 0] + (ey * rz - ez * ry) + (wy * uz - wz * uy)
            acy = acc_o[i, 1] + (ez * rx - ex * rz) + (wz * ux - wx * uz)
            acz = acc_o[i, 2] + (ex * ry - ey * rx) + (wx * uy - wy * ux)
            fx, fy, fz = m * acx, m * acy, m * acz
            # I alpha + w x (I w), about the centre of mass
            iwx = inw[i, 0, 0] * wx + inw[i, 0, 1] * wy + inw[i, 0, 2] * wz
            iwy = inw[i, 1, 0] * wx + inw[i, 1, 1] * wy + inw[i, 1, 2] * wz
            iwz = inw[i, 2, 0] * wx + inw[i, 2, 1] * wy + inw[i, 2, 2] * wz
            nx = inw[i, 0, 0] * ex + inw[i, 0, 1] * ey + inw[i, 0, 2] * ez + (wy * iwz - wz * iwy)
            ny = inw[i, 1, 0] * ex + inw[i, 1, 1] * ey + inw[i, 1, 2] * ez + (wz * iwx - wx * iwz)
            nz = inw[i, 2, 0] * ex + inw[i, 2, 1] * ey + inw[i, 2, 2] * ez + (wx * iwy - wy * iwx)
            # own wrench, moment taken about the joint origin o_i
            force[i, 0], force[i, 1], force[i, 2] = fx, fy, fz
            moment[i, 0] = nx + (ry * fz - rz * fy)
            moment[i, 1] = ny + (rz * fx - rx * fz)
            moment[i, 2] = nz + (rx * fy - ry * fx)
            gx, gy, gz = -m * gravity[0], -m * gravity[1], -m * gravity[2]
            weight_force[i, 0], weight_force[i, 1], weight_force[i, 2] = gx, gy, gz
            weight_moment[i, 0] = ry * gz - rz * gy
            weight_moment[i, 1] = rz * gx - rx * gz
            weight_moment[i, 2] = rx * gy - ry * gx
            # composite-body sums of the subtree, started with the body itself
            cmass[i] = m
            for a in range(3):
                cfirst[i, a] = m * com[i, a]
                for b in range(3):
                    csecond[i, a, b] = m * com[i, a] * com[i, b]
                    cinertia[i, a, b] = inw[i, a, b]
        for i in range(n - 1, -1, -1):
            bias[i] = zax[i, 0] * moment[i, 0] + zax[i, 1] * moment[i, 1] + zax[i, 2] * moment[i, 2]
            grav[i] = (zax[i, 0] * weight_moment[i, 0] + zax[i, 1] * weight_moment[i, 1]
                       + zax[i, 2] * weight_moment[i, 2])
            p = parent[i]
            if p >= 0:
                dx, dy, dz = org[i, 0] - org[p, 0], org[i, 1] - org[p, 1], org[i, 2] - org[p, 2]
                fx, fy, fz = force[i, 0], force[i, 1], force[i, 2]
                moment[p, 0] += moment[i, 0] + (dy * fz - dz * fy)
                moment[p, 1] += moment[i, 1] + (dz * fx - dx * fz)
                moment[p, 2] += moment[i, 2] + (dx * fy - dy * fx)
                force[p, 0] += fx
                force[p, 1] += fy
                force[p, 2] += fz
                fx, fy, fz = weight_force[i, 0], weight_force[i, 1], weight_force[i, 2]
                weight_moment[p, 0] += weight_moment[i, 0] + (dy * fz - dz * fy)
                weight_moment[p, 1] += weight_moment[i, 1] + (dz * fx - dx * fz)
                weight_moment[p, 2] += weight_moment[i, 2] + (dx * fy - dy * fx)
                weight_force[p, 0] += fx
                weight_force[p, 1] += fy
                weight_force[p, 2] += fz
                cmass[p] += cmass[i]
                for a in range(3):
                    cfirst[p, a] += cfirst[i, a]
                    for b in range(3):
                        csecond[p, a, b] += csecond[i, a, b]
                        cinertia[p, a, b] += cinertia[i, a, b]

        # ---------------------------------------------------------------- mass matrix (composite bodies)
        mm[:, :] = 0.0  # entries of joints on different branches stay zero
        for j in range(n):
            zx, zy, zz = zax[j, 0], zax[j, 1], zax[j, 2]
            ox, oy, oz = org[j, 0], org[j, 1], org[j, 2]
            mc = cmass[j]
            hx, hy, hz = cfirst[j, 0], cfirst[j, 1], cfirst[j, 2]
            # linear momentum of subtree j at unit speed about (o_j, z_j): z x (h - m o)
            px, py, pz = hx - mc * ox, hy - mc * oy, hz - mc * oz
            lin[0], lin[1], lin[2] = zy * pz - zz * py, zz * px - zx * pz, zx * py - zy * px
            # angular momentum about o_j: Isum z + sum m [(c'.c') z - (c'.z) c'],  c' = c - o
            trace = csecond[j, 0, 0] + csecond[j, 1, 1] + csecond[j, 2, 2]
            cc = trace - 2.0 * (hx * ox + hy * oy + hz * oz) + mc * (ox * ox + oy * oy + oz * oz)
            oz_dot = ox * zx + oy * zy + oz * zz
            hz_dot = hx * zx + hy * zy + hz * zz
            for a in range(3):
                sz = csecond[j, a, 0] * zx + csecond[j, a, 1] * zy + csecond[j, a, 2] * zz
                iz = cinertia[j, a, 0] * zx + cinertia[j, a, 1] * zy + cinertia[j, a, 2] * zz
                oa = org[j, a]
                mom[a] = iz + cc * zax[j, a] - (sz - oz_dot * cfirst[j, a] - hz_dot * oa + mc * oz_dot * oa)
            i = j
            while i >= 0:
                dx, dy, dz = ox - org[i, 0], oy - org[i, 1], oz - org[i, 2]
                tx = mom[0] + (dy * lin[2] - dz * lin[1])
                ty = mom[1] + (dz * lin[0] - dx * lin[2])
                tz = mom[2] + (dx * lin[1] - dy * lin[0])
                value = zax[i, 0] * tx + zax[i, 1] * ty + zax[i, 2] * tz
                mm[i, j] = value
                mm[j, i] = value
                i = parent[i]
            mm[j, j] += armature[j]
        # ---------------------------------------------------------------- the sample row
        kinetic = 0.0
        potential = 0.0
        for i in range(n):
            row_sum = 0.0
            for j in range(n):
                row_sum += mm[i, j] * qd[j]
            kinetic += qd[i] * row_sum
            error = q[i] - v[i]
            potential += kp[i] * error * error
            pd = -kp[i] * error - kd[i] * qd[i]
            rhs[i] = pd - bias[i]
            out[k, i] = q[i]
            out[k, n + i] = qd[i]
            out[k, 2 * n + i] = pd + grav[i]
        out[k, 3 * n] = 0.5 * kinetic + 0.5 * potential
        for pt in range(npoints):
            jp = point_joint[pt]
            for a in range(3):
                if jp < 0:
                    out[k, 3 * n + 1 + 3 * pt + a] = point_offset[pt, a]
                else:
                    out[k, 3 * n + 1 + 3 * pt + a] = (org[jp, a] + rot[jp, a, 0] * point_offset[pt, 0]
                                                      + rot[jp, a, 1] * point_offset[pt, 1]
                                                      + rot[jp, a, 2] * point_offset[pt, 2])
        finite = True
        for col in range(out.shape[1]):
            if not np.isfinite(out[k, col]):
                finite = False
        if not finite:
            out[k:, :] = np.nan
            extremes[:, :] = np.nan
            return
        for col in range(3 * n):
            value = out[k, col]
            if k == 0 or value < extremes[0, col]:
                extremes[0, col] = value
            if k == 0 or value > extremes[1, col]:
                extremes[1, col] = value
        if k == rows - 1:
            return

        # ---------------------------------------------------------------- M qdd = rhs (Cholesky), then Euler
        for j in range(n):  # M = L L', L in the lower triangle of mm, 1 / L_jj in inverse_diagonal
            diag = mm[j, j]
            for a in range(j):
                diag -= mm[j, a] * mm[j, a]
            if not diag > 0.0:  # not positive definite: the prediction cannot go on
                out[k + 1:, :] = np.nan
                extremes[:, :] = np.nan
                return
            inverse = 1.0 / np.sqrt(diag)
            inverse_diagonal[j] = inverse
            for i in range(j + 1, n):
                value = mm[i, j]
                for a in range(j):
                    value -= mm[i, a] * mm[j, a]
                mm[i, j] = value * inverse
        for i in range(n):  # forward: L y = rhs
            value = rhs[i]
            for a in range(i):
                value -= mm[i, a] * rhs[a]
            rhs[i] = value * inverse_diagonal[i]
        for i in range(n - 1, -1, -1):  # backward: L' qdd = y
            value = rhs[i]
            for a in range(i + 1, n):
                value -= mm[a, i] * rhs[a]
            rhs[i] = value * inverse_diagonal[i]
        for i in range(n):
            qd[i] += dt * rhs[i]
            q[i] += dt * qd[i]


@_jit
def _rollout_batch(parent, placement_rotation, placement_translation, mass, lever, inertia, armature,
                   gravity, kp, kd, point_joint, point_offset, qs, qds, vs, dt, out, extremes):  # pragma: no cover
    """``_rollout`` for every row of ``qs``, ``qds``, ``vs`` (B, n) into ``out`` (B, N + 1, columns) and
    ``extremes`` (B, 2, 3n)."""
    for b in range(qs.shape[0]):
        _rollout(parent, placement_rotation, placement_translation, mass, lever, inertia, armature,
                 gravity, kp, kd, point_joint, point_offset, qs[b], qds[b], vs[b], dt, out[b], extremes[b])


def rollout_batch(params: tuple, qs: np.ndarray, qds: np.ndarray, vs: np.ndarray, dt: float,
                  out: np.ndarray, extremes: np.ndarray) -> None:
    """Run the kernel for a batch (B, n) of initial states and references: ``params`` from
    ``fast_prediction.chain_parameters``; fills ``out`` (B, N + 1, columns) and ``extremes`` (B, 2, 3n)."""
    _rollout_batch(*params, qs, qds, vs, dt, out, extremes)
