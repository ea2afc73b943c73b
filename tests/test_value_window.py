"""The value window: fmi2SetReal/fmi2GetReal served by the front binary while stepping.

Whichever side serves a call, an FMU must behave exactly as if every call
went to Python: the same values reach the model, the same values come back,
the same calls are rejected. Each body runs in a fresh interpreter (a native
fault fails that test only) and compares the FMU, bit for bit, with the
plain-Python model it wraps.
"""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

try:
    from childproc import run_body
    from fmihelpers import assert_fmi_error, slaves
except ImportError:  # collected as a package
    from tests.childproc import run_body
    from tests.fmihelpers import assert_fmi_error, slaves

H = 1e-3
MEASURED = [f"{v}[{i}]" for v in ("q", "dq", "qf", "dqf") for i in (1, 2)]
PLANT_OUT = MEASURED


def in_child(body: str, *args):
    return run_body(__file__, body, *args)


def _measured(t):
    return [0.3 * math.sin(2.0 * t + k) + 0.05 * k for k in range(len(MEASURED))]


# ----------------------------------------------------------------- bodies
def _body_plant_partial_inputs(fmu):
    from plant_fmu.dynamics import ArmParameters
    from plant_fmu.model import FlexibleJointArm

    arm = FlexibleJointArm(ArmParameters())
    with slaves(fmu, "plant", initialize=False) as (plant,):
        vr = plant.vr
        plant.setupExperiment(startTime=0.0)
        plant.enterInitializationMode()
        plant.setReal([vr["tau_load[1]"]], [2.0])   # set once, before stepping
        plant.exitInitializationMode()
        for k in range(300):
            tau = (40.0 + 10.0 * math.sin(3.0 * k * H), 5.0)
            plant.setReal([vr["tau[1]"], vr["tau[2]"]], list(tau))   # the other inputs are left alone
            plant.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
            arm.step(k * H, H, tau, (2.0, 0.0))
            got = plant.getReal([vr[n] for n in PLANT_OUT])
            assert got == list(arm.q + arm.dq + arm.qf + arm.dqf), k
        # inputs read back as set, whichever path set them
        assert plant.getReal([vr["tau_load[1]"], vr["tau_load[2]"], vr["tau[2]"]]) == [2.0, 0.0, 5.0]


def _body_controller_matches_its_law(fmu):
    from controller_fmu.composite import CompositeNNController, CompositeParams

    law = CompositeNNController(CompositeParams())
    with slaves(fmu, "ctrl") as (ctrl,):
        vr = ctrl.vr
        outs = [vr[n] for n in ("tau[1]", "tau[2]", "e[1]", "r[2]", "phi[1]", "W0_norm", "W1_norm")]
        for k in range(300):
            t = k * H
            x = _measured(t)
            ctrl.setReal([vr[n] for n in MEASURED], x)
            got = ctrl.getReal(outs)
            again = ctrl.getReal(outs)   # a second read, now of published outputs
            # the FMU's clock is the last communication point plus the step
            t_fmu = (k - 1) * H + H if k else 0.0
            tau = law.output(t_fmu, x[0:2], x[2:4], x[4:6], x[6:8])
            d = law.diagnostics
            want = [*tau, d["e"][0], d["r"][1], d["phi"][0], d["W0_norm"], d["W1_norm"]]
            assert got == want and again == want, k
            ctrl.doStep(currentCommunicationPoint=t, communicationStepSize=H)
            law.advance(H)


def _body_nan_after_fast_inputs(fmu):
    with slaves(fmu, "plant") as (plant,):
        vr = plant.vr
        tau = [vr["tau[1]"], vr["tau[2]"]]
        plant.setReal(tau, [3.0, 4.0])
        assert_fmi_error(lambda: plant.setReal(tau, [1.0, math.nan]))
        assert plant.getReal(tau) == [3.0, 4.0]   # nothing of the rejected call was applied
        plant.doStep(currentCommunicationPoint=0.0, communicationStepSize=H)
        assert all(math.isfinite(v) for v in plant.getReal([vr[n] for n in PLANT_OUT]))


def _body_restore_discards_pending_inputs(fmu):
    with slaves(fmu, "ctrl") as (ctrl,):
        vr = ctrl.vr
        ins = [vr[n] for n in MEASURED]
        ctrl.setReal(ins, _measured(0.0))
        tau0 = ctrl.getReal([vr["tau[1]"], vr["tau[2]"]])
        state = ctrl.getFMUstate()
        ctrl.setReal(ins, _measured(0.5))           # left pending in the window
        ctrl.setFMUstate(state)                     # the state's inputs win
        assert ctrl.getReal(ins) == _measured(0.0)
        assert ctrl.getReal([vr["tau[1]"], vr["tau[2]"]]) == tau0
        ctrl.freeFMUstate(state)


def _body_reset_gives_a_fresh_start(fmu):
    def episode(slave):
        vr = slave.vr
        rows = []
        for k in range(50):
            slave.setReal([vr["tau[1]"], vr["tau[2]"]], [45.0, 10.0 * math.sin(k * H)])
            slave.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
            rows.append(slave.getReal([vr[n] for n in PLANT_OUT]))
        return rows

    with slaves(fmu, "a", "b") as (a, b):
        first = episode(a)
        a.reset()
        a.setupExperiment(startTime=0.0)
        a.enterInitializationMode()
        a.exitInitializationMode()
        assert a.getReal([a.vr["tau[1]"]]) == [0.0]   # inputs back at their start values
        assert episode(a) == first == episode(b)


def _body_fast_path_is_taken(fmu):
    import gc

    with slaves(fmu, "plant") as (plant,):
        # the FMU's Python object lives in this interpreter: find it
        adapters = [o for o in gc.get_objects()
                    if type(o).__name__ == "FlexibleJointRobot" and hasattr(o, "_window")]
        assert len(adapters) == 1
        inner = adapters[0]
        assert inner._window is not None
        tau1 = plant.vr["tau[1]"]
        plant.setReal([tau1], [12.5])
        # served by the front binary: the value waits in the window, Python has not run
        assert inner._window.control[1] == 1 and inner._values[tau1] == 0.0
        plant.doStep(currentCommunicationPoint=0.0, communicationStepSize=H)
        assert inner._window.control[1] == 0 and inner._values[tau1] == 12.5


# ------------------------------------------------------------------ tests
def test_front_binary_serves_a_plain_input_without_python(plant_fmu):
    in_child("_body_fast_path_is_taken", str(plant_fmu))


def test_inputs_set_while_stepping_reach_the_plant_and_leave_the_others_alone(plant_fmu):
    in_child("_body_plant_partial_inputs", str(plant_fmu))


def test_controller_fmu_equals_its_law_with_inputs_and_outputs_through_the_window(fmu_dir):
    in_child("_body_controller_matches_its_law", str(fmu_dir / "CompositeNNController.fmu"))


def test_non_finite_input_is_still_rejected_and_changes_nothing(plant_fmu):
    in_child("_body_nan_after_fast_inputs", str(plant_fmu))


def test_restoring_a_state_discards_inputs_set_after_it(fmu_dir):
    in_child("_body_restore_discards_pending_inputs", str(fmu_dir / "CompositeNNController.fmu"))


def test_reset_instance_behaves_as_a_new_one(plant_fmu):
    in_child("_body_reset_gives_a_fresh_start", str(plant_fmu))


def test_fmu_class_used_directly_has_no_window():
    from plant_fmu.fmu import FlexibleJointRobot

    slave = FlexibleJointRobot(instance_name="direct")
    assert slave._window is None
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    slave.set_real([slave._index["tau[1]"]], [45.0])
    assert slave.do_step(0.0, H) is True
    assert slave.get_real([slave._index["q[1]"]])[0] != 0.0


def test_the_model_core_is_no_fmi_slave_and_fmi2_class_makes_one():
    from pythonfmu import Fmi2Slave

    from cosim.fmi.fmi2 import fmi2_class
    from plant_fmu.fmu import FlexibleJointRobot

    assert not issubclass(FlexibleJointRobot, Fmi2Slave)
    cls = fmi2_class(FlexibleJointRobot)
    assert issubclass(cls, Fmi2Slave) and issubclass(cls, FlexibleJointRobot)
    assert cls.__name__ == "FlexibleJointRobot"
    # pythonfmu calls the core's entry points themselves: no layer call in between on the step path
    for name in ("do_step", "get_real", "set_real", "_get_fmu_state", "_fmu_state_to_bytes"):
        assert getattr(cls, name) is getattr(FlexibleJointRobot, name)
    slave = cls(instance_name="fmi2")
    assert slave._window is None and slave._get_log_queue() is slave.log_queue
    names = [v.get("name") for v in slave.to_xml().find("ModelVariables")]
    assert names == [v.name for v in FlexibleJointRobot.VARIABLES]


def test_the_core_and_the_fmi3_layer_import_no_pythonfmu():
    code = ("import sys; import cosim.fmi.adapter, cosim.fmi.window, cosim.fmi.naming, cosim.fmi.fmi3, "
            "plant_fmu.fmu, controller_fmu.fmu; "
            "assert 'pythonfmu' not in sys.modules, sorted(m for m in sys.modules if 'pythonfmu' in m)")
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root,
                          env={**os.environ, "PYTHONPATH": str(root)})
    assert done.returncode == 0, done.stderr
