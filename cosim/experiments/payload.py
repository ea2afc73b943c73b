"""The payload sweep (``flexcosim sweep payload --robot ROBOT``): a robot's load and stiffness.

A grid of payload masses at the tool frame and of factors on every joint's
stiffness, for each controller, on a robot (not the paper's arm, which has
no payload). The summary and the figure give the worst joint's tracking
error per grid point.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import List, Mapping, Optional, Sequence

import numpy as np

from .lookup import robot_values, varies
from .sweepkind import SweepKind, error_metric, legend_if_any, pyplot, refuse, save_figure
from .tasks import Sample, check_controllers

#: Payload masses [kg] and stiffness factors when none are given: from no load to the UR5's
#: and Panda's rated 5 and 3 kg, and the catalogue's harmonic-drive stiffness divided and
#: multiplied by 3.
PAYLOADS = (0.0, 1.0, 3.0, 5.0)
K_SCALES = (1.0 / 3.0, 1.0, 3.0)
#: Controllers when none are given.
DEFAULT_CONTROLLERS = ("composite", "pd")
_NOT_A_ROBOT = "the payload sweep is for a robot: give --robot (ur5, panda or a URDF file)"


def payload_samples(arm, payloads: Sequence[float] = PAYLOADS, k_scales: Sequence[float] = K_SCALES,
                    controllers: Sequence[str] = DEFAULT_CONTROLLERS) -> List[Sample]:
    """Grid of payload mass and joint stiffness of a robot, for each controller.

    Parameters
    ----------
    arm : cosim.experiments.arms.Arm
        A robot (not the paper's arm, which has no payload).
    payloads : sequence of float
        Point masses [kg] at the tool frame, >= 0.
    k_scales : sequence of float
        Factors on every joint's stiffness ``K_i`` of the robot's spec, > 0.
    controllers : sequence of str
        Controllers of the robot.

    Returns
    -------
    list of Sample
        Ordered controller, then stiffness factor, then payload; columns
        ``payload`` and ``k_scale``.
    """
    if not varies(arm, "payload"):
        raise ValueError(_NOT_A_ROBOT)
    bad = [m for m in payloads if not (math.isfinite(m) and m >= 0.0)]
    bad += [f for f in k_scales if not (math.isfinite(f) and f > 0.0)]
    if bad or not payloads or not k_scales:
        raise ValueError(f"payloads must be >= 0 and stiffness factors > 0, got {list(payloads)} and "
                         f"{list(k_scales)}")
    _, stiffness, payload, sine = robot_values(arm)
    nominal = {"payload": payload, **{f"K[{i}]": k for i, k in enumerate(stiffness, start=1)}}
    samples = []
    for controller in check_controllers(controllers, arm):
        for f in k_scales:
            for m in payloads:
                plant = {"payload": float(m), **{f"K[{i}]": float(f) * k for i, k in enumerate(stiffness, start=1)}}
                samples.append(Sample(len(samples), "payload", controller,
                                      {"payload": float(m), "k_scale": float(f)}, plant,
                                      nominal=nominal, joints=len(sine[0]), sine=sine,
                                      arm_kind=arm.KIND))
    return samples


def worst_joint(row: Mapping[str, object], metric: str = "rms_e_settled") -> float:
    """Largest ``<metric>_<i>`` of a row over its joints (NaN if one is NaN)."""
    values = [float(v) for k, v in row.items() if k.startswith(metric + "_") and k[len(metric) + 1:].isdigit()]
    return max(values) if values and all(np.isfinite(values)) else float("nan")


def plot_payload(rows: Sequence[Mapping[str, object]], out: Path, robot: str,
                 metric: str = "rms_e_settled") -> List[Path]:
    """Worst joint's RMS |e| over t >= 5 s (``metric="rms_e"``: the whole run) against payload.

    A line per stiffness factor, a panel per controller.
    """
    plt = pyplot()
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    scales = sorted({r["k_scale"] for r in rows})
    fig, axes = plt.subplots(1, len(controllers), figsize=(5 * len(controllers), 4), squeeze=False, sharey=True)
    for ax, controller in zip(axes[0], controllers):
        for n, f in enumerate(scales):
            mine = sorted((r for r in rows if r["controller"] == controller and r["k_scale"] == f),
                          key=lambda r: r["payload"])
            ok = [r for r in mine if r["status"] == "ok" and np.isfinite(worst_joint(r, metric))]
            ax.plot([r["payload"] for r in ok], [worst_joint(r, metric) for r in ok], "o-", color=f"C{n}", ms=4,
                    lw=1, label=f"K x {f:.3g}")
            bad = [r for r in mine if r["status"] != "ok"]
            if bad:
                ax.plot([r["payload"] for r in bad], [0.97 - 0.04 * n] * len(bad), "x", color=f"C{n}", ms=7,
                        transform=ax.get_xaxis_transform())
        ax.set_title(controller)
        ax.set_xlabel("payload [kg]")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(f"worst joint's RMS |e|, {'t >= 5 s' if metric == 'rms_e_settled' else 'whole run'} [rad]")
    legend_if_any(axes[0][0], fontsize=8)
    fig.suptitle(f"{robot}: payload and joint stiffness (x: diverged)")
    return [save_figure(fig, Path(out) / "rms_vs_payload.png")]


@dataclass(frozen=True)
class PayloadSweep(SweepKind):
    """The grid ``payloads`` x ``k_scales`` of the robot ``arm``, for every controller."""

    arm: object
    payloads: Sequence[float] = PAYLOADS
    k_scales: Sequence[float] = K_SCALES
    controllers: Sequence[str] = DEFAULT_CONTROLLERS
    name = "payload"
    title = "the payload sweep"

    @classmethod
    def from_options(cls, *, arm=None, payloads: Optional[Sequence[float]] = None,
                     k_scales: Optional[Sequence[float]] = None, controllers: Optional[Sequence[str]] = None,
                     **others) -> "PayloadSweep":
        refuse(others, ("plants", "select", "grid", "periods", "inertias"),
               "--plant, --select, --grid, --periods and --inertia do not apply to the payload sweep")
        if arm is None:
            raise ValueError(_NOT_A_ROBOT)
        return cls(arm, PAYLOADS if payloads is None else payloads, K_SCALES if k_scales is None else k_scales,
                   tuple(controllers or DEFAULT_CONTROLLERS))

    def samples(self) -> List[Sample]:
        return payload_samples(self.arm, self.payloads, self.k_scales, list(self.controllers))

    def choose(self, variable):
        if variable == "plant.payload":
            return "choose the payload masses with --payload"
        return "scale the robot's stiffness with --k-scale"

    def report(self, rows, out, stop_time):
        metric, window = error_metric(stop_time)
        files = plot_payload(rows, out, robot_values(self.arm)[0], metric)
        return files, {"error_window": window, f"worst_joint_{metric}": [
            {"controller": r["controller"], "payload": r["payload"], "k_scale": r["k_scale"],
             "status": r["status"], "rms": worst_joint(r, metric)} for r in rows]}

    @staticmethod
    def lines(info):
        window = info["error_window"]
        lines = []
        for r in info.get("worst_joint_rms_e_settled", info.get("worst_joint_rms_e", [])):
            value = "diverged" if r["status"] != "ok" else f"worst joint's RMS |e| ({window}) {r['rms']:.4g} rad"
            lines.append(f"  {r['controller']}, payload {r['payload']:g} kg, K x {r['k_scale']:.3g}: {value}")
        return lines
