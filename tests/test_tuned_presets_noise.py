"""The tuned presets over 1000 s with the frontier study's measurement noise (``slow``).

The presets ``composite-tuned`` and ``rigid-tuned`` are the frontier study's winner (the first
finalist of docs/study/frontier/summary.json) and that winner at gamma = 0 (``<winner>-rigid``),
the same parameters to the bit (checked here, fast). So the rows the study printed in
docs/study/frontier/ are what the presets give; the slow test runs them again, as ``flexcosim
longrun --plan frontier`` does (:func:`cosim.experiments.longrun.run_cases` on the study
simulator, :func:`cosim.experiments.studysim.longrun_runner`, which tests/test_studysim.py holds
to the in-process loop bit for bit), white Gaussian noise of
:data:`~cosim.experiments.longrun.NOISE` on every measurement, on

* a point-to-point motion that rests on K = 300 (where the previous presets diverged at 22 s)
  and on the soft arm K = 30, and the faster sine on K = 50 (ranking members),
* a held-out plant and reference (``heavy``, +20 % lengths and masses, on ``random:1;period=12``),

with PD on each, and checks that every run of ``composite-tuned`` stays bounded with a last-tenth
error below PD's (where PD diverges, bounded is the claim) within the study's effort bound, that
``rigid-tuned`` diverges on the soft arm and is bounded and below PD elsewhere, and that each row
the docs print for these members is printed again to the digit
(:func:`~cosim.experiments.longrun.member_table`).

The preset ``composite-lag`` is the configuration ``lag100-G9`` of the frontier's second round
(``flexcosim longrun --plan lag``, docs/study/lag/); the slow test runs it with PD on the soft
arm, on K = 50 and on the held-out member, and checks that it is bounded, below PD where PD is
bounded and that the second round's rows are printed again to the digit.

The preset ``rigid-lag`` is the configuration ``rigid-lag50`` that won the frontier's third round
(``flexcosim longrun --plan rigid``, docs/study/rigid/): the slow test runs it on the same three
members as ``composite-lag`` and checks the same, the soft arm included, where ``rigid-tuned``
diverges.

Size: 20 runs of 1000 s and 4 that diverge within a minute on the soft arm (PD three times,
``rigid-tuned`` once), on two threads of the simulator.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from cosim.experiments.frontier import FRONTIER_PLAN, LAG_PLAN, RIGID_PLAN
from cosim.experiments.longrun import Case, controller_params, member_table, ratios, run_cases
from cosim.experiments.studysim import longrun_runner

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "docs" / "study" / "frontier"
STUDY_PAGES = [STUDY / name for name in ("members.md", "heldout.md")]
WINNER = json.loads((STUDY / "summary.json").read_text(encoding="utf-8"))["finalists"][0]
P2P, FASTER = FRONTIER_PLAN.references[1], FRONTIER_PLAN.references[0]
HELD_OUT = ("random:1;period=12", "heavy", FRONTIER_PLAN.heldout_noise_seeds[0])
#: (reference, plant, noise seed) of each member run.
MEMBERS = [(P2P, "stiff", 0), (P2P, "soft", 1), (FASTER, "K50", 0), HELD_OUT]
#: The study's names of the presets (its configurations are named so in the docs' tables).
PRESETS = {WINNER: "composite-tuned", f"{WINNER}-rigid": "rigid-tuned"}


def test_the_tuned_presets_are_the_studys_winner():
    winner = FRONTIER_PLAN.settings(WINNER)
    assert controller_params("composite-tuned", {}) == controller_params(FRONTIER_PLAN.base, winner)
    assert controller_params("rigid-tuned", {}) == controller_params(FRONTIER_PLAN.base, {**winner, "gamma": 0.0})


def _cases():
    cases = []
    for reference, plant, seed in MEMBERS:
        cases.append(Case("pd", "pd", {}, reference, plant, seed, FRONTIER_PLAN.horizon))
        cases += [Case(name, preset, {}, reference, plant, seed, FRONTIER_PLAN.horizon)
                  for name, preset in PRESETS.items()]
    return cases


def _study_rows(cases, study: Path = STUDY) -> list:
    """A study's own rows (its journal, ``rows.jsonl`` in ``study``) of the cases it ran."""
    journal = {}
    for line in (study / "rows.jsonl").read_text(encoding="utf-8").splitlines():
        if line.strip():
            row = json.loads(line)
            journal[(row["config"], row["reference"], row["plant"], row["noise_seed"])] = row
    keys = [(c.config, c.reference, c.plant, c.noise_seed) for c in cases]
    return [journal[k] for k in keys if k in journal]


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_tuned_presets_with_noise_over_1000_s(tmp_path):
    rows = run_cases(_cases(), tmp_path / "rows.jsonl", workers=2, progress=False, runner=longrun_runner)
    by = {(r["config"], r["plant"]): r for r in rows}
    with_ratios = {(r["config"], r["plant"]): r for r in ratios(rows)}
    print(member_table(rows))
    for (config, plant), row in by.items():
        print(f"{config} on {plant}: {row['status']}, {row['wall_time_s']} s of wall time")
    for name in PRESETS:
        for _, plant, _ in MEMBERS:
            row, pd = by[(name, plant)], by[("pd", plant)]
            if (name, plant) == (f"{WINNER}-rigid", "soft"):
                # without the corrective torque the soft arm is lost, as PD is
                assert row["status"] == "diverged" and row["diverged_at"] < 100.0, row["status"]
                continue
            assert row["status"] == "ok", (name, plant, row["diverged_at"], row["cause"])
            assert all(math.isfinite(row[f"tail_e_{i}"]) for i in (1, 2))
            if pd["status"] == "ok":
                x = with_ratios[(name, plant)]
                assert x["error_ratio"] < 1.0, (name, plant, x["error_ratio"])
                assert x["effort_ratio"] <= FRONTIER_PLAN.effort_bound, (name, plant, x["effort_ratio"])
            else:
                assert plant == "soft"  # PD diverges on K = 30; bounded is the claim
    # the rows the study printed for these members (docs/study/frontier/members.md, heldout.md), to the digit
    studied = _study_rows(_cases())
    assert len(studied) >= 9, [r["config"] for r in studied]
    theirs = set(member_table(studied).splitlines()[2:])
    ours = {line for line in member_table(rows).splitlines()[2:]}
    missing = sorted(theirs - ours)
    assert not missing, "rows of the study the presets no longer give:\n" + "\n".join(missing)
    pages = "".join(page.read_text(encoding="utf-8") for page in STUDY_PAGES)
    assert all(line in pages for line in theirs)


#: The named presets beyond the first round: (preset, its study, its plan, its configuration there).
LATER_PRESETS = [("composite-lag", ROOT / "docs" / "study" / "lag", LAG_PLAN, "lag100-G9"),
                 ("rigid-lag", ROOT / "docs" / "study" / "rigid", RIGID_PLAN, "rigid-lag50")]
LATER_MEMBERS = [(P2P, "soft", 1), (FASTER, "K50", 0), HELD_OUT]


@pytest.mark.parametrize("preset, study, plan, config", LATER_PRESETS)
def test_a_later_preset_is_its_rounds_configuration(preset, study, plan, config):
    # composite-lag was chosen on goals of its own and held out by name; rigid-lag won its round
    finalists = json.loads((study / "summary.json").read_text(encoding="utf-8"))["finalists"]
    assert config in plan.heldout_also or config == finalists[0], finalists
    assert controller_params(preset, {}) == controller_params(plan.base, plan.settings(config))


@pytest.mark.slow
@pytest.mark.timeout(3600)
@pytest.mark.parametrize("preset, study, plan, config", LATER_PRESETS)
def test_a_later_preset_with_noise_over_1000_s(tmp_path, preset, study, plan, config):
    cases = []
    for reference, plant, seed in LATER_MEMBERS:
        cases += [Case("pd", "pd", {}, reference, plant, seed, plan.horizon),
                  Case(config, preset, {}, reference, plant, seed, plan.horizon)]
    rows = run_cases(cases, tmp_path / "rows.jsonl", workers=2, progress=False, runner=longrun_runner)
    by = {(r["config"], r["plant"]): r for r in rows}
    with_ratios = {(r["config"], r["plant"]): r for r in ratios(rows)}
    for _, plant, _ in LATER_MEMBERS:
        row, pd = by[(config, plant)], by[("pd", plant)]
        assert row["status"] == "ok", (plant, row["diverged_at"], row["cause"])
        if pd["status"] == "ok":
            assert with_ratios[(config, plant)]["error_ratio"] < 1.0, plant
        else:
            assert plant == "soft"
    studied = _study_rows(cases, study)
    assert len(studied) == len(cases), [r["config"] for r in studied]
    assert member_table(studied) == member_table(rows)
