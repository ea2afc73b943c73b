"""Generated sections of a Markdown file: text between two marker comments.

``flexcosim report --readme``, ``flexcosim bench --readme`` and ``flexcosim
learn --readme`` write their tables into the documentation's pages this way
(docs/results.md, docs/studies/speed.md, docs/studies/learning.md), so the
tables are never typed by hand.
"""
from __future__ import annotations

from pathlib import Path

from ..fmi.atomic import write_text


def replace_between_markers(path: Path, text: str, begin: str, end: str) -> None:
    """Put ``text`` between the markers ``begin`` and ``end`` of ``path`` (the file is replaced whole)."""
    content = path.read_text()
    if begin not in content or end not in content:
        raise ValueError(f"{path} has no markers ({begin} ... {end})")
    head, rest = content.split(begin, 1)
    _, tail = rest.split(end, 1)
    write_text(path, f"{head}{begin}\n{text}{end}{tail}")
