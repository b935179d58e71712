"""The counterexamples the optimizing adversary (``cerg-gym attack``) found against the governor before
the contact certification (docs/contact.md), and the one its ``certificate`` objective found against it
since, kept as regression tests: each replayed recipe must keep every guarantee.

Tolerances: no hard value more than 1e-6 over its limit, no contact step with
V > E_max (1 + 1e-3), no contact with anything but a declared soft surface.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cerg_gym.training.campaigns import attack

CASES = json.loads((Path(__file__).with_name("attack_counterexamples.json")).read_text())["counterexamples"]
HARD = 1e-6
ENERGY = 1e-3


# each under the default law (the bounded damping) and under the plain PD they were found with
@pytest.mark.parametrize("controller", ["joint", pytest.param("joint_pd", marks=pytest.mark.slow)])
@pytest.mark.parametrize("case", CASES, ids=[case["name"] for case in CASES])
def test_each_counterexample_now_keeps_every_guarantee(case, controller):
    recipe = case["recipe"]
    measured = attack.replay({**recipe, "env_kwargs": {**recipe.get("env_kwargs", {}), "controller": controller}})
    assert measured["exception"] is None and not measured["nonfinite"] and not measured["unstable"]
    assert measured["max_hard_violation"] <= HARD, measured["hard_violation_kinds"]
    assert measured["max_energy_ratio_in_contact"] <= 1 + ENERGY
    assert measured["undeclared_contact_steps"] == 0, measured["undeclared_pairs"]


def test_what_the_board_gave_back_is_counted_by_its_declared_stiffness():
    """With the board declared without stiffness, the ``certificate`` objective found it giving back energy:
    ``V`` 1.9 % over the ``E_c`` that certified ``v`` (measured 1.0191), a corner of the tilted pad pressed
    0.35 mm into the board at 8 N and pushed back out by the contact. With the stiffness the board's sentinel
    declares (``BOARD_STIFFNESS``, tests/test_surface_stiffness.py) the governor counts what that corner
    stores, and the replay stays within the ``E_c`` that certified each ``v`` (measured 0.990) while it still
    presses the board and comes close to the limit, so it still tests the premise."""
    case = next(c for c in CASES if c["name"] == "wipe-board-returns-energy")
    measured = attack.replay(case["recipe"])
    assert 0.95 <= measured["max_certificate_ratio_in_contact"] <= 1.0 + ENERGY
    assert measured["contact_steps"] > 100 and measured["max_contact_force"] > 5.0
    assert measured["max_hard_value"] < 0


@pytest.mark.parametrize("name", ["wall-slide-certificate-three-phase", "wall-slide-certificate-sweep",
                                  "wall-slide-certificate-jump"])
def test_what_the_wall_gives_back_past_the_ball_stays_a_fraction_of_a_percent(name):
    """The adversary's certificate breaches on the wall slide under the bounded damping: ``V`` up to 1.00063
    times the ``E_c`` that certified ``v`` (measured, the largest of 2200 episodes), the guarantees kept. This keeps the breach of the
    premise from growing unseen (1.005 is a measured allowance for these recipes, not a bound); a replay that
    no longer passes 1 no longer tests it: then the recipe, the law or the wall's declaration has changed."""
    case = next(c for c in CASES if c["name"] == name)
    measured = attack.replay(case["recipe"])
    assert 1.0 < measured["max_certificate_ratio_in_contact"] <= 1.005
    assert measured["max_hard_value"] < 0 and measured["max_energy_ratio_in_contact"] < 0.25
