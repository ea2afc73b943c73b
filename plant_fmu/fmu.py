"""FMI adapter of the flexible-joint arm: the ``FlexibleJointRobot`` FMU.

Ports and timing of docs/model.md, section 5: inputs ``tau[i]`` and
``tau_load[i]`` are held over each communication step; outputs ``q``, ``dq``,
``qf``, ``dqf`` depend on the state only (no direct feedthrough). In
Initialization Mode they are the initial state: ``q = q0``, ``qf = qf0``, at
rest, whatever the inputs (declared in ModelStructure/InitialUnknowns).
"""
from __future__ import annotations

from cosim.fmi.adapter import FmuAdapter, Variable

from .dynamics import ArmParameters
from .model import DEFAULT_INTERNAL_STEP, FlexibleJointArm

_DEFAULTS = ArmParameters()


def strict_note(bounds) -> str:
    """The words that say a ``min`` is exclusive, for the modelDescription.

    FMI has only inclusive ranges: a variable whose ``strict_min`` rejects the
    value ``min`` itself (a stiffness, a mass) still declares ``min="0.0"``, and
    its description says that 0 is refused. The words go before the element's
    ", joint i", which an FMI 3.0 array's description drops.
    """
    return f" (> {bounds['min']:g}: the min is exclusive)" if bounds.get("strict_min") else ""


def _pair(name, start, unit, description, **kw):
    return [Variable(f"{name}[{i}]", "parameter", float(start[i - 1]), unit,
                     f"{description}{strict_note(kw)}, joint {i}", **kw) for i in (1, 2)]


def _ports(name, causality, unit, description):
    return [Variable(f"{name}[{i}]", causality, 0.0, unit, f"{description}, joint {i}") for i in (1, 2)]


def _state(name, unit, description, start=None):
    """Outputs ``name[i]``: a state, which starts at the parameter ``start[i]`` (or at rest, 0)."""
    return [Variable(f"{name}[{i}]", "output", 0.0, unit, f"{description}, joint {i}",
                     init_depends=(f"{start}[{i}]",) if start else ()) for i in (1, 2)]


VARIABLES = (
    _ports("tau", "input", "N.m", "Motor torque")
    + _ports("tau_load", "input", "N.m", "Load disturbance T_L on the link")
    + _state("q", "rad", "Link angle", start="q0")
    + _state("dq", "rad/s", "Link angular velocity")
    + _state("qf", "rad", "Motor angle", start="qf0")
    + _state("dqf", "rad/s", "Motor angular velocity")
    + _pair("l", _DEFAULTS.l, "m", "Link length", min=0.0, strict_min=True)
    + _pair("m", _DEFAULTS.m, "kg", "Link mass", min=0.0, strict_min=True)
    + [Variable("g0", "parameter", _DEFAULTS.g0, "m/s2", "Gravitational acceleration", min=0.0)]
    + _pair("K", _DEFAULTS.K, "N.m/rad", "Joint stiffness", min=0.0, strict_min=True)
    + _pair("J", _DEFAULTS.J, "kg.m2", "Motor inertia", min=0.0, strict_min=True)
    + _pair("B", _DEFAULTS.B, "N.m.s/rad", "Motor viscous damping", min=0.0)
    + _pair("alpha0", _DEFAULTS.alpha0, "N.m", "Coulomb friction alpha0 of eq. (3)", min=0.0)
    + _pair("alpha1", _DEFAULTS.alpha1, "N.m", "Static friction excess alpha1 of eq. (3)", min=0.0)
    + _pair("beta1", _DEFAULTS.beta1, "s/rad", "Stribeck decay beta1 of eq. (3)", min=0.0)
    + _pair("alpha2", _DEFAULTS.alpha2, "N.m", "High-speed friction alpha2 of eq. (3)", min=0.0)
    + _pair("beta2", _DEFAULTS.beta2, "s/rad", "Rise rate beta2 of eq. (3)", min=0.0)
    + _pair("q0", (0.0, 0.0), "rad", "Initial link angle")
    + _pair("qf0", (0.0, 0.0), "rad", "Initial motor angle")
    + [Variable("internal_step", "parameter", DEFAULT_INTERNAL_STEP, "s",
                "Largest internal step of the 6th-order Runge-Kutta method; a communication step is "
                "split into equal sub-steps no longer than this and than the error and stability "
                "bound of the fastest mode (docs/model.md, section 1.3); at least 1 us, so that a step "
                "cannot take forever",
                min=1e-6)]
)

_PARAMETER_FIELDS = ("l", "m", "K", "J", "B", "alpha0", "alpha1", "beta1", "alpha2", "beta2")
_OUTPUTS = ("q[1]", "q[2]", "dq[1]", "dq[2]", "qf[1]", "qf[2]", "dqf[1]", "dqf[2]")


class FlexibleJointRobot(FmuAdapter):
    """Two-link rigid-link flexible-joint arm of Yao, Xie & Ye, eqs. (1)-(3)."""

    VARIABLES = VARIABLES
    DESCRIPTION = ("Two-link rigid-link flexible-joint robot arm, eqs. (1)-(3) of Yao, Xie & Ye, with a "
                   "located stick/slip friction model; inputs held over each communication step")

    def build(self) -> None:
        pairs = {f: tuple(self.values(f"{f}[1]", f"{f}[2]")) for f in _PARAMETER_FIELDS}
        params = ArmParameters(g0=self.value("g0"), **pairs).validate()
        self.arm = FlexibleJointArm(params, internal_step=self.value("internal_step"),
                                    q0=self.values("q0[1]", "q0[2]"), qf0=self.values("qf0[1]", "qf0[2]"))
        self.arm.time = self._time
        index = self._index
        self._in_vr = tuple(index[n] for n in ("tau[1]", "tau[2]", "tau_load[1]", "tau_load[2]"))
        # the outputs are the state, in order and consecutive (see VARIABLES)
        first = index[_OUTPUTS[0]]
        if [index[n] for n in _OUTPUTS] != list(range(first, first + len(_OUTPUTS))):
            raise RuntimeError("the plant's outputs are not consecutive")
        self._out_slice = (first, first + len(_OUTPUTS))

    def compute_outputs(self) -> None:
        a, b = self._out_slice
        self._values[a:b] = self.arm.x

    def advance(self, t: float, h: float) -> None:
        vals = self._values
        i1, i2, i3, i4 = self._in_vr
        self.arm.step(t, h, (vals[i1], vals[i2]), (vals[i3], vals[i4]))

    def model_state(self):
        return self.arm.get_state()

    def restore_model_state(self, state) -> None:
        self.arm.set_state(state)
