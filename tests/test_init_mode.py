"""Outputs in Initialization Mode, and what they are declared to depend on there.

A host that exchanges values during initialization (OMSimulator, fmpy's SSP
runner, our master) reads every FMU's outputs before exitInitializationMode.
Each FMU must then answer with the outputs of the parameters and inputs set so
far, exactly as after exitInitializationMode, and its ModelStructure must say
what each output depends on at that point (InitialUnknowns), so that a host
sees no initial algebraic loop where there is none.

Only the AIM controller has a parameter error that no single setReal can
catch (estimates outside the projection ball); the plant and the composite
controller reject every bad value when it is set.

FMU-loading bodies run in a fresh interpreter (``in_child``), as in the other
FMU tests, so that a native fault fails one test only.
"""
from __future__ import annotations

import json

import pytest
from fmpy import read_model_description

try:
    from childproc import run_body
    from fmihelpers import FMI2_ERROR, slaves
except ImportError:  # collected as a package
    from tests.childproc import run_body
    from tests.fmihelpers import FMI2_ERROR, slaves

MODELS = ("FlexibleJointRobot", "CompositeNNController", "AdaptiveManifoldController")
#: A start time with no zero of sin or cos in the internal reference, so that
#: A[i] and omega show in every output they can reach.
T0 = 1.3
MEASURED = {f"{v}[{i}]": x for v, xs in (("q", (0.21, -0.34)), ("dq", (0.45, -0.12)),
                                         ("qf", (0.23, -0.31)), ("dqf", (-0.27, 0.36)),
                                         ("qd", (0.52, 0.61)), ("dqd", (-0.18, 0.29)),
                                         ("ddqd", (0.74, -0.66)))
            for i, x in zip((1, 2), xs)}
#: Settings away from the defaults (and, for the estimates, away from zero, so
#: that every regressor column reaches tau0).
SETTINGS = {
    "FlexibleJointRobot": {"real": {"q0[1]": 0.3, "q0[2]": -0.2, "qf0[1]": 0.32, "qf0[2]": -0.17,
                                    "K[1]": 150.0, "tau[1]": 4.0, "tau[2]": -3.0, "tau_load[2]": 0.5}},
    "CompositeNNController": {"real": {**MEASURED, "Kv[1]": 40.0, "Lambda[2]": 15.0, "Kf[2]": 2.0,
                                       "gamma": 0.2, "A[1]": 1.5}},
    "AdaptiveManifoldController": {"real": {**MEASURED, "Kv[2]": 45.0, "Lambda[1]": 18.0,
                                            **{f"theta0[{k}]": 0.1 * k + 0.3 for k in range(1, 13)}}},
}


def in_child(body: str, *args, timeout=300):
    """Run ``body(*args)`` of this module in a new interpreter; return what it printed last (JSON)."""
    return json.loads(run_body(__file__, body, *args, timeout=timeout).strip().splitlines()[-1])


def _model(fmu: str) -> str:
    return read_model_description(fmu).coSimulation.modelIdentifier


def _outputs(md):
    return [v.name for v in md.modelVariables if v.causality == "output"]


def _start(slave, model, extra=None, external=False):
    """Setup, Initialization Mode, then the model's settings (and ``extra``) set in it."""
    slave.setupExperiment(startTime=T0)
    slave.enterInitializationMode()
    for name, value in {**SETTINGS[model]["real"], **(extra or {})}.items():
        slave.setReal([slave.vr[name]], [value])
    if external:
        slave.setBoolean([slave.vr["external_reference"]], [True])


def _read(slave, names):
    return slave.getReal([slave.vr[n] for n in names])


# ----------------------------------------------------------------- bodies run in a child
def _body_init_equals_after_exit(fmu, external):
    md = read_model_description(fmu)
    model, names = md.coSimulation.modelIdentifier, _outputs(md)
    with slaves(fmu, "s", initialize=False) as (s,):
        _start(s, model, external=external)
        during = _read(s, names)
        again = _read(s, names)
        s.exitInitializationMode()
        after = _read(s, names)
    print(json.dumps({"names": names, "during": during, "again": again, "after": after}))


def _body_parameter_change_is_honoured(fmu, name, value):
    md = read_model_description(fmu)
    model, names = md.coSimulation.modelIdentifier, _outputs(md)
    with slaves(fmu, "s", "fresh", initialize=False) as (s, fresh):
        _start(s, model)
        first = _read(s, names)
        s.setReal([s.vr[name]], [value])
        changed = _read(s, names)
        s.exitInitializationMode()
        after = _read(s, names)
        # an instance given the value from the start
        _start(fresh, model, {name: value})
        direct = _read(fresh, names)
    print(json.dumps({"first": first, "changed": changed, "after": after, "direct": direct}))


def _body_state_restored_in_init_mode(fmu, name, value):
    md = read_model_description(fmu)
    model, names = md.coSimulation.modelIdentifier, _outputs(md)
    with slaves(fmu, "s", initialize=False) as (s,):
        _start(s, model)
        first = _read(s, names)
        state = s.getFMUstate()
        s.setReal([s.vr[name]], [value])
        changed = _read(s, names)
        s.setFMUstate(state)
        s.freeFMUstate(state)
        restored = _read(s, names)
    print(json.dumps({"first": first, "changed": changed, "restored": restored}))


def _body_bad_parameter_read_is_an_error(fmu):
    from fmpy.fmi1 import FMICallException

    md = read_model_description(fmu)
    model, names = md.coSimulation.modelIdentifier, _outputs(md)
    with slaves(fmu, "s", "fresh", initialize=False) as (s, fresh):
        _start(s, model)
        # each value is in range alone; together they put theta0 outside the ball
        s.setReal([s.vr["theta_bound"]], [10.0])
        s.setReal([s.vr["theta0[4]"]], [30.0])
        statuses = []
        for _ in range(2):  # and it stays an error, not a stale answer
            try:
                _read(s, ["tau[1]"])
                statuses.append(0)
            except FMICallException as exc:
                statuses.append(exc.status)
        parameter = _read(s, ["theta0[4]"])[0]  # reading a parameter needs no model
        s.setReal([s.vr["theta_bound"]], [100.0])
        repaired = _read(s, names)
        s.exitInitializationMode()
        _start(fresh, model, {"theta0[4]": 30.0})
        direct = _read(fresh, names)
    print(json.dumps({"statuses": statuses, "parameter": parameter, "repaired": repaired,
                      "direct": direct}))


def _perturbed(var, value):
    if var.type == "Boolean":
        return not value
    if var.type == "Integer":
        return value + 1
    # inputs: any shift; parameters: scaled and shifted, so a bound >= 0 holds
    return value + 0.137 if var.causality == "input" else value * 1.3 + 0.05


def _body_dependencies_measured(fmu, external):
    """Which outputs move, in Initialization Mode, when each input or parameter moves."""
    md = read_model_description(fmu)
    model, names = md.coSimulation.modelIdentifier, _outputs(md)
    knowns = [v for v in md.modelVariables if v.causality in ("input", "parameter")]
    get = {"Real": lambda s, vr: s.getReal([vr])[0], "Integer": lambda s, vr: s.getInteger([vr])[0],
           "Boolean": lambda s, vr: s.getBoolean([vr])[0]}
    put = {"Real": lambda s, vr, x: s.setReal([vr], [x]), "Integer": lambda s, vr, x: s.setInteger([vr], [x]),
           "Boolean": lambda s, vr, x: s.setBoolean([vr], [x])}
    found = {n: [] for n in names}
    with slaves(fmu, "s", initialize=False) as (s,):
        _start(s, model, external=external)
        base = _read(s, names)
        for var in knowns:
            original = get[var.type](s, var.valueReference)
            put[var.type](s, var.valueReference, _perturbed(var, original))
            moved = _read(s, names)
            put[var.type](s, var.valueReference, original)
            for name, a, b in zip(names, base, moved):
                if a != b:
                    found[name].append(var.name)
        assert _read(s, names) == base
    print(json.dumps(found))


# ------------------------------------------------------------------------------ tests
@pytest.fixture(scope="module", params=MODELS)
def fmu(request, fmu_dir):
    return str(fmu_dir / f"{request.param}.fmu")


#: (model, external reference): the plant has no reference, so it runs once
INIT_CASES = [(m, e) for m in MODELS for e in (False, True) if not (e and m == "FlexibleJointRobot")]


@pytest.mark.parametrize("model, external", INIT_CASES)
def test_outputs_in_initialization_mode_equal_those_after_exit(model, external, fmu_dir):
    fmu = str(fmu_dir / f"{model}.fmu")
    got = in_child("_body_init_equals_after_exit", fmu, external)
    assert got["during"] == got["after"], [
        (n, a, b) for n, a, b in zip(got["names"], got["during"], got["after"]) if a != b]
    assert got["again"] == got["during"]
    if _model(fmu) == "FlexibleJointRobot":
        # the initial state, whatever the inputs
        by_name = dict(zip(got["names"], got["during"]))
        assert (by_name["q[1]"], by_name["q[2]"], by_name["qf[1]"], by_name["qf[2]"]) == (0.3, -0.2, 0.32, -0.17)
        assert by_name["dq[1]"] == by_name["dq[2]"] == by_name["dqf[1]"] == by_name["dqf[2]"] == 0.0
    else:
        by_name = dict(zip(got["names"], got["during"]))
        assert by_name["tau[1]"] != 0.0 and by_name["tau[2]"] != 0.0


CHANGES = {"FlexibleJointRobot": ("q0[1]", 0.55), "CompositeNNController": ("Kv[1]", 80.0),
           "AdaptiveManifoldController": ("theta0[4]", 7.0)}


def test_a_parameter_changed_after_a_read_is_honoured(fmu):
    name, value = CHANGES[_model(fmu)]
    got = in_child("_body_parameter_change_is_honoured", fmu, name, value)
    assert got["changed"] != got["first"]
    assert got["changed"] == got["direct"] == got["after"]


def test_an_fmu_state_restored_in_initialization_mode_gives_its_outputs_back(fmu):
    name, value = CHANGES[_model(fmu)]
    got = in_child("_body_state_restored_in_init_mode", fmu, name, value)
    assert got["changed"] != got["first"]
    assert got["restored"] == got["first"]


def test_a_bad_parameter_read_in_initialization_mode_is_an_error_not_a_crash(fmu_dir):
    out = run_body(__file__, "_body_bad_parameter_read_is_an_error",
                   str(fmu_dir / "AdaptiveManifoldController.fmu"))
    got = json.loads(out.strip().splitlines()[-1])
    assert got["statuses"] == [FMI2_ERROR, FMI2_ERROR]
    # the message names the offending values, as the same error at exitInitializationMode does
    assert "exceeds theta_bound = 10.0" in out, out[-2000:]
    assert got["parameter"] == 30.0
    assert got["repaired"] == got["direct"]


def _declared(fmu):
    """InitialUnknowns of the modelDescription as ``{output: set of knowns}`` (None: all)."""
    md = read_model_description(fmu)
    return {u.variable.name: None if u.dependencies is None else {d.name for d in u.dependencies}
            for u in md.initialUnknowns}


def test_initial_unknowns_are_the_adapters_declaration(fmu):
    from cosim.fmi.specs import FMUS, adapter_class

    adapter = adapter_class(next(s for s in FMUS if s.model_identifier == _model(fmu)))
    declared = _declared(fmu)
    outputs = [v for v in adapter.VARIABLES if v.causality == "output"]
    assert list(declared) == [v.name for v in outputs]  # every output, in index order
    for var in outputs:
        assert var.init_depends is not None, var.name
        assert declared[var.name] == set(var.init_depends), var.name
    # the FMI 2.0 knowns of Initialization Mode: inputs and initial="exact"
    md = read_model_description(fmu)
    by_name = {v.name: v for v in md.modelVariables}
    for deps in declared.values():
        for name in deps:
            v = by_name[name]
            assert v.causality == "input" or v.initial == "exact", name
    for u in md.initialUnknowns:
        indices = [md.modelVariables.index(d) for d in u.dependencies]
        assert indices == sorted(set(indices))
        assert u.dependenciesKind in (None, ["dependent"] * len(indices))


def test_declared_initial_dependencies_are_exactly_the_measured_ones(fmu):
    measured = {}
    for external in ((False,) if _model(fmu) == "FlexibleJointRobot" else (False, True)):
        for name, moved in in_child("_body_dependencies_measured", fmu, external).items():
            measured.setdefault(name, set()).update(moved)
    declared = _declared(fmu)
    wrong = {n: {"declared only": sorted(declared[n] - measured[n]),
                 "measured only": sorted(measured[n] - declared[n])}
             for n in declared if declared[n] != measured[n]}
    assert not wrong, wrong


def test_the_plants_initial_outputs_depend_on_no_input(plant_fmu):
    md = read_model_description(plant_fmu)
    for u in md.initialUnknowns:
        assert all(d.causality == "parameter" for d in u.dependencies), u.variable.name
