"""The self term checked every k-th sample, each checked value lowered by a sound bound of the relative motion to
the unchecked samples within k/2 of it: delta = floor(k/2) dt sum_{j between} R_j w_j (1 + 1e-12), w_j the largest
|qd_j| over the samples (the extremes; symplectic Euler: q_{n+1} - q_n = dt qd_{n+1}), R_j the far body's
largest reach from joint j's axis."""
import sys, time, numpy as np
sys.path.insert(0, "/tmp/selfcol")
from cerg_gym.compiled import exact_jit
from cerg_gym.constraints.base import CompiledTerm


@exact_jit
def strided_reduce(constants, first, v, extremes, block, columns, positions_v, torque_offset, sublevel, out, k,
                   bound_offset, bound_slope, t):  # pragma: no cover - compiled
    """constants: clearance, scale, m, T, stride, dt, n, starts (m+1), i (T), j (T), rr (T), slopes (m), reach (m, n)."""
    clearance, scale = constants[0], constants[1]
    m, total, stride, dt, n = int(constants[2]), int(constants[3]), int(constants[4]), constants[5], int(constants[6])
    starts = 7; ii = starts + m + 1; jj = ii + total; rr = jj + total; slopes = rr + total; reach = slopes + m
    samples = block.shape[0]
    half = stride // 2
    for c in range(m):
        delta = 0.0
        for q in range(n):
            w = max(extremes[1, n + q], -extremes[0, n + q])
            delta += constants[reach + c * n + q] * w
        delta = delta * (half * dt) * (1.0 + 1e-12)
        nearest = np.inf
        for s in range(int(constants[starts + c]), int(constants[starts + c + 1])):
            a, b = columns[first + int(constants[ii + s])], columns[first + int(constants[jj + s])]
            smallest = np.inf
            sample = 0
            while True:
                dx = block[sample, a, 0] - block[sample, b, 0]
                dy = block[sample, a, 1] - block[sample, b, 1]
                dz = block[sample, a, 2] - block[sample, b, 2]
                squared = (dx * dx + dy * dy) + dz * dz
                if squared < smallest:
                    smallest = squared
                if sample == samples - 1:
                    break
                sample = min(sample + stride, samples - 1)
            gap = np.sqrt(smallest) - constants[rr + s]
            if gap < nearest:
                nearest = gap
        out[k + c] = -((clearance - (nearest - delta)) / scale)
