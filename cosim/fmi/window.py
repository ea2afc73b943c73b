"""The memory an FMU's Python shares with its C front binary: the value window.

Inside the project's front binaries (``cosim/fmi/native/fmu_proxy.c`` for FMI
2.0, ``fmu3_proxy.c`` for FMI 3.0) the Real values of an instance live in a
:class:`Window` as well as in the model's table, so that setting plain
inputs and getting up-to-date outputs while stepping cost no call into
Python; the front binary also calls the step and the refresh of outputs
itself (:func:`share_direct_calls`), past pythonfmu's C++ call path. The
model core (:class:`cosim.fmi.adapter.FmuAdapter`) keeps the window current
around each of its entry points; each FMI layer attaches the window to its
front binary in its own way (:func:`front_binary` finds that binary).

Standard library only (ctypes), like the rest of an FMU's FMI path.
"""
from __future__ import annotations

import ctypes
import os
import struct
import sys
from typing import List, Optional, Sequence, Tuple

from .naming import binary_path

# Control words and per-variable flags, as the C side numbers them.
ON, INPUTS_PENDING, OUTPUTS_VALID = 0, 1, 2
FAST_SET, FAST_GET = 1, 2


def runs(indices: Sequence[int]) -> List[tuple]:
    """Maximal ``(start, stop)`` ranges of consecutive sorted indices."""
    found: List[list] = []
    for i in sorted(indices):
        if found and found[-1][1] == i:
            found[-1][1] = i + 1
        else:
            found.append([i, i + 1])
    return [tuple(r) for r in found]


class Window:
    """The Real inputs and outputs a model shares with its front binary.

    While ``control[ON]`` is set (the model is stepping), the front binary
    serves sets of plain Real inputs with finite values by writing
    ``values`` and raising ``control[INPUTS_PENDING]``, and gets of outputs
    from ``values`` while ``control[OUTPUTS_VALID]`` is set. The model takes
    pending inputs in before every call it handles and, after it, publishes
    its inputs and up-to-date outputs, so both sides always agree. The memory
    belongs to this object; the front binary forgets it before the object
    can go (reset, freeing the instance).

    Parameters
    ----------
    model : FmuAdapter
        The model core whose table (one slot per scalar, value-reference
        order) the window mirrors.
    """

    def __init__(self, model):
        n = len(model._vars)
        real_outputs = [vr for vr in model._outputs if model._vars[vr].type == "Real"]
        flags = [0] * n
        for vr in model._plain_inputs["Real"]:
            flags[vr] |= FAST_SET
        for vr in real_outputs:
            flags[vr] |= FAST_GET
        self.values = (ctypes.c_double * n)()
        self.flags = (ctypes.c_ubyte * n)(*flags)
        self.control = (ctypes.c_int * 3)()
        # (byte offset, packer) per run of consecutive value references:
        # struct moves a run in one call, ctypes slices convert item by item
        self.input_runs = [(8 * a, struct.Struct(f"={b - a}d"), a, b)
                           for a, b in runs(model._plain_inputs["Real"])]
        self.output_runs = [(8 * a, struct.Struct(f"={b - a}d"), a, b) for a, b in runs(real_outputs)]
        self.library = ""


#: The front binaries opened here, by file. ctypes never unloads a library it opened, so one handle
#: per binary serves all its instances; a handle per instance would add, at every instantiation and
#: reset, a new class of function pointers: garbage in reference cycles, which only Python's full
#: collection frees (rarely, in a long-lived host).
_OPENED: dict = {}


def _opened(library: str) -> ctypes.CDLL:
    """The handle of the front binary ``library``, which must be loaded already (NOLOAD: never a
    fresh load of a file that merely sits there); raises OSError if it is not."""
    handle = _OPENED.get(library)
    if handle is None:
        handle = _OPENED[library] = ctypes.CDLL(library, mode=os.RTLD_NOLOAD | os.RTLD_NOW)
    return handle


def front_binary(resources: Optional[str], fmi: int, model_identifier: str, symbol: str):
    """The function ``symbol`` of the front binary that is calling us, or None.

    Parameters
    ----------
    resources : str or None
        The instance's resources folder; the FMU's binary is beside it.
    fmi : int
        FMI version (2 or 3): where in the FMU the binary is.
    model_identifier : str
    symbol : str
        The function looked up (``flexcosim_window_attach``, ...).

    Returns
    -------
    (str, ctypes function) or None
        The binary's path and the function; None everywhere but inside the
        project's front binary (the model used directly, another host's
        binary, another platform), where the model works with every call
        in Python.
    """
    if not resources or not sys.platform.startswith("linux"):
        return None
    library = os.path.join(os.path.dirname(os.path.normpath(resources)), binary_path(fmi, model_identifier))
    if not os.path.isfile(library):
        return None
    try:
        return library, getattr(_opened(library), symbol)
    except (OSError, AttributeError):
        return None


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
        The log queue of the instance: what a call logged goes to the front
        binary at its end, as pythonfmu passes a call's messages on.
    step, refresh : callable
        ``step(t, h)`` and ``refresh()``, each returning an FMI status.
    """
    try:
        lib = _opened(library)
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


__all__ = ["Window", "front_binary", "share_direct_calls", "runs", "ON", "INPUTS_PENDING", "OUTPUTS_VALID",
           "FAST_SET", "FAST_GET"]
