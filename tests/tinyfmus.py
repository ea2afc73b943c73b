"""Tiny pythonfmu FMUs for the master and SSP tests.

Each model is a small ``Fmi2Slave`` script. Every script (and class) has a
unique name because pythonfmu imports the script as a top-level module: two
FMUs whose scripts share a module name would collide inside one process.

The FMUs are built in a child process so that the test process never imports
the model modules itself (the FMUs import them when instantiated).
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path
from xml.etree import ElementTree

_HEADER = """\
from pythonfmu import (Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability,
                       Integer, Real, String)

IN = Fmi2Causality.input
OUT = Fmi2Causality.output
PAR = Fmi2Causality.parameter
TUNABLE = Fmi2Variability.tunable
DISCRETE = Fmi2Variability.discrete
"""

#: Integrator without direct feedthrough: x' = u, y = x (explicit update that
#: is exact for an input held constant over the step).
INTEGRATOR = """\
class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x0 = 1.0
        self.u = 0.0
        self.y = 1.0
        self.register_variable(Real("x0", causality=PAR, variability=TUNABLE))
        self.register_variable(Real("u", causality=IN))
        self.register_variable(Real("y", causality=OUT))

    def enter_initialization_mode(self):
        # parameters are set before this call, so the state starts from them
        self.y = self.x0

    def do_step(self, current_time, step_size):
        self.y = self.y + step_size * self.u
        return True
"""

#: Static gain WITH direct feedthrough: y = -k u, evaluated on every get.
GAIN = """\
class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.k = 2.0
        self.u = 0.0
        self.register_variable(Real("k", causality=PAR, variability=TUNABLE))
        self.register_variable(Real("u", causality=IN))
        self.register_variable(Real("y", causality=OUT,
                                    getter=lambda: -self.k * self.u))

    def do_step(self, current_time, step_size):
        return True
"""

#: Integrator that fails at t >= t_fail, either by returning False from
#: do_step (mode 0) or by raising (mode 1).
FAILING = """\
class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.t_fail = 0.5
        self.mode = 0
        self.u = 0.0
        self.y = 1.0
        self.register_variable(Real("t_fail", causality=PAR, variability=TUNABLE))
        self.register_variable(Integer("mode", causality=PAR, variability=TUNABLE))
        self.register_variable(Real("u", causality=IN))
        self.register_variable(Real("y", causality=OUT))

    def do_step(self, current_time, step_size):
        if current_time >= self.t_fail - 1e-12:
            if self.mode == 1:
                raise RuntimeError("deliberate failure")
            return False
        self.y = self.y + step_size * self.u
        return True
"""

#: Parameters of every FMI type, echoed on Real/Integer/Boolean outputs.
TYPED = """\
class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.a = 1.5
        self.n = 3
        self.flag = False
        self.label = "none"
        self.register_variable(Real("a", causality=PAR, variability=TUNABLE))
        self.register_variable(Integer("n", causality=PAR, variability=TUNABLE))
        self.register_variable(Boolean("flag", causality=PAR, variability=TUNABLE))
        self.register_variable(String("label", causality=PAR, variability=TUNABLE))
        self.register_variable(Real("ya", causality=OUT, getter=lambda: self.a))
        self.register_variable(Integer("yn", causality=OUT, variability=DISCRETE,
                                       getter=lambda: self.n))
        self.register_variable(Boolean("yflag", causality=OUT, variability=DISCRETE,
                                       getter=lambda: self.flag))
        self.register_variable(Real("ylen", causality=OUT,
                                    getter=lambda: float(len(self.label))))

    def do_step(self, current_time, step_size):
        return True
"""

#: Feedthrough with a bias that follows time: y = k u + t (t advanced by do_step).
BIASED = """\
class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.k = 1.0
        self.u = 0.0
        self.t = 0.0
        self.register_variable(Real("k", causality=PAR, variability=TUNABLE))
        self.register_variable(Real("u", causality=IN))
        self.register_variable(Real("y", causality=OUT,
                                    getter=lambda: self.k * self.u + self.t))

    def do_step(self, current_time, step_size):
        self.t = current_time + step_size
        return True
"""

def pass_through(step_body: str) -> str:
    """A model with one Real input ``u`` and one output ``y`` whose do_step runs ``step_body``.

    ``step_body`` is dedented and placed as the method's body; ``return True``
    follows it.
    """
    body = textwrap.indent(textwrap.dedent(step_body).strip("\n"), " " * 8)
    return (
        "class {cls}(Fmi2Slave):\n"
        "    def __init__(self, **kwargs):\n"
        "        super().__init__(**kwargs)\n"
        "        self.u = 0.0\n"
        "        self.y = 0.0\n"
        '        self.register_variable(Real("u", causality=IN))\n'
        '        self.register_variable(Real("y", causality=OUT))\n'
        "\n"
        "    def do_step(self, current_time, step_size):\n"
        f"{body}\n"
        "        return True\n")


#: Pass-through with almost no work, for measuring the master's own cost.
TRIVIAL = pass_through("self.y = self.u + 1.0")


#: Nonlinear feedthrough: y = k sin(u) + t, the biased gain with sin(u) for u.
SINE = "import math\n\n\n" + BIASED.replace("self.k * self.u + self.t", "self.k * math.sin(self.u) + self.t")


#: Integer feedthrough: y = (u + n) // 2 (for n = 2 the fixed points are 1 and 2; iteration
#: from 0 reaches 1).
HALVING = """\
class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.n = 2
        self.u = 0
        self.register_variable(Integer("n", causality=PAR, variability=TUNABLE))
        self.register_variable(Integer("u", causality=IN, variability=DISCRETE))
        self.register_variable(Integer("y", causality=OUT, variability=DISCRETE,
                                       getter=lambda: (self.u + self.n) // 2))

    def do_step(self, current_time, step_size):
        return True
"""

#: Integer pass-through with feedthrough: y = u.
INT_PASS = """\
class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0
        self.register_variable(Integer("u", causality=IN, variability=DISCRETE))
        self.register_variable(Integer("y", causality=OUT, variability=DISCRETE, getter=lambda: self.u))

    def do_step(self, current_time, step_size):
        return True
"""


def write_script(directory: Path, name: str, body: str) -> Path:
    """Write one Fmi2Slave script whose module and class are both ``name``.

    Parameters
    ----------
    directory : pathlib.Path
        Where the script goes.
    name : str
        Module name, class name and therefore model identifier.
    body : str
        One of the templates of this module (with a ``{cls}`` placeholder).

    Returns
    -------
    pathlib.Path
        The script file.
    """
    path = Path(directory) / f"{name}.py"
    path.write_text(_HEADER + "\n\n" + textwrap.dedent(body).format(cls=name))
    return path


def build_fmus(scripts: list[Path], dest: Path) -> list[Path]:
    """Build FMUs from scripts with ``pythonfmu build`` in a child process.

    Parameters
    ----------
    scripts : list of pathlib.Path
        Scripts written by :func:`write_script`.
    dest : pathlib.Path
        Output folder.

    Returns
    -------
    list of pathlib.Path
        One ``<name>.fmu`` per script, in the same order.
    """
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    driver = (
        "import sys\n"
        "from pythonfmu import FmuBuilder\n"
        "for s in sys.argv[2:]:\n"
        "    FmuBuilder.build_FMU(s, dest=sys.argv[1])\n"
    )
    subprocess.run([sys.executable, "-c", driver, str(dest), *map(str, scripts)],
                   check=True, capture_output=True, cwd=str(dest))
    return [dest / f"{Path(s).stem}.fmu" for s in scripts]


def set_dependencies(fmu: Path, dependencies: dict[str, list[str] | None]) -> None:
    """Rewrite the ``dependencies`` of outputs in an FMU's modelDescription.

    pythonfmu declares no dependencies, which FMI 2.0 reads as "depends on
    every input"; this lets a test declare the true structure instead.

    Parameters
    ----------
    fmu : pathlib.Path
        The FMU archive, rewritten in place.
    dependencies : dict of str to list of str or None
        Output name -> names of the inputs it depends on (``[]`` writes
        ``dependencies=""``, ``None`` removes the attribute).
    """
    fmu = Path(fmu)
    with zipfile.ZipFile(fmu) as zf:
        members = {info.filename: zf.read(info.filename) for info in zf.infolist()}
    root = ElementTree.fromstring(members["modelDescription.xml"])
    names = [v.get("name") for v in root.iter("ScalarVariable")]
    for unknown in root.find("ModelStructure/Outputs"):
        output = names[int(unknown.get("index")) - 1]
        if output not in dependencies:
            continue
        inputs = dependencies[output]
        if inputs is None:
            unknown.attrib.pop("dependencies", None)
        else:
            unknown.set("dependencies", " ".join(str(names.index(i) + 1) for i in inputs))
    members["modelDescription.xml"] = ElementTree.tostring(root, encoding="utf-8",
                                                           xml_declaration=True)
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)


#: name -> (template, dependencies to declare or None to keep pythonfmu's)
CATALOGUE: dict[str, tuple[str, dict | None]] = {
    "TinyIntegrator": (INTEGRATOR, {"y": []}),
    "TinyIntegratorUndeclared": (INTEGRATOR, None),
    "TinyBiased": (BIASED, None),
    "TinySine": (SINE, None),
    "TinyHalving": (HALVING, None),
    "TinyIntPass": (INT_PASS, None),
    "TinyGainA": (GAIN, None),
    "TinyGainB": (GAIN, None),
    "TinyFailing": (FAILING, {"y": []}),
    "TinyTyped": (TYPED, None),
    "TinyTrivialA": (TRIVIAL, {"y": []}),
    "TinyTrivialB": (TRIVIAL, {"y": []}),
}


def build_catalogue(workdir: Path) -> dict[str, Path]:
    """Build every FMU of :data:`CATALOGUE` into ``workdir``.

    Parameters
    ----------
    workdir : pathlib.Path
        Scratch folder for scripts and FMUs.

    Returns
    -------
    dict of str to pathlib.Path
        Model name -> FMU file.
    """
    workdir = Path(workdir)
    src = workdir / "src"
    src.mkdir(parents=True, exist_ok=True)
    scripts = [write_script(src, name, body) for name, (body, _) in CATALOGUE.items()]
    fmus = build_fmus(scripts, workdir / "fmus")
    for fmu, (_, deps) in zip(fmus, CATALOGUE.values()):
        if deps is not None:
            set_dependencies(fmu, deps)
    return {fmu.stem: fmu for fmu in fmus}
