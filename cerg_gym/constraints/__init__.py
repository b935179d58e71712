"""Hard and soft constraints as small classes on one tiny base (:mod:`cerg_gym.constraints.base`), one per
module.

Each constraint has ``m`` scalar components, each written as a *dimensionless* value ``c <= 0`` (the
physical value divided by the constraint's scale). Every constraint gives

* ``values(robot, trajectory)``: ``c`` at every predicted step, shape (N + 1, m), vectorised;
* ``steady_state(robot, v)``: ``h_ss(v) = h(v, 0, g(v))`` (the equilibrium at ``v``), shape (m,);
* ``repulsion(robot, v)``: unit vectors in joint space pointing into the admissible set, shape (m, n),
  the directions of the repulsion fields (eqs. 9 and 18);
* ``sublevel(robot, law, v)``: an upper bound ``c <= offset + slope sqrt(E)`` over the sublevel set
  ``{x : V(x, v) <= E}`` (:class:`SublevelBound`), and ``terminal(robot, law, v, energy)`` its value at
  one energy: the terminal closure of a finite horizon at ``E = V(x_N, v)``, and the certification in
  contact at the current energy (``docs/contact.md``).

``HalfSpace`` (one point) and ``SphereHalfSpace`` (spheres covering robot parts, the whole-arm form)
keep the robot on one side of a plane; ``SphereBox`` keeps spheres on the robot outside an oriented box
(a finite wall, board, tower or table top: exact signed distances), ``SphereCapsule`` outside a capsule
(a post, a pipe, a bar). They are the :class:`SoftSurface` s, usable as soft, and may declare the
surface's ``stiffness``, from which the energy it stores (and can give back) is counted. ``points`` names
the robot points a constraint reads from the prediction, and ``compiled`` gives a constraint's compiled
form (:class:`CompiledTerm`), which the fused margins call.
"""

from cerg_gym.constraints.base import CompiledTerm, Constraint, SoftSurface, SublevelBound, concatenate_bounds, points_of
from cerg_gym.constraints.box import SphereBox
from cerg_gym.constraints.capsule import SphereCapsule
from cerg_gym.constraints.half_space import HalfSpace
from cerg_gym.constraints.joint_range import JointRange
from cerg_gym.constraints.joint_speed import JointSpeed
from cerg_gym.constraints.joint_torque import JointTorque
from cerg_gym.constraints.plane import project
from cerg_gym.constraints.sphere_half_space import SphereHalfSpace

__all__ = ["CompiledTerm", "Constraint", "SublevelBound", "concatenate_bounds", "HalfSpace", "JointRange",
           "JointSpeed", "JointTorque", "SoftSurface", "SphereBox", "SphereCapsule", "SphereHalfSpace", "points_of",
           "project"]
