"""cerg-gym: the Compliant Explicit Reference Governor as a safety filter for robot arms in contact."""

from cerg_gym import rendering

# before anything below imports mujoco, which reads MUJOCO_GL once (cerg_gym.rendering)
rendering.BACKEND_NOTE = rendering.choose_gl_backend()

from cerg_gym.config import MODES, GovernorConfig
from cerg_gym.constraints import Constraint, HalfSpace, JointRange, JointSpeed, JointTorque, SphereBox, SphereCapsule, SphereHalfSpace
from cerg_gym.backends import Backends
from cerg_gym.bounded_damping import BoundedDampingPD
from cerg_gym.controllers import ControllerLaw, EndEffectorPD, GovernedLaw, JointPD
from cerg_gym.errors import CERGError, ConfigError, InputError, ModelError, UnsafeStateError
from cerg_gym.governor import Evaluation, Governor, GovernorResult
from cerg_gym.prediction import Predictor, ReferencePredictor, Trajectory
from cerg_gym.robot import PointRef, RobotModel
from cerg_gym.spec import SafetySpec
from cerg_gym.wrapper import CERGWrapper, make

__all__ = [
    "MODES", "GovernorConfig", "Constraint", "HalfSpace", "JointRange", "JointSpeed", "JointTorque", "SphereBox", "SphereCapsule",
    "SphereHalfSpace",
    "Backends", "BoundedDampingPD", "ControllerLaw", "EndEffectorPD", "GovernedLaw", "JointPD", "CERGError", "ConfigError", "InputError", "ModelError",
    "UnsafeStateError", "Evaluation", "Governor", "GovernorResult", "Predictor", "ReferencePredictor",
    "Trajectory", "PointRef", "RobotModel", "SafetySpec", "CERGWrapper", "make",
]
