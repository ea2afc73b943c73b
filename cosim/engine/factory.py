"""The instance of an FMU of either FMI version: :func:`open_instance`."""
from __future__ import annotations

import os

from .fmufile import fmi_version
from .instance import Instance
from .instance2 import Instance2
from .instance3 import Instance3

#: the major FMI version -> the instance class that drives it
INSTANCE_CLASSES = {2: Instance2, 3: Instance3}


def open_instance(name: str, path: str | os.PathLike, validate: bool = True, logging_on: bool = True) -> Instance:
    """An :class:`~cosim.engine.instance2.Instance2` or :class:`~cosim.engine.instance3.Instance3` of the FMU at ``path``.

    Parameters
    ----------
    name : str
        The instance name (the FMU's ``instanceName``, the prefix of ``name.variable``).
    path : path-like
        An FMU file or an extracted FMU folder (used in place).
    validate : bool
        Validate the model description against its schema.
    logging_on : bool
        ``loggingOn`` of the instantiation.

    Raises
    ------
    UnsupportedFMUError
        Not an FMU, or not a Co-Simulation FMU of the version its ``fmiVersion`` says.
    """
    cls = Instance3 if fmi_version(path).startswith("3.") else Instance2
    return cls(name, path, validate=validate, logging_on=logging_on)
