"""The FMI 3.0 layer of the project's FMUs: the model core behind pythonfmu3's ``Fmi3Slave``.

An FMI 3.0 FMU of the project is the model core of the same model
(:class:`cosim.fmi.adapter.FmuAdapter` subclass: its variable table, its
hooks, its model objects) seen through :class:`Fmi3Adapter`, which only
translates the FMI 3.0 interface onto it:

* variables ``name[1]``, ..., ``name[n]`` of the table that agree in
  causality, type, variability, unit and range become one FMI 3.0 array
  variable ``name`` of dimension ``n`` (:func:`cosim.fmi.naming.layout`);
  other variables stay scalars; value reference 0 is the independent
  variable ``time``;
* Real, Integer, Boolean, String map to Float64, Int32, Boolean, String
  (:data:`cosim.fmi.naming.FMI3_TYPE`);
* every call goes to the core's entry point, so the call sequence, the
  checks of bad input with their messages, ``doStep``'s checks, lazy
  feedthrough outputs and the bit-exact FMU state are the FMI 2.0 FMU's;
* what the core logs is logged here with the same status; a ``doStep``
  during which an error was logged returns fmi3Error, and the project's FMI
  3.0 front binary (``cosim/fmi/native/fmu3_proxy.c``) turns any other call
  during which an error was logged into an fmi3Error return.
* inside that front binary, the Float64 values are shared with it (the
  value window, as for FMI 2.0), so that setting plain inputs and getting
  up-to-date outputs while stepping cost no call into Python. The window's
  memory is the core's own window (:class:`cosim.fmi.window.Window`), which
  the core keeps up to date around each of its entry points exactly as
  behind the FMI 2.0 front binary; this layer adds no Python work of its own
  to a call, and the per-step entry points (``do_step``, ``get_float64``)
  are closures on the instance, which pythonfmu3 finds by name without
  making a bound method. The front binary also calls two functions of this
  layer itself, past pythonfmu3's C++ call path: the step, and the refresh
  of outputs that are out of date, which it then serves from the window
  (:meth:`_Window3.share_calls`).

Like the core, this module imports only the standard library and pythonfmu3
(no numpy, no pythonfmu), because it runs inside FMI hosts whose Python has
nothing else installed.
"""
from __future__ import annotations

import ctypes
from typing import List, Optional

from pythonfmu3 import Fmi3Slave
from pythonfmu3.enums import Fmi3Causality, Fmi3Status, Fmi3Variability
from pythonfmu3.fmi3slave import Fmi3StepResult
from pythonfmu3.variables import Boolean, Dimension, Float64, Int32, String

from .adapter import FmuAdapter
from .naming import Port, layout, port_description
from .window import FAST_GET, FAST_SET, Window, front_binary, share_direct_calls

_CLASSES = {"Float64": Float64, "Int32": Int32, "Boolean": Boolean, "String": String}


class _Window3:
    """The Float64 values this instance shares with its front binary.

    The memory is that of the core's window (:class:`cosim.fmi.window.Window`:
    one slot per scalar of the model's table, the control words), which the
    core keeps up to date itself around every entry point, as it does behind
    the FMI 2.0 front binary; this object only adds what the FMI
    3.0 front binary reads per FMI 3.0 value reference: ``first`` and
    ``count`` (where its elements are, and how many: by the counts the front
    binary refuses a get or set of any type whose ``nValues`` is not its
    references', which pythonfmu3's binary would take on trust) and
    ``flags`` (whether it may serve sets of it, plain Float64 inputs, or
    gets, Float64 outputs), and the slot for fmi3EnterInitializationMode's
    start time.
    """

    def __init__(self, adapter: "Fmi3Adapter"):
        core, ports = adapter._core, adapter._ports
        self.shared = Window(core)
        self.values, self.control = self.shared.values, self.shared.control
        plain, outputs = core._plain_inputs["Real"], frozenset(core._outputs)
        flags = [0] * len(ports)
        for port in ports:
            if port.type != "Float64" or not port.scalars:
                continue
            # the core window's own rule, per element: every element of a port is of one kind
            if plain.issuperset(port.scalars):
                flags[port.value_reference] = FAST_SET
            elif outputs.issuperset(port.scalars):
                flags[port.value_reference] = FAST_GET
        self.flags = (ctypes.c_ubyte * len(ports))(*flags)
        self.start_time = (ctypes.c_double * 1)()
        self.first = (ctypes.c_uint * len(ports))(*(p.scalars[0] if p.scalars else 0 for p in ports))
        self.count = (ctypes.c_uint * len(ports))(*(len(p.scalars) for p in ports))

    @classmethod
    def attach(cls, adapter: "Fmi3Adapter") -> Optional["_Window3"]:
        """Share a new window with the front binary that is instantiating us; None if there is none."""
        found = front_binary(adapter.resources, 3, adapter.modelName, "flexcosim_window3_attach")
        if found is None:
            return None
        library, attach = found
        attach.restype = ctypes.c_int
        attach.argtypes = [ctypes.c_void_p] * 5 + [ctypes.c_size_t, ctypes.c_size_t, ctypes.c_int, ctypes.c_void_p]
        window = cls(adapter)
        if not attach(ctypes.addressof(window.values), ctypes.addressof(window.flags),
                      ctypes.addressof(window.control), ctypes.addressof(window.first),
                      ctypes.addressof(window.count), len(window.flags), len(window.values),
                      int(adapter._core._feedthrough), ctypes.addressof(window.start_time)):
            return None
        # from now on the core takes the window's inputs in and publishes to it
        adapter._core._window = window.shared
        window.library = library
        return window

    def share_calls(self, adapter: "Fmi3Adapter") -> bool:
        """Give the front binary the functions it calls itself, without pythonfmu3; False if it takes none.

        ``step`` serves fmi3DoStep; ``refresh`` makes the window's outputs
        current for an fmi3GetFloat64 of outputs the window then serves (the
        same computation the model's adapter does for a get of any of them).
        What they log is passed on to the front binary at once.
        """
        core, do_step = adapter._core, adapter.do_step
        outputs = sorted(i for i in core._outputs if core._vars[i].type == "Real")

        def step(current_time, step_size):
            return int(do_step(current_time, step_size).status)

        def refresh():
            core.get_real(outputs)  # inputs taken in, outputs computed and published to the window
            if core.log_queue:
                adapter._drain()
            return 0
        return share_direct_calls(self, self.library, ("flexcosim_window3_direct", "flexcosim_window3_log"),
                                  adapter.log_queue, step, refresh)


_STEP_OK, _STEP_FAILED = Fmi3StepResult(status=Fmi3Status.ok), Fmi3StepResult(status=Fmi3Status.error)


class Fmi3Adapter(Fmi3Slave):
    """Base class of the project's FMI 3.0 FMUs (see the module docstring).

    Subclasses set ``MODEL``, the model class (an
    :class:`~cosim.fmi.adapter.FmuAdapter` subclass); :func:`fmi3_class`
    makes them.
    """

    MODEL: type = None
    #: False: every scalar of the model is a scalar port (:func:`cosim.fmi.naming.layout`).
    ARRAYS: bool = True

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        model = self.MODEL
        self.modelName = model.__name__
        self.description = model.DESCRIPTION
        self.author, self.license = model.AUTHOR, model.LICENSE
        self._core = model(instance_name=kwargs["instance_name"], resources=kwargs.get("resources"),
                           visible=kwargs.get("visible", False))
        self._ports = layout(model.VARIABLES, self.ARRAYS)
        self._errors = False
        # (type, value references) -> the core's value references they cover, for valid requests
        self._flats = {}
        self._float64_flats = {}
        for port in self._ports:
            var = self._declaration(port)
            self.register_variable(var, nested=False)
        self._drain()
        self._window = None
        self._window = _Window3.attach(self)
        # pythonfmu3 looks the entry points up by name at every call: on the
        # instance, the per-step ones are plain closures, a bound method and a
        # frame less each
        self.do_step, self.get_float64 = self._step_entry(), self._get_float64_entry()
        if self._window is not None:
            self._window.share_calls(self)

    def _step_entry(self):
        core, drain, do_step = self._core, self._drain, self._core.do_step

        def step(current_time: float, step_size: float):
            ok = do_step(current_time, step_size)
            if (core.log_queue and drain()) or not ok:
                return _STEP_FAILED
            return _STEP_OK
        step.__doc__ = Fmi3Adapter.do_step.__doc__
        return step

    def _get_float64_entry(self):
        core, drain, get_real, known = self._core, self._drain, self._core.get_real, self._float64_flats

        def get_float64(vrs):
            flat = known.get(tuple(vrs))
            if flat is None:  # first request of these value references, time, or a bad one
                return self._get(vrs, "Float64", get_real, 0.0)
            values = get_real(flat)
            if core.log_queue:
                drain()
            return values
        return get_float64

    def _declaration(self, port: Port):
        cls = _CLASSES[port.type]
        if not port.scalars:
            return Float64("time", causality=Fmi3Causality.independent,
                           variability=Fmi3Variability.continuous, description="Simulation time",
                           getter=lambda: self._core._time)
        first = self.MODEL.VARIABLES[port.scalars[0]]
        var = cls(port.name, causality=getattr(Fmi3Causality, first.causality),
                  variability=getattr(Fmi3Variability, first.variability),
                  description=port_description(self.MODEL.VARIABLES, port) or None,
                  getter=lambda p=port: self._read(p), setter=lambda v, p=port: self._write(p, v))
        if port.dimension is not None:
            # set after construction: pythonfmu3 demands numpy for arrays
            # only to reshape values, which this class does not use
            var._dimensions = [Dimension(start=str(port.dimension))]
        return var

    # ------------------------------------------------------------ plumbing
    def _drain(self) -> bool:
        """Move the core's log messages here; True if one was an error."""
        queue = self._core.log_queue
        if not queue:
            return False
        failed = False
        for message in queue:
            status = Fmi3Status(min(int(message.status), int(Fmi3Status.fatal)))
            failed |= status >= Fmi3Status.error
            self.log(message.msg, status)
        queue.clear()
        self._errors |= failed
        return failed

    def _error(self, message: str) -> None:
        self.log(message, Fmi3Status.error)
        self._errors = True

    def _flat(self, vrs, kind: str) -> Optional[List[int]]:
        ports, flat = self._ports, []
        for vr in vrs:
            if vr == 0:
                # a get of Float64 takes time out before it comes here
                self._error("time (valueReference 0) is the independent variable: it cannot be set" if kind
                            == "Float64" else f"time (valueReference 0) is a Float64, not a {kind}")
                return None
            if not 0 < vr < len(ports):
                self._error(f"no variable with valueReference {vr}")
                return None
            port = ports[vr]
            if port.type != kind:
                self._error(f"{port.name} (valueReference {vr}) is a {port.type}, not a {kind}")
                return None
            flat.extend(port.scalars)
        return flat

    def _sizes(self, vrs) -> int:
        ports = self._ports
        return sum(len(ports[vr].scalars) if 0 < vr < len(ports) else 1 for vr in vrs)

    def _flat_of(self, vrs, kind: str) -> Optional[List[int]]:
        """:meth:`_flat`, remembered for valid requests (the per-step ones repeat)."""
        key = (kind, tuple(vrs))
        flat = self._flats.get(key)
        if flat is None:
            flat = self._flat(vrs, kind)
            if flat is not None:
                self._flats[key] = flat
                if kind == "Float64":
                    self._float64_flats[key[1]] = flat
        return flat

    def _get(self, vrs, kind: str, getter, zero):
        if kind == "Float64" and 0 in vrs:
            return self._get_with_time(vrs, getter)
        flat = self._flat_of(vrs, kind)
        if flat is None:
            return [zero] * self._sizes(vrs)
        values = getter(flat)
        self._drain()
        return values

    def _get_with_time(self, vrs, getter) -> list:
        """The Float64 values of ``vrs`` among which is time (0, FMI 3.0 lets a host get it): the FMU's time there."""
        others = [vr for vr in vrs if vr != 0]
        got = iter(self._get(others, "Float64", getter, 0.0) if others else ())
        now, values = float(self._core._time), []
        for vr in vrs:
            if vr == 0:
                values.append(now)
            else:
                values.extend(next(got) for _ in range(self._sizes((vr,))))
        return values

    def _set(self, vrs, values, kind: str, setter):
        flat = self._flat_of(vrs, kind)
        if flat is None:
            return
        values = list(values)
        if len(values) != len(flat):
            self._error(f"{len(values)} values for {len(flat)} elements of valueReferences {list(vrs)}")
            return
        setter(flat, values)
        self._drain()

    def _read(self, port: Port):
        values = self._core.values(*(self.MODEL.VARIABLES[i].name for i in port.scalars))
        return values if port.dimension is not None else values[0]

    def _write(self, port: Port, value):
        values = value if port.dimension is not None else [value]
        self._set([port.value_reference], values, port.type, self._setter(port.type))

    def _setter(self, kind: str):
        core = self._core
        return {"Float64": core.set_real, "Int32": core.set_integer, "Boolean": core.set_boolean,
                "String": core.set_string}[kind]

    # ------------------------------------------------------- FMI entry points
    def enter_initialization_mode(self):
        # pythonfmu3's binary passes no start time; our front binary leaves it in the window. A start
        # time the core refuses (not finite) fails the call and leaves the instance instantiated.
        self._core.setup_experiment(self._window.start_time[0] if self._window is not None else 0.0)
        if not self._drain():
            self._core.enter_initialization_mode()
            self._drain()

    def exit_initialization_mode(self):
        self._core.exit_initialization_mode()
        self._drain()

    def do_step(self, current_time: float, step_size: float):
        """One step of the core; fmi3Error when it failed or logged an error."""
        ok = self._core.do_step(current_time, step_size)
        failed = self._drain()
        return _STEP_FAILED if (failed or not ok) else _STEP_OK

    def terminate(self):
        self._core.terminate()
        self._drain()

    def get_float64(self, vrs):
        return self._get(vrs, "Float64", self._core.get_real, 0.0)

    def get_int32(self, vrs):
        return self._get(vrs, "Int32", self._core.get_integer, 0)

    def get_boolean(self, vrs):
        return self._get(vrs, "Boolean", self._core.get_boolean, False)

    def get_string(self, vrs):
        return self._get(vrs, "String", self._core.get_string, "")

    def set_float64(self, vrs, values):
        self._set(vrs, values, "Float64", self._core.set_real)

    def set_int32(self, vrs, values):
        self._set(vrs, values, "Int32", self._core.set_integer)

    def set_boolean(self, vrs, values):
        self._set(vrs, values, "Boolean", self._core.set_boolean)

    def set_string(self, vrs, values):
        self._set(vrs, values, "String", self._core.set_string)

    def _get_fmu_state(self):
        state = self._core._get_fmu_state()
        self._drain()
        return state

    def _set_fmu_state(self, state):
        self._core._set_fmu_state(state)
        self._drain()

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        return FmuAdapter._fmu_state_to_bytes(state)

    @staticmethod
    def _fmu_state_from_bytes(data: bytes):
        return FmuAdapter._fmu_state_from_bytes(data)

    def _take_errors(self) -> bool:
        """Whether an error was logged since the last call of this method (front binary)."""
        errors, self._errors = self._errors, False
        return errors


def fmi3_class(model: type, arrays: bool = True) -> type:
    """The FMI 3.0 slave class of a model class (same name); ``arrays=False``: scalar ports only."""
    return type(model.__name__, (Fmi3Adapter,), {"MODEL": model, "ARRAYS": bool(arrays), "__module__": __name__,
                                                 "__doc__": model.__doc__})


__all__ = ["Fmi3Adapter", "fmi3_class"]
