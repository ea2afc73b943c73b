"""Row tables of the studies: ``<name>.csv`` (and ``.parquet``), and an exact comparison of two.

Each table is written aside and renamed (:func:`cosim.fmi.atomic.replaced`): a
table that could not be written whole (a full disk) is not there at all.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import List, Mapping, Sequence

from ..fmi.atomic import replaced


def columns(rows: Sequence[Mapping[str, object]]) -> List[str]:
    """Column names in first-seen order."""
    names: List[str] = []
    for row in rows:
        names.extend(k for k in row if k not in names)
    return names


def _csv_cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)  # shortest exact round trip
    return str(value)


def write_table(rows: Sequence[Mapping[str, object]], out: Path, name: str = "sweep") -> List[Path]:
    """``<name>.csv`` always, ``<name>.parquet`` too when pyarrow is installed.

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    OSError
        Naming the table that could not be written (a full disk, a read-only folder).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = columns(rows)
    path = out / f"{name}.csv"
    with replaced(path, "w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(names)
        for row in rows:
            writer.writerow([_csv_cell(row.get(c)) for c in names])
    written = [path]
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return written
    table = pa.table({c: [row.get(c) for row in rows] for c in names})
    with replaced(out / f"{name}.parquet", "wb") as stream:
        pq.write_table(table, stream)
    written.append(out / f"{name}.parquet")
    return written


def same_rows(a: Sequence[Mapping[str, object]], b: Sequence[Mapping[str, object]]) -> bool:
    """Whether two tables are equal value for value (NaN equal to NaN)."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        if x.keys() != y.keys():
            return False
        for k in x:
            u, v = x[k], y[k]
            if isinstance(u, float) and isinstance(v, float) and math.isnan(u) and math.isnan(v):
                continue
            if u != v:
                return False
    return True
