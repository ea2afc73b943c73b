"""The bench's report: the text ``flexcosim bench`` prints and the Markdown table docs/studies/speed.md includes.

Everything here reads the figures of :func:`cosim.tools.bench.run.run_bench`
(or of :func:`cosim.tools.bench.robots.run_robot_bench` for
:func:`format_robot_bench`) and measures nothing.
"""
from __future__ import annotations

import math
import os
import sys
from typing import Dict, List

from .peers import LABELS
from .studysim import studysim_lines, studysim_markdown
from .timing import H

#: The markers between which ``--readme`` writes the table.
BEGIN, END = "<!-- bench:begin -->", "<!-- bench:end -->"
#: The per-step figures of the loops, in the order they are printed.
KEYS = ("floor_us", "inprocess_us", "gauss_seidel_us", "fmi3_us", "jacobi_us", "ecos_us", "ecos_cli_us")
#: The FMI 3.0 loop may cost this much times the FMI 2.0 one per step.
FMI3_TARGET = 1.1


def markdown(res: Dict[str, object]) -> str:
    """The table docs/studies/speed.md includes."""
    rows = [("bare FMI floor: two trivial pythonfmu FMUs, our master", "floor_us"),
            ("in-process loop: plant and controller objects, no FMI", "inprocess_us"),
            ("our master, Gauss-Seidel", "gauss_seidel_us"),
            ("our master, Gauss-Seidel, the FMI 3.0 FMUs", "fmi3_us"),
            ("our master, Jacobi", "jacobi_us"),
            ("Ecos in process (ecospy), the floor's trivial FMUs", "ecos_floor_us"),
            ("Ecos in process (ecospy)", "ecos_us"),
            ("Ecos, `ecos` program", "ecos_cli_us"),
            ("Ecos, `ecos` program with `--noParallel`", "ecos_cli_noparallel_us")]
    lines = [f"Nominal scenario, {H * 1e3:g} ms communication step, {res['stop_time']:g} s per repeat, "
             f"median of {res['repeats']} repeats, measured together in one run on "
             f"{os.cpu_count()} cores (`flexcosim bench`).", "",
             "| loop | us per macro step | real-time factor |", "|---|---:|---:|"]
    for label, key in rows:
        value = res.get(key)
        if value is None:
            continue
        lines.append(f"| {label} | {value:.1f} | {H * 1e6 / value:.1f} |")
    ranges = res.get("ratio_ranges", {})

    def ratio(key, target):
        lo_hi = ranges.get(key)
        spread = f"repeats {lo_hi[0]:.2f}-{lo_hi[1]:.2f}; " if lo_hi else ""
        return f"{res['ratio_' + key]:.2f} ({spread}target <= {target})"

    ratios = [f"Gauss-Seidel / floor = {ratio('gs_floor', 2.5)}",
              f"Gauss-Seidel / in-process = {ratio('gs_inprocess', 1.2)}"]
    if res.get("ratio_fmi3_gs") is not None:
        ratios.append(f"Gauss-Seidel FMI 3.0 / FMI 2.0 = {ratio('fmi3_gs', FMI3_TARGET)}")
    if res.get("ratio_gs_ecos") is not None:
        ratios.append(f"Gauss-Seidel / Ecos in process = {ratio('gs_ecos', 0.25)}")
    lines += ["", f"Ratios, medians of per-repeat ratios: {', '.join(ratios)}. "
                  f"Peak RSS {res['peak_rss_mb']:.0f} MB."]
    if res.get("fmi3_q_difference") is not None:
        lines.append(f"FMI 3.0 loop against the FMI 2.0 loop: joint angles differ by at most "
                     f"{res['fmi3_q_difference']:.3g} rad over 0.2 s.")
    if res.get("fmi3_skipped"):
        lines.append(f"FMI 3.0 loop not timed: {res['fmi3_skipped']}.")
    if res.get("ecos_skipped"):
        lines.append(f"Ecos not timed: {res['ecos_skipped']}.")
    lines += peer_markdown(res)
    lines += studysim_markdown(res)
    mem = res.get("memory")
    if mem:
        lines.append(f"Memory over {mem['steps']:,} steps (recording every {mem['record_every']}th): "
                     f"RSS {mem['rss_start_mb']:.1f} -> {mem['rss_end_mb']:.1f} MB.")
    return "\n".join(lines) + "\n"


def peer_markdown(res: Dict[str, object]) -> List[str]:
    """The peers, instantiation and robots as Markdown (empty for what was not run)."""
    out = []
    peers = res.get("peers")
    if peers:
        out += ["", f"Whole process on the same SSP ({peers['stop_time']:g} s, median of {peers['repeats']} "
                    "interleaved repeats):", "",
                "| host | s per run | us per step | x ours |", "|---|---:|---:|---:|"]
        for name, entry in peers["hosts"].items():
            if "seconds" in entry:
                ratio = "1.00" if name == "flexcosim" else (f"{entry['ratio']:.2f}" if "ratio" in entry else "-")
                out.append(f"| {LABELS[name]} | {entry['seconds']:.2f} | {entry['us_per_step']:.0f} | {ratio} |")
            else:
                out.append(f"| {LABELS[name]} | {entry['status']} | | |")
    robots = res.get("robots")
    if robots and "loops" in robots:
        out += ["", "| robot loop | us per step | real-time factor | x two-link |", "|---|---:|---:|---:|"]
        for loop in robots["loops"]:
            out.append(f"| {loop['robot']} | {loop['us_per_step']:.0f} | {H * 1e6 / loop['us_per_step']:.2f} | "
                       f"{loop['ratio']:.2f} |")
    elif robots:
        out += ["", f"Robots not timed: {robots['skipped']}."]
    inst = res.get("instantiation")
    if inst:
        cold = "" if inst["cold_s"] is None else f", {inst['cold_s']:.2f} s with an empty kernel cache"
        out += ["", f"Controller FMU ready to step: {inst['first_s']:.2f} s in a new process, "
                    f"{inst['warm_s'] * 1e3:.0f} ms for a second instance{cold}."]
    return out


def peer_lines(res: Dict[str, object]) -> List[str]:
    """Text lines of the peers, instantiation and robots sections (empty for what was not run)."""
    lines = []
    peers = res.get("peers")
    if peers:
        lines.append(f"whole process, same SSP, {peers['stop_time']:g} s, median of {peers['repeats']}:")
        for name, entry in peers["hosts"].items():
            if "seconds" in entry:
                ratio = "" if name == "flexcosim" or "ratio" not in entry else \
                    f"  {entry['ratio']:.2f} x ours (target >= 2)"
                lines.append(f"  {LABELS[name]:<36}{entry['seconds']:>8.2f} s {entry['us_per_step']:>7.0f} us/step"
                             f"{ratio}")
            else:
                lines.append(f"  {LABELS[name]:<36}{entry['status']}")
    inst = res.get("instantiation")
    if inst:
        cold = "-" if inst["cold_s"] is None else f"{inst['cold_s']:.2f} s"
        lines.append(f"instantiation of {inst['fmu']} to its first step: first {inst['first_s']:.2f} s, "
                     f"warm {inst['warm_s'] * 1e3:.0f} ms, cold (compiling) {cold}; "
                     f"compiled kernels {'on' if inst['compiled'] else 'off'}")
    robots = res.get("robots")
    if robots:
        if "skipped" in robots:
            lines.append(f"robots not timed: {robots['skipped']}")
        else:
            for loop in robots["loops"]:
                lines.append(f"robot {loop['robot']:<8}{loop['us_per_step']:>8.0f} us/step  RTF "
                             f"{H * 1e6 / loop['us_per_step']:.2f}  {loop['ratio']:.2f} x two-link")
    return lines


def _error(value) -> str:
    """A tracking error [rad] as printed: 4 decimals, ``-`` for none."""
    return "-" if value is None or not math.isfinite(value) else f"{value:.4f}"


def print_report(res: Dict[str, object], out=None) -> None:
    """The figures of :func:`run_bench` as text: Ecos's lines only when Ecos was timed."""
    from ...experiments.metrics import SETTLED_FROM

    out = out or sys.stdout
    w = out.write
    w(f"{'loop':<24}{'us/step':>10}{'RTF':>8}\n")
    for key in KEYS + ("ecos_floor_us", "ecos_cli_noparallel_us"):
        v = res.get(key)
        if v is None or v != v:
            continue
        # a run too short to resolve its steps leaves a per-step time near 0, so a huge factor
        rtf = H * 1e6 / v
        w(f"{key[:-3]:<24}{v:>10.1f} {rtf:>7.{'2f' if rtf < 1e4 else '2g'}}\n")
    w(f"ratio GS/floor     {res['ratio_gs_floor']:.2f}  (target <= 2.5)\n")
    w(f"ratio GS/inprocess {res['ratio_gs_inprocess']:.2f}  (target <= 1.2)\n")
    if res.get("ratio_fmi3_gs") is not None:
        w(f"ratio FMI3/GS      {res['ratio_fmi3_gs']:.2f}  (target <= {FMI3_TARGET}; FMI 3.0 against FMI 2.0 "
          f"loop, angles differ by {res['fmi3_q_difference']:.2g} rad)\n")
    elif res.get("fmi3_skipped"):
        w(f"FMI 3.0 loop not timed: {res['fmi3_skipped']}\n")
    if res.get("ratio_gs_ecos") is not None:
        w(f"ratio GS/ecos      {res['ratio_gs_ecos']:.2f}  (target <= 0.25)\n")
    elif res.get("ecos_skipped"):
        w(f"Ecos not timed: {res['ecos_skipped']}\n")
    w(f"peak RSS           {res['peak_rss_mb']:.1f} MB\n")
    if "memory" in res:
        m = res["memory"]
        w(f"memory: {m['steps']} steps, every {m['record_every']}th recorded ({m['rows']} rows): "
          f"RSS {m['rss_start_mb']:.1f} -> {m['rss_end_mb']:.1f} MB ({m['rss_growth_mb']:+.1f} MB), "
          f"{m['wall_s']:.1f} s\n")
    for line in peer_lines(res) + studysim_lines(res):
        w(line + "\n")
    pe = res["plant_error"]
    w(f"plant vs solve_ivp ({pe['horizon_s']:g} s, friction off): "
      + ", ".join(f"{k[8:]} {v:.2e}" for k, v in pe.items() if k.startswith("max_err")) + "\n")
    tr = res["tracking"]
    settled = [tr["rms_e_settled1"], tr["rms_e_settled2"]]
    if all(v is not None and math.isfinite(v) for v in settled):
        rms = f"RMS e (t >= {SETTLED_FROM:g} s) {_error(settled[0])}, {_error(settled[1])} rad"
    else:
        # a horizon that ends before the window: the whole run's, said so
        rms = f"RMS e over the whole run {_error(tr['rms_e1'])}, {_error(tr['rms_e2'])} rad " \
              f"(none over t >= {SETTLED_FROM:g} s: the run ends at {tr['stop_time']:g} s)"
    w(f"nominal tracking ({tr['stop_time']:g} s, {tr['status']}): {rms}; "
      f"max e {_error(tr['max_e1'])}, {_error(tr['max_e2'])} rad; result digest {tr['result_sha256']}\n")


def format_robot_bench(res: Dict[str, object]) -> str:
    """The table ``flexcosim bench --robot`` prints (Markdown)."""
    lines = ["| loop | joints | us per 1 ms step | x two-link (range) | peak RSS [MB] |",
             "|---|---|---|---|---|"]
    for loop in res["loops"]:
        low, high = loop["ratio_range"]
        lines.append(f"| {loop['robot']} | {loop['joints']} | {loop['us_per_step']:.0f} | "
                     f"{loop['ratio']:.2f} ({low:.2f}-{high:.2f}) | {loop['peak_rss_mb']:.0f} |")
    lines.append("")
    lines.append(f"Nominal scenario, composite controller, Gauss-Seidel, {res['repeats']} interleaved repeats of "
                 f"{res['stop_time']:g} s; target: a 6-joint step within {res['target_ratio']:g} x the "
                 "two-link step.")
    return "\n".join(lines) + "\n"
