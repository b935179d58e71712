"""``cerg-gym bench``: what the filter costs next to the simulation it protects (docs/design.md §7).

For each Panda task at its default settings (``safety_spec.governor_config()``):

* ``tick_*``: governor tick median and p95 [µs] with the reference predictor and with the fast default
  one (and the MuJoCo rollout, for comparison), on the same recorded ticks of a scripted episode: each
  tick is replayed from the recorded governor state, so every predictor filters exactly the same
  inputs; the predictors' passes alternate, so that load changes weigh on each alike. ``speedup`` is
  reference median / fast median, at equal horizon and step.
* ``machine_speed_before_us`` / ``_after_us``: one fixed fast prediction timed before and after the
  tick measurements, a yardstick of how fast the machine ran meanwhile.
* ``tick_fast_profile``: where a fast tick's time goes (input checks and field, prediction, margins,
  finish), medians over the same ticks.
* ``predictor_max_abs_diff``: the largest ``|q_fast - q_reference|`` [rad] over the trajectories of the
  recorded states (same model, dt and steps); the speed, torque and point differences are listed too.
* ``throughput``: env steps, bare and CERG-wrapped, on the same recorded actions in the same run, beside the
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
  builds it, with its torch thread count.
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
import platform
import resource
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

PANDA_TASKS = ("cerg_gym/PandaWallSlide-v0", "cerg_gym/PandaWipe-v0", "cerg_gym/PandaPush-v0")
TARGETS = {
    "speedup": 10.0,
    "predictor_max_abs_diff": 1e-8,
    "wrapped_throughput_ratio": 0.5,
    "tick_fast_median_us": 500.0,
    "batch_8_two_threads_over_one": 1.6,
    "env_overhead_ratio": 2.0,
    "wrapped_over_budget": 1.0,
}


def _versions() -> dict:
    import mujoco
    import pinocchio

    from cerg_gym.prediction import chain_kernel

    versions = {"python": platform.python_version(), "numpy": np.__version__, "mujoco": mujoco.__version__,
                "pinocchio": pinocchio.__version__}
    if chain_kernel.AVAILABLE:
        versions["numba"] = chain_kernel.numba.__version__
    return versions


def machine_info() -> dict:
    """Platform, CPU model (``/proc/cpuinfo``), core count, load average and library versions."""
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "platform": platform.platform(),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        **_versions(),
    }


# ---------------------------------------------------------------------------------------------- recording
def _record_episode(env_id: str, steps: int, seed: int = 0):
    """Run the task's scripted policy through the CERG wrapper; return the env, per-tick records
    ``(q, qd, r, v, last evaluation)`` and the actions."""
    import cerg_gym
    from cerg_gym.envs.policies import scripted_policy

    env = cerg_gym.make(env_id, filter="cerg", observe_reference=False, normalize_actions=False)
    base = env.unwrapped
    policy = scripted_policy(env)
    obs, _ = env.reset(seed=seed)
    governor = env.governor
    records, actions = [], []
    for _ in range(steps):
        action = np.asarray(policy(obs), dtype=float)
        q, qd = base.measured_state()
        records.append((q, qd, action, governor.v, governor._last))
        actions.append(action)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()
    return env, records, actions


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


def _time_ticks(runs: dict) -> dict:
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


def _prediction_time(predictor, q, qd, v, calls: int = 50) -> float:
    """Median µs of one fixed prediction: a yardstick of the machine's speed at that moment (here it
    changes from minute to minute, by up to 2x, with the load of other tenants on the host)."""
    seconds = []
    for _ in range(calls):
        began = time.perf_counter()
        predictor.predict(q, qd, v)
        seconds.append(time.perf_counter() - began)
    return round(float(np.median(seconds)) * 1e6, 1)


def _tick_profile(governor, records, repeats: int) -> dict:
    """Where a fast tick's time goes, median µs over the recorded ticks: ``begin`` (input checks and the
    navigation field), ``predict`` (the kernel call and its trajectory), ``margins``
    (``evaluate_trajectory``: energy, fused margins) and ``finish``, on each tick's first candidate (its
    held ``v`` when ``v`` does not move)."""
    parts: dict[str, list[float]] = {"begin": [], "predict": [], "margins": [], "finish": []}
    for _ in range(repeats):
        for q, qd, r, v, last in records:
            governor._v, governor._last = v, last
            governor._field_cache = None
            t0 = time.perf_counter()
            tick = governor.begin_tick(q, qd, r)
            candidate = tick.candidates[0] if tick.candidates else tick.v_old
            t1 = time.perf_counter()
            trajectory = governor.predictor.predict(tick.q, tick.qd, candidate)
            t2 = time.perf_counter()
            evaluation = governor.evaluate_trajectory(tick.q, tick.qd, candidate, trajectory)
            t3 = time.perf_counter()
            governor.finish_tick(tick, candidate if tick.candidates and evaluation.delta >= 0.0 else None, evaluation)
            t4 = time.perf_counter()
            for name, seconds in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                parts[name].append(seconds)
    return {f"{name}_us": round(float(np.median(values)) * 1e6, 1) for name, values in parts.items()}


def _predictor_difference(governor_fast, governor_reference, records) -> dict:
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


class _PhysicsTape:
    """What one env's replay fed MuJoCo: the physics state at every env step's start and the controls and
    applied forces of each of its physics steps, so that the same physics can be stepped again alone."""

    def __init__(self, env) -> None:
        import mujoco

        self.base = base = env.unwrapped
        self.kind = mujoco.mjtState.mjSTATE_INTEGRATION
        self.size = mujoco.mj_stateSize(base.model, self.kind)
        self.starts: list[np.ndarray] = []
        self.controls: list[list[tuple[np.ndarray, np.ndarray]]] = []
        self._apply_external = base._apply_external
        base._apply_external = self._apply_and_record  # until restore()

    def restore(self) -> None:
        """Give the env back its own ``_apply_external``."""
        self.base._apply_external = self._apply_external

    def begin_step(self) -> None:
        import mujoco

        state = np.empty(self.size)
        mujoco.mj_getState(self.base.model, self.base.data, state, self.kind)
        self.starts.append(state)
        self.controls.append([])

    def end_step(self) -> None:
        """After an env step on the native plant (which calls no Python per physics step): the controls its
        rollout applied, one row per physics step (no applied forces on that plant)."""
        base = self.base
        if base.native_plant and not self.controls[-1]:
            zeros = np.zeros_like(base.data.qfrc_applied)
            self.controls[-1].extend((row.copy(), zeros) for row in base._native.controls)

    def _apply_and_record(self) -> None:
        self._apply_external()
        data = self.base.data
        self.controls[-1].append((data.ctrl.copy(), data.qfrc_applied.copy()))

    def replay_us_per_env_step(self, sensors: bool = True) -> float:
        """The recorded physics alone on a copy of the env's data: mean time [us] of an env step's mj_steps,
        as the env runs them (its sensors evaluated where it has them on: the native plant's measurement), or
        with ``sensors=False`` the dynamics alone (MuJoCo's sensor stage disabled)."""
        import mujoco

        model = self.base.model
        data = mujoco.MjData(model)
        flags = model.opt.disableflags
        if not sensors:
            model.opt.disableflags = flags | int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        total = 0.0
        try:
            for state, steps in zip(self.starts, self.controls):
                mujoco.mj_setState(model, data, state, self.kind)
                mujoco.mj_forward(model, data)
                began = time.perf_counter()
                for ctrl, applied in steps:
                    data.ctrl[:] = ctrl
                    data.qfrc_applied[:] = applied
                    mujoco.mj_step(model, data)
                total += time.perf_counter() - began
        finally:
            model.opt.disableflags = flags
        return total / len(self.starts) * 1e6


class _TimedTicks:
    """Stands in for a wrapped env's governor's ``step`` and adds up the time its ticks take."""

    def __init__(self, governor) -> None:
        self.governor, self.step_of, self.seconds, self.count = governor, governor.step, 0.0, 0
        governor.step = self  # an instance attribute: until restore()

    def __call__(self, *args, **kwargs):
        began = time.perf_counter()
        try:
            return self.step_of(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - began
            self.count += 1

    def restore(self) -> None:
        del self.governor.step


def _throughput(env_id: str, actions, repeats: int, tick_us: float) -> dict:
    """Env steps, bare and CERG-wrapped, on the same actions, beside the physics each contains.

    Per repeat, each env replays ``actions`` (timed per step, the wrapped env's governor ticks timed within
    it), then the physics it fed MuJoCo is stepped alone on a copy of its data (:class:`_PhysicsTape`): the
    bare env's physics, and the wrapped env's (its filtered references make other physics). Medians over
    the repeats; ``env_overhead_ratio`` is the median of each repeat's bare step over its physics, and
    ``wrapped_over_budget`` of each repeat's wrapped step over its budget; ``wrapped_budget_us`` the mean tick of the
    wrapped steps plus twice their physics, ``wrapped_budget_median_us`` the same with ``tick_us`` (the fast
    tick's median over the replayed ticks)."""
    import cerg_gym

    raw = dict(observe_reference=False, normalize_actions=False)  # the recorded actions are joint references
    envs = {"bare": cerg_gym.make(env_id, filter="none", **raw), "cerg": cerg_gym.make(env_id, filter="cerg", **raw)}
    step_us: dict[str, list[float]] = {"bare": [], "cerg": []}
    physics_us: dict[str, list[float]] = {"bare": [], "cerg": []}
    dynamics_us: dict[str, list[float]] = {"bare": [], "cerg": []}
    def replay(env, tape=None) -> float:
        env.reset(seed=0)
        began = time.perf_counter()
        for action in actions:
            if tape is not None:
                tape.begin_step()
            _, _, terminated, truncated, _ = env.step(action)
            if tape is not None:
                tape.end_step()
            if terminated or truncated:
                env.reset()
        return (time.perf_counter() - began) / len(actions) * 1e6

    python_us: list[float] = []
    wrapped_tick_us: list[float] = []
    for _ in range(repeats):
        bare = envs["bare"].unwrapped
        if bare.native_plant:  # the same steps on the Python path, side by side (the native plant's gain)
            bare.native_plant = False
            python_us.append(replay(envs["bare"]))
            bare.native_plant = True
        for name, env in envs.items():
            ticks = _TimedTicks(env.governor) if name == "cerg" else None
            step_us[name].append(replay(env))  # timed without the tape: recording costs time too
            if ticks is not None:
                ticks.restore()
                wrapped_tick_us.append(ticks.seconds / ticks.count * 1e6)
            tape = _PhysicsTape(env)
            replay(env, tape)  # the same steps again (same seed, same actions): the same physics, recorded
            tape.restore()
            physics_us[name].append(tape.replay_us_per_env_step())
            dynamics_us[name].append(tape.replay_us_per_env_step(sensors=False))
    for env in envs.values():
        env.close()
    bare, wrapped = float(np.median(step_us["bare"])), float(np.median(step_us["cerg"]))
    physics, wrapped_physics = float(np.median(physics_us["bare"])), float(np.median(physics_us["cerg"]))
    wrapped_tick = float(np.median(wrapped_tick_us))
    # the ratios pair each repeat's step with its own physics (and tick), measured within a fraction of a
    # second of each other, then take the median: the machine's speed drifts between repeats, and a ratio
    # of medians would mix its states
    bare_over_physics = np.array(step_us["bare"]) / np.array(physics_us["bare"])
    bare_over_dynamics = np.array(step_us["bare"]) / np.array(dynamics_us["bare"])
    over_dynamics_budget = np.array(step_us["cerg"]) / (np.array(wrapped_tick_us) + 2.0 * np.array(dynamics_us["cerg"]))
    over_budget = np.array(step_us["cerg"]) / (np.array(wrapped_tick_us) + 2.0 * np.array(physics_us["cerg"]))
    return {
        "physics_us_per_env_step": round(physics, 1),
        "bare_us_per_env_step": round(bare, 1),
        "bare_python_path_us_per_env_step": round(float(np.median(python_us)), 1) if python_us else None,
        "env_overhead_ratio": round(float(np.median(bare_over_physics)), 2),
        "dynamics_us_per_env_step": round(float(np.median(dynamics_us["bare"])), 1),
        "env_over_dynamics_ratio": round(float(np.median(bare_over_dynamics)), 2),
        "wrapped_dynamics_us_per_env_step": round(float(np.median(dynamics_us["cerg"])), 1),
        "wrapped_physics_us_per_env_step": round(wrapped_physics, 1),
        "wrapped_us_per_env_step": round(wrapped, 1),
        "wrapped_steps_per_s": round(1e6 / wrapped, 1),
        "tick_us": round(tick_us, 1),
        "wrapped_tick_us": round(wrapped_tick, 1),
        "wrapped_rest_us": round(wrapped - wrapped_tick - wrapped_physics, 1),
        "wrapped_budget_us": round(wrapped_tick + 2.0 * wrapped_physics, 1),
        "wrapped_budget_median_us": round(tick_us + 2.0 * wrapped_physics, 1),
        "wrapped_over_budget": round(float(np.median(over_budget)), 3),
        "wrapped_over_dynamics_budget": round(float(np.median(over_dynamics_budget)), 3),
        "bare_steps_per_s": round(1e6 / bare, 1),
        "cerg_steps_per_s": round(1e6 / wrapped, 1),
        "wrapped_throughput_ratio": round(bare / wrapped, 3),
        "steps": len(actions),
        "repeats": repeats,
    }


def _training_rate(env_id: str, steps: dict[str, int]) -> dict:
    """SB3 training steps per second on the CERG-wrapped task as ``cerg-gym train`` builds it (observation
    with the reference, actions in [-1, 1], one env, torch on its default thread count): ``steps[algo]``
    steps of each algorithm, timed whole (rollouts, the filter and the gradient updates)."""
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.vec_env import DummyVecEnv

    from cerg_gym.training.learning.train import EnvFactory, set_torch_threads

    threads, _ = set_torch_threads(None)
    rates = {"torch_threads": threads}
    for algo, count in steps.items():
        env = DummyVecEnv([EnvFactory(env_id, "cerg", seed=0)])
        kwargs = {"n_steps": 256, "batch_size": 64} if algo == "ppo" else {"learning_starts": 100}
        model = {"ppo": PPO, "sac": SAC}[algo]("MlpPolicy", env, seed=0, verbose=0, **kwargs)
        began = time.perf_counter()
        model.learn(count)
        rates[f"{algo}_train_steps_per_s"] = round(count / (time.perf_counter() - began), 1)
        rates[f"{algo}_steps"] = count
        env.close()
    return rates


def _batch_scaling(spec, config, records, batch_ticks: int, repeats: int) -> dict:
    """Member ticks per second of batches of 1, 2 and 8 on 1 and 2 threads.

    For each batch size a one-thread and a two-thread batch filter the same inputs tick by tick, in
    alternating order, so that both see the machine at the same moments (its speed here changes from
    second to second: another tenant on the host); ticks per second are ``count`` over the median tick,
    and ``batch_8_two_threads_over_one`` is the median of the per-tick time ratios. The predictions of
    the batch of 8 alone are timed the same way."""
    from cerg_gym.batch import BatchGovernor

    results, ratios = {}, {}
    ticks = batch_ticks * repeats
    for count in (1, 2, 8):
        batches = {threads: BatchGovernor(spec.robot, spec.law, spec.hard, spec.soft, config, count, nthread=threads)
                   for threads in (1, 2)}
        start = [records[(7 * i) % len(records)] for i in range(count)]
        for batch in batches.values():
            batch.reset(np.array([row[0] for row in start]), np.array([row[1] for row in start]))
        seconds: dict[int, list[float]] = {1: [], 2: []}
        for t in range(ticks):
            rows = [records[(t + 7 * i) % len(records)] for i in range(count)]
            inputs = tuple(np.array([row[j] for row in rows]) for j in (0, 1, 2))
            for threads in ((1, 2) if t % 2 == 0 else (2, 1)):
                began = time.perf_counter()
                batches[threads].step(*inputs)
                seconds[threads].append(time.perf_counter() - began)
        for threads in (1, 2):
            results[f"batch_{count}_threads_{threads}"] = round(count / float(np.median(seconds[threads])), 1)
        ratios[count] = float(np.median(np.array(seconds[1]) / np.array(seconds[2])))
        if count == 8:  # the same batch's predictions alone: compiled code on both threads
            qs, qds, vs = (np.array([row[j] for row in start]) for j in (0, 1, 3))
            alone: dict[int, list[float]] = {1: [], 2: []}
            for t in range(ticks):
                for threads in ((1, 2) if t % 2 == 0 else (2, 1)):
                    began = time.perf_counter()
                    batches[threads].predictor.predict_batch(qs, qds, vs)
                    alone[threads].append(time.perf_counter() - began)
            results["predict_batch_8_two_threads_over_one"] = round(
                float(np.median(np.array(alone[1]) / np.array(alone[2]))), 3)
        for batch in batches.values():
            batch.close()
    results["batch_8_two_threads_over_one"] = round(ratios[8], 3)
    return results


# ---------------------------------------------------------------------------------------------- the bench
def bench_task(env_id: str, quick: bool = False) -> dict:
    """Every measurement of one task (see the module docstring)."""
    from cerg_gym.governor import Governor

    episode_steps = 60 if quick else 150
    env, records, actions = _record_episode(env_id, episode_steps)
    spec = env.unwrapped.safety_spec
    config = env.governor.config
    env.close()
    fast = Governor(spec.robot, spec.law, spec.hard, spec.soft, config)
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
    result["machine_speed_before_us"] = _prediction_time(fast.predictor, q, qd, v)
    result.update(_time_ticks({
        "tick_reference": (reference, reference_records, 1 if quick else 3),
        "tick_fast": (fast, records, 3 if quick else 7),
        "tick_rollout": (rollout, records, 1 if quick else 3),
    }))
    result["tick_fast_profile"] = _tick_profile(fast, records, 1 if quick else 3)
    result["machine_speed_after_us"] = _prediction_time(fast.predictor, q, qd, v)
    result["speedup"] = round(result["tick_reference"]["median_us"] / result["tick_fast"]["median_us"], 2)
    result["speedup_cpu"] = round(result["tick_reference"]["cpu_median_us"] / result["tick_fast"]["cpu_median_us"], 2)
    difference = _predictor_difference(fast, reference, records[:: 30 if quick else 10])
    result["predictor_max_abs_diff"] = difference["q_rad"]
    result["predictor_differences"] = difference
    result["throughput"] = _throughput(env_id, actions[: 60 if quick else 150], 2 if quick else 5,
                                       result["tick_fast"]["median_us"])
    result["wrapped_throughput_ratio"] = result["throughput"]["wrapped_throughput_ratio"]
    result["env_overhead_ratio"] = result["throughput"]["env_overhead_ratio"]
    result["wrapped_over_budget"] = result["throughput"]["wrapped_over_budget"]
    result["train_steps_per_s"] = _training_rate(env_id, {"ppo": 256, "sac": 150} if quick else {"ppo": 1024, "sac": 400})
    result["batch_scaling"] = _batch_scaling(spec, config, records, 10 if quick else 30, 1 if quick else 5)
    return result


def _targets(tasks: dict) -> dict:
    checks = {}
    for env_id, task in tasks.items():
        values = {
            "speedup": (task["speedup"], ">="),
            "predictor_max_abs_diff": (task["predictor_max_abs_diff"], "<="),
            "wrapped_throughput_ratio": (task["wrapped_throughput_ratio"], ">="),
            "tick_fast_median_us": (task["tick_fast"]["median_us"], "<="),
            "batch_8_two_threads_over_one": (task["batch_scaling"]["batch_8_two_threads_over_one"], ">="),
            "env_overhead_ratio": (task["env_overhead_ratio"], "<="),
            "wrapped_over_budget": (task["wrapped_over_budget"], "<="),
        }
        checks[env_id] = {
            name: {"value": value, "target": TARGETS[name], "met": value >= TARGETS[name] if sense == ">=" else value <= TARGETS[name]}
            for name, (value, sense) in values.items()
        }
    return checks


def format_table(report: dict) -> str:
    """The bench as a plain-text table, one column per task."""
    tasks = report["tasks"]
    names = [env_id.split("/")[-1].replace("-v0", "") for env_id in tasks]
    rows = [
        ("horizon / step", lambda t: f"{t['horizon_s']} s / {t['prediction_dt_s'] * 1e3:g} ms ({t['prediction_steps']})"),
        ("tick reference median [us]", lambda t: f"{t['tick_reference']['median_us']:.0f}"),
        ("tick reference p95 [us]", lambda t: f"{t['tick_reference']['p95_us']:.0f}"),
        ("tick mujoco rollout median [us]", lambda t: f"{t['tick_rollout']['median_us']:.0f}"),
        ("tick fast median [us]", lambda t: f"{t['tick_fast']['median_us']:.0f}"),
        ("tick fast p95 [us]", lambda t: f"{t['tick_fast']['p95_us']:.0f}"),
        ("tick fast median / p95, CPU time [us]", lambda t: f"{t['tick_fast']['cpu_median_us']:.0f} / {t['tick_fast']['cpu_p95_us']:.0f}"),
        ("yardstick: one fast prediction before / after [us]",
         lambda t: f"{t['machine_speed_before_us']:.0f} / {t['machine_speed_after_us']:.0f}"),
        ("fast tick: begin / predict / margins / finish [us]", lambda t: " / ".join(
            f"{t['tick_fast_profile'][f'{part}_us']:.0f}" for part in ("begin", "predict", "margins", "finish"))),
        ("speedup (wall / CPU)", lambda t: f"{t['speedup']:.1f} / {t['speedup_cpu']:.1f}"),
        ("predictor max |dq| [rad]", lambda t: f"{t['predictor_max_abs_diff']:.1e}"),
        ("physics per env step, bare / wrapped [us]", lambda t: f"{t['throughput']['physics_us_per_env_step']:.0f}"
                                                             f" / {t['throughput']['wrapped_physics_us_per_env_step']:.0f}"),
        ("of which dynamics alone, no sensors [us]", lambda t: f"{t['throughput']['dynamics_us_per_env_step']:.0f}"
                                                            f" / {t['throughput']['wrapped_dynamics_us_per_env_step']:.0f}"),
        ("bare env step [us]", lambda t: f"{t['throughput']['bare_us_per_env_step']:.0f}"),
        ("bare env step on the Python path [us]", lambda t: "-" if t["throughput"].get("bare_python_path_us_per_env_step") is None
                                                          else f"{t['throughput']['bare_python_path_us_per_env_step']:.0f}"),
        ("env overhead ratio (bare / its physics)", lambda t: f"{t['env_overhead_ratio']:.2f}"),
        ("bare / its dynamics alone", lambda t: f"{t['throughput']['env_over_dynamics_ratio']:.2f}"),
        ("wrapped env step [us] (steps/s)", lambda t: f"{t['throughput']['wrapped_us_per_env_step']:.0f}"
                                                  f" ({t['throughput']['wrapped_steps_per_s']:.0f})"),
        ("wrapped: its mean tick / the rest but physics [us]", lambda t: f"{t['throughput']['wrapped_tick_us']:.0f}"
                                                                 f" / {t['throughput']['wrapped_rest_us']:.0f}"),
        ("budget: its tick + 2 x wrapped physics [us]", lambda t: f"{t['throughput']['wrapped_budget_us']:.0f}"),
        ("the same with the median tick [us]", lambda t: f"{t['throughput']['wrapped_budget_median_us']:.0f}"),
        ("wrapped over budget, physics / dynamics alone", lambda t: f"{t['wrapped_over_budget']:.3f}"
                                                                 f" / {t['throughput']['wrapped_over_dynamics_budget']:.3f}"),
        ("wrapped throughput ratio", lambda t: f"{t['wrapped_throughput_ratio']:.2f}"),
        ("train steps/s PPO / SAC (torch threads)", lambda t: f"{t['train_steps_per_s']['ppo_train_steps_per_s']:.0f}"
                                                          f" / {t['train_steps_per_s']['sac_train_steps_per_s']:.0f}"
                                                          f" ({t['train_steps_per_s']['torch_threads']})"),
        ("batch ticks/s 1 / 2 / 8, 1 thread", lambda t: " / ".join(f"{t['batch_scaling'][f'batch_{c}_threads_1']:.0f}" for c in (1, 2, 8))),
        ("batch ticks/s 1 / 2 / 8, 2 threads", lambda t: " / ".join(f"{t['batch_scaling'][f'batch_{c}_threads_2']:.0f}" for c in (1, 2, 8))),
        ("batch 8: 2 threads / 1", lambda t: f"{t['batch_scaling']['batch_8_two_threads_over_one']:.2f}"),
        ("predictions alone, batch 8: 2 threads / 1",
         lambda t: f"{t['batch_scaling']['predict_batch_8_two_threads_over_one']:.2f}"),
    ]
    width = max(len(label) for label, _ in rows) + 2
    columns = [[fmt(task) for task in tasks.values()] for _, fmt in rows]
    col_width = max([len(n) for n in names] + [len(cell) for cells in columns for cell in cells]) + 2
    lines = ["".ljust(width) + "".join(n.rjust(col_width) for n in names)]
    for (label, _), cells in zip(rows, columns):
        lines.append(label.ljust(width) + "".join(cell.rjust(col_width) for cell in cells))
    machine = report["machine"]
    lines.append("")
    lines.append(f"machine: {machine['cpu']}, {machine['cores']} cores, {machine['platform']}; "
                 f"load average {machine['load_average']} -> {report['load_average_after']}; "
                 f"peak memory {report['peak_memory_mib']:.0f} MiB")
    missed = [f"{env_id.split('/')[-1]}: {name} = {check['value']:.3g} (target {check['target']:g})"
              for env_id, checks in report["targets"].items() for name, check in checks.items() if not check["met"]]
    lines.append("targets: all met" if not missed else "targets missed: " + "; ".join(missed))
    return "\n".join(lines)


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
