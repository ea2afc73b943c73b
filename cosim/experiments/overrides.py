"""Parameter values set by name on top of a scenario and a controller preset.

``{"plant.K[1]": 300.0, "ctrl.k": 0.01}`` is the ``overrides`` argument of
:func:`~cosim.experiments.runs.run_scenario`, :func:`~cosim.experiments.runs.report`,
:func:`~cosim.experiments.runs.write_loop_ssp`, :func:`~cosim.experiments.sweep.sweep`
and :func:`~cosim.experiments.learning.learning_curves`, and what
``flexcosim ... --set NAME=VALUE`` gives them. :func:`check_overrides` expands a
bare array name to every element (``ctrl.Kv`` to ``ctrl.Kv[1]``,
``ctrl.Kv[2]``, ..., one per joint), so what runs, reports and SSP parameter
sets record names each element the FMU has.

:func:`check_overrides` is the one place such values are checked: against the
modelDescription of the FMU that runs the instance (``plant``: the plant FMU;
``ctrl``: the FMU of each controller of the run), before any FMU is
instantiated, so a misspelt name or a value the FMU would refuse is reported
by name at once instead of as a failed run. It lives here and not in the
command line because it needs what only the experiments know (the instance
names of the loop, which FMU a controller preset runs, which inputs the loop
connects), and so that Python callers can check the dictionaries they pass.
"""
from __future__ import annotations

import difflib
import math
import re
from pathlib import Path
from typing import Dict, List, Mapping, Sequence, Tuple

from controller_fmu import presets

from .arms import PLANT_MODEL

#: FMI 2.0 Integers are 32-bit (``fmi2Integer`` is a C ``int``).
_INT_RANGE = (-2 ** 31, 2 ** 31 - 1)
#: ``Kv[2]`` -> ``("Kv", "2")``: an element of an array variable, as the FMUs name them.
_ELEMENT = re.compile(r"^(.+)\[(\d+)\]$")


class OverrideError(ValueError):
    """A name or value the FMUs would not accept; the message names it."""


def parse_assignment(text: str) -> Tuple[str, str]:
    """``"ctrl.k=0.01"`` -> ``("ctrl.k", "0.01")``.

    Raises
    ------
    OverrideError
        Without ``=``, or with an empty name or value.
    """
    name, sep, value = text.partition("=")
    name, value = name.strip(), value.strip()
    if not sep or not name or not value:
        raise OverrideError(f"{text!r}: expected NAME=VALUE, such as ctrl.k=0.01 or plant.K[1]=300")
    return name, value


def parse_assignments(texts: Sequence[str]) -> Dict[str, str]:
    """``["ctrl.k=0.01", ...]`` -> ``{"ctrl.k": "0.01", ...}`` in the order given.

    A name given twice keeps its last value, in the place of its last
    assignment: the order says which of ``ctrl.Kv`` and ``ctrl.Kv[1]`` wins.
    """
    out: Dict[str, str] = {}
    for text in texts:
        name, value = parse_assignment(text)
        out.pop(name, None)
        out[name] = value
    return out


class _Model:
    """What :func:`check_overrides` needs of one FMU: its variables and exclusive minima."""

    def __init__(self, path: Path, label: str, component: str):
        from ..engine.fmufile import read_description

        if not path.exists():
            raise FileNotFoundError(f"{path} not found: run `flexcosim build --out {path.parent}` first")
        from ..engine.instance3 import element_view  # FMI 3.0 arrays as their elements q[1], q[2]

        md = element_view(read_description(path, component))
        if md.coSimulation is None:
            raise OverrideError(f"{path} (component {component}) has no Co-Simulation interface")
        self.identifier = md.coSimulation.modelIdentifier
        self.label = label
        self.variables = {v.name: v for v in md.modelVariables}
        self.exclusive = _exclusive_minima(self.identifier)
        #: ``{"Kv": ["Kv[1]", "Kv[2]"]}``: the arrays, by the name that sets every element
        self.arrays: Dict[str, List[str]] = {}
        for name in self.variables:
            match = _ELEMENT.match(name)
            if match:
                self.arrays.setdefault(match.group(1), []).append(name)
        for elements in self.arrays.values():
            elements.sort(key=lambda n: int(_ELEMENT.match(n).group(2)))

    def settable(self, connected) -> List[str]:
        """Names ``--set`` accepts: parameters and inputs the loop leaves unconnected, and their arrays."""
        names = [name for name, v in self.variables.items()
                 if v.variability != "constant" and (v.causality == "parameter" or
                                                     (v.causality == "input" and name not in connected))]
        ok = set(names)
        return names + [base for base, elements in self.arrays.items() if all(e in ok for e in elements)]


def _exclusive_minima(model_identifier: str) -> frozenset:
    """Names whose declared ``min`` is exclusive, for the project's own FMUs.

    FMI 2.0 has only inclusive ranges, so the modelDescription declares
    ``min="0.0"`` for a stiffness or a Lambda the FMU rejects at 0 (its
    variable's ``strict_min``). The builder's declarations say which; an FMU
    that is not the project's has none.
    """
    try:
        from ..fmi.specs import FMUS, adapter_class

        spec = next((s for s in FMUS if s.model_identifier == model_identifier), None)
        if spec is None:
            return frozenset()
        return frozenset(v.name for v in adapter_class(spec).VARIABLES if v.strict_min)
    except ImportError:  # pragma: no cover - the FMU sources are not importable here
        return frozenset()


def loop_models(fmu_dir, controllers: Sequence[str]) -> Dict[str, List[_Model]]:
    """``{"plant": [plant FMU], "ctrl": [one per distinct controller FMU]}`` of a run of ``controllers``."""
    from .runs import CTRL, PLANT

    fmu_dir = Path(fmu_dir)
    by_model: Dict[str, List[str]] = {}
    for name in controllers:
        model = presets.model(name)
        by_model.setdefault(model, []).append(name)
    ctrl = [_Model(fmu_dir / f"{model}.fmu",
                   f"{model} (the FMU of controller{'s' if len(names) > 1 else ''} {', '.join(names)})", CTRL)
            for model, names in by_model.items()]
    return {PLANT: [_Model(fmu_dir / f"{PLANT_MODEL}.fmu", PLANT_MODEL, PLANT)], CTRL: ctrl}


def check_overrides(overrides: Mapping[str, object], fmu_dir, controllers: Sequence[str]) -> Dict[str, object]:
    """Check and convert ``{"instance.variable": value}`` for a run of ``controllers``.

    A bare array name sets every element: ``ctrl.Kv`` is ``ctrl.Kv[1]``,
    ``ctrl.Kv[2]``, ... (as many as the FMU has), each checked on its own;
    ``ctrl.Kv[2]`` sets one. Where names overlap, the later one wins
    (``{"ctrl.Kv": 30, "ctrl.Kv[2]": 40}`` gives ``Kv[1] = 30``, ``Kv[2] = 40``).

    Parameters
    ----------
    overrides : dict of str to object
        Values as text (``"300"``, from the command line) or Python values.
    fmu_dir : path-like
        Folder of the built FMUs; their modelDescriptions are read.
    controllers : sequence of str
        Names of :data:`controller_fmu.presets.CONTROLLERS` the values are
        used with; a ``ctrl.`` value must suit each one's FMU.

    Returns
    -------
    dict
        One entry per FMU variable set (an array expanded to its elements, in
        order), values converted to the variable's type (float, int, bool or str).

    Raises
    ------
    OverrideError
        One line naming the value: an unknown instance or variable (with the
        closest names that can be set), a variable that is neither a
        parameter nor an input the loop leaves unconnected, a value that does
        not parse as the variable's type, or one outside its declared
        ``min``/``max``.
    FileNotFoundError
        An FMU is not in ``fmu_dir``.
    """
    from .runs import loop_connections

    models = loop_models(fmu_dir, controllers)
    joints = len(models["plant"][0].arrays.get("q", ())) or 2
    connected = {(dst, dvar): f"{src}.{svar}" for src, svar, dst, dvar in loop_connections(joints)}
    out: Dict[str, object] = {}
    for name, value in overrides.items():
        where = f"{name}={value}"
        instance, _, variable = name.partition(".")
        if instance not in models or not variable:
            raise OverrideError(f"{where}: {_unknown_instance(name, models)}")
        inputs = {dvar for dst, dvar in connected if dst == instance}
        for element in _elements(models[instance], variable):
            for model in models[instance]:
                converted = _check(where, model, element, value, connected.get((instance, element)), inputs)
            out.pop(f"{instance}.{element}", None)  # the later value wins, and comes later
            out[f"{instance}.{element}"] = converted
    return out


def _elements(models: Sequence[_Model], variable: str) -> List[str]:
    """``[variable]``, or the elements of the array ``variable`` (over every FMU of the instance)."""
    if any(variable in m.variables for m in models) or not any(variable in m.arrays for m in models):
        return [variable]
    names = {e for m in models for e in m.arrays.get(variable, ())}
    return sorted(names, key=lambda n: int(_ELEMENT.match(n).group(2)))


def _unknown_instance(name: str, models: Mapping[str, List[_Model]]) -> str:
    instance, dot, variable = name.partition(".")
    loop = " and ".join(f"{inst}.<variable> ({', '.join(m.identifier for m in ms)})"
                        for inst, ms in models.items())
    if dot:
        text = f"no instance {instance!r}; names are {loop}"
        close = difflib.get_close_matches(instance, list(models), n=1)
        guesses = [f"{close[0]}.{variable}"] if close else []
    else:
        # a bare variable name: say which instance has it
        text = f"no instance in {name!r}; names are {loop}"
        guesses = [f"{inst}.{name}" for inst, ms in models.items()
                   if any(name in m.variables or name in m.arrays for m in ms)]
    return text + (f"; did you mean {' or '.join(guesses)}?" if guesses else "")


def _check(where: str, model: _Model, variable: str, value: object, source, connected=()) -> object:
    v = model.variables.get(variable)
    if v is None:
        # only names --set accepts: an output would be refused in the next breath
        close = difflib.get_close_matches(variable, model.settable(connected), n=3, cutoff=0.6)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise OverrideError(f"{where}: {model.label} has no variable {variable!r}{hint}")
    what = f"{variable} of {model.identifier}"
    if v.variability == "constant" or v.causality not in ("parameter", "input"):
        if v.variability == "constant":
            kind = "a constant"
        else:
            kind = f"{'an' if v.causality[0] in 'aeiou' else 'a'} {v.causality}"
        raise OverrideError(f"{where}: {what} is {kind}; only parameters and inputs can be set")
    if source is not None:
        raise OverrideError(f"{where}: {what} is an input connected to {source}, "
                            f"which overwrites it at every step")
    converted = _convert(where, what, v.type, value)
    _check_range(where, what, v, converted, variable in model.exclusive)
    return converted


def _convert(where: str, what: str, kind: str, value: object) -> object:
    """``value`` as the Python type of the FMI ``kind``, or an error naming it."""
    text = value.strip() if isinstance(value, str) else value
    shown = repr(text) if isinstance(text, str) else str(text)
    article = "an" if kind[0] in "AEIOU" else "a"
    expected = {"Real": "a number", "Integer": "a whole number", "Enumeration": "a whole number",
                "Boolean": "true, false, 1 or 0"}.get(kind, "")
    try:
        if kind == "Real":
            if isinstance(text, bool):
                raise ValueError
            number = float(text)
            if not math.isfinite(number):
                raise OverrideError(f"{where}: {what} must be a finite number, got {shown}")
            return number
        if kind in ("Integer", "Enumeration"):
            if isinstance(text, bool):
                raise ValueError
            if isinstance(text, float):
                if not text.is_integer():
                    raise ValueError
                text = int(text)
            number = int(text, 10) if isinstance(text, str) else int(text)
            if not _INT_RANGE[0] <= number <= _INT_RANGE[1]:
                raise OverrideError(f"{where}: {what} is a 32-bit FMI Integer; {shown} does not fit")
            return number
        if kind == "Boolean":
            if isinstance(text, str):
                lowered = text.lower()
                if lowered not in ("true", "false", "1", "0"):
                    raise ValueError
                return lowered in ("true", "1")
            if text in (0, 1):
                return bool(text)
            raise ValueError
        return str(value)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, OverrideError):
            raise
        raise OverrideError(f"{where}: {what} is {article} {kind}; {shown} is not {expected}") from None


def _check_range(where: str, what: str, v, value: object, exclusive: bool) -> None:
    if v.type not in ("Real", "Integer", "Enumeration"):
        return
    number = float if v.type == "Real" else int
    declared = v.declaredType
    low = v.min if v.min is not None else getattr(declared, "min", None)
    high = v.max if v.max is not None else getattr(declared, "max", None)
    low = None if low is None else number(float(low))
    high = None if high is None else number(float(high))
    if low is not None and (value <= low if exclusive else value < low):
        raise OverrideError(f"{where}: {what} must be {'>' if exclusive else '>='} {low!r}, got {value!r}")
    if high is not None and value > high:
        raise OverrideError(f"{where}: {what} must be <= {high!r}, got {value!r}")
