"""The robustness sweep (``flexcosim sweep robustness``): Monte Carlo over the paper's arm.

The link lengths and masses are each drawn uniform within +-20 % of their
nominal values (docs/model.md, section 1.4), seeded, and every draw runs with
each controller (common random numbers, so controllers are compared on the
same plants). The summary gives the spread of the tracking error per
controller and joint; the figure its histograms.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence

import numpy as np

from .lookup import varies
from .metrics import SETTLED_FROM
from .sweepkind import SweepKind, error_metric, legend_if_any, pyplot, refuse, save_figure
from .tasks import NOMINAL, Sample, check_controllers

#: Relative half-width of the Monte Carlo distribution (the paper's ~20 % change).
SPREAD = 0.2
#: Parameters drawn.
ROBUSTNESS_PARAMETERS = ("l[1]", "l[2]", "m[1]", "m[2]")
#: Controllers and draws when none are given.
DEFAULT_CONTROLLERS = ("composite",)
DEFAULT_SAMPLES = 20


def robustness_samples(n: int, seed: int = 0, controllers: Sequence[str] = DEFAULT_CONTROLLERS,
                       spread: float = SPREAD) -> List[Sample]:
    """Monte Carlo samples of link lengths and masses.

    Parameters
    ----------
    n : int
        Number of parameter draws.
    seed : int, default 0
        Seed of ``numpy.random.default_rng``.
    controllers : sequence of str
        Every draw is run with each controller.
    spread : float, default 0.2
        Each parameter is uniform on ``nominal * [1 - spread, 1 + spread]``.

    Returns
    -------
    list of Sample
        Ids ``0 .. n * len(controllers) - 1``, controller-major; the column
        ``draw`` pairs the runs of one plant.
    """
    if n < 1:
        raise ValueError(f"the number of samples must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    nominal = np.array([NOMINAL[p] for p in ROBUSTNESS_PARAMETERS])
    # one draw per plant, shared by all controllers: drawing per controller
    # would make the comparison noisier for no benefit
    draws = nominal * rng.uniform(1.0 - spread, 1.0 + spread, size=(n, len(nominal)))
    samples = []
    for controller in check_controllers(controllers):
        for j, row in enumerate(draws):
            values = {"draw": j, **{p: float(v) for p, v in zip(ROBUSTNESS_PARAMETERS, row)}}
            plant = {p: float(v) for p, v in zip(ROBUSTNESS_PARAMETERS, row)}
            samples.append(Sample(len(samples), "robustness", controller, values, plant))
    return samples


def spread(rows: Sequence[Mapping[str, object]], metric: str = "rms_e_settled") -> List[Dict[str, object]]:
    """Mean, std, min and max of a metric per controller and joint over the ``ok`` samples."""
    out = []
    for controller in dict.fromkeys(r["controller"] for r in rows):
        mine = [r for r in rows if r["controller"] == controller]
        ok = [r for r in mine if r["status"] == "ok"]
        for i in (1, 2):
            x = np.array([r[f"{metric}_{i}"] for r in ok], dtype=float)
            stats = dict(mean=float(x.mean()), std=float(x.std(ddof=1)) if x.size > 1 else float("nan"),
                         min=float(x.min()), max=float(x.max())) if x.size else \
                dict(mean=float("nan"), std=float("nan"), min=float("nan"), max=float("nan"))
            out.append({"controller": controller, "joint": i, "metric": metric, "n_ok": len(ok),
                        "n": len(mine), **stats})
    return out


def plot_robustness(rows: Sequence[Mapping[str, object]], out: Path, settled: bool = True) -> List[Path]:
    """Histograms of the Monte Carlo metrics (bounded runs) per joint and controller.

    The controllers of a panel share its bins; x ticks are few and without an
    offset (a narrow spread must not print ``0.02350.02375...`` or ``+1.45e2``),
    y ticks are whole sample counts. ``settled=False``: the errors over the
    whole run (a horizon that ends before t = 5 s).
    """
    plt = pyplot()
    from matplotlib.ticker import MaxNLocator

    if settled:
        shown = (("rms_e_settled", "RMS |e|, t >= 5 s [rad]"), ("max_e_settled", "max |e|, t >= 5 s [rad]"),
                 ("peak_tau", "peak |tau| [N.m]"))
    else:
        shown = (("rms_e", "RMS |e|, whole run [rad]"), ("max_e", "max |e|, whole run [rad]"),
                 ("peak_tau", "peak |tau| [N.m]"))
    fig, axes = plt.subplots(2, len(shown), figsize=(12, 6))
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    for i in (1, 2):
        for ax, (metric, label) in zip(axes[i - 1], shown):
            values = {c: [r[f"{metric}_{i}"] for r in rows if r["controller"] == c and r["status"] == "ok"
                          and np.isfinite(r[f"{metric}_{i}"])] for c in controllers}
            values = {c: x for c, x in values.items() if x}
            if values:
                bins = max(min(15, max(3, len(x) // 2)) for x in values.values())
                edges = np.histogram_bin_edges(np.concatenate(list(values.values())), bins=bins)
                for controller, x in values.items():
                    ax.hist(x, bins=edges, alpha=0.6, label=controller)
            ax.xaxis.set_major_locator(MaxNLocator(4))
            ax.yaxis.set_major_locator(MaxNLocator(integer=True))
            ax.ticklabel_format(axis="x", style="plain", useOffset=False)
            ax.set_xlabel(f"joint {i}: {label}")
            ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("samples")
    axes[1][0].set_ylabel("samples")
    legend_if_any(axes[0][0], fontsize=8)
    fig.suptitle(f"Monte Carlo over l, m within +-{SPREAD:.0%} of nominal")
    return [save_figure(fig, Path(out) / "histograms.png")]


@dataclass(frozen=True)
class RobustnessSweep(SweepKind):
    """``n`` draws of the paper's arm (seed ``seed``), each run with every controller."""

    n: int = DEFAULT_SAMPLES
    seed: int = 0
    controllers: Sequence[str] = DEFAULT_CONTROLLERS
    name = "robustness"
    title = "the robustness sweep"

    @classmethod
    def from_options(cls, *, samples: Optional[int] = None, seed: int = 0,
                     controllers: Optional[Sequence[str]] = None, arm=None, **others) -> "RobustnessSweep":
        refuse(others, ("plants", "select", "grid", "periods"), "--plant, --select, --grid and --periods belong "
               "to the gains study")
        if not varies(arm, cls.name):
            raise ValueError("the robustness sweep varies the paper's arm; on a robot, sweep payload")
        refuse(others, ("inertias",), "--inertia only applies to the stiffness sweep")
        return cls(DEFAULT_SAMPLES if samples is None else samples, seed,
                   tuple(controllers or DEFAULT_CONTROLLERS))

    def samples(self) -> List[Sample]:
        return robustness_samples(self.n, self.seed, list(self.controllers))

    def choose(self, variable):
        return (f"its draws (within +-{SPREAD:.0%} of the nominal values) set them in every run: drop this "
                f"--set, or run one plant with flexcosim run --set")

    def report(self, rows, out, stop_time):
        metric, window = error_metric(stop_time)
        return plot_robustness(rows, out, settled=metric == "rms_e_settled"), \
            {"error_window": window, "spread": spread(rows, metric)}

    @staticmethod
    def lines(info):
        lines = []
        window = info.get("error_window", f"t >= {SETTLED_FROM:g} s")
        for s in info.get("spread", []):
            head = f"  {s['controller']} joint {s['joint']}: RMS |e| ({window})"
            bounded = f"({s['n_ok']}/{s['n']} bounded)"
            if not s["n_ok"]:
                lines.append(f"{head}: no bounded run {bounded}")
            elif s["n_ok"] == 1:
                lines.append(f"{head} {s['mean']:.4g} rad {bounded}")
            else:
                lines.append(f"{head} mean {s['mean']:.4g}, std {s['std']:.3g}, min {s['min']:.4g}, "
                             f"max {s['max']:.4g} rad {bounded}")
        return lines
