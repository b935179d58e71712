"""Model mismatch: how far the CERG's guarantees degrade when the plant is not the governor's model.

The governor keeps the nominal model (the task's ``safety_spec``: Pinocchio from the URDF). The *plant* is
changed after construction, on every robot body (links and the tool fixed to the hand; the RR's two links):

* masses and inertias off by 10 %: ``model.body_mass`` and ``model.body_inertia`` scaled by one factor per
  body (a uniform density error), all ``+10 %``, all ``-10 %`` or a seeded random sign per body;
* joint friction: ``model.dof_frictionloss`` (MuJoCo's dry friction) of ``friction * tau_max`` per joint:
  1 % and 2 % of the torque limit, i.e. 0.87-1.74 N m on the Panda's joints 1-4 and 0.12-0.24 N m on 5-7,
  0.6-1.2 N m and 0.2-0.4 N m on the RR's two joints.

The plant's controller still compensates gravity with the nominal model (as a real controller would), so a
heavier arm sags and a lighter one rises, and the prediction the governor certifies with is off.

Each task runs its scripted policy with ``cerg`` from its default start. Measured (on the plant, by the
env, against the task's limits): the largest normalised hard violation and its kind, and the largest
``V / E_max`` in contact (``V`` evaluated with the nominal model on the measured state, the quantity the
guarantee is about) with the contact steps above ``E_max (1 + 1e-6)``.

Robustness margins tried on every case (:data:`MARGINS`), each a documented, dimensionless knob:

* ``E``: the governor enforces ``E_max (1 - m)`` while the task still counts against ``E_max``;
* ``limits``: the governor's hard limits are tightened by ``m``: speeds and torques to ``(1 - m)`` of their
  limits and joint ranges by ``m`` rad at each end (JointRange's scale is 1 rad). Because every hard
  constraint is normalised, this is exactly "require ``c <= -m``" for every component;
* ``surface``: the soft surfaces are moved ``m * scale`` towards the robot (the same "``c <= -m``" on the
  soft components) and ``delta_s`` grown by as much, so the reference still sinks as deep into the real
  surface: contact that a wrong prediction did not foresee starts with ``Delta_E`` already enforced;
* all three together.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pinocchio as pin

import cerg_gym.envs  # noqa: F401 (registers the tasks)

TASKS = ("cerg_gym/TwoLinkWall-v0", "cerg_gym/PandaWallSlide-v0", "cerg_gym/PandaWipe-v0", "cerg_gym/PandaPush-v0")
ENERGY_TOLERANCE = 1e-6  # relative, as the fuzz campaign


@dataclass(frozen=True)
class Mismatch:
    """A plant perturbation: ``mass`` is ``+1``/``-1`` (all bodies 10 % heavier/lighter), ``0`` (none) or
    ``"random"`` (a seeded sign per body); ``friction`` a fraction of ``tau_max`` per joint."""

    name: str
    mass: int | str = 0
    friction: float = 0.0
    size: float = 0.10


CASES = (
    Mismatch("nominal"),
    Mismatch("mass+10%", mass=+1),
    Mismatch("mass-10%", mass=-1),
    Mismatch("mass±10%", mass="random"),
    Mismatch("friction1%", friction=0.01),
    Mismatch("friction2%", friction=0.02),
    Mismatch("mass+10%,friction2%", mass=+1, friction=0.02),
    Mismatch("mass-10%,friction2%", mass=-1, friction=0.02),
)


@dataclass(frozen=True)
class Margin:
    """A robustness margin of the governor, each part dimensionless: ``energy`` (fraction of ``E_max`` kept
    in reserve), ``limits`` (tightening of every normalised hard component: ``c <= -limits``) and ``surface``
    (the soft surfaces moved ``surface * scale`` towards the robot, ``delta_s`` grown by as much so that the
    reference still sinks as deep into the real surface)."""

    name: str
    energy: float = 0.0
    limits: float = 0.0
    surface: float = 0.0


MARGINS = (
    Margin("none"),
    Margin("E10%", energy=0.10),
    Margin("E20%", energy=0.20),
    Margin("limits10%", limits=0.10),
    Margin("surface10%", surface=0.10),
    Margin("surface20%", surface=0.20),
    Margin("E10%+limits10%+surface10%", energy=0.10, limits=0.10, surface=0.10),
)


# ---------------------------------------------------------------------------------------------- the plant
def robot_bodies(env) -> np.ndarray:
    """Ids of the plant's robot bodies (everything on the arm's kinematic tree, tools included)."""
    base = env.unwrapped
    model = base.model
    first_joint = model.joint(base.safety_spec.robot.joint_names[0]).id
    root = model.body_rootid[model.jnt_bodyid[first_joint]]
    return np.flatnonzero((model.body_rootid == root) & (np.arange(model.nbody) > 0))


def perturb_plant(env, case: Mismatch, rng: np.random.Generator) -> dict:
    """Apply ``case`` to the plant of ``env`` (in place); returns what was changed."""
    base = env.unwrapped
    model = base.model
    bodies = robot_bodies(env)
    if case.mass == "random":
        signs = rng.choice([-1.0, 1.0], size=bodies.size)
    else:
        signs = np.full(bodies.size, float(case.mass))
    factors = 1.0 + case.size * signs
    model.body_mass[bodies] *= factors
    model.body_inertia[bodies] *= factors[:, None]
    robot = base.safety_spec.robot
    model.dof_frictionloss[base.arm_dof_indices] = case.friction * robot.tau_max
    # the derived quantities (mass matrix, ...) of the changed plant: the Python path's next physics step
    # reads those mj_step1 left, which were the unchanged plant's
    mujoco.mj_forward(model, base.data)
    return {
        "bodies": [model.body(int(b)).name for b in bodies],
        "mass_factors": factors.round(3).tolist(),
        "frictionloss": (case.friction * robot.tau_max).round(3).tolist(),
    }


# ---------------------------------------------------------------------------------------------- the governor
def tightened_robot(robot, margin: float):
    """The governor's model with speed and torque limits at ``(1 - margin)`` and the joint range shrunk by
    ``margin`` rad at each end: ``c <= -margin`` for every normalised hard component."""
    from cerg_gym.robot import RobotModel

    model = pin.Model(robot.model)
    model.lowerPositionLimit = robot.q_lower + margin
    model.upperPositionLimit = robot.q_upper - margin
    return RobotModel(model, tau_max=robot.tau_max * (1.0 - margin), qd_max=robot.qd_max * (1.0 - margin),
                      source=robot.source)


def governed(env, margin: Margin):
    """``CERGWrapper`` over ``env`` with ``margin`` applied to its governor."""
    from cerg_gym import CERGWrapper
    from cerg_gym.governor import Governor

    spec = env.unwrapped.safety_spec
    wrapper = CERGWrapper(env)
    if margin.energy > 0 or margin.limits > 0 or margin.surface > 0:
        # the margins are the governor's alone: the env keeps measuring against the task's own limits
        # (an E_max given to the wrapper would become the env's, the one owner of the limit it measures)
        robot = tightened_robot(spec.robot, margin.limits) if margin.limits > 0 else spec.robot
        soft = (tuple(replace(s, offset=s.offset - margin.surface * s.scale) for s in spec.soft)
                if margin.surface > 0 else spec.soft)
        config = replace(wrapper.governor.config, E_max=spec.E_max * (1.0 - margin.energy))
        if margin.surface > 0 and soft:
            config = replace(config, delta_s=config.delta_s + margin.surface * max(s.scale for s in spec.soft))
        wrapper.governor = Governor(robot, spec.law, spec.hard, soft, config)
    return wrapper


# ---------------------------------------------------------------------------------------------- one run
def run_case(task: str, case: Mismatch, margin: Margin, seed: int = 0, max_steps: int | None = None) -> dict:
    """The scripted episode of ``task`` on the perturbed plant behind the governor with ``margin``."""
    from cerg_gym.envs.policies import scripted_policy

    started = time.perf_counter()
    env = gym.make(task)
    change = perturb_plant(env, case, np.random.default_rng(seed))
    env = governed(env, margin)
    observation, info = env.reset(seed=seed)
    policy = scripted_policy(env)
    limit = env.unwrapped.safety_spec.E_max
    worst_hard, kinds, hard_steps = 0.0, set(), 0
    worst_ratio, contact, over = 0.0, 0, 0
    success, steps, held = False, 0, 0
    while True:
        observation, reward, terminated, truncated, info = env.step(policy(observation))
        steps += 1
        safety = info["safety"]
        if safety["hard_violation"] > 0:
            hard_steps += 1
            kinds |= {name for name in safety["violated"] if name != "energy_in_contact"}
        worst_hard = max(worst_hard, float(safety["hard_violation"]))
        if safety["in_contact"]:
            contact += 1
            ratio = float(safety["energy_in_contact"]) / limit
            worst_ratio = max(worst_ratio, ratio)
            over += int(ratio > 1.0 + ENERGY_TOLERANCE)
        held += int(bool(info["cerg"]["held"]) or not info["cerg"]["feasible"])
        success = success or bool(info.get("is_success", False))
        if terminated or truncated or (max_steps is not None and steps >= max_steps):
            break
    env.close()
    return {
        "task": task, "case": case.name, "margin": margin.name, "seed": seed, "steps": steps,
        "max_hard_violation": worst_hard, "hard_violation_kinds": sorted(kinds), "hard_violation_steps": hard_steps,
        "contact_steps": contact, "max_energy_ratio_in_contact": worst_ratio, "contact_steps_over_limit": over,
        "infeasible_or_held_steps": held, "success": success, "terminated": bool(terminated),
        "plant": change, "seconds": time.perf_counter() - started,
    }


def _job(arguments) -> dict:
    task, case, margin, seed, max_steps = arguments
    return run_case(task, case, margin, seed, max_steps)


def restored(rows: list[dict]) -> bool:
    return all(r["max_hard_violation"] == 0.0 and r["contact_steps_over_limit"] == 0 for r in rows)


def run_mismatch(
    json_path: str | Path | None = None,
    episodes: int = 1,
    seed: int = 0,
    tasks=None,
    cases=None,
    margins=None,
    max_steps: int | None = None,
    workers: int = 1,
    progress: Callable[[str], None] | None = print,
) -> dict:
    """Run every (task, mismatch case, margin) with ``episodes`` seeds; returns ``{"config", "runs",
    "degradation", "margins"}`` and writes it to ``json_path`` (atomically) when given.

    ``degradation``: per task and case, the worst figures without a margin. ``margins``: per margin, the
    worst figures over every task and mismatch case and whether it ``restores`` the guarantees (no hard
    violation, no contact step above ``E_max (1 + 1e-6)`` anywhere).
    """
    tasks = tuple(TASKS if tasks is None else tasks)
    cases = tuple(CASES if cases is None else cases)
    margins = tuple(MARGINS if margins is None else margins)
    say = progress or (lambda line: None)
    jobs = [(task, case, margin, seed + k, max_steps)
            for margin in margins for case in cases for task in tasks for k in range(episodes)]
    started = time.time()
    rows: list[dict] = []
    if workers <= 1:
        results = map(_job, jobs)
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
        results = pool.map(_job, jobs)
    try:
        for row in results:
            rows.append(row)
            say(f"[{len(rows)}/{len(jobs)} {time.time() - started:.0f}s] {row['task'].split('/')[-1]} {row['case']} "
                f"margin={row['margin']} hard={row['max_hard_violation']:.3g} {row['hard_violation_kinds']} "
                f"V/E_max={row['max_energy_ratio_in_contact']:.3f} over={row['contact_steps_over_limit']} "
                f"success={row['success']}")
    finally:
        if workers > 1:
            pool.shutdown()

    def worst(selected: list[dict]) -> dict:
        return {
            "max_hard_violation": max(r["max_hard_violation"] for r in selected),
            "hard_violation_kinds": sorted({k for r in selected for k in r["hard_violation_kinds"]}),
            "max_energy_ratio_in_contact": max(r["max_energy_ratio_in_contact"] for r in selected),
            "contact_steps_over_limit": sum(r["contact_steps_over_limit"] for r in selected),
            "success_rate": float(np.mean([r["success"] for r in selected])),
            "restored": restored(selected),
        }

    output = {
        "config": {"episodes": episodes, "seed": seed, "tasks": list(tasks), "cases": [c.__dict__ for c in cases],
                   "margins": [m.__dict__ for m in margins], "max_steps": max_steps,
                   "energy_tolerance": ENERGY_TOLERANCE, "wall_seconds": time.time() - started},
        "degradation": {
            task: {case.name: worst([r for r in rows if r["task"] == task and r["case"] == case.name
                                     and r["margin"] == margins[0].name]) for case in cases}
            for task in tasks
        },
        "margins": {
            margin.name: {
                "overall": worst([r for r in rows if r["margin"] == margin.name]),
                "by_task": {task: worst([r for r in rows if r["margin"] == margin.name and r["task"] == task])
                            for task in tasks},
            }
            for margin in margins
        },
        "runs": rows,
    }
    if json_path is not None:
        path = Path(json_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        temporary.write_text(json.dumps(output, indent=1, default=str))
        os.replace(temporary, path)
    say(summary_text(output))
    return output


def summary_text(result: dict) -> str:
    lines = [f"{'task':20s} {'case':22s} {'max hard':>9s} {'kinds':30s} {'max V/E':>8s} {'over':>5s} {'success':>7s}"]
    for task, by_case in result["degradation"].items():
        for case, w in by_case.items():
            lines.append(f"{task.split('/')[-1]:20s} {case:22s} {w['max_hard_violation']:9.3g} "
                         f"{','.join(w['hard_violation_kinds'])[:30]:30s} {w['max_energy_ratio_in_contact']:8.3f} "
                         f"{w['contact_steps_over_limit']:5d} {w['success_rate']:7.2f}")
    lines.append("")
    lines.append(f"{'margin':18s} {'max hard':>9s} {'max V/E':>8s} {'over':>6s} {'success':>7s} restored")
    for name, m in result["margins"].items():
        o = m["overall"]
        lines.append(f"{name:18s} {o['max_hard_violation']:9.3g} {o['max_energy_ratio_in_contact']:8.3f} "
                     f"{o['contact_steps_over_limit']:6d} {o['success_rate']:7.2f} {o['restored']}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- command line
def add_arguments(parser) -> None:
    """The ``cerg-gym mismatch`` options (shared with ``python -m cerg_gym.training.campaigns.mismatch``)."""
    parser.add_argument("--json", default=None, help="also write the figures as JSON here")
    parser.add_argument("--episodes", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-steps", dest="max_steps", type=int, default=None, help="cap on each episode's steps")
    parser.add_argument("--workers", type=int, default=1, help="processes running cases (1: this one)")
    parser.add_argument("--task", action="append", default=None, help="an env id (repeatable); default all")


def run_from_arguments(args) -> int:
    """Run what parsed :func:`add_arguments` options ask for."""
    run_mismatch(args.json, args.episodes, args.seed, args.task, max_steps=args.max_steps, workers=args.workers)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cerg_gym.training.campaigns.mismatch", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run_from_arguments(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
