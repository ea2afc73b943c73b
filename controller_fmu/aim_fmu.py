"""FMI adapter of the AIM baseline: the ``AdaptiveManifoldController`` FMU.

Same ports and timing as the ``CompositeNNController`` FMU (docs/model.md,
section 5): a sampled-data controller whose outputs at a communication point
are computed from the inputs set at that point (declared in ModelStructure),
and whose ``doStep`` adapts the estimates and moves the h0' filter over the
step, as :meth:`controller_fmu.aim.AdaptiveManifoldController.advance` does.
In Initialization Mode the outputs are those of the inputs and parameters set
so far, with the estimates at ``theta0`` and h0' at zero; what each then
depends on is declared too (ModelStructure/InitialUnknowns).
"""
from __future__ import annotations

from cosim.fmi.adapter import Variable

# The law class has the same name as the adapter below, so it is reached
# only through its module.
from . import aim
from .fmu import (TWO_JOINTS, ControllerAdapter, joint_names, input_variables, error_outputs, gain_variables,
                  reference_knowns, reference_variables)

_D = aim.AdaptiveManifoldParams()
_THETA = range(1, aim.N_PARAMETERS + 1)


def _row_entries():
    """The entries k of theta that row i of the regressor multiplies, as ``{i: (k, ...)}``.

    Read off :func:`controller_fmu.aim.regressor` at a point where no
    entry vanishes by accident (every argument non-zero, no angle at a zero
    of cos or sin), so the declaration follows the regressor if it changes.
    """
    rows = aim.regressor((0.3, 0.7), (0.2, -0.5), (0.4, 0.9), (1.1, -0.6))
    return {i: tuple(k for k, y in zip(_THETA, row) if y != 0.0) for i, row in zip(TWO_JOINTS, rows)}


def _outputs():
    # The regressor's rows mix both joints' q, q', v and a, so tau0 (and h0,
    # tau1 and tau built on it) depend on every link and reference input;
    # qf enters no output (only qf' through the fast damping).
    # In Initialization Mode the estimates are theta0 and h0' is zero (no
    # earlier sample): tau0[i] = Y_i theta0 + Kv r[i] sees the theta0[k] its
    # row multiplies, and tau1 is zero.
    rigid = joint_names("q", "dq", "qd", "dqd", "ddqd")
    rows = _row_entries()

    def rigid_at_start(i):
        return (joint_names("q", "dq") + joint_names("Lambda") + (f"Kv[{i}]",)
                + tuple(f"theta0[{k}]" for k in rows[i])
                + sum((reference_knowns(j, "qd", "dqd", "ddqd") for j in TWO_JOINTS), ()))

    def damping(i):
        return (f"dq[{i}]", f"dqf[{i}]", f"Kf[{i}]")

    return aim_outputs(TWO_JOINTS, rigid, rigid_at_start, damping,
                       [f"Estimate of {name}" for name in aim.PARAMETER_NAMES], aim.PARAMETER_UNITS)


def aim_outputs(joints, rigid, rigid_at_start, damping, descriptions, units, offset=False):
    """The AIM controller FMU's outputs for ``joints`` (two-link and n-joint alike).

    Parameters
    ----------
    joints : sequence of int
        Joint numbers 1..n.
    rigid : tuple of str
        The inputs the regressor's torques depend on directly.
    rigid_at_start, damping : callable
        Joint i -> the knowns ``tau0[i]`` and the fast damping ``tauf[i]``
        depend on in Initialization Mode.
    descriptions, units : sequence
        Per entry k of theta: the description of ``theta[k]`` and its unit.
    offset : bool
        Whether the internal reference has centres ``offset[i]``.
    """
    out = []
    for i in joints:
        out += [Variable(f"tau[{i}]", "output", 0.0, "N.m",
                         f"Motor torque command tau0 + gamma tau1 - Kf z', joint {i}",
                         depends=rigid + (f"dqf[{i}]",), init_depends=rigid_at_start(i) + damping(i))]
    out += error_outputs(joints, offset=offset)
    for i in joints:
        out += [Variable(f"tau0[{i}]", "output", 0.0, "N.m",
                         f"Slotine-Li slow control Y theta^ + Kv r, joint {i}", depends=rigid,
                         init_depends=rigid_at_start(i))]
    for i in joints:
        out += [Variable(f"tau1[{i}]", "output", 0.0, "N.m",
                         f"Manifold correction, gamma tau1 = Kf K_nom^-1 h0', joint {i}", depends=rigid,
                         init_depends=())]
    for i in joints:
        out += [Variable(f"tauf[{i}]", "output", 0.0, "N.m", f"Fast damping -Kf z' (14), joint {i}",
                         depends=(f"dq[{i}]", f"dqf[{i}]"), init_depends=damping(i))]
    every_theta0 = tuple(f"theta0[{k}]" for k in range(1, len(descriptions) + 1))
    out += [Variable("theta_norm", "output", 0.0, "1", "Euclidean norm of the estimates theta^",
                     depends=(), init_depends=every_theta0)]
    out += [Variable(f"theta[{k}]", "output", 0.0, units[k - 1], text, depends=(),
                     init_depends=(f"theta0[{k}]",))
            for k, text in enumerate(descriptions, start=1)]
    return out


def _gain(name, unit, description, strict=False):
    return gain_variables(_D, name, unit, description, strict)


VARIABLES = tuple(
    input_variables() + _outputs()
    + _gain("Lambda", "1/s", "Lambda of the filtered error (12)", strict=True)
    + _gain("Kv", "N.m.s/rad", "Kv: gain on r in tau0")
    + _gain("Kf", "N.m.s/rad", "Kf: fast damping gain on z' (14) and of the manifold correction")
    + _gain("K_nom", "N.m/rad", "Nominal joint stiffness of the manifold correction", strict=True)
    + [Variable("gamma", "parameter", _D.gamma, "1",
                "Singular-perturbation parameter (5); 0 drops the manifold correction", min=0.0),
       Variable("Gamma_theta", "parameter", _D.Gamma_theta, "1",
                "Adaptation gain of theta^' = Gamma_theta Y^T r", min=0.0),
       Variable("theta_bound", "parameter", _D.theta_bound, "1",
                "Radius of the projection ball |theta^| <= theta_bound", min=0.0, strict_min=True),
       Variable("h0_filter", "parameter", _D.h0_filter, "s",
                "Time constant of the filtered backward difference giving h0'", min=0.0)]
    + [Variable(f"theta0[{k}]", "parameter", float(_D.theta0[k - 1]), aim.PARAMETER_UNITS[k - 1],
                f"Initial estimate of {aim.PARAMETER_NAMES[k - 1]}") for k in _THETA]
    + reference_variables(_D)
)

class AdaptiveManifoldController(ControllerAdapter):
    """Adaptive integral manifold baseline (docs/model.md, section 4)."""

    VARIABLES = VARIABLES
    DESCRIPTION = ("Adaptive integral manifold controller for flexible-joint robots (baseline of "
                   "Yao, Xie & Ye): Slotine-Li adaptive rigid control with a projected parameter "
                   "update, first-order manifold correction, fast damping")
    LAW = aim.AdaptiveManifoldController
    PARAMS = aim.AdaptiveManifoldParams
    JOINT_PARAMETERS = ("Lambda", "Kv", "Kf", "K_nom", "A")
    SCALAR_PARAMETERS = ("gamma", "Gamma_theta", "theta_bound", "h0_filter", "omega")
    LONG_PARAMETERS = {"theta0": aim.N_PARAMETERS}
