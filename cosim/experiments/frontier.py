"""The frontier study: what the long-run study could not afford, on the study simulator.

`flexcosim longrun --plan frontier` runs :data:`FRONTIER_PLAN` through
:func:`cosim.experiments.longrun.study` (the same ranking, admissibility, held-out family and
journal) and adds the frontier (:func:`frontier`): per configuration, the final error against
the effort, the bursts and the margin to divergence, over the ranking family.

The family: 3 kinds of reference (the faster sine of period 10 s, a point-to-point motion that
rests, a random multi-sine) x 4 plants (K = 300, the soft arm K = 30, K = 50, nominal) x 2 noise
seeds = 24 members, 1000 s each, with the long-run study's measurement noise; held out: the
paper's sine, another multi-sine and another point-to-point motion (other strokes, timings and
centres) x the +-20 % link plants x 2 other noise seeds = 12 members. The paper's sine on the
nominal arm is the claims' case (run through the FMUs, without noise), so the ranking never sees
it either. The configurations explore the hidden size of the rigid network (up to 200), the
first-layer range (``v_scale``), the per-network rates, the fast damping ``Kf`` (the stiff arm
needs more of it once the network is larger, the soft arm less), the projection bounds, the
leaks (none, e-modification, sigma-modification) and the composite adaptation of W0 by the torque prediction error
(``k_pred``, docs/model.md, section 3.8), each as a change of the gains the gains study chose
(pinned here, so that the study means the same whatever the presets become).

Bursts: the largest ``max |e|`` of a window after the first, over the configuration's members
(the first window is the transient from zero weights); the margin to divergence is
:data:`~cosim.experiments.longrun.DIVERGED_ERROR` over it (how far the worst burst is from the
study's divergence threshold).
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Dict, List, Mapping, Sequence

from ..fmi.atomic import write_text
from .longrun import DIVERGED_ERROR, StudyPlan, _fmt, runs_by_config, setting_text, worst
from .sweepkind import pyplot, save_figure

#: The gains of the gains study (docs/studies/gains.md), which every configuration starts from.
GAINS: Dict[str, object] = {"k": 1.08e-4, "Gamma0": 4.84, "Gamma1": 3.32, "hidden0": 80, "hidden1": 10,
                            "v_scale": 0.574, "Ku": (11.1, 11.1), "Kf": (1.67, 1.67), "seed": 1}
#: The long-run study's law (the presets before this study), on which most configurations build.
_LAW = {"sigma_mod": 0.005, "M0": 28.0, "M1": 14.0}
#: The first round's winner (``composite-tuned``), kept on every member of the later rounds.
_WINNER = {**_LAW, "Kf": (2.2, 2.2)}
_H200 = {**_LAW, "hidden0": 200, "Gamma0": 2.0, "Kf": (2.2, 2.2)}

FRONTIER_PLAN = StudyPlan(
    configs={
        "longrun": dict(_LAW),                                  # the presets of the long-run study
        "h80-Kf2.2": dict(_WINNER),
        "h80-pred003": {**_LAW, "k_pred": 0.003},
        "h80-pred01": {**_LAW, "k_pred": 0.01},
        "h80-pred03": {**_LAW, "k_pred": 0.03},
        "h80-pred01-Kf2": {**_LAW, "k_pred": 0.01, "Kf": (2.0, 2.0)},
        "h80-pred01-M40": {**_LAW, "k_pred": 0.01, "M0": 40.0, "M1": 20.0},
        "h120-pred01": {**_LAW, "hidden0": 120, "Gamma0": 3.2, "k_pred": 0.01},
        "h120-G3.2": {**_LAW, "hidden0": 120, "Gamma0": 3.2, "Kf": (2.2, 2.2)},
        "h200-G4.84": {**_H200, "Gamma0": 4.84},                # the larger network at the gains study's rate
        "h200-Kf1.67": {**_H200, "Kf": (1.67, 1.67)},
        "h200-Kf3": {**_H200, "Kf": (3.0, 3.0)},
        "h200": dict(_H200),
        "h200-pred003": {**_H200, "k_pred": 0.003},
        "h200-pred01": {**_H200, "k_pred": 0.01},
        "h200-M40": {**_H200, "M0": 40.0, "M1": 20.0},
        "h200-sigma002": {**_H200, "sigma_mod": 0.002},
        "h200-noleak": {**_H200, "sigma_mod": 0.0, "k": 0.0},   # projection alone
        "h200-emod": {**_H200, "sigma_mod": 0.0, "k": 1e-3},    # e-modification, no constant leak
        "h200-v03": {**_H200, "v_scale": 0.3},
        "h200-G1-1": {**_H200, "Gamma1": 1.0},
        "h200-s1-20": {**_H200, "hidden1": 20},
    },
    # hardest first (the faster sine on the stiff, the soft and the K = 50 arm, both seeds): a
    # configuration that diverges on a member is not run on the members after, and the screen
    # comes after these six
    references=["sine:A=1,1.5;omega=0.6283185307179586", "p2p:A=1,1.5;move=4;dwell=6", "random:0"],
    plants=["stiff", "soft", "K50", "nominal"],
    noise_seeds=(0, 1),
    heldout_references=["sine:A=2,3;omega=0.3141592653589793", "random:1;period=12",
                        "p2p:A=1.5,1;move=3;dwell=2;offset=0.3,-0.2"],
    heldout_plants=["heavy", "light"],
    heldout_noise_seeds=(7, 8),
    gains=dict(GAINS),
    finalists=3,
    claim_plants=(),
    # the 22 on the six hardest members, then the best 8 and the long-run study's law on the
    # 18 others: what 2 cores afford in under an hour
    screen=8,
    screen_members=6,
    # 1.1 x PD is the presets' goal on the nominal arm; on K = 50 the configurations with the fast
    # damping the stiff arm needs spend up to 24 % more than PD (docs/studies/frontier.md)
    effort_bound=1.3,
    keep=("longrun",),
)


#: The lag normalisation (docs/model.md, section 3.9) with the rates it makes safe: the rigid
#: network twice as fast as the gains study's, a wider first layer and less fast damping.
_LAG = {**_LAW, "Gamma0": 10.0, "tau_lag": 100.0, "Kf": (1.9, 1.9), "v_scale": 1.0}

#: The frontier's second round: the lag normalisation and its neighbours, against the presets
#: the first round chose (``h80-Kf2.2``, kept on every member) and the same rates without it.
LAG_PLAN = dataclasses.replace(
    FRONTIER_PLAN,
    configs={
        "h80-Kf2.2": dict(_WINNER),                              # the first round's winner
        "G10-v1": {k: v for k, v in _LAG.items() if k != "tau_lag"},  # the same rates, no normalisation
        "lag100": dict(_LAG),
        "lag50": {**_LAG, "tau_lag": 50.0},
        "lag200": {**_LAG, "tau_lag": 200.0},
        "lag100-Kf2.2": {**_LAG, "Kf": (2.2, 2.2)},
        "lag100-v0.574": {**_LAG, "v_scale": 0.574},
        "lag100-G15": {**_LAG, "Gamma0": 15.0},
        "lag100-G9": {**_LAG, "Gamma0": 9.0},
        "lag100-G8": {**_LAG, "Gamma0": 8.0},
        "lag100-h200": {**_LAG, "hidden0": 200, "Gamma0": 4.0},
        "lag100-pred003": {**_LAG, "k_pred": 0.003},
        "lag100-M40": {**_LAG, "M0": 40.0, "M1": 20.0},
    },
    # the 13 on the six hardest members, then the best 8 and the first round's winner on the 18 others
    screen=8,
    keep=("h80-Kf2.2",),
    # the preset composite-lag (controller_fmu.composite.LAG_SETTINGS), chosen on the presets'
    # goals on the nominal arm rather than by this ranking (docs/studies/frontier.md)
    heldout_also=("lag100-G9",),
)
#: The rigid law of the first round's winner (``rigid-tuned``: no corrective torque).
_RIGID = {**_WINNER, "gamma": 0.0}

#: The frontier's third round: the rigid network alone with the lag normalisation. The first
#: round's winner without the corrective torque (``rigid-tuned``) diverges on the soft arm
#: within 9 s, sooner than PD, so its adaptation, not PD's loop, is what fails there; the same
#: family ranks it against its lag-normalised variants, with the first round's winner kept.
RIGID_PLAN = dataclasses.replace(
    FRONTIER_PLAN,
    configs={
        "h80-Kf2.2": dict(_WINNER),                              # composite-tuned
        "rigid": dict(_RIGID),                                   # rigid-tuned
        "rigid-lag50": {**_RIGID, "tau_lag": 50.0},
        "rigid-lag100": {**_RIGID, "tau_lag": 100.0},
        "rigid-lag200": {**_RIGID, "tau_lag": 200.0},
    },
    keep=("h80-Kf2.2",),
    # the one setting bounded on the soft arm's six members in the runs before the round
    # (docs/studies/frontier.md); the round's winner, rigid-lag50, is the preset rigid-lag
    heldout_also=("rigid-lag100",),
)
#: The plans of ``flexcosim longrun --plan``, by name.
PLANS = {"frontier": FRONTIER_PLAN, "lag": LAG_PLAN, "rigid": RIGID_PLAN}


def bursts(row: Mapping[str, object]) -> float:
    """The largest ``max |e|`` [rad] of a run's windows after the first (NaN with none)."""
    peaks = [max(w["max_e_1"], w["max_e_2"]) for w in row["windows"][1:]]
    return max(peaks) if peaks else math.nan


def frontier(rows: Sequence[Mapping[str, object]]) -> List[Dict[str, object]]:
    """Per configuration, over its runs in ``rows``: the worst error and effort ratios to PD,
    the worst burst and the margin to divergence; the members it diverged on. Best error first;
    a configuration screened out or diverged (fewer bounded members than the most) counts as not
    bounded, its ratios those of the members it ran on."""
    grouped, most = runs_by_config(rows)
    table = []
    for name, mine in grouped.items():
        ok = [r for r in mine if r["status"] == "ok"]
        bounded = len(ok) == len(mine) == most
        burst = max((bursts(r) for r in ok), default=math.nan)
        table.append({
            "config": name, "members": len(mine), "bounded": bounded,
            "screened_out": len(ok) == len(mine) < most,
            "worst_error_ratio": worst(r["error_ratio"] for r in ok),
            "median_error_ratio": _median([r["error_ratio"] for r in ok]),
            "worst_effort_ratio": worst(r["effort_ratio"] for r in ok),
            "worst_growth": worst(r["growth"] for r in ok),
            "burst": burst, "margin": DIVERGED_ERROR / burst if burst and burst > 0 else math.nan,
            "diverged": len(mine) - len(ok),
        })
    table.sort(key=lambda r: (not r["bounded"], -r["members"], r["worst_error_ratio"]))
    return table


def _median(values: Sequence[float]) -> float:
    v = sorted(x for x in values if math.isfinite(x))
    if not v:
        return math.nan
    m = len(v) // 2
    return v[m] if len(v) % 2 else 0.5 * (v[m - 1] + v[m])


def frontier_table(table: Sequence[Mapping[str, object]], configs: Mapping[str, Mapping[str, object]]) -> str:
    """Markdown of :func:`frontier` with each configuration's changes of the gains."""
    lines = ["| configuration | settings | bounded on all | worst error / PD | median error / PD | worst effort / PD "
             "| worst growth, last tenth | worst burst [rad] | margin to divergence | diverged on |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in table:
        settings = ", ".join(f"{a} = {setting_text(b)}" for a, b in configs.get(r["config"], {}).items()) or "-"
        status = "yes" if r["bounded"] else ("screened out" if r["screened_out"] else "no")
        lines.append(f"| {r['config']} | {settings} | {status} "
                     f"| {_fmt(r['worst_error_ratio'])} | {_fmt(r['median_error_ratio'])} "
                     f"| {_fmt(r['worst_effort_ratio'])} | {_fmt(r['worst_growth'], '{:+.2%}')} "
                     f"| {_fmt(r['burst'], '{:.4f}')} | {_fmt(r['margin'], '{:.1f}')} "
                     f"| {r['diverged'] or '-'} of {r['members']} |")
    return "\n".join(lines) + "\n"


def plot_frontier(table: Sequence[Mapping[str, object]], path: Path) -> Path:
    """Worst error ratio against worst effort ratio, one point per bounded configuration."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 5))
    for r in table:
        if not r["bounded"]:
            continue
        ax.plot(r["worst_effort_ratio"], r["worst_error_ratio"], "o", color="C0")
        ax.annotate(r["config"], (r["worst_effort_ratio"], r["worst_error_ratio"]), fontsize=7,
                    xytext=(3, 3), textcoords="offset points")
    ax.set_xlabel("worst effort / PD (RMS |tau|, last tenth)")
    ax.set_ylabel("worst error / PD (RMS |e|, last tenth)")
    ax.set_title("the frontier: bounded configurations over the ranking family")
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def write_frontier(out: Path, rows: Sequence[Mapping[str, object]], plan: StudyPlan = FRONTIER_PLAN) -> List[Path]:
    """``frontier.md`` and ``frontier.png`` in ``out`` from the ranking rows (a ``report`` of
    :func:`cosim.experiments.longrun.study`); returns their paths."""
    table = frontier(rows)
    head = (f"{plan.horizon:g} s per run, {len(plan.members())} members (ranking family); ratios to PD on the same "
            f"member over the last tenth, worst joint; bursts: the largest max |e| of a window after the first; "
            f"margin: {DIVERGED_ERROR} rad over it.\n\n")
    write_text(out / "frontier.md", head + frontier_table(table, plan.configs))
    return [out / "frontier.md", plot_frontier(table, out / "frontier.png")]
