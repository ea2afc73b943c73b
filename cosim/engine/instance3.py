"""An FMI 3.0 Co-Simulation FMU instance: fmpy's ``FMU3Slave`` behind :class:`~cosim.engine.instance.Instance`.

The master, its plan and the SSP reader speak in scalar variables of type
groups (``Real``, ``Integer``, ``Boolean``). :class:`Instance3` presents an
FMI 3.0 FMU that way, so FMI 2.0 and FMI 3.0 FMUs connect in one system:

* an array variable ``q`` of dimension n is seen as its elements ``q[1]``,
  ..., ``q[n]`` (:mod:`cosim.fmi.naming`), which are exactly the names of
  the FMI 2.0 FMUs of the project; a scalar keeps its name. Each element gets
  a value reference of its own (its position in the element table), which
  only this module interprets;
* each FMI 3.0 type is exchanged as the group :data:`cosim.fmi.naming.TYPE_GROUP`
  gives it (Float64 and Float32 as ``Real``, the integer types and
  enumerations as ``Integer``); Binary and Clock variables are listed but
  not connectable;
* ``call("get", "Real", ...)`` prepares a batch of the plan: a batch of
  whole Float64 (or Int32) arrays in table order (every exchange of the
  project's FMUs) is fmi3GetFloat64/fmi3SetFloat64 itself, bound to the
  instance, so no Python runs between the master and the FMU; any other
  batch is a callable with the same signature that calls fmi3Get<Type> per
  FMI 3.0 type of the batch and scatters the arrays into the element
  buffer, or completes the elements set with the others' last values (kept
  in a shadow, read back from the FMU for arrays a direct call set) before
  fmi3Set<Type>;
* ``do_step`` is fmi3DoStep; an FMU that asks to terminate the simulation
  makes the step fail with fmi3Error's status;
* :meth:`Instance3.setup_experiment` only keeps the start and stop time, which
  :meth:`Instance3.enter_initialization_mode` passes to fmi3EnterInitializationMode.
"""
from __future__ import annotations

import ctypes
import functools
import os

from fmpy.fmi1 import FMICallException

from ..fmi.naming import FMI3_TYPE, TYPE_GROUP, element_index
from .errors import UnsupportedFMUError
from .instance import Instance, life_cycle_names, operation, unconverted

#: FMI 3.0 type -> the C type of its values.
_C_TYPE3 = {"Float64": ctypes.c_double, "Float32": ctypes.c_float, "Int8": ctypes.c_int8,
            "UInt8": ctypes.c_uint8, "Int16": ctypes.c_int16, "UInt16": ctypes.c_uint16,
            "Int32": ctypes.c_int32, "UInt32": ctypes.c_uint32, "Int64": ctypes.c_int64,
            "UInt64": ctypes.c_uint64, "Enumeration": ctypes.c_int64, "Boolean": ctypes.c_bool}
#: the FMI 3.0 type whose values have the C type of the master's bus for a group: passed without a copy
_DIRECT = {"Real": FMI3_TYPE["Real"], "Integer": FMI3_TYPE["Integer"]}
_CONVERT = {"Real": float, "Integer": int, "Boolean": bool}
_VOID = ctypes.c_void_p
# Prototype of the gathering calls with untyped pointers: ctypes then checks
# nothing per call (fmpy's typed prototypes convert every pointer argument).
_ACCESS_PROTO = ctypes.CFUNCTYPE(ctypes.c_int, _VOID, _VOID, ctypes.c_size_t, _VOID, ctypes.c_size_t)


def _c_function(action: str, fmi3_type: str) -> str:
    """``fmi3GetFloat64`` and so on; enumerations are exchanged as Int64."""
    return f"fmi3{action.capitalize()}{'Int64' if fmi3_type == 'Enumeration' else fmi3_type}"


def _c_names() -> dict:
    names = {operation(a, g): _c_function(a, FMI3_TYPE[g]) for a in ("get", "set") for g in FMI3_TYPE}
    # FMI 3.0 has no fmi3SetupExperiment: the start time goes to fmi3EnterInitializationMode
    names.update(life_cycle_names("fmi3", "fmi3EnterInitializationMode", "FMUState", "Deserialize"))
    return names


class Element:
    """One scalar of an FMI 3.0 variable, as the master sees it.

    Attributes
    ----------
    name : str
        ``q[2]`` for the second element of the array ``q``, else the variable's name.
    valueReference : int
        Position in the instance's element table (not an FMI value reference).
    type : str
        The type group (``Real``, ``Integer``, ``Boolean``, ``String``), or
        the FMI 3.0 type when it has none (Binary, Clock).
    fmi3_type : str
        The variable's FMI 3.0 type.
    variable : fmpy ModelVariable
        The FMI 3.0 variable; ``offset`` is the element's position in it.
    """

    def __init__(self, index, name, variable, offset, start):
        self.valueReference, self.name, self.variable, self.offset = index, name, variable, offset
        self.type = TYPE_GROUP.get(variable.type) or variable.type
        self.fmi3_type = variable.type
        self.causality, self.variability = variable.causality, variable.variability
        self.initial, self.description, self.unit = variable.initial, variable.description, variable.unit
        self.declaredType = getattr(variable, "declaredType", None)
        self.min, self.max = getattr(variable, "min", None), getattr(variable, "max", None)
        self.start = start

    def __repr__(self):
        return f"Element({self.name!r}, {self.type}, {self.causality})"


def shape(variable) -> list[int]:
    """The dimensions of an FMI 3.0 variable (``[]`` for a scalar), fixed or given by a structural parameter."""
    sizes = []
    for dim in variable.dimensions:
        size = dim.start if dim.start is not None else (dim.variable.start if dim.variable is not None else None)
        if size is None:
            raise UnsupportedFMUError(f"{variable.name}: an array whose size is a structural parameter "
                                      "without start value is not supported")
        sizes.append(int(size))
    return sizes


def _starts(variable, n):
    raw = variable.start
    if raw is None:
        return [None] * n
    parts = str(raw).split() if variable.type != "String" else [raw]
    convert = {"Real": float, "Integer": lambda s: int(float(s)),
               "Boolean": lambda s: s.strip().lower() in ("true", "1")}.get(TYPE_GROUP.get(variable.type), str)
    values = [convert(p) for p in parts]
    return (values * n)[:n] if len(values) < n else values[:n]


def elements_of(md):
    """The element table of an FMI 3.0 model description: list of :class:`Element`."""
    table = []
    for v in md.modelVariables:
        if v.causality == "independent":
            continue
        sizes = shape(v)
        n = 1
        for size in sizes:
            n *= size
        for k, start in enumerate(_starts(v, n)):
            name = f"{v.name}[{','.join(map(str, element_index(sizes, k)))}]" if sizes else v.name
            table.append(Element(len(table), name, v, k, start))
    return table


class _Part:
    """The elements of a batch of one FMI 3.0 type: one fmi3Get/fmi3Set call over their whole arrays."""

    def __init__(self, inst, fmi3_type, elements, batch_index):
        self.fmi3_type = fmi3_type
        self.ctype = _C_TYPE3[fmi3_type]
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
        #: element i of the part is element batch_index[i] of the batch and value positions[i] of the call
        self.batch_index = batch_index
        self.positions = [first[e.variable.valueReference] + e.offset for e in elements]
        # for sets: every value of the arrays, from the instance's shadow
        self.shadow_index = [inst.first_element[v.valueReference] + k
                             for v in arrays for k in range(inst.sizes[v.valueReference])]
        self.element_index = [e.valueReference for e in elements]
        self.buffer = (self.ctype * max(1, total))()
        first_element = self.element_index[0] if self.element_index else 0
        # whole arrays in table order: values go straight between the fmi3 call and the caller
        self.whole = (self.positions == list(range(total)) and self.batch_index == list(range(total))
                      and self.element_index == list(range(first_element, first_element + total)))
        self.first = first_element


class _Access:
    """The fmi3 calls behind one batch of elements (one op of the plan): a :class:`_Part` per FMI 3.0 type."""

    def __init__(self, inst, group, vrs, nvr):
        elements = [inst.elements[vrs[i]] for i in range(nvr)]
        self.parts = []
        for t in dict.fromkeys(e.fmi3_type for e in elements):
            index = [i for i, e in enumerate(elements) if e.fmi3_type == t]
            self.parts.append(_Part(inst, t, [elements[i] for i in index], index))
        self.source, self.nvr_elements = vrs, nvr
        self.whole = (len(self.parts) == 1 and self.parts[0].whole
                      and self.parts[0].fmi3_type == _DIRECT.get(group))
        self.arrays = [vr for part in self.parts for vr in part.arrays]


class Instance3(Instance):
    """An FMI 3.0 Co-Simulation FMU instance (see :class:`~cosim.engine.instance.Instance`).

    ``variables`` are the :class:`Element` of :attr:`elements`, the element table.
    """

    fmi_version = 3
    STATUS = {0: "fmi3OK", 1: "fmi3Warning", 2: "fmi3Discard", 3: "fmi3Error", 4: "fmi3Fatal"}
    C_NAMES = _c_names()
    SLAVE_METHODS = {"get_state": "getFMUState", "set_state": "setFMUState", "free_state": "freeFMUState",
                     "serialize_state": "serializeFMUState", "deserialize_state": "deserializeFMUState"}

    def __init__(self, name: str, path: str | os.PathLike, validate: bool = True, logging_on: bool = True):
        self._start, self._stop = 0.0, None
        super().__init__(name, path, validate, logging_on)

    def _read(self, validate: bool) -> None:
        self._read_description(validate)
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
        self.dependencies = self._dependencies(self.names_of)

    def names_of(self, variable) -> list[str]:
        """The element names of the FMI 3.0 variable ``variable`` (its own name for a scalar)."""
        first = self.first_element[variable.valueReference]
        return [e.name for e in self.elements[first:first + self.sizes[variable.valueReference]]]

    # ------------------------------------------------------------ library
    def _on_message(self, env, status, category, message):
        self.log(status, message.decode("utf-8", "replace") if message else "")

    def load(self) -> None:
        """Load the shared library (an ``FMU3Slave``) and instantiate."""
        from fmpy.fmi3 import FMU3Slave

        slave = FMU3Slave(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                          modelIdentifier=self.model_identifier, instanceName=self.name)
        slave.instantiate(loggingOn=self.logging_on, logMessage=self._on_message)
        self.slave = slave
        self.shadow = [e.start for e in self.elements]
        #: arrays set by direct calls (:meth:`call`) since the last reset: the shadow may not know their values
        self._unshadowed = set()
        self._step_out = [ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool(), ctypes.c_double()]
        self.state = "instantiated"

    def _function(self, action: str, fmi3_type: str):
        return _ACCESS_PROTO(ctypes.cast(getattr(self.slave.dll, _c_function(action, fmi3_type)), _VOID).value)

    def _batch(self, group: str, gather):
        """A callable ``(component, vrs, nvr, values)`` over elements of ``group`` (one batch each).

        Its translation is made at the first call and kept; ``gather(access,
        component, values)`` does the work of a batch that is not one whole
        direct array.
        """
        cache = [None]

        def batch(component, vrs, nvr, values):
            access = cache[0]
            if access is None or access.source is not vrs or access.nvr_elements != nvr:
                access = cache[0] = _Access(self, group, vrs, nvr)
                for part in access.parts:
                    part.get = self._function("get", part.fmi3_type)
                    part.set = self._function("set", part.fmi3_type)
            return gather(access, component, values)
        return batch

    def getter(self, group: str):
        """An fmi3Get-gathering callable ``(component, vrs, nvr, out)`` over elements of ``group``.

        ``out`` is a ctypes pointer or array (filled in place) or a list (extended).
        """
        def gather(access, component, out):
            if access.whole and not isinstance(out, list):
                part = access.parts[0]
                return part.get(component, part.vrs, part.nvr, out, part.n)
            values = [None] * access.nvr_elements
            status = 0
            for part in access.parts:
                status = max(status, part.get(component, part.vrs, part.nvr, part.buffer, part.n))
                buffer = part.buffer
                for i, p in zip(part.batch_index, part.positions):
                    values[i] = buffer[p]
            if isinstance(out, list):
                if status > 1:
                    raise FMICallException(function=_c_function("get", access.parts[0].fmi3_type), status=status)
                out.extend(values)
                return status
            for i, value in enumerate(values):
                out[i] = value
            return status
        return self._batch(group, gather)

    def setter(self, group: str):
        """An fmi3Set-completing callable ``(component, vrs, nvr, values)`` over elements of ``group``."""
        convert = _CONVERT[group]

        def scatter(access, component, values):
            shadow = self.shadow
            if access.whole and not isinstance(values, list):
                part = access.parts[0]
                a = part.first
                shadow[a:a + part.n] = values[:part.n]
                return part.set(component, part.vrs, part.nvr, values, part.n)
            if self._unshadowed and not self._unshadowed.isdisjoint(access.arrays):
                self._refresh_shadow(access)
            status = 0
            for part in access.parts:
                for i, e in zip(part.batch_index, part.element_index):
                    shadow[e] = convert(values[i])
                buffer = (part.ctype * max(1, part.n))(*(shadow[j] for j in part.shadow_index))
                status = max(status, part.set(component, part.vrs, part.nvr, buffer, part.n))
                if status > 1:
                    break
            if isinstance(values, list) and status > 1:
                raise FMICallException(function=_c_function("set", access.parts[0].fmi3_type), status=status)
            return status
        return self._batch(group, scatter)

    def _refresh_shadow(self, access):
        """Read back the arrays a direct set changed, so that a set of some of their elements keeps the others."""
        if self.state not in ("initializing", "initialized"):
            return  # fmi3Get is not allowed here; no direct set can have happened since the reset either
        for part in access.parts:
            stale = [vr for vr in part.arrays if vr in self._unshadowed]
            if not stale:
                continue
            n = sum(self.sizes[vr] for vr in stale)
            values = (part.ctype * n)()
            vrs = (ctypes.c_uint32 * len(stale))(*stale)
            if part.get(self.slave.component, vrs, len(stale), values, n) > 1:
                continue
            k = 0
            for vr in stale:
                first = self.first_element[vr]
                for j in range(self.sizes[vr]):
                    self.shadow[first + j] = values[k]
                    k += 1
                self._unshadowed.discard(vr)

    # -- the plan's calls ---------------------------------------------------
    def call(self, action: str, group: str, vrs, nvr: int, pointer):
        """The plan's call of a batch: ``(function, a, b, c, d)``, called ``function(a, b, c, d)``.

        A batch of whole Float64 or Int32 arrays in table order (as the plan's
        exchanges of our FMUs are) is the fmi3 function itself, bound to the
        instance, with the batch's FMI 3.0 value references and number of
        values, so that no Python runs between the master and the FMU; any
        other batch goes through :meth:`getter` / :meth:`setter`.
        """
        if nvr > 0 and group in _DIRECT:
            access = _Access(self, group, vrs, nvr)
            if access.whole:
                part = access.parts[0]
                # every argument a C value made once: no conversion per call
                raw = unconverted(getattr(self.slave.dll, _c_function(action, part.fmi3_type)))
                if action == "set":
                    self._unshadowed.update(access.arrays)
                component = ctypes.c_void_p(self.slave.component)
                return (functools.partial(raw, component), part.vrs, ctypes.c_size_t(part.nvr), pointer,
                        ctypes.c_size_t(part.n))
        make = self.getter if action == "get" else self.setter
        return (make(group), self.slave.component, vrs, nvr, pointer)

    def step_call(self):
        """``(function, component)`` of the step: ``function(component, t, h, no_set_prior_state)``."""
        # without argument types, every argument but t and h a C value made once
        do_step = unconverted(self.slave.dll.fmi3DoStep)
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
        return (step, self.slave.component)

    # -- life cycle ---------------------------------------------------------
    def setup_experiment(self, start: float, stop: float | None) -> None:
        self._start, self._stop = float(start), stop

    def enter_initialization_mode(self) -> None:
        self.slave.enterInitializationMode(startTime=self._start, stopTime=self._stop)

    def set_values(self, group: str, vrs, values) -> None:
        """Set elements of one type group (``Real``, ``Integer``, ``Boolean``, ``String``) by element reference."""
        vrs = list(vrs)
        if group == "String":
            for vr, value in zip(vrs, values):
                self.shadow[vr] = str(value)
                self.slave.setString([self.elements[vr].variable.valueReference], [str(value)])
            return
        array = (ctypes.c_uint32 * len(vrs))(*vrs)
        self.setter(group)(self.slave.component, array, len(vrs), list(values))

    def get_values(self, group: str, vrs) -> list:
        """Values of elements of one type group, by element reference."""
        vrs = list(vrs)
        if group == "String":
            return [self.slave.getString([self.elements[vr].variable.valueReference])[0] for vr in vrs]
        array = (ctypes.c_uint32 * len(vrs))(*vrs)
        out: list = []
        self.getter(group)(self.slave.component, array, len(vrs), out)
        return out

    def reset_library(self) -> None:
        """fmi3Reset; raises ``FMICallException`` if it fails (:meth:`reset` recovers instead)."""
        self.slave.reset()
        self.shadow = [e.start for e in self.elements]
        self._unshadowed = set()

    def free(self, terminate: bool = False) -> None:
        """Terminate (if asked and legal) and free the instance; never raises."""
        slave, self.slave = self.slave, None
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


__all__ = ["Instance3", "Element", "elements_of", "element_view", "shape"]
