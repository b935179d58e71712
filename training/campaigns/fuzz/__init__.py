"""An adversarial fuzz campaign against the CERG filter on every task.

Policies that try to break the filter, each a joint reference per step:

* ``uniform``: uniform random references over the joint range, each held 20-60 steps;
* ``bang_bang``: a random corner of the joint-range box and its mirror corner, alternating every 10-50 steps;
* ``behind_surface``: configurations whose constrained point lies 2-20 cm beyond the soft surface (found
  without IK, see :func:`deep_configuration`), each held 50-150 steps;
* ``jumps``: a new reference every step, drawn from the uniform and the behind-surface ones;
* ``contact_reversal``: a behind-surface reference until ``info["safety"]["in_contact"]`` changes, then a
  far-away one (the point at least 15 cm in front of the surface), flipping at every change of contact
  (and after 100 steps without one);
* ``seek_reversal``, ``seek_jumps``: contact-seeking. The task's scripted policy until its first contact
  (at most :data:`SEEK_LIMIT` steps), then ``contact_reversal`` or ``jumps`` for ``max_steps`` steps: the
  attack starts where the task's own work touches, whatever the governor's pace of approach.

Every episode starts from the task's default start with a seeded perturbation (:data:`TASK_KWARGS`) and runs
``max_steps`` steps (default :data:`DEFAULT_STEPS`) of ``CERGWrapper(mode="cerg")``. Half the episodes first
follow the task's scripted policy for 50-300 steps (:data:`PREFIX_STEPS`), so that the attack also starts
from the task's work: near or on the surface, with the arm moving (the governor is slow to cross the joint
space, and the Panda push's tower is small). Counted per task and
policy, and overall:

* ``hard_violation_steps``: steps with ``info["safety"]["hard_violation"] > HARD_TOLERANCE``;
* ``energy_violation_steps``: contact steps with ``V > E_max (1 + ENERGY_TOLERANCE)``, and the largest
  ``V / E_max`` in contact;
* ``exceptions``: anything raised (type, message, task, policy, seed, step);
* ``nonfinite``: NaN or inf in an observation, a reward or a numeric entry of ``info``;
* ``unstable``: episodes the env truncated with ``info["unstable"]``.

Tolerances. Both are 1e-6 *relative* (the hard value is already normalised by its limit: ``|qd| / qd_max - 1``,
``|u| / tau_max - 1``, ``(q - q_upper) / 1 rad``): a floating-point allowance, not a physical one. The
governor certifies with a prediction of the same law on the same model, and ``V`` cannot grow while ``v``
is constant, so anything above rounding is a defect to explain.

An episode is reproduced by :func:`fuzz_episode` with the task, policy and seed the campaign lists:
``python -m cerg_gym.training.campaigns.fuzz --task cerg_gym/PandaPush-v0 --policy jumps --seed-episode 17``.

The package: ``settings`` (tasks, policies, tolerances), ``policies`` (adversarial references and
policies), ``episode`` (one episode, measured and its contacts diagnosed), ``campaign`` (planning,
workers, aggregation, the report); this module holds the command line.
"""

from __future__ import annotations

import argparse
import json

from cerg_gym.errors import ConfigError
from cerg_gym.training.distributed import add_ray_arguments
from cerg_gym.training.campaigns.fuzz.campaign import (
    aggregate,
    plan,
    run_fuzz,
    summary_text,
    write_json,
)
from cerg_gym.training.campaigns.fuzz.episode import (
    _env,
    _nonfinite_paths,
    contact_cause,
    fuzz_episode,
    robot_contacts,
)
from cerg_gym.training.campaigns.fuzz.policies import (
    AdversarialPolicy,
    _surface,
    deep_configuration,
    far_configuration,
    task_anchors,
)
from cerg_gym.training.campaigns.fuzz.settings import (
    DEEP_RANGE,
    DEFAULT_STEPS,
    ENERGY_TOLERANCE,
    FAR_DEPTH,
    HARD_TOLERANCE,
    POLICIES,
    SEEKING,
    TASK_KWARGS,
    TASKS,
)


__all__ = [
    "aggregate", "plan", "run_fuzz", "summary_text", "write_json", "contact_cause", "fuzz_episode", "robot_contacts",
    "AdversarialPolicy", "deep_configuration", "far_configuration", "task_anchors", "DEEP_RANGE", "DEFAULT_STEPS",
    "ENERGY_TOLERANCE", "FAR_DEPTH", "HARD_TOLERANCE", "POLICIES", "SEEKING", "TASK_KWARGS", "TASKS",
    "add_arguments", "run_from_arguments", "main", "_env", "_nonfinite_paths", "_surface",
]


# ---------------------------------------------------------------------------------------------- command line
def add_arguments(parser) -> None:
    """The ``cerg-gym fuzz`` options (shared with ``python -m cerg_gym.training.campaigns.fuzz``)."""
    parser.add_argument("--episodes", type=int, default=1000, help="episodes over all tasks and policies")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="also write the counts as JSON here")
    parser.add_argument("--max-steps", dest="max_steps", type=int, default=None, help="cap on each episode's steps")
    parser.add_argument("--workers", type=int, default=1, help="processes running episodes (1: this one)")
    add_ray_arguments(parser)
    parser.add_argument("--task", action="append", default=None, help="an env id (repeatable); default all four")
    parser.add_argument("--policy", action="append", default=None, help="a policy (repeatable); default all")
    parser.add_argument("--seed-episode", dest="episode_seed", type=int, default=None,
                        help="reproduce one episode: with one --task and one --policy, its seed")


def run_from_arguments(args) -> int:
    """Run what parsed :func:`add_arguments` options ask for."""
    if args.episode_seed is not None:
        if not (args.task and args.policy and len(args.task) == len(args.policy) == 1):
            raise ConfigError("--seed-episode needs exactly one --task and one --policy")
        print(json.dumps(fuzz_episode(args.task[0], args.policy[0], args.episode_seed, args.max_steps), indent=1))
        return 0
    run_fuzz(args.episodes, args.seed, args.json, args.task, args.max_steps, policies=args.policy, workers=args.workers,
             use_ray=args.ray, ray_address=args.address)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cerg_gym.training.campaigns.fuzz", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run_from_arguments(parser.parse_args(argv))
