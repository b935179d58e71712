"""Property-based tests (hypothesis) of the governor's invariants on the RR arm (paper Secs. 3-4, Thm. 1).

Random states, references and governor configurations; the models are the task's own (Pinocchio from the
URDF the plant uses, the paper's joint PD law), with torque limits lowered to 30 / 8 N m so that the
steady-state torque constraint excludes part of the joint space (gravity reaches 41.7 and 7.4 N m with the
arm stretched out horizontally), and the soft wall ``p_x <= 1`` of the task.

The fast predictors (the default one, and MuJoCo's rollout) are built once per (kind, step, horizon) and
handed to every governor, so an example costs one or a few predictions; the reference predictor is the oracle. Runs are derandomised: the suite is deterministic.
"""

from __future__ import annotations

import math
from dataclasses import fields, replace
from functools import lru_cache

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from cerg_gym import ConfigError, GovernorConfig, HalfSpace, JointRange, JointSpeed, JointTorque, RobotModel
from cerg_gym.config import MODES, PREDICTORS
from cerg_gym.backends import make_predictor
from cerg_gym.governor import Evaluation, Governor
from cerg_gym.prediction import ReferencePredictor
from cerg_gym.envs.two_link import TOOL, URDF_PATH, WALL_X, two_link_law

ROBOT = RobotModel.from_urdf(URDF_PATH, tau_max=np.array([30.0, 8.0]))
LAW = two_link_law("joint")
WALL = HalfSpace(TOOL, normal=(1.0, 0.0, 0.0), offset=WALL_X, name="wall")
HARD = (JointRange(), JointSpeed(), JointTorque())
# (prediction step [s], horizon [s]) pairs the tests draw from
PREDICTIONS = ((0.002, 0.5), (0.001, 1.0), (0.005, 1.5))
PHYSICS_DT = 0.001  # [s], the plant of the invariance test
AGREEMENT = 1e-6  # [rad/s]: the native and the reference predictor agree far better than this

PROPERTY = settings(max_examples=25, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


@lru_cache(maxsize=None)
def native(kind: str, dt: float, horizon: float):
    """The fast predictor ``kind`` (``"auto"``: what a governor picks by default; ``"rollout"``: MuJoCo's)."""
    return make_predictor(ROBOT, LAW, GovernorConfig(prediction_dt=dt, horizon=horizon, predictor=kind), [TOOL])


@lru_cache(maxsize=None)
def oracle(dt: float, horizon: float) -> ReferencePredictor:
    return ReferencePredictor(ROBOT, LAW, dt, max(1, round(horizon / dt)), [TOOL])


@st.composite
def configs(draw, modes=MODES, closure=None):
    """A valid ``GovernorConfig`` and its prediction pair."""
    dt, horizon = draw(st.sampled_from(PREDICTIONS))
    zeta = draw(st.floats(0.1, 0.6))
    config = GovernorConfig(
        mode=draw(st.sampled_from(modes)),
        E_max=draw(st.floats(0.05, 3.0)),
        kappa_h=draw(st.floats(0.2, 5.0)),
        kappa_s=draw(st.floats(0.2, 5.0)),
        kappa_E=draw(st.floats(0.2, 5.0)),
        eta=draw(st.floats(0.01, 0.5)),
        zeta=zeta,
        delta_h=draw(st.floats(0.01, 0.9)) * zeta,
        delta_s=draw(st.floats(0.01, 0.2)),
        dt=0.01,
        prediction_dt=dt,
        horizon=horizon,
        terminal_closure=draw(st.booleans()) if closure is None else closure,
        max_backtracks=draw(st.integers(0, 4)),
        predictor=draw(st.sampled_from(("auto", "rollout"))),
        early_stop=False,  # these properties read the whole horizon's margins and samples (tests/test_early_stop.py)
    )
    return config


def governor(config: GovernorConfig) -> Governor:
    predictor = native(config.predictor, config.prediction_dt, config.horizon)
    return Governor(ROBOT, LAW, HARD, (WALL,), config, predictor=predictor)


joint_angles = st.floats(-2.8, 2.8)
joint_speeds = st.floats(-3.5, 3.5)  # the speed limit is 2.5 rad/s
states = st.tuples(st.tuples(joint_angles, joint_angles), st.tuples(joint_speeds, joint_speeds),
                   st.tuples(st.floats(-0.8, 0.8), st.floats(-0.8, 0.8)))


def worst_predicted(constraints, trajectory, v, closure: bool) -> float:
    """The largest value ``c`` of ``constraints`` over the predicted samples and, with the closure, the
    terminal bound over ``{V <= V(x_N, v)}``; NaN/inf count as violated (+inf)."""
    worst = -np.inf
    terminal_energy = LAW.energy(ROBOT, trajectory.q[-1], trajectory.qd[-1], v)
    for constraint in constraints:
        values = constraint.values(ROBOT, trajectory)
        worst = max(worst, float(np.max(values)) if np.all(np.isfinite(values)) else np.inf)
        if closure:
            terminal = constraint.terminal(ROBOT, LAW, v, terminal_energy)
            worst = max(worst, float(np.max(np.nan_to_num(terminal, nan=np.inf))))
    return worst


# ---------------------------------------------------------------------------------------------- margins
@PROPERTY
@given(config=configs(modes=("cerg",)), state=states)
def test_margin_signs_match_the_predicted_constraint_values(config, state):
    """``Delta_h > 0`` iff every predicted hard value and the terminal bound are < 0 (same for the soft
    wall), with the values from the *reference* predictor (an independent oracle of the native one)."""
    q, qd, offset = (np.array(x) for x in state)
    v = np.clip(q + offset, ROBOT.q_lower, ROBOT.q_upper)
    evaluation = governor(config).evaluate(q, qd, v)
    reference = oracle(config.prediction_dt, config.horizon).predict(q, qd, v)
    closure = config.terminal_closure
    for margin, constraints, kappa in ((evaluation.delta_hard, HARD, config.kappa_h),
                                       (evaluation.delta_soft, (WALL,), config.kappa_s)):
        worst = worst_predicted(constraints, reference, v, closure)
        if margin > AGREEMENT:
            assert worst < 0, (margin, worst)
        elif margin < -AGREEMENT:
            assert worst > 0, (margin, worst)
        # and the margin is exactly -kappa times the worst value of the governor's own prediction
        own = worst_predicted(constraints, evaluation.trajectory, v, closure)
        assert margin == pytest.approx(-kappa * own, rel=1e-9, abs=1e-12)


def contact_limit_by_bisection(constraints, v, ceiling, iterations=200) -> float:
    """The largest energy ``E <= ceiling`` [J] whose terminal bounds over ``{V <= E}`` keep every hard
    component ``<= 0``, by bisection on ``Constraint.terminal`` (an oracle of the closed form)."""
    def fits(energy):
        return all(np.all(c.terminal(ROBOT, LAW, v, energy) <= 0.0) for c in constraints)

    if fits(ceiling):
        return ceiling
    low, high = 0.0, ceiling
    if not fits(low):
        return 0.0
    for _ in range(iterations):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if fits(middle) else (low, middle)
    return low


@PROPERTY
@given(config=configs(), state=states)
def test_the_composition_of_every_mode(config, state):
    """``Delta = max(min(Delta_h, Delta_s), Delta_E)`` in ``cerg``, with ``Delta_E`` against the contact
    energy limit (``E_max``, or less where the hard limits' sublevel bound allows less); in ``erg`` the
    OR term is vacuous and the wall unknown; in ``erg-strict`` the wall is a hard constraint."""
    q, qd, offset = (np.array(x) for x in state)
    v = np.clip(q + offset, ROBOT.q_lower, ROBOT.q_upper)
    gov = governor(config)
    ev = gov.evaluate(q, qd, v)
    energy = LAW.energy(ROBOT, q, qd, v)
    assert ev.energy == pytest.approx(energy, rel=1e-12, abs=1e-15)
    hard_only = worst_predicted(HARD, ev.trajectory, v, config.terminal_closure)
    with_wall = worst_predicted(HARD + (WALL,), ev.trajectory, v, config.terminal_closure)
    if config.mode == "cerg":
        limit = contact_limit_by_bisection(gov.hard_constraints, v, config.E_max)
        assert ev.contact_energy_limit == pytest.approx(limit, rel=1e-9, abs=1e-12)
        if limit > 0:
            assert ev.delta_energy == pytest.approx(
                config.kappa_E * (ev.contact_energy_limit - energy) / ev.contact_energy_limit, rel=1e-9, abs=1e-9)
        else:
            assert ev.delta_energy == -np.inf
        assert ev.delta == max(min(ev.delta_hard, ev.delta_soft), ev.delta_energy)
        assert ev.delta_hard == pytest.approx(-config.kappa_h * hard_only, rel=1e-9, abs=1e-12)
        assert WALL in gov.active_soft and WALL not in gov.hard_constraints
    else:
        assert ev.delta_soft == math.inf and ev.delta_energy == math.inf
        assert ev.delta == ev.delta_hard
        assert gov.active_soft == ()
        expected = with_wall if config.mode == "erg-strict" else hard_only
        assert ev.delta_hard == pytest.approx(-config.kappa_h * expected, rel=1e-9, abs=1e-12)
        assert (WALL in gov.hard_constraints) == (config.mode == "erg-strict")
    term = {"hard": ev.delta_hard, "soft": ev.delta_soft, "energy": ev.delta_energy}[ev.binding.split(":")[0]]
    assert term == ev.delta  # the binding label names the term that sets Delta


# ---------------------------------------------------------------------------------------------- invariance
def steady_state_worst(gov: Governor, v: np.ndarray) -> float:
    return max(float(np.max(c.steady_state(ROBOT, v))) for c in gov.hard_constraints)


def simulate_tick(q, qd, v, dt):
    """The plant for one governor tick: the law, saturated at the torque limits, by symplectic Euler."""
    for _ in range(round(dt / PHYSICS_DT)):
        u = np.clip(LAW.torque(ROBOT, q, qd, v), -ROBOT.tau_max, ROBOT.tau_max)
        qd = qd + PHYSICS_DT * ROBOT.forward_dynamics(q, qd, u)
        q = q + PHYSICS_DT * qd
    return q, qd


@settings(max_examples=8, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(config=configs(closure=True), start=st.tuples(joint_angles, joint_angles), seed=st.integers(0, 2**31))
def test_v_never_leaves_the_steady_state_admissible_set(config, start, seed):
    """From an admissible equilibrium, 80 ticks towards random references (some beyond the wall, jumping
    every 8 ticks) keep every hard ``h_ss(v) <= 0``: the governor only moves ``v`` to certified values."""
    gov = governor(config)
    q = np.array(start)
    assume(steady_state_worst(gov, q) <= 0.0)
    qd = np.zeros(2)
    gov.reset(q, qd)
    rng = np.random.default_rng(seed)
    worst = -np.inf
    for tick in range(80):
        if tick % 8 == 0:
            r = rng.uniform(ROBOT.q_lower, ROBOT.q_upper)
        result = gov.step(q, qd, r)
        worst = max(worst, steady_state_worst(gov, result.v))
        assert worst <= 1e-12, (tick, result.v, worst)
        q, qd = simulate_tick(q, qd, result.v, config.dt)


# ---------------------------------------------------------------------------------------------- config bounds
POSITIVE = ("E_max", "kappa_h", "kappa_s", "kappa_E", "eta", "delta_s", "dt", "prediction_dt", "horizon")
not_a_number = st.one_of(st.text(max_size=3), st.none(), st.lists(st.floats(), max_size=2), st.complex_numbers())


@st.composite
def invalid_settings(draw):
    """A field name and a value outside its documented bounds (``GovernorConfig``'s docstring)."""
    name = draw(st.sampled_from([f.name for f in fields(GovernorConfig)]))
    if name in POSITIVE:
        value = draw(st.one_of(st.floats(max_value=0.0), st.sampled_from([math.nan, math.inf, -math.inf]),
                               not_a_number))
        if name == "prediction_dt" and draw(st.booleans()):  # or positive but longer than the horizon
            return {name: draw(st.floats(1.0001, 1e6))}  # the default horizon is 1 s
        return {name: value}
    if name == "zeta":  # zeta must exceed delta_h (0.1 by default)
        return {name: draw(st.one_of(st.floats(max_value=0.1), st.just(math.nan), not_a_number))}
    if name == "delta_h":  # in (0, zeta), zeta = 0.3 by default
        return {name: draw(st.one_of(st.floats(max_value=0.0), st.floats(min_value=0.3), st.just(math.nan),
                                     not_a_number))}
    if name == "margin":  # a robustness margin in [0, delta_h) (GovernorConfig.margin), delta_h = 0.1 by default
        return {name: draw(st.one_of(st.floats(max_value=-1e-9), st.floats(min_value=0.1), st.just(math.nan),
                                     not_a_number))}
    if name == "mode":
        return {name: draw(st.text(max_size=12).filter(lambda s: s not in MODES))}
    if name == "predictor":
        return {name: draw(st.text(max_size=12).filter(lambda s: s not in PREDICTORS))}
    if name == "max_backtracks":
        return {name: draw(st.one_of(st.integers(max_value=-1), st.floats(0.5, 10.5).filter(lambda x: x != int(x)),
                                     st.booleans(), st.text(max_size=2)))}
    if name == "energy_repulsion":  # in (0, 1)
        return {name: draw(st.one_of(st.floats(max_value=0.0), st.floats(min_value=1.0), st.just(math.nan),
                                     not_a_number))}
    if name == "recovery_ticks":
        return {name: draw(st.one_of(st.integers(max_value=0), st.floats(0.5, 10.5).filter(lambda x: x != int(x)),
                                     st.booleans(), st.text(max_size=2)))}
    assert name in ("terminal_closure", "early_stop")
    return {name: draw(st.one_of(st.integers(), st.floats(), st.text(max_size=3), st.none()))}


@settings(max_examples=300, deadline=None, derandomize=True)
@given(setting=invalid_settings())
def test_governor_config_rejects_every_value_outside_its_bounds(setting):
    (name, value), = setting.items()
    with pytest.raises(ConfigError) as error:
        GovernorConfig(**setting)
    assert name in str(error.value) or (name in ("zeta", "delta_h") and "zeta" in str(error.value))


@settings(max_examples=200, deadline=None, derandomize=True)
@given(config=configs())
def test_governor_config_accepts_values_inside_its_bounds(config):
    rebuilt = GovernorConfig(**{f.name: getattr(config, f.name) for f in fields(GovernorConfig)})
    assert rebuilt == config
    assert rebuilt.prediction_steps >= 1


@pytest.mark.parametrize("name", POSITIVE + ("zeta",))
def test_governor_config_rejects_bools_as_numbers(name):
    with pytest.raises(ConfigError, match=name):
        GovernorConfig(**{name: True})


# ---------------------------------------------------------------------------------------------- the early stop
@settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(config=configs(modes=("cerg",)), state=states, fraction=st.floats(0.0, 0.99))
def test_the_early_stop_changes_no_margin_but_the_prefix_ones(config, state, fraction):
    """On random configs (a robustness margin, with and without the closure, every gain) and states: the early
    stop's evaluation is the whole horizon's in every term but the prefix's ``delta_hard``, ``delta_soft``
    and samples, which bound the whole horizon's from above; where it stopped, energy set ``Delta``."""
    config = replace(config, predictor="auto", margin=fraction * config.delta_h)
    q, qd, offset = (np.array(x) for x in state)
    v = np.clip(q + offset, ROBOT.q_lower, ROBOT.q_upper)
    whole = governor(config).evaluate(q, qd, v)
    early = governor(replace(config, early_stop=True)).evaluate(q, qd, v)
    for field in fields(Evaluation):
        if field.name not in ("delta_hard", "delta_soft", "trajectory", "stopped_early"):
            ours, theirs = getattr(early, field.name), getattr(whole, field.name)
            assert ours == theirs or (ours != ours and theirs != theirs), (field.name, ours, theirs)
    assert not whole.stopped_early
    if early.stopped_early:
        assert early.delta == early.delta_energy and early.binding.startswith("energy")
        assert early.delta_hard >= whole.delta_hard and early.delta_soft >= whole.delta_soft
        assert len(early.trajectory.q) < len(whole.trajectory.q)
    else:
        assert (early.delta_hard, early.delta_soft) == (whole.delta_hard, whole.delta_soft)
