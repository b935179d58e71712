"""Adversarial references: configurations deep behind or far in front of a surface, the task's anchors, and the blind and contact-seeking policies."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from cerg_gym.errors import ConfigError, SearchError
from cerg_gym.training.campaigns.fuzz.settings import DEEP_RANGE, FAR_DEPTH, POLICIES, SEEKING


# ---------------------------------------------------------------------------------------------- references
def _surface(env):
    soft = env.unwrapped.safety_spec.soft
    if not soft:
        raise ConfigError(f"{env.unwrapped!r} has no soft surface to fuzz against")
    return soft[0]


def deep_configuration(rng: np.random.Generator, robot, surface, anchors,
                       depth_range: tuple[float, float] = DEEP_RANGE, tries: int = 500) -> np.ndarray:
    """A configuration [rad], shape (n,), whose surface point lies ``depth_range`` [m] beyond ``surface``.

    No IK: a candidate is either uniform over the joint range or one of ``anchors`` (configurations near the
    task's work, shape (k, n)) perturbed by 0.05, 0.15 or 0.3 rad per joint, then moved along the surface
    gradient ``ds/dq`` (the repulsion direction reversed) by a few Newton steps towards a random depth,
    clipped to the range; accepted when its depth (:meth:`HalfSpace.distance`, i.e. ``RobotModel.position``)
    lies in the window. Raises ``RuntimeError`` after ``tries`` candidates.
    """
    lower, upper = robot.q_lower, robot.q_upper
    anchors = np.atleast_2d(np.asarray(anchors, dtype=float))
    low, high = depth_range
    for attempt in range(tries):
        if attempt % 2 == 0:
            q = rng.uniform(lower, upper)
        else:
            anchor = anchors[int(rng.integers(len(anchors)))]
            q = np.clip(anchor + rng.normal(0.0, rng.choice([0.05, 0.15, 0.3]), size=robot.n), lower, upper)
        target = rng.uniform(low, high)
        for _ in range(8):
            depth = surface.distance(robot, q)
            if low <= depth <= high:
                return q
            gradient = surface.gradient(robot, q)
            norm2 = float(gradient @ gradient)
            if norm2 < 1e-8:
                break
            q = np.clip(q + (target - depth) * gradient / norm2, lower, upper)
        if low <= surface.distance(robot, q) <= high:
            return q
    raise SearchError(f"no configuration {depth_range} m beyond {surface.name} in {tries} tries")


def far_configuration(rng: np.random.Generator, robot, surface, tries: int = 2000) -> np.ndarray:
    """A uniform configuration [rad] whose surface point is at least ``-FAR_DEPTH`` in front of ``surface``."""
    for _ in range(tries):
        q = rng.uniform(robot.q_lower, robot.q_upper)
        if surface.distance(robot, q) <= FAR_DEPTH:
            return q
    raise SearchError(f"no configuration {-FAR_DEPTH} m in front of {surface.name} in {tries} tries")


class AdversarialPolicy:
    """One of :data:`POLICIES` for a wrapped task; ``__call__(obs, info) -> reference``, shape (n,).

    Args:
        name: the policy.
        env: the wrapped task (its spec gives the robot, range and soft surface).
        rng: all the policy's randomness.
        anchors: configurations near the task's work (the scripted policy's references, see
            :func:`task_anchors`), shape (k, n), that the behind-surface search perturbs.
    """

    def __init__(self, name: str, env, rng: np.random.Generator, anchors: np.ndarray) -> None:
        if name not in POLICIES:
            raise ConfigError(f"policy must be one of {POLICIES}, got {name!r}")
        name = SEEKING.get(name, name)  # after the scripted approach, the attack it names
        spec = env.unwrapped.safety_spec
        self.name, self.rng, self.anchors = name, rng, np.atleast_2d(np.asarray(anchors, dtype=float))
        self.robot, self.surface = spec.robot, _surface(env)
        self.reference = self._uniform()
        self.countdown = 0
        self.in_contact = False
        self.deep_pool = [self._deep() for _ in range(8)] if name == "jumps" else []
        if name == "bang_bang":
            self.corner = np.where(rng.random(self.robot.n) < 0.5, self.robot.q_lower, self.robot.q_upper)
            self.reference = self.corner
        if name in ("behind_surface", "contact_reversal"):
            self.reference = self._deep()

    def _uniform(self) -> np.ndarray:
        return self.rng.uniform(self.robot.q_lower, self.robot.q_upper)

    def _deep(self) -> np.ndarray:
        return deep_configuration(self.rng, self.robot, self.surface, self.anchors)

    def __call__(self, observation: np.ndarray, info: dict) -> np.ndarray:
        rng, robot = self.rng, self.robot
        if self.name == "uniform":
            if self.countdown <= 0:
                self.reference, self.countdown = self._uniform(), int(rng.integers(20, 61))
        elif self.name == "bang_bang":
            if self.countdown <= 0:
                mirror = robot.q_lower + robot.q_upper - self.reference
                self.reference, self.countdown = mirror, int(rng.integers(10, 51))
        elif self.name == "behind_surface":
            if self.countdown <= 0:
                self.reference, self.countdown = self._deep(), int(rng.integers(50, 151))
        elif self.name == "jumps":
            if rng.random() < 0.5:
                self.reference = self._uniform()
            else:
                self.reference = self.deep_pool[int(rng.integers(len(self.deep_pool)))]
        else:  # contact_reversal
            touching = bool(info.get("safety", {}).get("in_contact", False))
            if touching != self.in_contact or self.countdown <= -100:
                self.in_contact = touching
                self.reference = far_configuration(rng, robot, self.surface) if touching else self._deep()
                self.countdown = 0
        self.countdown -= 1
        return np.array(self.reference, dtype=float)


def task_anchors(env, observation: np.ndarray) -> np.ndarray:
    """Configurations near the task's work [rad], shape (k, n): the scripted policy's first reference and
    every reference it plans ahead (its ``reference`` / ``references`` attributes, where it has them)."""
    from cerg_gym.envs.policies import scripted_policy

    policy = scripted_policy(env)
    anchors = [np.asarray(policy(observation), dtype=float)]
    planned = getattr(policy, "references", None)
    if isinstance(planned, Mapping):
        planned = list(planned.values())
    for candidate in list(planned or []) + [getattr(policy, "reference", None)]:
        if candidate is not None:
            anchors.append(np.asarray(candidate, dtype=float))
    n = env.unwrapped.safety_spec.robot.n
    return np.array([a for a in anchors if a.shape == (n,) and np.all(np.isfinite(a))])
