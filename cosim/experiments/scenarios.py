"""The paper's experiments (docs/model.md, section 6) as data.

A scenario changes the plant (or, for ``lambda-literal``, the controllers'
Lambda) and keeps every controller at its nominal settings. Parameters are
given as FMU variable names, so the same dictionaries drive the in-process
loop, our master, SSP files and third-party tools.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict

#: Default horizon [s] (two periods of the reference) and communication step [s].
STOP_TIME = 40.0
STEP = 1e-3


@dataclass(frozen=True)
class Scenario:
    """One experiment.

    Attributes
    ----------
    name : str
    plant : dict
        FMU parameter values of the plant, e.g. ``{"K[1]": 300.0}``.
    controller : dict
        FMU parameter values applied to every controller, e.g. ``{"Lambda[2]": 1.0}``.
    figure : str
        Where the paper shows it.
    """

    name: str
    plant: Dict[str, float] = field(default_factory=dict)
    controller: Dict[str, float] = field(default_factory=dict)
    figure: str = ""


SCENARIOS: Dict[str, Scenario] = {s.name: s for s in (
    Scenario("nominal", figure="Fig. 2"),
    Scenario("robustness", {"l[1]": 1.2, "l[2]": 0.8, "m[1]": 1.0, "m[2]": 2.0}, figure="Fig. 4"),
    Scenario("stiff", {"K[1]": 300.0, "K[2]": 300.0}, figure="Fig. 5"),
    Scenario("soft", {"K[1]": 30.0, "K[2]": 30.0}, figure="Fig. 6"),
    Scenario("lambda-literal", controller={"Lambda[1]": 20.0, "Lambda[2]": 1.0},
             figure="Lambda = [20 1] as printed"),
)}


def scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise KeyError(f"unknown scenario {name!r}; choose from {', '.join(SCENARIOS)}") from None

