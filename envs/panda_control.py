"""The Panda's controllers: the prestabilising joint PD + gravity the CERG governs, the governor settings
that fit it, and the tuned Cartesian impedance baseline the paper compares it with."""

from __future__ import annotations

import numpy as np

from cerg_gym.bounded_damping import BoundedDampingPD
from cerg_gym.controllers import JointPD
from cerg_gym.envs import panda_model as pm
from cerg_gym.errors import ConfigError
from cerg_gym.impedance import CartesianImpedance

# ---------------------------------------------------------------------------------------------- timing
PHYSICS_DT = pm.TIMESTEP  # [s], 0.001: the plant's step, and the governor's prediction step
FRAME_SKIP = 10  # physics steps per action: a 10 ms control step

# ---------------------------------------------------------------------------------------------- joint PD
# Franka Emika's joint impedance example (libfranka examples/joint_impedance_control.cpp):
# k_gains = {600, 600, 600, 600, 250, 150, 50} N m/rad, d_gains = {50, 50, 50, 20, 20, 20, 10} N m s/rad,
# except joint 4's damping, 50 instead of 20. Linearised loop M qdd + Kd qd + Kp q = 0 with the 0.1 kg m^2
# armature, over Q_HOME and 300 seeded configurations in the joint range: with Franka's 20 the least damped
# mode has damping ratio 0.40 (0.50 at Q_HOME, a 16 % overshoot); with 50 it is 0.47 (0.70 at Q_HOME). The
# diagonal damping ratios Kd / (2 sqrt(Kp M_ii)) over 400 configurations are 0.5-2.4 on joints 1-4 and
# 1.6-2.2 on joints 5-7. The slowest pole is 5.3 1/s (a 0.19 s time constant, joint 7); the largest
# eigenvalue of M^-1 Kd is 432 1/s and of sqrt(M^-1 Kp) 72 rad/s, so semi-implicit Euler is stable for
# steps below 2 / 432 s = 4.6 ms.
PANDA_KP = (600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0)  # [N m/rad]
PANDA_KD = (50.0, 50.0, 50.0, 50.0, 20.0, 20.0, 10.0)  # [N m s/rad]
# Governor settings shared by the Panda tasks. The prediction runs at the plant's own step, 1 ms: with the
# same symplectic Euler at the same step it reproduces the plant's free motion sample for sample (and MuJoCo
# detects contact at those very states), which the certification of free motion rests on (docs/contact.md,
# A5). At 2 ms (stable up to 4 ms: spectral radius 0.990 at 2 ms) the predicted tool path strayed up to
# about a millimetre from the plant's, enough for the adversary to graze the board with twice the contact
# energy limit while the prediction had shown no contact. A 0.6 s horizon covers three time constants of
# the slowest pole (joint 7, 0.19 s); the terminal closure bounds the rest (on the scripted wall slide a
# 1 s horizon changed nothing: first contact and success on the same steps).
PANDA_GOVERNOR_DEFAULTS = {"horizon": 0.6, "prediction_dt": PHYSICS_DT}

# The bounded damping (BoundedDampingPD, docs/contact.md "The bounded-damping law"): the joint speed [rad/s]
# above which each joint's damping torque stays at kd_i w_i. The damping's worst case over {V <= E} sets the
# contact energy limit of the plain PD (joint 6: kd = 20 N m s/rad against 12 N m, E_c about 11 mJ); clipped,
# the torque headroom left by g and the spring is the limit.
PANDA_DAMPING_SPEED = (0.5, 0.5, 0.5, 0.5, 0.1, 0.1, 0.5)

CONTROLLERS = ("joint", "joint_pd", "cartesian_impedance")


def panda_joint_pd() -> JointPD:
    """The Panda's plain joint PD + gravity with :data:`PANDA_KP`, :data:`PANDA_KD` (``controller="joint_pd"``)."""
    return JointPD(kp=PANDA_KP, kd=PANDA_KD)


def panda_bounded_damping() -> BoundedDampingPD:
    """The Panda's prestabilising law (``controller="joint"``, the default): :func:`panda_joint_pd` with its
    damping clipped at :data:`PANDA_DAMPING_SPEED`."""
    return BoundedDampingPD(kp=PANDA_KP, kd=PANDA_KD, damping_speed=PANDA_DAMPING_SPEED)




# ---------------------------------------------------------------------------------------------- impedance
# The Cartesian impedance baseline's damping is set from the arm's apparent inertia at the tool frames of
# the three tasks (task-space inertia (J M^-1 J')^-1 of the 6-D frame Jacobian, armature included, at the
# tasks' starts and contact poses): translational eigenvalues 5-9 kg (two axes) and 12-16 kg (roughly along
# the forearm), rotational 0.06-0.1 kg m^2 (about the flange axis, mostly joint 7's armature), 0.4-0.9 and
# 1-5 kg m^2; the joint-space inertia of joints 1-4 (which the null space moves) is 0.5-2.7 kg m^2.
# Franka's example (franka_ros cartesian_impedance_example_controller) damps with 2 sqrt(k), i.e. for a
# unit inertia; here the damping is critical (times a ratio) for the representative values below, so the
# two lighter translational axes get the stated ratio and the heaviest about 0.6 of it.
IMPEDANCE_MASS = 6.0  # [kg], translational
IMPEDANCE_INERTIA = 0.5  # [kg m^2], rotational (the joint-7 axis is overdamped, the heaviest ~0.3-0.7)
NULLSPACE_INERTIA = 1.0  # [kg m^2]
# Null-space posture spring [N m/rad]: holds the elbow (the one redundant direction) near the reference's
# posture without driving the arm; Franka's example defaults to 0.5. With 10 (cerg_gym's default) the
# wall task's scripted start, 90 degrees of joint 1 from its reference, exceeded joint 1's speed limit
# (1.12 times it at 150 N/m), with 2 it stayed at 0.71 of the limits.
NULLSPACE_STIFFNESS = 2.0


def critical_damping(stiffness: float, inertia: float, ratio: float = 1.0) -> float:
    """Damping ``2 ratio sqrt(stiffness inertia)`` of a spring on an inertia: [N s/m] for a stiffness
    [N/m] on a mass [kg], [N m s/rad] for [N m/rad] on [kg m^2]. Franka's cartesian impedance example
    uses ``2 sqrt(stiffness)``, i.e. a unit inertia."""
    if not (stiffness > 0 and inertia > 0 and ratio > 0):
        raise ConfigError(f"critical_damping needs positive stiffness, inertia and ratio, got "
                          f"{stiffness!r}, {inertia!r}, {ratio!r}")
    return float(2.0 * ratio * np.sqrt(stiffness * inertia))


def cartesian_impedance(
    frame: str,
    translational_stiffness: float,
    rotational_stiffness: float,
    *,
    translational_ratio: float = 1.0,
    rotational_ratio: float = 1.0,
) -> CartesianImpedance:
    """The impedance baseline on ``frame`` with stiffness [N/m] and [N m/rad] and damping
    :func:`critical_damping` times ``translational_ratio`` / ``rotational_ratio`` on
    :data:`IMPEDANCE_MASS` / :data:`IMPEDANCE_INERTIA`; null space :data:`NULLSPACE_STIFFNESS`, critically
    damped on :data:`NULLSPACE_INERTIA`."""
    return CartesianImpedance(
        frame=frame,
        translational_stiffness=float(translational_stiffness),
        rotational_stiffness=float(rotational_stiffness),
        translational_damping=critical_damping(translational_stiffness, IMPEDANCE_MASS, translational_ratio),
        rotational_damping=critical_damping(rotational_stiffness, IMPEDANCE_INERTIA, rotational_ratio),
        nullspace_stiffness=NULLSPACE_STIFFNESS,
        nullspace_damping=critical_damping(NULLSPACE_STIFFNESS, NULLSPACE_INERTIA),
    )
