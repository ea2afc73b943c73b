"""FMI adapter of the n-joint flexible-joint arm: the ``FlexibleJointRobot`` FMU of a robot.

:func:`plant_adapter` makes the adapter class for one
:class:`~cosim.fmi.robot.RobotSpec`. Ports and timing are those of the
two-link FMU (docs/model.md, section 5) with ``[i]`` = joint 1..n: inputs
``tau[i]`` and ``tau_load[i]`` held over each communication step; outputs
``q``, ``dq``, ``qf``, ``dqf`` depend on the state only (no direct
feedthrough). The parameters are the per-joint K, J, B, friction (3), q0,
qf0 with the spec's values as start values, ``g0``, ``payload`` (a point
mass at the tool frame) and ``internal_step``. The URDF is read from the
FMU's ``resources/`` folder (file ``spec.urdf``).

The FMU needs numpy and Pinocchio in the host's Python.
"""
from __future__ import annotations

import os
from cosim.fmi.adapter import FmuAdapter, Variable
from cosim.fmi.robot import RobotSpec

from .fmu import strict_note
from .model import DEFAULT_INTERNAL_STEP

# Imported here, not in build(): inside an FMU the bundle's packages are only
# importable while the FMU loads (the entry script then files them under a
# private name), so an import at run time would find an installed copy or none.
try:
    from .chain import FlexibleJointChain, JointParameters
    from .rigid_body import RigidBodyArm, require_pinocchio
    _MISSING = None
except ImportError as _exc:
    _MISSING = str(_exc)

#: Per-joint parameters: field of the spec, unit, description, range.
_PER_JOINT = (
    ("K", "N.m/rad", "Joint stiffness", dict(min=0.0, strict_min=True)),
    ("J", "kg.m2", "Motor inertia (reflected through the gear)", dict(min=0.0, strict_min=True)),
    ("B", "N.m.s/rad", "Motor viscous damping", dict(min=0.0)),
    ("alpha0", "N.m", "Coulomb friction alpha0 of eq. (3)", dict(min=0.0)),
    ("alpha1", "N.m", "Static friction excess alpha1 of eq. (3)", dict(min=0.0)),
    ("beta1", "s/rad", "Stribeck decay beta1 of eq. (3)", dict(min=0.0)),
    ("alpha2", "N.m", "High-speed friction alpha2 of eq. (3)", dict(min=0.0)),
    ("beta2", "s/rad", "Rise rate beta2 of eq. (3)", dict(min=0.0)),
    ("q0", "rad", "Initial link angle", {}),
    ("qf0", "rad", "Initial motor angle", {}),
)
_FIELDS = tuple(f for f, *_ in _PER_JOINT)


def plant_variables(spec: RobotSpec):
    """The FMU's variables for ``spec``, in value-reference order (outputs consecutive)."""
    n = spec.n

    def ports(name, causality, unit, description):
        return [Variable(f"{name}[{i}]", causality, 0.0, unit,
                         f"{description}, joint {i} ({spec.joints[i - 1]})") for i in range(1, n + 1)]

    out = (ports("tau", "input", "N.m", "Motor torque")
           + ports("tau_load", "input", "N.m", "Load disturbance T_L on the link")
           + ports("q", "output", "rad", "Link angle")
           + ports("dq", "output", "rad/s", "Link angular velocity")
           + ports("qf", "output", "rad", "Motor angle")
           + ports("dqf", "output", "rad/s", "Motor angular velocity"))
    for field, unit, description, bounds in _PER_JOINT:
        values = getattr(spec, field)
        out += [Variable(f"{field}[{i}]", "parameter", float(values[i - 1]), unit,
                         f"{description}{strict_note(bounds)}, joint {i}", **bounds) for i in range(1, n + 1)]
    out += [
        Variable("g0", "parameter", float(spec.g0), "m/s2", "Gravitational acceleration, along -z of the base",
                 min=0.0),
        Variable("payload", "parameter", float(spec.payload), "kg",
                 "Point mass at the tool frame of the last link", min=0.0),
        Variable("internal_step", "parameter", DEFAULT_INTERNAL_STEP, "s",
                 "Largest internal step of the 6th-order Runge-Kutta method; a communication step is "
                 "split into equal sub-steps no longer than this and than the error and stability "
                 "bound of the fastest mode (docs/model.md, section 1.3); at least 1 us, so that a step "
                 "cannot take forever", min=1e-6),
    ]
    return tuple(out)


def plant_adapter(spec: RobotSpec) -> type:
    """The ``FlexibleJointRobot`` adapter class of the n-joint plant of ``spec``.

    Parameters
    ----------
    spec : RobotSpec
        Validated here; its URDF is read at initialisation from the
        instance's resources folder (file ``spec.urdf``).
    """
    spec.validate()
    n = spec.n
    variables = plant_variables(spec)

    class FlexibleJointRobot(FmuAdapter):
        VARIABLES = variables
        DESCRIPTION = (f"{spec.name}: {n}-joint rigid-link flexible-joint robot, eqs. (1)-(3) of Yao, Xie & Ye "
                       "with rigid-body dynamics by Pinocchio from the bundled URDF and a located "
                       "stick/slip friction model; inputs held over each communication step")
        SPEC = spec

        def build(self) -> None:
            if _MISSING is not None:  # a host's Python without numpy
                raise ValueError(_MISSING)
            try:
                require_pinocchio()
            except ImportError as exc:  # ... or without Pinocchio
                raise ValueError(str(exc)) from None

            per_joint = {f: tuple(self.values(*(f"{f}[{i}]" for i in range(1, n + 1)))) for f in _FIELDS}
            key = (tuple(per_joint.items()), self.value("g0"), self.value("payload"), self.value("internal_step"))
            # a state restore and a failed step's rollback rebuild the model:
            # with unchanged parameters the arm (and its step-size bounds) stays
            if key == getattr(self, "_built_key", None):
                self.arm.reset(self._time)
                return
            params = JointParameters(**{f: per_joint[f] for f in _FIELDS if f not in ("q0", "qf0")})
            rigid = RigidBodyArm(self._urdf_text(), spec.joints, spec.locked, self.value("g0"),
                                 self.value("payload"), where=spec.urdf)
            self.arm = FlexibleJointChain(rigid, params, per_joint["q0"], per_joint["qf0"],
                                          self.value("internal_step"), spec.lower, spec.upper)
            self.arm.time = self._time
            self._built_key = key
            index = self._index
            self._tau_vr = [index[f"tau[{i}]"] for i in range(1, n + 1)]
            self._load_vr = [index[f"tau_load[{i}]"] for i in range(1, n + 1)]
            first = index["q[1]"]
            self._out_slice = (first, first + 4 * n)  # q, dq, qf, dqf: consecutive, as the state

        def _urdf_text(self) -> str:
            if not self.resources:
                raise ValueError(f"no resources folder: the plant needs the URDF {spec.urdf!r}")
            try:
                with open(os.path.join(self.resources, spec.urdf), encoding="utf-8") as f:
                    return f.read()
            except OSError as exc:
                raise ValueError(f"the URDF {spec.urdf!r} cannot be read from the resources folder "
                                 f"({exc.strerror or exc})") from None

        def compute_outputs(self) -> None:
            a, b = self._out_slice
            self._values[a:b] = self.arm.x.tolist()

        def advance(self, t: float, h: float) -> None:
            vals = self._values
            self.arm.step(t, h, [vals[i] for i in self._tau_vr], [vals[i] for i in self._load_vr])

        def model_state(self):
            return self.arm.get_state()

        def restore_model_state(self, state) -> None:
            self.arm.set_state(state)

    FlexibleJointRobot.__qualname__ = "FlexibleJointRobot"
    FlexibleJointRobot.__module__ = __name__
    return FlexibleJointRobot
