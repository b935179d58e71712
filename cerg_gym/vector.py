"""``CERGVectorWrapper``: one batched governor over the sub-envs of a Gymnasium vector env.

Where ``CERGWrapper`` filters inside each sub-env (one prediction per env per step, each in its own
process for ``AsyncVectorEnv``), this wrapper filters the whole batch in one call of
:class:`~cerg_gym.batch.BatchGovernor` (its predictions threaded where the backend has threads) and then
steps the vector env with the certified references. Sub-envs must be bare tasks of one kind (one
safety spec); the vector env must use Gymnasium's default next-step autoreset.
"""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np

from cerg_gym.batch import BatchGovernor
from cerg_gym.checks import check_action
from cerg_gym.config import GovernorConfig
from cerg_gym.errors import ConfigError, InputError, UnsafeStateError
from cerg_gym.info import stack_cerg
from cerg_gym.observe import reference_observation_space
from cerg_gym.wrapper import NONFINITE_POLICIES


class CERGVectorWrapper(gym.vector.VectorWrapper):
    """Filter every sub-env's action through one batched governor.

    Args:
        env: a vector env whose sub-envs publish ``safety_spec`` and ``measured_state()``.
        mode: ``"cerg"``, ``"erg"`` or ``"erg-strict"``.
        config: governor parameters (``None``: the task's defaults).
        nthread: threads of the batched predictions (``None``: one per CPU).
        nonfinite: as ``CERGWrapper``'s, row by row: ``"raise"`` an ``InputError`` naming the sub-envs whose
            action has a NaN/inf (default), or ``"hold"`` their last certified ``v`` and flag their
            ``info["cerg"]["nonfinite_action"]``.
        observe_reference: append each sub-env's applied reference ``v`` to its observation, as
            :class:`cerg_gym.observe.ObserveReference` does for one env.
        E_max: contact energy limit [J]; ``None`` takes the task's (or ``config``'s, when given). As for
            ``CERGWrapper``, a limit other than the task's becomes every sub-env's (``set_energy_limit``),
            the one owner of ``E_max``.
        sensor: what each sub-env's governor measures through, as ``CERGWrapper``'s: one callable ``(q, qd)
            -> (q, qd)``, copied for every sub-env (copies of a seeded sensor draw the same noise: give a
            sequence for independent ones), or a sequence of one per sub-env; each ``reset()``, if any, runs
            when its sub-env starts an episode. ``info["safety"]`` always measures the plant.

    One governor tick per env step: ``CERGWrapper``'s ``ticks_per_action`` has no vector form here, because
    a sub-env that ends in the middle of an action restarts at the vector env's next step, not the tick's.
    """

    def __init__(self, env: gym.vector.VectorEnv, mode: str = "cerg", config: GovernorConfig | None = None,
                 nthread: int | None = None, nonfinite: str = "raise", observe_reference: bool = False,
                 E_max: float | None = None, sensor=None):
        super().__init__(env)
        autoreset = env.metadata.get("autoreset_mode", gym.vector.AutoresetMode.NEXT_STEP)
        if autoreset != gym.vector.AutoresetMode.NEXT_STEP:
            raise ConfigError(f"CERGVectorWrapper needs next-step autoreset, got {autoreset}")
        if nonfinite not in NONFINITE_POLICIES:
            raise ConfigError(f"nonfinite must be one of {NONFINITE_POLICIES}, got {nonfinite!r}")
        spec = env.get_attr("safety_spec")[0]
        governor_config = spec.governor_config(config, mode=mode, E_max=E_max)
        self.governor = BatchGovernor.from_spec(spec, env.num_envs, governor_config, nthread=nthread)
        if governor_config.E_max != spec.E_max:  # one owner of E_max, each sub-env's spec: it measures against it
            env.call("set_energy_limit", governor_config.E_max)
        self._sensors = _one_per_env(sensor, env.num_envs)
        self.nonfinite = nonfinite
        self.observe_reference = bool(observe_reference)
        self._n = spec.robot.n
        self._restarting = np.zeros(env.num_envs, dtype=bool)
        if self.observe_reference:
            self.single_observation_space = reference_observation_space(env.single_observation_space, spec.robot)
            self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, env.num_envs)

    def _states(self) -> tuple[np.ndarray, np.ndarray]:
        """The sub-envs' joint states as their governors see them (through ``sensor``); shapes (B, n)."""
        states = self.env.call("measured_state")
        qs, qds = np.array([s[0] for s in states]), np.array([s[1] for s in states])
        if self._sensors is not None:
            for index, sensor in enumerate(self._sensors):
                qs[index], qds[index] = sensor(qs[index], qds[index])
        return qs, qds

    def _reset_sensors(self, indices) -> None:
        for index in indices if self._sensors is not None else ():
            if hasattr(self._sensors[index], "reset"):
                self._sensors[index].reset()

    def _observed(self, obs: np.ndarray) -> np.ndarray:
        """``obs`` with each sub-env's applied reference appended, when asked for."""
        if not self.observe_reference:
            return obs
        references = np.array(self.env.get_attr("applied_reference"), dtype=float)
        return np.concatenate([obs, references], axis=1).astype(self.single_observation_space.dtype)

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        hard = np.asarray(info["safety"]["hard_violation"], dtype=float)
        if np.any(hard > 0):  # as CERGWrapper.reset: no reference can certify a state already outside
            unsafe = np.flatnonzero(hard > 0)
            raise UnsafeStateError(
                f"the start states of sub-envs {unsafe.tolist()} already violate a hard constraint "
                f"(by {hard[unsafe].round(4).tolist()} of its limit): no reference can certify them"
            )
        self._reset_sensors(range(self.num_envs))
        self.governor.reset(*self._states())
        self._restarting[:] = False
        return self._observed(obs), info

    def step(self, actions):
        actions = check_action(actions, (self.num_envs, self._n), require_finite=False)
        nonfinite = ~np.all(np.isfinite(actions), axis=1)
        if np.any(nonfinite) and self.nonfinite == "raise":
            rows = np.flatnonzero(nonfinite)
            raise InputError(f"actions of sub-envs {rows.tolist()} must be finite, got {actions[rows]}")
        qs, qds = self._states()
        # a sub-env that ended last step restarts now and ignores its action: keep its governor still; a
        # non-finite action held (nonfinite="hold") keeps its last certified v
        still = self._restarting | nonfinite
        references = np.where(still[:, None], self.governor.v, actions)
        results = self.governor.step(qs, qds, references)
        obs, rewards, terminated, truncated, info = self.env.step(np.stack([r.v for r in results]))
        if np.any(self._restarting):
            self._reset_sensors(np.flatnonzero(self._restarting))
            after_q, after_qd = self._states()
            for index in np.flatnonzero(self._restarting):
                self.governor.reset_one(int(index), after_q[index], after_qd[index])
        self._restarting = np.logical_or(terminated, truncated)
        info = dict(info)
        info["cerg"] = stack_cerg([r.as_info(nonfinite_action=bool(flag)) for r, flag in zip(results, nonfinite)])
        return self._observed(obs), rewards, terminated, truncated, info

    def close(self):
        self.governor.close()
        return super().close()


def _one_per_env(sensor, count: int) -> list | None:
    """``sensor`` as one callable per sub-env (copies of a single one), or ``None``."""
    if sensor is None:
        return None
    if callable(sensor):
        return [copy.deepcopy(sensor) for _ in range(count)]
    sensors = list(sensor) if isinstance(sensor, (list, tuple)) else None
    if sensors is None or len(sensors) != count or not all(callable(s) for s in sensors):
        raise ConfigError(f"sensor must be a callable (q, qd) -> (q, qd), or {count} of them (one per sub-env), "
                          f"or None; got {sensor!r}")
    return sensors
