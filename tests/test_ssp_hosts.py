"""The SSP file of ``flexcosim ssp`` as other hosts read it: OMSimulator's annotation, fmpy, Ecos, libcosim.

OMSimulator's command line refuses an SSP whose root system lacks its
``org.openmodelica`` annotation (the master algorithm and step). The archive
carries it; fmpy's SSP reader (which validates against the SSP 1.0 schemas),
our reader and the Ecos engine must read the file as before, and our reader
must ignore vendor annotations it does not know.

Bodies that load ecospy or libcosimpy run in a fresh interpreter (``in_child``): its
in-process engine crashes the interpreter at exit (see test_closed_loop.py).
"""
from __future__ import annotations

import importlib.util
import json
import os
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy.ssp.ssd import read_ssd

from cosim.engine import simulate
from cosim.engine.ssp import (EXPERIMENT_ANNOTATION, NS_OMS, NS_SSC, NS_SSD, OMS_ANNOTATION, read_ssp,
                              write_ssp)

try:
    from childproc import run_body
except ImportError:  # collected as a package
    from tests.childproc import run_body

H = 1e-3
SSD = "SystemStructure.ssd"


def _q(ns, tag):
    return f"{{{ns}}}{tag}"


def _loop_ssp(fmu_dir, path, scenario="nominal", step=H):
    from cosim.experiments.runs import write_loop_ssp

    return write_loop_ssp(Path(path), scenario, "composite", Path(fmu_dir), stop_time=0.2, step=step)


def _rewrite_ssd(src, dst, edit):
    """Copy an SSP archive with its SystemStructure.ssd passed through ``edit(root)``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == SSD:
                root = ET.fromstring(data)
                edit(root)
                data = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
            zout.writestr(item, data)
    return dst


@pytest.fixture(scope="module")
def stiff_ssp(fmu_dir, tmp_path_factory):
    """The stiff scenario: it has a ParameterSet, so parameter bindings are read too."""
    return _loop_ssp(fmu_dir, tmp_path_factory.mktemp("ssp") / "stiff.ssp", "stiff")


def test_the_root_system_ends_with_omsimulators_annotation(stiff_ssp):
    with zipfile.ZipFile(stiff_ssp) as zf:
        text = zf.read(SSD).decode("utf-8")
    root = ET.fromstring(text.encode("utf-8"))
    system = root.find(_q(NS_SSD, "System"))
    # SSP 1.0: ssd:Annotations is the last child of an ssd:System
    assert list(system)[-1].tag == _q(NS_SSD, "Annotations")
    notes = list(system)[-1].findall(_q(NS_SSC, "Annotation"))
    assert [n.get("type") for n in notes] == [OMS_ANNOTATION]
    (content,) = list(notes[0])
    assert content.tag == _q(NS_OMS, "Annotations")
    master = content.find(f"{_q(NS_OMS, 'SimulationInformation')}/{_q(NS_OMS, 'FixedStepMaster')}")
    assert master.attrib == {"description": "oms-ma", "stepSize": repr(H), "relativeTolerance": "0.0001"}
    assert float(master.get("stepSize")) == H
    # OMSimulator reads the prefixed names; the ssc prefix is declared on the root
    assert f'<oms:Annotations xmlns:oms="{NS_OMS}">' in text
    assert f'xmlns:ssc="{NS_SSC}"' in text.split(">", 2)[1]


def test_the_annotation_carries_the_step_it_was_written_with(fmu_dir, tmp_path):
    path = _loop_ssp(fmu_dir, tmp_path / "coarse.ssp", step=2.5e-3)
    with zipfile.ZipFile(path) as zf:
        root = ET.fromstring(zf.read(SSD))
    master = root.find(f".//{_q(NS_OMS, 'FixedStepMaster')}")
    assert float(master.get("stepSize")) == 2.5e-3


def test_without_a_step_there_is_no_oms_annotation(fmu_dir, tmp_path):
    fmu = Path(fmu_dir) / "FlexibleJointRobot.fmu"
    path = write_ssp(tmp_path / "plain.ssp", {"plant": fmu}, stop_time=1.0)
    with zipfile.ZipFile(path) as zf:
        root = ET.fromstring(zf.read(SSD))
    assert root.find(f".//{_q(NS_OMS, 'FixedStepMaster')}") is None
    assert read_ssp(path)[1].step_size is None


def test_fmpys_reader_validates_the_file_and_reads_it_as_ours_does(stiff_ssp):
    ssd = read_ssd(str(stiff_ssp), validate=True)
    system, experiment = read_ssp(stiff_ssp)
    assert experiment.step_size == H and experiment.stop_time == 0.2
    assert {e.name for e in ssd.system.elements} == set(system.components) == {"plant", "ctrl"}
    fmpy_connections = {(c.startElement, c.startConnector, c.endElement, c.endConnector)
                        for c in ssd.system.connections}
    assert fmpy_connections == {tuple(c)[:4] for c in system.connections}
    assert len(fmpy_connections) == 10
    assert system.parameters == {"plant.K[1]": 300.0, "plant.K[2]": 300.0}


def _foreign(tag_ns, tag):
    """A vendor annotation of a tool this project does not know, with content of its own."""
    notes = ET.Element(_q(tag_ns, tag))
    note = ET.SubElement(notes, _q(NS_SSC, "Annotation"), type="com.example.sometool")
    ET.SubElement(note, "{https://example.com/sometool}Settings", {"stepSize": "0.5", "solver": "x"})
    return notes


def test_our_reader_ignores_vendor_annotations_it_does_not_know(stiff_ssp, tmp_path):
    def add_everywhere(root):
        system = root.find(_q(NS_SSD, "System"))
        # another tool's annotation before OMSimulator's, in the system's ssd:Annotations
        system.find(_q(NS_SSD, "Annotations")).insert(0, _foreign(NS_SSD, "Annotations")[0])
        for comp in system.iter(_q(NS_SSD, "Component")):
            comp.append(_foreign(NS_SSD, "Annotations"))      # last child of a component
        for con in system.iter(_q(NS_SSD, "Connection")):
            con.append(_foreign(NS_SSD, "Annotations"))
        root.find(_q(NS_SSD, "DefaultExperiment")).find(_q(NS_SSD, "Annotations")).insert(
            0, _foreign(NS_SSD, "Annotations")[0])
        root.append(_foreign(NS_SSD, "Annotations"))          # last child of the description

    other = _rewrite_ssd(stiff_ssp, tmp_path / "annotated.ssp", add_everywhere)
    read_ssd(str(other), validate=True)  # still valid SSP 1.0
    system, experiment = read_ssp(other)
    plain_system, plain_experiment = read_ssp(stiff_ssp)
    assert experiment == plain_experiment
    assert system.connections == plain_system.connections
    assert system.parameters == plain_system.parameters
    assert set(system.components) == set(plain_system.components)


def test_the_step_is_read_from_omsimulators_annotation_when_ours_is_missing(stiff_ssp, tmp_path):
    def drop_ours(root):
        experiment = root.find(_q(NS_SSD, "DefaultExperiment"))
        notes = experiment.find(_q(NS_SSD, "Annotations"))
        assert notes.find(_q(NS_SSC, "Annotation")).get("type") == EXPERIMENT_ANNOTATION
        experiment.remove(notes)

    other = _rewrite_ssd(stiff_ssp, tmp_path / "oms_only.ssp", drop_ours)
    assert read_ssp(other)[1].step_size == H


def test_our_master_runs_the_file_as_the_system_it_was_written_from(fmu_dir, stiff_ssp):
    from cosim.experiments.runs import loop_system

    system, experiment = read_ssp(stiff_ssp)
    from_file = simulate(system, 0.05, experiment.step_size, progress=False)
    direct = simulate(loop_system("stiff", "composite", Path(fmu_dir)), 0.05, H, progress=False)
    np.testing.assert_array_equal(from_file, direct)
    assert np.max(np.abs(direct["ctrl.tau[1]"])) > 1.0


# ---------------------------------------------------------------- Ecos, in a child
def _done(payload) -> None:
    print(json.dumps(payload), flush=True)
    sys.stderr.flush()
    os._exit(0)


def _body_ecos_reads_the_file_as_our_master(ssp, stop_time):
    """Ecos (ecospy, in process) against our master's Jacobi run, both from the same file."""
    from ecospy import EcosSimulation

    from cosim.engine import simulate
    from cosim.engine.ssp import read_ssp

    system, _ = read_ssp(ssp)
    ours = simulate(system, stop_time, H, algorithm="jacobi", progress=False)
    # Ecos steps Jacobi-style: its plant outputs and plant::tau (the torque read
    # before the exchange) equal our Jacobi rows (test_closed_loop.py)
    names = {f"plant::{v}[{i}]": f"plant.{v}[{i}]" for v in ("q", "dq", "qf", "dqf") for i in (1, 2)}
    names.update({f"plant::tau[{i}]": f"ctrl.tau[{i}]" for i in (1, 2)})
    rows = []
    with EcosSimulation(ssp_path=ssp, step_size=H) as sim:
        sim.init()
        rows.append([sim.get_real(n) for n in names])
        for _ in range(round(stop_time / H)):
            sim.step(1)
            rows.append([sim.get_real(n) for n in names])
        sim.terminate()
    ecos = np.array(rows)
    worst = max(float(np.max(np.abs(ecos[:, c] - ours[n]))) for c, n in enumerate(names.values()))
    _done({"worst": worst, "rows": len(rows), "tau_peak": float(np.max(np.abs(ours["ctrl.tau[1]"])))})


@pytest.mark.skipif(importlib.util.find_spec("ecospy") is None, reason="ecospy is not installed")
def test_ecos_reads_the_file_as_our_master_does(fmu_dir, tmp_path):
    ssp = _loop_ssp(fmu_dir, tmp_path / "nominal.ssp")
    out = run_body(__file__, "_body_ecos_reads_the_file_as_our_master", str(ssp), 0.2, cwd=tmp_path)
    got = json.loads(out.strip().splitlines()[-1])
    assert got["rows"] == 201
    assert got["worst"] <= 1e-9, got
    assert got["tau_peak"] > 1.0


# ---------------------------------------------------------------- OSP libcosim, in a child
def _body_libcosim_follows_our_jacobi_master(ssp, stop_time):
    """libcosim (libcosimpy, in process) against our master's Jacobi run, every output of the loop."""
    from cosim.engine import simulate
    from cosim.engine.libcosim import run_libcosim
    from cosim.engine.ssp import read_ssp

    rows = run_libcosim(ssp, stop_time, H)
    system, _ = read_ssp(ssp)
    ours = {algorithm: simulate(system, stop_time, H, algorithm=algorithm, progress=False)
            for algorithm in ("jacobi", "gauss-seidel")}
    names = [n for n in rows.dtype.names if n != "time"]
    # libcosim's values after step k are the outputs at t_{k+1}: our row k+1
    worst = {a: max(float(np.max(np.abs(rows[n] - r[n][1:]))) for n in names) for a, r in ours.items()}
    _done({"worst": worst, "rows": len(rows), "names": names, "t_end": float(rows["time"][-1])})


@pytest.mark.parametrize("scenario", ["nominal", "stiff"])
def test_libcosim_follows_our_jacobi_master(fmu_dir, tmp_path, scenario):
    """The SSP alone (connections, ParameterSet) drives libcosim; it is our Jacobi master to 1e-11."""
    ssp = _loop_ssp(fmu_dir, tmp_path / f"{scenario}.ssp", scenario=scenario)
    out = run_body(__file__, "_body_libcosim_follows_our_jacobi_master", str(ssp), 0.2, cwd=tmp_path)
    got = json.loads(out.strip().splitlines()[-1])
    assert got["rows"] == 200 and abs(got["t_end"] - 0.2) < 1e-12
    assert {"plant.q[1]", "plant.dqf[2]", "ctrl.tau[1]", "ctrl.W0_norm"} <= set(got["names"])
    assert got["worst"]["jacobi"] <= 1e-11, got
    # and it is not Gauss-Seidel: the controller there sees the plant's new outputs
    assert got["worst"]["gauss-seidel"] > 1e-6, got


def test_libcosim_refuses_what_it_cannot_run(fmu_dir, tmp_path):
    """Bad steps, stop times, names and files are errors naming the value, before libcosim runs."""
    from cosim.engine.libcosim import run_libcosim, to_nanoseconds

    assert to_nanoseconds(1e-3) == 1_000_000
    with pytest.raises(ValueError, match=r"step_size=1e-10 s is not a whole number of nanoseconds"):
        to_nanoseconds(1e-10)
    with pytest.raises(ValueError, match=r"step_size=-0.001 must be a finite number > 0"):
        to_nanoseconds(-1e-3)
    with pytest.raises(ValueError, match="no such SSP file"):
        run_libcosim(tmp_path / "missing.ssp", 0.1, H)
    ssp = _loop_ssp(fmu_dir, tmp_path / "nominal.ssp")
    with pytest.raises(ValueError, match=r"stop_time=0.0105 is not a whole number"):
        run_libcosim(ssp, 0.0105, H)
