"""The floor: two trivial FMUs with the ports of ours, stepped by our master, and the memory check on them.

The floor FMUs are pythonfmu FMUs with exactly the ports (names,
causalities, declared dependencies) of the plant and controller FMUs, behind
the same front binary as ours (which forwards every call: they attach no
value window). Their ``doStep`` does nothing and their getters read a list,
so a Gauss-Seidel step of them is what a Python-hosted master pays per macro
step for pythonfmu's C++/Python call path alone.
"""
from __future__ import annotations

import statistics
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path
from typing import Dict, List
from xml.etree import ElementTree as ET

from .timing import CTRL_ID, PLANT_ID, MasterCase

# Model identifiers (and so module names) of the floor FMUs: pythonfmu imports
# a model's script as a top-level module, so they must not clash with others.
_FLOOR_IDS = {PLANT_ID: "FlexBenchFloorPlant", CTRL_ID: "FlexBenchFloorCtrl"}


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
    from ...fmi.export import attach_front_binary, compile_proxy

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


def floor_system(floor: Dict[str, Path]):
    """The nominal loop's connections between the floor FMUs of :func:`build_floor_fmus`."""
    from ...engine import System
    from ...experiments.runs import CTRL, PLANT, loop_connections

    return System(components={PLANT: floor[PLANT_ID], CTRL: floor[CTRL_ID]}, connections=loop_connections())


# -------------------------------------------------------------------- memory
def _rss_mb() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 2 ** 20


def memory_check(floor: Dict[str, Path], steps: int, record_every: int = 1000) -> Dict[str, float]:
    """RSS sampled while the floor FMUs run ``steps`` steps with decimated recording.

    Preallocated result buffers mean the resident size must not grow with the
    number of steps; the figure is the growth between the first and the last
    tenth of the samples.
    """
    case = MasterCase(floor_system(floor), "gauss-seidel", record_every)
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
