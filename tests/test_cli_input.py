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
import re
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


# -- corrupt FMUs ----------------------------------------------------------------------------------
def fmu_copies(fmu_dir, folder, junk=()):
    """``folder`` holding the session's FMUs, the models in ``junk`` replaced by a text file."""
    import shutil

    folder.mkdir()
    for fmu in fmu_dir.glob("*.fmu"):
        if fmu.stem in junk:
            (folder / fmu.name).write_text("junk\n")
        else:
            shutil.copy(fmu, folder / fmu.name)
    return folder


@pytest.mark.parametrize("command", [
    ("run", "nominal", "--stop-time", 0.01),
    ("run", "nominal", "--stop-time", 0.01, "--set", "plant.K[1]=300"),
    ("report", "--scenario", "nominal", "--controller", "pd", "--stop-time", 0.01),
    ("ssp",),
    ("sweep", "robustness", "--samples", 1, "--workers", 0, "--stop-time", 0.01),
    ("learn", "nominal", "--controller", "pd", "--periods", 1, "--workers", 0),
])
def test_a_corrupt_fmu_is_named_with_its_component_before_anything_runs(fmu_dir, tmp_path, capsys,
                                                                         empty_tempdir, command):
    bad = fmu_copies(fmu_dir, tmp_path / "bad", junk=("FlexibleJointRobot",))
    out = tmp_path / ("loop.ssp" if command[0] == "ssp" else "out")
    err = usage_error(capsys, *command, "--fmu-dir", bad, "--out", out)
    assert err == (f"flexcosim {command[0]}: error: {bad / 'FlexibleJointRobot.fmu'} (component plant) "
                   f"is not an FMU: not a ZIP archive")
    assert not out.exists()
    assert list(empty_tempdir.iterdir()) == []


def test_a_corrupt_controller_fmu_names_the_controllers_it_is_for(fmu_dir, tmp_path, capsys):
    bad = fmu_copies(fmu_dir, tmp_path / "bad", junk=("CompositeNNController",))
    err = usage_error(capsys, "report", "--controller", "pd", "--controller", "composite", "--controller", "aim",
                      "--fmu-dir", bad, "--out", tmp_path / "out")
    assert err.endswith(f"{bad / 'CompositeNNController.fmu'} (component ctrl, controllers pd, composite) "
                        f"is not an FMU: not a ZIP archive")
    # an FMU whose archive lacks the modelDescription is refused the same way
    with zipfile.ZipFile(bad / "CompositeNNController.fmu", "w") as archive:
        archive.writestr("binaries/readme.txt", "no model description")
    err = usage_error(capsys, "run", "nominal", "--fmu-dir", bad, "--out", tmp_path / "out")
    assert err.endswith("(component ctrl, controller composite) is not an FMU: a ZIP archive without "
                        "modelDescription.xml")


def test_a_corrupt_fmu_inside_an_ssp_is_named(fmu_dir, tmp_path, capsys, empty_tempdir):
    good = tmp_path / "loop.ssp"
    assert main(capsys, "ssp", "--fmu-dir", fmu_dir, "--out", good)[0] == 0
    bad = tmp_path / "junk.ssp"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(bad, "w") as dst:
        for item in src.infolist():
            data = b"junk\n" if item.filename == "resources/FlexibleJointRobot.fmu" else src.read(item)
            dst.writestr(item, data)
    err = usage_error(capsys, "simulate", bad, "--stop-time", 0.01, "--out", tmp_path / "out")
    assert err == ("flexcosim simulate: error: junk.ssp: resources/FlexibleJointRobot.fmu (component plant) "
                   "is not an FMU: not a ZIP archive")
    assert not (tmp_path / "out").exists()
    assert list(empty_tempdir.iterdir()) == []
    (tmp_path / "text.ssp").write_text("junk\n")
    assert usage_error(capsys, "simulate", tmp_path / "text.ssp", "--out", tmp_path / "out") == (
        f"flexcosim simulate: error: {tmp_path / 'text.ssp'} is not an SSP archive: not a ZIP archive")


def test_the_master_refuses_a_corrupt_fmu_and_leaves_no_folder(fmu_dir, tmp_path, empty_tempdir):
    from cosim.engine import UnsupportedFMUError
    from cosim.experiments.runs import run_scenario

    bad = fmu_copies(fmu_dir, tmp_path / "bad", junk=("CompositeNNController",))
    # the plant, instantiated first, is freed and its unpacked folder removed too
    with pytest.raises(UnsupportedFMUError, match=r"CompositeNNController.fmu \(component ctrl\) is not an "
                                                  r"FMU: not a ZIP archive"):
        run_scenario("nominal", "composite", bad, stop_time=0.01)
    assert list(empty_tempdir.iterdir()) == []


# -- missing FMUs: one rule ------------------------------------------------------------------------
def test_a_users_fmu_dir_is_never_written_without_build(fmu_dir, tmp_path, capsys):
    import shutil

    part = tmp_path / "part"
    part.mkdir()
    shutil.copy(fmu_dir / "FlexibleJointRobot.fmu", part)
    before = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in part.iterdir()}
    for command in (("report", "--stop-time", 0.01), ("ssp",), ("sweep", "stiffness", "--samples", 1),
                    ("learn", "nominal"), ("run", "nominal")):
        out = tmp_path / ("x.ssp" if command[0] == "ssp" else "out")
        err = usage_error(capsys, *command, "--fmu-dir", part, "--out", out)
        assert "CompositeNNController.fmu" in err and f"not found in {part}: run `flexcosim build --out {part}` " \
                                                       "first (or add --build to build" in err, err
        assert not out.exists()
    assert {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in part.iterdir()} == before

    # --build adds what is missing and leaves the plant FMU as it was
    code, out, err = main(capsys, "ssp", "--fmu-dir", part, "--build", "--out", tmp_path / "loop.ssp")
    assert code == 0, err
    assert err == f"flexcosim ssp: CompositeNNController.fmu not in {part}: building it there\n"
    assert (part / "FlexibleJointRobot.fmu").stat().st_mtime_ns == before["FlexibleJointRobot.fmu"][0]
    assert (part / "FlexibleJointRobot.fmu").read_bytes() == before["FlexibleJointRobot.fmu"][1]
    assert zipfile.is_zipfile(part / "CompositeNNController.fmu")
    assert not (part / "AdaptiveManifoldController.fmu").exists()  # not needed by this loop


def test_without_fmu_dir_the_default_folder_gets_what_is_missing(fmu_dir, tmp_path, capsys, monkeypatch):
    import shutil

    monkeypatch.chdir(tmp_path)
    default = tmp_path / "build" / "fmus"
    default.mkdir(parents=True)
    for name in ("FlexibleJointRobot", "AdaptiveManifoldController"):
        shutil.copy(fmu_dir / f"{name}.fmu", default)
    code, out, err = main(capsys, "ssp", "--out", "loop.ssp")
    assert code == 0, err
    assert err == "flexcosim ssp: CompositeNNController.fmu not in build/fmus: building it there\n"
    assert zipfile.is_zipfile(default / "CompositeNNController.fmu") and zipfile.is_zipfile("loop.ssp")
    # nothing missing, nothing said
    assert main(capsys, "ssp", "--out", "loop.ssp") == (0, "loop.ssp\n", "")


# -- --set and arrays ------------------------------------------------------------------------------
def test_set_with_an_array_name_sets_every_joint_and_records_each(fmu_dir, tmp_path, capsys):
    from fmpy.util import read_csv

    code, _, err = main(capsys, "run", "nominal", "--stop-time", 0.2, "--fmu-dir", fmu_dir, "--out", tmp_path / "r",
                        "--set", "plant.K=30", "--set", "ctrl.Kv=35", "--set", "ctrl.Kv[2]=40")
    assert code == 0, err
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert metrics["overrides"] == {"plant.K[1]": 30.0, "plant.K[2]": 30.0, "ctrl.Kv[1]": 35.0, "ctrl.Kv[2]": 40.0}
    result = read_csv(str(tmp_path / "r" / "results.csv"))
    # both springs are the ones set (fitted to the motor equation (2))
    assert spring_stiffness(result, 1) == pytest.approx(30.0, rel=2e-3)
    assert spring_stiffness(result, 2) == pytest.approx(30.0, rel=2e-3)

    # a later bare name wins over an earlier element
    path = tmp_path / "loop.ssp"
    assert main(capsys, "ssp", "--fmu-dir", fmu_dir, "--out", path, "--set", "ctrl.Kv[2]=40",
                "--set", "ctrl.Kv=35")[0] == 0
    with zipfile.ZipFile(path) as z:
        ctrl = z.read("resources/ctrl.ssv").decode()
    for i in (1, 2):
        assert f'<ssv:Parameter name="Kv[{i}]">\n      <ssv:Real value="35.0" />' in ctrl

    code, _, err = main(capsys, "report", "--scenario", "nominal", "--controller", "pd", "--stop-time", 0.05,
                        "--fmu-dir", fmu_dir, "--out", tmp_path / "rep", "--set", "ctrl.Lambda=6")
    assert code == 0, err
    assert "`ctrl.Lambda[1] = 6.0`, `ctrl.Lambda[2] = 6.0`" in (tmp_path / "rep" / "report.md").read_text()


@pytest.mark.parametrize("assignment, message", [
    ("ctrl.Kvv=1", "has no variable 'Kvv'; did you mean Kv?"),
    ("ctrl.qdd=1", "has no variable 'qdd'; did you mean qd, dqd?"),  # unconnected inputs, by array
    ("ctrl.Lambda=0", "ctrl.Lambda=0: Lambda[1] of CompositeNNController must be > 0.0, got 0.0"),
    ("ctrl.tau=1", "tau[1] of CompositeNNController is an output; only parameters and inputs can be set"),
    ("ctrl.dq=1", "dq[1] of CompositeNNController is an input connected to plant.dq[1]"),
    ("Kv=1", "no instance in 'Kv'; names are plant.<variable> (FlexibleJointRobot) and ctrl.<variable> "
             "(CompositeNNController); did you mean ctrl.Kv?"),
])
def test_set_checks_every_element_of_an_array(fmu_dir, tmp_path, capsys, assignment, message):
    err = usage_error(capsys, "run", "nominal", "--fmu-dir", fmu_dir, "--out", tmp_path / "out", "--set", assignment)
    assert message in err, err


@pytest.mark.parametrize("assignment", ["ctrl.W0norm=1", "ctrl.ta=1", "plant.dq0=1"])
def test_set_suggests_only_what_it_can_set(fmu_dir, capsys, tmp_path, assignment):
    # W0_norm and tau[i] are outputs, dq[i] the plant's outputs: none of them can be set
    err = usage_error(capsys, "run", "nominal", "--fmu-dir", fmu_dir, "--out", tmp_path / "out", "--set", assignment)
    assert "has no variable" in err
    for output in ("W0_norm", "tau[1]", "dq[1]", "dqf[1]"):
        assert output not in err, err


# -- outputs checked first -------------------------------------------------------------------------
@pytest.mark.parametrize("command, kind", [
    (("run", "nominal"), "folder"), (("report",), "folder"), (("ssp",), "file"),
    (("sweep", "stiffness"), "folder"), (("learn", "nominal"), "folder"), (("simulate", "loop.ssp"), "folder"),
    (("demo",), "folder"), (("build",), "folder"), (("longrun",), "folder"),
])
def test_out_is_checked_before_running(fmu_dir, tmp_path, capsys, monkeypatch, command, kind):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "loop.ssp").write_text("")  # exists, and is checked only after --out
    # `ssp` adds .ssp to a name without it: the taken name has it already
    taken = tmp_path / ("taken.ssp" if kind == "file" else "taken")
    if kind == "folder":
        taken.write_text("")
    else:
        taken.mkdir()
    err = usage_error(capsys, *command, "--out", taken)
    assert err == f"flexcosim {command[0]}: error: --out {taken}: is " + (
        "a file, not a folder" if kind == "folder" else "a folder, not a file")
    inside = tmp_path / "loop.ssp" / ("x.ssp" if kind == "file" else "x")
    err = usage_error(capsys, *command, "--out", inside)
    assert err.endswith(f"--out {inside}: is inside {tmp_path / 'loop.ssp'}, which is a file")
    assert not (tmp_path / "build").exists() and not (tmp_path / "results").exists()


def test_an_unwritable_out_folder_is_refused_before_running(fmu_dir, tmp_path, capsys, monkeypatch):
    from cosim.tools import arguments

    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    if os.geteuid() == 0:
        # root writes whatever the mode bits say: answer as the kernel does for everyone else
        real = os.access
        monkeypatch.setattr(arguments.os, "access",
                            lambda p, mode: False if (mode & os.W_OK and os.path.samefile(p, locked))
                            else real(p, mode))
    try:
        for command in (("run", "nominal", "--fmu-dir", fmu_dir, "--out", locked / "run"),
                        ("ssp", "--fmu-dir", fmu_dir, "--out", locked / "a" / "loop.ssp"),
                        ("bench", "--json", locked / "bench.json"),
                        ("bench", "--markdown", locked / "bench.md")):
            err = usage_error(capsys, *command)
            assert err.endswith(f": cannot write into {locked}"), err
    finally:
        locked.chmod(0o755)
    assert list(locked.iterdir()) == []


# -- exit statuses ---------------------------------------------------------------------------------
def test_check_exits_1_on_problems_and_takes_folders(tmp_path, capsys):
    folder = tmp_path / "fmus"
    folder.mkdir()
    (folder / "a.fmu").write_text("junk\n")
    (folder / "b.fmu").write_text("junk\n")
    (folder / "notes.txt").write_text("not an FMU, not looked at\n")
    code, out, err = main(capsys, "check", folder / "a.fmu")
    assert (code, err) == (1, "")
    assert out.splitlines()[-1] == "1 problem in 1 FMU"
    assert "problem: a.fmu: validate: " in out
    code, out, _ = main(capsys, "check", folder)
    assert code == 1 and out.splitlines()[-1] == "2 problems in 2 FMUs"
    # the folder's two .fmu files, each one problem line (no column: neither is an FMU)
    assert out.splitlines()[:-1] == ["problem: a.fmu: validate: not an FMU: not a ZIP archive",
                                     "problem: b.fmu: validate: not an FMU: not a ZIP archive"]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert usage_error(capsys, "check", empty) == f"flexcosim check: error: {empty}: a folder without .fmu files"
    assert usage_error(capsys, "check", tmp_path / "nothing") == (
        f"flexcosim check: error: {tmp_path / 'nothing'}: no such file or folder")


def test_the_exit_statuses_are_in_the_help():
    text = cli._parser().format_help()
    assert "``" not in text
    assert "exit status: 0 done; 1 a failure while running, or problems found by `check`" in text
    assert "2 bad input" in text and "130 interrupted" in text
    from cosim.tools import arguments

    assert "130  interrupted (Ctrl-C)" in arguments.__doc__


# -- short runs ------------------------------------------------------------------------------------
def test_learn_over_one_period_shows_one_column_and_no_ratio(fmu_dir, tmp_path, capsys):
    # a reference of period 0.5 s keeps the run short; one period is one period whatever its length
    code, out, err = main(capsys, "learn", "nominal", "--controller", "pd", "--periods", 1, "--workers", 0,
                          "--fmu-dir", fmu_dir, "--out", tmp_path / "l", "--no-progress",
                          "--reference", f"sine:A=0.2,0.2;omega={4 * np.pi!r};offset=0,0")
    assert code == 0, err
    head, table = out.split("\n\n")[:2]
    assert head.startswith("One period (0.5 s, 1 ms communication step): nothing to compare it with")
    columns = [c.strip() for c in table.splitlines()[0].strip("|").split("|")]
    assert columns == ["scenario", "controller", "RMS e1, P1", "RMS e2, P1", "RMS tau1, P1", "RMS tau2, P1",
                       "burst tau1/tau2, P1", "W0, W1, P1", "status"]
    assert "P1/P1" not in out and "nan" not in out.lower() and "1 periods" not in out
    row = [c.strip() for c in table.splitlines()[2].strip("|").split("|")]
    assert row[:2] == ["nominal", "pd"] and float(row[2]) > 0 and row[-1] == "ok"


def test_plot_of_one_period_has_whole_number_ticks(tmp_path):
    from cosim.experiments.learning import plot_curves

    rows = [{"controller": "pd", "status": "ok", "period_rows": [
        {"period": 1, "rms_e_1": 0.04, "rms_e_2": 0.03, "rms_tau_1": 40.0, "rms_tau_2": 30.0, "W0_norm": 2.0}]}]
    import matplotlib.pyplot as plt

    captured = {}
    real_close = plt.close

    def keep(fig=None):
        captured["fig"] = fig
        return real_close(fig)

    plt.close = keep
    try:
        plot_curves(rows, tmp_path / "one.png", "one period")
    finally:
        plt.close = real_close
    axis = captured["fig"].axes[-1]
    ticks = [t for t in axis.get_xticks() if axis.get_xlim()[0] <= t <= axis.get_xlim()[1]]
    assert ticks == [1.0]
    # the weight norm of a single period is drawn (a marker, not a line of one point)
    assert any(line.get_marker() == "o" and list(line.get_ydata()) == [2.0] for line in axis.get_lines())


def test_a_sweep_shorter_than_the_metric_window_reports_the_whole_run(fmu_dir, tmp_path, capsys):
    out = tmp_path / "mc"
    code, printed, err = main(capsys, "sweep", "robustness", "--samples", 2, "--workers", 0, "--stop-time", 1,
                              "--fmu-dir", fmu_dir, "--out", out, "--no-progress")
    assert code == 0, err
    assert "nan" not in printed.lower()
    lines = [line for line in printed.splitlines() if "RMS |e|" in line]
    assert len(lines) == 2
    for line in lines:
        assert "RMS |e| (whole run; the runs end before t = 5 s) mean " in line and "(2/2 bounded)" in line
    info = json.loads((out / "summary.json").read_text())
    assert info["error_window"] == "whole run; the runs end before t = 5 s"
    assert all(s["metric"] == "rms_e" and s["mean"] > 0 for s in info["spread"])


def test_bench_without_ecos_prints_no_ecos_ratio_and_rounded_figures(fmu_dir, tmp_path, capsys):
    path = tmp_path / "bench.json"
    # the peers' and robots' sections have tests of their own (tests/test_bench.py)
    code, out, err = main(capsys, "bench", "--fmu-dir", fmu_dir, "--no-ecos", "--no-peers", "--no-robots",
                          "--stop-time", 0.02, "--repeats", 1, "--memory-steps", 0, "--accuracy-stop-time", 0.05,
                          "--json", path)
    assert code == 0, err
    assert not re.search(r"\bnan\b", out.lower()) and "ecos" not in out.lower(), out
    assert not re.search(r"\d\.\d{5,}", out), out  # every figure rounded
    assert "nominal tracking (0.05 s, ok): RMS e over the whole run " in out
    res = json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"bench.json holds {c}"))
    assert "ecos_us" not in res and "ratio_gs_ecos" not in res and res["ratio_gs_floor"] > 0


def test_bench_skips_ecos_with_a_note_when_ecospy_is_missing(fmu_dir, tmp_path):
    # sys.modules[name] = None is Python's own way of making a module unimportable: find_spec
    # answers None and import raises ModuleNotFoundError, as on an install without the test extras
    blocker = tmp_path / "no_ecospy"
    blocker.mkdir()
    (blocker / "sitecustomize.py").write_text('import sys\nsys.modules["ecospy"] = None\n')
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(blocker), os.environ.get("PYTHONPATH")])))
    # the peers (short runs: ecos must be "not found" there too), not the robots
    proc = subprocess.run([sys.executable, "-m", "cosim.tools.cli", "bench", "--fmu-dir", str(fmu_dir),
                           "--no-robots", "--peer-stop-time", "0.5",
                           "--stop-time", "0.02", "--repeats", "1", "--memory-steps", "0",
                           "--accuracy-stop-time", "0.05", "--json", "bench.json"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "note: Ecos is not timed: ecospy is not installed (`pip install ecospy`)" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert "ratio GS/ecos" not in proc.stdout and not re.search(r"\bnan\b", proc.stdout.lower())
    assert "Ecos not timed: ecospy is not installed" in proc.stdout
    res = json.loads((tmp_path / "bench.json").read_text())
    assert res["ecos_skipped"] == "ecospy is not installed (`pip install ecospy`)" and "ecos_us" not in res


# -- help and option names -------------------------------------------------------------------------
def test_run_help_names_the_positional_and_what_each_arm_takes(capsys):
    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "SCENARIO the scenario: the paper's arm: nominal, robustness, stiff, soft, lambda-literal; " \
           "a robot (--robot): nominal, stiff, soft, payload" in text
    assert "--controller CONTROLLER the controller: the paper's arm: composite, rigid, pd," in text
    assert "(default: composite)" in text and "(default: gauss-seidel)" in text
    assert "pip install 'flexjoint-cosim[robots]' (from a clone: pip install -e '.[robots]')" in text


def test_every_option_with_a_default_shows_it():
    import argparse

    parser = cli._parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    for name, sub in commands.items():
        formatter = sub._get_formatter()
        for action in sub._actions:
            default = action.default
            if not action.option_strings or action.nargs == 0 or default is None or default == []:
                continue
            shown = formatter._expand_help(action) if action.help else ""
            assert "default" in shown, f"flexcosim {name} {action.option_strings[0]}: {shown!r}"


def test_a_paper_scenario_of_a_robot_is_named_as_the_positional(capsys):
    assert usage_error(capsys, "run", "payload") == (
        "flexcosim run: error: scenario payload does not exist for --robot paper; "
        "choose from nominal, robustness, stiff, soft, lambda-literal")


def test_the_robots_hint_says_how_to_install_from_a_clone(monkeypatch):
    import importlib.metadata

    from cosim import robots

    real = importlib.metadata.distribution

    def without_robot_data(name):
        if name == "example-robot-data":
            raise importlib.metadata.PackageNotFoundError(name)
        return real(name)

    monkeypatch.setattr(robots.importlib.metadata, "distribution", without_robot_data)
    with pytest.raises(robots.RobotError) as info:
        robots.example_robot_data_file("robots/ur_description/urdf/ur5_robot.urdf")
    assert str(info.value) == ("this robot needs example-robot-data: pip install 'flexjoint-cosim[robots]' "
                               "(from a clone: pip install -e '.[robots]')")


@pytest.mark.parametrize("args, message", [
    (("sweep", "stiffness", "--k-range", "100", "10"), "--k-range 100 10: KMIN must be <= KMAX"),
    (("sweep", "robustness", "--inertia", "0.02"), "--inertia belongs to sweep stiffness"),
    (("sweep", "stiffness", "--periods", "2"), "--periods belongs to sweep gains"),
    (("sweep", "gains", "--grid", "foo=1"), "--grid foo=1: unknown setting 'foo'; choose from Lambda, Kv,"),
    (("sweep", "gains", "--plant", "foo"), "--plant foo: expected a scenario (nominal, robustness,"),
    (("sweep", "gains", "--select", "soft"), "--select soft is not among the plants run (nominal, stiff, "
                                             "robustness, K=50); add it with --plant soft"),
    (("sweep", "stiffness", "--speedup", "--workers", "0"), "--speedup compares 1 worker with a local cluster"),
    (("sweep", "robustness", "--seed", "-1"), "--seed -1 must be >= 0"),
    (("sweep", "payload", "--payload", "-1"), "--payload -1.0 must be >= 0"),
    (("longrun", "--finalists", "0"), "--finalists 0 must be >= 1"),
    (("bench", "--stop-time", "0.0005"), "--stop-time 0.0005 must be a whole number of the bench's 1 ms steps"),
    (("bench", "--build"), "--build builds the FMUs into --fmu-dir: give the folder too"),
    (("run", "nominal", "--reference", "foo"), "--reference 'foo': give sine:..., multisine:..., p2p:..., "
                                               "random:SEED or a .csv file"),
])
def test_a_bad_value_names_its_option(tmp_path, capsys, args, message):
    out = () if args[0] == "bench" else ("--out", tmp_path / "out")  # bench writes --json, --markdown
    err = usage_error(capsys, *args, *out)
    assert err.startswith(f"flexcosim {args[0]}: error: {message}"), err
    assert not (tmp_path / "out").exists()
