"""Smoke test of `flexcosim bench` at tiny sizes: every figure is there and positive.

Timings are never asserted: the machine is shared and noisy.
"""
from __future__ import annotations

import importlib.util
import json
import math

import pytest

from cosim.tools import bench, bench_peers
from cosim.tools.cli import main

HAVE_ECOSPY = importlib.util.find_spec("ecospy") is not None

REQUIRED = ("floor_us", "inprocess_us", "gauss_seidel_us", "jacobi_us", "ecos_us", "ecos_cli_us",
            "ratio_gs_floor", "ratio_gs_inprocess", "ratio_gs_ecos", "peak_rss_mb")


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
    text = readme.read_text()
    assert "old" not in text and "| our master, Gauss-Seidel |" in text and text.endswith("after\n")
    assert table.read_text() in text
    printed = capsys.readouterr().out
    assert "ratio GS/floor" in printed
    # every peer is on a line of its own: timed, or said to be missing
    hosts = res["peers"]["hosts"]
    assert set(hosts) == {"flexcosim", "libcosim", "ecos", "omsimulator"}
    assert hosts["flexcosim"]["status"] == "ok" and hosts["flexcosim"]["seconds"] > 0.0
    for name, entry in hosts.items():
        assert entry["status"] == "ok" or entry["status"].startswith("not found"), (name, entry)
        assert bench.peer_lines(res) and any(bench_peers.LABELS[name] in line for line in bench.peer_lines(res))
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
    lines = bench.peer_lines(res)
    text = "\n".join(lines)
    assert "OMSimulator" in text and "not found (no OMSimulator on PATH)" in text
    assert "failed: exit status 1: boom" in text
    assert "2.20 x ours" in text and "4.40 s" in text
    assert "robot panda" in text and "RTF 1.25" in text and "16.00 x two-link" in text
    assert "first 1.23 s, warm 46 ms, cold (compiling) -" in text
    md = "\n".join(bench._peer_markdown(res))
    assert "| OMSimulator | not found (no OMSimulator on PATH) | | |" in md
    assert "| panda | 800 | 1.25 | 16.00 |" in md
    assert bench.peer_lines({"robots": {"skipped": "Pinocchio is not installed"}}) == \
        ["robots not timed: Pinocchio is not installed"]


def test_floor_fmus_have_the_ports_of_the_real_ones(tmp_path):
    from fmpy import read_model_description

    from cosim.fmi.export import build_all

    fmus = tmp_path / "fmus"
    build_all(fmus)
    floor = bench.build_floor_fmus(fmus, tmp_path)
    for real, trivial in floor.items():
        a = bench._ports(fmus / f"{real}.fmu")
        b = bench._ports(trivial)
        assert a == b
        md = read_model_description(str(trivial))
        assert md.coSimulation.modelIdentifier != real
