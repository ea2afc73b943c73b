"""The adaptation laws the project ships as controller FMUs: one registry, :data:`LAWS`.

A :class:`Law` is one controller FMU: its model identifier, the module of
its FMU for the paper's two-link arm, the function that makes its FMU for an
n-joint robot, what that function needs computed when the FMU is built, and
the outputs that measure how far its adaptation has gone. Everything else
follows from the entry: the builder makes the FMUs of every arm from it
(:data:`cosim.fmi.specs.FMUS`, :func:`cosim.fmi.specs.robot_fmus`), a named
controller must name one of its FMUs (:mod:`controller_fmu.presets`), and the
per-period metrics read its norms (:data:`NORMS`).

Adding a law: its modules (the law, its FMU adapters) and one :class:`Law`
in :data:`LAWS`; then a :class:`~controller_fmu.presets.Controller` gives it
the name ``--controller`` takes. Bundled into the controller FMUs, so it
imports only the standard library.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable, Dict, Tuple

#: The kinds of arm a controller can run on: the paper's two-link arm, a robot of any n joints.
PAPER, ROBOT = "paper", "robot"
ARM_KINDS = (PAPER, ROBOT)


@dataclass(frozen=True)
class Law:
    """One adaptation law's controller FMU.

    Attributes
    ----------
    model : str
        FMI model identifier (the file ``<model>.fmu``), the same on every arm.
    paper : str
        Module of its FMU for the paper's two-link arm: it holds the model
        class (an :class:`~cosim.fmi.adapter.FmuAdapter` subclass) under the
        name ``model``, which the FMU's entry point looks up. Empty: the law
        does not exist for that arm.
    robot : str
        ``"module:function"`` making its FMU's model class for an n-joint
        robot: ``function(spec, **keywords)`` with ``spec`` a
        :class:`~cosim.fmi.robot.RobotSpec`. Empty: not for robots.
    build : str
        ``"module:function"`` computing those keywords when the FMU is built:
        ``function(spec, urdf)`` with ``urdf`` the path of the robot's URDF,
        returning a JSON-able dict (the FMU stores it, so its class is the one
        that was built). Empty: no keywords.
    norms : tuple of str
        Its outputs that measure how far the adaptation has gone (their
        growth tells a settled law from a drifting one).
    stop_time : float
        Stop time [s] of the default experiment in its modelDescription:
        two periods of the paper's 20 s reference.
    """

    model: str
    paper: str = ""
    robot: str = ""
    build: str = ""
    norms: Tuple[str, ...] = ()
    stop_time: float = 40.0

    def __post_init__(self):
        if not (self.paper or self.robot):
            raise ValueError(f"law {self.model}: no FMU for any arm (give paper or robot)")
        for name in ("robot", "build"):
            ref = getattr(self, name)
            if ref and ref.count(":") != 1:
                raise ValueError(f"law {self.model}: {name} = {ref!r} is not 'module:function'")
        if self.build and not self.robot:
            raise ValueError(f"law {self.model}: build keywords without a robot factory")

    @property
    def arms(self) -> Tuple[str, ...]:
        """The kinds of arm (:data:`ARM_KINDS`) it has an FMU for."""
        return tuple(kind for kind, where in ((PAPER, self.paper), (ROBOT, self.robot)) if where)


def function(ref: str) -> Callable:
    """Import and return the function a ``"module:function"`` reference names."""
    module, name = ref.split(":")
    return getattr(importlib.import_module(module), name)


#: Every law, in build order (after the plant's FMU).
LAWS: Dict[str, Law] = {law.model: law for law in (
    # the composite adaptive NN controller (docs/model.md, section 5)
    Law("CompositeNNController", paper="controller_fmu.fmu", robot="controller_fmu.chain_fmu:composite_adapter",
        norms=("W0_norm", "W1_norm")),
    # the adaptive integral manifold baseline, started on a robot from the URDF's nominal parameters
    Law("AdaptiveManifoldController", paper="controller_fmu.aim_fmu", robot="controller_fmu.aim_chain_fmu:aim_adapter",
        build="controller_fmu.aim_chain_fmu:nominal_estimates", norms=("theta_norm",)),
)}

#: Every law's norm outputs, each once, in registry order: what the per-period metrics record.
NORMS: Tuple[str, ...] = tuple(dict.fromkeys(n for law in LAWS.values() for n in law.norms))
