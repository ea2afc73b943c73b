"""The FMI 2.0 layer of the project's FMUs: the model core as a pythonfmu ``Fmi2Slave``.

The core (:class:`cosim.fmi.adapter.FmuAdapter`) already speaks FMI 2.0's
vocabulary (scalars of the type groups Real, Integer, Boolean, String, and
pythonfmu's entry-point names), so this layer only adds what pythonfmu needs
of a slave: :func:`fmi2_class` makes a class that is both the model and an
``Fmi2Slave``, whose entry points are the core's own methods (no call in
between), whose variables pythonfmu registers when it writes the
modelDescription, and which attaches the value window to the project's FMI
2.0 front binary (``cosim/fmi/native/fmu_proxy.c``) and hands it the step
and the refresh of outputs to call directly.

Standard library and pythonfmu only, because it runs inside FMI hosts whose
Python has nothing else installed.
"""
from __future__ import annotations

import ctypes
import weakref
from typing import Optional

from pythonfmu import Fmi2Slave
from pythonfmu.enums import Fmi2Causality, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, String

from .adapter import FmuAdapter
from .window import Window, front_binary, share_direct_calls

_CLASSES = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}


def attach_window(model: FmuAdapter) -> Optional[Window]:
    """Share a new window with the FMI 2.0 front binary instantiating ``model``; None if there is none.

    Only works during the front binary's fmi2Instantiate or fmi2Reset of
    this instance (it knows which instance is calling); everywhere else (the
    model used directly, another host binary) the model works as before,
    every call in Python. Also hands the front binary the direct calls.
    """
    found = front_binary(model.resources, 2, type(model).__name__, "flexcosim_window_attach")
    if found is None:
        return None
    library, attach = found
    attach.restype = ctypes.c_int
    attach.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    window = Window(model)
    if not attach(ctypes.addressof(window.values), ctypes.addressof(window.flags),
                  ctypes.addressof(window.control), len(window.values), int(model._feedthrough)):
        return None
    window.library = library
    model._window = window
    _share_calls(window, model)
    return window


def _share_calls(window: Window, model: FmuAdapter) -> bool:
    """Give the front binary the functions it calls itself, past pythonfmu's C++; False if it takes none.

    ``step`` serves fmi2DoStep (the core's own ``do_step``, its status as
    pythonfmu would make it: fmi2OK, or fmi2Discard turned fmi2Error by the
    error it logged); ``refresh`` makes the window's outputs current for an
    fmi2GetReal of outputs that the window then serves (what a get of any of
    them computes).
    """
    # The model holds the window, which holds these functions: were they to hold the model (a bound
    # method), the model would be in a reference cycle, and the one fmi2Reset drops (pythonfmu
    # makes a new model) would wait for Python's full garbage collection, which a long-lived host
    # may not run for thousands of resets, its memory held meanwhile. Through a weak reference the
    # old model goes as pythonfmu lets go of it.
    this = weakref.ref(model)
    cls = type(model)
    do_step, get_real = cls.do_step, cls.get_real
    outputs = [vr for vr in model._outputs if model._vars[vr].type == "Real"]

    def step(current_time, step_size):
        return 0 if do_step(this(), current_time, step_size) else 2

    def refresh():
        get_real(this(), outputs)  # inputs taken in, outputs computed and published to the window
        return 0
    return share_direct_calls(window, window.library, ("flexcosim_window_direct", "flexcosim_window_log"),
                              model.log_queue, step, refresh)


class _Fmi2Layer(Fmi2Slave):
    """What :func:`fmi2_class` puts behind the model in its class: pythonfmu's side.

    The model's methods come first in the class, so pythonfmu's binary calls
    the core's entry points themselves; this class adds the variable
    declarations pythonfmu writes into the modelDescription.
    """

    def to_xml(self, model_options=None):
        """pythonfmu's modelDescription, with the model's variables declared first."""
        if not self.vars:
            values = self._values
            for i, var in enumerate(self._vars):
                self.register_variable(_CLASSES[var.type](
                    var.name,
                    causality=getattr(Fmi2Causality, var.causality),
                    variability=getattr(Fmi2Variability, var.variability),
                    description=var.description or None,
                    getter=(lambda i=i: values[i]),
                    setter=(lambda value, i=i: values.__setitem__(i, value)),
                ), nested=False)
        return Fmi2Slave.to_xml(self, {} if model_options is None else model_options)


def fmi2_class(model: type) -> type:
    """The FMI 2.0 slave class of a model class (same name).

    Its instances are ``model`` instances (the core's entry points are theirs)
    and pythonfmu ``Fmi2Slave`` instances; created inside the project's front
    binary, they share the value window with it.
    """
    def __init__(self, **kwargs):
        Fmi2Slave.__init__(self, **kwargs)  # pythonfmu's bookkeeping: vars, guid, model name
        model.__init__(self, **kwargs)
        self.description = model.DESCRIPTION
        self.author, self.license = model.AUTHOR, model.LICENSE
        attach_window(self)
    return type(model.__name__, (model, _Fmi2Layer), {"__init__": __init__, "__module__": model.__module__,
                                                      "__doc__": model.__doc__, "__qualname__": model.__qualname__})


__all__ = ["fmi2_class", "attach_window"]
