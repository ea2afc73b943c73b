"""The closed loop of a scenario as one FMI 2.0 Co-Simulation FMU (``flexcosim container``).

Many hosts take one FMU, not an SSP: Simulink's FMU block, single-FMU test
benches, a PLC runtime. FMU Manipulation Toolbox (``fmu-manipulation-toolbox``,
the ``container`` extra) embeds the plant and controller FMUs in a container
FMU whose own binary steps them; :func:`write_loop_container` describes the
loop to it: the links of :func:`~cosim.experiments.runs.loop_connections`,
every parameter of the plant and the controller as a parameter of the
container, named as ``--set`` names it (``plant.K[1]``, ``ctrl.Kv[2]``,
``ctrl.Gamma0``, ``ctrl.A[1]``, ``ctrl.omega``) with the scenario's, the
controller's and the user's values as its start, and as the container's
outputs the plant's states ``q[i]``, ``dq[i]``, ``qf[i]``, ``dqf[i]``, the
torques ``tau[i]``, the controller's tracking error ``e[i] = q_d - q`` and the
reference ``q_d[i]`` it tracks.

What the container does not expose
    ``ctrl.external_reference``: the container has no reference inputs, so the
    controllers follow their internal reference ``q_d = A sin(omega t)``
    (``offset + A sin(omega t)`` on the n-joint arms), tuned by its
    parameters (and give it as ``q_d[i]``).

Scheduling (measured, tests/test_container.py)
    ``parallel`` (the toolbox's default, and ours): every embedded FMU steps
    on the values of the previous communication point, then outputs are
    copied to inputs: our master's ``--master jacobi``, which the container
    reproduces exactly. ``sequential`` steps the plant, copies its outputs,
    then steps the controller, whose outputs are read after its own step;
    that is neither of our masters: our Gauss-Seidel master reads the
    controller's torque after giving it the plant's outputs of the same
    point and before stepping it (the sampled-data loop of docs/model.md).

A crash of the toolbox's runtime, and how to avoid it
    With fmpy's shared default callbacks (``simulate_fmu`` without
    ``logger=``, ``FMU2Slave.instantiate()`` without ``callbacks``), the
    runtime of FMU Manipulation Toolbox 2.0 can crash in ``fmi2Instantiate``
    as it logs its first message, in a process that has done other work
    before (drawing two matplotlib figures is enough). Pass a logger
    (``simulate_fmu(..., logger=print)``) or use our master, whose callbacks
    go through fmpy's logger proxy: no crash then.

Messages of the toolbox's runtime in every run
    The runtime (FMU Manipulation Toolbox 2.0) reports three messages to the
    host's logger at instantiation, whatever the host's debug setting: the
    banner ``FMUContainer 'V2.0'`` and ``Container use PARALLEL mode with MONO
    thread.`` with status warning, and ``Solver configure....`` with status
    error; it files all three under its category ``Error``. They are its
    trace of a correct start (its solver file logs the third at error
    level), not a fault of the loop: :data:`RUNTIME_MESSAGES` lists them, and
    the tests require that a run logs nothing else.

What the toolbox leaves out or gets wrong, set here
    Its modelDescription declares no units; the container's variables take
    those of the embedded variables they expose (with their unit
    definitions), so that the units check of ``flexcosim check`` holds. Its
    default experiment stops at 10 s; it is set to the scenario's stop time.
    It writes ``license="Proprietary"`` and no version; the container gets
    the licence, author and version of the FMUs it embeds (this package's).
"""
from __future__ import annotations

import contextlib
import logging
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Tuple
from xml.etree import ElementTree as ET

from .. import __version__
from ..fmi.adapter import FmuAdapter
from ..fmi.atomic import replaced
from . import scenarios as sc
from .arms import Arm, arm as _arm
from .runs import CTRL, PLANT, loop_system

#: How the container steps its FMUs.
SCHEDULING = ("parallel", "sequential")
#: The plant's outputs the container exposes, per joint.
STATE_OUTPUTS = ("q", "dq", "qf", "dqf")
#: The controller's outputs the container exposes, per joint.
CONTROLLER_OUTPUTS = ("tau", "e", "q_d")
#: Parameters the container keeps at their start value (module docstring).
HIDDEN_PARAMETERS = (f"{CTRL}.external_reference",)
#: What the toolbox's runtime logs in every correct run: (status, category, message); module docstring.
RUNTIME_MESSAGES = ((1, "Error", "FMUContainer 'V2.0'"), (3, "Error", "Solver configure...."),
                    (1, "Error", "Container use PARALLEL mode with MONO thread."))


class ContainerError(RuntimeError):
    """FMU Manipulation Toolbox could not build the container."""


def _toolbox():
    try:
        from fmu_manipulation_toolbox.assembly import AssemblyError, AssemblyNode
        from fmu_manipulation_toolbox.container import FMUContainerError
    except ImportError as exc:
        raise ContainerError("the closed loop as one FMU needs FMU Manipulation Toolbox: "
                             "pip install 'flexjoint-cosim[container]' (from a clone: pip install -e '.[container]') "
                             f"({exc})") from None
    return AssemblyNode, (AssemblyError, FMUContainerError)


def _start_text(value) -> str:
    """A start value as the toolbox writes it into the container's configuration."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(float(value)) if isinstance(value, float) else str(value)


def container_outputs(n: int) -> Dict[str, Tuple[str, str]]:
    """The container's outputs: name -> (component, variable) of the loop.

    Parameters
    ----------
    n : int
        Joints.

    Returns
    -------
    dict of str to (str, str)
    """
    outputs = {f"{v}[{i}]": (PLANT, f"{v}[{i}]") for v in STATE_OUTPUTS for i in range(1, n + 1)}
    outputs.update({f"{v}[{i}]": (CTRL, f"{v}[{i}]") for v in CONTROLLER_OUTPUTS for i in range(1, n + 1)})
    return outputs


def container_parameters(system) -> Dict[str, Tuple[str, str]]:
    """The container's parameters: name -> (component, variable) of the loop.

    Every parameter of every component but :data:`HIDDEN_PARAMETERS`, named
    ``<component>.<variable>`` as ``--set`` names it.

    Parameters
    ----------
    system : cosim.engine.System
        The loop (:func:`~cosim.experiments.runs.loop_system`).

    Returns
    -------
    dict of str to (str, str)
    """
    out = {}
    for name, fmu in system.components.items():
        for variable, (causality, _) in _variables(fmu)[0].items():
            if causality == "parameter" and f"{name}.{variable}" not in HIDDEN_PARAMETERS:
                out[f"{name}.{variable}"] = (name, variable)
    return out


def write_loop_container(path: Path, scenario: str = "nominal", controller: str = "composite",
                         fmu_dir: Path = Path("build/fmus"), step: float = sc.STEP,
                         stop_time: float = sc.STOP_TIME, overrides: Optional[Mapping[str, object]] = None,
                         arm: Optional[Arm] = None, scheduling: str = "parallel") -> Path:
    """Write the closed loop of ``scenario`` x ``controller`` as one FMI 2.0 Co-Simulation FMU.

    Parameters
    ----------
    path : pathlib.Path
        The container FMU to write (``.fmu``); its stem becomes the model
        identifier. Its folder is created.
    scenario, controller : str
        As for ``flexcosim run``.
    fmu_dir : pathlib.Path
        Where the plant's and the controller's FMUs are.
    step : float
        The container's internal communication step [s].
    stop_time : float
        The default experiment's stop time [s].
    overrides : mapping, optional
        ``{"plant.K[1]": 300.0}``: applied on top of the scenario's and the
        controller's parameters, as in :func:`~cosim.experiments.runs.loop_system`;
        they become the start values of the container's parameters
        (:func:`container_parameters`), or of the embedded inputs they set.
    arm : Arm, optional
        The arm; default the paper's.
    scheduling : {"parallel", "sequential"}
        See the module's docstring: ``parallel`` equals our Jacobi master.

    Returns
    -------
    pathlib.Path
        ``path``, the container written.

    Raises
    ------
    ValueError
        A name, step or scheduling that cannot be used.
    ContainerError
        The toolbox is missing or failed.
    """
    path = Path(path)
    if path.suffix != ".fmu" or not path.stem.isidentifier():
        raise ValueError(f"{path}: a container's file name must be <identifier>.fmu (its stem is the model "
                         "identifier, a C identifier)")
    if scheduling not in SCHEDULING:
        raise ValueError(f"scheduling={scheduling!r}: choose from {', '.join(SCHEDULING)}")
    if not (step > 0 and stop_time >= step):
        raise ValueError(f"step={step!r} must be > 0 and at most stop_time={stop_time!r}")
    AssemblyNode, errors = _toolbox()
    arm = arm or _arm()
    system = loop_system(scenario, controller, Path(fmu_dir), overrides, arm)
    embedded = {name: f"{name}.fmu" for name in system.components}
    outputs = container_outputs(arm.n)
    parameters = container_parameters(system)
    with tempfile.TemporaryDirectory(prefix="flexcosim_container_") as tmp:
        work = Path(tmp)
        for name, fmu in system.components.items():
            shutil.copyfile(fmu, work / embedded[name])
        node = AssemblyNode(f"{path.stem}.fmu", step_size=step, sequential=scheduling == "sequential",
                            auto_link=False, auto_input=False, auto_output=False)
        for name in system.components:
            node.add_fmu(embedded[name])
        for src, src_var, dst, dst_var, *transform in system.connections:
            if tuple(transform) not in ((), (1.0, 0.0)):
                raise ValueError(f"{src}.{src_var} -> {dst}.{dst_var}: the container links values as they "
                                 "are, without a linear transformation")
            node.add_link(embedded[src], src_var, embedded[dst], dst_var)
        for name, (component, variable) in parameters.items():
            node.add_input(name, embedded[component], variable)
        for full, value in system.parameters.items():
            component, variable = full.split(".", 1)
            node.add_start_value(embedded[component], variable, _start_text(value))
        for name, (component, variable) in outputs.items():
            node.add_output(embedded[component], variable, name)
        with _toolbox_log() as log:
            try:
                node.make_fmu(work)
            except errors as exc:
                raise ContainerError(f"FMU Manipulation Toolbox failed on the loop {scenario} x {controller}: "
                                     f"{exc}{_tail(log)}") from None
        built = work / f"{path.stem}.fmu"
        if not built.is_file():
            raise ContainerError(f"FMU Manipulation Toolbox wrote no {built.name}{_tail(log)}")
        _complete_description(built, system, {**outputs, **parameters}, stop_time)
        path.parent.mkdir(parents=True, exist_ok=True)
        # copied aside and renamed: a container that could not be written whole is not there at all
        with open(built, "rb") as source, replaced(path, "wb") as stream:
            shutil.copyfileobj(source, stream)
    return path


@contextlib.contextmanager
def _toolbox_log():
    """Keep the toolbox's log records instead of printing them.

    It warns about every output left unexposed (by design here: the
    container exposes the states, the torques and the errors) and that the plant
    is initialised without the torque of the loop (as our masters do); only
    a failure's records are worth showing.
    """
    records: List[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = records.append
    logger = logging.getLogger("fmu_manipulation_toolbox")
    saved = logger.handlers[:], logger.propagate, logger.level
    logger.handlers, logger.propagate = [handler], False
    logger.setLevel(logging.INFO)
    try:
        yield records
    finally:
        logger.handlers, logger.propagate = saved[0], saved[1]
        logger.setLevel(saved[2])


def _tail(records, n: int = 5) -> str:
    """The last ``n`` warnings or errors of the toolbox, for a message."""
    lines = [r.getMessage() for r in records if r.levelno >= logging.WARNING][-n:]
    return f" (toolbox: {' | '.join(lines)})" if lines else ""


def _variables(fmu: Path) -> Tuple[Dict[str, Tuple[str, Optional[str]]], Dict[str, ET.Element]]:
    """An FMU's variables, name -> (causality, unit of a Real, direct or through its type), and its units."""
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    type_units = {t.get("name"): t.find("Real").get("unit") for t in root.iter("SimpleType")
                  if t.find("Real") is not None and t.find("Real").get("unit")}
    variables = {}
    for v in root.iter("ScalarVariable"):
        real = v.find("Real")
        unit = None if real is None else real.get("unit") or type_units.get(real.get("declaredType"))
        variables[v.get("name")] = (v.get("causality", "local"), unit)
    definitions = {u.get("name"): u for u in root.iter("Unit")}
    return variables, definitions


def _complete_description(container: Path, system, exposed: Mapping[str, Tuple[str, str]],
                          stop_time: float) -> None:
    """Give the container's variables the units of what they expose, our licence and version, the stop time.

    ``exposed``: the container's outputs and parameters, name -> (component, variable).
    """
    units, definitions = {}, {}
    for name, fmu in system.components.items():
        own, defs = _variables(fmu)
        units.update({f"{name}.{v}": u for v, (_, u) in own.items() if u})
        definitions.update(defs)
    exposed = {name: f"{component}.{variable}" for name, (component, variable) in exposed.items()}
    with zipfile.ZipFile(container) as z:
        members = [(info, z.read(info)) for info in z.infolist()]
    text = dict((info.filename, data) for info, data in members)["modelDescription.xml"]
    root = ET.fromstring(text)
    used = set()
    for v in root.iter("ScalarVariable"):
        real = v.find("Real")
        # locals are named <component>.<variable> by the toolbox; outputs as we named them
        unit = "s" if v.get("causality") == "independent" else units.get(exposed.get(v.get("name"), v.get("name")))
        if real is not None and unit and not real.get("unit"):
            real.set("unit", unit)
            used.add(unit)
    if used and root.find("UnitDefinitions") is None:
        block = ET.Element("UnitDefinitions")
        block.extend(definitions[u] for u in sorted(used) if u in definitions)
        block.extend(ET.Element("Unit", name=u) for u in sorted(used) if u not in definitions)
        # after ModelExchange/CoSimulation, before everything else (the schema's order)
        kinds = [i for i, child in enumerate(root) if child.tag in ("ModelExchange", "CoSimulation")]
        root.insert(kinds[-1] + 1 if kinds else 0, block)
    root.set("license", FmuAdapter.LICENSE)
    root.set("author", FmuAdapter.AUTHOR)
    root.set("version", __version__)
    experiment = root.find("DefaultExperiment")
    if experiment is not None:
        experiment.set("stopTime", repr(float(stop_time)))
    data = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    tmp = container.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as out:
        for info, content in members:
            out.writestr(info, data if info.filename == "modelDescription.xml" else content)
    tmp.replace(container)
