"""The model core of every FMU of the project, for both FMI versions, written once.

Each FMU's model is a thin subclass of :class:`FmuAdapter`: it declares its
variables as a table of :class:`Variable` and implements the hooks
(``build``, ``compute_outputs``, ``advance``, ``model_state`` /
``restore_model_state``, optionally ``on_tunable_change`` and
``step_checkpoint`` / ``step_rollback``) on top of a plain-Python model. This
class provides what pythonfmu and pythonfmu3 leave to each model and users
trip over:

* the Co-Simulation call sequence is enforced (setup, initialization,
  stepping, termination: section 4.2.4 of FMI 2.0, the same states in FMI
  3.0); a call out of order is rejected;
* bad input never raises into the FMI layer (pythonfmu turns any exception
  into fmi2Fatal): it is logged as an error naming the variable and value,
  the call is not applied, and the FMU's front binary returns an error
  status for that call;
* ``do_step`` rejects a non-finite or non-positive step size with a precise
  message, and a communication point that is not the FMU's current time;
* FMU state save/restore covers everything (model state, inputs, parameters,
  the call-sequence state, time), and serialisation is bit-exact;
* outputs with direct feedthrough are computed lazily, from the inputs set at
  the communication point, the first time they are read or stepped with;
* in Initialization Mode, reading an output computes it from the parameters
  and inputs set so far: the model is built for the read (and built again
  after a parameter changed), so a host that exchanges values during
  initialization sees real outputs; ``exit_initialization_mode`` still
  builds the model afresh from the final parameters;
* inside the project's front binary, the Real values are shared with it
  (the value window, :mod:`cosim.fmi.window`), so that setting plain inputs
  and getting up-to-date outputs while stepping cost no call into Python.

The core speaks the FMI 2.0 vocabulary of scalars of four type groups
(``Real``, ``Integer``, ``Boolean``, ``String``: :data:`cosim.fmi.naming.TYPE_GROUP`)
and FMI 2.0's entry-point names (``get_real``, ``do_step``, ...), with no
FMI library behind it: :mod:`cosim.fmi.fmi2` makes it a pythonfmu
``Fmi2Slave``, :mod:`cosim.fmi.fmi3` puts the FMI 3.0 interface of
pythonfmu3 in front of it; used directly (tests, the cross-check reference
runs) it is a plain object.

This module imports only the standard library, because it runs inside FMI
hosts whose Python has nothing else installed.
"""
from __future__ import annotations

import _thread
import enum
import json
import math
import os
import struct
import sys
import threading
from typing import Any, Dict, List, Optional, Sequence

from .window import INPUTS_PENDING, ON, OUTPUTS_VALID, runs

# Call-sequence states of Co-Simulation (section 4.2.4 of FMI 2.0).
INSTANTIATED, INITIALIZATION, STEPPING, TERMINATED = "instantiated", "initializationMode", "stepComplete", "terminated"

#: The type groups of the table's scalars.
TYPES = ("Real", "Integer", "Boolean", "String")


class Status(enum.IntEnum):
    """The status of a logged message: FMI 2.0's and FMI 3.0's (same numbers)."""

    ok = 0
    warning = 1
    discard = 2
    error = 3
    fatal = 4


class LogMessage:
    """One logged message, as both FMI layers' binaries read it (``status``, ``category``, ``msg``)."""

    __slots__ = ("status", "category", "msg")

    def __init__(self, status: Status, category: str, msg: str):
        self.status, self.category, self.msg = status, category, msg

    def __repr__(self) -> str:
        return f"LogMessage({self.status!r}, {self.category!r}, {self.msg!r})"


# The log categories of the FMI 2.0 FMUs (pythonfmu's): a status's own, or logAll.
_CATEGORIES = frozenset(("logStatusWarning", "logStatusDiscard", "logStatusError", "logStatusFatal"))


class Variable:
    """One scalar variable of an FMU.

    Parameters
    ----------
    name : str
        FMI structured name, e.g. ``"q[1]"``.
    causality : {"parameter", "input", "output", "local"}
    start : float, int, bool or str
        Start value (also the value after fmi2Reset).
    unit : str, optional
        Unit name from :data:`UNITS` (Reals only).
    description : str
    variability : {"fixed", "tunable", "continuous", "discrete"}, optional
        Defaults: ``fixed`` for parameters, ``continuous`` for Reals, else ``discrete``.
    min, max : float, optional
        Declared range; a value outside it is rejected.
    strict_min : bool
        ``min`` is exclusive (masses, stiffness, inertia must be > 0); the
        modelDescription carries ``min`` and the check is strict.
    depends : sequence of str or None
        For outputs: names of the inputs with direct feedthrough; ``()`` for none.
    init_depends : sequence of str, optional
        For outputs: names of the inputs and parameters the output's value in
        Initialization Mode depends on (ModelStructure/InitialUnknowns); ``()``
        for none. None (the default) declares nothing, which FMI 2.0 reads as
        "depends on every input and parameter".
    type : {"Real", "Integer", "Boolean", "String"}
    """

    def __init__(self, name, causality, start, unit=None, description="", variability=None,
                 min=None, max=None, strict_min=False, depends=(), type="Real", init_depends=None):
        self.name, self.causality, self.start, self.unit = name, causality, start, unit
        self.description, self.min, self.max, self.strict_min = description, min, max, strict_min
        self.depends = tuple(depends)
        # one entry per known, in first-mention order (the laws' helpers repeat shared ones)
        self.init_depends = None if init_depends is None else tuple(dict.fromkeys(init_depends))
        self.type = type
        if variability is None:
            variability = "fixed" if causality == "parameter" else ("continuous" if type == "Real" else "discrete")
        self.variability = variability

    def check(self, value) -> Optional[str]:
        """Why ``value`` is not acceptable for this variable, or None."""
        if self.type == "Real":
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                return f"{self.name} = {value!r} is not a finite number"
            if self.min is not None and (value <= self.min if self.strict_min else value < self.min):
                return f"{self.name} = {value!r} must be {'>' if self.strict_min else '>='} {self.min!r}"
            if self.max is not None and value > self.max:
                return f"{self.name} = {value!r} must be <= {self.max!r}"
        elif self.type == "Integer":
            if self.min is not None and value < self.min:
                return f"{self.name} = {value!r} must be >= {self.min!r}"
            if self.max is not None and value > self.max:
                return f"{self.name} = {value!r} must be <= {self.max!r}"
        return None


#: SI unit definitions used by the project's FMUs: name -> base-unit exponents.
UNITS = {
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "s": {"s": 1},
    "1/s": {"s": -1},
    "m": {"m": 1},
    "kg": {"kg": 1},
    "kg.m": {"kg": 1, "m": 1},
    "m/s2": {"m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "N.m.s": {"kg": 1, "m": 2, "s": -1},
    "kg.m2": {"kg": 1, "m": 2},
    "s/rad": {"s": 1, "rad": -1},
    "rad/(N.m.s)": {"rad": 1, "kg": -1, "m": -2, "s": 1},
    "1": {},
}


class AdapterError(ValueError):
    """A call the FMU rejects; its message is what the host's log shows."""


class _InterruptRelay:
    """Hands a KeyboardInterrupt raised inside the FMU's Python code back to a host written in Python.

    A Python host (fmpy's ``simulate_fmu``, a user's script) that keeps Python's
    default SIGINT handler gets its ``KeyboardInterrupt`` wherever the main thread
    runs Python, most often in the FMU's model code. There the FMU's binary would
    turn it into an error status, and the host would report a failing FMU
    instead of stopping. The entry points catch it instead and finish the call
    (:func:`_guarded`); :meth:`owe` raises it again as soon as the first frame
    of the host's own code runs: a profile function of the main thread waits
    for it, requests the interrupt and removes itself, so the host's code is
    where Python raises it. Raising it from inside the FMU would only land in
    the FMU again.
    """

    def __init__(self):
        self._lock = threading.Lock()
        self._previous = None
        self._owed = False
        # the frames of the FMU: its bundle (this file is BUNDLE/cosim/fmi/adapter.py) and the FMI
        # library's Python side
        self._root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))) + os.sep

    def _inside(self, frame) -> bool:
        name = frame.f_code.co_filename
        return name.startswith(self._root) or "pythonfmu" in name

    def owe(self, frame) -> bool:
        """Owe the host an interrupt caught in ``frame`` (inside the FMU, main thread); False when there is no
        host to owe it to (no Python frame below the FMU's, or another thread) or one is owed already."""
        host = frame
        while host is not None and self._inside(host):
            host = host.f_back
        with self._lock:
            if host is None or self._owed or threading.current_thread() is not threading.main_thread():
                return False
            self._owed = True
        self._previous = sys.getprofile()
        sys.setprofile(self._watch)
        return True

    def _watch(self, frame, event, arg) -> None:
        if self._previous is not None:
            self._previous(frame, event, arg)
        if self._inside(frame):
            return
        # the host's code runs again: the call into the FMU has returned
        sys.setprofile(self._previous)
        self._previous = None
        with self._lock:
            self._owed = False
        _thread.interrupt_main()


_RELAY = _InterruptRelay()


def _interrupted(name: str, model) -> None:
    """A KeyboardInterrupt was caught in the entry point ``name`` of ``model`` (inside an FMU): owe it to the
    host, or refuse the call.

    The call is then run again from its start (every entry point leaves the FMU
    as it was when it stops half-way: a step is rolled back). Without a host
    written in Python to hand it to, or for a second interrupt before the first
    reached the host, the call fails instead, as an interrupted call always did,
    so that an FMU that does not return can still be stopped.
    """
    if not _RELAY.owe(sys._getframe(1)):
        raise AdapterError("interrupted")
    model.log(f"{name}: interrupted; the call is completed and the interrupt handed to the host")


def _guarded(default=None):
    """Run an entry point so that no exception escapes into the FMI layer's binary.

    pythonfmu's binary turns any Python exception into fmi2Fatal; instead the
    message is logged with error status (the front binary then returns
    an error status for the call) and the call returns ``default``, leaving
    the FMU unchanged. A ``KeyboardInterrupt`` (the Ctrl-C of a host written in
    Python) is no failure of the FMU: the call is run again to its end and the
    interrupt handed to the host (:class:`_InterruptRelay`).
    """
    def wrap(method):
        name = method.__name__

        def guarded(self, *args):
            window = self._window
            try:
                while True:
                    try:
                        if window is not None and window.control[INPUTS_PENDING]:
                            self._take_window_inputs()
                        return method(self, *args)
                    except KeyboardInterrupt:
                        if self.resources is None:
                            raise  # the model used directly, no FMI binary in between
                        # the host's, not the FMU's failure: see _InterruptRelay
                        _interrupted(name, self)
            except AdapterError as exc:
                self.log(f"{name}: {exc}", Status.error)
            except Exception as exc:  # a bug must still not take the host down
                self.log(f"{name}: internal error {type(exc).__name__}: {exc}", Status.error)
            finally:
                while window is not None:
                    try:
                        self._publish_window()
                        break
                    except KeyboardInterrupt:
                        if self.resources is None:
                            raise
                        _interrupted(name, self)
            return default(self, *args) if callable(default) else default
        guarded.__name__ = name
        guarded.__doc__ = method.__doc__
        return guarded
    return wrap


def _accessors(kind: str, zero, convert):
    """The get and set entry points of the type group ``kind`` (``get_real``, ``set_real``, ...).

    A rejected get returns ``zero`` for every value reference asked for; a
    set converts the values with ``convert`` first (a host's ctypes numbers,
    numpy scalars).
    """
    def get(self, vrs):
        return self._get(vrs, kind)

    def put(self, vrs, values):
        self._set(vrs, [convert(v) for v in values], kind)
    get.__name__, put.__name__ = f"get_{kind.lower()}", f"set_{kind.lower()}"
    return _guarded(default=lambda self, vrs: [zero] * len(vrs))(get), _guarded()(put)


class FmuAdapter:
    """Base class of the project's models (see the module docstring).

    Subclasses set ``VARIABLES`` (a sequence of :class:`Variable`),
    ``DESCRIPTION`` and implement the hooks below.

    Parameters
    ----------
    instance_name : str
        The instance's name (the FMI layers pass the host's).
    resources : str, optional
        The FMU's resources folder (the URDF of a robot's FMUs); None outside an FMU.
    visible : bool
        Whether the host asked for interaction (ignored).
    """

    VARIABLES: Sequence[Variable] = ()
    DESCRIPTION = ""
    #: Who the modelDescription names as the FMU's author, and its licence.
    AUTHOR, LICENSE = "flexjoint-cosim", "MIT"
    #: Largest mismatch [s], relative to max(1, |t|), accepted between the
    #: communication point a master passes and the FMU's own time.
    TIME_TOLERANCE = 1e-9
    #: Largest communication step [s] accepted. A model's work grows with the
    #: step (the plant takes h / internal_step Runge-Kutta sub-steps), so without a
    #: bound a step of 1e6 s held the host for hours and 1e300 s for ever;
    #: a larger step is refused with an error status like any other bad step size.
    MAX_STEP_SIZE = 100.0
    #: Whether :meth:`advance` leaves the value table alone (it only moves the
    #: model). Then, for an FMU with feedthrough (whose outputs wait for the
    #: next inputs, so nothing else writes the table in doStep), a step need not
    #: copy the table to be able to undo itself.
    ADVANCE_KEEPS_VALUES = False

    def __init__(self, **kwargs):
        self.instance_name = kwargs["instance_name"]
        self.resources = kwargs.get("resources", None)
        self.visible = kwargs.get("visible", False)
        #: What the calls logged, oldest first; the FMI layer passes it on and empties it.
        self.log_queue: List[LogMessage] = []
        self._vars = list(self.VARIABLES)
        self._values: List[Any] = [v.start for v in self._vars]
        self._index = {v.name: i for i, v in enumerate(self._vars)}
        self._outputs = [i for i, v in enumerate(self._vars) if v.causality == "output"]
        self._output_set = frozenset(self._outputs)
        self._real_output_runs = runs([i for i in self._outputs if self._vars[i].type == "Real"])
        self._feedthrough = any(v.depends for v in self._vars if v.causality == "output")
        # Per type: the value references a get may read and those a set may
        # write with no check beyond finiteness (inputs without a range), so
        # the per-step calls skip the per-variable checks below.
        self._gettable = {kind: frozenset(i for i, v in enumerate(self._vars) if v.type == kind)
                          for kind in TYPES}
        self._plain_inputs = {kind: frozenset(i for i, v in enumerate(self._vars)
                                              if v.type == kind and v.causality == "input"
                                              and v.min is None and v.max is None)
                              for kind in TYPES}
        self._state = INSTANTIATED
        self._time = 0.0
        self._dirty = True
        # Whether build() has made the model. fmi2Terminate is accepted in
        # initialization mode, so TERMINATED does not imply a model exists.
        self._built = False
        # Whether the model serving reads in Initialization Mode must be built
        # (again): none exists yet, or a parameter or the FMU state changed since.
        self._init_model_stale = True
        #: The value window (:class:`cosim.fmi.window.Window`) the FMI layer
        #: attached to its front binary; None: every call is served in Python.
        self._window = None
        self._inputs_changed = True

    # -------------------------------------------------------------- hooks
    def build(self) -> None:
        """Create the model from the parameter values; raise ValueError if they are bad."""
        raise NotImplementedError

    def compute_outputs(self) -> None:
        """Write the outputs for the current state and inputs into the value table."""
        raise NotImplementedError

    def advance(self, t: float, h: float) -> None:
        """Advance the model over ``[t, t + h]`` with the inputs held."""
        raise NotImplementedError

    def model_state(self) -> Dict[str, Any]:
        """A JSON-able snapshot of everything the model holds beyond the value table."""
        raise NotImplementedError

    def restore_model_state(self, state: Dict[str, Any]) -> None:
        raise NotImplementedError

    def on_tunable_change(self) -> None:
        """Called when a tunable parameter changed while stepping."""

    def step_checkpoint(self) -> Any:
        """What a failed ``doStep`` is rolled back to (default: :meth:`model_state`).

        Taken before every step, so a model whose exported state is costly
        (lists for JSON) overrides this pair with a cheap in-memory copy.
        """
        return self.model_state()

    def step_rollback(self, checkpoint: Any) -> None:
        """Return the model to ``checkpoint`` (default: rebuild, then restore)."""
        self._build_model(ValueError)
        self.restore_model_state(checkpoint)

    # ------------------------------------------------------------ helpers
    def log(self, msg: str, status: Status = Status.ok, category: Optional[str] = None) -> None:
        """Queue a message for the host's logger (category: the status's, as pythonfmu names it)."""
        if category is None:
            category = f"logStatus{Status(status).name.capitalize()}"
            if category not in _CATEGORIES:
                category = "logAll"
        self.log_queue.append(LogMessage(status, category, msg))

    def value(self, name: str):
        return self._values[self._index[name]]

    def values(self, *names: str) -> List[Any]:
        return [self._values[self._index[n]] for n in names]

    def set_values(self, items: Dict[str, Any]) -> None:
        for name, value in items.items():
            self._values[self._index[name]] = value
        self._inputs_changed = True

    def _take_window_inputs(self) -> None:
        """Take in the inputs the front binary set in the window."""
        window = self._window
        vals, shared = self._values, window.values
        for offset, packer, a, b in window.input_runs:
            vals[a:b] = packer.unpack_from(shared, offset)
        self._dirty = self._dirty or self._feedthrough
        # taken only once all are in: a call interrupted half-way takes them again
        window.control[INPUTS_PENDING] = 0

    def _publish_window(self) -> None:
        """After a call: show the front binary the inputs and, if up to date, the outputs."""
        window = self._window
        control = window.control
        stepping = self._state == STEPPING
        valid = stepping and not (self._dirty and self._feedthrough)
        try:
            vals, shared = self._values, window.values
            if self._inputs_changed:
                for offset, packer, a, b in window.input_runs:
                    packer.pack_into(shared, offset, *vals[a:b])
                self._inputs_changed = False
            if valid:
                for offset, packer, a, b in window.output_runs:
                    packer.pack_into(shared, offset, *vals[a:b])
        except (TypeError, ValueError, struct.error):  # not a number: let Python serve it
            stepping = valid = False
            self._inputs_changed = True
        control[OUTPUTS_VALID] = valid
        control[ON] = stepping

    def _build_model(self, rejected=(ValueError, TypeError)) -> None:
        """:meth:`build`, a ``rejected`` exception (bad parameters) becoming an :class:`AdapterError`."""
        try:
            self.build()
        except rejected as exc:
            raise AdapterError(str(exc)) from None

    def _require(self, *states: str) -> None:
        if self._state not in states:
            raise AdapterError(f"not allowed in state {self._state} (allowed in: {', '.join(states)})")

    def _fresh_outputs(self) -> None:
        if self._dirty:
            self.compute_outputs()
            vals = self._values
            try:
                # NaN and Inf survive a sum, so one test covers every output;
                # only a suspect sum (or a finite overflow) is looked into
                total = 0.0
                for a, b in self._real_output_runs:
                    total += sum(vals[a:b])
                suspect = not math.isfinite(total)
            except TypeError:
                suspect = True
            if suspect:
                for i in self._outputs:
                    v = vals[i]
                    if isinstance(v, float) and not math.isfinite(v):
                        raise AdapterError(f"output {self._vars[i].name} = {v!r} at t = {self._time!r}: "
                                           "the model diverged")
            self._dirty = False

    def _initial_outputs(self) -> None:
        """Make the outputs those of the parameters and inputs set so far (Initialization Mode).

        The model is built here only to answer reads; exitInitializationMode
        builds its own, so nothing of this one outlives the mode. A build
        that fails leaves the model stale, so every later read fails the
        same way until the parameter is corrected.
        """
        if self._init_model_stale:
            self._build_model()
            self._init_model_stale = False
            self._dirty = True
        self._fresh_outputs()

    # ------------------------------------------------------- FMI entry points
    @_guarded()
    def setup_experiment(self, start_time: float, stop_time: Optional[float] = None,
                         tolerance: Optional[float] = None):
        self._require(INSTANTIATED)
        if not math.isfinite(start_time):
            raise AdapterError(f"startTime = {start_time!r} is not finite")
        self._time = float(start_time)

    @_guarded()
    def enter_initialization_mode(self):
        self._require(INSTANTIATED)
        self._state = INITIALIZATION

    @_guarded()
    def exit_initialization_mode(self):
        self._require(INITIALIZATION)
        self._build_model()
        self._built = True
        self._dirty = True
        self._fresh_outputs()
        self._state = STEPPING

    @_guarded(default=False)
    def do_step(self, current_time: float, step_size: float) -> bool:
        self._require(STEPPING)
        if not (isinstance(step_size, float) and math.isfinite(step_size) and step_size > 0.0):
            raise AdapterError(f"communicationStepSize = {step_size!r} must be a finite number > 0")
        if step_size > self.MAX_STEP_SIZE:
            raise AdapterError(f"communicationStepSize = {step_size!r} exceeds the largest step this FMU "
                               f"accepts ({self.MAX_STEP_SIZE!r} s)")
        if not math.isfinite(current_time) or abs(current_time - self._time) > \
                self.TIME_TOLERANCE * max(1.0, abs(current_time)):
            raise AdapterError(f"currentCommunicationPoint = {current_time!r} but the FMU is at "
                               f"t = {self._time!r} (restore a saved FMU state to go back)")
        self._fresh_outputs()
        keep = self._feedthrough and self.ADVANCE_KEEPS_VALUES
        saved = (None if keep else list(self._values), self._time, self._dirty, self.step_checkpoint())
        try:
            self.advance(current_time, step_size)
            self._time = current_time + step_size
            self._dirty = True
            # Feedthrough outputs wait for the inputs of the next communication
            # point; computing them now from stale inputs would be wasted work.
            if not self._feedthrough:
                self._fresh_outputs()
        except BaseException:
            # a failed (or interrupted) step leaves the FMU where it was
            if saved[0] is not None:
                self._values = saved[0]
            self._time, self._dirty = saved[1], saved[2]
            self._inputs_changed = True
            self.step_rollback(saved[3])
            raise
        return True

    @_guarded()
    def terminate(self):
        self._require(STEPPING, INITIALIZATION)
        self._state = TERMINATED

    def _set(self, vrs, values, kind):
        self._require(INSTANTIATED, INITIALIZATION, STEPPING)
        if self._plain_inputs[kind].issuperset(vrs) and (kind != "Real" or all(map(math.isfinite, values))):
            vals = self._values
            for vr, value in zip(vrs, values):
                vals[vr] = value
            if len(vrs) and len(values):
                self._inputs_changed = True
                # outputs without feedthrough depend on the state only
                self._dirty = self._dirty or self._feedthrough
            return
        checked = []
        for vr, value in zip(vrs, values):
            if not 0 <= vr < len(self._vars):
                raise AdapterError(f"no variable with valueReference {vr}")
            var = self._vars[vr]
            if var.type != kind:
                raise AdapterError(f"{var.name} (valueReference {vr}) is a {var.type}, not a {kind}")
            if var.causality == "output" or var.causality == "local":
                raise AdapterError(f"{var.name} is an {var.causality} and cannot be set")
            if var.causality == "parameter" and var.variability == "fixed" and self._state == STEPPING:
                raise AdapterError(f"{var.name} is a fixed parameter: set it before exitInitializationMode")
            problem = var.check(value)
            if problem:
                raise AdapterError(problem)
            checked.append((vr, value))
        tunable_changed = False
        for vr, value in checked:
            self._values[vr] = value
            tunable_changed |= self._vars[vr].causality == "parameter"
        if checked:
            self._dirty = self._inputs_changed = True
        if tunable_changed and self._state != STEPPING:
            self._init_model_stale = True
        if tunable_changed and self._state == STEPPING:
            try:
                self.on_tunable_change()
            except ValueError as exc:
                raise AdapterError(str(exc)) from None

    def _get(self, vrs, kind):
        for vr in (() if self._gettable[kind].issuperset(vrs) else vrs):
            if not 0 <= vr < len(self._vars):
                raise AdapterError(f"no variable with valueReference {vr}")
            var = self._vars[vr]
            if var.type != kind:
                raise AdapterError(f"{var.name} (valueReference {vr}) is a {var.type}, not a {kind}")
        if self._state == STEPPING and self._feedthrough:
            self._fresh_outputs()
        elif self._state == INITIALIZATION and not self._output_set.isdisjoint(vrs):
            self._initial_outputs()
        vals = self._values
        return [vals[vr] for vr in vrs]

    # one pair per type group: get_real/set_real, ..., get_string/set_string
    get_real, set_real = _accessors("Real", 0.0, float)
    get_integer, set_integer = _accessors("Integer", 0, int)
    get_boolean, set_boolean = _accessors("Boolean", False, bool)
    get_string, set_string = _accessors("String", "", str)

    # ------------------------------------------------------------- FMU state
    def _snapshot(self) -> Dict[str, Any]:
        return {
            "values": list(self._values),
            "state": self._state,
            "time": self._time,
            "dirty": self._dirty,
            "model": self.model_state() if self._state in (STEPPING, TERMINATED) and self._built else None,
        }

    def _restore(self, snap: Dict[str, Any]) -> None:
        values = list(snap["values"])
        if len(values) != len(self._vars) or snap["state"] not in (INSTANTIATED, INITIALIZATION, STEPPING,
                                                                     TERMINATED):
            raise AdapterError("the FMU state does not belong to this model")
        self._values = values
        self._inputs_changed = True
        self._state = snap["state"]
        self._time = float(snap["time"])
        if snap["model"] is not None:
            self._build_model(ValueError)
            self.restore_model_state(snap["model"])
        self._built = snap["model"] is not None
        self._init_model_stale = True
        self._dirty = bool(snap["dirty"])

    @_guarded()
    def _get_fmu_state(self):
        # A deep copy through JSON: the host keeps this object while the model
        # goes on mutating its own lists.
        return json.loads(json.dumps({"fmu": type(self).__name__, **self._snapshot()}))

    @_guarded()
    def _set_fmu_state(self, state):
        if not isinstance(state, dict) or state.get("fmu") != type(self).__name__:
            raise AdapterError("the FMU state does not belong to this model")
        self._restore(json.loads(json.dumps(state)))

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        # json writes floats with repr(), the shortest string that parses back
        # to the same double, so serialisation is bit-exact.
        return json.dumps(state, allow_nan=True).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(data: bytes):
        # Static (pythonfmu calls it on the class), so it cannot log: garbage
        # becomes a marker that _set_fmu_state rejects with a message.
        try:
            return json.loads(bytes(data).decode("utf-8"))
        except (ValueError, UnicodeDecodeError) as exc:
            return {"fmu": None, "invalid": str(exc)}
