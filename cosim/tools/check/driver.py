"""One FMU instance as the checks drive it: by variable name, at numbered communication points.

:class:`CheckedInstance` is an engine instance (:func:`cosim.engine.factory.open_instance`,
FMI 2.0 or 3.0) whose failed calls raise :class:`FmiCallError` with the
C function and the FMU's messages; :func:`signal` gives the deterministic
inputs of a point and :func:`run_rows` a table of outputs.
"""
from __future__ import annotations

import math
import struct
from typing import Dict, List, Optional, Sequence

from ...engine.factory import open_instance
from ...fmi.naming import TYPE_GROUP
from .info import Info, Var


class FmiCallError(RuntimeError):
    """An FMI call returned a status worse than a warning."""


def _group(kind: str) -> str:
    """The type group a variable is exchanged as (FMI 2.0 enumerations as Integer)."""
    return "Integer" if kind == "Enumeration" else (TYPE_GROUP.get(kind) or kind)


class CheckedInstance:
    """One co-simulation instance of an extracted FMU, with its log captured.

    Parameters
    ----------
    info : Info
    unzipdir : str
        Folder the FMU is extracted to (used in place).
    name : str
        Instance name.
    """

    def __init__(self, info: Info, unzipdir: str, name: str):
        self.info = info
        self.instance = open_instance(name, unzipdir, validate=False, logging_on=False)
        self.messages = self.instance.messages

    def call(self, op: str, fn, *args, what: Optional[str] = None):
        """Run ``fn(*args)``, the instance's operation ``op``; raise :class:`FmiCallError` naming the FMU's messages."""
        from fmpy.fmi1 import FMICallException

        self.messages.clear()
        try:
            return fn(*args)
        except FMICallException as exc:
            logged = "; ".join(m for _, m in self.messages) or "no message logged"
            name = what or self.instance.c_name(op)
            raise FmiCallError(f"{name} returned status {exc.status}: {logged}") from None

    def fmi(self, op: str, *args):
        """The engine instance's operation ``op`` (``get_state``, ``reset_library``, ...) through :meth:`call`."""
        return self.call(op, getattr(self.instance, op), *args)

    def init(self, values: Optional[Dict[str, object]] = None) -> None:
        """Set up the experiment at the default start time, set ``values`` in initialization mode, exit it."""
        inst = self.instance
        if inst.fmi_version == 2:  # FMI 3.0 passes the start time on entering initialization mode
            self.call("setup_experiment", inst.setup_experiment, self.info.start_time, None)
        else:
            inst.setup_experiment(self.info.start_time, None)
        self.call("enter_initialization_mode", inst.enter_initialization_mode)
        inst.state = "initializing"
        if values:
            self.set(values)
        self.call("exit_initialization_mode", inst.exit_initialization_mode)
        inst.state = "initialized"

    def _by_group(self, names) -> Dict[str, List[int]]:
        groups: Dict[str, List[int]] = {}
        for i, name in enumerate(names):
            groups.setdefault(_group(self.instance.variables[name].type), []).append(i)
        return groups

    def set(self, values: Dict[str, object]) -> None:
        """Set variables by name, one typed call per type group."""
        names, vals = list(values), list(values.values())
        variables = self.instance.variables
        for group, idx in self._by_group(names).items():
            what = f"{self.instance.c_name('set_' + group.lower())}({', '.join(names[i] for i in idx)})"
            self.call("set", self.instance.set_values, group, [variables[names[i]].valueReference for i in idx],
                      [vals[i] for i in idx], what=what)

    def get(self, names: Sequence[str]) -> List[object]:
        """Read variables by name, in the order given."""
        out: List[object] = [None] * len(names)
        variables = self.instance.variables
        for group, idx in self._by_group(names).items():
            vals = self.call(f"get_{group.lower()}", self.instance.get_values, group,
                             [variables[names[i]].valueReference for i in idx])
            for i, v in zip(idx, vals):
                out[i] = bool(v) if group == "Boolean" else v
        return out

    def step(self, k: int) -> None:
        """A step from communication point ``k`` (times ``start + k h``, never accumulated)."""
        t, h = point(self.info, k), self.info.step_size
        self.call("do_step", self.instance.do_step, t, h, what=f"{self.instance.c_name('do_step')}(t = {t!r})")

    def free(self) -> None:
        """Terminate (where legal) and free the instance."""
        self.instance.free(terminate=True)


def point(info: Info, k: int) -> float:
    """Time of communication point ``k``."""
    return info.start_time + k * info.step_size


def signal(info: Info, k: int, amplitude: float = 0.5) -> Dict[str, object]:
    """Deterministic input values at communication point ``k``, within each input's range.

    Reals swing around their start value by ``amplitude * max(1, |start|)``,
    so every input moves at every point; Integer, Enumeration and Boolean
    inputs stay at their start.
    """
    values: Dict[str, object] = {}
    for j, var in enumerate(info.inputs):
        if var.type == "Real":
            start = float(var.start or 0.0)
            u = start + amplitude * max(1.0, abs(start)) * math.sin(0.21 * k + 1.3 * j)
            values[var.name] = clip(u, var)
        else:
            values[var.name] = var.start if var.start is not None else (False if var.type == "Boolean" else 0)
    return values


def clip(u, var: Var):
    """``u`` within the variable's ``min`` and ``max``."""
    if var.min is not None:
        u = max(u, var.min)
    if var.max is not None:
        u = min(u, var.max)
    return u


def perturbed(value, var: Var):
    """A clearly different admissible value for an input, or None."""
    if var.type == "Boolean":
        return not value
    if var.type in ("Integer", "Enumeration"):
        for cand in (value + 1, value - 1):
            if clip(cand, var) == cand:
                return cand
        return None
    delta = 0.25 * max(1.0, abs(value))
    for cand in (value + delta, value - delta):
        if clip(cand, var) == cand:
            return cand
    return None


def bits(rows) -> bytes:
    """Bit pattern of a table of outputs, so ``-0.0`` and NaN payloads count too."""
    flat = []
    for row in rows:
        for v in row:
            flat.append(float(v) if not isinstance(v, str) else float(hash(v)))
    return struct.pack(f"<{len(flat)}d", *flat)


def run_rows(inst: CheckedInstance, k0: int, n: int, inputs: bool = True) -> List[list]:
    """Outputs read at points ``k0 .. k0 + n - 1`` (after setting that point's inputs), stepping after each."""
    names = [v.name for v in inst.info.outputs]
    rows = []
    for k in range(k0, k0 + n):
        if inputs and inst.info.inputs:
            inst.set(signal(inst.info, k))
        rows.append(inst.get(names))
        inst.step(k)
    return rows
