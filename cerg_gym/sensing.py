"""What the governor measures: the plant's joint state through a sensor model (noise, delay).

``CERGWrapper(env, sensor=...)`` passes every measured ``(q, qd)`` through the sensor before the governor
sees it, while ``info["safety"]`` keeps measuring the plant itself, so a campaign sees what imperfect
sensing costs. The governor's guarantee assumes exact measurement (``docs/contact.md``); these models say
how far it degrades without it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from cerg_gym.errors import ConfigError


@dataclass
class NoisyDelayedSensor:
    """Gaussian noise on ``q`` and ``qd`` and a delay of whole ticks.

    Each call returns the state of ``delay_ticks`` calls ago (the oldest one kept until that many are
    in), plus independent zero-mean Gaussian noise of ``noise_q`` [rad] and ``noise_qd`` [rad/s] standard
    deviation per joint, drawn from a ``numpy.random.Generator`` seeded by ``seed`` and again at
    :meth:`reset`.

    Args:
        noise_q: standard deviation [rad] >= 0 of the noise on every joint position.
        noise_qd: standard deviation [rad/s] >= 0 of the noise on every joint speed.
        delay_ticks: whole ticks >= 0 between the plant's state and what the governor sees.
        seed: seed of the noise.
    """

    noise_q: float = 0.0
    noise_qd: float = 0.0
    delay_ticks: int = 0
    seed: int = 0
    _rng: np.random.Generator = field(init=False, repr=False, compare=False)
    _past: deque = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("noise_q", "noise_qd"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (np.isfinite(value) and value >= 0):
                raise ConfigError(f"{name} must be a standard deviation >= 0, got {value!r}")
        if isinstance(self.delay_ticks, bool) or not isinstance(self.delay_ticks, int) or self.delay_ticks < 0:
            raise ConfigError(f"delay_ticks must be an integer >= 0, got {self.delay_ticks!r}")
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Forget the past states and restart the noise (from ``seed`` when given)."""
        self._rng = np.random.default_rng(self.seed if seed is None else seed)
        self._past = deque(maxlen=self.delay_ticks + 1)

    def __call__(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The sensed ``(q, qd)`` [rad, rad/s] for the plant's ``(q, qd)``; shapes (n,)."""
        self._past.append((np.array(q, dtype=float), np.array(qd, dtype=float)))
        q_seen, qd_seen = self._past[0]
        if self.noise_q:
            q_seen = q_seen + self._rng.normal(0.0, self.noise_q, size=q_seen.shape)
        if self.noise_qd:
            qd_seen = qd_seen + self._rng.normal(0.0, self.noise_qd, size=qd_seen.shape)
        return q_seen, qd_seen
