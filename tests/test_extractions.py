"""The process's shared extractions of FMU files (:func:`cosim.engine.fmufile.acquire_extraction`).

* Users of one file share one folder; the last release removes it, and the file used again is
  unpacked under the same name (what keeps a Python FMU's core library from being loaded anew).
* A changed file (rewritten, or replaced by another) is unpacked afresh, into another folder.
* Threads acquiring the same file at once get one folder, counted once per call.
* A process that exits with extractions still held removes them (a real child process).

The 200 masters made from ``.fmu`` files in constant memory are in ``test_resources.py`` (slow).
"""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import zipfile
from pathlib import Path

import pytest

from cosim.engine import fmufile

ROOT = Path(__file__).resolve().parents[1]


def _fmu(path: Path, guid: str) -> Path:
    """A minimal archive that the extraction accepts: a modelDescription naming ``guid``."""
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("modelDescription.xml", f'<fmiModelDescription fmiVersion="2.0" guid="{guid}"/>')
        archive.writestr("resources/data.txt", guid * 100)
    return path


def _guid(folder: str) -> str:
    text = (Path(folder) / "modelDescription.xml").read_text()
    return text.split('guid="', 1)[1].split('"', 1)[0]


def _in_threads(work, n: int) -> list:
    """Run ``work()`` in ``n`` threads at once; what each raised, as text."""
    errors = []

    def run():
        try:
            work()
        except BaseException as exc:  # returned, for the test's assertion
            errors.append(repr(exc))

    threads = [threading.Thread(target=run) for _ in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return errors


def test_users_share_a_folder_that_the_last_release_removes(tmp_path, empty_tempdir):
    path = _fmu(tmp_path / "a.fmu", "one")
    first = fmufile.acquire_extraction(path)
    second = fmufile.acquire_extraction(path)
    assert first == second and _guid(first) == "one"
    assert Path(first).parent == empty_tempdir and f"_{os.getpid()}_" in Path(first).name
    assert fmufile.shared_extractions() == {first: 2}
    fmufile.release_extraction(first)
    assert Path(first).is_dir()
    fmufile.release_extraction(first)
    assert not Path(first).exists() and fmufile.shared_extractions() == {}
    # the same file again: the same name (a library already loaded from it is found by its path)
    again = fmufile.acquire_extraction(path)
    assert again == first and _guid(again) == "one"
    fmufile.release_extraction(again)
    assert list(empty_tempdir.iterdir()) == []


def test_a_changed_file_is_unpacked_afresh(tmp_path, empty_tempdir):
    path = _fmu(tmp_path / "a.fmu", "one")
    old = fmufile.acquire_extraction(path)
    # rewritten in place (another size and modification time), while the old extraction is in use
    _fmu(path, "two-two")
    new = fmufile.acquire_extraction(path)
    assert new != old and _guid(new) == "two-two" and _guid(old) == "one"
    # replaced by another file of the same size (another inode)
    other = _fmu(tmp_path / "b.fmu", "six-six")
    os.replace(other, path)
    newest = fmufile.acquire_extraction(path)
    assert newest not in (old, new) and _guid(newest) == "six-six"
    for folder in (old, new, newest):
        fmufile.release_extraction(folder)
    assert list(empty_tempdir.iterdir()) == [] and fmufile.shared_extractions() == {}


def test_threads_acquiring_at_once_get_one_folder(tmp_path, empty_tempdir):
    path = _fmu(tmp_path / "a.fmu", "threads")
    start = threading.Barrier(8)
    got = []

    def acquire():
        start.wait()
        got.append(fmufile.acquire_extraction(path))

    errors = _in_threads(acquire, 8)
    assert errors == [] and len(set(got)) == 1
    assert fmufile.shared_extractions() == {got[0]: 8}
    for folder in got:
        fmufile.release_extraction(folder)
    assert list(empty_tempdir.iterdir()) == []


def test_a_bad_file_leaves_nothing(tmp_path, empty_tempdir):
    bad = tmp_path / "bad.fmu"
    bad.write_text("not a zip\n")
    with pytest.raises(fmufile.UnsupportedFMUError, match="bad.fmu .component plant. is not an FMU"):
        fmufile.acquire_extraction(bad, "plant")
    assert list(empty_tempdir.iterdir()) == [] and fmufile.shared_extractions() == {}


_HOLD = """
import sys
from cosim.engine import fmufile
folder = fmufile.acquire_extraction(sys.argv[1])
fmufile.acquire_extraction(sys.argv[1])
import os
print(folder, os.path.isdir(folder), flush=True)
"""


def test_a_process_removes_the_extractions_it_still_holds_at_exit(tmp_path):
    path = _fmu(tmp_path / "a.fmu", "held")
    temp = tmp_path / "tmp"
    temp.mkdir()
    env = dict(os.environ, TMPDIR=str(temp), PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", _HOLD, str(path)], env=env, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    folder, existed = proc.stdout.split()
    folder = Path(folder)
    # it was made in the child's temporary folder, and is gone with the child
    assert existed == "True" and folder.parent == temp and folder.name.startswith("flexcosim_fmu_")
    assert not folder.exists() and list(temp.iterdir()) == []


def test_threads_releasing_and_acquiring_at_once_keep_a_whole_folder(tmp_path, empty_tempdir):
    # the last release of one thread and the next acquisition of another, over and over: every
    # acquisition must find the archive's files in the folder it gets
    path = _fmu(tmp_path / "a.fmu", "churn")

    def churn():
        for _ in range(100):
            folder = fmufile.acquire_extraction(path)
            assert _guid(folder) == "churn" and (Path(folder) / "resources" / "data.txt").is_file(), folder
            fmufile.release_extraction(folder)

    assert _in_threads(churn, 4) == []
    assert list(empty_tempdir.iterdir()) == [] and fmufile.shared_extractions() == {}
