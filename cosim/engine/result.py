"""What a run returns: a numpy structured array with ``time`` first, and its CSV form.

:func:`_to_result` builds it from the master's float64 record buffer, one
field per recorded variable typed by its FMI type group; :func:`write_csv`
writes it in the format ``fmpy.util.read_csv`` reads.
"""
from __future__ import annotations

import os
from typing import Sequence

import numpy as np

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
    """
    names = result.dtype.names
    formats = []
    for name in names:
        kind = result.dtype[name].kind
        formats.append("%.17g" if kind == "f" else "%d")
    table = np.column_stack([result[name].astype(np.float64 if kind == "f" else np.int64)
                             for name, kind in ((n, result.dtype[n].kind) for n in names)]) \
        if len(result) else np.empty((0, len(names)))
    with open(path, "w", newline="\n") as stream:
        stream.write(",".join(f'"{n}"' for n in names) + "\n")
        np.savetxt(stream, table, fmt=formats, delimiter=",")
