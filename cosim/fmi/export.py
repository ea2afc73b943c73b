"""Build the project's FMUs: pythonfmu packaging plus what it leaves out.

One function, :func:`build_fmu`, makes every FMU of the project from an
:class:`~cosim.fmi.specs.FmuSpec`. On top of ``pythonfmu.FmuBuilder`` it

* bundles the model's packages under a private, content-hashed name, so two
  FMUs (or two versions of one) never share a Python module in one process;
* rewrites ``modelDescription.xml``: unit definitions, units, descriptions,
  ranges, variabilities, a truthful ``ModelStructure`` (outputs with their
  direct-feedthrough ``dependencies``, initial unknowns), capability flags
  (state save/restore and serialisation, ``needsExecutionTool="false"``) and
  a default experiment;
* puts a small front binary (``cosim/fmi/native/fmu_proxy.c``) in front of
  pythonfmu's linux64 binary, so the FMU runs in C hosts without Python and
  rejects bad input with fmi2Error instead of fmi2Fatal.

The front binary is compiled here with the system C compiler and re-opens the
building Python's shared ``libpython`` at run time: a target machine needs
that Python (same minor version), found on the loader's path, at the path it
had here, or named by the environment variable ``FLEXCOSIM_LIBPYTHON``.

In a host without a running interpreter the front binary starts one, named
after the building Python's executable (baked in here) so that ``sys.prefix``
and ``sys.path`` (a virtual environment's site-packages included) are that
Python's. The environment variable ``FLEXCOSIM_PYTHON`` names another Python
of the same minor version instead: an executable, or the folder of a virtual
environment or installation (``bin/python`` in it). A host whose Python cannot
import a module the FMU needs (numpy, for the controllers) gets a NULL instance
from ``fmi2Instantiate`` and one error message naming the module, the Python
executable, the libpython and ``FLEXCOSIM_PYTHON``. The host's logger never
receives a NULL category or message.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from pathlib import Path
from typing import Callable, Dict, Iterable, List, Optional, Tuple
from xml.etree import ElementTree as ET

from .. import __version__
from .adapter import UNITS
from .crosscheck import write_crosscheck  # the FMI cross-check files beside each FMU
from .specs import FMUS, FmuSpec, adapter_class

ROOT = Path(__file__).resolve().parents[2]  # the project: cosim/, plant_fmu/, ...
PROXY_SOURCE = Path(__file__).resolve().parent / "native" / "fmu_proxy.c"


class BuildError(RuntimeError):
    """An FMU could not be built; the message says what is missing."""


# The only modules of `cosim` an FMU needs (paths from the project root): the
# rest (the engine, fmpy, numpy) must not ride along into FMI hosts.
_GLUE = ("cosim/__init__.py", "cosim/fmi/__init__.py", "cosim/fmi/adapter.py", "cosim/fmi/robot.py",
         "cosim/fmi/jit.py")


# --------------------------------------------------------------------- bundle
def _bundle_files(spec: FmuSpec) -> Dict[str, Path]:
    files: Dict[str, Path] = {}
    for pkg in spec.packages:
        for src in sorted((ROOT / pkg).rglob("*.py")):
            if "__pycache__" not in src.parts:
                files[src.relative_to(ROOT).as_posix()] = src
    for rel in _GLUE:
        files[rel] = ROOT / rel
    return files


def _content_hash(files: Dict[str, Path], extra: Iterable[Tuple[str, str]] = ()) -> str:
    h = hashlib.sha256()
    for rel, src in sorted(files.items()):
        h.update(rel.encode())
        h.update(src.read_bytes())
    for name, text in extra:  # a robot's spec and URDF: two robots never share a bundle name
        h.update(name.encode())
        h.update(text.encode())
    return h.hexdigest()[:10]


def _make_expression(spec: FmuSpec) -> str:
    """What the entry script evaluates, inside the bundle, to get the adapter class."""
    if not spec.factory:
        return f'getattr(importlib.import_module("{spec.module}"), "{spec.model_identifier}")'
    # a robot's class: the factory applied to the bundled spec (robot.json)
    return (f'getattr(importlib.import_module("{spec.module}"), "{spec.factory}")('
            f'importlib.import_module("cosim.fmi.robot").RobotSpec.from_json('
            f'open(os.path.join(bundle, "robot.json"), encoding="utf-8").read()), '
            f'**__import__("json").loads({spec.factory_kwargs!r}))')


_ENTRY = '''"""pythonfmu entry point of {mid} (written by `flexcosim build`).

The model's packages live in the folder {bundle}/ beside this file. Each is
loaded from there explicitly (so no installed copy, import hook or other FMU
can shadow it), under its own name while its modules import each other, and
is then kept in sys.modules only under the private prefix "{bundle}.".
"""
import importlib
import importlib.util
import os
import sys


def _load():
    bundle = os.path.join(os.path.dirname(os.path.abspath(__file__)), "{bundle}")
    tops = {tops!r}
    mine = lambda name: name.split(".")[0] in tops
    saved = {{name: sys.modules.pop(name) for name in list(sys.modules) if mine(name)}}
    try:
        for top in tops:
            init = os.path.join(bundle, top, "__init__.py")
            spec = importlib.util.spec_from_file_location(
                top, init, submodule_search_locations=[os.path.join(bundle, top)])
            package = importlib.util.module_from_spec(spec)
            sys.modules[top] = package
            spec.loader.exec_module(package)
        return {make}
    finally:
        for name in [name for name in sys.modules if mine(name)]:
            sys.modules["{bundle}." + name] = sys.modules.pop(name)
        sys.modules.update(saved)


# pythonfmu's class lookup runs this file again at every fmi2Instantiate (then
# with globals() our module's dict and locals() a dict of its own) and releases
# one reference to the module dict that it never took. Each such run therefore
# takes one reference that nothing owns: an owned one (say, in a list) would be
# released again when the interpreter shuts down, after pythonfmu had already
# spent it, and free the dict twice. The re-run must not load the bundle again.
if locals() is not globals():
    import ctypes
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(globals()))
{mid} = globals().get("{mid}") or _load()
'''


# ------------------------------------------------------------- front binary
def _libpython() -> Tuple[str, str]:
    """Soname and full path of the running Python's shared library ('' if static)."""
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        return "", ""
    soname = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY") or ""
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    path = os.path.join(libdir, soname) if soname and libdir else ""
    return soname, (path if os.path.exists(path) else "")


def compile_proxy(out_dir: Path) -> Path:
    """Compile the front binary for this Python into ``out_dir``; return its path."""
    import fmpy  # its copy of the FMI 2.0 headers

    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise BuildError("no C compiler found (install gcc, e.g. `apt-get install gcc`, or set CC)")
    soname, path = _libpython()
    headers = Path(fmpy.__file__).parent / "c-code"
    out = Path(out_dir) / "fmu_proxy.so"
    cmd = [cc, "-shared", "-fPIC", "-O2", "-fvisibility=hidden", "-Wall", f"-I{headers}",
           f'-DFLEXCOSIM_LIBPYTHON_SONAME="{soname}"', f'-DFLEXCOSIM_LIBPYTHON_PATH="{path}"',
           f'-DFLEXCOSIM_PYTHON_EXECUTABLE="{sys.executable}"',
           # nodelete: some hosts (Ecos) unload and reload an FMU's binary while its
           # instances live; the instance count and the core's table must survive that.
           "-Wl,-z,nodelete",
           str(PROXY_SOURCE), "-o", str(out), "-ldl", "-lpthread"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise BuildError(f"compiling {PROXY_SOURCE.name} failed:\n{done.stderr}")
    return out


# --------------------------------------------------------- modelDescription
def _fmt(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(float(value)) if isinstance(value, float) else str(value)


def fix_model_description(xml: bytes, adapter, spec: FmuSpec) -> bytes:
    """Complete pythonfmu's modelDescription with what the adapter declares.

    Parameters
    ----------
    xml : bytes
        The modelDescription pythonfmu wrote.
    adapter : type
        The :class:`~cosim.fmi.adapter.FmuAdapter` subclass; its ``VARIABLES``
        are in value-reference order.
    spec : FmuSpec
    """
    root = ET.fromstring(xml)
    root.set("description", adapter.DESCRIPTION)
    root.set("version", __version__)
    root.set("generationTool", f"flexjoint-cosim {__version__} (pythonfmu)")
    cs = root.find("CoSimulation")
    for flag, value in (("needsExecutionTool", False), ("canHandleVariableCommunicationStepSize", True),
                        ("canInterpolateInputs", False), ("canBeInstantiatedOnlyOncePerProcess", False),
                        ("canGetAndSetFMUstate", True), ("canSerializeFMUstate", True),
                        ("providesDirectionalDerivative", False), ("canNotUseMemoryManagementFunctions", True)):
        cs.set(flag, _fmt(value))
    cs.set("maxOutputDerivativeOrder", "0")

    variables = list(adapter.VARIABLES)
    used_units = sorted({v.unit for v in variables if v.unit})
    unknown = [u for u in used_units if u not in UNITS]
    if unknown:
        raise BuildError(f"{spec.model_identifier}: units without a definition: {unknown}")
    units = ET.Element("UnitDefinitions")
    for name in used_units:
        unit = ET.SubElement(units, "Unit", name=name)
        ET.SubElement(unit, "BaseUnit", {k: str(e) for k, e in UNITS[name].items()})
    root.insert(list(root).index(cs) + 1, units)

    for old in root.findall("DefaultExperiment"):
        root.remove(old)
    model_vars = root.find("ModelVariables")
    experiment = ET.Element("DefaultExperiment", startTime="0.0", stopTime=_fmt(spec.stop_time),
                            stepSize=_fmt(spec.step_size))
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
            typed.set("start", _fmt(var.start))
        if var.causality == "parameter":
            # the default for a parameter, written out because the knowns an
            # initial unknown may depend on are the inputs and the variables
            # with initial="exact", and some hosts check the attribute itself
            sv.set("initial", "exact")
        if var.unit:
            typed.set("unit", var.unit)
        if var.min is not None:
            typed.set("min", _fmt(var.min))
        if var.max is not None:
            typed.set("max", _fmt(var.max))

    causality = {v.name: v.causality for v in variables}

    def unknown(var, names, knowns, what):
        """An <Unknown> of ``var`` depending on ``names`` (None: on every known)."""
        attrs = {"index": str(index_of[var.name])}
        if names is None:
            return attrs
        wrong = [n for n in names if causality.get(n) not in knowns]
        if wrong:
            raise BuildError(f"{spec.model_identifier}: {var.name} is declared dependent on {wrong} "
                             f"{what}, which must name variables with causality {' or '.join(knowns)}")
        # FMI 2.0: the indices ordered by magnitude, each once
        deps = sorted({index_of[n] for n in names})
        attrs["dependencies"] = " ".join(map(str, deps))
        if deps:
            attrs["dependenciesKind"] = " ".join("dependent" for _ in deps)
        return attrs

    structure = root.find("ModelStructure")
    for child in list(structure):
        structure.remove(child)
    outputs = [v for v in variables if v.causality == "output"]
    if outputs:
        node = ET.SubElement(structure, "Outputs")
        for var in outputs:
            ET.SubElement(node, "Unknown", unknown(var, var.depends, ("input",), "at communication points"))
        # In Initialization Mode the knowns are the inputs and the variables
        # with initial="exact" (here the parameters); an output without a
        # declaration gets no attribute, which reads "depends on all knowns".
        # Declared, a host sees no initial algebraic loop through an output
        # that does not really depend on its inputs (the plant's state).
        init = ET.SubElement(structure, "InitialUnknowns")
        for var in outputs:
            ET.SubElement(init, "Unknown", unknown(var, var.init_depends, ("input", "parameter"),
                                                   "in Initialization Mode"))
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


# ----------------------------------------------------------------- building
def build_fmu(spec: FmuSpec, out_dir, proxy: Optional[Path] = None) -> Path:
    """Build one FMU into ``out_dir``; return the path of ``<model_identifier>.fmu``."""
    from pythonfmu.builder import FmuBuilder

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    adapter = adapter_class(spec)
    files = _bundle_files(spec)
    extra = (("robot.json", spec.robot), ("factory", spec.factory_kwargs)) + spec.resources if spec.factory else ()
    bundle = f"fjc_{spec.model_identifier}_{_content_hash(files, extra)}"
    with tempfile.TemporaryDirectory(prefix="flexcosim_build_") as tmp:
        tmp = Path(tmp)
        if proxy is None:
            proxy = compile_proxy(tmp)
        stage = tmp / "stage"
        for rel, src in files.items():
            dst = stage / bundle / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
        script = stage / f"{bundle}.py"
        tops = tuple(sorted({rel.split("/")[0] for rel in files}))
        script.write_text(_ENTRY.format(mid=spec.model_identifier, bundle=bundle, tops=tops,
                                        make=_make_expression(spec)))
        project_files = [stage / bundle]
        if spec.factory:
            (stage / bundle / "robot.json").write_text(spec.robot, encoding="utf-8")
        for name, text in spec.resources:  # beside the bundle: the FMU's resources folder
            (stage / name).write_text(text, encoding="utf-8")
            project_files.append(stage / name)
        raw = FmuBuilder.build_FMU(script, dest=tmp / "raw", project_files=project_files)
        sys.modules.pop(bundle, None)
        sys.path[:] = [p for p in sys.path if p != str(stage)]
        target = out_dir / f"{spec.model_identifier}.fmu"
        fix = lambda data: fix_model_description(data, adapter, spec)
        _rewrite(raw, target, spec.model_identifier, Path(proxy).read_bytes(), fix)
    return target


def _rewrite(src_fmu: Path, dst_fmu: Path, model_identifier: str, proxy: bytes,
             fix: Optional[Callable[[bytes], bytes]] = None) -> None:
    """Copy an FMU, putting ``proxy`` in front of its linux64 binary."""
    core = f"binaries/linux64/{model_identifier}.so"
    with zipfile.ZipFile(src_fmu) as src:
        names = src.namelist()
        if core not in names:
            raise BuildError(f"{src_fmu} has no {core}: not a pythonfmu FMU for linux64")
        if f"binaries/linux64/{model_identifier}_pythonfmu.so" in names:
            raise BuildError(f"{src_fmu} already has a front binary")
        items = [(item.filename, src.read(item)) for item in src.infolist()]
    with zipfile.ZipFile(dst_fmu, "w", zipfile.ZIP_DEFLATED) as dst:
        for name, data in items:
            if name == "modelDescription.xml" and fix is not None:
                data = fix(data)
            elif name == core:
                dst.writestr(f"binaries/linux64/{model_identifier}_pythonfmu.so", data)
                data = proxy
            elif "__pycache__" in name:
                continue
            dst.writestr(name, data)


def attach_front_binary(fmu_path, proxy: Optional[Path] = None) -> None:
    """Put the front binary in front of any pythonfmu FMU's linux64 binary, in place.

    For FMUs built with plain pythonfmu: afterwards they run in C hosts
    without Python (their Python code still turns exceptions into fmi2Fatal).
    """
    fmu_path = Path(fmu_path)
    with zipfile.ZipFile(fmu_path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    model_identifier = root.find("CoSimulation").get("modelIdentifier")
    with tempfile.TemporaryDirectory(prefix="flexcosim_front_") as tmp:
        proxy = compile_proxy(Path(tmp)) if proxy is None else proxy
        out = Path(tmp) / fmu_path.name
        _rewrite(fmu_path, out, model_identifier, Path(proxy).read_bytes())
        shutil.move(str(out), str(fmu_path))


def build_all(out_dir="build/fmus", specs: Optional[Iterable[FmuSpec]] = None,
              robot: str = "paper", fmi: Iterable[int] = (2,)) -> List[Path]:
    """Build every FMU of the project (or ``specs``) into ``out_dir``.

    ``robot`` other than ``"paper"`` (a name of :mod:`cosim.robots` or a URDF
    file) builds that robot's n-joint plant and controllers instead
    (:func:`cosim.fmi.specs.robot_fmus`); ``"paper"`` builds the two-link FMUs.
    ``fmi`` names the FMI versions to build: 2 into ``out_dir``, 3 into its
    subfolder ``fmi3`` (:func:`cosim.fmi.export3.build_fmu3`); the FMI 2.0
    paths come first in the list returned.
    """
    fmi = tuple(fmi)
    if not fmi or set(fmi) - {2, 3}:
        raise ValueError(f"fmi = {fmi!r}: the FMI versions built are 2 and 3")
    if specs is None and robot != "paper":
        from ..robots import robot_spec, urdf_path
        from .specs import robot_fmus

        spec, text = robot_spec(robot)
        specs = robot_fmus(spec, text, str(urdf_path(robot)))
    specs = list(FMUS if specs is None else specs)
    paths: List[Path] = []
    if 2 in fmi:
        with tempfile.TemporaryDirectory(prefix="flexcosim_proxy_") as tmp:
            proxy = compile_proxy(Path(tmp))
            paths = [build_fmu(spec, out_dir, proxy) for spec in specs]
        for spec, path in zip(specs, paths):
            write_crosscheck(spec, path)
    if 3 in fmi:
        from .export3 import build_fmu3, compile_proxy3

        with tempfile.TemporaryDirectory(prefix="flexcosim_proxy3_") as tmp:
            proxy3 = compile_proxy3(Path(tmp))
            paths += [build_fmu3(spec, Path(out_dir) / "fmi3", proxy3) for spec in specs]
    return paths

