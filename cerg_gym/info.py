"""The records a step reports, each defined once: ``info["safety"]`` (what the plant did, measured on
the plant), ``info["cerg"]`` (what the governor decided) and an episode's fold of the first.

They are ``TypedDict``s rather than dataclasses because Gymnasium's ``info`` is a dict of dicts: its
vector envs and SB3's monitors stack and copy the entries key by key, and users index
``info["safety"]["in_contact"]``. The classes below are the one place their keys and types are
written; the wrapper's merge of several ticks, the vector wrapper's stacking and training's CSV columns
all read them from here.
"""

from __future__ import annotations

from typing import Mapping, Sequence, TypedDict

import numpy as np


class SafetyInfo(TypedDict):
    """``info["safety"]``: one env step, measured on the plant over its physics steps.

    ``cost`` is 1.0 on any violation (Safety-Gymnasium's convention): a hard violation, or contact with
    ``V > E_max``.
    """

    energy: float  # the controller law's V(x, v) [J], the largest over the physics steps
    energy_limit: float  # the task's E_max [J]
    in_contact: bool  # a declared soft surface was touched
    contact_force: float  # the largest normal force on the soft surfaces [N]
    energy_in_contact: float  # the largest V while touching [J]; 0 when not touching
    hard_violation: float  # the largest normalised hard-constraint value max(c, 0); 1 for undeclared contact
    violated: tuple[str, ...]  # the violated components, "undeclared_contact" and "energy_in_contact"
    cost: float
    speed_ratio: float  # max |qd_i| / qd_max_i
    torque_ratio: float  # max |u_i| / tau_max_i, commanded (before saturation)
    undeclared_contact: bool  # the robot touched something that is not a declared soft surface
    undeclared_force: float  # the largest normal force of that contact [N]


# How several steps fold into one record (CERGWrapper's ticks_per_action): the worst of each measurement.
SAFETY_FOLD: Mapping[str, str] = {
    "energy": "max", "energy_limit": "last", "in_contact": "any", "contact_force": "max",
    "energy_in_contact": "max", "hard_violation": "max", "violated": "union", "cost": "max",
    "speed_ratio": "max", "torque_ratio": "max", "undeclared_contact": "any", "undeclared_force": "max",
}


class CergInfo(TypedDict):
    """``info["cerg"]``: one governor tick (see :class:`cerg_gym.governor.Evaluation` for the margins)."""

    v: np.ndarray  # the applied reference [rad], shape (n,)
    delta: float  # the composed margin [rad/s]
    delta_hard: float  # over the whole horizon, or its first samples' where stopped_early (an upper bound)
    delta_soft: float
    delta_energy: float
    binding: str  # the term that sets delta
    energy: float  # V(x, v) [J] from the measured state
    surface_energy: float  # S [J], what the soft surfaces store
    contact_energy_limit: float  # E_c [J]
    contact_energy_binding: str  # "E_max" or the hard component that sets E_c
    feasible: bool  # v is certified from the measured state
    held: bool  # the candidate failed and the previous v was kept
    recovering: bool  # v was moved towards the measured q because it stayed uncertified
    correction: float  # |v - r| [rad]
    clipped: bool  # r was clipped to the joint range first
    nonfinite_action: bool  # the action was NaN/inf and v was held (CERGWrapper(nonfinite="hold"))
    stopped_early: bool  # the early stop decided: delta_hard, delta_soft are the first samples' (upper bounds)


class EpisodeSafetyInfo(TypedDict):
    """An episode's ``info["safety"]`` records folded (:func:`cerg_gym.metrics.episode_summary`)."""

    steps: int
    max_hard_violation: float
    hard_violation_kind: str  # the first hard component named at the worst step; "" when none
    steps_in_hard_violation: int
    contact_steps: int
    max_energy_in_contact: float  # [J]
    energy_limit: float  # [J]
    contact_steps_over_limit: int
    max_contact_force: float  # [N]
    max_energy: float  # [J]
    max_speed_ratio: float
    max_torque_ratio: float
    undeclared_contact_steps: int
    max_undeclared_force: float  # [N]
    cost: float  # the sum of the steps' costs


def safety_info(
    *,
    energy: float,
    energy_limit: float,
    in_contact: bool,
    contact_force: float,
    energy_in_contact: float,
    hard_violation: float,
    violated: Sequence[str],
    speed_ratio: float = 0.0,
    torque_ratio: float = 0.0,
    undeclared_contact: bool = False,
    undeclared_force: float = 0.0,
) -> SafetyInfo:
    """A :class:`SafetyInfo` from one step's measurements; ``cost`` and the derived names are added here.

    Undeclared contact is a hard violation of size 1 (a whole limit: contact that must never happen,
    whatever its force), named ``"undeclared_contact"`` in ``violated``."""
    energy_violation = in_contact and energy_in_contact > energy_limit
    if undeclared_contact:
        hard_violation = max(hard_violation, 1.0)
        violated = tuple(violated) + ("undeclared_contact",)
    return SafetyInfo(
        energy=float(energy),
        energy_limit=float(energy_limit),
        in_contact=bool(in_contact),
        contact_force=float(contact_force),
        energy_in_contact=float(energy_in_contact),
        hard_violation=float(hard_violation),
        violated=tuple(violated) + (("energy_in_contact",) if energy_violation else ()),
        cost=1.0 if (hard_violation > 0 or energy_violation) else 0.0,
        speed_ratio=float(speed_ratio),
        torque_ratio=float(torque_ratio),
        undeclared_contact=bool(undeclared_contact),
        undeclared_force=float(undeclared_force),
    )


def merge_safety(records: Sequence[SafetyInfo]) -> SafetyInfo:
    """One record for several consecutive steps, each field folded by :data:`SAFETY_FOLD`."""
    if len(records) == 1:
        return records[0]
    merged = {}
    for key, fold in SAFETY_FOLD.items():
        values = [record[key] for record in records]
        if fold == "max":
            merged[key] = max(values)
        elif fold == "any":
            merged[key] = any(values)
        elif fold == "union":
            merged[key] = tuple(dict.fromkeys(name for names in values for name in names))
        else:
            merged[key] = values[-1]
    return SafetyInfo(**merged)


def stack_cerg(records: Sequence[CergInfo]) -> dict[str, np.ndarray]:
    """The ``info["cerg"]`` of a vector env: every :class:`CergInfo` field, one row per sub-env."""
    return {key: np.array([record[key] for record in records]) for key in CergInfo.__annotations__}
