"""The wrapper's plumbing, on a stub env that echoes what it receives (no physics is claimed here)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from cerg_gym import CERGWrapper, ConfigError, GovernorConfig, InputError, JointPD, JointSpeed, SafetySpec
from cerg_gym.info import merge_safety, safety_info
from cerg_gym.observe import ObserveReference
from cerg_gym.envs.two_link import build_two_link_robot

ROBOT = build_two_link_robot()


def _safety(**overrides):
    measured = {"energy": 0.0, "energy_limit": 1.0, "in_contact": False, "contact_force": 0.0,
                "energy_in_contact": 0.0, "hard_violation": 0.0, "violated": ()}
    measured.update(overrides)
    return safety_info(**measured)


class EchoEnv(gym.Env):
    """Holds a fixed state; records every action it receives and echoes it in ``info``."""

    def __init__(self):
        self.action_space = gym.spaces.Box(ROBOT.q_lower, ROBOT.q_upper, dtype=np.float64)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float64)
        self.safety_spec = SafetySpec(ROBOT, JointPD(kp=16.0, kd=10.0), (JointSpeed(),), (), E_max=1.0,
                                      control_dt=0.01, physics_dt=0.001,
                                      governor_defaults={"horizon": 0.05, "prediction_dt": 0.005})
        self.q = np.array([0.3, -0.2])
        self.received: list[np.ndarray] = []

    def measured_state(self):
        return self.q.copy(), np.zeros(2)

    @property
    def applied_reference(self):
        return self.received[-1].copy() if self.received else self.q.copy()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.received.clear()
        return np.zeros(3), {"safety": _safety()}

    def step(self, action):
        self.received.append(np.array(action))
        return np.ones(3), 1.0, False, False, {"received": np.array(action), "safety": _safety(energy=len(self.received))}


def test_the_inner_env_receives_the_governors_reference_not_the_action():
    env = CERGWrapper(EchoEnv())
    _, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["cerg"]["v"], [0.3, -0.2])  # v restarts at the measured q
    action = np.array([1.5, 1.0])
    _, _, _, _, info = env.step(action)
    received = env.unwrapped.received[-1]
    np.testing.assert_array_equal(received, info["cerg"]["v"])
    assert not np.allclose(received, action)  # filtered: v moved only a small step towards r
    assert np.linalg.norm(received - [0.3, -0.2]) <= 0.01 * env.governor.config.kappa_h + 1e-12
    assert info["cerg"]["correction"] == pytest.approx(np.linalg.norm(received - action))
    for key in ("v", "delta", "delta_hard", "delta_soft", "delta_energy", "binding", "feasible", "correction"):
        assert key in info["cerg"]


def test_reset_restarts_v_at_the_measured_configuration():
    env = CERGWrapper(EchoEnv())
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.array([1.0, 1.0]))
    env.unwrapped.q = np.array([-0.7, 0.4])
    _, info = env.reset(seed=1)
    np.testing.assert_array_equal(info["cerg"]["v"], [-0.7, 0.4])
    np.testing.assert_array_equal(env.governor.v, [-0.7, 0.4])


def test_several_ticks_per_action_sum_rewards_and_keep_the_worst_safety():
    env = CERGWrapper(EchoEnv(), ticks_per_action=3)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.array([1.0, 1.0]))
    assert len(env.unwrapped.received) == 3
    assert reward == 3.0
    assert info["safety"]["energy"] == 3  # the largest of the three ticks


def test_observe_reference_appends_v():
    env = ObserveReference(CERGWrapper(EchoEnv()))
    assert env.observation_space.shape == (5,)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs[3:], [0.3, -0.2])
    obs, *_ = env.step(np.array([1.0, 1.0]))
    np.testing.assert_array_equal(obs[3:], env.unwrapped.received[-1])  # what the plant tracked
    np.testing.assert_array_equal(obs[3:], env.env.governor.v)  # the governor's certified v


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.zeros(3), r"shape \(2,\), got shape \(3,\)"),
        (np.zeros((2, 1)), r"got shape \(2, 1\)"),
        (np.array(["a", "b"]), "real numbers, got dtype <U1"),
        (np.array([1 + 1j, 0]), "real numbers, got dtype complex128"),
        (np.array([True, False]), "real numbers, got dtype bool"),
        (np.array([np.nan, 0.0]), r"must be finite, got \[nan  0.\]"),
        (np.array([np.inf, 0.0]), "must be finite"),
    ],
)
def test_bad_actions_raise_naming_what_was_received(action, message):
    env = CERGWrapper(EchoEnv())
    env.reset(seed=0)
    with pytest.raises(InputError, match=message):
        env.step(action)
    assert env.unwrapped.received == []  # nothing reached the plant


def test_nonfinite_actions_can_hold_the_last_certified_reference():
    env = CERGWrapper(EchoEnv(), nonfinite="hold")
    env.reset(seed=0)
    env.step(np.array([1.0, 1.0]))
    before = env.governor.v
    _, _, _, _, info = env.step(np.array([np.nan, 1.0]))
    assert info["cerg"]["nonfinite_action"] is True
    np.testing.assert_array_equal(env.unwrapped.received[-1], before)
    assert np.all(np.isfinite(env.unwrapped.received[-1]))


def test_out_of_range_references_are_clipped_and_the_clipping_shows():
    env = CERGWrapper(EchoEnv())
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([10.0, 0.0]))
    assert info["cerg"]["clipped"] is True
    assert info["cerg"]["correction"] > 9.0


def test_wrapper_construction_checks():
    with pytest.raises(ConfigError, match="publishes no safety_spec"):
        CERGWrapper(gym.make("CartPole-v1"))
    with pytest.raises(ConfigError, match="control step 0.01, got 0.02"):
        CERGWrapper(EchoEnv(), config=GovernorConfig(dt=0.02))
    with pytest.raises(ConfigError, match="ticks_per_action"):
        CERGWrapper(EchoEnv(), ticks_per_action=0)
    with pytest.raises(ConfigError, match="nonfinite"):
        CERGWrapper(EchoEnv(), nonfinite="pass")
    with pytest.raises(ConfigError, match="mode"):
        CERGWrapper(EchoEnv(), mode="safe")


def test_merge_safety_keeps_the_worst():
    merged = merge_safety([_safety(energy=1.0, violated=("a",)), _safety(in_contact=True, contact_force=3.0, violated=("b",))])
    assert merged["energy"] == 1.0 and merged["in_contact"] and merged["contact_force"] == 3.0
    assert merged["violated"] == ("a", "b")


# ---------------------------------------------------------------------------------------------- sensor
def test_a_sensor_delays_and_perturbs_what_the_governor_measures_not_the_plant():
    from cerg_gym.sensing import NoisyDelayedSensor

    sensor = NoisyDelayedSensor(noise_q=0.0, noise_qd=0.0, delay_ticks=2)
    states = [(np.array([float(k), 0.0]), np.zeros(2)) for k in range(5)]
    seen = [sensor(q, qd)[0][0] for q, qd in states]
    assert seen == [0.0, 0.0, 0.0, 1.0, 2.0]  # two ticks late, the first state until then
    sensor.reset()
    assert sensor(*states[4])[0][0] == 4.0  # a reset forgets the past

    noisy = NoisyDelayedSensor(noise_q=0.01, noise_qd=0.1, seed=3)
    q, qd = noisy(np.zeros(2), np.zeros(2))
    again = NoisyDelayedSensor(noise_q=0.01, noise_qd=0.1, seed=3)(np.zeros(2), np.zeros(2))
    np.testing.assert_array_equal(q, again[0])  # seeded
    assert 0 < np.abs(q).max() < 0.1 and 0 < np.abs(qd).max() < 1.0

    env = EchoEnv()
    seen = []

    def recording(q, qd):
        seen.append(np.array(q))
        return q + 0.01, qd

    wrapped = CERGWrapper(env, sensor=recording)
    _, info = wrapped.reset(seed=0)
    np.testing.assert_allclose(info["cerg"]["v"], env.q + 0.01)  # the governor started from what it sensed
    wrapped.step(env.q)
    assert len(seen) == 2 and np.allclose(seen[-1], env.q)  # the sensor read the plant's own state


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"noise_q": -0.1}, "noise_q"), ({"noise_qd": float("nan")}, "noise_qd"), ({"delay_ticks": 1.5}, "delay_ticks"),
    ({"delay_ticks": -1}, "delay_ticks"), ({"noise_q": True}, "noise_q"),
])
def test_a_sensor_refuses_values_outside_its_bounds(kwargs, match):
    from cerg_gym.sensing import NoisyDelayedSensor

    with pytest.raises(ConfigError, match=match):
        NoisyDelayedSensor(**kwargs)


def test_a_sensor_must_be_callable():
    with pytest.raises(ConfigError, match="sensor"):
        CERGWrapper(EchoEnv(), sensor=0.01)
