"""What `flexcosim simulate` and :func:`cosim.engine.ssp.read_ssp` refuse before anything runs, and what they report.

An SSP file is checked against its SSD and its FMUs' modelDescriptions: an
input with two sources, a connection between variables of different types or
from/into the wrong causality, a connector that does not exist. Each fault is
one line and the exit status is 2 (bad input); inputs without a connection are
one note. A run reports its status and the bound it used, as `run` does.
"""
from __future__ import annotations

import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest
from fmpy.util import read_csv

from cosim.engine.ssp import NS_SSC, NS_SSD, SSPError, read_ssp
from cosim.tools.cli import main

SSD = "SystemStructure.ssd"


def _q(tag, ns=NS_SSD):
    return f"{{{ns}}}{tag}"


@pytest.fixture(scope="module")
def loop_ssp(fmu_dir, tmp_path_factory):
    from cosim.experiments.runs import write_loop_ssp

    return write_loop_ssp(tmp_path_factory.mktemp("checks") / "loop.ssp", "nominal", "composite", Path(fmu_dir),
                          stop_time=0.2, step=1e-3)


def _edited(src, dst, edit):
    """A copy of the SSP ``src`` whose SSD went through ``edit(system element)``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == SSD:
                root = ET.fromstring(data)
                edit(root.find(_q("System")))
                data = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
            zout.writestr(item, data)
    return dst


def _connection(system, start, end):
    """The connection start -> end ("inst.var" each) of ``system``."""
    for c in system.iter(_q("Connection")):
        if (f"{c.get('startElement')}.{c.get('startConnector')}", f"{c.get('endElement')}.{c.get('endConnector')}") \
                == (start, end):
            return c
    raise AssertionError(f"no connection {start} -> {end}")


def _component(system, name):
    return next(c for c in system.iter(_q("Component")) if c.get("name") == name)


def _declare(system, inst, name, kind, fmi_type="Real"):
    cons = _component(system, inst).find(_q("Connectors"))
    con = ET.SubElement(cons, _q("Connector"), name=name, kind=kind)
    ET.SubElement(con, _q(fmi_type, NS_SSC))


def _connect(system, start, end):
    (si, sv), (di, dv) = start.split(".", 1), end.split(".", 1)
    ET.SubElement(system.find(_q("Connections")), _q("Connection"), startElement=si, startConnector=sv,
                  endElement=di, endConnector=dv)


def _simulate(capsys, path, *extra, out):
    code = main(["simulate", str(path), "--out", str(out), *extra])
    captured = capsys.readouterr()
    return code, captured.out, captured.err.splitlines()


def test_an_input_with_two_sources_is_refused_before_anything_runs(loop_ssp, tmp_path, capsys):
    def drive_tau1_twice(system):
        _connection(system, "ctrl.tau[2]", "plant.tau[2]").set("endConnector", "tau[1]")

    path = _edited(loop_ssp, tmp_path / "twice.ssp", drive_tau1_twice)
    code, out, err = _simulate(capsys, path, out=tmp_path / "sim")
    assert code == 2
    assert err == ["flexcosim simulate: error: twice.ssp: component 'plant': connector 'tau[1]' has two sources: "
                   "ctrl.tau[1] and ctrl.tau[2]"]
    assert out == "" and not (tmp_path / "sim").exists()
    # the Python API refuses it the same way
    with pytest.raises(SSPError, match="two sources") as info:
        read_ssp(path)
    assert len(info.value.problems) == 1


def test_wrong_types_and_causalities_are_one_line_each(loop_ssp, tmp_path, capsys):
    def miswire(system):
        # a Real output into a Boolean parameter: two faults of one connection
        _declare(system, "ctrl", "external_reference", "parameter", "Boolean")
        _connect(system, "plant.q[1]", "ctrl.external_reference")
        # from an input, into an output
        _connect(system, "plant.tau_load[1]", "ctrl.qd[1]")
        _connect(system, "ctrl.tau[1]", "plant.q[2]")

    path = _edited(loop_ssp, tmp_path / "miswired.ssp", miswire)
    code, out, err = _simulate(capsys, path, out=tmp_path / "sim")
    assert code == 2 and out == ""
    assert all(line.startswith("flexcosim simulate: error: miswired.ssp: connection ") for line in err), err
    text = "\n".join(err)
    assert "plant.q[1] -> ctrl.external_reference: 'ctrl.external_reference' is not an input (causality parameter)" \
        in text
    assert "plant.q[1] -> ctrl.external_reference: types Real -> Boolean are not compatible" in text
    assert "plant.tau_load[1] -> ctrl.qd[1]: 'plant.tau_load[1]' is not an output (causality input)" in text
    assert "ctrl.tau[1] -> plant.q[2]: 'plant.q[2]' is not an input (causality output)" in text
    assert len(err) == 4, err


def test_a_connector_that_does_not_exist_exits_2(loop_ssp, tmp_path, capsys):
    def unknown(system):
        _declare(system, "plant", "tau[3]", "input")   # declared, but the FMU has two joints
        _connect(system, "ctrl.tau[1]", "plant.tau[3]")
        _connect(system, "ctrl.tau[2]", "plant.torque")  # not even declared in the SSD

    path = _edited(loop_ssp, tmp_path / "unknown.ssp", unknown)
    code, _, err = _simulate(capsys, path, out=tmp_path / "sim")
    assert code == 2
    assert err == [
        "flexcosim simulate: error: unknown.ssp: component 'plant': connector 'torque' is connected but not "
        "declared in the SSD",
        "flexcosim simulate: error: unknown.ssp: component 'plant': connector 'tau[3]' names no variable of its FMU "
        "(FlexibleJointRobot.fmu)"]


def test_unconnected_inputs_are_one_note_and_the_run_reports_its_status(loop_ssp, tmp_path, capsys):
    def cut(system):
        system.find(_q("Connections")).remove(_connection(system, "ctrl.tau[2]", "plant.tau[2]"))

    path = _edited(loop_ssp, tmp_path / "cut.ssp", cut)
    code, out, err = _simulate(capsys, path, out=tmp_path / "sim")
    assert code == 0
    notes = [line for line in err if line.startswith("note:")]
    assert len(notes) == 1 and len(err) == 1, err
    assert "plant.tau[2]" in notes[0] and "plant.tau_load[1]" in notes[0] and "keep their start value" in notes[0]
    assert out.splitlines()[-2:] == ["bound: |q[i]| <= 100 on plant.q[1], plant.q[2]", "status: ok"]


def test_a_diverged_run_is_a_result_with_its_status(loop_ssp, tmp_path, capsys):
    code, out, _ = _simulate(capsys, loop_ssp, "--bound", "0.01", out=tmp_path / "sim")
    assert code == 0
    last = out.splitlines()[-1]
    assert last.startswith("status: diverged at t = ") and "left its bound 0.01" in last, out
    rows = read_csv(str(tmp_path / "sim" / "results.csv"))
    assert 1 < len(rows) < 201
    assert "bound: |q[i]| <= 0.01 on plant.q[1], plant.q[2]" in out


@pytest.mark.parametrize("bound", ["0", "-1", "nan"])
def test_a_bound_that_is_no_bound_is_bad_input(loop_ssp, tmp_path, capsys, bound):
    code, _, err = _simulate(capsys, loop_ssp, "--bound", bound, out=tmp_path / "sim")
    assert code == 2 and err[-1].startswith(f"flexcosim simulate: error: --bound {float(bound)!r} must be")


def test_an_interrupted_run_keeps_its_rows_and_says_so(loop_ssp, tmp_path, capsys, monkeypatch):
    import numpy as np

    import cosim.engine as engine
    from cosim.engine.errors import CosimulationInterrupted

    rows = np.zeros(3, dtype=[("time", float), ("plant.q[1]", float)])
    rows["time"] = [0.0, 0.001, 0.002]

    def interrupted(*args, **kwargs):
        raise CosimulationInterrupted("co-simulation interrupted at t=0.002", rows, 0.002)

    monkeypatch.setattr(engine, "simulate", interrupted)
    code, out, err = _simulate(capsys, loop_ssp, out=tmp_path / "sim")
    assert code == 130
    assert err[-1] == f"flexcosim simulate: interrupted by SIGINT at t = 0.002 s; results so far in {tmp_path / 'sim'}/"
    assert out.splitlines() == [f"3 rows, t = 0 .. 0.002 s -> {tmp_path / 'sim' / 'results.csv'}",
                                "status: interrupted at t = 0.002 s"]
    assert len(read_csv(str(tmp_path / "sim" / "results.csv"))) == 3
