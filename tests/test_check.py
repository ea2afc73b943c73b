"""``flexcosim check``: the project's FMUs pass, and the checks catch what they claim to on third-party FMUs."""
from __future__ import annotations

import io

import pytest

from cosim.fmi.specs import FMUS
from cosim.tools.hosts import libcosim as libcosim_host
from cosim.tools.check import CHECKS, FAILED, NOT_RUN, OK, SKIPPED, check_fmu, check_fmus, read_info
from cosim.tools.hosts import compare, find_hosts, format_hosts
from cosim.tools.cli import main

import tinyfmus

#: A pythonfmu model that kills its host process at its third step.
SUICIDE = tinyfmus.pass_through("""
    if current_time > 2.5e-3:
        import os, signal
        os.kill(os.getpid(), signal.SIGKILL)
    self.y = self.u
""")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """Third-party (plain pythonfmu) FMUs: an integrator, a gain and one that kills its host."""
    work = tmp_path_factory.mktemp("third_party")
    src = work / "src"
    src.mkdir()
    scripts = [tinyfmus.write_script(src, "CheckIntegrator", tinyfmus.INTEGRATOR),
               tinyfmus.write_script(src, "CheckGain", tinyfmus.GAIN),
               tinyfmus.write_script(src, "CheckSuicide", SUICIDE)]
    fmus = dict(zip(("integrator", "gain", "suicide"), tinyfmus.build_fmus(scripts, work / "fmus")))
    return fmus


def test_every_project_fmu_passes_every_check(fmu_dir):
    paths = [fmu_dir / f"{s.model_identifier}.fmu" for s in FMUS]
    out = io.StringIO()
    problems = check_fmus(paths, out=out)
    table = out.getvalue()
    print(table)
    header = table.splitlines()[0]
    assert all(s.model_identifier in header for s in FMUS)
    assert all(any(line.startswith(c) for line in table.splitlines()) for c in CHECKS)
    assert [str(p) for p in problems] == []


def test_plant_outcomes_are_all_ok_in_every_host(plant_fmu):
    """The test extras bring Ecos and libcosim, the machine a C compiler: every host is found and runs it."""
    assert all(host.found for host in find_hosts().values()), format_hosts(find_hosts())
    outcomes = {}
    assert check_fmu(plant_fmu, outcomes=outcomes) == []
    ran = {name: o.status for name, o in outcomes.items()}
    assert ran == {name: OK for name in CHECKS}


def test_the_table_says_which_hosts_were_found(plant_fmu, monkeypatch):
    out = io.StringIO()
    check_fmus([plant_fmu], out=out)
    assert ("hosts found: fmpy (fmpy " in out.getvalue() and "libcosim (libcosimpy " in out.getvalue()
            and "c-host (fmi2_runner and fmi3_runner, compiled with " in out.getvalue())
    # a host that is not installed is named with what installs it, and skips rather than fails
    real_find_spec = libcosim_host.importlib.util.find_spec
    monkeypatch.setattr(libcosim_host.importlib.util, "find_spec",
                        lambda name, *a: None if name == "libcosimpy" else real_find_spec(name, *a))
    outcomes = {}
    assert check_fmu(plant_fmu, outcomes=outcomes) == []
    assert outcomes["libcosim"].status == SKIPPED
    assert outcomes["libcosim"].note == "not found: pip install libcosimpy"
    assert "; not found: libcosim: pip install libcosimpy" in format_hosts(find_hosts())


def test_host_comparison_names_the_first_difference():
    reference = [[0.0, 1.0], [0.5, 2.0], [1.0, 3.0]]
    assert compare("the C host", reference, [[0.0, 1.0], [0.5, 2.0], [1.0, 3.0]], ["a", "b"]) == []
    assert compare("the C host", reference, [[0.0, 1.0], [0.5, 2.0 + 1e-15], [1.0, 3.0]], ["a", "b"]) == [
        f"b at step 1: the C host {2.0 + 1e-15!r}, fmpy 2.0"]
    # libcosim's rows start after the first step; relative tolerance on top
    assert compare("libcosim", reference, [[0.5, 2.0 + 1e-15], [1.0, 3.0]], ["a", "b"], first_row=1,
                   rtol=1e-12) == []
    assert compare("ecos", reference, [[0.0, 1.0]], ["a", "b"], decimals=6) == ["ecos gave 1 rows, expected 3"]


def test_cli_exits_0_when_it_finds_no_problems(fmu_dir, capsys):
    code = main(["check", "--no-c-host", str(fmu_dir / "FlexibleJointRobot.fmu"),
                 str(fmu_dir / "CompositeNNController.fmu")])
    out = capsys.readouterr().out
    n = sum(1 for line in out.splitlines() if line.startswith("problem: "))
    assert code == n == 0
    assert "0 problems in 2 FMUs" in out
    assert "note: FlexibleJointRobot: ecos, libcosim, c-host skipped: switched off" in out.splitlines()


def test_third_party_gain_with_a_false_model_structure(tiny):
    # pythonfmu writes no dependencies ("depends on everything"): true for y = -k u.
    outcomes = {}
    problems = check_fmu(tiny["gain"], c_host=False, outcomes=outcomes)
    assert outcomes["dependencies"].status == OK
    # ... and no units at all.
    assert outcomes["units"].status == FAILED
    assert {p.message for p in problems if p.check == "units"} == {"Real k has no unit", "Real u has no unit",
                                                                    "Real y has no unit"}
    # Declaring y independent of u is a lie the check must catch.
    tinyfmus.set_dependencies(tiny["gain"], {"y": []})
    problems = check_fmu(tiny["gain"], c_host=False)
    deps = [p.message for p in problems if p.check == "dependencies"]
    assert deps == ["y changes when u change at a communication point, "
                    "but ModelStructure does not declare it dependent on them"]


def test_third_party_integrator_over_declared_and_without_a_c_host_binary_of_ours(tiny, empty_tempdir):
    tinyfmus.set_dependencies(tiny["integrator"], {"y": ["u"]})
    outcomes = {}
    problems = check_fmu(tiny["integrator"], outcomes=outcomes)
    # not even the crashed ecos run leaves its unpacked FMU behind
    assert list(empty_tempdir.iterdir()) == []
    messages = {(p.check, p.message.split(",")[0]) for p in problems}
    assert ("dependencies", "y is declared dependent on u") in messages
    # Plain pythonfmu FMUs do not declare FMU state support: skipped, not failed.
    for name in ("state", "serialize"):
        assert outcomes[name].status == SKIPPED and "FMUstate" in outcomes[name].note, outcomes[name]
    assert outcomes["reset"].status == OK, outcomes["reset"]
    # Plain pythonfmu binaries need the host's Python: Ecos and our C host crash on it (a problem, not
    # a crash here); libcosim, in a Python process, runs it.
    assert outcomes["ecos"].status == FAILED
    assert outcomes["ecos"].problems[0].startswith("ecos exited with")
    assert outcomes["c-host"].status == FAILED
    # (a C host loads a plain pythonfmu binary without the Python symbols it expects)
    assert outcomes["c-host"].problems[0].startswith("the C host ended with exit status 2: cannot load ")
    assert "undefined symbol: _Py" in outcomes["c-host"].problems[0]
    assert outcomes["libcosim"].status == OK, outcomes["libcosim"]


def test_an_fmu_that_kills_its_host_is_reported(tiny, empty_tempdir):
    outcomes = {}
    problems = check_fmu(tiny["suicide"], c_host=False, outcomes=outcomes)
    # the killed child's extraction is removed all the same
    assert list(empty_tempdir.iterdir()) == []
    assert outcomes["dependencies"].status == FAILED
    assert "died with signal 9 during this check" in outcomes["dependencies"].problems[0]
    assert all(outcomes[name].status == NOT_RUN for name in ("state", "serialize", "reset"))
    assert any(p.check == "dependencies" for p in problems)


def test_not_an_fmu(tmp_path):
    bad = tmp_path / "Broken.fmu"
    bad.write_bytes(b"not a zip")
    outcomes = {}
    problems = check_fmu(bad, outcomes=outcomes)
    assert outcomes["validate"].status == FAILED
    # one problem: every other check needs the modelDescription it could not read
    assert all(outcomes[name].status == NOT_RUN for name in CHECKS if name != "validate")
    assert [(p.fmu, p.check) for p in problems] == [("Broken.fmu", "validate")]
    assert problems[0].message == "not an FMU: not a ZIP archive"


def test_read_info_of_the_plant(plant_fmu):
    info = read_info(plant_fmu)
    assert info.model_identifier == "FlexibleJointRobot"
    assert [v.name for v in info.inputs] == ["tau[1]", "tau[2]", "tau_load[1]", "tau_load[2]"]
    assert all(info.dependencies[v.name] == [] for v in info.outputs)
    assert info.step_size == 1e-3 and info.can_get_set_state and info.can_serialize


def test_the_docs_host_table_is_the_registrys():
    """docs/guide/checking.md's host table is written from cosim.tools.hosts (write_host_table), never by hand."""
    from pathlib import Path

    from cosim.tools.hosts import CHECK_HOSTS, TABLE_BEGIN, TABLE_END, host_table

    text = (Path(__file__).resolve().parents[1] / "docs" / "guide" / "checking.md").read_text()
    assert text.split(TABLE_BEGIN, 1)[1].split(TABLE_END, 1)[0] == "\n" + host_table()
    # check has a column per host of the registry it runs, in the registry's order
    assert CHECKS[-len(CHECK_HOSTS):] == CHECK_HOSTS
