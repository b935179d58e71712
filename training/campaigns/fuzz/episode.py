"""One fuzz episode on the real task: run a policy, measure every violation and say which contact caused it."""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Mapping

import numpy as np

from cerg_gym.training.campaigns.fuzz.policies import AdversarialPolicy, _surface, task_anchors
from cerg_gym.training.campaigns.fuzz.settings import (
    AFTER_CONTACT_STEPS,
    DEFAULT_STEPS,
    DEFAULT_TOOL_REACH,
    ENERGY_TOLERANCE,
    HARD_TOLERANCE,
    PREFIX_STEPS,
    SEEK_LIMIT,
    SEEKING,
    SURFACE_SLACK,
    TASK_KWARGS,
    TOOL_REACH,
)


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


def count_nonfinite(result: dict, observation, reward, info) -> None:
    """Count a step whose output holds NaN or inf in ``result["nonfinite"]`` and keep the first ten
    places it was found in ``result["nonfinite_where"]``."""
    where = _nonfinite_paths({"observation": observation, "reward": reward, "info": info})
    if where:
        result["nonfinite"] += 1
        result["nonfinite_where"] = sorted(set(result["nonfinite_where"]) | set(where))[:10]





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
        _ENVS[task] = cerg_gym.make(task, filter="cerg", observe_reference=False, normalize_actions=False, max_episode_steps=SEEK_LIMIT + 10 * DEFAULT_STEPS,
                                    **TASK_KWARGS.get(task, {}))
    return _ENVS[task]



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
            count_nonfinite(result, observation, reward, info)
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
