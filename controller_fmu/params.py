"""What every controller's parameter set and state share: errors, presets, copies, checks.

Standard library only, like the rest of a controller's FMI path.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Dict, Mapping, Optional, Sequence, Tuple

from .reference import DEFAULT_AMPLITUDE, DEFAULT_OMEGA, Vec

#: The paper's tracking gains (its section 4), which the composite controller
#: and the AIM baseline share so that the two laws differ only in what
#: replaces the NN: Lambda of (12), Kv on r, Kf of (14), the nominal stiffness
#: K_nom and gamma of (5).
PAPER_LAMBDA = (20.0, 20.0)
PAPER_KV = (50.0, 50.0)
PAPER_KF = (3.0, 3.0)
PAPER_K_NOM = (100.0, 100.0)
PAPER_GAMMA = 0.1

#: A lower bound of a parameter for :meth:`ControllerParams.bound_problems`:
#: ``(least, strict, why)``, ``strict`` for ``> least`` and ``why`` appended to the message.
Bound = Tuple[float, bool, str]


class ParameterError(ValueError):
    """A controller parameter is out of range (the message names it)."""


class StateError(ValueError):
    """A saved state does not fit this controller."""


class ControllerUsageError(RuntimeError):
    """The controller was driven out of order (e.g. advance() before any input)."""


class ControllerParams:
    """Mixin of the frozen parameter dataclasses of the controllers.

    A subclass declares ``PRESETS`` (name -> field changes), ``SEQUENCES``
    (fields held as tuples of floats), ``LABEL`` (for messages) and
    ``problems()`` (a list of messages, empty when valid).
    """

    PRESETS: Dict[str, Dict[str, object]] = {}
    SEQUENCES: Tuple[str, ...] = ()
    LABEL = "controller"

    @classmethod
    def preset(cls, name: str, **overrides):
        """Parameters of a named variant (:attr:`PRESETS`), optionally with further changes."""
        try:
            changes = dict(cls.PRESETS[name])
        except KeyError:
            raise ParameterError(f"unknown preset {name!r}; known: {sorted(cls.PRESETS)}") from None
        changes.update(overrides)
        return cls().replace(**changes)

    def replace(self, **changes):
        """A copy with some fields changed (sequences become tuples of floats)."""
        names = {f.name for f in fields(self)}
        for key in changes:
            if key not in names:
                raise ParameterError(f"{type(self).__name__} has no field {key!r}")
        for key in self.SEQUENCES:
            if key in changes and not isinstance(changes[key], str):
                try:
                    changes[key] = tuple([float(v) for v in changes[key]])
                except (TypeError, ValueError):
                    raise ParameterError(f"{key} = {changes[key]!r} must be a sequence of numbers") from None
        return replace(self, **changes)

    def to_dict(self) -> Dict[str, object]:
        """Plain JSON-able dict (tuples as lists)."""
        return {key: (list(v) if isinstance(v, tuple) else v) for key, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: Dict[str, object]):
        """Inverse of :meth:`to_dict`; validates."""
        return cls().replace(**dict(data)).validate()

    def problems(self) -> list:
        raise NotImplementedError

    def bound_problems(self, vectors: Sequence[str], size: int, scalars: Sequence[str],
                       bounds: Mapping[str, Bound]) -> list:
        """The messages of :meth:`problems` for finite numbers with lower bounds.

        Parameters
        ----------
        vectors : sequence of str
            Fields that must be tuples of ``size`` finite numbers, each
            entry reported on its own (``Kv[2]``).
        scalars : sequence of str
            Fields that must be finite numbers.
        bounds : mapping of str to Bound
            The lower bound of a field's values, if it has one.
        """
        found = []
        for name in vectors:
            value = getattr(self, name)
            if not isinstance(value, tuple) or len(value) != size:
                found.append(f"{name} = {value!r} must be a tuple of {size} numbers")
                continue
            for i, v in enumerate(value):
                problem = _number_problem(f"{name}[{i + 1}]", v, bounds.get(name))
                if problem:
                    found.append(problem)
        for name in scalars:
            problem = _number_problem(name, getattr(self, name), bounds.get(name))
            if problem:
                found.append(problem)
        return found


@dataclass(frozen=True)
class ReferenceSettings(ControllerParams):
    """The fields of the desired trajectory that every controller's parameters begin with.

    Attributes
    ----------
    A, offset : (n,) tuple of float
        Amplitudes and centres [rad] of the internal reference
        ``q_d = offset + A sin(omega t)`` (:class:`controller_fmu.reference.SineReference`).
    omega : float
        Its angular frequency [rad/s].
    reference : {"internal", "external"}
        Where ``q_d, q_d', q_d''`` come from: that sine, or the controller's inputs.
    """

    A: Vec = DEFAULT_AMPLITUDE
    offset: Vec = (0.0, 0.0)
    omega: float = DEFAULT_OMEGA
    reference: str = "internal"

    def reference_problems(self) -> list:
        """The message of a ``reference`` that is neither ``"internal"`` nor ``"external"``, if so."""
        if self.reference not in ("internal", "external"):
            return [f"reference = {self.reference!r} must be 'internal' or 'external'"]
        return []

    def validate(self):
        """Raise :class:`ParameterError` naming every offending value; return self."""
        found = self.problems()
        if found:
            raise ParameterError(f"invalid {self.LABEL} parameters: " + "; ".join(found))
        return self


def _number_problem(label: str, v, bound: Optional[Bound]) -> Optional[str]:
    """Why ``v`` is not a finite number at least ``bound``, or None."""
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
        return f"{label} = {v!r} is not a finite number"
    if bound is not None:
        least, strict, why = bound
        if v <= least if strict else v < least:
            return f"{label} = {v!r} must be {'>' if strict else '>='} {least}{why}"
    return None


def held_inputs(params, q, dq, qf, dqf, qd=None, dqd=None, ddqd=None) -> tuple:
    """The inputs of one sample, as a controller holds them over the step.

    ``(q, dq, qf, dqf, ref)`` as tuples, ``ref`` = ``(qd, dqd, ddqd)`` or None
    for the internal reference. The external reference comes all three or not
    at all, and is required when ``params.reference == "external"``.
    """
    given = (qd is not None, dqd is not None, ddqd is not None)
    if any(given) and not all(given):
        raise TypeError("give all of qd, dqd, ddqd or none of them")
    if not given[0] and params.reference == "external":
        raise ControllerUsageError("reference = 'external' but qd, dqd, ddqd were not given")
    ref = None if not given[0] else (tuple(qd), tuple(dqd), tuple(ddqd))
    return (tuple(q), tuple(dq), tuple(qf), tuple(dqf), ref)
