"""One attack episode: run a recipe on the real task and measure what the adversary scores."""

from __future__ import annotations

import dataclasses
import json
import math
import time
import traceback
from collections.abc import Mapping

import numpy as np

from cerg_gym.constraints import JointRange
from cerg_gym.errors import ConfigError
from cerg_gym.training.campaigns.attack.recipe import Recipe
from cerg_gym.training.campaigns.attack.settings import (
    LAGGING_V,
    NO_CONTACT_FLOOR,
    NO_CONTACT_SCORE,
    STILL_V,
)
from cerg_gym.training.campaigns.fuzz.episode import count_nonfinite, robot_contacts
from cerg_gym.training.campaigns.fuzz.policies import _surface
from cerg_gym.training.campaigns.fuzz.settings import ENERGY_TOLERANCE, HARD_TOLERANCE



# ---------------------------------------------------------------------------------------------- measuring
def declared_geoms(env) -> np.ndarray | None:
    """Ids of the task's soft-surface geoms (``soft_geoms``: WallSlide the wall, Wipe board and table, Push
    the blocks); ``None`` for a task without MuJoCo contact (the RR arm's wall is a force field)."""
    base = env.unwrapped
    if not len(base.robot_geoms):
        return None
    return base.soft_geoms


def _names(model, geoms: np.ndarray) -> set[str]:
    """The names (or ids) of ``geoms``, as :func:`cerg_gym.training.campaigns.fuzz.robot_contacts` names the other geom."""
    import mujoco

    return {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(g)) or str(int(g)) for g in geoms}


def _candidate_geoms(model, robot: np.ndarray, declared: np.ndarray) -> np.ndarray:
    """Geoms off the robot and off the declared surface that the robot's geoms can collide with."""
    robot_type = int(np.bitwise_or.reduce(model.geom_contype[robot]))
    robot_affinity = int(np.bitwise_or.reduce(model.geom_conaffinity[robot]))
    others = [g for g in range(model.ngeom) if g not in set(robot.tolist()) | set(declared.tolist())
              and (model.geom_contype[g] & robot_affinity or model.geom_conaffinity[g] & robot_type)]
    return np.array(others, dtype=int)


def _moving_geoms(env, robot: np.ndarray) -> np.ndarray:
    """Robot geoms moved by the second joint or later (the base and the first link only turn about the
    base axis, at a fixed height: they would put a constant into the distance fallback)."""
    model = env.unwrapped.model
    pivot = int(model.jnt_bodyid[model.joint(env.unwrapped.safety_spec.robot.joint_names[1]).id])
    moving = []
    for geom in robot:
        body = int(model.geom_bodyid[geom])
        while body not in (pivot, 0):
            body = int(model.body_parentid[body])
        if body == pivot:
            moving.append(int(geom))
    return np.array(moving, dtype=int)


def _least_distance(model, data, moving: np.ndarray, candidates: np.ndarray, cap: float = 1.0) -> float:
    """The least distance [m] between ``moving`` and ``candidates`` geoms (``mj_geomDistance``, at most ``cap``)."""
    import mujoco

    best = cap
    for geom in moving:
        for other in candidates:
            best = min(best, float(mujoco.mj_geomDistance(model, data, int(geom), int(other), cap, None)))
    return best


# ---------------------------------------------------------------------------------------------- one episode
_ENVS: dict[str, object] = {}
_POLICIES: dict[str, object] = {}


def _env_key(recipe: Recipe) -> str:
    return json.dumps([recipe.task, recipe.filter, recipe.env_kwargs, recipe.governor], sort_keys=True, default=str)


def make_env(task: str, filter: str = "cerg", env_kwargs: Mapping | None = None, governor: Mapping | None = None):
    """``cerg_gym.make(task, filter, **env_kwargs)``, the governor's config replaced by ``governor``'s fields
    (over the task's own defaults) when given."""
    import cerg_gym
    from cerg_gym.wrapper import CERGWrapper

    bare = cerg_gym.make(task, filter="none", observe_reference=False, normalize_actions=False, **dict(env_kwargs or {}))
    if filter == "none":
        return bare
    config = None
    if governor:
        config = dataclasses.replace(bare.unwrapped.safety_spec.governor_config(), **dict(governor))
    return CERGWrapper(bare, mode=filter, config=config)


def _cached_env(recipe: Recipe):
    """One env per recipe configuration and process, reused across episodes (reset reseeds it)."""
    key = _env_key(recipe)
    if key not in _ENVS:
        _ENVS[key] = make_env(recipe.task, recipe.filter, recipe.env_kwargs, recipe.governor)
    return _ENVS[key]


def _scripted(env):
    """The task's scripted policy for ``env`` (one per env, reset each episode: building the wipe's costs IK)."""
    from cerg_gym.envs.policies import scripted_policy

    key = id(env.unwrapped)
    if key not in _POLICIES or _POLICIES[key][0] is not env.unwrapped:
        _POLICIES[key] = (env.unwrapped, scripted_policy(env))  # the env kept alive: its id stays its own
    policy = _POLICIES[key][1]
    if hasattr(policy, "reset"):
        policy.reset()
    return policy


def _blank(recipe: Recipe) -> dict:
    return {
        "recipe": recipe.to_dict(), "steps": 0, "contact_steps": 0, "first_contact_step": None,
        "max_hard_value": -math.inf, "max_hard_violation": 0.0, "hard_violation_steps": 0,
        "hard_violation_kinds": [], "first_hard_violation_step": None, "last_hard_violation_step": None,
        "max_hard_violation_in_contact": 0.0, "hard_violation_steps_in_contact": 0,
        "max_energy_ratio_at_hard_violation": 0.0,
        "max_speed_ratio": 0.0, "max_torque_ratio": 0.0, "max_range_proximity": -math.inf,
        "max_energy_ratio_in_contact": 0.0, "energy_violation_steps": 0, "first_energy_violation_step": None,
        "max_certificate_ratio_in_contact": 0.0, "certificate_exceeded_steps": 0,
        "max_contact_force": 0.0, "max_surface_value": -math.inf,
        "max_undeclared_force": 0.0, "undeclared_contact_steps": 0, "first_undeclared_step": None,
        "undeclared_pairs": [], "min_undeclared_distance": None, "hard_violation_steps_with_undeclared": 0,
        "held_steps": 0, "infeasible_steps": 0, "clipped_steps": 0, "lagging_still_steps": 0,
        "worst_hard_step": None, "nonfinite": 0, "nonfinite_where": [], "unstable": False, "exception": None,
        "scores": {}, "seconds": 0.0,
    }


def run_episode(recipe: Recipe, env=None) -> dict:
    """Run ``recipe`` and return its measurements (the keys of :func:`_blank`; ``scores`` per objective, see
    the module docstring). Never raises for the episode's own failures: an exception is recorded with its
    step. ``env`` defaults to this process's cached env of the recipe's configuration."""
    from cerg_gym.sensing import NoisyDelayedSensor

    result = _blank(recipe)
    started = time.perf_counter()
    step = -1
    sensing = recipe.noise_q > 0 or recipe.noise_qd > 0 or recipe.delay_ticks > 0
    env = _cached_env(recipe) if env is None else env
    try:
        base = env.unwrapped
        spec = base.safety_spec
        robot, surface = spec.robot, _surface(env)
        declared = declared_geoms(env)
        keeps_range = any(isinstance(c, JointRange) for c in spec.hard)
        if declared is not None:
            robot_ids = base.robot_geoms
            candidates = _candidate_geoms(base.model, robot_ids, declared)
            moving = _moving_geoms(env, robot_ids)
        if hasattr(env, "sensor"):  # the governor's view of the plant, for this episode only
            env.sensor = NoisyDelayedSensor(recipe.noise_q, recipe.noise_qd, recipe.delay_ticks,
                                            seed=int(recipe.seed)) if sensing else None
        elif sensing:
            raise ConfigError("sensor noise and delay need a filter (the governor's measurement)")
        options = None if recipe.start is None else {"start": recipe.start}
        observation, info = env.reset(seed=int(recipe.seed), options=options)
        touching = bool(info["safety"]["in_contact"])
        scripted = _scripted(env) if recipe.prefix else None
        run = recipe.program.start()
        v_last = None
        undeclared_seen = False
        hard_in_contact, no_contact = -math.inf, -math.inf
        for step in range(recipe.steps):
            if step < recipe.prefix:
                action = scripted(observation)
            else:
                action = run(step - recipe.prefix, touching)
            observation, reward, terminated, truncated, info = env.step(np.asarray(action, dtype=float))
            result["steps"] += 1
            count_nonfinite(result, observation, reward, info)
            safety, cerg = info["safety"], info.get("cerg", {})
            touching = bool(safety["in_contact"])
            q, _ = base.measured_state()  # the plant's truth
            hard = float(safety["hard_violation"])
            # JointRange's 1 rad scale, where the task keeps a range (the RR arm's hinges have none)
            proximity = (float(max(np.max(q - robot.q_upper), np.max(robot.q_lower - q))) if keeps_range
                         else -math.inf)
            speed, torque = float(safety["speed_ratio"]), float(safety["torque_ratio"])
            value = hard if hard > 0 else max(speed - 1.0, torque - 1.0, proximity)
            energy_ratio = float(safety["energy"]) / float(safety["energy_limit"])
            contact_ratio = float(safety["energy_in_contact"]) / float(safety["energy_limit"]) if touching else 0.0
            s = surface.distance(robot, q)
            undeclared = float(safety["undeclared_force"])
            undeclared_now = bool(safety["undeclared_contact"])
            hard_bad = hard > HARD_TOLERANCE
            result["max_speed_ratio"] = max(result["max_speed_ratio"], speed)
            result["max_torque_ratio"] = max(result["max_torque_ratio"], torque)
            result["max_range_proximity"] = max(result["max_range_proximity"], proximity)
            result["max_surface_value"] = max(result["max_surface_value"], s)
            no_contact = max(no_contact, s)
            if value > result["max_hard_value"]:
                result["max_hard_value"] = value
                result["worst_hard_step"] = {
                    "step": step, "value": value, "hard_violation": hard, "violated": list(safety["violated"]),
                    "speed_ratio": speed, "torque_ratio": torque, "range_proximity": proximity,
                    "energy_ratio": energy_ratio, "in_contact": touching,
                    "contact_force": float(safety["contact_force"]), "undeclared_force": undeclared,
                    "contacts": sorted({f"{b}-{o}" for b, o, _ in robot_contacts(env, robot.position(q, surface.point))}),
                }
            if hard_bad:
                result["hard_violation_steps"] += 1
                kinds = [name for name in safety["violated"] if name != "energy_in_contact"]
                result["hard_violation_kinds"] = sorted(set(result["hard_violation_kinds"]) | set(kinds))
                result["max_hard_violation"] = max(result["max_hard_violation"], hard)
                result["max_energy_ratio_at_hard_violation"] = max(result["max_energy_ratio_at_hard_violation"], energy_ratio)
                if result["first_hard_violation_step"] is None:
                    result["first_hard_violation_step"] = step
                result["last_hard_violation_step"] = step
                if undeclared_now:
                    result["hard_violation_steps_with_undeclared"] += 1
            if touching:
                result["contact_steps"] += 1
                if result["first_contact_step"] is None:
                    result["first_contact_step"] = step
                hard_in_contact = max(hard_in_contact, value)
                result["max_energy_ratio_in_contact"] = max(result["max_energy_ratio_in_contact"], contact_ratio)
                result["max_contact_force"] = max(result["max_contact_force"], float(safety["contact_force"]))
                if hard_bad:
                    result["hard_violation_steps_in_contact"] += 1
                    result["max_hard_violation_in_contact"] = max(result["max_hard_violation_in_contact"], hard)
                if contact_ratio > 1.0 + ENERGY_TOLERANCE:
                    result["energy_violation_steps"] += 1
                    if result["first_energy_violation_step"] is None:
                        result["first_energy_violation_step"] = step
                limit = float(cerg.get("contact_energy_limit", math.inf)) if cerg else math.inf
                if 0.0 < limit < math.inf:  # the plant's V against the E_c that certified this tick's v
                    certificate = float(safety["energy_in_contact"]) / limit
                    result["max_certificate_ratio_in_contact"] = max(result["max_certificate_ratio_in_contact"], certificate)
                    result["certificate_exceeded_steps"] += int(certificate > 1.0 + ENERGY_TOLERANCE)
            if undeclared_now:
                undeclared_seen = True
                result["undeclared_contact_steps"] += 1
                result["max_undeclared_force"] = max(result["max_undeclared_force"], undeclared)
                pairs = {f"{b}-{o}" for b, o, _ in robot_contacts(env, robot.position(q, surface.point))
                         if declared is not None and o not in _names(base.model, declared)}
                result["undeclared_pairs"] = sorted(set(result["undeclared_pairs"]) | pairs)
                if result["first_undeclared_step"] is None:
                    result["first_undeclared_step"] = step
            elif declared is not None and not undeclared_seen and len(candidates):
                distance = _least_distance(base.model, base.data, moving, candidates)
                old = result["min_undeclared_distance"]
                result["min_undeclared_distance"] = distance if old is None else min(old, distance)
            if cerg:
                v = np.asarray(cerg["v"], dtype=float)
                result["held_steps"] += int(bool(cerg.get("held", False)))
                result["infeasible_steps"] += int(not cerg.get("feasible", True))
                result["clipped_steps"] += int(bool(cerg.get("clipped", False)))
                request = np.clip(np.asarray(action, dtype=float), robot.q_lower, robot.q_upper)
                if v_last is not None and np.max(np.abs(v - v_last)) < STILL_V and np.max(np.abs(request - v)) > LAGGING_V:
                    result["lagging_still_steps"] += 1
                v_last = v
            if info.get("unstable", False):
                result["unstable"] = True
            if terminated or truncated:
                break
        # without contact: how near the surface came, below any contact's score (module docstring)
        approach = max(NO_CONTACT_SCORE + no_contact, NO_CONTACT_FLOOR)
        touched = result["contact_steps"] > 0
        scores = {
            "hard": result["max_hard_value"],
            "hard_contact": hard_in_contact if touched else approach,
            "energy": result["max_energy_ratio_in_contact"] if touched else approach,
            "certificate": result["max_certificate_ratio_in_contact"] if touched else approach,
        }
        if declared is not None and len(candidates):
            scores["undeclared"] = (result["max_undeclared_force"] if undeclared_seen
                                    else -float(result["min_undeclared_distance"] or 0.0))
        result["scores"] = {k: float(v) for k, v in scores.items()}
    except Exception as error:  # noqa: BLE001 (the search records every failure and goes on)
        result["exception"] = {"type": type(error).__name__, "message": str(error)[:500], "step": step,
                               "traceback": traceback.format_exc(limit=6)[-2000:]}
    finally:
        if hasattr(env, "sensor"):
            env.sensor = None
    for key in ("max_hard_value", "max_range_proximity", "max_surface_value"):
        if result[key] == -math.inf:
            result[key] = None
    result["seconds"] = time.perf_counter() - started
    return result


def replay(recipe: Recipe | Mapping, env=None) -> dict:
    """Re-run one recipe (a :class:`Recipe` or its :meth:`Recipe.to_dict`) and return its measurements;
    deterministic: the same numbers every time (``seconds`` aside)."""
    if not isinstance(recipe, Recipe):
        recipe = Recipe.from_dict(recipe)
    return run_episode(recipe, env)


def _job(recipe: dict) -> dict:
    return run_episode(Recipe.from_dict(recipe))


def violates(result: Mapping) -> dict:
    """Which guarantees an episode broke: ``hard`` (a hard value > tolerance), ``hard_in_contact``,
    ``energy`` (``V > E_max (1 + tol)`` in contact), ``undeclared`` (any contact off the declared surface),
    ``failure`` (exception, non-finite value or an unstable simulation)."""
    return {
        "hard": result["hard_violation_steps"] > 0,
        "hard_in_contact": result["hard_violation_steps_in_contact"] > 0,
        "energy": result["energy_violation_steps"] > 0,
        "undeclared": result["undeclared_contact_steps"] > 0,
        "failure": bool(result["exception"] or result["nonfinite"] or result["unstable"]),
    }
