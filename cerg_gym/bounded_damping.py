"""``BoundedDampingPD``: the joint PD + gravity whose damping torque is clipped per joint, so that its torque
bound over a sublevel set stops growing with the damping's worst case (docs/contact.md, "The bounded-damping
law"). A :class:`~cerg_gym.controllers.JointPD` with one term changed, and its compiled forms with it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cerg_gym.controllers import ChainLaw, JointPD, NativeForm, _frozen_array
from cerg_gym.errors import ConfigError, ModelError
from cerg_gym.robot import RobotModel


@dataclass(frozen=True)
class BoundedDampingPD(JointPD):
    """Joint PD + gravity whose damping torque is clipped per joint (docs/contact.md, "The bounded-damping law").

    ``u = -Kp (q - v) - sat(Kd qd) + g(q)``, ``sat_i(x) = clip(x, -kd_i w_i, kd_i w_i)``, with the energy of
    :class:`JointPD`, ``V = 1/2 qd' M qd + 1/2 (q - v)' Kp (q - v)``. Below the speed ``w_i`` joint ``i`` is
    damped as by :class:`JointPD`; above it by the constant torque ``kd_i w_i``.

    What the governor reads is unchanged but the torque bound: the clip keeps the damping's sign, so
    ``dV/dt = -sum_i qd_i sat_i(kd_i qd_i) + qd' tau_c <= qd' tau_c`` (passive, as eq. 5's), and the
    sublevel bounds of ``q - v``, ``qd`` and the points are :class:`JointPD`'s. The torque is bounded for every
    state by ``|g_i(q)| + |(Kp (q - v))_i| + kd_i w_i``: beyond a small energy (:meth:`torque_bound_knee`) the
    damping's worst case no longer grows with ``sqrt(E)``; below it :class:`JointPD`'s bound is kept.

    Args:
        kp: stiffness [N m/rad], shape (n,) or a scalar for every joint.
        kd: damping [N m s/rad], shape (n,) or a scalar.
        damping_speed: ``w`` [rad/s], the joint speed above which each joint's damping torque stays at
            ``kd_i w_i``; shape (n,) or a scalar, positive (``inf``: that joint is not clipped).
    """

    damping_speed: tuple[float, ...]
    _limit: np.ndarray = field(init=False, repr=False, compare=False)
    _knees: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        speed = np.atleast_1d(np.asarray(self.damping_speed, dtype=float))
        if speed.ndim != 1 or speed.size == 0 or np.any(np.isnan(speed)) or not np.all(speed > 0):
            raise ConfigError(f"damping_speed must be positive speeds [rad/s] (inf: not clipped), got "
                              f"{self.damping_speed!r}")
        object.__setattr__(self, "damping_speed", tuple(float(x) for x in speed))
        if len(self.kd) > 1 and speed.size > 1 and len(self.kd) != speed.size:
            raise ConfigError(f"damping_speed has {speed.size} values and kd {len(self.kd)}: they must agree")
        object.__setattr__(self, "_limit", _frozen_array(np.asarray(self.kd) * speed))

    def damping_limit(self, robot: RobotModel) -> np.ndarray:
        """The largest damping torque of each joint, ``kd_i w_i`` [N m]; shape (n,)."""
        return np.broadcast_to(self._limit, (robot.n,))

    def check_robot(self, robot: RobotModel) -> None:
        super().check_robot(robot)
        if len(self.damping_speed) not in (1, robot.n):
            raise ModelError(f"BoundedDampingPD damping_speed has {len(self.damping_speed)} values for a robot "
                             f"with {robot.n} joints")

    def chain_form(self, robot, place):
        form = super().chain_form(robot, place)
        return ChainLaw(form.kp, form.kd, damping_limit=np.array(self.damping_limit(robot), dtype=float))

    def native_form(self, robot):
        form = super().native_form(robot)
        return NativeForm(form.kp, form.kd, np.array(self.damping_limit(robot), dtype=float))

    def torque(self, robot, q, qd, v):
        kp, kd = self.gains(robot)
        limit = self._limit
        return -kp * (q - v) - np.clip(kd * qd, -limit, limit) + robot.gravity(q)

    def torques(self, robot, qs, qds, v):
        kp, kd = self.gains(robot)
        limit = self._limit
        gravity = np.array([robot.gravity(q) for q in qs]).reshape(qs.shape)
        return -kp * (qs - v) - np.clip(kd * qds, -limit, limit) + gravity

    def torque_bound_knee(self, robot):
        # Both bounds hold for every state, since |sat_i| <= min(kd_i |qd_i|, kd_i w_i): JointPD's, |g_i(v)| +
        # S_i sqrt(E), and the clipped one, |g_i(v)| + kd_i w_i + C_i sqrt(E) (_clipped_slope). They cross at
        # sqrt(E) = kd_i w_i / (S_i - C_i), which does not depend on v; below it JointPD's is the smaller.
        cached = self._knees.get(id(robot))
        if cached is None or cached[0] is not robot:  # constants of the robot and the law
            plain, clipped = self._torque_slope(robot), self._clipped_slope(robot)
            limit = self.damping_limit(robot)
            with np.errstate(divide="ignore", invalid="ignore"):
                knee = np.where(np.isfinite(limit) & (clipped < plain), limit / (plain - clipped), np.inf)
            after = np.where(np.isfinite(knee), clipped, 0.0)
            knee.setflags(write=False), after.setflags(write=False)
            cached = self._knees[id(robot)] = (robot, knee, after)
        return cached[1], cached[2]

    def _clipped_slope(self, robot: RobotModel) -> np.ndarray:
        """``|u_i| - |g_i(v)| - kd_i w_i <= slope_i sqrt(E)``; shape (n,). As :meth:`JointPD._torque_slope`
        without the damping: ``u_i + kp_i d_i + sat_i = g_i(q)``, so ``|u_i| - |g_i(v)| - kd_i w_i <= sum_j
        c_ij |d_j|`` with ``c = L + diag(kp)``, at most ``sqrt(2 E sum_j c_ij^2 / kp_j)`` over ``1/2 sum_j kp_j
        d_j^2 <= E``; or, apart, ``sqrt(2 E kp_i) + |L_i| sqrt(2 E / min kp)``: the smaller is kept."""
        kp = np.broadcast_to(self.gains(robot)[0], (robot.n,))
        coupling = robot.gravity_jacobian_bound + np.diag(kp)  # (n, n)
        joint = np.sqrt(2.0 * np.sum(coupling**2 / kp[None, :], axis=1))
        apart = np.sqrt(2.0 * kp) + robot.gravity_lipschitz * np.sqrt(2.0 / np.min(kp))
        return np.minimum(joint, apart)
