"""The order of the exchanges: port graph, Gauss-Seidel and Jacobi batches.

Nodes are ports, ``("get", instance, output)`` and ``("set", instance,
input)``; edges run along the connections and, inside an FMU, from an input to
the outputs that depend on it directly (its ModelStructure). A cycle is an
algebraic loop (:mod:`cosim.engine.loops` finds, tears and solves them; with
loop solving off it is reported by name, :class:`AlgebraicLoopError`). The
graph is cut into batches of one FMI call each (one instance, one type
group): in topological order for Gauss-Seidel, each loop as one block, all
gets then all sets for Jacobi.
"""
from __future__ import annotations

import collections
from typing import TYPE_CHECKING, Mapping, Sequence

from .errors import AlgebraicLoopError
from .loops import _cycle
from .system import _GROUPS, Connection

if TYPE_CHECKING:
    from .instance import Instance

GAUSS_SEIDEL = "gauss-seidel"
JACOBI = "jacobi"
_ALGORITHMS = (GAUSS_SEIDEL, JACOBI)


def _port_graph(instances: Mapping[str, Instance], connections: Sequence[Connection]):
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


def _check_loops(graph: Mapping[tuple, list]) -> None:
    """Raise :class:`AlgebraicLoopError` naming the first loop found."""
    cycle = _cycle(graph)
    if cycle is not None:
        raise AlgebraicLoopError([f"{inst}.{var}" for _, inst, var in cycle])


def _batches_in_order(graph: Mapping[tuple, list], instances: Mapping[str, Instance],
                      group_of, loops: Sequence[tuple[list, list]] = ()) -> list[tuple]:
    """Topological order of ``graph`` grouped into FMI calls.

    Kahn's algorithm that emits, at each round, all ready nodes of one
    (kind, instance, type group) as a single batch. Sets are preferred over
    gets, which delays reading an instance until its inputs are set and so
    merges its outputs into fewer calls.

    Parameters
    ----------
    graph : dict
        The port graph; acyclic unless its cycles are all inside ``loops``.
    loops : sequence of (nodes, torn)
        The blocks of the algebraic loops and their torn outputs
        (:func:`cosim.engine.loops.block`). Each is ordered as one unit,
        once everything it depends on is done.

    Returns
    -------
    list of tuples
        ``(kind, instance, group, [variable, ...])`` with kind ``"get"`` or
        ``"set"``, and for each loop ``("loop", k, torn_batches, batches)``:
        ``batches`` is one pass through loop ``k`` without the reads of its
        torn outputs, ``torn_batches`` those reads, both in this form.
    """
    rank = {name: i for i, name in enumerate(instances)}
    block_of = {node: k for k, (nodes, _) in enumerate(loops) for node in nodes}
    # the condensed graph: a loop is one vertex ("loop", k)
    def vertex(node):
        k = block_of.get(node)
        return node if k is None else ("loop", k)

    indegree: dict[tuple, int] = {}
    for node in graph:
        indegree.setdefault(vertex(node), 0)
    for node, succ in graph.items():
        for nxt in succ:
            if vertex(nxt) != vertex(node):
                indegree[vertex(nxt)] += 1
    members: dict[tuple, list] = collections.defaultdict(list)
    for node in graph:
        members[vertex(node)].append(node)
    ready = {v for v, d in indegree.items() if d == 0}

    def priority(v):
        # a loop waits until nothing else is ready: an input outside the loop set
        # after the loop has read its instance's outputs would make it compute twice
        if v[0] == "loop":
            nodes = loops[v[1]][0]
            return (3, min(rank[n[1]] for n in nodes), v[1])
        kind, inst, var = v
        return (0 if kind == "set" else 2, rank[inst], _GROUPS.index(group_of(inst, var)))

    batches = []
    while ready:
        first = min(ready, key=priority)
        if first[0] == "loop":
            nodes, torn = loops[first[1]]
            torn_set = set(torn)
            inner = {n: [m for m in graph[n] if m in block_of and block_of[m] == first[1]
                         and m not in torn_set]
                     for n in nodes if n not in torn_set}
            torn_graph = {n: [] for n in torn}
            batches.append(("loop", first[1], _batches_in_order(torn_graph, instances, group_of),
                            _batches_in_order(inner, instances, group_of)))
            batch_vertices = [first]
        else:
            kind, inst, var = first
            group = group_of(inst, var)
            batch_vertices = sorted((v for v in ready if v[0] == kind and v[1] == inst
                                     and group_of(v[1], v[2]) == group),
                                    key=lambda v: instances[inst].order[v[2]])
            batches.append((kind, inst, group, [v[2] for v in batch_vertices]))
        for v in batch_vertices:
            ready.discard(v)
            for node in members[v]:
                for nxt in graph[node]:
                    w = vertex(nxt)
                    if w == v:
                        continue
                    indegree[w] -= 1
                    if indegree[w] == 0:
                        ready.add(w)
    return batches


def _jacobi_batches(graph: Mapping[tuple, list], instances: Mapping[str, Instance],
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
