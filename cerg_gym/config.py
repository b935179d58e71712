"""The governor's parameters: one frozen, validated dataclass, the single source of every default."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from cerg_gym.errors import ConfigError

MODES = ("cerg", "erg", "erg-strict")
PREDICTORS = ("auto", "chain", "rollout", "reference")


@dataclass(frozen=True)
class GovernorConfig:
    """Parameters of the (compliant) explicit reference governor.

    Margins are dimensionless (each constraint divides by its own scale), so every ``kappa`` is the speed
    [rad/s] at which ``v`` moves per unit of margin: ``v_dot = max(Delta, 0) * rho`` with ``|rho_att| <= 1``.

    Attributes:
        mode: ``"cerg"`` (the paper: hard constraints AND (soft surface OR energy)), ``"erg"`` (hard
            constraints only, the paper's ERG baseline that ignores soft surfaces) or ``"erg-strict"``
            (soft surfaces treated as hard: never touched).
        E_max: energy allowed in contact [J], > 0 (eq. 13).
        kappa_h: gain of the hard margin ``Delta_h`` (eq. 10) [rad/s], > 0.
        kappa_s: gain of the soft margin ``Delta_s`` (eq. 15) [rad/s], > 0.
        kappa_E: gain of the energy margin ``Delta_E = kappa_E (E_c - W) / E_c`` [rad/s], > 0, with
            ``W = V + S`` and ``E_c`` the contact energy limit (docs/contact.md); this is the paper's
            ``kappa_E`` times ``E_max``, which keeps the margin dimensionless.
        eta: smoothing radius of the attraction field (eq. 8) [rad], > 0.
        zeta: influence margin of the hard repulsion (eq. 9), dimensionless, > delta_h.
        delta_h: static safety margin of the hard repulsion (eq. 9), dimensionless, in (0, zeta).
        delta_s: depth [m] to which the soft field lets ``v`` sink into a soft surface (eq. 18), > 0.
        energy_repulsion: fraction in (0, 1) of the contact energy limit ``E_c`` above which the soft field
            also pushes a sunk ``v`` back out of its surface, in proportion to the energy ``W`` used, reaching
            unit strength (which holds a unit attraction) halfway from there to ``E_c``
            (``navigation.energy_weight``). So ``v`` comes to rest well inside the energy budget: at its
            boundary the margin, and with it ``v``, would stop for good whenever the steady pressing energy
            at depth ``delta_s`` exceeds ``E_c`` (eq. 20's condition). 0.8, not lower: moving along a surface
            takes most of the budget in tracking lag and kinetic energy (the wipe: 70-85 % of ``E_c``), and
            pushing ``v`` out from half of it lifted the felt off the board (in contact 346 of 3000 steps,
            not done; from 0.8: 1487, done at step 2241).
        dt: governor tick [s], > 0; a whole multiple of the plant's physics step where there is one.
        prediction_dt: step of the symplectic-Euler prediction (eq. 11) [s], in (0, horizon].
        horizon: length of the prediction [s], > 0; closed by the terminal condition below.
        terminal_closure: close the finite horizon by requiring the sublevel set ``{V <= V(x_N, v)}``
            to lie inside the constraints (``docs/contact.md``). Turning it off gives up the guarantee.
        early_stop: stop a prediction as soon as energy decides the margin (``Governor.evaluate``): the
            same ``Delta`` as the whole horizon's, not an approximation; ``False`` predicts every horizon
            whole (to measure what the stop saves, or to record whole predictions).
        max_backtracks: halvings of a step of ``v`` whose candidate fails certification, >= 0, before
            the governor holds its last certified ``v``.
        recovery_ticks: ticks in a row, >= 1, with the applied ``v`` uncertified from the measured state
            (a disturbance no prediction foresaw) after which the governor moves ``v`` towards the
            measured configuration until a margin is restored (``Governor``, ``recovering``).
        margin: robustness margin, dimensionless, in [0, delta_h): every predicted (or sublevel-bounded)
            constraint value must stay below ``-margin`` (not 0) and ``V`` plus the surfaces' stored energy
            below ``(1 - margin) E_max``. It absorbs what the nominal model does not see (model mismatch,
            sensor noise) at the price of that much of each limit. 0 is the paper's governor.
        predictor: ``"chain"`` (the compiled symplectic-Euler kernel, JointPD, BoundedDampingPD or EndEffectorPD
            on a tree of revolute joints), ``"rollout"`` (native ``mujoco.rollout``, JointPD and BoundedDampingPD),
            ``"reference"`` (the Python oracle on Pinocchio) or ``"auto"``: the fastest of these that supports the law.
    """

    mode: str = "cerg"
    E_max: float = 1.0
    kappa_h: float = 2.0
    kappa_s: float = 2.0
    kappa_E: float = 2.0
    eta: float = 0.05
    zeta: float = 0.3
    delta_h: float = 0.1
    delta_s: float = 0.02
    energy_repulsion: float = 0.8
    dt: float = 0.01
    prediction_dt: float = 0.002
    horizon: float = 1.0
    terminal_closure: bool = True
    early_stop: bool = True
    max_backtracks: int = 3
    recovery_ticks: int = 3
    margin: float = 0.0
    predictor: str = "auto"

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"mode must be one of {MODES}, got {self.mode!r}")
        for field in fields(self):
            value = getattr(self, field.name)
            if field.type == "float" and (
                isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value))
            ):
                raise ConfigError(f"{field.name} must be a finite number, got {value!r}")
        for name in ("E_max", "kappa_h", "kappa_s", "kappa_E", "eta", "delta_s", "dt", "prediction_dt", "horizon"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0 < self.energy_repulsion < 1:
            raise ConfigError(f"energy_repulsion must be in (0, 1), got {self.energy_repulsion!r}")
        if not 0 < self.delta_h < self.zeta:
            raise ConfigError(f"need zeta > delta_h > 0 (eq. 9), got zeta={self.zeta!r}, delta_h={self.delta_h!r}")
        if not 0 <= self.margin < self.delta_h:
            # the hard field settles v at h_ss = -delta_h: a larger margin could never be met at rest
            raise ConfigError(f"need 0 <= margin < delta_h, got margin={self.margin!r}, delta_h={self.delta_h!r}")
        if self.prediction_dt > self.horizon:
            raise ConfigError(
                f"prediction_dt must not exceed horizon, got prediction_dt={self.prediction_dt!r}, "
                f"horizon={self.horizon!r}"
            )
        if not isinstance(self.max_backtracks, int) or isinstance(self.max_backtracks, bool) or self.max_backtracks < 0:
            raise ConfigError(f"max_backtracks must be an integer >= 0, got {self.max_backtracks!r}")
        if not isinstance(self.recovery_ticks, int) or isinstance(self.recovery_ticks, bool) or self.recovery_ticks < 1:
            raise ConfigError(f"recovery_ticks must be an integer >= 1, got {self.recovery_ticks!r}")
        if self.predictor not in PREDICTORS:
            raise ConfigError(f"predictor must be one of {PREDICTORS}, got {self.predictor!r}")
        for name in ("terminal_closure", "early_stop"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name} must be a bool, got {getattr(self, name)!r}")

    @property
    def prediction_steps(self) -> int:
        """Number of prediction steps covering the horizon."""
        return max(1, round(self.horizon / self.prediction_dt))

    def check_physics_step(self, physics_dt: float) -> int:
        """Return ``dt / physics_dt`` or raise when the tick is not a whole multiple of the physics step."""
        ratio = self.dt / physics_dt
        if physics_dt <= 0 or ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            raise ConfigError(
                f"governor dt must be a whole multiple of the physics step, got dt={self.dt!r}, physics step={physics_dt!r}"
            )
        return round(ratio)
