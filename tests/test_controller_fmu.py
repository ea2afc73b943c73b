"""The CompositeNNController FMU seen from an FMI host (fmpy), not through its Python class.

Every test that loads the FMU's binary runs its body in a fresh interpreter
(``in_child``), so that a native fault fails that test only. pythonfmu 0.7.0
used to lose its entry module after two loads per process;
``test_an_fmu_can_be_loaded_more_than_twice_per_process`` guards the workaround.
"""
from __future__ import annotations

import math

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

try:
    from childproc import run_body
    from fmihelpers import (assert_fmi_error, rows_after_restore, check_nan_input_is_rejected_and_harmless,
                            check_serialized_state_moves_between_instances, slaves)
except ImportError:  # collected as a package
    from tests.childproc import run_body
    from tests.fmihelpers import (assert_fmi_error, rows_after_restore, check_nan_input_is_rejected_and_harmless,
                                  check_serialized_state_moves_between_instances, slaves)

H = 1e-3
JOINTS = (1, 2)
MEASURED = [f"{v}[{i}]" for v in ("q", "dq", "qf", "dqf") for i in JOINTS]
OUTPUTS = ["tau[1]", "tau[2]", "phi[1]", "phi[2]", "W0_norm", "W1_norm", "e[1]", "r[2]", "tau1[1]"]


def in_child(body: str, *args, cwd=None, timeout=300):
    """Run ``body(*args)`` of this module in a new interpreter; its assertion errors fail the test."""
    return run_body(__file__, body, *args, cwd=cwd, timeout=timeout)


def drive(slave, t):
    """Set the measured inputs from a fixed smooth formula of t (deterministic, not a closed loop)."""
    values = [0.3 * math.sin(2.0 * t + k) + 0.05 * k for k in range(len(MEASURED))]
    slave.setReal([slave.vr[n] for n in MEASURED], values)


def run(slave, t0, n):
    """n steps from t0 with driven inputs; the outputs read at every point (bit-exact lists)."""
    rows = []
    t = t0
    for _ in range(n):
        drive(slave, t)
        rows.append(slave.getReal([slave.vr[o] for o in OUTPUTS]))
        slave.doStep(currentCommunicationPoint=t, communicationStepSize=H)
        t += H
    return rows, t


@pytest.fixture(scope="session")
def controller_fmu(fmu_dir):
    return fmu_dir / "CompositeNNController.fmu"


@pytest.fixture(scope="module")
def controller_md(controller_fmu):
    return read_model_description(str(controller_fmu))


def test_fmpy_validation_is_clean(controller_fmu):
    assert validate_fmu(str(controller_fmu)) == []


def test_model_structure_declares_direct_feedthrough(controller_md):
    deps = {u.variable.name: {d.name for d in u.dependencies} for u in controller_md.outputs}
    for i in JOINTS:
        # tau is computed from the measurements set at the same point (sampled-data
        # controller): both joints' q and q' through the networks, its own motor rate
        # through the fast damping; the motor angles only through phi, a state
        assert deps[f"tau[{i}]"] & set(MEASURED) == {"q[1]", "q[2]", "dq[1]", "dq[2]", f"dqf[{i}]"}
        # phi and the weight norms are states advanced by doStep: no feedthrough
        assert deps[f"phi[{i}]"] == set()
    assert deps["W0_norm"] == set() and deps["W1_norm"] == set()


def test_no_feedthrough_is_written_as_an_empty_dependency_list(controller_fmu, controller_md):
    # FMI 2.0 reads a missing attribute as "depends on every input", so "none" must be explicit
    import zipfile
    from xml.etree import ElementTree as ET

    index = {i + 1: v.name for i, v in enumerate(controller_md.modelVariables)}
    with zipfile.ZipFile(controller_fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    unknowns = {index[int(u.get("index"))]: u for u in root.find("ModelStructure/Outputs")}
    for name in ("phi[1]", "phi[2]", "W0_norm", "W1_norm"):
        assert unknowns[name].get("dependencies") == "", name




# ------------------------------------------------------- bodies run in a child
def _body_save_restore(fmu):
    with slaves(fmu, "ctrl") as (slave,):
        first, second = rows_after_restore(slave, run, 50, 30)  # the weights have left zero by then
    assert first == second
    assert all(row[OUTPUTS.index("W0_norm")] > 0 for row in first)


def _body_serialize(fmu):
    check_serialized_state_moves_between_instances(fmu, run)


def _body_nan_input(fmu):
    check_nan_input_is_rejected_and_harmless(fmu, run, "q[1]")

def _body_zero_step(fmu):
    with slaves(fmu, "ref", "bad") as (ref, bad):
        reference, _ = run(ref, 0.0, 10)
        first, t = run(bad, 0.0, 5)
        drive(bad, t)
        assert_fmi_error(lambda: bad.doStep(currentCommunicationPoint=t, communicationStepSize=0.0))
        rest, _ = run(bad, t, 5)
    assert first + rest == reference


def _body_bad_parameter(fmu, kind, name, value):
    with slaves(fmu, "ref") as (ref,):
        reference, _ = run(ref, 0.0, 10)
    with slaves(fmu, "bad", initialize=False) as (bad,):
        bad.setupExperiment(startTime=0.0)
        bad.enterInitializationMode()
        setter = bad.setInteger if kind == "Integer" else bad.setReal
        assert_fmi_error(lambda: setter([bad.vr[name]], [value]))
        # the rejected value was not applied: the instance initialises and runs on the default
        bad.exitInitializationMode()
        got, _ = run(bad, 0.0, 10)
    assert got == reference


def _body_load_three_times(fmu):
    for k in range(3):
        with slaves(fmu, f"c{k}") as (slave,):
            run(slave, 0.0, 2)


def _body_plant_and_controller_together(plant, ctrl):
    with slaves(plant, "plant") as (p,), slaves(ctrl, "ctrl") as (c,):
        for n in range(20):
            t = n * H
            for name in MEASURED:
                c.setReal([c.vr[name]], p.getReal([p.vr[name]]))
            tau = c.getReal([c.vr["tau[1]"], c.vr["tau[2]"]])
            p.setReal([p.vr["tau[1]"], p.vr["tau[2]"]], tau)
            p.doStep(t, H)
            c.doStep(t, H)
        assert all(math.isfinite(x) for x in p.getReal([p.vr[n] for n in MEASURED]))
        assert any(x != 0.0 for x in p.getReal([p.vr[n] for n in MEASURED]))


# ------------------------------------------------------------------- tests
def test_state_save_step_restore_step_is_bit_identical(controller_fmu):
    in_child("_body_save_restore", str(controller_fmu))


def test_serialized_state_restores_into_a_second_instance(controller_fmu):
    in_child("_body_serialize", str(controller_fmu))


def test_nan_input_is_an_error_and_the_instance_keeps_working(controller_fmu):
    in_child("_body_nan_input", str(controller_fmu))


def test_step_size_zero_is_an_error_and_the_instance_keeps_working(controller_fmu):
    in_child("_body_zero_step", str(controller_fmu))


@pytest.mark.parametrize("kind,name,value", [("Integer", "hidden0", 0), ("Real", "Kv[1]", -1.0)])
def test_bad_parameter_is_an_error_and_the_instance_keeps_working(controller_fmu, kind, name, value):
    in_child("_body_bad_parameter", str(controller_fmu), kind, name, value)


def test_plant_and_controller_fmus_run_in_one_process(plant_fmu, controller_fmu):
    in_child("_body_plant_and_controller_together", str(plant_fmu), str(controller_fmu))


def test_an_fmu_can_be_loaded_more_than_twice_per_process(controller_fmu):
    in_child("_body_load_three_times", str(controller_fmu))
