"""FMI adapter of the composite NN controller: the ``CompositeNNController`` FMU.

A sampled-data controller (docs/model.md, section 5): the outputs at a
communication point are computed from the inputs set at that point (declared
in ModelStructure), and ``doStep`` advances W0, W1 and phi over the step with
the discretisation of :meth:`controller_fmu.composite.CompositeNNController.advance`.
The ``rigid`` and ``pd`` baselines are this FMU with ``gamma = 0`` (and
``Gamma0 = 0``). In Initialization Mode the outputs are those of the inputs
and parameters set so far, with W0, W1 and phi at zero; what each then
depends on is declared too (ModelStructure/InitialUnknowns).
"""
from __future__ import annotations

from typing import Dict, Tuple

from cosim.fmi.adapter import FmuAdapter, Variable

from . import composite
from .composite import CompositeParams

_D = CompositeParams()
#: Largest hidden layer accepted: a bound so that a typo cannot exhaust the
#: host's memory (W1 alone enters y, so y grows with s1 n).
MAX_HIDDEN = 1000
TWO_JOINTS = (1, 2)
_MEASURED = ("q", "dq", "qf", "dqf")
_REFERENCE = ("qd", "dqd", "ddqd")


def input_variables(joints=TWO_JOINTS):
    """The inputs every controller FMU has: measured ``q, dq, qf, dqf`` and external ``qd, dqd, ddqd``.

    One scalar variable per signal and joint of ``joints``, each signal's joints
    consecutive (the order the value references and the front binary's batches rely on).
    """
    units = {"q": "rad", "dq": "rad/s", "qf": "rad", "dqf": "rad/s",
             "qd": "rad", "dqd": "rad/s", "ddqd": "rad/s2"}
    text = {"q": "Measured link angle", "dq": "Measured link rate", "qf": "Measured motor angle",
            "dqf": "Measured motor rate", "qd": "External reference angle",
            "dqd": "External reference rate", "ddqd": "External reference acceleration"}
    return [Variable(f"{n}[{i}]", "input", 0.0, units[n], f"{text[n]}, joint {i}")
            for n in _MEASURED + _REFERENCE for i in joints]


def joint_names(*names, joints=TWO_JOINTS):
    """``("q[1]", "q[2]", "dq[1]", ...)``: the element names of the signals ``names`` for ``joints``."""
    return tuple(f"{n}[{i}]" for n in names for i in joints)


def reference_knowns(i, *signals, offset=False):
    """What joint ``i``'s reference signals depend on in Initialization Mode.

    The external inputs ``signals`` (e.g. ``"qd", "dqd"``) or, with the
    internal reference, ``A[i]``, ``omega`` (and ``offset[i]``) at the start
    time; and the ``external_reference`` switch between the two.
    """
    return (tuple(f"{s}[{i}]" for s in signals) + (f"A[{i}]",) + ((f"offset[{i}]",) if offset else ())
            + ("omega", "external_reference"))


def error_outputs(joints=TWO_JOINTS, offset=False):
    """The outputs ``e[i]`` (11), ``r[i]`` (12) and ``q_d[i]``, which every controller FMU has.

    ``q_d[i]`` is the reference the controller tracks at the communication
    point: the input ``qd[i]`` or the internal reference, as the law sampled it.

    ``offset``: whether the internal reference has the centres ``offset[i]``.
    """
    out = [Variable(f"e[{i}]", "output", 0.0, "rad", f"Tracking error q_d - q (11), joint {i}",
                    depends=(f"q[{i}]", f"qd[{i}]"),
                    init_depends=(f"q[{i}]",) + reference_knowns(i, "qd", offset=offset)) for i in joints]
    out += [Variable(f"r[{i}]", "output", 0.0, "rad/s", f"Filtered error (12), joint {i}",
                     depends=(f"q[{i}]", f"dq[{i}]", f"qd[{i}]", f"dqd[{i}]"),
                     init_depends=(f"q[{i}]", f"dq[{i}]", f"Lambda[{i}]")
                     + reference_knowns(i, "qd", "dqd", offset=offset)) for i in joints]
    return out + [Variable(f"q_d[{i}]", "output", 0.0, "rad",
                           f"Reference link angle q_d the controller tracks, joint {i}",
                           depends=(f"qd[{i}]",), init_depends=reference_knowns(i, "qd", offset=offset))
                  for i in joints]


def reference_variables(defaults, joints=TWO_JOINTS, offset=False):
    """The internal reference's parameters ``A[i]``, ``omega`` and the ``external_reference`` switch.

    With ``offset``, also the centres ``offset[i]`` (``q_d = offset + A sin(omega t)``, the
    n-joint FMUs); the two-link FMUs keep the paper's reference without them.
    """
    if offset:
        law = "offset + A sin(omega t)"
        centres = [Variable(f"offset[{i}]", "parameter", float(defaults.offset[i - 1]), "rad",
                            f"Centre of the internal reference q_d = {law}, joint {i}") for i in joints]
    else:
        law, centres = "A sin(omega t)", []
    return ([Variable(f"A[{i}]", "parameter", float(defaults.A[i - 1]), "rad",
                      f"Amplitude of the internal reference q_d = {law}, joint {i}") for i in joints]
            + centres
            + [Variable("omega", "parameter", defaults.omega, "1/s", "Frequency of the internal reference"),
               Variable("external_reference", "parameter", False, None,
                        f"false: internal reference {law}; true: use the inputs qd, dqd, ddqd",
                        type="Boolean")])


def _outputs(joints=TWO_JOINTS, offset=False):
    # x (33) takes every joint's q, q', q_d', q_d'' (but not q_d), so tau0[i] sees
    # q_d only through its own r[i]; y (47) takes every tau0, so tau1 and tau
    # see the whole reference; z' enters tau[i] through its own joint only, and
    # z itself only through phi, a state.
    # In Initialization Mode W0, W1 and phi are zero (Remark 2), so the
    # networks and phi contribute nothing: tau0[i] = Kv r[i], tau1 = 0 and
    # tau[i] = Kv r[i] - Kf z'[i] see their own joint only.
    x_inputs = joint_names("q", "dq", "dqd", "ddqd", joints=joints)
    nn = x_inputs + joint_names("qd", joints=joints)

    def rigid_at_start(i):
        return (f"q[{i}]", f"dq[{i}]", f"Lambda[{i}]", f"Kv[{i}]") + reference_knowns(i, "qd", "dqd", offset=offset)

    def damping(i):
        return (f"dq[{i}]", f"dqf[{i}]", f"Kf[{i}]")

    out = []
    for i in joints:
        out += [Variable(f"tau[{i}]", "output", 0.0, "N.m", f"Motor torque command (55), joint {i}",
                         depends=nn + (f"dqf[{i}]",), init_depends=rigid_at_start(i) + damping(i))]
    out += error_outputs(joints, offset)
    for i in joints:
        out += [Variable(f"phi[{i}]", "output", 0.0, "N.m.s", f"Fictitious variable (50), joint {i}",
                         depends=(), init_depends=())]
    for i in joints:
        out += [Variable(f"tau0[{i}]", "output", 0.0, "N.m", f"Rigid control (35), joint {i}",
                         depends=x_inputs + (f"qd[{i}]",), init_depends=rigid_at_start(i))]
    for i in joints:
        out += [Variable(f"tau1[{i}]", "output", 0.0, "N.m", f"Corrective control (48), joint {i}",
                         depends=nn, init_depends=())]
    for i in joints:
        out += [Variable(f"tauf[{i}]", "output", 0.0, "N.m", f"Fast damping -Kf z' (14), joint {i}",
                         depends=(f"dq[{i}]", f"dqf[{i}]"), init_depends=damping(i))]
    out += [Variable("W0_norm", "output", 0.0, "1", "Frobenius norm of W0", depends=(), init_depends=()),
            Variable("W1_norm", "output", 0.0, "1", "Frobenius norm of W1", depends=(), init_depends=())]
    return out


def gain_variables(defaults, name, unit, description, strict=False, joints=TWO_JOINTS):
    """The per-joint parameters ``name[i]`` (>= 0, or > 0 if ``strict``) of a gain."""
    return [Variable(f"{name}[{i}]", "parameter", float(getattr(defaults, name)[i - 1]), unit,
                     f"{description}, joint {i}", min=0.0, strict_min=strict) for i in joints]


def composite_variables(defaults, joints=TWO_JOINTS, offset=False):
    """Every variable of a composite controller FMU with these defaults and joints.

    Parameters
    ----------
    defaults : CompositeParams
        Start values of the parameters (its vectors have one entry per joint).
    joints : tuple of int
        The joint numbers ``1..n`` of the ports.
    offset : bool
        Whether the reference has the centres ``offset[i]`` (the n-joint FMUs).
    """
    def gain(name, unit, description, strict=False):
        return gain_variables(defaults, name, unit, description, strict, joints)

    return (
        input_variables(joints) + _outputs(joints, offset)
        + gain("Lambda", "1/s", "Lambda of the filtered error (12)", strict=True)
        + gain("Kv", "N.m.s/rad", "Kv: gain on r (35)")
        + gain("Ku", "1/s", "Ku: gain on phi (48)")
        + gain("Kf", "N.m.s/rad", "Kf: fast damping gain on z' (14)")
        + gain("K_nom", "N.m/rad", "Nominal joint stiffness used in (50)")
        + [Variable("Gamma0", "parameter", defaults.Gamma0, "1", "Adaptation gain of W0 (56)", min=0.0),
           Variable("Gamma1", "parameter", defaults.Gamma1, "1", "Adaptation gain of W1 (57)", min=0.0),
           Variable("k", "parameter", defaults.k, "1", "e-modification gain of (56)-(57)", min=0.0),
           Variable("sigma_mod", "parameter", defaults.sigma_mod, "1/s",
                    "sigma-modification gain: constant leak Gamma sigma_mod W in (56)-(57); 0: off", min=0.0),
           Variable("M0", "parameter", defaults.M0, "1",
                    "Norm bound of the smooth projection of W0 (Frobenius); 0: no projection", min=0.0),
           Variable("M1", "parameter", defaults.M1, "1",
                    "Norm bound of the smooth projection of W1 (Frobenius); 0: no projection", min=0.0),
           Variable("r_dead", "parameter", defaults.r_dead, "rad/s",
                    "Dead-zone on |r|: no adaptation below r_dead, full from 2 r_dead; 0: off", min=0.0),
           Variable("k_pred", "parameter", defaults.k_pred, "rad/(N.m.s)",
                    "Composite adaptation: W0 adapts along r - k_pred (W0^T sigma0 - K_nom z); 0: off", min=0.0),
           Variable("tau_lag", "parameter", defaults.tau_lag, "N.m",
                    "Lag normalisation: adaptation rates times 1/(1 + |tau0 - K_nom z|^2/tau_lag^2); 0: off",
                    min=0.0),
           Variable("gamma", "parameter", defaults.gamma, "1",
                    "Weight of the corrective torque tau1 in (55); 0 gives the rigid controller", min=0.0),
           Variable("hidden0", "parameter", defaults.hidden0, None, "Hidden units s0 of the rigid network",
                    min=1, max=MAX_HIDDEN, type="Integer"),
           Variable("hidden1", "parameter", defaults.hidden1, None,
                    "Hidden units s1 of the corrective network", min=1, max=MAX_HIDDEN, type="Integer"),
           Variable("seed", "parameter", defaults.seed, None, "Seed of the fixed first layers V0, V1",
                    min=0, type="Integer"),
           Variable("v_scale", "parameter", defaults.v_scale, "1",
                    "V0, V1 entries uniform on [-v_scale, v_scale]", min=0.0, strict_min=True)]
        + reference_variables(defaults, joints, offset)
    )


VARIABLES = tuple(composite_variables(_D))

class ControllerAdapter(FmuAdapter):
    """FMI adapter of a sampled-data controller law (shared by every controller FMU).

    The law is a class with ``output(t, q, dq, qf, dqf[, qd, dqd, ddqd]) -> tau``,
    ``advance(h)``, ``diagnostics`` (a dict), ``get_state()``/``set_state()``
    and, optionally, a cheap ``checkpoint()``/``rollback()`` pair. A subclass
    names the law, its parameter class and which FMU parameters fill which
    field; outputs are filled from ``tau`` and the diagnostics by name
    (``key`` for a scalar, ``key[i]`` for entry i of a sequence).

    Attributes
    ----------
    LAW, PARAMS : type
    JOINT_PARAMETERS : tuple of str
        Fields given per joint, as FMU parameters ``name[1]``, ``name[2]``.
    SCALAR_PARAMETERS : tuple of str
    LONG_PARAMETERS : dict of str to int
        Fields given as ``name[1..count]`` (e.g. 12 initial estimates).
    JOINTS : tuple of int
        The joint numbers of the ports, ``(1, ..., n)``.
    """

    JOINTS: Tuple[int, ...] = TWO_JOINTS
    # advance() moves the law only; the outputs are computed from the next inputs
    ADVANCE_KEEPS_VALUES = True
    LAW: type = None
    PARAMS: type = None
    JOINT_PARAMETERS: Tuple[str, ...] = ()
    SCALAR_PARAMETERS: Tuple[str, ...] = ()
    LONG_PARAMETERS: Dict[str, int] = {}

    def parameters(self):
        fields = {name: tuple(self.values(*(f"{name}[{i}]" for i in self.JOINTS)))
                  for name in self.JOINT_PARAMETERS}
        fields.update({name: self.value(name) for name in self.SCALAR_PARAMETERS})
        for name, count in self.LONG_PARAMETERS.items():
            fields[name] = tuple(self.values(*(f"{name}[{k}]" for k in range(1, count + 1))))
        fields["reference"] = "external" if self.value("external_reference") else "internal"
        return self.PARAMS(**fields).validate()

    def make_law(self, params):
        """The law object for validated parameters (a law that needs more, say a model, overrides it)."""
        return self.LAW(params)

    def build(self) -> None:
        self.ctrl = self.make_law(self.parameters())
        index = self._index
        # each input signal's joints are consecutive value references (see input_variables)
        self._in_slices = []
        joints = len(self.JOINTS)
        for n in _MEASURED + _REFERENCE:
            first, last = index[f"{n}[1]"], index[f"{n}[{joints}]"]
            if last - first != joints - 1:
                raise RuntimeError(f"the inputs {n}[i] are not consecutive")
            self._in_slices.append((first, last + 1))
        # outputs, grouped by signal in value-reference order: (signal, scalar?)
        self._out_groups = []
        expected = self._outputs[0]
        for vr in self._outputs:
            if vr != expected:
                raise RuntimeError("the outputs are not consecutive")
            expected += 1
            key, _, rest = self._vars[vr].name.partition("[")
            if not rest:
                self._out_groups.append((key, True))
            elif rest == "1]":
                self._out_groups.append((key, False))
        self._out_range = (self._outputs[0], self._outputs[-1] + 1)
        # a law whose sample comes as one array: the outputs are one gather from it
        layout = getattr(self.ctrl, "PACKED_LAYOUT", None)
        self._gather = None
        if layout is not None:
            import numpy as np

            # the scalars follow the vectors (see the law's PACKED_LAYOUT)
            vectors = max(b for a, b in layout.values() if b is not None)
            order = []
            for key, scalar in self._out_groups:
                a, b = layout[key]
                order += [vectors * joints + a] if b is None else list(range(a * joints, b * joints))
            if len(order) == self._out_range[1] - self._out_range[0]:
                self._gather = np.array(order, dtype=np.intp)

    def compute_outputs(self) -> None:
        vals = self._values
        q, dq, qf, dqf, qd, dqd, ddqd = (vals[a:b] for a, b in self._in_slices)
        if self.ctrl.params.reference == "external":
            tau = self.ctrl.output(self._time, q, dq, qf, dqf, qd, dqd, ddqd)
        else:
            tau = self.ctrl.output(self._time, q, dq, qf, dqf)
        a, b = self._out_range
        if self._gather is not None:
            packed = self.ctrl.packed_sample
            if packed is not None:
                vals[a:b] = packed[self._gather].tolist()
                return
        signals = self.ctrl.diagnostics
        signals["tau"] = tau
        flat = []
        for key, scalar in self._out_groups:
            if scalar:
                flat.append(signals[key])
            else:
                flat.extend(signals[key])
        if len(flat) != b - a:  # a slice assignment must never resize the table
            raise RuntimeError(f"{len(flat)} output values for {b - a} outputs")
        vals[a:b] = flat

    def advance(self, t: float, h: float) -> None:
        self.ctrl.advance(h)

    def model_state(self):
        return self.ctrl.get_state()

    def restore_model_state(self, state) -> None:
        self.ctrl.set_state(state)

    # get_state() exports every weight as lists for JSON (~80 us for the NN):
    # too much for the copy taken before each doStep, where a law offers a cheaper one.
    # A law whose advance cannot fail half-way (it says so with advance_is_atomic)
    # is left as it was by a failed advance, so nothing is copied: None.
    def step_checkpoint(self):
        atomic = getattr(self.ctrl, "advance_is_atomic", None)
        if atomic is not None and atomic():
            return None
        checkpoint = getattr(self.ctrl, "checkpoint", None)
        return checkpoint() if checkpoint is not None else super().step_checkpoint()

    def step_rollback(self, checkpoint) -> None:
        if checkpoint is None:
            return
        if getattr(self.ctrl, "rollback", None) is not None:
            self.ctrl.rollback(checkpoint)
        else:
            super().step_rollback(checkpoint)


class CompositeNNController(ControllerAdapter):
    """Composite adaptive NN controller of Yao, Xie & Ye, eqs. (11)-(59)."""

    VARIABLES = VARIABLES
    DESCRIPTION = ("Composite adaptive neural-network controller for flexible-joint robots "
                   "(Yao, Xie & Ye): rigid NN tau0 (35), corrective NN tau1 (48), fast damping; "
                   "weights tuned on-line from zero")
    LAW = composite.CompositeNNController
    PARAMS = CompositeParams
    JOINT_PARAMETERS = ("Lambda", "Kv", "Ku", "Kf", "K_nom", "A")
    SCALAR_PARAMETERS = ("Gamma0", "Gamma1", "k", "sigma_mod", "M0", "M1", "r_dead", "k_pred", "tau_lag",
                         "gamma", "hidden0", "hidden1", "seed", "v_scale", "omega")
