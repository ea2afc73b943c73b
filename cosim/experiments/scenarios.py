"""The paper's experiments (docs/model.md, section 6) as data.

A scenario changes the plant (or, for ``lambda-literal``, the controllers'
Lambda) and keeps every controller at its nominal settings. Parameters are
given as FMU variable names, so the same dictionaries drive the in-process
loop, our master, SSP files and third-party tools.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, Mapping, Tuple

from controller_fmu.composite import CompositeParams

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

#: Settings of the composite controller that take one value for every joint.
VECTOR_SETTINGS = ("Lambda", "Kv", "Ku", "Kf", "K_nom")
INTEGER_SETTINGS = ("hidden0", "hidden1", "seed")
SCALAR_SETTINGS = ("Gamma0", "Gamma1", "k", "sigma_mod", "M0", "M1", "r_dead", "gamma", "v_scale") + INTEGER_SETTINGS
#: Every setting a configuration may change.
SETTINGS = VECTOR_SETTINGS + SCALAR_SETTINGS


def composite_parameters(settings: Mapping[str, float]) -> Dict[str, float]:
    """Controller FMU parameters of composite-controller settings.

    A vector gain takes one number for both joints or one per joint:
    ``{"Kv": 50}`` and ``{"Kv": (50, 50)}`` both give ``Kv[1]``, ``Kv[2]``.
    """
    out: Dict[str, float] = {}
    for name, value in settings.items():
        if name in VECTOR_SETTINGS:
            values = value if isinstance(value, (tuple, list)) else (value, value)
            out.update({f"{name}[{i}]": float(v) for i, v in enumerate(values, start=1)})
        elif name in INTEGER_SETTINGS:
            out[name] = int(value)
        elif name in SCALAR_SETTINGS:
            out[name] = float(value)
        else:
            known = ", ".join(SETTINGS)
            raise ValueError(f"unknown setting {name!r}; choose from {known}")
    return out


#: Controllers and the FMU parameters that make them from one code base:
#: gamma = 0 is Theorem 3.1's rigid NN controller plus fast damping, and
#: gamma = 0 with Gamma0 = 0 the PD + fast damping law the NN starts from.
#: ``aim`` is the adaptive integral manifold baseline from zero estimates (as
#: the NN starts from zero weights); ``aim-true`` starts it from the nominal
#: plant's parameters, and keeps those in every scenario: what the method
#: does with perfect prior knowledge of the nominal arm.
CONTROLLERS: Dict[str, Tuple[str, Dict[str, float]]] = {
    **{name: ("CompositeNNController", composite_parameters(CompositeParams.PRESETS[name]))
       for name in ("composite", "rigid", "pd")},
    "aim": ("AdaptiveManifoldController", {}),
    "aim-true": ("AdaptiveManifoldController", {
        "theta0[1]": 5.41, "theta0[2]": 4.6, "theta0[3]": 2.3, "theta0[4]": 30.38, "theta0[5]": 22.54,
        "theta0[6]": 0.01, "theta0[7]": 0.1, "theta0[8]": 0.1, "theta0[9]": 35.9, "theta0[10]": 38.95,
        "theta0[11]": 0.0, "theta0[12]": 0.0}),
    # the presets chosen by the gains and long-run studies (docs/studies/gains.md, docs/studies/longrun.md)
    **{name: ("CompositeNNController", composite_parameters(CompositeParams.PRESETS[name]))
       for name in ("composite-tuned", "rigid-tuned")},
}


def scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise KeyError(f"unknown scenario {name!r}; choose from {', '.join(SCENARIOS)}") from None


def controller(name: str) -> Tuple[str, Dict[str, float]]:
    """Model identifier and parameter values of a named controller."""
    try:
        return CONTROLLERS[name]
    except KeyError:
        raise KeyError(f"unknown controller {name!r}; choose from {', '.join(CONTROLLERS)}") from None
