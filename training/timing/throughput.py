"""Env steps per second, bare and CERG-wrapped, beside the physics they contain, and SB3 training steps per
second on the wrapped env (the ``throughput`` and ``train_steps_per_s`` figures of
:mod:`cerg_gym.training.timing.bench`)."""

from __future__ import annotations

import time

import numpy as np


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


def env_throughput(env_id: str, actions, repeats: int, tick_us: float) -> dict:
    """Env steps, bare and CERG-wrapped, making the same motion, beside the physics each contains.

    The wrapped env steps ``actions``, the bare env the references ``v`` the wrapped env applied to them.
    Per repeat, each env replays its inputs (timed per step, the wrapped env's governor ticks timed within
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
    # the bare env steps the references the wrapped env applied, so that both make the same motion: the
    # raw actions unfiltered would make other physics (the bounded-damping law overshoots the push's
    # references into the tower, whose contacts cost the step several times its free-motion physics)
    envs["cerg"].reset(seed=0)
    applied = []
    for action in actions:
        _, _, terminated, truncated, info = envs["cerg"].step(action)
        applied.append(np.array(info["cerg"]["v"]))
        if terminated or truncated:
            envs["cerg"].reset()
    inputs = {"bare": applied, "cerg": actions}

    def replay(env, tape=None) -> float:
        env.reset(seed=0)
        began = time.perf_counter()
        for action in inputs["cerg" if env is envs["cerg"] else "bare"]:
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


def training_rate(env_id: str, steps: dict[str, int], early_stop: bool = True) -> dict:
    """SB3 training steps per second on the CERG-wrapped task as ``cerg-gym train`` builds it (observation
    with the reference, actions in [-1, 1], one env, torch on its default thread count): ``steps[algo]``
    steps of each algorithm, timed whole (rollouts, the filter and the gradient updates). ``early_stop``:
    the governor's ``GovernorConfig.early_stop`` (``False``: every prediction over its whole horizon)."""
    from dataclasses import replace

    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.vec_env import DummyVecEnv

    from cerg_gym.training.learning.train import EnvFactory, set_torch_threads

    threads, _ = set_torch_threads(None)
    rates = {"torch_threads": threads}
    for algo, count in steps.items():
        env = DummyVecEnv([EnvFactory(env_id, "cerg", seed=0)])
        governor = env.envs[0].get_wrapper_attr("governor")
        governor.config = replace(governor.config, early_stop=early_stop)
        kwargs = {"n_steps": 256, "batch_size": 64} if algo == "ppo" else {"learning_starts": 100}
        model = {"ppo": PPO, "sac": SAC}[algo]("MlpPolicy", env, seed=0, verbose=0, **kwargs)
        began = time.perf_counter()
        model.learn(count)
        rates[f"{algo}_train_steps_per_s"] = round(count / (time.perf_counter() - began), 1)
        rates[f"{algo}_steps"] = count
        env.close()
    return rates
