"""SIGINT and SIGTERM, sent as a terminal or a batch system sends them, to every kind of command.

Each command runs in a session of its own (``start_new_session``) with its
stderr on a pseudo-terminal, so that it shows the progress bars a user sees;
a test waits until the command has really started (a bar that counts steps or
runs, a log line, a child process), then sends the signal to the process or
to its whole group. Every command must end with 130 (SIGINT) or 143 (SIGTERM),
say in one line what it kept, never call the interruption a divergence or an
FMU failure, keep its rows so far readable, and leave no temporary folder and
no process behind.
"""
from __future__ import annotations

import fcntl
import json
import os
import re
import select
import signal
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import pytest
from fmpy.util import read_csv

ROOT = Path(__file__).resolve().parents[1]
# the pattern of a tqdm bar that has counted something: "| 2048/400000 ["
_COUNTED = re.compile(r"\|\s*([1-9]\d*)/(\d+) \[")
_LINE = re.compile(r"flexcosim (\w+): interrupted by (SIGINT|SIGTERM)(?: at t = ([0-9.]+) s)?"
                   r"(?:; results so far in ([^;\r\n]+?)/)?(?:; continue with: ([^\r\n]+))?\r?$", re.M)
# seconds a command may take to start and to stop; only a bound against hanging, never asserted on
_PATIENCE = 240.0


class Command:
    """A ``flexcosim`` command in a session of its own, its stderr a pseudo-terminal."""

    def __init__(self, args, tmp_path: Path):
        self.tmp = tmp_path / "tmp"
        self.tmp.mkdir()
        master, slave = os.openpty()
        # a terminal of 24 x 120 (a new one has none, and a bar of no width shows nothing)
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))
        env = dict(os.environ, TMPDIR=str(self.tmp), PYTHONPATH=str(ROOT))
        self.proc = subprocess.Popen([sys.executable, "-m", "cosim.tools.cli", *map(str, args)], cwd=tmp_path,
                                     env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=slave,
                                     start_new_session=True)
        os.close(slave)
        self.pty, self.err = master, ""

    def _read(self, seconds: float) -> bool:
        """Read what the command wrote to its terminal for up to ``seconds``; False at its end."""
        ready, _, _ = select.select([self.pty], [], [], seconds)
        if not ready:
            return True
        try:
            data = os.read(self.pty, 65536)
        except OSError:  # EIO: the command closed its terminal
            return False
        self.err += data.decode("utf-8", "replace")
        return bool(data)

    def wait_for(self, started) -> None:
        """Read until ``started(self)`` is true (the command has begun the work to interrupt)."""
        deadline = time.monotonic() + _PATIENCE
        while not started(self):
            assert self.proc.poll() is None, f"ended with {self.proc.returncode} before it started:\n{self.err}"
            assert time.monotonic() < deadline, f"did not start:\n{self.err}"
            self._read(0.2)

    def stop(self, signum: int, group: bool):
        """Send ``signum`` (to the whole group with ``group``); the exit status and the one line it printed."""
        (os.killpg if group else os.kill)(self.proc.pid, signum)
        out, _ = self.proc.communicate(timeout=_PATIENCE)
        while self._read(0.5):
            pass
        os.close(self.pty)
        self.out = out.decode()
        lines = _LINE.findall(self.err)
        assert len(lines) == 1, f"not one interrupted line:\n{self.err}"
        return self.proc.returncode, lines[0]

    def assert_clean(self) -> None:
        """No temporary file and no process of the command's group left."""
        assert not list(self.tmp.iterdir()), f"left in the temporary folder: {sorted(os.listdir(self.tmp))}"
        assert not _group(self.proc.pid), f"processes left: {_group(self.proc.pid)}"
        for word in ("diverged", "fmi2Error", "fmi3Error", "Traceback", "failed"):
            assert word not in self.err + self.out, f"{word!r} in the output:\n{self.out}\n{self.err}"


def _group(pgid: int) -> list:
    """The processes whose group is ``pgid`` (their pids), zombies not counted."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            found.append(int(entry.name))
    return found


def counted(cmd: Command) -> bool:
    """A progress bar has counted steps (the master's) or runs (a study's)."""
    return _COUNTED.search(cmd.err) is not None


def _code(signum: int) -> int:
    return {signal.SIGINT: 130, signal.SIGTERM: 143}[signum]


def _kept_run(folder: Path, at: float, signame: str) -> None:
    """``folder`` holds a run stopped at ``at``: metrics marked interrupted, every row up to then."""
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["status"] == "interrupted" and metrics["signal"] == signame
    assert metrics["diverged_at"] is None
    assert metrics["interrupted_at"] == pytest.approx(at, abs=5e-4) and at > 0
    rows = read_csv(folder / "results.csv")
    assert rows["time"][0] == 0.0 and rows["time"][-1] == metrics["interrupted_at"]
    # every communication point up to the one reached: nothing cut short
    assert len(rows) == round(metrics["interrupted_at"] / metrics["step"]) + 1


@pytest.fixture(scope="module")
def fmu3_dir(tmp_path_factory):
    from cosim.fmi.export import build_all

    out = tmp_path_factory.mktemp("fmus")
    build_all(out, fmi=(3,))
    return out / "fmi3"


@pytest.mark.parametrize("fmi,signum,group", [(2, signal.SIGINT, True),
                                              pytest.param(3, signal.SIGTERM, False, marks=pytest.mark.slow)],
                         ids=["fmi2-SIGINT-group", "fmi3-SIGTERM"])
def test_run(fmi, signum, group, fmu_dir, fmu3_dir, tmp_path):
    folder = fmu_dir if fmi == 2 else fmu3_dir
    cmd = Command(["run", "nominal", "--stop-time", 400, "--fmi", fmi, "--fmu-dir", folder, "--out", "r"], tmp_path)
    cmd.wait_for(counted)
    code, (name, signame, at, where, resume) = cmd.stop(signum, group)
    assert code == _code(signum) and name == "run" and signame == signal.Signals(signum).name
    assert Path(where) == Path("r") and not resume
    _kept_run(tmp_path / "r", float(at), signame)
    cmd.assert_clean()


def test_simulate(fmu_dir, tmp_path):
    from cosim.experiments.runs import write_loop_ssp

    ssp = write_loop_ssp(tmp_path / "loop.ssp", fmu_dir=fmu_dir)
    cmd = Command(["simulate", ssp, "--stop-time", 400, "--out", "s"], tmp_path)
    cmd.wait_for(counted)
    code, (name, signame, at, where, _) = cmd.stop(signal.SIGTERM, True)
    assert code == 143 and name == "simulate" and Path(where) == Path("s")
    rows = read_csv(tmp_path / "s" / "results.csv")
    assert float(at) > 0 and rows["time"][-1] == pytest.approx(float(at), abs=5e-4)
    assert len(rows) == round(rows["time"][-1] / 1e-3) + 1
    assert f"status: interrupted at t = {at} s" in cmd.out
    cmd.assert_clean()


@pytest.mark.slow
def test_demo(fmu_dir, tmp_path):
    import shutil

    # demo builds into --fmu-dir: a copy, so the session's FMUs stay as they are
    fmus = tmp_path / "fmus"
    shutil.copytree(fmu_dir, fmus)
    cmd = Command(["demo", "--stop-time", 400, "--fmu-dir", fmus, "--out", "d"], tmp_path)
    cmd.wait_for(counted)
    code, (name, signame, at, where, _) = cmd.stop(signal.SIGINT, False)
    assert code == 130 and name == "demo" and Path(where) == Path("d")
    _kept_run(tmp_path / "d" / "composite", float(at), "SIGINT")
    # no line that says the horizon was co-simulated, and no table of a comparison that did not happen
    assert "co-simulated" not in cmd.out and not (tmp_path / "d" / "table.md").exists()
    cmd.assert_clean()


def test_report(fmu_dir, tmp_path):
    cmd = Command(["report", "--scenario", "nominal", "--controller", "pd", "--controller", "composite",
                   "--stop-time", 20, "--fmu-dir", fmu_dir, "--out", "rep"], tmp_path)
    # the first run is done: the second is on its way
    cmd.wait_for(lambda c: re.search(r"\|\s*1/2 \[", c.err) is not None)
    code, (name, signame, at, where, _) = cmd.stop(signal.SIGINT, True)
    assert code == 130 and name == "report" and Path(where) == Path("rep"), cmd.err
    metrics = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert [m["controller"] for m in metrics][0] == "pd" and metrics[0]["status"] == "ok"
    table = (tmp_path / "rep" / "report.md").read_text()
    assert table.startswith("Interrupted by SIGINT after 1 of 2 runs.")
    if len(metrics) == 2:  # the second run had begun to step
        assert metrics[1]["status"] == "interrupted" and metrics[1]["interrupted_at"] == pytest.approx(float(at),
                                                                                                       abs=5e-4)
        assert f"| interrupted at t = {metrics[1]['interrupted_at']:.3f} s |" in table
    cmd.assert_clean()


@pytest.mark.slow
def test_learn_serial(fmu_dir, tmp_path):
    # through the FMUs: the study simulator (the default) finishes a period before a bar shows
    cmd = Command(["learn", "nominal", "--controller", "pd", "--controller", "composite", "--periods", 1,
                   "--engine", "fmu", "--workers", 0, "--fmu-dir", fmu_dir, "--out", "l"], tmp_path)
    cmd.wait_for(lambda c: re.search(r"\|\s*1/2 \[", c.err) is not None)
    code, (name, signame, at, where, _) = cmd.stop(signal.SIGTERM, True)
    assert code == 143 and name == "learn" and Path(where) == Path("l")
    kept = json.loads((tmp_path / "l" / "learning.json").read_text())
    assert kept["status"] == "interrupted" and kept["finished"] == 1 and kept["of"] == 2
    assert kept["runs"][0]["controller"] == "pd" and kept["runs"][0]["status"] == "ok"
    cmd.assert_clean()


@pytest.mark.slow
def test_sweep_serial(fmu_dir, tmp_path):
    cmd = Command(["sweep", "robustness", "--samples", 3, "--workers", 0, "--stop-time", 10, "--fmu-dir", fmu_dir,
                   "--out", "sw"], tmp_path)
    cmd.wait_for(lambda c: re.search(r"\|\s*1/3 \[", c.err) is not None)
    code, (name, signame, at, where, resume) = cmd.stop(signal.SIGINT, False)
    assert code == 130 and name == "sweep" and Path(where) == Path("sw")
    assert resume.startswith("flexcosim sweep robustness ") and resume.endswith(" --resume")
    lines = [json.loads(line) for line in (tmp_path / "sw" / "rows.jsonl").read_text().splitlines() if line]
    rows = [line for line in lines if "sample" in line]  # the first line is the journal's header
    assert len(rows) >= 1 and all(row["status"] == "ok" for row in rows)
    cmd.assert_clean()


@pytest.mark.slow
def test_bench(fmu_dir, tmp_path):
    cmd = Command(["bench", "--fmu-dir", fmu_dir, "--stop-time", 1, "--repeats", 1, "--memory-steps", 0,
                   "--accuracy-stop-time", 2, "--no-ecos", "--no-peers", "--no-robots"], tmp_path)
    cmd.wait_for(lambda c: "timing floor" in c.err)
    code, (name, signame, at, where, _) = cmd.stop(signal.SIGTERM, True)
    assert code == 143 and name == "bench"
    cmd.assert_clean()


def test_check(fmu_dir, tmp_path):
    cmd = Command(["check", fmu_dir / "FlexibleJointRobot.fmu"], tmp_path)

    def checking(c):
        # the dynamic checks' child process is running the FMU
        return any(b"--child" in Path(f"/proc/{pid}/cmdline").read_bytes() for pid in _group(c.proc.pid)
                   if Path(f"/proc/{pid}/cmdline").exists())
    cmd.wait_for(checking)
    code, (name, signame, at, where, _) = cmd.stop(signal.SIGINT, True)
    assert code == 130 and name == "check"
    cmd.assert_clean()


#: Interrupts sent to each Python host.
TRIES = 2
# a Python host of our FMU that keeps Python's default SIGINT handler: fmpy's simulate_fmu
_HOST = """
import sys, fmpy
started = []
def step_finished(time, recorder):
    if not started:
        started.append(time)
        print("stepping", flush=True)
    return True
messages = []
def logger(component, instance, status, category, message):
    messages.append(message.decode())
try:
    fmpy.simulate_fmu(sys.argv[1], stop_time=400, output_interval=1e-3, step_finished=step_finished, logger=logger,
                      debug_logging=True)
    print("finished")
except KeyboardInterrupt:
    print("KeyboardInterrupt")
except BaseException as exc:
    print("raised", type(exc).__name__, exc)
print("failed" if any("failed" in m or "rror" in m for m in messages) else "no error logged")
"""


@pytest.mark.parametrize("model,fmi", [("FlexibleJointRobot", 2),
                                       pytest.param("CompositeNNController", 2, marks=pytest.mark.slow),
                                       pytest.param("FlexibleJointRobot", 3, marks=pytest.mark.slow)])
def test_python_host_gets_the_interrupt(model, fmi, fmu_dir, fmu3_dir, tmp_path):
    """fmpy.simulate_fmu of our FMU, SIGINT while it steps: the host gets KeyboardInterrupt, no FMU error.

    Most of a step's time is the FMU's (Python, or native code it calls), so the interrupt is
    noticed inside the FMU, or as Python enters it from the FMU's binary; several tries cover both.
    """
    fmu = (fmu_dir if fmi == 2 else fmu3_dir) / f"{model}.fmu"
    for _ in range(TRIES):
        with_tmp = tmp_path / f"tmp{_}"
        with_tmp.mkdir()
        host = subprocess.Popen([sys.executable, "-c", _HOST, str(fmu)], stdout=subprocess.PIPE, text=True,
                                env=dict(os.environ, TMPDIR=str(with_tmp)), start_new_session=True)
        assert host.stdout.readline().strip() == "stepping"
        os.kill(host.pid, signal.SIGINT)
        out, _err = host.communicate(timeout=_PATIENCE)
        assert out.splitlines() == ["KeyboardInterrupt", "no error logged"], out
        # (fmpy leaves its extraction of the FMU in with_tmp on any exception: simulate_fmu has no finally)
        assert host.returncode == 0


def test_master_stops_between_communication_points(fmu_dir, empty_tempdir):
    """A real SIGINT to this process while the master steps: CosimulationInterrupted with the rows so far.

    The signal is sent from another thread once the main thread is in the stepping loop; the
    master's handlers only note it, so the FMUs never see an exception, and they are back to
    Python's own once the run has stopped.
    """
    import threading

    from cosim.engine import CosimulationInterrupted, Master
    from cosim.experiments.runs import loop_system

    def send_when_stepping():
        main = threading.main_thread().ident
        deadline = time.monotonic() + _PATIENCE
        while time.monotonic() < deadline:
            frame = sys._current_frames().get(main)
            while frame is not None and frame.f_code.co_name != "_advance":
                frame = frame.f_back
            if frame is not None:
                os.kill(os.getpid(), signal.SIGINT)
                return
            time.sleep(0.01)

    handler = signal.getsignal(signal.SIGINT)
    master = Master(loop_system("nominal", "composite", fmu_dir))
    sender = threading.Thread(target=send_when_stepping)
    sender.start()
    with pytest.raises(CosimulationInterrupted) as info:
        master.run(400.0, 1e-3, progress=False)
    sender.join()
    stopped = info.value
    assert stopped.signum == signal.SIGINT and stopped.exit_code == 130
    assert len(stopped.result) > 1 and stopped.time == stopped.result["time"][-1] > 0
    # no FMU logged an error: the interrupt never reached their code
    assert not [text for inst in master.instances.values() for status, text in inst.messages if status >= 3]
    assert signal.getsignal(signal.SIGINT) is handler
    # every instance freed, the extracted FMUs deleted
    assert master._closed and not list(empty_tempdir.iterdir())
