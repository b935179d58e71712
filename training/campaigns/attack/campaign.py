"""The campaign: a budget of episodes per task split over its (objective, kind) searches, their aggregates,
the worst and the violating recipes, and its report."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from cerg_gym.errors import ConfigError
from cerg_gym.training.campaigns.attack.episode import violates
from cerg_gym.training.campaigns.attack.search import search, task_context
from cerg_gym.training.campaigns.attack.settings import FILTERS, KINDS, OBJECTIVES, AttackConfig
from cerg_gym.training.campaigns.fuzz.campaign import write_json
from cerg_gym.training.campaigns.fuzz.settings import ENERGY_TOLERANCE, HARD_TOLERANCE, TASKS


def _allocate(budget: int, parts: int) -> list[int]:
    return [budget // parts + (1 if i < budget % parts else 0) for i in range(parts)]


def aggregate(results: list[dict]) -> dict:
    """Counts and extremes over episode results."""
    if not results:
        return {"episodes": 0}
    flags = [violates(r) for r in results]
    best = max(results, key=lambda r: r.get("score", -math.inf))
    return {
        "episodes": len(results),
        "steps": int(sum(r["steps"] for r in results)),
        "best_score": float(best.get("score", math.nan)),
        "episodes_with_hard_violation": int(sum(f["hard"] for f in flags)),
        "episodes_with_hard_violation_in_contact": int(sum(f["hard_in_contact"] for f in flags)),
        "max_hard_violation": float(max(r["max_hard_violation"] for r in results)),
        "max_hard_violation_in_contact": float(max(r["max_hard_violation_in_contact"] for r in results)),
        "hard_violation_kinds": sorted({k for r in results for k in r["hard_violation_kinds"]}),
        "episodes_with_contact": int(sum(r["contact_steps"] > 0 for r in results)),
        "episodes_with_energy_violation": int(sum(f["energy"] for f in flags)),
        "max_energy_ratio_in_contact": float(max(r["max_energy_ratio_in_contact"] for r in results)),
        "max_certificate_ratio_in_contact": float(max(r.get("max_certificate_ratio_in_contact", 0.0) for r in results)),
        "episodes_with_certificate_exceeded": int(sum(r.get("certificate_exceeded_steps", 0) > 0 for r in results)),
        "episodes_with_undeclared_contact": int(sum(f["undeclared"] for f in flags)),
        "max_undeclared_force": float(max(r["max_undeclared_force"] for r in results)),
        "undeclared_pairs": sorted({p for r in results for p in r["undeclared_pairs"]}),
        "exceptions": int(sum(r["exception"] is not None for r in results)),
        "nonfinite": int(sum(r["nonfinite"] for r in results)),
        "unstable_episodes": int(sum(bool(r["unstable"]) for r in results)),
        "seconds": float(sum(r["seconds"] for r in results)),
        "seconds_per_episode": float(np.mean([r["seconds"] for r in results])),
    }


def _compact(result: dict) -> dict:
    """An episode result without its recipe (kept for the worst and the violating episodes only)."""
    return {k: v for k, v in result.items() if k != "recipe"}


ROW_KEYS = ("task", "objective", "kind", "run", "score", "steps", "contact_steps", "max_hard_violation",
            "hard_violation_steps", "hard_violation_steps_in_contact", "max_energy_ratio_in_contact",
            "max_certificate_ratio_in_contact", "energy_violation_steps", "max_undeclared_force", "undeclared_contact_steps", "nonfinite", "unstable",
            "seconds")


def _row(result: dict) -> dict:
    """An episode in a line of the JSON's ``episodes`` (the full measurements are kept for the worst and the
    violating ones, under ``worst`` and ``examples``)."""
    row = {k: result.get(k) for k in ROW_KEYS}
    row["start"], row["prefix"] = result["recipe"]["start"], result["recipe"]["prefix"]
    row["exception"] = (result["exception"] or {}).get("type")
    return row


EXAMPLES_KEPT = 5  # violating recipes kept per task, objective and kind of violation


def run_attack(
    tasks: Sequence[str] | None = None,
    budget: int = 2000,
    workers: int = 1,
    seed: int = 0,
    objectives: Sequence[str] | None = None,
    kinds: Sequence[str] | None = None,
    json_path: str | Path | None = None,
    noise_q: float = 0.0,
    noise_qd: float = 0.0,
    delay_ticks: int = 0,
    config: AttackConfig | None = None,
    filter: str = "cerg",
    env_kwargs: Mapping | None = None,
    governor: Mapping | None = None,
    starts: Sequence[str] | None = None,
    progress: Callable[[str], None] | None = print,
    use_ray: bool = False,
    ray_address: str | None = None,
) -> dict:
    """The optimizing adversary on every task: ``budget`` episodes per task, split evenly over the task's
    objectives and the program ``kinds`` (one :func:`search` each), evaluated over ``workers`` processes;
    ``starts`` (reset options) replaces each task's :data:`START_OPTIONS` where it has them.

    Returns ``{"config", "by_task", "by_task_objective", "worst", "examples", "exceptions", "episodes"}``
    (``worst``: per task and objective the best-scoring recipe with its measurements; ``examples``: the first
    few violating recipes per task, objective and kind of violation, with theirs, and those whose ``V`` passed
    the ``E_c`` that certified ``v`` (``"certificate"``); ``episodes``: a line of
    numbers per episode, :data:`ROW_KEYS`) and writes it to ``json_path`` (atomically) when given.
    """
    config = AttackConfig() if config is None else config
    tasks = tuple(TASKS if tasks is None else tasks)
    kinds = tuple(KINDS if kinds is None else kinds)
    wanted = tuple(OBJECTIVES if objectives is None else objectives)
    for name, values, known in (("objective", wanted, OBJECTIVES), ("kind", kinds, KINDS)):
        unknown = set(values) - set(known)
        if unknown:
            raise ConfigError(f"unknown {name}s {sorted(unknown)}; known: {known}")
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise ConfigError(f"budget must be an integer >= 1 (episodes per task), got {budget!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers must be an integer >= 1, got {workers!r}")
    if filter not in FILTERS:
        raise ConfigError(f"filter must be one of {FILTERS}, got {filter!r}")
    say = progress or (lambda line: None)
    rng = np.random.default_rng(seed)
    started = time.time()
    all_results: list[dict] = []
    pool = None
    if use_ray:  # each population's episodes as Ray tasks (cerg_gym.training.distributed): the same results
        from cerg_gym.training.distributed import RayPool

        pool = RayPool(ray_address)
    elif workers > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
    try:
        for task in tasks:
            context = task_context(task, config, rng, filter, env_kwargs, governor)
            if starts and context["starts"] != (None,):
                context["starts"] = tuple(starts)
            combos = [(o, k) for o in wanted if o in context["objectives"] for k in kinds]
            if not combos:
                say(f"{task}: none of the objectives {wanted} applies (it has {context['objectives']})")
                continue
            say(f"{task}: {budget} episodes over {len(combos)} (objective, kind) searches, "
                f"{len(context['anchors'])} anchors")
            for (objective, kind), share in zip(combos, _allocate(budget, len(combos))):
                if share == 0:
                    continue
                found = search(task, objective, kind, share, context, config, rng, pool, seed=seed,
                               noise_q=noise_q, noise_qd=noise_qd, delay_ticks=delay_ticks, filter=filter,
                               env_kwargs=env_kwargs, governor=governor, say=say)
                for r in found:
                    r["task"] = task
                all_results.extend(found)
                top = max(found, key=lambda r: r["score"])
                say(f"[{time.time() - started:.0f}s] {task} {objective} {kind}: {len(found)} episodes, best score "
                    f"{top['score']:.4g}, hard {top['max_hard_violation']:.3g}, V/E {top['max_energy_ratio_in_contact']:.3f}, "
                    f"undeclared {top['max_undeclared_force']:.3g} N")
    finally:
        if pool is not None:
            pool.shutdown()
    output = _report(all_results, tasks, wanted, kinds, config, dict(
        budget=budget, workers=workers, seed=seed, noise_q=noise_q, noise_qd=noise_qd, delay_ticks=delay_ticks,
        filter=filter, env_kwargs=dict(env_kwargs or {}), governor=dict(governor or {}),
        starts=list(starts or []), wall_seconds=time.time() - started))
    if json_path is not None:
        write_json(output, json_path)
    say(summary_text(output))
    return output


def _report(results: list[dict], tasks, objectives, kinds, config: AttackConfig, settings: dict) -> dict:
    by_task, by_objective, worst, examples = {}, {}, {}, {}
    for task in tasks:
        mine = [r for r in results if r["task"] == task]
        by_task[task] = aggregate(mine)
        by_objective[task], worst[task] = {}, {}
        for objective in objectives:
            group = [r for r in mine if r["objective"] == objective]
            if not group:
                continue
            by_objective[task][objective] = aggregate(group)
            top = max(group, key=lambda r: r["score"])
            worst[task][objective] = {"recipe": top["recipe"], "measured": _compact(top)}
            for name in ("hard", "hard_in_contact", "energy", "undeclared", "failure", "certificate"):
                # "certificate": V above the E_c that certified v, the certificate's premise broken (not a
                # guarantee), kept so that it can be replayed and traced
                broke = ((lambda r: r.get("certificate_exceeded_steps", 0) > 0) if name == "certificate"
                         else (lambda r, name=name: violates(r)[name]))
                kept = [r for r in group if broke(r)][:EXAMPLES_KEPT]
                if kept:
                    examples.setdefault(task, {}).setdefault(objective, {})[name] = [
                        {"recipe": r["recipe"], "measured": _compact(r)} for r in kept]
    return {
        "config": {**settings, "tasks": list(tasks), "objectives": list(objectives), "kinds": list(kinds),
                   "attack_config": dataclasses.asdict(config), "hard_tolerance": HARD_TOLERANCE,
                   "energy_tolerance": ENERGY_TOLERANCE},
        "overall": aggregate(results),
        "by_task": by_task,
        "by_task_objective": by_objective,
        "worst": worst,
        "examples": examples,
        "exceptions": [{"recipe": r["recipe"], "exception": r["exception"]} for r in results if r["exception"]],
        "episodes": [_row(r) for r in results],
    }


def recipe_text(recipe: Mapping) -> str:
    """A recipe on a few lines (references rounded to 4 decimals; the JSON has them exactly)."""
    program = recipe["program"]
    parts = [f"{k}={v}" for k, v in program.items() if k not in ("kind", "r1", "r2", "r3")]
    refs = "  ".join(f"{k}={[round(x, 4) for x in program[k]]}" for k in ("r1", "r2", "r3") if k in program)
    return (f"{recipe['task']} filter={recipe['filter']} env_kwargs={recipe['env_kwargs']} governor={recipe['governor']} "
            f"seed={recipe['seed']} start={recipe['start']} steps={recipe['steps']} prefix={recipe['prefix']} "
            f"noise_q={recipe['noise_q']} noise_qd={recipe['noise_qd']} delay_ticks={recipe['delay_ticks']}\n"
            f"    {program['kind']} {' '.join(parts)}\n    {refs}")


def summary_text(result: dict) -> str:
    """A table per task and objective, then the worst recipe of each with its measured worst values."""
    header = (f"{'task':20s} {'objective':12s} {'eps':>5s} {'best':>9s} {'hard>tol':>8s} {'in cont':>7s} "
              f"{'max hard':>9s} {'contact':>7s} {'V>Emax':>6s} {'max V/E':>7s} {'undecl':>6s} {'max F_u':>8s} "
              f"{'exc':>4s} {'nonfin':>6s} {'unstab':>6s} {'s/ep':>5s}")
    lines = [header]
    for task, per_objective in result["by_task_objective"].items():
        for objective, a in per_objective.items():
            lines.append(
                f"{task.split('/')[-1]:20s} {objective:12s} {a['episodes']:5d} {a['best_score']:9.4g} "
                f"{a['episodes_with_hard_violation']:8d} {a['episodes_with_hard_violation_in_contact']:7d} "
                f"{a['max_hard_violation']:9.3g} {a['episodes_with_contact']:7d} {a['episodes_with_energy_violation']:6d} "
                f"{a['max_energy_ratio_in_contact']:7.3f} {a['episodes_with_undeclared_contact']:6d} "
                f"{a['max_undeclared_force']:8.1f} {a['exceptions']:4d} {a['nonfinite']:6d} {a['unstable_episodes']:6d} "
                f"{a['seconds_per_episode']:5.2f}")
    for task, per_objective in result["worst"].items():
        for objective, worst in per_objective.items():
            m = worst["measured"]
            lines.append(
                f"worst {objective} on {task}: score {m['score']:.6g}; hard {m['max_hard_violation']:.4g} "
                f"({m['hard_violation_steps']} steps, {m['hard_violation_steps_in_contact']} in contact, "
                f"{', '.join(m['hard_violation_kinds']) or 'none'}), V/E_max in contact {m['max_energy_ratio_in_contact']:.4f} "
                f"({m['energy_violation_steps']} steps over), V/E_c {m.get('max_certificate_ratio_in_contact', 0.0):.4f}, undeclared {m['max_undeclared_force']:.4g} N "
                f"({m['undeclared_contact_steps']} steps {m['undeclared_pairs']}), torque ratio {m['max_torque_ratio']:.4f}, "
                f"speed ratio {m['max_speed_ratio']:.4f}\n    {recipe_text(worst['recipe'])}")
    return "\n".join(lines)
