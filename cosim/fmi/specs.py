"""What makes each FMU of the project: :class:`FmuSpec`, the list :data:`FMUS`.

Shared by the builder (:mod:`cosim.fmi.export`) and the cross-check writer
(:mod:`cosim.fmi.crosscheck`), which both need a spec's adapter class.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import List, Tuple


@dataclass(frozen=True)
class FmuSpec:
    """What makes one FMU.

    Attributes
    ----------
    model_identifier : str
        FMI model identifier; also the adapter's class name.
    module : str
        Module holding the adapter class, e.g. ``"plant_fmu.fmu"``.
    packages : tuple of str
        Top-level packages of this project the FMU bundles (besides the
        FMI glue ``cosim.fmi.adapter``).
    stop_time, step_size : float
        The default experiment written into the modelDescription.
    """

    model_identifier: str
    module: str
    packages: Tuple[str, ...]
    stop_time: float = 10.0
    step_size: float = 1e-3


#: Every FMU of the project, in build order.
FMUS: List[FmuSpec] = [
    FmuSpec("FlexibleJointRobot", "plant_fmu.fmu", ("plant_fmu",)),
    FmuSpec("CompositeNNController", "controller_fmu.fmu", ("controller_fmu",), stop_time=40.0),
    FmuSpec("AdaptiveManifoldController", "controller_fmu.aim_fmu", ("controller_fmu",), stop_time=40.0),
]


def adapter_class(spec: FmuSpec):
    """Import and return the adapter class of ``spec``."""
    return getattr(importlib.import_module(spec.module), spec.model_identifier)
