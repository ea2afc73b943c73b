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
import subprocess
import sys
import sysconfig
import zipfile
from ctypes import byref
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import printLogMessage
from fmpy.fmi2 import fmi2CallbackLoggerTYPE

from cosim.engine.ecos import EcosError, read_ecos_csv, run_ecos_cli
from cosim.fmi.export import BuildError, _libpython, attach_front_binary, compile_proxy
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

# An exception escaping do_step: pythonfmu reports it as fmi2Fatal, with a
# NULL log category.
RAISER = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class NativeTestRaiser(Fmi2Slave):
    """do_step raises."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y = 0.0
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        raise RuntimeError("step refused")
'''

SCRIPTS = {"NativeTestDoubler": DOUBLER, "NativeTestCounter": COUNTER, "NativeTestRejecter": REJECTER,
           "NativeTestRaiser": RAISER}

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
            if k not in ("LD_PRELOAD", "PYTHONPATH", "PYTHONHOME", "FLEXCOSIM_LIBPYTHON", "FLEXCOSIM_PYTHON")}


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


@pytest.mark.parametrize("fmi", [2, 3])
def test_missing_compiler_is_reported(monkeypatch, tmp_path, fmi):
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(BuildError, match="C compiler"):
        compile_proxy(tmp_path, fmi)


@pytest.mark.parametrize("fmi", [2, 3])
def test_both_front_binaries_are_compiled_with_cc(monkeypatch, tmp_path, fmi):
    import shutil

    monkeypatch.setenv("CC", shutil.which("false"))
    with pytest.raises(BuildError, match=r"compiling fmu3?_proxy\.c with .*false failed"):
        compile_proxy(tmp_path, fmi)
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with pytest.raises(BuildError, match="could not be run"):
        compile_proxy(tmp_path, fmi)


# -------------------------------------------------------------------- fmpy
def test_front_fmu_still_runs_in_fmpy(built, tmp_path):
    from fmpy import extract, simulate_fmu

    for key in ("doubler", "doubler_front"):
        folder = extract(str(built[key]), unzipdir=str(tmp_path / key))
        result = simulate_fmu(folder, stop_time=1.0, step_size=0.1, output_interval=0.1,
                              start_values={"u": 2.5})
        _compensate_pythonfmu_refcount("NativeTestDoubler")
        if key == "doubler":
            # what the front binary does for its FMUs: the plain binary's interpreter guard,
            # released now, is not released twice at this process's exit (heap corruption)
            ctypes.CDLL(str(Path(folder) / "binaries" / "linux64" / "NativeTestDoubler.so")).finalizePythonInterpreter()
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


# ------------------------------------------------------------------ C host
HOST_SOURCE = Path(__file__).resolve().parent / "fmi2_host.c"


@pytest.fixture(scope="module")
def c_host(tmp_path_factory):
    """``tests/fmi2_host.c`` compiled: a C FMI host without Python."""
    import fmpy

    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler to build the test host with")
    out = tmp_path_factory.mktemp("host") / "fmi2_host"
    headers = Path(fmpy.__file__).parent / "c-code"
    done = subprocess.run([cc, "-O1", "-Wall", f"-I{headers}", str(HOST_SOURCE), "-o", str(out), "-ldl"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return out


@pytest.fixture(scope="module")
def venv_without_numpy(tmp_path_factory):
    """A virtual environment of this Python that cannot import numpy.

    The FMUs need nothing else from it: pythonfmu's package rides along in
    each FMU's resources folder. No pip, so no network.
    """
    venv = tmp_path_factory.mktemp("venv") / "no-numpy"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    probe = subprocess.run([str(venv / "bin" / "python"), "-c", "import numpy"], capture_output=True)
    assert probe.returncode != 0, f"{venv} imports numpy: the test needs an environment without it"
    return venv


def _run_host(host: Path, fmu: Path, where: Path, env: dict, steps: int = 1) -> list:
    """Run the C host on ``fmu``; return its output lines, split at tabs.

    Parameters
    ----------
    host : pathlib.Path
        The compiled ``fmi2_host``.
    fmu : pathlib.Path
    where : pathlib.Path
        Folder to extract the FMU into.
    env : dict of str to str
        The host's whole environment.
    steps : int

    Returns
    -------
    list of list of str
    """
    from fmpy import extract, read_model_description

    md = read_model_description(str(fmu))
    folder = extract(str(fmu), unzipdir=str(where))
    run = subprocess.run([str(host), folder, md.coSimulation.modelIdentifier, md.guid, str(steps)],
                         capture_output=True, text=True, env=env, timeout=120)
    # A crash (OMSimulator aborted on a NULL category) shows as a signal here.
    assert run.returncode == 0, f"host exited with {run.returncode}:\n{run.stdout}\n{run.stderr}"
    return [line.split("\t") for line in run.stdout.splitlines()]


def _libpython_file() -> str:
    """The libpython file the front binary opens in a host without Python (see make_python_global)."""
    path = _libpython()[1]
    if not path:
        pytest.skip("this Python has no shared libpython file")
    return path


def _no_numpy_message(python: Path) -> str:
    version = "%d.%d.%d" % sys.version_info[:3]
    return (f"cannot instantiate: this FMU's Python code imports the module 'numpy', which Python "
            f"{version} (executable {python}, libpython {_libpython_file()}) does not have. Install "
            f"'numpy' into that Python, or set the environment variable FLEXCOSIM_PYTHON to the "
            f"executable or folder of a Python {sysconfig.get_python_version()} environment that has "
            f"it (e.g. a virtual environment's bin/python).")


@pytest.mark.parametrize("name", ["bin/python", "."])
def test_c_host_with_a_python_without_numpy_gets_one_message(c_host, venv_without_numpy, fmu_dir,
                                                             tmp_path, name):
    """FLEXCOSIM_PYTHON (an executable or a venv folder) without numpy: NULL, and why."""
    python = venv_without_numpy / "bin" / "python"
    env = dict(_bare_env(), FLEXCOSIM_PYTHON=str(venv_without_numpy / name))
    lines = _run_host(c_host, fmu_dir / "CompositeNNController.fmu", tmp_path / "x", env)
    assert lines == [["log", "3", "logStatusError", _no_numpy_message(python)],
                     ["instantiate", "NULL"],
                     ["null-strings", "0"]]


def test_c_host_runs_in_the_python_flexcosim_python_names(c_host, venv_without_numpy, fmu_dir, tmp_path):
    """The plant needs only the standard library, so it runs in that venv;
    the controller runs in the building Python, which has numpy."""
    ok = [["instantiate", "ok"], ["setupExperiment", "0"], ["enterInitializationMode", "0"],
          ["exitInitializationMode", "0"], ["doStep", "0"], ["doStep", "0"], ["terminate", "0"],
          ["null-strings", "0"]]
    env = dict(_bare_env(), FLEXCOSIM_PYTHON=str(venv_without_numpy))
    assert _run_host(c_host, fmu_dir / "FlexibleJointRobot.fmu", tmp_path / "p", env, steps=2) == ok
    assert _run_host(c_host, fmu_dir / "CompositeNNController.fmu", tmp_path / "c", _bare_env(), steps=2) == ok


# A Python host of its own: ctypes only (no numpy), the logger's variadic
# text as a sixth argument (the front binary always passes "%s", text).
PYTHON_HOST = """
import ctypes, json, sys
folder, model, guid = sys.argv[1:]
lib = ctypes.CDLL(f"{folder}/binaries/linux64/{model}.so")
LOGGER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                          ctypes.c_char_p, ctypes.c_char_p)
seen = []
logger = LOGGER(lambda env, name, status, category, form, text: seen.append(
    [status, category and category.decode(), form and form.decode(), text and text.decode()]))
class Callbacks(ctypes.Structure):
    _fields_ = [("logger", LOGGER), ("allocate", ctypes.c_void_p), ("free", ctypes.c_void_p),
                ("step_finished", ctypes.c_void_p), ("environment", ctypes.c_void_p)]
libc = ctypes.CDLL(None)
callbacks = Callbacks(logger, ctypes.cast(libc.calloc, ctypes.c_void_p),
                      ctypes.cast(libc.free, ctypes.c_void_p), None, None)
lib.fmi2Instantiate.restype = ctypes.c_void_p
made = lib.fmi2Instantiate(b"instance", 1, guid.encode(), f"file://{folder}/resources".encode(),
                           ctypes.byref(callbacks), 0, 0)
print(json.dumps({"instance": made, "log": seen}))
"""


def test_python_host_without_numpy_gets_one_message(venv_without_numpy, fmu_dir, tmp_path):
    """In a host that is itself a Python without numpy, FLEXCOSIM_PYTHON cannot help: the message says so."""
    import json

    from fmpy import extract, read_model_description

    fmu = fmu_dir / "CompositeNNController.fmu"
    md = read_model_description(str(fmu))
    python = venv_without_numpy / "bin" / "python"
    run = subprocess.run([str(python), "-c", PYTHON_HOST, extract(str(fmu), unzipdir=str(tmp_path / "x")),
                          md.coSimulation.modelIdentifier, md.guid],
                         capture_output=True, text=True, env=_bare_env(), timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    # The venv's executable runs on the base installation's libpython.
    libpython = _libpython_file()
    version = "%d.%d.%d" % sys.version_info[:3]
    assert json.loads(run.stdout) == {"instance": None, "log": [[
        3, "logStatusError", "%s",
        f"cannot instantiate: this FMU's Python code imports the module 'numpy', which Python {version} "
        f"(executable {python}, libpython {libpython}) does not have. Install 'numpy' into that Python: "
        f"it is the host's own interpreter, so the environment variable FLEXCOSIM_PYTHON (which chooses "
        f"the Python of hosts without one) does not apply."]]}


def test_flexcosim_python_must_name_a_python_of_this_version(c_host, built, tmp_path):
    missing = tmp_path / "no-such-python"
    env = dict(_bare_env(), FLEXCOSIM_PYTHON=str(missing))
    assert _run_host(c_host, built["doubler_front"], tmp_path / "a", env) == [
        ["log", "3", "logStatusError",
         f"FLEXCOSIM_PYTHON='{missing}' is neither a Python executable nor a folder with bin/python "
         f"or bin/python3 (a virtual environment or a Python installation)"],
        ["instantiate", "NULL"], ["null-strings", "0"]]

    # A venv of another version: its executable is never run, so a stub will do.
    other = tmp_path / "other"
    (other / "bin").mkdir(parents=True)
    (other / "bin" / "python").write_text("#!/bin/sh\nexit 1\n")
    (other / "bin" / "python").chmod(0o755)
    (other / "pyvenv.cfg").write_text("home = /nowhere/bin\nversion = 2.7.18\n")
    env = dict(_bare_env(), FLEXCOSIM_PYTHON=str(other))
    here = sysconfig.get_python_version()
    assert _run_host(c_host, built["doubler_front"], tmp_path / "b", env) == [
        ["log", "3", "logStatusError",
         f"FLEXCOSIM_PYTHON='{other}' is a virtual environment of Python 2.7, but this FMU runs in "
         f"Python {here} (libpython {_libpython_file()}): name a Python {here} environment"],
        ["instantiate", "NULL"], ["null-strings", "0"]]


def test_c_host_never_gets_a_null_category(c_host, built, tmp_path):
    """pythonfmu logs an escaped exception with a NULL category; the host gets its status's."""
    lines = _run_host(c_host, built["raiser_front"], tmp_path / "x", _bare_env())
    assert lines == [["instantiate", "ok"], ["setupExperiment", "0"], ["enterInitializationMode", "0"],
                     ["exitInitializationMode", "0"],
                     ["log", "4", "logStatusFatal",
                      "Fatal py exception encountered: [doStep] PyObject_CallMethod\\n"
                      "RuntimeError('step refused')"],
                     ["doStep", "4"], ["null-strings", "0"]]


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
def test_ecos_runs_a_loop_of_two_front_fmus(built, tmp_path, empty_tempdir):
    ssp = _ssp(tmp_path, built["counter_front"], built["doubler_front"])
    run = run_ecos_cli(ssp, step_size=0.0625, stop_time=1.0, out_dir=tmp_path / "out", env=_bare_env(),
                       share_python_path=False, timeout=300)
    # Exit 0 also means unloading both FMUs did not crash the process.
    assert run.returncode == 0, run.stdout + run.stderr
    # ecos leaves the SSP it unpacked; run_ecos_cli removes it
    assert list(empty_tempdir.iterdir()) == []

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
def test_ecos_without_front_binary_fails(built, tmp_path, empty_tempdir):
    """Counter-check: the plain pythonfmu FMU does not survive the C host on its own."""
    run = run_ecos_cli(built["doubler"], step_size=1e-3, stop_time=0.1, out_dir=tmp_path / "out",
                       env=_bare_env(), share_python_path=False, timeout=300)
    assert run.returncode != 0 or not run.csv_paths
    # nor does the FMU the crashed ecos unpacked stay behind
    assert list(empty_tempdir.iterdir()) == []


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


# ---------------------------------------------------------------- teardown at exit
EXIT_HOST_SOURCE = Path(__file__).resolve().parent / "fmi2_exit_host.c"
#: valgrind's kinds of error that mean memory was touched that is not ours to touch
_MEMORY_ERRORS = ("Invalid read", "Invalid write", "Invalid free", "Mismatched free")


@pytest.fixture(scope="module")
def exit_host(tmp_path_factory):
    """``tests/fmi2_exit_host.c`` compiled: a C host that exits with its instances alive."""
    import fmpy

    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    assert cc is not None, "no C compiler to build the test host with"
    out = tmp_path_factory.mktemp("exit-host") / "fmi2_exit_host"
    headers = Path(fmpy.__file__).parent / "c-code"
    done = subprocess.run([cc, "-O1", "-g", "-Wall", f"-I{headers}", str(EXIT_HOST_SOURCE), "-o", str(out), "-ldl"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return out


@pytest.fixture(scope="module")
def loop_folders(fmu_dir, tmp_path_factory):
    """The plant and the composite controller, extracted: the host's arguments for both."""
    from fmpy import extract, read_model_description

    where = tmp_path_factory.mktemp("loop")
    args = []
    for model in ("FlexibleJointRobot", "CompositeNNController"):
        fmu = fmu_dir / f"{model}.fmu"
        md = read_model_description(str(fmu))
        args += [extract(str(fmu), unzipdir=str(where / model)), model, md.guid]
    return args


def _exit_run(host, mode, folders, env, valgrind=False):
    command = [str(host), mode, *folders]
    if valgrind:
        # PYTHONMALLOC=malloc: Python's own allocator would hide heap errors and report false ones
        env = dict(env, PYTHONMALLOC="malloc")
        command = ["valgrind", "--error-limit=no", "--num-callers=30", *command]
    return subprocess.run(command, capture_output=True, text=True, env=env, timeout=600)


def _errors_in_fmus(valgrind_log: str) -> list:
    """valgrind's memory errors whose stack passes through an FMU's binary (ours or pythonfmu's).

    Records are separated by a line holding only the ``==PID==`` prefix. The
    dynamic loader's and the interpreter's own reports (valgrind's known
    false positives in ``strncmp``, Python's uninitialised-value notes) name
    no FMU binary and are not counted.
    """
    records, current = [], []
    for line in valgrind_log.splitlines():
        body = line.split("== ", 1)[1] if line.startswith("==") and "== " in line else line
        if not body.strip() or body.strip().endswith("=="):
            if current:
                records.append(current)
            current = []
        else:
            current.append(body)
    if current:
        records.append(current)
    return ["\n".join(r) for r in records
            if r[0].startswith(_MEMORY_ERRORS) and any("binaries/linux64" in frame for frame in r)]


@pytest.mark.parametrize("mode", ["free", "keep"])
def test_host_that_exits_with_instances_alive_ends_cleanly(exit_host, loop_folders, mode):
    """Freed from an exit handler that runs after pythonfmu's static destructors, or never freed."""
    run = _exit_run(exit_host, mode, loop_folders, _bare_env())
    assert run.returncode == 0, f"exit {run.returncode}:\n{run.stdout}\n{run.stderr}"
    freed = [["freed", "1"], ["freed", "0"]] if mode == "free" else []
    assert [line.split("\t") for line in run.stdout.splitlines()] == (
        [["instantiate", "0", "ok"], ["instantiate", "1", "ok"]] + freed)
    assert run.stderr == ""


def test_a_second_fmu_says_which_fmu_started_its_python(exit_host, loop_folders, venv_without_numpy):
    """The plant starts Python from FLEXCOSIM_PYTHON (no numpy); the controller then needs numpy.

    The host has no Python of its own, so the message must not say it has;
    it names the FMU binary that started the interpreter. The plant, still
    alive, is freed from the exit handler without a crash.
    """
    python = venv_without_numpy / "bin" / "python"
    run = _exit_run(exit_host, "free", loop_folders, dict(_bare_env(), FLEXCOSIM_PYTHON=str(venv_without_numpy)))
    assert run.returncode == 0, f"exit {run.returncode}:\n{run.stdout}\n{run.stderr}"
    plant_binary = Path(loop_folders[0]) / "binaries" / "linux64" / "FlexibleJointRobot.so"
    version = "%d.%d.%d" % sys.version_info[:3]
    message = (f"cannot instantiate: this FMU's Python code imports the module 'numpy', which Python {version} "
               f"(executable {python}, libpython {_libpython_file()}) does not have. That Python was started "
               f"in this process by another FMU, whose binary is {plant_binary}: the first FMU to start "
               f"Python chooses it, and every later FMU runs in it. Install 'numpy' into that Python, or set "
               f"the environment variable FLEXCOSIM_PYTHON to the executable or folder of a Python "
               f"{sysconfig.get_python_version()} environment that has it (it applies to the first FMU that "
               f"starts Python) before the host loads its first FMU.")
    assert [line.split("\t") for line in run.stdout.splitlines()] == [
        ["instantiate", "0", "ok"], ["log", "3", message], ["instantiate", "1", "NULL"], ["freed", "0"]]


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed (.ci/run installs it)")
@pytest.mark.parametrize("python", ["full", "without-numpy"])
def test_teardown_at_exit_touches_no_freed_memory_under_valgrind(exit_host, loop_folders, venv_without_numpy,
                                                                 python):
    """0 invalid reads or writes in the FMUs' binaries when a host frees them after its exit handlers.

    Before the front binary emptied pythonfmu's global at exit, each FMU's
    finaliser read the control block its C++ exit handler had freed: one
    invalid read per FMU, and heap corruption (abort) in some hosts.
    """
    env = _bare_env() if python == "full" else dict(_bare_env(), FLEXCOSIM_PYTHON=str(venv_without_numpy))
    run = _exit_run(exit_host, "free", loop_folders, env, valgrind=True)
    assert run.returncode == 0, run.stderr[-4000:]
    assert "ERROR SUMMARY" in run.stderr, run.stderr[-4000:]
    expected = ["freed\t1", "freed\t0"] if python == "full" else ["freed\t0"]
    assert run.stdout.splitlines()[-len(expected):] == expected
    assert _errors_in_fmus(run.stderr) == []
