"""The studies' one view of the arms, their scenarios and their controllers.

Every sweep kind, ``flexcosim learn`` and the task layer look a controller,
a scenario or a robot's values up here and nowhere else, so that a change of
the registries behind them (:data:`cosim.experiments.scenarios.CONTROLLERS`
and :data:`~cosim.experiments.scenarios.SCENARIOS` for the paper's arm,
:class:`cosim.experiments.arms.Arm` for a robot) is a change of this module.
"""
from __future__ import annotations

from typing import Dict, Tuple

from . import scenarios as sc

#: The sine the controller FMU tracks without a user's reference:
#: ``(amplitude, offset, omega)``, ``q_d,i = offset_i + A_i sin(omega t)`` [rad], [rad/s].
Sine = Tuple[Tuple[float, ...], Tuple[float, ...], float]


def controller(name: str, arm=None) -> Tuple[str, Dict[str, float]]:
    """Model identifier and FMU parameters of the controller ``name``.

    The parameters are the paper's presets whatever the arm: a robot's
    controllers are the same presets on n joints. With a robot ``arm``
    (:class:`~cosim.experiments.arms.Arm`), the name must also be one of its
    controllers.

    Raises
    ------
    KeyError
        For a name that is not a controller (of the robot), with the names there are.
    """
    if is_robot(arm):
        arm.controller(name)  # raises with the robot's controllers
    return sc.controller(name)


def scenario(name: str) -> Tuple[Dict[str, float], Dict[str, float]]:
    """``(plant, controller)`` FMU parameter values of a scenario of the paper's arm.

    Raises
    ------
    KeyError
        For a name that is not a scenario, with the names there are.
    """
    s = sc.scenario(name)
    return dict(s.plant), dict(s.controller)


def scenario_names() -> Tuple[str, ...]:
    """The scenarios of the paper's arm."""
    return tuple(sc.SCENARIOS)


def is_robot(arm) -> bool:
    """Whether ``arm`` (an :class:`~cosim.experiments.arms.Arm` or None for the paper's) is a robot."""
    return arm is not None and not arm.is_paper


def robot_values(arm) -> Tuple[str, Tuple[float, ...], float, Sine]:
    """``(name, K, payload, sine)`` of a robot: its joint stiffness [N.m/rad], payload [kg] and sine."""
    spec = arm.spec
    sine = (tuple(arm.amplitude), tuple(arm.offset), float(arm.omega))
    return arm.name, tuple(float(k) for k in spec.K), float(spec.payload), sine

