"""One FMU instance as the master drives it: fmpy's ``FMU2Slave`` and the model description.

:class:`_Instance` extracts the FMU (or uses an extracted folder in place),
reads what the master needs from its modelDescription (variables,
causalities, the inputs each output depends on directly), loads and
instantiates the library, resets it, and frees it without raising. An FMI
3.0 FMU given to ``_Instance`` is opened as :class:`~cosim.engine.instance3._Instance3`,
which the master drives through the same attributes and methods.
"""
from __future__ import annotations

import collections
import ctypes
import difflib
import gc
import logging
import os
import shutil
from pathlib import Path

from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

from .errors import UnknownVariableError, UnsupportedFMUError
from .fmufile import extract_fmu

logger = logging.getLogger(__name__)


def unconverted(function):
    """The library function ``function`` (a ctypes function) without argument types, returning an int.

    Called with ctypes values made once (arrays, pointers, ``c_void_p``,
    ``c_size_t``), it skips the check and conversion of every argument that
    ctypes makes at each call of a function with ``argtypes``.
    """
    raw = type(function)(ctypes.cast(function, ctypes.c_void_p).value)
    raw.restype = ctypes.c_int
    return raw


class _Common:
    """What an FMI 2.0 and an FMI 3.0 instance share: their files, messages, life cycle and freeing.

    Subclasses provide ``load`` (library loaded and instantiated),
    ``free`` (through :meth:`_release`) and ``_reset_library``.
    """

    def _open(self, name: str, path: str | os.PathLike, logging_on: bool) -> None:
        """The attributes every instance starts with; the FMU extracted unless it is a folder."""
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
            self.unzip_dir = extract_fmu(self.path, name)
            self.owned_dir = self.unzip_dir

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

    def reset(self) -> None:
        """Return to the instantiated state, re-instantiating if reset fails."""
        if self.state in ("error", "fatal", "freed") or self.slave is None:
            self.free()
            self.load()
            return
        try:
            self._reset_library()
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
        """Delete the extraction folder if this instance created it."""
        if self.owned_dir is not None:
            shutil.rmtree(self.owned_dir, ignore_errors=True)
            self.owned_dir = None


class _Instance(_Common):
    """An FMU instance with its model description, library and state.

    ``state`` follows the FMI 2.0 life cycle as far as the master needs it:
    ``"loaded"`` -> ``"instantiated"`` -> ``"initializing"`` ->
    ``"initialized"``, plus ``"error"``/``"fatal"`` after a failed call and
    ``"freed"``.
    """

    def __new__(cls, name: str, path: str | os.PathLike, *args, **kwargs):
        # An FMI 3.0 FMU is driven through the same interface (see instance3).
        if cls is _Instance:
            from .instance3 import _Instance3, fmi_version

            if fmi_version(path).startswith("3."):
                return _Instance3(name, path, *args, **kwargs)
        return super().__new__(cls)

    def __init__(self, name: str, path: str | os.PathLike, callbacks,
                 validate: bool = True, logging_on: bool = True):
        self._callbacks = callbacks
        self._open(name, path, logging_on)
        self.slave: FMU2Slave | None = None
        try:
            self.md = read_model_description(self.unzip_dir, validate=validate)
            if not str(self.md.fmiVersion).startswith("2.") or self.md.coSimulation is None:
                raise UnsupportedFMUError(
                    f"instance '{name}': {self.path.name} is not an FMI 2.0 "
                    "Co-Simulation FMU")
            self.model_identifier = self.md.coSimulation.modelIdentifier
            self.variables = {v.name: v for v in self.md.modelVariables}
            self.inputs = [v.name for v in self.md.modelVariables if v.causality == "input"]
            self.outputs = [v.name for v in self.md.modelVariables if v.causality == "output"]
            self.order = {v.name: i for i, v in enumerate(self.md.modelVariables)}
            self.dependencies = self._read_dependencies()
            self.load()
        except BaseException:
            self.remove_files()
            raise

    def _read_dependencies(self) -> dict[str, frozenset[str]]:
        """Output name -> names of the inputs it depends on directly."""
        all_inputs = frozenset(self.inputs)
        deps = {name: all_inputs for name in self.outputs}
        #: outputs whose dependencies the FMU leaves undeclared
        self.undeclared = set(self.outputs)
        for unknown in self.md.outputs:
            if unknown.dependencies is None:
                continue  # FMI 2.0: no attribute means every input
            deps[unknown.variable.name] = frozenset(
                v.name for v in unknown.dependencies if v.causality == "input")
            self.undeclared.discard(unknown.variable.name)
        return deps

    def load(self) -> None:
        """Load the shared library (an ``FMU2Slave``) and instantiate."""
        self.slave = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                               modelIdentifier=self.model_identifier,
                               instanceName=self.name)
        self.slave.instantiate(callbacks=self._callbacks, loggingOn=self.logging_on)
        self.state = "instantiated"

    def function(self, name: str):
        """The ctypes function ``name`` of the library (argtypes set by fmpy).

        Calling it directly skips fmpy's per-call Python wrapper; the master
        checks the returned status itself.
        """
        return getattr(self.slave.dll, name)

    def call(self, name: str, vrs, nvr: int, pointer):
        """The plan's call of the FMI function ``name`` on a batch: ``(function, a, b, c, d)``.

        The plan calls ``function(a, b, c, d)``; here that is
        ``name(component, vrs, nvr, pointer)``.
        """
        return (self.function(name), self.slave.component, vrs, nvr, pointer)

    def _reset_library(self) -> None:
        self.slave.reset()

    def free(self, terminate: bool = False) -> None:
        """Terminate (if asked and legal) and free the instance; never raises."""
        slave, self.slave = self.slave, None
        self._release(slave, "fmi2FreeInstance", terminate)
