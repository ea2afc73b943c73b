"""Portable FMUs: each carries the Python runtime its code needs (``flexcosim build --portable``).

An ordinary FMU of ours runs its Python code in the host's interpreter or, in
a host without Python, in the Python that built it, which another machine
lacks. :func:`make_portable` turns ordinary FMUs into portable ones: it puts
the front binary compiled with ``FLEXCOSIM_PORTABLE``
(:func:`cosim.fmi.export.compile_proxy`, ``native/fmu_portable.h``) in front
of the packager's binary and the folder ``python`` beside it, holding

* ``lib/libpythonX.Y.so.1.0``: the building interpreter's shared library;
* ``lib/pythonXY.zip``: the standard-library modules the FMU imports, whole
  packages of them, compiled (hash-based ``.pyc`` whose hash is never
  checked, so nothing is compiled or written at run time), with their
  sources;
* ``lib/pythonX.Y/lib-dynload``: the standard library's extension modules
  it imports, as files (extension modules cannot be loaded from a zip);
* ``lib/pythonX.Y/site-packages``: numpy (tests, f2py, typing stubs, C
  headers pruned) with its bundled libraries (``numpy.libs``: OpenBLAS,
  gfortran, quadmath), compiled alike;
* ``lib/lib*.so*``: any library those extension modules need beyond the C
  and C++ runtime of the operating system (:data:`SYSTEM_LIBRARIES`);
* ``portable.json``: what was bundled, what was pruned, the glibc floor.

The copies of libpython and of the extension modules lose their debugging
sections (``strip``) and their library search path, which names the building
Python's ``lib`` folder, is rewritten to the runtime's (:func:`set_search_path`).

numba is not bundled (its LLVM alone is larger than the whole runtime): the
bundled interpreter runs the models' numpy path, a Python host its own choice.

What the FMU imports is found by running it: each ordinary FMU is stepped in
the C runner (``native/fmi2_runner.c``, ``fmi3_runner.c``) with
``PYTHONPROFILEIMPORTTIME`` set, and the modules Python reports make the list
(:func:`record_imports`).

The libraries need no newer glibc than :func:`glibc_floor` finds (the highest
``GLIBC_`` symbol version any of them references); Linux x86_64 only.
"""
from __future__ import annotations

import importlib.util
import json
import os
import py_compile
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Sequence, Set, Tuple
from xml.etree import ElementTree as ET

from .description import BuildError
from .naming import binary_path, platform_folder

#: The folder of the runtime inside the FMU's binaries folder (the front binary looks for it there).
RUNTIME = "python"
#: The runtime's description inside :data:`RUNTIME`.
MANIFEST = "portable.json"
#: Libraries of the operating system a portable FMU may use: the C and C++
#: runtime (and zlib, which every Linux has); any other one is bundled.
SYSTEM_LIBRARIES = ("linux-vdso.so", "ld-linux-x86-64.so", "libc.so", "libm.so", "libdl.so", "libpthread.so",
                    "librt.so", "libutil.so", "libstdc++.so", "libgcc_s.so", "libz.so")
#: Standard-library modules bundled besides those the run imported: what a
#: Python error on its way to the log may import (a traceback with source lines).
MARGIN = ("traceback", "linecache", "tokenize", "token", "encodings",
          # hashlib's own digests, which serve when OpenSSL's (_hashlib) is absent
          "_md5", "_sha1", "_sha256", "_sha512", "_sha3", "_blake2")
#: Extension modules never bundled: OpenSSL's reads its configuration from
#: the machine (/usr/lib/ssl) and brings libcrypto, hashlib falls back to its
#: own digests without it; libuuid's writes its clock file into /var/lib, uuid
#: falls back to its own code.
EXCLUDED = ("_hashlib", "_ssl", "_uuid")
#: Parts of numpy no FMU imports: test suites, examples, the Fortran wrapper generator,
#: typing stubs and the C headers of extension builds.
NUMPY_PRUNED_DIRS = ("tests", "f2py", "_pyinstaller", "typing", "include", "_examples")
NUMPY_PRUNED_SUFFIXES = (".pyi", ".h", ".c", ".pxd", ".cython-30.pxd")
_RUNNERS = {2: "fmi2_runner.c", 3: "fmi3_runner.c"}
_NATIVE = Path(__file__).resolve().parent / "native"


def _version() -> str:
    return sysconfig.get_python_version()  # "3.11"


def _zip_name() -> str:
    return f"python{_version().replace('.', '')}.zip"


# ------------------------------------------------------------ what it needs
def _compile_runner(out_dir: Path, fmi: int) -> Path:
    from .export import _compiler, _headers

    out = Path(out_dir) / Path(_RUNNERS[fmi]).stem
    done = subprocess.run([_compiler(), "-O1", f"-I{_headers(fmi)}", str(_NATIVE / _RUNNERS[fmi]), "-o", str(out),
                           "-ldl"], capture_output=True, text=True)
    if done.returncode != 0:
        raise BuildError(f"compiling {_RUNNERS[fmi]} failed:\n{done.stderr}")
    return out


def runner_arguments(folder: Path, fmi: int, steps: int = 2) -> List[str]:
    """The C runner's arguments for the extracted FMU ``folder``: its outputs, ``steps`` steps.

    Returns ``[folder, model_identifier, guid_or_token, start, step, steps,
    VR...]`` (FMI 3.0: ``VR:N`` with each array's size).
    """
    root = ET.parse(Path(folder) / "modelDescription.xml").getroot()
    cs = root.find("CoSimulation")
    experiment = root.find("DefaultExperiment")
    step = experiment.get("stepSize") if experiment is not None and experiment.get("stepSize") else "0.001"
    if fmi == 2:
        token = root.get("guid")
        vrs = [v.get("valueReference") for v in root.iter("ScalarVariable")
               if v.get("causality") == "output" and v.find("Real") is not None]
    else:
        token = root.get("instantiationToken")
        vrs = []
        for v in root.find("ModelVariables"):
            if v.tag == "Float64" and v.get("causality") == "output":
                size = 1
                for d in v.findall("Dimension"):
                    size *= int(d.get("start"))
                vrs.append(f"{v.get('valueReference')}:{size}")
    return [str(folder), cs.get("modelIdentifier"), token, "0.0", step, str(steps), *vrs]


_IMPORT_LINE = re.compile(r"^import time:\s+\d+\s+\|\s+\d+\s+\|\s+(\S.*)$")


def record_imports(fmus: Sequence[Path], fmi: int, timeout: float = 300.0) -> Dict[Path, Set[str]]:
    """The modules each of the ordinary FMUs ``fmus`` (of FMI version ``fmi``) imports when the C runner steps it.

    Python's own import-time report (``PYTHONPROFILEIMPORTTIME``) lists
    them; the models run their numpy path (``FLEXCOSIM_NUMBA=0``), the one a
    bundled interpreter without numba takes. The modules of the FMU's own
    resources folder (its bundle, the packager's Python side) are left out.

    Raises
    ------
    BuildError
        An FMU did not run.
    """
    found: Dict[Path, Set[str]] = {}
    with tempfile.TemporaryDirectory(prefix="flexcosim_imports_") as tmp:
        runner = _compile_runner(Path(tmp), fmi)
        for k, fmu in enumerate(fmus):
            names: Set[str] = set()
            folder = Path(tmp) / f"fmu{k}"
            with zipfile.ZipFile(fmu) as z:
                z.extractall(folder)
            env = {key: value for key, value in os.environ.items() if not key.startswith("PYTHON")}
            env.update(PYTHONPROFILEIMPORTTIME="1", FLEXCOSIM_NUMBA="0")
            try:
                done = subprocess.run([str(runner), *runner_arguments(folder, fmi)], capture_output=True, text=True,
                                      env=env, timeout=timeout)
            except subprocess.TimeoutExpired:
                raise BuildError(f"{fmu} did not finish two steps in the C runner within {timeout:g} s") from None
            if done.returncode != 0:
                tail = " | ".join(done.stderr.strip().splitlines()[-3:])
                raise BuildError(f"{fmu} did not run in the C runner (exit {done.returncode}): {tail}")
            for line in done.stderr.splitlines():
                match = _IMPORT_LINE.match(line)
                if match:
                    names.add(match.group(1).strip())
            found[fmu] = {name for name in names if name.split(".")[0] not in _own_modules(folder)}
    return found


def _own_modules(folder: Path) -> Set[str]:
    """The top-level modules the extracted FMU ``folder`` brings: its resources and its bundles' packages."""
    own: Set[str] = set()
    for entry in (folder / "resources").iterdir():
        own.add(entry.name.removesuffix(".py"))
        if entry.is_dir():
            own.update(sub.name.removesuffix(".py") for sub in entry.iterdir())
    return own


def _startup_modules() -> Set[str]:
    """The top-level modules this Python imports before running anything: its site's ``.pth`` hooks among them.

    The FMU does not need them; the bundled interpreter imports no site.
    """
    env = {key: value for key, value in os.environ.items() if not key.startswith("PYTHON")}
    env["PYTHONPROFILEIMPORTTIME"] = "1"
    done = subprocess.run([sys.executable, "-c", "pass"], capture_output=True, text=True, env=env)
    return {m.group(1).strip().split(".")[0] for m in map(_IMPORT_LINE.match, done.stderr.splitlines()) if m}


def foreign_packages(names: Iterable[str]) -> List[str]:
    """The top-level packages among ``names`` that are neither the standard library's nor numpy."""
    stdlib = _stdlib()
    foreign = set()
    startup = _startup_modules()
    for top in {name.split(".")[0] for name in names}:
        origin = _origin(top)
        if top == "numpy" or top in startup or origin is None:
            continue
        origin = origin.resolve()
        if stdlib not in origin.parents or "site-packages" in origin.parts:
            foreign.add(top)
    return sorted(foreign)


# ------------------------------------------------------------ the runtime
def _origin(name: str) -> Optional[Path]:
    """The file module ``name`` is loaded from here (None: built in, frozen or not found)."""
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin or spec.origin in ("built-in", "frozen") or not os.path.isfile(spec.origin):
        return None
    return Path(spec.origin)


def _stdlib() -> Path:
    return Path(sysconfig.get_paths()["stdlib"]).resolve()


def stdlib_files(names: Iterable[str]) -> Tuple[Dict[str, Path], List[Path]]:
    """The standard library's part of ``names`` (module names) and of :data:`MARGIN`.

    Returns ``(pure, extensions)``: ``{path in the zip: source file}`` of the
    pure-Python modules, whole top-level packages, and the extension modules
    of lib-dynload. Modules outside the standard library are left out.
    """
    stdlib = _stdlib()
    dynload = stdlib / "lib-dynload"
    pure: Dict[str, Path] = {}
    extensions: Set[Path] = set()
    tops = {name.split(".")[0] for name in names} | set(MARGIN)
    for name in sorted(set(names) | tops):
        origin = _origin(name)
        if origin is None:
            continue
        origin = origin.resolve()
        if origin.parent == dynload:
            if name not in EXCLUDED:
                extensions.add(origin)
        elif name in tops and stdlib in origin.parents and "site-packages" not in origin.parts:
            if origin.name == "__init__.py":  # a package: all of it (its lazy imports too)
                for src in origin.parent.rglob("*.py"):
                    rel = src.relative_to(stdlib).as_posix()
                    if "/tests/" not in f"/{rel}" and "/test/" not in f"/{rel}":
                        pure[rel] = src
            else:
                pure[origin.relative_to(stdlib).as_posix()] = origin
    return pure, sorted(extensions)


def _compiled(src: Path, tmp: Path) -> bytes:
    """The ``.pyc`` of ``src``: hash-based and never checked, so no import looks at the source's time."""
    out = tmp / "one.pyc"
    py_compile.compile(str(src), cfile=str(out), dfile=src.name, doraise=True,
                       invalidation_mode=py_compile.PycInvalidationMode.UNCHECKED_HASH)
    return out.read_bytes()


def _write_zip(pure: Dict[str, Path], target: Path) -> None:
    with tempfile.TemporaryDirectory(prefix="flexcosim_pyc_") as tmp:
        with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as z:
            for rel, src in sorted(pure.items()):
                z.write(src, rel)
                z.writestr(rel[:-3] + ".pyc", _compiled(src, Path(tmp)))


def _numpy_pruned(rel: Path) -> bool:
    return any(part in NUMPY_PRUNED_DIRS for part in rel.parts[:-1]) or rel.name.endswith(NUMPY_PRUNED_SUFFIXES)


def _copy_numpy(site: Path) -> Dict[str, int]:
    """Copy numpy and numpy.libs into ``site``, pruned, with compiled modules; the bytes kept and pruned."""
    import numpy

    package = Path(numpy.__file__).resolve().parent
    kept = pruned = 0
    for folder in (package, package.parent / "numpy.libs"):
        if not folder.is_dir():
            continue
        for src in sorted(folder.rglob("*")):
            rel = src.relative_to(package.parent)
            if src.is_dir() or "__pycache__" in rel.parts:
                continue
            if _numpy_pruned(rel.relative_to(rel.parts[0])):
                pruned += src.stat().st_size
                continue
            dst = site / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
            kept += src.stat().st_size
            if src.suffix == ".py":
                cache = dst.parent / "__pycache__" / f"{src.stem}.{sys.implementation.cache_tag}.pyc"
                py_compile.compile(str(src), cfile=str(cache), dfile=str(rel), doraise=True,
                                   invalidation_mode=py_compile.PycInvalidationMode.UNCHECKED_HASH)
    return {"numpy": numpy.__version__, "bytes": kept, "pruned_bytes": pruned}


def _needed(library: Path) -> Dict[str, Optional[str]]:
    """The libraries ``library`` loads (``ldd``): soname -> the file found (None: not found)."""
    done = subprocess.run(["ldd", str(library)], capture_output=True, text=True)
    found: Dict[str, Optional[str]] = {}
    for line in done.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[1] == "=>":
            found[parts[0]] = None if parts[2] == "not" else parts[2]
    return found


def _is_system(soname: str) -> bool:
    return any(soname.startswith(prefix) for prefix in SYSTEM_LIBRARIES)


def _libpython() -> Path:
    from .export import _libpython as libpython

    soname, path = libpython()
    if not path:
        raise BuildError(f"{sys.executable} has no shared libpython (Python built without --enable-shared): a "
                         f"portable FMU needs one")
    return Path(path)


_DT_NULL, _DT_STRTAB, _DT_RPATH, _DT_RUNPATH = 0, 5, 15, 29


def set_search_path(library: Path, path: str) -> bool:
    """Replace the search path (``DT_RUNPATH`` / ``DT_RPATH``) of the ELF file ``library`` by ``path``, in place.

    A Python built from source names its own ``lib`` folder there, where the
    loader would look first for the libraries it needs; ``$ORIGIN``-relative
    paths keep it inside the FMU. The string is overwritten in the string
    table, so ``path`` must be no longer than the old one. Returns False if
    the file has no search path or ``path`` does not fit (nothing changed).
    """
    import struct

    data = bytearray(library.read_bytes())
    if data[:4] != b"\x7fELF" or data[4] != 2:  # 64-bit ELF only (x86_64)
        return False
    phoff, = struct.unpack_from("<Q", data, 32)
    phentsize, phnum = struct.unpack_from("<HH", data, 54)
    loads, dynamic = [], None
    for k in range(phnum):
        p_type, _, p_offset, p_vaddr, _, p_filesz, _, _ = struct.unpack_from("<IIQQQQQQ", data, phoff + k * phentsize)
        if p_type == 1:  # PT_LOAD
            loads.append((p_vaddr, p_offset, p_filesz))
        elif p_type == 2:  # PT_DYNAMIC
            dynamic = (p_offset, p_filesz)
    if dynamic is None:
        return False
    tags: Dict[int, int] = {}
    for at in range(dynamic[0], dynamic[0] + dynamic[1], 16):
        tag, value = struct.unpack_from("<qQ", data, at)
        if tag == _DT_NULL:
            break
        tags.setdefault(tag, value)
    entry = tags.get(_DT_RUNPATH, tags.get(_DT_RPATH))
    if entry is None or _DT_STRTAB not in tags:
        return False
    strtab = next((off + tags[_DT_STRTAB] - vaddr for vaddr, off, size in loads
                   if vaddr <= tags[_DT_STRTAB] < vaddr + size), None)
    if strtab is None:
        return False
    start = strtab + entry
    old_length = data.index(b"\0", start) - start
    new = path.encode()
    if len(new) > old_length:
        return False
    data[start:start + old_length] = new + b"\0" * (old_length - len(new))
    library.write_bytes(bytes(data))
    return True


def _strip(libraries: Sequence[Path]) -> None:
    """Drop the debugging sections of the copies ``libraries`` (``strip``, where binutils has it).

    A Python built from source keeps them: libpython shrinks from 23 MB to
    about 5; the code and its symbols stay as they are.
    """
    strip = shutil.which("strip")
    if strip is None:
        return
    for library in libraries:
        library.chmod(library.stat().st_mode | 0o200)  # installed read-only
        done = subprocess.run([strip, "--strip-debug", str(library)], capture_output=True, text=True)
        if done.returncode != 0:
            raise BuildError(f"strip --strip-debug {library.name} failed: {done.stderr.strip()}")


def assemble_runtime(names: Iterable[str], dest: Path) -> dict:
    """Write the runtime for FMUs that import ``names`` into the folder ``dest``; return its manifest.

    Raises
    ------
    BuildError
        No shared libpython, numpy missing, or a library the runtime needs
        cannot be found.
    """
    names = set(names)
    if importlib.util.find_spec("numpy") is None:
        raise BuildError(f"numpy is not installed in {sys.executable}: a portable FMU bundles this Python's numpy")
    version = _version()
    lib = dest / "lib"
    home = lib / f"python{version}"
    (home / "lib-dynload").mkdir(parents=True)
    (home / "site-packages").mkdir()
    libpython = _libpython()
    shutil.copy2(libpython, lib / f"libpython{version}.so.1.0")
    pure, extensions = stdlib_files(names)
    _write_zip(pure, lib / _zip_name())
    for ext in extensions:
        shutil.copy2(ext, home / "lib-dynload" / ext.name)
    _strip([lib / f"libpython{version}.so.1.0", *sorted((home / "lib-dynload").iterdir())])
    # the building Python's lib folder out of their search paths: the runtime's lib folder instead
    set_search_path(lib / f"libpython{version}.so.1.0", "$ORIGIN")
    for ext in sorted((home / "lib-dynload").iterdir()):
        set_search_path(ext, "$ORIGIN/../..")
    numpy_info = _copy_numpy(home / "site-packages")
    # the libraries the runtime's binaries need beyond the system's: beside libpython
    extra: Dict[str, str] = {}
    for binary in [lib / f"libpython{version}.so.1.0", *sorted(dest.rglob("*.so"))]:
        for soname, path in _needed(binary).items():
            if _is_system(soname) or soname.startswith("libpython") or (path and dest.resolve() in
                                                                        Path(path).resolve().parents):
                continue
            if path is None:
                raise BuildError(f"{binary.name} needs {soname}, which the loader does not find here")
            if soname not in extra:
                shutil.copy2(path, lib / soname)
                extra[soname] = path
    manifest = {
        "python": "%d.%d.%d" % sys.version_info[:3],
        "libpython": libpython.name,
        "stdlib_zip": _zip_name(),
        "stdlib_modules": sorted(rel[:-3].replace("/", ".").removesuffix(".__init__") for rel in pure),
        "extension_modules": [ext.name for ext in extensions],
        "libraries": sorted(extra),
        "numpy": numpy_info,
        "numba": "not bundled: the bundled interpreter runs the numpy path",
        "pruned": {"stdlib": "every module the FMU does not import (beyond whole packages and the margin "
                             + ", ".join(MARGIN) + ")",
                   "numpy": "folders " + ", ".join(NUMPY_PRUNED_DIRS) + "; files "
                            + ", ".join(NUMPY_PRUNED_SUFFIXES),
                   "extension_modules": ", ".join(EXCLUDED) + " (they read or write files of the machine; hashlib "
                                                               "and uuid use their own code)"},
    }
    return manifest


_GLIBC = re.compile(r"\b(GLIBC|GLIBCXX|CXXABI)_(\d+(?:\.\d+)*)\b")


def _key(version: str) -> Tuple[int, ...]:
    return tuple(int(x) for x in version.split("."))


def glibc_floor(folder: Path, binaries: Sequence[Path] = ()) -> dict:
    """The newest glibc (and libstdc++) symbol versions any library in ``folder``, or of ``binaries``, needs.

    Read from the dynamic symbol tables (``objdump -T``): ``{"glibc": "2.x",
    "glibcxx": "3.4.y" or None, "glibc_by_file": {file: "2.x"}}``; the files
    of ``folder`` are named from it, ``binaries`` by their names.
    """
    by_file: Dict[str, str] = {}
    newest = {"GLIBC": "0", "GLIBCXX": "0"}
    files = [(path, path.relative_to(folder).as_posix()) for path in sorted(Path(folder).rglob("*.so*"))]
    for path, name in files + [(Path(b), Path(b).name) for b in binaries]:
        if not path.is_file():
            continue
        done = subprocess.run(["objdump", "-T", str(path)], capture_output=True, text=True)
        mine = "0"
        for kind, version in _GLIBC.findall(done.stdout):
            if kind in newest and _key(version) > _key(newest[kind]):
                newest[kind] = version
            if kind == "GLIBC" and _key(version) > _key(mine):
                mine = version
        by_file[name] = mine
    return {"glibc": newest["GLIBC"], "glibcxx": None if newest["GLIBCXX"] == "0" else newest["GLIBCXX"],
            "glibc_by_file": by_file}


# ------------------------------------------------------------ the FMUs
def portable_runtime(fmu: Path) -> Optional[dict]:
    """The manifest of the runtime a portable FMU carries; None for an ordinary FMU (or not an FMU of ours).

    A file that is no zip is no portable FMU either: what is wrong with it is the checks' to say.
    """
    try:
        with zipfile.ZipFile(fmu) as z:
            for name in z.namelist():
                parts = name.split("/")
                if len(parts) == 4 and parts[0] == "binaries" and parts[2] == RUNTIME and parts[3] == MANIFEST:
                    return json.loads(z.read(name))
    except zipfile.BadZipFile:
        return None
    return None


def _runtime_zip(runtime: Path, fmi: int, target: Path) -> None:
    """Zip the runtime folder under its place in an FMU of version ``fmi``: compressed once for every FMU."""
    base = f"binaries/{platform_folder(fmi)}/{RUNTIME}"
    with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as z:
        for src in sorted(runtime.rglob("*")):
            if src.is_file():
                info = zipfile.ZipInfo(f"{base}/{src.relative_to(runtime).as_posix()}", date_time=(2020, 1, 1, 0, 0, 0))
                info.external_attr = (src.stat().st_mode & 0o777) << 16
                # a zip inside the zip does not shrink again
                info.compress_type = zipfile.ZIP_STORED if src.suffix == ".zip" else zipfile.ZIP_DEFLATED
                z.writestr(info, src.read_bytes())


def _attach(fmu: Path, fmi: int, proxy: bytes, runtime_zip: Path) -> None:
    """Rewrite ``fmu`` in place: the portable front binary, and the runtime (:func:`_runtime_zip`) beside it."""
    with zipfile.ZipFile(fmu) as z:
        mid = ET.fromstring(z.read("modelDescription.xml")).find("CoSimulation").get("modelIdentifier")
        items = [(item, z.read(item)) for item in z.infolist()]
    front = binary_path(fmi, mid)
    if any(item.filename.startswith(f"binaries/{platform_folder(fmi)}/{RUNTIME}/") for item, _ in items):
        raise BuildError(f"{fmu} is portable already")
    out = fmu.with_suffix(".fmu.part")
    try:
        shutil.copyfile(runtime_zip, out)
        # appended to the runtime's archive, whose members are not compressed again
        with zipfile.ZipFile(out, "a", zipfile.ZIP_DEFLATED) as z:
            for item, data in items:
                z.writestr(item, proxy if item.filename == front else data)
        os.replace(out, fmu)
    except BaseException:  # an interrupted build leaves the ordinary FMU, not half a portable one
        out.unlink(missing_ok=True)
        raise


def make_portable(fmus: Sequence[Path], fmi: int) -> Tuple[Optional[dict], Dict[Path, List[str]]]:
    """Make the ordinary FMUs ``fmus`` of FMI version ``fmi`` portable, in place.

    One runtime, for the union of the modules the FMUs import, goes into
    each. An FMU that imports a package other than numpy and the standard
    library (a robot's plant: Pinocchio) stays ordinary.

    Returns
    -------
    manifest : dict or None
        The runtime's :data:`MANIFEST` (None if no FMU was made portable).
    left : dict
        FMU -> the packages that kept it ordinary.

    Raises
    ------
    BuildError
        An FMU does not run, or the runtime cannot be assembled.
    """
    from .export import CORE_SUFFIX, compile_proxy

    fmus = [Path(f) for f in fmus]
    if not sys.platform.startswith("linux"):
        raise BuildError(f"portable FMUs are built on Linux x86_64 only, not on {sys.platform}")
    imports = record_imports(fmus, fmi)
    left = {fmu: foreign_packages(names) for fmu, names in imports.items()}
    left = {fmu: packages for fmu, packages in left.items() if packages}
    fmus = [fmu for fmu in fmus if fmu not in left]
    if not fmus:
        return None, left
    names = set().union(*(imports[fmu] for fmu in fmus))
    with tempfile.TemporaryDirectory(prefix="flexcosim_portable_") as tmp:
        runtime = Path(tmp) / RUNTIME
        manifest = assemble_runtime(names, runtime)
        proxy_file = compile_proxy(Path(tmp), fmi, portable=True)
        # the floor counts the front binary and the packager's binary behind it too
        with zipfile.ZipFile(fmus[0]) as z:
            mid = ET.fromstring(z.read("modelDescription.xml")).find("CoSimulation").get("modelIdentifier")
            core = Path(tmp) / f"packager{CORE_SUFFIX[fmi]}.so"
            core.write_bytes(z.read(binary_path(fmi, mid, CORE_SUFFIX[fmi])))
        manifest.update(glibc_floor(runtime, [proxy_file, core]))
        (runtime / MANIFEST).write_text(json.dumps(manifest, indent=1, sort_keys=True), encoding="utf-8")
        proxy = proxy_file.read_bytes()
        _runtime_zip(runtime, fmi, Path(tmp) / "runtime.zip")
        for fmu in fmus:
            _attach(fmu, fmi, proxy, Path(tmp) / "runtime.zip")
    return manifest, left


__all__ = ["make_portable", "portable_runtime", "record_imports", "foreign_packages", "set_search_path",
           "assemble_runtime", "glibc_floor",
           "runner_arguments", "stdlib_files", "RUNTIME", "MANIFEST", "SYSTEM_LIBRARIES"]
