"""What every FMI host of the registry (:mod:`cosim.tools.hosts`) is made of and shares.

A host is one :class:`Host` record in a module of its own. ``flexcosim
check`` runs an FMU in it and compares the rows with fmpy's run
(:func:`compare`); ``flexcosim bench`` times it on a whole SSP file as a
process of its own (:func:`timed_process`).
"""
from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

from ...fmi.naming import binary_path


class Skip(Exception):
    """A host cannot run this FMU here (the message says why); never a problem of the FMU."""


@dataclass(frozen=True)
class Host:
    """One FMI host: what ``check`` and ``bench`` need to run it.

    Attributes
    ----------
    name : str
        The column of ``flexcosim check`` (``fmpy``, ``ecos``, ``libcosim``, ``c-host``).
    label : str
        How tables and the documentation name it.
    fmi_versions : tuple of int
        The FMI versions it takes (2, 3).
    available : callable () -> str or None
        None when it is installed here, else why not (with what installs it).
    version : callable () -> str
        What was found (a version, a compiler), shown when it is available.
    tolerance : str
        How close its rows must be to fmpy's run of the same FMU (and ours:
        the master is bit-identical to fmpy's run).
    run : callable, optional
        ``run(fmu, info, reference, timeout) -> list of problems`` for
        ``check``: the FMU (a ``.fmu`` path) with its inputs at their start
        values for ``len(reference) - 1`` steps of ``info.step_size``,
        compared with ``reference`` (fmpy's rows of ``info.outputs``: after
        initialisation, then after each step); raises :class:`Skip`. None:
        ``check`` does not run it (or it is the reference).
    reference : bool
        The host whose run the others are compared with (fmpy, run by
        ``check``'s child process beside the dynamic checks).
    time_ssp : callable, optional
        ``time_ssp(ssp, stop_time, step, workdir, timeout) -> seconds``: the
        wall time of the whole SSP file run by this host as a process of its
        own, start to exit (``RuntimeError`` if it fails), for ``bench``'s
        peers. None: the host cannot run an SSP file.
    """

    name: str
    label: str
    fmi_versions: Tuple[int, ...]
    available: Callable[[], Optional[str]]
    version: Callable[[], str]
    tolerance: str
    run: Optional[Callable[..., List[str]]] = None
    reference: bool = False
    time_ssp: Optional[Callable[..., float]] = None


def package_version(package: str) -> str:
    """The installed version of ``package`` ('?' if it is not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(package)
    except PackageNotFoundError:
        return "?"


def c_compiler() -> Optional[str]:
    """The C compiler: ``$CC``, else ``cc`` or ``gcc`` on ``PATH``; None if there is none."""
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")


def bare_env() -> Dict[str, str]:
    """This environment minus what could lend an FMU a Python: a host that lends it nothing."""
    return {k: v for k, v in os.environ.items()
            if k not in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH", "FLEXCOSIM_LIBPYTHON")}


def has_binary(fmu: Path, fmi: int, model_identifier: str) -> bool:
    """Whether the FMU file has the shared library of 64-bit Linux for its FMI version."""
    with zipfile.ZipFile(fmu) as z:
        return binary_path(fmi, model_identifier) in z.namelist()


def linux_only() -> Optional[str]:
    """Why a host of a Linux program cannot run here (None on Linux)."""
    return None if sys.platform.startswith("linux") else "runs on Linux only"


def ended(run: subprocess.CompletedProcess, host: str) -> RuntimeError:
    """The error of a host process that failed: its exit status (or signal) and last lines."""
    tail = " | ".join(run.stderr.strip().splitlines()[-3:])
    status = f"signal {-run.returncode}" if run.returncode < 0 else f"exit status {run.returncode}"
    return RuntimeError(f"{host} ended with {status}: {tail or 'no message'}")


def scratch_run(cmd: List[str], cwd: Optional[Path], timeout: float,
                env: Optional[Dict[str, str]] = None) -> Tuple[subprocess.CompletedProcess, float]:
    """Run ``cmd`` with a private TMPDIR, removed afterwards; the finished process and its wall time [s].

    Hosts unpack FMUs into the temporary folder and may leave them there
    (ecospy cannot remove its own: its child ends with ``os._exit``).
    """
    scratch = tempfile.mkdtemp(prefix="flexcosim_peer_")
    child_env = dict(os.environ, TMPDIR=scratch)
    child_env.update(env or {})
    try:
        started = time.perf_counter()
        proc = subprocess.run(cmd, cwd=None if cwd is None else str(cwd), env=child_env, capture_output=True,
                              text=True, timeout=timeout)
        return proc, time.perf_counter() - started
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def timed_process(cmd: List[str], cwd: Path, timeout: float, env: Optional[Dict[str, str]] = None) -> float:
    """Wall time of a child process [s], in a private TMPDIR removed afterwards (:func:`scratch_run`).

    Raises
    ------
    RuntimeError
        The process failed; the message has its exit status and last line.
    """
    proc, wall = scratch_run(cmd, cwd, timeout, env)
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or [""]
        raise RuntimeError(f"exit status {proc.returncode}: {tail[0][:300]}")
    return wall


def real_columns(info) -> List[Tuple[int, object]]:
    """The Real outputs of ``info`` with their column in the reference rows (the hosts read Reals)."""
    return [(j, v) for j, v in enumerate(info.outputs) if v.type == "Real"]


def compare(host: str, reference: Sequence[Sequence[float]], rows: Sequence[Sequence[float]],
            names: Sequence[str], first_row: int = 0, decimals: Optional[int] = None,
            rtol: float = 0.0) -> List[str]:
    """Problems where ``rows`` (from row ``first_row`` of the reference on) differ from fmpy's.

    Parameters
    ----------
    host : str
    reference : sequence of sequence of float
        fmpy's rows: after initialisation, then after each step.
    rows : sequence of sequence of float
        The host's rows, one column per name.
    names : sequence of str
    first_row : int
        The reference row the host's first row stands for.
    decimals : int, optional
        The decimals the host prints; None: all of them.
    rtol : float
        Relative tolerance on top (0: bit-exact).

    Returns
    -------
    list of str
        The first difference of each column that differs, and a row-count
        mismatch.
    """
    problems = []
    expected = len(reference) - first_row
    if len(rows) != expected:
        problems.append(f"{host} gave {len(rows)} rows, expected {expected}")
    for j, name in enumerate(names):
        for k, (want_row, got_row) in enumerate(zip(reference[first_row:], rows)):
            want, got = float(want_row[j]), float(got_row[j])
            tol = rtol * max(1.0, abs(want))
            if decimals is not None:
                tol += 0.5 * 10.0 ** -decimals + 1e-12 + 4e-16 * abs(want)
            if not (abs(got - want) <= tol or (math.isnan(want) and math.isnan(got))):
                problems.append(f"{name} at step {k + first_row}: {host} {got!r}, fmpy {want!r}")
                break
    return problems
