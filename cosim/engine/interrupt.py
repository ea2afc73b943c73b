"""Stopping on SIGINT and SIGTERM between communication points, never inside an FMU.

Python runs a signal's handler in the main thread at the next bytecode, which
during a co-simulation is most often inside an FMU's own Python code (the
project's FMUs are Python behind a C binary). Python's default SIGINT
handler raises ``KeyboardInterrupt`` there, the FMU's binary turns that into
an error status, and the run would look like a failing FMU. While
:func:`deferred` is active the handlers of SIGINT and SIGTERM only note the
signal; the master looks at the note between communication points
(:func:`cosim.engine.master.Master.run`), frees its instances and raises
:class:`~cosim.engine.errors.CosimulationInterrupted`, an :class:`Interrupted`.

:func:`raising` is what a command line installs for the whole command: both
signals raise :class:`Interrupted` wherever Python runs, so SIGTERM (how
batch systems, containers and ``timeout`` stop a job) unwinds the command
like Ctrl-C instead of killing the process with nothing cleaned up.

A second signal while one is already noted raises :class:`Interrupted` at
once: the way out of an FMU call that does not return (a project FMU's
Python code finishes the call it is in once more, so there it takes a third).

Handlers can only be installed in the main thread; elsewhere both context
managers change nothing (a master stepping in another thread is stopped by
its owner, as before).
"""
from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator, List, Optional

__all__ = ["Interrupted", "acknowledge", "deferred", "exit_code", "last_signal", "raising", "signal_name", "signal_of"]

#: The signals handled here.
SIGNALS = (signal.SIGINT, signal.SIGTERM)


def exit_code(signum: int) -> int:
    """The exit status of a command stopped by ``signum``: 128 + its number (130 SIGINT, 143 SIGTERM)."""
    return 128 + int(signum)


def signal_name(signum: int) -> str:
    """``"SIGINT"``, ``"SIGTERM"``: the name of signal number ``signum``."""
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


class Interrupted(KeyboardInterrupt):
    """A run or a command was stopped by a signal.

    Subclasses ``KeyboardInterrupt``, so that code which stops on Ctrl-C
    stops on it too.

    Parameters
    ----------
    message : str
    signum : int, default SIGINT
        The signal that stopped it.

    Attributes
    ----------
    signum : int
    exit_code : int
        ``128 + signum``: 130 for SIGINT, 143 for SIGTERM.
    time : float or None
        The communication point a co-simulation reached [s], when one was
        stopped (:class:`~cosim.engine.errors.CosimulationInterrupted`).
    where : pathlib.Path or None
        The folder holding what was kept, when a command kept something.
    resume : str or None
        The command that continues the work, when one can.
    """

    def __init__(self, message: str = "", signum: int = signal.SIGINT):
        super().__init__(message or f"interrupted by {signal_name(signum)}")
        self.signum = int(signum)
        self.time: Optional[float] = None
        self.where = None
        self.resume: Optional[str] = None

    @property
    def exit_code(self) -> int:
        return exit_code(self.signum)


# The signal noted while deferred (0: none), read by the master's stepping
# loop as ``_NOTED[0]``: one list look-up per step.
_NOTED: List[int] = [0]
# how deep the main thread is in deferred() blocks
_DEPTH = [0]
_LAST = [0]


def signal_of(exc: BaseException) -> int:
    """The signal that raised ``exc``: its own (an :class:`Interrupted`), else the last one a handler of
    this module saw, else SIGINT (a plain ``KeyboardInterrupt``)."""
    return int(getattr(exc, "signum", 0) or _LAST[0] or signal.SIGINT)


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def last_signal() -> int:
    """The last SIGINT or SIGTERM a handler of this module received, 0 if none."""
    return _LAST[0]


def _note(signum, frame) -> None:
    _LAST[0] = signum
    if _NOTED[0]:
        # asked twice: whatever is running has not come back, stop it here
        raise Interrupted(f"interrupted by {signal_name(signum)} (twice)", signum)
    _NOTED[0] = signum


def _raise(signum, frame) -> None:
    _LAST[0] = signum
    raise Interrupted(signum=signum)


def _install(handler) -> Optional[dict]:
    """Install ``handler`` for every signal of :data:`SIGNALS` not ignored; the previous handlers, or None
    outside the main thread."""
    if not _in_main_thread():
        return None
    previous = {}
    for signum in SIGNALS:
        old = signal.getsignal(signum)
        # an ignored signal (a job started with nohup, or in the background) stays ignored
        if old is signal.SIG_IGN or old is None:
            continue
        previous[signum] = old
        signal.signal(signum, handler)
    return previous


def _restore(previous: Optional[dict]) -> None:
    for signum, old in (previous or {}).items():
        signal.signal(signum, old)


@contextlib.contextmanager
def deferred() -> Iterator[List[int]]:
    """While inside, SIGINT and SIGTERM are only noted; yields the note, a list whose item 0 is the signal.

    The note is cleared on entry to the outermost block. On exit the previous
    handlers are back; a signal noted and not acted on
    (:func:`acknowledge`) is then raised as :class:`Interrupted`, so that
    none is lost. Outside the main thread, where no handler can be installed
    and no signal is delivered, the note yielded is one of its own that
    nothing sets.
    """
    if not _in_main_thread():
        yield [0]
        return
    outermost = _DEPTH[0] == 0
    _DEPTH[0] += 1
    previous = None
    if outermost:
        _NOTED[0] = 0
        previous = _install(_note)
    try:
        yield _NOTED
    finally:
        _DEPTH[0] -= 1
        if outermost:
            _restore(previous)
            signum, _NOTED[0] = _NOTED[0], 0
            if signum:
                raise Interrupted(signum=signum)


def acknowledge() -> int:
    """Take the noted signal (the caller acts on it): its number, 0 if none; the note is cleared."""
    signum, _NOTED[0] = _NOTED[0], 0
    return signum


@contextlib.contextmanager
def raising() -> Iterator[None]:
    """While inside, SIGINT and SIGTERM raise :class:`Interrupted` (with the signal's number) in the main thread."""
    previous = _install(_raise)
    try:
        yield
    finally:
        _restore(previous)
