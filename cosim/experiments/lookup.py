"""The studies' one view of the arms, their scenarios and their controllers.

Every sweep kind, ``flexcosim learn`` and the task layer look a controller,
a scenario or a robot's values up here and nowhere else. A study given an
arm (:class:`cosim.experiments.arms.Arm`; None for the paper's) asks the arm;
a task, which knows its arm only by its kind (:attr:`Sample.arm_kind
<cosim.experiments.tasks.Sample>`), asks the controller registry
:data:`controller_fmu.presets.CONTROLLERS` for that kind. A change of the
registries behind them is a change of this module.
"""
from __future__ import annotations

from typing import Dict, Optional, Tuple

from controller_fmu import presets

from .arms import Arm, arm as make_arm

#: The kind of arm (:data:`controller_fmu.presets.ARM_KINDS`) of a sample that names none: the paper's.
PAPER = presets.PAPER
#: The paper's two-link arm, the arm of a study given none.
PAPER_ARM = make_arm(PAPER)

#: The sine the controller FMU tracks without a user's reference:
#: ``(amplitude, offset, omega)``, ``q_d,i = offset_i + A_i sin(omega t)`` [rad], [rad/s].
Sine = Tuple[Tuple[float, ...], Tuple[float, ...], float]


def _arm(arm: Optional[Arm]) -> Arm:
    return PAPER_ARM if arm is None else arm


def controller(name: str, arm: Optional[Arm] = None) -> Tuple[str, Dict[str, float]]:
    """Model identifier and FMU parameters of the controller ``name`` of ``arm`` (None: the paper's).

    Raises
    ------
    KeyError
        For a name that is not a controller of the arm, with the names there are.
    """
    return _arm(arm).controller(name)


def preset(name: str, kind: str = PAPER) -> Tuple[str, Dict[str, float]]:
    """Model identifier and FMU parameters of the controller ``name`` on arms of ``kind``.

    Raises
    ------
    KeyError
        For a name that is not a controller of the kind, with the names there are.
    """
    entry = presets.controller(name, kind)
    return entry.model, dict(entry.parameters)


def scenario(name: str) -> Tuple[Dict[str, float], Dict[str, float]]:
    """``(plant, controller)`` FMU parameter values of a scenario of the paper's arm.

    Raises
    ------
    KeyError
        For a name that is not a scenario, with the names there are.
    """
    return PAPER_ARM.scenario_parameters(name)


def scenario_names() -> Tuple[str, ...]:
    """The scenarios of the paper's arm."""
    return PAPER_ARM.scenarios()


def varies(arm: Optional[Arm], sweep: str) -> bool:
    """Whether the sweep kind ``sweep`` (``"payload"``, ...) varies ``arm`` (None: the paper's)."""
    return sweep in _arm(arm).SWEEPS


def robot_values(arm) -> Tuple[str, Tuple[float, ...], float, Sine]:
    """``(name, K, payload, sine)`` of a robot: its joint stiffness [N.m/rad], payload [kg] and sine."""
    spec = arm.spec
    sine = (tuple(arm.amplitude), tuple(arm.offset), float(arm.omega))
    return arm.name, tuple(float(k) for k in spec.K), float(spec.payload), sine
