"""The co-simulation engine: runs FMI 2.0 and 3.0 Co-Simulation FMUs, the project's or anyone's.

The master, one idea per module, each importing only those listed before it:

* ``interrupt``: SIGINT and SIGTERM noted while a run steps, acted on
  between communication points (:class:`~cosim.engine.interrupt.Interrupted`);
* ``errors``: what a failed run, a bad system or an unusable FMU raises;
* ``fmufile``: opening an FMU file, its ``fmiVersion``, the process's shared
  extraction of each file;
* ``instance``: one FMU instance on fmpy (model description, library, life
  cycle), the operations the plan calls; ``instance2`` and ``instance3`` bind
  them to the C functions of FMI 2.0 and FMI 3.0, ``factory`` picks one;
* ``system``: what is co-simulated (:class:`System`, :class:`Connection`),
  ``instance.variable`` names and the checks of the connections;
* ``loops``: algebraic loops found, torn and solved (fixed point, Newton);
* ``graph``: the port graph, algebraic loops, the Gauss-Seidel and Jacobi
  order of the exchanges;
* ``plan``: the FMI calls of one run, prepared once (value bus, copiers,
  recorded columns);
* ``result``: the structured result array, :func:`write_csv`, :func:`write_result` and
  :func:`read_input_csv`;
* ``master``: :class:`Master` (initialize, step, record, clean up after a
  failure) and :func:`simulate`.

Beside it: ``ssp`` reads and writes SSP 1.0 archives as a :class:`System`;
``loop`` is the in-process sampled-data loop (model objects, no FMI) the
master is checked against; ``ecos`` runs SSP files in the Ecos C++ engine.

The public API is importable from here::

    from cosim.engine import System, simulate
"""
from .errors import (
    AlgebraicLoopError,
    ConnectionSpecError,
    CosimulationError,
    CosimulationInterrupted,
    DivergenceError,
    UnknownVariableError,
    UnsupportedFMUError,
)
from .loops import LoopConvergenceError
from .master import Master, simulate
from .result import read_input_csv, write_csv, write_result
from .system import Connection, System

__all__ = [
    "AlgebraicLoopError",
    "Connection",
    "ConnectionSpecError",
    "CosimulationError",
    "CosimulationInterrupted",
    "DivergenceError",
    "LoopConvergenceError",
    "Master",
    "System",
    "UnknownVariableError",
    "UnsupportedFMUError",
    "simulate",
    "write_csv",
    "write_result",
    "read_input_csv",
]
