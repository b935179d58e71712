"""Governor ticks, timed: a scripted episode recorded, its ticks replayed through each predictor from the
recorded governor state, a yardstick of the machine's speed, a fast tick's profile and the predictors'
agreement (the ``tick_*``, ``machine_speed_*``, ``tick_fast_profile`` and ``predictor_*`` figures of
:mod:`cerg_gym.training.timing.bench`)."""

from __future__ import annotations

import time

import numpy as np


# ---------------------------------------------------------------------------------------------- recording
def record_episode(env_id: str, steps: int | None = None, seed: int = 0):
    """Run the task's scripted policy through the CERG wrapper for ``steps`` ticks (``None``: one whole
    episode, to its end or its time limit); return the env, per-tick records ``(q, qd, r, v, last
    evaluation)`` and the actions."""
    import cerg_gym
    from cerg_gym.envs.policies import scripted_policy

    env = cerg_gym.make(env_id, filter="cerg", observe_reference=False, normalize_actions=False)
    base = env.unwrapped
    policy = scripted_policy(env)
    obs, _ = env.reset(seed=seed)
    governor = env.governor
    records, actions = [], []
    while steps is None or len(records) < steps:
        action = np.asarray(policy(obs), dtype=float)
        q, qd = base.measured_state()
        records.append((q, qd, action, governor.v, governor._last))
        actions.append(action)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            if steps is None:
                break
            obs, _ = env.reset()
    return env, records, actions


# ---------------------------------------------------------------------------------------------- replaying
def _tick_pass(governor, records) -> tuple[list[float], list[float]]:
    """One replay of ``records`` through ``governor``, each tick from its recorded state: wall and
    thread-CPU seconds per tick."""
    wall, thread = [], []
    for q, qd, r, v, last in records:
        governor._v, governor._last = v, last  # the recorded state: every predictor sees the same tick
        governor._field_cache = None
        w0, c0 = time.perf_counter(), time.thread_time()
        governor.step(q, qd, r)
        thread.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - w0)
    return wall, thread


def time_ticks(runs: dict) -> dict:
    """``runs``: name -> (governor, records, repeats). The passes alternate between the governors
    (repeat 1 of each, then repeat 2, ...), so that a change in the machine's load weighs on every
    governor's figures alike; each figure is the median over that governor's passes."""
    passes: dict[str, list] = {name: [] for name in runs}
    for repeat in range(max(repeats for _, _, repeats in runs.values())):
        for name, (governor, records, repeats) in runs.items():
            if repeat < repeats:
                passes[name].append(_tick_pass(governor, records))
    figures = {}
    for name, (governor, records, repeats) in runs.items():
        walls, threads = [wall for wall, _ in passes[name]], [thread for _, thread in passes[name]]
        figures[name] = {
            "median_us": round(float(np.median([np.median(w) for w in walls])) * 1e6, 1),
            "p95_us": round(float(np.median([np.percentile(w, 95) for w in walls])) * 1e6, 1),
            "cpu_median_us": round(float(np.median([np.median(t) for t in threads])) * 1e6, 1),
            "cpu_p95_us": round(float(np.median([np.percentile(t, 95) for t in threads])) * 1e6, 1),
            "ticks": len(records),
            "repeats": repeats,
        }
    return figures


def prediction_time(predictor, q, qd, v, calls: int = 50) -> float:
    """Median µs of one fixed prediction: a yardstick of the machine's speed at that moment (here it
    changes from minute to minute, by up to 2x, with the load of other tenants on the host)."""
    seconds = []
    for _ in range(calls):
        began = time.perf_counter()
        predictor.predict(q, qd, v)
        seconds.append(time.perf_counter() - began)
    return round(float(np.median(seconds)) * 1e6, 1)


def tick_profile(governor, records, repeats: int) -> dict:
    """Where a tick's time goes, median µs over the recorded ticks, on each tick's first candidate (its held
    ``v`` when ``v`` does not move): ``begin`` (input checks and the navigation field), ``evaluate``
    (``Governor.evaluate``: the prediction, stopped early where energy decides, and the margins) and
    ``finish``; and, on the whole horizon, ``predict`` (the kernel call and its trajectory) and ``margins``
    (``evaluate_trajectory``: energy, fused margins)."""
    parts: dict[str, list[float]] = {"begin": [], "evaluate": [], "finish": [], "predict": [], "margins": []}
    for _ in range(repeats):
        for q, qd, r, v, last in records:
            governor._v, governor._last = v, last
            governor._field_cache = None
            t0 = time.perf_counter()
            tick = governor.begin_tick(q, qd, r)
            candidate = tick.candidates[0] if tick.candidates else tick.v_old
            t1 = time.perf_counter()
            evaluation = governor.evaluate(tick.q, tick.qd, candidate)
            t2 = time.perf_counter()
            governor.finish_tick(tick, candidate if tick.candidates and evaluation.delta >= 0.0 else None, evaluation)
            t3 = time.perf_counter()
            trajectory = governor.predictor.predict(tick.q, tick.qd, candidate)
            t4 = time.perf_counter()
            governor.evaluate_trajectory(tick.q, tick.qd, candidate, trajectory)
            t5 = time.perf_counter()
            for name, seconds in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)):
                parts[name].append(seconds)
    return {f"{name}_us": round(float(np.median(values)) * 1e6, 1) for name, values in parts.items()}


def evaluation_counts(governor, records) -> dict:
    """How much a tick predicts, over one replay of ``records``: governor evaluations per tick (each
    candidate and the held ``v``), samples predicted per evaluation (the whole horizon is ``steps + 1``;
    fewer where the early stop decided) and the fraction of evaluations stopped early."""
    samples: list[int] = []
    evaluate = governor.evaluate

    def counted(q, qd, v):
        evaluation = evaluate(q, qd, v)
        samples.append(int(evaluation.trajectory.q.shape[0]))
        return evaluation

    governor.evaluate = counted  # an instance attribute: Governor.step calls self.evaluate
    try:
        for q, qd, r, v, last in records:
            governor._v, governor._last = v, last
            governor._field_cache = None
            governor.step(q, qd, r)
    finally:
        del governor.evaluate
    whole = governor.predictor.steps + 1
    return {
        "evaluations_per_tick": round(len(samples) / len(records), 3),
        "samples_per_evaluation": round(float(np.mean(samples)), 1),
        "stopped_early_fraction": round(float(np.mean([count < whole for count in samples])), 3),
        "whole_horizon_samples": whole,
    }


def predictor_difference(governor_fast, governor_reference, records) -> dict:
    worst = {"q_rad": 0.0, "qd_rad_s": 0.0, "u_Nm": 0.0, "points_m": 0.0}
    for q, qd, r, v, _ in records:
        fast = governor_fast.predictor.predict(q, qd, v)
        reference = governor_reference.predictor.predict(q, qd, v)
        worst["q_rad"] = max(worst["q_rad"], float(np.max(np.abs(fast.q - reference.q))))
        worst["qd_rad_s"] = max(worst["qd_rad_s"], float(np.max(np.abs(fast.qd - reference.qd))))
        worst["u_Nm"] = max(worst["u_Nm"], float(np.max(np.abs(fast.u - reference.u))))
        for point in reference.points:
            worst["points_m"] = max(worst["points_m"], float(np.max(np.abs(fast.points[point] - reference.points[point]))))
    return worst
