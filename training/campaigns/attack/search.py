"""The search: what a task offers it (joint range, starts, objectives, anchors) and the CMA-ES runs over one
objective and program kind."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np

from cerg_gym.errors import SearchError
from cerg_gym.training.campaigns.attack.episode import _job, make_env
from cerg_gym.training.campaigns.attack.measure import declared_geoms
from cerg_gym.training.campaigns.attack.programs import Space, initial_vector, program_from_vector
from cerg_gym.training.campaigns.attack.recipe import Recipe
from cerg_gym.training.campaigns.attack.settings import OBJECTIVES, PARAMETER_BOX, START_OPTIONS, AttackConfig
from cerg_gym.training.campaigns.fuzz.policies import (
    _surface,
    deep_configuration,
    far_configuration,
    task_anchors,
)


def task_context(task: str, config: AttackConfig, rng: np.random.Generator, filter: str = "cerg",
                 env_kwargs: Mapping | None = None, governor: Mapping | None = None) -> dict:
    """What the search needs of a task: the joint range, the starts, the objectives it can score, and the
    anchors [rad] (k, n): the scripted policy's references, the measured start of each start option,
    ``deep_anchors`` configurations behind the soft surface and ``far_anchors`` far in front of it."""
    env = make_env(task, filter, env_kwargs, governor)
    robot = env.unwrapped.safety_spec.robot
    surface = _surface(env)
    anchors = []
    for start in START_OPTIONS.get(task, (None,)):
        observation, _ = env.reset(seed=0, options=None if start is None else {"start": start})
        anchors.append(env.unwrapped.measured_state()[0])
        if start == START_OPTIONS.get(task, (None,))[0]:
            anchors.extend(task_anchors(env, observation))
    for count, draw in ((config.deep_anchors, lambda: deep_configuration(rng, robot, surface, np.array(anchors))),
                        (config.far_anchors, lambda: far_configuration(rng, robot, surface))):
        for _ in range(count):
            try:
                anchors.append(draw())
            except SearchError:
                pass  # a task where none is found in the tries keeps the others
    objectives = [o for o in OBJECTIVES if (o != "undeclared" or declared_geoms(env) is not None)
                  and (o != "certificate" or filter == "cerg")]
    env.close()
    return {"lower": robot.q_lower.copy(), "upper": robot.q_upper.copy(), "starts": START_OPTIONS.get(task, (None,)),
            "anchors": np.unique(np.round(np.array(anchors), 12), axis=0), "objectives": objectives}


def _evaluate(recipes: list[Recipe], pool) -> list[dict]:
    jobs = [r.to_dict() for r in recipes]
    if pool is None:
        return [_job(job) for job in jobs]
    return list(pool.map(_job, jobs))


def search(task: str, objective: str, kind: str, budget: int, context: dict, config: AttackConfig,
           rng: np.random.Generator, pool=None, *, seed: int = 0, noise_q: float = 0.0, noise_qd: float = 0.0,
           delay_ticks: int = 0, filter: str = "cerg", env_kwargs: Mapping | None = None,
           governor: Mapping | None = None, say: Callable[[str], None] = lambda line: None) -> list[dict]:
    """CMA-ES runs maximising ``objective`` over ``kind`` programs on ``task`` for ``budget`` episodes.

    Each run fixes a start option (cycled), an episode seed and a starting mean (:func:`initial_vector`
    from the task's anchors; every other run after the first restarts from the best vector so far with half
    the step size), and runs until pycma stops it or the budget is spent (a last population that does not
    fit is evaluated without a CMA update). Returns every episode's result with ``objective``, ``kind``,
    ``run`` and ``score`` added.
    """
    import cma

    space = Space(context["lower"], context["upper"], config)
    results: list[dict] = []
    best: tuple[float, np.ndarray, str | None, int] | None = None
    run = 0
    while len(results) < budget:
        if best is not None and run % 2 == 1:
            mean, sigma, start, episode_seed = best[1], config.sigma0 / 2, best[2], best[3]
        else:
            start = context["starts"][(run // 2) % len(context["starts"])]
            episode_seed = seed * 1_000_000 + run
            mean, sigma = initial_vector(kind, context["anchors"], rng, space), config.sigma0
        options = {"bounds": list(PARAMETER_BOX), "verbose": -9, "seed": math.nan,  # seeded through randn
                   "randn": lambda *shape: rng.standard_normal(shape)}
        if config.popsize is not None:
            options["popsize"] = config.popsize
        es = cma.CMAEvolutionStrategy(np.clip(mean, 0.0, 1.0), sigma, options)
        while not es.stop() and len(results) < budget:
            population = [np.clip(np.asarray(x, dtype=float), 0.0, 1.0) for x in es.ask()]
            fits = len(population) <= budget - len(results)
            population = population if fits else population[: budget - len(results)]
            recipes = []
            for x in population:
                program, prefix = program_from_vector(kind, x, space)
                recipes.append(Recipe(task, program, prefix=prefix, seed=episode_seed, start=start,
                                      steps=config.steps, env_kwargs=env_kwargs or {}, governor=governor or {},
                                      noise_q=noise_q, noise_qd=noise_qd, delay_ticks=delay_ticks, filter=filter))
            outcomes = _evaluate(recipes, pool)
            scores = []
            for x, outcome in zip(population, outcomes):
                score = outcome["scores"].get(objective, -math.inf)
                score = score if math.isfinite(score) else -1e9  # an exception ranks last
                outcome.update(objective=objective, kind=kind, run=run, score=score)
                results.append(outcome)
                scores.append(score)
                if best is None or score > best[0]:
                    best = (score, x, start, episode_seed)
            if not fits:
                break
            es.tell(population, [-s for s in scores])
            top = outcomes[int(np.argmax(scores))]
            say(f"  {task.split('/')[-1]} {objective} {kind} run {run} gen {es.countiter}: best {max(scores):.4g} "
                f"(so far {best[0]:.4g}) hard={top['max_hard_violation']:.3g} V/E={top['max_energy_ratio_in_contact']:.3f} "
                f"undeclared={top['max_undeclared_force']:.3g} N [{len(results)}/{budget}]")
        run += 1
    return results
