"""Opening an FMU file: one clear error for a file that is not an FMU, and nothing left behind.

fmpy reads whatever it is given: a file that is not a ZIP archive ends in
``zipfile.BadZipFile``, one without ``modelDescription.xml`` in a
``KeyError``, and :func:`fmpy.extract` makes its temporary folder before it
opens the archive, so a failed extraction leaves an empty folder. Every place
the project reads an FMU goes through :func:`read_description` or
:func:`extract_fmu`, which raise :class:`~cosim.engine.errors.UnsupportedFMUError`
with one line naming the file (and the component it was meant for) and remove
what they made.
"""
from __future__ import annotations

import os
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Optional, Union

from .errors import UnsupportedFMUError

PathLike = Union[str, os.PathLike]


def label(path: PathLike, component: Optional[str] = None) -> str:
    """``"dir/Plant.fmu (component plant)"``: how errors name an FMU file."""
    return f"{path}" + (f" (component {component})" if component else "")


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


def check_fmu_file(path: PathLike, component: Optional[str] = None) -> None:
    """Raise if ``path`` cannot be an FMU (see :func:`why_not_an_fmu`).

    Raises
    ------
    UnsupportedFMUError
        ``"<path> (component <name>) is not an FMU: not a ZIP archive"``.
    """
    why = why_not_an_fmu(path)
    if why == "no such file":
        raise UnsupportedFMUError(f"{label(path, component)}: no such file")
    if why is not None:
        raise UnsupportedFMUError(f"{label(path, component)} is not an FMU: {why}")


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
        text = "; ".join(line.strip() for line in str(exc).splitlines() if line.strip()) or type(exc).__name__
        raise UnsupportedFMUError(f"{label(path, component)}: cannot read its modelDescription.xml: "
                                  f"{text}") from None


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
