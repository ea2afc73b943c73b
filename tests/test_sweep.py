"""Parameter sweeps: sampling, divergence handling, determinism and fault tolerance on dask."""
from __future__ import annotations

import csv
import json
import math
import os
import signal

import numpy as np
import pytest

from cosim.experiments import execution as ex
from cosim.experiments import robustness as rb
from cosim.experiments import stiffness as st
from cosim.experiments import sweep as sw
from cosim.experiments import tasks as tk
from cosim.experiments.journal import Journal
from cosim.experiments.tables import write_table
from cosim.tools.cli import main

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def client():
    """A local cluster of two single-threaded worker processes, shared by the module.

    The project's own (:func:`~cosim.experiments.execution.local_cluster`), so that
    dask's scratch space goes when the module is done.
    """
    with ex.local_cluster(2) as cluster, distributed.Client(cluster) as c:
        yield c
        c.run(tk.release_cache)


# ------------------------------------------------------------------ samples
def test_robustness_samples_are_seeded_and_within_20_percent():
    a = rb.robustness_samples(50, seed=7, controllers=["composite", "pd"])
    b = rb.robustness_samples(50, seed=7, controllers=["composite", "pd"])
    c = rb.robustness_samples(50, seed=8, controllers=["composite", "pd"])
    assert a == b and a != c
    assert [s.id for s in a] == list(range(100))
    for s in a:
        for name in rb.ROBUSTNESS_PARAMETERS:
            assert 0.8 * tk.NOMINAL[name] <= s.plant[name] <= 1.2 * tk.NOMINAL[name]
            assert s.values[name] == s.plant[name]
    # both controllers see the same plants, draw by draw
    by_draw = {}
    for s in a:
        by_draw.setdefault(s.values["draw"], []).append(s.plant)
    assert all(p[0] == p[1] for p in by_draw.values())


def test_stiffness_samples_are_a_log_grid_crossed_with_inertias():
    samples = st.stiffness_samples(13, controllers=["composite", "pd"], inertias=[0.005, 0.01])
    assert len(samples) == 13 * 2 * 2
    ks = sorted({s.values["K"] for s in samples})
    np.testing.assert_allclose(ks, np.logspace(1, 3, 13))
    assert ks[0] == pytest.approx(10.0) and ks[-1] == pytest.approx(1000.0)
    s = samples[0]
    assert s.plant == {"K[1]": s.values["K"], "K[2]": s.values["K"], "J[1]": s.values["J"], "J[2]": s.values["J"]}
    with pytest.raises(KeyError):
        st.stiffness_samples(3, controllers=["nonsense"])


def test_stability_boundary_from_rows():
    rows = [{"kind": "stiffness", "controller": "pd", "J": 0.01, "K": k, "status": st}
            for k, st in ((10.0, "diverged"), (20.0, "ok"), (30.0, "diverged"), (40.0, "ok"), (50.0, "ok"))]
    (b,) = st.stability_boundary(rows)
    assert (b["stable_from"], b["unstable_below"], b["stable"]) == (40.0, 30.0, [20.0, 40.0, 50.0])


# ------------------------------------------------------------------- runs
def test_diverging_sample_is_recorded_with_its_time_and_the_sweep_goes_on(fmu_dir):
    # K = 10 N.m/rad is far below what the paper's gains tolerate; K = 100 is nominal
    samples = st.stiffness_samples(k_values=[10.0, 100.0], controllers=["pd"])
    result = tk.run_sweep(samples, fmu_dir, stop_time=4.0, workers=0, progress=False)
    bad, good = result.rows
    assert bad["status"] == "diverged"
    assert 0.0 < bad["diverged_at"] < 4.0
    assert bad["stop_time"] == pytest.approx(bad["diverged_at"])
    assert "left its bound" in bad["cause"]
    # the master that saw the divergence runs the next sample normally
    assert good["status"] == "ok" and good["diverged_at"] is None and good["stop_time"] == 4.0
    assert good["max_e_1"] < 1.0


def _assert_same(a, b):
    assert [r["sample"] for r in a] == [r["sample"] for r in b]
    for x, y in zip(a, b):
        assert x.keys() == y.keys()
        for k in x:
            if isinstance(x[k], float) and math.isnan(x[k]):
                assert isinstance(y[k], float) and math.isnan(y[k]), (x["sample"], k)
            else:
                assert x[k] == y[k], (x["sample"], k, x[k], y[k])


def test_distributed_sweep_equals_serial_metric_for_metric(fmu_dir, client, tmp_path):
    samples = st.stiffness_samples(k_values=[10.0, 100.0], controllers=["composite", "pd"])
    serial = tk.run_sweep(samples, fmu_dir, stop_time=4.0, workers=0, progress=False)
    dist = tk.run_sweep(samples, fmu_dir, stop_time=4.0, client=client, progress=False)
    _assert_same(serial.rows, dist.rows)
    assert [r["status"] for r in dist.rows] == ["diverged", "ok", "diverged", "ok"]
    assert dist.workers == 2 and len(set(dist.pids.values())) == 2  # both workers took part
    # each worker extracted the two FMUs once and keeps one master per controller it ran
    for info in client.run(tk.cache_info).values():
        assert info["folders"] == 2 and 1 <= info["masters"] <= 2
    # the tables are byte for byte the same
    write_table(serial.rows, tmp_path / "serial")
    write_table(dist.rows, tmp_path / "dist")
    assert (tmp_path / "serial" / "sweep.csv").read_bytes() == (tmp_path / "dist" / "sweep.csv").read_bytes()


def test_killed_worker_costs_no_sample(fmu_dir, client):
    samples = rb.robustness_samples(8, seed=11)
    reference = tk.run_sweep(samples, fmu_dir, stop_time=2.0, workers=0, progress=False)
    killed = {}

    def kill_a_busy_worker(row):
        if killed:
            return
        busy = [addr for addr, keys in client.processing().items() if keys]
        assert busy, "no task in flight to lose"
        pid = client.run(os.getpid)[busy[0]]
        os.kill(pid, signal.SIGKILL)
        killed["pid"] = pid

    result = tk.run_sweep(samples, fmu_dir, stop_time=2.0, client=client, progress=False,
                          callback=kill_a_busy_worker)
    assert killed
    assert sorted(r["sample"] for r in result.rows) == [s.id for s in samples]  # all, once each
    _assert_same(reference.rows, result.rows)
    assert all(r["status"] == "ok" for r in result.rows)
    # the scheduler counted the task that the killed worker was running as re-run, once
    assert set(result.reruns) <= {s.id for s in samples} and set(result.reruns.values()) <= {1}
    # the nanny replaced the killed process, and some of the samples were
    # run again on a process that did not exist when the sweep started
    client.wait_for_workers(2, timeout=60)
    assert killed["pid"] not in client.run(os.getpid).values()


def test_own_cluster_leaves_nothing_in_the_temporary_folder(fmu_dir, empty_tempdir):
    """dask's scratch space, with the workers' extracted FMUs, goes with the cluster run_sweep starts."""
    samples = rb.robustness_samples(1, seed=3, controllers=["pd"])
    result = tk.run_sweep(samples, fmu_dir, stop_time=0.5, workers=1, progress=False)
    assert result.workers == 1 and [r["status"] for r in result.rows] == ["ok"]
    assert list(empty_tempdir.iterdir()) == []


# ------------------------------------------------------------------ output
def test_table_round_trips_through_csv(fmu_dir, tmp_path):
    samples = rb.robustness_samples(2, seed=1)
    rows = tk.run_sweep(samples, fmu_dir, stop_time=0.5, workers=0, progress=False).rows
    (path, *_) = write_table(rows, tmp_path)
    with open(path, newline="") as stream:
        back = list(csv.DictReader(stream))
    assert len(back) == 2
    for row, read in zip(rows, back):
        assert float(read["l[1]"]) == row["l[1]"] and float(read["rms_e_1"]) == row["rms_e_1"]
        assert read["status"] == "ok" and read["diverged_at"] == ""


def test_table_as_parquet(fmu_dir, tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    rows = tk.run_sweep(st.stiffness_samples(k_values=[10.0], controllers=["pd"]), fmu_dir,
                        stop_time=4.0, workers=0, progress=False).rows
    paths = write_table(rows, tmp_path)
    assert [p.name for p in paths] == ["sweep.csv", "sweep.parquet"]
    table = pq.read_table(paths[1]).to_pylist()
    assert table[0]["status"] == "diverged" and table[0]["diverged_at"] == rows[0]["diverged_at"]


def test_cli_sweep_writes_table_figures_and_summary(fmu_dir, tmp_path, capsys):
    out = tmp_path / "stiff"
    assert main(["sweep", "stiffness", "--samples", "2", "--k-range", "10", "100", "--workers", "0",
                 "--stop-time", "4", "--fmu-dir", str(fmu_dir), "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "composite, J = 0.01: bounded for K >= 100" in printed
    info = json.loads((out / "summary.json").read_text())
    assert info["samples"] == 4 and info["status"] == {"diverged": 2, "ok": 2}
    assert (out / "sweep.csv").is_file() and (out / "rms_vs_K.png").stat().st_size > 0

    out = tmp_path / "mc"
    assert main(["sweep", "robustness", "--samples", "3", "--seed", "2", "--workers", "0", "--stop-time", "1",
                 "--fmu-dir", str(fmu_dir), "--out", str(out), "--no-progress"]) == 0
    assert "composite joint 1: RMS |e|" in capsys.readouterr().out
    assert (out / "histograms.png").stat().st_size > 0
    with open(out / "sweep.csv", newline="") as stream:
        assert [r["sample"] for r in csv.DictReader(stream)] == ["0", "1", "2"]


def test_an_interrupted_sweep_resumes_with_the_rows_it_had(fmu_dir, tmp_path):
    # K = 10 diverges within the horizon: a NaN metric must survive the JSON round trip
    kw = dict(samples=3, controllers=["pd"], k_range=(10.0, 100.0), stop_time=2.0, workers=0, progress=False)
    whole = tmp_path / "whole"
    sw.sweep("stiffness", whole, fmu_dir, **kw)
    lines = (whole / "rows.jsonl").read_text().splitlines()
    assert len(lines) == 4  # the sweep's header, then a row per sample
    cut = tmp_path / "cut"
    cut.mkdir()
    # two rows written, the third cut off mid-line when the sweep was killed
    (cut / "rows.jsonl").write_text("\n".join(lines[:3]) + "\n" + lines[3][:40])
    info = sw.sweep("stiffness", cut, fmu_dir, resume=True, **kw)
    assert info["resumed"] == 2 and info["samples"] == 3
    with open(whole / "sweep.csv") as a, open(cut / "sweep.csv") as b:
        assert a.read() == b.read()
    # a row of another sweep (different K values) is not taken for this one's
    other = Journal(whole / "rows.jsonl", tk.sample_key).rows(st.stiffness_samples(3, controllers=["pd"],
                                                                                  k_range=(20.0, 100.0)))
    assert sorted(other) == [2]  # only K = 100 is common to both grids
    # nor are the rows of another horizon
    assert sw.sweep("stiffness", cut, fmu_dir, resume=True, **{**kw, "stop_time": 1.0})["resumed"] == 0


# ------------------------------------------------------------------ the task layer
class _Task:
    def __init__(self, key):
        self.key = key

    def owns(self, row):
        return row.get("task") == self.key


def _square(task, offset):
    return {"task": task.key, "value": task.key ** 2 + offset, "metric": math.nan}


def test_tasks_run_in_this_process_in_their_order_and_keys_must_be_unique():
    seen = []
    done = ex.run_tasks(_square, [_Task(3), _Task(1), _Task(2)], (10,), workers=0, progress=False,
                        callback=seen.append, teardown=lambda: seen.append("teardown"))
    assert [r["value"] for r in done.rows] == [19, 11, 14] and done.workers == 0
    assert seen[-1] == "teardown" and [r["task"] for r in seen[:-1]] == [3, 1, 2]
    assert set(done.task_times) == {1, 2, 3} and set(done.pids.values()) == {os.getpid()}
    with pytest.raises(ValueError, match="unique"):
        ex.run_tasks(_square, [_Task(1), _Task(1)], (0,), workers=0, progress=False)


def test_the_journal_resumes_only_its_own_rows_and_restores_nan(tmp_path):
    journal = Journal(tmp_path / "rows.jsonl", lambda row: row.get("task"))
    header = {"study": "squares", "step": 0.001}
    with journal.writer(header) as keep:
        for key in (1, 2):
            keep(_square(_Task(key), 0))
    text = (tmp_path / "rows.jsonl").read_text()
    assert "NaN" not in text and text.splitlines()[0] == json.dumps(header)
    # a line cut by a kill is skipped; a row of a task not asked for is not returned
    (tmp_path / "rows.jsonl").write_text(text + '{"task": 3, "va')
    rows = journal.rows([_Task(2), _Task(3)], header)
    assert list(rows) == [2] and rows[2]["value"] == 4 and math.isnan(rows[2]["metric"])
    # another study's journal (another header) contributes nothing
    assert journal.rows([_Task(2)], {**header, "step": 0.002}) == {}
    with journal.writer(append=True) as keep:
        keep(_square(_Task(5), 0))
    assert list(journal.rows([_Task(1), _Task(5)], header)) == [1, 5]


def test_sweep_refuses_an_unknown_option_and_other_kinds_options(fmu_dir, tmp_path):
    with pytest.raises(TypeError, match="sampels"):
        sw.sweep("stiffness", tmp_path, fmu_dir, sampels=3, workers=0, progress=False)
    with pytest.raises(ValueError, match="--inertia"):
        sw.sweep("robustness", tmp_path, fmu_dir, inertias=[0.02], workers=0, progress=False)
    with pytest.raises(ValueError, match="for a robot"):
        sw.sweep("payload", tmp_path, fmu_dir, workers=0, progress=False)
    with pytest.raises(ValueError, match="unknown sweep kind"):
        sw.sweep("mass", tmp_path, fmu_dir)
