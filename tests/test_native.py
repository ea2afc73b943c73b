"""pythonfmu FMUs patched for native hosts run in Ecos and still run in fmpy."""

from __future__ import annotations

import importlib.util
import subprocess
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim import native
from cosim.ecos import EcosError, read_ecos_csv, run_ecos_cli

HAVE_ECOSPY = importlib.util.find_spec("ecospy") is not None
needs_ecospy = pytest.mark.skipif(not HAVE_ECOSPY, reason="ecospy is not installed, so there is no ecos engine to run")

# do_step goes through `math` so that an extension module is imported inside
# the FMU's interpreter: that import is what fails when libpython is loaded
# without RTLD_GLOBAL.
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


def _build_fmu(source: str, script_name: str, dest: Path) -> Path:
    from pythonfmu import FmuBuilder

    src_dir = dest / f"src_{script_name}"
    src_dir.mkdir(parents=True)
    script = src_dir / f"{script_name}.py"
    script.write_text(textwrap.dedent(source))
    return Path(FmuBuilder.build_FMU(script, dest=dest))


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """Unpatched and patched copies of the two test FMUs."""
    base = tmp_path_factory.mktemp("fmus")
    fmus = {}
    for key, source, script in (
        ("doubler", DOUBLER, "NativeTestDoubler"),
        ("counter", COUNTER, "NativeTestCounter"),
    ):
        original = _build_fmu(source, script, base)
        patched = base / f"{key}_patched.fmu"
        patched.write_bytes(original.read_bytes())
        native.patch_fmu_for_c_hosts(patched)
        fmus[key] = original
        fmus[f"{key}_patched"] = patched
    return fmus


def _ssp(tmp_path: Path, counter: Path, doubler: Path) -> Path:
    ssp = tmp_path / "loop.ssp"
    with zipfile.ZipFile(ssp, "w") as archive:
        archive.writestr("SystemStructure.ssd", SSD)
        archive.write(counter, "resources/counter.fmu")
        archive.write(doubler, "resources/doubler.fmu")
    return ssp


def _binary(fmu: Path, name: str) -> bytes:
    with zipfile.ZipFile(fmu) as archive:
        return archive.read(name)


def test_patch_adds_shim_and_dependency(built, tmp_path):
    patched = built["doubler_patched"]
    shim_entry = f"binaries/linux64/{native.shim_file_name()}"
    with zipfile.ZipFile(patched) as archive:
        names = archive.namelist()
        assert shim_entry in names
        binary = tmp_path / "NativeTestDoubler.so"
        binary.write_bytes(archive.read("binaries/linux64/NativeTestDoubler.so"))

    patchelf = native.find_patchelf()
    needed = subprocess.run([patchelf, "--print-needed", str(binary)], capture_output=True, text=True, check=True)
    assert native.shim_file_name() in needed.stdout.split()
    rpath = subprocess.run([patchelf, "--print-rpath", str(binary)], capture_output=True, text=True, check=True)
    assert "$ORIGIN" in rpath.stdout.strip().split(":")
    assert native.is_patched(patched)
    assert not native.is_patched(built["doubler"])


def test_patch_leaves_other_platforms_alone_and_is_idempotent(built, tmp_path):
    original = built["doubler"]
    again = tmp_path / "again.fmu"
    again.write_bytes(built["doubler_patched"].read_bytes())
    native.patch_fmu_for_c_hosts(again)

    with zipfile.ZipFile(original) as archive:
        others = [n for n in archive.namelist() if not n.startswith("binaries/linux64/")]
    for name in others:
        assert _binary(again, name) == _binary(original, name), name
    assert _binary(again, "binaries/linux64/NativeTestDoubler.so") == _binary(
        built["doubler_patched"], "binaries/linux64/NativeTestDoubler.so"
    )


def test_patch_rejects_non_fmu(tmp_path):
    bogus = tmp_path / "bogus.fmu"
    with zipfile.ZipFile(bogus, "w") as archive:
        archive.writestr("hello.txt", "not an fmu")
    with pytest.raises(ValueError, match="modelDescription"):
        native.patch_fmu_for_c_hosts(bogus)


def test_missing_patchelf_is_reported(monkeypatch):
    monkeypatch.setenv("PATH", "")
    monkeypatch.setattr(native.sysconfig, "get_path", lambda *_a, **_k: None)
    with pytest.raises(native.NativeBuildError, match="patchelf"):
        native.find_patchelf()


def test_missing_compiler_is_reported(monkeypatch, tmp_path):
    monkeypatch.setenv("PATH", "")
    with pytest.raises(native.NativeBuildError, match="cc"):
        native.build_shim(cache_dir=tmp_path)


@needs_ecospy
def test_ecos_runs_one_patched_fmu(built, tmp_path):
    run = run_ecos_cli(built["doubler_patched"], step_size=1e-3, stop_time=1.0, out_dir=tmp_path / "out")
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.csv_paths == [tmp_path / "out" / "doubler_patched.csv"]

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
def test_ecos_runs_a_loop_of_two_patched_fmus(built, tmp_path):
    ssp = _ssp(tmp_path, built["counter_patched"], built["doubler_patched"])
    run = run_ecos_cli(ssp, step_size=0.0625, stop_time=1.0, out_dir=tmp_path / "out")
    # Exit 0 also means unloading both FMUs did not crash the process.
    assert run.returncode == 0, run.stdout + run.stderr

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
def test_run_ecos_cli_refuses_runs_too_short_for_ecos(built, tmp_path):
    with pytest.raises(ValueError, match="10 steps"):
        run_ecos_cli(built["doubler_patched"], step_size=0.1, stop_time=0.5, out_dir=tmp_path)


def test_patched_fmu_still_runs_in_fmpy(built):
    from fmpy import simulate_fmu

    for key in ("doubler", "doubler_patched"):
        result = simulate_fmu(
            str(built[key]), stop_time=1.0, step_size=0.1, output_interval=0.1, start_values={"u": 2.5}
        )
        assert result["time"][-1] == pytest.approx(1.0)
        np.testing.assert_array_equal(result["y"][1:], 5.0)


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
    np.testing.assert_array_equal(data["m::x"], [0.5, -1.25])
    np.testing.assert_array_equal(data["m::n"], [3, 4])
    np.testing.assert_array_equal(data["m::flag"], [False, True])
    assert list(data["m::label"]) == ["a b,c", "d"]

    csv.write_text("a, b\n1, 2\n")
    with pytest.raises(EcosError):
        read_ecos_csv(csv)
