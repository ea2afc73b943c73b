"""The engine's exceptions: what a failed run, a bad system or an unusable FMU raises.

The public ones are re-exported by :mod:`cosim.engine`; the underscored ones
pass between the master's parts and never reach a caller.
"""
from __future__ import annotations

import signal
from typing import Sequence

import numpy as np

from .interrupt import Interrupted


class CosimulationError(RuntimeError):
    """An FMU failed (fmi2Error/fmi2Fatal/exception) during a run.

    Attributes
    ----------
    result : numpy.ndarray or None
        Structured array with the rows recorded up to the last completed
        communication point (same columns as a full result).
    time : float or None
        Communication point at which the failure happened: the start of the
        failed step, or the exchange time if a get/set failed.
    instance : str or None
        Name of the failing instance, when known.
    """

    def __init__(self, message: str, result: np.ndarray | None = None,
                 time: float | None = None, instance: str | None = None):
        super().__init__(message)
        self.result = result
        self.time = time
        self.instance = instance


class DivergenceError(CosimulationError):
    """A recorded variable left its bound (or became NaN): the run was stopped early.

    Attributes are those of :class:`CosimulationError`; ``result`` includes
    the row that crossed the bound, ``variable`` and ``value`` name it.
    """

    def __init__(self, message: str, result: np.ndarray | None = None,
                 time: float | None = None, variable: str | None = None,
                 value: float | None = None):
        super().__init__(message, result, time)
        self.variable = variable
        self.value = value


class _Diverged(Exception):
    """Internal: raised by the stepping loop when a bound check fails."""

    def __init__(self, column: int, value: float, time: float):
        super().__init__(column, value, time)
        self.column, self.value, self.time = column, value, time


class CosimulationInterrupted(Interrupted):
    """The run was stopped by SIGINT or SIGTERM (or a KeyboardInterrupt); partial results are attached.

    An :class:`~cosim.engine.interrupt.Interrupted`, so a ``KeyboardInterrupt``:
    an interrupt still stops the caller.

    Attributes
    ----------
    result : numpy.ndarray or None
        The rows recorded up to the last completed communication point (same
        columns as a full result).
    time : float or None
        The communication point reached [s]: its values were exchanged, no FMU
        stepped past it (the last row's time when every point is recorded).
    signum : int
        The signal (``signal.SIGINT`` for a plain KeyboardInterrupt).
    """

    def __init__(self, message: str, result: np.ndarray | None = None,
                 time: float | None = None, signum: int = signal.SIGINT):
        super().__init__(message, signum)
        self.result = result
        self.time = time


class AlgebraicLoopError(ValueError):
    """Connections close a loop through direct-feedthrough outputs.

    Attributes
    ----------
    loop : list of str
        Port names along the loop, e.g. ``["a.y", "b.u", "b.y", "a.u"]``.
    """

    def __init__(self, loop: Sequence[str]):
        self.loop = list(loop)
        super().__init__("algebraic loop: " + " -> ".join(self.loop))


class UnknownVariableError(KeyError):
    """A name ``instance.variable`` does not exist in the system."""

    def __str__(self) -> str:
        # KeyError would print the repr of the message, quotes and all
        return str(self.args[0]) if self.args else ""


class ConnectionSpecError(ValueError):
    """A connection is malformed (wrong causality, type or a doubly driven input)."""


class UnsupportedFMUError(ValueError):
    """The FMU is not an FMI 2.0 Co-Simulation FMU."""


class _FMIStatus(Exception):
    """Internal: an FMI call returned a status worse than fmi2Warning."""

    def __init__(self, tag: tuple[int, str], status: int):
        super().__init__(tag, status)
        self.tag = tag
        self.status = status


class _SetupFailure(Exception):
    """Internal: an fmpy call during setup/initialization failed."""

    def __init__(self, instance: str, message: str):
        super().__init__(message)
        self.instance = instance
        self.message = message
