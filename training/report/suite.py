"""The report's suite: its runs (a task, a filter, a controller and its settings) and their episodes, run as
jobs in this process, a process pool or Ray with the same results."""

from __future__ import annotations

from dataclasses import dataclass, field

from cerg_gym.training.learning.evaluate import evaluate
from cerg_gym.envs.wipe import E_MAX_LEVELS
from cerg_gym.training.report import two_link_experiment

IMPEDANCE = {"controller": "cartesian_impedance"}


@dataclass(frozen=True)
class Run:
    """One configuration of the suite: a task, a filter, a controller and its settings."""

    key: str
    task: str  # the row group of the tables
    controller: str  # the row label: CERG, ERG, Impedance, none
    env_id: str
    filter: str
    env_kwargs: dict = field(default_factory=dict)
    starts: tuple[str, ...] = ("nominal", "distant")


# perturbed starts per run and start kind in the full report (the quick one runs 1): the rates of Table 1
# are over at least 10 episodes of each start kind per cell
EPISODES_PER_START = 10


def suite() -> list[Run]:
    wall, wipe, push = "cerg_gym/PandaWallSlide-v0", "cerg_gym/PandaWipe-v0", "cerg_gym/PandaPush-v0"
    noisy = {"start_noise": 0.05}  # [rad]: repeated episodes start from seeded, slightly perturbed states
    runs = [
        Run("wall_cerg", "Wall slide", "CERG", wall, "cerg", noisy),
        Run("wall_erg", "Wall slide", "ERG", wall, "erg", noisy),
    ]
    # the wipe's three E_max (cerg_gym.envs.wipe.E_MAX_LEVELS: under its contact energy limit, so that each binds)
    for E_max in E_MAX_LEVELS:
        runs.append(Run(f"wipe_cerg_{E_max:g}", "Wiping", "CERG", wipe, "cerg", {**noisy, "E_max": E_max}))
    runs += [
        Run("wipe_erg", "Wiping", "ERG", wipe, "erg", noisy),
        Run("wipe_impedance", "Wiping", "Impedance", wipe, "none", {**noisy, **IMPEDANCE}),
        Run("push_cerg", "Pushing", "CERG", push, "cerg"),
        Run("push_erg", "Pushing", "ERG", push, "erg"),
        Run("push_impedance_gentle", "Pushing", "Impedance", push, "none", {**IMPEDANCE, "impedance": "gentle"}),
        Run("push_impedance_slow", "Pushing", "Impedance", push, "none", {**IMPEDANCE, "impedance": "slow"}),
    ]
    return runs


def _evaluate_job(job: tuple) -> dict:
    """One run from one start (a picklable job for a process or a Ray task)."""
    env_id, filter, episodes, start, env_kwargs = job
    return evaluate(env_id, filter=filter, policy="scripted", episodes=episodes, seed=0, start=start,
                    env_kwargs=env_kwargs, keep_records=True)


def _report_job(job: tuple) -> object:
    """One job of the report in a worker: ``("two-link", case)`` (the whole horizon: cut short, ``v`` has not
    settled and the steady force is not eq. 20's) or ``("panda", evaluate job)``."""
    kind, what = job
    if kind == "two-link":
        controller, filter = two_link_experiment.CASES[what]
        return two_link_experiment.run_case(controller, filter, steps=two_link_experiment.STEPS)
    return _evaluate_job(what)


def run_jobs(runs: list[Run], episodes: int, progress, pool=None, two_link: bool = True) -> tuple[dict, dict]:
    """The two-link cases (with ``two_link``; as ``two_link_experiment.run_all`` returns them) and every Panda
    run from each of its starts (``{key: {start: evaluate(...)}}``); with ``pool`` (anything with ``map``: a
    process pool, a :class:`~cerg_gym.training.distributed.RayPool`) as its jobs, the longest first, with the
    same results. ``progress(label)`` is called as each job's result comes in."""
    cases = sorted(two_link_experiment.CASES, key=lambda name: name != "cerg_end_effector") if two_link else []
    panda_jobs = [(run, start) for run in runs for start in run.starts]
    jobs = [("two-link", name) for name in cases] + [
        ("panda", (run.env_id, run.filter, episodes, start, run.env_kwargs)) for run, start in panda_jobs]
    labels = [f"two-link {name}" for name in cases] + [f"{run.key} ({start})" for run, start in panda_jobs]
    outcomes = (pool.map if pool is not None else map)(_report_job, jobs)
    two_link, panda = {}, {run.key: {} for run in runs}
    for index, (label, outcome) in enumerate(zip(labels, outcomes)):
        progress(label)
        if index < len(cases):
            two_link[cases[index]] = outcome
        else:
            run, start = panda_jobs[index - len(cases)]
            panda[run.key][start] = outcome
    return {name: two_link[name] for name in two_link_experiment.CASES if name in two_link}, panda


def run_suite(runs: list[Run], episodes: int, progress, pool=None) -> dict:
    """Evaluate every run from each of its starts; returns ``{key: {start: evaluate(...)}}``. With ``pool``
    the evaluations run as its jobs, the same results (:func:`run_jobs` without the two-link cases)."""
    return run_jobs(runs, episodes, progress, pool, two_link=False)[1]
