"""The named controllers, one registry: which FMU each is, its preset parameters, the arms it runs on.

A named controller (``composite``, ``pd``, ``aim-true``, ...) is one of the
controller FMUs (a law of :data:`controller_fmu.laws.LAWS`) with some of its
parameters set: ``rigid`` and ``pd`` are the
composite FMU with ``gamma = 0`` (and ``Gamma0 = 0``), ``aim-true`` the AIM
FMU started from the nominal plant's parameters. :data:`CONTROLLERS` lists
them once; the n-joint composite FMU takes its presets from it
(:func:`presets`), and the experiments, the sweeps and the command line look
controllers up in it, through the arm an experiment runs on
(:class:`cosim.experiments.arms.Arm`).

Kinds of arm (:data:`PAPER`, :data:`ROBOT`): the paper's two-link arm, whose
FMUs are the analytic two-link ones, and any robot read from a URDF, whose
FMUs are built for its n joints. A controller exists for the kinds its law has
an FMU for, or for those of them it names: its parameters must mean the same
on every arm of that kind (``aim-true``'s twelve estimates are the two-link
arm's; the tuned presets were chosen on it).

Adding a controller: one :class:`Controller` here, naming a law's FMU (a new
law: first its entry in :data:`controller_fmu.laws.LAWS`). Bundled into the
controller FMUs, so it imports only the standard library and this package.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Mapping, Tuple

from .composite import CompositeParams
from .laws import ARM_KINDS, LAWS, PAPER, ROBOT  # noqa: F401 -- the experiments read the kinds of arm here

COMPOSITE_FMU = "CompositeNNController"
AIM_FMU = "AdaptiveManifoldController"

#: Settings of the composite controller that take one value for every joint.
VECTOR_SETTINGS = ("Lambda", "Kv", "Ku", "Kf", "K_nom")
INTEGER_SETTINGS = ("hidden0", "hidden1", "seed")
SCALAR_SETTINGS = ("Gamma0", "Gamma1", "k", "sigma_mod", "M0", "M1", "r_dead", "k_pred", "tau_lag",
                   "gamma", "v_scale") + INTEGER_SETTINGS
#: Every setting a configuration may change.
SETTINGS = VECTOR_SETTINGS + SCALAR_SETTINGS


def composite_parameters(settings: Mapping[str, float]) -> Dict[str, float]:
    """FMU parameters of the two-link composite controller from its settings (:data:`SETTINGS`).

    A vector gain takes one number for both joints or one per joint:
    ``{"Kv": 50}`` and ``{"Kv": (50, 50)}`` both give ``Kv[1]``, ``Kv[2]``.

    Raises
    ------
    ValueError
        A name that is not a setting.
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


@dataclass(frozen=True)
class Controller:
    """A named controller: an FMU and the parameter values that make it.

    Attributes
    ----------
    name : str
        What the user types (``--controller``).
    model : str
        Model identifier of its FMU (the file ``<model>.fmu``): a key of
        :data:`controller_fmu.laws.LAWS`.
    parameters : dict of str to float
        FMU parameter values set on top of the FMU's defaults (``{"gamma": 0.0}``).
    description : str
        One line: what the controller is.
    arms : tuple of str
        The kinds of arm it exists for (:data:`ARM_KINDS`); not given, every
        kind its law has an FMU for.

    Raises
    ------
    ValueError
        A model that is not a law's, or a kind of arm its law has no FMU for.
    """

    name: str
    model: str
    parameters: Mapping[str, float]
    description: str
    arms: Tuple[str, ...] = ()

    def __post_init__(self):
        law = LAWS.get(self.model)
        if law is None:
            raise ValueError(f"controller {self.name!r}: {self.model!r} is not the FMU of a law "
                             f"({', '.join(LAWS)})")
        if not self.arms:
            object.__setattr__(self, "arms", law.arms)
        missing = [kind for kind in self.arms if kind not in law.arms]
        if missing:
            raise ValueError(f"controller {self.name!r}: {self.model} has no FMU for the {', '.join(missing)} arm")


def _composite(name: str, description: str, arms: Tuple[str, ...] = ()) -> Controller:
    """A preset of the composite FMU: the law's named variant (``CompositeParams.PRESETS``)."""
    return Controller(name, COMPOSITE_FMU, composite_parameters(CompositeParams.PRESETS[name]), description, arms)


#: The nominal two-link plant's parameters theta (docs/model.md, section 4) as ``aim-true`` starts from them.
_NOMINAL_THETA = (5.41, 4.6, 2.3, 30.38, 22.54, 0.01, 0.1, 0.1, 35.9, 38.95, 0.0, 0.0)

#: Every named controller, in the order the command line and the reports list them.
CONTROLLERS: Dict[str, Controller] = {c.name: c for c in (
    _composite("composite", "the composite adaptive NN controller: rigid NN, corrective NN and fast damping, "
                            "weights learnt on-line from zero"),
    _composite("rigid", "gamma = 0: Theorem 3.1's rigid NN controller plus the fast damping"),
    _composite("pd", "gamma = 0, Gamma0 = 0: the PD law with fast damping the NN controller starts from"),
    Controller("aim", AIM_FMU, {}, "the adaptive integral manifold baseline from the FMU's initial estimates "
                                   "(zero on the two-link arm, the URDF's nominal parameters on a robot)"),
    Controller("aim-true", AIM_FMU, {f"theta0[{k}]": v for k, v in enumerate(_NOMINAL_THETA, start=1)},
               "AIM started from the nominal two-link plant's parameters, kept in every scenario: "
               "the method with perfect prior knowledge of the nominal arm", (PAPER,)),
    # the presets chosen by the gains and long-run studies (docs/studies/gains.md, docs/studies/longrun.md)
    _composite("composite-tuned", "the composite controller with the settings of the gains and long-run "
                                  "studies", (PAPER,)),
    _composite("rigid-tuned", "composite-tuned without the corrective torque (gamma = 0)", (PAPER,)),
    _composite("composite-lag", "composite-tuned's law with the lag normalisation and the faster rigid network "
                                "it keeps stable (beyond the paper)", (PAPER,)),
    _composite("rigid-lag", "rigid-tuned with the lag normalisation, which keeps it stable on the soft arm "
                            "(beyond the paper)", (PAPER,)),
)}


def controllers(kind: str) -> Tuple[str, ...]:
    """Names of the controllers that exist for arms of ``kind`` (:data:`ARM_KINDS`), in registry order."""
    return tuple(name for name, c in CONTROLLERS.items() if kind in c.arms)


def controller(name: str, kind: str) -> Controller:
    """The named controller, if it exists for arms of ``kind``.

    Raises
    ------
    KeyError
        ``unknown controller 'x'; choose from ...`` (the names of ``kind``).
    """
    entry = CONTROLLERS.get(name)
    if entry is None or kind not in entry.arms:
        raise KeyError(f"unknown controller {name!r}; choose from {', '.join(controllers(kind))}")
    return entry


def model(name: str) -> str:
    """Model identifier of a named controller's FMU, the same on every arm it exists for.

    Raises
    ------
    KeyError
        ``unknown controller 'x'; choose from ...`` (every name).
    """
    try:
        return CONTROLLERS[name].model
    except KeyError:
        raise KeyError(f"unknown controller {name!r}; choose from {', '.join(CONTROLLERS)}") from None


def presets(model: str, kind: str) -> Dict[str, Dict[str, float]]:
    """``{name: parameters}`` of the controllers of FMU ``model`` on arms of ``kind`` (copies)."""
    return {name: dict(c.parameters) for name, c in CONTROLLERS.items() if c.model == model and kind in c.arms}
