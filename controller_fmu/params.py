"""What every controller's parameter set and state share: errors, presets, copies, checks.

Standard library only, like the rest of a controller's FMI path.
"""
from __future__ import annotations

from dataclasses import asdict, fields, replace
from typing import Dict, Tuple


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

    def validate(self):
        """Raise :class:`ParameterError` naming every offending value; return self."""
        found = self.problems()
        if found:
            raise ParameterError(f"invalid {self.LABEL} parameters: " + "; ".join(found))
        return self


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
