"""The robots an n-joint FMU can be built for, and their default parameters.

:func:`robot_spec` turns a robot name or a URDF file into a
:class:`~cosim.fmi.robot.RobotSpec` and the URDF text that goes into the
plant FMU (docs/model.md, section 7):

* ``paper``: the two-link arm of the paper as a URDF (``cosim/urdf/paper_two_link.urdf``),
  with the defaults of section 1.4;
* ``ur5``, ``panda``: arms of the ``example-robot-data`` package (arm joints
  only; the Panda's fingers held closed), with the drive defaults below;
* a path to a URDF file: every movable joint is an arm joint, with the same
  drive defaults and a reference around the middle of each joint's range.

Drive defaults (ur5, panda, URDF files): each joint gets the strain-wave
("harmonic drive") gear size whose repeated peak torque covers the joint's
URDF effort limit, and with it (table :data:`DRIVES`)

* ``K``: about the low-torque torsional stiffness K1 that gear catalogues
  (Harmonic Drive CSF/CSG series, ratio 100) list for that size, rounded;
* ``J = I_rotor N^2``: the motor-side inertia (rotor and wave generator,
  representative of the motors paired with that size) reflected through the
  gear ratio N = 100;
* ``B = J / (0.1 s)``: the paper's motor time constant J/B (section 1.4);
* friction (3): ``alpha0 = 3 %``, ``alpha1 = 1 %``, ``alpha2 = 1 %`` of the
  effort limit (starting and running torques of strain-wave gears are of
  this order), with the paper's ``beta1 = 50``, ``beta2 = 60`` s/rad.

These are representative values for a study, not identified ones: the URDFs
carry no drive data and the manufacturers publish none per joint.

Needs Pinocchio (the ``robots`` extra) to check a URDF and compute the
motor angles that hold the arm still, except for ``paper``, whose numbers
are fixed. Not bundled into any FMU: it serves the builder
(:func:`cosim.fmi.export.build_all` with ``robot=``) and the experiments
(:mod:`cosim.experiments.arms`).
"""
from __future__ import annotations

import importlib.metadata
import math
import os
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

from .fmi.robot import RobotSpec

#: The two-link arm of the paper as a URDF.
PAPER_URDF = Path(__file__).resolve().parent / "urdf" / "paper_two_link.urdf"

#: Strain-wave gear sizes: (size, repeated peak torque [N.m], stiffness K [N.m/rad],
#: rotor-side inertia [kg.m^2]) at gear ratio :data:`GEAR_RATIO` (module docstring).
DRIVES = (
    (14, 28.0, 2.9e3, 1.0e-5),
    (17, 54.0, 6.7e3, 2.0e-5),
    (20, 82.0, 1.1e4, 3.5e-5),
    (25, 157.0, 2.0e4, 8.0e-5),
    (32, 333.0, 5.4e4, 2.0e-4),
    (40, 647.0, 1.0e5, 5.0e-4),
)
GEAR_RATIO = 100.0
#: Motor time constant J / B [s] of the paper's defaults (J = 0.01, B = 0.1).
MOTOR_TIME_CONSTANT = 0.1
#: Friction (3) as fractions of the effort limit, and the paper's decay rates [s/rad].
FRICTION_FRACTIONS = (0.03, 0.01, 0.01)
FRICTION_RATES = (50.0, 60.0)
#: The reference frequency of the paper (period 20 s) [rad/s].
OMEGA = 0.1 * math.pi

_DRIVE_SOURCE = (
    "K: about the low-torque stiffness K1 of strain-wave gear catalogues (Harmonic Drive CSF/CSG, "
    "ratio 100) for the smallest size whose repeated peak torque covers the URDF effort limit; "
    "J = rotor inertia * 100^2 (motor and wave generator of that size class); B = J / 0.1 s (the "
    "paper's J/B); friction (3): alpha0, alpha1, alpha2 = 3, 1, 1 % of the effort limit, beta1, "
    "beta2 = 50, 60 s/rad (the paper's); representative values, not identified ones")

_ROBOTS = {
    "ur5": dict(
        urdf="robots/ur_description/urdf/ur5_robot.urdf", locked={},
        # elbow up, forearm forward, tool pointing down (shoulder_lift -pi/2 is upright)
        offset=(0.0, -1.2, 1.4, -1.77, -1.57, 0.0), A=(0.5,) * 6,
        about="Universal Robots UR5 (example-robot-data ur5_robot.urdf)"),
    "panda": dict(
        urdf="robots/panda_description/urdf/panda.urdf",
        locked={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0},
        # the "ready" posture of Franka's examples
        offset=(0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4), A=(0.5,) * 7,
        about="Franka Emika Panda (example-robot-data panda.urdf), fingers held closed"),
}

#: The names :func:`robot_spec` knows, besides URDF paths.
ROBOT_NAMES = ("paper",) + tuple(_ROBOTS)


class RobotError(ValueError):
    """A robot that cannot be built; the message is one line naming why."""


# ------------------------------------------------------------------ locating
def example_robot_data_file(relative: str) -> Path:
    """Path of a file of the installed ``example-robot-data`` (its share folder, e.g. ``robots/...``)."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        raise RobotError("this robot needs example-robot-data: pip install 'flexjoint-cosim[robots]' "
                         "(from a clone: pip install -e '.[robots]')") from None
    suffix = "share/example-robot-data/" + relative
    for item in dist.files or ():
        if str(item).replace(os.sep, "/").endswith(suffix):
            return Path(dist.locate_file(item))
    raise RobotError(f"example-robot-data {dist.version} has no {relative}")


def urdf_path(robot: str) -> Path:
    """The URDF file of a catalogue name or a path (which must exist)."""
    if robot == "paper":
        return PAPER_URDF
    if robot in _ROBOTS:
        return example_robot_data_file(_ROBOTS[robot]["urdf"])
    path = Path(robot)
    if path.suffix.lower() != ".urdf" and not path.exists():
        raise RobotError(f"unknown robot {robot!r}: give one of {', '.join(ROBOT_NAMES)} or a URDF file")
    if not path.is_file():
        raise RobotError(f"{robot}: no such URDF file")
    return path


# ------------------------------------------------------------------ defaults
def drive_for(effort: float) -> Tuple[int, float, float, float]:
    """The gear size of :data:`DRIVES` whose peak torque covers ``effort`` (the largest if none)."""
    for drive in DRIVES:
        if effort <= drive[1]:
            return drive
    return DRIVES[-1]


def drive_defaults(effort: Sequence[float]) -> Dict[str, Tuple[float, ...]]:
    """K, J, B and the friction of (3) per joint from the URDF effort limits (module docstring)."""
    drives = [drive_for(e) for e in effort]
    J = tuple(d[3] * GEAR_RATIO ** 2 for d in drives)
    f0, f1, f2 = FRICTION_FRACTIONS
    return dict(K=tuple(d[2] for d in drives), J=J, B=tuple(j / MOTOR_TIME_CONSTANT for j in J),
                alpha0=tuple(f0 * e for e in effort), alpha1=tuple(f1 * e for e in effort),
                alpha2=tuple(f2 * e for e in effort),
                beta1=(FRICTION_RATES[0],) * len(effort), beta2=(FRICTION_RATES[1],) * len(effort))


def _middle_reference(lower, upper) -> Tuple[Tuple[float, ...], Tuple[float, ...]]:
    """Offset and amplitude for a URDF without a catalogue entry: 0 if well inside, else mid-range."""
    offset, amplitude = [], []
    for lo, hi in zip(lower, upper):
        centre = 0.0 if lo + 0.25 * (hi - lo) <= 0.0 <= hi - 0.25 * (hi - lo) else 0.5 * (lo + hi)
        offset.append(centre)
        amplitude.append(min(0.5, 0.5 * min(centre - lo, hi - centre)))
    return tuple(offset), tuple(amplitude)


def _limits(root, names: Sequence[str], where: str) -> Dict[str, Tuple[float, ...]]:
    """lower, upper, velocity, effort of the named joints, from the URDF's ``<limit>`` elements."""
    by_name = {j.get("name"): j for j in root.findall("joint")}
    out: Dict[str, List[float]] = {k: [] for k in ("lower", "upper", "velocity", "effort")}
    for name in names:
        limit = by_name[name].find("limit")
        if limit is None:
            raise RobotError(f"{where}: joint {name!r} has no <limit>")
        for key in out:
            try:
                out[key].append(float(limit.get(key, "0")))
            except ValueError:
                raise RobotError(f"{where}: joint {name!r} has {key} = {limit.get(key)!r}, not a number") from None
    return {k: tuple(v) for k, v in out.items()}


def holding_motor_angles(spec: RobotSpec, urdf_text: str, q0: Optional[Sequence[float]] = None,
                         payload: Optional[float] = None) -> Tuple[float, ...]:
    """Motor angles ``qf = q0 + K^-1 G(q0)`` that hold the arm still at ``q0`` (eq. (1) at rest).

    ``payload`` [kg] defaults to the spec's; use it when sweeping the payload
    to start each run in equilibrium.
    """
    from plant_fmu.rigid_body import RigidBodyArm  # needs Pinocchio

    q0 = spec.q0 if q0 is None else tuple(q0)
    body = RigidBodyArm(urdf_text, spec.joints, spec.locked, spec.g0, spec.payload if payload is None else payload)
    g = body.gravity(list(q0))
    return tuple(float(q + gi / k) for q, gi, k in zip(q0, g, spec.K))


# ------------------------------------------------------------------ the spec
def robot_spec(robot: str) -> Tuple[RobotSpec, str]:
    """The spec and URDF text of a catalogue robot or a URDF file (module docstring).

    Parameters
    ----------
    robot : str
        ``"paper"``, ``"ur5"``, ``"panda"`` or the path of a URDF file.

    Returns
    -------
    spec : RobotSpec
        Validated; ``spec.urdf`` is the file's name (the FMUs carry the URDF
        under that name in their resources).
    urdf_text : str
        The URDF to put into the plant FMU's resources.

    Raises
    ------
    RobotError
        Unknown name, missing or unreadable file, a URDF Pinocchio cannot
        load, a floating base, a joint that is not revolute, a branching
        chain, Pinocchio not installed (any robot but ``paper``); one line
        each.
    """
    path = urdf_path(robot)
    where = path.name
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise RobotError(f"{where}: cannot read the URDF ({exc})") from None
    from plant_fmu.rigid_body import UrdfError, check_urdf_text

    try:
        root = check_urdf_text(text, where)
    except UrdfError as exc:
        raise RobotError(str(exc)) from None
    if robot == "paper":
        return _paper(root, where), text

    from plant_fmu.rigid_body import load_urdf_model

    entry = _ROBOTS.get(robot)
    locked = dict(entry["locked"]) if entry else {}
    try:
        _, names = load_urdf_model(text, where, None, locked)
    except (UrdfError, ImportError) as exc:
        raise RobotError(str(exc)) from None
    n = len(names)
    limits = _limits(root, names, where)
    if entry:
        offset, A = tuple(entry["offset"]), tuple(entry["A"])
        name, about = robot, entry["about"]
    else:
        offset, A = _middle_reference(limits["lower"], limits["upper"])
        name, about = root.get("name") or path.stem, f"URDF file {where}"
    drive = drive_defaults(limits["effort"])
    spec = RobotSpec(
        name=name, n=n, joints=tuple(names), urdf=path.name, locked=locked,
        q0=offset, qf0=offset, A=A, offset=offset, g0=9.81, omega=OMEGA, payload=0.0,
        source=f"{about}; q0 = offset, qf0 holds the arm still at q0 (no payload); {_DRIVE_SOURCE}",
        **drive, **limits)
    spec = spec.replace(qf0=holding_motor_angles(spec, text))
    try:
        return spec.validate(), text
    except ValueError as exc:
        raise RobotError(str(exc)) from None


def _paper(root, where: str) -> RobotSpec:
    """The paper's arm: the defaults of docs/model.md, section 1.4, and the reference of section 2."""
    from controller_fmu.reference import DEFAULT_AMPLITUDE, DEFAULT_OMEGA
    from plant_fmu.dynamics import ArmParameters

    p = ArmParameters()
    names = tuple(j.get("name") for j in root.findall("joint") if j.get("type") == "revolute")
    limits = _limits(root, names, where)
    spec = RobotSpec(
        name="paper", n=2, joints=names, urdf=PAPER_URDF.name, locked={},
        K=p.K, J=p.J, B=p.B, alpha0=p.alpha0, alpha1=p.alpha1, beta1=p.beta1, alpha2=p.alpha2, beta2=p.beta2,
        q0=(0.0, 0.0), qf0=(0.0, 0.0), A=DEFAULT_AMPLITUDE, offset=(0.0, 0.0), g0=p.g0, omega=DEFAULT_OMEGA,
        payload=0.0,
        source="the paper's two-link arm (Yao, Xie & Ye, section 4; Lewis, Abdallah & Dawson) with the "
               "defaults of docs/model.md, section 1.4",
        **limits)
    return spec.validate()
