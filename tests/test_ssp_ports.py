"""SSP files other tools can run: every connector names a variable of its FMU (FMI 2.0 and 3.0).

SSP 1.0 connectors are scalars that name variables of the component's FMU. An
FMI 3.0 FMU of ours declares arrays (``tau``), whose elements (``tau[1]``) are
no variables of it, so `flexcosim ssp` refuses such FMUs and FMI 3.0 FMUs built
with ``--scalar-ports`` (one scalar ``tau[1]`` per element) are the ones to use;
through our master they give the loop of the array FMUs to the bit.
"""
from __future__ import annotations

import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from cosim.engine import simulate
from cosim.engine.ssp import NS_SSD
from cosim.experiments.runs import loop_system
from cosim.fmi.export import build_fmu, compile_proxy
from cosim.fmi.specs import FMUS
from cosim.tools.cli import main

MODELS = ("FlexibleJointRobot", "CompositeNNController")


@pytest.fixture(scope="module")
def fmi3_dirs(tmp_path_factory):
    """{"arrays": folder, "scalars": folder}: the loop's FMI 3.0 FMUs, with arrays and with scalar ports."""
    root = tmp_path_factory.mktemp("fmi3_ports")
    proxy = compile_proxy(root, 3)
    specs = [s for s in FMUS if s.model_identifier in MODELS]
    dirs = {}
    for kind, scalar in (("arrays", False), ("scalars", True)):
        dirs[kind] = root / kind
        for spec in specs:
            build_fmu(spec, dirs[kind], proxy, 3, scalar_ports=scalar)
    return dirs


def _fmu_variables(fmu) -> set:
    """The names of the variables an FMU's modelDescription declares (FMI 2.0 or 3.0)."""
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    return {v.get("name") for v in root.find("ModelVariables")}


def _connectors_name_variables(ssp: Path) -> int:
    """Assert every connector and connection end of ``ssp`` names a variable of its FMU; their count."""
    with zipfile.ZipFile(ssp) as z:
        root = ET.fromstring(z.read("SystemStructure.ssd"))
        names = {}
        for comp in root.iter(f"{{{NS_SSD}}}Component"):
            with z.open(comp.get("source")) as member:
                data = member.read()
            tmp = ssp.parent / f"{comp.get('name')}.fmu"
            tmp.write_bytes(data)
            names[comp.get("name")] = _fmu_variables(tmp)
    count = 0
    for comp in root.iter(f"{{{NS_SSD}}}Component"):
        for con in comp.iter(f"{{{NS_SSD}}}Connector"):
            assert con.get("name") in names[comp.get("name")], (comp.get("name"), con.get("name"))
            count += 1
    for c in root.iter(f"{{{NS_SSD}}}Connection"):
        assert c.get("startConnector") in names[c.get("startElement")]
        assert c.get("endConnector") in names[c.get("endElement")]
    return count


def test_fmi2_ssp_connectors_name_variables_of_the_fmus(fmu_dir, tmp_path, capsys):
    assert main(["ssp", "--fmu-dir", str(fmu_dir), "--out", str(tmp_path / "loop.ssp")]) == 0
    assert _connectors_name_variables(tmp_path / "loop.ssp") >= 20


def test_fmi3_scalar_port_ssp_connectors_name_variables_of_the_fmus(fmi3_dirs, tmp_path, capsys):
    assert main(["ssp", "--fmu-dir", str(fmi3_dirs["scalars"]), "--out", str(tmp_path / "loop3.ssp")]) == 0
    assert _connectors_name_variables(tmp_path / "loop3.ssp") >= 20


def test_an_ssp_of_fmi3_array_fmus_is_refused_with_one_line(fmi3_dirs, tmp_path, capsys):
    code = main(["ssp", "--fmu-dir", str(fmi3_dirs["arrays"]), "--out", str(tmp_path / "loop3.ssp")])
    err = capsys.readouterr().err.splitlines()
    assert code == 2 and len(err) == 1
    assert err[0].startswith("flexcosim ssp: error: component 'plant' (FlexibleJointRobot.fmu): the FMI 3.0 arrays "
                             "tau, tau_load, q, dq, qf, dqf cannot be SSP 1.0 connectors")
    assert err[0].endswith("build the FMI 3.0 FMUs with `flexcosim build --fmi 3 --scalar-ports`")
    assert not (tmp_path / "loop3.ssp").exists()


def test_scalar_ports_are_fmi2_names_without_arrays_and_valid(fmi3_dirs):
    fmu = fmi3_dirs["scalars"] / "FlexibleJointRobot.fmu"
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    assert root.get("fmiVersion") == "3.0" and root.get("variableNamingConvention") == "structured"
    variables = list(root.find("ModelVariables"))
    assert not root.findall(".//Dimension")
    assert [v.get("name") for v in variables[:3]] == ["time", "tau[1]", "tau[2]"]
    assert [int(v.get("valueReference")) for v in variables] == list(range(len(variables)))
    # every Output of the structure is a scalar output of the variables
    outputs = {v.get("valueReference") for v in variables if v.get("causality") == "output"}
    assert {u.get("valueReference") for u in root.iter("Output")} == outputs
    assert validate_fmu(str(fmu)) == []
    arrays = _fmu_variables(fmi3_dirs["arrays"] / "FlexibleJointRobot.fmu")
    assert "tau" in arrays and "tau[1]" not in arrays


def test_the_scalar_port_loop_is_the_array_loop_to_the_bit(fmi3_dirs):
    runs = {kind: simulate(loop_system("stiff", "composite", folder), 0.3, 1e-3, progress=False)
            for kind, folder in fmi3_dirs.items()}
    assert runs["arrays"].dtype.names == runs["scalars"].dtype.names
    for name in runs["arrays"].dtype.names:
        np.testing.assert_array_equal(runs["arrays"][name], runs["scalars"][name], err_msg=name)
    assert np.max(np.abs(runs["scalars"]["ctrl.tau[1]"])) > 1.0


def test_scalar_ports_need_fmi3(tmp_path, capsys):
    assert main(["build", "--out", str(tmp_path / "f"), "--scalar-ports"]) == 2
    assert capsys.readouterr().err.strip() == ("flexcosim build: error: --scalar-ports is an FMI 3.0 option: "
                                                "give --fmi 3 or --fmi 2,3")
    with pytest.raises(ValueError, match="FMI 3.0 option"):
        build_fmu(FMUS[0], tmp_path / "g", fmi=2, scalar_ports=True)


def test_reading_an_array_connector_says_it_is_an_array(fmi3_dirs, tmp_path):
    from cosim.engine.ssp import SSPError, read_ssp, write_ssp

    system = loop_system("nominal", "composite", fmi3_dirs["arrays"])
    path = write_ssp(tmp_path / "elements.ssp", system.components, system.connections, system.parameters,
                     array_elements=True)
    assert read_ssp(path)[0].connections  # our master reads element connectors
    edited = tmp_path / "array.ssp"
    with zipfile.ZipFile(path) as zin, zipfile.ZipFile(edited, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "SystemStructure.ssd":
                data = data.replace(b'<ssd:Connector name="tau[1]" kind="input">',
                                    b'<ssd:Connector name="tau" kind="input">', 1)
            zout.writestr(item, data)
    with pytest.raises(SSPError) as info:
        read_ssp(edited)
    # the connection to tau[1] now ends on no declared connector, and the declared one is the array
    assert info.value.problems == [
        "array.ssp: component 'plant': connector 'tau[1]' is connected but not declared in the SSD",
        "array.ssp: component 'plant': connector 'tau' is an FMI 3.0 array, which an SSP 1.0 connector cannot be; "
        "connect its elements (tau[1], ...)"]
