"""Smoke test of `flexcosim bench` at tiny sizes: every figure is there and positive.

Timings are never asserted: the machine is shared and noisy.
"""
from __future__ import annotations

import importlib.util
import json
import math

import pytest

from cosim.tools import bench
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
                 "--accuracy-stop-time", "0.05", "--json", str(out), "--markdown", str(table),
                 "--readme", str(readme)])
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
