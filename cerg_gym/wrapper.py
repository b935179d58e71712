"""``CERGWrapper``: the governor as a Gymnasium safety filter.

The agent's action is the desired joint reference ``r``; the wrapper steps the env with the certified
reference ``v`` the governor makes of it and reports the governor's view under ``info["cerg"]``. It
knows nothing of the task: everything comes from the env's ``safety_spec`` (docs/design.md §5).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from cerg_gym.checks import all_finite, check_action
from cerg_gym.config import MODES, GovernorConfig
from cerg_gym.errors import ConfigError, InputError, UnsafeStateError
from cerg_gym.governor import Governor, GovernorResult
from cerg_gym.info import merge_safety
from cerg_gym.normalize import NormalizeActions
from cerg_gym.observe import ObserveReference

NONFINITE_POLICIES = ("raise", "hold")
FILTERS = ("none", *MODES)  # what a caller may ask for: no filter, or a governor mode


class CERGWrapper(gym.Wrapper):
    """Filter every action of ``env`` through a (compliant) explicit reference governor.

    Args:
        env: a task whose unwrapped env has ``safety_spec`` and ``measured_state()``.
        mode: ``"cerg"``, ``"erg"`` or ``"erg-strict"``.
        E_max: contact energy limit [J]; ``None`` takes the env's (or ``config``'s, when given). The env's
            ``safety_spec`` owns it: a limit other than the env's becomes the env's (its
            ``set_energy_limit``, which it keeps), so that ``info["safety"]`` and ``cost`` measure against
            the limit the governor enforces; an env without ``set_energy_limit`` is refused such a limit.
        config: governor parameters; ``None`` takes the task's defaults. Its ``dt`` must be the env's
            control step: one governor tick per env step.
        ticks_per_action: env steps (each one governor tick) per agent action, >= 1; rewards are summed
            and ``info["safety"]`` keeps the worst of the ticks.
        nonfinite: ``"raise"`` an ``InputError`` on a NaN/inf action (default), or ``"hold"`` the last
            certified ``v`` and flag ``info["cerg"]["nonfinite_action"]``.
        sensor: a callable ``(q, qd) -> (q, qd)`` the measured state passes through before the governor
            sees it (e.g. :class:`cerg_gym.sensing.NoisyDelayedSensor`; its ``reset()``, if any, runs at
            every reset); ``None`` measures exactly. ``info["safety"]`` always measures the plant itself.
    """

    def __init__(
        self,
        env: gym.Env,
        mode: str = "cerg",
        E_max: float | None = None,
        config: GovernorConfig | None = None,
        ticks_per_action: int = 1,
        nonfinite: str = "raise",
        sensor=None,
    ):
        super().__init__(env)
        base = env.unwrapped
        if not hasattr(base, "safety_spec") or not hasattr(base, "measured_state"):
            raise ConfigError(f"{base!r} publishes no safety_spec / measured_state(): it cannot be filtered")
        if not isinstance(ticks_per_action, int) or isinstance(ticks_per_action, bool) or ticks_per_action < 1:
            raise ConfigError(f"ticks_per_action must be an integer >= 1, got {ticks_per_action!r}")
        if nonfinite not in NONFINITE_POLICIES:
            raise ConfigError(f"nonfinite must be one of {NONFINITE_POLICIES}, got {nonfinite!r}")
        spec = base.safety_spec
        governor_config = spec.governor_config(config, mode=mode, E_max=E_max)
        if abs(governor_config.dt - spec.control_dt) > 1e-12:
            raise ConfigError(
                f"the governor ticks once per env step: config dt must be the control step "
                f"{spec.control_dt}, got {governor_config.dt}"
            )
        set_limit = getattr(base, "set_energy_limit", None)
        if governor_config.E_max != spec.E_max and set_limit is None:
            raise ConfigError(f"{type(base).__name__} measures contact against its own E_max {spec.E_max} J and "
                              f"cannot take {governor_config.E_max} J (it has no set_energy_limit): give the env the limit")
        self.governor = Governor(spec.robot, spec.law, spec.hard, spec.soft, governor_config)
        if governor_config.E_max != spec.E_max:  # one owner of E_max, the env's spec: it measures against it
            set_limit(governor_config.E_max)
        if sensor is not None and not callable(sensor):
            raise ConfigError(f"sensor must be a callable (q, qd) -> (q, qd) or None, got {sensor!r}")
        self.ticks_per_action = ticks_per_action
        self.nonfinite = nonfinite
        self._measured_state = base.measured_state  # read every tick: not through the wrapper stack each time
        self.sensor = sensor
        self._n = spec.robot.n

    @property
    def mode(self) -> str:
        return self.governor.config.mode

    def _check_action(self, action) -> tuple[np.ndarray | None, bool]:
        """The reference as floats, or ``None`` with a flag when a non-finite one is to be held."""
        array = check_action(action, (self._n,), require_finite=False)
        if all_finite(array):
            return array, False
        if self.nonfinite == "raise":
            raise InputError(f"action must be finite, got {array}")
        return None, True

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        if info["safety"]["hard_violation"] > 0:
            raise UnsafeStateError(
                f"the start state already violates {', '.join(info['safety']['violated'])} "
                f"(by {info['safety']['hard_violation']:.3g} of its limit): no reference can certify it"
            )
        if self.sensor is not None and hasattr(self.sensor, "reset"):
            self.sensor.reset()
        evaluation = self.governor.reset(*self._measure())
        start = GovernorResult(self.governor.v, evaluation.delta >= 0, False, 0.0, False, evaluation)
        info["cerg"] = start.as_info()
        return obs, info

    def _measure(self) -> tuple[np.ndarray, np.ndarray]:
        """The plant's joint state as the governor sees it (through ``sensor``)."""
        q, qd = self._measured_state()
        return (q, qd) if self.sensor is None else self.sensor(q, qd)

    def step(self, action):
        reference, nonfinite = self._check_action(action)
        total_reward, safeties = 0.0, []
        for _ in range(self.ticks_per_action):
            q, qd = self._measure()
            result = self.governor.step(q, qd, self.governor.v if nonfinite else reference)
            obs, reward, terminated, truncated, info = self.env.step(np.array(result.v))
            total_reward += float(reward)
            safeties.append(info["safety"])
            if terminated or truncated:
                break
        info["safety"] = merge_safety(safeties)
        info["cost"] = info["safety"]["cost"]  # the folded ticks' cost, as info["safety"] says
        info["cerg"] = result.as_info(nonfinite_action=nonfinite)
        return obs, total_reward, terminated, truncated, info


_PLUGINS_LOADED = False


def load_env_plugins(group: str = "gymnasium.envs") -> None:
    """Run every registration hook installed under the entry-point ``group`` (once per process).

    Gymnasium 1.x no longer loads these plugins itself; the package's tasks register through this group,
    so ``make`` finds them without this layer importing the task layer.
    """
    global _PLUGINS_LOADED
    if _PLUGINS_LOADED:
        return
    from importlib.metadata import entry_points

    for entry_point in entry_points(group=group):
        entry_point.load()()
    _PLUGINS_LOADED = True


def make(env_id: str, filter: str = "cerg", config: GovernorConfig | None = None,
         wrapper_kwargs: dict | None = None, observe_reference: bool = True, normalize_actions: bool = True,
         **env_kwargs) -> gym.Env:
    """The package's one env recipe: ``gymnasium.make(env_id, **env_kwargs)`` behind a ``CERGWrapper`` in mode
    ``filter`` (``"none"``: no filter, the reference goes straight to the controller), as an RL agent wants it
    by default, and as ``cerg-gym train`` and ``cerg-gym evaluate --model`` build it (a model moves between
    Python and the command line):

    * ``observe_reference=True``: the applied reference ``v`` appended to the observation
      (:class:`cerg_gym.observe.ObserveReference`): ``v`` is part of the closed loop's state, so without it
      the agent's problem is not Markov;
    * ``normalize_actions=True``: actions in ``[-1, 1]`` per joint, mapped affinely onto the joint range
      (:class:`cerg_gym.normalize.NormalizeActions`, outermost), SB3's convention (SAC squashes into it).

    ``observe_reference=False, normalize_actions=False`` give the filter alone: the action is the joint
    reference ``r`` [rad] and the observation the task's. ``cerg_gym.envs.policies.scripted_policy(env)``
    adapts a scripted policy to either. Task settings such as ``E_max`` go to the env, whose safety spec the
    wrapper then follows; ``wrapper_kwargs`` reach ``CERGWrapper`` (``ticks_per_action``, ``nonfinite``,
    ``sensor``).
    """
    if filter not in FILTERS:
        raise ConfigError(f"filter must be one of {FILTERS}, got {filter!r}")
    if env_id not in gym.registry:
        load_env_plugins()
    env = gym.make(env_id, **env_kwargs)
    if filter != "none":
        env = CERGWrapper(env, mode=filter, config=config, **(wrapper_kwargs or {}))
    if observe_reference:
        env = ObserveReference(env)
    if normalize_actions:
        env = NormalizeActions(env)
    return env
