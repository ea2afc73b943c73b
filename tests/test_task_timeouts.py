"""``--task-timeout`` beyond ``flexcosim sweep``: the learning curves and the long-run study on dask workers.

* ``slow``: ``flexcosim learn`` on two workers, one run of which hangs (a copy of the plant FMU
  whose doStep never returns on the soft arm, tests/poisonfmus.py): its row says ``timed out``,
  the other run's is the run's own, the command writes its tables and exits 0.
* ``slow``: a case of the long-run study (``longrun --engine inprocess``: one dask task per run)
  still going at its timeout is stopped; its row, in the journal too, says ``timed out``, and the
  ranking counts its configuration as not bounded.
* a task whose worker's event loop is busy when its timeout comes (so that nothing that loop
  would send goes out before the process ends) is still ``timed out``, not ``crashed``: the
  watchdog's word reaches the scheduler on a connection of its own before the worker exits.
* ``--task-timeout`` without workers, or not a positive number: one line, exit 2.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from childproc import scratch_env
from poisonfmus import FAULTS_VARIABLE, poisoned_fmus

ROOT = Path(__file__).resolve().parents[1]
#: Seconds a run may take: far more than a 20 s PD run at a 2 ms step needs, even on a loaded machine.
TIMEOUT = 30.0
#: Two runs of one period: the stiff arm (K = 300) and the soft one (K = 30), whose run hangs.
LEARN = ["stiff", "soft", "--controller", "pd", "--periods", "1", "--step", "0.002", "--no-progress"]


def _learn(*args, env=None) -> subprocess.CompletedProcess:
    argv = [sys.executable, "-m", "cosim.tools.cli", "learn", *map(str, args)]
    with scratch_env(dict(os.environ, PYTHONPATH=str(ROOT), **(env or {}))) as child:
        return subprocess.run(argv, capture_output=True, text=True, timeout=600, env=child)


@pytest.mark.slow  # the hanging run costs the timeout
@pytest.mark.timeout(900)
def test_learn_stops_a_run_past_the_task_timeout(fmu_dir, tmp_path):
    pytest.importorskip("distributed")
    poisoned = poisoned_fmus(fmu_dir, tmp_path / "poisoned")
    out = tmp_path / "out"
    done = _learn(*LEARN, "--workers", 2, "--task-timeout", f"{TIMEOUT:g}", "--fmu-dir", poisoned, "--out", out,
                  env={FAULTS_VARIABLE: json.dumps({"K[1]=30.0": "hang"})})
    assert done.returncode == 0, done.stderr[-3000:]
    runs = {r["scenario"]: r for r in json.loads((out / "learning.json").read_text())["runs"]}
    assert runs["stiff"]["status"] == "ok" and len(runs["stiff"]["period_rows"]) == 1
    assert runs["soft"]["status"] == "timed out"
    assert runs["soft"]["cause"] == (f"TaskTimedOut: no row within the task timeout of {TIMEOUT:g} s; the worker "
                                     f"running it was stopped")
    assert "| soft | pd | - | - | - | - | - / - | - | timed out |" in done.stdout.splitlines()
    # the run that finished is the run of the real FMUs, to the bit
    alone = _learn("stiff", *LEARN[2:], "--workers", 0, "--engine", "fmu", "--fmu-dir", fmu_dir,
                   "--out", tmp_path / "alone")
    assert alone.returncode == 0, alone.stderr[-3000:]
    reference = json.loads((tmp_path / "alone" / "learning.json").read_text())["runs"][0]
    assert runs["stiff"]["period_rows"] == reference["period_rows"]


@pytest.mark.parametrize("given, message", [
    (["--workers", "0", "--task-timeout", "5"],
     "--task-timeout needs workers: a run that hangs cannot be stopped in this process"),
    (["--workers", "2", "--task-timeout", "0"], "--task-timeout 0: must be > 0 seconds"),
])
def test_learn_refuses_a_task_timeout_it_cannot_keep(tmp_path, given, message):
    done = _learn(*LEARN, *given, "--fmu-dir", tmp_path / "fmus", "--out", tmp_path / "out")
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [f"flexcosim learn: error: {message}"]
    assert not (tmp_path / "out").exists()


@pytest.mark.slow  # a worker stopped at the timeout, and the study's 1000 s run
@pytest.mark.timeout(900)
def test_a_long_run_past_the_task_timeout_is_timed_out(tmp_path):
    """One case of the long-run study, far longer than its timeout: its row says so, in the journal too."""
    pytest.importorskip("distributed")
    from cosim.experiments import longrun as lr
    from cosim.experiments.journal import Journal

    [case] = lr.DEFAULT_PLAN.member_cases(lr.DEFAULT_PLAN.members()[0], [])  # PD on the first member
    rows_file = tmp_path / "rows.jsonl"
    [row] = lr.run_cases([case], rows_file, workers=1, progress=False, task_timeout=3.0)
    assert row["status"] == "timed out" and row["windows"] == [] and row["diverged_at"] is None
    assert row["cause"] == "TaskTimedOut: no row within the task timeout of 3 s; the worker running it was stopped"
    assert Journal(rows_file, lr.case_key).rows([case]) == {case.key: row}
    # a configuration with such a row is not bounded, and the ranking says why
    [ranked] = lr.rank([{**row, "config": "some-law"}])
    assert not ranked["bounded"] and ranked["diverged"] == [f"{case.reference} / {case.plant} timed out"]


@dataclass(frozen=True)
class _Task:
    key: str


def _past_a_busy_loop(task):
    """Keep this worker's event loop busy for a minute, then never return (as a hung run)."""
    from distributed import get_worker

    get_worker().loop.add_callback(time.sleep, 60)
    while True:
        time.sleep(0.01)


def _lost(task, error):
    return {"key": task.key, "status": error.status, "cause": f"{type(error).__name__}: {error}"}


@pytest.mark.timeout(300)
def test_a_timeout_is_told_while_the_workers_loop_is_busy():
    """The watchdog's word does not wait for the worker's event loop: one timeout, no re-runs to a crash."""
    pytest.importorskip("distributed")
    from cosim.experiments.execution import run_tasks

    done = run_tasks(_past_a_busy_loop, [_Task("busy")], workers=1, progress=False, retries=0, lost=_lost,
                     task_timeout=2.0)
    assert done.rows == [{"key": "busy", "status": "timed out", "cause": "TaskTimedOut: no row within the task "
                          "timeout of 2 s; the worker running it was stopped"}]
    assert done.pids == {"busy": -1}


def test_longrun_refuses_a_task_timeout_without_workers(tmp_path):
    argv = [sys.executable, "-m", "cosim.tools.cli", "longrun", "--workers", "0", "--task-timeout", "60",
            "--out", str(tmp_path / "out"), "--no-progress"]
    with scratch_env(dict(os.environ, PYTHONPATH=str(ROOT))) as env:
        done = subprocess.run(argv, capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "flexcosim longrun: error: --task-timeout needs workers: a run that hangs cannot be stopped in this process"]
    assert not (tmp_path / "out").exists()
