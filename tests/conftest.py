"""Shared fixtures (the project's FMUs, built once per session) and the temporary-folder check.

Every test, and every process or FMU host it starts, must remove the
temporary files it makes. To hold the session to that, ``TMPDIR`` points at
a folder of the session's own from the start (before any test module is
imported; child processes inherit it), and the session fails if anything is
left in it at the end; the folder is removed either way. pytest's own
``tmp_path`` folders stay where pytest keeps them (``PYTEST_DEBUG_TEMPROOT``
pins them to the usual temporary folder): pytest prunes those itself.
"""
from __future__ import annotations

import contextlib
import gc
import os
import shutil
import signal
import tempfile
from pathlib import Path

import pytest

from cosim.fmi.export import build_all

_SESSION_TMP = pytest.StashKey[Path]()
_SAVED_ENV = pytest.StashKey[dict]()
_LEFT = pytest.StashKey[list]()


def pytest_configure(config):
    saved = {name: os.environ.get(name) for name in ("TMPDIR", "PYTEST_DEBUG_TEMPROOT")}
    config.stash[_SAVED_ENV] = saved
    os.environ.setdefault("PYTEST_DEBUG_TEMPROOT", tempfile.gettempdir())
    folder = Path(tempfile.mkdtemp(prefix="flexcosim-tests-"))
    config.stash[_SESSION_TMP] = folder
    os.environ["TMPDIR"] = str(folder)
    tempfile.tempdir = None  # read TMPDIR again
    # A shell without job control starts a background job (`.ci/run &`, nohup) with SIGINT
    # ignored, and every process it starts inherits that: the tests that send a real SIGINT to a
    # command or to this process would see it ignored. A handler set here is reset to the default
    # in the children, where an ignored signal would stay ignored.
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def _size(path: Path) -> int:
    """Bytes in the file or folder ``path`` (what vanishes while counted counts nothing)."""
    if path.is_symlink() or not path.is_dir():
        return path.lstat().st_size
    total = 0
    for root, _, files in os.walk(path):
        for name in files:
            with contextlib.suppress(OSError):
                total += os.lstat(os.path.join(root, name)).st_size
    return total


def _leftovers(folder: Path) -> list:
    """``(name, size in bytes)`` of each entry of ``folder``, by name."""
    return [(entry.name, _size(entry)) for entry in sorted(folder.iterdir())]


def pytest_sessionfinish(session, exitstatus):
    folder = session.config.stash.get(_SESSION_TMP, None)
    if folder is None or not folder.is_dir():
        return
    # Objects in reference cycles that own a temporary folder (an SSP's
    # unpacked files live as long as its System) are garbage whose clean-up
    # merely waits for the collector: not a leak.
    gc.collect()
    left = _leftovers(folder)
    session.config.stash[_LEFT] = left
    if left and session.exitstatus == pytest.ExitCode.OK:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
    shutil.rmtree(folder, ignore_errors=True)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    left = config.stash.get(_LEFT, [])
    if not left:
        return
    total = sum(size for _, size in left) / 1e6
    terminalreporter.section("temporary files left behind", sep="=", red=True)
    terminalreporter.line(f"the tests left {len(left)} entries ({total:.1f} MB) in the session's temporary "
                          f"folder {config.stash[_SESSION_TMP]} (now removed):", red=True)
    for name, size in left:
        terminalreporter.line(f"  {name}  ({size / 1e6:.2f} MB)", red=True)


def pytest_unconfigure(config):
    for name, value in config.stash.get(_SAVED_ENV, {}).items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value
    tempfile.tempdir = None


@pytest.fixture
def empty_tempdir(tmp_path, monkeypatch):
    """Point the temporary folder of this process and its children at an empty folder; yield it.

    For tests that check that product code removes its temporary files.
    """
    folder = tmp_path / "tempdir"
    folder.mkdir()
    monkeypatch.setenv("TMPDIR", str(folder))
    monkeypatch.setattr(tempfile, "tempdir", None)  # read TMPDIR again
    yield folder


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    """Folder holding every FMU of the project, freshly built for this session."""
    out = tmp_path_factory.mktemp("fmus")
    build_all(out)
    return out


@pytest.fixture(scope="session")
def fmu3_dir(fmu_dir):
    """The FMI 3.0 FMUs of the project, built once per session beside the FMI 2.0 ones."""
    build_all(fmu_dir, fmi=(3,))
    return fmu_dir / "fmi3"


@pytest.fixture(scope="session")
def plant_fmu(fmu_dir):
    return fmu_dir / "FlexibleJointRobot.fmu"


# ----------------------------------------------------------------------------- markers
#: Modules whose every test needs Pinocchio (the ``robots`` extra).
_PINOCCHIO_MODULES = {"test_chain_plant", "test_robot_cli"}
#: Fixtures that bring Pinocchio in (the test is skipped without it).
_PINOCCHIO_FIXTURES = {"pin", "pinocchio", "aim_chain", "ur5_fmu"}
#: Modules with long closed-loop runs, or that compile C or start other hosts: never ``fast``.
_HEAVY_MODULES = {"test_long_run", "test_sweep", "test_learning", "test_closed_loop", "test_bench", "test_fuzz",
                  "test_native", "test_ssp_hosts", "test_check", "test_portable", "test_studysim"}


def pytest_collection_modifyitems(config, items):
    """Mark each test ``needs_pinocchio`` and/or ``fast`` (pyproject.toml lists the markers).

    ``fast``: it builds and loads no FMU (no ``fmu_dir``), needs no Pinocchio, is not ``slow`` and
    is not in a module of long runs or other hosts: the physics, the laws and the parsers, which
    ``pytest -m fast`` runs in about a minute.
    """
    for item in items:
        module = item.module.__name__.rsplit(".", 1)[-1]
        names = set(getattr(item, "fixturenames", ()))
        pin = module in _PINOCCHIO_MODULES or bool(names & _PINOCCHIO_FIXTURES)
        if pin:
            item.add_marker(pytest.mark.needs_pinocchio)
        if not (pin or "fmu_dir" in names or module in _HEAVY_MODULES or item.get_closest_marker("slow")):
            item.add_marker(pytest.mark.fast)
