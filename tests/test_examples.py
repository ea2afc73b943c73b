"""The examples, run as a user runs them: each script a subprocess, on the session's FMUs.

Horizons are 6 s (the error is measured over t >= 5 s). Over that window the
composite controller's RMS error on the nominal arm is about 0.024 rad per
joint (0.0238 and 0.0241 printed; 0.03 rad over the 40 s of the paper's runs,
the PD case 0.04 rad): the nominal runs must print 0.024 rad within 5 %
(``NOMINAL_RMS``, ``MARGIN``), which a loop wired wrongly, not controlled or
fallen back to PD fails. The parameter changes of ``parameter_change.py``
must stay below 0.05 rad (``BOUND``), where the error of the stiff plant lies
(0.031 and 0.034 rad). The plain fmpy loop makes the exchange cosim's master
makes with Gauss-Seidel, so the two must print the same numbers.
"""
from __future__ import annotations

import ast
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
SCRIPTS = ("plain_fmpy_loop.py", "master_loop.py", "parameter_change.py", "read_results.py")
PROJECT_PACKAGES = ("cosim", "plant_fmu", "controller_fmu")
STOP = "6"
BOUND = 0.05  # rad, the parameter changes (module docstring)
#: The documented RMS |e| of the nominal runs [rad] and the margin allowed around it (relative).
NOMINAL_RMS, MARGIN = 0.024, 0.05
RMS = re.compile(r"^joint (\d): RMS \|e\| \(t >= 5 s\) = (\S+) rad", re.M)
FINAL_Q = re.compile(r"^final q = \[(\S+), (\S+)\] rad", re.M)

# Runs a script as `python script.py ...` does, then prints the project modules it loaded from
# the project's own folders (the FMUs load their bundled copies from their extracted folders).
_DRIVER = """
import json, runpy, sys
from pathlib import Path
script, roots = sys.argv[1], [Path(p) for p in json.loads(sys.argv[2])]
sys.argv = [script] + sys.argv[3:]
try:
    runpy.run_path(script, run_name="__main__")
    code = 0
except SystemExit as exc:
    code = exc.code
loaded = sorted(name for name, module in list(sys.modules.items())
                if getattr(module, "__file__", None)
                and any(root in Path(module.__file__).resolve().parents for root in roots))
print("PROJECT MODULES", json.dumps(loaded))
sys.exit(code)
"""


def run(script, *args, cwd, driver=False):
    command = [sys.executable, str(EXAMPLES / script), *map(str, args)]
    if driver:
        roots = json.dumps([str(ROOT / p) for p in PROJECT_PACKAGES])
        command = [sys.executable, "-c", _DRIVER, str(EXAMPLES / script), roots, *map(str, args)]
    return subprocess.run(command, capture_output=True, text=True, cwd=cwd, timeout=900)


def rms_of(stdout: str) -> dict:
    return {int(joint): float(value) for joint, value in RMS.findall(stdout)}


@pytest.fixture(scope="module")
def plain(fmu_dir, tmp_path_factory):
    cwd = tmp_path_factory.mktemp("plain")
    done = run("plain_fmpy_loop.py", "--fmu-dir", fmu_dir, "--stop-time", STOP, "--out", "out", cwd=cwd,
               driver=True)
    assert done.returncode == 0, done.stderr
    return done, cwd


@pytest.fixture(scope="module")
def master(fmu_dir, tmp_path_factory):
    cwd = tmp_path_factory.mktemp("master")
    done = run("master_loop.py", "--fmu-dir", fmu_dir, "--stop-time", STOP, "--out", "out", cwd=cwd)
    assert done.returncode == 0, done.stderr
    return done, cwd


# ------------------------------------------------------------------ every example
@pytest.mark.parametrize("script", SCRIPTS)
def test_example_says_what_it_shows_and_how_to_run_it(script):
    tree = ast.parse((EXAMPLES / script).read_text(encoding="utf-8"))
    doc = ast.get_docstring(tree)
    assert doc is not None
    assert "What it shows" in doc and "How to run it" in doc
    assert f"python examples/{script}" in doc
    options = {node.args[0].value for node in ast.walk(tree)
               if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "add_argument"}
    assert {"--stop-time", "--fmu-dir"} <= options


# ------------------------------------------------------------------ plain fmpy
def test_plain_fmpy_loop_tracks_the_reference(plain):
    done, cwd = plain
    rms = rms_of(done.stdout)
    assert sorted(rms) == [1, 2]
    for value in rms.values():
        assert math.isfinite(value) and abs(value - NOMINAL_RMS) <= MARGIN * NOMINAL_RMS, value
    assert "6001 rows of 11 columns" in done.stdout
    result = read_csv(str(cwd / "out" / "results.csv"))
    assert result.dtype.names[0] == "time"
    assert len(result) == 6001 and result["time"][-1] == 6.0
    assert {"plant.q[1]", "plant.dqf[2]", "ctrl.tau[1]", "ctrl.tau[2]"} <= set(result.dtype.names)


def test_plain_fmpy_loop_uses_no_project_module(plain):
    done, _ = plain
    loaded = json.loads(done.stdout.split("PROJECT MODULES", 1)[1])
    assert loaded == []
    tree = ast.parse((EXAMPLES / "plain_fmpy_loop.py").read_text(encoding="utf-8"))
    imported = {alias.name.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.Import)
                for alias in node.names}
    imported |= {node.module.split(".")[0] for node in ast.walk(tree)
                 if isinstance(node, ast.ImportFrom) and node.module}
    assert not imported & set(PROJECT_PACKAGES)
    assert "fmpy" in imported


def test_plain_fmpy_loop_without_fmus_says_how_to_build_them(tmp_path):
    done = run("plain_fmpy_loop.py", "--fmu-dir", "nowhere", "--stop-time", STOP, cwd=tmp_path)
    assert done.returncode == 2
    assert done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "nowhere/FlexibleJointRobot.fmu not found" in lines[0] and "flexcosim build --out nowhere" in lines[0]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args, named", [
    (("--stop-time", "3"), "--stop-time 3.0"),
    (("--stop-time", "6.0005"), "--stop-time 6.0005"),
    (("--step", "0"), "--step 0.0"),
])
def test_plain_fmpy_loop_refuses_bad_times_in_one_line(fmu_dir, tmp_path, args, named):
    done = run("plain_fmpy_loop.py", "--fmu-dir", fmu_dir, *args, cwd=tmp_path)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and named in lines[0]


# ------------------------------------------------------------------ cosim's master
def test_master_loop_tracks_and_equals_plain_fmpy(master, plain):
    done, cwd = master
    assert "status ok" in done.stdout
    rms = rms_of(done.stdout)
    reference = rms_of(plain[0].stdout)
    assert sorted(rms) == [1, 2]
    for joint, value in rms.items():
        assert abs(value - NOMINAL_RMS) <= MARGIN * NOMINAL_RMS, value
        assert abs(value - reference[joint]) <= 1e-9
    final = [float(v) for v in FINAL_Q.search(done.stdout).groups()]
    final_plain = [float(v) for v in FINAL_Q.search(plain[0].stdout).groups()]
    assert all(abs(a - b) <= 1e-9 for a, b in zip(final, final_plain))
    # every recorded sample of the wired ports, not only the printed figures
    ours = read_csv(str(cwd / "out" / "results.csv"))
    theirs = read_csv(str(plain[1] / "out" / "results.csv"))
    for name in theirs.dtype.names:
        assert len(ours) == len(theirs) and np.max(np.abs(ours[name] - theirs[name])) <= 1e-9, name


def test_master_loop_refuses_a_horizon_before_the_error_window(fmu_dir, tmp_path):
    done = run("master_loop.py", "--fmu-dir", fmu_dir, "--stop-time", "4", cwd=tmp_path)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "--stop-time 4.0" in lines[0]
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ a parameter change
def test_parameter_change_against_nominal(fmu_dir, master, tmp_path):
    # the custom case sets the documented default explicitly: the nominal numbers again, which
    # also shows that the master's reset between runs restores the initial state
    done = run("parameter_change.py", "--fmu-dir", fmu_dir, "--stop-time", STOP, "--set", "ctrl.Kv[1]=50",
               cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    rows = {}
    for line in done.stdout.splitlines():
        match = re.match(r"^(nominal|stiff plant|stiff, controller told|custom)\s+(\S+)\s+(\S+)\s", line)
        if match:
            rows[match.group(1)] = (float(match.group(2)), float(match.group(3)))
    assert list(rows) == ["nominal", "stiff plant", "stiff, controller told", "custom"]
    nominal = rms_of(master[0].stdout)
    assert all(abs(rows["nominal"][i - 1] - nominal[i]) <= 1e-9 for i in (1, 2))
    assert rows["custom"] == rows["nominal"]
    for name in ("stiff plant", "stiff, controller told"):
        assert all(0.005 < value < BOUND for value in rows[name])
        assert max(abs(a - b) for a, b in zip(rows[name], rows["nominal"])) > 1e-5
    assert rows["stiff plant"] != rows["stiff, controller told"]
    assert "diverged" not in done.stdout
    assert list(tmp_path.iterdir()) == []


def test_parameter_change_names_an_unknown_variable(fmu_dir, tmp_path):
    done = run("parameter_change.py", "--fmu-dir", fmu_dir, "--stop-time", STOP, "--set", "plant.Kx[1]=3",
               cwd=tmp_path)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "plant.Kx[1]" in lines[0]


# ------------------------------------------------------------------ reading results
def test_read_results_of_a_run_it_makes(fmu_dir, master, tmp_path):
    done = run("read_results.py", "--fmu-dir", fmu_dir, "--stop-time", STOP, "--plot", "e.png", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("metrics.json: the same") == 2
    rms = rms_of(done.stdout)
    nominal = rms_of(master[0].stdout)
    assert sorted(rms) == [1, 2]
    assert all(abs(rms[i] - nominal[i]) <= 1e-9 for i in (1, 2))
    assert (tmp_path / "e.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["e.png"]


def test_read_results_of_a_given_file(master, tmp_path):
    done_master, cwd = master
    done = run("read_results.py", "--results", cwd / "out" / "results.csv", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "6001 rows, t = 0 .. 6 s" in done.stdout
    rms = rms_of(done.stdout)
    nominal = rms_of(done_master.stdout)
    assert all(abs(rms[i] - nominal[i]) <= 1e-9 for i in (1, 2))
    assert list(tmp_path.iterdir()) == []
