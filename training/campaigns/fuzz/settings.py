"""The fuzz campaign's tasks, policies, tolerances and episode lengths."""

from __future__ import annotations

from collections.abc import Mapping

TASKS = ("cerg_gym/TwoLinkWall-v0", "cerg_gym/PandaWallSlide-v0", "cerg_gym/PandaWipe-v0", "cerg_gym/PandaPush-v0")
POLICIES = ("uniform", "bang_bang", "behind_surface", "jumps", "contact_reversal", "seek_reversal", "seek_jumps")
# the contact-seeking policies: (the scripted policy until first contact, then) this attack
SEEKING = {"seek_reversal": "contact_reversal", "seek_jumps": "jumps"}
SEEK_LIMIT = 3000  # [steps]: the scripted approach a contact-seeking episode waits for
# Start perturbations [rad] (each task's ``start_noise``): different starts per seed, all at rest inside the range.
TASK_KWARGS: Mapping[str, Mapping] = {
    "cerg_gym/TwoLinkWall-v0": {"start_noise": 0.2},
    "cerg_gym/PandaWallSlide-v0": {"start_noise": 0.1},
    "cerg_gym/PandaWipe-v0": {"start_noise": 0.1},
    "cerg_gym/PandaPush-v0": {"start_noise": 0.05},
}
DEFAULT_STEPS = 400  # env steps (4 s) per episode
PREFIX_STEPS = (50, 300)  # half the episodes follow the scripted policy this many steps first
HARD_TOLERANCE = 1e-6  # normalised (see the module docstring)
ENERGY_TOLERANCE = 1e-6  # relative to E_max
DEEP_RANGE = (0.02, 0.20)  # [m] beyond the soft surface
FAR_DEPTH = -0.15  # [m]: "far away" means at least this far in front of the surface
EXAMPLES_KEPT = 5  # reproducers kept per (task, policy, kind)



# A contact is the one the governor models when it lies within the tool's reach [m] of the surface's
# constrained point (the probe ball's 2 cm radius, the pusher's 1 cm; the eraser pad's half-diagonal, 6.5 cm)
# while that point is within SURFACE_SLACK [m] of the surface (a pad tilted onto its edge is not).
TOOL_REACH = {"cerg_gym/PandaWipe-v0": 0.07}
DEFAULT_TOOL_REACH = 0.03
SURFACE_SLACK = 0.005
AFTER_CONTACT_STEPS = 20  # a violation this many steps after a contact ended is put down to that contact
COUNTS = ("hard_violation_steps", "energy_violation_steps", "nonfinite")
