"""Run an SSP file in OSP libcosim (the C++ engine of the Open Simulation Platform).

``libcosimpy`` (on the package index, in the test extras) wraps libcosim's C
API and loads the FMUs into this Python process. :func:`run_libcosim` runs an
SSP 1.0 archive with it and returns the rows as our master does: a numpy
structured array, ``time`` first, then ``<component>.<variable>`` columns.

Observed behaviour of libcosim through libcosimpy 0.0.6
-------------------------------------------------------
Reading the SSP
    ``CosimExecution.from_ssp_file`` takes the archive itself and a fixed
    step in integer nanoseconds; it applies the system's connections and its
    ParameterSet (the stiff scenario's K = 300 reaches the plant), so no OSP
    system structure file (``OspSystemStructure.xml``) is needed for what
    ``flexcosim ssp`` writes.
Steps
    Its fixed-step algorithm is Jacobi: every FMU steps from ``t_k`` with
    the others' outputs at ``t_k``, then outputs are copied to inputs. The
    values read after step ``k`` (a last-value observer) are each FMU's
    outputs at ``t_{k+1}``, which is the row at ``t_{k+1}`` of our master's
    ``simulate(..., algorithm="jacobi")``.
Rows
    The observer holds values only after a step, so the rows here are those
    at ``h, 2h, ..., stop_time`` (no row at the start time).
Log
    libcosim logs every FMI Library message at level ``debug`` to stderr;
    :func:`run_libcosim` sets its level to ``warning`` unless told otherwise.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

PathLike = Union[str, Path]

#: libcosim counts time in integer nanoseconds.
NANOSECONDS = 1_000_000_000


class LibcosimError(RuntimeError):
    """libcosim refused or failed a run."""


class LibcosimUnavailableError(LibcosimError, ImportError):
    """``libcosimpy`` is not installed (``pip install libcosimpy``)."""


def _libcosimpy():
    try:
        from libcosimpy import CosimEnums, CosimExecution, CosimLogging, CosimObserver, CosimSlave
    except ImportError as exc:
        raise LibcosimUnavailableError(
            f"OSP libcosim needs the package libcosimpy (pip install libcosimpy): {exc}") from None
    return CosimEnums, CosimExecution, CosimLogging, CosimObserver, CosimSlave


def available() -> bool:
    """Whether libcosimpy can be imported here."""
    try:
        _libcosimpy()
    except LibcosimUnavailableError:
        return False
    return True


def to_nanoseconds(seconds: float, what: str = "step_size") -> int:
    """``seconds`` as the integer nanoseconds libcosim counts in; a value that is not a whole number of them is an error.

    Parameters
    ----------
    seconds : float
    what : str
        The argument's name, for the message.

    Returns
    -------
    int
    """
    if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"{what}={seconds!r} must be a finite number > 0")
    ns = round(seconds * NANOSECONDS)
    if ns == 0 or abs(ns - seconds * NANOSECONDS) > 1e-6 * max(1.0, ns):
        raise ValueError(f"{what}={seconds!r} s is not a whole number of nanoseconds, which libcosim needs")
    return ns


def _decode(name) -> str:
    return name.decode() if isinstance(name, bytes) else str(name)


def _prepare(lib, path: Path, kind: str, stop_time: float, step_size: float, log_level: str):
    """``(h, steps)`` of a run of the file ``path`` (an SSP or an FMU), checked, with libcosim's log level set."""
    if not path.is_file():
        raise ValueError(f"{path}: no such {kind} file")
    h, steps = _steps(stop_time, step_size)
    _set_log_level(lib, log_level)
    return h, steps


def run_libcosim(ssp_path: PathLike, stop_time: float, step_size: float,
                 variables: Optional[Sequence[str]] = None, log_level: str = "warning") -> np.ndarray:
    """Run ``ssp_path`` in libcosim with a fixed step; return its rows.

    Parameters
    ----------
    ssp_path : str or pathlib.Path
        An SSP 1.0 archive (``.ssp``).
    stop_time : float
        Seconds; a whole number of steps.
    step_size : float
        Seconds; a whole number of nanoseconds.
    variables : sequence of str, optional
        ``<component>.<variable>`` names to record; default every Real
        output of every component.
    log_level : str
        libcosim's log level: ``trace``, ``debug``, ``info``, ``warning``,
        ``error`` or ``fatal``.

    Returns
    -------
    numpy.ndarray
        Structured, shape ``(round(stop_time / step_size),)``: ``time`` (the
        end of each step) and one float column per variable.

    Raises
    ------
    LibcosimUnavailableError
        libcosimpy is not installed.
    ValueError
        A step, stop time or variable name libcosim cannot take, named.
    LibcosimError
        libcosim could not read the file or failed a step.
    """
    lib = _libcosimpy()
    path = Path(ssp_path)
    h, steps = _prepare(lib, path, "SSP", stop_time, step_size, log_level)
    try:
        execution = lib[1].CosimExecution.from_ssp_file(str(path), step_size=h)
    except AssertionError:
        raise LibcosimError(f"libcosim could not build an execution from {path} "
                            "(its log, at level 'info' or lower, says why)") from None
    return _record(lib, execution, path, steps, step_size, variables)


def run_libcosim_fmu(fmu_path: PathLike, stop_time: float, step_size: float,
                     variables: Optional[Sequence[str]] = None, log_level: str = "warning") -> np.ndarray:
    """Run one FMU alone in libcosim, its inputs at their start values; return its rows.

    As :func:`run_libcosim`; the FMU's component is named ``instance``, so
    columns are ``instance.<variable>``.
    """
    lib = _libcosimpy()
    path = Path(fmu_path)
    h, steps = _prepare(lib, path, "FMU", stop_time, step_size, log_level)
    execution = lib[1].CosimExecution.from_step_size(h)
    slave = lib[4].CosimLocalSlave(fmu_path=str(path.resolve()), instance_name="instance")
    if execution.add_local_slave(slave) < 0:
        raise LibcosimError(f"libcosim could not load {path} (its log, at level 'info' or lower, says why)")
    return _record(lib, execution, path, steps, step_size, variables)


def _steps(stop_time: float, step_size: float) -> Tuple[int, int]:
    h = to_nanoseconds(step_size)
    steps = round(stop_time / step_size)
    if steps < 1 or abs(steps * step_size - stop_time) > 1e-9 * max(1.0, stop_time):
        raise ValueError(f"stop_time={stop_time!r} is not a whole number (>= 1) of steps of {step_size!r} s")
    return h, steps


def _set_log_level(lib, log_level: str) -> None:
    levels = {level.name.lower(): level for level in lib[2].CosimLogLevel}
    if log_level not in levels:
        raise ValueError(f"log_level={log_level!r}: choose from {', '.join(levels)}")
    lib[2].log_output_level(levels[log_level])


def _record(lib, execution, path: Path, steps: int, step_size: float,
            variables: Optional[Sequence[str]]) -> np.ndarray:
    """Step ``execution`` ``steps`` times, reading ``variables`` (default every Real output) after each."""
    enums = lib[0]
    output = enums.CosimVariableCausality.OUTPUT.value
    real = enums.CosimVariableType.REAL.value
    components = {_decode(s.name): s.index for s in execution.slave_infos()}
    refs: Dict[str, Tuple[int, Dict[str, int]]] = {}
    outputs: List[str] = []
    for name, index in components.items():
        table = {}
        for v in execution.slave_variables(index):
            table[_decode(v.name)] = v.reference
            if v.causality == output and v.type == real:
                outputs.append(f"{name}.{_decode(v.name)}")
        refs[name] = (index, table)
    wanted = list(outputs if variables is None else variables)
    plan: Dict[int, Tuple[List[int], List[int]]] = {}
    for column, full in enumerate(wanted):
        component, _, var = full.partition(".")
        if component not in refs or var not in refs[component][1]:
            raise ValueError(f"{full!r} is no variable of the system (components: {', '.join(components)})")
        index, table = refs[component]
        refs_of, columns = plan.setdefault(index, ([], []))
        refs_of.append(table[var])
        columns.append(column)
    observer = lib[3].CosimObserver.create_last_value()
    execution.add_observer(observer)
    values = np.zeros((steps, len(wanted)))
    for k in range(steps):
        if not execution.step(1):
            raise LibcosimError(f"libcosim failed step {k + 1} of {steps} (t = {k * step_size:g} s) of {path}")
        for index, (refs_of, columns) in plan.items():
            values[k, columns] = observer.last_real_values(index, refs_of)
    rows = np.zeros(steps, dtype=[("time", "f8")] + [(n, "f8") for n in wanted])
    rows["time"] = (np.arange(steps) + 1) * step_size
    for column, name in enumerate(wanted):
        rows[name] = values[:, column]
    return rows
