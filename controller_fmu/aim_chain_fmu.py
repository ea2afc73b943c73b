"""FMI adapter of the n-joint AIM controller: :func:`aim_adapter`, the ``AdaptiveManifoldController`` FMU of a robot.

The law is :class:`controller_fmu.aim_chain.ArmManifoldController`; this module
gives it the ports of the two-link ``AdaptiveManifoldController`` FMU
(:mod:`controller_fmu.aim_fmu`) for the n joints of a
:class:`~cosim.fmi.robot.RobotSpec`: outputs ``theta[1..14 n]``, parameters
``theta0[1..14 n]`` and the reference centres ``offset[i]``, with the
composite controller's default gains for that robot
(:func:`controller_fmu.chain_fmu.robot_gains`).
"""
from __future__ import annotations

import copy
import math
import os
from typing import Dict, List, Optional, Sequence

from cosim.fmi.adapter import Variable
from cosim.fmi.robot import RobotSpec

from . import aim_fmu
from .aim_chain import (BODY_PARAMETERS, DRIVE_PARAMETERS, ArmManifoldController, ArmManifoldParams,
                    RigidBodyRegressor, arm_model, nominal_theta, parameter_descriptions, parameter_names,
                    parameter_units)
from .fmu import ControllerAdapter, joint_names, input_variables, gain_variables, reference_knowns, reference_variables
from .chain_fmu import check_reference, robot_gains

#: The scalar settings of the law, declared as for the two-link FMU.
_SCALARS = ("gamma", "Gamma_theta", "theta_bound", "h0_filter")


def _scalar_variables(defaults: ArmManifoldParams) -> list:
    """The FMU parameters of :data:`_SCALARS`: the two-link FMU's, started at ``defaults``."""
    out = []
    for variable in aim_fmu.VARIABLES:
        if variable.name in _SCALARS:
            variable = copy.copy(variable)
            variable.start = getattr(defaults, variable.name)
            out.append(variable)
    return out


def aim_defaults(spec: RobotSpec, theta0: Sequence[float]) -> ArmManifoldParams:
    """Default gains of the n-joint AIM controller.

    The composite controller's defaults for the robot (:func:`controller_fmu.chain_fmu.robot_gains`:
    Lambda, Kv, Kf, K_nom, gamma and the reference), so that the two laws
    differ only in what replaces the NN, as on the paper's arm;
    ``Gamma_theta = 0.1`` and ``h0_filter = 0.01`` s as there; ``theta0``
    the nominal estimates and ``theta_bound`` twice their norm.
    """
    g = robot_gains(spec)
    norm = math.sqrt(math.fsum(t * t for t in theta0))
    return ArmManifoldParams(
        Lambda=g.Lambda, Kv=g.Kv, Kf=g.Kf, K_nom=g.K_nom, gamma=g.gamma,
        Gamma_theta=0.1, theta_bound=max(2.0 * norm, 1.0), h0_filter=0.01,
        theta0=tuple(float(t) for t in theta0), A=g.A, offset=g.offset, omega=g.omega,
    ).validate()


def _outputs(joints, descriptions, units):
    # as the two-link FMU: the regressor mixes every joint, so tau0 (and h0,
    # tau1 and tau built on it) depends on every link and reference input;
    # qf enters no output (only qf' through the fast damping).
    # In Initialization Mode the estimates are theta0 and h0' is zero: tau0[i]
    # = Y_i theta0 + Kv r[i] sees the theta0[k] that row i multiplies, those of
    # the bodies from link i outwards (the torque at a joint of a serial chain
    # carries the links beyond it) and joint i's own drive entries; tau1 is zero.
    n = len(joints)
    rigid = joint_names("q", "dq", "qd", "dqd", "ddqd", joints=joints)
    body = len(BODY_PARAMETERS)
    references = sum((reference_knowns(j, "qd", "dqd", "ddqd", offset=True) for j in joints), ())

    def row_entries(i):
        bodies = range(body * (i - 1) + 1, body * n + 1)
        drives = (body * n + k * n + i for k in range(len(DRIVE_PARAMETERS)))
        return tuple(f"theta0[{k}]" for k in (*bodies, *drives))

    def rigid_at_start(i):
        return (joint_names("q", "dq", "Lambda", joints=joints) + (f"Kv[{i}]",) + row_entries(i) + references)

    def damping(i):
        return (f"dq[{i}]", f"dqf[{i}]", f"Kf[{i}]")

    return aim_fmu.aim_outputs(joints, rigid, rigid_at_start, damping,
                               [f"Estimate of {text}" for text in descriptions], units, offset=True)


def nominal_estimates(spec: RobotSpec, urdf: str) -> Dict[str, List[float]]:
    """The keywords of :func:`aim_adapter` computed when its FMU is built: ``{"theta0": [...]}``.

    ``theta0`` (14 n floats) are the URDF's nominal parameters
    (:func:`~controller_fmu.aim_chain.nominal_theta`), read with Pinocchio from
    the file ``urdf``; the FMU gets the values, so it needs no URDF parsing
    to declare its start values.
    """
    spec.validate()
    return {"theta0": [float(t) for t in nominal_theta(RigidBodyRegressor(arm_model(spec, urdf)), spec)]}


def aim_adapter(spec: RobotSpec, urdf: Optional[str] = None,
                theta0: Optional[Sequence[float]] = None) -> type:
    """The FMI adapter class ``AdaptiveManifoldController`` of the AIM baseline for ``spec``.

    Parameters
    ----------
    spec : RobotSpec
        The robot; validated. The FMU reads ``spec.urdf`` from its
        ``resources`` folder at exitInitializationMode.
    urdf : str, optional
        Path of the robot's URDF, read (with Pinocchio) for the nominal
        initial estimates (:func:`nominal_estimates`) when ``theta0`` is not given.
    theta0 : (14 n,) sequence of float, optional
        Start values of the initial estimates ``theta0[k]``; given, the URDF is
        not read here (so an FMU's entry module can pass the values its build
        wrote and make exactly the class that was built).

    Returns
    -------
    type
        A :class:`~controller_fmu.fmu.ControllerAdapter` subclass with the
        ports of the two-link ``AdaptiveManifoldController`` for n joints
        (outputs ``theta[1..14 n]``, parameters ``theta0[1..14 n]``) and the
        reference centres ``offset[i]``.
    """
    spec.validate()
    n = spec.n
    names, units = parameter_names(n), parameter_units(n)
    descriptions = parameter_descriptions(spec.joints)
    if theta0 is None:
        if urdf is None:
            raise ValueError("aim_adapter needs the URDF's path or theta0 for the initial estimates")
        theta0 = nominal_estimates(spec, urdf)["theta0"]
    theta0 = tuple(float(t) for t in theta0)
    if len(theta0) != len(names):
        raise ValueError(f"theta0 has {len(theta0)} values; a {n}-joint arm has {len(names)} parameters")
    defaults = aim_defaults(spec, theta0)
    joints = tuple(range(1, n + 1))

    def gain(name, unit, description, strict=False):
        return gain_variables(defaults, name, unit, description, strict, joints)

    variables = tuple(
        input_variables(joints) + _outputs(joints, descriptions, units)
        + gain("Lambda", "1/s", "Lambda of the filtered error (12)", strict=True)
        + gain("Kv", "N.m.s/rad", "Kv: gain on r in tau0")
        + gain("Kf", "N.m.s/rad", "Kf: fast damping gain on z' (14) and of the manifold correction")
        + gain("K_nom", "N.m/rad", "Nominal joint stiffness of the manifold correction", strict=True)
        + _scalar_variables(defaults)
        + [Variable(f"theta0[{k}]", "parameter", theta0[k - 1], units[k - 1],
                    f"Initial estimate of {descriptions[k - 1]}") for k in range(1, len(names) + 1)]
        + reference_variables(defaults, joints, offset=True)
    )

    class AdaptiveManifoldController(ControllerAdapter):
        """Adaptive integral manifold baseline (docs/model.md, section 4) for an n-joint robot."""

        VARIABLES = variables
        DESCRIPTION = (f"Adaptive integral manifold controller for the {n}-joint robot {spec.name} "
                       "(baseline of Yao, Xie & Ye): Slotine-Li adaptive rigid control on the URDF's "
                       "inertial-parameter regressor with a projected update, first-order manifold "
                       "correction, fast damping")
        JOINTS = joints
        LAW = ArmManifoldController
        PARAMS = ArmManifoldParams
        JOINT_PARAMETERS = ("Lambda", "Kv", "Kf", "K_nom", "A", "offset")
        SCALAR_PARAMETERS = ("gamma", "Gamma_theta", "theta_bound", "h0_filter", "omega")
        LONG_PARAMETERS = {"theta0": len(names)}
        SPEC = spec
        PRESETS = {"aim": {}, "aim-zero": {f"theta0[{k}]": 0.0 for k in range(1, len(names) + 1)}}

        def parameters(self):
            params = super().parameters()
            check_reference(self.SPEC, params)
            return params

        def make_law(self, params):
            # the URDF is parsed once per instance; a restored state rebuilds only the law
            rigid = getattr(self, "_rigid", None)
            if rigid is None:
                if not self.resources:
                    raise ValueError(f"no resources folder: the controller needs the URDF {self.SPEC.urdf!r}")
                rigid = RigidBodyRegressor(arm_model(self.SPEC, os.path.join(self.resources, self.SPEC.urdf)))
                self._rigid = rigid
            return ArmManifoldController(rigid, params)

    return AdaptiveManifoldController
