"""The study commands as a user runs them: a ``--set`` of what a sweep varies, studies whose runs
diverge, and dask's silence on an ordinary run and at shutdown."""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.experiments import sweep as sw
from cosim.tools.cli import main

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------ a --set of what the sweep varies
#: (sweep arguments, the --set, what the one line names as varied)
REFUSED = [
    (["stiffness"], "plant.K=50", "the stiffness sweep varies plant.K[1], plant.K[2]; choose the K grid"),
    (["stiffness"], "plant.K[2]=50", "the stiffness sweep varies plant.K[1], plant.K[2]"),
    (["stiffness", "--inertia", "0.02"], "plant.J=0.05", "the stiffness sweep varies plant.J[1], plant.J[2]; "
                                                         "choose the motor inertias with --inertia"),
    (["stiffness"], "plant.J[1]=0.05", "the stiffness sweep varies plant.J[1], plant.J[2]"),
    (["robustness"], "plant.m=2", "the robustness sweep varies plant.m[1], plant.m[2]; its draws"),
    (["robustness"], "plant.l[1]=1", "the robustness sweep varies plant.l[1], plant.l[2]"),
    (["gains"], "ctrl.k=0.5", "the gains study varies ctrl.k; the random draws set it: give the values to "
                              "try with --grid k="),
    (["gains", "--grid", "Gamma0=1,2"], "ctrl.Gamma0=3", "the gains study varies ctrl.Gamma0; give its values "
                                                          "in --grid Gamma0="),
    (["gains", "--plant", "K=50", "--select", "K=50", "--grid", "k=0.001"], "plant.K=40",
     "the gains study varies plant.K[1], plant.K[2]; choose the plants with --plant"),
]


@pytest.mark.parametrize("kind, assignment, varied", REFUSED, ids=[f"{a[0]}-{s}" for a, s, _ in REFUSED])
def test_every_sweep_kind_refuses_a_set_of_what_it_varies_before_anything_runs(kind, assignment, varied, tmp_path,
                                                                              capsys):
    # no FMUs there: the refusal comes before they are looked for (or built), and no folder is made
    out = tmp_path / "out"
    code = main(["sweep", *kind, "--set", assignment, "--workers", "0", "--no-progress",
                 "--fmu-dir", str(tmp_path / "no-fmus"), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert err[0].startswith(f"flexcosim sweep: error: --set {assignment}: ") and varied in err[0]
    assert not out.exists()


def test_the_payload_sweep_refuses_a_set_of_the_payload_or_the_stiffness(tmp_path, capsys):
    pytest.importorskip("pinocchio")
    for assignment, varied in (("plant.payload=2", "the payload sweep varies plant.payload; choose the payload "
                                                   "masses with --payload"),
                               ("plant.K=2000", "the payload sweep varies plant.K[1], plant.K[2], plant.K[3], "
                                                "plant.K[4], plant.K[5], plant.K[6]; scale the robot's stiffness "
                                                "with --k-scale"),
                               ("plant.K[6]=2000", "the payload sweep varies plant.K[1]")):
        code = main(["sweep", "payload", "--robot", "ur5", "--set", assignment, "--workers", "0", "--no-progress",
                     "--fmu-dir", str(tmp_path / "no-fmus"), "--out", str(tmp_path / "out")])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1
        assert err[0].startswith(f"flexcosim sweep: error: --set {assignment}: {varied}")


def test_a_set_of_what_the_sweep_does_not_vary_is_let_through(tmp_path, capsys):
    # the robustness sweep draws l and m, not K: past the check, to the missing FMUs
    code = main(["sweep", "robustness", "--set", "plant.K=50", "--workers", "0", "--no-progress",
                 "--fmu-dir", str(tmp_path / "no-fmus"), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and "not found" in err and "varies" not in err


def test_the_python_api_refuses_the_same_overrides(tmp_path):
    with pytest.raises(ValueError, match=r"^--set plant\.K\[1\]=50: the stiffness sweep varies plant\.K\[1\], "
                                         r"plant\.K\[2\]; "):
        sw.sweep("stiffness", tmp_path / "out", tmp_path / "no-fmus", overrides={"plant.K[1]": 50}, workers=0)
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------ diverged runs are results
def test_a_learning_study_whose_only_run_diverges_writes_its_tables_and_figure(fmu_dir, tmp_path, capsys):
    # PD on the soft arm diverges at about 6.1 s, before the first period ends
    out = tmp_path / "learn"
    code = main(["learn", "soft", "--periods", "2", "--controller", "pd", "--workers", "0", "--no-progress",
                 "--fmu-dir", str(fmu_dir), "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0
    assert "diverged at t = 6.1 s" in printed and "1 run in" in printed
    data = json.loads((out / "learning.json").read_text())
    [run] = data["runs"]
    assert run["status"] == "diverged" and run["diverged_at"] == pytest.approx(6.1, abs=0.1)
    assert run["periods"] == 0 and run["period_rows"] == []
    assert (out / "learning_soft.png").stat().st_size > 0
    # the table keeps the two periods asked for: the last one is "-", not a result
    assert "P2/P1 e1" in (out / "ablation.md").read_text()
    for name in data["files"]:
        assert (out / name).exists()


@pytest.mark.parametrize("kind, args", [
    ("stiffness", ["--k-range", "1", "2", "--samples", "2"]),
    ("robustness", ["--samples", "2", "--set", "plant.K=1"]),
])
def test_a_sweep_whose_every_run_diverges_writes_its_table_figures_and_summary(kind, args, fmu_dir, tmp_path, capsys):
    out = tmp_path / kind
    code = main(["sweep", kind, *args, "--controller", "pd", "--stop-time", "5", "--workers", "0", "--no-progress",
                 "--fmu-dir", str(fmu_dir), "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0
    assert f"{kind}: 2 samples, 2 diverged" in printed
    with open(out / "sweep.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["status"] for r in rows] == ["diverged", "diverged"]
    assert all(0.0 < float(r["diverged_at"]) < 5.0 for r in rows)
    info = json.loads((out / "summary.json").read_text())
    assert info["status"] == {"diverged": 2}
    for name in info["files"]:
        assert (out / name).stat().st_size > 0
    assert any(name.endswith(".png") for name in info["files"])


# ------------------------------------------------------------ quiet dask
def test_a_study_on_two_workers_prints_no_dask_traceback_error_or_warning(fmu_dir, tmp_path):
    """Three times, since the shutdown noise came in some runs only."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for n in range(3):
        out = tmp_path / f"sweep{n}"
        done = subprocess.run([sys.executable, "-m", "cosim.tools.cli", "sweep", "stiffness", "--workers", "2",
                               "--samples", "1", "--controller", "pd", "--stop-time", "0.5", "--no-progress",
                               "--fmu-dir", str(fmu_dir), "--out", str(out)],
                              capture_output=True, text=True, env=env, timeout=300)
        assert done.returncode == 0, done.stderr
        for word in ("Traceback", "ERROR", "WARNING", "Warning"):
            assert word not in done.stderr, done.stderr
        assert "2 workers" in done.stdout and (out / "sweep.csv").exists()


def test_a_task_that_could_not_run_is_one_line_of_the_summary():
    rows = [{"sample": 0, "controller": "pd", "status": "ok", "cause": ""},
            {"sample": 1, "controller": "composite", "status": "error",
             "cause": "FileNotFoundError: no such file\nsecond line"}]
    info = sw.summary("stiffness", sw.Outcome(rows, 1.0, workers=2), 1.0, 1e-3)
    assert info["errors"] == [{"sample": 1, "controller": "composite", "status": "error",
                               "cause": "FileNotFoundError: no such file\nsecond line"}]
    text = sw.format_summary(info)
    assert "  sample 1 (composite) did not run: FileNotFoundError: no such file" in text.splitlines()
    assert "second line" not in text
    # a sweep without such a task has no such entry (its summary.json unchanged)
    assert "errors" not in sw.summary("stiffness", sw.Outcome(rows[:1], 1.0), 1.0, 1e-3)
