"""The composite NN controller FMU for any serial robot: :func:`composite_adapter`.

The law of :mod:`controller_fmu.composite` is generic in n (the inputs x of
(33) and y of (47) have 5n + 1 and 3n + s1 n + 1 entries); this module makes
its FMI adapter for the robot of a :class:`~cosim.fmi.robot.RobotSpec`:
ports ``[1..n]``, default gains for that arm (:func:`robot_gains`) and the
reference ``q_d,i = offset_i + A_i sin(omega t)`` checked against the joint
limits (:func:`reference_problems`). Ports, dependencies and timing are those
of the two-link ``CompositeNNController`` (docs/model.md, section 5) with
every joint list grown to n; ``rigid`` and ``pd`` are again the same FMU with
``gamma = 0`` (and ``Gamma0 = 0``), :data:`PRESET_PARAMETERS`.

Default gains (docs/model.md, section 8): the paper's gains
are for a two-link arm whose drives would need about 100 N.m, so each gain
that carries a torque scale is scaled by the joint's effort limit, the one
per-joint size of the drive a URDF states, and the fast damping by the
joint's own spring-motor mode. With an effort of 100 N.m, K = 100 N.m/rad and
J = 0.01 kg.m^2 the rules give exactly the paper's gains.
"""
from __future__ import annotations

import math
from typing import Dict, List, Sequence

from cosim.fmi.robot import RobotSpec

from . import composite
from .composite import CompositeParams
from .fmu import CompositeNNController as TwoLinkComposite, ControllerAdapter, composite_variables
from .presets import COMPOSITE_FMU, ROBOT, presets

#: Torque [N.m] of the paper's drives, the unit of the effort scaling: the
#: paper's Kv = 50 N.m.s/rad is 100 N.m at Lambda 0.1 rad of error.
PAPER_EFFORT = 100.0
#: Tracking error [rad] at which the position gain ``Kv Lambda`` alone asks
#: for the joint's whole effort.
FULL_EFFORT_ERROR = 0.1
#: Damping ratio of the motor on its spring under the fast damping ``Kf``:
#: ``Kf / (2 sqrt(K J))``, 1.5 for the paper's Kf = 3, K = 100, J = 0.01.
FAST_DAMPING_RATIO = 1.5

#: FMU parameter values of the named variants on a robot (the registry's, :mod:`controller_fmu.presets`).
PRESET_PARAMETERS: Dict[str, Dict[str, float]] = presets(COMPOSITE_FMU, ROBOT)


def robot_gains(spec: RobotSpec) -> CompositeParams:
    """Default gains of the composite controller on the arm of ``spec``.

    Per joint i, with ``tau_max,i`` the effort limit, ``K_i`` the spring and
    ``J_i`` the motor inertia of ``spec``:

    * ``Lambda_i = 20`` 1/s, the paper's: the error dynamics, not a torque;
    * ``Kv_i = tau_max,i / (Lambda_i * 0.1 rad)``: an error of 0.1 rad asks
      the whole effort through ``Kv Lambda`` (the paper's 50 at 100 N.m),
      so a wrist gets the same error stiffness relative to its drive as
      the shoulder instead of one gain that saturates one and starves the
      other;
    * ``Kf_i = 2 * 1.5 * sqrt(K_i J_i)``: the motor on its spring (eq. (2))
      damped with ratio 1.5, as the paper's Kf = 3 does for its drives;
    * ``Ku_i = 5`` 1/s (a rate, the paper's); ``K_nom_i = K_i`` (decision
      "K in (50)": the controller's nominal stiffness is the robot's);
    * ``gamma = 1 / sqrt(min K)``: (5) with K1 = 1 for the softest joint, which
      carries the slowest fast mode;
    * the networks learn torques: with ``T = max tau_max / 100 N.m``,
      ``Gamma0 = 10 T``, ``Gamma1 = 20 T`` and ``k = 0.1 / T``, which scales
      the weights (and the e-modification's bound on them) by T and leaves
      the rate ``k Gamma |xi|`` of (56)-(57) as the paper's;
    * hidden sizes, seed and ``v_scale`` as for the paper's arm; the reference
      ``A``, ``offset``, ``omega`` from ``spec``.

    Returns
    -------
    CompositeParams
        Every vector of length ``spec.n``; validated.

    Raises
    ------
    ValueError
        If ``spec`` is invalid or a joint has no effort limit (0).
    """
    spec.validate()
    n = spec.n
    lam = 20.0
    unsized = [f"effort[{i + 1}] ({spec.joints[i]})" for i in range(n) if spec.effort[i] <= 0.0]
    if unsized:
        # a URDF's effort 0 means "not given"; a zero Kv would leave the joint unservoed
        raise ValueError(f"robot spec {spec.name!r}: {', '.join(unsized)} = 0: the default gains "
                         "scale with each joint's effort limit, give it in the spec")
    scale = max(spec.effort) / PAPER_EFFORT
    return CompositeParams(
        Lambda=(lam,) * n,
        Kv=tuple(e / (lam * FULL_EFFORT_ERROR) for e in spec.effort),
        Ku=(5.0,) * n,
        Kf=tuple(2.0 * FAST_DAMPING_RATIO * math.sqrt(k * j) for k, j in zip(spec.K, spec.J)),
        K_nom=tuple(spec.K),
        Gamma0=10.0 * scale, Gamma1=20.0 * scale, k=0.1 / scale,
        gamma=1.0 / math.sqrt(min(spec.K)),
        A=tuple(spec.A), offset=tuple(spec.offset), omega=spec.omega,
    ).validate()


def reference_problems(spec: RobotSpec, A: Sequence[float], offset: Sequence[float],
                       omega: float) -> List[str]:
    """Why the internal reference ``offset + A sin(omega t)`` does not fit the arm's limits.

    The reference sweeps ``[offset_i - |A_i|, offset_i + |A_i|]`` at speeds up
    to ``|A_i| omega``; both must stay inside joint i's URDF limits (a
    velocity limit of 0 is read as "not given").

    Parameters
    ----------
    spec : RobotSpec
        Gives the limits ``lower, upper, velocity`` and the joint names.
    A, offset : (n,) sequence of float
        Amplitudes and centres [rad].
    omega : float
        Frequency [rad/s].

    Returns
    -------
    list of str
        One message per offending joint, naming it and the values (empty when it fits).
    """
    found = []
    for i in range(spec.n):
        a, c = abs(A[i]), offset[i]
        lo, hi, top = spec.lower[i], spec.upper[i], spec.velocity[i]
        label = f"joint {i + 1} ({spec.joints[i]})"
        if c - a < lo or c + a > hi:
            found.append(f"{label}: the reference offset[{i + 1}] +- |A[{i + 1}]| = {c!r} +- {a!r} rad "
                         f"leaves the joint's limits [{lo!r}, {hi!r}]")
        if top > 0.0 and a * abs(omega) > top:
            found.append(f"{label}: the reference speed |A[{i + 1}]| omega = {a * abs(omega)!r} rad/s "
                         f"exceeds the joint's velocity limit {top!r}")
    return found


def check_reference(spec: RobotSpec, params) -> None:
    """Raise ValueError naming every joint whose internal reference leaves its limits.

    An external reference (``params.reference == "external"``) is the
    master's business and is not checked.
    """
    if params.reference != "internal":
        return
    found = reference_problems(spec, params.A, params.offset, params.omega)
    if found:
        raise ValueError("; ".join(found))


def composite_adapter(spec: RobotSpec) -> type:
    """The FMI adapter class ``CompositeNNController`` of the composite controller for ``spec``.

    Parameters
    ----------
    spec : RobotSpec
        The robot; validated. Its ``K``, ``J``, ``effort`` give the default
        gains (:func:`robot_gains`), its ``A``, ``offset``, ``omega`` the
        default reference and its limits the range of the reference.

    Returns
    -------
    type
        A :class:`~controller_fmu.fmu.ControllerAdapter` subclass with inputs
        ``q, dq, qf, dqf, qd, dqd, ddqd [1..n]``, outputs ``tau, e, r, phi,
        tau0, tau1, tauf [1..n]``, ``W0_norm``, ``W1_norm`` and the per-joint
        parameters ``Lambda, Kv, Ku, Kf, K_nom, A, offset [1..n]``. A
        reference outside the limits is refused at exitInitializationMode
        with a message naming the joint.
    """
    defaults = robot_gains(spec)
    joints = tuple(range(1, spec.n + 1))

    class CompositeNNController(ControllerAdapter):
        """Composite adaptive NN controller of Yao, Xie & Ye, eqs. (11)-(59), for an n-joint robot."""

        VARIABLES = tuple(composite_variables(defaults, joints, offset=True))
        DESCRIPTION = (f"Composite adaptive neural-network controller (Yao, Xie & Ye) for the "
                       f"{spec.n}-joint robot {spec.name}: rigid NN tau0 (35), corrective NN tau1 (48), "
                       "fast damping; weights tuned on-line from zero")
        JOINTS = joints
        LAW = composite.CompositeNNController
        PARAMS = CompositeParams
        JOINT_PARAMETERS = ("Lambda", "Kv", "Ku", "Kf", "K_nom", "A", "offset")
        SCALAR_PARAMETERS = TwoLinkComposite.SCALAR_PARAMETERS
        #: The robot this class is made for.
        SPEC = spec
        PRESETS = PRESET_PARAMETERS

        def parameters(self):
            params = super().parameters()
            check_reference(self.SPEC, params)
            return params

    return CompositeNNController
