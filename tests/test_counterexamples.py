"""The counterexamples the optimizing adversary (``cerg-gym attack``) found against the governor before
the contact certification (docs/contact.md), kept as regression tests: each replayed recipe must keep
every guarantee.

Tolerances: no hard value more than 1e-6 over its limit, no contact step with
V > E_max (1 + 1e-3), no contact with anything but a declared soft surface.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cerg_gym.training import attack

CASES = json.loads((Path(__file__).with_name("attack_counterexamples.json")).read_text())["counterexamples"]
HARD = 1e-6
ENERGY = 1e-3


@pytest.mark.parametrize("case", CASES, ids=[case["name"] for case in CASES])
def test_each_counterexample_now_keeps_every_guarantee(case):
    measured = attack.replay(case["recipe"])
    assert measured["exception"] is None and not measured["nonfinite"] and not measured["unstable"]
    assert measured["max_hard_violation"] <= HARD, measured["hard_violation_kinds"]
    assert measured["max_energy_ratio_in_contact"] <= 1 + ENERGY
    assert measured["undeclared_contact_steps"] == 0, measured["undeclared_pairs"]
