"""Dynamic safety margins: *how fast* ``v`` may move (paper eqs. 10, 15, Theorem 1; ``docs/contact.md``).

:mod:`cerg_gym.margins.dsm` computes them readably, constraint by constraint; :mod:`cerg_gym.margins.fused`
computes the same numbers for a fixed constraint list under the JointPD law in one compiled call. Which one
a governor uses is chosen in :mod:`cerg_gym.backends`.
"""

from cerg_gym.margins.dsm import (
    Margin, compose, energy_capacity, energy_margin, sublevel_bounds, trajectory_margin,
)

__all__ = ["Margin", "compose", "energy_capacity", "energy_margin", "sublevel_bounds", "trajectory_margin"]
