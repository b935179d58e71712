"""One attack episode: run a recipe on the real task and measure what the adversary scores."""

from __future__ import annotations

import dataclasses
import json
import math
import time
import traceback
from collections.abc import Mapping

import numpy as np

from cerg_gym.errors import ConfigError
from cerg_gym.training.campaigns.attack.measure import EpisodeMeter, blank_measurements
from cerg_gym.training.campaigns.attack.recipe import Recipe
from cerg_gym.training.campaigns.fuzz.episode import count_nonfinite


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


def _set_sensor(env, recipe: Recipe) -> None:
    """The governor's view of the plant for this episode only: the recipe's noise [rad], [rad/s] and delay
    [ticks], or the truth when it has none. ConfigError for noise or delay without a governor (the bare env)."""
    from cerg_gym.sensing import NoisyDelayedSensor

    sensing = recipe.noise_q > 0 or recipe.noise_qd > 0 or recipe.delay_ticks > 0
    if hasattr(env, "sensor"):
        env.sensor = NoisyDelayedSensor(recipe.noise_q, recipe.noise_qd, recipe.delay_ticks,
                                        seed=int(recipe.seed)) if sensing else None
    elif sensing:
        raise ConfigError("sensor noise and delay need a filter (the governor's measurement)")


def run_episode(recipe: Recipe, env=None) -> dict:
    """Run ``recipe`` and return its measurements (the keys of :func:`blank_measurements`; ``scores`` per
    objective, see the package docstring). Never raises for the episode's own failures: an exception is
    recorded with its step. ``env`` defaults to this process's cached env of the recipe's configuration."""
    result = blank_measurements(recipe)
    started = time.perf_counter()
    step = -1
    env = _cached_env(recipe) if env is None else env
    try:
        meter = EpisodeMeter(env, result)
        _set_sensor(env, recipe)
        options = None if recipe.start is None else {"start": recipe.start}
        observation, info = env.reset(seed=int(recipe.seed), options=options)
        touching = bool(info["safety"]["in_contact"])
        scripted = _scripted(env) if recipe.prefix else None
        run = recipe.program.start()
        for step in range(recipe.steps):
            if step < recipe.prefix:
                action = scripted(observation)
            else:
                action = run(step - recipe.prefix, touching)
            observation, reward, terminated, truncated, info = env.step(np.asarray(action, dtype=float))
            result["steps"] += 1
            count_nonfinite(result, observation, reward, info)
            touching = meter.measure(step, action, info)
            if info.get("unstable", False):
                result["unstable"] = True
            if terminated or truncated:
                break
        result["scores"] = meter.scores()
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
