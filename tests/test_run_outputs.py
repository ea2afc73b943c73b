"""What a run records and feeds: --output, --output-interval, --results (CSV, Parquet, .npy), --input tables.

Every test runs the command line as a user would (``cosim.tools.cli.main``) on the session's FMUs,
with short horizons.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

from cosim.engine import System, read_input_csv, simulate
from cosim.experiments.metrics import sine
from cosim.experiments.runs import loop_system
from cosim.tools.cli import main

STOP = "1"


def _run(fmu_dir, out, *extra, scenario="nominal"):
    return main(["run", scenario, "--stop-time", STOP, "--fmu-dir", str(fmu_dir), "--no-progress",
                 "--out", str(out), *map(str, extra)])


def _metrics(folder: Path) -> dict:
    metrics = json.loads((folder / "metrics.json").read_text())
    metrics.pop("wall_time_s")
    return metrics


@pytest.fixture(scope="module")
def default_run(fmu_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("default") / "run"
    assert _run(fmu_dir, out) == 0
    return out


def test_default_results_carry_the_reference(default_run):
    result = read_csv(default_run / "results.csv")
    names = result.dtype.names
    assert names[0] == "time" and names[-2:] == ("qd[1]", "qd[2]")
    assert "plant.q[1]" in names and "ctrl.tau[2]" in names
    assert len(result) == 1001
    np.testing.assert_array_equal(np.column_stack([result["qd[1]"], result["qd[2]"]]), sine(result["time"]))
    # the controller's own error output agrees with the recorded reference
    np.testing.assert_allclose(result["ctrl.e[1]"], result["qd[1]"] - result["plant.q[1]"], atol=1e-12)


def test_chosen_outputs_interval_and_npy(fmu_dir, default_run, tmp_path):
    out = tmp_path / "sel"
    assert _run(fmu_dir, out, "--output", "plant.q[1]", "--output", "qd[1]", "--output", "plant.K[1]",
                "--output-interval", "0.01", "--results", "results.npy") == 0
    assert not (out / "results.csv").exists()
    table = np.load(out / "results.npy")
    assert table.dtype.names == ("time", "plant.q[1]", "qd[1]", "plant.K[1]")
    assert len(table) == 101
    full = read_csv(default_run / "results.csv")
    np.testing.assert_array_equal(table["time"], full["time"][::10])
    np.testing.assert_array_equal(table["plant.q[1]"], full["plant.q[1]"][::10])
    np.testing.assert_array_equal(table["qd[1]"], full["qd[1]"][::10])
    assert np.all(table["plant.K[1]"] == 100.0)
    # the metrics come from every step whatever is recorded
    assert _metrics(out) == _metrics(default_run)


def test_parquet_has_the_csv_values(fmu_dir, default_run, tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    out = tmp_path / "pq"
    assert _run(fmu_dir, out, "--results", "results.parquet") == 0
    table = pq.read_table(out / "results.parquet")
    full = read_csv(default_run / "results.csv")
    assert tuple(table.column_names) == full.dtype.names
    for name in ("time", "plant.q[2]", "ctrl.tau[1]", "qd[2]"):
        np.testing.assert_array_equal(table.column(name).to_numpy(), full[name])


def test_parquet_without_pyarrow_is_one_line(fmu_dir, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    assert _run(fmu_dir, tmp_path / "x", "--results", "results.parquet") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "needs pyarrow" in err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("extra, words", [
    (("--output", "plant.q1"), ["output 'plant.q1'", "plant.q[1]"]),
    (("--output", "qd[3]"), ["output 'qd[3]'", "qd[1]"]),
    (("--output-interval", "0.0015"), ["--output-interval", "not a whole multiple of the step 0.001"]),
    (("--output-interval", "0"), ["--output-interval"]),
    (("--results", "results.txt"), ["--results results.txt", ".parquet"]),
    (("--results", "sub/results.csv"), ["--results sub/results.csv", "without a folder"]),
])
def test_bad_output_options_exit_2(fmu_dir, tmp_path, capsys, extra, words):
    assert _run(fmu_dir, tmp_path / "x", *extra) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    for word in words:
        assert word in err


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_input_pulse_on_the_load(fmu_dir, default_run, tmp_path):
    pulse = _write(tmp_path / "pulse.csv", "time,plant.tau_load[1]\n0,0\n0.5,0\n0.501,40\n0.7,40\n0.701,0\n1,0\n")
    out = tmp_path / "pulse"
    assert _run(fmu_dir, out, "--input", pulse, "--output", "plant.q[1]", "--output", "plant.tau_load[1]") == 0
    result = read_csv(out / "results.csv")
    base = read_csv(default_run / "results.csv")
    load = result["plant.tau_load[1]"]
    t = result["time"]
    # linear between rows, at the communication points: exactly the table's values here
    np.testing.assert_array_equal(load, np.interp(t, [0, 0.5, 0.501, 0.7, 0.701, 1], [0, 0, 40, 40, 0, 0]))
    assert load.max() == 40.0
    # before the pulse the run is the nominal one to the bit, after it it is not
    before = t <= 0.501
    np.testing.assert_array_equal(result["plant.q[1]"][before], base["plant.q[1]"][before])
    assert np.max(np.abs(result["plant.q[1]"] - base["plant.q[1]"])) > 1e-4


def test_input_with_a_reference_table(fmu_dir, tmp_path):
    t = np.linspace(0, 1, 11)
    ref = _write(tmp_path / "ref.csv", "time,qd[1],qd[2]\n" + "".join(f"{x},{0.1 * x},{-0.1 * x}\n" for x in t))
    load = _write(tmp_path / "load.csv", "time,plant.tau_load[2]\n0,1\n1,1\n")
    out = tmp_path / "both"
    assert _run(fmu_dir, out, "--reference", ref, "--input", load, "--output", "plant.tau_load[2]",
                "--output", "ctrl.qd[1]", "--output", "qd[1]") == 0
    result = read_csv(out / "results.csv")
    assert np.all(result["plant.tau_load[2]"] == 1.0)
    # the controller receives the reference the results record
    np.testing.assert_allclose(result["ctrl.qd[1]"], result["qd[1]"], rtol=0, atol=1e-12)


@pytest.mark.parametrize("text, words", [
    ("time,plant.tau[1]\n0,0\n1,0\n", ["'plant.tau[1]'", "already driven by a connection"]),
    ("time,plant.q[1]\n0,0\n1,0\n", ["'plant.q[1]'", "not a Real input"]),
    ("time,plant.tau_lod[1]\n0,0\n1,0\n", ["tau_lod[1]", "did you mean tau_load[1]"]),
    ("time,plant.tau_load[1]\n0,0\n0.6,0\n0.5,0\n1,0\n", ["--input", "data row 3", "strictly increasing"]),
    ("time,plant.tau_load[1]\n0,0\n0.5,0\n", ["covers [0, 0.5] s", "needs [0, 1] s"]),
    ("plant.tau_load[1],time\n0,0\n1,0\n", ["--input", "time, then one column per input"]),
    ("time,plant.tau_load[1]\n0,x\n1,0\n", ["--input", "'x' is not a finite number"]),
])
def test_bad_inputs_exit_2(fmu_dir, tmp_path, capsys, text, words):
    path = _write(tmp_path / "in.csv", text)
    assert _run(fmu_dir, tmp_path / "x", "--input", path) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for word in words:
        assert word in err


def test_read_input_csv_reads_fmpy_headers(tmp_path):
    path = _write(tmp_path / "in.csv", '# a comment\n"time","plant.tau_load[1]"\n0,1.5\n2,2.5\n')
    table = read_input_csv(path)
    assert table.dtype.names == ("time", "plant.tau_load[1]")
    np.testing.assert_array_equal(table["plant.tau_load[1]"], [1.5, 2.5])


def test_python_api_takes_fmpys_keywords(fmu_dir):
    system: System = loop_system("nominal", "composite", fmu_dir)
    names = ["plant.q[1]", "ctrl.tau[1]"]
    a = simulate(system, 0.1, 1e-3, output=names, output_interval=0.01)
    b = simulate(system, 0.1, 1e-3, outputs=names, record_every=10)
    assert a.dtype.names == ("time", *names) and len(a) == 11
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="not a whole multiple"):
        simulate(system, 0.1, 1e-3, output_interval=0.0025)
    with pytest.raises(ValueError, match="output or outputs"):
        simulate(system, 0.1, 1e-3, output=names, outputs=names)


def test_simulate_records_what_it_is_asked(fmu_dir, tmp_path, capsys):
    assert main(["ssp", "--fmu-dir", str(fmu_dir), "--out", str(tmp_path / "loop.ssp")]) == 0
    out = tmp_path / "sim"
    load = _write(tmp_path / "load.csv", "time,plant.tau_load[1]\n0,2\n1,2\n")
    assert main(["simulate", str(tmp_path / "loop.ssp"), "--stop-time", "0.5", "--out", str(out),
                 "--output", "plant.q[2]", "--output", "plant.tau_load[1]", "--output-interval", "0.05",
                 "--results", "results.npy", "--input", str(load)]) == 0
    table = np.load(out / "results.npy")
    assert table.dtype.names == ("time", "plant.q[2]", "plant.tau_load[1]") and len(table) == 11
    assert np.all(table["plant.tau_load[1]"] == 2.0)
    capsys.readouterr()
    assert main(["simulate", str(tmp_path / "loop.ssp"), "--stop-time", "0.5", "--out", str(out),
                 "--output", "plant.qq[2]"]) == 2
    # the SSP's unconnected inputs are one note line; the error is one line of its own
    err = [line for line in capsys.readouterr().err.strip().splitlines() if not line.startswith("note: ")]
    assert len(err) == 1 and "did you mean q[2]" in err[0]


def test_report_writes_chosen_results_per_run(fmu_dir, tmp_path):
    out = tmp_path / "rep"
    assert main(["report", "--scenario", "nominal", "--controller", "pd", "--stop-time", STOP, "--fmu-dir",
                 str(fmu_dir), "--no-progress", "--out", str(out), "--output-interval", "0.1"]) == 0
    result = read_csv(out / "nominal-pd" / "results.csv")
    assert len(result) == 11 and result.dtype.names[-1] == "qd[2]"
    out2 = tmp_path / "rep2"
    assert main(["report", "--scenario", "nominal", "--controller", "pd", "--stop-time", STOP, "--fmu-dir",
                 str(fmu_dir), "--no-progress", "--out", str(out2)]) == 0
    assert not (out2 / "nominal-pd").exists()
    assert (out2 / "report.md").read_text() == (out / "report.md").read_text()


def test_an_input_in_two_tables_is_refused(fmu_dir, tmp_path, capsys):
    path = _write(tmp_path / "in.csv", "time,plant.tau_load[1]\n0,0\n1,0\n")
    assert _run(fmu_dir, tmp_path / "x", "--input", path, "--input", path) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "'plant.tau_load[1]' is given twice" in err
    assert not (tmp_path / "x").exists()


def _learn(fmu_dir, out, *extra):
    return main(["learn", "nominal", "--periods", "1", "--controller", "pd", "--workers", "0", "--fmu-dir",
                 str(fmu_dir), "--no-progress", "--out", str(out), *extra])


def _learning(folder: Path) -> dict:
    table = json.loads((folder / "learning.json").read_text())
    table.pop("wall_time_s")
    return table


def test_learn_writes_chosen_series_and_the_same_tables(fmu_dir, tmp_path):
    plain, chosen = tmp_path / "plain", tmp_path / "chosen"
    assert _learn(fmu_dir, plain) == 0
    assert not (plain / "nominal-pd").exists()
    assert _learn(fmu_dir, chosen, "--output", "plant.q[1]", "--output", "qd[1]", "--output-interval", "0.01",
                  "--results", "r.npy") == 0
    table = np.load(chosen / "nominal-pd" / "r.npy")
    assert table.dtype.names == ("time", "plant.q[1]", "qd[1]")
    assert len(table) == 2001 and table["time"][-1] == pytest.approx(20.0)
    np.testing.assert_array_equal(table["qd[1]"], sine(table["time"])[:, 0])
    # the tables come from every step, whatever the file keeps
    assert _learning(chosen) == _learning(plain)
    assert (chosen / "learning.csv").read_bytes() == (plain / "learning.csv").read_bytes()


def test_learn_unknown_output_exits_2_before_running(fmu_dir, tmp_path, capsys):
    assert _learn(fmu_dir, tmp_path / "x", "--output", "plant.qq[1]") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "output 'plant.qq[1]'" in err and "plant.q[1]" in err
    assert not (tmp_path / "x").exists()
