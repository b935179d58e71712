"""The paper's RR experiment (Sec. 5.1) on the MuJoCo plant: the claims of issue 2, measured.

The episodes are the main job's own (``training.two_link_experiment.run_case``), so the report and these
tests see the same numbers.
"""

from __future__ import annotations

import numpy as np
import pytest

from envs.two_link import TOOL, WALL_X
from training.two_link_experiment import run_case

# V is measured at every 1 ms physics step; the governor certifies V <= E_max at its 10 ms ticks and V
# cannot grow while v is held (the wall is passive). The plant's symplectic Euler step dissipates like
# the continuous law up to O(dt^2) (see test_energy_never_grows_along_a_prediction_with_constant_v), so
# the tolerance is 1e-6 relative.
ENERGY_TOLERANCE = 1e-6


@pytest.fixture(scope="module")
def cases():
    return {
        "cerg_joint": run_case("joint", "cerg"),
        "cerg_end_effector": run_case("end_effector", "cerg"),
        "none_joint": run_case("joint", "none", steps=600),
        "none_end_effector": run_case("end_effector", "none", steps=600),
        "erg_strict_joint": run_case("joint", "erg-strict", steps=1000),
    }


@pytest.mark.parametrize("name", ["cerg_joint", "cerg_end_effector"])
def test_cerg_keeps_hard_constraints_and_energy_in_contact(cases, name):
    result = cases[name]
    summary = result["summary"]
    assert summary["contact_steps"] > 100  # the arm does lean on the wall
    assert summary["max_hard_violation"] == 0.0
    assert summary["max_energy_in_contact"] <= result["E_max"] * (1 + ENERGY_TOLERANCE)
    assert summary["unfeasible_steps"] == 0


@pytest.mark.parametrize("name", ["cerg_joint", "cerg_end_effector"])
def test_v_converges_to_depth_delta_s_in_the_wall(cases, name):
    result = cases[name]
    v = np.array(result["v"])
    assert np.abs(v[-1] - v[-100]).max() < 1e-5  # at rest over the last second
    # the soft field holds f(v) at depth delta_s (E_max above the steady-state energy)
    assert result["summary"]["final_reference_depth"] == pytest.approx(result["delta_s"], abs=1e-6)


def test_reference_paths_of_both_controllers_coincide(cases):
    """Paper Fig. RR_joint: 'the auxiliary reference paths are identical' at the end."""
    a = np.array(cases["cerg_joint"]["summary"]["final_v"])
    b = np.array(cases["cerg_end_effector"]["summary"]["final_v"])
    np.testing.assert_allclose(a, b, atol=1e-3)


def test_end_effector_control_reaches_the_cartesian_projection_and_eq_20(cases):
    summary = cases["cerg_end_effector"]["summary"]
    tool, reference = np.array(summary["final_tool"]), np.array(summary["final_tool_reference"])
    force = summary["steady_contact_force"]
    # the tool rests on the wall (sunk by F/K) at the height of f(v): the Cartesian projection of f(v)
    assert tool[0] == pytest.approx(WALL_X + force / 2000.0, abs=1e-4)
    assert tool[1] == pytest.approx(reference[1], abs=2e-3)
    # eq. 20, F_ss = kp delta_s (the task's robustness margin leaves v at rest 0.5 % deeper; see below)
    assert force == pytest.approx(summary["eq20_force_series_wall"], rel=0.01)
    assert force == pytest.approx(summary["eq20_force"], rel=0.01)


def test_the_papers_governor_meets_eq_20_with_the_wall_in_series():
    """Without the robustness margin (the paper's governor), eq. 20 holds to 0.2 % once the wall's own
    compliance is put in series."""
    from cerg_gym import GovernorConfig
    from envs.two_link import CONTROL_DT, TWO_LINK_GOVERNOR

    paper = GovernorConfig(E_max=0.5, dt=CONTROL_DT, **{**TWO_LINK_GOVERNOR["end_effector"], "margin": 0.0})
    summary = run_case("end_effector", "cerg", config=paper)["summary"]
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
