"""The closed loop as one FMU (FMU Manipulation Toolbox's container) against our masters.

The container FMU carries its own runtime binary, which loads the embedded
plant and controller into the host process; fmpy simulates it here as any
host would.
"""
from __future__ import annotations

import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

from cosim.engine import simulate
from cosim.experiments.container import ContainerError, container_outputs, write_loop_container
from cosim.experiments.runs import loop_system
from cosim.tools.check import check_fmu

H = 1e-3
T = 0.3


def quiet(*args) -> None:
    """A logger of our own for fmpy (see ``simulate_container``)."""


def simulate_container(path: Path, stop_time: float = T) -> np.ndarray:
    """fmpy's ``simulate_fmu`` on a container, with a logger given.

    Without one, fmpy instantiates with its shared default callbacks, and the
    toolbox's runtime (2.0) can crash in ``fmi2Instantiate`` while it logs,
    in a process that has done other work first (two matplotlib figures are
    enough); with a logger, fmpy's logger proxy formats the messages and the
    runtime runs (cosim.experiments.container).
    """
    return simulate_fmu(str(path), stop_time=stop_time, step_size=H, output_interval=H, logger=quiet)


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
