"""The C front binary (``cosim/fmi/native/fmu_proxy.c``) on plain pythonfmu FMUs.

Tiny FMUs are built with plain pythonfmu, then given the front binary with
:func:`cosim.fmi.export.attach_front_binary`. With it they run in the ``ecos``
command-line host (a C program without Python), alone and as a two-FMU SSP
loop, and still simulate in fmpy; an error logged by the Python side becomes
an fmi2Error return. Also: parsing of Ecos result files.
"""
from __future__ import annotations

import ctypes
import gc
import importlib.util
import os
import shutil
import sys
import zipfile
from ctypes import byref
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import printLogMessage
from fmpy.fmi2 import fmi2CallbackLoggerTYPE

from cosim.engine.ecos import EcosError, read_ecos_csv, run_ecos_cli
from cosim.fmi.export import BuildError, attach_front_binary, compile_proxy
from tinyfmus import build_fmus

HAVE_ECOSPY = importlib.util.find_spec("ecospy") is not None
needs_ecospy = pytest.mark.skipif(not HAVE_ECOSPY, reason="ecospy is not installed, so there is no ecos engine to run")

# do_step goes through `math` so that an extension module is imported inside
# the FMU's interpreter: that import is what fails when libpython's symbols
# are not global in the host.
DOUBLER = '''
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class NativeTestDoubler(Fmi2Slave):
    """y = 2 u, computed in do_step."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 1.5
        self.y = 0.0
        self.t_end = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        self.register_variable(Real("t_end", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.y = math.ldexp(self.u, 1)
        self.t_end = current_time + step_size
        return True
'''

COUNTER = '''
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Integer, Real


class NativeTestCounter(Fmi2Slave):
    """Counts its steps; y = number of steps taken, seen_u = u during the last step."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.n = 0
        self.y = 0.0
        self.seen_u = -1.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Integer("n", causality=Fmi2Causality.output))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        self.register_variable(Real("seen_u", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.n += 1
        self.seen_u = self.u
        self.y = math.fsum([float(self.n)])
        return True
'''

# Logs an error (and returns True, as our adapters do) for a negative input;
# logs an ordinary message on every step.
REJECTER = '''
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Real
from pythonfmu.enums import Fmi2Status


class NativeTestRejecter(Fmi2Slave):
    """y = sqrt(u); a negative u is reported as an error and leaves y unchanged."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 4.0
        self.y = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.log(f"stepping at t = {current_time!r}")
        if self.u < 0.0:
            self.log(f"u = {self.u!r} is negative, 100% refused", Fmi2Status.error)
            return True
        self.y = math.sqrt(self.u)
        return True
'''

SCRIPTS = {"NativeTestDoubler": DOUBLER, "NativeTestCounter": COUNTER, "NativeTestRejecter": REJECTER}

SSD = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
    version="1.0" name="loop">
  <ssd:System name="loop">
    <ssd:Elements>
      <ssd:Component name="counter" source="resources/counter.fmu">
        <ssd:Connectors>
          <ssd:Connector name="u" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="y" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
      </ssd:Component>
      <ssd:Component name="doubler" source="resources/doubler.fmu">
        <ssd:Connectors>
          <ssd:Connector name="u" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="y" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
      </ssd:Component>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="counter" startConnector="y" endElement="doubler" endConnector="u"/>
      <ssd:Connection startElement="doubler" startConnector="y" endElement="counter" endConnector="u"/>
    </ssd:Connections>
  </ssd:System>
</ssd:SystemStructureDescription>
"""


# ------------------------------------------------------------------ helpers
@pytest.fixture(scope="module")
def proxy(tmp_path_factory):
    """The front binary compiled once for this module."""
    return compile_proxy(tmp_path_factory.mktemp("proxy"))


@pytest.fixture(scope="module")
def built(tmp_path_factory, proxy):
    """Plain and front-binary copies of the tiny FMUs: ``{"doubler": ..., "doubler_front": ...}``."""
    base = tmp_path_factory.mktemp("tiny")
    src = base / "src"
    src.mkdir()
    scripts = []
    for name, body in SCRIPTS.items():
        path = src / f"{name}.py"
        path.write_text(body.lstrip())
        scripts.append(path)
    # In a child process, so that this process never imports the scripts
    # (pythonfmu imports them while building).
    fmus = build_fmus(scripts, base / "plain")
    out = {}
    for fmu in fmus:
        key = fmu.stem.replace("NativeTest", "").lower()
        front = base / f"{key}_front.fmu"
        shutil.copy(fmu, front)
        attach_front_binary(front, proxy)
        out[key], out[f"{key}_front"] = fmu, front
    return out


def _members(fmu: Path) -> dict:
    """Every archive member of ``fmu``, name -> bytes.

    Parameters
    ----------
    fmu : pathlib.Path

    Returns
    -------
    dict of str to bytes
    """
    with zipfile.ZipFile(fmu) as archive:
        return {name: archive.read(name) for name in archive.namelist()}


def _bare_env():
    """This environment minus anything that could lend an FMU a Python.

    Returns
    -------
    dict of str to str
    """
    return {k: v for k, v in os.environ.items()
            if k not in ("LD_PRELOAD", "PYTHONPATH", "PYTHONHOME", "FLEXCOSIM_LIBPYTHON")}


def _compensate_pythonfmu_refcount(module_name: str) -> None:
    """Give back the reference pythonfmu's binary steals from a model module per instantiation.

    pythonfmu 0.7.0's ``findClass`` ``Py_DECREF``s the borrowed dict of the
    model's module on every ``fmi2Instantiate``, so a plain pythonfmu model's
    globals are freed after as many instantiations as they have owners (the
    module and its functions). The project's own FMUs guard against this in
    their entry script; these tiny plain ones do not, and this process
    instantiates the same tiny model more than once.

    Parameters
    ----------
    module_name : str
        The FMU's script module (its model identifier here).
    """
    module = sys.modules.get(module_name)
    if module is None:
        return
    globals_ = module.__dict__
    owners = len(gc.get_referrers(globals_))
    held = sys.getrefcount(globals_) - 2  # minus the call's argument and the local name
    for _ in range(owners - held):
        ctypes.pythonapi.Py_IncRef(ctypes.py_object(globals_))


# --------------------------------------------------------- attach / compile
def test_attach_front_binary_moves_the_core_aside(built, proxy):
    plain, front = _members(built["doubler"]), _members(built["doubler_front"])
    core = "binaries/linux64/NativeTestDoubler.so"
    assert front[core] == proxy.read_bytes()
    assert front["binaries/linux64/NativeTestDoubler_pythonfmu.so"] == plain[core]
    # Everything else is carried over unchanged (pythonfmu's caches excepted).
    kept = {n: b for n, b in plain.items() if n != core and "__pycache__" not in n}
    assert {n: front[n] for n in kept} == kept
    assert set(front) == set(kept) | {core, "binaries/linux64/NativeTestDoubler_pythonfmu.so"}


def test_front_binary_is_an_fmi2_library(proxy):
    lib = ctypes.CDLL(str(proxy))
    lib.fmi2GetVersion.restype = ctypes.c_char_p
    lib.fmi2GetTypesPlatform.restype = ctypes.c_char_p
    assert lib.fmi2GetVersion() == b"2.0"
    assert lib.fmi2GetTypesPlatform() == b"default"
    for name in ("fmi2Instantiate", "fmi2DoStep", "fmi2SerializeFMUstate", "fmi2GetRealOutputDerivatives"):
        assert hasattr(lib, name), name


def test_attach_twice_is_refused(built, proxy, tmp_path):
    again = tmp_path / "again.fmu"
    shutil.copy(built["doubler_front"], again)
    with pytest.raises(BuildError, match="already has a front binary"):
        attach_front_binary(again, proxy)
    # A refused attach leaves the file alone.
    assert again.read_bytes() == built["doubler_front"].read_bytes()


def test_attach_refuses_an_fmu_without_linux_binary(built, proxy, tmp_path):
    bogus = tmp_path / "bogus.fmu"
    with zipfile.ZipFile(bogus, "w") as archive:
        archive.writestr("modelDescription.xml", _members(built["doubler"])["modelDescription.xml"])
    with pytest.raises(BuildError, match="linux64"):
        attach_front_binary(bogus, proxy)


def test_missing_compiler_is_reported(monkeypatch, tmp_path):
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(BuildError, match="C compiler"):
        compile_proxy(tmp_path)


# -------------------------------------------------------------------- fmpy
def test_front_fmu_still_runs_in_fmpy(built):
    from fmpy import simulate_fmu

    for key in ("doubler", "doubler_front"):
        result = simulate_fmu(str(built[key]), stop_time=1.0, step_size=0.1, output_interval=0.1,
                              start_values={"u": 2.5})
        _compensate_pythonfmu_refcount("NativeTestDoubler")
        assert result["time"][-1] == pytest.approx(1.0)
        np.testing.assert_array_equal(result["y"][1:], 5.0)
        np.testing.assert_allclose(result["t_end"][1:], result["time"][1:], rtol=0, atol=1e-12)


def test_logged_error_becomes_fmi2_error(built, tmp_path):
    """The front binary returns fmi2Error for a call during which the model logged an error."""
    from fmpy import calloc, extract, free, read_model_description
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions)
    from fmpy.logging import addLoggerProxy

    path = str(built["rejecter_front"])
    md = read_model_description(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    messages = []
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = _LOGGER
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    # fmpy's proxy formats the variadic message, then calls the one logger it
    # keeps process-wide: _LOGGER, which lives as long as this module.
    addLoggerProxy(byref(callbacks))
    _SINK[:] = [messages]
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(path, unzipdir=str(tmp_path / "x")),
                      modelIdentifier="NativeTestRejecter", instanceName="rejecter")
    slave.instantiate(callbacks=callbacks, loggingOn=False)
    _compensate_pythonfmu_refcount("NativeTestRejecter")
    try:
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        slave.doStep(0.0, 0.1)
        assert slave.getReal([vr["y"]]) == [2.0]
        # loggingOn=False: ordinary messages stay inside.
        assert messages == []

        slave.setReal([vr["u"]], [-1.0])
        with pytest.raises(FMICallException) as info:
            slave.doStep(0.1, 0.1)
        assert info.value.status == 3  # fmi2Error, not fmi2Fatal
        # Errors always reach the host, verbatim (a '%' is not a format).
        assert messages == [(3, "u = -1.0 is negative, 100% refused")]

        # The instance is still usable.
        slave.setReal([vr["u"]], [9.0])
        slave.doStep(0.2, 0.1)
        assert slave.getReal([vr["y"]]) == [3.0]

        # With logging switched on, ordinary messages come through as well.
        slave.setDebugLogging(True, [])
        slave.doStep(0.3, 0.1)
        assert messages[-1] == (0, "stepping at t = 0.3")
        slave.terminate()
    finally:
        slave.freeInstance()
        _SINK[:] = []


_SINK: list = []


def _dispatch(env, instance, status, category, message):
    """Logger callback: append to the list the running test put in ``_SINK``."""
    if _SINK:
        _SINK[0].append((status, message.decode("utf-8", "replace")))
    else:
        # fmpy's default callbacks share the proxy: print as fmpy itself would.
        printLogMessage(env, instance, status, category, message)


# Module-level so that fmpy's process-wide pointer to it never dangles.
_LOGGER = fmi2CallbackLoggerTYPE(_dispatch)


# -------------------------------------------------------------------- ecos
def _ssp(tmp_path: Path, counter: Path, doubler: Path) -> Path:
    """Pack the counter/doubler loop of :data:`SSD` into an SSP file.

    Parameters
    ----------
    tmp_path : pathlib.Path
    counter, doubler : pathlib.Path
        The FMUs to put in.

    Returns
    -------
    pathlib.Path
    """
    ssp = tmp_path / "loop.ssp"
    with zipfile.ZipFile(ssp, "w") as archive:
        archive.writestr("SystemStructure.ssd", SSD)
        archive.write(counter, "resources/counter.fmu")
        archive.write(doubler, "resources/doubler.fmu")
    return ssp


@needs_ecospy
def test_ecos_runs_one_front_fmu(built, tmp_path):
    run = run_ecos_cli(built["doubler_front"], step_size=1e-3, stop_time=1.0, out_dir=tmp_path / "out",
                       env=_bare_env(), share_python_path=False, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.csv_paths == [tmp_path / "out" / "doubler_front.csv"]

    data = read_ecos_csv(run.csv_paths[0])
    assert data.dtype.names[:2] == ("time", "iterations")
    assert len(data) == 1001
    np.testing.assert_array_equal(data["iterations"], np.arange(1001))
    # Row 0 is the initial state; row k follows the k-th step.
    assert data["instance::y"][0] == 0.0
    np.testing.assert_array_equal(data["instance::y"][1:], 3.0)
    np.testing.assert_allclose(data["instance::t_end"][1:], data["time"][1:], atol=1e-6)
    np.testing.assert_allclose(data["time"], np.arange(1001) * 1e-3, atol=1e-9)


@needs_ecospy
def test_ecos_runs_a_loop_of_two_front_fmus(built, tmp_path):
    ssp = _ssp(tmp_path, built["counter_front"], built["doubler_front"])
    run = run_ecos_cli(ssp, step_size=0.0625, stop_time=1.0, out_dir=tmp_path / "out", env=_bare_env(),
                       share_python_path=False, timeout=300)
    # Exit 0 also means unloading both FMUs did not crash the process.
    assert run.returncode == 0, run.stdout + run.stderr

    data = read_ecos_csv(run.csv_paths[0])
    k = data["iterations"]
    np.testing.assert_array_equal(k, np.arange(17))
    np.testing.assert_array_equal(data["counter::n"], k)
    # Jacobi exchange: outputs are copied to inputs after every step (and
    # after initialisation), so each row shows inputs equal to their sources,
    # and a step from t_k uses the other FMU's outputs at t_k.
    np.testing.assert_array_equal(data["doubler::u"], data["counter::y"])
    np.testing.assert_array_equal(data["counter::u"], data["doubler::y"])
    np.testing.assert_array_equal(data["doubler::y"][1:], 2.0 * (k[1:] - 1))
    np.testing.assert_array_equal(data["counter::seen_u"][2:], data["doubler::y"][1:-1])


@needs_ecospy
def test_ecos_without_front_binary_fails(built, tmp_path):
    """Counter-check: the plain pythonfmu FMU does not survive the C host on its own."""
    run = run_ecos_cli(built["doubler"], step_size=1e-3, stop_time=0.1, out_dir=tmp_path / "out",
                       env=_bare_env(), share_python_path=False, timeout=300)
    assert run.returncode != 0 or not run.csv_paths


@needs_ecospy
def test_run_ecos_cli_refuses_runs_too_short_for_ecos(built, tmp_path):
    with pytest.raises(ValueError, match="10 steps"):
        run_ecos_cli(built["doubler_front"], step_size=0.1, stop_time=0.5, out_dir=tmp_path)


# ---------------------------------------------------------------- ecos CSV
def test_read_ecos_csv_types(tmp_path):
    csv = tmp_path / "r.csv"
    csv.write_text(
        "iterations, time, m::x[REAL], m::n[INT], m::flag[BOOL], m::label[STR]\n"
        "0, 0, 0.500000, 3, 0, a b,c\n"
        "1, 0.1, -1.250000, 4, 1, d\n"
    )
    data = read_ecos_csv(csv)
    assert data.dtype.names == ("time", "iterations", "m::x", "m::n", "m::flag", "m::label")
    np.testing.assert_array_equal(data["time"], [0.0, 0.1])
    np.testing.assert_array_equal(data["iterations"], [0, 1])
    np.testing.assert_array_equal(data["m::x"], [0.5, -1.25])
    np.testing.assert_array_equal(data["m::n"], [3, 4])
    np.testing.assert_array_equal(data["m::flag"], [False, True])
    assert list(data["m::label"]) == ["a b,c", "d"]


@pytest.mark.parametrize("text, match", [
    ("a, b\n1, 2\n", "not an Ecos result file"),
    ("", "empty"),
    ("iterations, time, m::x\n0, 0, 1.0\n", "cannot parse column"),
    ("iterations, time, m::x[REAL]\n0, 0\n", "row 0 has 2 fields"),
])
def test_read_ecos_csv_rejects_malformed_files(tmp_path, text, match):
    csv = tmp_path / "bad.csv"
    csv.write_text(text)
    with pytest.raises(EcosError, match=match):
        read_ecos_csv(csv)
