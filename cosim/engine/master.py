"""Fixed-step co-simulation master for FMI 2.0 Co-Simulation FMUs.

The master is built on fmpy (``read_model_description``, ``extract``,
``FMU2Slave``) and co-simulates any FMI 2.0 Co-Simulation FMU, not only the
project's own.

Sequence of a run
-----------------
1. ``fmi2SetupExperiment`` on every instance, then parameters and start
   values (``{"instance.variable": value}``, typed from the model
   description).
2. ``fmi2EnterInitializationMode``; initial values are exchanged in
   dependency order (see below); ``fmi2ExitInitializationMode``.
3. For ``n = 0 .. N`` with ``t_n = t0 + n h``: exchange values at ``t_n``,
   record the row for ``t_n`` (every ``record_every``-th point and always the
   last), then ``fmi2DoStep(t_n, h)`` on every instance (not after the last
   point ``t_N = stop_time``).

Dependencies
------------
An output depends on the inputs listed in its ``<Unknown dependencies=...>``
in the ModelStructure. Per FMI 2.0 a missing ``dependencies`` attribute means
"depends on every input" (plain pythonfmu FMUs are like that) and
``dependencies=""`` means "depends on no input". A cycle
``output -> input -> (feedthrough) -> output -> ...`` through connections is an
algebraic loop; it is reported by name (:class:`AlgebraicLoopError`), never
broken silently.

What a row means
----------------
Gauss-Seidel (default)
    Outputs are read in topological order and each connected input is set as
    soon as its source has been read, so an output that depends directly on an
    input is read after that input has received its value at ``t_n`` (plant
    outputs -> controller inputs -> controller outputs -> plant inputs). The
    row for ``t_n`` holds every recorded variable after all inputs have been
    set at ``t_n``: the consistent solution at ``t_n``. A loop of a plant
    without direct feedthrough and a sampled-data controller is therefore
    reproduced exactly, with no extra delay.
Jacobi
    At ``t_n`` every output is read once, all connected inputs are then set
    from those values, then every instance steps. The row for ``t_n`` holds
    the values read before this exchange: outputs without direct feedthrough
    are their values at ``t_n``; outputs with direct feedthrough reflect the
    inputs set at ``t_{n-1}``. Because initialization exchanges in dependency
    order, the row at ``t0`` equals the Gauss-Seidel row at ``t0``.

Speed
-----
Value-reference arrays, value buffers and call lists are built once per run.
Outputs are read straight into one buffer per type (the "bus"); an input batch
whose sources are a contiguous slice of the bus is passed a pointer into it,
so most exchanges copy nothing. The stepping loop calls the FMI functions of
each FMU's shared library with these prepared arguments and checks the status
codes itself.
"""

from __future__ import annotations

import collections
import ctypes
import difflib
import gc
import logging
import math
import os
import shutil
import sys
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, NamedTuple, Sequence

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

__all__ = [
    "AlgebraicLoopError",
    "Connection",
    "ConnectionSpecError",
    "CosimulationError",
    "CosimulationInterrupted",
    "DivergenceError",
    "Master",
    "System",
    "UnknownVariableError",
    "UnsupportedFMUError",
    "simulate",
    "write_csv",
]

logger = logging.getLogger(__name__)

GAUSS_SEIDEL = "gauss-seidel"
JACOBI = "jacobi"
_ALGORITHMS = (GAUSS_SEIDEL, JACOBI)

_OK, _WARNING, _DISCARD, _ERROR, _FATAL = 0, 1, 2, 3, 4
_STATUS_NAMES = {0: "fmi2OK", 1: "fmi2Warning", 2: "fmi2Discard",
                 3: "fmi2Error", 4: "fmi2Fatal", 5: "fmi2Pending"}

# Enumerations travel through fmi2Get/SetInteger, so they share the group.
_GROUP_OF_TYPE = {"Real": "Real", "Integer": "Integer",
                  "Enumeration": "Integer", "Boolean": "Boolean"}
_GROUPS = ("Real", "Integer", "Boolean")
_CTYPE = {"Real": ctypes.c_double, "Integer": ctypes.c_int, "Boolean": ctypes.c_int}
_MV_FORMAT = {"Real": "d", "Integer": "i", "Boolean": "i"}
_RESULT_DTYPE = {"Real": np.float64, "Integer": np.int32, "Boolean": np.bool_}

# Progress bars are only worth it for runs longer than this (seconds).
_PROGRESS_THRESHOLD = 3.0
# Steps between progress checks: a power of two keeps the test cheap.
_TICK = 1024
# Steps timed before deciding whether a run is long.
_PROBE_STEPS = 256


# --------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------

class CosimulationError(RuntimeError):
    """An FMU failed (fmi2Error/fmi2Fatal/exception) during a run.

    Attributes
    ----------
    result : numpy.ndarray or None
        Structured array with the rows recorded up to the last completed
        communication point (same columns as a full result).
    time : float or None
        Communication point at which the failure happened: the start of the
        failed step, or the exchange time if a get/set failed.
    instance : str or None
        Name of the failing instance, when known.
    """

    def __init__(self, message: str, result: np.ndarray | None = None,
                 time: float | None = None, instance: str | None = None):
        super().__init__(message)
        self.result = result
        self.time = time
        self.instance = instance


class DivergenceError(CosimulationError):
    """A recorded variable left its bound (or became NaN): the run was stopped early.

    Attributes are those of :class:`CosimulationError`; ``result`` includes
    the row that crossed the bound, ``variable`` and ``value`` name it.
    """

    def __init__(self, message: str, result: np.ndarray | None = None,
                 time: float | None = None, variable: str | None = None,
                 value: float | None = None):
        super().__init__(message, result, time)
        self.variable = variable
        self.value = value


class _Diverged(Exception):
    """Internal: raised by the stepping loop when a bound check fails."""

    def __init__(self, column: int, value: float, time: float):
        super().__init__(column, value, time)
        self.column, self.value, self.time = column, value, time


class CosimulationInterrupted(KeyboardInterrupt):
    """The run was interrupted (Ctrl-C); partial results are attached.

    Subclasses ``KeyboardInterrupt`` so that an interrupt still stops the
    caller. Attributes are those of :class:`CosimulationError`.
    """

    def __init__(self, message: str, result: np.ndarray | None = None,
                 time: float | None = None):
        super().__init__(message)
        self.result = result
        self.time = time


class AlgebraicLoopError(ValueError):
    """Connections close a loop through direct-feedthrough outputs.

    Attributes
    ----------
    loop : list of str
        Port names along the loop, e.g. ``["a.y", "b.u", "b.y", "a.u"]``.
    """

    def __init__(self, loop: Sequence[str]):
        self.loop = list(loop)
        super().__init__("algebraic loop: " + " -> ".join(self.loop))


class UnknownVariableError(KeyError):
    """A name ``instance.variable`` does not exist in the system."""

    def __str__(self) -> str:
        # KeyError would print the repr of the message, quotes and all
        return str(self.args[0]) if self.args else ""


class ConnectionSpecError(ValueError):
    """A connection is malformed (wrong causality, type or a doubly driven input)."""


class UnsupportedFMUError(ValueError):
    """The FMU is not an FMI 2.0 Co-Simulation FMU."""


class _FMIStatus(Exception):
    """Internal: an FMI call returned a status worse than fmi2Warning."""

    def __init__(self, tag: tuple[int, str], status: int):
        super().__init__(tag, status)
        self.tag = tag
        self.status = status


# --------------------------------------------------------------------------
# system description
# --------------------------------------------------------------------------

class Connection(NamedTuple):
    """A directed connection ``src_inst.src_var -> dst_inst.dst_var``.

    The value set on the input is ``factor * output + offset`` (Real only; the
    SSP ``LinearTransformation``).
    """

    src_inst: str
    src_var: str
    dst_inst: str
    dst_var: str
    factor: float = 1.0
    offset: float = 0.0


@dataclass
class System:
    """A set of FMU instances, their connections and parameter values.

    Parameters
    ----------
    components : dict of str to str or os.PathLike
        Instance name -> FMU file (``.fmu``) or an already extracted FMU
        folder (containing ``modelDescription.xml``); folders are used in
        place and never deleted.
    connections : list of tuple
        ``(src_inst, src_var, dst_inst, dst_var)`` or :class:`Connection`.
    parameters : dict of str to object
        ``{"instance.variable": value}``: parameters and start values applied
        before initialization; the Python type is converted to the FMI type
        of the variable (Real, Integer, Enumeration, Boolean, String).
    resources : object, optional
        Anything the component paths depend on (e.g. the temporary folder an
        SSP archive was unpacked into); held only to keep it alive.
    """

    components: dict[str, str | os.PathLike]
    connections: list = field(default_factory=list)
    parameters: dict[str, Any] = field(default_factory=dict)
    # keeps temporary resources (e.g. FMUs unpacked from an SSP) alive as
    # long as the system is in use
    resources: Any = field(default=None, repr=False, compare=False)

    def connection_list(self) -> list[Connection]:
        """Connections normalised to :class:`Connection` tuples.

        Returns
        -------
        list of Connection
        """
        return [c if isinstance(c, Connection) else Connection(*c)
                for c in self.connections]


def split_name(name: str, instances: Iterable[str]) -> tuple[str, str]:
    """Split ``"instance.variable"`` at the longest matching instance name.

    Instance names may contain dots (flattened SSP subsystems) and variable
    names may too (FMI structured names), so the split is not simply at the
    first dot.

    Parameters
    ----------
    name : str
        Qualified name.
    instances : iterable of str
        Known instance names.

    Returns
    -------
    (str, str)
        Instance name and variable name.

    Raises
    ------
    UnknownVariableError
        No instance name is a prefix of ``name``.
    """
    best = None
    for inst in instances:
        if name.startswith(inst + ".") and (best is None or len(inst) > len(best)):
            best = inst
    if best is None:
        raise UnknownVariableError(
            f"unknown variable '{name}': no instance of that name "
            f"(instances: {', '.join(sorted(instances))})")
    return best, name[len(best) + 1:]


# --------------------------------------------------------------------------
# one FMU instance
# --------------------------------------------------------------------------

class _Instance:
    """An FMU instance with its model description, library and state.

    ``state`` follows the FMI 2.0 life cycle as far as the master needs it:
    ``"loaded"`` -> ``"instantiated"`` -> ``"initializing"`` ->
    ``"initialized"``, plus ``"error"``/``"fatal"`` after a failed call and
    ``"freed"``.
    """

    def __init__(self, name: str, path: str | os.PathLike, callbacks,
                 validate: bool = True, logging_on: bool = True):
        self.name = name
        self.logging_on = logging_on
        self.path = Path(path)
        self.owned_dir: str | None = None
        self.slave: FMU2Slave | None = None
        self.state = "loaded"
        self.messages: collections.deque = collections.deque(maxlen=20)
        self._callbacks = callbacks
        if self.path.is_dir():
            self.unzip_dir = str(self.path)
        else:
            self.unzip_dir = extract(str(self.path))
            self.owned_dir = self.unzip_dir
        try:
            self.md = read_model_description(self.unzip_dir, validate=validate)
            if not str(self.md.fmiVersion).startswith("2.") or self.md.coSimulation is None:
                raise UnsupportedFMUError(
                    f"instance '{name}': {self.path.name} is not an FMI 2.0 "
                    "Co-Simulation FMU")
            self.model_identifier = self.md.coSimulation.modelIdentifier
            self.variables = {v.name: v for v in self.md.modelVariables}
            self.inputs = [v.name for v in self.md.modelVariables if v.causality == "input"]
            self.outputs = [v.name for v in self.md.modelVariables if v.causality == "output"]
            self.order = {v.name: i for i, v in enumerate(self.md.modelVariables)}
            self.dependencies = self._read_dependencies()
            self.load()
        except BaseException:
            self.remove_files()
            raise

    def _read_dependencies(self) -> dict[str, frozenset[str]]:
        """Output name -> names of the inputs it depends on directly."""
        all_inputs = frozenset(self.inputs)
        deps = {name: all_inputs for name in self.outputs}
        for unknown in self.md.outputs:
            if unknown.dependencies is None:
                continue  # FMI 2.0: no attribute means every input
            deps[unknown.variable.name] = frozenset(
                v.name for v in unknown.dependencies if v.causality == "input")
        return deps

    def variable(self, var: str):
        """The model variable ``var``, with a helpful error if missing."""
        try:
            return self.variables[var]
        except KeyError:
            close = difflib.get_close_matches(var, self.variables, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise UnknownVariableError(
                f"unknown variable '{self.name}.{var}': instance '{self.name}' "
                f"({self.model_identifier}) has no variable '{var}'{hint}") from None

    def load(self) -> None:
        """Load the shared library (an ``FMU2Slave``) and instantiate."""
        self.slave = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                               modelIdentifier=self.model_identifier,
                               instanceName=self.name)
        self.slave.instantiate(callbacks=self._callbacks, loggingOn=self.logging_on)
        self.state = "instantiated"

    def function(self, name: str):
        """The ctypes function ``name`` of the library (argtypes set by fmpy).

        Calling it directly skips fmpy's per-call Python wrapper; the master
        checks the returned status itself.
        """
        return getattr(self.slave.dll, name)

    def reset(self) -> None:
        """Return to the instantiated state, re-instantiating if reset fails."""
        if self.state in ("error", "fatal", "freed") or self.slave is None:
            self.free()
            self.load()
            return
        try:
            self.slave.reset()
            self.state = "instantiated"
        except FMICallException:
            self.free()
            self.load()

    def free(self, terminate: bool = False) -> None:
        """Terminate (if asked and legal) and free the instance; never raises."""
        slave, self.slave = self.slave, None
        if slave is None:
            return
        if terminate and self.state == "initialized":
            try:
                slave.terminate()
            except Exception as exc:  # the instance is freed regardless
                logger.debug("terminate of %s failed: %s", self.name, exc)
        try:
            if slave.component is not None and self.state != "loaded":
                slave.fmi2FreeInstance(slave.component)
        except Exception as exc:
            logger.debug("freeInstance of %s failed: %s", self.name, exc)
        # Python-based FMUs (pythonfmu) leave reference cycles (e.g. behind
        # an exception raised in the model) that can point into their shared
        # library; collect them while it is still mapped, or a later garbage
        # collection crashes the process.
        gc.collect()
        try:
            slave.freeLibrary()
        except Exception as exc:
            logger.debug("unloading the library of %s failed: %s", self.name, exc)
        self.state = "freed"

    def remove_files(self) -> None:
        """Delete the extraction folder if this instance created it."""
        if self.owned_dir is not None:
            shutil.rmtree(self.owned_dir, ignore_errors=True)
            self.owned_dir = None


# --------------------------------------------------------------------------
# scheduling
# --------------------------------------------------------------------------

def _port_graph(instances: Mapping[str, _Instance], connections: Sequence[Connection]):
    """Graph of connected ports.

    Nodes are ``("get", inst, output)`` and ``("set", inst, input)``; edges
    run from a source output to the connected input and from an input to
    every exchanged output of the same instance that depends on it.

    Returns
    -------
    dict
        node -> list of successor nodes (insertion ordered).
    """
    graph: dict[tuple, list] = {}
    sources_of: dict[str, set[str]] = collections.defaultdict(set)
    for c in connections:
        src, dst = ("get", c.src_inst, c.src_var), ("set", c.dst_inst, c.dst_var)
        graph.setdefault(src, []).append(dst)
        graph.setdefault(dst, [])
        sources_of[c.src_inst].add(c.src_var)
    for node in list(graph):
        kind, inst, var = node
        if kind != "set":
            continue
        deps = instances[inst].dependencies
        for out in sorted(sources_of[inst], key=instances[inst].order.get):
            if var in deps.get(out, ()):
                graph[node].append(("get", inst, out))
    return graph


def _find_loop(graph: Mapping[tuple, list]) -> list[tuple] | None:
    """A cycle of ``graph`` as a node list, or None (iterative DFS)."""
    colour: dict[tuple, int] = {}
    for root in graph:
        if colour.get(root):
            continue
        stack = [(root, iter(graph[root]))]
        path = [root]
        colour[root] = 1
        while stack:
            node, succ = stack[-1]
            nxt = next(succ, None)
            if nxt is None:
                colour[node] = 2
                stack.pop()
                path.pop()
            elif colour.get(nxt, 0) == 1:
                return path[path.index(nxt):]
            elif colour.get(nxt, 0) == 0:
                colour[nxt] = 1
                stack.append((nxt, iter(graph[nxt])))
                path.append(nxt)
    return None


def _check_loops(graph: Mapping[tuple, list]) -> None:
    """Raise :class:`AlgebraicLoopError` naming the first loop found."""
    loop = _find_loop(graph)
    if loop is None:
        return
    # start the report at an output for a readable "a.y -> b.u -> ..." form
    start = next(i for i, node in enumerate(loop) if node[0] == "get")
    loop = loop[start:] + loop[:start]
    raise AlgebraicLoopError([f"{inst}.{var}" for _, inst, var in loop])


def _batches_in_order(graph: Mapping[tuple, list], instances: Mapping[str, _Instance],
                      group_of) -> list[tuple[str, str, str, list[str]]]:
    """Topological order of ``graph`` grouped into FMI calls.

    Kahn's algorithm that emits, at each round, all ready nodes of one
    (kind, instance, type group) as a single batch. Sets are preferred over
    gets, which delays reading an instance until its inputs are set and so
    merges its outputs into fewer calls.

    Returns
    -------
    list of (kind, instance, group, [variable, ...])
    """
    rank = {name: i for i, name in enumerate(instances)}
    indegree = {node: 0 for node in graph}
    for succ in graph.values():
        for node in succ:
            indegree[node] += 1
    ready = {node for node, d in indegree.items() if d == 0}
    batches = []
    while ready:
        def priority(node):
            kind, inst, var = node
            return (kind != "set", rank[inst], _GROUPS.index(group_of(inst, var)))
        kind, inst, var = min(ready, key=priority)
        group = group_of(inst, var)
        batch = sorted((n for n in ready if n[0] == kind and n[1] == inst
                        and group_of(n[1], n[2]) == group),
                       key=lambda n: instances[inst].order[n[2]])
        for node in batch:
            ready.discard(node)
            for nxt in graph[node]:
                indegree[nxt] -= 1
                if indegree[nxt] == 0:
                    ready.add(nxt)
        batches.append((kind, inst, group, [n[2] for n in batch]))
    return batches


def _jacobi_batches(graph: Mapping[tuple, list], instances: Mapping[str, _Instance],
                    group_of) -> list[tuple[str, str, str, list[str]]]:
    """All gets (one batch per instance and type), then all sets."""
    batches = []
    for kind in ("get", "set"):
        for inst in instances:
            for group in _GROUPS:
                names = sorted((n[2] for n in graph if n[0] == kind and n[1] == inst
                                and group_of(inst, n[2]) == group),
                               key=instances[inst].order.get)
                if names:
                    batches.append((kind, inst, group, names))
    return batches


# --------------------------------------------------------------------------
# the prepared plan of one run
# --------------------------------------------------------------------------

class _Bus:
    """One contiguous ctypes buffer per type group holding exchanged values."""

    def __init__(self, sizes: Mapping[str, int]):
        self.arrays = {g: (_CTYPE[g] * max(1, sizes.get(g, 0)))() for g in _GROUPS}
        self.views = {g: memoryview(a).cast("B").cast(_MV_FORMAT[g])
                      for g, a in self.arrays.items()}
        self.numpy = {g: np.ctypeslib.as_array(a) for g, a in self.arrays.items()}

    def pointer(self, group: str, offset: int):
        """Typed pointer to element ``offset`` of the group's buffer."""
        ctype = _CTYPE[group]
        address = ctypes.addressof(self.arrays[group]) + offset * ctypes.sizeof(ctype)
        return ctypes.cast(address, ctypes.POINTER(ctype))


def _runs(indices: Sequence[int]) -> list[tuple[int, int, int, int]]:
    """Split ``dst[i] = src[indices[i]]`` into slice copies.

    Returns
    -------
    list of (d0, d1, s0, s1)
        ``dst[d0:d1] = src[s0:s1]`` for each maximal run of consecutive sources.
    """
    runs = []
    start = 0
    for i in range(1, len(indices) + 1):
        if i == len(indices) or indices[i] != indices[i - 1] + 1:
            runs.append((start, i, indices[start], indices[i - 1] + 1))
            start = i
    return runs


def _copier(dst, src, indices: Sequence[int], factors, offsets):
    """Callable filling the staging view ``dst`` from the bus view ``src``."""
    if any(f != 1.0 for f in factors) or any(o != 0.0 for o in offsets):
        items = tuple(zip(range(len(indices)), indices, factors, offsets))

        def copy_scaled():
            for i, j, f, o in items:
                dst[i] = f * src[j] + o
        return copy_scaled
    runs = tuple(_runs(indices))
    if len(runs) == 1:
        ((d0, d1, s0, s1),) = runs

        def copy_run():
            dst[d0:d1] = src[s0:s1]
        return copy_run

    def copy_runs():
        for d0, d1, s0, s1 in runs:
            dst[d0:d1] = src[s0:s1]
    return copy_runs


@dataclass
class _Plan:
    """Everything the stepping loop needs, prepared once per run.

    Each op is ``(function, component, vr_array, n, value_pointer, copy, tag)``
    with ``copy`` None or a callable run before the call and ``tag`` =
    (instance rank, function name) for error reports.
    """

    init_ops: tuple
    pre_ops: tuple
    record_ops: tuple
    post_ops: tuple
    step_ops: tuple
    record_copies: tuple
    columns: list[tuple[str, str]]   # (column name, type group)
    bus: _Bus
    keep: list                        # ctypes objects the ops point into


def _make_op(inst: _Instance, rank: int, kind: str, group: str, names: Sequence[str],
             pointer, copy=None, keep: list | None = None) -> tuple:
    """Prepare one fmi2Get*/fmi2Set* call of a batch of variables."""
    fname = f"fmi2{'Get' if kind == 'get' else 'Set'}{group}"
    vrs = (ctypes.c_uint * len(names))(*(inst.variables[n].valueReference for n in names))
    if keep is not None:
        keep.append(vrs)
    return (inst.function(fname), inst.slave.component, vrs, len(names), pointer,
            copy, (rank, fname))


def _build_plan(instances: Mapping[str, _Instance], connections: Sequence[Connection],
                algorithm: str, outputs: Sequence[str] | None) -> _Plan:
    """Check the connections and prepare the calls of a run.

    Raises
    ------
    ConnectionSpecError, UnknownVariableError, AlgebraicLoopError
    """
    if algorithm not in _ALGORITHMS:
        raise ValueError(f"algorithm must be one of {_ALGORITHMS}, not {algorithm!r}")

    def group_of(inst: str, var: str) -> str:
        return _GROUP_OF_TYPE[instances[inst].variables[var].type]

    _validate_connections(instances, connections)
    graph = _port_graph(instances, connections)
    _check_loops(graph)
    ordered = _batches_in_order(graph, instances, group_of)
    batches = ordered if algorithm == GAUSS_SEIDEL else _jacobi_batches(graph, instances, group_of)

    columns = _record_columns(instances, outputs)
    # bus layout: exchanged outputs first, in the order they are read...
    position: dict[tuple[str, str], int] = {}
    sizes = dict.fromkeys(_GROUPS, 0)
    gets = [b for b in ordered if b[0] == "get"]
    for _, inst, group, names in gets:
        for var in names:
            position[(inst, var)] = sizes[group]
            sizes[group] += 1
    # ...then what is only recorded, read on recording steps
    record_only = collections.defaultdict(list)
    for name in columns:
        inst, var = split_name(name, instances)
        if (inst, var) not in position:
            record_only[(inst, group_of(inst, var))].append(var)
    for (inst, group), names in record_only.items():
        # one get call per batch writes a contiguous slice of the bus
        for var in names:
            position[(inst, var)] = sizes[group]
            sizes[group] += 1
    bus = _Bus(sizes)
    keep: list = []
    rank = {name: i for i, name in enumerate(instances)}
    source = {(c.dst_inst, c.dst_var): c for c in connections}

    def get_op(inst, group, names):
        pointer = bus.pointer(group, position[(inst, names[0])])
        return _make_op(instances[inst], rank[inst], "get", group, names, pointer, keep=keep)

    def set_op(inst, group, names):
        conns = [source[(inst, v)] for v in names]
        order = sorted(range(len(names)), key=lambda i: position[(conns[i].src_inst, conns[i].src_var)])
        names = [names[i] for i in order]
        conns = [conns[i] for i in order]
        src = [position[(c.src_inst, c.src_var)] for c in conns]
        plain = all(c.factor == 1.0 and c.offset == 0.0 for c in conns)
        if plain and len(_runs(src)) == 1:
            # sources are one slice of the bus: pass a pointer, copy nothing
            return _make_op(instances[inst], rank[inst], "set", group, names,
                            bus.pointer(group, src[0]), keep=keep)
        stage = (_CTYPE[group] * len(names))()
        keep.append(stage)
        view = memoryview(stage).cast("B").cast(_MV_FORMAT[group])
        copy = _copier(view, bus.views[group], src,
                       [c.factor for c in conns], [c.offset for c in conns])
        return _make_op(instances[inst], rank[inst], "set", group, names, stage, copy, keep)

    def ops_of(batch_list):
        return tuple(get_op(i, g, n) if k == "get" else set_op(i, g, n)
                     for k, i, g, n in batch_list)

    init_ops = ops_of(ordered)
    all_ops = init_ops if algorithm == GAUSS_SEIDEL else ops_of(batches)
    pre_ops = tuple(op for op in all_ops if algorithm == GAUSS_SEIDEL or op[6][1].startswith("fmi2Get"))
    post_ops = () if algorithm == GAUSS_SEIDEL else tuple(
        op for op in all_ops if op[6][1].startswith("fmi2Set"))
    record_ops = tuple(get_op(inst, group, names) for (inst, group), names in record_only.items())
    step_ops = tuple((instances[n].function("fmi2DoStep"), instances[n].slave.component,
                      (rank[n], "fmi2DoStep")) for n in instances)
    record_copies = _record_copies(columns, instances, position, bus, group_of)
    return _Plan(init_ops, pre_ops, record_ops, post_ops, step_ops, record_copies,
                 [(name, group_of(*split_name(name, instances))) for name in columns],
                 bus, keep)


def _validate_connections(instances: Mapping[str, _Instance],
                          connections: Sequence[Connection]) -> None:
    """Check names, causalities, types and that no input is driven twice."""
    driven: dict[tuple[str, str], Connection] = {}
    for c in connections:
        for inst in (c.src_inst, c.dst_inst):
            if inst not in instances:
                raise UnknownVariableError(f"connection {_fmt(c)}: unknown instance '{inst}'")
        src = instances[c.src_inst].variable(c.src_var)
        dst = instances[c.dst_inst].variable(c.dst_var)
        if src.causality != "output":
            raise ConnectionSpecError(f"connection {_fmt(c)}: '{c.src_inst}.{c.src_var}' "
                                      f"is not an output (causality {src.causality})")
        if dst.causality != "input":
            raise ConnectionSpecError(f"connection {_fmt(c)}: '{c.dst_inst}.{c.dst_var}' "
                                      f"is not an input (causality {dst.causality})")
        gs, gd = _GROUP_OF_TYPE.get(src.type), _GROUP_OF_TYPE.get(dst.type)
        if gs is None or gs != gd:
            raise ConnectionSpecError(f"connection {_fmt(c)}: types {src.type} -> {dst.type} "
                                      "are not compatible")
        if gs != "Real" and (c.factor != 1.0 or c.offset != 0.0):
            raise ConnectionSpecError(f"connection {_fmt(c)}: a linear transformation "
                                      "needs Real variables")
        key = (c.dst_inst, c.dst_var)
        if key in driven:
            raise ConnectionSpecError(f"input '{c.dst_inst}.{c.dst_var}' is driven by both "
                                      f"{_fmt(driven[key])} and {_fmt(c)}")
        driven[key] = c


def _fmt(c: Connection) -> str:
    return f"{c.src_inst}.{c.src_var} -> {c.dst_inst}.{c.dst_var}"


def _record_columns(instances: Mapping[str, _Instance],
                    outputs: Sequence[str] | None) -> list[str]:
    """Names of the recorded variables (``instance.variable``)."""
    if outputs is None:
        return [f"{name}.{var}" for name, inst in instances.items()
                for var in inst.outputs if inst.variables[var].type in _GROUP_OF_TYPE]
    columns = []
    for name in outputs:
        inst, var = split_name(name, instances)
        v = instances[inst].variable(var)
        if v.type not in _GROUP_OF_TYPE:
            raise ValueError(f"cannot record '{name}': type {v.type} is not numeric")
        if name == "time" or name in columns:
            raise ValueError(f"output '{name}' requested twice or reserved")
        columns.append(name)
    return columns


def _record_copies(columns, instances, position, bus: _Bus, group_of) -> tuple:
    """Per type group ``(bus_numpy, bus_index, buffer_columns)``, slices when possible."""
    copies = []
    for group in _GROUPS:
        cols, pos = [], []
        for j, name in enumerate(columns):
            inst, var = split_name(name, instances)
            if group_of(inst, var) == group:
                cols.append(j + 1)  # column 0 is time
                pos.append(position[(inst, var)])
        if not cols:
            continue
        if len(_runs(cols)) == 1 and len(_runs(pos)) == 1:
            copies.append((bus.numpy[group], slice(pos[0], pos[-1] + 1),
                           slice(cols[0], cols[-1] + 1)))
        else:
            copies.append((bus.numpy[group], np.array(pos), np.array(cols)))
    return tuple(copies)


# --------------------------------------------------------------------------
# the master
# --------------------------------------------------------------------------

class Master:
    """Reusable co-simulation master: extract and instantiate once, run many times.

    Parameters
    ----------
    system : System
        Components, connections and default parameter values.
    close_on_error : bool, default True
        After a failed run, free every instance *and* delete the extraction
        folders (the master is then closed). With False the folders are
        kept and the next :meth:`run` re-instantiates the FMUs, which suits
        parameter sweeps where some cases diverge.
    validate : bool, default True
        Validate each modelDescription.xml (fmpy's checks); some third-party
        FMUs only load with False.
    logging_on : bool, default True
        ``loggingOn`` of ``fmi2Instantiate``. The messages go to the
        ``logging`` logger of this module and the last ones of the failing
        instance are quoted in :class:`CosimulationError` (pythonfmu only
        reports the Python traceback of a failure when logging is on).

    Examples
    --------
    >>> with Master(system) as master:                      # doctest: +SKIP
    ...     a = master.run(10.0, 1e-3)
    ...     b = master.run(10.0, 1e-3, parameters={"plant.K[1]": 300.0})
    """

    def __init__(self, system: System, close_on_error: bool = True, validate: bool = True,
                 logging_on: bool = True):
        self.system = system
        self.close_on_error = close_on_error
        self.instances: dict[str, _Instance] = {}
        self._used = False
        self._closed = False
        self._callbacks = self._make_callbacks()
        self.connections = system.connection_list()
        try:
            for name, path in system.components.items():
                if not name or name.startswith(".") or name.endswith("."):
                    raise ValueError(f"invalid instance name {name!r}")
                self.instances[name] = _Instance(name, path, self._callbacks,
                                                 validate=validate, logging_on=logging_on)
            # fail early on bad names rather than at the first run
            _validate_connections(self.instances, self.connections)
            self._resolve_parameters(system.parameters)
        except BaseException:
            self.close()
            raise

    # -- life cycle --------------------------------------------------------

    def _make_callbacks(self):
        """FMI callbacks whose logger keeps the last messages per instance."""
        from fmpy import calloc, free

        def log(env, instance_name, status, category, message):
            name = instance_name.decode("utf-8", "replace") if instance_name else "?"
            text = message.decode("utf-8", "replace") if message else ""
            inst = self.instances.get(name)
            if inst is not None:
                inst.messages.append((status, text))
            level = logging.WARNING if status >= _WARNING else logging.DEBUG
            logger.log(level, "[%s] %s: %s", name, _STATUS_NAMES.get(status, status), text)

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(log)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:  # formats printf-style messages natively before calling `log`
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(ctypes.byref(callbacks))
        except Exception:  # pragma: no cover - platform without the proxy
            pass
        self._log = log  # the C callback must outlive every instance
        return callbacks

    def reset(self) -> None:
        """Return every instance to the instantiated state (``fmi2Reset``).

        An instance whose reset fails, or that failed in the previous run, is
        freed and instantiated again from its extracted folder.
        """
        self._check_open()
        for inst in self.instances.values():
            inst.reset()
        self._used = False

    def close(self) -> None:
        """Terminate (where legal) and free every instance, delete temp folders."""
        fatal = any(i.state == "fatal" for i in self.instances.values())
        for inst in self.instances.values():
            # after fmi2Fatal only fmi2FreeInstance is allowed, for every instance
            inst.free(terminate=not fatal)
        for inst in self.instances.values():
            inst.remove_files()
        self._closed = True

    def __enter__(self) -> "Master":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        if not getattr(self, "_closed", True):
            self.close()

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("the master is closed")

    # -- parameters --------------------------------------------------------

    def _resolve_parameters(self, parameters: Mapping[str, Any]) -> dict:
        """Group ``{"inst.var": value}`` by instance and type, converted.

        Returns
        -------
        dict
            ``{instance: {fmi_type_group_or_String: ([vr...], [value...], [name...])}}``
        """
        grouped: dict[str, dict[str, tuple[list, list, list]]] = {}
        for name, value in parameters.items():
            inst, var = split_name(name, self.instances)
            v = self.instances[inst].variable(var)
            if v.variability == "constant" or v.causality == "independent":
                raise ValueError(f"'{name}' is {v.variability or v.causality} and cannot be set")
            kind = "String" if v.type == "String" else _GROUP_OF_TYPE.get(v.type)
            if kind is None:
                raise ValueError(f"'{name}': variables of type {v.type} are not supported")
            vrs, values, names = grouped.setdefault(inst, {}).setdefault(kind, ([], [], []))
            vrs.append(v.valueReference)
            values.append(_convert(name, kind, value))
            names.append(name)
        return grouped

    def _apply_parameters(self, grouped: Mapping[str, Mapping[str, tuple]]) -> None:
        setters = {"Real": "setReal", "Integer": "setInteger",
                   "Boolean": "setBoolean", "String": "setString"}
        for inst, by_kind in grouped.items():
            slave = self.instances[inst].slave
            for kind, (vrs, values, names) in by_kind.items():
                try:
                    getattr(slave, setters[kind])(vrs, values)
                except FMICallException as exc:
                    raise _SetupFailure(inst, f"setting {', '.join(names)} failed: {exc}") from exc

    # -- running -----------------------------------------------------------

    def run(self, stop_time: float, step_size: float, start_time: float = 0.0, *,
            algorithm: str = GAUSS_SEIDEL, parameters: Mapping[str, Any] | None = None,
            record_every: int = 1, outputs: Sequence[str] | None = None,
            progress: bool | None = None,
            bounds: Mapping[str, float] | None = None) -> np.ndarray:
        """Co-simulate from ``start_time`` to ``stop_time`` with a fixed step.

        Parameters
        ----------
        stop_time : float
            End time; ``stop_time - start_time`` must be a whole number N of
            steps (relative mismatch below 1e-9).
        step_size : float
            Communication step h > 0.
        start_time : float, default 0.0
        algorithm : {"gauss-seidel", "jacobi"}
            See the module documentation for what a row means in each.
        parameters : dict of str to object, optional
            Overrides of ``system.parameters`` for this run only.
        record_every : int, default 1
            Record every k-th communication point; the row at ``stop_time``
            is always recorded.
        outputs : list of str, optional
            ``instance.variable`` names to record (any numeric variable).
            Default: every output of every instance.
        progress : bool, optional
            True: always show a tqdm bar; False: never; None: show one when
            stderr is a terminal and the run is expected to take more than a
            few seconds.
        bounds : dict of str to float, optional
            ``{"instance.variable": limit}``: stop the run as soon as a
            recorded row has ``|value| > limit`` or a NaN there (checked at
            every recorded row; the variables must be recorded), raising
            :class:`DivergenceError` with the rows so far.

        Returns
        -------
        numpy.ndarray
            Structured array of shape (rows,), ``rows = ceil(N / k) + 1``:
            field ``time`` (float64) first, then one field per recorded
            variable (float64 for Real, int32 for Integer/Enumeration, bool
            for Boolean).

        Raises
        ------
        CosimulationError
            An FMU failed; ``.result`` holds the rows recorded so far.
        CosimulationInterrupted
            KeyboardInterrupt during the run; ``.result`` as above.
        AlgebraicLoopError, UnknownVariableError, ConnectionSpecError, ValueError
            Invalid system or arguments (raised before any FMU is initialized).
        """
        self._check_open()
        n_steps = _step_count(start_time, stop_time, step_size)
        record_every = int(record_every)
        if record_every < 1:
            raise ValueError("record_every must be >= 1")
        merged = dict(self.system.parameters)
        merged.update(parameters or {})
        grouped = self._resolve_parameters(merged)
        if self._used:
            self.reset()
        plan = _build_plan(self.instances, self.connections, algorithm, outputs)
        checks = _bound_checks(plan.columns, bounds)
        n_rows = -(-n_steps // record_every) + 1
        buffer = np.zeros((n_rows, 1 + len(plan.columns)))
        self._used = True
        cursor = _Cursor(start_time)
        try:
            self._initialize(plan, grouped, start_time, stop_time, step_size)
            self._advance(plan, buffer, cursor, start_time, step_size, n_steps,
                          record_every, stop_time, progress, checks)
        except _Diverged as exc:
            partial = _to_result(buffer[:cursor.rows], plan.columns)
            name = plan.columns[exc.column - 1][0]
            self._abandon(None)
            raise DivergenceError(f"{name} = {exc.value:.6g} left its bound "
                                  f"{dict(bounds)[name]:g} at t={exc.time:.6g}", partial,
                                  exc.time, name, exc.value) from None
        except KeyboardInterrupt as exc:
            partial = _to_result(buffer[:cursor.rows], plan.columns)
            self._abandon(None, force_close=True)
            raise CosimulationInterrupted(
                f"co-simulation interrupted at t={cursor.time:g}", partial, cursor.time) from exc
        except (_FMIStatus, _SetupFailure, FMICallException, Exception) as exc:
            partial = _to_result(buffer[:cursor.rows], plan.columns)
            message, inst = self._describe_failure(exc, cursor.time)
            self._abandon(exc)
            raise CosimulationError(message, partial, cursor.time, inst) from exc
        return _to_result(buffer, plan.columns)

    def _initialize(self, plan: _Plan, grouped, t0: float, stop: float, h: float) -> None:
        """setupExperiment, parameters, initialization mode with ordered exchange."""
        for name, inst in self.instances.items():
            try:
                inst.slave.setupExperiment(startTime=t0, stopTime=stop)
            except FMICallException as exc:
                raise _SetupFailure(name, f"fmi2SetupExperiment failed: {exc}") from exc
        self._apply_parameters(grouped)
        for name, inst in self.instances.items():
            try:
                inst.slave.enterInitializationMode()
            except FMICallException as exc:
                raise _SetupFailure(name, f"fmi2EnterInitializationMode failed: {exc}") from exc
            inst.state = "initializing"
        _call_ops(plan.init_ops)
        for name, inst in self.instances.items():
            try:
                inst.slave.exitInitializationMode()
            except FMICallException as exc:
                raise _SetupFailure(name, f"fmi2ExitInitializationMode failed: {exc}") from exc
            inst.state = "initialized"

    @staticmethod
    def _advance(plan: _Plan, buffer: np.ndarray, cursor: "_Cursor", t0: float, h: float,
                 n_steps: int, k: int, stop: float, progress: bool | None,
                 checks: Sequence[tuple] = ()) -> None:
        """The stepping loop; every name it touches per step is a local."""
        pre, post, rec_ops, steps = plan.pre_ops, plan.post_ops, plan.record_ops, plan.step_ops
        copies = plan.record_copies
        bar = _ProgressBar(n_steps, progress)
        next_tick = min(_PROBE_STEPS, _TICK) if bar.undecided else _TICK
        n = row = 0
        next_row = 0
        try:
            while True:
                for func, comp, vrs, nvr, ptr, copy, tag in pre:
                    if copy is not None:
                        copy()
                    status = func(comp, vrs, nvr, ptr)
                    if status > 1:
                        raise _FMIStatus(tag, status)
                if n == next_row:
                    for func, comp, vrs, nvr, ptr, copy, tag in rec_ops:
                        status = func(comp, vrs, nvr, ptr)
                        if status > 1:
                            raise _FMIStatus(tag, status)
                    line = buffer[row]
                    line[0] = t0 + n * h if n < n_steps else stop
                    for values, src, dst in copies:
                        line[dst] = values[src]
                    row += 1
                    for col, limit in checks:
                        # `not <=` is also true for NaN
                        if not abs(line[col]) <= limit:
                            raise _Diverged(col, float(line[col]), float(line[0]))
                    next_row = n + k if n + k < n_steps else n_steps
                for func, comp, vrs, nvr, ptr, copy, tag in post:
                    if copy is not None:
                        copy()
                    status = func(comp, vrs, nvr, ptr)
                    if status > 1:
                        raise _FMIStatus(tag, status)
                if n == n_steps:
                    break
                t = t0 + n * h
                for func, comp, tag in steps:
                    status = func(comp, t, h, 1)
                    if status > 1:
                        raise _FMIStatus(tag, status)
                n += 1
                if n == next_tick:
                    bar.tick(n)
                    next_tick += _TICK
        finally:
            # the loop keeps n/row in locals for speed; publish them for
            # partial results
            cursor.rows = row
            cursor.time = t0 + n * h if n < n_steps else stop
            bar.close()

    def _describe_failure(self, exc: BaseException, t: float) -> tuple[str, str | None]:
        """Readable message for a failure and the name of the failing instance."""
        names = list(self.instances)
        if isinstance(exc, _FMIStatus):
            rank, fname = exc.tag
            inst = self.instances[names[rank]]
            inst.state = "fatal" if exc.status >= _FATAL else "error"
            text = (f"instance '{inst.name}' ({inst.model_identifier}): {fname} returned "
                    f"{_STATUS_NAMES.get(exc.status, exc.status)} at t={t:.17g}")
        elif isinstance(exc, _SetupFailure):
            inst = self.instances[exc.instance]
            inst.state = "error"
            text = f"instance '{inst.name}' ({inst.model_identifier}): {exc.message}"
        else:
            return f"co-simulation failed at t={t:.17g}: {exc}", None
        logs = [m for s, m in inst.messages if s >= _WARNING]
        if logs:
            text += "; FMU log: " + " | ".join(logs[-3:])
        return text, inst.name

    def _abandon(self, exc: BaseException | None, force_close: bool = False) -> None:
        """Free every instance after a failure; close unless recovery is wanted."""
        if self.close_on_error or force_close:
            self.close()
            return
        fatal = any(i.state == "fatal" for i in self.instances.values())
        for inst in self.instances.values():
            inst.free(terminate=not fatal)
        # the next run re-instantiates from the kept folders
        self._used = True


def _bound_checks(columns, bounds) -> list:
    """``[(buffer column, limit)]`` for ``bounds``; every name must be recorded."""
    if not bounds:
        return []
    index = {name: j for j, (name, _group) in enumerate(columns, start=1)}
    checks = []
    for name, limit in bounds.items():
        if name not in index:
            raise UnknownVariableError(f"bound on {name!r}, which is not a recorded variable")
        limit = float(limit)
        if not limit >= 0.0:
            raise ValueError(f"bound {name} = {limit!r} must be >= 0")
        checks.append((index[name], limit))
    return checks


class _SetupFailure(Exception):
    """Internal: an fmpy call during setup/initialization failed."""

    def __init__(self, instance: str, message: str):
        super().__init__(message)
        self.instance = instance
        self.message = message


@dataclass
class _Cursor:
    """Progress of the stepping loop, published when it ends."""

    time: float
    rows: int = 0


class _ProgressBar:
    """tqdm bar that appears only for long runs (or when forced)."""

    def __init__(self, total: int, progress: bool | None):
        self.total = total
        self.bar = None
        self.undecided = progress is None and _stderr_is_tty()
        self.started = _time.perf_counter()
        if progress:
            self._open(0)

    def _open(self, n: int) -> None:
        from tqdm import tqdm
        self.bar = tqdm(total=self.total, initial=n, unit="step", mininterval=0.5,
                        file=sys.stderr, dynamic_ncols=True)

    def tick(self, n: int) -> None:
        if self.bar is not None:
            self.bar.update(n - self.bar.n)
            return
        if self.undecided:
            self.undecided = False
            expected = (_time.perf_counter() - self.started) / n * self.total
            if expected > _PROGRESS_THRESHOLD:
                self._open(n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _stderr_is_tty() -> bool:
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


def _call_ops(ops: Sequence[tuple]) -> None:
    """Run prepared get/set ops once (initialization exchange)."""
    for func, comp, vrs, nvr, ptr, copy, tag in ops:
        if copy is not None:
            copy()
        status = func(comp, vrs, nvr, ptr)
        if status > 1:
            raise _FMIStatus(tag, status)


def _step_count(t0: float, stop: float, h: float) -> int:
    """Number of steps N with ``t0 + N h == stop`` (to rounding)."""
    if not (h > 0 and math.isfinite(h)):
        raise ValueError(f"step_size must be positive and finite, got {h!r}")
    if not (stop >= t0):
        raise ValueError(f"stop_time {stop!r} is before start_time {t0!r}")
    ratio = (stop - t0) / h
    n = round(ratio)
    if abs(ratio - n) > 1e-9 * max(1.0, ratio):
        raise ValueError(f"stop_time - start_time = {stop - t0!r} is not a whole number of "
                         f"steps of {h!r}")
    return int(n)


def _convert(name: str, kind: str, value: Any):
    """Convert a parameter value to the Python type fmpy expects for ``kind``."""
    try:
        if kind == "Real":
            return float(value)
        if kind == "Integer":
            if isinstance(value, str):
                value = float(value) if any(c in value for c in ".eE") else int(value)
            if isinstance(value, float) and not value.is_integer():
                raise ValueError("not an integer")
            return int(value)
        if kind == "Boolean":
            if isinstance(value, str):
                lowered = value.strip().lower()
                if lowered not in ("true", "false", "1", "0"):
                    raise ValueError("not a boolean")
                return lowered in ("true", "1")
            return bool(value)
        return str(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"'{name}': cannot use {value!r} as {kind} ({exc})") from None


def _to_result(rows: np.ndarray, columns: Sequence[tuple[str, str]]) -> np.ndarray:
    """Structured array (``time`` first) from the float64 record buffer."""
    dtype = [("time", np.float64)] + [(name, _RESULT_DTYPE[group]) for name, group in columns]
    result = np.empty(rows.shape[0], dtype=dtype)
    result["time"] = rows[:, 0]
    for j, (name, group) in enumerate(columns, start=1):
        result[name] = rows[:, j] != 0 if group == "Boolean" else rows[:, j]
    return result


# --------------------------------------------------------------------------
# convenience
# --------------------------------------------------------------------------

def simulate(system: System, stop_time: float, step_size: float, start_time: float = 0.0,
             algorithm: str = GAUSS_SEIDEL, record_every: int = 1,
             outputs: Sequence[str] | None = None, progress: bool | None = None,
             parameters: Mapping[str, Any] | None = None, validate: bool = True,
             bounds: Mapping[str, float] | None = None) -> np.ndarray:
    """One-shot co-simulation: build a :class:`Master`, run once, clean up.

    Parameters
    ----------
    system : System
    stop_time, step_size, start_time : float
    algorithm : {"gauss-seidel", "jacobi"}
    record_every : int
    outputs : list of str, optional
    progress : bool, optional
    parameters : dict, optional
        Overrides of ``system.parameters``.
    validate : bool, default True
        Validate the model descriptions (see :class:`Master`).
    bounds : dict, optional
        Divergence bounds, see :meth:`Master.run`.

    Returns
    -------
    numpy.ndarray
        Structured result array, see :meth:`Master.run`.
    """
    with Master(system, validate=validate) as master:
        return master.run(stop_time, step_size, start_time, algorithm=algorithm,
                          parameters=parameters, record_every=record_every,
                          outputs=outputs, progress=progress, bounds=bounds)


def write_csv(result: np.ndarray, path: str | os.PathLike) -> None:
    """Write a result as CSV in the format ``fmpy.util.read_csv`` reads.

    A header of double-quoted names, then one line per row; floats with 17
    significant digits (exact round trip), Booleans as 0/1.

    Parameters
    ----------
    result : numpy.ndarray
        Structured array of shape (rows,), as returned by :func:`simulate`.
    path : str or os.PathLike
    """
    names = result.dtype.names
    formats = []
    for name in names:
        kind = result.dtype[name].kind
        formats.append("%.17g" if kind == "f" else "%d")
    table = np.column_stack([result[name].astype(np.float64 if kind == "f" else np.int64)
                             for name, kind in ((n, result.dtype[n].kind) for n in names)]) \
        if len(result) else np.empty((0, len(names)))
    with open(path, "w", newline="\n") as stream:
        stream.write(",".join(f'"{n}"' for n in names) + "\n")
        np.savetxt(stream, table, fmt=formats, delimiter=",")
