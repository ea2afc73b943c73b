"""The journal of a study: its rows as JSON lines, written as they arrive, read back to resume.

A study that is stopped half-way (killed, interrupted, a machine gone) keeps
every row it had in its ``rows.jsonl``; run again with the journal, it runs
only the tasks without a row. The file's first line may be a *header* (what
the rows were computed with: sweep kind, horizon, step, bound): a journal of
another study then contributes nothing.

JSON has no NaN: a metric that is NaN is written ``null`` and read back as
NaN; ``diverged_at`` and ``cause`` keep None (``diverged_at`` None means "did
not diverge").

A kill can stop the study at any byte of the journal, and the journal is
still good:

* a row is one ``write`` of its line and newline to the end of the file,
  flushed to the disk before the study goes on; a write that fails (a full
  disk) is cut back off, so the file holds whole rows only;
* a last line without its newline is a row cut by a kill when it is not a
  whole JSON object: reading drops it with a one-line note (its task runs
  again), and a writer that continues the journal first cuts it off, so it
  is never glued to the next row; a whole object that only lacks its newline
  is a row, and gets the newline;
* a journal started afresh (a sweep's header and the rows it resumed) is
  written aside and renamed over the old one (:func:`cosim.fmi.atomic.replaced`):
  a kill while rewriting it leaves the old journal, never a shorter one.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import sys
from pathlib import Path
from typing import Callable, Dict, Hashable, Iterator, List, Mapping, Optional, Sequence, Tuple

from ..fmi.atomic import failure, replaced
from .jsonio import strict

Row = Dict[str, object]
#: Columns whose None is a value of its own, not a NaN written as ``null``.
NONE_COLUMNS = ("diverged_at", "cause")


def line(row: Mapping[str, object]) -> str:
    """One journal line of ``row`` (strict JSON, no NaN), without the newline."""
    return json.dumps(strict(dict(row)), allow_nan=False)


def restored(row: Mapping[str, object]) -> Row:
    """A row read from a journal with its ``null`` metrics back to NaN."""
    return {k: (math.nan if v is None and k not in NONE_COLUMNS else v) for k, v in row.items()}


def _parsed(text: bytes) -> Optional[Row]:
    """The JSON object of one line, None when it is not one (cut, or not JSON)."""
    try:
        value = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    return value if isinstance(value, dict) else None


def _to_stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


class Journal:
    """The ``rows.jsonl`` of a study.

    Parameters
    ----------
    path : path-like
    key : callable
        ``key(row)``: the key of the task a row belongs to (None for a line
        that is no task's, such as the header).
    note : callable, optional
        ``note(text)`` is told, in one line, of what reading drops: a last
        line cut by a kill, a line that is not a row. Default: printed on
        stderr.
    """

    def __init__(self, path, key: Callable[[Mapping[str, object]], Optional[Hashable]],
                 note: Optional[Callable[[str], None]] = None):
        self.path = Path(path)
        self.key = key
        self.note = _to_stderr if note is None else note
        # (size, cut) of the file whose cut last line was last noted: said once, not by each reader
        self._noted: Optional[Tuple[int, int]] = None

    def _split(self, data: bytes) -> Tuple[List[bytes], int]:
        """The lines of ``data`` that are whole, and how many bytes of it they take.

        A last line without its newline counts when it is a whole JSON object
        (it lacks only the newline); otherwise it was cut by a kill and is
        left out, with a note.
        """
        end = data.rfind(b"\n") + 1
        lines = data[:end].splitlines()
        tail = data[end:]
        if tail:
            if _parsed(tail) is not None:
                lines.append(tail)
                end = len(data)
            elif self._noted != (len(data), end):
                self._noted = (len(data), end)
                self.note(f"{self.path}: dropped its last line, cut off after {len(tail)} bytes when the run "
                          f"that wrote it was stopped; its task runs again")
        return lines, end

    def lines(self, header: Optional[Mapping[str, object]] = None) -> List[Row]:
        """Every row of the journal, parsed; none when ``header`` is given and the first line is not it.

        A cut last line is dropped (with a note); so is any other line that is
        not a JSON object.
        """
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            return []
        text, _ = self._split(data)
        if header is not None and (not text or _parsed(text[0]) != strict(dict(header))):
            return []
        rows = []
        for number, item in enumerate(text, start=1):
            row = _parsed(item)
            if row is None:
                self.note(f"{self.path}: line {number} is not a row (skipped)")
                continue
            rows.append(row)
        return rows

    def rows(self, tasks: Sequence, header: Optional[Mapping[str, object]] = None) -> Dict[Hashable, Row]:
        """The journal's rows of ``tasks`` (each with ``key`` and ``owns(row)``), by task key.

        A row counts only if its task owns it (the same sample, not merely the
        same key); of several rows of one task the last wins.
        """
        wanted = {t.key: t for t in tasks}
        kept: Dict[Hashable, Row] = {}
        for row in self.lines(header):
            task = wanted.get(self.key(row))
            if task is not None and task.owns(row):
                kept[task.key] = restored(row)
        return kept

    def _mend(self) -> None:
        """Make the journal end with a whole row and its newline: a cut last line is cut off."""
        try:
            with open(self.path, "rb+") as stream:
                data = stream.read()
                _, end = self._split(data)
                if end < len(data):
                    stream.truncate(end)
                elif data and not data.endswith(b"\n"):
                    stream.write(b"\n")
                else:
                    return
                stream.flush()
                os.fsync(stream.fileno())
        except FileNotFoundError:
            return
        except OSError as exc:
            raise failure(exc, self.path) from None

    def _append(self, fd: int, row: Mapping[str, object]) -> None:
        """Add ``row`` at the end, on the disk when this returns; a write that fails leaves no part of it.

        An interrupt once the whole line is written keeps the row: it is finished.
        """
        data = memoryview((line(row) + "\n").encode())
        start = os.lseek(fd, 0, os.SEEK_END)
        written = 0
        try:
            while written < len(data):
                written += os.write(fd, data[written:])
            os.fsync(fd)
        except BaseException as exc:  # a full disk, or an interrupt between two parts of the line
            if isinstance(exc, OSError) or written < len(data):
                with contextlib.suppress(OSError):
                    os.ftruncate(fd, start)
            if isinstance(exc, OSError):
                raise failure(exc, self.path) from None
            raise

    @contextlib.contextmanager
    def writer(self, header: Optional[Mapping[str, object]] = None, rows: Sequence[Mapping[str, object]] = (),
               append: bool = False) -> Iterator[Callable[[Mapping[str, object]], None]]:
        """A function that adds a row to the journal (on the disk when it returns), for the ``with`` block.

        The journal is started afresh with ``header`` and ``rows`` (the ones
        resumed), written aside and renamed over the old journal; or, with
        ``append``, continued after its last whole row (a cut last line is
        cut off first). ``header`` and ``rows`` are for a fresh start only.

        Raises
        ------
        OSError
            Naming the journal, when it cannot be written (a full disk, a
            read-only folder); the journal then holds whole rows only.
        """
        if append and (header is not None or rows):
            raise ValueError("a continued journal takes no header or rows: they start a journal afresh")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise failure(exc, self.path.parent) from None
        if append:
            self._mend()
        else:
            with replaced(self.path, "wb") as stream:
                for row in ([] if header is None else [header]) + list(rows):
                    stream.write((line(row) + "\n").encode())
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
        except OSError as exc:
            raise failure(exc, self.path) from None
        try:
            yield lambda row: self._append(fd, row)
        finally:
            os.close(fd)
