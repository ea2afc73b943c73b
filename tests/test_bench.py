"""Smoke test of `flexcosim bench` at tiny sizes: every figure is there and positive.

Timings are never asserted: the machine is shared and noisy.
"""
from __future__ import annotations

import importlib.util
import json
import math

import pytest

from cosim.tools import bench
from cosim.tools.bench import floor, loop, peers, report
from cosim.tools.cli import main

HAVE_ECOSPY = importlib.util.find_spec("ecospy") is not None

REQUIRED = ("floor_us", "inprocess_us", "gauss_seidel_us", "fmi3_us", "jacobi_us", "ecos_us", "ecos_cli_us",
            "ratio_gs_floor", "ratio_gs_inprocess", "ratio_fmi3_gs", "ratio_gs_ecos", "peak_rss_mb")


@pytest.mark.skipif(not HAVE_ECOSPY, reason="ecospy is not installed, so there is no ecos engine to time")
def test_bench_smoke_writes_json_markdown_and_readme(tmp_path, capsys):
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n## Speed\n\n{bench.BEGIN}\nold\n{bench.END}\n\nafter\n")
    out = tmp_path / "bench.json"
    table = tmp_path / "bench.md"
    code = main(["bench", "--stop-time", "0.02", "--repeats", "1", "--memory-steps", "500",
                 "--accuracy-stop-time", "0.05", "--peer-stop-time", "0.05", "--no-robots",
                 "--json", str(out), "--markdown", str(table), "--readme", str(readme)])
    assert code == 0
    res = json.loads(out.read_text())
    for key in REQUIRED:
        assert key in res, key
        assert math.isfinite(res[key]) and res[key] > 0.0, (key, res[key])
    assert res["memory"]["steps"] == 500 and res["memory"]["rows"] >= 1
    assert res["plant_error"]["max_err_q"] < 1e-6
    assert res["tracking"]["status"] == "ok"
    assert res["fmi3_q_difference"] <= 1e-9 and "fmi3_skipped" not in res
    assert "| our master, Gauss-Seidel, the FMI 3.0 FMUs |" in table.read_text()
    assert "Gauss-Seidel FMI 3.0 / FMI 2.0 = " in table.read_text()
    text = readme.read_text()
    assert "old" not in text and "| our master, Gauss-Seidel |" in text and text.endswith("after\n")
    assert table.read_text() in text
    printed = capsys.readouterr().out
    assert "ratio GS/floor" in printed and "ratio FMI3/GS" in printed and "(target <= 1.1;" in printed
    # every peer is on a line of its own: timed, or said to be missing
    hosts = res["peers"]["hosts"]
    assert set(hosts) == {"flexcosim", "libcosim", "ecos", "omsimulator"}
    assert hosts["flexcosim"]["status"] == "ok" and hosts["flexcosim"]["seconds"] > 0.0
    for name, entry in hosts.items():
        assert entry["status"] == "ok" or entry["status"].startswith("not found"), (name, entry)
        assert report.peer_lines(res) and any(peers.LABELS[name] in line for line in report.peer_lines(res))
    assert "whole process, same SSP" in printed and "instantiation of CompositeNNController" in printed
    inst = res["instantiation"]
    assert inst["first_s"] > 0.0 and inst["warm_s"] > 0.0
    assert "| host | s per run |" in table.read_text()


def test_report_lines_of_missing_peers_and_robots():
    res = {"peers": {"stop_time": 20.0, "repeats": 3, "hosts": {
        "flexcosim": {"status": "ok", "seconds": 2.0, "us_per_step": 100.0},
        "libcosim": {"status": "ok", "seconds": 4.4, "us_per_step": 220.0, "ratio": 2.2},
        "ecos": {"status": "failed: exit status 1: boom"},
        "omsimulator": {"status": "not found (no OMSimulator on PATH)"}}},
        "robots": {"loops": [{"robot": "paper", "us_per_step": 50.0, "ratio": 1.0},
                             {"robot": "panda", "us_per_step": 800.0, "ratio": 16.0}]},
        "instantiation": {"fmu": "CompositeNNController", "first_s": 1.234, "warm_s": 0.0456,
                          "cold_s": None, "compiled": False}}
    lines = report.peer_lines(res)
    text = "\n".join(lines)
    assert "OMSimulator" in text and "not found (no OMSimulator on PATH)" in text
    assert "failed: exit status 1: boom" in text
    assert "2.20 x ours" in text and "4.40 s" in text
    assert "robot panda" in text and "RTF 1.25" in text and "16.00 x two-link" in text
    assert "first 1.23 s, warm 46 ms, cold (compiling) -" in text
    md = "\n".join(report.peer_markdown(res))
    assert "| OMSimulator | not found (no OMSimulator on PATH) | | |" in md
    assert "| panda | 800 | 1.25 | 16.00 |" in md
    assert report.peer_lines({"robots": {"skipped": "Pinocchio is not installed"}}) == \
        ["robots not timed: Pinocchio is not installed"]


def test_floor_fmus_have_the_ports_of_the_real_ones(tmp_path):
    from fmpy import read_model_description

    from cosim.fmi.export import build_all

    fmus = tmp_path / "fmus"
    build_all(fmus)
    trivial_fmus = floor.build_floor_fmus(fmus, tmp_path)
    for real, trivial in trivial_fmus.items():
        a = floor._ports(fmus / f"{real}.fmu")
        b = floor._ports(trivial)
        assert a == b
        md = read_model_description(str(trivial))
        assert md.coSimulation.modelIdentifier != real


def test_fmi3_loop_is_timed_beside_the_fmi2_one_and_gives_its_angles(fmu_dir):
    folder, why = loop.fmi3_folder(fmu_dir, log=lambda msg: None)
    assert why is None and (folder / "FlexibleJointRobot.fmu").exists()
    times, difference = loop.measure_fmi3(fmu_dir, steps=5, repeats=2, check_time=0.01)
    assert set(times) == {"gauss_seidel", "fmi3"}
    assert all(len(v) == 2 and all(x > 0.0 for x in v) for v in times.values())
    assert difference <= 1e-9


def test_fmi3_loop_that_cannot_be_built_is_a_note(tmp_path, monkeypatch):
    import cosim.fmi.export

    def refuse(folder, fmi=(2,)):
        raise OSError("read-only file system")

    monkeypatch.setattr(cosim.fmi.export, "build_all", refuse)
    logged = []
    folder, why = loop.fmi3_folder(tmp_path, log=logged.append)
    assert folder is None and "could not be built" in why and "read-only file system" in why
    assert logged == [f"building the FMI 3.0 FMUs into {tmp_path / 'fmi3'}"]
    res = {"stop_time": 0.02, "repeats": 1, "gauss_seidel_us": 50.0, "ratio_gs_floor": 2.0,
           "ratio_gs_inprocess": 1.1, "peak_rss_mb": 100.0, "fmi3_skipped": why}
    assert f"FMI 3.0 loop not timed: {why}." in report.markdown(res)
    assert "FMI 3.0 FMUs |" not in report.markdown(res)


def test_fmi3_row_and_ratio_in_the_table():
    res = {"stop_time": 2.0, "repeats": 5, "gauss_seidel_us": 60.0, "fmi3_us": 62.4, "ratio_gs_floor": 2.0,
           "ratio_gs_inprocess": 1.1, "ratio_fmi3_gs": 1.04, "ratio_ranges": {"fmi3_gs": [0.98, 1.07]},
           "fmi3_q_difference": 0.0, "peak_rss_mb": 100.0}
    table = report.markdown(res)
    assert "| our master, Gauss-Seidel, the FMI 3.0 FMUs | 62.4 | 16.0 |" in table
    assert "Gauss-Seidel FMI 3.0 / FMI 2.0 = 1.04 (repeats 0.98-1.07; target <= 1.1)" in table
    assert "differ by at most 0 rad" in table
