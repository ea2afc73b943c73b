"""``flexcosim demo``: build the FMUs, co-simulate the nominal scenario, composite vs PD (and AIM on a robot)."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

from ..fmi.atomic import write_text
from . import scenarios as sc


def demo(out: Path, stop_time: Optional[float] = None, fmu_dir: Path = Path("build/fmus"),
         progress: Optional[bool] = None, arm=None) -> int:
    """Build, run composite and PD on the nominal scenario, print and write the comparison.

    On a robot (``arm`` from :func:`cosim.experiments.arms.arm`) the AIM
    baseline runs too (the arm's ``DEMO_CONTROLLERS``).

    Parameters
    ----------
    out : path-like
        Output folder: one sub-folder per controller, the figures and ``table.md``.
    stop_time : float, optional
        Horizon [s] (default :data:`cosim.experiments.scenarios.STOP_TIME`).
    fmu_dir : path-like
        Where the FMUs are built.
    progress : bool, optional
        The master's progress bar of each run (see :meth:`cosim.engine.Master.run`).
    arm : Arm, optional
        The arm (default the paper's two-link arm).

    Returns
    -------
    int
        0, the exit status of ``flexcosim demo``.

    Raises
    ------
    KeyboardInterrupt
        SIGINT or SIGTERM (:class:`cosim.engine.CosimulationInterrupted` while a run steps): the
        runs so far are in ``out``, the stopped one's metrics marked ``interrupted``
        (:func:`~cosim.experiments.runs.run_scenario`); ``where`` is set to ``out``.
    """
    from .arms import arm as paper_arm
    from .metrics import SETTLED_FROM
    from .runs import markdown_table, plot_runs, plot_torques, run_scenario

    arm = arm or paper_arm()
    started = time.perf_counter()
    paths = arm.build(Path(fmu_dir))
    print(f"built {', '.join(p.name for p in paths)} into {fmu_dir} in {time.perf_counter() - started:.1f} s")
    horizon = sc.STOP_TIME if stop_time is None else stop_time
    out = Path(out)
    runs = []
    controllers = arm.DEMO_CONTROLLERS
    where = f"{arm.tag} ({arm.n} joints), nominal" if arm.tag else "nominal"
    try:
        for controller in controllers:
            run = run_scenario("nominal", controller, fmu_dir, stop_time=horizon, out=out / controller,
                               progress=progress, arm=arm)
            runs.append(run)
            print(f"{where} / {controller}: {horizon:g} s co-simulated in {run.wall_time:.1f} s "
                  f"({run.wall_time / horizon * 1e3 / (1 / sc.STEP) * 1e3:.0f} us per 1 ms step)")
    except KeyboardInterrupt as exc:
        # the runs so far are in their folders (the stopped one marked interrupted); no table
        exc.where = out
        raise
    versus = " vs ".join(c if c != "pd" else "PD" for c in controllers)
    versus = versus.replace("aim", "AIM")
    plot_runs(runs, out / "nominal_tracking_error.png", f"{where}: tracking error q - q_d, {versus}")
    plot_torques(runs, out / "nominal_torque.png", f"{where}: motor torque, {versus}")
    table = markdown_table(runs)
    units = (f"of {horizon:g} s runs: RMS and max of |e| = |q - q_d| over t >= {SETTLED_FROM:g} s [rad], "
             "peak |tau| over the whole run [N.m], per joint")
    write_text(out / "table.md", f"Metrics {units}.\n\n{table}")
    print()
    print(f"Metrics {units}:")
    print(table)
    print(f"results, metrics and figures in {out}/")
    return 0
