"""Controllers of the flexible-joint co-simulation, as plain Python (no FMI code).

* :mod:`controller_fmu.composite` -- the composite adaptive NN controller of
  Yao, Xie & Ye (eqs. (11)-(59)): :class:`CompositeParams`,
  :class:`CompositeNNController`.
* :mod:`controller_fmu.nn` -- the first-layer-fixed MLP.
* :mod:`controller_fmu.reference` -- the sinusoidal reference trajectory.

The names above are loaded on first use, so importing the package (or only
the reference module) does not import numpy.
"""
from __future__ import annotations

import importlib

_LAZY = {
    "CompositeParams": "composite",
    "CompositeNNController": "composite",
    "ParameterError": "params",
    "StateError": "params",
    "ControllerUsageError": "params",
    "SineReference": "reference",
}

__all__ = sorted(_LAZY)


def __getattr__(name):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
