"""Opening an FMU file: one clear error for a file that is not an FMU, and nothing left behind.

fmpy reads whatever it is given: a file that is not a ZIP archive ends in
``zipfile.BadZipFile``, one without ``modelDescription.xml`` in a
``KeyError``, and :func:`fmpy.extract` makes its temporary folder before it
opens the archive, so a failed extraction leaves an empty folder. Every place
the project reads an FMU goes through :func:`read_description` or
:func:`extract_fmu`, which raise :class:`~cosim.engine.errors.UnsupportedFMUError`
with one line naming the file (and the component it was meant for) and remove
what they made.

An FMU whose modelDescription is fine can still be unusable here: no binary
for this platform (fmpy then fails with "Cannot find shared library" deep in a
traceback) or, for a Python FMU (pythonfmu's ``resources/slavemodule.txt``),
its Python code missing (the FMU's instantiation fails with no reason given).
:func:`why_not_runnable` finds both by looking into the archive or folder,
before anything is loaded; :func:`check_fmu_file` raises for them with ``runnable``.

Instances made from one FMU file share its extraction (:func:`acquire_extraction`,
:func:`release_extraction`): one folder per file and process, named after the file's identity
(path, device, inode, size, modification time) and the process id, removed when its last user
releases it (or at exit) and unpacked to the same name when the file is used again. The name is
what matters: a Python FMU's core library (pythonfmu's binary) cannot be unloaded (it has
``STB_GNU_UNIQUE`` symbols), so every new folder loads it anew, about 97 kB that stay in the
process per master, whereas the dynamic loader finds a library it already holds by its path.
A rebuilt file has another identity, hence another folder and a fresh extraction.
"""
from __future__ import annotations

import atexit
import hashlib
import os
import shutil
import stat
import tempfile
import threading
import zipfile
from pathlib import Path
from typing import Dict, List, Optional, Union

from .errors import UnsupportedFMUError

PathLike = Union[str, os.PathLike]


def label(path: PathLike, component: Optional[str] = None) -> str:
    """``"dir/Plant.fmu (component plant)"``: how errors name an FMU file."""
    return f"{path}" + (f" (component {component})" if component else "")


def one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line (fmpy's and lxml's errors span several)."""
    return "; ".join(line.strip() for line in str(exc).splitlines() if line.strip()) or type(exc).__name__


def why_not_an_fmu(path: PathLike) -> Optional[str]:
    """Why ``path`` cannot be an FMU (``"no such file"``, ``"not a ZIP archive"``, ...), or None.

    An extracted FMU (a folder with ``modelDescription.xml``) is accepted.
    Only the archive's directory is read, not its content.
    """
    path = Path(path)
    if path.is_dir():
        return None if (path / "modelDescription.xml").is_file() else "a folder without modelDescription.xml"
    if not path.exists():
        return "no such file"
    if not path.is_file():
        return "not a file"
    try:
        if not zipfile.is_zipfile(path):
            return "not a ZIP archive"
        with zipfile.ZipFile(path) as archive:
            if "modelDescription.xml" not in archive.namelist():
                return "a ZIP archive without modelDescription.xml"
    except (OSError, zipfile.BadZipFile) as exc:
        return f"unreadable ({exc})"
    return None


def check_fmu_file(path: PathLike, component: Optional[str] = None, runnable: bool = False) -> None:
    """Raise if ``path`` cannot be an FMU (see :func:`why_not_an_fmu`) or, with ``runnable``, cannot
    run here (:func:`why_not_runnable`).

    Raises
    ------
    UnsupportedFMUError
        ``"<path> (component <name>) is not an FMU: not a ZIP archive"``,
        ``"<path> (component <name>): no binary for this platform
        (binaries/linux64/Plant.so is missing)"``.
    """
    why = why_not_an_fmu(path)
    if why == "no such file":
        raise UnsupportedFMUError(f"{label(path, component)}: no such file")
    if why is not None:
        raise UnsupportedFMUError(f"{label(path, component)} is not an FMU: {why}")
    why = why_not_runnable(path) if runnable else None
    if why is not None:
        raise UnsupportedFMUError(f"{label(path, component)}: {why}")


def read_description(path: PathLike, component: Optional[str] = None, validate: bool = False):
    """fmpy's ``ModelDescription`` of the FMU (file or extracted folder) at ``path``.

    Parameters
    ----------
    path : path-like
        ``.fmu`` file or extracted FMU folder.
    component : str, optional
        The instance the FMU is for, named in errors.
    validate : bool
        fmpy's schema checks (off by default: names, types and ranges are
        what the callers need, and third-party FMUs that fmpy flags still run).

    Raises
    ------
    UnsupportedFMUError
        Not an FMU, or a modelDescription.xml that cannot be parsed.
    """
    from fmpy import read_model_description

    check_fmu_file(path, component)
    try:
        return read_model_description(str(path), validate=validate)
    except Exception as exc:  # fmpy raises bare Exception (and lxml's errors) on a bad modelDescription
        raise UnsupportedFMUError(f"{label(path, component)}: cannot read its modelDescription.xml: "
                                  f"{one_line(exc)}") from None


def extract_fmu(path: PathLike, component: Optional[str] = None, prefix: str = "fmu_",
                folder: Optional[PathLike] = None) -> str:
    """Unpack the FMU at ``path`` into a new temporary folder; return the folder.

    Parameters
    ----------
    path : path-like
        The ``.fmu`` file.
    component : str, optional
        Named in errors.
    prefix : str
        Of the temporary folder's name.
    folder : path-like, optional
        Where the temporary folder is made (default: the temporary folder).

    Raises
    ------
    UnsupportedFMUError
        Not an FMU, or an archive fmpy refuses to unpack; the folder is removed.
    """
    check_fmu_file(path, component)
    return _unpack(path, component, tempfile.mkdtemp(prefix=prefix, dir=None if folder is None else str(folder)))


def _unpack(path: PathLike, component: Optional[str], unzipdir: str) -> str:
    """Unpack the FMU at ``path`` into the existing empty folder ``unzipdir``, removed if that fails."""
    from fmpy import extract

    try:
        return str(extract(str(path), unzipdir=unzipdir))
    except BaseException as exc:
        shutil.rmtree(unzipdir, ignore_errors=True)
        if isinstance(exc, Exception) and not isinstance(exc, OSError):
            raise UnsupportedFMUError(f"{label(path, component)} cannot be unpacked: {exc}") from None
        raise


# ------------------------------------------------------ shared extractions
#: This process's extractions in use: the file's identity -> [folder, users].
_SHARED: Dict[tuple, list] = {}
_SHARED_LOCK = threading.Lock()
_SHARED_PREFIX = "flexcosim_fmu_"


def file_identity(path: PathLike) -> tuple:
    """``(real path, device, inode, size, mtime in ns)`` of a file: a rebuilt or replaced FMU differs."""
    st = os.stat(path)
    return os.path.realpath(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns


def _shared_folder(key: tuple) -> str:
    """The folder this process unpacks the file of identity ``key`` into: the same name every time."""
    digest = hashlib.sha256(repr(key).encode()).hexdigest()[:20]
    return os.path.join(tempfile.gettempdir(), f"{_SHARED_PREFIX}{os.getpid()}_{digest}")


def _make_folder(path: PathLike, component: Optional[str], key: tuple) -> str:
    """Unpack into :func:`_shared_folder`; into a new folder of another name if that name is not ours."""
    folder = _shared_folder(key)
    try:
        st = os.lstat(folder)
    except FileNotFoundError:
        pass
    else:
        if not (stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid()):
            return extract_fmu(path, component, prefix=_SHARED_PREFIX)
        # left by a killed process that had this process's id
        shutil.rmtree(folder)
    os.mkdir(folder, 0o700)
    return _unpack(path, component, folder)


def acquire_extraction(path: PathLike, component: Optional[str] = None) -> str:
    """The folder the FMU file at ``path`` is unpacked in, for one more user; see the module docstring.

    Thread-safe. Each call must be matched by one :func:`release_extraction` of the folder.

    Raises
    ------
    UnsupportedFMUError
        As :func:`extract_fmu`.
    """
    check_fmu_file(path, component)
    key = file_identity(path)
    with _SHARED_LOCK:
        entry = _SHARED.get(key)
        if entry is None or not os.path.isdir(entry[0]):
            entry = _SHARED[key] = [_make_folder(path, component, key), entry[1] if entry else 0]
        entry[1] += 1
        return entry[0]


def release_extraction(folder: str) -> None:
    """One user fewer of ``folder`` (from :func:`acquire_extraction`); the last one removes it."""
    with _SHARED_LOCK:
        for key, entry in _SHARED.items():
            if entry[0] == folder:
                entry[1] -= 1
                if entry[1] <= 0:
                    del _SHARED[key]
                    # under the lock: a thread acquiring the file again unpacks it under this name
                    shutil.rmtree(folder, ignore_errors=True)
                return


def shared_extractions() -> Dict[str, int]:
    """Folder -> users of the extractions this process holds."""
    with _SHARED_LOCK:
        return {folder: users for folder, users in _SHARED.values()}


_OWNER = os.getpid()


def _remove_shared() -> None:
    """At exit: remove the extractions still in use (a master never closed), in their own process only."""
    if os.getpid() != _OWNER:
        return
    with _SHARED_LOCK:
        folders = [folder for folder, _ in _SHARED.values()]
        _SHARED.clear()
    for folder in folders:
        shutil.rmtree(folder, ignore_errors=True)


def _forget_in_child() -> None:
    """A forked child owns none of its parent's extractions (their names carry the parent's id)."""
    global _OWNER, _SHARED_LOCK
    _OWNER = os.getpid()
    _SHARED_LOCK = threading.Lock()
    _SHARED.clear()


atexit.register(_remove_shared)
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_in_child)


def _members(path: Path) -> List[str]:
    """The files of an FMU archive or extracted folder, as ``/``-separated paths relative to its root."""
    if path.is_dir():
        return [p.relative_to(path).as_posix() for p in path.rglob("*") if p.is_file()]
    with zipfile.ZipFile(path) as archive:
        return [name for name in archive.namelist() if not name.endswith("/")]


def _read_member(path: Path, name: str) -> bytes:
    if path.is_dir():
        return (path / name).read_bytes()
    with zipfile.ZipFile(path) as archive:
        return archive.read(name)


def why_not_runnable(path: PathLike) -> Optional[str]:
    """What keeps the FMU at ``path`` from running on this platform, or None.

    Looked for without loading anything: ``"no binary for this platform
    (binaries/linux64/Plant.so is missing)"`` and, for a Python FMU
    (``resources/slavemodule.txt`` names its entry script), ``"no Python
    code (resources/plant.py is missing)"`` or the folder of packages the
    entry script loads from (``resources/NAME/``, the builder's layout)
    missing. Also :func:`why_not_an_fmu`'s reasons, and a modelDescription
    without Co-Simulation. An FMU whose modelDescription cannot be parsed is
    left to :func:`read_description`, which says why.
    """
    from xml.etree import ElementTree as ET

    import fmpy

    path = Path(path)
    why = why_not_an_fmu(path)
    if why is not None:
        return why
    try:
        members = set(_members(path))
        root = ET.fromstring(_read_member(path, "modelDescription.xml"))
    except (OSError, zipfile.BadZipFile, ET.ParseError):
        return None
    cosim = root.find("CoSimulation")
    if cosim is None or not cosim.get("modelIdentifier"):
        return "no Co-Simulation interface in its modelDescription.xml"
    platform = fmpy.platform_tuple if root.get("fmiVersion", "").startswith("3.") else fmpy.platform
    binary = f"binaries/{platform}/{cosim.get('modelIdentifier')}{fmpy.sharedLibraryExtension}"
    if binary not in members:
        return f"no binary for this platform ({binary} is missing)"
    if "resources/slavemodule.txt" not in members:
        return None
    module = _read_member(path, "resources/slavemodule.txt").decode("utf-8", "replace").strip()
    script = f"resources/{module}.py"
    if script not in members:
        return f"no Python code ({script}, named by resources/slavemodule.txt, is missing)"
    # the builder's entry script loads the model's packages from the folder of its own name beside it
    if f'"{module}"' in _read_member(path, script).decode("utf-8", "replace") \
            and not any(m.startswith(f"resources/{module}/") for m in members):
        return f"no Python code (the package folder resources/{module}/ that {script} loads is missing)"
    return None


def fmi_version(path: PathLike) -> str:
    """The ``fmiVersion`` of an FMU file or extracted folder ('' if unreadable)."""
    from xml.etree import ElementTree as ET

    path = Path(path)
    try:
        if path.is_dir():
            data = (path / "modelDescription.xml").read_bytes()
        else:
            with zipfile.ZipFile(path) as z:
                data = z.read("modelDescription.xml")
        return ET.fromstring(data).get("fmiVersion", "")
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError):
        return ""
