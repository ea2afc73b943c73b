"""A user's reference: sine, multi-sine and CSV tables, fed by the master as an input table.

The table's derivatives are checked against the exact ones of a known trajectory, bad files
against their one-line messages, and the co-simulation on a reference against the in-process
loop the long-run study runs (to 1e-9 rad).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from controller_fmu.reference import SineReference
from cosim.experiments.references import (MultiSine, ReferenceError, Sine, TableReference, parse_reference,
                                          random_multisine)
from cosim.tools.cli import main


def test_sine_is_the_fmus_internal_reference_bit_for_bit():
    ref = parse_reference("sine:A=1,1.5;omega=0.6283185307179586")
    inner = SineReference((1.0, 1.5), 0.6283185307179586)
    for t in (0.0, 0.37, 12.5, 999.999):
        assert ref.evaluate(t) == inner.evaluate(t)
    assert ref.period == pytest.approx(10.0)
    table = ref.sample(np.array([0.37, 12.5]))
    assert table[0, 0].tolist() == pytest.approx(list(inner.evaluate(0.37)[0]), rel=1e-15)


def test_multisine_derivatives_are_exact():
    ref = parse_reference("multisine:omega=0.3,0.9;A1=1,0.2;A2=0.5,0.4;phase1=0,1;phase2=0.5,0;offset=0.1,-0.2")
    t = np.linspace(0.0, 30.0, 3001)
    q, dq, ddq = ref.sample(t)
    expected = 0.1 + np.sin(0.3 * t) + 0.2 * np.sin(0.9 * t + 1.0)
    np.testing.assert_allclose(q[:, 0], expected, atol=1e-14)
    np.testing.assert_allclose(dq[:, 1], 0.5 * 0.3 * np.cos(0.3 * t + 0.5) + 0.4 * 0.9 * np.cos(0.9 * t),
                               atol=1e-14)
    np.testing.assert_allclose(ddq[:, 1], -0.5 * 0.09 * np.sin(0.3 * t + 0.5) - 0.4 * 0.81 * np.sin(0.9 * t),
                               atol=1e-14)
    assert ref.period == pytest.approx(2 * math.pi / 0.3)          # 0.9 is a multiple of 0.3
    assert parse_reference("multisine:omega=0.3,0.7;A1=1,1;A2=1,1").period is None


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_multisine_stays_within_its_limits_and_is_repeatable(seed):
    ref = random_multisine(seed, q_limit=(2.0, 3.0), rate_limit=(1.0, 1.5))
    assert random_multisine(seed) == ref
    t = np.arange(0.0, ref.period, 1e-3)
    q, dq, _ = ref.sample(t)
    assert np.all(np.abs(q).max(0) <= np.array([2.0, 3.0]) * (1 + 1e-9))
    assert np.all(np.abs(dq).max(0) <= np.array([1.0, 1.5]) * (1 + 1e-9))
    # one of the two limits binds on each joint
    binds = np.isclose(np.abs(q).max(0), [2.0, 3.0]) | np.isclose(np.abs(dq).max(0), [1.0, 1.5])
    assert binds.all()
    np.testing.assert_allclose(ref.sample(t + ref.period)[0], q, atol=1e-9)   # it repeats


def _write(path, header, rows):
    path.write_text(",".join(header) + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return path


def test_csv_of_positions_gets_its_derivatives_from_a_smoothing_spline(tmp_path):
    t = np.arange(0.0, 20.0 + 1e-9, 0.01)
    q1, q2 = 0.5 * np.sin(0.8 * t), 0.3 * np.cos(0.5 * t)
    f = _write(tmp_path / "q.csv", ["time", "qd[1]", "qd[2]"], zip(t, q1, q2))
    ref = parse_reference(str(f))
    assert isinstance(ref, TableReference) and ref.end_time() == 20.0 and ref.period is None
    inner = np.linspace(1.0, 19.0, 500)          # away from the ends, where a spline has less to go on
    q, dq, ddq = ref.sample(inner)
    np.testing.assert_allclose(q[:, 0], 0.5 * np.sin(0.8 * inner), atol=1e-6)
    np.testing.assert_allclose(dq[:, 0], 0.4 * np.cos(0.8 * inner), atol=1e-4)
    np.testing.assert_allclose(ddq[:, 1], -0.075 * np.cos(0.5 * inner), atol=1e-3)
    assert "smoothing spline" in ref.describe()


def test_csv_with_rates_and_accelerations_uses_them(tmp_path):
    t = np.linspace(0.0, 10.0, 101)
    cols = [t, np.sin(t), t * 0, np.cos(t), t * 0, -np.sin(t), t * 0]
    f = _write(tmp_path / "full.csv", ["time", "qd[1]", "qd[2]", "dqd[1]", "dqd[2]", "ddqd[1]", "ddqd[2]"],
               zip(*cols))
    ref = TableReference.from_csv(f)
    q, dq, ddq = ref.sample(t)
    np.testing.assert_allclose(dq[:, 0], np.cos(t), atol=1e-14)          # the file's own values at its rows
    np.testing.assert_allclose(ddq[:, 0], -np.sin(t), atol=1e-14)
    assert "from the file" in ref.describe()


@pytest.mark.parametrize("header, rows, fragment", [
    (["t", "qd[1]", "qd[2]"], [[0, 0, 0]] * 6, "no column 'time'"),
    (["time", "qd[1]"], [[k, 0] for k in range(6)], "has 1 joints"),
    (["time", "qd[1]", "qd[3]"], [[k, 0, 0] for k in range(6)], "needs the columns qd[1] .. qd[n]"),
    (["time", "qd[1]", "qd[2]"], [[k, 0, "x"] for k in range(6)], "row 2, column 'qd[2]': 'x' is not a number"),
    (["time", "qd[1]", "qd[2]"], [[k, 0, "nan"] for k in range(6)], "'nan' is not finite"),
    (["time", "qd[1]", "qd[2]"], [[0, 0, 0], [1, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [4, 0, 0]],
     "strictly increasing (row 3)"),
    (["time", "qd[1]", "qd[2]"], [[k, 0, 0] for k in range(3)], "needs at least 5 rows"),
    (["time", "qd[1]", "qd[2]", "dqd[1]"], [[k, 0, 0, 0] for k in range(6)], "not dqd[2]"),
    (["time", "qd[1]", "qd[2]", "ddqd[1]", "ddqd[2]"], [[k, 0, 0, 0, 0] for k in range(6)], "ddqd without dqd"),
])
def test_a_bad_csv_is_one_line_naming_what_is_wrong(tmp_path, header, rows, fragment):
    f = _write(tmp_path / "bad.csv", header, rows)
    with pytest.raises(ReferenceError) as info:
        parse_reference(str(f))
    assert fragment in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("text, fragment", [
    ("sine:A=1", "needs 2 values"), ("sine:A=1,2;omega=-1", "omega = -1.0"), ("sine:B=1", "is not one of"),
    ("multisine:A1=1;A2=1", "needs omega"), ("multisine:omega=1,2;A1=1,2", "needs A2"),
    ("multisine:omega=1,2;A1=1;A2=1,2", "2 joints x 2 frequencies"), ("random:x", "seed must be an integer"),
    ("square:1", "give sine:"), ("nofile.csv", "cannot read it"),
])
def test_bad_reference_texts_are_refused_by_name(text, fragment):
    with pytest.raises(ReferenceError, match=None) as info:
        parse_reference(text)
    assert fragment in str(info.value)


def test_a_table_is_refused_outside_its_time_range(tmp_path):
    t = np.linspace(0.0, 5.0, 51)
    ref = TableReference.from_csv(_write(tmp_path / "q.csv", ["time", "qd[1]", "qd[2]"], zip(t, t, t)))
    with pytest.raises(ReferenceError, match=r"defined on \[0, 5\] s"):
        ref.sample(np.array([6.0]))


# ------------------------------------------------------------------------ through the master
def test_fmu_loop_on_a_reference_equals_the_in_process_study_loop(fmu_dir):
    """The master's input table and the study's in-process loop feed the same reference: the
    trajectories agree to 1e-9 rad (the study's cross-check), on a plant the presets never saw."""
    from controller_fmu.presets import composite_parameters
    from cosim.experiments.longrun import Case, run_case
    from cosim.experiments.runs import run_scenario

    settings = {"M0": 20.0, "M1": 10.0, "r_dead": 0.02, "sigma_mod": 0.001}
    row = run_case(Case("x", "composite-tuned", settings, "random:3", "K50", -1, 2.0), window=1.0)
    overrides = {f"ctrl.{k}": v for k, v in composite_parameters(settings).items()}
    overrides.update({"plant.K[1]": 50.0, "plant.K[2]": 50.0})
    ref = parse_reference("random:3")
    run = run_scenario("nominal", "composite-tuned", fmu_dir, stop_time=2.0, overrides=overrides, reference=ref,
                       progress=False)
    r = run.result
    e = ref.sample(r["time"])[0] - np.stack([r["plant.q[1]"], r["plant.q[2]"]], axis=1)
    for w in row["windows"]:
        sel = (r["time"] >= w["t_end"] - 1.0 - 1e-9) & (r["time"] < w["t_end"] - 1e-9)
        for i in (1, 2):
            assert math.sqrt(np.mean(e[sel, i - 1] ** 2)) == pytest.approx(w[f"rms_e_{i}"], abs=1e-9)
    assert run.metrics["reference"].startswith("multi-sine")
    assert np.abs(e).max() < 0.2


def test_input_table_errors_name_the_column(fmu_dir):
    from cosim.engine import simulate
    from cosim.experiments.runs import loop_system

    system = loop_system("nominal", "pd", fmu_dir)
    t = np.array([0.0, 1.0])
    table = np.zeros(2, dtype=[("time", float), ("ctrl.q[1]", float)])
    table["time"] = t
    with pytest.raises(ValueError, match=r"'ctrl.q\[1\]': that input is already driven by a connection"):
        simulate(system, 0.1, 1e-3, input=table)
    table = np.zeros(2, dtype=[("time", float), ("ctrl.tau[1]", float)])
    table["time"] = t
    with pytest.raises(ValueError, match=r"'ctrl.tau\[1\]': output Real, not a Real input"):
        simulate(system, 0.1, 1e-3, input=table)
    table = np.zeros(2, dtype=[("time", float), ("ctrl.qd[1]", float)])
    table["time"] = [0.0, 0.05]
    with pytest.raises(ValueError, match=r"covers \[0, 0.05\] s, the run needs \[0, 0.1\] s"):
        simulate(system, 0.1, 1e-3, input=table)


def test_run_and_learn_take_a_reference_from_the_command_line(fmu_dir, tmp_path, capsys):
    t = np.arange(0.0, 3.0 + 1e-9, 0.01)
    f = _write(tmp_path / "traj.csv", ["time", "qd[1]", "qd[2]"], zip(t, 0.3 * np.sin(t), 0.2 * np.sin(2 * t)))
    code = main(["run", "nominal", "--controller", "pd", "--reference", str(f), "--stop-time", "3",
                 "--fmu-dir", str(fmu_dir), "--out", str(tmp_path / "run"), "--no-progress"])
    assert code == 0
    assert "status: ok" in capsys.readouterr().out
    code = main(["run", "nominal", "--reference", str(f), "--stop-time", "5", "--fmu-dir", str(fmu_dir),
                 "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "ends at t = 3 s, before --stop-time 5" in err
    bad = _write(tmp_path / "bad.csv", ["time", "qd[1]", "qd[2]"], [[k, 0, "oops"] for k in range(6)])
    code = main(["run", "nominal", "--reference", str(bad), "--fmu-dir", str(fmu_dir), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "'oops' is not a number" in err
    out = tmp_path / "learn"
    assert main(["learn", "nominal", "--controller", "pd", "--periods", "1", "--workers", "0",
                 "--reference", "sine:A=0.5,0.5;omega=6.283185307179586", "--fmu-dir", str(fmu_dir),
                 "--out", str(out), "--no-progress"]) == 0
    assert "One period (1 s," in (out / "ablation.md").read_text()       # the reference's period
