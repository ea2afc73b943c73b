"""Ecos: the C++ co-simulation engine's command-line program, from the ``ecospy`` wheel.

``pip install ecospy``; it needs Intel TBB (``apt-get install libtbb12``).
``check`` runs the FMU in it as a process without Python and without
``LD_PRELOAD`` (:func:`~cosim.tools.hosts.common.bare_env`; ``PYTHONPATH``
is set by :func:`cosim.engine.ecos.run_ecos_cli` to this environment's
site-packages, which stands for "the target's Python has the packages").
It prints six decimals, so it agrees with fmpy to 5e-7.
"""
from __future__ import annotations

import math
import subprocess
import tempfile
import time
from pathlib import Path
from typing import List, Optional, Sequence

from .common import Host, Skip, bare_env, linux_only, package_version


def _available() -> Optional[str]:
    from ...engine.ecos import EcosUnavailableError, check_tbb, find_ecos_executable

    why = linux_only()
    if why is not None:
        return why
    try:
        find_ecos_executable()
        check_tbb()
    except EcosUnavailableError as exc:  # the package, its program or TBB: the message says what to install
        return str(exc)
    return None


def run(fmu: Path, info, reference: List[list], timeout: float) -> List[str]:
    """The check of an FMU in Ecos (see :class:`~cosim.tools.hosts.common.Host`)."""
    from ...engine.ecos import EcosUnavailableError, read_ecos_csv, run_ecos_cli

    steps = len(reference) - 1
    with tempfile.TemporaryDirectory(prefix="flexcosim_ecos_") as out:
        try:
            done = run_ecos_cli(fmu, step_size=info.step_size, stop_time=steps * info.step_size,
                                out_dir=out, env=bare_env(), timeout=timeout)
        except EcosUnavailableError as exc:
            raise Skip(f"not found: {exc}") from None
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"ecos did not finish within {timeout:g} s") from None
        if done.returncode != 0 or not done.csv_paths:
            tail = (done.stdout + done.stderr).strip().splitlines()[-3:]
            raise RuntimeError(f"ecos exited with {done.returncode}: {' | '.join(tail)}")
        data = read_ecos_csv(done.csv_paths[0])
    problems = []
    if len(data) != steps + 1:
        problems.append(f"ecos wrote {len(data)} rows, expected {steps + 1}")
    for j, var in enumerate(info.outputs):
        column = f"instance::{var.name}"
        if column not in data.dtype.names:
            problems.append(f"ecos wrote no column for output {var.name}")
            continue
        for k, (row, got) in enumerate(zip(reference, data[column])):
            want = row[j]
            # Ecos prints Reals with six decimals ("%f").
            tol = 5e-7 + 1e-12 + 4e-16 * abs(want) if var.type == "Real" else 0.0
            if not (abs(float(got) - want) <= tol or (math.isnan(want) and math.isnan(float(got)))):
                problems.append(f"{var.name} at step {k}: ecos {float(got)!r}, fmpy {want!r}")
                break
    return problems


def time_ssp(ssp: Path, stop_time: float, step: float, workdir: Path, timeout: float = 1800.0,
             extra: Sequence[str] = ()) -> float:
    """Wall time [s] of the ``ecos`` program on the SSP file (its ``default`` parameter set).

    ``extra`` are more arguments of ``ecos simulate`` (``--noParallel``).
    """
    from ...engine.ecos import run_ecos_cli

    started = time.perf_counter()
    run_ecos_cli(ssp, step, stop_time, Path(workdir) / "ecos", ("--parameterSet", "default", *extra),
                 timeout=timeout, check=True)
    return time.perf_counter() - started


HOST = Host(name="ecos", label="Ecos, `ecos` program (ecospy)", fmi_versions=(2,), available=_available,
            version=lambda: f"ecos of ecospy {package_version('ecospy')}",
            tolerance="5e-7 (it prints six decimals)", run=run, time_ssp=time_ssp)
