"""The controller registry (controller_fmu.presets) and the arm types built on it: no FMU is run."""
from __future__ import annotations

import pytest

from controller_fmu import presets
from controller_fmu.chain_fmu import PRESET_PARAMETERS
from cosim.experiments import scenarios as sc
from cosim.experiments import lookup
from cosim.experiments.arms import PLANT_MODEL, PaperArm, RobotArm, arm
from cosim.experiments.payload import payload_samples
from cosim.experiments.sweep import SWEEP_KINDS
from cosim.experiments.tasks import Sample, check_controllers, run_sweep
from cosim.fmi.specs import FMUS


def test_every_controller_names_a_built_fmu_and_a_known_kind_of_arm():
    models = {spec.model_identifier for spec in FMUS}
    for name, entry in presets.CONTROLLERS.items():
        assert entry.name == name
        assert entry.model in models
        assert entry.arms and set(entry.arms) <= set(presets.ARM_KINDS)
        assert entry.description


def test_the_lists_each_kind_of_arm_shows():
    assert PaperArm.controllers() == ("composite", "rigid", "pd", "aim", "aim-true", "composite-tuned",
                                      "rigid-tuned", "composite-lag", "rigid-lag")
    assert RobotArm.controllers() == ("composite", "rigid", "pd", "aim")
    assert PaperArm.scenarios() == tuple(sc.SCENARIOS)
    assert RobotArm.scenarios() == ("nominal", "stiff", "soft", "payload")


def test_the_n_joint_fmus_presets_are_the_registrys():
    assert PRESET_PARAMETERS == {"composite": {}, "rigid": {"gamma": 0.0}, "pd": {"gamma": 0.0, "Gamma0": 0.0}}
    assert PRESET_PARAMETERS == presets.presets(presets.COMPOSITE_FMU, presets.ROBOT)


def test_the_paper_arm_gives_the_scenario_and_the_preset_together():
    paper = arm()
    assert isinstance(paper, PaperArm) and paper.KIND == presets.PAPER and paper.tag == "" and paper.source == "paper"
    assert paper.models("aim-true") == (PLANT_MODEL, "AdaptiveManifoldController")
    plant, ctrl = paper.parameters("lambda-literal", "pd")
    assert plant == {}
    assert ctrl == {"gamma": 0.0, "Gamma0": 0.0, "Lambda[1]": 20.0, "Lambda[2]": 1.0}
    tuned = presets.CONTROLLERS["rigid-tuned"]
    assert paper.controller("rigid-tuned") == (tuned.model, dict(tuned.parameters))
    assert paper.sine({"A[1]": 1.0}) == {}  # the paper's sine, whatever the loop sets
    assert paper.labels() == {}


def test_unknown_names_are_refused_with_the_arms_own_list():
    with pytest.raises(KeyError, match="unknown controller 'nope'; choose from composite, rigid, pd, aim, aim-true"):
        arm().controller("nope")
    with pytest.raises(KeyError, match="unknown scenario 'payload'"):
        arm().parameters("payload", "composite")
    with pytest.raises(KeyError, match="unknown controller"):
        presets.model("nope")


def test_a_robot_arm_without_its_urdf_scales_the_springs_and_reads_its_sine():
    class Spec:
        K = (100.0, 200.0)

    robot = RobotArm("two", 2, (0.5, 0.25), (0.1, 0.0), 1.0, Spec())
    assert robot.KIND == presets.ROBOT and robot.tag == "two" and robot.source == "two"
    assert str(robot.fmu_dir("build/fmus")) == "build/fmus/two"
    assert robot.parameters("stiff", "pd") == ({"K[1]": 300.0, "K[2]": 600.0}, {"gamma": 0.0, "Gamma0": 0.0})
    assert robot.parameters("payload", "aim") == ({"payload": 2.0}, {})
    assert robot.sine({"A[2]": 1.0, "omega": 2.0}) == {"amplitude": [0.5, 1.0], "omega": 2.0, "offset": [0.1, 0.0]}
    assert robot.labels() == {"robot": "two"}
    with pytest.raises(KeyError, match="controller 'aim-true' does not exist for two \\(2 joints\\); choose from "
                                       'composite, rigid, pd, aim"$'):  # str(KeyError) quotes the message
        robot.controller("aim-true")
    with pytest.raises(KeyError, match="scenario 'robustness' does not exist for two"):
        robot.scenario_parameters("robustness")


def test_a_robots_sweep_looks_its_controllers_up_in_the_robots_registry(tmp_path):
    class Spec:
        K = (100.0, 200.0)
        payload = 0.0

    robot = RobotArm("two", 2, (0.5, 0.25), (0.1, 0.0), 1.0, Spec())
    samples = payload_samples(robot, (0.0,), (1.0,), ("composite", "aim"))
    assert {s.arm_kind for s in samples} == {presets.ROBOT}
    assert [lookup.preset(s.controller, s.arm_kind) for s in samples] == [robot.controller("composite"),
                                                                          robot.controller("aim")]
    # a controller of the paper's arm only is refused on a robot's sample, though its name is known
    with pytest.raises(KeyError, match="does not exist for two"):
        check_controllers(["aim-true"], robot)
    stray = Sample(0, "payload", "aim-true", {}, {}, joints=2, arm_kind=presets.ROBOT)
    with pytest.raises(KeyError, match="unknown controller 'aim-true'; choose from composite, rigid, pd, aim\"$"):
        run_sweep([stray], tmp_path, workers=0, progress=False)
    assert check_controllers(["aim-true"]) == ["aim-true"]  # the paper's arm has it


def test_each_kind_of_arm_names_the_sweeps_that_vary_it():
    class Spec:
        K = (100.0,)

    robot = RobotArm("one", 1, (0.5,), (0.0,), 1.0, Spec())
    assert [k for k in ("robustness", "stiffness", "gains", "payload") if lookup.varies(None, k)] == \
        ["robustness", "stiffness", "gains"]
    assert lookup.varies(arm(), "gains") and not lookup.varies(arm(), "payload")
    assert lookup.varies(robot, "payload") and not lookup.varies(robot, "robustness")
    with pytest.raises(ValueError, match="for a robot"):
        payload_samples(arm())
    for kind in ("robustness", "stiffness", "gains"):
        SWEEP_KINDS[kind].from_options(arm=arm())
        with pytest.raises(ValueError, match="varies the paper's arm; on a robot, sweep payload"):
            SWEEP_KINDS[kind].from_options(arm=robot)
    with pytest.raises(ValueError, match="for a robot"):
        SWEEP_KINDS["payload"].from_options(arm=arm()).samples()
