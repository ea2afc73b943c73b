"""The tuned presets over 1000 s with the long-run study's measurement noise (``slow``).

The presets ``composite-tuned`` and ``rigid-tuned`` are the long-run study's winner
``sigma-proj28`` and that winner at gamma = 0 (``sigma-proj28-rigid``), the same parameters to the
bit (checked here, fast). So the rows the study printed in docs/study/longrun/ are what the
presets give; the slow test runs them again, as ``flexcosim longrun`` does
(:func:`cosim.experiments.longrun.run_cases` on the study simulator,
:func:`cosim.experiments.studysim.longrun_runner`, which tests/test_studysim.py holds to the
in-process loop bit for bit; the in-process loop itself without numba), white Gaussian noise of
:data:`~cosim.experiments.longrun.NOISE` on every measurement, seed 0 for the ranking family and 7
for the held-out one), on

* K = 50 and K = 300 (the study's ``K50`` and ``stiff``, the paper's sine),
* K = 30 (``soft``, the paper's Fig. 6 plant, outside the ranking family),
* a held-out plant and reference (``heavy``, +20 % lengths and masses, on ``random:1;period=12``),

with PD on each, and checks that every run of a tuned preset stays bounded with a last-tenth error
below PD's (where PD diverges, bounded is the claim) and the effort bound of the study, except
``rigid-tuned`` on K = 30, which the docs say diverges at 5.3 s (the study printed 5.6 s; the
code of today gives 5.309 s, the study's own case as well); and that each row the docs print
for these members is printed again to the digit (:func:`~cosim.experiments.longrun.member_table`).

Size: 10 runs of 1000 s and 2 that diverge within seconds, on two threads of the simulator.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from cosim.experiments.longrun import (DEFAULT_PLAN, EFFORT_BOUND, Case, controller_params, member_table,
                                       ratios, run_cases)
from cosim.experiments.studysim import longrun_runner

ROOT = Path(__file__).resolve().parents[1]
STUDY_PAGES = [ROOT / "docs" / "study" / "longrun" / name for name in ("members.md", "claims.md", "heldout.md")]
SINE = DEFAULT_PLAN.references[0]
HELD_OUT = ("random:1;period=12", "heavy", DEFAULT_PLAN.heldout_noise_seeds[0])
#: (reference, plant, noise seed) of each member run.
MEMBERS = [(SINE, "K50", 0), (SINE, "stiff", 0), (SINE, "soft", 0), HELD_OUT]
#: The study's names of the presets (its configurations are named so in the docs' tables).
PRESETS = {"sigma-proj28": "composite-tuned", "sigma-proj28-rigid": "rigid-tuned"}
#: What the docs say of rigid-tuned on K = 30 (docs/studies/longrun.md, docs/study/longrun/claims.md).
RIGID_SOFT_DIVERGES_AT = 5.3


def test_the_tuned_presets_are_the_studys_winner():
    winner = DEFAULT_PLAN.settings("sigma-proj28")
    assert controller_params("composite-tuned", {}) == controller_params(DEFAULT_PLAN.base, winner)
    assert controller_params("rigid-tuned", {}) == controller_params(DEFAULT_PLAN.base, {**winner, "gamma": 0.0})


def _cases():
    cases = []
    for reference, plant, seed in MEMBERS:
        cases.append(Case("pd", "pd", {}, reference, plant, seed, DEFAULT_PLAN.horizon))
        cases += [Case(name, preset, {}, reference, plant, seed, DEFAULT_PLAN.horizon)
                  for name, preset in PRESETS.items()]
    return cases


def _documented_rows() -> set:
    rows = set()
    for page in STUDY_PAGES:
        rows |= {line for line in page.read_text(encoding="utf-8").splitlines() if re.match(r"^\| (pd|sigma-)", line)}
    return rows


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
            if (name, plant) == ("sigma-proj28-rigid", "soft"):
                assert row["status"] == "diverged", row["status"]
                assert round(row["diverged_at"], 1) == RIGID_SOFT_DIVERGES_AT, row["diverged_at"]
                continue
            assert row["status"] == "ok", (name, plant, row["diverged_at"], row["cause"])
            assert all(math.isfinite(row[f"tail_e_{i}"]) for i in (1, 2))
            if pd["status"] == "ok":
                x = with_ratios[(name, plant)]
                assert x["error_ratio"] < 1.0, (name, plant, x["error_ratio"])
                assert x["effort_ratio"] <= EFFORT_BOUND, (name, plant, x["effort_ratio"])
            else:
                assert plant == "soft"  # PD diverges on K = 30 (docs: at 6.6 s); bounded is the claim
    # the rows the docs print for these members, to the digit
    ours = set(member_table(rows).splitlines()[2:])
    documented = {line for line in _documented_rows()
                  if any(f"| `{ref}` | {plant} |" in line for ref, plant, _ in MEMBERS)}
    assert len(documented) >= 10, sorted(documented)
    missing = sorted(documented - ours)
    assert not missing, "rows of the docs the presets no longer give:\n" + "\n".join(missing)
