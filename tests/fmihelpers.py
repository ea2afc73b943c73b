"""FMU instances for tests that drive an FMU's binary through fmpy's low-level API."""
from __future__ import annotations

import contextlib
import shutil
import tempfile

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave


@contextlib.contextmanager
def slaves(fmu, *names, parameters=None, initialize=True):
    """Fresh instances of ``fmu`` (one extraction each), initialised unless told not to, freed on exit.

    Each slave carries ``vr``, the name -> value reference map; ``parameters``
    (Real values by name) are set in initialization mode.
    """
    md = read_model_description(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    made, folders = [], []
    try:
        for name in names:
            folders.append(extract(fmu, unzipdir=tempfile.mkdtemp(prefix="fmu")))
            slave = FMU2Slave(guid=md.guid, unzipDirectory=folders[-1],
                              modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
            slave.vr = vr
            slave.instantiate()
            made.append(slave)
            if initialize:
                slave.setupExperiment(startTime=0.0)
                slave.enterInitializationMode()
                for key, value in (parameters or {}).items():
                    slave.setReal([vr[key]], [value])
                slave.exitInitializationMode()
        yield made
    finally:
        for slave in made:
            with contextlib.suppress(FMICallException):
                slave.terminate()
            slave.freeInstance()
        for folder in folders:
            shutil.rmtree(folder, ignore_errors=True)
