"""The prepared plan of one run: every FMI call of a macro step, built once.

Outputs are read straight into one ctypes buffer per type group (the
:class:`_Bus`); an input batch whose sources are one slice of the bus is
passed a pointer into it, any other gets a staging buffer filled by a
prepared copier (which also applies a connection's factor and offset).
:func:`_build_plan` checks the connections, orders the exchanges
(:mod:`cosim.engine.graph`), tears the algebraic loops and prepares their
solvers (:mod:`cosim.engine.loops`), and lays out the bus and the recorded
columns.
"""
from __future__ import annotations

import collections
import ctypes
import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Mapping, Sequence

import numpy as np

from .errors import _FMIStatus
from .instance import DO_STEP, operation
from .graph import _ALGORITHMS, GAUSS_SEIDEL, _batches_in_order, _check_loops, _jacobi_batches, _port_graph
from .loops import (AUTO, DEFAULT_MAX_ITERATIONS, DEFAULT_TOLERANCE, METHODS, LoopSolver, _cycle, _subgraph,
                    block, describe, strongly_connected, tear)
from .system import _GROUP_OF_TYPE, _GROUPS, Connection, _validate_connections, split_name

if TYPE_CHECKING:
    from .instance import Instance

_CTYPE = {"Real": ctypes.c_double, "Integer": ctypes.c_int, "Boolean": ctypes.c_int}
_MV_FORMAT = {"Real": "d", "Integer": "i", "Boolean": "i"}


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

    Each op is ``(function, a, b, c, d, copy, tag)``: ``function(a, b, c, d)``
    is the call the instance prepared (:meth:`~cosim.engine.instance.Instance.call`;
    for FMI 2.0 ``(component, vr_array, n, value_pointer)``), ``copy`` None or
    a callable run before the call and ``tag`` = (instance rank, operation:
    ``get_real``, ``set_integer``, ..., ``do_step`` or ``loop``) for error
    reports. A step op is ``(function, component, tag)``.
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
    loops: tuple = ()                 # the LoopSolver of each algebraic loop


def _make_op(inst: Instance, rank: int, kind: str, group: str, names: Sequence[str],
             pointer, copy=None, keep: list | None = None) -> tuple:
    """Prepare the get (``kind="get"``) or set (``"set"``) call of a batch of variables of one group."""
    vrs = (ctypes.c_uint * len(names))(*(inst.variables[n].valueReference for n in names))
    if keep is not None:
        keep.append(vrs)
    return inst.call(kind, group, vrs, len(names), pointer) + (copy, (rank, operation(kind, group)))


@dataclass(frozen=True)
class LoopOptions:
    """How the master solves algebraic loops (:mod:`cosim.engine.loops`).

    Attributes
    ----------
    method : {"auto", "fixed-point", "newton", "none"}
        ``auto``: fixed-point iteration, Newton when it stalls; ``none``:
        refuse a system with a loop (:class:`AlgebraicLoopError`).
    tolerance : float
        Scaled residual below which a loop has converged, > 0.
    max_iterations : int
        Passes through a loop allowed at one communication point, >= 1.
    """

    method: str = AUTO
    tolerance: float = DEFAULT_TOLERANCE
    max_iterations: int = DEFAULT_MAX_ITERATIONS

    def validate(self) -> "LoopOptions":
        if self.method not in METHODS + ("none",):
            raise ValueError(f"loop method must be one of {METHODS + ('none',)}, not {self.method!r}")
        if not (isinstance(self.tolerance, (int, float)) and self.tolerance > 0
                and math.isfinite(self.tolerance)):
            raise ValueError(f"loop tolerance must be a finite number > 0, not {self.tolerance!r}")
        if isinstance(self.max_iterations, bool) or not isinstance(self.max_iterations, int) \
                or self.max_iterations < 1:
            raise ValueError(f"loop iteration limit must be an integer >= 1, not {self.max_iterations!r}")
        return self


def _call_ops(ops: Sequence[tuple]) -> None:
    """Run prepared get/set ops once (initialization exchange, loop passes)."""
    for func, a, b, c, d, copy, tag in ops:
        if copy is not None:
            copy()
        status = func(a, b, c, d)
        if status > 1:
            raise _FMIStatus(tag, status)


def _tear_preference(instances: Mapping[str, Instance], graph: Mapping[tuple, list]):
    """Key of :func:`~cosim.engine.loops.tear`: which outputs of a loop to tear first.

    Outputs whose dependencies the FMU does not declare come first (they
    are the likeliest not to move with their inputs, and then the solve
    converges in one pass), then those with the most inputs feeding them,
    then the earliest instance and variable.
    """
    feeders: dict[tuple, int] = collections.Counter(m for succ in graph.values() for m in succ)
    rank = {name: i for i, name in enumerate(instances)}

    def preference(node):
        _, inst, var = node
        return (var in instances[inst].undeclared, feeders[node], -rank[inst], -instances[inst].order[var])
    return preference


def _build_plan(instances: Mapping[str, Instance], connections: Sequence[Connection],
                algorithm: str, outputs: Sequence[str] | None,
                loop_options: LoopOptions | None = None) -> _Plan:
    """Check the connections and prepare the calls of a run.

    Raises
    ------
    ConnectionSpecError, UnknownVariableError, ValueError
    AlgebraicLoopError
        Only with ``loop_options.method == "none"``.
    """
    if algorithm not in _ALGORITHMS:
        raise ValueError(f"algorithm must be one of {_ALGORITHMS}, not {algorithm!r}")
    options = (loop_options or LoopOptions()).validate()

    def group_of(inst: str, var: str) -> str:
        return _GROUP_OF_TYPE[instances[inst].variables[var].type]

    _validate_connections(instances, connections)
    graph = _port_graph(instances, connections)
    components = strongly_connected(graph)
    if components and options.method == "none":
        _check_loops(graph)
    preference = _tear_preference(instances, graph)
    loops = [block(graph, nodes, [c for c in components if c is not nodes], tear(graph, nodes, preference))
             for nodes in components]
    ordered = _batches_in_order(graph, instances, group_of, loops)
    batches = ordered if algorithm == GAUSS_SEIDEL else _jacobi_batches(graph, instances, group_of)

    columns = _record_columns(instances, outputs)
    # bus layout: exchanged outputs first, in the order they are read...
    position: dict[tuple[str, str], int] = {}
    sizes = dict.fromkeys(_GROUPS, 0)
    for _, inst, group, names in _get_batches(ordered):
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

    solvers = []

    def loop_op(k, torn_batches, inner):
        nodes, torn = loops[k]
        loop = components[k]
        by_group = collections.defaultdict(list)
        for _, inst, var in torn:
            by_group[group_of(inst, var)].append(position[(inst, var)])
        torn_arrays = [(bus.numpy[g], np.array(by_group[g])) for g in _GROUPS if by_group[g]]
        name = describe(_cycle(_subgraph(graph, loop, ())))
        solver = LoopSolver(name, ops_of(inner), ops_of(torn_batches), torn_arrays,
                            len(by_group["Real"]), _call_ops, options.tolerance,
                            options.max_iterations, options.method,
                            [f"{inst}.{var}" for _, inst, var in torn], len(loop))
        solvers.append(solver)
        first = min(rank[n[1]] for n in nodes)
        return (solver, None, None, 0, None, None, (first, "loop"))

    def ops_of(batch_list):
        return tuple(loop_op(i, g, n) if k == "loop" else
                     get_op(i, g, n) if k == "get" else set_op(i, g, n)
                     for k, i, g, n in batch_list)

    init_ops = ops_of(ordered)
    all_ops = init_ops if algorithm == GAUSS_SEIDEL else ops_of(batches)
    pre_ops = tuple(op for op in all_ops if algorithm == GAUSS_SEIDEL or op[6][1].startswith("get_"))
    post_ops = () if algorithm == GAUSS_SEIDEL else tuple(
        op for op in all_ops if op[6][1].startswith("set_"))
    record_ops = tuple(get_op(inst, group, names) for (inst, group), names in record_only.items())
    step_ops = tuple(instances[n].step_call() + ((rank[n], DO_STEP),) for n in instances)
    record_copies = _record_copies(columns, instances, position, bus, group_of)
    # ops_of and loop_op call each other, a reference cycle through their cells that holds the bus
    # and every value captured here: without this, each run's plan would wait for Python's full
    # collection, which a master reused for thousands of runs may not see (its memory grows meanwhile)
    del ops_of, loop_op
    return _Plan(init_ops, pre_ops, record_ops, post_ops, step_ops, record_copies,
                 [(name, group_of(*split_name(name, instances))) for name in columns],
                 bus, keep, tuple(solvers))


def _get_batches(batches: Sequence[tuple]):
    """The get batches of an ordered batch list, those inside loops included, in order."""
    for batch in batches:
        if batch[0] == "get":
            yield batch
        elif batch[0] == "loop":
            yield from _get_batches(batch[3])
            yield from _get_batches(batch[2])


def _record_columns(instances: Mapping[str, Instance],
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


def input_columns(instances: Mapping[str, "Instance"], connections: Sequence[Connection],
                  tables: Sequence[np.ndarray]) -> dict:
    """The unconnected Real inputs that ``tables`` drive, checked, by instance.

    Parameters
    ----------
    tables : sequence of numpy structured arrays
        Each as fmpy's ``simulate_fmu(input=...)`` takes one: ``time`` first (finite, strictly
        increasing), then one column per ``instance.variable`` input.

    Returns
    -------
    dict
        ``{instance: [(variable, times, values), ...]}``, ``times`` and ``values`` of shape (rows,).

    Raises
    ------
    UnknownVariableError
        A column that names no variable (with close matches).
    ValueError
        No ``time`` first, times not strictly increasing, a column that is no Real input, is
        driven by a connection or comes in two tables.
    """
    driven = {(c.dst_inst, c.dst_var) for c in connections}
    by_inst: dict = collections.defaultdict(list)
    seen = set()
    for table in tables:
        names = table.dtype.names or ()
        if not names or names[0] != "time":
            raise ValueError(f"the input table needs 'time' as its first column, has {list(names)}")
        times = np.asarray(table["time"], dtype=float)
        if times.size < 1 or not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0.0):
            raise ValueError("the input table's times must be finite and strictly increasing")
        for column in names[1:]:
            inst, var = split_name(column, instances)
            v = instances[inst].variable(var)
            if v.causality != "input" or v.type != "Real":
                raise ValueError(f"input table column {column!r}: {v.causality} {v.type}, not a Real input")
            if (inst, var) in driven:
                raise ValueError(f"input table column {column!r}: that input is already driven by a connection")
            if column in seen:
                raise ValueError(f"input table column {column!r} is given twice")
            seen.add(column)
            by_inst[inst].append((var, times, np.asarray(table[column], dtype=float)))
    return by_inst


def with_input_table(plan: _Plan, instances: Mapping[str, "Instance"], connections: Sequence[Connection],
                     table: np.ndarray | Sequence[np.ndarray], t0: float, h: float, n_steps: int) -> _Plan:
    """``plan`` with the inputs of ``table`` set at every communication point (and at initialization).

    ``table`` is a structured array as fmpy's ``simulate_fmu(input=...)`` takes (or a sequence of
    them, each with its own times, e.g. a reference and a disturbance): ``time`` first (strictly
    increasing, covering ``[t0, t0 + n_steps h]``), then one Real column per ``instance.variable``
    input that no connection drives (:func:`input_columns`). Values are linear in time between
    rows, as fmpy's; a table sampled at the communication points is used exactly. Each
    instance's inputs are set in one ``set_real`` before anything is read at that point.

    Raises
    ------
    ValueError
        A column that is no unconnected Real input, or times that do not cover the run.
    """
    tables = [table] if isinstance(table, np.ndarray) else list(table)
    by_inst = input_columns(instances, connections, tables)
    stop = t0 + n_steps * h
    slack = 1e-9 * max(1.0, abs(stop))
    for pairs in by_inst.values():
        for _, times, _ in pairs:
            if times[0] > t0 + slack or times[-1] < stop - slack:
                raise ValueError(f"the input table covers [{times[0]:g}, {times[-1]:g}] s, the run needs "
                                 f"[{t0:g}, {stop:g}] s")
    grid = t0 + h * np.arange(n_steps + 1)
    grid[-1] = stop
    rank = {name: k for k, name in enumerate(instances)}
    keep = list(plan.keep)
    init, pre = [], []
    for inst, pairs in by_inst.items():
        values = np.ascontiguousarray(np.stack(
            [np.interp(grid, times, column) for _, times, column in pairs], axis=1))
        if not np.all(np.isfinite(values)):
            raise ValueError(f"input table: a value for {inst} is not finite")
        keep.append(values)
        m = len(pairs)
        # one row per communication point: the op reads row k, then moves to the next
        stage = (ctypes.c_double * m)()
        keep.append(stage)
        view = np.ctypeslib.as_array(stage)
        cursor = [0]

        def copy(view=view, values=values, cursor=cursor):
            view[:] = values[min(cursor[0], len(values) - 1)]
            cursor[0] += 1

        first = (ctypes.c_double * m)(*values[0])
        keep.append(first)
        var_names = [v for v, _, _ in pairs]
        init.append(_make_op(instances[inst], rank[inst], "set", "Real", var_names, first, keep=keep))
        pre.append(_make_op(instances[inst], rank[inst], "set", "Real", var_names, stage, copy, keep))
    return dataclasses.replace(plan, init_ops=tuple(init) + plan.init_ops, pre_ops=tuple(pre) + plan.pre_ops,
                               keep=keep)
