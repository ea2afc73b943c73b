"""The modelDescription.xml of the project's FMUs, one writer per FMI version.

pythonfmu and pythonfmu3 write a modelDescription from the slave they
instantiate; it lacks what the model core declares. :func:`model_description2`
completes pythonfmu's FMI 2.0 one, :func:`model_description3` writes the FMI
3.0 one from pythonfmu3's root attributes, instantiation token and log
categories. Both write from the model's table of :class:`~cosim.fmi.adapter.Variable`:
unit definitions and units, descriptions, start values, ranges,
variabilities, a truthful model structure (outputs with their
direct-feedthrough dependencies, initial unknowns), capability flags (state
save/restore and serialisation, ``needsExecutionTool="false"``) and a
default experiment.
"""
from __future__ import annotations

from typing import Sequence
from xml.etree import ElementTree as ET

from .. import __version__
from .adapter import UNITS
from .naming import layout, port_description
from .specs import FmuSpec


class BuildError(RuntimeError):
    """An FMU could not be built; the message says what is missing."""


def fmt(value) -> str:
    """A value as the modelDescription writes it: ``true``/``false``, ``repr`` of a float (exact)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(float(value)) if isinstance(value, float) else str(value)


def _unit_definitions(variables: Sequence, spec: FmuSpec) -> ET.Element:
    """The ``UnitDefinitions`` element of the units ``variables`` use (empty if they use none)."""
    used_units = sorted({v.unit for v in variables if v.unit})
    unknown = [u for u in used_units if u not in UNITS]
    if unknown:
        raise BuildError(f"{spec.model_identifier}: units without a definition: {unknown}")
    units = ET.Element("UnitDefinitions")
    for name in used_units:
        unit = ET.SubElement(units, "Unit", name=name)
        ET.SubElement(unit, "BaseUnit", {k: str(e) for k, e in UNITS[name].items()})
    return units


def _describe(root, adapter, tool: str) -> None:
    """The root attributes both versions share: description, version, generation tool."""
    root.set("description", adapter.DESCRIPTION)
    root.set("version", __version__)
    root.set("generationTool", f"flexjoint-cosim {__version__} ({tool})")


def _flags(cs, flags) -> None:
    for flag, value in flags:
        cs.set(flag, fmt(value))
    cs.set("maxOutputDerivativeOrder", "0")


def _wrong_knowns(spec: FmuSpec, name: str, wrong, what: str, knowns) -> BuildError:
    return BuildError(f"{spec.model_identifier}: {name} is declared dependent on {wrong} {what}, "
                      f"which must name variables with causality {' or '.join(knowns)}")


def _with_dependencies(attrs: dict, deps) -> dict:
    """``attrs`` of an unknown, with its ``dependencies`` (indices or value references, sorted)."""
    attrs["dependencies"] = " ".join(map(str, deps))
    if deps:
        attrs["dependenciesKind"] = " ".join("dependent" for _ in deps)
    return attrs


# What an output's dependencies are declared for: the attribute of Variable,
# the causalities of the knowns it may name, and the words of an error.
_AT_STEPS = ("depends", ("input",), "at communication points")
_AT_INIT = ("init_depends", ("input", "parameter"), "in Initialization Mode")


def model_description2(xml: bytes, adapter, spec: FmuSpec) -> bytes:
    """Complete pythonfmu's FMI 2.0 modelDescription with what the model declares.

    Parameters
    ----------
    xml : bytes
        The modelDescription pythonfmu wrote.
    adapter : type
        The model class (:class:`~cosim.fmi.adapter.FmuAdapter` subclass);
        its ``VARIABLES`` are in value-reference order.
    spec : FmuSpec
    """
    root = ET.fromstring(xml)
    _describe(root, adapter, "pythonfmu")
    cs = root.find("CoSimulation")
    _flags(cs, (("needsExecutionTool", False), ("canHandleVariableCommunicationStepSize", True),
                ("canInterpolateInputs", False), ("canBeInstantiatedOnlyOncePerProcess", False),
                ("canGetAndSetFMUstate", True), ("canSerializeFMUstate", True),
                ("providesDirectionalDerivative", False), ("canNotUseMemoryManagementFunctions", True)))
    variables = list(adapter.VARIABLES)
    root.insert(list(root).index(cs) + 1, _unit_definitions(variables, spec))

    for old in root.findall("DefaultExperiment"):
        root.remove(old)
    model_vars = root.find("ModelVariables")
    experiment = ET.Element("DefaultExperiment", startTime="0.0", stopTime=fmt(spec.stop_time),
                            stepSize=fmt(spec.step_size))
    root.insert(list(root).index(model_vars), experiment)

    scalars = model_vars.findall("ScalarVariable")
    if len(scalars) != len(variables):
        raise BuildError(f"{spec.model_identifier}: modelDescription has {len(scalars)} variables, "
                         f"the adapter declares {len(variables)}")
    index_of = {}
    for i, (sv, var) in enumerate(zip(scalars, variables), start=1):
        if sv.get("name") != var.name:
            raise BuildError(f"variable {i} is {sv.get('name')!r} in the modelDescription, {var.name!r} in the adapter")
        index_of[var.name] = i
        sv.set("description", var.description)
        sv.set("variability", var.variability)
        typed = sv.find(var.type)
        if var.causality == "output":
            sv.attrib.pop("initial", None)
            typed.attrib.pop("start", None)
        else:
            typed.set("start", fmt(var.start))
        if var.causality == "parameter":
            # the default for a parameter, written out because the knowns an
            # initial unknown may depend on are the inputs and the variables
            # with initial="exact", and some hosts check the attribute itself
            sv.set("initial", "exact")
        if var.unit:
            typed.set("unit", var.unit)
        if var.min is not None:
            typed.set("min", fmt(var.min))
        if var.max is not None:
            typed.set("max", fmt(var.max))

    causality = {v.name: v.causality for v in variables}

    def unknown(var, at):
        """An <Unknown> of ``var`` depending on what it declares ``at`` (None: on every known)."""
        attr, knowns, what = at
        names = getattr(var, attr)
        attrs = {"index": str(index_of[var.name])}
        if names is None:
            return attrs
        wrong = [n for n in names if causality.get(n) not in knowns]
        if wrong:
            raise _wrong_knowns(spec, var.name, wrong, what, knowns)
        # FMI 2.0: the indices ordered by magnitude, each once
        return _with_dependencies(attrs, sorted({index_of[n] for n in names}))

    structure = root.find("ModelStructure")
    for child in list(structure):
        structure.remove(child)
    outputs = [v for v in variables if v.causality == "output"]
    if outputs:
        node = ET.SubElement(structure, "Outputs")
        for var in outputs:
            ET.SubElement(node, "Unknown", unknown(var, _AT_STEPS))
        # In Initialization Mode the knowns are the inputs and the variables
        # with initial="exact" (here the parameters); an output without a
        # declaration gets no attribute, which reads "depends on all knowns".
        # Declared, a host sees no initial algebraic loop through an output
        # that does not really depend on its inputs (the plant's state).
        init = ET.SubElement(structure, "InitialUnknowns")
        for var in outputs:
            ET.SubElement(init, "Unknown", unknown(var, _AT_INIT))
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _starts(variables, port) -> str:
    return " ".join(fmt(variables[i].start) for i in port.scalars)


def model_description3(xml: bytes, adapter, spec: FmuSpec, arrays: bool = True) -> bytes:
    """The FMI 3.0 modelDescription of the model class ``adapter``, its scalars laid out as arrays.

    Parameters
    ----------
    xml : bytes
        The modelDescription pythonfmu3 wrote (its root attributes, the
        instantiation token and log categories are kept).
    adapter : type
        The model class (:class:`~cosim.fmi.adapter.FmuAdapter` subclass).
    spec : FmuSpec
    arrays : bool, default True
        False: one scalar variable per scalar of the model, named as in FMI
        2.0 (``q[1]``), for hosts without FMI 3.0 arrays.
    """
    old = ET.fromstring(xml)
    variables = list(adapter.VARIABLES)
    ports = layout(variables, arrays)
    root = ET.Element("fmiModelDescription", dict(old.attrib))
    _describe(root, adapter, "pythonfmu3")
    cs = ET.SubElement(root, "CoSimulation", modelIdentifier=spec.model_identifier)
    _flags(cs, (("needsExecutionTool", False), ("canBeInstantiatedOnlyOncePerProcess", False),
                ("canGetAndSetFMUState", True), ("canSerializeFMUState", True),
                ("providesDirectionalDerivatives", False), ("providesAdjointDerivatives", False),
                ("canHandleVariableCommunicationStepSize", True),
                ("providesIntermediateUpdate", False), ("canReturnEarlyAfterIntermediateUpdate", False),
                ("hasEventMode", False), ("providesEvaluateDiscreteStates", False)))
    units = _unit_definitions(variables, spec)
    if len(units):  # FMI 3.0 forbids an empty UnitDefinitions
        root.append(units)
    categories = old.find("LogCategories")
    if categories is not None:
        root.append(categories)
    ET.SubElement(root, "DefaultExperiment", startTime="0.0", stopTime=fmt(spec.stop_time),
                  stepSize=fmt(spec.step_size))

    model_vars = ET.SubElement(root, "ModelVariables")
    port_of = {}
    for port in ports:
        for i in port.scalars:
            port_of[variables[i].name] = port
        if not port.scalars:
            ET.SubElement(model_vars, "Float64", name="time", valueReference="0", causality="independent",
                          variability="continuous", description="Simulation time")
            continue
        first = variables[port.scalars[0]]
        attrs = {"name": port.name, "valueReference": str(port.value_reference),
                 "description": port_description(variables, port), "causality": first.causality,
                 "variability": first.variability}
        if first.causality == "parameter":
            attrs["initial"] = "exact"
        if port.type == "Float64":
            if first.unit:
                attrs["unit"] = first.unit
            if first.min is not None:
                attrs["min"] = fmt(float(first.min))
            if first.max is not None:
                attrs["max"] = fmt(float(first.max))
        elif port.type == "Int32":
            if first.min is not None:
                attrs["min"] = str(int(first.min))
            if first.max is not None:
                attrs["max"] = str(int(first.max))
        if first.causality != "output":
            attrs["start"] = _starts(variables, port)
        node = ET.SubElement(model_vars, port.type, attrs)
        if port.dimension is not None:
            ET.SubElement(node, "Dimension", start=str(port.dimension))

    def dependencies(port, at):
        """The value references ``port``'s elements depend on ``at`` (None: on every known)."""
        attr, knowns, what = at
        names, declared = [], False
        for i in port.scalars:
            deps = getattr(variables[i], attr)
            if deps is None:
                return None
            declared = True
            names.extend(deps)
        wrong = [n for n in names if n not in port_of or variables[port_of[n].scalars[0]].causality not in knowns]
        if wrong:
            raise _wrong_knowns(spec, port.name, wrong, what, knowns)
        return sorted({port_of[n].value_reference for n in names}) if declared else []

    structure = ET.SubElement(root, "ModelStructure")
    outputs = [p for p in ports if p.scalars and variables[p.scalars[0]].causality == "output"]
    for tag, at in (("Output", _AT_STEPS), ("InitialUnknown", _AT_INIT)):
        for port in outputs:
            deps = dependencies(port, at)
            attrs = {"valueReference": str(port.value_reference)}
            ET.SubElement(structure, tag, attrs if deps is None else _with_dependencies(attrs, deps))
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


__all__ = ["BuildError", "model_description2", "model_description3", "fmt"]
