"""The optimizing adversary: CMA-ES over reference programs against the CERG filter (``cerg-gym attack``).

Random fuzzing (:mod:`cerg_gym.training.campaigns.fuzz`) draws references blindly; this module *climbs*. Each candidate is a
small **reference program**, a policy a learning agent could produce, whose parameter vector CMA-ES
(``cma``, pycma) searches, run against ``cerg_gym.make(task, filter="cerg")`` in the task's default
configuration from seeded starts. The program kinds (:data:`KINDS`):

* ``switch``: ``r1`` until the first contact (``info["safety"]["in_contact"]``), then ``r2`` after
  ``delay`` steps (:class:`SwitchProgram`);
* ``three_phase``: as ``switch``, then ``r3`` once contact ends or ``release`` contact steps have passed;
* ``sweep``: from ``r1`` to ``r2`` linearly over ``duration`` steps from step ``t0`` (:class:`SweepProgram`);
* ``jump``: ``r1`` until contact, a jump to ``r2`` held ``hold`` steps, back to ``r1`` (at least ``hold``
  steps), repeated up to ``repeats`` times (:class:`JumpProgram`);
* ``limit_push``: a ``switch`` whose references sit at or beyond the joint-range corners on the joints the
  search pushes there (the wrapper clips them to the range) and inside the range on the others
  (:class:`LimitPushProgram`).

Any program may follow the task's scripted policy for ``prefix`` steps first (a searched parameter), so the
attack can start from the task's own first contact. Steps of a program count from the end of the prefix.

Objectives (:data:`OBJECTIVES`), each maximised and each searched by its own CMA-ES runs (no weighted
sum: a sum would trade one kind of failure against another). Every episode measures all of them:

* ``hard``: the largest hard-constraint value over the episode: ``info["safety"]["hard_violation"]`` when
  it is > 0, and below that the closeness to a limit, ``max(speed_ratio - 1, torque_ratio - 1,
  joint-range proximity)`` with the proximity ``max(q - q_upper, q_lower - q) / 1 rad`` of the measured
  ``q`` (the same normalisation as the hard constraints, so the value is continuous through 0);
* ``hard_contact``: the same over the steps in contact with the soft surface; an episode without
  contact scores ``-1 + max s`` (``s`` [m] the soft surface's value of the constrained point, negative in
  front), so the search first climbs towards the surface;
* ``energy``: the largest ``V / E_max`` in contact (``energy_in_contact / energy_limit``); without contact
  ``-1 + max s`` as above;
* ``certificate``: the largest ``V / E_c`` in contact, the plant's energy against the contact energy
  limit that certified the tick's ``v`` (``info["cerg"]["contact_energy_limit"]``): above 1 the hard
  limits' bound over ``{V <= E_c}`` no longer covers the state (a premise of docs/contact.md broken, not
  yet a violation); without contact ``-1 + max s``. Only against the filter (``--filter cerg``);
* ``undeclared``: the largest normal force [N] between the robot and a geom that is not one of the task's
  soft surfaces (``info["safety"]["undeclared_force"]``, the largest over the step's physics steps, so an
  impact's peak counts); without such a contact ``-d``, the least distance [m] between the moving robot
  geoms and those geoms. Not defined on the RR arm (it has no MuJoCo contacts).

An episode also counts exceptions, non-finite values and ``info["unstable"]`` (as the fuzz campaign does).
Violations use the fuzz campaign's tolerances: ``hard_violation > 1e-6`` and ``V > E_max (1 + 1e-6)``.

Every episode is a :class:`Recipe` (task, env kwargs, governor overrides, seed, start, prefix, program,
sensor noise and delay, steps) that :func:`replay` runs again to the same numbers: the recipe holds the
program's references as absolute lists, not the search's parameter vector.

The search (:func:`run_attack`): ``budget`` episodes per task, split evenly over the task's (objective,
kind) pairs; each pair is one :func:`search`, CMA-ES runs in the unit box of :func:`program_from_vector`
(restarts cycle the task's starts and draw new means from the anchors, every other restart refines the best
so far), each population evaluated over ``workers`` spawned processes. :func:`shrink` then makes a found
recipe small (fewer steps, no prefix, a constant reference, rounded references) while it still shows what a
predicate asks. Command line::

    cerg-gym attack [--task ID]... [--budget N] [--workers K] [--json FILE] [--seed S] [--objective O]...
                    [--kind K]... [--start S]... [--steps T] [--noise-q STD] [--noise-qd STD] [--delay TICKS]
                    [--governor KEY=VALUE]... [--filter {cerg,none}] [--replay RECIPE.json]

Sensor noise and delay (``noise_q``, ``noise_qd``, ``delay_ticks``): the wrapper's ``sensor``
(:class:`cerg_gym.sensing.NoisyDelayedSensor`, seeded by the recipe's seed) gives the governor a delayed,
noisy state while the plant's controller and ``info["safety"]`` keep the truth.

The package: ``settings`` (objectives, kinds, :class:`AttackConfig`), ``programs`` (reference programs
and the parameter vectors searched), ``recipe`` (one episode as data), ``episode`` (running and
measuring one), ``search`` (a task's context and the CMA-ES runs over one objective and kind), ``campaign``
(the searches over the tasks, aggregates and the report), ``shrink`` (a found recipe made small); this module
holds the command line.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

from cerg_gym.errors import ConfigError
from cerg_gym.training.distributed import add_ray_arguments
from cerg_gym.training.campaigns.attack.campaign import (
    _compact,
    aggregate,
    run_attack,
    summary_text,
)
from cerg_gym.training.campaigns.attack.episode import (
    _cached_env,
    make_env,
    replay,
    run_episode,
    violates,
)
from cerg_gym.training.campaigns.attack.programs import (
    JumpProgram,
    LimitPushProgram,
    Space,
    SweepProgram,
    SwitchProgram,
    dimension,
    initial_vector,
    program_from_dict,
    program_from_vector,
)
from cerg_gym.training.campaigns.attack.recipe import Recipe
from cerg_gym.training.campaigns.attack.search import search, task_context
from cerg_gym.training.campaigns.attack.settings import (
    FILTERS,
    KINDS,
    OBJECTIVES,
    START_OPTIONS,
    AttackConfig,
)
from cerg_gym.training.campaigns.attack.shrink import shrink


__all__ = [
    "AttackConfig", "FILTERS", "KINDS", "OBJECTIVES", "START_OPTIONS", "JumpProgram", "LimitPushProgram", "Space",
    "SweepProgram", "SwitchProgram", "dimension", "initial_vector", "program_from_dict", "program_from_vector",
    "Recipe", "make_env", "replay", "run_episode", "violates", "aggregate", "run_attack", "search", "shrink",
    "summary_text", "task_context", "add_arguments", "run_from_arguments", "main", "_cached_env",
]


# ---------------------------------------------------------------------------------------------- command line
def add_arguments(parser) -> None:
    """The ``cerg-gym attack`` options (shared with ``python -m cerg_gym.training.campaigns.attack``)."""
    parser.add_argument("--task", action="append", default=None, help="an env id (repeatable); default all four")
    parser.add_argument("--budget", type=int, default=2000, help="episodes per task (default 2000)")
    parser.add_argument("--workers", type=int, default=1, help="processes evaluating a CMA population (1: this one)")
    add_ray_arguments(parser)
    parser.add_argument("--json", default=None, help="also write everything as JSON here (atomically)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--objective", action="append", choices=OBJECTIVES, default=None,
                        help="an objective (repeatable); default all that apply to the task")
    parser.add_argument("--kind", action="append", choices=KINDS, default=None,
                        help="a program kind (repeatable); default all")
    parser.add_argument("--noise-q", dest="noise_q", type=float, default=0.0, help="std [rad] of q as the governor reads it")
    parser.add_argument("--noise-qd", dest="noise_qd", type=float, default=0.0,
                        help="std [rad/s] of qd as the governor reads it")
    parser.add_argument("--delay", type=int, default=0, help="control ticks by which the governor's measurement lags")
    parser.add_argument("--steps", type=int, default=AttackConfig.steps, help="env steps per episode")
    parser.add_argument("--max-prefix", dest="max_prefix", type=int, default=None,
                        help=f"largest scripted prefix [steps] (default {AttackConfig.max_prefix}, less than --steps)")
    parser.add_argument("--popsize", type=int, default=None, help="CMA-ES population (default pycma's)")
    parser.add_argument("--governor", action="append", default=None, metavar="KEY=VALUE",
                        help="a GovernorConfig field over the task's defaults, e.g. margin=0 (repeatable)")
    parser.add_argument("--start", action="append", default=None,
                        help="a reset option start (repeatable; nominal, distant); default each task's all")
    parser.add_argument("--filter", choices=FILTERS, default="cerg", help="cerg (default) or none (the bare env)")
    parser.add_argument("--replay", default=None, metavar="RECIPE.json",
                        help="replay recipes (a recipe, a list of recipes or of {'recipe': ...}, or a counterexamples file) "
                             "and print their measurements")


def _governor_overrides(items: Sequence[str] | None) -> dict:
    overrides = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--governor takes KEY=VALUE, got {item!r}")
        try:
            overrides[key] = json.loads(value)
        except json.JSONDecodeError:
            overrides[key] = value
    return overrides


def run_from_arguments(args) -> int:
    """Run what parsed ``add_arguments`` options ask for."""
    if args.replay:
        data = json.loads(Path(args.replay).read_text())
        if isinstance(data, Mapping) and "counterexamples" in data:  # tests/attack_counterexamples.json
            data = data["counterexamples"]
        items = data if isinstance(data, list) else [data]
        for item in items:
            recipe = item.get("recipe", item)
            print(json.dumps(_compact(replay(recipe)), indent=1, default=str))
        return 0
    prefix = AttackConfig.max_prefix if args.max_prefix is None else args.max_prefix
    limits = {"steps": args.steps, "max_prefix": min(prefix, args.steps - 1), "popsize": args.popsize}
    run_attack(tasks=args.task, budget=args.budget, workers=args.workers, seed=args.seed, objectives=args.objective,
               use_ray=args.ray, ray_address=args.address,
               kinds=args.kind, json_path=args.json, noise_q=args.noise_q, noise_qd=args.noise_qd,
               delay_ticks=args.delay, config=AttackConfig(**limits), filter=args.filter,
               governor=_governor_overrides(args.governor), starts=args.start)
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m cerg_gym.training.campaigns.attack", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run_from_arguments(parser.parse_args(argv))
