"""A compiled closed-loop kernel: symplectic Euler of a PD law + gravity on a revolute chain (docs/design.md §7).

It integrates ``M(q) qdd + C(q, qd) qd + g(q) = u`` under the law family of :class:`cerg_gym.controllers.ChainLaw`,
``u = -Kp (q - v) - sat(Kd qd) - kp_f J_f(q)' (f(q) - f(v)) + g(q)``, with the reference predictor's scheme
(eq. 11), ``qd+ = qd + dt qdd``, ``q+ = q + dt qd+``, for a fixed-base tree of revolute joints (every parent
index below its child's), in compiled code: no Python work per step. Gravity compensation cancels ``g``, so
each step solves ``M qdd = -Kp (q - v) - sat(Kd qd) - C qd``; ``g(q)`` is still computed for the torque ``u``.

All in world coordinates from Pinocchio's parameters, spatial vectors about the world origin: kinematics and
velocities base out, per-body inertia, momentum and kinetic energy, ``qdd`` by the articulated-body algorithm
(every ``D > 0`` exactly when ``M`` is positive definite; else the prediction ends, ``nan``), ``g`` from the
subtree weights, ``V`` and the requested points at every sample (docs/equations.md, E7).

A law is its terms in this family (``GovernedLaw.chain_form``; the kernel knows no law by name): ``JointPD``
``Kp, Kd``; ``BoundedDampingPD`` those and the clip ``sat`` to ``+-kd_i w_i`` (``inf`` for the others: the same
numbers); ``EndEffectorPD`` ``Kd`` and the point spring ``kp_f``, its potential ``1/2 kp_f |f(q) - f(v)|^2`` in
place of the joint one, the ``control`` argument (``None``: compiled out, a branch numba prunes).

One row per sample ``k = 0 .. N``: ``q`` (n), ``qd`` (n), ``u`` (n), ``V`` (1), then 3 per point; a non-finite
sample (a diverging prediction), every later one and the extremes are ``nan``.

``numba`` compiles the kernel (:func:`cerg_gym.compiled.fast_jit`, cached on disk next to this file, and
recompiled when its callees in :mod:`cerg_gym.prediction.chain_kinematics` change: ``recompile_with``); without
it ``AVAILABLE`` is False and callers fall back to another predictor. Functions release the GIL.
"""

from __future__ import annotations

import numpy as np

from cerg_gym.compiled import AVAILABLE, fast_jit as _jit, numba, recompile_with  # noqa: F401  (read by callers)
from cerg_gym.prediction import chain_kinematics
from cerg_gym.prediction.chain_kinematics import _point_at, _sincos


@_jit
def _rollout(parent, placement_rotation, placement_translation, mass, lever, inertia, armature,
             gravity, kp, kd, damping_limit, control, point_joint, point_offset, q0, qd0, v, dt, out,
             extremes):  # pragma: no cover
    """Fill ``out`` (N + 1, 3n + 1 + 3P) with the trajectory from ``(q0, qd0)`` under constant ``v``, and
    ``extremes`` (2, 3n) with the smallest and largest ``q``, ``qd``, ``u`` over the samples. The law's terms
    (``ChainLaw``): the joint spring ``kp`` and damping ``kd`` (clipped to ``+-damping_limit``), and when
    ``control`` is not ``None`` the point spring of the point ``control[2:5]`` in the (turned) frame of joint
    ``int(control[0])``, stiffness ``control[1]``, in place of the joint spring.

    Over 120 lines, as one compiled loop over the samples whose passes share per-body values: the product's
    hot loop (a run-time branch in it cost 2.7-7.6 %, measured when the point spring was added)."""
    n = q0.shape[0]
    controlled, point_kp, target = -1, 0.0, np.zeros(3)
    if control is not None:  # f(v), the end-effector law's set point
        controlled, point_kp = int(control[0]), control[1]
        target = _point_at(parent, placement_rotation, placement_translation, controlled, control[2:5], v)
    rows = out.shape[0]
    npoints = point_joint.shape[0]
    # Per-body work arrays, each overwritten before it is read, every step; 3x3 matrices row-major.
    # The passes through the tree (each body waits for its parent, or for its children) are loops of
    # their own, apart from the per-body work.
    rot = np.empty((n, 9))  # R_i
    org = np.empty((n, 3))  # o_i
    axis = np.empty((n, 6))  # s_i = (z_i, o_i x z_i)
    vel = np.empty((n, 6))  # V_i = (w_i, velocity of the body point at the world origin)
    bias_acc = np.empty((n, 6))  # c_i = V_parent x s_i qd_i
    art = np.empty((n, 21))  # articulated inertia [[A, B], [B', C]]: A (6, upper), B (9), C (6, upper)
    art_bias = np.empty((n, 6))  # articulated bias force p_i (moment about the origin, force)
    weight = np.empty((n, 4))  # mass and first moment m c, summed over the subtree: g(q)
    law = np.empty(n)  # the PD part of the torque, -Kp (q - v) - sat(Kd qd)
    gain = np.empty((n, 6))  # W_i = U_i / D_i, U_i = I^A_i s_i
    free = np.empty(n)  # (u_i - U_i' c_i) / D_i, u_i = tau_i - s_i' p_i
    acc = np.empty((n, 6))  # spatial accelerations
    q = q0.copy()
    qd = qd0.copy()
    cosq = np.empty(n)  # cos q, sin q: computed where q is updated, in a pass that waits on latency anyway
    sinq = np.empty(n)
    for i in range(n):
        cosq[i], sinq[i] = _sincos(q[i])
    gx, gy, gz = gravity[0], gravity[1], gravity[2]
    # the running extremes in this call's own memory, copied out at the end: threads integrating
    # neighbouring rows of one batch would otherwise write one cache line at every sample
    ends = np.empty((2, 3 * n))
    ends[0, :] = np.inf  # so that row 0 sets them; then a plain min / max per sample
    ends[1, :] = -np.inf
    for k in range(rows):
        # ------------------------------------------ kinematics and velocities, from the base out
        for i in range(n):
            p = parent[i]
            qdi = qd[i]
            c, s = cosq[i], sinq[i]
            # L = P_i Rz(q_i): columns x and y turn, z (the joint axis) stays
            p00, p01 = placement_rotation[i, 0, 0], placement_rotation[i, 0, 1]
            p10, p11 = placement_rotation[i, 1, 0], placement_rotation[i, 1, 1]
            p20, p21 = placement_rotation[i, 2, 0], placement_rotation[i, 2, 1]
            l00, l01, l02 = c * p00 + s * p01, c * p01 - s * p00, placement_rotation[i, 0, 2]
            l10, l11, l12 = c * p10 + s * p11, c * p11 - s * p10, placement_rotation[i, 1, 2]
            l20, l21, l22 = c * p20 + s * p21, c * p21 - s * p20, placement_rotation[i, 2, 2]
            tx, ty, tz = placement_translation[i, 0], placement_translation[i, 1], placement_translation[i, 2]
            if p < 0:
                r00, r01, r02, r10, r11, r12, r20, r21, r22 = l00, l01, l02, l10, l11, l12, l20, l21, l22
                ox, oy, oz = tx, ty, tz
                pwx, pwy, pwz, pvx, pvy, pvz = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            else:
                a00, a01, a02 = rot[p, 0], rot[p, 1], rot[p, 2]
                a10, a11, a12 = rot[p, 3], rot[p, 4], rot[p, 5]
                a20, a21, a22 = rot[p, 6], rot[p, 7], rot[p, 8]
                r00 = a00 * l00 + a01 * l10 + a02 * l20
                r01 = a00 * l01 + a01 * l11 + a02 * l21
                r02 = a00 * l02 + a01 * l12 + a02 * l22
                r10 = a10 * l00 + a11 * l10 + a12 * l20
                r11 = a10 * l01 + a11 * l11 + a12 * l21
                r12 = a10 * l02 + a11 * l12 + a12 * l22
                r20 = a20 * l00 + a21 * l10 + a22 * l20
                r21 = a20 * l01 + a21 * l11 + a22 * l21
                r22 = a20 * l02 + a21 * l12 + a22 * l22
                ox = org[p, 0] + a00 * tx + a01 * ty + a02 * tz
                oy = org[p, 1] + a10 * tx + a11 * ty + a12 * tz
                oz = org[p, 2] + a20 * tx + a21 * ty + a22 * tz
                pwx, pwy, pwz = vel[p, 0], vel[p, 1], vel[p, 2]
                pvx, pvy, pvz = vel[p, 3], vel[p, 4], vel[p, 5]
            rot[i, 0], rot[i, 1], rot[i, 2] = r00, r01, r02
            rot[i, 3], rot[i, 4], rot[i, 5] = r10, r11, r12
            rot[i, 6], rot[i, 7], rot[i, 8] = r20, r21, r22
            org[i, 0], org[i, 1], org[i, 2] = ox, oy, oz
            # motion subspace about the world origin: s = (z, o x z)
            zx, zy, zz = r02, r12, r22
            yx, yy, yz = oy * zz - oz * zy, oz * zx - ox * zz, ox * zy - oy * zx
            axis[i, 0], axis[i, 1], axis[i, 2], axis[i, 3], axis[i, 4], axis[i, 5] = zx, zy, zz, yx, yy, yz
            # c = V_parent x s qd (s is fixed in the body: ds/dt = V x s, and s x s = 0)
            bias_acc[i, 0] = (pwy * zz - pwz * zy) * qdi
            bias_acc[i, 1] = (pwz * zx - pwx * zz) * qdi
            bias_acc[i, 2] = (pwx * zy - pwy * zx) * qdi
            bias_acc[i, 3] = ((pwy * yz - pwz * yy) + (pvy * zz - pvz * zy)) * qdi
            bias_acc[i, 4] = ((pwz * yx - pwx * yz) + (pvz * zx - pvx * zz)) * qdi
            bias_acc[i, 5] = ((pwx * yy - pwy * yx) + (pvx * zy - pvy * zx)) * qdi
            vel[i, 0], vel[i, 1], vel[i, 2] = pwx + zx * qdi, pwy + zy * qdi, pwz + zz * qdi
            vel[i, 3], vel[i, 4], vel[i, 5] = pvx + yx * qdi, pvy + yy * qdi, pvz + yz * qdi

        # ------------------------------------------ per body: rigid inertia, momentum, energy
        kinetic = 0.0
        potential = 0.0
        for i in range(n):
            r00, r01, r02, r10, r11, r12 = rot[i, 0], rot[i, 1], rot[i, 2], rot[i, 3], rot[i, 4], rot[i, 5]
            r20, r21, r22 = rot[i, 6], rot[i, 7], rot[i, 8]
            wx, wy, wz, vx, vy, vz = vel[i, 0], vel[i, 1], vel[i, 2], vel[i, 3], vel[i, 4], vel[i, 5]
            # centre of mass c, first moment h = m c, world inertia about c: R Ib R' (Ib symmetric)
            m = mass[i]
            bx, by, bz = lever[i, 0], lever[i, 1], lever[i, 2]
            cx = org[i, 0] + r00 * bx + r01 * by + r02 * bz
            cy = org[i, 1] + r10 * bx + r11 * by + r12 * bz
            cz = org[i, 2] + r20 * bx + r21 * by + r22 * bz
            hx, hy, hz = m * cx, m * cy, m * cz
            j00, j01, j02 = inertia[i, 0, 0], inertia[i, 0, 1], inertia[i, 0, 2]
            j11, j12, j22 = inertia[i, 1, 1], inertia[i, 1, 2], inertia[i, 2, 2]
            t00 = r00 * j00 + r01 * j01 + r02 * j02
            t01 = r00 * j01 + r01 * j11 + r02 * j12
            t02 = r00 * j02 + r01 * j12 + r02 * j22
            t10 = r10 * j00 + r11 * j01 + r12 * j02
            t11 = r10 * j01 + r11 * j11 + r12 * j12
            t12 = r10 * j02 + r11 * j12 + r12 * j22
            t20 = r20 * j00 + r21 * j01 + r22 * j02
            t21 = r20 * j01 + r21 * j11 + r22 * j12
            t22 = r20 * j02 + r21 * j12 + r22 * j22
            # rotational inertia about the origin: R Ib R' + m (|c|^2 1 - c c')
            i00 = t00 * r00 + t01 * r01 + t02 * r02 + (hy * cy + hz * cz)
            i01 = t00 * r10 + t01 * r11 + t02 * r12 - hx * cy
            i02 = t00 * r20 + t01 * r21 + t02 * r22 - hx * cz
            i11 = t10 * r10 + t11 * r11 + t12 * r12 + (hx * cx + hz * cz)
            i12 = t10 * r20 + t11 * r21 + t12 * r22 - hy * cz
            i22 = t20 * r20 + t21 * r21 + t22 * r22 + (hx * cx + hy * cy)
            # momentum I V: moment n = I_o w + h x v, force f = m v - h x w
            nx = i00 * wx + i01 * wy + i02 * wz + (hy * vz - hz * vy)
            ny = i01 * wx + i11 * wy + i12 * wz + (hz * vx - hx * vz)
            nz = i02 * wx + i12 * wy + i22 * wz + (hx * vy - hy * vx)
            fx = m * vx - (hy * wz - hz * wy)
            fy = m * vy - (hz * wx - hx * wz)
            fz = m * vz - (hx * wy - hy * wx)
            # twice the kinetic energy: V' I V, plus armature_i qd_i^2 (summed: qd' M qd)
            qdi = qd[i]
            kinetic += (wx * nx + wy * ny + wz * nz) + (vx * fx + vy * fy + vz * fz) + armature[i] * qdi * qdi
            error = q[i] - v[i]
            potential += kp[i] * error * error
            # the damping clipped (ChainLaw.damping_limit): min / max, no branch; at inf the plain product
            law[i] = -kp[i] * error - min(max(kd[i] * qdi, -damping_limit[i]), damping_limit[i])
            # the velocity-product force V x* (I V) and the body's own inertia start the articulated
            # body; the backward pass adds the children's parts into them
            art_bias[i, 0] = (wy * nz - wz * ny) + (vy * fz - vz * fy)
            art_bias[i, 1] = (wz * nx - wx * nz) + (vz * fx - vx * fz)
            art_bias[i, 2] = (wx * ny - wy * nx) + (vx * fy - vy * fx)
            art_bias[i, 3] = wy * fz - wz * fy
            art_bias[i, 4] = wz * fx - wx * fz
            art_bias[i, 5] = wx * fy - wy * fx
            art[i, 0], art[i, 1], art[i, 2], art[i, 3], art[i, 4], art[i, 5] = i00, i01, i02, i11, i12, i22
            art[i, 6], art[i, 7], art[i, 8] = 0.0, -hz, hy  # B = [h]x
            art[i, 9], art[i, 10], art[i, 11] = hz, 0.0, -hx
            art[i, 12], art[i, 13], art[i, 14] = -hy, hx, 0.0
            art[i, 15], art[i, 16], art[i, 17], art[i, 18], art[i, 19], art[i, 20] = m, 0.0, 0.0, m, 0.0, m
            weight[i, 0], weight[i, 1], weight[i, 2], weight[i, 3] = m, hx, hy, hz

        # ------------------------------------------ the end-effector law: -kp J' (f(q) - f(v)) - Kd qd
        # (in place of the joint-space law, which the loop above computed with zero gains)
        if control is not None:
            offx, offy, offz = control[2], control[3], control[4]
            b = controlled
            tipx = org[b, 0] + rot[b, 0] * offx + rot[b, 1] * offy + rot[b, 2] * offz
            tipy = org[b, 1] + rot[b, 3] * offx + rot[b, 4] * offy + rot[b, 5] * offz
            tipz = org[b, 2] + rot[b, 6] * offx + rot[b, 7] * offy + rot[b, 8] * offz
            errx, erry, errz = tipx - target[0], tipy - target[1], tipz - target[2]
            potential = point_kp * (errx * errx + erry * erry + errz * errz)
            for i in range(n):
                law[i] = -min(max(kd[i] * qd[i], -damping_limit[i]), damping_limit[i])
            i = controlled
            while i >= 0:  # the joints that move the point: its Jacobian column z_i x f + o_i x z_i
                zx, zy, zz = axis[i, 0], axis[i, 1], axis[i, 2]
                jx = (zy * tipz - zz * tipy) + axis[i, 3]
                jy = (zz * tipx - zx * tipz) + axis[i, 4]
                jz = (zx * tipy - zy * tipx) + axis[i, 5]
                law[i] -= point_kp * (jx * errx + jy * erry + jz * errz)
                i = parent[i]

        # ------------------------------------------ articulated bodies, from the leaves in
        singular = False
        for i in range(n - 1, -1, -1):
            p = parent[i]
            zx, zy, zz, yx, yy, yz = axis[i, 0], axis[i, 1], axis[i, 2], axis[i, 3], axis[i, 4], axis[i, 5]
            a00, a01, a02, a11, a12, a22 = art[i, 0], art[i, 1], art[i, 2], art[i, 3], art[i, 4], art[i, 5]
            b00, b01, b02 = art[i, 6], art[i, 7], art[i, 8]
            b10, b11, b12 = art[i, 9], art[i, 10], art[i, 11]
            b20, b21, b22 = art[i, 12], art[i, 13], art[i, 14]
            c00, c01, c02, c11, c12, c22 = art[i, 15], art[i, 16], art[i, 17], art[i, 18], art[i, 19], art[i, 20]
            # U = I^A s, D = s' U + armature (sums in halves: each body waits for its children here)
            u1x = (a00 * zx + a01 * zy + a02 * zz) + (b00 * yx + b01 * yy + b02 * yz)
            u1y = (a01 * zx + a11 * zy + a12 * zz) + (b10 * yx + b11 * yy + b12 * yz)
            u1z = (a02 * zx + a12 * zy + a22 * zz) + (b20 * yx + b21 * yy + b22 * yz)
            u2x = (b00 * zx + b10 * zy + b20 * zz) + (c00 * yx + c01 * yy + c02 * yz)
            u2y = (b01 * zx + b11 * zy + b21 * zz) + (c01 * yx + c11 * yy + c12 * yz)
            u2z = (b02 * zx + b12 * zy + b22 * zz) + (c02 * yx + c12 * yy + c22 * yz)
            d = (zx * u1x + zy * u1y + zz * u1z) + (yx * u2x + yy * u2y + yz * u2z) + armature[i]
            if not d > 0.0:  # all D_i > 0 iff M is positive definite (nan fails too)
                singular = True
            inverse = 1.0 / d
            p1x, p1y, p1z = art_bias[i, 0], art_bias[i, 1], art_bias[i, 2]
            p2x, p2y, p2z = art_bias[i, 3], art_bias[i, 4], art_bias[i, 5]
            k1x, k1y, k1z = bias_acc[i, 0], bias_acc[i, 1], bias_acc[i, 2]
            k2x, k2y, k2z = bias_acc[i, 3], bias_acc[i, 4], bias_acc[i, 5]
            # u = tau - s' p; the last pass needs qdd = (u - U' (a_parent + c)) / D = scale - W' a_parent
            ui = law[i] - ((zx * p1x + zy * p1y + zz * p1z) + (yx * p2x + yy * p2y + yz * p2z))
            scale = (ui - ((u1x * k1x + u1y * k1y + u1z * k1z) + (u2x * k2x + u2y * k2y + u2z * k2z))) * inverse
            w1x, w1y, w1z = u1x * inverse, u1y * inverse, u1z * inverse
            w2x, w2y, w2z = u2x * inverse, u2y * inverse, u2z * inverse
            gain[i, 0], gain[i, 1], gain[i, 2], gain[i, 3], gain[i, 4], gain[i, 5] = w1x, w1y, w1z, w2x, w2y, w2z
            free[i] = scale
            if p >= 0:
                # the parent's share: p^a = p^A + I^A c + U scale and I^a = I^A - U U' / D
                art_bias[p, 0] += (p1x + (a00 * k1x + a01 * k1y + a02 * k1z
                                          + b00 * k2x + b01 * k2y + b02 * k2z)) + u1x * scale
                art_bias[p, 1] += (p1y + (a01 * k1x + a11 * k1y + a12 * k1z
                                          + b10 * k2x + b11 * k2y + b12 * k2z)) + u1y * scale
                art_bias[p, 2] += (p1z + (a02 * k1x + a12 * k1y + a22 * k1z
                                          + b20 * k2x + b21 * k2y + b22 * k2z)) + u1z * scale
                art_bias[p, 3] += (p2x + (b00 * k1x + b10 * k1y + b20 * k1z
                                          + c00 * k2x + c01 * k2y + c02 * k2z)) + u2x * scale
                art_bias[p, 4] += (p2y + (b01 * k1x + b11 * k1y + b21 * k1z
                                          + c01 * k2x + c11 * k2y + c12 * k2z)) + u2y * scale
                art_bias[p, 5] += (p2z + (b02 * k1x + b12 * k1y + b22 * k1z
                                          + c02 * k2x + c12 * k2y + c22 * k2z)) + u2z * scale
                # (parent + I^A) - (U U') / D: only the last multiply-add waits for the division
                art[p, 0] = (art[p, 0] + a00) - (u1x * u1x) * inverse
                art[p, 1] = (art[p, 1] + a01) - (u1x * u1y) * inverse
                art[p, 2] = (art[p, 2] + a02) - (u1x * u1z) * inverse
                art[p, 3] = (art[p, 3] + a11) - (u1y * u1y) * inverse
                art[p, 4] = (art[p, 4] + a12) - (u1y * u1z) * inverse
                art[p, 5] = (art[p, 5] + a22) - (u1z * u1z) * inverse
                art[p, 6] = (art[p, 6] + b00) - (u1x * u2x) * inverse
                art[p, 7] = (art[p, 7] + b01) - (u1x * u2y) * inverse
                art[p, 8] = (art[p, 8] + b02) - (u1x * u2z) * inverse
                art[p, 9] = (art[p, 9] + b10) - (u1y * u2x) * inverse
                art[p, 10] = (art[p, 10] + b11) - (u1y * u2y) * inverse
                art[p, 11] = (art[p, 11] + b12) - (u1y * u2z) * inverse
                art[p, 12] = (art[p, 12] + b20) - (u1z * u2x) * inverse
                art[p, 13] = (art[p, 13] + b21) - (u1z * u2y) * inverse
                art[p, 14] = (art[p, 14] + b22) - (u1z * u2z) * inverse
                art[p, 15] = (art[p, 15] + c00) - (u2x * u2x) * inverse
                art[p, 16] = (art[p, 16] + c01) - (u2x * u2y) * inverse
                art[p, 17] = (art[p, 17] + c02) - (u2x * u2z) * inverse
                art[p, 18] = (art[p, 18] + c11) - (u2y * u2y) * inverse
                art[p, 19] = (art[p, 19] + c12) - (u2y * u2z) * inverse
                art[p, 20] = (art[p, 20] + c22) - (u2z * u2z) * inverse
                weight[p, 0] += weight[i, 0]
                weight[p, 1] += weight[i, 1]
                weight[p, 2] += weight[i, 2]
                weight[p, 3] += weight[i, 3]

        # ------------------------------------------ the sample row: q, qd, u = PD + g(q), V, points
        nonfinite = 0.0  # value * 0.0 is 0 for a finite value, nan for inf or nan: no branch per value
        for i in range(n):
            qi = q[i]
            qdi = qd[i]
            # g_i = z_i . (moment about o_i of the subtree's weights) = -z_i . ((h - M o_i) x gravity)
            msub = weight[i, 0]
            ex = weight[i, 1] - msub * org[i, 0]
            ey = weight[i, 2] - msub * org[i, 1]
            ez = weight[i, 3] - msub * org[i, 2]
            torque = law[i] - (axis[i, 0] * (ey * gz - ez * gy) + axis[i, 1] * (ez * gx - ex * gz)
                               + axis[i, 2] * (ex * gy - ey * gx))
            out[k, i] = qi
            out[k, n + i] = qdi
            out[k, 2 * n + i] = torque
            nonfinite += qi * 0.0 + qdi * 0.0 + torque * 0.0
            # branch-free min / max (a non-finite row overwrites them with nan below)
            lo, hi = ends[0, i], ends[1, i]
            ends[0, i] = qi if qi < lo else lo
            ends[1, i] = qi if qi > hi else hi
            lo, hi = ends[0, n + i], ends[1, n + i]
            ends[0, n + i] = qdi if qdi < lo else lo
            ends[1, n + i] = qdi if qdi > hi else hi
            lo, hi = ends[0, 2 * n + i], ends[1, 2 * n + i]
            ends[0, 2 * n + i] = torque if torque < lo else lo
            ends[1, 2 * n + i] = torque if torque > hi else hi
        energy = 0.5 * kinetic + 0.5 * potential
        out[k, 3 * n] = energy
        nonfinite += energy * 0.0
        # points: finite whenever q is (rotations are bounded), so not checked; a joint's frame is
        # loaded once for a run of its points
        last = -2
        ox = oy = oz = 0.0
        r00 = r01 = r02 = r10 = r11 = r12 = r20 = r21 = r22 = 0.0
        for pt in range(npoints):
            jp = point_joint[pt]
            if jp != last:
                last = jp
                if jp < 0:  # fixed in the world
                    ox, oy, oz = 0.0, 0.0, 0.0
                    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
                else:
                    ox, oy, oz = org[jp, 0], org[jp, 1], org[jp, 2]
                    r00, r01, r02 = rot[jp, 0], rot[jp, 1], rot[jp, 2]
                    r10, r11, r12 = rot[jp, 3], rot[jp, 4], rot[jp, 5]
                    r20, r21, r22 = rot[jp, 6], rot[jp, 7], rot[jp, 8]
            dx, dy, dz = point_offset[pt, 0], point_offset[pt, 1], point_offset[pt, 2]
            col = 3 * n + 1 + 3 * pt
            out[k, col] = ox + r00 * dx + r01 * dy + r02 * dz
            out[k, col + 1] = oy + r10 * dx + r11 * dy + r12 * dz
            out[k, col + 2] = oz + r20 * dx + r21 * dy + r22 * dz
        if not nonfinite == 0.0:
            out[k:, :] = np.nan
            extremes[:, :] = np.nan
            return
        if k == rows - 1:
            extremes[:, :] = ends
            return
        if singular:  # not positive definite: the prediction cannot go on
            out[k + 1:, :] = np.nan
            extremes[:, :] = np.nan
            return

        # ------------------------------------------ accelerations from the base out, symplectic Euler
        for i in range(n):
            p = parent[i]
            qdd = free[i]
            e1x, e1y, e1z = bias_acc[i, 0], bias_acc[i, 1], bias_acc[i, 2]
            e2x, e2y, e2z = bias_acc[i, 3], bias_acc[i, 4], bias_acc[i, 5]
            if p >= 0:  # a body on the fixed base starts from rest (gravity is compensated)
                f1x, f1y, f1z, f2x, f2y, f2z = acc[p, 0], acc[p, 1], acc[p, 2], acc[p, 3], acc[p, 4], acc[p, 5]
                qdd -= ((gain[i, 0] * f1x + gain[i, 1] * f1y + gain[i, 2] * f1z)
                        + (gain[i, 3] * f2x + gain[i, 4] * f2y + gain[i, 5] * f2z))
                e1x += f1x
                e1y += f1y
                e1z += f1z
                e2x += f2x
                e2y += f2y
                e2z += f2z
            acc[i, 0] = e1x + axis[i, 0] * qdd
            acc[i, 1] = e1y + axis[i, 1] * qdd
            acc[i, 2] = e1z + axis[i, 2] * qdd
            acc[i, 3] = e2x + axis[i, 3] * qdd
            acc[i, 4] = e2y + axis[i, 4] * qdd
            acc[i, 5] = e2z + axis[i, 5] * qdd
            qd[i] += dt * qdd
            q[i] += dt * qd[i]
            cosq[i], sinq[i] = _sincos(q[i])


@_jit
def _rollout_batch(parent, placement_rotation, placement_translation, mass, lever, inertia, armature,
                   gravity, kp, kd, damping_limit, control, point_joint, point_offset, qs, qds, vs, dt, out,
                   extremes):  # pragma: no cover
    """``_rollout`` for every row of ``qs``, ``qds``, ``vs`` (B, n) into ``out`` (B, N + 1, columns) and
    ``extremes`` (B, 2, 3n)."""
    for b in range(qs.shape[0]):
        _rollout(parent, placement_rotation, placement_translation, mass, lever, inertia, armature,
                 gravity, kp, kd, damping_limit, control, point_joint, point_offset, qs[b], qds[b], vs[b], dt,
                 out[b], extremes[b])


def rollout_batch(params: tuple, qs: np.ndarray, qds: np.ndarray, vs: np.ndarray, dt: float,
                  out: np.ndarray, extremes: np.ndarray) -> None:
    """Run the kernel for a batch (B, n) of initial states and references: ``params`` from
    ``cerg_gym.prediction.chain.chain_parameters``; fills ``out`` (B, N + 1, columns) and ``extremes`` (B, 2, 3n)."""
    _rollout_batch(*params, qs, qds, vs, dt, out, extremes)


recompile_with((_rollout, _rollout_batch), chain_kinematics)  # their machine code holds its functions
