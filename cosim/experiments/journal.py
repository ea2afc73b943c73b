"""The journal of a study: its rows as JSON lines, written as they arrive, read back to resume.

A study that is stopped half-way (killed, interrupted, a machine gone) keeps
every row it had in its ``rows.jsonl``; run again with the journal, it runs
only the tasks without a row. The file's first line may be a *header* (what
the rows were computed with: sweep kind, horizon, step, bound): a journal of
another study then contributes nothing.

JSON has no NaN: a metric that is NaN is written ``null`` and read back as
NaN; ``diverged_at`` and ``cause`` keep None (``diverged_at`` None means "did
not diverge"). A truncated last line (the study was killed while writing it)
is ignored.
"""
from __future__ import annotations

import contextlib
import json
import math
from pathlib import Path
from typing import Callable, Dict, Hashable, Iterator, List, Mapping, Optional, Sequence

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


class Journal:
    """The ``rows.jsonl`` of a study.

    Parameters
    ----------
    path : path-like
    key : callable
        ``key(row)``: the key of the task a row belongs to (None for a line
        that is no task's, such as the header).
    """

    def __init__(self, path, key: Callable[[Mapping[str, object]], Optional[Hashable]]):
        self.path = Path(path)
        self.key = key

    def lines(self, header: Optional[Mapping[str, object]] = None) -> List[Row]:
        """Every readable line, parsed; none when ``header`` is given and the first line is not it."""
        if not self.path.exists():
            return []
        text = self.path.read_text().splitlines()
        if header is not None:
            try:
                if not text or json.loads(text[0]) != strict(dict(header)):
                    return []
            except json.JSONDecodeError:
                return []
        rows = []
        for item in text:
            try:
                rows.append(json.loads(item))
            except json.JSONDecodeError:
                continue  # a line cut by a kill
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

    @contextlib.contextmanager
    def writer(self, header: Optional[Mapping[str, object]] = None, rows: Sequence[Mapping[str, object]] = (),
               append: bool = False) -> Iterator[Callable[[Mapping[str, object]], None]]:
        """A function that adds a row to the journal (flushed at once), for the ``with`` block.

        The journal is started afresh with ``header`` and ``rows`` (the ones
        resumed), or with ``append`` continued (a line cut by a kill stays
        behind on a line of its own, unread).
        """
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # a line cut by a kill must not swallow the first row appended after it
        cut = append and self.path.exists() and self.path.stat().st_size > 0 \
            and not self.path.read_bytes().endswith(b"\n")
        with open(self.path, "a" if append else "w") as stream:
            if cut:
                stream.write("\n")

            def keep(row: Mapping[str, object]) -> None:
                stream.write(line(row) + "\n")
                stream.flush()

            if header is not None:
                keep(header)
            for row in rows:
                keep(row)
            yield keep
