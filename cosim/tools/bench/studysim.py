"""The study simulator's cost per configuration-step, against the in-process loop of the same loops.

:mod:`cosim.experiments.studysim` runs many closed loops in one compiled call. Its cost is given
per configuration-step (one loop advanced one 1 ms communication step) on one thread and on all of
numba's threads, for the long-run study's loops (the tuned composite law with 80 hidden neurons,
PD, AIM, each with measurement noise), beside the cost of a step of the in-process loop
(:func:`cosim.experiments.studysim.inprocess`) of the same loop, measured in turns with it, so
that a loaded machine slows both alike and the ratio holds.
"""
from __future__ import annotations

from statistics import median
from time import perf_counter
from typing import Dict, List, Optional

from .timing import H

#: The laws timed: (label, how the loop is made); their order is the report's.
LAWS = ("composite-tuned", "composite-lag", "pd", "aim")
#: The per-configuration-step cost the simulator is built for [us], on one core.
TARGET_US = 5.0


def _loops(law: str, count: int):
    from controller_fmu.aim import AdaptiveManifoldParams
    from plant_fmu.dynamics import ArmParameters

    from ...experiments import longrun, studysim
    from ...experiments.references import parse_reference

    ref = parse_reference("sine:A=2,3;omega=0.3141592653589793")
    if law == "aim":
        params = AdaptiveManifoldParams.preset("aim", reference="external")
    else:
        params = longrun.controller_params(law, {})
    return [studysim.Loop(ArmParameters(), params, ref, noise_seed=seed) for seed in range(count)]


def measure_studysim(stop_time: float = 2.0, repeats: int = 3, configurations: int = 8,
                     log=print) -> Dict[str, object]:
    """Microseconds per configuration-step of the study simulator, per law, and of the in-process loop.

    Parameters
    ----------
    stop_time : float
        Simulated seconds per repeat of a batch (the in-process loop runs a tenth of it).
    repeats : int
        Interleaved repeats; the figures are medians.
    configurations : int
        Loops per batch.

    Returns
    -------
    dict
        ``laws``: per law ``compiled_1_us`` (one thread), ``compiled_all_us`` (every thread),
        ``inprocess_us`` and their ratios; ``threads``; or ``skipped`` with the reason.
    """
    from ...experiments import studysim

    if not studysim.available():
        return {"skipped": "numba is missing or FLEXCOSIM_NUMBA=0"}
    steps = max(1, int(round(stop_time / H)))
    short = max(1, steps // 10)
    out: Dict[str, object] = {"stop_time": stop_time, "repeats": repeats, "configurations": configurations,
                              "target_us": TARGET_US, "laws": {}}
    every = studysim.set_threads(None)
    out["threads"] = every
    for law in LAWS:
        log(f"study simulator: {law}, {configurations} configurations, 1 and {every} threads, and in process")
        loops = _loops(law, configurations)
        studysim.Batch(loops[:1]).run(2)  # compiled (or read from the cache) before the clock runs
        samples: Dict[str, List[float]] = {"compiled_1": [], "compiled_all": [], "inprocess": []}
        for _ in range(repeats):
            for threads, key in ((1, "compiled_1"), (every, "compiled_all")):
                studysim.set_threads(threads)
                batch = studysim.Batch(loops)
                started = perf_counter()
                batch.run(steps)
                samples[key].append((perf_counter() - started) / (steps * len(loops)) * 1e6)
            started = perf_counter()
            studysim.inprocess(loops[0], short * H)
            samples["inprocess"].append((perf_counter() - started) / short * 1e6)
        figures = {f"{k}_us": median(v) for k, v in samples.items()}
        figures["ratio_1"] = median(a / b for a, b in zip(samples["inprocess"], samples["compiled_1"]))
        figures["ratio_all"] = median(a / b for a, b in zip(samples["inprocess"], samples["compiled_all"]))
        out["laws"][law] = figures
    studysim.set_threads(None)
    return out


def studysim_lines(res: Dict[str, object]) -> List[str]:
    """The report's lines of :func:`measure_studysim`'s figures (``res["studysim"]``; none if absent)."""
    sim: Optional[Dict[str, object]] = res.get("studysim")
    if not sim:
        return []
    if "skipped" in sim:
        return [f"study simulator not timed: {sim['skipped']}"]
    lines = [f"study simulator, us per configuration-step ({sim['configurations']} configurations, 1 ms steps, "
             f"target <= {sim['target_us']:g} on one core; in-process loop of the same loop in turns):"]
    for law, f in sim["laws"].items():
        lines.append(f"  {law:<16} 1 thread {f['compiled_1_us']:6.2f}, {sim['threads']} threads "
                     f"{f['compiled_all_us']:6.2f}; in process {f['inprocess_us']:7.1f} "
                     f"({f['ratio_1']:.0f}x, {f['ratio_all']:.0f}x)")
    return lines


def studysim_markdown(res: Dict[str, object]) -> List[str]:
    """The same figures as a Markdown table (none if absent), after an empty line."""
    sim: Optional[Dict[str, object]] = res.get("studysim")
    if not sim:
        return []
    if "skipped" in sim:
        return ["", f"Study simulator not timed: {sim['skipped']}."]
    lines = ["", f"Study simulator (`cosim.experiments.studysim`), {sim['configurations']} configurations per "
                 f"batch, us per configuration-step (target <= {sim['target_us']:g} on one core):", "",
             f"| law | 1 thread | {sim['threads']} threads | in-process loop | x faster (1 thread) |",
             "|---|---:|---:|---:|---:|"]
    for law, f in sim["laws"].items():
        lines.append(f"| {law} | {f['compiled_1_us']:.2f} | {f['compiled_all_us']:.2f} | {f['inprocess_us']:.1f} "
                     f"| {f['ratio_1']:.0f} |")
    return lines
