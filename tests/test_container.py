"""The closed loop as one FMU (FMU Manipulation Toolbox's container) against our masters.

The container FMU carries its own runtime binary, which loads the embedded
plant and controller into the host process; fmpy simulates it here as any
host would.
"""
from __future__ import annotations

import importlib.metadata
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

import cosim
from cosim.engine import simulate
from cosim.experiments.container import (RUNTIME_MESSAGES, ContainerError, container_outputs,
                                         write_loop_container)
from cosim.experiments.runs import loop_system
from cosim.tools.check import check_fmu

H = 1e-3
T = 0.3


def quiet(*args) -> None:
    """A logger of our own for fmpy (see ``simulate_container``)."""


def simulate_container(path: Path, stop_time: float = T, start_values=None, logger=quiet) -> np.ndarray:
    """fmpy's ``simulate_fmu`` on a container, with a logger given.

    Without one, fmpy instantiates with its shared default callbacks, and the
    toolbox's runtime (2.0) can crash in ``fmi2Instantiate`` while it logs,
    in a process that has done other work first (two matplotlib figures are
    enough); with a logger, fmpy's logger proxy formats the messages and the
    runtime runs (cosim.experiments.container).
    """
    return simulate_fmu(str(path), stop_time=stop_time, step_size=H, output_interval=H, logger=logger,
                        start_values=start_values or {})


class Messages(list):
    """fmpy's logger that keeps every message as (status, category, text)."""

    def __call__(self, component, instance, status, category, message) -> None:
        self.append((status, category.decode(), message.decode()))


def _difference(rows: np.ndarray, ours: np.ndarray, n: int = 2) -> float:
    """Largest difference between the container's outputs and our master's columns they expose."""
    names = container_outputs(n)
    assert set(rows.dtype.names) == {"time", *names}
    assert len(rows) == len(ours)
    return max(float(np.max(np.abs(rows[out] - ours[f"{c}.{v}"]))) for out, (c, v) in names.items())


@pytest.fixture(scope="module")
def stiff_container(fmu_dir, tmp_path_factory):
    return write_loop_container(tmp_path_factory.mktemp("container") / "stiff_loop.fmu", "stiff", "composite",
                                fmu_dir, step=H, stop_time=T)


def test_parallel_container_is_our_jacobi_master(stiff_container, fmu_dir):
    """The stiff scenario (K = 300, so the start values reach the plant): equal to 1e-9 rad, every output."""
    rows = simulate_container(stiff_container)
    system = loop_system("stiff", "composite", fmu_dir)
    jacobi = simulate(system, T, H, algorithm="jacobi", progress=False)
    assert _difference(rows, jacobi) <= 1e-9
    # and K = 300 did reach it: the nominal loop is another trajectory
    nominal = simulate(loop_system("nominal", "composite", fmu_dir), T, H, algorithm="jacobi", progress=False)
    assert _difference(rows, nominal) > 1e-4


def test_set_values_reach_the_container(fmu_dir, tmp_path):
    overrides = {"plant.K[1]": 250.0, "ctrl.k": 0.01}
    path = write_loop_container(tmp_path / "loop.fmu", "nominal", "composite", fmu_dir, step=H, stop_time=T,
                                overrides=overrides)
    jacobi = simulate(loop_system("nominal", "composite", fmu_dir, overrides), T, H, algorithm="jacobi",
                      progress=False)
    assert _difference(simulate_container(path), jacobi) <= 1e-9


def test_container_parameters_tune_the_loop_as_our_masters_set_values(stiff_container, fmu_dir):
    """Bit-identical: a parameter set on the container gives our Jacobi master's trajectory with that
    ``--set``, in every output (states, torques, errors)."""
    md = read_model_description(str(stiff_container))
    parameters = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
    for name in ("plant.K[1]", "plant.J[2]", "plant.m[2]", "ctrl.Kv[1]", "ctrl.Lambda[2]", "ctrl.Gamma0",
                 "ctrl.k", "ctrl.A[1]", "ctrl.omega"):
        assert name in parameters and parameters[name].variability == "fixed", name
    assert "ctrl.external_reference" not in parameters
    # the scenario's value is the start: stiff is K = 300
    assert float(parameters["plant.K[1]"].start) == 300.0 and parameters["plant.K[1]"].unit == "N.m/rad"
    tuned = {"plant.K[1]": 250.0, "ctrl.Kv[1]": 40.0, "ctrl.omega": 0.5}
    rows = simulate_container(stiff_container, start_values=tuned)
    jacobi = simulate(loop_system("stiff", "composite", fmu_dir, tuned), T, H, algorithm="jacobi", progress=False)
    assert _difference(rows, jacobi) == 0.0
    assert all(np.array_equal(rows[out], jacobi[f"{c}.{v}"]) for out, (c, v) in container_outputs(2).items())
    assert np.max(np.abs(rows["e[1]"] - simulate_container(stiff_container)["e[1]"])) > 1e-3


def test_container_outputs_the_reference_the_controller_tracks(stiff_container, fmu_dir):
    """``q_d[i]`` is the controller's ``q_d[i]`` in our master's run, the internal ``A sin(omega t)``, and
    ``q_d - q`` is the container's ``e`` bit for bit, q being the link angle the controller was given
    (it computes e as that difference)."""
    rows = simulate_container(stiff_container)
    jacobi = simulate(loop_system("stiff", "composite", fmu_dir), T, H, algorithm="jacobi", progress=False)
    units = {v.name: v.unit for v in read_model_description(str(stiff_container)).modelVariables}
    for i, amplitude in ((1, 2.0), (2, 3.0)):
        assert units[f"q_d[{i}]"] == "rad"
        assert np.array_equal(rows[f"q_d[{i}]"], jacobi[f"ctrl.q_d[{i}]"])
        # in parallel scheduling the controller's q at a point is the plant's of the point before
        measured = np.concatenate([rows[f"q[{i}]"][:1], rows[f"q[{i}]"][:-1]])
        assert np.array_equal(rows[f"q_d[{i}]"] - measured, rows[f"e[{i}]"])
        assert np.allclose(rows[f"q_d[{i}]"], amplitude * np.sin(0.1 * np.pi * rows["time"]), rtol=0, atol=1e-12)
    assert np.max(np.abs(rows["q_d[2]"])) > 0.02


def test_container_names_our_licence_and_version(stiff_container):
    md = read_model_description(str(stiff_container))
    assert md.license == "MIT" and md.author == "flexjoint-cosim"
    assert md.version == cosim.__version__ == importlib.metadata.version("flexjoint-cosim")
    with zipfile.ZipFile(stiff_container) as z:
        assert b"Proprietary" not in z.read("modelDescription.xml")


def test_a_correct_run_logs_only_the_runtimes_start_messages(stiff_container, tmp_path):
    """The toolbox's runtime logs three messages under "Error" at every start (module docstring of
    cosim.experiments.container); nothing else comes, from it or from our FMUs, in a correct run. A
    refused value does: the embedded plant's message reaches the same logger."""
    messages = Messages()
    simulate_container(stiff_container, logger=messages)
    assert messages == list(RUNTIME_MESSAGES)
    refused = Messages()
    # extracted here: fmpy leaves its own extraction behind when the run raises
    unzipped = extract(str(stiff_container), unzipdir=str(tmp_path / "unzipped"))
    with pytest.raises(FMICallException, match="fmi2SetReal failed"):
        simulate_container(unzipped, start_values={"plant.K[1]": -1.0}, logger=refused)
    assert (3, "Error", "plant.fmu: set_real: K[1] = -1.0 must be > 0.0") in refused[len(RUNTIME_MESSAGES):]


def test_sequential_container_is_neither_of_our_masters(fmu_dir, tmp_path):
    """The plant steps first, then the controller on its new outputs; the torque is read after the
    controller's step, where our Gauss-Seidel master reads it before (module docstring)."""
    path = write_loop_container(tmp_path / "loop.fmu", "nominal", "composite", fmu_dir, step=H, stop_time=T,
                                scheduling="sequential")
    rows = simulate_container(path)
    system = loop_system("nominal", "composite", fmu_dir)
    gauss_seidel = simulate(system, T, H, algorithm="gauss-seidel", progress=False)
    jacobi = simulate(system, T, H, algorithm="jacobi", progress=False)
    assert _difference(rows, gauss_seidel) > 1e-6 and _difference(rows, jacobi) > 1e-6
    # the same loop all the same: the link angles within 1e-3 rad of Gauss-Seidel's
    for i in (1, 2):
        assert np.max(np.abs(rows[f"q[{i}]"] - gauss_seidel[f"plant.q[{i}]"])) < 1e-3


def test_container_passes_our_checks_with_units_and_the_scenario_stop_time(stiff_container):
    md = read_model_description(str(stiff_container))
    units = {v.name: v.unit for v in md.modelVariables}
    assert units["q[1]"] == "rad" and units["dqf[2]"] == "rad/s" and units["tau[1]"] == "N.m"
    assert units["e[2]"] == "rad" and units["q_d[2]"] == "rad" and units["ctrl.Kv[1]"] == "N.m.s/rad"
    assert validate_fmu(str(stiff_container)) == []
    assert float(md.defaultExperiment.stopTime) == T
    with zipfile.ZipFile(stiff_container) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    assert [child.tag for child in root][:2] == ["CoSimulation", "UnitDefinitions"]
    outcomes = {}
    assert check_fmu(stiff_container, outcomes=outcomes) == []
    assert outcomes["validate"].status == "ok" and outcomes["units"].status == "ok"
    assert outcomes["dependencies"].status == "ok" and outcomes["reset"].status == "ok"


def test_bad_container_requests_are_refused(fmu_dir, tmp_path):
    with pytest.raises(ValueError, match=r"must be <identifier>\.fmu"):
        write_loop_container(tmp_path / "closed-loop.fmu", fmu_dir=fmu_dir)
    with pytest.raises(ValueError, match=r"scheduling='threads': choose from parallel, sequential"):
        write_loop_container(tmp_path / "loop.fmu", fmu_dir=fmu_dir, scheduling="threads")
    with pytest.raises(ValueError, match=r"step=0.0 must be > 0"):
        write_loop_container(tmp_path / "loop.fmu", fmu_dir=fmu_dir, step=0.0)
    with pytest.raises(FileNotFoundError, match="not found"):
        write_loop_container(tmp_path / "loop.fmu", fmu_dir=tmp_path / "empty")
    assert not (tmp_path / "loop.fmu").exists()
    assert issubclass(ContainerError, RuntimeError)


def test_flexcosim_container_writes_the_loop_and_refuses_bad_input(fmu_dir, tmp_path, capsys):
    from cosim.tools.cli import main

    out = tmp_path / "made" / "stiff_loop.fmu"
    assert main(["container", "--scenario", "stiff", "--fmu-dir", str(fmu_dir), "--out", str(out),
                 "--stop-time", str(T), "--set", "ctrl.k=0.01"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    starts = {v.name: v.start for v in read_model_description(str(out)).modelVariables}
    assert float(starts["ctrl.k"]) == 0.01 and float(starts["plant.K[2]"]) == 300.0
    system = loop_system("stiff", "composite", fmu_dir, {"ctrl.k": 0.01})
    jacobi = simulate(system, T, H, algorithm="jacobi", progress=False)
    assert _difference(simulate_container(out), jacobi) <= 1e-9
    for argv, message in [
        (["--out", str(tmp_path / "closed-loop.fmu")], "the container's file name must be <identifier>.fmu"),
        (["--out", str(tmp_path / "loop.fmu"), "--step", "0"], "--step 0.0 must be > 0"),
        (["--out", str(tmp_path / "loop.fmu"), "--stop-time", "0.0105"], "is not a whole number of steps"),
        (["--out", str(tmp_path / "loop.fmu"), "--set", "ctrl.nope=1"], "nope"),
    ]:
        assert main(["container", "--fmu-dir", str(fmu_dir), *argv]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "loop.fmu").exists()
