"""``flexcosim demo``: build the FMUs, co-simulate the nominal scenario, composite vs PD."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

from . import scenarios as sc


def demo(out: Path, stop_time: Optional[float] = None, fmu_dir: Path = Path("build/fmus"),
         progress: Optional[bool] = None) -> int:
    """Build, run composite and PD on the nominal scenario, print and write the comparison.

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

    Returns
    -------
    int
        0, the exit status of ``flexcosim demo``.
    """
    from .runs import markdown_table, plot_runs, plot_torques, run_scenario
    from ..fmi.export import build_all

    started = time.perf_counter()
    paths = build_all(fmu_dir)
    print(f"built {', '.join(p.name for p in paths)} into {fmu_dir} in {time.perf_counter() - started:.1f} s")
    horizon = sc.STOP_TIME if stop_time is None else stop_time
    out = Path(out)
    runs = []
    for controller in ("composite", "pd"):
        run = run_scenario("nominal", controller, fmu_dir, stop_time=horizon, out=out / controller,
                           progress=progress)
        runs.append(run)
        print(f"nominal / {controller}: {horizon:g} s co-simulated in {run.wall_time:.1f} s "
              f"({run.wall_time / horizon * 1e3 / (1 / sc.STEP) * 1e3:.0f} us per 1 ms step)")
    plot_runs(runs, out / "nominal_tracking_error.png", "nominal: tracking error q - q_d, composite vs PD")
    plot_torques(runs, out / "nominal_torque.png", "nominal: motor torque, composite vs PD")
    table = markdown_table(runs)
    (out / "table.md").write_text(table)
    print()
    print(table)
    print(f"results, metrics and figures in {out}/")
    return 0
