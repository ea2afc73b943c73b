"""FMI names the whole project shares: platform folders, types, array elements.

One place for what every layer spells the same way: the FMU builders, the
FMUs' own FMI layers (this module is bundled in every FMU, so it imports only
the standard library), the engine's instances, the compliance checks and the
C hosts' callers.

* **Platform folders.** FMI 2.0 calls the binary folder of 64-bit Linux
  ``linux64``, FMI 3.0 ``x86_64-linux``; :func:`binary_path` gives the path
  of a model's shared library inside an FMU of either version.
* **Types.** An FMI 2.0 variable is of one of four type groups (``Real``,
  ``Integer``, ``Boolean``, ``String``); FMI 3.0 has a dozen types.
  :data:`FMI3_TYPE` says which FMI 3.0 type the project's FMUs declare for
  a group, :data:`TYPE_GROUP` which group any FMI 3.0 type exchanges as
  (None where it has none: Binary, Clock).
* **Array elements.** The master, the SSP files and the FMI 2.0 FMUs name an
  element of an array ``q`` as ``q[1]``, ``q[2]`` (indices from 1, row-major,
  ``A[1,2]`` for several dimensions); :func:`element_name`,
  :func:`element_names` and :func:`split_element` write and read that.
* **FMI 3.0 layout.** A model declares scalars (FMI 2.0 has nothing else);
  :func:`layout` groups the runs ``x[1]``, ..., ``x[n]`` of one kind into the
  FMI 3.0 arrays :class:`Port`, with value reference 0 the independent
  variable ``time``: the one layout the FMI 3.0 FMUs, their modelDescription
  and every reader of them share.
"""
from __future__ import annotations

import re
from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

#: FMI version -> the binary folder of 64-bit Linux in an FMU of that version.
PLATFORM_FOLDER: Dict[int, str] = {2: "linux64", 3: "x86_64-linux"}

#: File name ending of a shared library on this platform.
SHARED_LIBRARY_SUFFIX = ".so"


def platform_folder(fmi: int) -> str:
    """The binary folder name of 64-bit Linux for FMI version ``fmi`` (2 or 3)."""
    try:
        return PLATFORM_FOLDER[int(fmi)]
    except (KeyError, ValueError, TypeError):
        raise ValueError(f"FMI version {fmi!r} is not one of {sorted(PLATFORM_FOLDER)}") from None


def binary_path(fmi: int, model_identifier: str, suffix: str = "") -> str:
    """Path of a model's shared library inside an FMU: ``binaries/linux64/<id><suffix>.so``.

    ``suffix`` names a library beside the model's own (``"_pythonfmu"``, the
    core that the project's front binary loads).
    """
    return f"binaries/{platform_folder(fmi)}/{model_identifier}{suffix}{SHARED_LIBRARY_SUFFIX}"


#: FMI 2.0 type group -> the FMI 3.0 type the project's FMUs declare for it.
FMI3_TYPE: Dict[str, str] = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}

#: FMI 3.0 type -> the FMI 2.0 type group its values are exchanged as (None: not exchangeable).
TYPE_GROUP: Dict[str, Optional[str]] = {
    "Float64": "Real", "Float32": "Real",
    "Int8": "Integer", "UInt8": "Integer", "Int16": "Integer", "UInt16": "Integer",
    "Int32": "Integer", "UInt32": "Integer", "Int64": "Integer", "UInt64": "Integer",
    "Enumeration": "Integer", "Boolean": "Boolean", "String": "String",
    "Binary": None, "Clock": None,
}

_ELEMENT = re.compile(r"^(?P<base>.+)\[(?P<index>[0-9]+(?:,[0-9]+)*)\]$")


def element_name(base: str, index: Sequence[int]) -> str:
    """``base[i]`` or ``base[i,j]``: the name of an array element (indices from 1)."""
    return f"{base}[{','.join(str(int(i)) for i in index)}]"


def element_index(dimensions: Sequence[int], k: int) -> Tuple[int, ...]:
    """The indices (from 1) of the ``k``-th element (from 0) of an array, row-major."""
    index: List[int] = []
    for d in reversed(dimensions):
        index.append(k % d + 1)
        k //= d
    return tuple(reversed(index))


def element_names(base: str, dimensions: Sequence[int]) -> List[str]:
    """Every element name of the array ``base`` of shape ``dimensions``, row-major.

    An empty ``dimensions`` is a scalar: ``[base]``.
    """
    if not dimensions:
        return [base]
    n = 1
    for d in dimensions:
        n *= int(d)
    return [element_name(base, element_index(dimensions, k)) for k in range(n)]


def split_element(name: str) -> Optional[Tuple[str, Tuple[int, ...]]]:
    """``("q", (1,))`` for ``"q[1]"``, ``("A", (1, 2))`` for ``"A[1,2]"``; None for a plain name."""
    match = _ELEMENT.match(name)
    if match is None:
        return None
    return match["base"], tuple(int(i) for i in match["index"].split(","))


class Port(NamedTuple):
    """One FMI 3.0 variable of a model: one of its scalars, or a run of them as an array.

    Attributes
    ----------
    name : str
        FMI 3.0 name (``"q"`` for the array of ``q[1]``, ``q[2]``).
    value_reference : int
    type : str
        FMI 3.0 type (:data:`FMI3_TYPE` of the scalars' type group).
    scalars : tuple of int
        Indices of the elements in the model's table of scalars, element
        order; empty for ``time``.
    dimension : int or None
        Array size, None for a scalar.
    """

    name: str
    value_reference: int
    type: str
    scalars: Tuple[int, ...]
    dimension: Optional[int]

    def element_names(self) -> List[str]:
        """The scalar names of the port's elements (``q[1]``, ``q[2]``; ``[name]`` for a scalar)."""
        return element_names(self.name, () if self.dimension is None else (self.dimension,))


_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
# the per-element tail of a description ("link angle, joint 2"), which an array's description drops
_ELEMENT_SUFFIX = re.compile(r", (joint|element|weight) [0-9]+$")


def _same_kind(a, b) -> bool:
    return (a.causality, a.type, a.variability, a.unit, a.min, a.max, a.strict_min) == \
           (b.causality, b.type, b.variability, b.unit, b.min, b.max, b.strict_min)


def _first_element(name: str) -> Optional[str]:
    """The base ``x`` of ``x[1]`` (one index, an identifier base); None for any other name."""
    split = split_element(name)
    if split is None or split[1] != (1,) or not _IDENTIFIER.match(split[0]):
        return None
    return split[0]


def layout(variables: Sequence, arrays: bool = True) -> List[Port]:
    """The FMI 3.0 variables of a table of scalars, ``time`` first.

    Parameters
    ----------
    variables : sequence
        The scalars in value-reference order, each with the attributes
        ``name``, ``type`` (a type group), ``causality``, ``variability``,
        ``unit``, ``min``, ``max`` and ``strict_min``
        (:class:`cosim.fmi.adapter.Variable`).
    arrays : bool, default True
        False: every scalar is a scalar port under its own name (``x[1]``,
        valid in the structured naming convention), for hosts without FMI 3.0
        arrays (``flexcosim build --fmi 3 --scalar-ports``).

    Returns
    -------
    list of Port
        A run ``x[1]``, ``x[2]``, ..., ``x[n]`` (consecutive in the table,
        indices from 1 without gap, all of one kind) is the array ``x``; any
        other variable keeps its name and is a scalar. The same table always
        gives the same layout, so value references are stable across builds.
    """
    ports = [Port("time", 0, "Float64", (), None)]
    i, variables = 0, list(variables)
    while i < len(variables):
        base = _first_element(variables[i].name) if arrays else None
        if base is not None:
            j = i + 1
            while j < len(variables) and variables[j].name == element_name(base, (j - i + 1,)) \
                    and _same_kind(variables[i], variables[j]):
                j += 1
            ports.append(Port(base, len(ports), FMI3_TYPE[variables[i].type], tuple(range(i, j)), j - i))
            i = j
        else:
            ports.append(Port(variables[i].name, len(ports), FMI3_TYPE[variables[i].type], (i,), None))
            i += 1
    names = [p.name for p in ports]
    if len(set(names)) != len(names):
        raise ValueError(f"the FMI 3.0 names of the table are not unique: {sorted(names)}")
    return ports


def port_description(variables: Sequence, port: Port) -> str:
    """A port's description: its first element's, without the per-element tail (``", joint 2"``)."""
    if not port.scalars:
        return "Simulation time"
    text = variables[port.scalars[0]].description or ""
    return _ELEMENT_SUFFIX.sub("", text) if port.dimension is not None else text


__all__ = ["PLATFORM_FOLDER", "SHARED_LIBRARY_SUFFIX", "platform_folder", "binary_path", "FMI3_TYPE",
           "TYPE_GROUP", "element_name", "element_index", "element_names", "split_element", "Port", "layout",
           "port_description"]
