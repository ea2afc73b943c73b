"""What every sampled-data controller law of this package shares.

A law is used as: at each communication point ``t``, :meth:`output` with the
inputs at ``t`` (it returns tau and keeps the sample), then :meth:`advance`
with the step ``h`` (its adaptive states move over the step with that sample
held). This module holds that protocol's common half: taking the inputs,
sampling again when advance() comes without a fresh output(), the time and
torque read-outs, and the serialised state's header, inputs and bytes.

Standard library only, like the rest of a controller's FMI path.
"""
from __future__ import annotations

import json
import math
from typing import Callable, Dict, Optional, Sequence, Tuple

from .params import ControllerUsageError, StateError, held_inputs

Vec = Tuple[float, ...]


def float_vector(values, size: int, name: str) -> Vec:
    """``values`` as a tuple of ``size`` floats; :class:`StateError` naming ``name`` otherwise."""
    out = tuple([float(x) for x in values])
    if len(out) != size:
        raise StateError(f"{name} has length {len(out)}, expected {size}")
    return out


class SampledController:
    """Base of the controller laws (see the module docstring).

    A subclass sets ``STATE_FORMAT`` and ``STATE_VERSION``, keeps ``params`` (with ``reference`` and ``to_dict()``), ``_inputs`` (the
    held inputs or None), ``_sample`` (a dict with at least ``"tau"``),
    ``_time`` and ``_fresh`` (whether the sample belongs to ``_time``), and
    implements ``_compute(t) -> tau`` from the held inputs, ``advance``,
    ``get_state`` and ``set_state``.
    """

    STATE_FORMAT = ""
    STATE_VERSION = 1

    def output(self, t: float, q: Sequence[float], dq: Sequence[float], qf: Sequence[float],
               dqf: Sequence[float], qd: Optional[Sequence[float]] = None,
               dqd: Optional[Sequence[float]] = None,
               ddqd: Optional[Sequence[float]] = None) -> Vec:
        """Control torque at the communication point ``t`` from the inputs at ``t``.

        Parameters
        ----------
        t : float
            Time [s].
        q, dq, qf, dqf : (n,) sequence of float
            Link angles, link rates, motor angles, motor rates.
        qd, dqd, ddqd : (n,) sequence of float, optional
            External reference and its derivatives; all three or none. When
            none, the internal reference is used (an error if
            ``params.reference == "external"``).

        Returns
        -------
        tau : (n,) tuple of float
            Motor torque [N.m]. The sample is kept for :meth:`advance` and
            :attr:`diagnostics`; calling again at the same ``t`` with other
            inputs replaces it.
        """
        self._inputs = held_inputs(self.params, q, dq, qf, dqf, qd, dqd, ddqd)
        return self._compute(float(t))

    def _ensure_sample(self, h: float) -> None:
        """Check the step ``h`` and make sure a sample of the current time is held.

        Raises ``ValueError`` for a bad step and :class:`ControllerUsageError`
        if no inputs were ever given.
        """
        if not (math.isfinite(h) and h >= 0.0):
            raise ValueError(f"step h = {h!r} must be finite and >= 0")
        if not self._fresh:
            if self._inputs is None:
                raise ControllerUsageError("advance() before any output(): no inputs to hold")
            self._compute(self._time)

    def _sample_to_advance(self, h: float) -> Dict[str, object]:
        """The sample an advance over ``h`` holds: the last one, or a new one at the current time.

        Raises as :meth:`_ensure_sample`.
        """
        self._ensure_sample(h)
        return self._sample

    # ------------------------------------------------------------------ read-outs
    @property
    def time(self) -> float:
        """Time of the current state: the last sample's ``t``, or ``t + h`` after advance()."""
        return self._time

    @property
    def tau(self) -> Vec:
        """Torque of the last :meth:`output` call, (n,)."""
        return self._sample["tau"]

    # ------------------------------------------------------------ save / restore
    def _state_header(self) -> Dict[str, object]:
        """``format``, ``version``, ``params`` and ``inputs`` of :meth:`get_state`."""
        inputs = None
        if self._inputs is not None:
            q, dq, qf, dqf, ref = self._inputs
            inputs = {"q": list(q), "dq": list(dq), "qf": list(qf), "dqf": list(dqf),
                      "ref": None if ref is None else [list(v) for v in ref]}
        return {"format": self.STATE_FORMAT, "version": self.STATE_VERSION,
                "params": self.params.to_dict(), "inputs": inputs}

    def _check_format(self, state: Dict[str, object]) -> None:
        """:class:`StateError` unless ``state`` is this law's format and version."""
        if state.get("format") != self.STATE_FORMAT or state.get("version") != self.STATE_VERSION:
            raise StateError(f"not a {self.STATE_FORMAT} state of version {self.STATE_VERSION}")

    def _read_state(self, state: Dict[str, object], read: Callable[[Dict[str, object]], tuple]) -> tuple:
        """``read(state)`` after the format check, a malformed state reported as :class:`StateError`.

        ``read`` parses the state without changing the controller, so that a
        state rejected half-way leaves it as it was.
        """
        try:
            self._check_format(state)
            return read(state)
        except StateError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise StateError(f"malformed controller state: {exc!r}") from exc

    def _read_held(self, state: Dict[str, object], n: int) -> tuple:
        """``(inputs, time, fresh)`` of a state (:meth:`_read_inputs`), for :meth:`_restore_held`."""
        return self._read_inputs(state, n), float(state["time"]), bool(state["fresh"])

    @staticmethod
    def _read_reference(sample_in: Dict[str, object], state: Dict[str, object], n: int) -> Vec:
        """The sample's reference ``q_d``, (n,), of a state's ``sample``.

        States written before ``q_d`` was sampled lack it: it is then the held
        external reference, or ``e + q`` of the held inputs (within an ulp of
        what was sampled), or zeros when nothing was sampled yet.
        """
        if "q_d" in sample_in:
            return float_vector(sample_in["q_d"], n, "sample 'q_d'")
        inputs = state["inputs"]
        if inputs is None:
            return (0.0,) * n
        if inputs["ref"] is not None:
            return float_vector(inputs["ref"][0], n, "ref")
        q = float_vector(inputs["q"], n, "q")
        e = float_vector(sample_in["e"], n, "sample 'e'")
        return tuple([a + b for a, b in zip(e, q)])

    def _restore_held(self, sample: Dict[str, object], inputs, time: float, fresh: bool) -> None:
        """Take a parsed state's sample, held inputs, time and freshness."""
        self._sample, self._inputs, self._time, self._fresh = sample, inputs, time, fresh

    @staticmethod
    def _read_inputs(state: Dict[str, object], n: int):
        """The held inputs of a state as ``n``-tuples, or None.

        Raises :class:`StateError` for a wrong length (KeyError, TypeError or
        ValueError for the caller to report as a malformed state).
        """
        inputs = state["inputs"]
        if inputs is None:
            return None
        ref = inputs["ref"]
        return (float_vector(inputs["q"], n, "q"), float_vector(inputs["dq"], n, "dq"),
                float_vector(inputs["qf"], n, "qf"), float_vector(inputs["dqf"], n, "dqf"),
                None if ref is None else tuple(float_vector(x, n, "ref") for x in ref))

    def to_bytes(self) -> bytes:
        """:meth:`get_state` as UTF-8 JSON; floats are written with ``repr``, so exact."""
        return json.dumps(self.get_state(), sort_keys=True, separators=(",", ":")).encode("utf-8")

    def from_bytes(self, data: bytes):
        """Restore in place from :meth:`to_bytes` output; returns self.

        ``type(controller)().from_bytes(data)`` builds a new controller.
        """
        try:
            state = json.loads(bytes(data).decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise StateError(f"not a serialised controller state: {exc}") from exc
        self.set_state(state)
        return self
