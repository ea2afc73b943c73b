"""Our loop: the plant and controller objects in process, and our master through our FMUs, FMI 2.0 and 3.0.

``inprocess`` is :func:`cosim.engine.loop.run_inprocess` on the plant and
controller objects, no FMI; ``gauss_seidel`` and ``jacobi`` our master on the
nominal SSP file; ``fmi3`` the Gauss-Seidel loop again through the FMI 3.0
builds of the same FMUs (the ``fmi3`` folder beside them, built there if
missing), with the largest difference of the joint angles between the two
versions.
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, Optional, Tuple

from .timing import CTRL_ID, PLANT_ID, H, MasterCase, close_all, interleaved


class InprocessCase:
    """The plant and controller objects stepped by :func:`cosim.engine.loop.run_inprocess`."""

    def __init__(self):
        from controller_fmu.composite import CompositeNNController, CompositeParams
        from plant_fmu.dynamics import ArmParameters
        from plant_fmu.model import FlexibleJointArm

        self.plant = FlexibleJointArm(ArmParameters())
        self.ctrl = CompositeNNController(CompositeParams())

    def run(self, steps: int):
        from ...engine.loop import run_inprocess

        self.plant.reset()
        self.ctrl.reset()
        return run_inprocess(self.plant, self.ctrl, steps * H, H)

    def close(self) -> None:
        pass


def loop_cases(ssp: Path, fmi3_ssp: Optional[Path] = None) -> Tuple[Dict[str, object], Optional[float]]:
    """The cases ``inprocess``, ``gauss_seidel``, ``fmi3`` (with ``fmi3_ssp``) and ``jacobi``, opened.

    The masters are opened here (instantiation is not timed); the caller
    closes the cases (:func:`cosim.tools.bench.timing.close_all`).

    Returns
    -------
    cases : dict
        ``{name: case}``, in the order they are to take turns.
    difference : float or None
        :func:`fmi3_difference` of the FMI 2.0 and 3.0 loops (None without ``fmi3_ssp``).
    """
    from ...engine.ssp import read_ssp

    system, _ = read_ssp(ssp)
    cases: Dict[str, object] = {"inprocess": InprocessCase(), "gauss_seidel": MasterCase(system, "gauss-seidel")}
    difference = None
    try:
        if fmi3_ssp is not None:
            cases["fmi3"] = MasterCase(read_ssp(fmi3_ssp)[0], "gauss-seidel")
            difference = fmi3_difference(cases["gauss_seidel"], cases["fmi3"])
        cases["jacobi"] = MasterCase(system, "jacobi")
    except BaseException:
        close_all(cases)
        raise
    return cases, difference


def fmi3_difference(fmi2: MasterCase, fmi3: MasterCase, stop_time: float = 0.2) -> float:
    """Largest difference [rad] of the plant's angles between the FMI 2.0 and the FMI 3.0 loop."""
    import numpy as np

    names = ["plant.q[1]", "plant.q[2]"]
    a, b = (case.master.run(stop_time, H, algorithm=case.algorithm, outputs=names, progress=False)
            for case in (fmi2, fmi3))
    return max(float(np.max(np.abs(a[n] - b[n]))) for n in names)


def fmi3_folder(fmu_dir: Path, log=print):
    """The FMI 3.0 FMUs beside those of ``fmu_dir`` (its ``fmi3`` folder), built there if missing.

    Returns
    -------
    (Path, None), or (None, why) when they cannot be built.
    """
    from ...fmi.export import build_all

    folder = Path(fmu_dir) / "fmi3"
    if all((folder / f"{m}.fmu").exists() for m in (PLANT_ID, CTRL_ID)):
        return folder, None
    log(f"building the FMI 3.0 FMUs into {folder}")
    try:
        build_all(Path(fmu_dir), fmi=(3,))
    except Exception as exc:  # pythonfmu3 missing, a folder we may not write: a note, not a traceback
        return None, f"the FMI 3.0 FMUs could not be built into {folder}: {type(exc).__name__}: {exc}"
    return folder, None


def measure_fmi3(fmu_dir: Path, steps: int, repeats: int, controller: str = "composite",
                 check_time: float = 0.2):
    """The Gauss-Seidel loop through the FMI 2.0 FMUs of ``fmu_dir`` and through its FMI 3.0 ones.

    Both masters are opened first (instantiation is not timed), then timed
    in turns as :func:`cosim.tools.bench.run.measure_ours` times its cases.

    Returns
    -------
    times : dict
        ``{"gauss_seidel": [...], "fmi3": [...]}``, us per step of each repeat.
    difference : float
        :func:`fmi3_difference` over ``check_time``.
    """
    from ...experiments.runs import loop_system

    cases = {"gauss_seidel": MasterCase(loop_system("nominal", controller, Path(fmu_dir)), "gauss-seidel"),
             "fmi3": MasterCase(loop_system("nominal", controller, Path(fmu_dir) / "fmi3"), "gauss-seidel")}
    try:
        difference = fmi3_difference(cases["gauss_seidel"], cases["fmi3"], check_time)
        return interleaved(cases, steps, repeats), difference
    finally:
        close_all(cases)
