"""The stiffness sweep (``flexcosim sweep stiffness``): a stability map of the paper's arm.

The joint stiffness K (both joints) is log-spaced from 10 to 1000 N.m/rad,
optionally crossed with a grid of motor inertias J, for each controller. The
summary says where tracking stays bounded along K; the figures show the error
against K (and, with several J, the map of bounded and diverged runs).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from .execution import LOST_STATUSES
from .lookup import varies
from .sweepkind import SweepKind, error_metric, legend_if_any, pyplot, refuse, save_figure
from .tasks import NOMINAL, Sample, check_controllers

#: Range of the K grid [N.m/rad].
K_RANGE = (10.0, 1000.0)
#: Controllers and K values when none are given.
DEFAULT_CONTROLLERS = ("composite", "pd")
DEFAULT_SAMPLES = 13


def stiffness_samples(n: int = DEFAULT_SAMPLES, controllers: Sequence[str] = DEFAULT_CONTROLLERS,
                      inertias: Optional[Sequence[float]] = None,
                      k_values: Optional[Sequence[float]] = None,
                      k_range: Tuple[float, float] = K_RANGE) -> List[Sample]:
    """Grid of joint stiffness (and motor inertia) for each controller.

    Parameters
    ----------
    n : int
        Number of K values, log-spaced over ``k_range`` (ignored with ``k_values``).
    controllers : sequence of str
    inertias : sequence of float, optional
        Motor inertias J [kg.m^2] crossed with K (default: the nominal J only).
    k_values : sequence of float, optional
        Explicit K values [N.m/rad] instead of the log-spaced grid.
    k_range : (float, float)
        Ends of the log-spaced grid.

    Returns
    -------
    list of Sample
        Ordered controller, then J, then K; K and J apply to both joints.
    """
    if k_values is None:
        if n < 1:
            raise ValueError(f"the number of samples must be >= 1, got {n}")
        k_values = np.logspace(math.log10(k_range[0]), math.log10(k_range[1]), n)
    inertias = [NOMINAL["J[1]"]] if not inertias else list(inertias)
    samples = []
    for controller in check_controllers(controllers):
        for J in inertias:
            for K in k_values:
                K, J = float(K), float(J)
                samples.append(Sample(len(samples), "stiffness", controller, {"K": K, "J": J},
                                      {"K[1]": K, "K[2]": K, "J[1]": J, "J[2]": J}))
    return samples


def stability_boundary(rows: Sequence[Mapping[str, object]]) -> List[Dict[str, object]]:
    """Where tracking stays bounded along K, per controller and motor inertia.

    Returns
    -------
    list of dict
        ``controller``, ``J``, ``stable_from`` (smallest K from which every
        larger K of the grid is ``ok``, or None), ``unstable_below`` (the
        largest K below it that is not ``ok``, or None) and ``stable`` (the
        ``ok`` K values). A sample that made no row of its own (status
        ``error``, ``crashed`` or ``timed out``) says nothing of stability
        and is left out.
    """
    groups: Dict[tuple, list] = {}
    for row in rows:
        if row.get("kind") == "stiffness" and row["status"] not in LOST_STATUSES:
            groups.setdefault((row["controller"], row["J"]), []).append(row)
    out = []
    for (controller, J), mine in groups.items():
        mine = sorted(mine, key=lambda r: r["K"])
        stable_from = unstable_below = None
        for row in reversed(mine):
            if row["status"] != "ok":
                unstable_below = row["K"]
                break
            stable_from = row["K"]
        out.append({"controller": controller, "J": J, "stable_from": stable_from,
                    "unstable_below": unstable_below,
                    "stable": [r["K"] for r in mine if r["status"] == "ok"]})
    return out


def plot_stiffness(rows: Sequence[Mapping[str, object]], out: Path, metric: str = "rms_e_settled") -> List[Path]:
    """RMS |e| over t >= 5 s (``metric="rms_e"``: the whole run) against K per controller (and J).

    An x marks a run that diverged.
    """
    plt = pyplot()
    where = "t >= 5 s" if metric == "rms_e_settled" else "whole run"
    out = Path(out)
    groups: Dict[tuple, list] = {}
    for row in rows:
        groups.setdefault((row["controller"], row["J"]), []).append(row)
    several_j = len({j for _, j in groups}) > 1
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharex=True)
    for n, ((controller, J), mine) in enumerate(groups.items()):
        mine = sorted(mine, key=lambda r: r["K"])
        label = f"{controller}, J = {J:g}" if several_j else controller
        color = f"C{n % 10}"
        for i, ax in enumerate(axes, start=1):
            # a horizon shorter than the settling time leaves NaN errors
            ok = [r for r in mine if r["status"] == "ok" and np.isfinite(r[f"{metric}_{i}"])]
            bad = [r for r in mine if r["status"] != "ok"]
            ax.plot([r["K"] for r in ok], [r[f"{metric}_{i}"] for r in ok], "o-", color=color,
                    ms=4, lw=1, label=label)
            if bad:
                # diverged runs have no settled error worth a y value: mark
                # them along the top edge instead, one row per line so that
                # controllers diverging at the same K stay visible
                ax.plot([r["K"] for r in bad], [0.97 - 0.04 * n] * len(bad), "x", color=color, ms=7,
                        transform=ax.get_xaxis_transform())
    for i, ax in enumerate(axes, start=1):
        ax.set_xscale("log")
        if any(np.isfinite(r[f"{metric}_{i}"]) and r[f"{metric}_{i}"] > 0 and r["status"] == "ok"
               for r in rows):
            ax.set_yscale("log")
        ax.set_xlabel("K [N.m/rad]")
        ax.set_ylabel(f"RMS |e{i}|, {where} [rad]")
        ax.grid(alpha=0.3, which="both")
    legend_if_any(axes[0], fontsize=8, loc="lower left")
    fig.suptitle("Stiffness sweep: tracking error (x: diverged)")
    paths = [save_figure(fig, out / "rms_vs_K.png")]
    if several_j:
        controllers = list(dict.fromkeys(c for c, _ in groups))
        fig, axes = plt.subplots(1, len(controllers), figsize=(5 * len(controllers), 4), squeeze=False)
        for ax, controller in zip(axes[0], controllers):
            mine = [r for r in rows if r["controller"] == controller]
            for status, marker, color in (("ok", "o", "C2"), (None, "x", "C3")):
                sel = [r for r in mine if (r["status"] == "ok") == (status == "ok")]
                ax.scatter([r["K"] for r in sel], [r["J"] for r in sel], marker=marker, c=color,
                           label="bounded" if status else "diverged")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("K [N.m/rad]")
            ax.set_ylabel("J [kg.m^2]")
            ax.set_title(controller)
            ax.legend(fontsize=8)
        paths.append(save_figure(fig, out / "stability_map.png"))
    return paths


@dataclass(frozen=True)
class StiffnessSweep(SweepKind):
    """``n`` K values log-spaced over ``k_range``, crossed with ``inertias``, for every controller."""

    n: int = DEFAULT_SAMPLES
    controllers: Sequence[str] = DEFAULT_CONTROLLERS
    inertias: Optional[Sequence[float]] = None
    k_range: Tuple[float, float] = K_RANGE
    name = "stiffness"
    title = "the stiffness sweep"

    @classmethod
    def from_options(cls, *, samples: Optional[int] = None, controllers: Optional[Sequence[str]] = None,
                     inertias: Optional[Sequence[float]] = None, k_range: Tuple[float, float] = K_RANGE,
                     arm=None, **others) -> "StiffnessSweep":
        refuse(others, ("plants", "select", "grid", "periods"), "--plant, --select, --grid and --periods belong "
               "to the gains study")
        if not varies(arm, cls.name):
            raise ValueError("the stiffness sweep varies the paper's arm; on a robot, sweep payload")
        if not 0.0 < k_range[0] <= k_range[1]:
            raise ValueError(f"the K range must satisfy 0 < K_min <= K_max, got {tuple(k_range)}")
        return cls(DEFAULT_SAMPLES if samples is None else samples, tuple(controllers or DEFAULT_CONTROLLERS),
                   inertias, tuple(k_range))

    def samples(self) -> List[Sample]:
        return stiffness_samples(self.n, list(self.controllers), self.inertias, k_range=self.k_range)

    def choose(self, variable):
        if variable.startswith("plant.J"):
            return "choose the motor inertias with --inertia (repeatable)"
        return "choose the K grid with --k-range KMIN KMAX and --samples"

    def report(self, rows, out, stop_time):
        metric, _ = error_metric(stop_time)
        return plot_stiffness(rows, out, metric), {"stability": stability_boundary(rows)}

    @staticmethod
    def lines(info):
        lines = []
        for b in info.get("stability", []):
            if b["stable_from"] is None:
                text = "diverges over the whole grid"
            elif b["unstable_below"] is None:
                text = f"bounded over the whole grid (K >= {b['stable_from']:.4g})"
            else:
                text = (f"bounded for K >= {b['stable_from']:.4g} N.m/rad, diverges at K = "
                        f"{b['unstable_below']:.4g}")
            lines.append(f"  {b['controller']}, J = {b['J']:g}: {text}")
        return lines
