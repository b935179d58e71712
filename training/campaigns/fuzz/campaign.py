"""The fuzz campaign: plan episodes over tasks and policies, run them (in worker processes), aggregate, report."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cerg_gym.errors import ConfigError
from cerg_gym.training.campaigns.fuzz.episode import _job
from cerg_gym.training.campaigns.fuzz.settings import (
    DEEP_RANGE,
    DEFAULT_STEPS,
    ENERGY_TOLERANCE,
    EXAMPLES_KEPT,
    FAR_DEPTH,
    HARD_TOLERANCE,
    POLICIES,
    TASK_KWARGS,
    TASKS,
)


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
    ray_address: str | None = None,
    use_ray: bool = False,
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
        use_ray, ray_address: run the episodes as Ray tasks instead (:class:`cerg_gym.training.distributed.RayPool`:
            a local Ray, or the cluster at ``ray_address``); the results are the same.
    """
    tasks = tuple(TASKS if tasks is None else tasks)
    policies = tuple(POLICIES if policies is None else policies)
    if not (isinstance(episodes, int) and episodes >= 1):
        raise ConfigError(f"episodes must be an integer >= 1, got {episodes!r}")
    unknown = set(policies) - set(POLICIES)
    if unknown:
        raise ConfigError(f"unknown policies {sorted(unknown)}; known: {POLICIES}")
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

    if use_ray:
        from cerg_gym.training.distributed import RayPool

        with RayPool(ray_address) as pool:
            for result in pool.map(_job, jobs):
                report(result)
    elif workers <= 1:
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
            "far_depth_m": FAR_DEPTH, "workers": workers, "ray": bool(use_ray), "wall_seconds": time.time() - started,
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
