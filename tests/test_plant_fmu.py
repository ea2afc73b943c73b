"""The ``FlexibleJointRobot`` FMU: its modelDescription, its agreement with the
in-process model, FMU state handling, error handling through the front
binary, module isolation between FMUs, and runs in a C host (``ecos``).
"""
from __future__ import annotations

import importlib.util
import json
import math
import os
import subprocess
import sys
import textwrap
import zipfile
from ctypes import byref
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException, printLogMessage
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.validation import validate_fmu

import plant_fmu.model as host_model_module
from childproc import scratch_env
from cosim.engine.ecos import read_ecos_csv, run_ecos_cli
from plant_fmu.dynamics import ArmParameters
from plant_fmu.model import FlexibleJointArm

H = 1e-3
OUTPUTS = ("q[1]", "q[2]", "dq[1]", "dq[2]", "qf[1]", "qf[2]", "dqf[1]", "dqf[2]")
FMI2_ERROR = 3

HAVE_ECOSPY = importlib.util.find_spec("ecospy") is not None
needs_ecospy = pytest.mark.skipif(not HAVE_ECOSPY, reason="ecospy is not installed, so there is no ecos engine to run")


# ------------------------------------------------------------------ helpers
#: componentEnvironment key -> message list of one :class:`Plant`.
_LOG_SINKS = {}


def _dispatch(env, instance, status, category, message):
    """Logger callback: file a message under the instance that logged it.

    Parameters
    ----------
    env : int or None
        The componentEnvironment of the callbacks, a key of ``_LOG_SINKS``.
    instance, category, message : bytes
    status : int
    """
    sink = _LOG_SINKS.get(env)
    if sink is not None:
        sink.append((status, message.decode("utf-8", "replace")))
    else:
        # fmpy's default callbacks share the proxy: print as fmpy itself would.
        printLogMessage(env, instance, status, category, message)


# One callback object for the whole process: fmpy's logger proxy keeps a raw
# pointer to the last logger registered, so this one must never be freed.
_LOGGER = fmi2CallbackLoggerTYPE(_dispatch)


class Plant:
    """One FMU instance driven through fmpy's low-level API, with its log captured.

    Parameters
    ----------
    unzipdir : str
        Folder the FMU was extracted to.
    md : fmpy.model_description.ModelDescription
    name : str
        Instance name.

    Attributes
    ----------
    slave : fmpy.fmi2.FMU2Slave
    vr : dict of str to int
        Value references by variable name.
    messages : list of tuple
        ``(status, message)`` of every log call the FMU made.
    """

    def __init__(self, unzipdir, md, name="plant"):
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.messages = []
        self.slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                               modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.slave.instantiate(callbacks=self._callbacks(), loggingOn=False)
        self.slave.setupExperiment(startTime=0.0)

    def _callbacks(self):
        """Callbacks whose logger appends to :attr:`messages`.

        Returns
        -------
        fmpy.fmi2.fmi2CallbackFunctions
        """
        from fmpy import calloc, free
        from fmpy.logging import addLoggerProxy

        key = len(_LOG_SINKS) + 1
        _LOG_SINKS[key] = self.messages
        cb = fmi2CallbackFunctions()
        cb.logger = _LOGGER
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        cb.componentEnvironment = key
        # The FMU's logger is variadic; fmpy's proxy formats the message in C
        # and then calls the one logger it remembers (a process-wide global),
        # which is why that logger is the module-level _LOGGER.
        addLoggerProxy(byref(cb))
        return cb

    def init(self, **params):
        """Set parameters in initialization mode and enter step mode."""
        self.slave.enterInitializationMode()
        if params:
            self.set(**params)
        self.slave.exitInitializationMode()

    def set(self, **values):
        """Set Reals by name (``q0_1`` stands for ``q0[1]``)."""
        names = [_fmi_name(k) for k in values]
        self.slave.setReal([self.vr[n] for n in names], [float(v) for v in values.values()])

    def get(self, names=OUTPUTS):
        """Read Reals by FMI name.

        Returns
        -------
        list of float
        """
        return self.slave.getReal([self.vr[n] for n in names])

    def free(self):
        """Terminate (when possible) and free the instance."""
        try:
            self.slave.terminate()
        except FMICallException:
            pass
        self.slave.freeInstance()


def _fmi_name(key: str) -> str:
    """Map a keyword like ``tau_load_2`` to the FMI structured name ``tau_load[2]``.

    Parameters
    ----------
    key : str

    Returns
    -------
    str
    """
    base, _, index = key.rpartition("_")
    return f"{base}[{index}]" if index.isdigit() and base else key


def _torque(k: int):
    """Open-loop piecewise-constant torque of the comparison runs: blocks of 50 ms.

    Large enough that both joints slide, stick and reverse.

    Parameters
    ----------
    k : int
        Communication step index.

    Returns
    -------
    tuple of float
    """
    j = k // 50
    return (60.0 * math.sin(0.9 * j) + 10.0, 45.0 * math.cos(1.3 * j))


def _reference(steps, torque=_torque, params=ArmParameters(), q0=(0.0, 0.0), tau_load=lambda k: (0.0, 0.0)):
    """Trajectory of the in-process model under the FMU's time grid ``t_k = k H``.

    Parameters
    ----------
    steps : int
    torque, tau_load : callable
        ``f(k) -> (u1, u2)`` held over step ``k``.
    params : ArmParameters
    q0 : (2,) tuple of float

    Returns
    -------
    ndarray, shape (steps + 1, 8)
    """
    arm = FlexibleJointArm(params, q0=q0)
    xs = [list(arm.x)]
    for k in range(steps):
        t = k * H
        arm.step(t, (k + 1) * H - t, torque(k), tau_load(k))
        xs.append(list(arm.x))
    return np.array(xs)


@pytest.fixture(scope="module")
def md(plant_fmu):
    """The plant's parsed modelDescription."""
    return read_model_description(str(plant_fmu))


@pytest.fixture(scope="module")
def unzipdir(plant_fmu, tmp_path_factory):
    """The plant FMU extracted once for this module (kept for the whole run)."""
    return extract(str(plant_fmu), unzipdir=str(tmp_path_factory.mktemp("plant_unzipped")))


@pytest.fixture
def plant(unzipdir, md):
    """A fresh instance, set up at t = 0 and not yet initialised; freed afterwards."""
    p = Plant(unzipdir, md)
    yield p
    p.free()


# --------------------------------------------------------- modelDescription
def test_validate_fmu_is_clean(plant_fmu):
    assert validate_fmu(str(plant_fmu)) == []


def test_model_description_declarations(plant_fmu):
    with zipfile.ZipFile(plant_fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    cs = root.find("CoSimulation")
    assert cs.get("modelIdentifier") == "FlexibleJointRobot"
    assert cs.get("needsExecutionTool") == "false"
    assert cs.get("canGetAndSetFMUstate") == "true"
    assert cs.get("canSerializeFMUstate") == "true"
    assert cs.get("canHandleVariableCommunicationStepSize") == "true"

    units = {u.get("name") for u in root.find("UnitDefinitions")}
    scalars = root.find("ModelVariables").findall("ScalarVariable")
    by_name = {sv.get("name"): sv for sv in scalars}
    for sv in scalars:
        real = sv.find("Real")
        assert real is not None, sv.get("name")
        assert real.get("unit") in units, sv.get("name")

    # The ports of docs/model.md, section 5.
    for name in ("tau", "tau_load"):
        for i in (1, 2):
            assert by_name[f"{name}[{i}]"].get("causality") == "input"
    outputs = [n for n, sv in by_name.items() if sv.get("causality") == "output"]
    assert sorted(outputs) == sorted(OUTPUTS)
    assert by_name["q[1]"].find("Real").get("unit") == "rad"
    assert by_name["dq[2]"].find("Real").get("unit") == "rad/s"
    assert by_name["tau[1]"].find("Real").get("unit") == "N.m"

    # No direct feedthrough: every output declares dependencies="".
    index = {sv.get("name"): str(i) for i, sv in enumerate(scalars, start=1)}
    unknowns = root.find("ModelStructure/Outputs").findall("Unknown")
    assert sorted(u.get("index") for u in unknowns) == sorted(index[n] for n in OUTPUTS)
    for u in unknowns:
        assert u.get("dependencies") == "", u.attrib

    for name in ("m", "K", "J", "l"):
        for i in (1, 2):
            real = by_name[f"{name}[{i}]"].find("Real")
            assert real.get("min") is not None and float(real.get("min")) == 0.0, (name, i)
    # a floor, so that no value can make a step last for ever
    assert float(by_name["internal_step"].find("Real").get("min")) == 1e-6
    defaults = ArmParameters()
    assert float(by_name["m[2]"].find("Real").get("start")) == defaults.m[1]
    assert float(by_name["K[1]"].find("Real").get("start")) == defaults.K[0]


# ------------------------------------------------------------ trajectories
def _input_signal(steps):
    """fmpy input table for :func:`_torque`: steps at block edges, repeated times.

    Parameters
    ----------
    steps : int

    Returns
    -------
    numpy structured array with fields ``time``, ``tau[1]``, ``tau[2]``
    """
    rows = []
    for k in range(0, steps, 50):
        u = _torque(k)
        t0 = k * H
        rows.append((t0, *u))
        # Held to the end of the block; the next block's row at the same time
        # makes fmpy treat the edge as an input event.
        rows.append(((k + 50) * H, *u))
    return np.array(rows, dtype=[("time", np.float64), ("tau[1]", np.float64), ("tau[2]", np.float64)])


def test_simulate_fmu_matches_in_process_model(plant_fmu):
    steps = 3000
    # From the .fmu: fmpy extracts it to a folder of its own and deletes that
    # afterwards, which later instances in this process must survive.
    result = simulate_fmu(str(plant_fmu), stop_time=steps * H, step_size=H, output_interval=H,
                          input=_input_signal(steps), output=list(OUTPUTS))
    ref = _reference(steps)
    t = result["time"]
    # Keep one row per grid point (fmpy may record an input edge twice).
    keep = np.concatenate([[True], np.diff(t) > 0.5 * H])
    t = t[keep]
    assert len(t) == steps + 1
    np.testing.assert_allclose(t, np.arange(steps + 1) * H, rtol=0, atol=1e-12)
    got = np.column_stack([result[n][keep] for n in OUTPUTS])
    assert np.abs(got - ref).max() <= 1e-12
    # The run is not trivial: the arm moves and sticks on the way.
    assert np.ptp(ref[:, 0]) > 0.5 and np.ptp(ref[:, 1]) > 0.5
    assert (ref[1:, 2] == 0.0).any() and (ref[1:, 3] == 0.0).any()


# -------------------------------------------------------------- FMU state
def _run(p: Plant, k0: int, n: int):
    """Step an instance ``n`` times from step index ``k0`` with :func:`_torque`.

    Parameters
    ----------
    p : Plant
    k0, n : int

    Returns
    -------
    ndarray, shape (n, 8)
        Outputs after each step.
    """
    out = []
    for k in range(k0, k0 + n):
        u = _torque(k)
        p.set(tau_1=u[0], tau_2=u[1])
        p.slave.doStep(k * H, H)
        out.append(p.get())
    return np.array(out)


def test_get_set_fmu_state_is_bit_identical(plant):
    plant.init()
    _run(plant, 0, 100)
    state = plant.slave.getFMUstate()
    first = _run(plant, 100, 200)
    plant.slave.setFMUstate(state)
    assert plant.get() != first[-1].tolist()
    again = _run(plant, 100, 200)
    assert first.tobytes() == again.tobytes()
    plant.slave.freeFMUstate(state)
    assert np.ptp(first[:, 0]) > 0.01


def test_serialized_state_restores_a_second_instance(plant, unzipdir, md):
    plant.init()
    _run(plant, 0, 300)
    state = plant.slave.getFMUstate()
    blob = plant.slave.serializeFMUstate(state)
    plant.slave.freeFMUstate(state)
    first = _run(plant, 300, 200)

    other = Plant(unzipdir, md, name="other")
    try:
        other.init()
        restored = other.slave.deSerializeFMUstate(blob)
        other.slave.setFMUstate(restored)
        other.slave.freeFMUstate(restored)
        again = _run(other, 300, 200)
    finally:
        other.free()
    assert first.tobytes() == again.tobytes()


# ------------------------------------------------------------------- errors
def _error_logged(p: Plant, *fragments):
    """Whether one fmi2Error message of ``p`` contains every fragment.

    Parameters
    ----------
    p : Plant
    *fragments : str

    Returns
    -------
    bool
    """
    return any(status == FMI2_ERROR and all(f in msg for f in fragments) for status, msg in p.messages)


def _still_works(p: Plant, t: float = 0.0):
    """A normal step succeeds afterwards and yields finite outputs."""
    p.set(tau_1=1.0, tau_2=-1.0)
    p.slave.doStep(t, H)  # fmpy raises on any status worse than fmi2Warning
    assert all(math.isfinite(v) for v in p.get())


@pytest.mark.parametrize("name, value, fragment", [
    ("tau[1]", math.nan, "tau[1] = nan"),
    ("tau[2]", math.inf, "tau[2] = inf"),
    ("tau_load[1]", -math.inf, "tau_load[1] = -inf"),
])
def test_non_finite_input_is_an_error(plant, name, value, fragment):
    plant.init()
    _run(plant, 0, 5)
    before = plant.get()
    with pytest.raises(FMICallException) as info:
        plant.slave.setReal([plant.vr[name]], [value])
    assert info.value.status == FMI2_ERROR
    assert _error_logged(plant, fragment)
    # The call was not applied and the FMU keeps working.
    assert plant.get([name]) != [value]
    assert plant.get() == before
    _still_works(plant, 5 * H)


@pytest.mark.parametrize("name, value, fragment", [
    ("m[1]", 0.0, "m[1] = 0.0"),
    ("m[1]", -1.0, "m[1] = -1.0"),
    ("K[1]", 0.0, "K[1] = 0.0"),
    ("J[2]", -1.0, "J[2] = -1.0"),
    ("l[2]", math.nan, "l[2] = nan"),
    ("B[1]", -0.1, "B[1] = -0.1"),
    ("internal_step", 0.0, "internal_step = 0.0"),
])
def test_bad_parameter_is_an_error(plant, name, value, fragment):
    plant.slave.enterInitializationMode()
    default = plant.get([name])[0]
    with pytest.raises(FMICallException) as info:
        plant.slave.setReal([plant.vr[name]], [value])
    assert info.value.status == FMI2_ERROR
    assert _error_logged(plant, fragment)
    assert plant.get([name]) == [default]
    plant.slave.exitInitializationMode()
    _still_works(plant)


@pytest.mark.parametrize("h", [0.0, -1e-3, math.nan, math.inf])
def test_bad_step_size_is_an_error(plant, h):
    plant.init()
    _run(plant, 0, 3)
    before = plant.get()
    with pytest.raises(FMICallException) as info:
        plant.slave.doStep(3 * H, h)
    assert info.value.status == FMI2_ERROR
    assert _error_logged(plant, "communicationStepSize", repr(h))
    assert plant.get() == before
    _still_works(plant, 3 * H)


def test_wrong_communication_point_is_an_error(plant):
    plant.init()
    _run(plant, 0, 3)
    with pytest.raises(FMICallException) as info:
        plant.slave.doStep(0.5, H)
    assert info.value.status == FMI2_ERROR
    assert _error_logged(plant, "currentCommunicationPoint = 0.5")
    _still_works(plant, 3 * H)


def test_fixed_parameter_cannot_change_while_stepping(plant):
    plant.init()
    with pytest.raises(FMICallException) as info:
        plant.set(m_2=2.0)
    assert info.value.status == FMI2_ERROR
    assert _error_logged(plant, "m[2]", "fixed parameter")
    assert plant.get(["m[2]"]) == [2.3]
    _still_works(plant)


# -------------------------------------------------------------- isolation
def test_two_instances_in_one_process_are_independent(unzipdir, md):
    a, b = Plant(unzipdir, md, "a"), Plant(unzipdir, md, "b")
    try:
        a.init()
        b.init(m_2=2.0, q0_1=0.5, qf0_1=0.5)
        got_a, got_b = [a.get()], [b.get()]
        for k in range(500):
            ua = _torque(k)
            a.set(tau_1=ua[0], tau_2=ua[1])
            b.set(tau_1=-ua[1], tau_2=0.5 * ua[0])
            # Interleaved, so shared state of any kind would show.
            b.slave.doStep(k * H, H)
            a.slave.doStep(k * H, H)
            got_a.append(a.get())
            got_b.append(b.get())
    finally:
        a.free()
        b.free()
    ref_a = _reference(500)
    ref_b = _reference(500, torque=lambda k: (-_torque(k)[1], 0.5 * _torque(k)[0]),
                       params=ArmParameters().replace(m=(0.8, 2.0)), q0=(0.5, 0.0))
    assert np.abs(np.array(got_a) - ref_a).max() <= 1e-12
    assert np.abs(np.array(got_b) - ref_b).max() <= 1e-12
    assert np.abs(ref_a - ref_b).max() > 0.1


def test_fmu_uses_its_own_bundled_model(unzipdir, md, monkeypatch):
    """The host's own plant_fmu (imported by this test module) does not leak into the FMU."""
    host_model = sys.modules["plant_fmu.model"]
    assert host_model is host_model_module
    ref = _reference(100)

    def broken(self, *args, **kwargs):
        raise AssertionError("the FMU ran the host's copy of plant_fmu")

    # If the FMU imported the host's modules, every step would now fail.
    monkeypatch.setattr(host_model_module.FlexibleJointArm, "step", broken)
    p = Plant(unzipdir, md, "bundled")
    try:
        p.init()
        got = [p.get()]
        for k in range(100):
            u = _torque(k)
            p.set(tau_1=u[0], tau_2=u[1])
            p.slave.doStep(k * H, H)
            got.append(p.get())
    finally:
        p.free()
    assert np.abs(np.array(got) - ref).max() <= 1e-12
    private = [n for n in sys.modules if n.startswith("fjc_FlexibleJointRobot_") and n.endswith(".plant_fmu.model")]
    assert private
    assert all(sys.modules[n] is not host_model for n in private)
    # ... and loaded from the FMU's own resources, not the host's source tree.
    for n in private:
        assert Path(sys.modules[n].__file__).parts[-4] == "resources", sys.modules[n].__file__
        assert Path(sys.modules[n].__file__).resolve() != Path(host_model.__file__).resolve()
    # The host's modules are untouched.
    assert sys.modules["plant_fmu.model"] is host_model


SHADOW = '''
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class plant_fmu(Fmi2Slave):
    """A model whose module is called plant_fmu, like the plant's package: y = 3 u."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.y = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.y = math.fsum([self.u, self.u, self.u])
        return True
'''

# Runs in a fresh interpreter that has never imported the project, so that
# the only plant_fmu modules in it are the two FMUs' own.
ISOLATION_DRIVER = '''
import json, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

def open_fmu(path, name):
    md = read_model_description(path)
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=name)
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    return s, {v.name: v.valueReference for v in md.modelVariables}

order, plant_path, shadow_path = sys.argv[1], sys.argv[2], sys.argv[3]
opened = {}
for key in order.split(","):
    opened[key] = open_fmu(plant_path if key == "plant" else shadow_path, key)
(plant, pv), (shadow, sv) = opened["plant"], opened["shadow"]
q, y = [], []
for k in range(200):
    plant.setReal([pv["tau[1]"], pv["tau[2]"]], [20.0, -5.0])
    shadow.setReal([sv["u"]], [float(k)])
    plant.doStep(k * 1e-3, 1e-3)
    shadow.doStep(k * 1e-3, 1e-3)
    q.append(plant.getReal([pv["q[1]"], pv["q[2]"]]))
    y.append(shadow.getReal([sv["y"]])[0])
for s, _ in opened.values():
    s.terminate()
    s.freeInstance()
print(json.dumps({"q": q, "y": y, "modules": sorted(n for n in sys.modules if "plant_fmu" in n)}), flush=True)
# the shadow FMU is plain pythonfmu: its binary releases its interpreter guard twice at process exit
# (heap corruption, docs/guide/hosts.md), which is not what this test is about
import os
os._exit(0)
'''


@pytest.fixture(scope="module")
def shadow_fmu(tmp_path_factory):
    """A plain pythonfmu FMU whose script module is named ``plant_fmu``.

    Built in a child process: pythonfmu imports the script while building,
    and a module ``plant_fmu`` must never replace the project's package here.
    """
    work = tmp_path_factory.mktemp("shadow")
    (work / "src").mkdir()
    script = work / "src" / "plant_fmu.py"
    script.write_text(textwrap.dedent(SHADOW))
    driver = "import sys\nfrom pythonfmu import FmuBuilder\nFmuBuilder.build_FMU(sys.argv[1], dest=sys.argv[2])\n"
    subprocess.run([sys.executable, "-c", driver, str(script), str(work)], check=True, capture_output=True,
                   cwd=str(work))
    return work / "plant_fmu.fmu"


@pytest.mark.parametrize("order", ["shadow,plant", "plant,shadow"])
def test_fmu_with_same_named_module_in_one_process(plant_fmu, shadow_fmu, tmp_path, order):
    # the driver's fmpy extractions go to a temporary folder removed afterwards
    with scratch_env({k: v for k, v in os.environ.items() if k != "PYTHONPATH"}) as env:
        done = subprocess.run([sys.executable, "-c", ISOLATION_DRIVER, order, str(plant_fmu), str(shadow_fmu)],
                              capture_output=True, text=True, cwd=str(tmp_path), env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    np.testing.assert_array_equal(out["y"], 3.0 * np.arange(200))
    ref = _reference(200, torque=lambda k: (20.0, -5.0))
    assert np.abs(np.array(out["q"]) - ref[1:, 0:2]).max() <= 1e-12
    # The plant's package lives only under its private prefix; the bare name
    # belongs to the other FMU's script.
    assert "plant_fmu" in out["modules"]
    assert not any(n.startswith("plant_fmu.") for n in out["modules"])
    assert any(n.startswith("fjc_FlexibleJointRobot_") for n in out["modules"])


# ----------------------------------------------------------------- C host
def _bare_env():
    """This environment minus anything that could lend the FMU a Python.

    Returns
    -------
    dict of str to str
    """
    return {k: v for k, v in os.environ.items()
            if k not in ("LD_PRELOAD", "PYTHONPATH", "PYTHONHOME", "FLEXCOSIM_LIBPYTHON")}


@needs_ecospy
def test_ecos_runs_the_plant(plant_fmu, unzipdir, tmp_path):
    run = run_ecos_cli(plant_fmu, step_size=H, stop_time=1.0, out_dir=tmp_path / "out", env=_bare_env(),
                       share_python_path=False, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    data = read_ecos_csv(run.csv_paths[0])
    assert len(data) == 1001
    ref = simulate_fmu(str(unzipdir), stop_time=1.0, step_size=H, output_interval=H, output=["q[1]", "q[2]"])
    assert len(ref) == 1001
    # The CSV carries six decimals.
    assert np.abs(data["instance::q[1]"] - ref["q[1]"]).max() <= 5e-7 + 1e-12
    assert np.abs(data["instance::q[2]"] - ref["q[2]"]).max() <= 5e-7 + 1e-12
    # Gravity at q = 0 exceeds joint 1's breakaway: the arm falls.
    assert data["instance::q[1]"][-1] < -0.5


SSD_TWO_PLANTS = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
    version="1.0" name="two_plants">
  <ssd:System name="two_plants">
    <ssd:Elements>
      <ssd:Component name="plant_a" source="resources/FlexibleJointRobot.fmu">
        <ssd:Connectors>
          <ssd:Connector name="q[1]" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
      </ssd:Component>
      <ssd:Component name="plant_b" source="resources/FlexibleJointRobot.fmu">
        <ssd:Connectors>
          <ssd:Connector name="tau_load[1]" kind="input"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
      </ssd:Component>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="plant_a" startConnector="q[1]" endElement="plant_b" endConnector="tau_load[1]"/>
    </ssd:Connections>
  </ssd:System>
</ssd:SystemStructureDescription>
"""


@needs_ecospy
def test_ecos_runs_two_plants_from_an_ssp(plant_fmu, tmp_path):
    ssp = tmp_path / "two_plants.ssp"
    with zipfile.ZipFile(ssp, "w") as archive:
        archive.writestr("SystemStructure.ssd", SSD_TWO_PLANTS)
        archive.write(plant_fmu, "resources/FlexibleJointRobot.fmu")
    run = run_ecos_cli(ssp, step_size=H, stop_time=1.0, out_dir=tmp_path / "out", env=_bare_env(),
                       share_python_path=False, timeout=300)
    # Exit 0 includes unloading both instances at the end of the run.
    assert run.returncode == 0, run.stdout + run.stderr
    data = read_ecos_csv(run.csv_paths[0])
    assert len(data) == 1001

    # Replica of Ecos's Jacobi exchange: plant_b's step from t_k sees plant_a's q[1](t_k).
    ref_a = _reference(1000, torque=lambda k: (0.0, 0.0))
    ref_b = _reference(1000, torque=lambda k: (0.0, 0.0), tau_load=lambda k: (ref_a[k, 0], 0.0))
    assert np.abs(data["plant_a::q[1]"] - ref_a[:, 0]).max() <= 5e-7 + 1e-12
    np.testing.assert_array_equal(data["plant_b::tau_load[1]"], data["plant_a::q[1]"])
    assert np.abs(data["plant_b::q[1]"] - ref_b[:, 0]).max() <= 5e-7 + 1e-12
    assert np.abs(ref_a[:, 0] - ref_b[:, 0]).max() > 1e-3


# ------------------------------------------- repeated loads in one process
# Both scenarios run in a fresh interpreter: pythonfmu's class lookup runs the
# FMU's entry script again at every fmi2Instantiate and releases a reference
# to its globals that it never took; a regression crashes the interpreter.
MANY_INSTANCES_DRIVER = '''
import sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

path = sys.argv[1]
md = read_model_description(path)
where = extract(path)
vr = {v.name: v.valueReference for v in md.modelVariables}
for i in range(4):
    s = FMU2Slave(guid=md.guid, unzipDirectory=where, modelIdentifier="FlexibleJointRobot", instanceName=f"i{i}")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    for k in range(10):
        s.doStep(k * 1e-3, 1e-3)
    print(i, s.getReal([vr["q[1]"]])[0], flush=True)
    s.terminate()
    s.freeInstance()
print("done")
'''

STALE_EXTRACTION_DRIVER = '''
import shutil, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

path, first, second = sys.argv[1:4]
md = read_model_description(path)

def run(where, name):
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(path, unzipdir=where),
                  modelIdentifier="FlexibleJointRobot", instanceName=name)
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    s.doStep(0.0, 1e-3)
    s.terminate()
    s.freeInstance()

run(first, "a")
shutil.rmtree(first)  # what fmpy.simulate_fmu does with its own extraction
run(second, "b")
files = [m.__file__ for n, m in sys.modules.items() if n.startswith("fjc_") and n.endswith(".plant_fmu.model")]
print(files)
# The bundled copy (from either extraction), never one found on sys.path.
assert files and all(f.startswith((first, second)) for f in files), files
print("done")
'''


def _fresh_python(code, *args, cwd):
    """Run ``code`` in a new interpreter that cannot import the project from ``cwd``.

    Its temporary files (fmpy's extractions) are removed when it has ended.

    Parameters
    ----------
    code : str
    *args : str
    cwd : path-like

    Returns
    -------
    subprocess.CompletedProcess
    """
    with scratch_env({k: v for k, v in os.environ.items() if k != "PYTHONPATH"}) as env:
        return subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True,
                              cwd=str(cwd), env=env, timeout=300)


def test_many_instantiations_in_one_process(plant_fmu, tmp_path):
    """Four instances one after the other: the third used to fail and the process to crash."""
    done = _fresh_python(MANY_INSTANCES_DRIVER, plant_fmu, cwd=tmp_path)
    assert done.returncode == 0 and done.stdout.strip().endswith("done"), done.stdout + done.stderr[-2000:]


def test_instance_after_first_extraction_is_removed(plant_fmu, tmp_path):
    """A later instance still runs the bundled model when the first extraction is gone.

    Otherwise the entry script, run again with the first copy's ``__file__``,
    would load ``plant_fmu`` from the host's sys.path.
    """
    done = _fresh_python(STALE_EXTRACTION_DRIVER, plant_fmu, tmp_path / "first", tmp_path / "second",
                         cwd=tmp_path)
    assert done.returncode == 0 and done.stdout.strip().endswith("done"), done.stdout + done.stderr[-2000:]
