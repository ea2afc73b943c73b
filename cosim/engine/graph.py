"""The order of the exchanges: port graph, algebraic loops, Gauss-Seidel and Jacobi batches.

Nodes are ports, ``("get", instance, output)`` and ``("set", instance,
input)``; edges run along the connections and, inside an FMU, from an input to
the outputs that depend on it directly (its ModelStructure). A cycle is an
algebraic loop, reported by name (:class:`AlgebraicLoopError`). The acyclic
graph is cut into batches of one FMI call each (one instance, one type
group): in topological order for Gauss-Seidel, all gets then all sets for
Jacobi.
"""
from __future__ import annotations

import collections
from typing import TYPE_CHECKING, Mapping, Sequence

from .errors import AlgebraicLoopError
from .system import _GROUPS, Connection

if TYPE_CHECKING:
    from .instance import _Instance

GAUSS_SEIDEL = "gauss-seidel"
JACOBI = "jacobi"
_ALGORITHMS = (GAUSS_SEIDEL, JACOBI)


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
