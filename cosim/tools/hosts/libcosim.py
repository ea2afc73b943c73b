"""OSP libcosim, through ``libcosimpy`` (``pip install libcosimpy``), in a child process.

A crash of libcosim stays in the child. Its observer holds values only after
a step, so ``check`` compares rows 1..N. Its clock counts integer
nanoseconds, so the step start times it passes differ from ``start + k h``
in the last bit (``9e6 / 1e9`` against ``9 * 0.001``): it agrees with fmpy
to :data:`RTOL`. libcosimpy starts every run at t = 0.

The child is :mod:`cosim.tools.hosts.libcosim_child`.
"""
from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import List, Optional, Sequence

from .common import Host, Skip, compare, package_version, real_columns, timed_process

#: Relative agreement asked of libcosim (measured: a few units in the last place after 100 steps).
RTOL = 1e-12
TAG = "@@rows "


def _available() -> Optional[str]:
    return None if importlib.util.find_spec("libcosimpy") is not None else "pip install libcosimpy"


def run_in_libcosim(fmu: Path, step: float, steps: int, names: Sequence[str], timeout: float) -> List[List[float]]:
    """Rows of ``names`` after each step, from libcosim in a child process (a crash stays there).

    Raises
    ------
    RuntimeError
        libcosim failed or crashed; the message says how.
    subprocess.TimeoutExpired
    """
    with tempfile.TemporaryDirectory(prefix="flexcosim_libcosim_") as scratch:
        run = subprocess.run([sys.executable, "-m", "cosim.tools.hosts.libcosim_child", str(fmu), repr(step), str(steps),
                              json.dumps(list(names))], capture_output=True, text=True, timeout=timeout,
                             env=dict(os.environ, TMPDIR=scratch))
    rows = [line for line in run.stdout.splitlines() if line.startswith(TAG)]
    if run.returncode != 0 or not rows:
        tail = " | ".join(line for line in run.stderr.strip().splitlines()[-2:])
        status = f"signal {-run.returncode}" if run.returncode < 0 else f"exit status {run.returncode}"
        raise RuntimeError(f"libcosim ended with {status}: {tail or 'no message'}")
    return json.loads(rows[-1][len(TAG):])


def run(fmu: Path, info, reference: List[list], timeout: float) -> List[str]:
    """The check of an FMU in libcosim (see :class:`~cosim.tools.hosts.common.Host`)."""
    from ...engine.libcosim import to_nanoseconds

    if info.start_time != 0.0:
        raise Skip(f"libcosimpy starts every run at t = 0, the FMU at {info.start_time!r}")
    try:
        to_nanoseconds(info.step_size)
    except ValueError as exc:
        raise Skip(str(exc)) from None
    columns = real_columns(info)
    names = [v.name for _, v in columns]
    try:
        rows = run_in_libcosim(fmu, info.step_size, len(reference) - 1, names, timeout)
    except subprocess.TimeoutExpired:
        raise RuntimeError(f"libcosim did not finish within {timeout:g} s") from None
    reals = [[row[j] for j, _ in columns] for row in reference]
    # libcosim's observer has values only after a step: its rows are reference rows 1..N
    return compare("libcosim", reals, rows, names, first_row=1, rtol=RTOL)


def time_ssp(ssp: Path, stop_time: float, step: float, workdir: Path, timeout: float = 1800.0) -> float:
    """Wall time [s] of a fresh interpreter running the SSP file in libcosim (:func:`cosim.engine.libcosim.run_libcosim`)."""
    code = ("import sys; from cosim.engine.libcosim import run_libcosim; "
            "run_libcosim(sys.argv[1], float(sys.argv[2]), float(sys.argv[3]))")
    return timed_process([sys.executable, "-c", code, str(ssp), repr(stop_time), repr(step)], Path(workdir), timeout)


HOST = Host(name="libcosim", label="OSP libcosim (libcosimpy)", fmi_versions=(2,), available=_available,
            version=lambda: f"libcosimpy {package_version('libcosimpy')}",
            tolerance=f"{RTOL:g} relative (its clock counts integer nanoseconds)", run=run, time_ssp=time_ssp)
