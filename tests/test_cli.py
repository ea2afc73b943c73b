"""The ``flexcosim`` command line, run as a user would: a new process in a scratch folder."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest
from fmpy.util import read_csv

FMUS = ("FlexibleJointRobot.fmu", "CompositeNNController.fmu")


def flexcosim(*args, cwd, timeout=300):
    return subprocess.run([sys.executable, "-m", "cosim.tools.cli", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def ok(proc):
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stdout}\n{proc.stderr[-4000:]}"
    return proc


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """FMUs built by ``flexcosim build`` itself (relative --out, resolved against cwd)."""
    cwd = tmp_path_factory.mktemp("cli")
    ok(flexcosim("build", "--out", "fmus", cwd=cwd))
    return cwd, cwd / "fmus"


def test_build_creates_both_fmus(built):
    _, fmus = built
    for name in FMUS:
        assert (fmus / name).is_file() and (fmus / name).stat().st_size > 0


def test_run_writes_results_metrics_and_figures(built, tmp_path):
    _, fmus = built
    proc = ok(flexcosim("run", "nominal", "--stop-time", 1, "--fmu-dir", fmus, "--out", "out", cwd=tmp_path))
    out = tmp_path / "out"
    assert "status: ok" in proc.stdout
    result = read_csv(str(out / "results.csv"))
    assert result["time"][0] == 0.0
    assert abs(result["time"][-1] - 1.0) < 1e-12
    assert len(result) == 1001
    assert {"plant.q[1]", "ctrl.tau[2]"} <= set(result.dtype.names)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "ok" and metrics["scenario"] == "nominal"
    for png in ("tracking_error.png", "torque.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_ssp_then_simulate(built, tmp_path):
    _, fmus = built
    ok(flexcosim("ssp", "--out", "loop.ssp", "--fmu-dir", fmus, cwd=tmp_path))
    assert (tmp_path / "loop.ssp").is_file()
    proc = ok(flexcosim("simulate", "loop.ssp", "--stop-time", 0.5, "--out", "o2", cwd=tmp_path))
    result = read_csv(str(tmp_path / "o2" / "results.csv"))
    assert result["time"][0] == 0.0 and abs(result["time"][-1] - 0.5) < 1e-12
    assert "501 rows" in proc.stdout


@pytest.mark.parametrize("args", [("run", "no-such-scenario", "--stop-time", 1),
                                  ("ssp", "--scenario", "no-such-scenario", "--out", "x.ssp")])
def test_bad_scenario_name_is_reported(built, tmp_path, args):
    _, fmus = built
    proc = flexcosim(*args, "--fmu-dir", fmus, cwd=tmp_path)
    assert proc.returncode == 2  # bad input, before anything runs (the rule of the parser's epilog)
    assert "no-such-scenario" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "x.ssp").exists()
