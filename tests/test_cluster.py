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

from cosim.experiments import robustness as rb
from cosim.experiments import tasks as tk
from cosim.experiments.tables import write_table

distributed = pytest.importorskip("distributed")

NAMESPACES = pytest.mark.skipif(os.geteuid() != 0 or shutil.which("unshare") is None,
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


@NAMESPACES
def test_sweep_on_workers_without_the_fmu_folder_equals_serial(scheduler, hidden_fmus, tmp_path):
    started = time.perf_counter()
    remote = _sweep(["--scheduler", scheduler], hidden_fmus, tmp_path / "remote")
    wall = time.perf_counter() - started
    assert remote.returncode == 0, remote.stderr
    # the serial reference in this process: the same samples, the same table writer
    serial = tk.run_sweep(rb.robustness_samples(3, seed=4, controllers=["composite"]), hidden_fmus,
                          stop_time=1.0, workers=0, progress=False)
    write_table(serial.rows, tmp_path / "serial")
    info = json.loads((tmp_path / "remote" / "summary.json").read_text())
    assert info["workers"] == 2 and info["status"] == {"ok": 3}, info
    # the same table, metric for metric, as the serial run
    assert ((tmp_path / "remote" / "sweep.csv").read_bytes()
            == (tmp_path / "serial" / "sweep.csv").read_bytes())
    print(f"3 samples on 2 workers without the FMU folder: {wall:.1f} s (command, start-up included)")
    # the workers' copies of the FMUs went with the study
    with distributed.Client(scheduler) as client:
        left = client.run(lambda dask_worker: sorted(p.name for p in Path(dask_worker.local_directory).iterdir()
                                                     if p.name.startswith("flexcosim-files-")))
        assert all(names == [] for names in left.values()), left


# ------------------------------------------------------------------ signals
def _session(sid: int):
    """Process ids of the session ``sid`` (a command started with start_new_session=True)."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:  # gone meanwhile
                continue
            fields = stat.rsplit(")", 1)[1].split()
            if int(fields[3]) == sid and fields[0] != "Z":
                found.append(int(entry))
    return found


def _interrupt_mid_sweep(fmu_dir, out: Path, signum: int):
    """``flexcosim sweep`` on a local cluster of 2 workers, ``signum`` to its whole process group once a row
    is in; returns (the finished process, the session's processes left after it)."""
    argv = [sys.executable, "-m", "cosim.tools.cli", "sweep", "stiffness", "--controller", "pd", "--k-range", "100",
            "1000", "--samples", "8", "--stop-time", "1", "--workers", "2", "--fmu-dir", str(fmu_dir),
            "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        journal = out / "rows.jsonl"
        while not (journal.exists() and len(journal.read_text().splitlines()) >= 2):
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.1)
        os.killpg(proc.pid, signum)  # as a terminal's Ctrl-C or a batch system's stop would
        stdout, stderr = proc.communicate(timeout=120)
        # the workers are killed and joined before the command exits; allow the kernel to reap them
        deadline = time.monotonic() + 10
        while _session(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        return proc.returncode, stderr, _session(proc.pid)
    finally:
        for pid in _session(proc.pid):
            os.kill(pid, signal.SIGKILL)


def _quiet(stderr: str) -> None:
    for word in ("Traceback", "ERROR", "WARNING", "Error"):
        assert word not in stderr, stderr


@pytest.mark.slow  # a command's start, its cluster's and a first row: half a minute on a loaded machine
@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_to_the_group_mid_sweep_leaves_no_process_and_no_traceback(fmu_dir, tmp_path, signum, code):
    status, stderr, left = _interrupt_mid_sweep(fmu_dir, tmp_path / "out", signum)
    assert status == code, stderr
    assert left == []
    _quiet(stderr)
    rows = (tmp_path / "out" / "rows.jsonl").read_text().splitlines()[1:]
    assert rows and all(json.loads(r)["status"] == "ok" for r in rows)  # what finished is kept


# ------------------------------------------------------------------ the shipment itself
def test_a_shipment_is_named_by_its_contents_and_is_the_origin_outside_a_worker(tmp_path):
    from cosim.experiments.workerplugins import Shipment

    (tmp_path / "a.fmu").write_bytes(b"first")
    (tmp_path / "b.fmu").write_bytes(b"second")
    one = Shipment(tmp_path, ["a.fmu", "b.fmu"])
    assert Shipment(tmp_path, ["b.fmu", "a.fmu", "a.fmu"]).name == one.name and one.nbytes == 11
    (tmp_path / "a.fmu").write_bytes(b"rebuilt")
    assert Shipment(tmp_path, ["a.fmu", "b.fmu"]).name != one.name  # a rebuilt FMU is another shipment
    # in the client, the tasks' folder is the client's own
    assert os.fspath(one.folder) == str(tmp_path.resolve())
    # on a worker, the copies keep the originals' times (the process cache's key), then go with the plugin
    worker = type("Worker", (), {"local_directory": str(tmp_path / "worker")})()
    one.setup(worker)
    copy = Path(one.path) / "b.fmu"
    assert copy.read_bytes() == b"second" and copy.stat().st_mtime_ns == (tmp_path / "b.fmu").stat().st_mtime_ns
    one.teardown(worker)
    assert not Path(one.path).exists()
