"""The FMI 3.0 Co-Simulation FMUs (``flexcosim build --fmi 3``) against the FMI 2.0 ones.

Built once per session from the same model modules as the FMI 2.0 FMUs of
``fmu_dir``: fmpy validates them, simulates them (FMU3Slave and
simulate_fmu) to the FMI 2.0 plant's numbers, our master runs them alone and
mixed with FMI 2.0 FMUs, and bad calls are rejected with a logged error.
"""
from __future__ import annotations

import ctypes
import math
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

from cosim.engine import System
from cosim.engine.master import Master, simulate
from cosim.experiments.runs import loop_system
from cosim.fmi.naming import layout
from cosim.fmi.specs import FMUS
from cosim.tools.cli import main

MODELS = [spec.model_identifier for spec in FMUS]


def _open(path, cls, name, messages=None):
    from fmpy import extract

    folder = extract(str(path))
    md = read_model_description(folder)
    slave = cls(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                instanceName=name)
    if cls is FMU3Slave:
        log = (lambda env, status, category, message: messages.append((status, message.decode()))) \
            if messages is not None else None
        slave.instantiate(loggingOn=True, logMessage=log)
    else:
        slave.instantiate()
    return slave, md, folder


def _close(slave, folder):
    import shutil

    slave.freeInstance()
    shutil.rmtree(folder, ignore_errors=True)


@pytest.mark.parametrize("model", MODELS)
def test_fmpy_validates_every_fmi3_fmu_without_problems(fmu3_dir, model):
    assert validate_fmu(str(fmu3_dir / f"{model}.fmu")) == []


@pytest.mark.parametrize("model", MODELS)
def test_each_version_bundles_its_own_packager_and_layer_only(fmu_dir, fmu3_dir, model):
    """FMI 3.0 FMUs carry pythonfmu3 and no pythonfmu, FMI 2.0 ones the reverse; both the one core."""
    def python_files(path):
        with zipfile.ZipFile(path) as z:
            return [n for n in z.namelist() if n.endswith(".py")]

    fmi2, fmi3 = python_files(fmu_dir / f"{model}.fmu"), python_files(fmu3_dir / f"{model}.fmu")
    assert any(n.startswith("resources/pythonfmu/") for n in fmi2)
    assert not any(n.startswith("resources/pythonfmu3/") for n in fmi2)
    assert any(n.startswith("resources/pythonfmu3/") for n in fmi3)
    assert not any(n.startswith("resources/pythonfmu/") for n in fmi3)
    for files, mine, other in ((fmi2, "fmi2.py", "fmi3.py"), (fmi3, "fmi3.py", "fmi2.py")):
        glue = {n.rsplit("/cosim/fmi/", 1)[1] for n in files if "/cosim/fmi/" in n}
        assert {"adapter.py", "window.py", "naming.py", mine} <= glue and other not in glue


def test_plant_ports_are_arrays_with_units_starts_and_dependencies(fmu_dir, fmu3_dir):
    with zipfile.ZipFile(fmu3_dir / "FlexibleJointRobot.fmu") as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    assert root.get("fmiVersion") == "3.0"
    variables = {v.get("name"): v for v in root.find("ModelVariables")}
    for name, unit in (("tau", "N.m"), ("q", "rad"), ("dq", "rad/s"), ("qf", "rad"), ("dqf", "rad/s")):
        assert variables[name].find("Dimension").get("start") == "2"
        assert variables[name].get("unit") == unit
    assert variables["tau"].get("start") == "0.0 0.0"
    fmi2 = {v.name: v for v in read_model_description(str(fmu_dir / "FlexibleJointRobot.fmu")).modelVariables}
    for name in ("l", "K", "J", "q0"):
        assert [float(x) for x in variables[name].get("start").split()] == \
            [float(fmi2[f"{name}[{i}]"].start) for i in (1, 2)]
        assert variables[name].get("initial") == "exact"
        assert variables[name].get("unit") == fmi2[f"{name}[1]"].unit
    assert variables["time"].get("causality") == "independent"
    structure = root.find("ModelStructure")
    vr = {v.get("name"): v.get("valueReference") for v in variables.values()}
    outputs = {u.get("valueReference"): u.get("dependencies") for u in structure.findall("Output")}
    assert outputs == {vr[n]: "" for n in ("q", "dq", "qf", "dqf")}  # the state: no feedthrough
    initial = {u.get("valueReference"): u.get("dependencies") for u in structure.findall("InitialUnknown")}
    assert initial[vr["q"]] == vr["q0"] and initial[vr["qf"]] == vr["qf0"] and initial[vr["dq"]] == ""


@pytest.mark.parametrize("model", ["CompositeNNController", "AdaptiveManifoldController"])
def test_controller_reference_output_follows_r_and_is_declared_as_e_s_reference_part(fmu3_dir, model):
    """``q_d`` (2) rad comes right after ``r``, inside the one block of outputs (which the front
    binary reads in one call), and, like the reference part of ``e``, depends on the input ``qd``
    (on ``qd``, ``A``, ``omega``, ``external_reference`` at the start)."""
    md = read_model_description(str(fmu3_dir / f"{model}.fmu"))
    names = [v.name for v in md.modelVariables]
    q_d = md.modelVariables[names.index("q_d")]
    assert names.index("q_d") == names.index("r") + 1
    assert q_d.causality == "output" and q_d.unit == "rad"
    assert [int(d.start) for d in q_d.dimensions] == [2]
    refs = sorted(v.valueReference for v in md.modelVariables if v.causality == "output")
    assert refs == list(range(refs[0], refs[0] + len(refs)))
    outputs = {u.variable.name: {v.name for v in u.dependencies} for u in md.outputs}
    assert outputs["q_d"] == {"qd"} and outputs["q_d"] < outputs["e"]
    initial = {u.variable.name: {v.name for v in u.dependencies} for u in md.initialUnknowns}
    assert initial["q_d"] == {"qd", "A", "omega", "external_reference"} == initial["e"] - {"q"}


def test_controller_tau_depends_on_its_inputs(fmu3_dir):
    md = read_model_description(str(fmu3_dir / "CompositeNNController.fmu"))
    tau = next(u for u in md.outputs if u.variable.name == "tau")
    assert {v.name for v in tau.dependencies} >= {"q", "dq", "qd", "dqd", "ddqd"}
    assert all(v.causality == "input" for v in tau.dependencies)


def test_layout_groups_elements_into_arrays():
    from cosim.fmi.adapter import Variable

    table = [Variable("u[1]", "input", 0.0), Variable("u[2]", "input", 0.0), Variable("k", "parameter", 1.0),
             Variable("y[1]", "output", 0.0), Variable("y[3]", "output", 0.0)]
    ports = layout(table)
    assert [(p.name, p.value_reference, p.dimension, p.scalars) for p in ports] == [
        ("time", 0, None, ()), ("u", 1, 2, (0, 1)), ("k", 2, None, (2,)), ("y", 3, 1, (3,)), ("y[3]", 4, None, (4,))]


def _drive(slave, set_tau, get_q, n=200, h=1e-3):
    out = []
    for k in range(n):
        t = k * h
        set_tau([math.sin(7.0 * t), 0.5 * math.cos(3.0 * t)])
        slave.doStep(t, h)
        out.append(get_q())
    return np.array(out)


def test_fmpy_fmu3slave_plant_equals_the_fmi2_plant(fmu_dir, fmu3_dir):
    s3, md3, f3 = _open(fmu3_dir / "FlexibleJointRobot.fmu", FMU3Slave, "p3")
    s2, md2, f2 = _open(fmu_dir / "FlexibleJointRobot.fmu", FMU2Slave, "p2")
    try:
        vr3 = {v.name: v.valueReference for v in md3.modelVariables}
        vr2 = {v.name: v.valueReference for v in md2.modelVariables}
        s3.enterInitializationMode(startTime=0.0)
        s3.setFloat64([vr3["q0"]], [0.1, -0.2])
        s3.exitInitializationMode()
        s2.setupExperiment(startTime=0.0)
        s2.enterInitializationMode()
        s2.setReal([vr2["q0[1]"], vr2["q0[2]"]], [0.1, -0.2])
        s2.exitInitializationMode()
        q3 = _drive(s3, lambda tau: s3.setFloat64([vr3["tau"]], tau),
                    lambda: s3.getFloat64([vr3["q"], vr3["dqf"]], nValues=4))
        names = ["q[1]", "q[2]", "dqf[1]", "dqf[2]"]
        q2 = _drive(s2, lambda tau: s2.setReal([vr2["tau[1]"], vr2["tau[2]"]], tau),
                    lambda: s2.getReal([vr2[n] for n in names]))
    finally:
        _close(s3, f3)
        _close(s2, f2)
    assert np.max(np.abs(q3[:, :2] - q2[:, :2])) <= 1e-12
    assert np.max(np.abs(q3 - q2)) <= 1e-12
    assert abs(q3[-1, 0] - 0.1) > 1e-3  # the inputs moved the arm


def test_fmpy_simulate_fmu_plant_equals_the_fmi2_plant(fmu_dir, fmu3_dir):
    r3 = simulate_fmu(str(fmu3_dir / "FlexibleJointRobot.fmu"), stop_time=0.2, output_interval=1e-3,
                      start_values={"q0": [0.3, -0.1], "K": [80.0, 120.0]}, output=["q", "qf"])
    r2 = simulate_fmu(str(fmu_dir / "FlexibleJointRobot.fmu"), stop_time=0.2, output_interval=1e-3,
                      start_values={"q0[1]": 0.3, "q0[2]": -0.1, "K[1]": 80.0, "K[2]": 120.0},
                      output=["q[1]", "q[2]", "qf[1]", "qf[2]"])
    assert len(r3) == len(r2)
    for k, name in enumerate(("q", "qf")):
        for i in (1, 2):
            assert np.max(np.abs(r3[name][:, i - 1] - r2[f"{name}[{i}]"])) <= 1e-12
    assert abs(r3["q"][-1, 0] - 0.3) > 1e-3


OUTPUTS = ["plant.q[1]", "plant.q[2]", "plant.dq[1]", "ctrl.tau[1]", "ctrl.tau[2]"]


@pytest.mark.parametrize("controller", ["composite", "aim"])
def test_closed_loop_fmi3_equals_fmi2_through_our_master(fmu_dir, fmu3_dir, controller):
    r2 = simulate(loop_system("nominal", controller, fmu_dir), 0.3, 1e-3, outputs=OUTPUTS)
    r3 = simulate(loop_system("nominal", controller, fmu3_dir), 0.3, 1e-3, outputs=OUTPUTS)
    for name in OUTPUTS[:3]:
        assert np.max(np.abs(r3[name] - r2[name])) <= 1e-9
    assert np.max(np.abs(r3["ctrl.tau[1]"] - r2["ctrl.tau[1]"])) <= 1e-9 * max(1.0, np.max(np.abs(r2["ctrl.tau[1]"])))
    assert np.max(np.abs(r2["plant.q[1]"])) > 1e-3  # the loop moved the arm


@pytest.mark.parametrize("fmi3_part", ["plant", "ctrl"])
def test_mixed_system_of_fmi3_and_fmi2_fmus(fmu_dir, fmu3_dir, fmi3_part):
    reference = loop_system("nominal", "composite", fmu_dir)
    fmi3 = loop_system("nominal", "composite", fmu3_dir)
    components = dict(reference.components)
    components[fmi3_part] = fmi3.components[fmi3_part]
    mixed = System(components=components, connections=reference.connections, parameters=reference.parameters)
    r2 = simulate(reference, 0.2, 1e-3, outputs=OUTPUTS)
    rm = simulate(mixed, 0.2, 1e-3, outputs=OUTPUTS)
    for name in OUTPUTS[:3]:
        assert np.max(np.abs(rm[name] - r2[name])) <= 1e-9


def test_master_sees_fmi3_arrays_as_elements(fmu3_dir):
    system = loop_system("nominal", "composite", fmu3_dir)
    with Master(system) as master:
        plant = master.instances["plant"]
        assert plant.model_identifier == "FlexibleJointRobot"
        assert [n for n in plant.outputs] == ["q[1]", "q[2]", "dq[1]", "dq[2]", "qf[1]", "qf[2]",
                                              "dqf[1]", "dqf[2]"]
        assert plant.dependencies["q[1]"] == frozenset()
        ctrl = master.instances["ctrl"]
        assert {"q[1]", "q[2]", "qd[2]"} <= ctrl.dependencies["tau[1]"]
        result = master.run(0.05, 1e-3, outputs=["plant.q[1]"], parameters={"plant.K[1]": 300.0})
    assert result["plant.q[1]"].shape == (51,)


def test_bad_calls_get_an_error_with_a_log_message(fmu3_dir):
    messages = []
    slave, md, folder = _open(fmu3_dir / "FlexibleJointRobot.fmu", FMU3Slave, "bad", messages)
    try:
        vr = {v.name: v.valueReference for v in md.modelVariables}
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        for step in (-1e-3, float("nan"), 1e6):
            with pytest.raises(FMICallException) as info:
                slave.doStep(0.0, step)
            assert info.value.status == 3  # fmi3Error, not fmi3Fatal
            assert "communicationStepSize" in messages[-1][1] and messages[-1][0] == 3
        messages.clear()
        status = slave.dll.fmi3SetFloat64(slave.component, (ctypes.c_uint32 * 1)(vr["l"]), 1,
                                          (ctypes.c_double * 2)(1.0, 1.0), 2)
        assert status == 3 and messages[-1][0] == 3 and "fixed parameter" in messages[-1][1]
        status = slave.dll.fmi3SetFloat64(slave.component, (ctypes.c_uint32 * 1)(vr["tau"]), 1,
                                          (ctypes.c_double * 2)(1.0, float("nan")), 2)
        assert status == 3 and "tau[2] = nan is not a finite number" in messages[-1][1]
        status = slave.dll.fmi3GetFloat64(slave.component, (ctypes.c_uint32 * 1)(99), 1,
                                          (ctypes.c_double * 1)(), 1)
        assert status == 3 and "no variable with valueReference 99" in messages[-1][1]
        slave.doStep(0.0, 1e-3)  # still usable
        assert slave.getFloat64([vr["time"]]) == [pytest.approx(1e-3)]
    finally:
        _close(slave, folder)


def test_state_save_restore_and_serialize_are_bit_exact(fmu3_dir):
    slave, md, folder = _open(fmu3_dir / "FlexibleJointRobot.fmu", FMU3Slave, "state")
    try:
        vr = {v.name: v.valueReference for v in md.modelVariables}
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        slave.setFloat64([vr["tau"]], [2.0, -1.0])
        for k in range(20):
            slave.doStep(k * 1e-3, 1e-3)
        state = slave.getFMUState()
        blob = slave.serializeFMUState(state)
        run = lambda: [tuple(slave.doStep((20 + k) * 1e-3, 1e-3) and slave.getFloat64([vr["q"]], nValues=2))
                       or slave.getFloat64([vr["q"]], nValues=2) for k in range(10)]
        first = run()
        slave.setFMUState(state)
        again = run()
        slave.setFMUState(slave.deserializeFMUState(blob))
        third = run()
        slave.freeFMUState(state)
    finally:
        _close(slave, folder)
    assert first == again == third
    assert first[0] != first[-1]


def _interleaved(fmu, taus):
    """qf[1] after 50 steps of one instance per torque, stepped in turn in this process."""
    opened = [_open(fmu, FMU3Slave, f"i{k}") for k in range(len(taus))]
    try:
        vr = {v.name: v.valueReference for v in opened[0][1].modelVariables}
        for (s, _, _), tau in zip(opened, taus):
            s.enterInitializationMode()
            s.exitInitializationMode()
            s.setFloat64([vr["tau"]], tau)
        for k in range(50):
            for s, _, _ in opened:
                s.doStep(k * 1e-3, 1e-3)
        return [s.getFloat64([vr["qf"]], nValues=2)[0] for s, _, _ in opened]
    finally:
        for s, _, folder in opened:
            _close(s, folder)


def test_two_instances_in_one_process_are_independent(fmu3_dir):
    fmu = fmu3_dir / "FlexibleJointRobot.fmu"
    both = _interleaved(fmu, [[1.0, 0.0], [-1.0, 0.0]])
    alone = _interleaved(fmu, [[1.0, 0.0]]) + _interleaved(fmu, [[-1.0, 0.0]])
    assert both == alone
    assert both[0] > 0 > both[1]


def test_cli_run_fmi3_equals_fmi2(fmu_dir, fmu3_dir, tmp_path, capsys):
    lines = {}
    for fmi, folder in ((2, fmu_dir), (3, fmu3_dir)):
        out = tmp_path / f"r{fmi}"
        assert main(["run", "nominal", "--fmi", str(fmi), "--fmu-dir", str(folder), "--stop-time", "0.2",
                     "--out", str(out), "--set", "plant.K[1]=300", "--set", "ctrl.Kv=30"]) == 0
        lines[fmi] = capsys.readouterr().out.splitlines()[:2]
        data = np.genfromtxt(out / "results.csv", delimiter=",", names=True)
        lines[f"q{fmi}"] = data[data.dtype.names[1]]
    assert lines[2] == lines[3]
    assert np.max(np.abs(lines["q2"] - lines["q3"])) <= 1e-9


def test_cli_fmi_option_is_checked(capsys):
    assert main(["build", "--fmi", "4", "--out", "unused-folder"]) == 2
    assert "--fmi 4" in capsys.readouterr().err


def test_cli_set_names_fmi3_elements_and_checks_them(fmu3_dir, tmp_path, capsys):
    code = main(["run", "nominal", "--fmi", "3", "--fmu-dir", str(fmu3_dir), "--stop-time", "0.05",
                 "--out", str(tmp_path / "r"), "--set", "plant.K[1]=-3"])
    assert code == 2
    assert "K[1] of FlexibleJointRobot must be > 0.0, got -3.0" in capsys.readouterr().err


# ------------------------------------------------------------------ the front binary in a C host
@pytest.fixture(scope="module")
def runner3(tmp_path_factory):
    """The FMI 3.0 C host (cosim/fmi/native/fmi3_runner.c): no Python in the process."""
    from cosim.tools.hosts.c_host import compile_runner

    return compile_runner(tmp_path_factory.mktemp("runner3"), fmi=3)


@pytest.fixture(scope="module")
def venv_without_numpy3(tmp_path_factory):
    import subprocess
    import sys

    venv = tmp_path_factory.mktemp("venv3") / "no-numpy"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    return venv


def _c_rows(runner3, fmu, tmp_path, variable, **kw):
    from fmpy import extract

    from cosim.tools.hosts.c_host import run_in_c_host3

    md = read_model_description(str(fmu))
    vr = next(v.valueReference for v in md.modelVariables if v.name == variable)
    folder = extract(str(fmu), unzipdir=str(tmp_path / fmu.stem))
    return run_in_c_host3(runner3, folder, md.coSimulation.modelIdentifier, md.guid, 0.0, 1e-3, 20, [(vr, 2)],
                          120, **kw)


@pytest.mark.parametrize("model, variable", [("FlexibleJointRobot", "q"), ("CompositeNNController", "tau")])
def test_c_host_without_python_runs_the_fmi3_fmus_as_fmpy_does(runner3, fmu3_dir, tmp_path, model, variable):
    """The C host has no libpython and no LD_PRELOAD (bare environment): the front binary brings Python."""
    fmu = fmu3_dir / f"{model}.fmu"
    rows = _c_rows(runner3, fmu, tmp_path, variable)
    reference = simulate_fmu(str(fmu), stop_time=0.02, step_size=1e-3, output_interval=1e-3, output=[variable])
    assert len(rows) == 21
    # to rounding: optional compiled kernels may serve one process and not the other
    assert np.max(np.abs(np.array(rows) - reference[variable])) <= 1e-12 * max(1.0, np.max(np.abs(rows)))
    assert np.max(np.abs(rows[-1])) > 0


def test_c_host_that_exits_with_the_instance_alive_ends_cleanly(runner3, fmu3_dir, tmp_path):
    rows = _c_rows(runner3, fmu3_dir / "CompositeNNController.fmu", tmp_path, "tau", keep_alive=True)
    assert len(rows) == 21  # exit status 0: no crash at exit


def test_python_without_numpy_gets_one_message_and_no_instance(runner3, fmu3_dir, tmp_path, venv_without_numpy3):
    from cosim.tools.hosts import bare_env

    env = dict(bare_env(), FLEXCOSIM_PYTHON=str(venv_without_numpy3))
    with pytest.raises(RuntimeError) as info:
        _c_rows(runner3, fmu3_dir / "CompositeNNController.fmu", tmp_path, "tau", env=env)
    message = str(info.value)
    assert "exit status 1" in message  # not a signal
    assert "imports the module 'numpy'" in message and str(venv_without_numpy3 / "bin" / "python") in message
    assert "FLEXCOSIM_PYTHON" in message and "fmi3InstantiateCoSimulation returned NULL" in message


def test_check_passes_the_fmi3_plant_with_the_c_host(fmu3_dir):
    from cosim.tools.check import check_fmu

    outcomes = {}
    problems = check_fmu(fmu3_dir / "FlexibleJointRobot.fmu", outcomes=outcomes, timeout=300)
    assert problems == []
    assert {name: o.status for name, o in outcomes.items()} == {
        "validate": "ok", "units": "ok", "dependencies": "ok", "state": "ok", "serialize": "ok", "reset": "ok",
        "fmpy": "ok", "ecos": "skipped", "libcosim": "skipped", "c-host": "ok"}
    assert "FMI 2.0 host" in outcomes["ecos"].note


def test_check_sees_an_undeclared_fmi3_dependency(fmu3_dir, tmp_path):
    """The controller's tau declared independent of its inputs: the array-level probe says so."""
    from cosim.tools.check import check_fmu

    broken = tmp_path / "CompositeNNController.fmu"
    with zipfile.ZipFile(fmu3_dir / "CompositeNNController.fmu") as src, zipfile.ZipFile(broken, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                root = ET.fromstring(data)
                tau = next(v for v in root.find("ModelVariables") if v.get("name") == "tau")
                for out in root.find("ModelStructure").findall("Output"):
                    if out.get("valueReference") == tau.get("valueReference"):
                        out.set("dependencies", "")
                        out.attrib.pop("dependenciesKind", None)
                data = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
            dst.writestr(item, data)
    outcomes = {}
    problems = check_fmu(broken, outcomes=outcomes, c_host=False, timeout=300)
    assert outcomes["dependencies"].status == "FAIL"
    assert any(p.check == "dependencies" and p.message.startswith("tau changes when q, dq")
               for p in problems), problems


@pytest.mark.parametrize("fmi3_part", [("plant", "ctrl"), ("plant",)])
def test_ssp_with_fmi3_components_runs_as_the_fmi2_loop(fmu_dir, fmu3_dir, tmp_path, fmi3_part):
    from cosim.engine.ssp import SSPError, read_ssp, write_ssp

    reference = loop_system("nominal", "composite", fmu_dir)
    fmi3 = loop_system("nominal", "composite", fmu3_dir)
    components = {name: (fmi3 if name in fmi3_part else reference).components[name] for name in ("plant", "ctrl")}
    # SSP 1.0 connectors name variables of the FMU: the arrays' elements are not
    with pytest.raises(SSPError, match=r"component 'plant' .*--scalar-ports"):
        write_ssp(tmp_path / "refused.ssp", components, reference.connections, reference.parameters)
    path = write_ssp(tmp_path / "loop.ssp", components, reference.connections, reference.parameters,
                     name="loop", stop_time=0.2, step_size=1e-3, array_elements=True)
    with zipfile.ZipFile(path) as z:
        ssd = z.read("SystemStructure.ssd").decode()
    assert 'name="q[1]"' in ssd and 'name="tau[2]"' in ssd
    system, _ = read_ssp(path, unzipdir=tmp_path / "unpacked")
    r = simulate(system, 0.2, 1e-3, outputs=OUTPUTS[:3])
    r2 = simulate(reference, 0.2, 1e-3, outputs=OUTPUTS[:3])
    for name in OUTPUTS[:3]:
        assert np.max(np.abs(r[name] - r2[name])) <= 1e-9


def test_reset_then_rerun_is_bit_exact_with_the_value_window(fmu3_dir):
    """Inputs set and outputs read in C while stepping (the value window) survive fmi3Reset."""
    slave, md, folder = _open(fmu3_dir / "CompositeNNController.fmu", FMU3Slave, "reset")
    vr = {v.name: v.valueReference for v in md.modelVariables}

    def run():
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        rows = []
        for k in range(30):
            slave.setFloat64([vr["q"], vr["dq"]], [0.1 * math.sin(k / 5), 0.0, 0.2, -0.1])
            rows.append(tuple(slave.getFloat64([vr["tau"]], nValues=2)))
            slave.doStep(k * 1e-3, 1e-3)
        return rows

    try:
        first = run()
        slave.reset()
        again = run()
    finally:
        _close(slave, folder)
    assert first == again
    assert len(set(first)) > 10  # the inputs moved the torque


def test_fmi3_fmus_start_at_the_start_time_the_host_gives(fmu_dir, fmu3_dir):
    """pythonfmu3 passes no start time to Python; the front binary does."""
    r2 = simulate(loop_system("nominal", "composite", fmu_dir), 2.2, 1e-3, start_time=2.0, outputs=OUTPUTS[:2])
    r3 = simulate(loop_system("nominal", "composite", fmu3_dir), 2.2, 1e-3, start_time=2.0, outputs=OUTPUTS[:2])
    assert r3["time"][0] == 2.0
    for name in OUTPUTS[:2]:
        assert np.max(np.abs(r3[name] - r2[name])) <= 1e-9
    assert np.max(np.abs(r2["plant.q[1]"])) > 1e-4


def test_whole_array_exchanges_call_the_fmu_directly_and_partial_sets_keep_the_rest(fmu3_dir):
    """The loop's batches are whole arrays: the plan calls fmi3Get/SetFloat64 itself.

    A later set of one element of such an array still sets the others to the
    values the master last gave them, not to their start values.
    """
    import functools

    from cosim.engine.plan import _build_plan

    with Master(loop_system("nominal", "composite", fmu3_dir)) as master:
        result = master.run(0.05, 1e-3, outputs=["ctrl.tau[1]", "ctrl.tau[2]"])
        plan = _build_plan(master.instances, master.connections, "gauss-seidel", ["plant.q[1]"])
        assert all(isinstance(op[0], functools.partial) for op in plan.pre_ops)
        plant = master.instances["plant"]
        tau1, tau2 = plant.order["tau[1]"], plant.order["tau[2]"]
        assert plant.get_values("Real", [tau1, tau2]) == [result["ctrl.tau[1]"][-1], result["ctrl.tau[2]"][-1]]
        plant.set_values("Real", [tau1], [5.0])
        assert plant.get_values("Real", [tau1, tau2]) == [5.0, result["ctrl.tau[2]"][-1]]
        assert result["ctrl.tau[2]"][-1] != 0.0
