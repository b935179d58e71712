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


def test_the_board_returns_at_most_a_few_percent_of_the_contact_limit():
    """MuJoCo's soft contacts are declared without stiffness (docs/contact.md, "What is not proven"): the
    ``certificate`` objective found the board giving back energy, ``V`` 1.9 % over the ``E_c`` that
    certified ``v`` (measured 1.0191). The guarantees still held; this keeps the breach of the premise
    from growing unseen (1.05 is a measured allowance for this recipe, not a bound), and a replay that no
    longer reaches 1 no longer tests it: then the recipe, or the contact model, has changed."""
    case = next(c for c in CASES if c["name"] == "wipe-board-returns-energy")
    measured = attack.replay(case["recipe"])
    assert 1.0 <= measured["max_certificate_ratio_in_contact"] <= 1.05
    assert measured["max_hard_value"] < 0
