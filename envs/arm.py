"""Bring your own arm: any URDF (or MJCF) arm as a MuJoCo plant and a Pinocchio model that describe one robot.

What the Panda tasks do for the Panda, for an arm of yours (README, "Bring your own arm"):

* :func:`package_file` finds a file an installed distribution ships (``example-robot-data``'s robots, say),
  so a script runs from any directory;
* :func:`mujoco_readable_urdf` writes a cached copy of a URDF that MuJoCo can read: ``package://`` mesh
  paths made absolute, visual meshes MuJoCo cannot load (COLLADA) pointed at the collision mesh of the same
  name or dropped;
* :func:`arm_plant_spec` is the plant of the bare arm, ready for a scene: every URDF link a body of its name
  (the governor's frames), torque motors saturating at the torque limits, the armature the governor's model
  gets too, no joint damping or friction (Pinocchio's dynamics have none), robot geoms that never collide
  with each other, a 1 ms semi-implicit Euler step;
* :func:`check_plant` compares a compiled plant with the governor's :class:`~cerg_gym.robot.RobotModel` and
  raises :class:`~cerg_gym.errors.ModelError` naming every difference (armature, joint ranges, torque
  limits, link masses, ``M(q)``, ``g(q)`` and body positions at seeded configurations); every task runs it
  when it is built;
* :func:`check_declarations` samples configurations through the joint range and lists each contact the
  plant finds that the task's constraints do not see (a wrist on a wall guarded only at the tool, a floor
  nobody declared); a task outside this package runs it when it is built and warns
  (:class:`DeclarationWarning`).

The whole-arm cover for sentinels and forbidden regions is :func:`cerg_gym.envs.cover.sphere_cover`.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import os
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Sequence

import mujoco
import numpy as np

from cerg_gym.errors import ModelError
from cerg_gym.robot import RobotModel

# Collision bits of the robot's geoms: MuJoCo makes a pair collide when (contype1 & conaffinity2) or
# (contype2 & conaffinity1) is non-zero. Robot geoms have type bit 2 and affinity bit 1, so two robot geoms
# never collide with each other, while a scene geom with MuJoCo's defaults (1, 1) collides with the robot.
ROBOT_CONTYPE = 2
ROBOT_CONAFFINITY = 1
TIMESTEP = 0.001  # plant integration step [s]
# Mesh formats MuJoCo reads; a visual mesh in any other (COLLADA .dae) is replaced by its collision mesh.
MUJOCO_MESHES = (".stl", ".obj", ".msh")
_REWRITE_VERSION = "1"

# plant against model: relative tolerance on M(q), g(q) and masses, absolute [m] on positions
PLANT_RTOL = 1e-8
PLANT_POSITION_TOL = 1e-9


class DeclarationWarning(UserWarning):
    """A contact the plant can make that no constraint of the task sees (:func:`check_declarations`)."""


# ---------------------------------------------------------------------------------------------- files
def package_file(distribution: str, relative: str) -> Path:
    """The file ``relative`` (e.g. ``"robots/ur_description/urdf/ur5_robot.urdf"``) shipped by the installed
    ``distribution``, found through its installed-file list (cmeel packages such as ``example-robot-data``
    install their data under ``cmeel.prefix/share/<distribution>``). Raises :class:`ModelError` naming both."""
    try:
        dist = importlib.metadata.distribution(distribution)
    except importlib.metadata.PackageNotFoundError as error:
        raise ModelError(f"the distribution {distribution!r} is not installed (pip install {distribution})") from error
    for entry in dist.files or ():
        if entry.as_posix().endswith(relative):
            path = Path(dist.locate_file(entry)).resolve()
            if path.is_file():
                return path
    raise ModelError(f"the distribution {distribution!r} ships no file ending in {relative!r}")


def cache_dir() -> Path:
    """A writable cache directory: $CERG_GYM_CACHE_DIR, else the user cache, else the temp dir."""
    candidates = []
    if os.environ.get("CERG_GYM_CACHE_DIR"):
        candidates.append(Path(os.environ["CERG_GYM_CACHE_DIR"]))
    xdg = os.environ.get("XDG_CACHE_HOME")
    candidates.append((Path(xdg) if xdg else Path.home() / ".cache") / "cerg-gym")
    candidates.append(Path(tempfile.gettempdir()) / f"cerg-gym-{os.getuid() if hasattr(os, 'getuid') else 'user'}")
    for directory in candidates:
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(directory, os.W_OK):
            return directory
    raise ModelError(f"no writable cache directory among {[str(c) for c in candidates]}")


def write_cached(target: Path, content: bytes) -> Path:
    """Write ``content`` to the cache file ``target`` atomically (a temporary file in the same directory,
    then ``os.replace``), so concurrent processes never read a partial file; returns ``target``. Raises
    :class:`ModelError` naming the file when it cannot be written."""
    handle = tempfile.NamedTemporaryFile(dir=target.parent, prefix=f".{target.stem}_", suffix=".tmp", delete=False)
    try:
        with handle:
            handle.write(content)
        os.chmod(handle.name, 0o644)  # mkstemp creates 0600; the file is not secret
        os.replace(handle.name, target)
    except OSError as error:
        Path(handle.name).unlink(missing_ok=True)
        raise ModelError(f"cannot write the URDF cache file {target}: {error}") from error
    return target


def parse_urdf(path: Path) -> ET.Element:
    """The root ``<robot>`` element of the URDF at ``path``; :class:`ModelError` if it does not parse."""
    try:
        return ET.parse(path).getroot()
    except (ET.ParseError, OSError) as error:
        raise ModelError(f"cannot parse the URDF {path}: {error}") from error


def resolve_mesh(uri: str, urdf: Path) -> Path:
    """The file a URDF's mesh ``filename`` refers to: ``package://<name>/rest`` under the nearest ancestor
    directory of ``urdf`` named ``<name>``, a relative path from the URDF's directory, or an absolute one."""
    if uri.startswith("package://"):
        package, _, rest = uri[len("package://"):].partition("/")
        for parent in urdf.parents:
            if parent.name == package:
                return (parent / rest).resolve()
        raise ModelError(f"URDF {urdf} refers to package://{package}/ but no parent directory is named {package!r}")
    path = Path(uri)
    return (path if path.is_absolute() else urdf.parent / path).resolve()


def readable_meshes(robot: ET.Element, source: Path) -> None:
    """Rewrite, in place, every mesh of the ``<robot>`` element parsed from ``source`` to an absolute path
    MuJoCo reads: a visual mesh of another format becomes the collision mesh of the same name
    (``<...>/visual/<name>.dae`` -> ``<...>/collision/<name>.stl``), or is removed when there is none."""
    for link in robot.iter("link"):
        for kind in ("collision", "visual"):
            for element in list(link.findall(kind)):
                mesh = element.find("geometry/mesh")
                if mesh is None:
                    continue
                path = resolve_mesh(mesh.get("filename", ""), source)
                if kind == "visual" and path.suffix.lower() not in MUJOCO_MESHES:
                    path = path.parent.parent / "collision" / f"{path.stem}.stl"
                    if not path.is_file():
                        link.remove(element)  # no readable stand-in: keep the link without this visual
                        continue
                if not path.is_file():
                    raise ModelError(f"mesh {mesh.get('filename')!r} of link {link.get('name')!r} not found at {path}")
                mesh.set("filename", str(path))


def mujoco_readable_urdf(path: str | Path) -> Path:
    """A cached copy of the URDF at ``path`` that MuJoCo and Pinocchio both load (:func:`readable_meshes`),
    keyed by the source's content and location; written atomically. Load the governor's model from the same
    file (``RobotModel.from_urdf(mujoco_readable_urdf(path), ...)``) so that both describe one robot."""
    source = Path(path).resolve()
    if not source.is_file():
        raise ModelError(f"no URDF file at {source}")
    key = hashlib.sha256()
    key.update(source.read_bytes())
    key.update(str(source).encode())
    key.update(_REWRITE_VERSION.encode())
    target = cache_dir() / f"{source.stem}_{key.hexdigest()[:16]}.urdf"
    if target.is_file():
        return target
    robot = parse_urdf(source)
    readable_meshes(robot, source)
    comment = ET.Comment(f" generated by cerg-gym envs/arm.py (rewrite {_REWRITE_VERSION}) from {source} ")
    comment.tail = robot.text
    robot.insert(0, comment)
    return write_cached(target, ET.tostring(robot, encoding="utf-8", xml_declaration=True))


# ---------------------------------------------------------------------------------------------- the plant
def arm_plant_spec(urdf: str | Path, *, armature: float | Sequence[float] = 0.0,
                   torque_limits: Sequence[float] | None = None, timestep: float = TIMESTEP,
                   actuator_names: Sequence[str] | None = None) -> mujoco.MjSpec:
    """The plant of the bare arm in ``urdf`` (a URDF MuJoCo reads, e.g. from :func:`mujoco_readable_urdf`, or an
    MJCF arm without actuators of its own; its model is then ``RobotModel.from_mjcf``) as an
    :class:`mujoco.MjSpec`, to which a task adds its scene before compiling.

    * static bodies are not fused: every URDF link is a body of its name (the governor's frame names), and
      inertias are taken as written (no balancing, no mass bounds), as Pinocchio takes them;
    * every joint gets ``armature`` [kg m^2] (give the governor's model the same), no damping, stiffness or
      friction loss (Pinocchio's forward dynamics have none), and keeps the URDF's limits;
    * one torque motor per joint (named ``actuator_names``, default as the joints), gear 1, ``ctrlrange`` and
      the joint's actuator force range ``+-torque_limits`` [N m] (default: the URDF's efforts): the plant
      saturates;
    * robot geoms never collide with each other (:data:`ROBOT_CONTYPE`, :data:`ROBOT_CONAFFINITY`);
    * semi-implicit Euler at ``timestep`` [s] (the env steps ``mj_step2`` then ``mj_step1``, which RK4 does
      not allow).

    Raises :class:`ModelError` when MuJoCo cannot read the file or a limit has the wrong size.
    """
    path = Path(urdf)
    try:
        spec = mujoco.MjSpec.from_file(str(path))
    except Exception as error:  # MuJoCo raises ValueError with the parser's message
        raise ModelError(f"MuJoCo cannot read the URDF {path}: {error} (mujoco_readable_urdf makes a copy it can)") from error
    spec.compiler.fusestatic = False
    spec.compiler.discardvisual = True
    spec.compiler.balanceinertia = False
    spec.compiler.boundmass = 0.0
    spec.compiler.boundinertia = 0.0
    spec.option.timestep = float(timestep)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    joints = list(spec.joints)
    if not joints:
        raise ModelError(f"the URDF {path} has no moving joint")
    limits = _per_joint("torque_limits", torque_limits, joints, [float(j.actfrcrange[1]) for j in joints])
    armatures = _per_joint("armature", armature, joints, None)
    for joint, tau, rotor in zip(joints, limits, armatures):
        if not tau > 0:
            raise ModelError(f"joint {joint.name!r} has no positive torque limit ({tau}); pass torque_limits")
        joint.armature = rotor
        joint.damping = np.zeros_like(joint.damping)
        joint.stiffness = np.zeros_like(joint.stiffness)
        joint.frictionloss = 0.0
        joint.actfrcrange = np.array([-tau, tau])
        joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_TRUE
    for geom in spec.geoms:
        geom.contype = ROBOT_CONTYPE
        geom.conaffinity = ROBOT_CONAFFINITY
    names = [joint.name for joint in joints] if actuator_names is None else list(actuator_names)
    if len(names) != len(joints):
        raise ModelError(f"actuator_names must name {len(joints)} actuators, got {names}")
    for name, joint, tau in zip(names, joints, limits):
        actuator = spec.add_actuator(name=name, target=joint.name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        actuator.set_to_motor()
        actuator.gear = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        actuator.ctrlrange = np.array([-tau, tau])
        actuator.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    return spec


def _per_joint(name: str, value, joints, default) -> list[float]:
    if value is None:
        if default is None:
            raise ModelError(f"{name} must be given")
        value = default
    array = np.broadcast_to(np.asarray(value, dtype=float), (len(joints),)) if np.ndim(value) == 0 else np.asarray(value, dtype=float)
    if array.shape != (len(joints),) or not np.all(np.isfinite(array)) or np.any(array < 0):
        raise ModelError(f"{name} must be one or {len(joints)} finite values >= 0 (joints "
                         f"{[j.name for j in joints]}), got {value!r}")
    return [float(x) for x in array]


def arm_geoms(model: mujoco.MjModel, robot: RobotModel) -> np.ndarray:
    """Ids of every geom on the arm of ``robot`` and on the bodies fixed to it (its tools); shape (k,)."""
    first = model.joint(robot.joint_names[0]).bodyid[0]
    root = model.body_rootid[first]
    return np.flatnonzero(model.body_rootid[model.geom_bodyid] == root)


# ---------------------------------------------------------------------------------------------- checks
def check_plant(model: mujoco.MjModel, robot: RobotModel, *, configurations: int = 5, seed: int = 0) -> None:
    """Raise :class:`ModelError` naming every way the plant ``model`` differs from the governor's ``robot``.

    Compared: each joint's armature, range (where MuJoCo limits it) and torque limit (its actuator force
    range or its motor's ``ctrlrange``); the mass carried by each joint (the bodies it moves up to the next
    joint; fixed links merge); and at ``configurations`` seeded configurations in the joint range, ``M(q)``
    and ``g(q)`` (to :data:`PLANT_RTOL` of their largest entry) and the origin of each joint's body against
    the model's joint frame (to :data:`PLANT_POSITION_TOL` m). A scene's other bodies (free objects) are
    ignored; a tool's frames may sit elsewhere on its body (the points are checked by the env's recorder).
    """
    problems: list[str] = []
    try:
        joints = [model.joint(name) for name in robot.joint_names]
    except KeyError as error:
        raise ModelError(f"the plant lacks a joint of the governor's model {robot.joint_names}: {error}") from error
    dofs = np.array([int(j.dofadr[0]) for j in joints])
    qpos = np.array([int(j.qposadr[0]) for j in joints])
    for i, (name, joint) in enumerate(zip(robot.joint_names, joints)):
        armature = float(model.dof_armature[dofs[i]])
        if not np.isclose(armature, robot.armature[i], rtol=PLANT_RTOL, atol=1e-12):
            problems.append(f"armature of {name}: plant {armature:g}, model {robot.armature[i]:g} kg m^2")
        if model.jnt_limited[joint.id]:
            low, high = model.jnt_range[joint.id]
            if not (np.isclose(low, robot.q_lower[i], atol=1e-9) and np.isclose(high, robot.q_upper[i], atol=1e-9)):
                problems.append(f"range of {name}: plant [{low:g}, {high:g}], model [{robot.q_lower[i]:g}, "
                                f"{robot.q_upper[i]:g}] rad")
        plant_tau = _plant_torque_limit(model, joint.id, dofs[i])
        if plant_tau is not None and not np.isclose(plant_tau, robot.tau_max[i], rtol=1e-9):
            problems.append(f"torque limit of {name}: plant {plant_tau:g}, model {robot.tau_max[i]:g} N m")
    body_of_joint = {int(j.bodyid[0]): k for k, j in enumerate(joints)}
    carried = np.zeros(len(joints))
    for body in range(1, model.nbody):
        current = body
        while current and current not in body_of_joint and model.body_jntnum[current] == 0:
            current = int(model.body_parentid[current])
        if current in body_of_joint:
            carried[body_of_joint[current]] += model.body_mass[body]
    model_mass = np.array([robot.model.inertias[k + 1].mass for k in range(len(joints))])
    for name, plant, ours in zip(robot.joint_names, carried, model_mass):
        if not np.isclose(plant, ours, rtol=PLANT_RTOL, atol=1e-12):
            problems.append(f"mass moved by {name}: plant {plant:.6g}, model {ours:.6g} kg")
    data = mujoco.MjData(model)
    full = np.zeros((model.nv, model.nv))
    rng = np.random.default_rng(seed)
    lower, upper = np.maximum(robot.q_lower, -np.pi), np.minimum(robot.q_upper, np.pi)
    for q in rng.uniform(lower, upper, size=(configurations, robot.n)):
        data.qpos[:] = model.qpos0
        data.qpos[qpos] = q
        data.qvel[:] = 0.0
        mujoco.mj_forward(model, data)
        mujoco.mj_fullM(model, data, full)
        where = f"at q = {np.round(q, 3).tolist()}"
        for label, plant, ours in (("M(q)", full[np.ix_(dofs, dofs)], robot.mass(q)),
                                   ("g(q)", data.qfrc_bias[dofs], robot.gravity(q))):
            error = float(np.max(np.abs(plant - ours)))
            if error > PLANT_RTOL * max(float(np.max(np.abs(ours))), 1e-9):
                problems.append(f"{label} differs by {error:.3g} {where}")
        for name, joint in zip(robot.joint_names, joints):  # each joint's body frame is the model's joint frame
            _, position = robot.frame_pose(q, name)
            error = float(np.linalg.norm(data.xpos[joint.bodyid[0]] - position))
            if error > PLANT_POSITION_TOL:
                problems.append(f"the body moved by {name} is {error:.3g} m from the model's joint frame {where}")
    if problems:
        unique = list(dict.fromkeys(problems))
        raise ModelError("the plant is not the governor's model: " + "; ".join(unique[:12])
                         + (f"; and {len(unique) - 12} more" if len(unique) > 12 else ""))


def _plant_torque_limit(model: mujoco.MjModel, joint: int, dof: int) -> float | None:
    """The torque [N m] at which the plant saturates ``joint``: its actuator force range, else its motor's."""
    if model.jnt_actfrclimited[joint]:
        return float(model.jnt_actfrcrange[joint, 1])
    for actuator in range(model.nu):
        if model.actuator_trnid[actuator, 0] == joint and model.actuator_ctrllimited[actuator]:
            return float(model.actuator_ctrlrange[actuator, 1] * abs(model.actuator_gear[actuator, 0]))
    return None


def check_declarations(env, *, samples: int = 300, seed: int = 0) -> list[str]:
    """Contacts the plant of ``env`` (an :class:`~cerg_gym.envs.base.ArmContactEnv`, reset) can make that its
    constraints do not see, over ``samples`` seeded configurations through the joint range (the scene as it
    is): a robot contact with a soft geom where no soft component is at or past its plane, or with any
    other geom where no hard component is. Each problem names the robot geom, the scene geom and a
    configuration; the list is empty when every contact found was seen. The scene is left as it was."""
    from cerg_gym.prediction import ReferencePredictor

    model, data, spec = env.model, env.data, env.safety_spec
    robot = spec.robot
    saved = np.empty(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_INTEGRATION))
    mujoco.mj_getState(model, data, saved, mujoco.mjtState.mjSTATE_INTEGRATION)
    points = spec.points
    predictor = ReferencePredictor(robot, spec.law, spec.physics_dt, 1, points)
    robot_geoms = set(env.robot_geoms.tolist())
    soft_geoms = set(env.soft_geoms.tolist())
    regions = [c for c in spec.hard if c.points]  # the forbidden regions (range, speed and torque have none)
    lower, upper = np.maximum(robot.q_lower, -np.pi), np.minimum(robot.q_upper, np.pi)
    rng = np.random.default_rng(seed)
    problems: dict[tuple[int, int], str] = {}
    for q in rng.uniform(lower, upper, size=(samples, robot.n)):
        data.qpos[env.arm_qpos_indices] = q
        data.qvel[env.arm_dof_indices] = 0.0
        mujoco.mj_forward(model, data)
        pairs = set()
        for i in range(data.ncon):
            g1, g2 = int(data.contact.geom1[i]), int(data.contact.geom2[i])
            if (g1 in robot_geoms) != (g2 in robot_geoms):
                pairs.add((g1, g2) if g1 in robot_geoms else (g2, g1))
        if not pairs:
            continue
        sample = predictor.predict(q, np.zeros(robot.n), q)
        seen_soft = any(float(np.max(c.values(robot, sample)[0])) >= 0.0 for c in spec.soft)
        seen_hard = any(float(np.max(c.values(robot, sample)[0])) >= 0.0 for c in regions)
        for mine, other in pairs:
            seen = seen_soft if other in soft_geoms else seen_hard
            if not seen and (mine, other) not in problems:
                kind = "soft surface" if other in soft_geoms else "undeclared object"
                problems[(mine, other)] = (
                    f"{_geom_name(model, mine)} touches the {kind} {_geom_name(model, other)} at q = "
                    f"{np.round(q, 3).tolist()} while no {'soft' if other in soft_geoms else 'hard'} constraint "
                    f"is at its plane")
    mujoco.mj_setState(model, data, saved, mujoco.mjtState.mjSTATE_INTEGRATION)
    mujoco.mj_forward(model, data)
    return list(problems.values())


def _geom_name(model: mujoco.MjModel, geom: int) -> str:
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, geom)
    body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[geom]))
    return f"geom {name or geom} (body {body})"
