"""What ``flexcosim`` does with its input: ``--set``, ``--version``, numbers, names, paths, progress bars.

Exit status 2 is bad command-line input (found before anything runs), 1 a
failure while running; every error is one line on stderr. Most cases call
:func:`cosim.tools.cli.main` in-process (fast); a few run the command as a
user would, in a new process.
"""
from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import zipfile

import numpy as np
import pytest

import cosim
from cosim.engine.master import step_count
from cosim.experiments.overrides import OverrideError, check_overrides
from cosim.tools import cli
from cosim.tools.arguments import one_line


def flexcosim(*args, cwd, timeout=300):
    return subprocess.run([sys.executable, "-m", "cosim.tools.cli", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def main(capsys, *args):
    """``(exit status, stdout, stderr)`` of ``flexcosim args`` run in this process."""
    try:
        code = cli.main([str(a) for a in args])
    except SystemExit as exc:  # argparse's own errors and --version
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def usage_error(capsys, *args):
    """The one-line stderr of a command that must fail with exit status 2."""
    code, out, err = main(capsys, *args)
    assert code == 2, f"exit {code}\n{out}\n{err}"
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err
    return err.strip()


# -- --version -------------------------------------------------------------------------------------
def test_version_is_the_package_version(tmp_path):
    proc = flexcosim("--version", cwd=tmp_path)
    assert proc.returncode == 0
    assert proc.stdout.strip() == f"flexcosim {cosim.__version__}"


# -- --set -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("assignment, message", [
    ("crtl.k=0.01", "no instance 'crtl'; names are plant.<variable> (FlexibleJointRobot) and "
                    "ctrl.<variable> (CompositeNNController); did you mean ctrl.k?"),
    ("k=0.01", "did you mean ctrl.k?"),
    ("ctrl.kk=0.01", "CompositeNNController (the FMU of controller composite) has no variable 'kk'; "
                     "did you mean k?"),
    ("plant.K1=300", "FlexibleJointRobot has no variable 'K1'; did you mean K[1], K?"),
    ("plant.q[1]=0", "q[1] of FlexibleJointRobot is an output; only parameters and inputs can be set"),
    ("plant.tau[1]=1", "tau[1] of FlexibleJointRobot is an input connected to ctrl.tau[1]"),
    ("ctrl.k=abc", "k of CompositeNNController is a Real; 'abc' is not a number"),
    ("ctrl.k=inf", "k of CompositeNNController must be a finite number, got 'inf'"),
    ("ctrl.hidden0=1.5", "hidden0 of CompositeNNController is an Integer; '1.5' is not a whole number"),
    ("ctrl.external_reference=yes", "'yes' is not true, false, 1 or 0"),
    ("ctrl.k=-1", "k of CompositeNNController must be >= 0.0, got -1.0"),
    # the modelDescription declares min="0.0"; the FMU's own declaration makes it exclusive
    ("ctrl.Lambda[1]=0", "Lambda[1] of CompositeNNController must be > 0.0, got 0.0"),
    ("plant.K[2]=0", "K[2] of FlexibleJointRobot must be > 0.0, got 0.0"),
    ("ctrl.hidden0=0", "hidden0 of CompositeNNController must be >= 1, got 0"),
    ("ctrl.hidden0=1001", "hidden0 of CompositeNNController must be <= 1000, got 1001"),
    ("ctrl.k", "'ctrl.k': expected NAME=VALUE"),
])
def test_run_rejects_a_bad_set_naming_it(fmu_dir, tmp_path, capsys, assignment, message):
    err = usage_error(capsys, "run", "nominal", "--stop-time", 0.01, "--fmu-dir", fmu_dir,
                      "--out", tmp_path / "out", "--set", assignment)
    assert err.startswith("flexcosim run: error: --set ") and message in err, err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", [
    ("report", "--controller", "aim", "--stop-time", 0.01),
    ("ssp", "--controller", "aim"),
    ("sweep", "stiffness", "--controller", "aim", "--samples", 1, "--workers", 0),
    ("sweep", "gains", "--samples", 1, "--workers", 0),
    ("learn", "nominal", "--controller", "aim", "--periods", 1, "--workers", 0),
])
def test_every_command_checks_set_against_its_controllers_fmu(fmu_dir, tmp_path, capsys, command):
    out = tmp_path / ("loop.ssp" if command[0] == "ssp" else "out")
    # k is a setting of the composite FMU only: the gains study varies the composite preset
    assignment = "ctrl.k=0.01" if command[1] != "gains" else "ctrl.theta_bound=1"
    err = usage_error(capsys, *command, "--fmu-dir", fmu_dir, "--out", out, "--set", assignment)
    assert f"--set {assignment}: " in err and "has no variable" in err
    assert not out.exists()


def test_check_overrides_converts_to_the_variables_types(fmu_dir):
    checked = check_overrides({"plant.K[1]": "300", "ctrl.hidden0": "20", "ctrl.external_reference": "False",
                               "plant.tau_load[1]": 1}, fmu_dir, ["composite"])
    assert checked == {"plant.K[1]": 300.0, "ctrl.hidden0": 20, "ctrl.external_reference": False,
                       "plant.tau_load[1]": 1.0}
    assert type(checked["ctrl.hidden0"]) is int and type(checked["plant.K[1]"]) is float
    # one controller FMU lacking the variable is enough to refuse it
    check_overrides({"ctrl.Lambda[1]": 5}, fmu_dir, ["composite", "aim"])
    with pytest.raises(OverrideError, match="AdaptiveManifoldController .*controllers aim, aim-true"):
        check_overrides({"ctrl.Gamma0": 5}, fmu_dir, ["composite", "aim", "aim-true"])


def test_run_applies_set_and_records_it(fmu_dir, tmp_path, capsys):
    from fmpy.util import read_csv

    args = ("run", "nominal", "--stop-time", 0.2, "--fmu-dir", fmu_dir, "--no-progress")
    assert main(capsys, *args, "--out", tmp_path / "a")[0] == 0
    code, out, err = main(capsys, *args, "--out", tmp_path / "b", "--set", "plant.K[1]=30",
                          "--set", "ctrl.hidden0=20")
    assert code == 0, err
    metrics = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert metrics["overrides"] == {"plant.K[1]": 30.0, "ctrl.hidden0": 20}
    a, b = (read_csv(str(tmp_path / d / "results.csv")) for d in "ab")
    # the stiffness each joint's motor feels, fitted to the recorded motor equation (2):
    # K[1] = 30 reached joint 1's spring and nothing else
    assert spring_stiffness(a, 1) == pytest.approx(100.0, rel=2e-3)
    assert spring_stiffness(b, 1) == pytest.approx(30.0, rel=2e-3)
    assert spring_stiffness(b, 2) == pytest.approx(100.0, rel=2e-3)


def spring_stiffness(result, i, J=0.01, B=0.1):
    """K of ``J qf'' + B qf' - K (q - qf) = tau`` (2), least squares over the run's steps.

    Per step the torque is held; the motor's mean acceleration is the change of qf' over the
    step, its mean rate and deflection the means of the step's end values (trapezoid, O(h^2)).
    """
    t = result["time"]
    h = np.diff(t)
    accel = np.diff(result[f"plant.dqf[{i}]"]) / h
    rate = 0.5 * (result[f"plant.dqf[{i}]"][1:] + result[f"plant.dqf[{i}]"][:-1])
    z = result[f"plant.q[{i}]"] - result[f"plant.qf[{i}]"]
    deflection = 0.5 * (z[1:] + z[:-1])
    rest = J * accel + B * rate - result[f"ctrl.tau[{i}]"][:-1]
    return float(np.dot(deflection, rest) / np.dot(deflection, deflection))


def test_ssp_carries_set_values_and_creates_its_folder(fmu_dir, tmp_path, capsys):
    path = tmp_path / "a" / "b" / "loop.ssp"
    code, out, err = main(capsys, "ssp", "--scenario", "stiff", "--out", path, "--fmu-dir", fmu_dir,
                          "--set", "plant.K[1]=250", "--set", "ctrl.hidden0=20",
                          "--set", "ctrl.external_reference=false")
    assert code == 0, err
    with zipfile.ZipFile(path) as z:
        plant, ctrl = z.read("resources/plant.ssv").decode(), z.read("resources/ctrl.ssv").decode()
    assert '<ssv:Parameter name="K[1]">\n      <ssv:Real value="250.0" />' in plant
    assert '<ssv:Parameter name="K[2]">\n      <ssv:Real value="300.0" />' in plant  # the scenario's
    assert '<ssv:Integer value="20" />' in ctrl and '<ssv:Boolean value="false" />' in ctrl


def test_report_applies_set_to_every_run(fmu_dir, tmp_path, capsys):
    out = tmp_path / "report"
    code, _, err = main(capsys, "report", "--scenario", "nominal", "--controller", "pd", "--controller", "rigid",
                        "--stop-time", 0.05, "--fmu-dir", fmu_dir, "--out", out, "--set", "ctrl.Kv[1]=40")
    assert code == 0, err
    assert all(m["overrides"] == {"ctrl.Kv[1]": 40.0} for m in json.loads((out / "metrics.json").read_text()))
    assert "`ctrl.Kv[1] = 40.0`" in (out / "report.md").read_text()


def test_sweep_and_learn_pass_the_checked_values_on(fmu_dir, tmp_path, capsys, monkeypatch):
    from cosim.experiments import learning, sweep

    seen = {}

    def fake_sweep(*args, **kwargs):
        seen["sweep"] = kwargs
        return {}

    def fake_learning_curves(out, *args, **kwargs):
        seen["learn"] = kwargs
        out.mkdir()
        (out / "ablation.md").write_text("")
        return {"rows": [], "wall_time_s": 0.0}

    monkeypatch.setattr(sweep, "sweep", fake_sweep)
    monkeypatch.setattr(sweep, "format_summary", lambda info: "")
    monkeypatch.setattr(learning, "learning_curves", fake_learning_curves)
    code, _, err = main(capsys, "sweep", "robustness", "--fmu-dir", fmu_dir, "--out", tmp_path / "s",
                        "--set", "ctrl.Kv[2]=45", "--set", "plant.J[1]=0.02")
    assert code == 0, err
    assert seen["sweep"]["overrides"] == {"ctrl.Kv[2]": 45.0, "plant.J[1]": 0.02}
    code, _, err = main(capsys, "learn", "nominal", "--controller", "aim", "--fmu-dir", fmu_dir,
                        "--out", tmp_path / "l", "--set", "ctrl.Gamma_theta=0.2")
    assert code == 0, err
    assert seen["learn"]["overrides"] == {"ctrl.Gamma_theta": 0.2}


# -- numbers ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("args, message", [
    (("--stop-time", "inf"), "--stop-time inf is not a finite number"),
    (("--stop-time", "nan"), "--stop-time nan is not a finite number"),
    (("--stop-time", "-inf"), "--stop-time -inf is not a finite number"),
    (("--step", "-1e-3"), "--step -0.001 must be > 0"),
    (("--step=-1e-3",), "--step -0.001 must be > 0"),
    (("--step", "-2.5E-4"), "--step -0.00025 must be > 0"),
    (("--stop-time", "0"), "--stop-time 0.0 must be > 0"),
    (("--stop-time", "1.0005"), "--stop-time 1.0005 is not a whole number of steps of --step 0.001"),
])
def test_run_rejects_bad_numbers_in_one_line(fmu_dir, tmp_path, capsys, args, message):
    err = usage_error(capsys, "run", "nominal", *args, "--fmu-dir", fmu_dir, "--out", tmp_path / "out")
    assert err == f"flexcosim run: error: {message}"


@pytest.mark.parametrize("args, message", [
    (("sweep", "stiffness", "--inertia", "-1e-2"), "--inertia -0.01 must be > 0"),
    (("sweep", "stiffness", "--workers", "-1"), "--workers -1 must be >= 0"),
    (("sweep", "stiffness", "--k-range", "-1e1", "100"), "--k-range -10.0 must be > 0"),
    (("learn", "nominal", "--periods", "0"), "--periods 0 must be >= 1"),
    (("learn", "nominal", "--step", "3e-3"), "--periods 10 (200 s) is not a whole number of steps of --step 0.003"),
    (("demo", "--stop-time", "-5"), "--stop-time -5.0 must be > 0"),
    (("simulate", "loop.ssp", "--step", "-1e-3"), "--step -0.001 must be > 0"),
])
def test_other_commands_reject_bad_numbers(tmp_path, capsys, args, message):
    err = usage_error(capsys, *args)
    assert err == f"flexcosim {args[0]}: error: {message}"


@pytest.mark.parametrize("t0, stop, h, message", [
    (0.0, float("inf"), 1e-3, "stop_time inf is not a finite number"),
    (0.0, float("nan"), 1e-3, "stop_time nan is not a finite number"),
    (float("-inf"), 1.0, 1e-3, "start_time -inf is not a finite number"),
    (0.0, 1.0, float("nan"), "step_size nan is not a finite number"),
    (0.0, 1.0, -1e-3, "step_size must be positive, got -0.001"),
    (-1e308, 1e308, 1.0, "too many steps"),
])
def test_the_master_rejects_non_finite_times_by_name(t0, stop, h, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        step_count(t0, stop, h)


# -- runs shorter than the metric window ----------------------------------------------------------
def test_a_run_shorter_than_the_window_says_so(fmu_dir, tmp_path, capsys):
    code, out, err = main(capsys, "run", "nominal", "--stop-time", 2, "--fmu-dir", fmu_dir,
                          "--out", tmp_path / "out")
    assert code == 0, err
    assert "nan" not in out
    assert out.count("RMS |e| over t >= 5 s: no samples (the run ends at 2 s); over the whole run ") == 2

    def refuse(constant):
        raise AssertionError(f"metrics.json holds {constant}")

    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text(), parse_constant=refuse)
    assert metrics["joint1"]["rms_e_settled"] is None and metrics["joint1"]["rms_e"] > 0


# -- names, paths, one-line errors ----------------------------------------------------------------
def test_report_rejects_an_unknown_scenario_before_it_starts(fmu_dir, tmp_path, capsys):
    err = usage_error(capsys, "report", "--scenario", "foo", "--fmu-dir", fmu_dir, "--out", tmp_path / "r")
    assert err.startswith("flexcosim report: error: argument --scenario: invalid choice: 'foo'")
    assert "report:" not in err.split("error:", 1)[1] and not (tmp_path / "r").exists()


def test_key_errors_print_without_quotes(fmu_dir, tmp_path, capsys, monkeypatch):
    from cosim.experiments import runs

    def fail(*args, **kwargs):
        raise KeyError("unknown thing 'x'; choose from a, b")

    assert one_line(KeyError("unknown scenario 'foo'")) == "unknown scenario 'foo'"
    monkeypatch.setattr(runs, "run_scenario", fail)
    code, _, err = main(capsys, "run", "nominal", "--fmu-dir", fmu_dir, "--out", tmp_path / "out")
    assert code == 1
    assert err == "flexcosim run: error: unknown thing 'x'; choose from a, b\n"


def test_a_failure_while_running_is_one_line_with_status_1(fmu_dir, tmp_path, capsys, monkeypatch):
    from cosim.experiments import runs

    def fail(*args, **kwargs):
        raise RuntimeError("nominal/composite: no result\nsecond line")

    monkeypatch.setattr(runs, "run_scenario", fail)
    code, _, err = main(capsys, "run", "nominal", "--fmu-dir", fmu_dir, "--out", tmp_path / "out")
    assert (code, err) == (1, "flexcosim run: error: nominal/composite: no result; second line\n")


@pytest.mark.parametrize("command", [("check",), ("run", "nominal")])
def test_missing_fmus_tell_how_to_build_them(tmp_path, capsys, command):
    empty = tmp_path / "empty"
    empty.mkdir()
    err = usage_error(capsys, *command, "--fmu-dir", empty)
    assert "FlexibleJointRobot.fmu" in err and f"run `flexcosim build --out {empty}` first" in err


def test_ssp_out_in_a_new_folder_from_the_command_line(fmu_dir, tmp_path):
    proc = flexcosim("ssp", "--out", "a/b/loop.ssp", "--fmu-dir", fmu_dir, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert zipfile.is_zipfile(tmp_path / "a" / "b" / "loop.ssp")


# -- progress --------------------------------------------------------------------------------------
def test_a_run_shows_no_bar_when_stderr_is_not_a_terminal(fmu_dir, tmp_path):
    proc = flexcosim("run", "nominal", "--stop-time", 0.5, "--fmu-dir", fmu_dir, "--out", "out", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "step/s" not in proc.stderr and "%|" not in proc.stderr


@pytest.mark.skipif(not hasattr(os, "fork") or sys.platform == "win32", reason="needs a POSIX pseudo-terminal")
def test_a_run_in_a_terminal_shows_the_bar(fmu_dir, tmp_path):
    import fcntl
    import pty
    import struct
    import termios

    argv = [sys.executable, "-m", "cosim.tools.cli", "run", "nominal", "--stop-time", "0.5",
            "--fmu-dir", str(fmu_dir), "--out", str(tmp_path / "out")]
    pid, fd = pty.fork()
    if pid == 0:  # pragma: no cover - the child
        try:
            # tqdm sizes its bar to the terminal; a new pty is 0 columns wide
            fcntl.ioctl(1, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
            os.chdir(tmp_path)
            os.execv(sys.executable, argv)
        finally:
            os._exit(127)
    seen = b""
    while True:
        try:
            chunk = os.read(fd, 4096)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        seen += chunk
    _, status = os.waitpid(pid, 0)
    text = seen.decode("utf-8", "replace")
    assert os.waitstatus_to_exitcode(status) == 0, text
    assert "500/500" in text and "step/s" in text


@pytest.mark.parametrize("tty, flags, expected", [(True, (), True), (True, ("--no-progress",), False),
                                                  (False, (), False)])
def test_demo_passes_a_bar_to_its_runs_in_a_terminal(tmp_path, monkeypatch, tty, flags, expected):
    from cosim.experiments import demo

    seen = {}
    monkeypatch.setattr(demo, "demo", lambda **kw: seen.update(kw) or 0)
    stderr = io.StringIO()
    stderr.isatty = lambda: tty
    monkeypatch.setattr(sys, "stderr", stderr)
    assert cli.main(["demo", "--out", str(tmp_path), *flags]) == 0
    assert seen["progress"] is expected
