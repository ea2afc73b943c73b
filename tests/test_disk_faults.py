"""A full disk or a folder made read-only while results are written: one line, exit status 1, no half file.

The faults are real: each command runs in a mount namespace of its own (``unshare -m``, as
root) on a small ``tmpfs`` that fills up, or under a folder bind-mounted read-only over itself
while the command runs (root writes through permission bits, not through a read-only mount).
What the command left is copied out before the namespace, and its mounts, go away.
"""
from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from cosim.fmi.atomic import replaced, write_text
from cosim.tools.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _namespaces() -> bool:
    if os.geteuid() != 0:
        return False
    try:
        return subprocess.run(["unshare", "-m", "true"], capture_output=True).returncode == 0
    except OSError:
        return False


needs_mounts = pytest.mark.skipif(not _namespaces(), reason="needs root and unshare -m (mount namespaces)")


def _run(script: str, tmp_path: Path) -> None:
    """Run the bash ``script`` in a mount namespace of its own; ``$FC`` is the command line."""
    temp = tmp_path / "tmp"  # the commands' own temporary files, never on the disk under test
    temp.mkdir(exist_ok=True)
    fc = f"{shlex.quote(sys.executable)} -m cosim.tools.cli"
    env = dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(temp), FC=fc)
    done = subprocess.run(["unshare", "-m", "--propagation", "private", "bash", "-uo", "pipefail", "-c", script],
                          env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr


def _error(folder: Path) -> str:
    """The command's stderr, which must be one line."""
    lines = (folder / "err").read_text().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def _no_parts(folder: Path) -> None:
    left = [p.name for p in folder.rglob("*.part")]
    assert not left, left


def test_a_replaced_file_is_the_old_one_or_the_whole_new_one(tmp_path):
    path = write_text(tmp_path / "metrics.json", "old")
    with pytest.raises(ZeroDivisionError):
        with replaced(path) as stream:
            stream.write("new, half")
            1 / 0
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["metrics.json"]
    with pytest.raises(FileNotFoundError) as caught:
        write_text(tmp_path / "none" / "x.csv", "")
    assert caught.value.filename == str(tmp_path / "none" / "x.csv") and caught.value.strerror
    os.umask(old := os.umask(0o022))
    assert (path.stat().st_mode & 0o777) == 0o666 & ~old


@needs_mounts
def test_a_run_on_a_full_disk_says_which_file_and_leaves_no_part_of_it(fmu_dir, tmp_path):
    disk, log = tmp_path / "disk", tmp_path / "log"
    disk.mkdir()
    log.mkdir()
    _run(f"""
mount -t tmpfs -o size=128k tmpfs {disk}
$FC run nominal --controller pd --stop-time 2 --fmu-dir {fmu_dir} --out {disk}/run --no-progress \
    >{log}/out 2>{log}/err
echo $? >{log}/rc
cp -a {disk}/. {log}/after
""", tmp_path)
    assert (log / "rc").read_text().strip() == "1"
    assert _error(log) == f"flexcosim run: error: {disk}/run/results.csv: No space left on device"
    assert not (log / "after" / "run" / "results.csv").exists()
    _no_parts(log / "after")


# nine rows take two pages of the journal: a disk filled after the second row has room for the
# rest of the first page only, and the journal itself meets the full disk
_SWEEP = ["sweep", "stiffness", "--samples", "9", "--controller", "pd", "--stop-time", "1", "--no-progress",
          "--workers", "0"]


@pytest.fixture(scope="module")
def whole_sweep(fmu_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("whole")
    assert main(_SWEEP + ["--fmu-dir", str(fmu_dir), "--out", str(out)]) == 0
    return out


def _stopped_sweep(fault: str, undo: str, out: Path, log: Path, fmu_dir: Path) -> str:
    """A script: the sweep into ``out``, ``fault`` once its journal has two rows, its remains copied
    to ``log/after``, ``undo``, the sweep resumed (copied to ``log/resumed``)."""
    sweep = f"$FC {' '.join(_SWEEP)} --fmu-dir {fmu_dir} --out {out}"
    return f"""
{sweep} >{log}/out 2>{log}/err &
pid=$!
while kill -0 $pid 2>/dev/null && [ "$(cat {out}/rows.jsonl 2>/dev/null | wc -l)" -lt 3 ]; do sleep 0.01; done
{fault}
wait $pid
echo $? >{log}/rc
cp -a {out} {log}/after
{undo}
{sweep} --resume >{log}/out2 2>{log}/err2
echo $? >{log}/rc2
cp -a {out} {log}/resumed
"""


def _check_sweep(log: Path, out: Path, whole: Path, reason: str, file: str = r"[\w.]+") -> None:
    assert (log / "rc").read_text().strip() == "1"
    line = _error(log)
    assert re.fullmatch(rf"flexcosim sweep: error: {re.escape(str(out))}/{file}: {reason}", line), line
    after = log / "after"
    _no_parts(after)
    # the journal holds whole rows only, each of them one of the uninterrupted run's
    kept = (after / "rows.jsonl").read_bytes()
    assert kept.endswith(b"\n") and set(kept.splitlines()) <= set((whole / "rows.jsonl").read_bytes().splitlines())
    assert not (after / "summary.json").exists()
    assert (log / "rc2").read_text().strip() == "0", (log / "err2").read_text()
    resumed = log / "resumed"
    assert json.loads((resumed / "summary.json").read_text())["resumed"] == len(kept.splitlines()) - 1
    assert (resumed / "sweep.csv").read_bytes() == (whole / "sweep.csv").read_bytes()


@needs_mounts
def test_a_sweep_whose_disk_fills_up_stops_with_whole_rows_and_resumes(fmu_dir, whole_sweep, tmp_path):
    disk, log = tmp_path / "disk", tmp_path / "log"
    disk.mkdir()
    log.mkdir()
    out = disk / "sweep"
    script = _stopped_sweep(f"dd if=/dev/zero of={disk}/filler bs=4k 2>/dev/null", f"rm {disk}/filler", out, log,
                            fmu_dir)
    _run(f"mount -t tmpfs -o size=2m tmpfs {disk}\n" + script, tmp_path)
    _check_sweep(log, out, whole_sweep, "No space left on device", r"rows\.jsonl")


@needs_mounts
@pytest.mark.slow
def test_a_sweep_whose_folder_is_made_read_only_stops_with_whole_rows_and_resumes(fmu_dir, whole_sweep,
                                                                                   tmp_path):
    log, out = tmp_path / "log", tmp_path / "sweep"
    log.mkdir()
    # a read-only mount over the folder: what the sweep opens from now on is read-only
    script = _stopped_sweep(f"mount --bind {out} {out} && mount -o remount,bind,ro {out}", f"umount {out}", out,
                            log, fmu_dir)
    _run(script, tmp_path)
    _check_sweep(log, out, whole_sweep, "Read-only file system")


@needs_mounts
def test_a_build_on_a_full_disk_says_which_file_and_leaves_only_whole_fmus(tmp_path):
    disk, log = tmp_path / "disk", tmp_path / "log"
    disk.mkdir()
    log.mkdir()
    _run(f"""
mount -t tmpfs -o size=700k tmpfs {disk}
$FC build --out {disk}/fmus >{log}/out 2>{log}/err
echo $? >{log}/rc
cp -a {disk}/. {log}/after
""", tmp_path)
    assert (log / "rc").read_text().strip() == "1"
    line = _error(log)
    assert re.fullmatch(rf"flexcosim build: error: {re.escape(str(disk))}/fmus/\w+\.fmu: No space left on device",
                        line), line
    _no_parts(log / "after")
    built = list((log / "after" / "fmus").glob("*.fmu"))
    assert built  # the disk held some, and each of those is whole
    for fmu in built:
        with zipfile.ZipFile(fmu) as z:
            assert z.testzip() is None and "modelDescription.xml" in z.namelist()
