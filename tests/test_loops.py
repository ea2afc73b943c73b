"""Algebraic loops: found, torn and solved by the master instead of refused.

Tiny pythonfmu FMUs (tests/tinyfmus.py): an integrator whose output does not
depend on its input but says nothing (a loop that is only declared), static
gains ``y = -k u`` and a biased gain ``y = k u + t``, in loops of known
solution. The closed loop of the project with a plant FMU whose dependencies
are stripped (as plain pythonfmu writes them) is compared with the same loop
with the true ModelStructure.
"""
from __future__ import annotations

import logging
import math
import shutil

import numpy as np
import pytest

from cosim.engine import AlgebraicLoopError, Connection, LoopConvergenceError, Master, System, simulate
from cosim.engine.loops import strongly_connected, tear

try:
    from tinyfmus import build_catalogue, build_fmus, set_dependencies, write_script
except ImportError:  # collected as a package
    from tests.tinyfmus import build_catalogue, build_fmus, set_dependencies, write_script

H = 0.01


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    return build_catalogue(tmp_path_factory.mktemp("tinyfmus_loops"))


def integrator_loop(fmus, integrator):
    return System({"int": fmus[integrator], "gain": fmus["TinyGainA"]},
                  [("int", "y", "gain", "u"), ("gain", "y", "int", "u")],
                  {"int.x0": 1.0, "gain.k": 2.0})


def biased_loop(fmus, k_biased, k_gain):
    """``a.y = k_biased * b.y + t`` and ``b.y = -k_gain * a.y``: ``a.y = t / (1 + k_biased k_gain)``."""
    return System({"a": fmus["TinyBiased"], "b": fmus["TinyGainA"]},
                  [("a", "y", "b", "u"), ("b", "y", "a", "u")],
                  {"a.k": k_biased, "b.k": k_gain})


# -- structure ---------------------------------------------------------------------

def test_strongly_connected_finds_each_loop_once_and_ignores_chains():
    g = {("get", "a", "y"): [("set", "b", "u")], ("set", "b", "u"): [("get", "b", "y")],
         ("get", "b", "y"): [("set", "a", "u"), ("set", "c", "u")], ("set", "a", "u"): [("get", "a", "y")],
         ("set", "c", "u"): []}
    loops = strongly_connected(g)
    assert loops == [[("get", "a", "y"), ("set", "b", "u"), ("get", "b", "y"), ("set", "a", "u")]]
    assert strongly_connected({("get", "a", "y"): [("set", "b", "u")], ("set", "b", "u"): []}) == []


def test_tear_prefers_the_given_outputs_and_is_minimal():
    # two outputs of "p" feed "c", whose one output feeds both inputs of "p", all declared
    # as feedthrough: tearing c.y alone breaks both cycles, tearing p's needs two
    p_out = [("get", "p", f"y{i}") for i in (1, 2)]
    c_in = [("set", "c", f"u{i}") for i in (1, 2)]
    g = {p_out[0]: [c_in[0]], p_out[1]: [c_in[1]], c_in[0]: [("get", "c", "y")],
         c_in[1]: [("get", "c", "y")], ("get", "c", "y"): [("set", "p", "u")],
         ("set", "p", "u"): list(p_out)}
    nodes = strongly_connected(g)[0]
    assert tear(g, nodes, lambda n: n[1] == "c") == [("get", "c", "y")]
    torn = tear(g, nodes, lambda n: n[1] == "p")
    assert sorted(torn) == sorted(p_out)


# -- a loop that is only declared --------------------------------------------------

@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_declared_only_loop_equals_the_loop_free_run_bit_for_bit(fmus, algorithm):
    truth = simulate(integrator_loop(fmus, "TinyIntegrator"), 1.0, H, algorithm=algorithm)
    with Master(integrator_loop(fmus, "TinyIntegratorUndeclared")) as master:
        result = master.run(1.0, H, algorithm=algorithm)
        (solver,) = master.loops
    np.testing.assert_array_equal(result["int.y"], truth["int.y"])
    np.testing.assert_array_equal(result["gain.y"], truth["gain.y"])
    # torn at the undeclared output: its value before the pass is already the solution
    assert solver.torn_names == ["int.y"]
    assert solver.total_passes == solver.solves


def test_loops_are_reported_once_with_their_torn_variables(fmus, caplog):
    with caplog.at_level(logging.WARNING, logger="cosim.engine.master"):
        with Master(integrator_loop(fmus, "TinyIntegratorUndeclared")) as master:
            master.run(0.1, H)
            master.run(0.1, H)
    lines = [r.getMessage() for r in caplog.records if "algebraic loop" in r.getMessage()]
    assert len(lines) == 1
    assert lines[0].startswith("algebraic loop int.y -> gain.u -> gain.y -> int.u (4 ports), torn at int.y")
    assert "fixed-point" in lines[0] and "tolerance 1e-10" in lines[0]


def test_loop_method_none_refuses_by_name(fmus):
    with pytest.raises(AlgebraicLoopError, match=r"^algebraic loop: int.y -> gain.u -> gain.y -> int.u$"):
        simulate(integrator_loop(fmus, "TinyIntegratorUndeclared"), 1.0, H, loop_method="none")


# -- true loops of static gains ----------------------------------------------------

def test_contracting_gain_loop_converges_to_its_solution(fmus):
    # loop gain -0.25: fixed-point iteration contracts by 4 per pass
    with Master(biased_loop(fmus, 0.5, 0.5)) as master:
        result = master.run(1.0, H, loop_method="fixed-point")
        (solver,) = master.loops
    t = result["time"]
    np.testing.assert_allclose(result["a.y"], t / 1.25, rtol=0, atol=2e-10)
    np.testing.assert_allclose(result["b.y"], -0.5 * t / 1.25, rtol=0, atol=2e-10)
    assert solver.total_passes <= 20 * solver.solves


def test_expanding_gain_loop_is_reported_with_time_residual_and_partial_result(fmus):
    # loop gain -4: fixed-point iteration diverges; at t = 0 the guess 0 is the solution
    with pytest.raises(LoopConvergenceError) as info:
        simulate(biased_loop(fmus, 2.0, 2.0), 1.0, H, loop_method="fixed-point", loop_iterations=30)
    err = info.value
    assert isinstance(err, RuntimeError)
    assert err.loop == "a.y -> b.u -> b.y -> a.u"
    assert err.time == pytest.approx(H)
    assert err.residual > 1.0 and err.iterations == 30
    assert str(err).startswith(f"algebraic loop a.y -> b.u -> b.y -> a.u did not converge at t={H!r}")
    assert list(err.result["time"]) == [0.0]


def test_newton_solves_the_loop_fixed_point_iteration_cannot(fmus):
    with Master(biased_loop(fmus, 2.0, 2.0)) as master:
        result = master.run(1.0, H)
        (solver,) = master.loops
    np.testing.assert_allclose(result["a.y"], result["time"] / 5.0, rtol=0, atol=1e-12)
    # a linear loop: one Newton step after the fixed-point passes that detect divergence
    assert solver.total_passes <= 6 * solver.solves


def test_loop_without_solution_is_reported(fmus):
    # a.y = b.y + t and b.y = a.y: no solution once t > 0; the Jacobian is singular
    with pytest.raises(LoopConvergenceError, match="did not converge at t=0.01"):
        simulate(biased_loop(fmus, 1.0, -1.0), 1.0, H)


def sine_loop(fmus, k):
    """``a.y = k sin(b.y) + t`` and ``b.y = -a.y``: x = a.y solves ``x + k sin(x) = t``."""
    return System({"a": fmus["TinySine"], "b": fmus["TinyGainB"]},
                  [("a", "y", "b", "u"), ("b", "y", "a", "u")], {"a.k": k, "b.k": 1.0})


@pytest.mark.parametrize("method", ["auto", "newton"])
def test_a_nonlinear_loop_is_solved_to_its_residual(fmus, method):
    # |d(k sin x)/dx| up to 3: fixed-point iteration diverges near x = 0, Newton must take it
    with Master(sine_loop(fmus, 3.0)) as master:
        result = master.run(1.0, H, loop_method=method)
        (solver,) = master.loops
    x, t = result["a.y"], result["time"]
    np.testing.assert_allclose(x + 3.0 * np.sin(x), t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(result["b.y"], -x, rtol=0, atol=1e-9)   # to the loop tolerance
    assert solver.method == method and solver.solves == len(t) + 1   # initialization, then every point
    # the solution is the root found independently (x + 3 sin x is increasing near 0 for t <= 1)
    from scipy.optimize import brentq

    for k in (10, 50, 100):
        assert x[k] == pytest.approx(brentq(lambda v: v + 3.0 * np.sin(v) - t[k], -1.0, 1.0), abs=1e-9)


def test_fixed_point_iteration_alone_fails_the_nonlinear_loop(fmus):
    with pytest.raises(LoopConvergenceError):
        simulate(sine_loop(fmus, 3.0), 0.2, H, loop_method="fixed-point", loop_iterations=50)


def test_two_loops_in_one_system_are_each_solved_as_when_alone(fmus):
    both = System({"a": fmus["TinyBiased"], "b": fmus["TinyGainA"], "c": fmus["TinySine"],
                   "d": fmus["TinyGainB"]},
                  [("a", "y", "b", "u"), ("b", "y", "a", "u"), ("c", "y", "d", "u"), ("d", "y", "c", "u")],
                  {"a.k": 2.0, "b.k": 2.0, "c.k": 3.0, "d.k": 1.0})
    with Master(both) as master:
        result = master.run(0.5, H)
        loops = master.loops
    assert len(loops) == 2
    assert sorted(len(s.torn_names) for s in loops) == [1, 1]
    first = simulate(biased_loop(fmus, 2.0, 2.0), 0.5, H)
    second = simulate(sine_loop(fmus, 3.0), 0.5, H)
    np.testing.assert_array_equal(result["a.y"], first["a.y"])
    np.testing.assert_array_equal(result["c.y"], second["a.y"])


def test_a_loop_of_integers_is_torn_and_iterated_to_its_fixed_point(fmus):
    """a.y = b.y (Integer pass-through), b.y = (a.y + 2) // 2: from 0 the iteration reaches 1."""
    system = System({"a": fmus["TinyIntPass"], "b": fmus["TinyHalving"]},
                    [("a", "y", "b", "u"), ("b", "y", "a", "u")], {"b.n": 2})
    with Master(system) as master:
        result = master.run(0.05, H)
        (solver,) = master.loops
    assert result["a.y"].dtype == np.int32
    assert list(result["a.y"]) == [1] * len(result) and list(result["b.y"]) == [1] * len(result)
    assert len(solver.torn_names) == 1 and solver.torn_names[0] in ("a.y", "b.y")


def test_newton_halves_a_step_that_would_overshoot():
    """G(x) = x - atan(x - 1), root 1. The solve starts from the output read, x0 = G(4) = 2.75; the
    full Newton step on F = G(x) - x lands at -1.53, where |F| is larger (plain Newton diverges from
    |x - 1| > 1.39), so it is halved to 0.61, and Newton converges from there."""
    from cosim.engine.loops import LoopSolver

    bus = np.array([4.0])
    seen = {"input": 4.0}
    trials = []

    def run_ops(ops):
        if ops == ("pass",):            # set the loop's inputs from the bus
            seen["input"] = float(bus[0])
            trials.append(seen["input"])
        else:                           # read the torn output
            bus[0] = seen["input"] - math.atan(seen["input"] - 1.0)

    solver = LoopSolver("x -> x", ("pass",), ("read",), [(bus, np.array([0]))], 1, run_ops,
                        tolerance=1e-12, max_iterations=50, method="newton")
    bus[0] = 4.0 - math.atan(3.0)       # what the output reads at the start
    seen["input"] = 4.0
    solver()
    assert seen["input"] == pytest.approx(1.0, abs=1e-11)
    x0 = 4.0 - math.atan(3.0)
    full = x0 - math.atan(x0 - 1.0) * (1.0 + (x0 - 1.0) ** 2)          # -F / F'
    assert abs(math.atan(full - 1.0)) > abs(math.atan(x0 - 1.0))          # the full step overshoots
    at = [k for k, t in enumerate(trials) if t == pytest.approx(full, abs=1e-4)]   # a difference Jacobian
    assert at, trials                                                     # it was tried ...
    assert trials[at[0] + 1] == pytest.approx(x0 + 0.5 * (trials[at[0]] - x0), rel=1e-12)  # ... then halved


@pytest.mark.parametrize("bad, match", [({"loop_tolerance": 0.0}, "loop tolerance"),
                                        ({"loop_iterations": 0}, "iteration limit"),
                                        ({"loop_method": "secant"}, "loop method")])
def test_bad_loop_options_are_named(fmus, bad, match):
    with pytest.raises(ValueError, match=match):
        simulate(biased_loop(fmus, 0.5, 0.5), 0.1, H, **bad)


# -- the project's closed loop with a plant that declares no dependencies -------------

def test_closed_loop_with_a_pythonfmu_default_plant_matches_the_declared_plant(fmu_dir, tmp_path):
    from cosim.experiments.runs import loop_system

    stripped = tmp_path / "FlexibleJointRobot.fmu"
    shutil.copy(fmu_dir / "FlexibleJointRobot.fmu", stripped)
    set_dependencies(stripped, {f"{n}[{i}]": None for n in ("q", "dq", "qf", "dqf") for i in (1, 2)})
    truth_system = loop_system("nominal", "composite", fmu_dir)
    system = loop_system("nominal", "composite", fmu_dir)
    system.components = dict(system.components, plant=stripped)
    truth = simulate(truth_system, 0.5, 1e-3)
    with Master(system) as master:
        result = master.run(0.5, 1e-3)
        (solver,) = master.loops
    # tau does not depend on qf, so qf is outside the loop, but solved with it (loops.block)
    assert sorted(solver.torn_names) == sorted(f"plant.{n}[{i}]" for n in ("q", "dq", "qf", "dqf")
                                               for i in (1, 2))
    assert solver.ports == 16
    assert solver.total_passes == solver.solves
    for name in truth.dtype.names:
        np.testing.assert_array_equal(result[name], truth[name], err_msg=name)


def test_simulate_command_runs_an_ssp_whose_plant_declares_no_dependencies(fmu_dir, tmp_path, capsys):
    from cosim.tools.cli import main

    fmus = tmp_path / "fmus"
    fmus.mkdir()
    for fmu in fmu_dir.glob("*.fmu"):  # all of them, or `ssp` builds afresh
        shutil.copy(fmu, fmus / fmu.name)
    set_dependencies(fmus / "FlexibleJointRobot.fmu",
                     {f"{n}[{i}]": None for n in ("q", "dq", "qf", "dqf") for i in (1, 2)})
    ssp = tmp_path / "loop.ssp"
    assert main(["ssp", "--fmu-dir", str(fmus), "--out", str(ssp)]) == 0
    out = tmp_path / "out"
    assert main(["simulate", str(ssp), "--stop-time", "0.2", "--loop-tolerance", "1e-12",
                 "--out", str(out)]) == 0
    assert (out / "results.csv").read_text().count("\n") == 202  # header + 201 rows
    # a loop the chosen method cannot solve is found before the run: bad input, exit 2
    assert main(["simulate", str(ssp), "--stop-time", "0.2", "--loop-method", "none",
                 "--out", str(out)]) == 2
    assert "algebraic loop: plant.q[1] -> ctrl.q[1] -> ctrl.tau[1] -> plant.tau[1]" in capsys.readouterr().err
    assert main(["simulate", str(ssp), "--loop-tolerance", "-1", "--out", str(out)]) == 2
    assert "--loop-tolerance -1.0 must be > 0" in capsys.readouterr().err


#: The arm as a plain pythonfmu FMU, as a third party would write it: attributes
#: for variables, no ModelStructure dependencies, pythonfmu's own binary.
PLAIN_PLANT = """\
from plant_fmu.model import FlexibleJointArm

NAMES = [n + "[" + str(i) + "]" for n in ("q", "dq", "qf", "dqf") for i in (1, 2)]


class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.arm = FlexibleJointArm()
        self.tau = [0.0, 0.0]
        for i in range(2):
            self.register_variable(Real("tau[%d]" % (i + 1), causality=IN, getter=lambda i=i: self.tau[i],
                                        setter=lambda v, i=i: self.tau.__setitem__(i, v)))
        for k, name in enumerate(NAMES):
            self.register_variable(Real(name, causality=OUT, getter=lambda k=k: self.arm.x[k]))

    def do_step(self, current_time, step_size):
        self.arm.step(current_time, step_size, tuple(self.tau))
        return True
"""


def test_closed_loop_with_a_plain_pythonfmu_plant_tracks_as_our_plant(fmu_dir, tmp_path):
    from cosim.experiments.runs import loop_connections, loop_parameters

    (plain,) = build_fmus([write_script(tmp_path, "PlainArm", PLAIN_PLANT)], tmp_path / "fmus")
    ctrl = {k: v for k, v in loop_parameters("nominal", "composite").items() if k.startswith("ctrl.")}
    ours = System({"plant": fmu_dir / "FlexibleJointRobot.fmu", "ctrl": fmu_dir / "CompositeNNController.fmu"},
                  loop_connections(), ctrl)
    theirs = System(dict(ours.components, plant=plain), loop_connections(), ctrl)
    outputs = ["plant.q[1]", "plant.q[2]", "ctrl.e[1]", "ctrl.e[2]", "ctrl.tau[1]", "ctrl.tau[2]"]
    truth = simulate(ours, 1.0, 1e-3, outputs=outputs)
    result = simulate(theirs, 1.0, 1e-3, outputs=outputs)
    for name in outputs:
        np.testing.assert_array_equal(result[name], truth[name], err_msg=name)
