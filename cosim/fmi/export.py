"""Build the project's FMUs, FMI 2.0 and 3.0: pythonfmu / pythonfmu3 packaging plus what they leave out.

One function, :func:`build_fmu`, makes every FMU of the project from an
:class:`~cosim.fmi.specs.FmuSpec`, for either FMI version. On top of
``pythonfmu.FmuBuilder`` (FMI 2.0) or ``pythonfmu3.FmuBuilder`` (FMI 3.0) it

* bundles the model's packages under a private, content-hashed name, so two
  FMUs (or two versions of one) never share a Python module in one process,
  with the FMI glue of :data:`GLUE`: the model core and the layer of the
  FMU's FMI version only (an FMI 3.0 FMU carries no pythonfmu, an FMI 2.0
  one no pythonfmu3);
* writes an entry script whose class is the version's slave class of the
  model (:func:`cosim.fmi.fmi2.fmi2_class`, :func:`cosim.fmi.fmi3.fmi3_class`);
* rewrites ``modelDescription.xml`` (:mod:`cosim.fmi.description`);
* puts a small front binary (``cosim/fmi/native/fmu_proxy.c``,
  ``fmu3_proxy.c``) in front of the packager's binary, so the FMU runs in C
  hosts without Python and rejects bad input with an error status instead
  of a fatal one.

The front binary is compiled here (:func:`compile_proxy`) with the C compiler
named by ``$CC``, else ``cc`` or ``gcc``, and re-opens the building Python's
shared ``libpython`` at run time: a target machine needs that Python (same
minor version), found on the loader's path, at the path it had here, or named
by the environment variable ``FLEXCOSIM_LIBPYTHON``.

In a host without a running interpreter the front binary starts one, named
after the building Python's executable (baked in here) so that ``sys.prefix``
and ``sys.path`` (a virtual environment's site-packages included) are that
Python's. The environment variable ``FLEXCOSIM_PYTHON`` names another Python
of the same minor version instead: an executable, or the folder of a virtual
environment or installation (``bin/python`` in it). A host whose Python cannot
import a module the FMU needs (numpy, for the controllers) gets a NULL instance
from its instantiate call and one error message naming the module, the Python
executable, the libpython and ``FLEXCOSIM_PYTHON``. The host's logger never
receives a NULL category or message.

A portable FMU (:mod:`cosim.fmi.portable`, ``flexcosim build --portable``)
carries its own Python runtime instead; its front binary is compiled here too
(``compile_proxy(..., portable=True)``).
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

# The packagers, imported with this module from the installation: an FMU of
# theirs run in this process first (fmpy) would put its bundled copy, which
# lacks the packager's binaries, in sys.modules for every later build.
import pythonfmu  # noqa: F401  (FMI 2.0)
import pythonfmu3  # noqa: F401  (FMI 3.0)

from .atomic import replaced
from .crosscheck import write_crosscheck  # the FMI cross-check files beside each FMU
from .description import BuildError, model_description2, model_description3
from .naming import binary_path
from .specs import FMUS, FmuSpec, adapter_class

ROOT = Path(__file__).resolve().parents[2]  # the project: cosim/, plant_fmu/, ...
NATIVE = Path(__file__).resolve().parent / "native"
#: FMI version -> the source of its front binary.
PROXY_SOURCES = {2: NATIVE / "fmu_proxy.c", 3: NATIVE / "fmu3_proxy.c"}
#: FMI version -> the suffix of the packager's own binary behind the front binary.
CORE_SUFFIX = {2: "_pythonfmu", 3: "_pythonfmu3"}

#: The modules of ``cosim`` an FMU of either version needs (paths from the
#: project root): the rest (the engine, fmpy, numpy) must not ride along
#: into FMI hosts.
GLUE = ("cosim/__init__.py", "cosim/fmi/__init__.py", "cosim/fmi/adapter.py", "cosim/fmi/window.py",
        "cosim/fmi/naming.py", "cosim/fmi/robot.py", "cosim/fmi/jit.py")
#: FMI version -> its layer: the module bundled besides :data:`GLUE`, and
#: the function of it that makes the slave class of a model class.
LAYERS = {2: ("cosim/fmi/fmi2.py", "cosim.fmi.fmi2", "fmi2_class"),
          3: ("cosim/fmi/fmi3.py", "cosim.fmi.fmi3", "fmi3_class")}
#: FMI version -> the prefix of a bundle's name.
_PREFIX = {2: "fjc", 3: "fjc3"}


def _version(fmi) -> int:
    if fmi not in (2, 3):
        raise ValueError(f"fmi = {fmi!r}: the FMI versions built are 2 and 3")
    return int(fmi)


# --------------------------------------------------------------------- bundle
def bundle_files(spec: FmuSpec, fmi: int = 2) -> Dict[str, Path]:
    """The files an FMU of ``spec`` bundles: bundle path -> source (paths from the project root)."""
    files: Dict[str, Path] = {}
    for pkg in spec.packages:
        for src in sorted((ROOT / pkg).rglob("*.py")):
            if "__pycache__" not in src.parts:
                files[src.relative_to(ROOT).as_posix()] = src
    for rel in GLUE + (LAYERS[_version(fmi)][0],):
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


def _model_expression(spec: FmuSpec) -> str:
    """What the entry script evaluates, inside the bundle, to get the model class."""
    if not spec.factory:
        return f'getattr(importlib.import_module("{spec.module}"), "{spec.model_identifier}")'
    # a robot's class: the factory applied to the bundled spec (robot.json)
    return (f'getattr(importlib.import_module("{spec.module}"), "{spec.factory}")('
            f'importlib.import_module("cosim.fmi.robot").RobotSpec.from_json('
            f'open(os.path.join(bundle, "robot.json"), encoding="utf-8").read()), '
            f'**__import__("json").loads({spec.factory_kwargs!r}))')


def _slave_expression(spec: FmuSpec, fmi: int, scalar_ports: bool = False) -> str:
    """What the entry script evaluates, inside the bundle, to get the FMI ``fmi`` slave class."""
    # evaluated inside the bundle's import window, where its cosim is the one imported
    _, module, function = LAYERS[fmi]
    scalars = ", arrays=False" if scalar_ports else ""
    return f'importlib.import_module("{module}").{function}({_model_expression(spec)}{scalars})'


_ENTRY_HEAD = '''"""{packager} entry point of {mid} (written by `flexcosim build`).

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
'''

_ENTRY2_TAIL = '''


# pythonfmu's class lookup runs this file again at every fmi2Instantiate (then
# with globals() our module's dict and locals() a dict of its own) and releases
# one reference to the module dict that it never took. Each such run therefore
# takes one reference that nothing owns: an owned one (say, in a list) would be
# released again when the interpreter shuts down, after pythonfmu had already
# spent it, and free the dict twice. The re-run must not load the bundle again.
#
# From that run pythonfmu takes the class's name only (the class itself it takes
# from the module), and keeps, never released, a list of the bases of each class
# the run defines and a text per base: about 1.2 kB per fmi2Instantiate for our
# classes. So the run defines a stand-in of the same name with the fewest bases
# (0.5 kB), made at the first such run and kept in a list: an import, such as
# pythonfmu's builder's search for the model class, sees the real class only.
if locals() is not globals():
    import ctypes
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(globals()))
    _named = globals().setdefault("_named", [])
    if not _named:
        _named.append(type("{mid}", (__import__("pythonfmu").Fmi2Slave,), dict(__module__="_")))
    {mid} = _named[0]
else:
    {mid} = globals().get("{mid}") or _load()
'''

# FMI 3.0: pythonfmu3 imports the file as a module once per process and finds
# the class by the text "class <name>(...Fmi3Slave...):" in it.
_ENTRY3_TAIL = '''


Fmi3Slave = _load()


class {mid}(Fmi3Slave):
    \"\"\"The FMI 3.0 FMU (built by `flexcosim build --fmi 3`).\"\"\"
'''


def entry_script(spec: FmuSpec, bundle: str, tops: Tuple[str, ...], fmi: int, scalar_ports: bool = False) -> str:
    """The packager's entry script of ``spec``'s FMU whose bundle folder is ``bundle``.

    ``tops`` are the bundle's top-level packages. The script loads the model
    class from the bundle and makes the slave class of FMI version ``fmi``
    from it, under the model identifier (FMI 3.0 with ``scalar_ports``: one
    scalar variable per scalar of the model, no arrays).
    """
    head = _ENTRY_HEAD.format(mid=spec.model_identifier, bundle=bundle, tops=tops,
                              packager="pythonfmu" if fmi == 2 else "pythonfmu3",
                              make=_slave_expression(spec, fmi, scalar_ports))
    tail = _ENTRY2_TAIL if fmi == 2 else _ENTRY3_TAIL
    return head + tail.format(mid=spec.model_identifier)


# ------------------------------------------------------------- front binary
def _libpython() -> Tuple[str, str]:
    """Soname and full path of the running Python's shared library ('' if static)."""
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        return "", ""
    soname = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY") or ""
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    path = os.path.join(libdir, soname) if soname and libdir else ""
    return soname, (path if os.path.exists(path) else "")


def _headers(fmi: int) -> Path:
    """The FMI headers of version ``fmi`` (those of fmpy, those of pythonfmu3)."""
    if fmi == 2:
        import fmpy

        return Path(fmpy.__file__).parent / "c-code"
    import pythonfmu3

    return Path(pythonfmu3.__file__).parent / "pythonfmu-export" / "src" / "fmi"


def _compiler() -> str:
    """The C compiler: ``$CC``, else ``cc``, else ``gcc``."""
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise BuildError("no C compiler found (install gcc, e.g. `apt-get install gcc`, or set CC)")
    return cc


def compile_proxy(out_dir: Path, fmi: int = 2, portable: bool = False) -> Path:
    """Compile the front binary of FMI version ``fmi`` for this Python into ``out_dir``; return its path.

    The compiler is ``$CC``, else ``cc``, else ``gcc``. ``portable``: the
    front binary of a portable FMU, which starts the Python runtime in the
    folder ``python`` beside it (:mod:`cosim.fmi.portable`), compiled with
    this Python's headers; its file is named ``<source>_portable.so``.
    """
    source = PROXY_SOURCES[_version(fmi)]
    if not source.is_file():
        raise BuildError(f"the front binary's source {source} is not part of this installation")
    headers = _headers(fmi)
    cc = _compiler()
    soname, path = _libpython()
    out = Path(out_dir) / f"{source.stem}{'_portable' if portable else ''}.so"
    extra: List[str] = []
    if portable:
        version = sysconfig.get_python_version()
        extra = ["-DFLEXCOSIM_PORTABLE", f"-I{sysconfig.get_paths()['include']}",
                 f'-DFLEXCOSIM_PYTHON_VERSION="{version}"',
                 f'-DFLEXCOSIM_STDLIB_ZIP="python{version.replace(".", "")}.zip"']
    cmd = [cc, "-shared", "-fPIC", "-O2", "-fvisibility=hidden", "-Wall", *extra, f"-I{headers}", f"-I{NATIVE}",
           f'-DFLEXCOSIM_LIBPYTHON_SONAME="{soname}"', f'-DFLEXCOSIM_LIBPYTHON_PATH="{path}"',
           f'-DFLEXCOSIM_PYTHON_EXECUTABLE="{sys.executable}"',
           # nodelete: some hosts (Ecos) unload and reload an FMU's binary while its
           # instances live; the instance count and the core's table must survive that.
           "-Wl,-z,nodelete",
           str(source), "-o", str(out), "-ldl", "-lpthread"]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as exc:  # $CC names nothing runnable
        raise BuildError(f"the C compiler {cc!r} could not be run ({exc}); install gcc or set CC") from None
    if done.returncode != 0:
        raise BuildError(f"compiling {source.name} with {cc} failed:\n{done.stderr}")
    return out


def _rewrite(src_fmu: Path, dst_fmu: Path, model_identifier: str, proxy: bytes, fmi: int,
             fix: Optional[Callable[[bytes], bytes]] = None) -> None:
    """Copy an FMU, putting ``proxy`` in front of its binary and ``fix``-ing its modelDescription.

    ``dst_fmu`` is written aside and renamed (:func:`~cosim.fmi.atomic.replaced`; it may be
    ``src_fmu``): an FMU that could not be written whole (a full disk) is not there at all.
    """
    core = binary_path(fmi, model_identifier)
    moved = binary_path(fmi, model_identifier, CORE_SUFFIX[fmi])
    with zipfile.ZipFile(src_fmu) as src:
        names = src.namelist()
        if core not in names:
            raise BuildError(f"{src_fmu} has no {core}: not a {'pythonfmu' if fmi == 2 else 'pythonfmu3'} "
                             f"FMU for {Path(core).parent.name}")
        if moved in names:
            raise BuildError(f"{src_fmu} already has a front binary")
        items = [(item.filename, src.read(item)) for item in src.infolist()]
    with replaced(dst_fmu, "wb") as stream, zipfile.ZipFile(stream, "w", zipfile.ZIP_DEFLATED) as dst:
        for name, data in items:
            if name == "modelDescription.xml" and fix is not None:
                data = fix(data)
            elif name == core:
                dst.writestr(moved, data)
                data = proxy
            elif "__pycache__" in name:
                continue
            dst.writestr(name, data)


def attach_front_binary(fmu_path, proxy: Optional[Path] = None) -> None:
    """Put the FMI 2.0 front binary in front of any pythonfmu FMU's linux64 binary, in place.

    For FMUs built with plain pythonfmu: afterwards they run in C hosts
    without Python (their Python code still turns exceptions into fmi2Fatal).
    """
    fmu_path = Path(fmu_path)
    with zipfile.ZipFile(fmu_path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    model_identifier = root.find("CoSimulation").get("modelIdentifier")
    with tempfile.TemporaryDirectory(prefix="flexcosim_front_") as tmp:
        proxy = compile_proxy(Path(tmp)) if proxy is None else proxy
        _rewrite(fmu_path, fmu_path, model_identifier, Path(proxy).read_bytes(), 2)


# ----------------------------------------------------------------- building
def build_fmu(spec: FmuSpec, out_dir, proxy: Optional[Path] = None, fmi: int = 2,
              scalar_ports: bool = False) -> Path:
    """Build the FMI ``fmi`` (2 or 3) FMU of ``spec`` into ``out_dir``; return ``<model_identifier>.fmu``.

    ``proxy`` is a front binary of that version (:func:`compile_proxy`);
    None compiles one. ``scalar_ports`` (FMI 3.0 only): declare every scalar
    of the model as a scalar variable named as in FMI 2.0 (``tau[1]``)
    instead of arrays (``tau``), for hosts and SSP 1.0 files without FMI 3.0
    arrays; the values and the behaviour are the same.
    """
    fmi = _version(fmi)
    if scalar_ports and fmi != 3:
        raise ValueError("scalar ports are an FMI 3.0 option (FMI 2.0 has only scalars)")
    if fmi == 2:
        from pythonfmu.builder import FmuBuilder
    else:
        from pythonfmu3.builder import FmuBuilder

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    model = adapter_class(spec)
    files = bundle_files(spec, fmi)
    extra = (("robot.json", spec.robot), ("factory", spec.factory_kwargs)) + spec.resources if spec.factory else ()
    if scalar_ports:  # its entry script differs: a name of its own, which hosts import once per process
        extra += (("ports", "scalar"),)
    bundle = f"{_PREFIX[fmi]}_{spec.model_identifier}_{_content_hash(files, extra)}"
    with tempfile.TemporaryDirectory(prefix="flexcosim_build_") as tmp:
        tmp = Path(tmp)
        if proxy is None:
            proxy = compile_proxy(tmp, fmi)
        stage = tmp / "stage"
        for rel, src in files.items():
            dst = stage / bundle / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
        script = stage / f"{bundle}.py"
        tops = tuple(sorted({rel.split("/")[0] for rel in files}))
        script.write_text(entry_script(spec, bundle, tops, fmi, scalar_ports))
        project_files = [stage / bundle]
        if spec.factory:
            (stage / bundle / "robot.json").write_text(spec.robot, encoding="utf-8")
        for name, text in spec.resources:  # beside the bundle: the FMU's resources folder
            (stage / name).write_text(text, encoding="utf-8")
            project_files.append(stage / name)
        raw = FmuBuilder.build_FMU(script, dest=tmp / "raw", project_files=project_files)
        # the builder imported the script (and, for FMI 3.0, the bundle's modules under their prefix)
        for name in [n for n in sys.modules if n == bundle or n.startswith(bundle + ".")]:
            sys.modules.pop(name, None)
        sys.path[:] = [p for p in sys.path if p != str(stage)]
        target = out_dir / f"{spec.model_identifier}.fmu"
        if fmi == 2:
            def describe(data):
                return model_description2(data, model, spec)
        else:
            def describe(data):
                return model_description3(data, model, spec, arrays=not scalar_ports)
        _rewrite(raw, target, spec.model_identifier, Path(proxy).read_bytes(), fmi, describe)
    return target


def build_all(out_dir="build/fmus", specs: Optional[Iterable[FmuSpec]] = None,
              robot: str = "paper", fmi: Iterable[int] = (2,), scalar_ports: bool = False) -> List[Path]:
    """Build every FMU of the project (or ``specs``) into ``out_dir``.

    ``robot`` other than ``"paper"`` (a name of :mod:`cosim.robots` or a URDF
    file) builds that robot's n-joint plant and controllers instead
    (:func:`cosim.fmi.specs.robot_fmus`); ``"paper"`` builds the two-link FMUs.
    ``fmi`` names the FMI versions to build: 2 into ``out_dir`` (with the
    cross-check files beside each FMU), 3 into its subfolder ``fmi3``; the
    FMI 2.0 paths come first in the list returned. ``scalar_ports``: the
    FMI 3.0 FMUs without arrays (:func:`build_fmu`).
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
    for version in (2, 3):
        if version not in fmi:
            continue
        folder = Path(out_dir) if version == 2 else Path(out_dir) / "fmi3"
        with tempfile.TemporaryDirectory(prefix="flexcosim_proxy_") as tmp:
            proxy = compile_proxy(Path(tmp), version)
            built = [build_fmu(spec, folder, proxy, version, scalar_ports and version == 3) for spec in specs]
        if version == 2:
            for spec, path in zip(specs, built):
                write_crosscheck(spec, path)
        paths += built
    return paths


__all__ = ["build_fmu", "build_all", "compile_proxy", "attach_front_binary", "entry_script", "bundle_files",
           "BuildError", "GLUE", "LAYERS", "ROOT"]
