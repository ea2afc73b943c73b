"""Tests of SSP 1.0 writing and reading (cosim.engine.ssp)."""

from __future__ import annotations

import gc
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy.ssp.ssd import read_ssd, read_ssv

from cosim.engine import Connection, System, UnknownVariableError, simulate
from cosim.engine.ssp import EXPERIMENT_ANNOTATION, NS_SSC, NS_SSD, NS_SSV, read_ssp, write_ssp

try:
    from tinyfmus import build_catalogue
except ImportError:  # collected as a package
    from tests.tinyfmus import build_catalogue


@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    """Model name -> FMU path, built once for the whole test run."""
    return build_catalogue(tmp_path_factory.mktemp("tinyfmus_ssp"))


def components(fmus):
    return {"int": fmus["TinyIntegrator"], "gain": fmus["TinyGainA"], "t": fmus["TinyTyped"]}


CONNECTIONS = [("int", "y", "gain", "u"), ("gain", "y", "int", "u")]
PARAMETERS = {"int.x0": 0.1 + 0.2, "gain.k": 1.5, "t.n": -3, "t.flag": True,
              "t.label": "a b<&>"}


@pytest.fixture
def loop_ssp(fmus, tmp_path):
    return write_ssp(tmp_path / "loop.ssp", components(fmus), CONNECTIONS, PARAMETERS,
                     name="loop", stop_time=2.0, step_size=0.01)


def test_archive_layout_and_namespaces(loop_ssp):
    with zipfile.ZipFile(loop_ssp) as zf:
        names = set(zf.namelist())
        root = ET.fromstring(zf.read("SystemStructure.ssd"))
        ssd_text = zf.read("SystemStructure.ssd").decode()
    assert {"SystemStructure.ssd", "resources/TinyIntegrator.fmu", "resources/TinyGainA.fmu",
            "resources/TinyTyped.fmu", "resources/int.ssv", "resources/gain.ssv",
            "resources/t.ssv"} <= names
    assert root.tag == f"{{{NS_SSD}}}SystemStructureDescription"
    assert root.get("version") == "1.0"
    for uri in ("SystemStructureDescription", "SystemStructureCommon",
                "SystemStructureParameterValues", "SystemStructureSignalDictionary"):
        assert f"http://ssp-standard.org/SSP1/{uri}" in ssd_text
    experiment = root.find(f"{{{NS_SSD}}}DefaultExperiment")
    assert float(experiment.get("startTime")) == 0.0
    assert float(experiment.get("stopTime")) == 2.0
    note = experiment.find(f".//{{{NS_SSC}}}Annotation")
    assert note.get("type") == EXPERIMENT_ANNOTATION
    bindings = root.findall(f".//{{{NS_SSD}}}ParameterBinding")
    assert sorted(b.get("source") for b in bindings) == [
        "resources/gain.ssv", "resources/int.ssv", "resources/t.ssv"]


def test_fmpy_reader_validates_and_sees_everything(loop_ssp):
    ssd = read_ssd(str(loop_ssp), validate=True)
    comps = {c.name: c for c in ssd.system.elements}
    assert set(comps) == {"int", "gain", "t"}
    kinds = {c.name: c.kind for c in comps["int"].connectors}
    assert kinds == {"x0": "parameter", "u": "input", "y": "output"}
    assert [(c.startElement, c.startConnector, c.endElement, c.endConnector)
            for c in ssd.system.connections] == CONNECTIONS
    # the referenced parameter sets are valid ssv files too
    ps = read_ssv(str(loop_ssp), resource="resources/t.ssv", validate=True)
    values = {p.name: (p.type, p.value) for p in ps.parameters}
    assert values == {"n": ("Integer", "-3"), "flag": ("Boolean", "true"),
                      "label": ("String", "a b<&>")}


def test_round_trip_with_parameter_bindings(fmus, loop_ssp):
    system, experiment = read_ssp(loop_ssp)
    assert experiment.start_time == 0.0
    assert experiment.stop_time == 2.0
    assert experiment.step_size == 0.01
    assert set(system.components) == {"int", "gain", "t"}
    assert [tuple(c)[:4] for c in system.connections] == CONNECTIONS
    assert system.parameters == PARAMETERS  # exact, incl. 0.1 + 0.2
    from_ssp = simulate(system, experiment.stop_time, experiment.step_size)
    direct = simulate(System(components(fmus), CONNECTIONS, PARAMETERS), 2.0, 0.01)
    np.testing.assert_array_equal(from_ssp, direct)
    assert from_ssp["t.yn"][0] == -3 and from_ssp["t.ylen"][0] == 6.0


def test_unpacked_files_live_as_long_as_the_system(loop_ssp):
    system, _ = read_ssp(loop_ssp)
    folder = Path(system.resources.name)
    assert all(Path(p).is_file() for p in system.components.values())
    del system
    gc.collect()
    assert not folder.exists()


def test_linear_transformation_round_trip(fmus, tmp_path):
    conns = [Connection("int", "y", "gain", "u", 2.0, 0.0), ("gain", "y", "int", "u")]
    path = write_ssp(tmp_path / "scaled.ssp", components(fmus), conns, {})
    system, _ = read_ssp(path)
    assert system.connections[0] == Connection("int", "y", "gain", "u", 2.0, 0.0)
    result = simulate(system, 0.3, 0.1)
    # gain.u = 2 x, gain.y = -2 (2 x)
    np.testing.assert_array_equal(result["gain.y"], -2.0 * (2.0 * result["int.y"]))


def test_write_rejects_unknown_names(fmus, tmp_path):
    with pytest.raises(UnknownVariableError, match="gain.kk"):
        write_ssp(tmp_path / "bad.ssp", components(fmus), CONNECTIONS, {"gain.kk": 1.0})
    with pytest.raises(UnknownVariableError, match="gain.v"):
        write_ssp(tmp_path / "bad.ssp", components(fmus), [("int", "y", "gain", "v")])


THIRD_PARTY_SSD = f"""<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssd="{NS_SSD}" xmlns:ssc="{NS_SSC}" xmlns:ssv="{NS_SSV}"
    version="1.0" name="nested">
  <ssd:System name="top">
    <ssd:ParameterBindings>
      <ssd:ParameterBinding prefix="sub.gain.">
        <ssd:ParameterValues>
          <ssv:ParameterSet version="1.0" name="inline">
            <ssv:Parameters>
              <ssv:Parameter name="k"><ssv:Real value="4.0"/></ssv:Parameter>
            </ssv:Parameters>
          </ssv:ParameterSet>
        </ssd:ParameterValues>
      </ssd:ParameterBinding>
    </ssd:ParameterBindings>
    <ssd:Elements>
      <ssd:Component name="int" source="resources/I.fmu">
        <ssd:Connectors>
          <ssd:Connector name="u" kind="input"/>
          <ssd:Connector name="y" kind="output"/>
        </ssd:Connectors>
        <ssd:ParameterBindings>
          <ssd:ParameterBinding source="resources/int.ssv"/>
        </ssd:ParameterBindings>
      </ssd:Component>
      <ssd:System name="sub">
        <ssd:Connectors>
          <ssd:Connector name="in" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="out" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
        <ssd:ParameterBindings>
          <ssd:ParameterBinding prefix="gain.">
            <ssd:ParameterValues>
              <ssv:ParameterSet version="1.0" name="overridden">
                <ssv:Parameters>
                  <ssv:Parameter name="k"><ssv:Real value="99.0"/></ssv:Parameter>
                </ssv:Parameters>
              </ssv:ParameterSet>
            </ssd:ParameterValues>
          </ssd:ParameterBinding>
        </ssd:ParameterBindings>
        <ssd:Elements>
          <ssd:Component name="gain" source="resources/G.fmu">
            <ssd:Connectors>
              <ssd:Connector name="u" kind="input"/>
              <ssd:Connector name="y" kind="output"/>
            </ssd:Connectors>
          </ssd:Component>
        </ssd:Elements>
        <ssd:Connections>
          <ssd:Connection startConnector="in" endElement="gain" endConnector="u"/>
          <ssd:Connection startElement="gain" startConnector="y" endConnector="out">
            <ssc:LinearTransformation factor="0.5" offset="0.0"/>
          </ssd:Connection>
        </ssd:Connections>
      </ssd:System>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="int" startConnector="y" endElement="sub" endConnector="in"/>
      <ssd:Connection startElement="sub" startConnector="out" endElement="int" endConnector="u"/>
    </ssd:Connections>
  </ssd:System>
  <ssd:DefaultExperiment startTime="0" stopTime="0.5"/>
</ssd:SystemStructureDescription>
"""

INT_SSV = f"""<?xml version="1.0" encoding="UTF-8"?>
<ssv:ParameterSet xmlns:ssv="{NS_SSV}" version="1.0" name="int">
  <ssv:Parameters>
    <ssv:Parameter name="x0"><ssv:Real value="2.0"/></ssv:Parameter>
  </ssv:Parameters>
</ssv:ParameterSet>
"""


def test_third_party_ssp_with_subsystem_inline_values_and_transformation(fmus, tmp_path):
    path = tmp_path / "nested.ssp"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("SystemStructure.ssd", THIRD_PARTY_SSD)
        zf.writestr("resources/int.ssv", INT_SSV)
        zf.write(fmus["TinyIntegrator"], "resources/I.fmu")
        zf.write(fmus["TinyGainA"], "resources/G.fmu")
    system, experiment = read_ssp(path)
    assert experiment.stop_time == 0.5 and experiment.step_size is None
    assert set(system.components) == {"int", "sub.gain"}
    assert sorted(system.connections) == sorted([
        Connection("int", "y", "sub.gain", "u", 1.0, 0.0),
        Connection("sub.gain", "y", "int", "u", 0.5, 0.0)])
    # the root system's binding overrides the subsystem's
    assert system.parameters == {"int.x0": 2.0, "sub.gain.k": 4.0}
    result = simulate(system, experiment.stop_time, 0.1)
    x = [2.0]
    for _ in range(5):
        x.append(x[-1] + 0.1 * (0.5 * (-4.0 * x[-1])))
    np.testing.assert_array_equal(result["int.y"], x)
