"""OMSimulator: OpenModelica's SSP and FMU host, when its program is on ``PATH``.

``bench`` times it on the SSP file as a peer; ``check`` does not run it.
pythonfmu FMUs embed Python, so the process gets this interpreter's packages
on ``PYTHONPATH``.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Optional

from .common import Host, timed_process


def _available() -> Optional[str]:
    return None if shutil.which("OMSimulator") else "no OMSimulator on PATH"


def time_ssp(ssp: Path, stop_time: float, step: float, workdir: Path, timeout: float = 1800.0) -> float:
    """Wall time [s] of ``OMSimulator`` on the SSP file."""
    from ...engine.ecos import _python_path_for_fmus

    workdir = Path(workdir)
    env = {"PYTHONPATH": _python_path_for_fmus(os.environ)}
    return timed_process([shutil.which("OMSimulator"), f"--stopTime={stop_time!r}", f"--stepSize={step!r}",
                          f"--resultFile={workdir / 'oms_result.mat'}", str(ssp)], workdir, timeout, env)


HOST = Host(name="omsimulator", label="OMSimulator", fmi_versions=(2,), available=_available,
            version=lambda: "OMSimulator on PATH", tolerance="-", time_ssp=time_ssp)
