"""Algebraic loops: finding them, tearing them, and solving them at a communication point.

A loop is a strongly connected component of the port graph
(:mod:`cosim.engine.graph`): outputs that depend, through connections and
direct feedthrough, on themselves. Most FMUs in the wild declare no
``dependencies`` for their outputs, which FMI 2.0 reads as "depends on every
input", so a plant without any real feedthrough still closes a loop with a
controller that has some. The master solves such loops instead of refusing
them, with the get and set calls of the plan only (never an extra step).

Tearing
-------
Each loop is cut at some of its outputs, the *torn variables* ``x``: with
those outputs' values taken as known, the rest of the loop is acyclic and
one pass of its exchanges in topological order gives the outputs again,
``G(x)``. A solution of the loop is a fixed point ``x = G(x)``. Outputs whose
dependencies an FMU does not declare are torn first: they are the ones most
likely not to move with their inputs at all, and then the value read before
the pass is already the solution, so a loop that is only declared converges
in one pass. The exchanges that hang off a loop and lead back to one of its
instances are solved with it (:func:`block`), so that each instance of the
loop is read only after all its inputs are set.

Solving
-------
1. Read the torn outputs: ``x0``.
2. Fixed-point iteration ``x_{k+1} = G(x_k)`` until
   ``|x_{k+1} - x_k| <= tol * max(1, |x_{k+1}|)`` for every torn variable
   (relative for values above 1, absolute below).
3. When the residual does not at least halve from one pass to the next, or
   grows, Newton's method takes over from the best point so far, on
   ``F(x) = G(x) - x`` with a forward-difference Jacobian (one pass per
   torn variable), with step halving when a step does not reduce ``|F|``.
   Only Real torn variables can take a Newton step; a Jacobian whose
   smallest singular value is below 1e-6 (a loop gain of one: no solution,
   or infinitely many) ends the solve.
4. A loop that has not converged within the iteration limit is a
   :class:`LoopConvergenceError` naming the loop, the time and the residual.

When a solve returns, every input of the loop has been set from the last
``x`` and the torn outputs hold ``G(x)``, within the tolerance of ``x``.
"""
from __future__ import annotations

import math
from typing import Callable, Mapping, Sequence

import numpy as np

from .errors import CosimulationError

#: Default tolerance of a loop solve (see the module docstring, step 2).
DEFAULT_TOLERANCE = 1e-10
#: Default limit on the passes through a loop at one communication point.
DEFAULT_MAX_ITERATIONS = 100
FIXED_POINT, NEWTON, AUTO = "fixed-point", "newton", "auto"
# Smallest singular value of the Jacobian of G(x) - x that Newton accepts.
_SINGULAR = 1e-6
METHODS = (AUTO, FIXED_POINT, NEWTON)


class LoopConvergenceError(CosimulationError):
    """An algebraic loop did not converge at a communication point.

    Attributes are those of :class:`CosimulationError` (``result`` holds the
    rows recorded before the failure), plus

    loop : str
        The loop, as ``"a.y -> b.u -> b.y -> a.u"``.
    residual : float
        The scaled residual ``max |G(x) - x| / max(1, |G(x)|)`` when the solve gave up.
    iterations : int
        Passes through the loop that were made.
    """

    def __init__(self, message: str, result=None, time: float | None = None,
                 loop: str = "", residual: float = math.nan, iterations: int = 0):
        super().__init__(message, result, time)
        self.loop = loop
        self.residual = residual
        self.iterations = iterations


class _LoopFailed(Exception):
    """Internal: a solve gave up; the master adds the time and the partial result."""

    def __init__(self, loop: str, residual: float, iterations: int, method: str):
        super().__init__(loop, residual, iterations, method)
        self.loop, self.residual, self.iterations, self.method = loop, residual, iterations, method


# ----------------------------------------------------------------- structure
def strongly_connected(graph: Mapping[tuple, list]) -> list[list[tuple]]:
    """The components of ``graph`` with more than one node: its algebraic loops.

    Tarjan's algorithm, iterative (a system of thousands of ports must not
    hit Python's recursion limit). Components come in the order in which
    their first node appears in ``graph``, nodes in graph order.

    Returns
    -------
    list of list of tuple
    """
    index: dict[tuple, int] = {}
    low: dict[tuple, int] = {}
    on_stack: set[tuple] = set()
    stack: list[tuple] = []
    found: list[list[tuple]] = []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(graph[root]))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, successors = work[-1]
            nxt = next(successors, None)
            if nxt is not None:
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(graph[nxt])))
                elif nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(component)
    order = {node: i for i, node in enumerate(graph)}
    found = [sorted(c, key=order.get) for c in found]
    found.sort(key=lambda c: order[c[0]])
    return found


def _subgraph(graph: Mapping[tuple, list], nodes, torn) -> dict[tuple, list]:
    """The loop's own edges, without those into torn outputs (insertion ordered)."""
    members = set(nodes)
    return {n: [m for m in graph[n] if m in members and m not in torn] for n in nodes}


def _cycle(graph: Mapping[tuple, list]) -> list[tuple] | None:
    """One cycle of ``graph`` as a node list starting at an output, or None."""
    colour: dict[tuple, int] = {}
    for root in graph:
        if colour.get(root):
            continue
        path = [root]
        work = [iter(graph[root])]
        colour[root] = 1
        while work:
            nxt = next(work[-1], None)
            if nxt is None:
                colour[path.pop()] = 2
                work.pop()
            elif colour.get(nxt, 0) == 1:
                cycle = path[path.index(nxt):]
                start = next(i for i, node in enumerate(cycle) if node[0] == "get")
                return cycle[start:] + cycle[:start]
            elif colour.get(nxt, 0) == 0:
                colour[nxt] = 1
                path.append(nxt)
                work.append(iter(graph[nxt]))
    return None


def describe(cycle: Sequence[tuple]) -> str:
    """``"a.y -> b.u -> b.y -> a.u"`` for a cycle of port nodes."""
    return " -> ".join(f"{inst}.{var}" for _, inst, var in cycle)


def tear(graph: Mapping[tuple, list], nodes: Sequence[tuple],
         preference: Callable[[tuple], tuple]) -> list[tuple]:
    """Outputs of one loop whose values, taken as known, leave the rest acyclic.

    Greedy: while the loop minus the torn outputs has a cycle, tear that
    cycle's most preferred output (largest ``preference(node)``); then drop
    every torn output the others make unnecessary, so the set is minimal.

    Parameters
    ----------
    graph : dict
        The port graph.
    nodes : sequence of tuple
        The nodes of one strongly connected component.
    preference : callable
        Node -> sortable key; larger is torn first.

    Returns
    -------
    list of tuple
        Torn ``("get", instance, output)`` nodes, in the loop's node order.
    """
    torn: set[tuple] = set()
    while True:
        cycle = _cycle(_subgraph(graph, nodes, torn))
        if cycle is None:
            break
        torn.add(max((n for n in cycle if n[0] == "get"), key=preference))
    for node in [n for n in nodes if n in torn][::-1]:
        torn.discard(node)
        if _cycle(_subgraph(graph, nodes, torn)) is not None:
            torn.add(node)
    return [n for n in nodes if n in torn]


def _reachable(graph: Mapping[tuple, list], start) -> set[tuple]:
    """Nodes reachable from ``start`` (included) along the edges of ``graph``."""
    seen = set(start)
    todo = list(seen)
    while todo:
        for nxt in graph.get(todo.pop(), ()):
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


def block(graph: Mapping[tuple, list], loop: Sequence[tuple], others: Sequence[Sequence[tuple]],
          torn: Sequence[tuple]) -> tuple[list[tuple], list[tuple]]:
    """The exchanges solved together with a loop, and the outputs torn among them.

    Besides the loop itself, the block takes every exchange that depends on
    the loop and leads to an input of an instance whose outputs are in the
    loop (a plant output declared to depend on the torque, feeding a
    controller input that the torque does not depend on). Left outside, that
    input would be set after the instance's outputs were read, and an FMU
    that recomputes its outputs on any new input would compute them twice
    per step. Such an output is torn too: read before the pass with the
    others, so its input is set before the instance is read. A block that
    would take in another loop stays the loop alone.

    Parameters
    ----------
    graph : dict
        The port graph.
    loop : sequence of tuple
        The nodes of one strongly connected component.
    others : sequence of sequence of tuple
        The other loops' nodes.
    torn : sequence of tuple
        The loop's torn outputs (:func:`tear`).

    Returns
    -------
    (nodes, torn) : (list of tuple, list of tuple)
        In graph order.
    """
    members = set(loop)
    reverse: dict[tuple, list] = {}
    for node, succ in graph.items():
        for nxt in succ:
            reverse.setdefault(nxt, []).append(node)
    instances = {inst for kind, inst, _ in loop if kind == "get"}
    targets = [n for n in graph if n[0] == "set" and n[1] in instances and n not in members]
    extra = (_reachable(graph, members) - members) & _reachable(reverse, targets)
    if any(n in extra for other in others for n in other):
        extra = set()
    nodes = [n for n in graph if n in members or n in extra]
    inside = members | extra
    more = {n for n in extra if n[0] == "get" and any(p in inside for p in reverse.get(n, ()))}
    torn = set(torn) | more
    return nodes, [n for n in nodes if n in torn]


# ------------------------------------------------------------------- solving
class LoopSolver:
    """Solves one torn loop at each call, with prepared FMI calls only.

    Used as an op of the master's plan: ``solver(a, b, c, d)``
    (the arguments are ignored) runs the solve and returns 0 (OK), raises the
    status of a failing FMI call as the plan's other ops do, or raises
    :class:`_LoopFailed`.

    Parameters
    ----------
    name : str
        The loop, as :func:`describe` writes it.
    pass_ops : tuple
        The plan's ops of one pass: every exchange of the loop but the reads
        of the torn outputs, in topological order of the torn loop.
    read_ops : tuple
        The ops reading the torn outputs into the bus.
    torn : sequence of (numpy.ndarray, numpy.ndarray)
        Per type group: the bus array and the indices of its torn entries;
        the Real group, if any, first.
    real_count : int
        How many torn values are Real (Newton needs all of them to be).
    run_ops : callable
        ``run_ops(ops)`` executes ops as the stepping loop does.
    tolerance : float
    max_iterations : int
    method : {"auto", "fixed-point", "newton"}
    torn_names : sequence of str
        The torn outputs as ``instance.variable``, for reports.
    ports : int
        Ports of the loop (its strongly connected component), for reports.
    """

    def __init__(self, name: str, pass_ops: tuple, read_ops: tuple,
                 torn: Sequence[tuple[np.ndarray, np.ndarray]], real_count: int,
                 run_ops: Callable, tolerance: float = DEFAULT_TOLERANCE,
                 max_iterations: int = DEFAULT_MAX_ITERATIONS, method: str = AUTO,
                 torn_names: Sequence[str] = (), ports: int = 0):
        self.name = name
        self.torn_names, self.ports = list(torn_names), ports
        self.pass_ops, self.read_ops = pass_ops, read_ops
        # a run of consecutive bus entries is read as a slice (a view, no copy)
        self.torn = tuple((values, slice(int(idx[0]), int(idx[-1]) + 1)
                           if np.array_equal(idx, np.arange(idx[0], idx[-1] + 1)) else idx)
                          for values, idx in torn)
        self.size = sum(len(idx) for _, idx in torn)
        self.real_count = real_count
        self.run_ops = run_ops
        self.tolerance, self.max_iterations, self.method = tolerance, max_iterations, method
        #: passes of the last solve and of all solves, for the cost report
        self.last_passes = 0
        self.total_passes = 0
        self.solves = 0

    # the torn values as one float vector, and back into the bus
    def _gather(self) -> np.ndarray:
        if len(self.torn) == 1:
            values, idx = self.torn[0]
            return np.array(values[idx], dtype=float)
        return np.concatenate([np.array(values[idx], dtype=float) for values, idx in self.torn])

    def _scatter(self, x: np.ndarray) -> None:
        start = 0
        for values, idx in self.torn:
            stop = start + len(values[idx])
            values[idx] = x[start:stop]
            start = stop

    def _evaluate(self, x: np.ndarray | None) -> np.ndarray:
        """``G(x)``: set ``x`` (None: keep the bus), one pass, read the torn outputs."""
        if x is not None:
            self._scatter(x)
        self.run_ops(self.pass_ops)
        self.run_ops(self.read_ops)
        self.last_passes += 1
        return self._gather()

    def _residual(self, x: np.ndarray, gx: np.ndarray) -> float:
        if np.array_equal(x, gx):  # the common case of a loop that is only declared
            return 0.0
        scale = np.maximum(1.0, np.abs(gx))
        with np.errstate(invalid="ignore"):
            worst = float(np.max(np.abs(gx - x) / scale))
        return worst if math.isfinite(worst) else math.inf

    def __call__(self, *_ignored) -> int:
        self.solves += 1
        self.last_passes = 0
        try:
            self.run_ops(self.read_ops)
            x = self._gather()
            if self.method == NEWTON and self.real_count == self.size:
                self._newton(x)
            else:
                self._fixed_point(x)
        finally:
            self.total_passes += self.last_passes
        return 0

    def _fixed_point(self, x: np.ndarray) -> None:
        best, best_residual = x, math.inf
        previous = math.inf
        while self.last_passes < self.max_iterations:
            gx = self._evaluate(None)
            residual = self._residual(x, gx)
            if residual <= self.tolerance:
                return
            if residual < best_residual:
                best, best_residual = x, residual
            stalled = self.last_passes >= 2 and residual > 0.5 * previous
            if stalled and self.method == AUTO and self.real_count == self.size:
                self._newton(best)
                return
            previous = residual
            x = gx
        raise _LoopFailed(self.name, residual, self.last_passes, FIXED_POINT)

    def _newton(self, x: np.ndarray) -> None:
        """Newton on ``F(x) = G(x) - x`` from ``x``; returns once converged."""
        gx = self._evaluate(x)
        f = gx - x
        residual = self._residual(x, gx)
        while residual > self.tolerance:
            if self.last_passes + self.size + 1 > self.max_iterations:
                raise _LoopFailed(self.name, residual, self.last_passes, NEWTON)
            jac = np.empty((self.size, self.size))
            for j in range(self.size):
                h = 1e-7 * max(1.0, abs(x[j]))
                probe = x.copy()
                probe[j] += h
                jac[:, j] = (self._evaluate(probe) - probe - f) / h
            # A loop gain within 1e-6 of one has no solution or infinitely many, and a
            # forward difference (error ~1e-9 |G|) cannot tell which: refuse rather
            # than step to wherever the rounding points.
            if not np.all(np.isfinite(jac)) or np.linalg.svd(jac, compute_uv=False)[-1] < _SINGULAR:
                self._evaluate(x)  # leave the loop's inputs at the best point
                raise _LoopFailed(self.name, residual, self.last_passes, NEWTON + ", singular Jacobian")
            step = np.linalg.solve(jac, -f)
            # halve the step until |F| decreases (at most 10 times)
            for _ in range(10):
                trial = x + step
                g_trial = self._evaluate(trial)
                r_trial = self._residual(trial, g_trial)
                if r_trial < residual or r_trial <= self.tolerance:
                    break
                step = 0.5 * step
                if self.last_passes >= self.max_iterations:
                    break
            if not r_trial < residual:
                self._evaluate(x)
                raise _LoopFailed(self.name, residual, self.last_passes, NEWTON)
            x, gx, residual = trial, g_trial, r_trial
            f = gx - x
