"""One rule for errors across commands: one line on stderr, exit 2 for bad input found before
anything runs, 1 for a failure while running or for what ``check`` found or could not check."""
from __future__ import annotations

import os
import shutil
import zipfile
from pathlib import Path

import pytest

from cosim.tools import cli

PLANT, CTRL = "FlexibleJointRobot", "CompositeNNController"


def run_main(capsys, *args):
    code = cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def one_error(err: str) -> str:
    """The one line of stderr (asserted to be one line) besides notes (an SSP's unconnected inputs)."""
    lines = [line for line in err.splitlines() if line.strip() and not line.startswith("note: ")]
    assert len(lines) == 1, err
    return lines[0]


def stripped(src: Path, dst: Path, drop) -> Path:
    """A copy of the FMU ``src`` at ``dst`` without the members for which ``drop(name)`` is true."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            if not drop(item.filename):
                zout.writestr(item, zin.read(item))
    return dst


def python_folder(fmu: Path) -> str:
    """``resources/NAME/``: the folder of packages the entry script of our FMU loads."""
    with zipfile.ZipFile(fmu) as z:
        return f"resources/{z.read('resources/slavemodule.txt').decode().strip()}/"


#: how each kind of broken plant is made, and what the error says is missing
BROKEN = {
    "binary": (lambda name, fmu: name.startswith("binaries/linux64/"),
               "no binary for this platform (binaries/linux64/FlexibleJointRobot.so is missing)"),
    "python": (lambda name, fmu: name.startswith(python_folder(fmu)), "no Python code (the package folder "),
    "description": (lambda name, fmu: name == "modelDescription.xml",
                    "is not an FMU: a ZIP archive without modelDescription.xml"),
}


@pytest.fixture
def broken_dir(fmu_dir, tmp_path, request):
    """The project's FMUs with the plant broken as ``request.param`` says (a key of BROKEN)."""
    folder = tmp_path / "fmus"
    folder.mkdir()
    for fmu in fmu_dir.glob("*.fmu"):
        shutil.copy(fmu, folder / fmu.name)
    drop, _ = BROKEN[request.param]
    plant = fmu_dir / f"{PLANT}.fmu"
    stripped(plant, folder / f"{PLANT}.fmu", lambda name: drop(name, plant))
    return folder


@pytest.mark.skipif(not os.uname().machine == "x86_64" or os.uname().sysname != "Linux",
                    reason="the FMUs' linux64 binary")
@pytest.mark.parametrize("broken_dir", sorted(BROKEN), indirect=True)
def test_a_broken_fmu_is_one_line_naming_the_component_and_what_is_missing(broken_dir, tmp_path, capsys,
                                                                         request):
    kind = request.node.callspec.params["broken_dir"]
    _, missing = BROKEN[kind]
    code, _, err = run_main(capsys, "run", "nominal", "--stop-time", 0.1, "--fmu-dir", broken_dir,
                            "--out", tmp_path / "out", "--no-progress")
    line = one_error(err)
    assert code == 2
    assert line.startswith(f"flexcosim run: error: {broken_dir / PLANT}.fmu (component plant)"), line
    assert missing in line
    assert not (tmp_path / "out").exists()


def test_a_binary_that_does_not_load_is_one_line(fmu_dir, tmp_path, capsys):
    """Found only by loading it: fmpy's error, translated to one line naming the component."""
    folder = tmp_path / "fmus"
    shutil.copytree(fmu_dir, folder)
    plant = stripped(fmu_dir / f"{PLANT}.fmu", folder / f"{PLANT}.fmu", lambda name: name.endswith(f"/{PLANT}.so"))
    with zipfile.ZipFile(plant, "a") as z:
        z.writestr(f"binaries/linux64/{PLANT}.so", b"junk")
    code, _, err = run_main(capsys, "run", "nominal", "--stop-time", 0.1, "--fmu-dir", folder,
                            "--out", tmp_path / "out", "--no-progress")
    assert code == 2
    line = one_error(err)
    assert line.startswith(f"flexcosim run: error: {PLANT}.fmu (component plant) cannot be loaded: "), line
    assert f"binaries/linux64/{PLANT}.so: file too short" in line and "/tmp" not in line.split("loaded: ")[1]
    # fmpy leaves the process in the removed extraction folder when the library does not load
    assert Path.cwd().is_dir()


@pytest.mark.parametrize("broken_dir", ["binary", "python"], indirect=True)
def test_a_broken_fmu_inside_an_ssp_names_its_ssp_component(broken_dir, fmu_dir, tmp_path, capsys):
    assert cli.main(["ssp", "--fmu-dir", str(fmu_dir), "--out", str(tmp_path / "loop.ssp")]) == 0
    bad = tmp_path / "bad.ssp"
    with zipfile.ZipFile(tmp_path / "loop.ssp") as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == f"resources/{PLANT}.fmu":
                data = (broken_dir / f"{PLANT}.fmu").read_bytes()
            zout.writestr(item, data)
    capsys.readouterr()
    code, _, err = run_main(capsys, "simulate", bad, "--stop-time", 0.1, "--out", tmp_path / "sim")
    line = one_error(err)
    assert code == 2
    assert f"{PLANT}.fmu (component plant): no " in line, line


def test_an_ssp_connection_to_an_unknown_connector_exits_2(fmu_dir, tmp_path, capsys):
    assert cli.main(["ssp", "--fmu-dir", str(fmu_dir), "--out", str(tmp_path / "loop.ssp")]) == 0
    bad = tmp_path / "bad.ssp"
    with zipfile.ZipFile(tmp_path / "loop.ssp") as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "SystemStructure.ssd":
                data = data.replace(b'endElement="ctrl" endConnector="q[1]"', b'endElement="ctrl" endConnector="qq[1]"', 1)
                assert b"qq[1]" in data
            zout.writestr(item, data)
    capsys.readouterr()
    code, _, err = run_main(capsys, "simulate", bad, "--stop-time", 0.1, "--out", tmp_path / "sim")
    assert code == 2
    assert "component 'ctrl': connector 'qq[1]' is connected but not declared in the SSD" in one_error(err)


def _table(path: Path, start: float) -> Path:
    path.write_text("time,qd[1],qd[2]\n" + "".join(f"{start + k},0,0\n" for k in range(21)))
    return path


def test_a_csv_reference_must_start_at_zero(fmu_dir, tmp_path, capsys):
    table = _table(tmp_path / "late.csv", 1.0)
    code, _, err = run_main(capsys, "run", "nominal", "--stop-time", 0.1, "--fmu-dir", fmu_dir,
                            "--reference", table, "--out", tmp_path / "out", "--no-progress")
    line = one_error(err)
    assert code == 2
    assert line == (f"flexcosim run: error: --reference {table}: the table starts at t = 1 s; it must start "
                    "at 0 (a run starts at t = 0)")


def test_a_reference_error_names_the_file_once(fmu_dir, tmp_path, capsys):
    table = tmp_path / "bad.csv"
    table.write_text("time,qd[1],qd[2]\n0,0,x\n")
    code, _, err = run_main(capsys, "run", "nominal", "--stop-time", 0.1, "--fmu-dir", fmu_dir,
                            "--reference", f"csv:{table}", "--out", tmp_path / "out", "--no-progress")
    line = one_error(err)
    assert code == 2
    assert line.count(str(table)) == 1 and line.startswith(f"flexcosim run: error: --reference csv:{table}: ")


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs /proc")
@pytest.mark.parametrize("command, out", [(("run", "nominal", "--stop-time", 0.1), "/proc/x"),
                                          (("ssp",), "/proc/x.ssp"), (("build",), "/proc/x")])
def test_an_output_the_system_refuses_is_bad_input(fmu_dir, capsys, command, out):
    fmus = () if command[0] == "build" else ("--fmu-dir", fmu_dir)
    code, _, err = run_main(capsys, *command, *fmus, "--out", out)
    assert code == 2
    assert one_error(err) == f"flexcosim {command[0]}: error: --out {out}: cannot write into /proc (No such file or directory)"


def test_build_fmi3_writes_into_out_and_both_versions_say_where(tmp_path, capsys):
    code, out, _ = run_main(capsys, "build", "--fmi", 3, "--out", tmp_path / "x")
    assert code == 0
    assert sorted(p.name for p in (tmp_path / "x").iterdir()) == sorted(
        ["AdaptiveManifoldController.fmu", f"{CTRL}.fmu", f"{PLANT}.fmu"])
    assert out.splitlines()[0] == str(tmp_path / "x" / f"{PLANT}.fmu")
    from cosim.engine.fmufile import fmi_version

    assert fmi_version(tmp_path / "x" / f"{PLANT}.fmu") == "3.0"


def test_build_of_both_versions_says_where_the_fmi3_ones_are(monkeypatch, tmp_path, capsys):
    from cosim.experiments import arms

    # the layout only: the FMUs themselves are built by the tests of the export
    monkeypatch.setattr(arms.PaperArm, "build", lambda self, folder, fmi, scalar_ports=False: [folder / "P.fmu", folder / "fmi3" / "P.fmu"])
    code, out, _ = run_main(capsys, "build", "--fmi", "2,3", "--out", tmp_path / "d")
    assert code == 0
    assert out.splitlines()[-1] == f"FMI 2.0 FMUs in {tmp_path / 'd'}, FMI 3.0 FMUs in its subfolder {tmp_path / 'd' / 'fmi3'}"


# -- check -------------------------------------------------------------------------------------------
def test_check_counts_what_it_could_not_run_and_exits_1(plant_fmu, capsys):
    code, out, _ = run_main(capsys, "check", "--no-c-host", "--timeout", 0.01, plant_fmu)
    assert code == 1
    assert out.splitlines()[-1] == "0 problems, 8 not checked in 1 FMU"
    assert ("note: FlexibleJointRobot: dependencies, state, serialize, reset, fmpy not run: did not finish "
            "within 0.01 s") in out.splitlines()


def test_check_of_a_corrupt_fmu_is_one_problem_line(tmp_path, capsys):
    bad = tmp_path / "Broken.fmu"
    bad.write_bytes(b"not a zip")
    code, out, _ = run_main(capsys, "check", "--no-c-host", bad)
    assert code == 1
    assert out.splitlines() == ["problem: Broken.fmu: validate: not an FMU: not a ZIP archive", "1 problem in 1 FMU"]


@pytest.mark.parametrize("broken_dir", ["binary"], indirect=True)
def test_check_of_an_fmu_without_its_binary_is_one_problem_line(broken_dir, capsys):
    code, out, _ = run_main(capsys, "check", "--no-c-host", broken_dir / f"{PLANT}.fmu")
    assert code == 1
    assert out.splitlines() == [
        f"problem: {PLANT}.fmu: no binary for this platform (binaries/linux64/{PLANT}.so is missing)",
        "1 problem in 1 FMU"]


def test_check_columns_carry_the_fmi_version_when_both_are_checked(plant_fmu, tmp_path, capsys):
    from cosim.fmi.export import build_fmu
    from cosim.fmi.specs import FMUS

    plant3 = build_fmu(next(s for s in FMUS if s.model_identifier == PLANT), tmp_path / "fmi3", fmi=3)
    code, out, _ = run_main(capsys, "check", "--no-c-host", "--timeout", 0.01, plant_fmu, plant3)
    assert code == 1
    header = out.splitlines()[0].split()
    assert header == ["check", PLANT, "(FMI", "2.0)", PLANT, "(FMI", "3.0)"]


def test_check_names_the_fmi3_functions_of_an_fmi3_fmu(plant_fmu, tmp_path):
    from cosim.engine.factory import open_instance
    from cosim.fmi.export import build_fmu
    from cosim.fmi.specs import FMUS

    plant3 = build_fmu(next(s for s in FMUS if s.model_identifier == PLANT), tmp_path, fmi=3)
    for path, names in ((plant_fmu, ("fmi2DoStep", "fmi2GetReal")), (plant3, ("fmi3DoStep", "fmi3GetFloat64"))):
        inst = open_instance("plant", path, validate=False, logging_on=False)
        try:
            assert (inst.c_name("do_step"), inst.c_name("get_real")) == names
        finally:
            inst.free()
            inst.remove_files()


def test_ssp_out_without_the_suffix_gets_it(fmu_dir, tmp_path, capsys):
    """`ssp --out loop` writes loop.ssp, the name SSP tools look for."""
    assert cli.main(["ssp", "--fmu-dir", str(fmu_dir), "--out", str(tmp_path / "loopnoext")]) == 0
    assert (tmp_path / "loopnoext.ssp").is_file() and not (tmp_path / "loopnoext").exists()
    assert capsys.readouterr().out.strip().endswith("loopnoext.ssp")
