"""Fixed-step co-simulation master for FMI 2.0 and FMI 3.0 Co-Simulation FMUs.

The master is built on fmpy (``read_model_description``, ``extract``,
``FMU2Slave``, ``FMU3Slave``) and co-simulates any FMI 2.0 or FMI 3.0
Co-Simulation FMU, not only the project's own, both in one system (an FMI 3.0
array is seen as its elements, see :mod:`cosim.engine.instance3`). The steps
below name the FMI 2.0 functions; an FMI 3.0 instance calls their FMI 3.0
counterparts.

Sequence of a run
-----------------
1. ``fmi2SetupExperiment`` on every instance, then parameters and start
   values (``{"instance.variable": value}``, typed from the model
   description).
2. ``fmi2EnterInitializationMode``; initial values are exchanged in
   dependency order (see below); ``fmi2ExitInitializationMode``.
3. For ``n = 0 .. N`` with ``t_n = t0 + n h``: exchange values at ``t_n``,
   record the row for ``t_n`` (every ``record_every``-th point and always the
   last), then ``fmi2DoStep(t_n, h)`` on every instance (not after the last
   point ``t_N = stop_time``).

Dependencies and algebraic loops
--------------------------------
An output depends on the inputs listed in its ``<Unknown dependencies=...>``
in the ModelStructure. Per FMI 2.0 a missing ``dependencies`` attribute means
"depends on every input" (plain pythonfmu FMUs are like that) and
``dependencies=""`` means "depends on no input". A cycle
``output -> input -> (feedthrough) -> output -> ...`` through connections is an
algebraic loop. The master tears it and solves it at initialization and at
every communication point, with fmi2Set/fmi2Get calls only: fixed-point
iteration, then Newton with a finite-difference Jacobian when that stalls
(:mod:`cosim.engine.loops`). The loops found and how they are solved are
logged once per master (logger ``cosim.engine.master``, level WARNING); a
loop that does not converge is a :class:`LoopConvergenceError` with the rows
recorded so far. With ``loop_method="none"`` a loop is refused by name
(:class:`AlgebraicLoopError`). A system without loops runs exactly as if loop
solving did not exist.

What a row means
----------------
Gauss-Seidel (default)
    Outputs are read in topological order and each connected input is set as
    soon as its source has been read, so an output that depends directly on an
    input is read after that input has received its value at ``t_n`` (plant
    outputs -> controller inputs -> controller outputs -> plant inputs). The
    row for ``t_n`` holds every recorded variable after all inputs have been
    set at ``t_n``: the consistent solution at ``t_n``. A loop of a plant
    without direct feedthrough and a sampled-data controller is therefore
    reproduced exactly, with no extra delay.
Jacobi
    At ``t_n`` every output is read once, all connected inputs are then set
    from those values, then every instance steps. The row for ``t_n`` holds
    the values read before this exchange: outputs without direct feedthrough
    are their values at ``t_n``; outputs with direct feedthrough reflect the
    inputs set at ``t_{n-1}``. Because initialization exchanges in dependency
    order, the row at ``t0`` equals the Gauss-Seidel row at ``t0``.

Speed
-----
Value-reference arrays, value buffers and call lists are built once per run.
Outputs are read straight into one buffer per type (the "bus"); an input batch
whose sources are a contiguous slice of the bus is passed a pointer into it,
so most exchanges copy nothing. The stepping loop calls the FMI functions of
each FMU's shared library with these prepared arguments and checks the status
codes itself.

Parts
-----
The master is this module plus the modules beside it (see
:mod:`cosim.engine`): the system it runs, the errors, one FMU instance, the
port graph and its ordering, the prepared plan of a run and the result array.
"""

from __future__ import annotations

import logging
import math
import sys
import time as _time
from signal import SIGINT
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from fmpy.fmi1 import FMICallException

from .errors import (
    CosimulationError,
    CosimulationInterrupted,
    DivergenceError,
    UnknownVariableError,
    _Diverged,
    _FMIStatus,
    _SetupFailure,
)
from .graph import GAUSS_SEIDEL
from .factory import open_instance
from .interrupt import Interrupted, acknowledge, deferred, signal_name
from .instance import Instance
from .loops import DEFAULT_MAX_ITERATIONS, DEFAULT_TOLERANCE, AUTO, LoopConvergenceError, _LoopFailed
from .plan import LoopOptions, _build_plan, _call_ops, _Plan, _record_columns, with_input_table
from .result import _to_result
from .system import _GROUP_OF_TYPE, System, _validate_connections, split_name

__all__ = ["Master", "interval_steps", "simulate", "step_count"]

logger = logging.getLogger(__name__)

_OK, _WARNING, _DISCARD, _ERROR, _FATAL = 0, 1, 2, 3, 4
# Progress bars are only worth it for runs longer than this (seconds).
_PROGRESS_THRESHOLD = 3.0
# Steps between progress checks: a power of two keeps the test cheap.
_TICK = 1024
# Steps timed before deciding whether a run is long.
_PROBE_STEPS = 256


class Master:
    """Reusable co-simulation master: extract and instantiate once, run many times.

    Parameters
    ----------
    system : System
        Components, connections and default parameter values.
    close_on_error : bool, default True
        After a failed run, free every instance *and* delete the extraction
        folders (the master is then closed). With False the folders are
        kept and the next :meth:`run` re-instantiates the FMUs, which suits
        parameter sweeps where some cases diverge.
    validate : bool, default True
        Validate each modelDescription.xml (fmpy's checks); some third-party
        FMUs only load with False.
    logging_on : bool, default True
        ``loggingOn`` of ``fmi2Instantiate``. The messages go to the
        ``logging`` logger of this module and the last ones of the failing
        instance are quoted in :class:`CosimulationError` (pythonfmu only
        reports the Python traceback of a failure when logging is on).

    Examples
    --------
    >>> with Master(system) as master:                      # doctest: +SKIP
    ...     a = master.run(10.0, 1e-3)
    ...     b = master.run(10.0, 1e-3, parameters={"plant.K[1]": 300.0})
    """

    def __init__(self, system: System, close_on_error: bool = True, validate: bool = True,
                 logging_on: bool = True):
        self.system = system
        self.close_on_error = close_on_error
        self.instances: dict[str, Instance] = {}
        self._used = False
        self._closed = False
        self._loops_reported = False
        self.loops: tuple = ()
        self.connections = system.connection_list()
        try:
            for name, path in system.components.items():
                if not name or name.startswith(".") or name.endswith("."):
                    raise ValueError(f"invalid instance name {name!r}")
                self.instances[name] = open_instance(name, path, validate=validate, logging_on=logging_on)
            # fail early on bad names rather than at the first run
            _validate_connections(self.instances, self.connections)
            self._resolve_parameters(system.parameters)
        except BaseException:
            self.close()
            raise

    # -- life cycle --------------------------------------------------------

    def reset(self) -> None:
        """Return every instance to the instantiated state (``fmi2Reset``).

        An instance whose reset fails, or that failed in the previous run, is
        freed and instantiated again from its extracted folder.
        """
        self._check_open()
        for inst in self.instances.values():
            inst.reset()
        self._used = False

    def close(self) -> None:
        """Terminate (where legal) and free every instance, delete temp folders."""
        fatal = any(i.state == "fatal" for i in self.instances.values())
        for inst in self.instances.values():
            # after fmi2Fatal only fmi2FreeInstance is allowed, for every instance
            inst.free(terminate=not fatal)
        for inst in self.instances.values():
            inst.remove_files()
        self._closed = True

    def __enter__(self) -> "Master":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        if not getattr(self, "_closed", True):
            self.close()

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("the master is closed")

    # -- parameters --------------------------------------------------------

    def _resolve_parameters(self, parameters: Mapping[str, Any]) -> dict:
        """Group ``{"inst.var": value}`` by instance and type, converted.

        Returns
        -------
        dict
            ``{instance: {fmi_type_group_or_String: ([vr...], [value...], [name...])}}``
        """
        grouped: dict[str, dict[str, tuple[list, list, list]]] = {}
        for name, value in parameters.items():
            inst, var = split_name(name, self.instances)
            v = self.instances[inst].variable(var)
            if v.variability == "constant" or v.causality == "independent":
                raise ValueError(f"'{name}' is {v.variability or v.causality} and cannot be set")
            kind = "String" if v.type == "String" else _GROUP_OF_TYPE.get(v.type)
            if kind is None:
                raise ValueError(f"'{name}': variables of type {v.type} are not supported")
            vrs, values, names = grouped.setdefault(inst, {}).setdefault(kind, ([], [], []))
            vrs.append(v.valueReference)
            values.append(_convert(name, kind, value))
            names.append(name)
        return grouped

    def _apply_parameters(self, grouped: Mapping[str, Mapping[str, tuple]]) -> None:
        for inst, by_kind in grouped.items():
            instance = self.instances[inst]
            for kind, (vrs, values, names) in by_kind.items():
                try:
                    instance.set_values(kind, vrs, values)
                except FMICallException as exc:
                    raise _SetupFailure(inst, f"setting {', '.join(names)} failed: {exc}") from exc

    # -- running -----------------------------------------------------------

    def run(self, stop_time: float, step_size: float, start_time: float = 0.0, *,
            algorithm: str = GAUSS_SEIDEL, parameters: Mapping[str, Any] | None = None,
            record_every: int = 1, outputs: Sequence[str] | None = None,
            progress: bool | None = None,
            bounds: Mapping[str, float] | None = None,
            loop_tolerance: float = DEFAULT_TOLERANCE,
            loop_iterations: int = DEFAULT_MAX_ITERATIONS,
            loop_method: str = AUTO, input: np.ndarray | Sequence[np.ndarray] | None = None,
            output_interval: float | None = None) -> np.ndarray:
        """Co-simulate from ``start_time`` to ``stop_time`` with a fixed step.

        Parameters
        ----------
        stop_time : float
            End time; ``stop_time - start_time`` must be a whole number N of
            steps (relative mismatch below 1e-9).
        step_size : float
            Communication step h > 0.
        start_time : float, default 0.0
        algorithm : {"gauss-seidel", "jacobi"}
            See the module documentation for what a row means in each.
        parameters : dict of str to object, optional
            Overrides of ``system.parameters`` for this run only.
        record_every : int, default 1
            Record every k-th communication point; the row at ``stop_time``
            is always recorded.
        outputs : list of str, optional
            ``instance.variable`` names to record (any numeric variable).
            Default: every output of every instance.
        progress : bool, optional
            True: always show a tqdm bar; False: never; None: show one when
            stderr is a terminal and the run is expected to take more than a
            few seconds.
        bounds : dict of str to float, optional
            ``{"instance.variable": limit}``: stop the run as soon as a
            recorded row has ``|value| > limit`` or a NaN there (checked at
            every recorded row; the variables must be recorded), raising
            :class:`DivergenceError` with the rows so far.
        loop_tolerance : float, default 1e-10
            An algebraic loop has converged when every torn variable moves by
            at most ``loop_tolerance * max(1, |value|)`` in a pass.
        loop_iterations : int, default 100
            Passes through one loop allowed at one communication point.
        loop_method : {"auto", "fixed-point", "newton", "none"}
            How loops are solved (module documentation); ``"none"`` refuses
            a system with a loop.
        input : numpy structured array or a sequence of them, optional
            Signals for unconnected Real inputs, as fmpy's ``simulate_fmu``
            takes them: ``time`` first, then ``instance.variable`` columns,
            linear between rows; each table must cover the run
            (:func:`cosim.engine.plan.with_input_table`).
        output_interval : float, optional
            Seconds between recorded rows, a whole multiple of ``step_size``
            (:func:`interval_steps`); instead of ``record_every``.

        Returns
        -------
        numpy.ndarray
            Structured array of shape (rows,), ``rows = ceil(N / k) + 1``:
            field ``time`` (float64) first, then one field per recorded
            variable (float64 for Real, int32 for Integer/Enumeration, bool
            for Boolean).

        Raises
        ------
        CosimulationError
            An FMU failed; ``.result`` holds the rows recorded so far.
        LoopConvergenceError
            An algebraic loop did not converge (a :class:`CosimulationError`).
        CosimulationInterrupted
            SIGINT or SIGTERM (or a KeyboardInterrupt) during the run, an
            :class:`~cosim.engine.interrupt.Interrupted`: the run stops between
            two communication points, never inside an FMU (the signals are
            only noted while it steps, :func:`cosim.engine.interrupt.deferred`);
            every instance is freed and the master closed (its folders
            deleted); ``.result`` holds the rows recorded so far, ``.time`` the
            communication point reached (every value exchanged there, no FMU
            stepped past it; the last row's time when every point is
            recorded), ``.signum`` the signal.
        AlgebraicLoopError, UnknownVariableError, ConnectionSpecError, ValueError
            Invalid system or arguments (raised before any FMU is initialized).
        """
        self._check_open()
        n_steps = step_count(start_time, stop_time, step_size)
        if output_interval is not None:
            if record_every != 1:
                raise ValueError("give output_interval or record_every, not both")
            record_every = interval_steps(output_interval, step_size)
        record_every = int(record_every)
        if record_every < 1:
            raise ValueError("record_every must be >= 1")
        merged = dict(self.system.parameters)
        merged.update(parameters or {})
        grouped = self._resolve_parameters(merged)
        if self._used:
            self.reset()
        plan = _build_plan(self.instances, self.connections, algorithm, outputs,
                           LoopOptions(loop_method, loop_tolerance, loop_iterations))
        if input is not None and len(input):
            plan = with_input_table(plan, self.instances, self.connections, input, start_time, step_size,
                                    n_steps)
        #: the solver of each algebraic loop of the last run (name, torn
        #: variables, ``solves`` and ``total_passes`` counted as it runs)
        self.loops = plan.loops
        self._report_loops(plan, algorithm)
        checks = _bound_checks(plan.columns, bounds)
        n_rows = -(-n_steps // record_every) + 1
        try:
            buffer = np.zeros((n_rows, 1 + len(plan.columns)))
        except (MemoryError, OverflowError, ValueError):
            # a horizon of 1e300 steps is valid arithmetic but no array holds it
            raise ValueError(f"{n_rows} rows of {1 + len(plan.columns)} columns do not fit in memory "
                             f"(a shorter run, a larger step or record_every > 1 records fewer)") from None
        self._used = True
        cursor = _Cursor(start_time)
        try:
            # SIGINT/SIGTERM only noted until the loop looks: never an exception inside an FMU
            with deferred() as noted:
                self._initialize(plan, grouped, start_time, stop_time, step_size)
                if noted[0]:
                    raise Interrupted(signum=noted[0])
                self._advance(plan, buffer, cursor, start_time, step_size, n_steps,
                              record_every, stop_time, progress, checks, noted)
                if noted[0]:
                    # came after the last step: the run is whole, the command still stops
                    raise Interrupted(signum=noted[0])
        except _Diverged as exc:
            partial = _to_result(buffer[:cursor.rows], plan.columns)
            name = plan.columns[exc.column - 1][0]
            self._abandon(None)
            raise DivergenceError(f"{name} = {exc.value:.6g} left its bound "
                                  f"{dict(bounds)[name]:g} at t={exc.time:.6g}", partial,
                                  exc.time, name, exc.value) from None
        except _LoopFailed as exc:
            partial = _to_result(buffer[:cursor.rows], plan.columns)
            self._abandon(None)
            raise LoopConvergenceError(
                f"algebraic loop {exc.loop} did not converge at t={cursor.time:.17g}: scaled residual "
                f"{exc.residual:.3g} > tolerance {loop_tolerance:g} after {exc.iterations} passes "
                f"({exc.method})", partial, cursor.time, exc.loop, exc.residual, exc.iterations) from None
        except KeyboardInterrupt as exc:
            acknowledge()
            raise self._interrupted(buffer, cursor, plan, getattr(exc, "signum", SIGINT)) from None
        except (_FMIStatus, _SetupFailure, FMICallException, Exception) as exc:
            signum = acknowledge()
            if signum:
                # an FMU failed because it was interrupted (a second signal raised inside it): not its fault
                raise self._interrupted(buffer, cursor, plan, signum) from None
            partial = _to_result(buffer[:cursor.rows], plan.columns)
            message, inst = self._describe_failure(exc, cursor.time)
            self._abandon(exc)
            raise CosimulationError(message, partial, cursor.time, inst) from exc
        return _to_result(buffer, plan.columns)

    def _interrupted(self, buffer: np.ndarray, cursor: "_Cursor", plan: _Plan,
                     signum: int) -> CosimulationInterrupted:
        """The exception of a run stopped by ``signum``, with its rows; every instance freed, the master closed."""
        partial = _to_result(buffer[:cursor.rows], plan.columns)
        self._abandon(None, force_close=True)
        return CosimulationInterrupted(f"co-simulation interrupted by {signal_name(signum)} at t={cursor.time:g}",
                                       partial, cursor.time, signum)

    def default_outputs(self) -> list[str]:
        """What :meth:`run` records without ``outputs``: every numeric output of every instance."""
        return _record_columns(self.instances, None)

    def _report_loops(self, plan: _Plan, algorithm: str) -> None:
        """Say once per master which algebraic loops there are and how they are solved."""
        if not plan.loops or self._loops_reported:
            return
        self._loops_reported = True
        where = ("at initialization and at every communication point" if algorithm == GAUSS_SEIDEL
                 else "at initialization (Jacobi steps use the outputs of the previous point)")
        for solver in plan.loops:
            method = {"auto": "fixed-point iteration, Newton with a finite-difference Jacobian "
                              "if that stalls"}.get(solver.method, solver.method)
            logger.warning("algebraic loop %s (%d ports), torn at %s: solved %s by %s, tolerance %g, "
                           "at most %d passes", solver.name, solver.ports, ", ".join(solver.torn_names),
                           where, method, solver.tolerance, solver.max_iterations)

    def _initialize(self, plan: _Plan, grouped, t0: float, stop: float, h: float) -> None:
        """setupExperiment, parameters, initialization mode with ordered exchange."""
        for name, inst in self.instances.items():
            try:
                inst.setup_experiment(t0, stop)
            except FMICallException as exc:
                raise _SetupFailure(name, f"{inst.c_name('setup_experiment')} failed: {exc}") from exc
        self._apply_parameters(grouped)
        for name, inst in self.instances.items():
            try:
                inst.enter_initialization_mode()
            except FMICallException as exc:
                raise _SetupFailure(name, f"{inst.c_name('enter_initialization_mode')} failed: {exc}") from exc
            inst.state = "initializing"
        _call_ops(plan.init_ops)
        for name, inst in self.instances.items():
            try:
                inst.exit_initialization_mode()
            except FMICallException as exc:
                raise _SetupFailure(name, f"{inst.c_name('exit_initialization_mode')} failed: {exc}") from exc
            inst.state = "initialized"

    @staticmethod
    def _advance(plan: _Plan, buffer: np.ndarray, cursor: "_Cursor", t0: float, h: float,
                 n_steps: int, k: int, stop: float, progress: bool | None,
                 checks: Sequence[tuple] = (), noted: Sequence[int] = (0,)) -> None:
        """The stepping loop; every name it touches per step is a local.

        ``noted`` is :func:`cosim.engine.interrupt.deferred`'s note, looked at
        before every step: a signal there stops the loop with
        :class:`~cosim.engine.interrupt.Interrupted` between two
        communication points.
        """
        pre, post, rec_ops, steps = plan.pre_ops, plan.post_ops, plan.record_ops, plan.step_ops
        copies = plan.record_copies
        bar = _ProgressBar(n_steps, progress)
        next_tick = min(_PROBE_STEPS, _TICK) if bar.undecided else _TICK
        n = row = 0
        next_row = 0
        try:
            while True:
                for func, a, b, c, d, copy, tag in pre:
                    if copy is not None:
                        copy()
                    status = func(a, b, c, d)
                    if status > 1:
                        raise _FMIStatus(tag, status)
                if n == next_row:
                    for func, a, b, c, d, copy, tag in rec_ops:
                        status = func(a, b, c, d)
                        if status > 1:
                            raise _FMIStatus(tag, status)
                    line = buffer[row]
                    line[0] = t0 + n * h if n < n_steps else stop
                    for values, src, dst in copies:
                        line[dst] = values[src]
                    row += 1
                    for col, limit in checks:
                        # `not <=` is also true for NaN
                        if not abs(line[col]) <= limit:
                            raise _Diverged(col, float(line[col]), float(line[0]))
                    next_row = n + k if n + k < n_steps else n_steps
                for func, a, b, c, d, copy, tag in post:
                    if copy is not None:
                        copy()
                    status = func(a, b, c, d)
                    if status > 1:
                        raise _FMIStatus(tag, status)
                if n == n_steps:
                    break
                if noted[0]:
                    # every value of t_n exchanged (and recorded), no FMU stepped past it
                    raise Interrupted(signum=noted[0])
                t = t0 + n * h
                for func, comp, tag in steps:
                    status = func(comp, t, h, 1)
                    if status > 1:
                        raise _FMIStatus(tag, status)
                n += 1
                if n == next_tick:
                    bar.tick(n)
                    next_tick += _TICK
        finally:
            # the loop keeps n/row in locals for speed; publish them for
            # partial results
            cursor.rows = row
            cursor.time = t0 + n * h if n < n_steps else stop
            bar.close(n)

    def _describe_failure(self, exc: BaseException, t: float) -> tuple[str, str | None]:
        """Readable message for a failure and the name of the failing instance."""
        names = list(self.instances)
        if isinstance(exc, _FMIStatus):
            rank, op = exc.tag
            inst = self.instances[names[rank]]
            inst.state = "fatal" if exc.status >= _FATAL else "error"
            text = (f"instance '{inst.name}' ({inst.model_identifier}): {inst.c_name(op)} returned "
                    f"{inst.status_name(exc.status)} at t={t:.17g}")
        elif isinstance(exc, _SetupFailure):
            inst = self.instances[exc.instance]
            inst.state = "error"
            text = f"instance '{inst.name}' ({inst.model_identifier}): {exc.message}"
        else:
            return f"co-simulation failed at t={t:.17g}: {exc}", None
        logs = [m for s, m in inst.messages if s >= _WARNING]
        if logs:
            text += "; FMU log: " + " | ".join(logs[-3:])
        return text, inst.name

    def _abandon(self, exc: BaseException | None, force_close: bool = False) -> None:
        """Free every instance after a failure; close unless recovery is wanted."""
        if self.close_on_error or force_close:
            self.close()
            return
        fatal = any(i.state == "fatal" for i in self.instances.values())
        for inst in self.instances.values():
            inst.free(terminate=not fatal)
        # the next run re-instantiates from the kept folders
        self._used = True


def _bound_checks(columns, bounds) -> list:
    """``[(buffer column, limit)]`` for ``bounds``; every name must be recorded."""
    if not bounds:
        return []
    index = {name: j for j, (name, _group) in enumerate(columns, start=1)}
    checks = []
    for name, limit in bounds.items():
        if name not in index:
            raise UnknownVariableError(f"bound on {name!r}, which is not a recorded variable")
        limit = float(limit)
        if not limit >= 0.0:
            raise ValueError(f"bound {name} = {limit!r} must be >= 0")
        checks.append((index[name], limit))
    return checks


@dataclass
class _Cursor:
    """Progress of the stepping loop, published when it ends."""

    time: float
    rows: int = 0


class _ProgressBar:
    """tqdm bar that appears only for long runs (or when forced)."""

    def __init__(self, total: int, progress: bool | None):
        self.total = total
        self.bar = None
        self.undecided = progress is None and _stderr_is_tty()
        self.started = _time.perf_counter()
        if progress:
            self._open(0)

    def _open(self, n: int) -> None:
        from tqdm import tqdm
        self.bar = tqdm(total=self.total, initial=n, unit="step", mininterval=0.5,
                        file=sys.stderr, dynamic_ncols=True)

    def tick(self, n: int) -> None:
        if self.bar is not None:
            self.bar.update(n - self.bar.n)
            return
        if self.undecided:
            self.undecided = False
            expected = (_time.perf_counter() - self.started) / n * self.total
            if expected > _PROGRESS_THRESHOLD:
                self._open(n)

    def close(self, n: int) -> None:
        if self.bar is not None:
            # ticks come every _TICK steps: show the step the loop really reached
            self.bar.update(n - self.bar.n)
            self.bar.close()


def _stderr_is_tty() -> bool:
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


def step_count(t0: float, stop: float, h: float) -> int:
    """Number of steps N with ``t0 + N h == stop`` (to rounding).

    Raises
    ------
    ValueError
        A time that is not a finite number (an infinite horizon has no step
        count; NaN compares false with everything, so it is named here rather
        than reported as out of order), ``h <= 0``, ``stop < t0``, or
        ``stop - t0`` not a whole number of steps.
    """
    for name, value in (("start_time", t0), ("stop_time", stop), ("step_size", h)):
        if not math.isfinite(value):
            raise ValueError(f"{name} {value!r} is not a finite number")
    if not h > 0:
        raise ValueError(f"step_size must be positive, got {h!r}")
    if not (stop >= t0):
        raise ValueError(f"stop_time {stop!r} is before start_time {t0!r}")
    ratio = (stop - t0) / h
    if not math.isfinite(ratio):
        # finite times can still overflow: 1e308 - (-1e308)
        raise ValueError(f"stop_time - start_time = {stop - t0!r} is too many steps of {h!r}")
    n = round(ratio)
    if abs(ratio - n) > 1e-9 * max(1.0, ratio):
        raise ValueError(f"stop_time - start_time = {stop - t0!r} is not a whole number of "
                         f"steps of {h!r}")
    return int(n)


def interval_steps(output_interval: float, step_size: float) -> int:
    """Communication steps per recorded row: ``output_interval / step_size``, a whole number >= 1.

    Raises
    ------
    ValueError
        An interval that is not a positive whole multiple of the step (relative mismatch above 1e-9).
    """
    interval = float(output_interval)
    ratio = interval / step_size if math.isfinite(interval) and interval > 0 else math.nan
    k = round(ratio) if math.isfinite(ratio) else 0
    if k < 1 or abs(ratio - k) > 1e-9 * ratio:
        raise ValueError(f"output interval {output_interval!r} s is not a whole multiple of the step "
                         f"{step_size!r} s")
    return int(k)


def _convert(name: str, kind: str, value: Any):
    """Convert a parameter value to the Python type fmpy expects for ``kind``."""
    try:
        if kind == "Real":
            return float(value)
        if kind == "Integer":
            if isinstance(value, str):
                value = float(value) if any(c in value for c in ".eE") else int(value)
            if isinstance(value, float) and not value.is_integer():
                raise ValueError("not an integer")
            return int(value)
        if kind == "Boolean":
            if isinstance(value, str):
                lowered = value.strip().lower()
                if lowered not in ("true", "false", "1", "0"):
                    raise ValueError("not a boolean")
                return lowered in ("true", "1")
            return bool(value)
        return str(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"'{name}': cannot use {value!r} as {kind} ({exc})") from None


def simulate(system: System, stop_time: float, step_size: float, start_time: float = 0.0,
             algorithm: str = GAUSS_SEIDEL, record_every: int = 1,
             outputs: Sequence[str] | None = None, progress: bool | None = None,
             parameters: Mapping[str, Any] | None = None, validate: bool = True,
             bounds: Mapping[str, float] | None = None,
             loop_tolerance: float = DEFAULT_TOLERANCE,
             loop_iterations: int = DEFAULT_MAX_ITERATIONS,
             loop_method: str = AUTO, input: np.ndarray | Sequence[np.ndarray] | None = None,
             output: Sequence[str] | None = None, output_interval: float | None = None) -> np.ndarray:
    """One-shot co-simulation: build a :class:`Master`, run once, clean up.

    Parameters
    ----------
    system : System
    stop_time, step_size, start_time : float
    algorithm : {"gauss-seidel", "jacobi"}
    record_every : int
    outputs : list of str, optional
        Variables to record (default: every output), see :meth:`Master.run`.
    progress : bool, optional
    parameters : dict, optional
        Overrides of ``system.parameters``.
    validate : bool, default True
        Validate the model descriptions (see :class:`Master`).
    bounds : dict, optional
        Divergence bounds, see :meth:`Master.run`.
    loop_tolerance, loop_iterations, loop_method
        How algebraic loops are solved, see :meth:`Master.run`.
    input : numpy structured array or a sequence of them, optional
        Signals for unconnected inputs, see :meth:`Master.run`.
    output : list of str, optional
        fmpy's name of ``outputs`` (give one of the two).
    output_interval : float, optional
        fmpy's keyword: seconds between recorded rows, a whole multiple of
        ``step_size`` (instead of ``record_every``).

    Returns
    -------
    numpy.ndarray
        Structured result array, see :meth:`Master.run`.
    """
    if output is not None:
        if outputs is not None:
            raise ValueError("give output or outputs, not both")
        outputs = output
    with Master(system, validate=validate) as master:
        return master.run(stop_time, step_size, start_time, algorithm=algorithm,
                          parameters=parameters, record_every=record_every,
                          outputs=outputs, progress=progress, bounds=bounds,
                          loop_tolerance=loop_tolerance, loop_iterations=loop_iterations,
                          loop_method=loop_method, input=input, output_interval=output_interval)
