"""A study's journal survives a stop at any byte, and resuming gives the uninterrupted table.

The journal is cut at every byte offset (what a kill while writing leaves), a real process
writing large rows is killed, and ``flexcosim sweep`` and the long-run study are stopped by
SIGINT, SIGTERM and SIGKILL (each started in a session of its own, as a terminal or a batch
system starts a job) after some rows, then resumed: the tables equal the uninterrupted ones
byte for byte.
"""
from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cosim.experiments.journal import Journal
from cosim.tools.cli import main

ROOT = Path(__file__).resolve().parents[1]


class _Task:
    def __init__(self, key):
        self.key = key

    def owns(self, row):
        return row.get("task") == self.key


def _row(key):
    return {"task": key, "value": key / 7.0, "metric": math.nan if key % 2 else 1e-300 * key, "note": "a\nb"}


def _journal(path, notes):
    return Journal(path, lambda row: row.get("task"), note=notes.append)


HEADER = {"study": "faults", "step": 0.001}


def test_a_journal_cut_at_any_byte_keeps_its_whole_rows_and_glues_nothing(tmp_path):
    path = tmp_path / "rows.jsonl"
    with _journal(path, []).writer(HEADER) as keep:
        for key in range(3):
            keep(_row(key))
    whole = path.read_bytes()
    ends = [i + 1 for i, b in enumerate(whole) if b == ord("\n")]
    tasks = [_Task(k) for k in range(5)]
    for cut in range(len(whole) + 1):
        path.write_bytes(whole[:cut])
        notes = []
        journal = _journal(path, notes)
        # lines that end before the cut, and one cut just before its newline: a whole object
        whole_but_newline = any(cut == e - 1 for e in ends)
        lines = sum(1 for e in ends if e <= cut) + whole_but_newline
        got = journal.rows(tasks, HEADER)
        assert sorted(got) == list(range(max(0, lines - 1))), cut
        cut_line = cut > 0 and cut not in ends and not whole_but_newline
        assert len(notes) == int(cut_line) and (not notes or "dropped its last line" in notes[0]), (cut, notes)
        with journal.writer(append=True) as keep:
            keep(_row(4))
        assert len(notes) == int(cut_line)                  # said once, by the reader
        text = path.read_bytes()
        assert text.endswith(b"\n")
        parsed = [json.loads(item) for item in text.splitlines()]  # every line is whole
        if lines == 0:
            assert parsed == [json.loads(json.dumps(_row(4)).replace("NaN", "null"))]
            continue
        assert sorted(journal.rows(tasks, HEADER)) == list(range(lines - 1)) + [4], cut


def test_a_fresh_start_replaces_the_journal_whole_or_not_at_all(tmp_path):
    path = tmp_path / "rows.jsonl"
    journal = _journal(path, [])
    with journal.writer(HEADER) as keep:
        for key in range(3):
            keep(_row(key))
    before = path.read_bytes()
    resumed = list(journal.rows([_Task(k) for k in range(3)], HEADER).values())

    def interrupted():
        yield resumed[0]
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        with journal.writer(HEADER, interrupted()):
            pass
    # the rewrite was interrupted: the old journal is there, and no part of the new one
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["rows.jsonl"]
    with journal.writer(HEADER, resumed[:2]):
        pass
    assert path.read_bytes() == before[:before.index(b'{"task": 2')]
    with pytest.raises(ValueError, match="afresh"):
        with journal.writer(HEADER, append=True):
            pass


_WRITER = """
import sys
from cosim.experiments.journal import Journal
journal = Journal(sys.argv[1], lambda row: row.get("task"))
with journal.writer(append=True) as keep:
    for key in range(10 ** 6):
        keep({"task": key, "pad": "x" * (1 << 22)})
"""


def test_a_process_killed_while_writing_large_rows_leaves_whole_rows(tmp_path):
    """SIGKILL to a process appending rows of 4 MB: a write can be cut anywhere in a row."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for attempt in range(2):
        path = tmp_path / f"rows{attempt}.jsonl"
        child = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], env=env, start_new_session=True)
        while child.poll() is None and (not path.exists() or path.stat().st_size < (attempt + 1) * 3 << 22):
            time.sleep(0.001)
        os.kill(child.pid, signal.SIGKILL)
        assert child.wait() == -signal.SIGKILL
        data = path.read_bytes()
        whole = data.count(b"\n")
        notes = []
        journal = _journal(path, notes)
        rows = journal.rows([_Task(k) for k in range(whole + 2)])
        assert sorted(rows) == list(range(whole)) or sorted(rows) == list(range(whole + 1))
        assert len(notes) == int(len(rows) == whole and not data.endswith(b"\n"))
        with journal.writer(append=True) as keep:
            keep({"task": "after"})
        lines = path.read_bytes().splitlines()
        assert [json.loads(item)["task"] for item in lines] == list(range(len(rows))) + ["after"]


# ----------------------------------------------------------------- real commands, stopped and resumed
def _stop_after(cmd, journal: Path, rows: int, sig, env, delay: float = 0.0) -> int:
    """Start ``cmd`` in a session of its own, send ``sig`` ``delay`` seconds after ``journal`` holds
    ``rows`` lines (in the middle of a task); its exit status."""
    child = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True)
    while child.poll() is None:
        if journal.exists() and journal.read_bytes().count(b"\n") >= rows:
            time.sleep(delay)
            os.kill(child.pid, sig)
            break
        time.sleep(0.005)
    _, err = child.communicate()
    assert child.returncode != 0, f"{cmd} finished before it was stopped: {err}"
    return child.returncode


def _env(tmp_path):
    # what a killed process cannot remove (its FMUs' unpacked folders) stays here, not in the session's
    folder = tmp_path / "tmp"
    folder.mkdir(exist_ok=True)
    return dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(folder))


_SWEEP = ["sweep", "stiffness", "--samples", "6", "--controller", "pd", "--stop-time", "1", "--no-progress"]


@pytest.fixture(scope="module")
def whole_sweep(fmu_dir, tmp_path_factory):
    """The folder of the sweep run without a stop."""
    out = tmp_path_factory.mktemp("whole")
    assert main(_SWEEP + ["--fmu-dir", str(fmu_dir), "--workers", "0", "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize("sig, rows, workers, status", [
    # on a local cluster: Ctrl-C to the command itself, which stops its workers
    pytest.param(signal.SIGINT, 3, "1", (130,), marks=pytest.mark.slow, id="SIGINT"),
    pytest.param(signal.SIGTERM, 2, "0", (-signal.SIGTERM, 143), marks=pytest.mark.slow, id="SIGTERM"),
    pytest.param(signal.SIGKILL, 4, "0", (-signal.SIGKILL,), id="SIGKILL"),
])
def test_a_sweep_stopped_by_a_signal_resumes_to_the_same_table(fmu_dir, whole_sweep, tmp_path, sig, rows, workers,
                                                              status):
    args, whole = _SWEEP + ["--fmu-dir", str(fmu_dir)], whole_sweep
    cut = tmp_path / "cut"
    cut.mkdir()
    # a summary left by an earlier sweep must not stand beside the rows of a sweep that was stopped
    (cut / "summary.json").write_bytes((whole / "summary.json").read_bytes())
    cmd = [sys.executable, "-m", "cosim.tools.cli", *args, "--workers", workers, "--out", str(cut)]
    seed = random.randrange(1 << 30)
    delay = random.Random(seed).uniform(0.0, 0.3)  # a task takes about 0.4 s: at a moment within one
    print(f"seed {seed}: {sig.name} {delay:.3f} s after row {rows - 1}")
    assert _stop_after(cmd, cut / "rows.jsonl", rows, sig, _env(tmp_path), delay) in status
    # what it kept is the uninterrupted run's rows, whole
    kept = (cut / "rows.jsonl").read_bytes().splitlines(keepends=True)
    reference = (whole / "rows.jsonl").read_bytes().splitlines(keepends=True)
    assert len(kept) >= rows and not (cut / "sweep.csv").exists() and not (cut / "summary.json").exists()
    assert kept[0] == reference[0] and set(kept) <= set(reference)
    assert main(args + ["--workers", "0", "--out", str(cut), "--resume"]) == 0
    assert json.loads((cut / "summary.json").read_text())["resumed"] == len(kept) - 1
    assert (cut / "sweep.csv").read_bytes() == (whole / "sweep.csv").read_bytes()
    assert sorted((cut / "rows.jsonl").read_bytes().splitlines()) == sorted(line.rstrip(b"\n") for line in reference)


#: A long-run study small enough for a test: 6 runs of 2 s (two periods of the reference each).
_PLAN = ("lr.StudyPlan(configs={'proj': {'M0': 5.0, 'M1': 3.0}, 'emod': {}}, "
         "references=['sine:A=0.1,0.1;omega=6.283185307179586'], plants=['nominal'], "
         "heldout_references=['sine:A=0.05,0.05;omega=6.283185307179586'], heldout_plants=['heavy'], "
         "horizon=2.0, finalists=1, claim_plants=())")
_STUDY = f"""
import sys
from cosim.experiments import longrun as lr
lr.study(sys.argv[1], {_PLAN}, workers=0, progress=False)
"""
_TABLES = ("ranking.md", "members.md", "heldout.md", "claims.md")


def _longrun_rows(folder: Path):
    """The study's rows by key, without their wall times (the only column a rerun changes)."""
    rows = [json.loads(item) for item in (folder / "rows.jsonl").read_text().splitlines()]
    return {r["key"]: {k: v for k, v in r.items() if k != "wall_time_s"} for r in rows}


@pytest.fixture(scope="module")
def whole_study(tmp_path_factory):
    """The folder of the study run without a stop."""
    from cosim.experiments import longrun as lr

    out = tmp_path_factory.mktemp("whole-study")
    lr.study(out, eval(_PLAN), workers=0, progress=False)
    return out


@pytest.mark.parametrize("sig, rows", [pytest.param(signal.SIGINT, 2, marks=pytest.mark.slow, id="SIGINT"),
                                       pytest.param(signal.SIGKILL, 3, id="SIGKILL")])
def test_a_long_run_study_stopped_by_a_signal_resumes_to_the_same_tables(whole_study, tmp_path, sig, rows):
    whole = whole_study
    cut = tmp_path / "cut"
    cmd = [sys.executable, "-c", _STUDY, str(cut)]
    _stop_after(cmd, cut / "rows.jsonl", rows, sig, _env(tmp_path))
    assert not (cut / "ranking.md").exists()
    done = _longrun_rows(cut)
    assert len(done) >= rows and all(done[k] == v for k, v in _longrun_rows(whole).items() if k in done)
    # run again in the same folder: it resumes
    assert subprocess.run(cmd, env=_env(tmp_path)).returncode == 0
    for name in _TABLES:
        assert (cut / name).read_bytes() == (whole / name).read_bytes(), name
    assert _longrun_rows(cut) == _longrun_rows(whole)


@pytest.mark.slow
def test_the_longrun_command_stopped_at_a_random_row_resumes_to_the_same_tables(tmp_path):
    """``flexcosim longrun`` at 20 s per run (one window), SIGTERM after a random number of rows."""
    seed = random.randrange(1 << 30)
    rows = random.Random(seed).randint(1, 40)
    print(f"seed {seed}: SIGTERM after {rows} rows")
    args = [sys.executable, "-m", "cosim.tools.cli", "longrun", "--horizon", "20", "--workers", "0",
            "--finalists", "1", "--no-progress"]
    env = _env(tmp_path)
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    assert subprocess.run(args + ["--out", str(whole)], env=env, stdout=subprocess.DEVNULL).returncode == 0
    assert _stop_after(args + ["--out", str(cut)], cut / "rows.jsonl", rows, signal.SIGTERM, env) in (
        -signal.SIGTERM, 143)
    assert not (cut / "summary.json").exists()
    assert subprocess.run(args + ["--out", str(cut)], env=env, stdout=subprocess.DEVNULL).returncode == 0
    for name in _TABLES:
        assert (cut / name).read_bytes() == (whole / name).read_bytes(), name
    assert _longrun_rows(cut) == _longrun_rows(whole)
