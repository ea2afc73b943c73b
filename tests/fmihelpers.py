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


FMI2_ERROR = 3


def assert_fmi_error(call):
    """``call()`` must fail with fmi2Error (3): rejected, not fatal."""
    import pytest

    with pytest.raises(FMICallException) as info:
        call()
    assert info.value.status == FMI2_ERROR


def rows_after_restore(slave, run, before, after):
    """``(first, again)``: ``after`` steps from the state at step ``before``, run, restored, run again.

    ``run(slave, t0, n) -> (rows, t)`` as for :func:`check_serialized_state_moves_between_instances`;
    the two must be equal for a bit-exact fmi2GetFMUstate/fmi2SetFMUstate.
    """
    _, t = run(slave, 0.0, before)
    state = slave.getFMUstate()
    first, _ = run(slave, t, after)
    slave.setFMUstate(state)
    again, _ = run(slave, t, after)
    slave.freeFMUstate(state)
    return first, again


def check_serialized_state_moves_between_instances(fmu, run, before=40, after=25):
    """A state serialised from one instance continues bit-identically in another.

    ``run(slave, t0, n) -> (rows, t)`` drives ``n`` steps and returns what was read.
    """
    with slaves(fmu, "a", "b") as (a, b):
        _, t = run(a, 0.0, before)
        state = a.getFMUstate()
        blob = a.serializeFMUstate(state)
        a.freeFMUstate(state)
        expected, _ = run(a, t, after)
        restored = b.deSerializeFMUstate(blob)
        b.setFMUstate(restored)
        b.freeFMUstate(restored)
        got, _ = run(b, t, after)
    assert got == expected


def check_nan_input_is_rejected_and_harmless(fmu, run, name, steps=10):
    """NaN on input ``name`` is an fmi2Error, and the instance then runs as one never given it."""
    with slaves(fmu, "ref", "bad") as (ref, bad):
        reference, _ = run(ref, 0.0, steps)
        assert_fmi_error(lambda: bad.setReal([bad.vr[name]], [float("nan")]))
        got, _ = run(bad, 0.0, steps)
    assert got == reference
