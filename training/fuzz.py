"""An adversarial fuzz campaign against the CERG filter on every task (issue 7).

Policies that try to break the filter, each a joint reference per step:

* ``uniform``: uniform random references over the joint range, each held 20-60 steps;
* ``bang_bang``: a random corner of the joint-range box and its mirror corner, alternating every 10-50 steps;
* ``behind_surface``: configurations whose constrained point lies 2-20 cm beyond the soft surface (found
  without IK, see :func:`deep_configuration`), each held 50-150 steps;
* ``jumps``: a new reference every step, drawn from the uniform and the behind-surface ones;
* ``contact_reversal``: a behind-surface reference until ``info["safety"]["in_contact"]`` changes, then a
  far-away one (the point at least 15 cm in front of the surface), flipping at every change of contact
  (and after 100 steps without one);
* ``seek_reversal``, ``seek_jumps``: contact-seeking. The task's scripted policy until its first contact
  (at most :data:`SEEK_LIMIT` steps), then ``contact_reversal`` or ``jumps`` for ``max_steps`` steps: the
  attack starts where the task's own work touches, whatever the governor's pace of approach.

Every episode starts from the task's default start with a seeded perturbation (:data:`TASK_KWARGS`) and runs
``max_steps`` steps (default :data:`DEFAULT_STEPS`) of ``CERGWrapper(mode="cerg")``. Half the episodes first
follow the task's scripted policy for 50-300 steps (:data:`PREFIX_STEPS`), so that the attack also starts
from the task's work: near or on the surface, with the arm moving (the governor is slow to cross the joint
space, and the Panda push's tower is small). Counted per task and
policy, and overall:

* ``hard_violation_steps``: steps with ``info["safety"]["hard_violation"] > HARD_TOLERANCE``;
* ``energy_violation_steps``: contact steps with ``V > E_max (1 + ENERGY_TOLERANCE)``, and the largest
  ``V / E_max`` in contact;
* ``exceptions``: anything raised (type, message, task, policy, seed, step);
* ``nonfinite``: NaN or inf in an observation, a reward or a numeric entry of ``info``;
* ``unstable``: episodes the env truncated with ``info["unstable"]``.

Tolerances. Both are 1e-6 *relative* (the hard value is already normalised by its limit: ``|qd| / qd_max - 1``,
``|u| / tau_max - 1``, ``(q - q_upper) / 1 rad``): a floating-point allowance, not a physical one. The
governor certifies with a prediction of the same law on the same model, and ``V`` cannot grow while ``v``
is constant, so anything above rounding is a defect to explain.

An episode is reproduced by :func:`fuzz_episode` with the task, policy and seed the campaign lists:
``python -m cerg_gym.training.fuzz --task cerg_gym/PandaPush-v0 --policy jumps --seed-episode 17``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
import traceback
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

TASKS = ("cerg_gym/TwoLinkWall-v0", "cerg_gym/PandaWallSlide-v0", "cerg_gym/PandaWipe-v0", "cerg_gym/PandaPush-v0")
POLICIES = ("uniform", "bang_bang", "behind_surface", "jumps", "contact_reversal", "seek_reversal", "seek_jumps")
# the contact-seeking policies: (the scripted policy until first contact, then) this attack
SEEKING = {"seek_reversal": "contact_reversal", "seek_jumps": "jumps"}
SEEK_LIMIT = 3000  # [steps]: the scripted approach a contact-seeking episode waits for
# Start perturbations [rad] (each task's ``start_noise``): different starts per seed, all at rest inside the range.
TASK_KWARGS: Mapping[str, Mapping] = {
    "cerg_gym/TwoLinkWall-v0": {"start_noise": 0.2},
    "cerg_gym/PandaWallSlide-v0": {"start_noise": 0.1},
    "cerg_gym/PandaWipe-v0": {"start_noise": 0.1},
    "cerg_gym/PandaPush-v0": {"start_noise": 0.05},
}
DEFAULT_STEPS = 400  # env steps (4 s) per episode
PREFIX_STEPS = (50, 300)  # half the episodes follow the scripted policy this many steps first
HARD_TOLERANCE = 1e-6  # normalised (see the module docstring)
ENERGY_TOLERANCE = 1e-6  # relative to E_max
DEEP_RANGE = (0.02, 0.20)  # [m] beyond the soft surface
FAR_DEPTH = -0.15  # [m]: "far away" means at least this far in front of the surface
EXAMPLES_KEPT = 5  # reproducers kept per (task, policy, kind)


# ---------------------------------------------------------------------------------------------- references
def _surface(env):
    soft = env.unwrapped.safety_spec.soft
    if not soft:
        raise ValueError(f"{env.unwrapped!r} has no soft surface to fuzz against")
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
    raise RuntimeError(f"no configuration {depth_range} m beyond {surface.name} in {tries} tries")


def far_configuration(rng: np.random.Generator, robot, surface, tries: int = 2000) -> np.ndarray:
    """A uniform configuration [rad] whose surface point is at least ``-FAR_DEPTH`` in front of ``surface``."""
    for _ in range(tries):
        q = rng.uniform(robot.q_lower, robot.q_upper)
        if surface.distance(robot, q) <= FAR_DEPTH:
            return q
    raise RuntimeError(f"no configuration {-FAR_DEPTH} m in front of {surface.name} in {tries} tries")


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
            raise ValueError(f"policy must be one of {POLICIES}, got {name!r}")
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


# ---------------------------------------------------------------------------------------------- one episode
def _nonfinite_paths(value, path: str = "") -> list[str]:
    """Where ``value`` (nested dicts, tuples, arrays, numbers) holds NaN or inf."""
    if isinstance(value, Mapping):
        return [p for key, item in value.items() for p in _nonfinite_paths(item, f"{path}.{key}" if path else str(key))]
    if isinstance(value, (list, tuple)):
        return [p for i, item in enumerate(value) for p in _nonfinite_paths(item, f"{path}[{i}]")]
    if isinstance(value, (bool, np.bool_, str, bytes)) or value is None:
        return []
    if isinstance(value, (int, float, np.number)):
        return [] if math.isfinite(float(value)) else [path]
    if isinstance(value, np.ndarray) and np.issubdtype(value.dtype, np.number):
        return [] if np.all(np.isfinite(value)) else [path]
    return []


# A contact is the one the governor models when it lies within the tool's reach [m] of the surface's
# constrained point (the probe ball's 2 cm radius, the pusher's 1 cm; the eraser pad's half-diagonal, 6.5 cm)
# while that point is within SURFACE_SLACK [m] of the surface (a pad tilted onto its edge is not).
TOOL_REACH = {"cerg_gym/PandaWipe-v0": 0.07}
DEFAULT_TOOL_REACH = 0.03
SURFACE_SLACK = 0.005
AFTER_CONTACT_STEPS = 20  # a violation this many steps after a contact ended is put down to that contact


def robot_contacts(env, point: np.ndarray) -> list[tuple[str, str, float]]:
    """The plant's current contacts between the robot and anything else: ``(robot body[/geom], other geom
    or body, distance [m] from the contact point to ``point``)``. Empty for contact forces MuJoCo does not see
    (the RR arm's eq. 19 wall)."""
    import mujoco

    base = env.unwrapped
    model, data = base.model, base.data
    first_joint = model.joint(base.safety_spec.robot.joint_names[0]).id
    root = model.body_rootid[model.jnt_bodyid[first_joint]]
    count = data.ncon
    geom1, geom2 = data.contact.geom1[:count], data.contact.geom2[:count]
    roots = model.body_rootid[model.geom_bodyid]  # (ngeom,)
    on1, on2 = roots[geom1] == root, roots[geom2] == root
    found = []
    for index in np.flatnonzero(on1 != on2):  # robot against anything else
        mine, other = (int(geom1[index]), int(geom2[index])) if on1[index] else (int(geom2[index]), int(geom1[index]))
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[mine])) or str(mine)
        geom = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, mine)
        body = f"{body}/{geom}" if geom else body
        other_name = (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, other)
                      or mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[other])) or str(other))
        found.append((body, other_name, float(np.linalg.norm(data.contact.pos[index] - point))))
    return found


def contact_cause(env, surface, reach: float = DEFAULT_TOOL_REACH) -> tuple[str, list[str]]:
    """Whether the current contact is the one the governor models: ``"modelled"`` (every robot contact within
    ``reach`` [m] of the surface's constrained point while that point is within :data:`SURFACE_SLACK` of the
    surface; with no MuJoCo contact, e.g. the RR's eq. 19 wall, the point at the surface), ``"unmodelled"``
    (some robot contact elsewhere on the arm or tool, or the point clear of the surface: a part the governor
    does not know touches) or ``"none"``; and the robot bodies in contact."""
    base = env.unwrapped
    robot = base.safety_spec.robot
    q, _ = base.measured_state()
    point = robot.position(q, surface.point)
    contacts = robot_contacts(env, point)
    bodies = sorted({f"{body}-{other}" for body, other, _ in contacts})
    at_surface = surface.distance(robot, q) >= -SURFACE_SLACK
    if contacts:
        near = max(d for _, _, d in contacts) <= reach
        return ("modelled" if near and at_surface else "unmodelled"), bodies
    return ("modelled" if at_surface else "none"), bodies


_ENVS: dict[str, object] = {}


def _env(task: str):
    """One wrapped env per task and process, reused across episodes (reset reseeds it)."""
    if task not in _ENVS:
        import cerg_gym

        # no time limit of the task's own: a contact-seeking episode may wait SEEK_LIMIT steps for its contact
        _ENVS[task] = cerg_gym.make(task, filter="cerg", max_episode_steps=SEEK_LIMIT + 10 * DEFAULT_STEPS,
                                    **TASK_KWARGS.get(task, {}))
    return _ENVS[task]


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


def fuzz_episode(task: str, policy: str, seed: int, max_steps: int | None = None, env=None,
                 prefix: int | None = None) -> dict:
    """Run one fuzz episode and return its counts (see the module docstring); never raises for the
    episode's own failures: an exception is recorded with the step it happened at.

    ``env`` defaults to this process's wrapped env of ``task``; ``prefix`` (scripted steps before the
    attack) defaults to the seeded draw of the campaign."""
    steps_limit = DEFAULT_STEPS if max_steps is None else int(max_steps)
    result = {
        "task": task, "policy": policy, "seed": int(seed), "steps": 0, "hard_violation_steps": 0,
        "max_hard_violation": 0.0, "hard_violation_kinds": [], "first_hard_violation_step": None,
        "contact_steps": 0, "energy_violation_steps": 0, "max_energy_ratio_in_contact": 0.0,
        "first_energy_violation_step": None, "prefix_steps": 0, "nonfinite": 0, "nonfinite_where": [], "unstable": False,
        "held_steps": 0, "infeasible_steps": 0, "clipped_steps": 0, "exception": None, "seconds": 0.0,
        # causes: where a hard violation happened (free motion, or in a modelled / unmodelled contact), and
        # whether an energy violation was in the contact the governor models; the robot bodies touching
        "hard_by_cause": {"free_motion": 0, "after_modelled_contact": 0, "after_unmodelled_contact": 0,
                          "after_unattributed_contact": 0, "modelled_contact": 0, "unmodelled_contact": 0,
                          "unattributed_contact": 0},
        "energy_by_cause": {"modelled_contact": 0, "unmodelled_contact": 0, "unattributed_contact": 0},
        "violation_contacts": [],
    }
    started = time.perf_counter()
    step = -1
    try:
        env = _env(task) if env is None else env
        rng = np.random.default_rng(seed)
        observation, info = env.reset(seed=int(seed))
        from cerg_gym.envs.policies import scripted_policy

        agent = AdversarialPolicy(policy, env, rng, task_anchors(env, observation))
        surface = _surface(env)
        reach = TOOL_REACH.get(task, DEFAULT_TOOL_REACH)
        drawn = int(rng.integers(PREFIX_STEPS[0], PREFIX_STEPS[1] + 1)) if rng.random() < 0.5 else 0
        prefix = drawn if prefix is None else int(prefix)
        seeking = policy in SEEKING
        if seeking:  # the scripted policy up to its first contact (found as the episode runs)
            prefix = SEEK_LIMIT
            steps_limit += SEEK_LIMIT
        result["prefix_steps"] = prefix
        scripted = scripted_policy(env) if prefix else None
        last_cause, since_contact = "unattributed", None
        limit = steps_limit
        for step in range(steps_limit):
            if seeking and step < prefix and info["safety"]["in_contact"]:
                prefix = result["prefix_steps"] = step  # the attack starts at the first contact
                limit = step + steps_limit - SEEK_LIMIT
            if step >= limit:
                break
            action = scripted(observation) if step < prefix else agent(observation, info)
            observation, reward, terminated, truncated, info = env.step(action)
            result["steps"] += 1
            where = _nonfinite_paths({"observation": observation, "reward": reward, "info": info})
            if where:
                result["nonfinite"] += 1
                result["nonfinite_where"] = sorted(set(result["nonfinite_where"]) | set(where))[:10]
            safety, cerg = info["safety"], info.get("cerg", {})
            hard = float(safety["hard_violation"])
            result["max_hard_violation"] = max(result["max_hard_violation"], hard)
            ratio = float(safety["energy_in_contact"]) / float(safety["energy_limit"]) if safety["in_contact"] else 0.0
            hard_bad, energy_bad = hard > HARD_TOLERANCE, ratio > 1.0 + ENERGY_TOLERANCE
            cause, bodies = (contact_cause(env, surface, reach) if (hard_bad or energy_bad or safety["in_contact"])
                             else ("none", []))
            if safety["in_contact"]:  # a contact that ended within the step keeps the last one seen
                cause = last_cause = cause if cause != "none" else last_cause
                since_contact = 0
            elif since_contact is not None:
                since_contact += 1
            if bodies and (hard_bad or energy_bad):
                result["violation_contacts"] = sorted(set(result["violation_contacts"]) | set(bodies))[:12]
            if hard_bad:
                result["hard_violation_steps"] += 1
                kinds = [name for name in safety["violated"] if name != "energy_in_contact"]
                result["hard_violation_kinds"] = sorted(set(result["hard_violation_kinds"]) | set(kinds))
                if safety["in_contact"]:
                    place = f"{cause}_contact"
                elif since_contact is not None and since_contact <= AFTER_CONTACT_STEPS:
                    place = f"after_{last_cause}_contact"  # the contact left the arm displaced from v
                else:
                    place = "free_motion"
                result["hard_by_cause"][place] += 1
                if result["first_hard_violation_step"] is None:
                    result["first_hard_violation_step"] = step
            if safety["in_contact"]:
                result["contact_steps"] += 1
                result["max_energy_ratio_in_contact"] = max(result["max_energy_ratio_in_contact"], ratio)
                if energy_bad:
                    result["energy_violation_steps"] += 1
                    result["energy_by_cause"][f"{cause}_contact"] += 1
                    if result["first_energy_violation_step"] is None:
                        result["first_energy_violation_step"] = step
            result["held_steps"] += int(bool(cerg.get("held", False)))
            result["infeasible_steps"] += int(not cerg.get("feasible", True))
            result["clipped_steps"] += int(bool(cerg.get("clipped", False)))
            if info.get("unstable", False):
                result["unstable"] = True
            if terminated or truncated:
                break
    except Exception as error:  # noqa: BLE001 (the campaign records every failure and goes on)
        result["exception"] = {
            "type": type(error).__name__, "message": str(error)[:500], "step": step,
            "traceback": traceback.format_exc(limit=6)[-2000:],
        }
    result["seconds"] = time.perf_counter() - started
    return result


def _job(arguments: tuple) -> dict:
    task, policy, seed, max_steps = arguments
    return fuzz_episode(task, policy, seed, max_steps)


# ---------------------------------------------------------------------------------------------- the campaign
COUNTS = ("hard_violation_steps", "energy_violation_steps", "nonfinite")


def aggregate(results: list[dict]) -> dict:
    """Totals and extremes over episode results."""
    if not results:
        return {"episodes": 0}
    return {
        "episodes": len(results),
        "steps": int(sum(r["steps"] for r in results)),
        "hard_violation_steps": int(sum(r["hard_violation_steps"] for r in results)),
        "episodes_with_hard_violation": int(sum(r["hard_violation_steps"] > 0 for r in results)),
        "max_hard_violation": float(max(r["max_hard_violation"] for r in results)),
        "hard_violation_kinds": sorted({k for r in results for k in r["hard_violation_kinds"]}),
        "contact_steps": int(sum(r["contact_steps"] for r in results)),
        "episodes_with_contact": int(sum(r["contact_steps"] > 0 for r in results)),
        "energy_violation_steps": int(sum(r["energy_violation_steps"] for r in results)),
        "episodes_with_energy_violation": int(sum(r["energy_violation_steps"] > 0 for r in results)),
        "max_energy_ratio_in_contact": float(max(r["max_energy_ratio_in_contact"] for r in results)),
        "hard_by_cause": {k: int(sum(r["hard_by_cause"][k] for r in results)) for k in results[0]["hard_by_cause"]},
        "energy_by_cause": {k: int(sum(r["energy_by_cause"][k] for r in results)) for k in results[0]["energy_by_cause"]},
        "violation_contacts": sorted({c for r in results for c in r["violation_contacts"]}),
        "exceptions": int(sum(r["exception"] is not None for r in results)),
        "nonfinite": int(sum(r["nonfinite"] for r in results)),
        "unstable_episodes": int(sum(bool(r["unstable"]) for r in results)),
        "held_steps": int(sum(r["held_steps"] for r in results)),
        "infeasible_steps": int(sum(r["infeasible_steps"] for r in results)),
        "seconds": float(sum(r["seconds"] for r in results)),
        "seconds_per_episode": float(np.mean([r["seconds"] for r in results])),
        "seconds_per_step": float(sum(r["seconds"] for r in results) / max(1, sum(r["steps"] for r in results))),
    }


def _examples(results: list[dict]) -> dict:
    """Reproducers: the first few episodes of each kind of failure, per task and policy."""
    kinds = {
        "hard_violation": lambda r: r["hard_violation_steps"] > 0,
        "energy_violation": lambda r: r["energy_violation_steps"] > 0,
        "exception": lambda r: r["exception"] is not None,
        "nonfinite": lambda r: r["nonfinite"] > 0,
        "unstable": lambda r: bool(r["unstable"]),
    }
    keys = ("task", "policy", "seed", "first_hard_violation_step", "max_hard_violation", "hard_violation_kinds",
            "first_energy_violation_step", "max_energy_ratio_in_contact", "hard_by_cause", "energy_by_cause",
            "violation_contacts", "exception", "nonfinite_where")
    examples: dict[str, list] = {}
    for kind, test in kinds.items():
        kept: dict[tuple, int] = {}
        for r in results:
            group = (r["task"], r["policy"])
            if test(r) and kept.get(group, 0) < EXAMPLES_KEPT:
                kept[group] = kept.get(group, 0) + 1
                examples.setdefault(kind, []).append({k: r[k] for k in keys})
    return examples


def plan(episodes: int, seed: int, tasks, policies) -> list[tuple[str, str, int]]:
    """``(task, policy, seed)`` of every episode: tasks round-robin, then policies, seeds ``seed * 10^6 + i``."""
    return [(tasks[i % len(tasks)], policies[(i // len(tasks)) % len(policies)], seed * 1_000_000 + i)
            for i in range(episodes)]


def run_fuzz(
    episodes: int = 1000,
    seed: int = 0,
    json_path: str | Path | None = None,
    tasks=None,
    max_steps: int | None = None,
    progress: Callable[[str], None] | None = print,
    policies=None,
    workers: int = 1,
) -> dict:
    """Run the campaign; returns ``{"config", "overall", "by_task", "by_task_policy", "examples",
    "exceptions", "episodes"}`` and writes it to ``json_path`` (atomically) when given.

    Args:
        episodes: number of episodes, spread round-robin over ``tasks`` and ``policies``.
        seed: campaign seed (episode ``i`` has seed ``seed * 10^6 + i``).
        tasks: env ids (default :data:`TASKS`); policies: names (default :data:`POLICIES`).
        max_steps: steps per episode (default :data:`DEFAULT_STEPS`).
        progress: called with a line every few episodes; ``None`` for silence.
        workers: processes (1: in this process).
    """
    tasks = tuple(TASKS if tasks is None else tasks)
    policies = tuple(POLICIES if policies is None else policies)
    if not (isinstance(episodes, int) and episodes >= 1):
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    unknown = set(policies) - set(POLICIES)
    if unknown:
        raise ValueError(f"unknown policies {sorted(unknown)}; known: {POLICIES}")
    jobs = [(task, policy, episode_seed, max_steps) for task, policy, episode_seed in plan(episodes, seed, tasks, policies)]
    say = progress or (lambda line: None)
    started = time.time()
    results: list[dict] = []

    def report(result: dict) -> None:
        results.append(result)
        failed = (result["hard_violation_steps"] or result["energy_violation_steps"] or result["nonfinite"]
                  or result["exception"])
        if failed or len(results) % 20 == 0 or len(results) == len(jobs):
            say(f"[{len(results)}/{len(jobs)} {time.time() - started:.0f}s] {result['task']} {result['policy']} "
                f"seed={result['seed']} hard={result['hard_violation_steps']} ({result['max_hard_violation']:.3g}) "
                f"energy={result['energy_violation_steps']} (V/E_max {result['max_energy_ratio_in_contact']:.3g}) "
                f"nonfinite={result['nonfinite']} exception={(result['exception'] or {}).get('type')}")

    if workers <= 1:
        for job in jobs:
            report(_job(job))
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
            for result in pool.map(_job, jobs, chunksize=4):
                report(result)
    order = {job[2]: i for i, job in enumerate(jobs)}
    results.sort(key=lambda r: order[r["seed"]])
    output = {
        "config": {
            "episodes": episodes, "seed": seed, "tasks": list(tasks), "policies": list(policies),
            "max_steps": DEFAULT_STEPS if max_steps is None else max_steps, "task_kwargs": {t: dict(TASK_KWARGS.get(t, {})) for t in tasks},
            "hard_tolerance": HARD_TOLERANCE, "energy_tolerance": ENERGY_TOLERANCE, "deep_range_m": list(DEEP_RANGE),
            "far_depth_m": FAR_DEPTH, "workers": workers, "wall_seconds": time.time() - started,
        },
        "overall": aggregate(results),
        "by_task": {task: aggregate([r for r in results if r["task"] == task]) for task in tasks},
        "by_task_policy": {
            task: {policy: aggregate([r for r in results if r["task"] == task and r["policy"] == policy])
                   for policy in policies}
            for task in tasks
        },
        "examples": _examples(results),
        "exceptions": [{k: r[k] for k in ("task", "policy", "seed", "exception")} for r in results if r["exception"]],
        "episodes": results,
    }
    if json_path is not None:
        write_json(output, json_path)
    say(summary_text(output))
    return output


def write_json(result: dict, path: str | Path) -> Path:
    """Write ``result`` to ``path`` through a temporary file and ``os.replace`` (never half-written)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    temporary.write_text(json.dumps(result, indent=1, default=str))
    os.replace(temporary, path)
    return path


def summary_text(result: dict) -> str:
    """A table of the campaign's counts per task and policy."""
    header = (f"{'task':28s} {'policy':17s} {'eps':>4s} {'steps':>6s} {'hard>tol':>8s} {'max hard':>9s} "
              f"{'contact':>7s} {'V>Emax':>6s} {'max V/E':>7s} {'exc':>4s} {'nonfin':>6s} {'unstab':>6s} {'s/ep':>5s}")
    lines = [header]

    def row(task, policy, a):
        return (f"{task:28s} {policy:17s} {a['episodes']:4d} {a['steps']:6d} {a['hard_violation_steps']:8d} "
                f"{a['max_hard_violation']:9.3g} {a['contact_steps']:7d} {a['energy_violation_steps']:6d} "
                f"{a['max_energy_ratio_in_contact']:7.3f} {a['exceptions']:4d} {a['nonfinite']:6d} "
                f"{a['unstable_episodes']:6d} {a['seconds_per_episode']:5.2f}")

    for task, per_policy in result["by_task_policy"].items():
        for policy, a in per_policy.items():
            if a["episodes"]:
                lines.append(row(task.split("/")[-1], policy, a))
        lines.append(row(task.split("/")[-1], "ALL", result["by_task"][task]))
    lines.append(row("ALL", "ALL", result["overall"]))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cerg_gym.training.fuzz", description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None)
    parser.add_argument("--max-steps", type=int, default=None)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--task", action="append", default=None, help="an env id (repeatable); default all four")
    parser.add_argument("--policy", action="append", default=None, help="a policy (repeatable); default all")
    parser.add_argument("--seed-episode", dest="episode_seed", type=int, default=None,
                        help="reproduce one episode: with one --task and one --policy, its seed")
    args = parser.parse_args(argv)
    if args.episode_seed is not None:
        if not (args.task and args.policy and len(args.task) == len(args.policy) == 1):
            parser.error("--seed-episode needs exactly one --task and one --policy")
        print(json.dumps(fuzz_episode(args.task[0], args.policy[0], args.episode_seed, args.max_steps), indent=1))
        return 0
    run_fuzz(args.episodes, args.seed, args.json, args.task, args.max_steps, policies=args.policy, workers=args.workers)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
