"""An FMI 3.0 Co-Simulation FMU instance behind the interface the master drives.

The master, its plan and the SSP reader speak in scalar variables with FMI
2.0 type groups (``Real``, ``Integer``, ``Boolean``). :class:`_Instance3`
presents an FMI 3.0 FMU (fmpy's ``FMU3Slave``) that way, so FMI 2.0 and FMI
3.0 FMUs connect in one system:

* an array variable ``q`` of dimension n is seen as its elements ``q[1]``,
  ..., ``q[n]`` (row-major for several dimensions, indices from 1), which are
  exactly the names of the FMI 2.0 FMUs of the project; a scalar keeps its
  name. Each element gets a value reference of its own (its position in the
  element table), which only this module interprets;
* Float64 is ``Real``, Int32 (and the other integer types up to 32 bits) is
  ``Integer``, Boolean is ``Boolean``; other FMI 3.0 types (Float32, Int64,
  Binary, Clock) are listed but not connectable;
* ``call("fmi2GetReal", ...)`` prepares a batch of the plan: a batch of
  whole arrays in table order (every exchange of the project's FMUs) is
  fmi3GetFloat64/fmi3SetFloat64 itself, bound to the instance, so no Python
  runs between the master and the FMU; for any other batch,
  ``function("fmi2GetReal")`` and the other names return callables with the
  FMI 2.0 C signature, which gather whole arrays from fmi3GetFloat64 and
  scatter them into the element buffer, or complete the elements set with
  the others' last values (kept in a shadow, read back from the FMU for
  arrays a direct call set) before fmi3SetFloat64;
* ``fmi2DoStep`` becomes fmi3DoStep; an FMU that asks to terminate the
  simulation makes the step fail with fmi3Error's status;
* ``setupExperiment`` only keeps the start and stop time, which
  ``enterInitializationMode`` passes to fmi3EnterInitializationMode.
"""
from __future__ import annotations

import ctypes
import functools
import logging
from pathlib import Path

from fmpy import read_model_description
from fmpy.fmi1 import FMICallException

from .errors import UnsupportedFMUError
from .instance import _Common, unconverted

logger = logging.getLogger("cosim.engine.master")

#: FMI 3.0 type -> the FMI 2.0 type the master groups by.
_TYPE2 = {"Float64": "Real", "Int32": "Integer", "Int16": "Integer", "Int8": "Integer",
          "UInt16": "Integer", "UInt8": "Integer", "Boolean": "Boolean", "String": "String",
          "Enumeration": "Enumeration"}
_STATUS = {0: "fmi3OK", 1: "fmi3Warning", 2: "fmi3Discard", 3: "fmi3Error", 4: "fmi3Fatal"}


class Element:
    """One scalar of an FMI 3.0 variable, as the master sees it.

    Attributes
    ----------
    name : str
        ``q[2]`` for the second element of the array ``q``, else the variable's name.
    valueReference : int
        Position in the instance's element table (not an FMI value reference).
    type : str
        The FMI 2.0 type group (``Real``, ``Integer``, ``Boolean``, ``String``), or
        the FMI 3.0 type when it has none.
    variable : fmpy ModelVariable
        The FMI 3.0 variable; ``offset`` is the element's position in it.
    """

    def __init__(self, index, name, variable, offset, start):
        self.valueReference, self.name, self.variable, self.offset = index, name, variable, offset
        self.type = _TYPE2.get(variable.type, variable.type)
        self.fmi3_type = variable.type
        self.causality, self.variability = variable.causality, variable.variability
        self.initial, self.description, self.unit = variable.initial, variable.description, variable.unit
        self.declaredType = getattr(variable, "declaredType", None)
        self.min, self.max = getattr(variable, "min", None), getattr(variable, "max", None)
        self.start = start

    def __repr__(self):
        return f"Element({self.name!r}, {self.type}, {self.causality})"


def _size(variable) -> int:
    n = 1
    for dim in variable.dimensions:
        size = dim.start if dim.start is not None else (dim.variable.start if dim.variable is not None else None)
        if size is None:
            raise UnsupportedFMUError(f"{variable.name}: an array whose size is a structural parameter "
                                      "without start value is not supported")
        n *= int(size)
    return n


def _starts(variable, n):
    raw = variable.start
    if raw is None:
        return [None] * n
    parts = str(raw).split() if variable.type != "String" else [raw]
    convert = {"Real": float, "Integer": lambda s: int(float(s)),
               "Boolean": lambda s: s.strip().lower() in ("true", "1")}.get(_TYPE2.get(variable.type), str)
    values = [convert(p) for p in parts]
    return (values * n)[:n] if len(values) < n else values[:n]


def _indices(shape_sizes, k):
    """1-based row-major indices of flat position ``k``."""
    out = []
    for size in reversed(shape_sizes):
        out.append(k % size + 1)
        k //= size
    return ",".join(map(str, reversed(out)))


def elements_of(md):
    """The element table of an FMI 3.0 model description: list of :class:`Element`."""
    table = []
    for v in md.modelVariables:
        if v.causality == "independent":
            continue
        if not v.dimensions:
            table.append(Element(len(table), v.name, v, 0, _starts(v, 1)[0]))
            continue
        n = _size(v)
        sizes = [int(d.start if d.start is not None else d.variable.start) for d in v.dimensions]
        for k, start in enumerate(_starts(v, n)):
            table.append(Element(len(table), f"{v.name}[{_indices(sizes, k)}]", v, k, start))
    return table


class _Access:
    """The fmi3 calls behind one batch of elements (one op of the plan)."""

    def __init__(self, inst, vrs, nvr):
        elements = [inst.elements[vrs[i]] for i in range(nvr)]
        arrays = list(dict.fromkeys(e.variable for e in elements))
        first = {}
        total = 0
        for v in arrays:
            first[v.valueReference] = total
            total += inst.sizes[v.valueReference]
        self.arrays = [v.valueReference for v in arrays]
        self.vrs = (ctypes.c_uint32 * len(arrays))(*self.arrays)
        self.nvr = len(arrays)
        self.n = total
        # element i of the batch is value positions[i] of the fmi3 call
        self.positions = [first[e.variable.valueReference] + e.offset for e in elements]
        # for sets: every value of the arrays, from the instance's shadow
        self.shadow_index = [inst.first_element[v.valueReference] + k
                             for v in arrays for k in range(inst.sizes[v.valueReference])]
        self.element_index = [e.valueReference for e in elements]
        self.buffers = {}
        self.source = None
        # whole arrays in table order: values go straight between the fmi3 call and the caller
        first = self.element_index[0] if self.element_index else 0
        self.whole = (self.positions == list(range(total)) and self.element_index == list(range(first, first + total)))
        self.first = first


class _Face:
    """The FMI 2.0-style methods the master calls on ``inst.slave``."""

    def __init__(self, inst, slave):
        self._inst, self._slave = inst, slave
        self.component = slave.component
        self.dll = slave.dll
        self._start, self._stop = 0.0, None

    def _check(self, name, status):
        if status > 1:
            raise FMICallException(function=name, status=status)
        return status

    def setupExperiment(self, tolerance=None, startTime=0.0, stopTime=None):
        self._start, self._stop = float(startTime), stopTime
        return 0

    def enterInitializationMode(self):
        self._slave.enterInitializationMode(startTime=self._start, stopTime=self._stop)

    def exitInitializationMode(self):
        self._slave.exitInitializationMode()

    def terminate(self):
        return self._slave.terminate()

    def reset(self):
        self._slave.reset()

    def _set(self, kind, vrs, values):
        vrs = list(vrs)
        array = (ctypes.c_uint32 * len(vrs))(*vrs)
        self._inst.setter(kind)(self.component, array, len(vrs), list(values))

    def setReal(self, vrs, values):
        self._set("Real", vrs, values)

    def setInteger(self, vrs, values):
        self._set("Integer", vrs, values)

    def setBoolean(self, vrs, values):
        self._set("Boolean", vrs, values)

    def setString(self, vrs, values):
        inst = self._inst
        for vr, value in zip(vrs, values):
            e = inst.elements[vr]
            inst.shadow[vr] = str(value)
            self._slave.setString([e.variable.valueReference], [str(value)])

    def _get(self, kind, vrs):
        vrs = list(vrs)
        array = (ctypes.c_uint32 * len(vrs))(*vrs)
        out = []
        self._inst.getter(kind)(self.component, array, len(vrs), out)
        return out

    def getReal(self, vrs):
        return self._get("Real", vrs)

    def getInteger(self, vrs):
        return self._get("Integer", vrs)

    def getBoolean(self, vrs):
        return self._get("Boolean", vrs)


_C_TYPES = {"Real": ctypes.c_double, "Integer": ctypes.c_int32, "Boolean": ctypes.c_bool}
_VOID = ctypes.c_void_p
# Prototypes of the per-step calls with untyped pointers: ctypes then checks
# nothing per call (fmpy's typed prototypes convert every pointer argument).
_ACCESS_PROTO = ctypes.CFUNCTYPE(ctypes.c_int, _VOID, _VOID, ctypes.c_size_t, _VOID, ctypes.c_size_t)


def _raw(function, proto):
    """``function`` of a loaded library called through ``proto``."""
    return proto(ctypes.cast(function, _VOID).value)


_FMI3_GET = {"Real": "fmi3GetFloat64", "Integer": "fmi3GetInt32", "Boolean": "fmi3GetBoolean"}
_FMI3_SET = {"Real": "fmi3SetFloat64", "Integer": "fmi3SetInt32", "Boolean": "fmi3SetBoolean"}


class _Instance3(_Common):
    """An FMI 3.0 Co-Simulation FMU instance; same attributes and methods as ``_Instance``.

    ``state`` follows the same life cycle (``"loaded"`` -> ``"instantiated"``
    -> ``"initializing"`` -> ``"initialized"``, ``"error"``/``"fatal"``,
    ``"freed"``).
    """

    fmi_version = 3

    def __init__(self, name: str, path, callbacks=None, validate: bool = True, logging_on: bool = True):
        self._open(name, path, logging_on)
        try:
            self.md = read_model_description(self.unzip_dir, validate=validate)
            if not str(self.md.fmiVersion).startswith("3.") or self.md.coSimulation is None:
                raise UnsupportedFMUError(f"instance '{name}': {self.path.name} is not an FMI 3.0 "
                                          "Co-Simulation FMU")
            self.model_identifier = self.md.coSimulation.modelIdentifier
            self.elements = elements_of(self.md)
            self.sizes, self.first_element = {}, {}
            for e in self.elements:
                vr = e.variable.valueReference
                self.sizes[vr] = self.sizes.get(vr, 0) + 1
                self.first_element.setdefault(vr, e.valueReference)
            self.variables = {e.name: e for e in self.elements}
            self.inputs = [e.name for e in self.elements if e.causality == "input"]
            self.outputs = [e.name for e in self.elements if e.causality == "output"]
            self.order = {e.name: e.valueReference for e in self.elements}
            self.dependencies = self._read_dependencies()
            self.load()
        except BaseException:
            self.remove_files()
            raise

    def _names_of(self, variable):
        first = self.first_element[variable.valueReference]
        return [e.name for e in self.elements[first:first + self.sizes[variable.valueReference]]]

    def _read_dependencies(self):
        all_inputs = frozenset(self.inputs)
        deps = {name: all_inputs for name in self.outputs}
        self.undeclared = set(self.outputs)
        for unknown in self.md.outputs:
            if unknown.dependencies is None:
                continue
            inputs = frozenset(n for v in unknown.dependencies if v.causality == "input"
                               for n in self._names_of(v))
            for name in self._names_of(unknown.variable):
                deps[name] = inputs
                self.undeclared.discard(name)
        return deps

    # ------------------------------------------------------------ library
    def _log(self, env, status, category, message):
        text = message.decode("utf-8", "replace") if message else ""
        self.messages.append((status, text))
        level = logging.WARNING if status >= 1 else logging.DEBUG
        logger.log(level, "[%s] %s: %s", self.name, _STATUS.get(status, status), text)

    def load(self) -> None:
        """Load the shared library (an ``FMU3Slave``) and instantiate."""
        from fmpy.fmi3 import FMU3Slave

        slave = FMU3Slave(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                          modelIdentifier=self.model_identifier, instanceName=self.name)
        slave.instantiate(loggingOn=self.logging_on, logMessage=self._log)
        self._fmu3 = slave
        self.slave = _Face(self, slave)
        self.shadow = [e.start for e in self.elements]
        #: arrays set by direct calls (:meth:`call`) since the last reset: the shadow may not know their values
        self._unshadowed = set()
        self._step_out = [ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool(), ctypes.c_double()]
        self.state = "instantiated"

    def _access(self, vrs, nvr):
        access = _Access(self, vrs, nvr)
        access.source, access.nvr_elements = vrs, nvr
        return access

    def getter(self, kind):
        """An fmi2Get<kind>-like callable ``(component, vrs, nvr, out)`` over elements.

        ``out`` is a ctypes pointer or array (filled in place) or a list (extended).
        Each callable serves one batch (one op of the plan): its translation is
        made at the first call and kept.
        """
        func = _raw(getattr(self._fmu3.dll, _FMI3_GET[kind]), _ACCESS_PROTO)
        ctype = _C_TYPES[kind]
        direct = kind != "Boolean"  # fmi3Boolean is a byte, the master's Booleans are ints
        cache = [None]

        def get(component, vrs, nvr, out):
            access = cache[0]
            if access is None or access.source is not vrs or access.nvr_elements != nvr:
                access = cache[0] = self._access(vrs, nvr)
            if direct and access.whole and not isinstance(out, list):
                return func(component, access.vrs, access.nvr, out, access.n)
            values = access.buffers.get(kind)
            if values is None:
                values = access.buffers[kind] = (ctype * access.n)()
            status = func(component, access.vrs, access.nvr, values, access.n)
            if isinstance(out, list):
                out.extend(values[p] for p in access.positions)
                if status > 1:
                    raise FMICallException(function=_FMI3_GET[kind], status=status)
                return status
            for i, p in enumerate(access.positions):
                out[i] = values[p]
            return status
        return get

    def setter(self, kind):
        """An fmi2Set<kind>-like callable ``(component, vrs, nvr, values)`` over elements (one batch each)."""
        func = _raw(getattr(self._fmu3.dll, _FMI3_SET[kind]), _ACCESS_PROTO)
        ctype = _C_TYPES[kind]
        convert = {"Real": float, "Integer": int, "Boolean": bool}[kind]
        direct = kind != "Boolean"
        cache = [None]

        def set_(component, vrs, nvr, values):
            access = cache[0]
            if access is None or access.source is not vrs or access.nvr_elements != nvr:
                access = cache[0] = self._access(vrs, nvr)
            shadow = self.shadow
            if direct and access.whole and not isinstance(values, list):
                a = access.first
                shadow[a:a + access.n] = values[:access.n]
                return func(component, access.vrs, access.nvr, values, access.n)
            if self._unshadowed and not self._unshadowed.isdisjoint(access.arrays):
                self._refresh_shadow(kind, access.arrays)
            for i, e in enumerate(access.element_index):
                shadow[e] = convert(values[i])
            buffer = (ctype * access.n)(*(shadow[j] for j in access.shadow_index))
            status = func(component, access.vrs, access.nvr, buffer, access.n)
            if isinstance(values, list) and status > 1:
                raise FMICallException(function=_FMI3_SET[kind], status=status)
            return status
        return set_

    def _refresh_shadow(self, kind, arrays):
        """Read back the arrays a direct set changed, so that a set of some of their elements keeps the others."""
        stale = [vr for vr in arrays if vr in self._unshadowed]
        if self.state not in ("initializing", "initialized"):
            return  # fmi3Get is not allowed here; no direct set can have happened since the reset either
        n = sum(self.sizes[vr] for vr in stale)
        values = (_C_TYPES[kind] * n)()
        vrs = (ctypes.c_uint32 * len(stale))(*stale)
        func = _raw(getattr(self._fmu3.dll, _FMI3_GET[kind]), _ACCESS_PROTO)
        if func(self.slave.component, vrs, len(stale), values, n) > 1:
            return
        k = 0
        for vr in stale:
            first = self.first_element[vr]
            for j in range(self.sizes[vr]):
                self.shadow[first + j] = values[k]
                k += 1
            self._unshadowed.discard(vr)

    def call(self, name: str, vrs, nvr: int, pointer):
        """The plan's call of the FMI 2.0 function ``name`` on a batch: ``(function, a, b, c, d)``.

        The plan calls ``function(a, b, c, d)``. A batch of whole arrays in
        table order (as the plan's exchanges of our FMUs are) is the fmi3
        function itself, bound to the instance, with the batch's FMI 3.0 value
        references and number of values, so that no Python runs between the
        master and the FMU; any other batch goes through :meth:`function`.
        """
        kind = name[len("fmi2Get"):]
        if name[:7] in ("fmi2Get", "fmi2Set") and kind in ("Real", "Integer") and nvr > 0:
            access = _Access(self, vrs, nvr)
            if access.whole:
                table = _FMI3_GET if name.startswith("fmi2Get") else _FMI3_SET
                # every argument a C value made once: no conversion per call
                raw = unconverted(getattr(self._fmu3.dll, table[kind]))
                if name.startswith("fmi2Set"):
                    self._unshadowed.update(access.arrays)
                component = ctypes.c_void_p(self.slave.component)
                return (functools.partial(raw, component), access.vrs, ctypes.c_size_t(access.nvr), pointer,
                        ctypes.c_size_t(access.n))
        return (self.function(name), self.slave.component, vrs, nvr, pointer)

    def function(self, name: str):
        """A callable with the C signature of the FMI 2.0 function ``name``, over elements."""
        if name == "fmi2DoStep":
            # without argument types, every argument but t and h a C value made once
            do_step = unconverted(self._fmu3.dll.fmi3DoStep)
            event, terminate, early, last = (ctypes.byref(x) for x in self._step_out)
            asked = self._step_out[1]
            c_double, c_bool = ctypes.c_double, ctypes.c_bool
            flags = {True: c_bool(True), False: c_bool(False)}
            instance = ctypes.c_void_p(self.slave.component)

            def step(component, t, h, no_set_prior):
                # `component` is this instance's, bound above as a C value
                status = do_step(instance, c_double(t), c_double(h), flags[bool(no_set_prior)],
                                 event, terminate, early, last)
                if asked.value and status <= 1:  # terminateSimulation
                    return 3
                return status
            return step
        for prefix, make in (("fmi2Get", self.getter), ("fmi2Set", self.setter)):
            if name.startswith(prefix) and name[len(prefix):] in _C_TYPES:
                return make(name[len(prefix):])
        raise UnsupportedFMUError(f"instance '{self.name}': {name} has no FMI 3.0 counterpart here")

    def _reset_library(self) -> None:
        self._fmu3.reset()
        self.shadow = [e.start for e in self.elements]
        self._unshadowed = set()

    def free(self, terminate: bool = False) -> None:
        """Terminate (if asked and legal) and free the instance; never raises."""
        slave = getattr(self, "_fmu3", None)
        self.slave = self._fmu3 = None
        self._release(slave, "fmi3FreeInstance", terminate)


class _ElementView:
    """An FMI 3.0 model description whose ``modelVariables`` are its elements."""

    def __init__(self, md):
        self._md = md
        self.modelVariables = elements_of(md)

    def __getattr__(self, name):
        return getattr(self._md, name)


def element_view(md):
    """``md`` itself for FMI 2.0; for FMI 3.0 a view whose ``modelVariables`` are :class:`Element`.

    Lets code written for scalar variables (the SSP writer) name an FMI 3.0
    FMU's ports as the master does (``q[1]``).
    """
    if str(getattr(md, "fmiVersion", "")).startswith("3."):
        return _ElementView(md)
    return md


def fmi_version(path) -> str:
    """The ``fmiVersion`` of an FMU file or extracted folder ('' if unreadable)."""
    import zipfile
    from xml.etree import ElementTree as ET

    path = Path(path)
    try:
        if path.is_dir():
            data = (path / "modelDescription.xml").read_bytes()
        else:
            with zipfile.ZipFile(path) as z:
                data = z.read("modelDescription.xml")
        return ET.fromstring(data).get("fmiVersion", "")
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError):
        return ""


__all__ = ["_Instance3", "Element", "elements_of", "element_view", "fmi_version"]
