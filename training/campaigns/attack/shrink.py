"""Shrinking: a found recipe made small while it still shows what a predicate asks."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping

from cerg_gym.errors import ConfigError
from cerg_gym.training.campaigns.attack.episode import replay
from cerg_gym.training.campaigns.attack.programs import JumpProgram, SwitchProgram
from cerg_gym.training.campaigns.attack.recipe import Recipe


def shrink(recipe: Recipe | Mapping, holds: Callable[[dict], bool], env=None) -> tuple[Recipe, dict]:
    """A smaller recipe for which ``holds(measurements)`` is still true, and its measurements: greedy, one
    change at a time, each kept only if ``holds`` of its replay: fewer steps (bisection: the measurements
    are maxima and counts, so more steps never undo what fewer showed); no sensor noise or delay; prefix 0
    (or halved); a constant reference (``r2 = r1`` or ``r1 = r2``), else a three-phase or jump program as
    a plain switch or a single jump; zero delay; references rounded to 3, then 2 decimals; fewer steps
    again. Raises ``ConfigError`` if ``recipe`` itself does not hold."""
    recipe = recipe if isinstance(recipe, Recipe) else Recipe.from_dict(recipe)
    measured = replay(recipe, env)
    if not holds(measured):
        raise ConfigError("the recipe to shrink does not show what holds() asks for")

    def attempt(candidate: Recipe) -> bool:
        nonlocal recipe, measured
        outcome = replay(candidate, env)
        if holds(outcome):
            recipe, measured = candidate, outcome
            return True
        return False

    def fewer_steps() -> None:
        low = 1
        while low < recipe.steps:
            middle = (low + recipe.steps) // 2
            if not attempt(replace(recipe, steps=middle)):
                low = middle + 1

    replace = dataclasses.replace
    fewer_steps()
    if recipe.noise_q or recipe.noise_qd or recipe.delay_ticks:
        attempt(replace(recipe, noise_q=0.0, noise_qd=0.0, delay_ticks=0))
    while recipe.prefix and not attempt(replace(recipe, prefix=0)):
        if not attempt(replace(recipe, prefix=recipe.prefix // 2)):
            break
    program = recipe.program
    constant = [SwitchProgram(program.r1, program.r1), SwitchProgram(program.r2, program.r2)]
    if not any(attempt(replace(recipe, program=c)) for c in constant):
        if isinstance(program, SwitchProgram) and program.r3 is not None:
            attempt(replace(recipe, program=SwitchProgram(program.r1, program.r2, program.delay)))
        elif isinstance(program, JumpProgram) and program.repeats > 1:
            attempt(replace(recipe, program=replace(program, repeats=1)))
        program = recipe.program
        if isinstance(program, SwitchProgram) and program.delay:
            attempt(replace(recipe, program=replace(program, delay=0)))
    for digits in (3, 2):
        program = recipe.program
        rounded = {k: tuple(round(x, digits) for x in getattr(program, k)) for k in ("r1", "r2", "r3")
                   if getattr(program, k, None) is not None}
        attempt(replace(recipe, program=replace(program, **rounded)))
    fewer_steps()
    return recipe, measured
