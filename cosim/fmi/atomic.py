"""Files written aside and renamed: a reader finds the old file or the whole new one, never half of one.

Every result the project writes (FMUs, result tables, metrics, summaries, figures, the rewrite of a
study's journal) goes through :func:`replaced`: the content goes to a hidden temporary file in the
target's own folder (``.NAME.XXXX.part``, so that the rename cannot cross file systems), is flushed
to the disk, and only then renamed over the target by ``os.replace``, which is atomic on POSIX and
Windows. When writing fails (a full disk, a folder made read-only, a kill), the temporary file is
removed where the process still can, and the target keeps its old content or stays absent.

A failure is an ``OSError`` that names the *target* (``exc.filename``) and the system's reason
(``exc.strerror``), so that a command can print one line such as ``results/x/results.csv: No space
left on device``; the temporary file's name is of no use to a user.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import IO, Iterator, Union

PathLike = Union[str, "os.PathLike[str]"]

# read once: setting the mask to read it is not safe while other threads make files
_UMASK = os.umask(0o022)
os.umask(_UMASK)


def fsync_folder(folder: PathLike) -> None:
    """Make a rename in ``folder`` durable (a no-op where folders cannot be opened, as on Windows)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems refuse fsync on a folder; the rename itself is done
    finally:
        os.close(fd)


def failure(exc: OSError, path: PathLike) -> OSError:
    """``exc`` as an ``OSError`` of the same errno (so the same subclass) that names ``path``."""
    if exc.errno is None:
        return OSError(f"{path}: {exc}")
    return OSError(exc.errno, exc.strerror or os.strerror(exc.errno), str(path))


@contextlib.contextmanager
def replaced(path: PathLike, mode: str = "w", **options) -> Iterator[IO]:
    """A stream whose content replaces ``path`` when the ``with`` block ends without an exception.

    Parameters
    ----------
    path : path-like
        The file to write; its folder must exist.
    mode : {"w", "wb"}
        Text or binary.
    **options
        Passed to ``open`` (``newline``, ``encoding``).

    Yields
    ------
    file object
        Open on the temporary file beside ``path``.

    Raises
    ------
    OSError
        Naming ``path`` when the temporary file cannot be made, written, flushed or renamed; the
        temporary file is then removed and ``path`` is as it was. Any other exception of the
        block also removes it and is re-raised as it is.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"mode {mode!r}: a replaced file is written from its start, 'w' or 'wb'")
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    try:
        fd, temp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=folder)
    except OSError as exc:
        raise failure(exc, path) from None
    try:
        # mkstemp makes the file 0600; a result is as readable as any file the user makes
        os.chmod(temp, 0o666 & ~_UMASK)
        with os.fdopen(fd, mode, **options) as stream:
            fd = -1
            yield stream
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temp, path)
    except BaseException as exc:
        if fd >= 0:
            os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(temp)
        if isinstance(exc, OSError):
            raise failure(exc, path) from None
        raise
    fsync_folder(folder)


def write_text(path: PathLike, text: str, encoding: str = "utf-8") -> Path:
    """Replace ``path`` by ``text`` (:func:`replaced`); return the path."""
    with replaced(path, "w", encoding=encoding) as stream:
        stream.write(text)
    return Path(path)


def write_bytes(path: PathLike, data: bytes) -> Path:
    """Replace ``path`` by ``data`` (:func:`replaced`); return the path."""
    with replaced(path, "wb") as stream:
        stream.write(data)
    return Path(path)
