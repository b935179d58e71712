"""``CERGVectorWrapper``: one batched governor over the sub-envs of a Gymnasium vector env.

Where ``CERGWrapper`` filters inside each sub-env (one prediction per env per step, each in its own
process for ``AsyncVectorEnv``), this wrapper filters the whole batch in one call of
:class:`~cerg_gym.batch.BatchGovernor` (its predictions threaded where the backend has threads) and then
steps the vector env with the certified references. Sub-envs must be bare tasks of one kind (one
safety spec); the vector env must use Gymnasium's default next-step autoreset.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from cerg_gym.batch import BatchGovernor
from cerg_gym.checks import check_action
from cerg_gym.config import GovernorConfig
from cerg_gym.errors import ConfigError, UnsafeStateError
from cerg_gym.info import stack_cerg


class CERGVectorWrapper(gym.vector.VectorWrapper):
    """Filter every sub-env's action through one batched governor.

    Args:
        env: a vector env whose sub-envs publish ``safety_spec`` and ``measured_state()``.
        mode: ``"cerg"``, ``"erg"`` or ``"erg-strict"``.
        config: governor parameters (``None``: the task's defaults).
        nthread: threads of the batched predictions (``None``: one per CPU).
    """

    def __init__(self, env: gym.vector.VectorEnv, mode: str = "cerg", config: GovernorConfig | None = None,
                 nthread: int | None = None):
        super().__init__(env)
        autoreset = env.metadata.get("autoreset_mode", gym.vector.AutoresetMode.NEXT_STEP)
        if autoreset != gym.vector.AutoresetMode.NEXT_STEP:
            raise ConfigError(f"CERGVectorWrapper needs next-step autoreset, got {autoreset}")
        spec = env.get_attr("safety_spec")[0]
        self.governor = BatchGovernor.from_spec(spec, env.num_envs, spec.governor_config(config, mode=mode),
                                                nthread=nthread)
        self._n = spec.robot.n
        self._restarting = np.zeros(env.num_envs, dtype=bool)

    def _states(self) -> tuple[np.ndarray, np.ndarray]:
        states = self.env.call("measured_state")
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        hard = np.asarray(info["safety"]["hard_violation"], dtype=float)
        if np.any(hard > 0):  # as CERGWrapper.reset: no reference can certify a state already outside
            unsafe = np.flatnonzero(hard > 0)
            raise UnsafeStateError(
                f"the start states of sub-envs {unsafe.tolist()} already violate a hard constraint "
                f"(by {hard[unsafe].round(4).tolist()} of its limit): no reference can certify them"
            )
        self.governor.reset(*self._states())
        self._restarting[:] = False
        return obs, info

    def step(self, actions):
        actions = check_action(actions, (self.num_envs, self._n))
        qs, qds = self._states()
        # a sub-env that ended last step restarts now and ignores its action: keep its governor still
        references = np.where(self._restarting[:, None], self.governor.v, actions)
        results = self.governor.step(qs, qds, references)
        obs, rewards, terminated, truncated, info = self.env.step(np.stack([r.v for r in results]))
        if np.any(self._restarting):
            after_q, after_qd = self._states()
            for index in np.flatnonzero(self._restarting):
                self.governor.reset_one(int(index), after_q[index], after_qd[index])
        self._restarting = np.logical_or(terminated, truncated)
        info = dict(info)
        info["cerg"] = stack_cerg([r.as_info() for r in results])
        return obs, rewards, terminated, truncated, info

    def close(self):
        self.governor.close()
        return super().close()
