"""The co-simulation engine: runs FMI 2.0 Co-Simulation FMUs, the project's or anyone's.

``master`` is the fixed-step master (Gauss-Seidel or Jacobi) on fmpy;
``ssp`` reads and writes SSP 1.0 archives as a :class:`System`; ``loop`` is
the in-process sampled-data loop (model objects, no FMI) the master is
checked against; ``ecos`` runs SSP files in the Ecos C++ engine.

The public API of the master is importable from here::

    from cosim.engine import System, simulate
"""
from .master import (
    AlgebraicLoopError,
    Connection,
    ConnectionSpecError,
    CosimulationError,
    CosimulationInterrupted,
    DivergenceError,
    Master,
    System,
    UnknownVariableError,
    UnsupportedFMUError,
    simulate,
    write_csv,
)

__all__ = [
    "AlgebraicLoopError",
    "Connection",
    "ConnectionSpecError",
    "CosimulationError",
    "CosimulationInterrupted",
    "DivergenceError",
    "Master",
    "System",
    "UnknownVariableError",
    "UnsupportedFMUError",
    "simulate",
    "write_csv",
]
