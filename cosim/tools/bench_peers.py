"""The peers of ``flexcosim bench``: whole processes on one SSP, and FMU instantiation.

Whole process
    Each host runs the same SSP file (the nominal loop) over the same
    horizon as a process of its own, timed from start to exit, so that
    start-up, FMU loading and result writing count as a user sees them:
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

import importlib.util
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional

#: Host names in the order they are run and printed; ours first.
PEERS = ("flexcosim", "libcosim", "ecos", "omsimulator")
LABELS = {"flexcosim": "our master (`flexcosim simulate`)", "libcosim": "OSP libcosim (libcosimpy)",
          "ecos": "Ecos, `ecos` program", "omsimulator": "OMSimulator"}


def _scratch_env() -> tuple:
    """A private TMPDIR for a child process (hosts unpack FMUs there and may leave them)."""
    scratch = tempfile.mkdtemp(prefix="flexcosim_peer_")
    return scratch, dict(os.environ, TMPDIR=scratch)


def _timed(cmd: List[str], cwd: Path, timeout: float, env: Optional[Dict[str, str]] = None) -> float:
    """Wall time of a child process [s]; RuntimeError with its last output if it fails."""
    scratch, child_env = _scratch_env()
    if env:
        child_env.update(env)
    try:
        started = time.perf_counter()
        proc = subprocess.run(cmd, cwd=str(cwd), env=child_env, capture_output=True, text=True, timeout=timeout)
        wall = time.perf_counter() - started
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or [""]
        raise RuntimeError(f"exit status {proc.returncode}: {tail[0][:300]}")
    return wall


def _flexcosim_cmd() -> List[str]:
    script = Path(sys.executable).with_name("flexcosim")
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-c", "import sys; from cosim.tools.cli import main; sys.exit(main())"]


def peer_runners(ssp: Path, stop_time: float, step: float, workdir: Path,
                 timeout: float = 1800.0) -> Dict[str, object]:
    """``{host: callable returning the wall time [s]}`` for the hosts found, ``{host: reason}`` for the others."""
    from ..engine.ecos import _python_path_for_fmus
    from .bench import ecos_unavailable

    workdir.mkdir(parents=True, exist_ok=True)
    out: Dict[str, object] = {}
    out["flexcosim"] = lambda: _timed(
        _flexcosim_cmd() + ["simulate", str(ssp), "--stop-time", repr(stop_time), "--step", repr(step),
                            "--out", str(workdir / "flexcosim")], workdir, timeout)
    if importlib.util.find_spec("libcosimpy") is None:
        out["libcosim"] = "not found (pip install libcosimpy)"
    else:
        code = ("import sys; from cosim.engine.libcosim import run_libcosim; "
                "run_libcosim(sys.argv[1], float(sys.argv[2]), float(sys.argv[3]))")
        out["libcosim"] = lambda: _timed([sys.executable, "-c", code, str(ssp), repr(stop_time), repr(step)],
                                         workdir, timeout)
    why = ecos_unavailable()
    if why is not None:
        out["ecos"] = f"not found ({why})"
    else:
        from ..engine.ecos import run_ecos_cli

        def ecos():
            started = time.perf_counter()
            run_ecos_cli(ssp, step, stop_time, workdir / "ecos", ("--parameterSet", "default"),
                         timeout=timeout, check=True)
            return time.perf_counter() - started
        out["ecos"] = ecos
    oms = shutil.which("OMSimulator")
    if oms is None:
        out["omsimulator"] = "not found (no OMSimulator on PATH)"
    else:
        # pythonfmu FMUs embed Python: they need this interpreter's packages
        env = {"PYTHONPATH": _python_path_for_fmus(os.environ)}
        out["omsimulator"] = lambda: _timed(
            [oms, f"--stopTime={stop_time!r}", f"--stepSize={step!r}",
             f"--resultFile={workdir / 'oms_result.mat'}", str(ssp)], workdir, timeout, env)
    return out


def measure_peers(ssp: Path, stop_time: float, step: float, repeats: int, workdir: Path,
                  log: Callable[[str], None] = print) -> Dict[str, object]:
    """Whole-process wall times of every host on ``ssp``, interleaved; see the module docstring.

    Returns
    -------
    dict
        ``{"stop_time", "repeats", "hosts": {host: {"status", "seconds", "us_per_step",
        "samples_s", "ratio", "ratio_range"}}}``; ``status`` is ``"ok"``, ``"not found (...)"``
        or ``"failed: ..."``, and only an ``ok`` host has figures. ``ratio`` is the host's
        time over ours (above 1: we are ahead).
    """
    runners = peer_runners(ssp, stop_time, step, workdir)
    samples: Dict[str, List[float]] = {name: [] for name, r in runners.items() if callable(r)}
    status = {name: ("ok" if callable(r) else r) for name, r in runners.items()}
    log(f"whole processes on one SSP ({stop_time:g} s): {', '.join(samples)}; {repeats} interleaved repeats")
    for _ in range(repeats):
        for name in list(samples):
            if status[name] != "ok":
                continue
            try:
                samples[name].append(runners[name]())
            except Exception as exc:  # a peer that fails is reported, the bench goes on
                status[name] = f"failed: {exc}"
    steps = round(stop_time / step)
    hosts: Dict[str, Dict[str, object]] = {}
    ours = samples.get("flexcosim", [])
    for name in PEERS:
        entry: Dict[str, object] = {"status": status.get(name, "not found")}
        values = samples.get(name, [])
        if entry["status"] == "ok" and values:
            entry["seconds"] = statistics.median(values)
            entry["us_per_step"] = entry["seconds"] / steps * 1e6
            entry["samples_s"] = [round(v, 3) for v in values]
            if status.get("flexcosim") == "ok" and len(ours) == len(values):
                ratios = [v / o for v, o in zip(values, ours)]
                entry["ratio"] = statistics.median(ratios)
                entry["ratio_range"] = [round(min(ratios), 2), round(max(ratios), 2)]
        hosts[name] = entry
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
    code = ("import sys; from cosim.tools.bench_peers import _instantiation_child; "
            "_instantiation_child(sys.argv[1], sys.argv[2])")

    def child(extra_env=None) -> List[float]:
        env = dict(os.environ, **(extra_env or {}))
        proc = subprocess.run([sys.executable, "-c", code, str(fmu), unzipdir], capture_output=True, text=True,
                              env=env, timeout=600)
        lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
        if not lines:
            raise RuntimeError(f"instantiation child failed ({proc.returncode}): {proc.stderr[-500:]}")
        return json.loads(lines[-1])["seconds"]

    from ..fmi.jit import use_numba

    cold_cache = Path(workdir) / "cold_cache"
    try:
        cold = child({"XDG_CACHE_HOME": str(cold_cache)})[0] if use_numba() else None
    finally:
        shutil.rmtree(cold_cache, ignore_errors=True)
    child()  # fills the per-user cache if it was empty
    first, warm = child()
    return {"fmu": fmu.stem, "first_s": first, "warm_s": warm, "cold_s": cold, "compiled": use_numba()}
