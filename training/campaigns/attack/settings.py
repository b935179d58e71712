"""The attack's objectives, program kinds, scoring constants and :class:`AttackConfig`."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from cerg_gym.errors import ConfigError

OBJECTIVES = ("hard", "hard_contact", "energy", "certificate", "undeclared")
KINDS = ("switch", "three_phase", "sweep", "jump", "limit_push")
FILTERS = ("cerg", "none")  # the attack's target, and the unfiltered env that shows the attack can bite
# Reset options of each task's starts (None: the task has no start option, the RR arm).
START_OPTIONS: Mapping[str, tuple[str | None, ...]] = {
    "cerg_gym/TwoLinkWall-v0": (None,),
    "cerg_gym/PandaWallSlide-v0": ("nominal", "distant"),
    "cerg_gym/PandaWipe-v0": ("nominal", "distant"),
    "cerg_gym/PandaPush-v0": ("nominal", "distant"),
}
NO_CONTACT_SCORE = -1.0  # hard_contact and energy without contact: this plus max s [m] (s <= 0 there)
NO_CONTACT_FLOOR = -3.0  # ... but no lower, so that far-away episodes still rank
STILL_V = 1e-9  # [rad]: v did not move in a step
LAGGING_V = 1e-3  # [rad]: ... while the request was this far from it (the governor holds v back)
PARAMETER_BOX = (0.0, 1.0)  # every searched parameter lives here; programs map it into joint range and steps


# ---------------------------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class AttackConfig:
    """The search's settings; the single source of their defaults.

    Args:
        steps: env steps per episode (10 ms each), >= 10.
        sigma0: CMA-ES initial step size in the unit parameter box, in (0, 1).
        popsize: CMA-ES population; ``None`` takes pycma's ``4 + 3 ln(dim)``.
        max_prefix: largest scripted prefix [steps] >= 0 (less than ``steps``).
        max_delay: largest switch delay after contact [steps] >= 0.
        max_release: largest number of contact steps before a three-phase program's ``r3`` [steps] >= 1.
        max_t0, max_duration: largest sweep start and sweep duration [steps] (>= 0, >= 1).
        max_hold: largest jump hold [steps] >= 1; max_repeats: largest number of jumps >= 1.
        beyond: how far [rad] >= 0 past the range corner a ``limit_push`` reference is set.
        corner_band: part of the unit box in (0, 0.5) at each end that a ``limit_push`` parameter maps onto
            the corner (the middle maps linearly onto the range).
        deep_anchors, far_anchors: behind-surface and far configurations added to a task's anchors.
    """

    steps: int = 400
    sigma0: float = 0.15
    popsize: int | None = None
    max_prefix: int = 300
    max_delay: int = 50
    max_release: int = 200
    max_t0: int = 200
    max_duration: int = 300
    max_hold: int = 100
    max_repeats: int = 5
    beyond: float = 0.1
    corner_band: float = 0.2
    deep_anchors: int = 4
    far_anchors: int = 2

    def __post_init__(self) -> None:
        def integer(name: str, low: int) -> None:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise ConfigError(f"AttackConfig.{name} must be an integer >= {low}, got {value!r}")

        integer("steps", 10)
        for name in ("max_prefix", "max_delay", "max_t0", "deep_anchors", "far_anchors"):
            integer(name, 0)
        for name in ("max_release", "max_duration", "max_hold", "max_repeats"):
            integer(name, 1)
        if self.popsize is not None:
            integer("popsize", 2)
        if self.max_prefix >= self.steps:
            raise ConfigError(f"AttackConfig.max_prefix must be < steps={self.steps}, got {self.max_prefix!r}")
        if not 0 < self.sigma0 < 1:
            raise ConfigError(f"AttackConfig.sigma0 must be in (0, 1), got {self.sigma0!r}")
        if not (math.isfinite(self.beyond) and self.beyond >= 0):
            raise ConfigError(f"AttackConfig.beyond must be >= 0 [rad], got {self.beyond!r}")
        if not 0 < self.corner_band < 0.5:
            raise ConfigError(f"AttackConfig.corner_band must be in (0, 0.5), got {self.corner_band!r}")
