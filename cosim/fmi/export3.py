"""Build the project's FMI 3.0 Co-Simulation FMUs (pythonfmu3 packaging).

:func:`build_fmu3` makes the FMI 3.0 FMU of an
:class:`~cosim.fmi.specs.FmuSpec` from the same bundle of model packages as
the FMI 2.0 build (:mod:`cosim.fmi.export`): the entry script wraps the
spec's FMI 2.0 adapter class in :func:`cosim.fmi.adapter3.fmi3_class`, so the
model, its variable table and its hooks are the FMI 2.0 FMU's. On top of
``pythonfmu3.FmuBuilder`` it

* bundles pythonfmu's pure-Python modules as well (the FMI 2.0 adapters
  subclass its ``Fmi2Slave``), so the FMU needs nothing installed in the
  host's Python that the FMI 2.0 FMU does not;
* rewrites ``modelDescription.xml`` from the adapter's declarations: array
  variables with their dimension, unit definitions and units, start values,
  ranges, variabilities, ``Output``/``InitialUnknown`` elements with their
  dependencies, capability flags and a default experiment;
* puts the FMI 3.0 front binary (``cosim/fmi/native/fmu3_proxy.c``) in front
  of pythonfmu3's x86_64-linux binary when it is available (see
  :func:`compile_proxy3`).
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path
from typing import Optional
from xml.etree import ElementTree as ET

from .. import __version__
from .adapter import UNITS
from .adapter3 import element_names, layout, port_description
from .export import (ROOT, BuildError, _bundle_files, _content_hash, _ENTRY, _fmt, _libpython,
                     _make_expression)
from .specs import FmuSpec, adapter_class

PROXY3_SOURCE = Path(__file__).resolve().parent / "native" / "fmu3_proxy.c"
#: Where pythonfmu3 puts the binary of each platform.
PLATFORM = "x86_64-linux"


def compile_proxy3(out_dir: Path) -> Optional[Path]:
    """Compile the FMI 3.0 front binary for this Python into ``out_dir``.

    Returns None when its source is not part of this installation (then the
    FMUs carry pythonfmu3's binary alone).
    """
    if not PROXY3_SOURCE.is_file():
        return None
    import pythonfmu3

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise BuildError("no C compiler found (install gcc, e.g. `apt-get install gcc`, or set CC)")
    headers = Path(pythonfmu3.__file__).parent / "pythonfmu-export" / "src" / "fmi"
    soname, path = _libpython()
    out = Path(out_dir) / "fmu3_proxy.so"
    cmd = [cc, "-shared", "-fPIC", "-O2", "-fvisibility=hidden", "-Wall", f"-I{headers}",
           f"-I{PROXY3_SOURCE.parent}",
           f'-DFLEXCOSIM_LIBPYTHON_SONAME="{soname}"', f'-DFLEXCOSIM_LIBPYTHON_PATH="{path}"',
           f'-DFLEXCOSIM_PYTHON_EXECUTABLE="{sys.executable}"', "-Wl,-z,nodelete",
           str(PROXY3_SOURCE), "-o", str(out), "-ldl", "-lpthread"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise BuildError(f"compiling {PROXY3_SOURCE.name} failed:\n{done.stderr}")
    return out


def _starts(variables, port) -> str:
    return " ".join(_fmt(variables[i].start) for i in port.scalars)


def model_description3(xml: bytes, adapter, spec: FmuSpec) -> bytes:
    """The FMI 3.0 modelDescription of ``adapter`` (an FMI 2.0 adapter class).

    Parameters
    ----------
    xml : bytes
        The modelDescription pythonfmu3 wrote (its root attributes, the
        instantiation token and log categories are kept).
    adapter : type
        The :class:`~cosim.fmi.adapter.FmuAdapter` subclass.
    spec : FmuSpec
    """
    old = ET.fromstring(xml)
    variables = list(adapter.VARIABLES)
    ports = layout(variables)
    root = ET.Element("fmiModelDescription", dict(old.attrib))
    root.set("description", adapter.DESCRIPTION)
    root.set("version", __version__)
    root.set("generationTool", f"flexjoint-cosim {__version__} (pythonfmu3)")
    cs = ET.SubElement(root, "CoSimulation", modelIdentifier=spec.model_identifier)
    for flag, value in (("needsExecutionTool", False), ("canBeInstantiatedOnlyOncePerProcess", False),
                        ("canGetAndSetFMUState", True), ("canSerializeFMUState", True),
                        ("providesDirectionalDerivatives", False), ("providesAdjointDerivatives", False),
                        ("canHandleVariableCommunicationStepSize", True),
                        ("providesIntermediateUpdate", False), ("canReturnEarlyAfterIntermediateUpdate", False),
                        ("hasEventMode", False), ("providesEvaluateDiscreteStates", False)):
        cs.set(flag, _fmt(value))
    cs.set("maxOutputDerivativeOrder", "0")

    used_units = sorted({v.unit for v in variables if v.unit})
    unknown = [u for u in used_units if u not in UNITS]
    if unknown:
        raise BuildError(f"{spec.model_identifier}: units without a definition: {unknown}")
    if used_units:
        units = ET.SubElement(root, "UnitDefinitions")
        for name in used_units:
            unit = ET.SubElement(units, "Unit", name=name)
            ET.SubElement(unit, "BaseUnit", {k: str(e) for k, e in UNITS[name].items()})
    categories = old.find("LogCategories")
    if categories is not None:
        root.append(categories)
    ET.SubElement(root, "DefaultExperiment", startTime="0.0", stopTime=_fmt(spec.stop_time),
                  stepSize=_fmt(spec.step_size))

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
                attrs["min"] = _fmt(float(first.min))
            if first.max is not None:
                attrs["max"] = _fmt(float(first.max))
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

    def dependencies(port, attr, knowns, what):
        """The value references ``port``'s elements depend on (None: on every known)."""
        names, declared = [], False
        for i in port.scalars:
            deps = getattr(variables[i], attr)
            if deps is None:
                return None
            declared = True
            names.extend(deps)
        wrong = [n for n in names if n not in port_of or variables[port_of[n].scalars[0]].causality not in knowns]
        if wrong:
            raise BuildError(f"{spec.model_identifier}: {port.name} is declared dependent on {wrong} {what}, "
                             f"which must name variables with causality {' or '.join(knowns)}")
        return sorted({port_of[n].value_reference for n in names}) if declared else []

    structure = ET.SubElement(root, "ModelStructure")
    outputs = [p for p in ports if p.scalars and variables[p.scalars[0]].causality == "output"]
    for tag, attr, knowns, what in (("Output", "depends", ("input",), "at communication points"),
                                    ("InitialUnknown", "init_depends", ("input", "parameter"),
                                     "in Initialization Mode")):
        for port in outputs:
            deps = dependencies(port, attr, knowns, what)
            attrs = {"valueReference": str(port.value_reference)}
            if deps is not None:
                attrs["dependencies"] = " ".join(map(str, deps))
                if deps:
                    attrs["dependenciesKind"] = " ".join("dependent" for _ in deps)
            ET.SubElement(structure, tag, attrs)
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)




# pythonfmu3 imports this file as a module once per process and finds the
# class by the text "class <name>(...Fmi3Slave...):" in it.
_ENTRY3_TAIL = '''
Fmi3Slave = _load()


class {mid}(Fmi3Slave):
    \"\"\"The FMI 3.0 FMU (built by `flexcosim build --fmi 3`).\"\"\"
'''


def _make_expression3(spec: FmuSpec) -> str:
    # evaluated inside the bundle's import window, where its cosim is the one imported
    return f'importlib.import_module("cosim.fmi.adapter3").fmi3_class({_make_expression(spec)})'


def build_fmu3(spec: FmuSpec, out_dir, proxy: Optional[Path] = None) -> Path:
    """Build the FMI 3.0 FMU of ``spec`` into ``out_dir``; return its path.

    ``proxy`` is a compiled front binary (:func:`compile_proxy3`); None
    compiles one, if its source exists.
    """
    from pythonfmu3.builder import FmuBuilder
    import pythonfmu

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    adapter = adapter_class(spec)
    files = _bundle_files(spec)
    files["cosim/fmi/adapter3.py"] = ROOT / "cosim/fmi/adapter3.py"
    extra = (("robot.json", spec.robot), ("factory", spec.factory_kwargs)) + spec.resources if spec.factory else ()
    bundle = f"fjc3_{spec.model_identifier}_{_content_hash(files, extra)}"
    with tempfile.TemporaryDirectory(prefix="flexcosim_build3_") as tmp:
        tmp = Path(tmp)
        if proxy is None:
            proxy = compile_proxy3(tmp)
        stage = tmp / "stage"
        for rel, src in files.items():
            dst = stage / bundle / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
        fmi2 = stage / "pythonfmu"
        fmi2.mkdir(parents=True)
        for src in Path(pythonfmu.__file__).parent.glob("*.py"):
            shutil.copy2(src, fmi2)
        script = stage / f"{bundle}.py"
        tops = tuple(sorted({rel.split("/")[0] for rel in files}))
        head = _ENTRY[:_ENTRY.index("# pythonfmu's class lookup")]
        script.write_text(head.format(mid=spec.model_identifier, bundle=bundle, tops=tops,
                                      make=_make_expression3(spec)) + _ENTRY3_TAIL.format(mid=spec.model_identifier))
        project_files = [stage / bundle, fmi2]
        if spec.factory:
            (stage / bundle / "robot.json").write_text(spec.robot, encoding="utf-8")
        for name, text in spec.resources:
            (stage / name).write_text(text, encoding="utf-8")
            project_files.append(stage / name)
        raw = FmuBuilder.build_FMU(script, dest=tmp / "raw", project_files=project_files)
        for name in [n for n in sys.modules if n == bundle or n.startswith(bundle + ".")]:
            sys.modules.pop(name, None)
        sys.path[:] = [p for p in sys.path if p != str(stage)]
        target = out_dir / f"{spec.model_identifier}.fmu"
        _rewrite3(raw, target, spec, adapter, None if proxy is None else Path(proxy).read_bytes())
    return target


def _rewrite3(src_fmu: Path, dst_fmu: Path, spec: FmuSpec, adapter, proxy: Optional[bytes]) -> None:
    core = f"binaries/{PLATFORM}/{spec.model_identifier}.so"
    with zipfile.ZipFile(src_fmu) as src:
        items = [(item.filename, src.read(item)) for item in src.infolist()]
    if core not in [name for name, _ in items]:
        raise BuildError(f"{src_fmu} has no {core}: not a pythonfmu3 FMU for {PLATFORM}")
    with zipfile.ZipFile(dst_fmu, "w", zipfile.ZIP_DEFLATED) as dst:
        for name, data in items:
            if name == "modelDescription.xml":
                data = model_description3(data, adapter, spec)
            elif name == core and proxy is not None:
                dst.writestr(f"binaries/{PLATFORM}/{spec.model_identifier}_pythonfmu3.so", data)
                data = proxy
            elif "__pycache__" in name:
                continue
            dst.writestr(name, data)


__all__ = ["build_fmu3", "compile_proxy3", "model_description3", "element_names"]
