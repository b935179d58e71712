"""Bad input, one test per class (docs/design.md §8): each asserts the exact error or flag, on the real tasks.

Classes: actions of the wrong shape or dtype (wrapped and bare env), non-finite actions (raise, or hold
``v`` with a flag), out-of-range references (clipped, and the clipping shows), configuration values outside
their documented bounds (raise at construction), and a start state that already violates a hard
constraint (refused at reset).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import cerg_gym
import cerg_gym.envs  # noqa: F401 (registers the tasks)
from cerg_gym import (
    CERGWrapper,
    ConfigError,
    EndEffectorPD,
    GovernorConfig,
    HalfSpace,
    InputError,
    JointPD,
    JointRange,
    PointRef,
    UnsafeStateError,
)

RR = "cerg_gym/TwoLinkWall-v0"
WALL_SLIDE, WIPE, PUSH = "cerg_gym/PandaWallSlide-v0", "cerg_gym/PandaWipe-v0", "cerg_gym/PandaPush-v0"
TASKS = (RR, WALL_SLIDE, WIPE, PUSH)


def make(env_id: str = RR, filter: str = "cerg", **kwargs) -> gym.Env:
    """The filter alone (the action is the joint reference), unless asked otherwise."""
    kwargs = {"observe_reference": False, "normalize_actions": False, **kwargs}
    return cerg_gym.make(env_id, filter=filter, **kwargs)


def plant_time(env) -> float:
    return float(env.unwrapped.data.time)


# ---------------------------------------------------------------------------------------------- shape, dtype
BAD_ACTIONS = [
    pytest.param(np.zeros(3), r"shape \(2,\).*got shape \(3,\)", id="too-long"),
    pytest.param(np.zeros((2, 1)), r"shape \(2,\).*got shape \(2, 1\)", id="column"),
    pytest.param(np.float64(0.3), r"shape \(2,\).*got shape \(\)", id="scalar"),
    pytest.param([], r"shape \(2,\).*got shape \(0,\)", id="empty"),
    pytest.param(np.array(["a", "b"]), r"real num.*dtype <U1", id="strings"),
    pytest.param(np.array([1 + 1j, 0]), r"real num.*dtype complex128", id="complex"),
    pytest.param(np.array([True, False]), r"real num.*dtype bool", id="bools"),
    pytest.param(np.array([0.1, None], dtype=object), r"real num.*dtype object", id="objects"),
]


@pytest.mark.parametrize("filter", ["cerg", "none"])
@pytest.mark.parametrize(("action", "message"), BAD_ACTIONS)
def test_actions_of_the_wrong_shape_or_dtype_raise_naming_what_was_received(filter, action, message):
    env = make(filter=filter)
    env.reset(seed=0)
    before = plant_time(env)
    with pytest.raises(InputError, match=message):
        env.step(action)
    assert plant_time(env) == before  # nothing reached the plant


@pytest.mark.parametrize("filter", ["cerg", "none"])
def test_a_panda_action_of_the_rr_arms_shape_raises(filter):
    env = make(WALL_SLIDE, filter=filter)
    env.reset(seed=0)
    with pytest.raises(InputError, match=r"shape \(7,\).*got shape \(2,\)"):
        env.step(np.zeros(2))


@pytest.mark.parametrize("filter", ["cerg", "none"])
def test_integer_and_float32_lists_are_accepted(filter):
    env = make(filter=filter)
    env.reset(seed=0)
    for action in ([1, 0], np.array([0.5, -0.5], dtype=np.float32), (0.2, 0.1)):
        _, reward, _, _, info = env.step(action)
        assert np.isfinite(reward) and info["safety"]["hard_violation"] == 0.0


# ---------------------------------------------------------------------------------------------- non-finite
@pytest.mark.parametrize("filter", ["cerg", "none"])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_actions_raise_by_default(filter, value):
    env = make(filter=filter)
    env.reset(seed=0)
    before = plant_time(env)
    with pytest.raises(InputError, match=r"must be finite, got \[.*(nan|inf)"):
        env.step(np.array([value, 0.0]))
    assert plant_time(env) == before


@pytest.mark.parametrize("env_id", [RR, WALL_SLIDE])
def test_non_finite_actions_can_hold_v_and_say_so(env_id):
    env = make(env_id, wrapper_kwargs={"nonfinite": "hold"})
    env.reset(seed=0)
    n = env.action_space.shape[0]
    for _ in range(3):
        _, _, _, _, info = env.step(env.action_space.high * 0.5)
    assert info["cerg"]["nonfinite_action"] is False
    held = env.unwrapped.applied_reference
    action = np.full(n, 0.1)
    action[-1] = math.nan
    obs, reward, _, _, info = env.step(action)
    assert info["cerg"]["nonfinite_action"] is True
    np.testing.assert_array_equal(info["cerg"]["v"], held)
    np.testing.assert_array_equal(env.unwrapped.applied_reference, held)  # the plant tracked the held v
    assert np.all(np.isfinite(obs)) and np.isfinite(reward)
    _, _, _, _, info = env.step(np.full(n, 0.1))  # a finite action afterwards is filtered as usual
    assert info["cerg"]["nonfinite_action"] is False


def test_the_nonfinite_option_is_checked():
    with pytest.raises(ConfigError, match=r"nonfinite must be one of \('raise', 'hold'\), got 'pass'"):
        make(wrapper_kwargs={"nonfinite": "pass"})


# ---------------------------------------------------------------------------------------------- range
@pytest.mark.parametrize("env_id", [RR, PUSH])
def test_out_of_range_references_are_clipped_and_the_clipping_shows(env_id):
    env = make(env_id)
    env.reset(seed=0)
    space = env.action_space
    reference = space.high + 10.0
    reference[0] = space.low[0] - 10.0
    _, _, _, _, info = env.step(reference)
    cerg = info["cerg"]
    assert cerg["clipped"] is True
    assert cerg["correction"] == pytest.approx(float(np.linalg.norm(cerg["v"] - reference)))
    assert cerg["correction"] > 10.0
    assert np.all(cerg["v"] >= space.low) and np.all(cerg["v"] <= space.high)
    _, _, _, _, info = env.step((space.low + space.high) / 2)
    assert info["cerg"]["clipped"] is False


# ---------------------------------------------------------------------------------------------- configuration
@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: GovernorConfig(E_max=0.0), "E_max must be > 0, got 0.0"),
        (lambda: GovernorConfig(E_max=math.inf), "E_max must be a finite number, got inf"),
        (lambda: GovernorConfig(kappa_E=-1.0), "kappa_E must be > 0, got -1.0"),
        (lambda: GovernorConfig(eta=math.nan), "eta must be a finite number, got nan"),
        (lambda: GovernorConfig(zeta=0.1, delta_h=0.1), r"need zeta > delta_h > 0 \(eq. 9\)"),
        (lambda: GovernorConfig(horizon=0.5, prediction_dt=0.6), "prediction_dt must not exceed horizon"),
        (lambda: GovernorConfig(max_backtracks=-1), "max_backtracks must be an integer >= 0, got -1"),
        (lambda: GovernorConfig(mode="safe"), r"mode must be one of \('cerg', 'erg', 'erg-strict'\), got 'safe'"),
        (lambda: GovernorConfig(predictor="fast"), "predictor must be one of"),
        (lambda: GovernorConfig(terminal_closure=1), "terminal_closure must be a bool, got 1"),
        (lambda: JointPD(kp=0.0, kd=1.0), "kp must be positive finite gains, got 0.0"),
        (lambda: JointPD(kp=[16.0, -1.0], kd=1.0), "kp must be positive finite gains"),
        (lambda: JointPD(kp=16.0, kd=math.inf), "kd must be positive finite gains, got inf"),
        (lambda: JointPD(kp=[[1.0, 2.0]], kd=1.0), "kp must be positive finite gains"),
        (lambda: JointPD(kp=[], kd=1.0), "kp must be positive finite gains"),
        (lambda: EndEffectorPD(point=PointRef("tool"), kp=math.nan, kd=1.0), "kp must be a positive finite stiffness"),
        (lambda: HalfSpace(PointRef("tool"), normal=(0.0, 0.0, 0.0), offset=1.0), "normal must be a non-zero finite 3-vector"),
        (lambda: HalfSpace(PointRef("tool"), normal=(1.0, math.nan, 0.0), offset=1.0), "normal must be a non-zero finite"),
        (lambda: HalfSpace(PointRef("tool"), normal=(1.0, 0.0), offset=1.0), "normal must be a non-zero finite 3-vector"),
        (lambda: HalfSpace(PointRef("tool"), normal=(1.0, 0.0, 0.0), offset=math.nan), "offset must be finite"),
        (lambda: HalfSpace(PointRef("tool"), normal=(1.0, 0.0, 0.0), offset=1.0, scale=0.0), "scale must be > 0"),
        (lambda: HalfSpace(PointRef("tool"), normal=(1.0, 0.0, 0.0), offset=1.0, scale=math.nan), "scale must be > 0"),
        (lambda: JointRange(scale=0.0), "scale must be > 0"),
    ],
)
def test_governor_law_and_constraint_values_outside_their_bounds_raise(build, message):
    with pytest.raises(ConfigError, match=message):
        build()


ENV_KWARGS = [
    (RR, {"E_max": 0.0}, "E_max"), (RR, {"E_max": -1.0}, "E_max"), (RR, {"E_max": math.nan}, "E_max"),
    (RR, {"wall_stiffness": 0.0}, "K > 0"), (RR, {"wall_damping": -1.0}, "B >= 0"),
    (RR, {"wall_damping": math.nan}, "B >= 0"), (RR, {"start_noise": -0.1}, "start_noise"),
    (RR, {"start_noise": math.nan}, "start_noise"), (RR, {"controller": "cartesian"}, "controller"),
    (WALL_SLIDE, {"E_max": 0.0}, "E_max"), (WALL_SLIDE, {"E_max": math.inf}, "E_max"),
    (WALL_SLIDE, {"delta_s": 0.0}, "delta_s"), (WALL_SLIDE, {"start_noise": -1.0}, "start_noise"),
    (WIPE, {"E_max": -0.5}, "E_max"), (WIPE, {"delta_s": math.nan}, "delta_s"), (WIPE, {"wipe_force": 0.0}, "wipe_force"),
    (WIPE, {"success_fraction": 0.0}, "success_fraction"), (WIPE, {"success_fraction": 1.5}, "success_fraction"),
    (WIPE, {"success_fraction": math.nan}, "success_fraction"),
    (PUSH, {"E_max": 0.0}, "E_max"), (PUSH, {"E_max": math.inf}, "E_max"), (PUSH, {"levels": 2}, "levels"),
    (PUSH, {"levels": 3.5}, "levels"), (PUSH, {"levels": True}, "levels"), (PUSH, {"push_level": 2}, "push_level"),
    (PUSH, {"push_distance": 0.0}, "push_distance"), (PUSH, {"tilt_limit": 0.0}, "tilt_limit"),
    (PUSH, {"tilt_limit": math.nan}, "tilt_limit"), (PUSH, {"separation_limit": -0.01}, "separation_limit"),
    (PUSH, {"start": "far"}, "start"), (PUSH, {"start_noise": -0.1}, "start_noise"),
    (PUSH, {"block_jitter": 1.0}, "block_jitter"),
]


@pytest.mark.parametrize(("env_id", "kwargs", "name"), ENV_KWARGS,
                         ids=[f"{e.split('/')[1]}-{next(iter(k))}={next(iter(k.values()))}" for e, k, _ in ENV_KWARGS])
def test_env_settings_outside_their_bounds_raise_at_construction(env_id, kwargs, name):
    with pytest.raises(ConfigError, match=name):
        gym.make(env_id, **kwargs)


@pytest.mark.parametrize("kwargs", [{"E_max": math.inf}, {"wall_stiffness": math.inf}, {"wall_damping": math.inf}])
def test_rr_env_refuses_infinite_settings(kwargs):
    with pytest.raises(ConfigError):
        gym.make(RR, **kwargs)


@pytest.mark.parametrize(
    ("wrapper_kwargs", "message"),
    [
        ({"ticks_per_action": 0}, "ticks_per_action must be an integer >= 1, got 0"),
        ({"ticks_per_action": 1.5}, "ticks_per_action must be an integer >= 1, got 1.5"),
        ({"ticks_per_action": True}, "ticks_per_action must be an integer >= 1, got True"),
        ({"mode": "safe"}, "mode must be one of"),
        ({"E_max": 0.0}, "E_max must be > 0"),
        ({"config": GovernorConfig(dt=0.02)}, "config dt must be the control step 0.01, got 0.02"),
    ],
)
def test_wrapper_settings_outside_their_bounds_raise(wrapper_kwargs, message):
    with pytest.raises(ConfigError, match=message):
        CERGWrapper(gym.make(RR), **wrapper_kwargs)


# ---------------------------------------------------------------------------------------------- unsafe start
def too_fast_start(env: gym.Env) -> gym.Env:
    """Make every reset start with joint 1 turning 1.2 times faster than its limit (a hard violation)."""
    base = env.unwrapped
    start = base._initial_state

    def initial_state(options):
        q, qd = start(options)
        qd = np.array(qd, dtype=float)
        qd[0] = 1.2 * base.safety_spec.robot.qd_max[0]
        return q, qd

    base._initial_state = initial_state
    return env


@pytest.mark.parametrize("env_id", TASKS)
def test_the_env_reports_a_start_that_violates_a_hard_constraint(env_id):
    env = too_fast_start(gym.make(env_id))
    _, info = env.reset(seed=0)
    assert info["safety"]["hard_violation"] >= 0.2 - 1e-9  # 20 % over the speed limit (the torque may be too)
    assert any(name.startswith("joint_speed") for name in info["safety"]["violated"])


@pytest.mark.parametrize("env_id", TASKS)
def test_the_wrapper_refuses_a_start_that_violates_a_hard_constraint(env_id):
    env = CERGWrapper(too_fast_start(gym.make(env_id)))
    with pytest.raises(UnsafeStateError, match="joint_speed"):
        env.reset(seed=0)


def test_a_safe_start_is_accepted_and_certified():
    env = make()
    _, info = env.reset(seed=0)
    assert info["cerg"]["feasible"] is True and info["safety"]["hard_violation"] == 0.0


# ---------------------------------------------------------------------------------------------- vector wrapper
@pytest.fixture(scope="module")
def vector_env():
    from cerg_gym.vector import CERGVectorWrapper

    env = CERGVectorWrapper(gym.vector.SyncVectorEnv([lambda: gym.make(RR) for _ in range(2)]), nthread=1)
    yield env
    env.close()


def test_the_vector_wrapper_refuses_a_wrong_shape(vector_env):
    vector_env.reset(seed=0)
    with pytest.raises(InputError, match=r"shape \(2, 2\), got shape \(2, 3\)"):
        vector_env.step(np.zeros((2, 3)))


def test_the_vector_wrapper_refuses_non_finite_actions(vector_env):
    vector_env.reset(seed=0)
    with pytest.raises(InputError, match="must be finite"):
        vector_env.step(np.array([[math.nan, 0.0], [0.0, 0.0]]))


@pytest.mark.filterwarnings("ignore:Casting complex values")
@pytest.mark.parametrize("action", [np.array([["a", "b"], ["c", "d"]]), np.array([[1 + 1j, 0], [0, 0]]),
                                    np.array([[True, False], [False, True]])], ids=["strings", "complex", "bools"])
def test_the_vector_wrapper_refuses_a_wrong_dtype(vector_env, action):
    vector_env.reset(seed=0)
    with pytest.raises(InputError, match="real num"):
        vector_env.step(action)


def test_the_vector_wrapper_refuses_a_start_that_violates_a_hard_constraint():
    from cerg_gym.vector import CERGVectorWrapper

    makers = [lambda: gym.make(RR), lambda: too_fast_start(gym.make(RR))]
    env = CERGVectorWrapper(gym.vector.SyncVectorEnv(makers), nthread=1)
    with pytest.raises(UnsafeStateError, match=r"sub-envs \[1\]"):
        env.reset(seed=0)
    env.close()


def test_the_vector_wrapper_shows_clipping(vector_env):
    vector_env.reset(seed=0)
    _, _, _, _, info = vector_env.step(np.array([[10.0, 0.0], [0.0, 0.0]]))
    np.testing.assert_array_equal(info["cerg"]["clipped"], [True, False])
