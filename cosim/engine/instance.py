"""One FMU instance as the master drives it, whatever its FMI version: the base class.

An :class:`Instance` extracts the FMU (or uses an extracted folder in place),
knows its variables, causalities and the inputs each output depends on
directly, loads and instantiates the library, resets it, and frees it
without raising. :class:`~cosim.engine.instance2.Instance2` (fmpy's
``FMU2Slave``) and :class:`~cosim.engine.instance3.Instance3` (``FMU3Slave``)
bind it to the C functions of their FMI version;
:func:`~cosim.engine.factory.open_instance` picks the class from the FMU's
``fmiVersion``.

The vocabulary is the same for both versions. Variables are scalars (an FMI
3.0 array ``q`` is seen as its elements ``q[1]``, ``q[2]``, see
:mod:`cosim.fmi.naming`), each of one type group (``Real``, ``Integer``,
``Boolean``, ``String``). An *operation* of the plan is ``get_real``,
``set_real``, ``get_integer``, ... (:func:`operation`) or ``do_step``;
:meth:`Instance.call` and :meth:`Instance.step_call` return the bound C
function of that operation with its prepared arguments, and
:meth:`Instance.c_name` the C function's name for messages.
"""
from __future__ import annotations

import collections
import ctypes
import difflib
import gc
import logging
import os
from pathlib import Path

from fmpy import read_model_description
from fmpy.fmi1 import FMICallException

from .errors import UnknownVariableError, UnsupportedFMUError
from .fmufile import acquire_extraction, label, one_line, release_extraction, why_not_runnable

logger = logging.getLogger(__name__)
#: the logger of the FMUs' own messages (the master's, where users look for them)
fmu_logger = logging.getLogger("cosim.engine.master")

#: the operations of a plan, by action and type group: ``get_real``, ``set_boolean``, ...
ACTIONS = ("get", "set")
DO_STEP = "do_step"


def operation(action: str, group: str) -> str:
    """The plan's name of reading (``action="get"``) or writing a batch of ``group``: ``get_real``."""
    return f"{action}_{group.lower()}"


def life_cycle_names(prefix: str, setup: str, state: str, deserialize: str) -> dict:
    """The C functions of the operations other than get and set, for messages: ``fmi2DoStep``, ...

    ``prefix`` is ``"fmi2"`` or ``"fmi3"``; ``setup`` the function that sets
    up the experiment; ``state`` and ``deserialize`` how the version spells
    ``FMUstate`` and ``DeSerialize``.
    """
    names = {DO_STEP: f"{prefix}DoStep", "setup_experiment": setup, "reset_library": f"{prefix}Reset",
             "enter_initialization_mode": f"{prefix}EnterInitializationMode",
             "exit_initialization_mode": f"{prefix}ExitInitializationMode",
             "serialize_state": f"{prefix}Serialize{state}", "deserialize_state": f"{prefix}{deserialize}{state}"}
    names.update({f"{action}_state": f"{prefix}{action.capitalize()}{state}" for action in ("get", "set", "free")})
    return names


def unconverted(function):
    """The library function ``function`` (a ctypes function) without argument types, returning an int.

    Called with ctypes values made once (arrays, pointers, ``c_void_p``,
    ``c_size_t``), it skips the check and conversion of every argument that
    ctypes makes at each call of a function with ``argtypes``.
    """
    raw = type(function)(ctypes.cast(function, ctypes.c_void_p).value)
    raw.restype = ctypes.c_int
    return raw


class Instance:
    """An FMU instance with its model description, library and state.

    ``state`` follows the FMI life cycle as far as the master needs it:
    ``"loaded"`` -> ``"instantiated"`` -> ``"initializing"`` ->
    ``"initialized"``, plus ``"error"``/``"fatal"`` after a failed call and
    ``"freed"``.

    Attributes
    ----------
    name, model_identifier : str
    md : fmpy ModelDescription
        As :func:`fmpy.read_model_description` read it.
    variables : dict
        Scalar name -> variable (``valueReference``, ``type`` as a type group,
        ``causality``, ``variability``, ``start``, ...).
    inputs, outputs : list of str
        Scalar names by causality, in model-description order.
    order : dict
        Scalar name -> its position in the model description.
    dependencies : dict
        Output name -> frozenset of the inputs it depends on directly.
    undeclared : set
        Outputs whose dependencies the FMU leaves undeclared.
    messages : deque of (status, text)
        The FMU's last log messages.

    Subclasses set ``fmi_version``, ``STATUS`` (status code -> name) and
    ``C_NAMES`` (operation -> C function), and provide ``_read``,
    ``load``, ``free``, ``reset_library``, :meth:`call` / :meth:`step_call`
    (the plan's prepared calls) and the life-cycle and state calls, which
    raise fmpy's ``FMICallException`` on a status worse than a warning:
    ``setup_experiment(start, stop)``, ``enter_initialization_mode()``,
    ``exit_initialization_mode()``, ``set_values(group, vrs, values)``,
    ``get_values(group, vrs)``, ``do_step(t, h)``, ``terminate()``,
    ``get_state()``, ``set_state(state)``, ``free_state(state)``,
    ``serialize_state(state)`` and ``deserialize_state(blob)``.
    """

    fmi_version = 0
    STATUS: dict = {}
    C_NAMES: dict = {}
    #: operation -> the method of fmpy's slave that does it (where only the spelling differs by version)
    SLAVE_METHODS: dict = {}

    def __init__(self, name: str, path: str | os.PathLike, validate: bool = True, logging_on: bool = True):
        self.name = name
        self.logging_on = logging_on
        self.path = Path(path)
        self.owned_dir: str | None = None
        self.slave = None
        self.state = "loaded"
        self.messages: collections.deque = collections.deque(maxlen=20)
        if self.path.is_dir():
            self.unzip_dir = str(self.path)
        else:
            # shared with the process's other instances of the file (see cosim.engine.fmufile)
            self.unzip_dir = acquire_extraction(self.path, name)
            self.owned_dir = self.unzip_dir
        try:
            self._read(validate)
            self._load_first()
        except BaseException:
            self.remove_files()
            raise

    def _load_first(self) -> None:
        """:meth:`load`, with an FMU that cannot run here said in one line naming the instance.

        What is missing (a binary, the Python code) is looked for before
        loading; fmpy's own load errors (a library that does not load, an
        instantiation that fails) become :class:`UnsupportedFMUError` too.
        """
        why = why_not_runnable(self.unzip_dir)
        if why is not None:
            raise UnsupportedFMUError(f"{label(self.path.name, self.name)}: {why}")
        cwd = os.getcwd()
        try:
            self.load()
        except Exception as exc:
            # fmpy changes into the binary's folder to load it and stays there when loading fails:
            # back, before that folder is removed with the extraction
            os.chdir(cwd)
            # fmpy raises OSError for a library that does not load and a bare Exception for a
            # failed instantiation; anything else is not about the FMU's files
            if not isinstance(exc, (OSError, FMICallException)) and type(exc) is not Exception:
                raise
            # the temporary folder says nothing to a user: paths inside the FMU instead
            text = one_line(exc).replace(f"{self.unzip_dir}{os.sep}", "")
            raise UnsupportedFMUError(f"{label(self.path.name, self.name)} cannot be loaded: {text}") from None

    def _read(self, validate: bool) -> None:
        raise NotImplementedError

    def _read_description(self, validate: bool) -> None:
        """``md`` and ``model_identifier``; the FMU must be a Co-Simulation FMU of this class's FMI version."""
        self.md = read_model_description(self.unzip_dir, validate=validate)
        if not str(self.md.fmiVersion).startswith(f"{self.fmi_version}.") or self.md.coSimulation is None:
            raise UnsupportedFMUError(f"instance '{self.name}': {self.path.name} is not an FMI "
                                      f"{self.fmi_version}.0 Co-Simulation FMU")
        self.model_identifier = self.md.coSimulation.modelIdentifier

    def load(self) -> None:
        raise NotImplementedError

    def free(self, terminate: bool = False) -> None:
        raise NotImplementedError

    def reset_library(self) -> None:
        """The FMI reset of the library; raises if it fails (:meth:`reset` recovers instead)."""
        raise NotImplementedError

    def _slave_call(self, op: str, *args):
        return getattr(self.slave, self.SLAVE_METHODS[op])(*args)

    def exit_initialization_mode(self) -> None:
        self.slave.exitInitializationMode()

    def do_step(self, t: float, h: float) -> None:
        self.slave.doStep(t, h)

    def terminate(self) -> None:
        self.slave.terminate()

    def get_state(self):
        """A copy of the FMU's state (``canGetAndSetFMUstate``)."""
        return self._slave_call("get_state")

    def set_state(self, state) -> None:
        self._slave_call("set_state", state)

    def free_state(self, state) -> None:
        self._slave_call("free_state", state)

    def serialize_state(self, state) -> bytes:
        """The state as bytes (``canSerializeFMUstate``)."""
        return self._slave_call("serialize_state", state)

    def deserialize_state(self, blob: bytes):
        return self._slave_call("deserialize_state", blob)

    def c_name(self, op: str) -> str:
        """The C function behind the operation ``op`` (``get_real``, ``do_step``, ...), for messages."""
        return self.C_NAMES.get(op, op)

    def status_name(self, status: int) -> str:
        """``fmi2Error`` / ``fmi3Error`` for status 3, and so on."""
        return self.STATUS.get(status, str(status))

    def log(self, status: int, text: str) -> None:
        """Keep a message of the FMU and pass it on (warnings and worse at WARNING level)."""
        self.messages.append((status, text))
        level = logging.WARNING if status >= 1 else logging.DEBUG
        fmu_logger.log(level, "[%s] %s: %s", self.name, self.status_name(status), text)

    def variable(self, var: str):
        """The model variable ``var``, with a helpful error if missing."""
        try:
            return self.variables[var]
        except KeyError:
            close = difflib.get_close_matches(var, self.variables, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise UnknownVariableError(
                f"unknown variable '{self.name}.{var}': instance '{self.name}' "
                f"({self.model_identifier}) has no variable '{var}'{hint}") from None

    def _dependencies(self, names_of) -> dict[str, frozenset[str]]:
        """Output name -> names of the inputs it depends on directly; sets :attr:`undeclared`.

        ``names_of(variable)`` is the list of scalar names of a model
        variable of ``md`` (one, or an array's elements).
        """
        all_inputs = frozenset(self.inputs)
        deps = {name: all_inputs for name in self.outputs}
        self.undeclared = set(self.outputs)
        for unknown in self.md.outputs:
            if unknown.dependencies is None:
                continue  # no attribute means every input
            inputs = frozenset(n for v in unknown.dependencies if v.causality == "input" for n in names_of(v))
            for name in names_of(unknown.variable):
                deps[name] = inputs
                self.undeclared.discard(name)
        return deps

    def reset(self) -> None:
        """Return to the instantiated state, re-instantiating if reset fails."""
        if self.state in ("error", "fatal", "freed") or self.slave is None:
            self.free()
            self.load()
            return
        try:
            self.reset_library()
            self.state = "instantiated"
        except FMICallException:
            self.free()
            self.load()

    def _release(self, slave, free_instance: str, terminate: bool) -> None:
        """Terminate ``slave`` (if asked and legal), free its instance and unload it; never raises."""
        if slave is None:
            return
        if terminate and self.state == "initialized":
            try:
                slave.terminate()
            except Exception as exc:  # the instance is freed regardless
                logger.debug("terminate of %s failed: %s", self.name, exc)
        try:
            if slave.component is not None and self.state != "loaded":
                getattr(slave, free_instance)(slave.component)
        except Exception as exc:
            logger.debug("freeInstance of %s failed: %s", self.name, exc)
        # Python-based FMUs (pythonfmu) leave reference cycles (e.g. behind
        # an exception raised in the model) that can point into their shared
        # library; collect them while it is still mapped, or a later garbage
        # collection crashes the process.
        gc.collect()
        try:
            slave.freeLibrary()
        except Exception as exc:
            logger.debug("unloading the library of %s failed: %s", self.name, exc)
        self.state = "freed"

    def remove_files(self) -> None:
        """Release the extraction of the FMU file (the last instance using it deletes it)."""
        if self.owned_dir is not None:
            release_extraction(self.owned_dir)
            self.owned_dir = None
