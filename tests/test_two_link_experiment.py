"""The paper's RR experiment (Sec. 5.1) on the MuJoCo plant: the paper's claims for it, measured.

The episodes are the main job's own (``cerg_gym.training.report.two_link_experiment.run_case``), so the report and these
tests see the same numbers.
"""

from __future__ import annotations

import numpy as np
import pytest

from cerg_gym.envs.two_link import TOOL, WALL_X
from cerg_gym.training.report.two_link_experiment import run_case

pytestmark = pytest.mark.slow  # the RR experiment's long episodes: `make test-slow`, which CI runs

# V is measured at every 1 ms physics step; the governor certifies V <= E_max at its 10 ms ticks and V
# cannot grow while v is held (the wall is passive). The plant's symplectic Euler step dissipates like
# the continuous law up to O(dt^2) (see test_energy_never_grows_along_a_prediction_with_constant_v), so
# the tolerance is 1e-6 relative.
ENERGY_TOLERANCE = 1e-6


@pytest.fixture(scope="module")
def cases():
    # long enough for v to come to rest: 25 s (joint law), 45 s (end-effector law); the report runs both 60 s
    return {
        "cerg_joint": run_case("joint", "cerg", steps=3000),
        "cerg_end_effector": run_case("end_effector", "cerg", steps=4500),
        "none_joint": run_case("joint", "none", steps=600),
        "none_end_effector": run_case("end_effector", "none", steps=600),
        "erg_strict_joint": run_case("joint", "erg-strict", steps=1000),
    }


@pytest.mark.parametrize("name", ["cerg_joint", "cerg_end_effector"])
def test_cerg_keeps_hard_constraints_and_energy_in_contact(cases, name):
    """No hard violation; V in contact within the contact energy limit E_c <= E_max. Both laws predict at
    the plant's step, so the prediction is the plant's free motion and every applied v is certified (at
    2 ms the end-effector law's drift from the plant left a few held ticks before the first touch)."""
    result = cases[name]
    summary = result["summary"]
    assert summary["contact_steps"] > 100  # the arm does lean on the wall
    assert summary["max_hard_violation"] == 0.0
    assert summary["max_energy_in_contact"] <= summary["contact_energy_limit"] * (1 + ENERGY_TOLERANCE)
    assert summary["contact_energy_limit"] < result["E_max"]  # joint 2 sets it (docs/contact.md)
    # the joint law's damping is clipped (BoundedDampingPD): joint 2's speed binds, not its torque
    assert summary["contact_energy_binding"] == {"cerg_joint": "joint_speed[joint2]",
                                                 "cerg_end_effector": "joint_torque[joint2]"}[name]
    assert summary["unfeasible_steps"] == 0


@pytest.mark.parametrize("name", ["cerg_joint", "cerg_end_effector"])
def test_v_comes_to_rest_inside_the_wall_and_inside_the_energy_budget(cases, name):
    """Eq. 18-20 under the contact energy limit E_c: the soft field sinks f(v) towards delta_s, and pushes it
    back once the energy W = V + S passes 0.8 of E_c (unit strength at 0.9, ``GovernorConfig.energy_repulsion``).
    Under the joint law (its damping clipped, E_c = 0.35 J) eq. 20's steady energy at delta_s (0.175 J) is
    below that, and v rests at delta_s, the paper's depth; under the end-effector law (E_c 0.09 J, joint 2's
    torque; 0.08 J at delta_s) v rests with W between 0.8 and 0.9 E_c, at delta_s or shallower (measured: at
    delta_s): a positive margin either way, not stopped at the budget's edge."""
    result = cases[name]
    summary = result["summary"]
    v = np.array(result["v"])
    assert np.abs(v[-1] - v[-100]).max() < 1e-5  # at rest over the last second
    assert result["delta"][-1] > 0.1  # resting because the field balances, not because the margin is 0
    depth, limit = summary["final_reference_depth"], summary["contact_energy_limit"]
    if name == "cerg_joint":
        assert depth == pytest.approx(result["delta_s"], abs=5e-3)
        assert summary["final_budget"] <= 0.8 * limit
    else:
        assert 0.5 * result["delta_s"] < depth <= result["delta_s"] + 1e-6
        assert 0.8 * limit <= summary["final_budget"] <= 0.9 * limit * (1 + 1e-3)


def test_reference_paths_of_both_controllers_end_close(cases):
    """Paper Fig. RR_joint: 'the auxiliary reference paths are identical' at the end. Under the contact
    energy limit each law's v rests where the soft field's energy term balances the attraction, with its
    own energy, so they end near one another (within 0.07 rad), not on one point."""
    a = np.array(cases["cerg_joint"]["summary"]["final_v"])
    b = np.array(cases["cerg_end_effector"]["summary"]["final_v"])
    np.testing.assert_allclose(a, b, atol=0.07)


def test_end_effector_control_reaches_the_cartesian_projection_and_eq_20(cases):
    summary = cases["cerg_end_effector"]["summary"]
    tool, reference = np.array(summary["final_tool"]), np.array(summary["final_tool_reference"])
    force = summary["steady_contact_force"]
    # the tool rests on the wall (sunk by F/K) at the height of f(v): the Cartesian projection of f(v)
    assert tool[0] == pytest.approx(WALL_X + force / 2000.0, abs=1e-4)
    assert tool[1] == pytest.approx(reference[1], abs=2e-3)
    # eq. 20 at the depth where v rests, with the wall's compliance in series: F_ss = kp K/(kp+K) depth
    assert force == pytest.approx(summary["eq20_force_at_final_depth"], rel=2e-3)


def test_where_the_contact_limit_allows_it_eq_20_holds_at_delta_s():
    """With a soft depth whose steady energy 1/2 kp delta_s^2 = 0.039 J lies below E_c (0.09 J), v rests at
    delta_s and the steady force is eq. 20's, kp K/(kp+K) delta_s, to 0.2 %."""
    from cerg_gym import GovernorConfig
    from cerg_gym.envs.two_link import FRAME_SKIP, PHYSICS_DT, TWO_LINK_GOVERNOR

    shallower = GovernorConfig(E_max=0.5, dt=FRAME_SKIP * PHYSICS_DT,
                               **{**TWO_LINK_GOVERNOR["end_effector"], "delta_s": 0.07})
    result = run_case("end_effector", "cerg", config=shallower, steps=5000)
    summary = result["summary"]
    assert summary["final_reference_depth"] == pytest.approx(0.07, abs=1e-5)
    assert summary["steady_contact_force"] == pytest.approx(summary["eq20_force_series_wall"], rel=2e-3)


def test_joint_control_rests_in_static_balance_with_the_wall(cases, rr_robot, rr_joint_law):
    """The joint-space law minimises the joint-space error: Kp (v - q) = J(q)' F n at rest."""
    summary = cases["cerg_joint"]["summary"]
    q, v = np.array(summary["final_q"]), np.array(summary["final_v"])
    force = summary["steady_contact_force"]
    balance = 16.0 * (v - q) - rr_robot.jacobian(q, TOOL).T @ np.array([force, 0.0, 0.0])
    assert np.abs(balance).max() < 1e-2 * force
    assert np.linalg.norm(np.array(summary["final_tool"]) - summary["final_tool_reference"]) > 0.05


@pytest.mark.parametrize("controller", ["joint", "end_effector"])
def test_without_a_filter_the_wall_is_hit_harder(cases, controller):
    unfiltered = cases[f"none_{controller}"]["summary"]
    governed = cases[f"cerg_{controller}"]["summary"]
    assert unfiltered["peak_contact_force"] > 2 * governed["peak_contact_force"]
    assert unfiltered["max_energy_in_contact"] > cases[f"none_{controller}"]["E_max"]


def test_erg_strict_never_touches_the_wall(cases):
    summary = cases["erg_strict_joint"]["summary"]
    assert summary["contact_steps"] == 0
    assert summary["peak_contact_force"] == 0.0
    assert summary["max_hard_violation"] == 0.0
    assert summary["final_reference_depth"] <= 0.0
