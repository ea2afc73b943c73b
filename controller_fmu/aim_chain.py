"""The adaptive integral manifold (AIM) baseline for any serial robot (docs/model.md, section 8).

The law is that of :mod:`controller_fmu.aim` (docs/model.md, section 4):
Slotine-Li control of the rigid slow model (6),
``tau0 = Y(q, q', v, a) theta^ + Kv r``, the projected update
``theta^' = Gamma_theta Y^T r``, the manifold correction
``gamma tau1 = Kf K_nom^-1 h0'`` and the fast damping ``-Kf z'``. What
changes with the arm is the regressor: instead of the two-link arm's
hand-written 12 columns, the rigid-body part comes from Pinocchio's inertial
parameter regressor of the robot's URDF (:class:`RigidBodyRegressor`), and
the drive columns are added per joint as the two-link regressor has them.

Notation (n joints, p = 14 n parameters)
----------------------------------------
``pi_k``          the 10 inertial parameters of body k (Pinocchio's
                  ``Inertia.toDynamicParameters``: ``m, m c_x, m c_y, m c_z,
                  I_xx, I_xy, I_yy, I_xz, I_yz, I_zz``, about the joint frame)
``Y_rb(q, q', v, a)`` the rigid-body regressor, (n, 10 n):
                  ``Y_rb pi = M(q) a + C(q, q') v + g(q)``
``theta``         ``[pi_1 .. pi_n, J_1 .. J_n, B_1 .. B_n, fc_1 .. fc_n, fv_1 .. fv_n]``
``Y``             ``[Y_rb, diag(a), diag(v), diag(sgn q'), diag(q')]``, (n, p), so
                  ``Y theta = (M + J) a + (C + B) v + g + fc sgn(q') + fv q'``

These are the two-link regressor's columns: the link-side rigid body, the
motor inertia J and damping B (the rigid slow model (6) carries ``M + J`` and
``Vm + B``), and Coulomb and viscous link friction, the part of (3) a
regressor can hold. The two-link theta folds J1 into ``a + J1`` because its
column equals that of ``a``; here each J_i has a column of its own, so that
(27) reads its estimate directly. A regressor with repeated or zero columns
is harmless to the Slotine-Li law, which needs only ``Y theta`` to be the
model; such parameters are just not identifiable.

Decisions of this module:

* **Slotine-Li from an RNEA regressor.** Pinocchio's
  ``computeJointTorqueRegressor(q, q', q'')`` gives the regressor of
  ``M q'' + C(q, q') q' + g``, but the law needs ``C(q, q') v`` with ``v !=
  q'``. The velocity term of the RNEA is the quadratic form
  ``c(x, x) = C(q, x) x`` of the Christoffel symbols, symmetric bilinear in
  its two arguments, so by polarisation
  ``C(q, q') v = (c(q' + v, q' + v) - c(q' - v, q' - v)) / 4`` and::

      Y_rb(q, q', v, a) = R(q, 0, a) + (R(q, q' + v, 0) - R(q, q' - v, 0)) / 4

  (gravity cancels in the difference). C is the Christoffel matrix, so
  ``M' - 2 C`` is skew-symmetric as the Slotine-Li proof needs, and for the
  paper's arm it is exactly the ``Vm`` of docs/model.md, section 1.1.
* **Locked joints** (a gripper's fingers) are removed with
  ``pin.buildReducedModel`` at the spec's positions; their bodies are merged
  into the link that carries them.
* **Initial estimates**: the URDF's inertial parameters, the spec's J and B,
  Coulomb level ``alpha0 + alpha2`` (the sliding level of (3), as for
  ``aim-true`` on the paper's arm) and no viscous link friction. The spec's
  payload is left out: it is what the adaptation has to find. A robot is
  not the paper's experiment (whose ``aim`` starts from zero to match the
  NN's zero weights); an arm under gravity started from zero estimates is a
  PD controller holding several kilograms.
* **Projection radius**: twice the norm of the initial estimates, so the ball
  holds the nominal model and errors of its size.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING, Dict, Optional, Sequence, Tuple

import numpy as np

from . import aim
from .params import StateError

if TYPE_CHECKING:  # the robot's record, read for its fields only
    from cosim.fmi.robot import RobotSpec

Vec = Tuple[float, ...]

#: Inertial parameters per body, in Pinocchio's order.
BODY_PARAMETERS = ("m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
BODY_UNITS = ("kg", "kg.m", "kg.m", "kg.m", "kg.m2", "kg.m2", "kg.m2", "kg.m2", "kg.m2", "kg.m2")
#: The drive and friction parameters per joint, after the bodies'.
DRIVE_PARAMETERS = ("J", "B", "fc", "fv")
DRIVE_UNITS = ("kg.m2", "N.m.s/rad", "N.m", "N.m.s/rad")
#: Parameters per joint.
PER_JOINT = len(BODY_PARAMETERS) + len(DRIVE_PARAMETERS)


def parameter_names(n: int) -> Tuple[str, ...]:
    """Names of the entries of theta for n joints, e.g. ``"m_1"``, ``"Izz_6"``, ``"fc_3"``."""
    bodies = [f"{name}_{k}" for k in range(1, n + 1) for name in BODY_PARAMETERS]
    return tuple(bodies + [f"{name}_{k}" for name in DRIVE_PARAMETERS for k in range(1, n + 1)])


def parameter_units(n: int) -> Tuple[Optional[str], ...]:
    """Unit of each entry of theta (``kg.m`` for the first moments ``m c``)."""
    return BODY_UNITS * n + tuple(u for u in DRIVE_UNITS for _ in range(n))


_MEANING = {"m": "mass", "mcx": "first moment m c_x [kg.m]", "mcy": "first moment m c_y [kg.m]",
            "mcz": "first moment m c_z [kg.m]", "J": "motor inertia", "B": "motor damping",
            "fc": "Coulomb friction", "fv": "viscous link friction"}


def parameter_descriptions(joints: Sequence[str]) -> Tuple[str, ...]:
    """What each entry of theta is, for the FMU's descriptions (``joints``: the URDF names)."""
    out = []
    for name in parameter_names(len(joints)):
        key, _, k = name.partition("_")
        meaning = _MEANING.get(key) or f"inertia {key} about the joint frame"
        where = "of the link after" if key in BODY_PARAMETERS else "at"
        out.append(f"{name}: {meaning} {where} joint {k} ({joints[int(k) - 1]})")
    return tuple(out)


# ------------------------------------------------------------------------ the arm
def arm_model(spec: "RobotSpec", urdf_path: str):
    """The Pinocchio model of the arm of ``spec``: its joints only, gravity ``-g0 z``.

    Parameters
    ----------
    spec : RobotSpec
        Joint names (base to tip), locked joints and their positions, g0.
    urdf_path : str
        The URDF file.

    Returns
    -------
    pinocchio.Model
        With ``spec.n`` one-degree-of-freedom joints named ``spec.joints``,
        in that order.

    Raises
    ------
    ValueError
        Naming the file or the joint that does not fit ``spec``, or saying
        that Pinocchio is missing.
    """
    try:
        import pinocchio as pin
    except ImportError:  # a host's Python without it: say so in the FMU's message
        raise ValueError("the n-joint AIM controller needs Pinocchio: "
                         "pip install 'flexjoint-cosim[robots]' "
                         "(from a clone: pip install -e '.[robots]')") from None

    if not os.path.isfile(urdf_path):
        raise ValueError(f"the URDF {urdf_path!r} of robot {spec.name!r} does not exist")
    try:
        full = pin.buildModelFromUrdf(urdf_path)
    except (RuntimeError, ValueError) as exc:
        raise ValueError(f"the URDF {urdf_path!r} cannot be read: {exc}") from None
    names = list(full.names)[1:]
    stray = [j for j in names if j not in spec.joints and j not in spec.locked]
    missing = [j for j in list(spec.joints) + list(spec.locked) if j not in names]
    if stray or missing:
        raise ValueError(f"the URDF {os.path.basename(urdf_path)!r} does not fit robot {spec.name!r}: "
                         f"joints neither in the arm nor locked {stray}, "
                         f"joints of the spec not in it {missing}")
    if spec.locked:
        reference = pin.neutral(full)
        for name, value in spec.locked.items():
            joint = full.joints[full.getJointId(name)]
            if joint.nq != 1:
                raise ValueError(f"locked joint {name!r} has {joint.nq} coordinates, only 1 is supported")
            reference[joint.idx_q] = value
        model = pin.buildReducedModel(full, [full.getJointId(j) for j in spec.locked], reference)
    else:
        model = full
    if list(model.names)[1:] != list(spec.joints):
        raise ValueError(f"the URDF's joints {list(model.names)[1:]} are not the arm's {list(spec.joints)} "
                         "in order base to tip")
    for name in spec.joints:
        joint = model.joints[model.getJointId(name)]
        if joint.nv != 1:
            raise ValueError(f"joint {name!r} has {joint.nv} degrees of freedom; an arm joint has one")
    model.gravity.linear = np.array([0.0, 0.0, -spec.g0])
    return model


class RigidBodyRegressor:
    """The rigid-body regressor ``Y_rb(q, q', v, a)`` of an arm (module docstring).

    Called, it is ``Y_rb``; with the drive columns it is the arm's
    :class:`controller_fmu.aim.Regressor` for the AIM law, in numpy for
    ``p = 14 n`` parameters.

    Parameters
    ----------
    model : pinocchio.Model
        n one-degree-of-freedom joints (:func:`arm_model`); revolute joints
        without limits ("continuous", two coordinates cos, sin) are accepted.

    Attributes
    ----------
    n : int
    nominal : ndarray, shape (10 n,)
        The model's inertial parameters ``pi_1 .. pi_n``.
    """

    def __init__(self, model) -> None:
        import pinocchio as pin

        self._pin = pin
        self.model = model
        self.data = model.createData()
        self.n = model.nv
        self.nominal = np.concatenate([model.inertias[k].toDynamicParameters()
                                       for k in range(1, model.njoints)])
        # joints with two coordinates (cos, sin) need a conversion of the angle
        self._circular = [(j.idx_q, j.idx_v) for j in list(model.joints)[1:] if j.nq == 2]
        self._q = np.zeros(model.nq)
        self._zero = np.zeros(self.n)
        self._plus = np.zeros(self.n)
        self._minus = np.zeros(self.n)

    def configuration(self, q: Sequence[float]) -> np.ndarray:
        """Pinocchio's configuration vector of the joint angles ``q`` (n,)."""
        if not self._circular:
            return np.asarray(q, dtype=np.float64)
        out = self._q
        model = self.model
        for k in range(1, model.njoints):
            joint = model.joints[k]
            angle = q[joint.idx_v]
            if joint.nq == 2:
                out[joint.idx_q] = math.cos(angle)
                out[joint.idx_q + 1] = math.sin(angle)
            else:
                out[joint.idx_q] = angle
        return out

    def __call__(self, q: Sequence[float], dq: Sequence[float], v: Sequence[float],
                 a: Sequence[float]) -> np.ndarray:
        """``Y_rb`` with ``Y_rb pi = M(q) a + C(q, q') v + g(q)``, shape (n, 10 n).

        Parameters
        ----------
        q, dq, v, a : (n,) sequence of float
        """
        regressor = self._pin.computeJointTorqueRegressor
        model, data = self.model, self.data
        config = self.configuration(q)
        dq = np.asarray(dq, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        np.add(dq, v, self._plus)
        np.subtract(dq, v, self._minus)
        # each call returns a view of data's one buffer: copy before the next
        Y = regressor(model, data, config, self._zero, np.asarray(a, dtype=np.float64)).copy()
        plus = regressor(model, data, config, self._plus, self._zero).copy()
        minus = regressor(model, data, config, self._minus, self._zero)
        plus -= minus
        plus *= 0.25
        Y += plus
        return Y


    def slow_model(self, theta, q, dq, v, a, r) -> Tuple[Vec, Vec, Vec, Vec]:
        """:meth:`controller_fmu.aim.Regressor.slow_model`: ``Y theta`` with ``Y`` of the module docstring."""
        n = self.n
        theta = np.array(theta)
        body = len(BODY_PARAMETERS) * n
        J, B, fc, fv = (theta[body + k * n:body + (k + 1) * n] for k in range(len(DRIVE_PARAMETERS)))
        Y = self(q, dq, v, a)
        a, v, dq, r = (np.array(x, dtype=np.float64) for x in (a, v, dq, r))
        sg = np.sign(dq)                      # sgn(0) = 0, as aim.sgn
        model = Y @ theta[:body] + J * a + B * v + fc * sg + fv * dq
        grad = np.concatenate((Y.T @ r, a * r, v * r, sg * r, dq * r))
        return tuple(model.tolist()), tuple(J.tolist()), tuple(B.tolist()), tuple(grad.tolist())

    @staticmethod
    def norm(theta) -> float:
        """:meth:`controller_fmu.aim.Regressor.norm` (a dot product)."""
        theta = np.asarray(theta)
        return math.sqrt(float(np.dot(theta, theta)))

    @staticmethod
    def update(theta, k: float, grad, bound: float) -> Vec:
        """:meth:`controller_fmu.aim.Regressor.update`."""
        moved = np.array(theta) + k * np.array(grad)
        norm = math.sqrt(float(np.dot(moved, moved)))
        if norm > bound:
            moved *= bound / norm
        return tuple(moved.tolist())


def full_regressor(rigid: RigidBodyRegressor, q, dq, v, a) -> np.ndarray:
    """The whole ``Y(q, q', v, a)``, shape (n, 14 n), columns in the order of theta.

    The law never forms it (it uses the diagonal blocks as vectors); it is
    the reference for tests.
    """
    drives = [np.diag([float(x) for x in col]) for col in (a, v, [aim.sgn(d) for d in dq], dq)]
    return np.hstack([rigid(q, dq, v, a)] + drives)


def nominal_theta(rigid: RigidBodyRegressor, spec: "RobotSpec") -> Vec:
    """Initial estimates of theta: the URDF's bodies and the spec's drives (module docstring)."""
    fc = tuple(a0 + a2 for a0, a2 in zip(spec.alpha0, spec.alpha2))
    return tuple(rigid.nominal.tolist()) + tuple(spec.J) + tuple(spec.B) + fc + (0.0,) * spec.n


# --------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class ArmManifoldParams(aim.AdaptiveManifoldParams):
    """Gains and settings of the n-joint AIM controller; the fields of
    :class:`controller_fmu.aim.AdaptiveManifoldParams` with n = ``len(Lambda)``
    and ``theta0`` of length 14 n (order of :func:`parameter_names`)."""

    PRESETS = {"aim": {}}
    LABEL = "n-joint AIM controller"

    @property
    def n(self) -> int:
        """Number of joints: the length of Lambda."""
        return len(self.Lambda) if isinstance(self.Lambda, tuple) else 0

    @property
    def n_parameters(self) -> int:
        """Length p of theta: 14 n."""
        return PER_JOINT * self.n


# --------------------------------------------------------------------- the controller
class ArmManifoldController(aim.AdaptiveManifoldController):
    """Sampled-data AIM controller for an n-joint arm (module docstring).

    The law of :class:`controller_fmu.aim.AdaptiveManifoldController` (same
    protocol, state and save format) with the regressor of the arm's model.

    Parameters
    ----------
    rigid : RigidBodyRegressor
        The arm's rigid-body regressor (it is not part of the saved state:
        a state restores into a controller of the same arm).
    params : ArmManifoldParams
        Vectors of length ``rigid.n``; validated.
    """

    STATE_FORMAT = "arm-manifold-controller"
    STATE_VERSION = 1
    PARAMS = ArmManifoldParams

    def __init__(self, rigid: RigidBodyRegressor, params: ArmManifoldParams) -> None:
        super().__init__(params, rigid)

    def set_state(self, state: Dict[str, object]) -> None:
        """Restore a state from :meth:`get_state`; it must be of an arm with as many joints."""
        try:
            n = ArmManifoldParams().replace(**dict(state["params"])).n
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise StateError(f"malformed controller state: {exc!r}") from exc
        if n != self._regressor.n:
            raise StateError(f"the state is of a {n}-joint arm, this controller's has {self._regressor.n}")
        super().set_state(state)
