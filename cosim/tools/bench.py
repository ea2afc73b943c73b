"""``flexcosim bench``: what one 1 ms macro step of the nominal loop costs, and against what.

Measured in one run, as medians over interleaved repeats:

1. ``floor``: two trivial pythonfmu FMUs with exactly the ports (names,
   causalities, declared dependencies) of the plant and controller FMUs,
   stepped by our master (Gauss-Seidel), behind the same front binary as
   ours (which forwards every call: they attach no value window). Their
   ``doStep`` does nothing and their getters read a list, so this is what a
   Python-hosted master pays per macro step for pythonfmu's C++/Python call
   path alone;
2. ``inprocess``: :func:`cosim.engine.loop.run_inprocess` on the plant and controller
   objects, no FMI;
3. ``gauss_seidel`` and 4. ``jacobi``: our master on the nominal SSP file;
   ``fmi3``: the Gauss-Seidel loop again, through the FMI 3.0 builds of the
   same FMUs (the ``fmi3`` folder beside them, built there if missing), timed
   in the same repeats, with its ratio to the FMI 2.0 loop and the largest
   difference of the joint angles between the two;
5. ``ecos``: the Ecos engine of the ecospy wheel on the same SSP file, in
   process (``EcosSimulation``, in a child process because ecospy crashes the
   interpreter at exit) and through the ``ecos`` program.

Ecos in process is timed once after each of our repeats (on the real and on
the floor FMUs), and every ratio is the median of per-repeat ratios: on a
shared machine the speed of the moment varies by tens of percent within a
minute, far more than the differences being measured.

Times are per macro step with the fixed cost of a run (reset, setup,
initialisation; process start and FMU loading for the ``ecos`` program)
removed: our runs subtract a zero-step run, the ``ecos`` program the
difference of a short and a long run. Every run records every step, except
Ecos in process (no writer attached), which favours Ecos.

The bench also checks that accuracy is what it was: the plant against a
tight reference (friction off, ``solve_ivp`` DOP853 at rtol 1e-10, inputs held
per step as in the FMU) and the tracking metrics of the nominal run through
our master (with a digest of its result, so "bit-identical" can be checked),
and that memory stays flat over a long run with recording decimation.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from pathlib import Path
from typing import Dict, List, Optional, Sequence
from xml.etree import ElementTree as ET

from ..experiments.jsonio import strict
from .readme import replace_between_markers

H = 1e-3
PLANT_ID, CTRL_ID = "FlexibleJointRobot", "CompositeNNController"
# Model identifiers (and so module names) of the floor FMUs: pythonfmu imports
# a model's script as a top-level module, so they must not clash with others.
_FLOOR_IDS = {PLANT_ID: "FlexBenchFloorPlant", CTRL_ID: "FlexBenchFloorCtrl"}
BEGIN, END = "<!-- bench:begin -->", "<!-- bench:end -->"

KEYS = ("floor_us", "inprocess_us", "gauss_seidel_us", "fmi3_us", "jacobi_us", "ecos_us", "ecos_cli_us")
#: The FMI 3.0 loop may cost this much times the FMI 2.0 one per step.
FMI3_TARGET = 1.1


# ----------------------------------------------------------------- floor FMUs
_FLOOR_SCRIPT = '''\
from pythonfmu import Fmi2Causality, Fmi2Slave, Real

INPUTS = {inputs!r}
OUTPUTS = {outputs!r}


class {cls}(Fmi2Slave):
    """Ports only: getters and setters on a list, a doStep that does nothing."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        values = self._values = [0.0] * (len(INPUTS) + len(OUTPUTS))
        for i, name in enumerate(INPUTS):
            self.register_variable(Real(name, causality=Fmi2Causality.input,
                                        getter=lambda i=i: values[i],
                                        setter=lambda v, i=i: values.__setitem__(i, v)),
                                   nested=False)
        for j, name in enumerate(OUTPUTS, start=len(INPUTS)):
            self.register_variable(Real(name, causality=Fmi2Causality.output,
                                        getter=lambda j=j: values[j]), nested=False)

    def do_step(self, current_time, step_size):
        return True
'''


def _ports(fmu: Path):
    """Input names, output names and ``{output: [inputs it depends on]}`` of an FMU."""
    from fmpy import read_model_description

    md = read_model_description(str(fmu))
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    deps = {}
    for unknown in md.outputs:
        if unknown.dependencies is not None:
            deps[unknown.variable.name] = [v.name for v in unknown.dependencies if v.causality == "input"]
    return inputs, outputs, deps


def _declare_dependencies(fmu: Path, deps: Dict[str, List[str]]) -> None:
    """Write the real FMU's ``dependencies`` into a floor FMU (pythonfmu declares none)."""
    with zipfile.ZipFile(fmu) as zf:
        members = {info.filename: zf.read(info.filename) for info in zf.infolist()}
    root = ET.fromstring(members["modelDescription.xml"])
    index = {v.get("name"): str(k) for k, v in enumerate(root.iter("ScalarVariable"), start=1)}
    for unknown in root.find("ModelStructure/Outputs"):
        name = next(n for n, k in index.items() if k == unknown.get("index"))
        if name in deps:
            unknown.set("dependencies", " ".join(index[i] for i in deps[name]))
    members["modelDescription.xml"] = ET.tostring(root, encoding="utf-8", xml_declaration=True)
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)


def build_floor_fmus(fmu_dir: Path, workdir: Path) -> Dict[str, Path]:
    """Trivial pythonfmu FMUs with the ports of the plant and controller FMUs.

    Built in a child process: building imports the model script, which must
    stay out of the process that later loads the FMU.
    """
    src = Path(workdir) / "floor_src"
    dest = Path(workdir) / "floor_fmus"
    src.mkdir(parents=True, exist_ok=True)
    dest.mkdir(parents=True, exist_ok=True)
    scripts, deps = [], {}
    for real, cls in _FLOOR_IDS.items():
        inputs, outputs, deps[cls] = _ports(Path(fmu_dir) / f"{real}.fmu")
        script = src / f"{cls}.py"
        script.write_text(_FLOOR_SCRIPT.format(cls=cls, inputs=inputs, outputs=outputs))
        scripts.append(script)
    driver = ("import sys\nfrom pythonfmu import FmuBuilder\n"
              "for s in sys.argv[2:]:\n    FmuBuilder.build_FMU(s, dest=sys.argv[1])\n")
    subprocess.run([sys.executable, "-c", driver, str(dest), *map(str, scripts)],
                   check=True, capture_output=True, cwd=str(dest))
    from ..fmi.export import attach_front_binary, compile_proxy

    # behind the front binary, as ours are: plain pythonfmu binaries release their interpreter
    # guard twice at process exit, which corrupts the heap of the bench's own process
    proxy = compile_proxy(Path(workdir))
    out = {}
    for real, cls in _FLOOR_IDS.items():
        fmu = dest / f"{cls}.fmu"
        _declare_dependencies(fmu, deps[cls])
        attach_front_binary(fmu, proxy)
        out[real] = fmu
    return out


# ------------------------------------------------------------------ measuring
class _MasterCase:
    """A master kept open over the repeats, so FMUs are loaded once."""

    def __init__(self, system, algorithm: str, record_every: int = 1):
        from ..engine import Master

        self.master = Master(system)
        self.algorithm = algorithm
        self.record_every = record_every

    def run(self, steps: int):
        return self.master.run(steps * H, H, algorithm=self.algorithm, record_every=self.record_every,
                               progress=False)

    def close(self) -> None:
        self.master.close()


class _InprocessCase:
    def __init__(self):
        from controller_fmu.composite import CompositeNNController, CompositeParams
        from plant_fmu.dynamics import ArmParameters
        from plant_fmu.model import FlexibleJointArm

        self.plant = FlexibleJointArm(ArmParameters())
        self.ctrl = CompositeNNController(CompositeParams())

    def run(self, steps: int):
        from ..engine.loop import run_inprocess

        self.plant.reset()
        self.ctrl.reset()
        return run_inprocess(self.plant, self.ctrl, steps * H, H)

    def close(self) -> None:
        pass


def _per_step_us(case, steps: int) -> float:
    """Seconds per step of one run, less the run's fixed cost (a zero-step run)."""
    started = time.perf_counter()
    case.run(0)
    fixed = time.perf_counter() - started
    started = time.perf_counter()
    case.run(steps)
    total = time.perf_counter() - started
    return max(total - fixed, 1e-9) / steps * 1e6


def _interleaved(cases: Dict[str, object], steps: int, repeats: int, between=None) -> Dict[str, List[float]]:
    """Per-step times of every case, one run of each per repeat, in turns."""
    times: Dict[str, List[float]] = {name: [] for name in cases}
    for case in cases.values():  # warm-up: imports, first-call costs
        case.run(min(steps, 50))
    for _ in range(repeats):
        for name, case in cases.items():
            times[name].append(_per_step_us(case, steps))
        if between is not None:
            between(times)
    return times


def fmi3_difference(fmi2: _MasterCase, fmi3: _MasterCase, stop_time: float = 0.2) -> float:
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
    from ..fmi.export import build_all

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
    in turns as :func:`measure_ours` times its cases.

    Returns
    -------
    times : dict
        ``{"gauss_seidel": [...], "fmi3": [...]}``, us per step of each repeat.
    difference : float
        :func:`fmi3_difference` over ``check_time``.
    """
    from ..experiments.runs import loop_system

    cases = {"gauss_seidel": _MasterCase(loop_system("nominal", controller, Path(fmu_dir)), "gauss-seidel"),
             "fmi3": _MasterCase(loop_system("nominal", controller, Path(fmu_dir) / "fmi3"), "gauss-seidel")}
    try:
        difference = fmi3_difference(cases["gauss_seidel"], cases["fmi3"], check_time)
        return _interleaved(cases, steps, repeats), difference
    finally:
        for case in cases.values():
            case.close()


def measure_ours(ssp: Path, floor: Dict[str, Path], steps: int, repeats: int,
                 between=None, fmi3_ssp: Optional[Path] = None,
                 report: Optional[Dict[str, object]] = None) -> Dict[str, List[float]]:
    """Floor, in-process loop, Gauss-Seidel (and its FMI 3.0 twin) and Jacobi, interleaved repeat by repeat.

    ``between(times)``, if given, runs after each repeat (the Ecos timings, so
    that every repeat sees the machine's load of the same moment) and may add
    its own entries to ``times``. With ``fmi3_ssp`` (the same loop of FMI 3.0
    FMUs) the case ``fmi3`` is timed too, right after ``gauss_seidel``, and
    ``report["fmi3_q_difference"]`` gets :func:`fmi3_difference`.
    """
    from ..experiments.runs import CTRL, PLANT, loop_connections
    from ..engine import System
    from ..engine.ssp import read_ssp

    system, _ = read_ssp(ssp)
    floor_system = System(components={PLANT: floor[PLANT_ID], CTRL: floor[CTRL_ID]},
                          connections=loop_connections())
    cases = {"floor": _MasterCase(floor_system, "gauss-seidel"), "inprocess": _InprocessCase(),
             "gauss_seidel": _MasterCase(system, "gauss-seidel")}
    try:
        if fmi3_ssp is not None:
            cases["fmi3"] = _MasterCase(read_ssp(fmi3_ssp)[0], "gauss-seidel")
            difference = fmi3_difference(cases["gauss_seidel"], cases["fmi3"])
            if report is not None:
                report["fmi3_q_difference"] = difference
        cases["jacobi"] = _MasterCase(system, "jacobi")
        return _interleaved(cases, steps, repeats, between)
    finally:
        for case in cases.values():
            case.close()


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
    code = (f"from cosim.tools.bench import _ecospy_child; "
            f"_ecospy_child({str(ssp)!r}, {steps!r}, {repeats!r}, {parameter_set!r})")
    # ecospy unpacks the SSP into the temporary folder and never removes it (nor
    # could it: the child ends with os._exit); the child gets a folder of its own
    scratch = tempfile.mkdtemp(prefix="flexcosim_ecospy_")
    try:
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(workdir),
                              timeout=600, env=dict(os.environ, TMPDIR=scratch))
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    if not lines:
        raise RuntimeError(f"ecospy child failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return json.loads(lines[-1])["us"]


def measure_ecos_cli(ssp: Path, steps: int, repeats: int, workdir: Path,
                     extra: Sequence[str] = ()) -> List[float]:
    """Per-step time of ``ecos simulate`` from a short and a long run (startup cancels)."""
    from ..engine.ecos import MIN_STEPS, run_ecos_cli

    short = max(MIN_STEPS, 20)
    out = []

    def timed(n):
        started = time.perf_counter()
        run_ecos_cli(ssp, H, n * H, workdir / "ecos", ("--parameterSet", "default", *extra),
                     timeout=600, check=True)
        return time.perf_counter() - started

    for _ in range(repeats):
        t_short = timed(short)
        t_long = timed(short + steps)
        out.append(max(t_long - t_short, 1e-9) / steps * 1e6)
    return out


def ecos_unavailable() -> Optional[str]:
    """Why Ecos cannot be timed in this environment (ecospy or libtbb missing), or None.

    ecospy comes with the test extras only, so a plain install has no Ecos:
    the bench then times the rest and says so, as ``flexcosim check`` does.
    """
    from ..engine.ecos import EcosUnavailableError, check_tbb, find_ecos_executable

    try:
        find_ecos_executable()
        check_tbb()
    except EcosUnavailableError as exc:
        return str(exc)
    return None


# -------------------------------------------------------------------- memory
def _rss_mb() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 2 ** 20


def peak_rss_mb() -> float:
    """Peak resident set size of this process [MB] (Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def memory_check(floor: Dict[str, Path], steps: int, record_every: int = 1000) -> Dict[str, float]:
    """RSS sampled while the floor FMUs run ``steps`` steps with decimated recording.

    Preallocated result buffers mean the resident size must not grow with the
    number of steps; the figure is the growth between the first and the last
    tenth of the samples.
    """
    from ..experiments.runs import CTRL, PLANT, loop_connections
    from ..engine import System

    system = System(components={PLANT: floor[PLANT_ID], CTRL: floor[CTRL_ID]},
                    connections=loop_connections())
    case = _MasterCase(system, "gauss-seidel", record_every)
    samples: List[float] = []
    done = threading.Event()

    def sample():
        while not done.wait(0.1):
            samples.append(_rss_mb())

    try:
        case.run(min(steps, 1000))
        sampler = threading.Thread(target=sample, daemon=True)
        started = time.perf_counter()
        sampler.start()
        result = case.run(steps)
        done.set()
        sampler.join()
        wall = time.perf_counter() - started
    finally:
        case.close()
    k = max(1, len(samples) // 10)
    first = statistics.median(samples[:k]) if samples else _rss_mb()
    last = statistics.median(samples[-k:]) if samples else _rss_mb()
    return {"steps": steps, "record_every": record_every, "rows": int(len(result)),
            "rss_start_mb": round(first, 2), "rss_end_mb": round(last, 2),
            "rss_growth_mb": round(last - first, 2), "wall_s": round(wall, 2)}


# ------------------------------------------------------------------- accuracy
def plant_reference_error(stop_time: float = 2.0) -> Dict[str, float]:
    """Largest error of the plant model against ``solve_ivp`` with friction off.

    The torque is a smooth signal sampled and held per 1 ms step, as a master
    delivers it; the reference integrates each step with the same held torque.
    Its right-hand side is written from :mod:`plant_fmu.dynamics` (M, Vm, G, K z),
    independently of the model's own.
    """
    import numpy as np
    from scipy.integrate import solve_ivp

    from plant_fmu import dynamics as dyn
    from plant_fmu.model import FlexibleJointArm

    p = dyn.ArmParameters().replace(alpha0=(0.0, 0.0), alpha1=(0.0, 0.0), alpha2=(0.0, 0.0))
    arm = FlexibleJointArm(p)

    def torque(t):
        return (45.0 + 25.0 * math.sin(2.0 * t), 20.0 * math.sin(3.0 * t))

    def rhs(_t, x, tau):
        q, dq, qf, dqf = x[0:2], x[2:4], x[4:6], x[6:8]
        M = np.array(dyn.mass_matrix(p, q))
        Vm = np.array(dyn.coriolis(p, q, dq))
        kz = np.array(dyn.spring_torque(p, q, qf))
        ddq = np.linalg.solve(M, kz - Vm @ dq - np.array(dyn.gravity(p, q)))
        ddqf = (np.asarray(tau) - np.asarray(p.B) * dqf - kz) / np.asarray(p.J)
        return np.concatenate([dq, ddq, dqf, ddqf])

    n = int(round(stop_time / H))
    x = np.array(arm.x, dtype=float)
    worst = {"q": 0.0, "dq": 0.0, "qf": 0.0, "dqf": 0.0}
    for k in range(n):
        t = k * H
        tau = torque(t)
        arm.step(t, H, tau)
        x = solve_ivp(rhs, (t, t + H), x, method="DOP853", rtol=1e-10, atol=1e-12, args=(tau,)).y[:, -1]
        got = arm.x
        for j, key in enumerate(("q", "dq", "qf", "dqf")):
            err = max(abs(got[2 * j] - x[2 * j]), abs(got[2 * j + 1] - x[2 * j + 1]))
            worst[key] = max(worst[key], err)
    return {f"max_err_{key}": float(v) for key, v in worst.items()} | {"horizon_s": stop_time}


def tracking_check(fmu_dir: Path, stop_time: float) -> Dict[str, object]:
    """Nominal composite run through our master: metrics and a digest of the result."""
    from ..experiments.runs import run_scenario

    run = run_scenario("nominal", "composite", Path(fmu_dir), stop_time=stop_time, progress=False)
    m = run.metrics
    digest = hashlib.sha256(run.result.tobytes()).hexdigest()[:16]
    out = {"stop_time": stop_time, "status": m["status"], "result_sha256": digest}
    for i in (1, 2):
        j = m[f"joint{i}"]
        for key in ("rms_e", "max_e", "rms_e_settled", "max_e_settled", "peak_tau"):
            out[f"{key}{i}"] = j[key]
    return out


# -------------------------------------------------------------------- report
def _median(values: Sequence[float]) -> float:
    return float(statistics.median(values))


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
    lines += _peer_markdown(res)
    mem = res.get("memory")
    if mem:
        lines.append(f"Memory over {mem['steps']:,} steps (recording every {mem['record_every']}th): "
                     f"RSS {mem['rss_start_mb']:.1f} -> {mem['rss_end_mb']:.1f} MB.")
    return "\n".join(lines) + "\n"


def _peer_markdown(res: Dict[str, object]) -> List[str]:
    """The peers, instantiation and robots as Markdown (empty for what was not run)."""
    from .bench_peers import LABELS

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


def run_bench(fmu_dir: Optional[Path] = None, stop_time: float = 2.0, repeats: int = 5,
              memory_steps: int = 10 ** 6, accuracy_stop_time: float = 40.0,
              plant_check_time: float = 2.0, ecos: bool = True, cli_repeats: int = 3,
              workdir: Optional[Path] = None, log=print, peers: bool = True, peer_stop_time: float = 20.0,
              peer_repeats: int = 3, robots: Sequence[str] = ("ur5", "panda"),
              robot_stop_time: float = 1.0) -> Dict[str, object]:
    """Run every measurement; return the figures (see the module docstring).

    Parameters
    ----------
    fmu_dir : path, optional
        Where the project's FMUs are (built there if missing); default: built
        from the current code into a temporary folder.
    stop_time : float
        Simulated seconds per timed run.
    repeats, cli_repeats : int
        Repeats of the in-process measurements and of the ``ecos`` program.
    memory_steps : int
        Steps of the memory check (0 to skip).
    accuracy_stop_time, plant_check_time : float
        Horizons of the tracking run and of the plant's reference check.
    ecos : bool
        Also measure Ecos.
    peers : bool
        Also time whole processes of every host on the SSP (:mod:`cosim.tools.bench_peers`)
        and the controller FMU's instantiation.
    peer_stop_time, peer_repeats : float, int
        Horizon and repeats of those whole-process runs.
    robots : sequence of str
        Robots whose loops are timed against the two-link loop
        (:func:`cosim.tools.bench_robots.run_robot_bench`); skipped, with a
        note, without Pinocchio.
    robot_stop_time : float
        Simulated seconds per repeat of the robots' loops.
    """
    from ..experiments.runs import write_loop_ssp
    from ..fmi.export import build_all

    steps = int(round(stop_time / H))
    if steps < 1:
        raise ValueError(f"stop_time = {stop_time!r} is shorter than one {H * 1e3:g} ms step")
    skipped = None
    if ecos:
        skipped = ecos_unavailable()
        if skipped is not None:
            log(f"note: Ecos is not timed: {skipped}")
            ecos = False
    own_tmp = None
    if workdir is None:
        own_tmp = tempfile.TemporaryDirectory(prefix="flexcosim-bench-")
        workdir = Path(own_tmp.name)
    workdir = Path(workdir)
    try:
        if fmu_dir is None:
            # FMUs bundle the model code: build them from the code being timed
            fmu_dir = workdir / "fmus"
            build_all(fmu_dir, fmi=(2, 3))
        fmu_dir = Path(fmu_dir)
        if not all((fmu_dir / f"{m}.fmu").exists() for m in (PLANT_ID, CTRL_ID)):
            log(f"building the FMUs into {fmu_dir}")
            build_all(fmu_dir)
        ssp = write_loop_ssp(workdir / "nominal.ssp", "nominal", "composite", fmu_dir,
                             stop_time=stop_time, step=H)
        fmi3_dir, fmi3_skipped = fmi3_folder(fmu_dir, log)
        fmi3_ssp = None
        if fmi3_dir is None:
            log(f"note: the FMI 3.0 loop is not timed: {fmi3_skipped}")
        else:
            fmi3_ssp = write_loop_ssp(workdir / "nominal_fmi3.ssp", "nominal", "composite", fmi3_dir,
                                      stop_time=stop_time, step=H)
        floor = build_floor_fmus(fmu_dir, workdir)
        between = None
        if ecos:
            from ..experiments.runs import CTRL, PLANT, loop_connections
            from ..engine.ssp import write_ssp

            # Ecos's own cost per step: the same engine on the floor FMUs
            floor_ssp = write_ssp(workdir / "floor.ssp", {PLANT: floor[PLANT_ID], CTRL: floor[CTRL_ID]},
                                  loop_connections(), name="floor", stop_time=stop_time, step_size=H)

            def ecos_repeat(times):
                # one Ecos repeat (a child process each) after each of ours
                times.setdefault("ecos", []).extend(measure_ecospy(ssp, steps, 1, workdir))
                times.setdefault("ecos_floor", []).extend(measure_ecospy(floor_ssp, steps, 1, workdir, None))
            between = ecos_repeat

        log(f"timing floor, in-process, Gauss-Seidel{' (FMI 2.0 and 3.0)' if fmi3_ssp else ''}, Jacobi"
            f"{', Ecos in process' if ecos else ''}: {repeats} x {steps} steps, interleaved")
        res: Dict[str, object] = {}
        times = measure_ours(ssp, floor, steps, repeats, between, fmi3_ssp, res)
        res.update({f"{k}_us": _median(v) for k, v in times.items()})
        if fmi3_skipped is not None:
            res["fmi3_skipped"] = fmi3_skipped
        res["samples_us"] = {k: [round(x, 2) for x in v] for k, v in times.items()}
        if ecos:
            log("timing the ecos program")
            v = measure_ecos_cli(ssp, steps, cli_repeats, workdir)
            res["ecos_cli_us"] = _median(v)
            res["samples_us"]["ecos_cli"] = [round(x, 2) for x in v]
            v = measure_ecos_cli(ssp, steps, cli_repeats, workdir, ("--noParallel",))
            res["ecos_cli_noparallel_us"] = _median(v)
            res["samples_us"]["ecos_cli_noparallel"] = [round(x, 2) for x in v]
        elif skipped is not None:
            res["ecos_skipped"] = skipped
        # Cases timed within one repeat share the machine's load of the
        # moment: the median of per-repeat ratios is steadier than a ratio
        # of medians on a busy machine.
        per_repeat = {"gs_floor": [g / f for g, f in zip(times["gauss_seidel"], times["floor"])],
                      "gs_inprocess": [g / i for g, i in zip(times["gauss_seidel"], times["inprocess"])]}
        if "fmi3" in times:
            per_repeat["fmi3_gs"] = [f / g for f, g in zip(times["fmi3"], times["gauss_seidel"])]
        if ecos:
            per_repeat["gs_ecos"] = [g / e for g, e in zip(times["gauss_seidel"], times["ecos"])]
        for key, values in per_repeat.items():
            res[f"ratio_{key}"] = _median(values)
        res["ratio_ranges"] = {key: [round(min(v), 2), round(max(v), 2)] for key, v in per_repeat.items()}
        res["rtf"] = {k[:-3]: H * 1e6 / res[k] for k in KEYS if k in res}
        res["peak_rss_mb"] = peak_rss_mb()
        if memory_steps:
            log(f"memory check: {memory_steps} steps of the floor FMUs")
            res["memory"] = memory_check(floor, memory_steps)
        if peers:
            from .bench_peers import measure_instantiation, measure_peers

            peer_ssp = write_loop_ssp(workdir / "peers.ssp", "nominal", "composite", fmu_dir,
                                      stop_time=peer_stop_time, step=H)
            res["peers"] = measure_peers(peer_ssp, peer_stop_time, H, peer_repeats, workdir / "peers", log)
            log("instantiation of the controller FMU: cold, first, warm")
            res["instantiation"] = measure_instantiation(fmu_dir / f"{CTRL_ID}.fmu", workdir)
        if robots:
            res["robots"] = _robot_figures(robots, robot_stop_time, repeats, log)
        log("accuracy: plant against solve_ivp (friction off), nominal tracking metrics")
        res["plant_error"] = plant_reference_error(plant_check_time)
        res["tracking"] = tracking_check(fmu_dir, accuracy_stop_time)
        res.update(stop_time=stop_time, repeats=repeats, step=H, cores=os.cpu_count())
        res["peak_rss_mb"] = max(res["peak_rss_mb"], peak_rss_mb())
        return res
    finally:
        if own_tmp is not None:
            own_tmp.cleanup()


def _robot_figures(robots: Sequence[str], stop_time: float, repeats: int, log) -> Dict[str, object]:
    """The robots' loops against the two-link loop, or why they could not be timed."""
    import importlib.util

    if importlib.util.find_spec("pinocchio") is None:
        log("note: the robots are not timed: Pinocchio is missing (the robots extra)")
        return {"skipped": "Pinocchio is not installed (pip install flexjoint-cosim[robots])"}
    from .bench_robots import run_robot_bench

    try:
        return run_robot_bench(list(robots), stop_time=stop_time, repeats=repeats, log=log, rss=False)
    except Exception as exc:  # a robot that cannot be built is a line of the report, not a traceback
        return {"skipped": f"{type(exc).__name__}: {exc}"}


def peer_lines(res: Dict[str, object]) -> List[str]:
    """Text lines of the peers, instantiation and robots sections (empty for what was not run)."""
    from .bench_peers import LABELS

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
    from ..experiments.metrics import SETTLED_FROM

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
    for line in peer_lines(res):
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


def _write_files(args, res: Dict[str, object], table: str) -> None:
    """The figures as JSON (``--json``) and the table as Markdown (``--markdown``)."""
    # NaN is not JSON: strict() writes null, as every JSON file of the project does
    for path, text in ((args.json, json.dumps(strict(res), indent=2, allow_nan=False)), (args.markdown, table)):
        if path:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            Path(path).write_text(text)


def main(args) -> int:
    """Entry of ``flexcosim bench`` (``args`` from the command-line parser)."""
    if getattr(args, "robots", None):
        from .bench_robots import format_robot_bench, run_robot_bench

        res = run_robot_bench(args.robots, stop_time=args.stop_time, repeats=args.repeats,
                              log=lambda msg: print(msg, file=sys.stderr, flush=True))
        table = format_robot_bench(res)
        print(table, end="")
        _write_files(args, res, table)
        return 0
    res = run_bench(None if args.fmu_dir is None else Path(args.fmu_dir), stop_time=args.stop_time, repeats=args.repeats,
                    memory_steps=args.memory_steps, accuracy_stop_time=args.accuracy_stop_time,
                    ecos=not args.no_ecos, log=lambda msg: print(msg, file=sys.stderr, flush=True),
                    peers=not getattr(args, "no_peers", False),
                    peer_stop_time=getattr(args, "peer_stop_time", 20.0),
                    robots=() if getattr(args, "no_robots", False) else ("ur5", "panda"))
    print_report(res)
    table = markdown(res)
    _write_files(args, res, table)
    if args.readme:
        replace_between_markers(Path(args.readme), table, BEGIN, END)
        print(f"updated the speed section of {args.readme}")
    return 0
