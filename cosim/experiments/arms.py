"""The arm an experiment runs on, with its scenarios, controllers and FMUs.

``--robot`` names it (docs/model.md, section 7); :func:`arm` makes it:

* ``paper``: a :class:`PaperArm`, the paper's analytic two-link arm, with
  the FMUs in ``build/fmus`` and the scenarios of
  :mod:`cosim.experiments.scenarios`;
* any other name (``ur5``, ``panda``) or a URDF file: a :class:`RobotArm`, an
  n-joint robot of :func:`cosim.robots.robot_spec`, built into
  ``build/fmus/<name>``, with its own scenarios (the spec's values, the
  stiffness scaled, a payload).

Both take their controllers from the one registry,
:data:`controller_fmu.presets.CONTROLLERS`, each the ones that exist for its
kind of arm. Everything that differs between the two kinds is a method or a
class attribute here, so the runs, reports and commands never ask which kind
they have.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Dict, List, Mapping, Optional, Tuple

from controller_fmu import presets

from . import scenarios as sc
from .metrics import DEFAULT_AMPLITUDE, DEFAULT_OMEGA

PAPER = presets.PAPER
#: Model identifier of the plant FMU of every arm (an arm's FMUs differ by their folder).
PLANT_MODEL = "FlexibleJointRobot"
#: Where ``flexcosim build`` puts the paper's FMUs; a robot's go into a sub-folder.
FMU_ROOT = Path("build/fmus")

#: Scenarios of a robot: name -> (per-joint factor on K, payload [kg] or None for the spec's).
#: "stiff"/"soft" bracket the spec's harmonic-drive stiffness by 3x each way, as the
#: paper's 300 and 30 N.m/rad bracket its 100; "payload" adds the mass a sweep varies.
ROBOT_SCENARIOS: Dict[str, Tuple[float, Optional[float]]] = {
    "nominal": (1.0, None),
    "stiff": (3.0, None),
    "soft": (1.0 / 3.0, None),
    "payload": (1.0, 2.0),
}


@dataclass(frozen=True)
class Arm(ABC):
    """The arm of an experiment: what :class:`PaperArm` and :class:`RobotArm` both offer.

    Attributes
    ----------
    name : str
        ``"paper"`` or the robot's name.
    n : int
        Joints.
    amplitude, offset : (n,) tuple of float
        The controllers' internal reference ``q_d,i = offset_i + A_i sin(omega t)`` [rad].
    omega : float
        Its frequency [rad/s].
    KIND : str
        The kind of arm in the controller registry (:data:`controller_fmu.presets.ARM_KINDS`).
    SCENARIO_NAMES : tuple of str
        The scenarios that exist for the kind, in the order reports list them.
    DEMO_CONTROLLERS : tuple of str
        The controllers ``flexcosim demo`` compares.
    SWEEPS : tuple of str
        The sweep kinds (``flexcosim sweep KIND``) that vary this kind of arm.
    """

    name: str
    n: int
    amplitude: Tuple[float, ...]
    offset: Tuple[float, ...]
    omega: float

    KIND: ClassVar[str] = ""
    SCENARIO_NAMES: ClassVar[Tuple[str, ...]] = ()
    DEMO_CONTROLLERS: ClassVar[Tuple[str, ...]] = ()
    SWEEPS: ClassVar[Tuple[str, ...]] = ()

    @property
    @abstractmethod
    def source(self) -> str:
        """What ``--robot`` names to get this arm: ``"paper"``, a catalogue name or a URDF file."""

    @property
    @abstractmethod
    def tag(self) -> str:
        """The name that marks this arm's FMU folder, output folders and titles; empty for the paper's arm."""

    @classmethod
    def scenarios(cls) -> Tuple[str, ...]:
        """Names of the scenarios of this kind of arm."""
        return cls.SCENARIO_NAMES

    @classmethod
    def controllers(cls) -> Tuple[str, ...]:
        """Names of the controllers of this kind of arm, in the registry's order."""
        return presets.controllers(cls.KIND)

    def controller(self, name: str) -> Tuple[str, Dict[str, float]]:
        """Model identifier and FMU parameters of a named controller on this arm.

        Raises
        ------
        KeyError
            A name that does not exist for this arm; the message lists those that do.
        """
        try:
            entry = presets.controller(name, self.KIND)
        except KeyError as exc:
            raise KeyError(self._no_controller(name, exc.args[0])) from None
        return entry.model, dict(entry.parameters)

    def models(self, controller: str) -> Tuple[str, str]:
        """Model identifiers of the plant's and ``controller``'s FMUs (``<model>.fmu`` in :meth:`fmu_dir`)."""
        return PLANT_MODEL, self.controller(controller)[0]

    def parameters(self, scenario: str, controller: str) -> Tuple[Dict[str, float], Dict[str, float]]:
        """``(plant, controller)`` FMU parameter values of one scenario x controller on this arm.

        The controller's are its preset with the scenario's controller values
        on top (``lambda-literal`` sets ``Lambda`` of every controller).

        Raises
        ------
        KeyError
            A scenario or controller that does not exist for this arm.
        """
        plant, scenario_ctrl = self.scenario_parameters(scenario)
        _, preset = self.controller(controller)
        return plant, {**preset, **scenario_ctrl}

    @abstractmethod
    def scenario_parameters(self, name: str) -> Tuple[Dict[str, float], Dict[str, float]]:
        """``(plant, controller)`` FMU parameter values of a named scenario on this arm.

        Raises
        ------
        KeyError
            A name that does not exist for this arm; the message lists those that do.
        """

    def fmu_dir(self, root: Path = FMU_ROOT) -> Path:
        """Where this arm's FMUs are built under ``root``."""
        return Path(root) / self.tag if self.tag else Path(root)

    @abstractmethod
    def fmu_specs(self) -> list:
        """The :class:`~cosim.fmi.specs.FmuSpec` of every FMU of this arm (plant first)."""

    def build(self, fmu_dir: Path, fmi: Tuple[int, ...] = (2,), scalar_ports: bool = False) -> List[Path]:
        """Build this arm's FMUs into ``fmu_dir`` (FMI 3.0 ones into its ``fmi3``); the paths of the FMUs.

        ``scalar_ports``: the FMI 3.0 FMUs without arrays (:func:`cosim.fmi.export.build_fmu`).
        """
        from ..fmi.export import build_all

        return build_all(fmu_dir, robot=self.source, fmi=fmi, scalar_ports=scalar_ports)

    def figure(self, scenario: str) -> str:
        """Where the paper shows a scenario (empty if it does not)."""
        return ""

    def sine(self, parameters: Mapping[str, object]) -> Dict[str, object]:
        """The internal reference of a controller set to ``parameters``, as keywords of
        :func:`~cosim.experiments.metrics.sine` (empty: its defaults, the paper's sine).

        ``parameters`` are the controller FMU's values by variable name (``{"A[1]": 1.0}``).
        """
        return {}

    def labels(self) -> Dict[str, str]:
        """What a run's metrics record of the arm (``{"robot": name}``, empty for the paper's)."""
        return {}

    def _no_controller(self, name: str, message: str) -> str:
        """The message of a controller ``name`` this arm does not have; ``message`` the registry's."""
        return message


@dataclass(frozen=True)
class PaperArm(Arm):
    """The paper's two-link arm: analytic FMUs, the scenarios of :mod:`cosim.experiments.scenarios`."""

    KIND: ClassVar[str] = PAPER
    SCENARIO_NAMES: ClassVar[Tuple[str, ...]] = tuple(sc.SCENARIOS)
    DEMO_CONTROLLERS: ClassVar[Tuple[str, ...]] = ("composite", "pd")
    SWEEPS: ClassVar[Tuple[str, ...]] = ("robustness", "stiffness", "gains")

    @property
    def source(self) -> str:
        return PAPER

    @property
    def tag(self) -> str:
        return ""

    def scenario_parameters(self, name: str) -> Tuple[Dict[str, float], Dict[str, float]]:
        s = sc.scenario(name)
        return dict(s.plant), dict(s.controller)

    def fmu_specs(self) -> list:
        from ..fmi.specs import FMUS

        return list(FMUS)

    def figure(self, scenario: str) -> str:
        return sc.scenario(scenario).figure


@dataclass(frozen=True)
class RobotArm(Arm):
    """An n-joint robot read from a URDF (:func:`cosim.robots.robot_spec`).

    Attributes
    ----------
    spec : RobotSpec
        The robot.
    urdf : str or None
        Path of the URDF file the robot was read from, when it was a file.
    """

    spec: object = None
    urdf: Optional[str] = field(default=None, compare=False)

    KIND: ClassVar[str] = presets.ROBOT
    SCENARIO_NAMES: ClassVar[Tuple[str, ...]] = tuple(ROBOT_SCENARIOS)
    # AIM too: the paper compares against it, and on a robot it starts from the URDF's parameters
    DEMO_CONTROLLERS: ClassVar[Tuple[str, ...]] = ("composite", "pd", "aim")
    SWEEPS: ClassVar[Tuple[str, ...]] = ("payload",)

    @property
    def source(self) -> str:
        return self.urdf or self.name

    @property
    def tag(self) -> str:
        return self.name

    def scenario_parameters(self, name: str) -> Tuple[Dict[str, float], Dict[str, float]]:
        try:
            factor, payload = ROBOT_SCENARIOS[name]
        except KeyError:
            raise KeyError(f"scenario {name!r} does not exist for {self.name}; "
                           f"choose from {', '.join(ROBOT_SCENARIOS)}") from None
        plant: Dict[str, float] = {}
        if factor != 1.0:
            plant.update({f"K[{i}]": factor * k for i, k in enumerate(self.spec.K, start=1)})
        if payload is not None:
            plant["payload"] = payload
        return plant, {}

    def fmu_specs(self) -> list:
        from ..fmi.specs import robot_fmus
        from ..robots import robot_spec, urdf_path

        spec, text = robot_spec(self.source)
        return robot_fmus(spec, text, str(urdf_path(self.source)))

    def sine(self, parameters: Mapping[str, object]) -> Dict[str, object]:
        # the spec's reference, unless the parameters override it
        amplitude = [float(parameters.get(f"A[{i}]", a)) for i, a in enumerate(self.amplitude, start=1)]
        offset = [float(parameters.get(f"offset[{i}]", o)) for i, o in enumerate(self.offset, start=1)]
        return dict(amplitude=amplitude, omega=float(parameters.get("omega", self.omega)), offset=offset)

    def labels(self) -> Dict[str, str]:
        return {"robot": self.name}

    def _no_controller(self, name: str, message: str) -> str:
        return (f"controller {name!r} does not exist for {self.name} ({self.n} joints); "
                f"choose from {', '.join(self.controllers())}")


def arm(robot: str = PAPER) -> Arm:
    """The arm named by ``--robot``: a :class:`PaperArm` for ``paper``, else a :class:`RobotArm`.

    Parameters
    ----------
    robot : str
        ``"paper"``, a catalogue name of :mod:`cosim.robots` or a URDF file.

    Raises
    ------
    ValueError
        A URDF that does not load, a floating base or a non-revolute joint,
        or Pinocchio missing (one line each, from :func:`cosim.robots.robot_spec`).
    """
    if robot == PAPER:
        return PaperArm(PAPER, 2, DEFAULT_AMPLITUDE, (0.0, 0.0), DEFAULT_OMEGA)
    from ..robots import robot_spec

    spec, _ = robot_spec(robot)
    urdf = robot if robot.lower().endswith(".urdf") else None
    return RobotArm(spec.name, spec.n, tuple(spec.A), tuple(spec.offset), spec.omega, spec, urdf)
