"""What the checks need to know of an FMU, read by fmpy's model-description reader.

Everything the checks do is inferred from here (inputs, outputs, their
dependencies, the default experiment, capability flags), so third-party
FMUs are checked the same way. An FMI 3.0 array is listed as its elements
``q[1]``, ``q[2]`` (:mod:`cosim.fmi.naming`), as the engine's instances
name them.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional

from ...engine.instance3 import elements_of
from ...fmi.naming import TYPE_GROUP

#: Boolean parameters flipped, at most, for the dependency check.
MAX_SWITCHES = 4


@dataclass
class Var:
    """A scalar variable (an FMI 3.0 array's element) as the model description declares it.

    ``type`` is the type group (``Real``, ``Integer``, ``Enumeration`` in
    FMI 2.0, ``Boolean``, ``String``); ``vr`` the FMI value reference (of
    the whole array for an FMI 3.0 element, which is value ``offset`` of
    the ``size`` values of its variable of FMI 3.0 type ``fmi3_type``).
    """

    name: str
    vr: int
    type: str
    causality: str
    variability: str
    start: object = None
    min: Optional[float] = None
    max: Optional[float] = None
    unit: Optional[str] = None
    offset: int = 0
    size: int = 1
    fmi3_type: Optional[str] = None


@dataclass
class Info:
    """What the checks need from a model description.

    Attributes
    ----------
    dependencies : dict of str to list of str or None
        Output name -> names of the inputs it is declared to depend on;
        None where the attribute is missing (FMI: depends on everything).
    fmi : int
        The FMI version (2 or 3).
    """

    model_name: str
    guid: str
    model_identifier: Optional[str]
    variables: List[Var]
    dependencies: Dict[str, Optional[List[str]]]
    start_time: float
    step_size: float
    can_get_set_state: bool
    can_serialize: bool
    units_defined: List[str]
    real_units: Dict[str, Optional[str]]
    fmi: int = 2

    @property
    def inputs(self) -> List[Var]:
        return [v for v in self.variables if v.causality == "input" and v.type != "String"]

    @property
    def outputs(self) -> List[Var]:
        return [v for v in self.variables if v.causality == "output" and v.type != "String"]

    @property
    def switches(self) -> List[Var]:
        """Boolean parameters a run can be configured with."""
        return [v for v in self.variables if v.causality == "parameter" and v.type == "Boolean"
                and v.variability in ("fixed", "tunable")][:MAX_SWITCHES]

    def var(self, name: str) -> Var:
        return next(v for v in self.variables if v.name == name)


def _number(text, kind):
    if text is None:
        return None
    if kind == "Real":
        return float(text)
    if kind == "Integer" or kind == "Enumeration":
        return int(text)
    if kind == "Boolean":
        return text in ("true", "1")
    return text


def _unit(v) -> Optional[str]:
    return v.unit or (v.declaredType.unit if v.declaredType is not None else None)


def _variables2(md):
    """Var per FMI 2.0 scalar variable, and scalar names per model variable."""
    out = []
    for v in md.modelVariables:
        var = Var(v.name, v.valueReference, v.type, v.causality, v.variability, _number(v.start, v.type),
                  _number(v.min, v.type), _number(v.max, v.type))
        if v.type == "Real":
            var.unit = _unit(v)
        out.append(var)
    return out, lambda v: [v.name]


def _variables3(md):
    """Var per element of the FMI 3.0 variables, and element names per model variable."""
    out, names = [], {}
    sizes: Dict[int, int] = {}
    elements = elements_of(md)
    for e in elements:
        sizes[e.variable.valueReference] = sizes.get(e.variable.valueReference, 0) + 1
    for e in elements:
        v = e.variable
        kind = TYPE_GROUP.get(v.type) or v.type
        var = Var(e.name, v.valueReference, kind, e.causality, e.variability, e.start, _number(v.min, kind),
                  _number(v.max, kind), offset=e.offset, size=sizes[v.valueReference], fmi3_type=v.type)
        if kind == "Real":
            var.unit = _unit(v)
        out.append(var)
        names.setdefault(v.valueReference, []).append(e.name)
    return out, lambda v: names.get(v.valueReference, [])


def read_info(path) -> Info:
    """What the checks need from an FMU's model description (:func:`fmpy.read_model_description`).

    Parameters
    ----------
    path : path-like
        The ``.fmu`` file.

    Returns
    -------
    Info

    Raises
    ------
    ValueError
        If the file is not an FMI 2.0 or 3.0 FMU with a readable model description.
    """
    from fmpy import read_model_description

    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises whatever its zip and XML readers raise
        raise ValueError(f"cannot read modelDescription.xml: {exc}") from None
    version = str(md.fmiVersion)
    if version != "2.0" and not version.startswith("3."):
        raise ValueError(f"fmiVersion is {version!r}; only FMI 2.0 and 3.0 are checked")
    fmi = 3 if version.startswith("3.") else 2
    variables, names_of = (_variables3 if fmi == 3 else _variables2)(md)
    deps: Dict[str, Optional[List[str]]] = {}
    for unknown in md.outputs:
        on = None if unknown.dependencies is None else [n for d in unknown.dependencies for n in names_of(d)]
        for name in names_of(unknown.variable):
            deps[name] = on
    exp = md.defaultExperiment
    start = float(exp.startTime) if exp is not None and exp.startTime is not None else 0.0
    step = float(exp.stepSize) if exp is not None and exp.stepSize is not None else 0.0
    if not step > 0.0:
        stop = float(exp.stopTime) if exp is not None and exp.stopTime is not None else 0.0
        step = (stop - start) / 1000.0 if stop > start else 1e-3
    cs = md.coSimulation
    return Info(md.modelName or "", md.guid or "", cs.modelIdentifier if cs is not None else None, variables,
                deps, start, step, bool(cs is not None and cs.canGetAndSetFMUstate),
                bool(cs is not None and cs.canSerializeFMUstate), [u.name for u in md.unitDefinitions],
                {v.name: v.unit for v in variables if v.type == "Real"}, fmi=fmi)
