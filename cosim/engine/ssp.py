"""Write and read SSP 1.0 archives (System Structure and Parameterization).

An archive written by :func:`write_ssp` contains

- ``SystemStructure.ssd``: one ``ssd:System`` with a ``ssd:Component`` per
  instance (``source="resources/<ModelIdentifier>.fmu"``), typed
  ``ssd:Connectors`` for every input and output of each FMU and for every
  bound parameter, the ``ssd:Connections``, and a ``ssd:DefaultExperiment``;
- ``resources/<ModelIdentifier>.fmu``: each distinct FMU once;
- ``resources/<instance>.ssv``: an ``ssv:ParameterSet`` per instance with
  parameter values, referenced from the component's ``ssd:ParameterBindings``
  (bare variable names, as SSP intends for component-level bindings).

SSP 1.0 has no communication step in ``DefaultExperiment``; the step is kept
in an annotation of type :data:`EXPERIMENT_ANNOTATION` (tools that do not know
it ignore it, as the standard requires). With a step, the root system also
carries OpenModelica's annotation (:data:`OMS_ANNOTATION`): a fixed-step
master at that step, without which OMSimulator's command line refuses the file.

:func:`read_ssp` parses with fmpy's reader (``fmpy.ssp.ssd.read_ssd``, which
validates against the SSP 1.0 schemas) and returns a
:class:`cosim.engine.System` that :func:`cosim.engine.simulate` runs.
Parameter values come from every ``ParameterBinding`` (inline
``ssd:ParameterValues`` and referenced ``.ssv`` files, with ``prefix`` and
referenced ``.ssm`` parameter mappings). Bindings are applied from the deepest
element up to the root and in document order within an element, so a
system-level value overrides a component-level one and a later binding
overrides an earlier one. Units are not converted (values are taken as given).
Annotations are ignored, except the step: that of :data:`EXPERIMENT_ANNOTATION`
or, failing it, that of OMSimulator's fixed-step master.
"""

from __future__ import annotations

import os
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence
from xml.etree import ElementTree as ET

from fmpy.ssp import ssd as fmpy_ssd

from ..fmi.atomic import replaced
from .fmufile import read_description, why_not_an_fmu
from .errors import UnknownVariableError
from .system import Connection, System, connection_problems, split_name

__all__ = ["Experiment", "SSPError", "read_ssp", "write_ssp", "unconnected_inputs", "EXPERIMENT_ANNOTATION", "OMS_ANNOTATION"]

NS_SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
NS_SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
NS_SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
NS_SSB = "http://ssp-standard.org/SSP1/SystemStructureSignalDictionary"
_PREFIXES = {"ssd": NS_SSD, "ssc": NS_SSC, "ssv": NS_SSV, "ssb": NS_SSB}

#: Annotation type that carries the communication step of the experiment.
EXPERIMENT_ANNOTATION = "org.flexjoint-cosim.experiment"
#: OpenModelica's annotation type, and the namespace of its content.
OMS_ANNOTATION = "org.openmodelica"
NS_OMS = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
#: The relative tolerance written for OMSimulator's master (it steps FMUs with
#: a fixed step; the value is only carried along).
OMS_RELATIVE_TOLERANCE = "0.0001"

_FMU_TYPE = "application/x-fmu-sharedlibrary"

for _prefix, _uri in _PREFIXES.items():
    ET.register_namespace(_prefix, _uri)


class SSPError(ValueError):
    """The SSP archive is malformed or uses a feature that is not supported.

    Attributes
    ----------
    problems : list of str
        One line per fault found (a single one for most errors; every fault
        of the connections and connectors when :func:`read_ssp` checks them).
    """

    def __init__(self, message: str, problems: Sequence[str] | None = None):
        super().__init__(message)
        self.problems = list(problems) if problems else [message]


@dataclass
class Experiment:
    """Default experiment of an SSP file (``None`` where not given).

    Attributes
    ----------
    start_time : float or None
    stop_time : float or None
    step_size : float or None
        From the :data:`EXPERIMENT_ANNOTATION` annotation, if present.
    """

    start_time: float | None = None
    stop_time: float | None = None
    step_size: float | None = None


# --------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------

def _q(prefix: str, tag: str) -> str:
    return f"{{{_PREFIXES[prefix]}}}{tag}"


def _sub(parent: ET.Element, prefix: str, tag: str, **attrib: str) -> ET.Element:
    return ET.SubElement(parent, _q(prefix, tag), {k: v for k, v in attrib.items() if v is not None})


def _literal(fmi_type: str, value: Any) -> str:
    """SSP/XML literal of a parameter value of FMI type ``fmi_type``."""
    if fmi_type == "Real":
        return repr(float(value))  # shortest string that round-trips exactly
    if fmi_type in ("Integer", "Enumeration"):
        if isinstance(value, float) and not value.is_integer():
            raise ValueError(f"{value!r} is not an integer")
        return str(int(value))
    if fmi_type == "Boolean":
        if isinstance(value, str):
            return "true" if value.strip().lower() in ("true", "1") else "false"
        return "true" if value else "false"
    return str(value)


def _connector(parent: ET.Element, variable, kind: str) -> None:
    """A typed ``ssd:Connector`` for an FMU variable."""
    con = _sub(parent, "ssd", "Connector", name=variable.name, kind=kind)
    if variable.type == "Real":
        _sub(con, "ssc", "Real", unit=getattr(variable, "unit", None))
    elif variable.type in ("Integer", "Boolean", "String"):
        _sub(con, "ssc", variable.type)
    elif variable.type == "Enumeration":
        _sub(con, "ssc", "Enumeration", name=variable.declaredType.name
             if getattr(variable, "declaredType", None) is not None else variable.name)


def _oms_annotation(system: ET.Element, step_size: float) -> None:
    """OMSimulator's simulation information on ``system``: a fixed-step master at ``step_size``.

    ``ssd:Annotations`` is the last child of an ``ssd:System`` (SSP 1.0), so
    this is called once everything else is in. OMSimulator reads this content
    by its ``oms:``-prefixed names, so they are written with that prefix,
    declared on ``oms:Annotations`` itself.
    """
    notes = _sub(system, "ssd", "Annotations")
    note = _sub(notes, "ssc", "Annotation", type=OMS_ANNOTATION)
    oms = ET.SubElement(note, "oms:Annotations", {"xmlns:oms": NS_OMS})
    info = ET.SubElement(oms, "oms:SimulationInformation")
    ET.SubElement(info, "oms:FixedStepMaster", {"description": "oms-ma", "stepSize": repr(float(step_size)),
                                                "relativeTolerance": OMS_RELATIVE_TOLERANCE})


def _parameter_set(name: str, values: Mapping[str, tuple[str, Any]]) -> bytes:
    """``ssv:ParameterSet`` document; ``values``: variable -> (FMI type, value)."""
    root = ET.Element(_q("ssv", "ParameterSet"), {"version": "1.0", "name": name})
    params = _sub(root, "ssv", "Parameters")
    for var, (fmi_type, value) in values.items():
        p = _sub(params, "ssv", "Parameter", name=var)
        kind = "Integer" if fmi_type == "Enumeration" else fmi_type
        _sub(p, "ssv", kind, value=_literal(fmi_type, value))
    return _xml_bytes(root)


def _xml_bytes(root: ET.Element) -> bytes:
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def write_ssp(path: str | os.PathLike, components: Mapping[str, str | os.PathLike],
              connections: Iterable[Sequence] = (), parameters: Mapping[str, Any] | None = None,
              name: str = "System", start_time: float = 0.0, stop_time: float | None = None,
              step_size: float | None = None, parameter_set: str = "default",
              array_elements: bool = False) -> Path:
    """Write an SSP 1.0 archive for a set of FMUs.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.ssp`` file to create (overwritten).
    components : dict of str to path
        Instance name -> FMU file.
    connections : iterable of tuple
        ``(src_inst, src_var, dst_inst, dst_var)`` or
        :class:`cosim.engine.Connection` (a non-identity factor/offset becomes
        an ``ssc:LinearTransformation``).
    parameters : dict of str to object, optional
        ``{"instance.variable": value}``, typed from the model descriptions.
    name : str, default "System"
        Name of the SSD and of its system.
    start_time, stop_time : float
        ``ssd:DefaultExperiment`` (stop time omitted when None).
    step_size : float, optional
        Communication step, stored in an annotation of the experiment and in
        OMSimulator's annotation of the root system.
    parameter_set : str, default "default"
        Name of every instance's ``ssv:ParameterSet``. One common name lets
        tools that select parameter sets by name apply all of them at once
        (the Ecos CLI applies component bindings only when given
        ``--parameterSet <name>``).
    array_elements : bool, default False
        Write an element of an FMI 3.0 array ``q`` as the connector ``q[1]``.
        SSP 1.0 connectors are scalars and name variables of the FMU, and
        ``q[1]`` is none of an FMI 3.0 FMU with the array ``q``: only this
        project's master (:func:`read_ssp`) runs such a file, other tools
        refuse it ("Unknown signal"). By default an FMI 3.0 FMU whose
        connectors would be array elements is refused; build it with scalar
        ports (``flexcosim build --fmi 3 --scalar-ports``) instead.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    UnknownVariableError
        A connection or parameter names a variable that does not exist.
    SSPError
        Two different FMU files share a model identifier, or (without
        ``array_elements``) a connector would be an element of an FMI 3.0 array.
    """
    path = Path(path)
    # names and types are all that is needed: do not reject FMUs that fmpy's
    # stricter checks flag; an FMI 3.0 FMU's arrays as their elements q[1], q[2]
    models = _models(components)
    resources = _resource_names(components, models)
    conns = [c if isinstance(c, Connection) else Connection(*c) for c in connections]
    bound = _parameters_by_instance(parameters or {}, models)
    used = _ports_used(conns, models)

    root = ET.Element(_q("ssd", "SystemStructureDescription"), {"version": "1.0", "name": name})
    # ElementTree declares only the namespaces it uses; declare the other SSP
    # ones too, as tools reading prefixed names literally expect them
    for prefix in ("ssv", "ssb"):
        root.set(f"xmlns:{prefix}", _PREFIXES[prefix])
    system = _sub(root, "ssd", "System", name=name)
    elements = _sub(system, "ssd", "Elements")
    for inst, md in models.items():
        comp = _sub(elements, "ssd", "Component", name=inst, type=_FMU_TYPE,
                    source=resources[components[inst]][0])
        variables = {v.name: v for v in md.modelVariables}
        wanted = [v for v in md.modelVariables if v.causality in ("input", "output")
                  or v.name in bound.get(inst, {}) or (inst, v.name) in used]
        if not array_elements:
            _refuse_array_elements(inst, components[inst], wanted)
        if wanted:
            cons = _sub(comp, "ssd", "Connectors")
            for v in wanted:
                kind = v.causality if v.causality in ("input", "output") else "parameter"
                _connector(cons, variables[v.name], kind)
        if bound.get(inst):
            bindings = _sub(comp, "ssd", "ParameterBindings")
            _sub(bindings, "ssd", "ParameterBinding",
                 type="application/x-ssp-parameter-set", source=f"resources/{inst}.ssv")
    if conns:
        connections_el = _sub(system, "ssd", "Connections")
        for c in conns:
            con = _sub(connections_el, "ssd", "Connection", startElement=c.src_inst,
                       startConnector=c.src_var, endElement=c.dst_inst, endConnector=c.dst_var)
            if c.factor != 1.0 or c.offset != 0.0:
                _sub(con, "ssc", "LinearTransformation", factor=repr(float(c.factor)),
                     offset=repr(float(c.offset)))
    if step_size is not None:
        _oms_annotation(system, step_size)
    experiment = _sub(root, "ssd", "DefaultExperiment", startTime=repr(float(start_time)),
                      stopTime=None if stop_time is None else repr(float(stop_time)))
    if step_size is not None:
        notes = _sub(experiment, "ssd", "Annotations")
        note = _sub(notes, "ssc", "Annotation", type=EXPERIMENT_ANNOTATION)
        ET.SubElement(note, "Experiment", {"stepSize": repr(float(step_size))})

    # written aside and renamed: an SSP that could not be written whole is not there at all
    with replaced(path, "wb") as stream, zipfile.ZipFile(stream, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("SystemStructure.ssd", _xml_bytes(root))
        for fmu, (member, _) in resources.items():
            zf.write(fmu, member)
        for inst, values in bound.items():
            if values:
                zf.writestr(f"resources/{inst}.ssv", _parameter_set(parameter_set, values))
    return path


def _refuse_array_elements(inst: str, fmu, variables) -> None:
    """Raise :class:`SSPError` if one of ``variables`` is an element of an FMI 3.0 array."""
    from .instance3 import shape

    arrays = list(dict.fromkeys(v.variable.name for v in variables
                                if getattr(v, "variable", None) is not None and shape(v.variable)))
    if arrays:
        raise SSPError(f"component '{inst}' ({Path(fmu).name}): the FMI 3.0 arrays {', '.join(arrays)} cannot be "
                       "SSP 1.0 connectors (SSP 1.0 has no array connectors, and an element is no variable of the "
                       "FMU); build the FMI 3.0 FMUs with `flexcosim build --fmi 3 --scalar-ports`")


def _resource_names(components, models) -> dict:
    """FMU file -> (archive member, model identifier), each file stored once."""
    names: dict = {}
    taken: dict[str, Any] = {}
    for inst, fmu in components.items():
        if fmu in names:
            continue
        ident = models[inst].coSimulation.modelIdentifier
        if ident in taken and Path(taken[ident]).resolve() != Path(fmu).resolve():
            raise SSPError(f"two different FMUs with model identifier {ident!r}: "
                           f"{taken[ident]} and {fmu}")
        taken[ident] = fmu
        names[fmu] = (f"resources/{ident}.fmu", ident)
    return names


def _parameters_by_instance(parameters: Mapping[str, Any], models) -> dict:
    """``{"inst.var": v}`` -> ``{inst: {var: (FMI type, v)}}``, names checked."""
    out: dict[str, dict[str, tuple[str, Any]]] = {}
    for full, value in parameters.items():
        inst, var = split_name(full, models)
        variables = {v.name: v for v in models[inst].modelVariables}
        if var not in variables:
            raise UnknownVariableError(f"unknown variable '{full}': instance '{inst}' has "
                                       f"no variable '{var}'")
        out.setdefault(inst, {})[var] = (variables[var].type, value)
    return out


def _ports_used(conns: Sequence[Connection], models) -> set[tuple[str, str]]:
    """(instance, variable) of every connection end, names checked."""
    used = set()
    for c in conns:
        for inst, var in ((c.src_inst, c.src_var), (c.dst_inst, c.dst_var)):
            if inst not in models or var not in {v.name for v in models[inst].modelVariables}:
                raise UnknownVariableError(f"connection names unknown variable '{inst}.{var}'")
            used.add((inst, var))
    return used


# --------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------

def read_ssp(path: str | os.PathLike, unzipdir: str | os.PathLike | None = None,
             validate: bool = True) -> tuple[System, Experiment]:
    """Read an SSP 1.0 archive into a :class:`cosim.engine.System`.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.ssp`` file.
    unzipdir : path, optional
        Where to unpack the archive. By default a temporary folder that lives
        as long as the returned system (``system.resources``) and is deleted
        with it.
    validate : bool, default True
        Validate against the SSP 1.0 schemas (fmpy).

    Returns
    -------
    (System, Experiment)
        Components (instance -> unpacked FMU file; instances of nested
        systems are named ``subsystem.component``), connections resolved
        through system connectors, and parameter values from all bindings.

    Raises
    ------
    SSPError
        Unsupported content (non-FMU components, unresolvable connections),
        or connections that cannot run, each fault one line of ``problems``:
        a connection to a connector the SSD does not declare, a connector
        that names no variable of its FMU (for an FMI 3.0 FMU, its scalars
        and array elements ``q[1]`` count), an input with two sources, a
        connection from a variable that is not an output or into one that is
        not an input, or between variables of different types.
    """
    path = Path(path)
    try:
        ssd = fmpy_ssd.read_ssd(str(path), validate=validate)
    except SSPError:
        raise
    except Exception as exc:  # fmpy raises bare Exception on schema errors
        raise SSPError(f"{path.name}: {exc}") from exc

    keep = None
    if unzipdir is None:
        keep = tempfile.TemporaryDirectory(prefix="ssp_")
        unzipdir = keep.name
    unzipdir = Path(unzipdir)
    try:
        with zipfile.ZipFile(path) as zf:
            zf.extractall(unzipdir)
        components: dict[str, str] = {}
        _collect_components(ssd.system, "", unzipdir, components)
        for name, fmu in components.items():
            why = why_not_an_fmu(fmu)
            if why is not None:
                member = Path(os.path.relpath(fmu, unzipdir)).as_posix()
                raise SSPError(f"{path.name}: {member} (component {name}) is not an FMU: {why}")
        problems: list[str] = []
        connections = _resolve_connections(ssd.system, components, _read_transformations(path), problems)
        problems += _fmu_problems(ssd.system, components, connections)
        if problems:
            raise SSPError(f"{path.name}: " + "; ".join(problems),
                           [f"{path.name}: {line}" for line in problems])
        parameters = _collect_parameters(ssd.system, "", path, components)
    except BaseException:
        # the System that would own the unpacked files is never made
        if keep is not None:
            keep.cleanup()
        raise
    system = System(components=components, connections=connections,
                    parameters=parameters, resources=keep)
    return system, _read_experiment(path)


def _child_prefix(prefix: str, name: str) -> str:
    return f"{prefix}{name}."


def _collect_components(system, prefix: str, base: Path, out: dict[str, str]) -> None:
    """Instance name -> unpacked FMU path, recursing into subsystems."""
    for element in system.elements:
        if isinstance(element, fmpy_ssd.Component):
            if element.type not in (None, _FMU_TYPE):
                raise SSPError(f"component '{prefix}{element.name}' has type {element.type!r}; "
                               "only FMUs are supported")
            source = element.source or ""
            if "://" in source and not source.startswith("file:"):
                raise SSPError(f"component '{prefix}{element.name}': remote source {source!r}")
            local = source[5:].lstrip("/") if source.startswith("file:") else source
            fmu = base / local
            if not fmu.exists():
                raise SSPError(f"component '{prefix}{element.name}': {source!r} not in archive")
            out[prefix + element.name] = str(fmu)
        elif isinstance(element, fmpy_ssd.System):
            _collect_components(element, _child_prefix(prefix, element.name), base, out)


def _endpoints(system, prefix: str, kinds: dict, transforms: Mapping, problems: list) -> list:
    """Flatten connections of ``system`` (recursively) to qualified endpoints.

    Returns a list of ``(start, end, factor, offset)`` with endpoint names
    ``("component"|"system", qualified name)``; a connection to a connector
    its component does not declare adds a line to ``problems``.
    """
    edges = []
    element_kind = {}
    for element in system.elements:
        if isinstance(element, fmpy_ssd.Component):
            element_kind[element.name] = "component"
            for con in element.connectors:
                kinds[("component", f"{prefix}{element.name}.{con.name}")] = con.kind
        elif isinstance(element, fmpy_ssd.System):
            element_kind[element.name] = "system"
            edges += _endpoints(element, _child_prefix(prefix, element.name), kinds,
                                transforms, problems)
    for c in system.connections:
        ends = []
        for elem, conn in ((c.startElement, c.startConnector), (c.endElement, c.endConnector)):
            if elem is None:  # a connector of this system itself
                ends.append(("system", f"{prefix}{conn}"))
            elif element_kind.get(elem) == "system":
                ends.append(("system", f"{prefix}{elem}.{conn}"))
            elif element_kind.get(elem) == "component":
                ends.append(("component", f"{prefix}{elem}.{conn}"))
                if ends[-1] not in kinds:
                    problems.append(f"component '{prefix}{elem}': connector '{conn}' is connected "
                                    "but not declared in the SSD")
            else:
                raise SSPError(f"connection refers to unknown element '{prefix}{elem}'")
        key = (prefix, c.startElement, c.startConnector, c.endElement, c.endConnector)
        factor, offset = transforms.get(key, (1.0, 0.0))
        edges.append((ends[0], ends[1], factor, offset))
    return edges


def _resolve_connections(root, instances: Iterable[str], transforms: Mapping,
                         problems: list) -> list[Connection]:
    """Component-to-component connections, traced through system connectors.

    An end with two sources keeps the first and adds a line to ``problems``.
    """
    instances = list(instances)
    kinds: dict = {}
    edges = _endpoints(root, "", kinds, transforms, problems)
    driver: dict = {}
    for start, end, factor, offset in edges:
        # SSP connections run from start to end; tolerate reversed ones (one
        # end says so and the other does not contradict it: two inputs are
        # reported as they are written)
        ks, ke = kinds.get(start), kinds.get(end)
        if (ks == "input" and ke != "input") or (ke == "output" and ks != "output"):
            if factor != 1.0 or offset != 0.0:
                raise SSPError(f"reversed connection {start[1]} <- {end[1]} with a transformation")
            start, end = end, start
        if end in driver:
            problems.append(f"{_end_name(end, instances)} has two sources: {driver[end][0][1]} "
                            f"and {start[1]}")
            continue
        driver[end] = (start, factor, offset)
    result = []
    for end, (start, factor, offset) in driver.items():
        if end[0] != "component":
            continue
        seen = {end}
        while start[0] == "system" and start in driver:
            if start in seen:
                raise SSPError(f"connection cycle through system connector {start[1]}")
            seen.add(start)
            start, f, o = driver[start]
            # compose: dst = factor * (f * x + o) + offset
            factor, offset = factor * f, factor * o + offset
        if start[0] != "component":
            continue  # driven from outside the root system: left at its start value
        src_inst, src_var = split_name(start[1], instances)
        dst_inst, dst_var = split_name(end[1], instances)
        result.append(Connection(src_inst, src_var, dst_inst, dst_var, factor, offset))
    return result


def _end_name(end: tuple, instances: Sequence[str]) -> str:
    """``component 'plant': connector 'tau[1]'`` (or ``system connector 'sub.in'``) of an endpoint."""
    if end[0] != "component":
        return f"system connector '{end[1]}'"
    inst, var = split_name(end[1], instances)
    return f"component '{inst}': connector '{var}'"


def _models(components: Mapping[str, str]) -> dict:
    """Instance -> its model description, FMI 3.0 arrays seen as their elements (``q[1]``)."""
    from .instance3 import element_view

    return {inst: element_view(read_description(fmu, inst)) for inst, fmu in components.items()}


def _fmu_problems(root, components: Mapping[str, str], connections: Sequence[Connection]) -> list[str]:
    """What the FMUs say against the SSD: connectors they lack, connections they cannot run."""
    models = _models(components)
    variables = {inst: {v.name: v for v in md.modelVariables} for inst, md in models.items()}
    problems = []
    for inst, connector in _declared_connectors(root, ""):
        if connector in variables[inst]:
            continue
        arrays = {v.name for v in getattr(models[inst], "_md", models[inst]).modelVariables}
        if connector in arrays:  # an FMI 3.0 array itself
            problems.append(f"component '{inst}': connector '{connector}' is an FMI 3.0 array, which an SSP 1.0 "
                            f"connector cannot be; connect its elements ({connector}[1], ...)")
        else:
            problems.append(f"component '{inst}': connector '{connector}' names no variable of its FMU "
                            f"({Path(components[inst]).name})")

    def variable(inst, var):
        if var not in variables[inst]:
            raise UnknownVariableError(f"component '{inst}' has no variable '{var}'")
        return variables[inst][var]

    for error, message in connection_problems(variable, connections):
        if error is not UnknownVariableError:  # a connector its FMU lacks is said above
            problems.append(message)
    return problems


def _declared_connectors(system, prefix: str):
    """(instance, connector name) of every component connector declared in ``system`` and below."""
    for element in system.elements:
        if isinstance(element, fmpy_ssd.Component):
            for con in element.connectors:
                yield prefix + element.name, con.name
        elif isinstance(element, fmpy_ssd.System):
            yield from _declared_connectors(element, _child_prefix(prefix, element.name))


def unconnected_inputs(system: System) -> list[str]:
    """``instance.variable`` of every input of ``system``'s FMUs that no connection drives.

    Such an input keeps its start value (or the value a parameter binding
    gives it) for the whole run.

    Parameters
    ----------
    system : System

    Returns
    -------
    list of str
        In component order, then the FMU's variable order (FMI 3.0 arrays as
        their elements).
    """
    driven = {(c.dst_inst, c.dst_var) for c in system.connection_list()}
    return [f"{inst}.{v.name}" for inst, md in _models(system.components).items()
            for v in md.modelVariables if v.causality == "input" and (inst, v.name) not in driven]


def _collect_parameters(system, prefix: str, archive: Path, components: Mapping[str, str]) -> dict:
    """Parameter values of all bindings, deepest first so that outer ones win."""
    values: dict[str, Any] = {}
    for element in system.elements:
        if isinstance(element, fmpy_ssd.Component):
            values.update(_binding_values(element, prefix + element.name + ".", components))
        elif isinstance(element, fmpy_ssd.System):
            values.update(_collect_parameters(element, _child_prefix(prefix, element.name),
                                              archive, components))
    values.update(_binding_values(system, prefix, components))
    return values


def _binding_values(element, scope: str, components: Mapping[str, str]) -> dict:
    """``{"inst.var": value}`` from the ParameterBindings of one element.

    ``scope`` is the qualified name prefix of the element (``"plant."`` for a
    component, ``""`` for the root system).
    """
    values: dict[str, Any] = {}
    for binding in element.parameterBindings:
        if binding.type not in (None, "application/x-ssp-parameter-set"):
            raise SSPError(f"parameter binding of type {binding.type!r} is not supported")
        if binding.sourceBase not in (None, "SSD"):
            raise SSPError("parameter bindings relative to a component are not supported")
        mapping = _mapping_of(binding)
        for parameter_set in binding.parameterValues:
            for p in parameter_set.parameters:
                name = (binding.prefix or "") + p.name
                value = _typed(p.type, p.value)
                if name in mapping:
                    target, transform = mapping[name]
                    name = target
                    if transform is not None and isinstance(value, float):
                        value = float(transform.factor) * value + float(transform.offset)
                values[scope + name] = value
    return values


def _mapping_of(binding) -> dict:
    """Source name -> (target name, LinearTransformation or None) of a binding."""
    mapping = {}
    for pm in binding.parameterMapping:
        for entry in pm.mappingEntries:
            mapping[entry.source] = (entry.target, entry.transformation)
    return mapping


def _typed(kind: str | None, literal: str | None) -> Any:
    """Python value of an SSV literal (Real/Integer/Boolean/String)."""
    if literal is None:
        raise SSPError(f"parameter of type {kind} without a value")
    if kind == "Real":
        return float(literal)
    if kind == "Integer":
        return int(literal)
    if kind == "Boolean":
        return literal.strip().lower() in ("true", "1")
    if kind == "String":
        return literal
    raise SSPError(f"parameter type {kind!r} is not supported")


def _read_transformations(path: Path) -> dict:
    """Linear transformations of connections, keyed like :func:`_endpoints`.

    fmpy's reader looks for them in the ssd namespace, where the schema does
    not allow them (they are ``ssc:LinearTransformation``), so they are read
    here from the XML.
    """
    with zipfile.ZipFile(path) as zf:
        root = ET.fromstring(zf.read("SystemStructure.ssd"))
    found: dict = {}

    def walk(system: ET.Element, prefix: str) -> None:
        for c in system.findall(f"{_q('ssd', 'Connections')}/{_q('ssd', 'Connection')}"):
            t = c.find(_q("ssc", "LinearTransformation"))
            if t is None:
                t = c.find(_q("ssd", "LinearTransformation"))
            if t is not None:
                key = (prefix, c.get("startElement"), c.get("startConnector"),
                       c.get("endElement"), c.get("endConnector"))
                found[key] = (float(t.get("factor", 1.0)), float(t.get("offset", 0.0)))
        for sub in system.findall(f"{_q('ssd', 'Elements')}/{_q('ssd', 'System')}"):
            walk(sub, _child_prefix(prefix, sub.get("name")))

    top = root.find(_q("ssd", "System"))
    if top is not None:
        walk(top, "")
    return found


def _read_experiment(path: Path) -> Experiment:
    """``ssd:DefaultExperiment`` (fmpy's reader does not return it).

    The step is that of our experiment annotation, else that of OMSimulator's
    fixed-step master on the root system (an SSP that OMSimulator wrote);
    every other annotation is left alone, as SSP 1.0 asks of tools that do not
    know it.
    """
    with zipfile.ZipFile(path) as zf:
        root = ET.fromstring(zf.read("SystemStructure.ssd"))

    def number(text):
        return None if text is None else float(text)

    node = root.find(_q("ssd", "DefaultExperiment"))
    step = None
    for note in (node.iter(_q("ssc", "Annotation")) if node is not None else ()):
        if note.get("type") == EXPERIMENT_ANNOTATION:
            for child in note:
                step = number(child.get("stepSize"))
    if step is None:
        step = _oms_step(root)
    if node is None:
        return Experiment(step_size=step)
    return Experiment(number(node.get("startTime")), number(node.get("stopTime")), step)


def _oms_step(root: ET.Element) -> float | None:
    """The step of OMSimulator's fixed-step master on the root system, or None."""
    path = (f"{_q('ssd', 'System')}/{_q('ssd', 'Annotations')}/{_q('ssc', 'Annotation')}"
            f"[@type='{OMS_ANNOTATION}']//{{{NS_OMS}}}FixedStepMaster")
    master = root.find(path)
    return None if master is None or master.get("stepSize") is None else float(master.get("stepSize"))
