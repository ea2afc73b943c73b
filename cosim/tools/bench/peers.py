"""The peers: Ecos per step, every host as a whole process on one SSP, and FMU instantiation.

Ecos per step
    The Ecos engine of the ecospy wheel on the nominal SSP file, in process
    (``EcosSimulation``, in a child process because ecospy crashes the
    interpreter at exit; no writer attached, which favours Ecos) and through
    the ``ecos`` program, whose per-step time is the difference of a short and
    a long run (process start and FMU loading cancel).
Whole process
    Each host of :data:`PEERS` runs the same SSP file (the nominal loop) over
    the same horizon as a process of its own, timed from start to exit, so
    that start-up, FMU loading and result writing count as a user sees them:
    our ``flexcosim simulate``, OSP libcosim (``libcosimpy``, through
    :func:`cosim.engine.libcosim.run_libcosim` in a fresh interpreter), the
    ``ecos`` program of ecospy and, when its binary is on ``PATH``,
    ``OMSimulator``. The hosts take turns within each repeat (the machine's
    load of the moment is shared) and every ratio is the median of the
    per-repeat ratios to ours. A host that is not installed is reported as
    not found.
Instantiation
    The controller FMU made ready to step (``fmi2Instantiate`` to the first
    ``fmi2DoStep``) in a fresh process: ``first`` with the compiled kernels
    already in the per-user cache, ``warm`` a second instance in the same
    process, and ``cold`` with an empty cache (it compiles; the cache is a
    scratch folder removed afterwards).
"""
from __future__ import annotations

import json
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

from ..hosts import HOSTS, SSP_HOSTS, ecos
from ..hosts.common import timed_process
from .timing import H, child_json, median, ratio_figures


# ------------------------------------------------------------- Ecos per step
def _ecospy_child(ssp: str, steps: int, repeats: int, parameter_set: Optional[str] = "default") -> None:
    """Body of the child process timing ``EcosSimulation.step``; prints JSON and exits hard."""
    from ecospy import EcosSimulation

    out = []
    with EcosSimulation(ssp_path=ssp, step_size=H) as sim:
        sim.init(parameter_set=parameter_set)
        sim.step(min(steps, 50))
        for _ in range(repeats):
            started = time.perf_counter()
            sim.step(steps)
            out.append((time.perf_counter() - started) / steps * 1e6)
        sim.terminate()
        print(json.dumps({"us": out}), flush=True)
    # ecospy's native library crashes the interpreter when it is torn down
    os._exit(0)


def measure_ecospy(ssp: Path, steps: int, repeats: int, workdir: Path,
                   parameter_set: Optional[str] = "default") -> List[float]:
    """Per-step times [us] of ``EcosSimulation.step`` on ``ssp``, ``repeats`` runs in one child process."""
    code = (f"from cosim.tools.bench.peers import _ecospy_child; "
            f"_ecospy_child({str(ssp)!r}, {steps!r}, {repeats!r}, {parameter_set!r})")
    return child_json(code, what="ecospy child", cwd=workdir)["us"]


def measure_ecos_cli(ssp: Path, steps: int, repeats: int, workdir: Path,
                     extra: Sequence[str] = ()) -> List[float]:
    """Per-step time of ``ecos simulate`` from a short and a long run (startup cancels)."""
    from ...engine.ecos import MIN_STEPS

    short = max(MIN_STEPS, 20)
    out = []
    for _ in range(repeats):
        t_short = ecos.time_ssp(ssp, short * H, H, workdir, extra=extra)
        t_long = ecos.time_ssp(ssp, (short + steps) * H, H, workdir, extra=extra)
        out.append(max(t_long - t_short, 1e-9) / steps * 1e6)
    return out


def ecos_unavailable() -> Optional[str]:
    """Why Ecos cannot be timed in this environment (ecospy, its program or libtbb missing), or None.

    ecospy comes with the test extras only, so a plain install has no Ecos:
    the bench then times the rest and says so, as ``flexcosim check`` does.
    """
    return ecos.HOST.available()


# ------------------------------------------------------------- whole process
@dataclass(frozen=True)
class Peer:
    """A host timed as a whole process running one SSP file.

    Attributes
    ----------
    name : str
        Key of the host in the figures.
    label : str
        How the report names it.
    unavailable : callable
        ``() -> str or None``: why the host cannot run here (what to install), None when it can.
    run : callable
        ``(ssp, stop_time, step, workdir, timeout) -> float``: runs ``ssp`` to ``stop_time`` in a
        process of its own, its files under ``workdir``; the process's wall time [s]. Raises
        when the run fails.
    """

    name: str
    label: str
    unavailable: Callable[[], Optional[str]]
    run: Callable[[Path, float, float, Path, float], float]


def _flexcosim_cmd() -> List[str]:
    script = Path(sys.executable).with_name("flexcosim")
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-c", "import sys; from cosim.tools.cli import main; sys.exit(main())"]


def _run_flexcosim(ssp: Path, stop_time: float, step: float, workdir: Path, timeout: float) -> float:
    return timed_process(_flexcosim_cmd() + ["simulate", str(ssp), "--stop-time", repr(stop_time), "--step",
                                             repr(step), "--out", str(workdir / "flexcosim")], workdir, timeout)


#: The hosts, in the order they are run and printed: ours first (every ratio is to it), then every
#: host of the registry that runs a whole SSP file (:data:`cosim.tools.hosts.SSP_HOSTS`).
PEERS = (Peer("flexcosim", "our master (`flexcosim simulate`)", lambda: None, _run_flexcosim),
         *(Peer(name, HOSTS[name].label, HOSTS[name].available, HOSTS[name].time_ssp) for name in SSP_HOSTS))
LABELS = {peer.name: peer.label for peer in PEERS}


def measure_peers(ssp: Path, stop_time: float, step: float, repeats: int, workdir: Path,
                  log: Callable[[str], None] = print, timeout: float = 1800.0) -> Dict[str, object]:
    """Whole-process wall times of every host of :data:`PEERS` on ``ssp``, interleaved.

    Returns
    -------
    dict
        ``{"stop_time", "repeats", "hosts": {host: {"status", "seconds", "us_per_step",
        "samples_s", "ratio", "ratio_range"}}}``; ``status`` is ``"ok"``, ``"not found (...)"``
        or ``"failed: ..."``, and only an ``ok`` host has figures. ``ratio`` is the host's
        time over ours (above 1: we are ahead).
    """
    workdir.mkdir(parents=True, exist_ok=True)
    status = {}
    for peer in PEERS:
        why = peer.unavailable()
        status[peer.name] = "ok" if why is None else f"not found ({why})"
    samples: Dict[str, List[float]] = {peer.name: [] for peer in PEERS if status[peer.name] == "ok"}
    log(f"whole processes on one SSP ({stop_time:g} s): {', '.join(samples)}; {repeats} interleaved repeats")
    for _ in range(repeats):
        for peer in PEERS:
            if status[peer.name] != "ok":
                continue
            try:
                samples[peer.name].append(peer.run(ssp, stop_time, step, workdir, timeout))
            except Exception as exc:  # a peer that fails is reported, the bench goes on
                status[peer.name] = f"failed: {exc}"
    steps = round(stop_time / step)
    ours = samples.get(PEERS[0].name, [])
    hosts: Dict[str, Dict[str, object]] = {}
    for peer in PEERS:
        entry: Dict[str, object] = {"status": status[peer.name]}
        values = samples.get(peer.name, [])
        if entry["status"] == "ok" and values:
            entry["seconds"] = median(values)
            entry["us_per_step"] = entry["seconds"] / steps * 1e6
            entry["samples_s"] = [round(v, 3) for v in values]
            if status[PEERS[0].name] == "ok" and len(ours) == len(values):
                entry["ratio"], entry["ratio_range"] = ratio_figures(values, ours)
        hosts[peer.name] = entry
    return {"stop_time": stop_time, "repeats": repeats, "hosts": hosts}


# ----------------------------------------------------------------- instantiation
def _instantiation_child(fmu: str, unzipdir: str) -> None:
    """Child process: two instances of ``fmu`` made ready to step, timed; prints JSON."""
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(fmu)
    out = []
    for k in range(2):
        started = time.perf_counter()
        slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                          modelIdentifier=md.coSimulation.modelIdentifier, instanceName=f"bench{k}")
        slave.instantiate()
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        slave.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
        out.append(time.perf_counter() - started)
        slave.terminate()
        slave.freeInstance()
    print(json.dumps({"seconds": out}), flush=True)


def measure_instantiation(fmu: Path, workdir: Path) -> Dict[str, object]:
    """First, warm and cold instantiation times of ``fmu`` [s] (module docstring)."""
    from fmpy import extract

    unzipdir = extract(str(fmu), unzipdir=str(Path(workdir) / f"unzip_{fmu.stem}"))
    code = ("import sys; from cosim.tools.bench.peers import _instantiation_child; "
            "_instantiation_child(sys.argv[1], sys.argv[2])")

    def child(env=None) -> List[float]:
        return child_json(code, (fmu, unzipdir), what="instantiation child", env=env)["seconds"]

    from ...fmi.jit import use_numba

    cold_cache = Path(workdir) / "cold_cache"
    try:
        cold = child({"XDG_CACHE_HOME": str(cold_cache)})[0] if use_numba() else None
    finally:
        shutil.rmtree(cold_cache, ignore_errors=True)
    child()  # fills the per-user cache if it was empty
    first, warm = child()
    return {"fmu": fmu.stem, "first_s": first, "warm_s": warm, "cold_s": cold, "compiled": use_numba()}
