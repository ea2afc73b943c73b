"""What makes each FMU of the project: :class:`FmuSpec`, the list :data:`FMUS`, :func:`robot_fmus`.

The plant's specs are here; a controller's follow from its law's entry in
:data:`controller_fmu.laws.LAWS`.

Shared by the builder (:mod:`cosim.fmi.export`, :mod:`cosim.fmi.description`)
and the cross-check writer (:mod:`cosim.fmi.crosscheck`), which all need a
spec's model class (an :class:`~cosim.fmi.adapter.FmuAdapter` subclass, the
same for both FMI versions).
"""
from __future__ import annotations

import functools
import importlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import List, Tuple

from controller_fmu.laws import LAWS, function


@dataclass(frozen=True)
class FmuSpec:
    """What makes one FMU.

    Attributes
    ----------
    model_identifier : str
        FMI model identifier; also the model class's name.
    module : str
        Module holding the model class, e.g. ``"plant_fmu.fmu"``.
    packages : tuple of str
        Top-level packages of this project the FMU bundles (besides the
        FMI glue, :data:`cosim.fmi.export.GLUE`).
    stop_time, step_size : float
        The default experiment written into the modelDescription.
    factory : str
        For an n-joint robot's FMU: the function of ``module`` that makes the
        model class from a :class:`~cosim.fmi.robot.RobotSpec` (empty: the
        class is ``module.model_identifier``).
    robot : str
        That spec as JSON (bundled as ``robot.json``).
    factory_kwargs : str
        JSON object of further keyword arguments of ``factory``.
    resources : tuple of (str, str)
        Files ``(name, text)`` put into the FMU's ``resources/`` folder (the URDF).
    resources_dir : str
        A folder here that holds the same files: the resources folder of the
        model's instances in this process (cross-check reference runs).
    """

    model_identifier: str
    module: str
    packages: Tuple[str, ...]
    stop_time: float = 10.0
    step_size: float = 1e-3
    factory: str = ""
    robot: str = ""
    factory_kwargs: str = "{}"
    resources: Tuple[Tuple[str, str], ...] = ()
    resources_dir: str = ""


#: The plant's FMU of the paper's arm; the controllers' come from :data:`controller_fmu.laws.LAWS`.
PLANT = FmuSpec("FlexibleJointRobot", "plant_fmu.fmu", ("plant_fmu",))


def _packages(module: str) -> Tuple[str, ...]:
    """The packages an FMU bundles: its module's own (a law lives in one package)."""
    return (module.partition(".")[0],)


#: Every FMU of the project, in build order: the plant, then each law that exists for the paper's arm.
FMUS: List[FmuSpec] = [PLANT] + [FmuSpec(law.model, law.paper, _packages(law.paper), stop_time=law.stop_time)
                                 for law in LAWS.values() if law.paper]


def adapter_class(spec: FmuSpec):
    """Import and return the model class of ``spec`` (the core's subclass, no FMI layer).

    A robot's class comes from its factory; used in this process (the
    cross-check reference runs), an instance created without a resources
    folder gets ``spec.resources_dir``, which holds the files of its FMU's.
    """
    module = importlib.import_module(spec.module)
    if not spec.factory:
        return getattr(module, spec.model_identifier)
    return _robot_class(spec)


@functools.lru_cache(maxsize=None)
def _robot_class(spec: FmuSpec):
    from .robot import RobotSpec

    module = importlib.import_module(spec.module)
    cls = getattr(module, spec.factory)(RobotSpec.from_json(spec.robot), **json.loads(spec.factory_kwargs))
    if not spec.resources_dir:
        return cls
    folder = spec.resources_dir

    def __init__(self, **kwargs):
        kwargs["resources"] = kwargs.get("resources") or folder
        cls.__init__(self, **kwargs)

    return type(cls.__name__, (cls,), {"__init__": __init__, "__module__": cls.__module__,
                                       "__qualname__": cls.__qualname__})


def robot_fmus(robot, urdf_text: str, urdf_file: str) -> List[FmuSpec]:
    """The FMUs of an n-joint robot: the plant, then each law that exists for robots.

    Parameters
    ----------
    robot : RobotSpec
    urdf_text : str
        The URDF, put into each FMU's resources as ``robot.urdf`` (the spec's name).
    urdf_file : str
        The same URDF as a file here, with that name: its folder is the
        resources folder of in-process instances, and a law's build keywords
        (:attr:`controller_fmu.laws.Law.build`, the AIM controller's nominal
        initial estimates) are computed from it.
    """
    if Path(urdf_file).name != robot.urdf:
        raise ValueError(f"the URDF file {urdf_file} is not named {robot.urdf!r} as the spec says")
    common = dict(robot=robot.to_json(), resources=((robot.urdf, urdf_text),),
                  resources_dir=str(Path(urdf_file).resolve().parent))
    out = [FmuSpec("FlexibleJointRobot", "plant_fmu.chain_fmu", ("plant_fmu",), factory="plant_adapter", **common)]
    for law in LAWS.values():
        if not law.robot:
            continue
        module, factory = law.robot.split(":")
        keywords = function(law.build)(robot, str(urdf_file)) if law.build else {}
        out.append(FmuSpec(law.model, module, _packages(module), law.stop_time, factory=factory,
                           factory_kwargs=json.dumps(keywords), **common))
    return out
