"""The registry of laws (controller_fmu.laws): the FMU specs, named controllers and norms built from it."""
from __future__ import annotations

import json

import pytest
from fmpy import read_model_description

from controller_fmu import laws, presets
from controller_fmu.laws import LAWS, NORMS, PAPER, ROBOT, Law
from cosim.experiments import periods
from cosim.fmi.specs import FMUS, FmuSpec, adapter_class, robot_fmus

COMPOSITE, AIM = "CompositeNNController", "AdaptiveManifoldController"


def _outputs(cls):
    return {v.name for v in cls.VARIABLES if v.causality == "output"}


def test_the_paper_arms_specs_are_the_plant_and_each_law_with_a_two_link_fmu():
    # every field as before the registry: the FMUs and their modelDescriptions do not change
    assert FMUS == [
        FmuSpec("FlexibleJointRobot", "plant_fmu.fmu", ("plant_fmu",)),
        FmuSpec(COMPOSITE, "controller_fmu.fmu", ("controller_fmu",), stop_time=40.0),
        FmuSpec(AIM, "controller_fmu.aim_fmu", ("controller_fmu",), stop_time=40.0),
    ]
    assert [s.model_identifier for s in FMUS[1:]] == [law.model for law in LAWS.values() if law.paper]


@pytest.mark.parametrize("law", [law for law in LAWS.values() if law.paper], ids=lambda law: law.model)
def test_each_two_link_fmu_is_its_laws_class_and_reports_its_norms(law):
    spec = next(s for s in FMUS if s.model_identifier == law.model)
    cls = adapter_class(spec)
    assert cls.__name__ == law.model
    assert law.norms and set(law.norms) <= _outputs(cls)


def test_each_built_fmu_declares_its_laws_norms(fmu_dir):
    for law in LAWS.values():
        if law.paper:
            md = read_model_description(str(fmu_dir / f"{law.model}.fmu"))
            outputs = {v.name for v in md.modelVariables if v.causality == "output"}
            assert md.coSimulation.modelIdentifier == law.model
            assert set(law.norms) <= outputs
            assert float(md.defaultExperiment.stopTime) == law.stop_time


def test_a_robots_specs_are_the_plant_and_each_law_with_a_factory():
    pytest.importorskip("pinocchio")
    from controller_fmu.aim_chain_fmu import nominal_estimates
    from cosim.robots import robot_spec, urdf_path

    spec, text = robot_spec("paper")
    urdf = str(urdf_path("paper"))
    specs = robot_fmus(spec, text, urdf)
    assert [s.model_identifier for s in specs] == ["FlexibleJointRobot"] + [law.model for law in LAWS.values()
                                                                            if law.robot]
    assert [(s.module, s.factory) for s in specs] == [
        ("plant_fmu.chain_fmu", "plant_adapter"), ("controller_fmu.chain_fmu", "composite_adapter"),
        ("controller_fmu.aim_chain_fmu", "aim_adapter")]
    assert all(s.packages == (s.module.partition(".")[0],) for s in specs)
    composite, aim = specs[1:]
    assert composite.factory_kwargs == "{}"
    # AIM's build hook: the URDF's nominal estimates, computed here and stored in the FMU
    assert json.loads(aim.factory_kwargs) == nominal_estimates(spec, urdf)
    for s in specs[1:]:
        cls = adapter_class(s)
        assert cls.__name__ == s.model_identifier
        assert set(LAWS[s.model_identifier].norms) <= _outputs(cls)
    starts = [v.start for v in adapter_class(aim).VARIABLES if v.name.startswith("theta0[")]
    assert starts == nominal_estimates(spec, urdf)["theta0"]


def test_every_named_controller_runs_a_registered_law_on_arms_it_has_fmus_for():
    for entry in presets.CONTROLLERS.values():
        assert entry.model in LAWS
        assert entry.arms and set(entry.arms) <= set(LAWS[entry.model].arms)
    assert LAWS[COMPOSITE].arms == (PAPER, ROBOT)


def test_a_controller_of_no_law_or_of_an_arm_its_law_lacks_is_refused(monkeypatch):
    with pytest.raises(ValueError, match="'Nope' is not the FMU of a law"):
        presets.Controller("x", "Nope", {}, "none")
    monkeypatch.setitem(LAWS, "PaperOnly", Law("PaperOnly", paper="controller_fmu.fmu"))
    assert presets.Controller("x", "PaperOnly", {}, "two links only").arms == (PAPER,)
    with pytest.raises(ValueError, match="PaperOnly has no FMU for the robot arm"):
        presets.Controller("x", "PaperOnly", {}, "two links only", (PAPER, ROBOT))


def test_a_law_names_an_fmu_and_its_functions_as_module_function():
    with pytest.raises(ValueError, match="no FMU for any arm"):
        Law("X")
    with pytest.raises(ValueError, match="is not 'module:function'"):
        Law("X", robot="controller_fmu.chain_fmu.composite_adapter")
    with pytest.raises(ValueError, match="build keywords without a robot factory"):
        Law("X", paper="m", build="m:f")
    assert laws.function(LAWS[COMPOSITE].robot).__name__ == "composite_adapter"


def test_the_norms_of_the_metrics_are_the_laws():
    assert NORMS == ("W0_norm", "W1_norm", "theta_norm")
    assert periods.NORMS == NORMS
    assert set(NORMS) == {n for law in LAWS.values() for n in law.norms}
