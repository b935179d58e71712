"""Every documented bound of a parameter is checked at construction, with a message naming the value."""

from __future__ import annotations

import math

import pytest

from cerg_gym import (
    CERGError,
    ConfigError,
    EndEffectorPD,
    GovernorConfig,
    HalfSpace,
    JointPD,
    JointRange,
    PointRef,
    SafetySpec,
)

INVALID_CONFIGS = [
    ("mode", "safe"),
    ("E_max", 0.0),
    ("E_max", -1.0),
    ("E_max", math.inf),
    ("E_max", math.nan),
    ("kappa_h", 0.0),
    ("kappa_s", -2.0),
    ("kappa_E", 0.0),
    ("eta", 0.0),
    ("delta_s", 0.0),
    ("dt", 0.0),
    ("prediction_dt", -0.001),
    ("horizon", 0.0),
    ("prediction_dt", 2.0),  # longer than the horizon
    ("delta_h", 0.0),
    ("delta_h", 0.5),  # >= zeta
    ("zeta", 0.05),  # < delta_h
    ("max_backtracks", -1),
    ("max_backtracks", 1.5),
    ("terminal_closure", "yes"),
    ("kappa_h", "fast"),
    ("margin", -0.01),
    ("margin", 0.1),  # = delta_h: the steady state could never meet it
    ("margin", math.nan),
]


@pytest.mark.parametrize(("name", "value"), INVALID_CONFIGS)
def test_invalid_config_raises_naming_the_value(name, value):
    with pytest.raises(ConfigError) as error:
        GovernorConfig(**{name: value})
    assert name in str(error.value) or "zeta" in str(error.value)
    assert isinstance(error.value, CERGError) and isinstance(error.value, ValueError)


def test_defaults_are_valid_and_frozen():
    config = GovernorConfig()
    with pytest.raises(AttributeError):
        config.E_max = 3.0  # type: ignore[misc]
    assert config.prediction_steps == round(config.horizon / config.prediction_dt)


def test_governor_tick_must_be_a_whole_multiple_of_the_physics_step():
    assert GovernorConfig(dt=0.01).check_physics_step(0.001) == 10
    with pytest.raises(ConfigError, match="whole multiple"):
        GovernorConfig(dt=0.0105).check_physics_step(0.001)
    with pytest.raises(ConfigError, match="whole multiple"):
        GovernorConfig(dt=0.0005).check_physics_step(0.001)


@pytest.mark.parametrize(
    "build",
    [
        lambda: JointPD(kp=0.0, kd=1.0),
        lambda: JointPD(kp=[1.0, -1.0], kd=1.0),
        lambda: JointPD(kp=1.0, kd=math.nan),
        lambda: EndEffectorPD(point=PointRef("tool"), kp=-16.0, kd=10.0),
        lambda: EndEffectorPD(point=PointRef("tool"), kp=16.0, kd=0.0),
        lambda: HalfSpace(PointRef("tool"), normal=(0.0, 0.0, 0.0), offset=1.0),
        lambda: HalfSpace(PointRef("tool"), normal=(1.0, 0.0, 0.0), offset=math.inf),
        lambda: HalfSpace(PointRef("tool"), normal=(1.0, 0.0, 0.0), offset=1.0, scale=0.0),
        lambda: JointRange(scale=-1.0),
    ],
)
def test_invalid_laws_and_constraints_raise(build):
    with pytest.raises(ConfigError):
        build()


def test_safety_spec_checks_its_values(rr_robot, rr_joint_law):
    with pytest.raises(ConfigError, match="E_max"):
        SafetySpec(rr_robot, rr_joint_law, (), (), E_max=0.0, control_dt=0.01, physics_dt=0.001)
    with pytest.raises(ConfigError, match="control_dt"):
        SafetySpec(rr_robot, rr_joint_law, (), (), E_max=1.0, control_dt=0.0005, physics_dt=0.001)
    spec = SafetySpec(rr_robot, rr_joint_law, (), (), E_max=0.7, control_dt=0.01, physics_dt=0.001)
    assert spec.governor_config().E_max == 0.7
    with pytest.raises(ConfigError, match="whole multiple"):
        spec.governor_config(dt=0.0125)
