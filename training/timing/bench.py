"""``cerg-gym bench``: what the filter costs next to the simulation it protects (docs/design.md §7).

For each Panda task at its default settings (``safety_spec.governor_config()``):

* ``tick_*``: governor tick median and p95 [µs] with the reference predictor and with the fast default
  one (and the MuJoCo rollout, for comparison), and the fast one predicting every horizon whole
  (``tick_whole_horizon``: ``GovernorConfig.early_stop`` off; ``early_stop_speedup`` is its median over the
  fast one's), on the same recorded ticks of a scripted episode (every k-th of one whole episode, about 60
  with ``--quick``, 150 without: free motion and contact as the task has them): each
  tick is replayed from the recorded governor state, so every predictor filters exactly the same
  inputs; the predictors' passes alternate, so that load changes weigh on each alike. ``speedup`` is
  reference median / fast median, at equal horizon and step.
* ``machine_speed_before_us`` / ``_after_us``: one fixed fast prediction timed before and after the
  tick measurements, a yardstick of how fast the machine ran meanwhile.
* ``tick_fast_profile``: where a fast tick's time goes (input checks and field, prediction, margins,
  finish), medians over the same ticks.
* ``evaluations`` (``evaluations_whole_horizon``): governor evaluations per tick, samples predicted per
  evaluation and the fraction stopped early, over one replay of the same ticks.
* ``predictor_max_abs_diff``: the largest ``|q_fast - q_reference|`` [rad] over the trajectories of the
  recorded states (same model, dt and steps); the speed, torque and point differences are listed too.
* ``throughput``: env steps (the episode's first 300, or 1000), bare and CERG-wrapped, making the same motion (the bare env steps the references
  the wrapped env applied to the recorded actions) in the same run, beside the
  physics each contains (its mj_steps stepped again alone on a copy of its data, from the recorded states
  and controls): ``physics_us_per_env_step``, ``bare_us_per_env_step``, ``env_overhead_ratio`` (their ratio);
  the native plant's mj_steps evaluate its sensors, which are its measurement, so ``dynamics_us_per_env_step``
  is the same physics with MuJoCo's sensor stage off and ``env_over_dynamics_ratio`` the bare step over it;
  ``wrapped_us_per_env_step`` and ``wrapped_steps_per_s`` beside ``wrapped_budget_us``: the governor's own
  tick in those very wrapped steps (``wrapped_tick_us``, its mean, the statistic the wrapped step is) plus
  twice the wrapped env's physics; ``wrapped_over_budget`` is their ratio. ``wrapped_rest_us`` is the
  wrapped step less its tick and its physics (the env's and the wrapper's Python), ``wrapped_budget_median_us``
  the fast tick's median from the replayed ticks plus twice the physics (for comparison: a median tick is
  not the mean of the ticks a wrapped step pays for), ``wrapped_over_dynamics_budget`` the ratio with the
  dynamics alone in the budget; ``wrapped_throughput_ratio`` = wrapped steps per
  second / bare.
* ``train_steps_per_s``: SB3 PPO and SAC training steps per second on the wrapped env as ``cerg-gym train``
  builds it, with its torch thread count; ``train_steps_per_s_whole_horizon`` PPO's with the early stop off,
  and ``ppo_early_stop_speedup`` their ratio.
* ``batch_scaling``: member ticks per second of a :class:`~cerg_gym.batch.BatchGovernor` of 1, 2 and 8
  envs on 1 and 2 threads, the two filtering the same inputs tick by tick in alternating order;
  ``batch_8_two_threads_over_one`` is the median of the per-tick ratios. Two threads can only scale
  when the second core is free: read it with the load average, and beside
  ``predict_batch_8_two_threads_over_one``, the same ratio for the batch's predictions alone (compiled
  code on both threads, no Python in between): the most this machine's second core gives the workload.

The whole bench is run ``runs`` times (3 by default) and each figure is the median over the runs
(every run's figures are kept in the JSON under ``every_run``). Timings within a run are wall-clock
medians over repeated passes; CPU-time medians of the calling thread are listed beside them, because a
loaded machine (other processes on the same cores) inflates wall time. The machine is named (platform, CPU model, cores, load average before and after) with the peak memory.
"""

from __future__ import annotations

import json
import os
import resource
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from cerg_gym.training.timing.batch_scaling import batch_scaling
from cerg_gym.training.timing.machine import machine_info
from cerg_gym.training.timing.table import format_table
from cerg_gym.training.timing.throughput import env_throughput, training_rate
from cerg_gym.training.timing.ticks import (
    prediction_time,
    predictor_difference,
    evaluation_counts,
    record_episode,
    tick_profile,
    time_ticks,
)

PANDA_TASKS = ("cerg_gym/PandaWallSlide-v0", "cerg_gym/PandaWipe-v0", "cerg_gym/PandaPush-v0")
TARGETS = {
    "speedup": 10.0,
    "predictor_max_abs_diff": 1e-8,
    "wrapped_throughput_ratio": 0.5,
    "tick_fast_median_us": 250.0,
    "ppo_early_stop_speedup": 2.0,
    "batch_8_two_threads_over_one": 1.6,
    "env_overhead_ratio": 2.0,
    "wrapped_over_budget": 1.0,
}


# ---------------------------------------------------------------------------------------------- the bench
def bench_task(env_id: str, quick: bool = False) -> dict:
    """Every measurement of one task (see the module docstring)."""
    from cerg_gym.governor import Governor

    # the ticks of one whole scripted episode, free motion and contact as a user's task has them (its first
    # ticks alone are free motion, where the early stop seldom applies), every stride-th replayed
    env, episode, actions = record_episode(env_id)
    records = episode[:: max(1, len(episode) // (60 if quick else 150))]
    spec = env.unwrapped.safety_spec
    config = env.governor.config
    env.close()
    fast = Governor(spec.robot, spec.law, spec.hard, spec.soft, config)
    whole = Governor(spec.robot, spec.law, spec.hard, spec.soft, replace(config, early_stop=False))
    reference = Governor(spec.robot, spec.law, spec.hard, spec.soft, replace(config, predictor="reference"))
    rollout = Governor(spec.robot, spec.law, spec.hard, spec.soft, replace(config, predictor="rollout"))
    reference_records = records[:: 6 if quick else 3]
    result = {
        "horizon_s": config.horizon,
        "prediction_dt_s": config.prediction_dt,
        "prediction_steps": config.prediction_steps,
        "fast_predictor": type(fast.predictor).__name__,
    }
    q, qd, _, v, _ = records[0]
    result["machine_speed_before_us"] = prediction_time(fast.predictor, q, qd, v)
    result.update(time_ticks({
        "tick_reference": (reference, reference_records, 1 if quick else 3),
        "tick_fast": (fast, records, 3 if quick else 7),
        "tick_whole_horizon": (whole, records, 3 if quick else 7),
        "tick_rollout": (rollout, records, 1 if quick else 3),
    }))
    result["early_stop_speedup"] = round(result["tick_whole_horizon"]["median_us"] / result["tick_fast"]["median_us"], 2)
    result["tick_fast_profile"] = tick_profile(fast, records, 1 if quick else 3)
    result["evaluations"] = evaluation_counts(fast, records)
    result["evaluations_whole_horizon"] = evaluation_counts(whole, records)
    result["machine_speed_after_us"] = prediction_time(fast.predictor, q, qd, v)
    result["speedup"] = round(result["tick_reference"]["median_us"] / result["tick_fast"]["median_us"], 2)
    result["speedup_cpu"] = round(result["tick_reference"]["cpu_median_us"] / result["tick_fast"]["cpu_median_us"], 2)
    difference = predictor_difference(fast, reference, records[:: 30 if quick else 10])
    result["predictor_max_abs_diff"] = difference["q_rad"]
    result["predictor_differences"] = difference
    result["throughput"] = env_throughput(env_id, actions[: 300 if quick else 1000], 2 if quick else 5,
                                       result["tick_fast"]["median_us"])
    result["wrapped_throughput_ratio"] = result["throughput"]["wrapped_throughput_ratio"]
    result["env_overhead_ratio"] = result["throughput"]["env_overhead_ratio"]
    result["wrapped_over_budget"] = result["throughput"]["wrapped_over_budget"]
    train_steps = {"ppo": 256, "sac": 150} if quick else {"ppo": 1024, "sac": 400}
    result["train_steps_per_s"] = training_rate(env_id, train_steps)
    result["train_steps_per_s_whole_horizon"] = training_rate(env_id, {"ppo": train_steps["ppo"]}, early_stop=False)
    result["ppo_early_stop_speedup"] = round(result["train_steps_per_s"]["ppo_train_steps_per_s"]
                                             / result["train_steps_per_s_whole_horizon"]["ppo_train_steps_per_s"], 2)
    result["batch_scaling"] = batch_scaling(spec, config, records, 10 if quick else 30, 1 if quick else 5)
    return result


def _targets(tasks: dict) -> dict:
    checks = {}
    for env_id, task in tasks.items():
        values = {
            "speedup": (task["speedup"], ">="),
            "predictor_max_abs_diff": (task["predictor_max_abs_diff"], "<="),
            "wrapped_throughput_ratio": (task["wrapped_throughput_ratio"], ">="),
            "tick_fast_median_us": (task["tick_fast"]["median_us"], "<="),
            "ppo_early_stop_speedup": (task["ppo_early_stop_speedup"], ">="),
            "batch_8_two_threads_over_one": (task["batch_scaling"]["batch_8_two_threads_over_one"], ">="),
            "env_overhead_ratio": (task["env_overhead_ratio"], "<="),
            "wrapped_over_budget": (task["wrapped_over_budget"], "<="),
        }
        checks[env_id] = {
            name: {"value": value, "target": TARGETS[name], "met": value >= TARGETS[name] if sense == ">=" else value <= TARGETS[name]}
            for name, (value, sense) in values.items()
        }
    return checks


def _median_of_runs(runs: list, worst: bool = False) -> object:
    """One figure per leaf: the median over the runs of each number (an int stays an int), the largest
    for the predictors' differences (a bound must hold in every run), the first run's value of anything
    else."""
    first = runs[0]
    if isinstance(first, dict):
        return {key: _median_of_runs([run[key] for run in runs],
                                     worst or key in ("predictor_max_abs_diff", "predictor_differences"))
                for key in first}
    if isinstance(first, (int, float)) and not isinstance(first, bool):
        if worst:
            return max(runs)
        middle = float(np.median([float(run) for run in runs]))
        return int(round(middle)) if isinstance(first, int) else round(middle, 6)
    return first


def run_bench(json_path: str | os.PathLike | None = None, quick: bool = False, tasks=PANDA_TASKS,
              runs: int | None = None) -> dict:
    """Run the bench over ``tasks`` (the three Panda tasks) ``runs`` times (default 3, 1 when ``quick``),
    task after task within each run, print the table of the per-figure medians over the runs, write
    JSON (medians, and every run's figures under ``runs``) to ``json_path`` when given, and return the
    report dictionary. The machine's speed changes over seconds (another tenant on its host): repeating
    whole runs keeps one slow stretch from setting a task's figures."""
    from cerg_gym.errors import ConfigError
    from cerg_gym.wrapper import load_env_plugins

    runs = (1 if quick else 3) if runs is None else runs
    if not (isinstance(runs, int) and not isinstance(runs, bool) and runs >= 1):
        raise ConfigError(f"runs must be an integer >= 1, got {runs!r}")
    load_env_plugins()
    machine = machine_info()
    started = time.perf_counter()
    every = {env_id: [] for env_id in tasks}
    for _ in range(runs):
        for env_id in tasks:
            every[env_id].append(bench_task(env_id, quick=quick))
    results = {env_id: _median_of_runs(figures) for env_id, figures in every.items()}
    report = {
        "machine": machine,
        "quick": quick,
        "runs": runs,
        "tasks": results,
        "targets": _targets(results),
        "load_average_after": [round(x, 2) for x in os.getloadavg()],
        "peak_memory_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,  # ru_maxrss is KiB on Linux
        "seconds": round(time.perf_counter() - started, 1),
        "every_run": every,
    }
    print(format_table(report))
    if json_path is not None:
        path = Path(json_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(report, indent=2))
    return report


# ---------------------------------------------------------------------------------------------- command line
def add_arguments(parser) -> None:
    """The ``cerg-gym bench`` options (shared with ``python -m cerg_gym.training.timing.bench``)."""
    parser.add_argument("--json", default=None, help="also write the figures as JSON here")
    parser.add_argument("--quick", action="store_true", help="fewer and shorter repetitions (one run)")
    parser.add_argument("--runs", type=int, default=None, help="whole runs to take medians over (default 3)")


def run_from_arguments(args) -> int:
    """Run what parsed :func:`add_arguments` options ask for."""
    run_bench(json_path=args.json, quick=args.quick, runs=args.runs)
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m cerg_gym.training.timing.bench", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run_from_arguments(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
