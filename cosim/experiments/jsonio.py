"""Strict JSON output: NaN and infinities become ``null``.

Python's ``json`` writes ``NaN`` and ``Infinity`` by default, which strict
readers (browsers, ``jq``, most languages' parsers) reject. Every JSON file
the experiments write goes through :func:`write_json`, which writes it aside
and renames it (:func:`cosim.fmi.atomic.replaced`): a reader never finds half
of one.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..fmi.atomic import write_text


def strict(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None, numpy scalars as Python ones,
    tuples as lists and paths as strings (recursively)."""
    if isinstance(value, dict):
        return {str(k): strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    return value


def write_json(path, value: Any) -> Path:
    """Write ``strict(value)`` to ``path`` (indented), whole or not at all; return the path.

    Raises
    ------
    OSError
        Naming ``path``, when it cannot be written (a full disk, a read-only folder).
    """
    return write_text(path, json.dumps(strict(value), indent=2, allow_nan=False))
