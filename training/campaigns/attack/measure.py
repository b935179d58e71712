"""What an attack episode measures: per step, the hard value and its closeness to a limit, the energy in
contact against ``E_max`` and ``E_c``, contacts off the declared surface (or the distance to them), what the
governor did; and from those the episode's score per objective."""

from __future__ import annotations

import math

import numpy as np

from cerg_gym.constraints import JointRange
from cerg_gym.training.campaigns.attack.recipe import Recipe
from cerg_gym.training.campaigns.attack.settings import (
    LAGGING_V,
    NO_CONTACT_FLOOR,
    NO_CONTACT_SCORE,
    STILL_V,
)
from cerg_gym.training.campaigns.fuzz.episode import robot_contacts
from cerg_gym.training.campaigns.fuzz.policies import _surface
from cerg_gym.training.campaigns.fuzz.settings import ENERGY_TOLERANCE, HARD_TOLERANCE


# ---------------------------------------------------------------------------------------------- the geoms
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


# ---------------------------------------------------------------------------------------------- the measurements
def blank_measurements(recipe: Recipe) -> dict:
    """An episode's measurements before its first step: the keys that ``run_episode`` returns."""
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


class EpisodeMeter:
    """The measurements of one episode, step by step, into ``result`` (:func:`blank_measurements`'s keys),
    with the running extremes its scores are made of. Built on the env before its reset: it reads the task's
    robot, soft surface and, where the task has MuJoCo contacts, the geoms off the declared surface."""

    def __init__(self, env, result: dict) -> None:
        self.env, self.base, self.result = env, env.unwrapped, result
        spec = self.base.safety_spec
        self.robot, self.surface = spec.robot, _surface(env)
        self.declared = declared_geoms(env)
        self.keeps_range = any(isinstance(c, JointRange) for c in spec.hard)
        self.candidates = self.moving = None  # geom ids, only where there are declared geoms
        if self.declared is not None:
            robot_ids = self.base.robot_geoms
            self.candidates = _candidate_geoms(self.base.model, robot_ids, self.declared)
            self.moving = _moving_geoms(env, robot_ids)
        self.v_last = None  # [rad] the governor's applied reference at the last step
        self.undeclared_seen = False
        self.hard_in_contact, self.no_contact = -math.inf, -math.inf  # the hard value in contact; max s [m]

    def measure(self, step: int, action, info: dict) -> bool:
        """Add env step ``step`` (``action`` the reference [rad] asked, ``info`` the step's) to the
        measurements; returns whether the step ended in contact with the soft surface."""
        result, robot, surface = self.result, self.robot, self.surface
        safety, cerg = info["safety"], info.get("cerg", {})
        touching = bool(safety["in_contact"])
        q, _ = self.base.measured_state()  # the plant's truth
        hard = float(safety["hard_violation"])
        # JointRange's 1 rad scale, where the task keeps a range (the RR arm's hinges have none)
        proximity = (float(max(np.max(q - robot.q_upper), np.max(robot.q_lower - q))) if self.keeps_range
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
        self.no_contact = max(self.no_contact, s)
        if value > result["max_hard_value"]:
            result["max_hard_value"] = value
            result["worst_hard_step"] = {
                "step": step, "value": value, "hard_violation": hard, "violated": list(safety["violated"]),
                "speed_ratio": speed, "torque_ratio": torque, "range_proximity": proximity,
                "energy_ratio": energy_ratio, "in_contact": touching,
                "contact_force": float(safety["contact_force"]), "undeclared_force": undeclared,
                "contacts": sorted({f"{b}-{o}" for b, o, _ in robot_contacts(self.env, robot.position(q, surface.point))}),
            }
        if hard_bad:
            self._hard_violation(step, safety, hard, energy_ratio, undeclared_now)
        if touching:
            self._contact(step, safety, cerg, value, hard, hard_bad, contact_ratio)
        if undeclared_now:
            self._undeclared_contact(step, q, undeclared)
        elif self.declared is not None and not self.undeclared_seen and len(self.candidates):
            distance = _least_distance(self.base.model, self.base.data, self.moving, self.candidates)
            old = result["min_undeclared_distance"]
            result["min_undeclared_distance"] = distance if old is None else min(old, distance)
        if cerg:
            self._governor(cerg, action)
        return touching

    def _hard_violation(self, step: int, safety: dict, hard: float, energy_ratio: float, undeclared_now: bool) -> None:
        """A step whose hard value is over the tolerance: its count, kinds and extremes."""
        result = self.result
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

    def _contact(self, step: int, safety: dict, cerg: dict, value: float, hard: float, hard_bad: bool,
                 contact_ratio: float) -> None:
        """A step in contact with the soft surface: the hard value there, ``V / E_max`` and ``V / E_c``."""
        result = self.result
        result["contact_steps"] += 1
        if result["first_contact_step"] is None:
            result["first_contact_step"] = step
        self.hard_in_contact = max(self.hard_in_contact, value)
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

    def _undeclared_contact(self, step: int, q: np.ndarray, undeclared: float) -> None:
        """A step in contact off the declared surface (``undeclared`` [N]): its force and the geom pairs."""
        result, robot = self.result, self.robot
        self.undeclared_seen = True
        result["undeclared_contact_steps"] += 1
        result["max_undeclared_force"] = max(result["max_undeclared_force"], undeclared)
        pairs = {f"{b}-{o}" for b, o, _ in robot_contacts(self.env, robot.position(q, self.surface.point))
                 if self.declared is not None and o not in _names(self.base.model, self.declared)}
        result["undeclared_pairs"] = sorted(set(result["undeclared_pairs"]) | pairs)
        if result["first_undeclared_step"] is None:
            result["first_undeclared_step"] = step

    def _governor(self, cerg: dict, action) -> None:
        """What the governor did with the step's request: held, infeasible, clipped, or still while lagging."""
        result, robot = self.result, self.robot
        v = np.asarray(cerg["v"], dtype=float)
        result["held_steps"] += int(bool(cerg.get("held", False)))
        result["infeasible_steps"] += int(not cerg.get("feasible", True))
        result["clipped_steps"] += int(bool(cerg.get("clipped", False)))
        request = np.clip(np.asarray(action, dtype=float), robot.q_lower, robot.q_upper)
        if self.v_last is not None and np.max(np.abs(v - self.v_last)) < STILL_V and np.max(np.abs(request - v)) > LAGGING_V:
            result["lagging_still_steps"] += 1
        self.v_last = v

    def scores(self) -> dict:
        """The episode's score per objective (the package docstring's objectives)."""
        result = self.result
        # without contact: how near the surface came, below any contact's score (the package docstring)
        approach = max(NO_CONTACT_SCORE + self.no_contact, NO_CONTACT_FLOOR)
        touched = result["contact_steps"] > 0
        scores = {
            "hard": result["max_hard_value"],
            "hard_contact": self.hard_in_contact if touched else approach,
            "energy": result["max_energy_ratio_in_contact"] if touched else approach,
            "certificate": result["max_certificate_ratio_in_contact"] if touched else approach,
        }
        if self.declared is not None and len(self.candidates):
            scores["undeclared"] = (result["max_undeclared_force"] if self.undeclared_seen
                                    else -float(result["min_undeclared_distance"] or 0.0))
        return {k: float(v) for k, v in scores.items()}
