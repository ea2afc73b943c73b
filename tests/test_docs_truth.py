"""What the docs say about the project, checked against the project.

The counts and times of the test suite are not written by hand (``.ci/run``
prints and files them for each run); every user-guide page is listed where
the README and the home page list the guide; the plant's declared ranges say
what its checks refuse.
"""
from __future__ import annotations

import re
import subprocess
import textwrap
from pathlib import Path

import pytest

from plant_fmu.fmu import VARIABLES as PLANT_VARIABLES

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("page", ["README.md", "docs/index.md", "docs/guide/install.md"])
def test_no_page_states_a_count_of_tests(page):
    # a count typed into a page drifts as the suite grows; the summary of a run is the count
    text = (ROOT / page).read_text()
    counts = re.findall(r"\b\d+ (?:tests|passed|run)\b", text)
    assert counts == [], f"{page} states {counts}: point to what .ci/run prints instead"


@pytest.mark.parametrize("page", ["README.md", "docs/index.md"])
def test_the_guide_lists_every_page_of_the_guide(page):
    text = (ROOT / page).read_text()
    prefix = "docs/guide/" if page == "README.md" else "guide/"
    linked = set(re.findall(re.escape(prefix) + r"([\w-]+\.md)", text))
    pages = {p.name for p in (ROOT / "docs" / "guide").glob("*.md")}
    assert pages - linked == set(), f"{page} does not link {sorted(pages - linked)}"


def test_the_readme_names_every_extra():
    text = (ROOT / "README.md").read_text()
    extras = re.search(r"\[project\.optional-dependencies\](.*?)\n\[", (ROOT / "pyproject.toml").read_text(),
                       re.S).group(1)
    names = re.findall(r"^(\w+) = \[", extras, re.M)
    assert "fast" in names
    for name in names:
        assert f"'.[{name}]'" in text, f"the README does not name the extra {name}"


def test_the_demo_sample_of_the_install_guide_is_the_readmes():
    # both pages show what `flexcosim demo` prints: the same block, metrics header line included
    def sample(page):
        text = (ROOT / page).read_text()
        return re.search(r"```text\n(built .*?)```", text, re.S).group(1)

    assert sample("docs/guide/install.md") == sample("README.md")
    assert "\nMetrics of 40 s runs: " in sample("README.md")


def test_the_plant_says_which_minima_are_exclusive():
    # FMI ranges are inclusive: where the FMU refuses the min itself, the description says so
    bounded = [v for v in PLANT_VARIABLES if v.min is not None]
    strict = {v.name for v in bounded if v.strict_min}
    assert {"K[1]", "K[2]", "J[1]", "J[2]", "l[1]", "l[2]", "m[1]", "m[2]"} == strict
    for v in bounded:
        refused = v.check(float(v.min)) is not None
        assert refused == (v.name in strict)
        assert ("the min is exclusive" in v.description) == refused, v.description
        if "[" in v.name:
            assert re.search(r", joint [12]$", v.description), "the element's tail stays last (FMI 3.0 arrays)"


def test_the_plant_fmu_declares_the_exclusive_minima(plant_fmu):
    from fmpy import read_model_description

    variables = {v.name: v for v in read_model_description(str(plant_fmu)).modelVariables}
    for name in ("K[1]", "K[2]", "J[1]", "l[2]", "m[1]"):
        assert variables[name].min == "0.0"
        assert "(> 0: the min is exclusive)" in variables[name].description
    assert "exclusive" not in variables["B[1]"].description  # B = 0 is a plant without damping


def _stage_function() -> str:
    """The summary part of .ci/run: from ``summary=`` to the end of ``stage()``."""
    lines = (ROOT / ".ci" / "run").read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("summary="))
    end = next(i for i, line in enumerate(lines) if i > start and line == "}")
    return "\n".join(lines[start:end + 1])


def test_ci_files_the_counts_pytest_printed(tmp_path):
    log = tmp_path / "pytest.log"
    log.write_text("....\n[100%]\n== slowest ==\n700 passed, 3 skipped, 12 deselected in 480.12s (0:08:00)\n")
    script = textwrap.dedent(f"""\
        set -euo pipefail
        {_stage_function()}
        stage install
        stage "default suite" {log}
        cat "$summary"
        """)
    done = subprocess.run(["bash", "-c", script], cwd=tmp_path, capture_output=True, text=True, check=True)
    rows = done.stdout.splitlines()
    assert rows[:2] == ["| stage | wall time [s] | pytest says |", "|---|---|---|"]
    assert re.fullmatch(r"\| install \| \d+ \|  \|", rows[2])
    assert re.fullmatch(r"\| default suite \| \d+ \| 700 passed, 3 skipped, 12 deselected in 480.12s "
                        r"\(0:08:00\) \|", rows[3])
    assert (tmp_path / "build" / "ci" / "summary.md").read_text() == done.stdout


def test_the_cross_check_files_are_written_for_fmi2_only(tmp_path):
    # the README's command table and the checking guide: beside each FMI 2.0 FMU, none for FMI 3.0
    from cosim.fmi.export import build_all
    from cosim.fmi.specs import FMUS

    plant = [s for s in FMUS if s.model_identifier == "FlexibleJointRobot"]
    built = build_all(tmp_path, specs=plant, fmi=(2, 3))
    assert built == [tmp_path / "FlexibleJointRobot.fmu", tmp_path / "fmi3" / "FlexibleJointRobot.fmu"]
    assert {p.name for p in tmp_path.glob("FlexibleJointRobot_*")} == {
        "FlexibleJointRobot_in.csv", "FlexibleJointRobot_ref.csv", "FlexibleJointRobot_ref.opt"}
    assert sorted(p.name for p in (tmp_path / "fmi3").iterdir()) == ["FlexibleJointRobot.fmu"]
