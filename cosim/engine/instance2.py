"""An FMI 2.0 Co-Simulation FMU instance: fmpy's ``FMU2Slave`` behind :class:`~cosim.engine.instance.Instance`.

The plan's operations are the FMI 2.0 functions themselves: ``get_real`` is
``fmi2GetReal(component, vrs, nvr, values)`` called straight on the
library's ctypes function (argument types set by fmpy), ``do_step`` is
``fmi2DoStep``.
"""
from __future__ import annotations

import ctypes
import itertools
import os
import weakref

from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

from .instance import Instance, life_cycle_names, operation

_GROUPS = ("Real", "Integer", "Boolean", "String")

# fmpy's logger proxy keeps the last logger registered in a process-wide
# global, so there is one logger for the process; it files each message under
# its instance through the componentEnvironment of the instance's callbacks.
_SINKS: dict = {}
_KEYS = itertools.count(1)
_LOGGER = []


def _dispatch(env, instance_name, status, category, message):
    ref = _SINKS.get(env)
    inst = ref() if ref is not None else None
    if inst is not None:
        inst.log(status, message.decode("utf-8", "replace") if message else "")


def _logger():
    """The process's one FMI 2.0 logger callback (made at the first instance)."""
    if not _LOGGER:
        _LOGGER.append(fmi2CallbackLoggerTYPE(_dispatch))
    return _LOGGER[0]


def _c_names() -> dict:
    names = {operation(a, g): f"fmi2{a.capitalize()}{g}" for a in ("get", "set") for g in _GROUPS}
    names.update(life_cycle_names("fmi2", "fmi2SetupExperiment", "FMUstate", "DeSerialize"))
    return names


class Instance2(Instance):
    """An FMI 2.0 Co-Simulation FMU instance (see :class:`~cosim.engine.instance.Instance`).

    Each instance has its own FMI callbacks; the process's one logger keeps
    the FMU's messages in the instance's :attr:`messages` (printf-style
    arguments formatted by fmpy's native proxy).
    """

    fmi_version = 2
    STATUS = {0: "fmi2OK", 1: "fmi2Warning", 2: "fmi2Discard", 3: "fmi2Error", 4: "fmi2Fatal", 5: "fmi2Pending"}
    C_NAMES = _c_names()
    SLAVE_METHODS = {"get_state": "getFMUstate", "set_state": "setFMUstate", "free_state": "freeFMUstate",
                     "serialize_state": "serializeFMUstate", "deserialize_state": "deSerializeFMUstate"}

    def __init__(self, name: str, path: str | os.PathLike, validate: bool = True, logging_on: bool = True):
        self._callbacks = self._make_callbacks()
        super().__init__(name, path, validate, logging_on)

    def _read(self, validate: bool) -> None:
        self._read_description(validate)
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.inputs = [v.name for v in self.md.modelVariables if v.causality == "input"]
        self.outputs = [v.name for v in self.md.modelVariables if v.causality == "output"]
        self.order = {v.name: i for i, v in enumerate(self.md.modelVariables)}
        self.dependencies = self._dependencies(lambda v: [v.name])

    def _make_callbacks(self):
        from fmpy import calloc, free

        self._key = next(_KEYS)
        _SINKS[self._key] = weakref.ref(self)
        weakref.finalize(self, _SINKS.pop, self._key, None)
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = _logger()
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        callbacks.componentEnvironment = self._key
        try:  # formats printf-style messages natively before calling the logger
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(ctypes.byref(callbacks))
        except Exception:  # pragma: no cover - platform without the proxy
            pass
        return callbacks

    def load(self) -> None:
        """Load the shared library (an ``FMU2Slave``) and instantiate."""
        self.slave = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                               modelIdentifier=self.model_identifier, instanceName=self.name)
        self.slave.instantiate(callbacks=self._callbacks, loggingOn=self.logging_on)
        self.state = "instantiated"

    # -- the plan's calls ---------------------------------------------------
    def call(self, action: str, group: str, vrs, nvr: int, pointer):
        """The plan's call of a batch: ``(function, a, b, c, d)``, called ``function(a, b, c, d)``.

        Here ``fmi2Get<group>``/``fmi2Set<group>`` with ``(component, vrs, nvr, pointer)``.
        """
        return (getattr(self.slave.dll, self.C_NAMES[operation(action, group)]), self.slave.component,
                vrs, nvr, pointer)

    def step_call(self):
        """``(function, component)`` of the step: ``function(component, t, h, no_set_prior_state)``."""
        return (self.slave.dll.fmi2DoStep, self.slave.component)

    # -- life cycle ---------------------------------------------------------
    def setup_experiment(self, start: float, stop: float | None) -> None:
        self.slave.setupExperiment(startTime=start, stopTime=stop)

    def enter_initialization_mode(self) -> None:
        self.slave.enterInitializationMode()

    def set_values(self, group: str, vrs, values) -> None:
        """Set variables of one type group (``Real``, ``Integer``, ``Boolean``, ``String``) by reference."""
        getattr(self.slave, f"set{group}")(list(vrs), list(values))

    def get_values(self, group: str, vrs) -> list:
        """Values of variables of one type group, by reference."""
        return getattr(self.slave, f"get{group}")(list(vrs))

    def reset_library(self) -> None:
        """fmi2Reset; raises ``FMICallException`` if it fails (:meth:`reset` recovers instead)."""
        self.slave.reset()

    def free(self, terminate: bool = False) -> None:
        """Terminate (if asked and legal) and free the instance; never raises."""
        slave, self.slave = self.slave, None
        self._release(slave, "fmi2FreeInstance", terminate)
