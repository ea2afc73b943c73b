"""``--robot`` on the command line: an n-joint arm end to end (build, run, report, ssp, demo).

Needs the ``robots`` extra (Pinocchio, example-robot-data); the UR5's FMUs
are built once for the module.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("pinocchio")

from cosim.engine import simulate  # noqa: E402
from cosim.engine.ssp import read_ssp  # noqa: E402
from cosim.tools.cli import main  # noqa: E402
from cosim.robots import robot_spec  # noqa: E402


@pytest.fixture(scope="module")
def ur5_fmus(tmp_path_factory):
    out = tmp_path_factory.mktemp("ur5_fmus")
    assert main(["build", "--robot", "ur5", "--out", str(out)]) == 0
    return out


def test_build_makes_six_joint_fmus_with_the_urdf_inside(ur5_fmus):
    import zipfile

    with zipfile.ZipFile(ur5_fmus / "FlexibleJointRobot.fmu") as zf:
        names = zf.namelist()
        md = zf.read("modelDescription.xml").decode()
    assert any(n.startswith("resources/") and n.endswith(".urdf") for n in names)
    for port in ("tau[6]", "tau_load[6]", "q[6]", "dq[6]", "qf[6]", "dqf[6]"):
        assert f'name="{port}"' in md
    assert 'name="q[7]"' not in md


def test_run_on_ur5_tracks_with_every_joint_in_the_metrics(ur5_fmus, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "nominal", "--robot", "ur5", "--fmu-dir", str(ur5_fmus), "--stop-time", "0.5",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "joint 6:" in text and "status: ok" in text
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["robot"] == "ur5"
    for i in range(1, 7):
        assert metrics[f"joint{i}"]["max_e"] < 0.1
    assert (out / "tracking_error.png").stat().st_size > 0


def test_report_table_has_a_column_pair_per_joint(ur5_fmus, tmp_path):
    out = tmp_path / "report"
    assert main(["report", "--robot", "ur5", "--fmu-dir", str(ur5_fmus), "--scenario", "nominal",
                 "--controller", "pd", "--stop-time", "0.2", "--out", str(out), "--no-progress"]) == 0
    header = (out / "report.md").read_text().splitlines()[2]
    assert "RMS e6 | max e6" in header and "peak tau6" in header


def test_ssp_of_a_robot_runs_in_our_master(ur5_fmus, tmp_path):
    path = tmp_path / "ur5.ssp"
    assert main(["ssp", "--robot", "ur5", "--fmu-dir", str(ur5_fmus), "--scenario", "stiff",
                 "--out", str(path)]) == 0
    system, _ = read_ssp(path)
    assert len(system.connection_list()) == 6 * 5
    assert system.parameters["plant.K[6]"] > 0
    result = simulate(system, 0.05, 1e-3, outputs=["plant.q[6]", "ctrl.tau[6]", "ctrl.e[6]"])
    assert np.all(np.isfinite(result["plant.q[6]"]))
    # the stiff scenario's parameters reached the plant, and the loop tracks from rest at the offset
    assert system.parameters["plant.K[6]"] == pytest.approx(3 * robot_spec("ur5")[0].K[5])
    assert np.abs(result["ctrl.e[6]"]).max() < 0.05


@pytest.mark.parametrize("args, message", [
    (["--robot", "no-such-arm"], "--robot no-such-arm"),
    (["--robot", "nowhere.urdf"], "nowhere.urdf"),
])
def test_a_robot_that_cannot_be_used_is_a_one_line_usage_error(args, message, tmp_path, capsys):
    assert main(["build", *args, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_scenario_or_controller_of_the_other_arm_is_refused(ur5_fmus, capsys):
    assert main(["run", "robustness", "--robot", "ur5", "--fmu-dir", str(ur5_fmus)]) == 2
    assert "scenario robustness does not exist for --robot ur5" in capsys.readouterr().err
    assert main(["run", "payload", "--fmu-dir", str(ur5_fmus)]) == 2
    assert main(["run", "nominal", "--robot", "ur5", "--controller", "aim-true", "--fmu-dir", str(ur5_fmus)]) == 2


def test_payload_sweep_rows_match_single_runs(ur5_fmus, tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sweep", "payload", "--robot", "ur5", "--fmu-dir", str(ur5_fmus), "--payload", "0", "4",
                 "--k-scale", "1", "--controller", "pd", "--stop-time", "0.2", "--workers", "0",
                 "--no-progress", "--out", str(out)]) == 0
    rows = [json.loads(line) for line in (out / "rows.jsonl").read_text().splitlines()[1:]]
    assert [(r["payload"], r["k_scale"], r["status"]) for r in rows] == [(0.0, 1.0, "ok"), (4.0, 1.0, "ok")]
    assert (out / "rms_vs_payload.png").stat().st_size > 0
    single = tmp_path / "single"
    assert main(["run", "nominal", "--robot", "ur5", "--controller", "pd", "--fmu-dir", str(ur5_fmus),
                 "--stop-time", "0.2", "--set", "plant.payload=4", "--out", str(single)]) == 0
    metrics = json.loads((single / "metrics.json").read_text())
    for i in range(1, 7):
        assert rows[1][f"peak_tau_{i}"] == metrics[f"joint{i}"]["peak_tau"]
    # a payload pulls the arm down: the shoulder and elbow need more torque
    assert rows[1]["peak_tau_2"] > rows[0]["peak_tau_2"]
    assert main(["sweep", "payload", "--fmu-dir", str(ur5_fmus)]) == 2
    assert "sweep payload is for a robot" in capsys.readouterr().err


def test_bench_times_the_robot_against_the_two_link_loop(tmp_path, capsys):
    path = tmp_path / "bench.json"
    assert main(["bench", "--robot", "ur5", "--stop-time", "0.02", "--repeats", "1", "--json", str(path)]) == 0
    table = capsys.readouterr().out
    assert table.startswith("| loop | joints | us per 1 ms step | x two-link (range) | peak RSS [MB] |")
    loops = json.loads(path.read_text())["loops"]
    assert [(loop["robot"], loop["joints"]) for loop in loops] == [("paper", 2), ("ur5", 6)]
    assert loops[0]["ratio"] == 1.0 and loops[1]["us_per_step"] > 0
    # each loop's own child: the robot's loads Pinocchio and a larger model
    assert loops[1]["peak_rss_mb"] > loops[0]["peak_rss_mb"] > 10


def test_panda_fmus_pass_the_compliance_checks(tmp_path, capsys):
    # seven joints, locked fingers; the composite FMU's declared dependencies are seen only
    # at the smaller probe swings (its corrective network saturates at the first)
    out = tmp_path / "panda"
    assert main(["build", "--robot", "panda", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["check", "--robot", "panda", "--fmu-dir", str(out), "--no-c-host"]) == 0
    assert capsys.readouterr().out.strip().endswith("0 problems in 3 FMUs")


ISOLATED_HOST = """
import sys
for top in ("plant_fmu", "controller_fmu", "cosim"):
    sys.modules[top] = None  # the project is not importable: all must come from the FMU
from fmpy import simulate_fmu
result = simulate_fmu(sys.argv[1], stop_time=0.01, output_interval=1e-3, output=["q[6]"])
print(len(result))
"""


@pytest.mark.parametrize("model", ["FlexibleJointRobot", "CompositeNNController", "AdaptiveManifoldController"])
def test_robot_fmus_run_where_the_project_is_not_importable(ur5_fmus, model):
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", ISOLATED_HOST, str(ur5_fmus / f"{model}.fmu")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-1] == "11"


def test_container_of_the_ur5_loop_is_our_jacobi_master(ur5_fmus, tmp_path):
    """Six joints: the plant's 24 states, 6 torques, 6 errors and 6 references as outputs, equal to our
    Jacobi master."""
    from fmpy import read_model_description, simulate_fmu

    from cosim.experiments.arms import arm
    from cosim.experiments.container import container_outputs
    from cosim.experiments.runs import loop_system

    out = tmp_path / "ur5_loop.fmu"
    assert main(["container", "--robot", "ur5", "--fmu-dir", str(ur5_fmus), "--out", str(out),
                 "--stop-time", "0.1"]) == 0
    # with a logger of its own, as tests/test_container.py explains
    rows = simulate_fmu(str(out), stop_time=0.1, step_size=1e-3, output_interval=1e-3, logger=lambda *args: None)
    parameters = {v.name for v in read_model_description(str(out)).modelVariables if v.causality == "parameter"}
    assert {"plant.K[6]", "ctrl.Kv[6]", "ctrl.offset[6]", "ctrl.omega"} <= parameters
    outputs = container_outputs(6)
    assert len(outputs) == 7 * 6 and set(rows.dtype.names) == {"time", *outputs}
    assert {"q_d[1]", "q_d[6]"} <= set(outputs)
    ours = simulate(loop_system("nominal", "composite", ur5_fmus, arm=arm("ur5")), 0.1, 1e-3, algorithm="jacobi",
                    progress=False)
    for name, (component, variable) in outputs.items():
        assert np.max(np.abs(rows[name] - ours[f"{component}.{variable}"])) <= 1e-9, name
