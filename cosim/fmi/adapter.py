"""The FMI side of every FMU of the project, written once.

Each FMU is a thin subclass of :class:`FmuAdapter`: it declares its variables
as a table of :class:`Variable` and implements four hooks (``build``,
``compute_outputs``, ``advance``, ``model_state``/``restore_model_state``)
on top of a plain-Python model. This class provides what pythonfmu leaves to
each model and users trip over:

* the FMI 2.0 call sequence is enforced (setup, initialization, stepping,
  termination); a call out of order is rejected;
* bad input never raises into pythonfmu (which would turn any exception into
  fmi2Fatal): it is logged as an error naming the variable and value, the call
  is not applied, and the FMU's front binary returns fmi2Error for that call;
* ``doStep`` rejects a non-finite or non-positive step size with a precise
  message, and a communication point that is not the FMU's current time;
* FMU state save/restore covers everything (model state, inputs, parameters,
  the call-sequence state, time), and serialisation is bit-exact;
* outputs with direct feedthrough are computed lazily, from the inputs set at
  the communication point, the first time they are read or stepped with;
* in Initialization Mode, reading an output computes it from the parameters
  and inputs set so far: the model is built for the read (and built again
  after a parameter changed), so a host that exchanges values during
  initialization sees real outputs; ``exitInitializationMode`` still builds
  the model afresh from the final parameters;
* inside the project's front binary, the Real values are shared with it (the
  "value window" of ``fmu_proxy.c``), so that setting plain inputs and
  getting up-to-date outputs while stepping cost no call into Python.

This module imports only the standard library and pythonfmu, because it runs
inside FMI hosts whose Python has nothing else installed.
"""
from __future__ import annotations

import ctypes
import json
import math
import os
import struct
import sys
from typing import Any, Dict, List, Optional, Sequence, Tuple

from pythonfmu import Fmi2Slave
from pythonfmu.enums import Fmi2Causality, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, String

# Call-sequence states of FMI 2.0 Co-Simulation (section 4.2.4 of the standard).
INSTANTIATED, INITIALIZATION, STEPPING, TERMINATED = "instantiated", "initializationMode", "stepComplete", "terminated"

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}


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
    "1": {},
}


class AdapterError(ValueError):
    """A call the FMU rejects; its message is what the host's log shows."""


# The value window shared with the front binary (cosim/fmi/native/fmu_proxy.c):
# control words and per-variable flags, as the C side numbers them.
_WIN_ON, _WIN_INPUTS_PENDING, _WIN_OUTPUTS_VALID = 0, 1, 2
_FAST_SET, _FAST_GET = 1, 2


def _runs(indices: Sequence[int]) -> List[tuple]:
    """Maximal ``(start, stop)`` ranges of consecutive sorted indices."""
    runs: List[list] = []
    for i in sorted(indices):
        if runs and runs[-1][1] == i:
            runs[-1][1] = i + 1
        else:
            runs.append([i, i + 1])
    return [tuple(r) for r in runs]


class _Window:
    """The Real inputs and outputs this instance shares with its front binary.

    While ``control[ON]`` is set (the FMU is stepping), the front binary
    serves fmi2SetReal of plain inputs with finite values by writing
    ``values`` and raising ``control[INPUTS_PENDING]``, and fmi2GetReal of
    outputs from ``values`` while ``control[OUTPUTS_VALID]`` is set. The
    adapter takes pending inputs in before every call it handles and, after
    it, publishes its inputs and up-to-date outputs, so both sides always
    agree. The memory belongs to this object; the front binary forgets it
    before the object can go (fmi2Reset, fmi2FreeInstance).
    """

    def __init__(self, adapter: "FmuAdapter"):
        n = len(adapter._vars)
        real_outputs = [vr for vr in adapter._outputs if adapter._vars[vr].type == "Real"]
        flags = [0] * n
        for vr in adapter._plain_inputs["Real"]:
            flags[vr] |= _FAST_SET
        for vr in real_outputs:
            flags[vr] |= _FAST_GET
        self.values = (ctypes.c_double * n)()
        self.flags = (ctypes.c_ubyte * n)(*flags)
        self.control = (ctypes.c_int * 3)()
        # (byte offset, packer) per run of consecutive value references:
        # struct moves a run in one call, ctypes slices convert item by item
        self.input_runs = [(8 * a, struct.Struct(f"={b - a}d"), a, b)
                           for a, b in _runs(adapter._plain_inputs["Real"])]
        self.output_runs = [(8 * a, struct.Struct(f"={b - a}d"), a, b) for a, b in _runs(real_outputs)]

    @classmethod
    def attach(cls, adapter: "FmuAdapter") -> Optional["_Window"]:
        """Share a new window with the front binary; None if there is none.

        Only works during the front binary's fmi2Instantiate or fmi2Reset of
        this instance (it knows which instance is calling); everywhere else
        (the FMU class used directly, another host binary) the adapter works
        as before, every call in Python.
        """
        resources = adapter.resources
        if not resources or not sys.platform.startswith("linux"):
            return None
        library = os.path.join(os.path.dirname(os.path.normpath(resources)), "binaries", "linux64",
                               type(adapter).__name__ + ".so")
        if not os.path.isfile(library):
            return None
        try:
            # NOLOAD: only the binary that is calling us, never a fresh load
            # of a file that merely sits there
            attach = ctypes.CDLL(library, mode=os.RTLD_NOLOAD | os.RTLD_NOW).flexcosim_window_attach
        except (OSError, AttributeError):
            return None
        attach.restype = ctypes.c_int
        attach.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
        window = cls(adapter)
        if not attach(ctypes.addressof(window.values), ctypes.addressof(window.flags),
                      ctypes.addressof(window.control), len(window.values), int(adapter._feedthrough)):
            return None
        window.library = library
        return window

    def share_calls(self, adapter: "FmuAdapter") -> bool:
        """Give the front binary the functions it calls itself, past pythonfmu's C++; False if it takes none.

        ``step`` serves fmi2DoStep (the adapter's own ``do_step``, its status
        as pythonfmu would make it: fmi2OK, or fmi2Discard turned fmi2Error by
        the error it logged); ``refresh`` makes the window's outputs current
        for an fmi2GetReal of outputs that the window then serves (what a get
        of any of them computes). Only during the front binary's
        fmi2Instantiate or fmi2Reset, as :meth:`attach`.
        """
        do_step, get_real = adapter.do_step, adapter.get_real
        outputs = [vr for vr in adapter._outputs if adapter._vars[vr].type == "Real"]

        def step(current_time, step_size):
            return 0 if do_step(current_time, step_size) else 2

        def refresh():
            get_real(outputs)  # inputs taken in, outputs computed and published to the window
            return 0
        return share_direct_calls(self, self.library, ("flexcosim_window_direct", "flexcosim_window_log"),
                                  adapter.log_queue, step, refresh)


def share_direct_calls(owner, library: str, names: Tuple[str, str], queue: list, step, refresh) -> bool:
    """Hand the front binary ``library`` the two functions it calls itself; False if it takes none.

    Parameters
    ----------
    owner : object
        Keeps the functions alive (the front binary borrows them), as ``owner.direct``.
    library : str
        The front binary's file; it must be loaded already (the one calling us).
    names : (str, str)
        Its registration and log functions (``flexcosim_window_direct`` and
        ``flexcosim_window_log``, or the FMI 3.0 ones).
    queue : list
        pythonfmu's log queue of the instance: what a call logged goes to the
        front binary at its end, as pythonfmu passes a call's messages on.
    step, refresh : callable
        ``step(t, h)`` and ``refresh()``, each returning an FMI status.
    """
    try:
        lib = ctypes.CDLL(library, mode=os.RTLD_NOLOAD | os.RTLD_NOW)
        register, log = getattr(lib, names[0]), getattr(lib, names[1])
    except (OSError, AttributeError):
        return False
    register.restype, register.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.py_object]
    log.restype = None
    log.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p]
    handle = [None]

    def pass_on():
        for m in queue:
            log(handle[0], int(m.status), (m.category or "").encode("utf-8", "replace"),
                str(m.msg).encode("utf-8", "replace"))
        queue.clear()

    def direct_step(current_time, step_size):
        status = step(current_time, step_size)
        if queue:
            pass_on()
        return status

    def direct_refresh():
        status = refresh()
        if queue:
            pass_on()
        return status
    owner.direct = (direct_step, direct_refresh)
    handle[0] = register(direct_step, direct_refresh)
    return handle[0] is not None


def _guarded(default=None):
    """Run an FMI entry point so that no exception escapes into pythonfmu.

    pythonfmu's binary turns any Python exception into fmi2Fatal; instead the
    message is logged with fmi2Error status (the front binary then returns
    fmi2Error) and the call returns ``default``, leaving the FMU unchanged.
    """
    def wrap(method):
        name = method.__name__

        def guarded(self, *args):
            window = self._window
            try:
                if window is not None and window.control[_WIN_INPUTS_PENDING]:
                    self._take_window_inputs()
                return method(self, *args)
            except AdapterError as exc:
                self.log(f"{name}: {exc}", Fmi2Status.error)
            except Exception as exc:  # a bug must still not take the host down
                self.log(f"{name}: internal error {type(exc).__name__}: {exc}", Fmi2Status.error)
            finally:
                if window is not None:
                    self._publish_window()
            return default(self, *args) if callable(default) else default
        guarded.__name__ = name
        guarded.__doc__ = method.__doc__
        return guarded
    return wrap


def _zeros_like(self, vrs, *rest):
    return [0.0] * len(vrs)


class FmuAdapter(Fmi2Slave):
    """Base class of the project's FMUs (see the module docstring).

    Subclasses set ``VARIABLES`` (a sequence of :class:`Variable`),
    ``DESCRIPTION`` and implement the hooks below.
    """

    VARIABLES: Sequence[Variable] = ()
    DESCRIPTION = ""
    #: Largest mismatch [s], relative to max(1, |t|), accepted between the
    #: communication point a master passes and the FMU's own time.
    TIME_TOLERANCE = 1e-9
    #: Largest communication step [s] accepted. A model's work grows with the
    #: step (the plant takes h / internal_step Runge-Kutta sub-steps), so without a
    #: bound a step of 1e6 s held the host for hours and 1e300 s for ever;
    #: a larger step is refused with fmi2Error like any other bad step size.
    MAX_STEP_SIZE = 100.0
    #: Whether :meth:`advance` leaves the value table alone (it only moves the
    #: model). Then, for an FMU with feedthrough (whose outputs wait for the
    #: next inputs, so nothing else writes the table in doStep), a step need not
    #: copy the table to be able to undo itself.
    ADVANCE_KEEPS_VALUES = False

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.description = self.DESCRIPTION
        self.author = "flexjoint-cosim"
        self.license = "MIT"
        self._vars = list(self.VARIABLES)
        self._values: List[Any] = [v.start for v in self._vars]
        self._index = {v.name: i for i, v in enumerate(self._vars)}
        self._outputs = [i for i, v in enumerate(self._vars) if v.causality == "output"]
        self._output_set = frozenset(self._outputs)
        self._real_output_runs = _runs([i for i in self._outputs if self._vars[i].type == "Real"])
        self._feedthrough = any(v.depends for v in self._vars if v.causality == "output")
        # Per type: the value references a get may read and those a set may
        # write with no check beyond finiteness (inputs without a range), so
        # the per-step calls skip the per-variable checks below.
        self._gettable = {kind: frozenset(i for i, v in enumerate(self._vars) if v.type == kind)
                          for kind in _TYPES}
        self._plain_inputs = {kind: frozenset(i for i, v in enumerate(self._vars)
                                              if v.type == kind and v.causality == "input"
                                              and v.min is None and v.max is None)
                              for kind in _TYPES}
        for i, var in enumerate(self._vars):
            cls = _TYPES[var.type]
            self.register_variable(cls(
                var.name,
                causality=getattr(Fmi2Causality, var.causality),
                variability=getattr(Fmi2Variability, var.variability),
                description=var.description or None,
                getter=(lambda i=i: self._values[i]),
                setter=(lambda value, i=i: self._values.__setitem__(i, value)),
            ), nested=False)
        self._state = INSTANTIATED
        self._time = 0.0
        self._dirty = True
        # Whether build() has made the model. fmi2Terminate is accepted in
        # initialization mode, so TERMINATED does not imply a model exists.
        self._built = False
        # Whether the model serving reads in Initialization Mode must be built
        # (again): none exists yet, or a parameter or the FMU state changed since.
        self._init_model_stale = True
        self._window = None
        self._window = _Window.attach(self)
        if self._window is not None:
            self._window.share_calls(self)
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
        try:
            self.build()
        except ValueError as exc:
            raise AdapterError(str(exc)) from None
        self.restore_model_state(checkpoint)

    # ------------------------------------------------------------ helpers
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
        window.control[_WIN_INPUTS_PENDING] = 0
        vals, shared = self._values, window.values
        for offset, packer, a, b in window.input_runs:
            vals[a:b] = packer.unpack_from(shared, offset)
        self._dirty = self._dirty or self._feedthrough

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
        control[_WIN_OUTPUTS_VALID] = valid
        control[_WIN_ON] = stepping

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
            try:
                self.build()
            except (ValueError, TypeError) as exc:
                raise AdapterError(str(exc)) from None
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
        try:
            self.build()
        except (ValueError, TypeError) as exc:
            raise AdapterError(str(exc)) from None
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
        except Exception:
            # a failed step leaves the FMU where it was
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

    @_guarded(default=_zeros_like)
    def get_real(self, vrs):
        return self._get(vrs, "Real")

    @_guarded(default=lambda self, vrs: [0] * len(vrs))
    def get_integer(self, vrs):
        return self._get(vrs, "Integer")

    @_guarded(default=lambda self, vrs: [False] * len(vrs))
    def get_boolean(self, vrs):
        return self._get(vrs, "Boolean")

    @_guarded(default=lambda self, vrs: [""] * len(vrs))
    def get_string(self, vrs):
        return self._get(vrs, "String")

    @_guarded()
    def set_real(self, vrs, values):
        self._set(vrs, [float(v) for v in values], "Real")

    @_guarded()
    def set_integer(self, vrs, values):
        self._set(vrs, [int(v) for v in values], "Integer")

    @_guarded()
    def set_boolean(self, vrs, values):
        self._set(vrs, [bool(v) for v in values], "Boolean")

    @_guarded()
    def set_string(self, vrs, values):
        self._set(vrs, [str(v) for v in values], "String")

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
            try:
                self.build()
            except ValueError as exc:
                raise AdapterError(str(exc)) from None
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
