"""What is co-simulated: a :class:`System` of FMU instances, parameters and :class:`Connection` s.

Also the rules its names and connections follow: ``instance.variable`` names
(:func:`split_name`), the FMI type groups values travel in, and the checks of
each connection's causalities and types and that no input is driven twice.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Iterable, Mapping, NamedTuple, Sequence

from .errors import ConnectionSpecError, UnknownVariableError

if TYPE_CHECKING:
    from .instance import Instance

# Enumerations travel through fmi2Get/SetInteger, so they share the group.
_GROUP_OF_TYPE = {"Real": "Real", "Integer": "Integer",
                  "Enumeration": "Integer", "Boolean": "Boolean"}
_GROUPS = ("Real", "Integer", "Boolean")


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


def connection_problems(variable, connections: Sequence[Connection]):
    """Every fault of ``connections``, in order: ``(error class, message)`` pairs.

    Parameters
    ----------
    variable : callable
        ``variable(instance, name)`` -> the model variable (with ``causality``
        and ``type``); raises :class:`UnknownVariableError` for a name that
        does not exist (an unknown instance included).
    connections : sequence of Connection

    Yields
    ------
    (type, str)
        :class:`UnknownVariableError` for a name that does not exist,
        :class:`ConnectionSpecError` for a wrong causality or type, a linear
        transformation of non-Real values or an input driven twice.
    """
    driven: dict[tuple[str, str], Connection] = {}
    for c in connections:
        ends = []
        for inst, var in ((c.src_inst, c.src_var), (c.dst_inst, c.dst_var)):
            try:
                ends.append(variable(inst, var))
            except UnknownVariableError as exc:
                yield UnknownVariableError, f"connection {_fmt(c)}: {exc}"
        yield from _end_problems(c, ends)
        key = (c.dst_inst, c.dst_var)
        if key in driven:
            yield ConnectionSpecError, (f"input '{c.dst_inst}.{c.dst_var}' is driven by both "
                                        f"{_fmt(driven[key])} and {_fmt(c)}")
        driven.setdefault(key, c)


def _end_problems(c: Connection, ends: list):
    """The faults of one connection whose ends are the variables ``ends`` (none when one is unknown)."""
    if len(ends) < 2:
        return
    src, dst = ends
    if src.causality != "output":
        yield ConnectionSpecError, (f"connection {_fmt(c)}: '{c.src_inst}.{c.src_var}' "
                                    f"is not an output (causality {src.causality})")
    if dst.causality != "input":
        yield ConnectionSpecError, (f"connection {_fmt(c)}: '{c.dst_inst}.{c.dst_var}' "
                                    f"is not an input (causality {dst.causality})")
    gs, gd = _GROUP_OF_TYPE.get(src.type), _GROUP_OF_TYPE.get(dst.type)
    if gs is None or gs != gd:
        yield ConnectionSpecError, (f"connection {_fmt(c)}: types {src.type} -> {dst.type} "
                                    "are not compatible")
    elif gs != "Real" and (c.factor != 1.0 or c.offset != 0.0):
        yield ConnectionSpecError, (f"connection {_fmt(c)}: a linear transformation "
                                    "needs Real variables")


def _validate_connections(instances: Mapping[str, Instance],
                          connections: Sequence[Connection]) -> None:
    """Check names, causalities, types and that no input is driven twice; raise the first fault."""
    def variable(inst, var):
        if inst not in instances:
            raise UnknownVariableError(f"unknown instance '{inst}'")
        return instances[inst].variable(var)

    for error, message in connection_problems(variable, connections):
        raise error(message)


def _fmt(c: Connection) -> str:
    return f"{c.src_inst}.{c.src_var} -> {c.dst_inst}.{c.dst_var}"
