"""What a run returns: a numpy structured array with ``time`` first, its files, and input tables.

:func:`_to_result` builds it from the master's float64 record buffer, one
field per recorded variable typed by its FMI type group; :func:`write_csv`
writes it in the format ``fmpy.util.read_csv`` reads, :func:`write_result`
in the format its file name says (CSV, Parquet, or the array itself with
``numpy.save``); both write aside and rename (:func:`cosim.fmi.atomic.replaced`),
so a result that could not be written whole is not there at all. :func:`read_input_csv` reads a table of input signals in
fmpy's ``input=`` convention.
"""
from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from ..fmi.atomic import replaced

_RESULT_DTYPE = {"Real": np.float64, "Integer": np.int32, "Boolean": np.bool_}


def _to_result(rows: np.ndarray, columns: Sequence[tuple[str, str]]) -> np.ndarray:
    """Structured array (``time`` first) from the float64 record buffer."""
    dtype = [("time", np.float64)] + [(name, _RESULT_DTYPE[group]) for name, group in columns]
    result = np.empty(rows.shape[0], dtype=dtype)
    result["time"] = rows[:, 0]
    for j, (name, group) in enumerate(columns, start=1):
        result[name] = rows[:, j] != 0 if group == "Boolean" else rows[:, j]
    return result


def write_csv(result: np.ndarray, path: str | os.PathLike) -> None:
    """Write a result as CSV in the format ``fmpy.util.read_csv`` reads.

    A header of double-quoted names, then one line per row; floats with 17
    significant digits (exact round trip), Booleans as 0/1.

    Parameters
    ----------
    result : numpy.ndarray
        Structured array of shape (rows,), as returned by :func:`simulate`.
    path : str or os.PathLike

    Raises
    ------
    OSError
        Naming ``path``, when it cannot be written (a full disk, a read-only folder).
    """
    names = result.dtype.names
    formats = []
    for name in names:
        kind = result.dtype[name].kind
        formats.append("%.17g" if kind == "f" else "%d")
    table = np.column_stack([result[name].astype(np.float64 if kind == "f" else np.int64)
                             for name, kind in ((n, result.dtype[n].kind) for n in names)]) \
        if len(result) else np.empty((0, len(names)))
    with replaced(path, "w", newline="\n") as stream:
        stream.write(",".join(f'"{n}"' for n in names) + "\n")
        np.savetxt(stream, table, fmt=formats, delimiter=",")


#: the suffixes :func:`write_result` knows, and what each file holds
RESULT_FORMATS = {".csv": "CSV, fmpy.util.read_csv reads it",
                  ".parquet": "Apache Parquet, needs pyarrow",
                  ".npy": "the structured result array, numpy.load reads it"}


def check_result_name(path: str | os.PathLike) -> str:
    """The suffix of a result file name, checked: one of :data:`RESULT_FORMATS`, pyarrow there for Parquet.

    Raises
    ------
    ValueError
        Another suffix, or ``.parquet`` without pyarrow installed (one line each).
    """
    suffix = Path(path).suffix.lower()
    if suffix not in RESULT_FORMATS:
        raise ValueError(f"{path}: the result file name ends in {', '.join(RESULT_FORMATS)} "
                         f"(it chooses the format)")
    if suffix == ".parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise ValueError(f"{path}: Parquet needs pyarrow (pip install pyarrow), "
                             f"or name a .csv or .npy file") from None
    return suffix


def write_result(result: np.ndarray, path: str | os.PathLike) -> Path:
    """Write a result in the format its file name's suffix chooses (:data:`RESULT_FORMATS`).

    Parameters
    ----------
    result : numpy.ndarray
        Structured array of shape (rows,), ``time`` first.
    path : str or os.PathLike
        ``*.csv`` (:func:`write_csv`), ``*.parquet`` (one column per field, same types) or
        ``*.npy`` (``numpy.save`` of the array, as fmpy's ``simulate_fmu`` returns one).

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    OSError
        Naming ``path``, when it cannot be written (a full disk, a read-only folder).
    """
    path = Path(path)
    suffix = check_result_name(path)
    if suffix == ".csv":
        write_csv(result, path)
        return path
    with replaced(path, "wb") as stream:
        if suffix == ".npy":
            np.save(stream, result, allow_pickle=False)
        else:
            import pyarrow as pa
            import pyarrow.parquet as pq

            pq.write_table(pa.table({name: result[name] for name in result.dtype.names}), stream)
    return path


def every_kth(result: np.ndarray, k: int, n_steps: int) -> np.ndarray:
    """The rows the master records with ``record_every=k``: every k-th point and the one at the end.

    ``result`` holds one row per communication point ``0 .. n_steps`` (fewer when the run stopped
    early: then the rows it has, at the same points).
    """
    rows = np.arange(0, n_steps + 1, k)
    if rows[-1] != n_steps:
        rows = np.append(rows, n_steps)
    return result[rows[rows < len(result)]]


def read_input_csv(path: str | os.PathLike) -> np.ndarray:
    """A table of input signals from a CSV file, in fmpy's ``input=`` convention.

    The header names the columns: ``time`` first, then one ``instance.variable`` per input
    (double quotes optional, as ``fmpy.util.read_csv`` writes them); lines starting with ``#``
    are skipped. The master interpolates each column linearly between rows
    (:func:`cosim.engine.plan.with_input_table`).

    Returns
    -------
    numpy.ndarray
        Structured array of shape (rows,), float64 fields ``time`` and one per input.

    Raises
    ------
    ValueError
        One line naming the file: unreadable, no ``time`` first, a cell that is not a finite
        number, times that do not increase.
    """
    try:
        with open(path, newline="") as stream:
            lines = [row for row in csv.reader(stream) if row and not row[0].lstrip().startswith("#")]
    except OSError as exc:
        raise ValueError(f"{path}: cannot read it ({exc.strerror})") from None
    if not lines:
        raise ValueError(f"{path}: empty")
    header = [name.strip().strip('"') for name in lines[0]]
    if header[0] != "time" or len(header) < 2:
        raise ValueError(f"{path}: the header must be time, then one column per input, not {','.join(header)}")
    if len(set(header)) != len(header):
        raise ValueError(f"{path}: a column name comes twice in {','.join(header)}")
    table = np.empty(len(lines) - 1, dtype=[(name, np.float64) for name in header])
    for r, row in enumerate(lines[1:]):
        if len(row) != len(header):
            raise ValueError(f"{path}: data row {r + 1} has {len(row)} cells, the header {len(header)}")
        for name, cell in zip(header, row):
            try:
                value = float(cell)
            except ValueError:
                value = math.nan
            if not math.isfinite(value):
                raise ValueError(f"{path}: data row {r + 1}, column {name}: {cell.strip()!r} is not a finite number")
            table[name][r] = value
    if len(table) == 0:
        raise ValueError(f"{path}: no rows")
    steps = np.diff(table["time"])
    if np.any(steps <= 0.0):
        r = int(np.argmax(steps <= 0.0)) + 1
        raise ValueError(f"{path}: data row {r + 1}: time {table['time'][r]:g} does not increase "
                         f"(the times must be strictly increasing)")
    return table
