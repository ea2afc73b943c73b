"""Poison samples in a sweep: an FMU that fails, one that segfaults, one that hangs, a worker killed mid-task.

The faults are injected into a copy of our plant FMU (tests/poisonfmus.py),
keyed by a sample's stiffness, so that each poisoned sample misbehaves and the
others run as with the real FMU. Each poisoned row must say what happened,
the others must be the rows of a run without faults, and the sweep must
finish and write its table.
"""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from cosim.experiments import stiffness as st
from cosim.experiments import tasks as tk
from childproc import scratch_env
from poisonfmus import FAULTS_VARIABLE, MARKER_VARIABLE, poisoned_fmus

distributed = pytest.importorskip("distributed")

#: The sweep of every test: PD over five stiffnesses from 100 to 1000 N.m/rad, 0.5 s each.
SWEEP = ["--controller", "pd", "--k-range", "100", "1000", "--samples", "5", "--stop-time", "0.5"]
SAMPLES = st.stiffness_samples(5, controllers=["pd"], k_range=(100.0, 1000.0))
#: Seconds a run may take before it is stopped: far more than a 0.5 s run needs, even on a loaded machine.
TIMEOUT = 30.0


@pytest.fixture(scope="module")
def poisoned(fmu_dir, tmp_path_factory):
    return poisoned_fmus(fmu_dir, tmp_path_factory.mktemp("poisoned"))


def _faults(**by_sample) -> str:
    """The JSON of :data:`FAULTS_VARIABLE` giving sample ``i`` the fault ``by_sample[f"s{i}"]``."""
    return json.dumps({f"K[1]={SAMPLES[int(k[1:])].plant['K[1]']!r}": fault for k, fault in by_sample.items()})


def _sweep(fmus: Path, out: Path, *more, env=None) -> subprocess.CompletedProcess:
    """``flexcosim sweep stiffness`` of :data:`SWEEP`, its temporary files (those of a crashed
    command too) in a folder of its own, removed after it."""
    argv = [sys.executable, "-m", "cosim.tools.cli", "sweep", "stiffness", *SWEEP, "--fmu-dir", str(fmus),
            "--out", str(out), "--no-progress", *more]
    with scratch_env(dict(os.environ, **(env or {}))) as child:
        return subprocess.run(argv, capture_output=True, text=True, timeout=600, env=child)


def _table(out: Path):
    with open(out / "sweep.csv", newline="") as stream:
        return list(csv.DictReader(stream))


def _reference(fmu_dir, ids):
    """The rows of samples ``ids`` run in this process on the real FMUs."""
    return tk.run_sweep([SAMPLES[i] for i in ids], fmu_dir, stop_time=0.5, workers=0, progress=False).rows


def _same_metrics(read, row):
    for name in ("rms_e_1", "max_e_1", "rms_tau_2", "peak_tau_2", "stop_time"):
        assert float(read[name]) == row[name], (read["sample"], name)


@pytest.mark.slow  # a hang costs the timeout, a crash two worker restarts
def test_error_segfault_and_hang_each_get_their_status(poisoned, fmu_dir, tmp_path):
    # a task whose workers die twice is lost (dask's default is four deaths: the same, slower)
    env = {FAULTS_VARIABLE: _faults(s1="error", s2="segfault", s3="hang"),
           "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "1"}
    done = _sweep(poisoned, tmp_path / "out", "--workers", "2", "--task-timeout", f"{TIMEOUT:g}", env=env)
    assert done.returncode == 0, done.stderr
    rows = _table(tmp_path / "out")
    assert [r["status"] for r in rows] == ["ok", "failed", "crashed", "timed out", "ok"], rows
    assert "fmi2Error" in rows[1]["cause"]
    assert "died while running it" in rows[2]["cause"] and "task timeout of 30 s" in rows[3]["cause"]
    for read, row in zip([rows[0], rows[4]], _reference(fmu_dir, [0, 4])):
        _same_metrics(read, row)
    info = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert info["status"] == {"ok": 2, "failed": 1, "crashed": 1, "timed out": 1}
    assert [(e["sample"], e["status"]) for e in info["errors"]] == [(2, "crashed"), (3, "timed out")]
    assert info["busy_time_s"] > 0  # the times of the rows that ran
    # the lost samples say nothing of stability: the boundary is the failed run's
    assert info["stability"][0]["unstable_below"] == SAMPLES[1].plant["K[1]"]
    lines = done.stdout.splitlines()
    assert "  sample 2 (pd) crashed: TaskCrashed: each of the 2 workers that ran it died while running it " \
           "(a crash in native code, such as an FMU's, or a killed process)" in lines
    assert "  sample 3 (pd) timed out: TaskTimedOut: no row within the task timeout of 30 s; the worker " \
           "running it was stopped" in lines


def test_a_worker_killed_mid_task_costs_a_rerun_only(poisoned, fmu_dir, tmp_path, monkeypatch):
    marker = tmp_path / "started"
    marker.touch()
    monkeypatch.setenv(FAULTS_VARIABLE, _faults(s2="mark"))
    monkeypatch.setenv(MARKER_VARIABLE, str(marker))
    killed = []

    def kill_the_first_run():
        # the marked run writes its process id at its first step, then waits there: it is in flight
        while not killed:
            pids = marker.read_text().split()
            if pids:
                os.kill(int(pids[0]), signal.SIGKILL)
                killed.append(int(pids[0]))
            time.sleep(0.05)

    watcher = threading.Thread(target=kill_the_first_run, daemon=True)
    watcher.start()
    result = tk.run_sweep(SAMPLES, poisoned, stop_time=0.5, workers=2, progress=False)
    watcher.join(timeout=1)
    first, second = (int(p) for p in marker.read_text().split())  # started twice, no more
    assert killed == [first] and second != first
    assert result.pids[2] == second  # the row is the second run's
    assert result.reruns == {2: 1}
    assert [r["status"] for r in result.rows] == ["ok"] * 5
    reference = _reference(fmu_dir, range(5))
    for row, expected in zip(result.rows, reference):
        assert {k: v for k, v in row.items() if v == v} == {k: v for k, v in expected.items() if v == v}


def test_in_process_a_segfault_ends_the_command_and_resume_finishes(poisoned, tmp_path):
    out = tmp_path / "out"
    crashed = _sweep(poisoned, out, "--workers", "0", env={FAULTS_VARIABLE: _faults(s2="segfault")})
    assert crashed.returncode == -signal.SIGSEGV
    kept = [json.loads(line) for line in (out / "rows.jsonl").read_text().splitlines()[1:]]
    assert [r["sample"] for r in kept] == [0, 1]  # the rows before the crash are kept
    resumed = _sweep(poisoned, out, "--workers", "0", "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert [r["status"] for r in _table(out)] == ["ok"] * 5


def test_a_task_timeout_needs_workers(poisoned, tmp_path):
    done = _sweep(poisoned, tmp_path / "out", "--workers", "0", "--task-timeout", "5")
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "flexcosim sweep: error: --task-timeout needs workers: a run that hangs cannot be stopped in this process"]
