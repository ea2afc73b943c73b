"""Rigid-body terms of an n-joint serial arm from a URDF, by Pinocchio.

The link side of eq. (1) of docs/model.md for any fixed-base serial arm of
revolute joints::

    M(q) q'' + C(q, q') q' + G(q) = tau_links                              (1)

with ``M`` from the composite rigid-body algorithm (CRBA), the bias
``C(q, q') q' + G(q)`` from the recursive Newton-Euler algorithm (RNEA, as
Pinocchio's ``nonLinearEffects``) and the forward dynamics
``q'' = M^-1 (tau_links - C q' - G)`` from the articulated-body algorithm
(ABA). :class:`RigidBodyArm` builds the model once (joints held fixed removed,
gravity and payload applied) and offers these as plain functions of numpy
vectors; :func:`load_urdf_model` is the one place a URDF is read and judged.

URDF conventions (docs/model.md, section 7): the arm's root link is fixed to
the world (no ``floating`` or ``planar`` joint), gravity acts along ``-z`` of
the root link, the arm's joints form one serial chain and are all of type
``revolute`` (with limits); other joints (fingers) must be held fixed
(``locked``). The payload is a point mass at the *tool frame*: the link
rigidly attached to the last arm joint that lies furthest down the chain of
fixed joints (``tool0`` of the UR5, ``panda_hand_tcp`` of the Panda), links
that hang on a held joint excluded; on a tie the one named last in the URDF.

Needs numpy and Pinocchio (the ``robots`` extra); nothing else of the project
imports this module unless an n-joint robot is asked for.
"""
from __future__ import annotations

import contextlib
import math
import os
import sys
import tempfile
from typing import Dict, List, Optional, Sequence, Tuple
from xml.etree import ElementTree as ET

import numpy as np

try:
    import pinocchio as pin
except ImportError:  # the message names the fix, as the plant FMU would show it
    pin = None

#: Pinocchio joint models accepted as an arm joint: a revolute joint about any axis.
_REVOLUTE = ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned")


def _vec(values) -> np.ndarray:
    """``values`` as the float vector Pinocchio's functions take (no copy if it is one)."""
    return np.asarray(values, dtype=float)


class UrdfError(ValueError):
    """A URDF that cannot be an arm of this project; the message is one line naming why."""


def require_pinocchio():
    """Return the ``pinocchio`` module, or raise ImportError saying how to install it."""
    if pin is None:
        raise ImportError("n-joint robots need Pinocchio: pip install 'flexjoint-cosim[robots]' "
                          "(from a clone: pip install -e '.[robots]'; packages pin and example-robot-data)")
    return pin


@contextlib.contextmanager
def _captured_stderr():
    """Capture what C code writes to file descriptor 2; yields a function returning its lines."""
    lines: List[str] = []
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no usable stderr: nothing to capture
        yield lambda: lines
        return
    with tempfile.TemporaryFile(mode="w+b") as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield lambda: lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            lines.extend(sink.read().decode("utf-8", "replace").splitlines())


def check_urdf_text(text: str, where: str) -> ET.Element:
    """Parse ``text`` as XML and check it is a ``<robot>``; raise UrdfError otherwise.

    Done before Pinocchio sees the file, so a broken file gets a message with
    the line of the fault instead of only the parser's ``does not contain a
    valid URDF model``.
    """
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise UrdfError(f"{where}: not a URDF, the XML does not parse ({exc})") from None
    if root.tag != "robot":
        raise UrdfError(f"{where}: not a URDF, the root element is <{root.tag}>, not <robot>")
    return root


def load_urdf_model(text: str, where: str = "URDF", joints: Optional[Sequence[str]] = None,
                    locked: Optional[Dict[str, float]] = None):
    """Load the arm of a URDF, hold the ``locked`` joints, judge what is left.

    Parameters
    ----------
    text : str
        The URDF (XML text; only the kinematic and inertial data are read, no
        meshes, so ``package://`` URIs need not resolve).
    where : str
        What to call the URDF in messages (its file name).
    joints : sequence of str, optional
        The arm's joint names, base to tip; if given, the loaded arm must have
        exactly these (a plant FMU checks its bundled URDF against its spec).
    locked : dict of str to float, optional
        Joints to hold fixed at these positions and remove from the model.

    Returns
    -------
    model : pinocchio.Model
        The reduced model (gravity and payload not yet applied).
    names : list of str
        Its joint names, base to tip, length ``model.nv``.

    Raises
    ------
    UrdfError
        Invalid XML or URDF, a floating or planar base, a joint that is not
        revolute, a locked joint the URDF lacks, a branching chain, no joint
        at all, or names that differ from ``joints``; one line each.
    """
    pin = require_pinocchio()
    locked = dict(locked or {})
    check_urdf_text(text, where)
    with _captured_stderr() as said:
        try:
            full = pin.buildModelFromXML(text)
        except (ValueError, RuntimeError) as exc:
            failure = " ".join(str(exc).split())
        else:
            failure = None
    if failure is not None:
        # the URDF parser says what is wrong on stderr, the exception only that something is
        why = next((line.strip()[len("Error:"):].strip() for line in said() if line.strip().startswith("Error:")),
                   failure)
        raise UrdfError(f"{where}: Pinocchio cannot load it ({why})")
    missing = [name for name in locked if not full.existJointName(name)]
    if missing:
        raise UrdfError(f"{where}: joints to hold {missing} are not in the URDF")
    if locked:
        q_ref = pin.neutral(full)
        ids = []
        for name, value in locked.items():
            joint_id = full.getJointId(name)
            joint = full.joints[joint_id]
            if joint.nq != 1:
                raise UrdfError(f"{where}: joint {name!r} ({joint.shortname()}) cannot be held at one value")
            q_ref[joint.idx_q] = value
            ids.append(joint_id)
        model = pin.buildReducedModel(full, sorted(ids), q_ref)
    else:
        model = full
    names = [str(model.names[j]) for j in range(1, model.njoints)]
    for j in range(1, model.njoints):
        kind = model.joints[j].shortname()
        if kind == "JointModelFreeFlyer":
            raise UrdfError(f"{where}: joint {names[j - 1]!r} is floating: the arm needs a fixed base")
        if kind == "JointModelPlanar":
            raise UrdfError(f"{where}: joint {names[j - 1]!r} is planar: the arm needs a fixed base")
        if kind.startswith("JointModelRUB"):
            raise UrdfError(f"{where}: joint {names[j - 1]!r} is continuous: give it limits (type revolute)")
        if kind not in _REVOLUTE:
            what = kind[len("JointModel"):]
            what = "prismatic" if what.startswith("P") and what != "Planar" else what.lower()
            raise UrdfError(f"{where}: joint {names[j - 1]!r} is {what}, not revolute: "
                            "only revolute arm joints are supported (hold others fixed)")
        if model.parents[j] != j - 1:
            raise UrdfError(f"{where}: joint {names[j - 1]!r} branches off the chain: the arm must be serial "
                            "(hold the joints of other branches fixed)")
    if not names:
        raise UrdfError(f"{where}: no movable joint")
    if joints is not None and list(joints) != names:
        raise UrdfError(f"{where}: the arm's joints are {names}, expected {list(joints)}")
    return model, names


def tool_frame(model, locked: Sequence[str] = ()) -> int:
    """Index of the tool frame of a reduced arm model (module docstring)."""
    last = model.njoints - 1
    best, best_depth = None, -1
    for i, frame in enumerate(model.frames):
        if frame.parentJoint != last or frame.type != pin.FrameType.BODY:
            continue
        depth, k, held = 0, i, False
        while model.frames[k].type != pin.FrameType.JOINT and k != 0:
            held = held or model.frames[k].name in locked
            if model.frames[k].parentFrame == k:
                # buildReducedModel makes a held joint's frame its own parent
                held = True
                break
            k = model.frames[k].parentFrame
            depth += 1
        if not held and depth >= best_depth:
            best, best_depth = i, depth
    if best is None:
        raise UrdfError(f"no link attached to the last joint {model.names[last]!r}")
    return best


class RigidBodyArm:
    """The link side of an n-joint arm: ``M``, ``C q' + G``, ``G``, forward dynamics.

    Parameters
    ----------
    urdf : str
        The URDF text.
    joints : sequence of str, optional
        Expected arm joints, base to tip (see :func:`load_urdf_model`).
    locked : dict of str to float, optional
        Joints held fixed (fingers) and their positions.
    g0 : float
        Gravitational acceleration [m/s^2], along ``-z`` of the root link.
    payload : float
        Point mass [kg] added at the tool frame.
    where : str
        What to call the URDF in messages.

    Attributes
    ----------
    n : int
        Number of joints.
    names : list of str
        Joint names, base to tip.
    model, data : pinocchio.Model, pinocchio.Data
    tool : int
        Frame index of the tool frame.
    """

    def __init__(self, urdf: str, joints: Optional[Sequence[str]] = None,
                 locked: Optional[Dict[str, float]] = None, g0: float = 9.81, payload: float = 0.0,
                 where: str = "URDF"):
        if not (math.isfinite(g0) and g0 >= 0.0):
            raise ValueError(f"g0 = {g0!r} must be a finite number >= 0")
        if not (math.isfinite(payload) and payload >= 0.0):
            raise ValueError(f"payload = {payload!r} must be a finite number >= 0")
        model, self.names = load_urdf_model(urdf, where, joints, locked)
        self.n = model.nv
        self.tool = tool_frame(model, tuple(locked or ()))
        model.gravity = pin.Motion(np.array([0.0, 0.0, -float(g0)]), np.zeros(3))
        if payload > 0.0:
            frame = model.frames[self.tool]
            point = pin.Inertia(float(payload), frame.placement.translation.copy(), np.zeros((3, 3)))
            model.inertias[frame.parentJoint] = model.inertias[frame.parentJoint] + point
        self.g0, self.payload = float(g0), float(payload)
        self.model = model
        self.data = model.createData()
        self._zero = np.zeros(self.n)

    @classmethod
    def from_file(cls, path, *args, **kwargs) -> "RigidBodyArm":
        """The arm of a URDF file (other arguments as the constructor's)."""
        try:
            with open(path, encoding="utf-8") as f:
                text = f.read()
        except (OSError, UnicodeDecodeError) as exc:
            raise UrdfError(f"{os.path.basename(str(path))}: cannot read the URDF ({exc})") from None
        return cls(text, *args, where=os.path.basename(str(path)), **kwargs)

    # ------------------------------------------------------------ terms of (1)
    def mass_matrix(self, q) -> np.ndarray:
        """``M(q)``, shape (n, n): symmetric positive definite (CRBA)."""
        m = pin.crba(self.model, self.data, _vec(q))
        # CRBA fills the upper triangle (and, in recent versions, the rest)
        return np.triu(m) + np.triu(m, 1).T

    def bias(self, q, dq) -> np.ndarray:
        """``C(q, q') q' + G(q)``, shape (n,) (RNEA at zero acceleration)."""
        return pin.nonLinearEffects(self.model, self.data, _vec(q), _vec(dq)).copy()

    def gravity(self, q) -> np.ndarray:
        """``G(q)``, shape (n,): the gradient of :meth:`potential_energy`."""
        return pin.computeGeneralizedGravity(self.model, self.data, _vec(q)).copy()

    def coriolis(self, q, dq) -> np.ndarray:
        """``C(q, q')``, shape (n, n), the factorisation with ``M' - 2 C`` skew-symmetric."""
        return pin.computeCoriolisMatrix(self.model, self.data, _vec(q), _vec(dq)).copy()

    def forward(self, q, dq, torque) -> np.ndarray:
        """``q'' = M^-1 (torque - C q' - G)``, shape (n,) (ABA)."""
        return pin.aba(self.model, self.data, _vec(q), _vec(dq), _vec(torque)).copy()

    def chain_arrays(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The arm as the compiled forward dynamics take it (``plant_fmu._plant_kernels.chain_aba``).

        Returns
        -------
        geo : ndarray, shape (n, 5, 3)
            Per joint: its placement in the parent joint's frame (rows 0-2
            the rotation, row 3 the translation [m]) and, in row 4, its unit
            axis in its own frame.
        inertia : ndarray, shape (n, 6, 6)
            Spatial inertia of each joint's body (payload included) about the
            joint's origin, in its frame, angular part first.
        grav : ndarray, shape (3,)
            Gravity [m/s^2] in the root link's frame.
        """
        model = self.model
        data = model.createData()
        pin.forwardKinematics(model, data, pin.neutral(model))
        n = self.n
        geo, inertia = np.zeros((n, 5, 3)), np.zeros((n, 6, 6))
        # Pinocchio's spatial vectors put the linear part first
        swap = np.r_[3:6, 0:3]
        for i in range(n):
            placement = model.jointPlacements[i + 1]
            geo[i, :3] = placement.rotation
            geo[i, 3] = placement.translation
            geo[i, 4] = np.asarray(data.joints[i + 1].S).reshape(6)[3:6]
            inertia[i] = model.inertias[i + 1].matrix()[np.ix_(swap, swap)]
        return geo, inertia, np.array(model.gravity.linear, dtype=float)

    def potential_energy(self, q) -> float:
        """Gravitational potential [J], zero at the root link's height."""
        return float(pin.computePotentialEnergy(self.model, self.data, _vec(q)))

    def kinetic_energy(self, q, dq) -> float:
        """``1/2 q'^T M q'`` [J]."""
        return float(pin.computeKineticEnergy(self.model, self.data, _vec(q), _vec(dq)))

    def tool_position(self, q) -> np.ndarray:
        """Position of the tool frame in the root link's frame [m], shape (3,)."""
        pin.framesForwardKinematics(self.model, self.data, _vec(q))
        return self.data.oMf[self.tool].translation.copy()

    # --------------------------------------------------------- step-size bounds
    def sample_postures(self, q0: Sequence[float], lower: Sequence[float], upper: Sequence[float],
                        count: int = 64) -> List[np.ndarray]:
        """Postures that the step-size bounds inspect: ``q0`` and ``count`` spread over the limits.

        A Halton sequence (bases 2, 3, 5, ...) over each joint's range clipped
        to one turn (the terms are 2 pi-periodic in every angle): deterministic,
        so a plant's sub-step never depends on chance.
        """
        primes = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53]
        lo = np.maximum(np.asarray(lower, float), -math.pi)
        hi = np.minimum(np.asarray(upper, float), math.pi)
        out = [np.asarray(q0, float)]
        for k in range(1, count + 1):
            u = np.empty(self.n)
            for j in range(self.n):
                base, f, r, i = primes[j % len(primes)], 1.0, 0.0, k
                while i:
                    f /= base
                    r += f * (i % base)
                    i //= base
                u[j] = r
            out.append(lo + u * (hi - lo))
        return out

    def fastest_frequency(self, K, J, postures) -> float:
        """Highest natural frequency [rad/s] of the flexible arm linearised at ``postures``.

        Per posture, the generalised eigenvalues of the stiffness
        ``[[K + dG/dq, -K], [-K, K]]`` against the inertia ``diag(M(q), J)``
        of eqs. (1)-(2) (links and motors, friction and damping left out);
        an eigenvalue below zero (gravity tipping the arm over faster than the
        springs hold it) counts with its magnitude, a rate the integrator must
        resolve as well.

        Parameters
        ----------
        K, J : (n,) array_like
            Joint stiffness [N.m/rad] and motor inertia [kg.m^2].
        postures : sequence of (n,) ndarray
        """
        K, J, n = np.asarray(K, float), np.asarray(J, float), self.n
        highest = 0.0
        inv_sqrt_motor = 1.0 / np.sqrt(J)
        for q in postures:
            m = self.mass_matrix(q)
            dg = pin.computeGeneralizedGravityDerivatives(self.model, self.data, q)
            dg = 0.5 * (dg + dg.T)  # a Hessian of the potential
            stiffness = np.zeros((2 * n, 2 * n))
            stiffness[:n, :n] = np.diag(K) + dg
            stiffness[:n, n:] = stiffness[n:, :n] = -np.diag(K)
            stiffness[n:, n:] = np.diag(K)
            # the inertia is block-diagonal: scale by its inverse Cholesky factor
            scale = np.zeros((2 * n, 2 * n))
            scale[:n, :n] = np.linalg.inv(np.linalg.cholesky(m))
            scale[n:, n:] = np.diag(inv_sqrt_motor)
            eig = np.linalg.eigvalsh(scale @ stiffness @ scale.T)
            highest = max(highest, float(np.max(np.abs(eig))))
        return math.sqrt(highest)

    def coriolis_rate_gain(self, postures) -> float:
        """Largest ``||M^-1 d(C q' q')/dq'|| / sum |q'_j|`` [1/rad] over ``postures``.

        ``C(q, q') q'`` is quadratic in ``q'``, so its Jacobian in ``q'`` is
        ``sum_j q'_j D_j(q)`` with ``D_j`` the Jacobian at the unit speed of
        joint j; the rate it adds to the link dynamics is therefore at most
        ``sum_j |q'_j| max_j ||M^-1 D_j||`` (the role of
        :func:`plant_fmu.dynamics.coriolis_rate_gain` for the two-link arm).
        """
        gain = 0.0
        zero = self._zero
        for q in postures:
            m_inv = np.linalg.inv(self.mass_matrix(q))
            for j in range(self.n):
                unit = np.zeros(self.n)
                unit[j] = 1.0
                pin.computeRNEADerivatives(self.model, self.data, q, unit, zero)
                gain = max(gain, float(np.linalg.norm(m_inv @ self.data.dtau_dv, 2)))
        return gain
