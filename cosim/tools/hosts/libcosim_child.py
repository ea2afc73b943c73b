"""``python -m cosim.tools.hosts.libcosim_child FMU STEP STEPS NAMES_JSON``: libcosim's rows as one tagged JSON line.

The child process of :func:`cosim.tools.hosts.libcosim.run_in_libcosim`, a
module of its own so that the registry is not imported twice by ``-m``.
"""
from __future__ import annotations

import json
import os
import sys
from typing import Sequence

from .libcosim import TAG


def _child(argv: Sequence[str]) -> int:
    from ...engine.libcosim import run_libcosim_fmu

    fmu, step, steps, names = argv
    h, n = float(step), int(steps)
    wanted = json.loads(names)
    rows = run_libcosim_fmu(fmu, n * h, h, [f"instance.{name}" for name in wanted])
    print(TAG + json.dumps([[float(row[f"instance.{name}"]) for name in wanted] for row in rows]), flush=True)
    sys.stdout.flush()
    # libcosim's in-process engine may crash the interpreter's shutdown (as ecospy's does); the rows are out
    os._exit(0)


if __name__ == "__main__":
    sys.exit(_child(sys.argv[1:]))
