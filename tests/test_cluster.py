"""A sweep on a dask cluster whose workers cannot see the client's disk.

A ``dask scheduler`` and two ``dask worker`` processes, each worker started in
a mount namespace of its own where the client's FMU folder is an empty tmpfs,
as the nodes of a cluster without a shared folder would have it. The FMUs
must then reach the workers through dask.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")

pytestmark = pytest.mark.skipif(os.geteuid() != 0 or shutil.which("unshare") is None,
                                reason="mount namespaces need root and unshare(1)")

DASK = str(Path(sys.executable).with_name("dask"))
FMUS = ("FlexibleJointRobot.fmu", "CompositeNNController.fmu")


def _start(argv, log: Path) -> subprocess.Popen:
    """A process of its own session, its output and its temporary files (dask's scratch space) beside ``log``."""
    with open(log, "wb") as stream:
        return subprocess.Popen(argv, stdout=stream, stderr=subprocess.STDOUT, start_new_session=True,
                                env=dict(os.environ, TMPDIR=str(log.parent)))


def _stop(proc: subprocess.Popen) -> None:
    """SIGTERM to the process group of ``proc`` (one of ours), SIGKILL if it lingers."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.fixture(scope="module")
def hidden_fmus(tmp_path_factory, fmu_dir):
    """A folder of the FMUs that the cluster's workers see empty."""
    folder = tmp_path_factory.mktemp("client-build")
    for name in FMUS:
        shutil.copy2(fmu_dir / name, folder / name)
    return folder


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory, hidden_fmus):
    """Address of a scheduler with two workers that cannot see ``hidden_fmus``."""
    logs = tmp_path_factory.mktemp("cluster")
    file = logs / "scheduler.json"
    procs = [_start([DASK, "scheduler", "--scheduler-file", str(file), "--port", "0",
                     "--dashboard-address", ":0", "--no-show"], logs / "scheduler.log")]
    try:
        deadline = time.monotonic() + 120
        while not file.exists():
            assert procs[0].poll() is None and time.monotonic() < deadline, (logs / "scheduler.log").read_text()
            time.sleep(0.2)
        for i in range(2):
            worker = (f"mount -t tmpfs tmpfs {hidden_fmus} && exec {DASK} worker --scheduler-file {file} "
                      f"--nthreads 1 --nworkers 1 --local-directory {logs}/w{i} --no-dashboard")
            procs.append(_start(["unshare", "-m", "sh", "-c", worker], logs / f"worker{i}.log"))
        address = json.loads(file.read_text())["address"]
        with distributed.Client(address) as client:
            client.wait_for_workers(2, timeout=120)
            # the premise: no worker sees the client's FMUs
            seen = client.run(os.listdir, str(hidden_fmus))
            assert len(seen) == 2 and all(names == [] for names in seen.values()), seen
        yield address
    finally:
        for proc in reversed(procs):
            _stop(proc)


def _sweep(where, fmus: Path, out: Path) -> subprocess.CompletedProcess:
    argv = [sys.executable, "-m", "cosim.tools.cli", "sweep", "robustness", "--samples", "3", "--seed", "4",
            "--controller", "composite", "--stop-time", "1", "--fmu-dir", str(fmus), "--out", str(out),
            "--no-progress", *where]
    return subprocess.run(argv, capture_output=True, text=True, timeout=600)


def test_sweep_on_workers_without_the_fmu_folder_equals_serial(scheduler, hidden_fmus, tmp_path):
    started = time.perf_counter()
    remote = _sweep(["--scheduler", scheduler], hidden_fmus, tmp_path / "remote")
    wall = time.perf_counter() - started
    assert remote.returncode == 0, remote.stderr
    serial = _sweep(["--workers", "0"], hidden_fmus, tmp_path / "serial")
    assert serial.returncode == 0, serial.stderr
    info = json.loads((tmp_path / "remote" / "summary.json").read_text())
    assert info["workers"] == 2 and info["status"] == {"ok": 3}, info
    # the same table, metric for metric, as the serial run in this process
    assert ((tmp_path / "remote" / "sweep.csv").read_bytes()
            == (tmp_path / "serial" / "sweep.csv").read_bytes())
    print(f"3 samples on 2 workers without the FMU folder: {wall:.1f} s (command, start-up included)")
    # the workers' copies of the FMUs went with the study
    with distributed.Client(scheduler) as client:
        left = client.run(lambda dask_worker: sorted(p.name for p in Path(dask_worker.local_directory).iterdir()
                                                     if p.name.startswith("flexcosim-files-")))
        assert all(names == [] for names in left.values()), left
