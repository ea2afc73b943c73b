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
"""
from __future__ import annotations

import os
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import List, Optional, Union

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
    from fmpy import extract

    check_fmu_file(path, component)
    unzipdir = tempfile.mkdtemp(prefix=prefix, dir=None if folder is None else str(folder))
    try:
        return str(extract(str(path), unzipdir=unzipdir))
    except BaseException as exc:
        shutil.rmtree(unzipdir, ignore_errors=True)
        if isinstance(exc, Exception) and not isinstance(exc, OSError):
            raise UnsupportedFMUError(f"{label(path, component)} cannot be unpacked: {exc}") from None
        raise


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
