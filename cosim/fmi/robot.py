"""What an n-joint robot FMU is built from: :class:`RobotSpec`.

One frozen record per robot: the arm's joints (their URDF names, base to
tip), the joints held fixed (fingers), the per-joint flexible-joint and
friction parameters of eqs. (1)-(3) of docs/model.md, the URDF joint limits,
the reference trajectory ``q_d,i(t) = offset_i + A_i sin(omega t)`` and
where the numbers come from. The plant and controller FMUs of a robot are
made from the same record, which travels inside each FMU as JSON
(:meth:`RobotSpec.to_json`), with the URDF itself in the plant FMU's
``resources/`` folder under the name :attr:`RobotSpec.urdf`.

The record is filled from a URDF by :func:`cosim.robots.robot_spec`, which
needs Pinocchio; this module imports only the standard library, because it
is bundled into every FMU next to the model core (:mod:`cosim.fmi.adapter`)
and runs inside hosts whose Python has nothing else installed.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from typing import Dict, Tuple

#: The per-joint fields: tuples of ``n`` floats.
PER_JOINT = ("K", "J", "B", "alpha0", "alpha1", "beta1", "alpha2", "beta2", "q0", "qf0",
             "lower", "upper", "velocity", "effort", "A", "offset")
#: The scalar float fields.
SCALARS = ("g0", "omega", "payload")


@dataclass(frozen=True)
class RobotSpec:
    """An n-joint rigid-link flexible-joint robot: model, parameters, reference.

    Attributes
    ----------
    name : str
        Catalogue name (``"paper"``, ``"ur5"``, ``"panda"``) or the URDF's
        robot name.
    n : int
        Number of (flexible, actuated) joints of the arm.
    joints : (n,) tuple of str
        URDF names of the arm's joints, base to tip; port ``q[i]`` is
        ``joints[i - 1]``.
    urdf : str
        File name of the URDF inside the plant FMU's ``resources/`` folder.
    locked : dict of str to float
        Joints of the URDF that are not part of the arm (fingers), held fixed
        at these positions [rad or m].
    K, J, B : (n,) tuple of float
        Joint stiffness [N.m/rad], reflected motor inertia [kg.m^2], motor
        viscous damping [N.m.s/rad] of eqs. (1)-(2).
    alpha0, alpha1, beta1, alpha2, beta2 : (n,) tuple of float
        Friction coefficients of eq. (3) [N.m, N.m, s/rad, N.m, s/rad].
    q0, qf0 : (n,) tuple of float
        Initial link and motor angles [rad].
    lower, upper, velocity, effort : (n,) tuple of float
        URDF joint limits: position range [rad], speed [rad/s], torque
        [N.m]. The record allows infinite bounds; the catalogue
        (:mod:`cosim.robots`) takes only revolute joints, which have limits.
    A, offset : (n,) tuple of float
        Reference amplitude and centre [rad]: ``q_d,i = offset_i + A_i sin(omega t)``.
    g0 : float
        Gravitational acceleration [m/s^2], along ``-z`` of the URDF's base.
    omega : float
        Reference angular frequency [rad/s].
    payload : float
        Point mass [kg] at the tool frame of the last link (0: none).
    source : str
        Where the numbers come from.
    """

    name: str
    n: int
    joints: Tuple[str, ...]
    urdf: str
    locked: Dict[str, float]
    K: Tuple[float, ...]
    J: Tuple[float, ...]
    B: Tuple[float, ...]
    alpha0: Tuple[float, ...]
    alpha1: Tuple[float, ...]
    beta1: Tuple[float, ...]
    alpha2: Tuple[float, ...]
    beta2: Tuple[float, ...]
    q0: Tuple[float, ...]
    qf0: Tuple[float, ...]
    lower: Tuple[float, ...]
    upper: Tuple[float, ...]
    velocity: Tuple[float, ...]
    effort: Tuple[float, ...]
    A: Tuple[float, ...]
    offset: Tuple[float, ...]
    g0: float
    omega: float
    payload: float
    source: str

    # ------------------------------------------------------------ JSON
    def to_json(self) -> str:
        """The record as JSON text (floats written exactly; infinite limits as ``Infinity``)."""
        return json.dumps(asdict(self), indent=1)

    @classmethod
    def from_json(cls, text: str) -> "RobotSpec":
        """Read a record written by :meth:`to_json`; raise ValueError naming what is wrong."""
        try:
            data = json.loads(text)
        except ValueError as exc:
            raise ValueError(f"robot spec: not JSON ({exc})") from None
        if not isinstance(data, dict):
            raise ValueError(f"robot spec: expected a JSON object, got {type(data).__name__}")
        names = [f.name for f in fields(cls)]
        missing = [k for k in names if k not in data]
        extra = [k for k in data if k not in names]
        if missing or extra:
            raise ValueError(f"robot spec: missing fields {missing}, unknown fields {extra}")
        try:
            values = dict(
                name=str(data["name"]), n=int(data["n"]), urdf=str(data["urdf"]), source=str(data["source"]),
                joints=tuple(str(j) for j in data["joints"]),
                locked={str(k): float(v) for k, v in dict(data["locked"]).items()},
                **{k: tuple(float(v) for v in data[k]) for k in PER_JOINT},
                **{k: float(data[k]) for k in SCALARS})
        except (TypeError, ValueError) as exc:
            raise ValueError(f"robot spec: a field has the wrong type ({exc})") from None
        return cls(**values)

    # ------------------------------------------------------------ checks
    def problems(self) -> list:
        """What makes this record unusable, one message per offending value (empty when none)."""
        n = self.n
        if not isinstance(n, int) or n < 1:
            return [f"n = {n!r} must be an integer >= 1"]
        found = []
        if len(self.joints) != n:
            found.append(f"joints has {len(self.joints)} names, n = {n}")
        elif len(set(self.joints)) != n:
            found.append(f"joints {list(self.joints)} has repeated names")
        if not self.urdf or "/" in self.urdf or "\\" in self.urdf:
            found.append(f"urdf = {self.urdf!r} must be a plain file name")
        for key, value in self.locked.items():
            if key in self.joints:
                found.append(f"locked joint {key!r} is also an arm joint")
            if not math.isfinite(value):
                found.append(f"locked[{key!r}] = {value!r} is not finite")
        for key in PER_JOINT:
            if len(getattr(self, key)) != n:
                found.append(f"{key} has {len(getattr(self, key))} values, n = {n}")
        if found:
            return found
        for key in PER_JOINT:
            for i, v in enumerate(getattr(self, key)):
                label = f"{key}[{i + 1}] = {v!r}"
                if key in ("lower", "upper"):
                    if math.isnan(v):
                        found.append(f"{label} is not a number")
                elif not math.isfinite(v):
                    found.append(f"{label} is not finite")
                elif key in ("K", "J") and v <= 0.0:
                    found.append(f"{label} must be > 0")
                elif key in ("B", "alpha0", "alpha1", "beta1", "alpha2", "beta2", "velocity", "effort") \
                        and v < 0.0:
                    found.append(f"{label} must be >= 0")
        for key in SCALARS:
            v = getattr(self, key)
            if not math.isfinite(v) or v < 0.0:
                found.append(f"{key} = {v!r} must be a finite number >= 0")
        if found:
            return found
        for i in range(n):
            lo, hi, label = self.lower[i], self.upper[i], f"joint {i + 1} ({self.joints[i]})"
            if not lo < hi:
                found.append(f"{label}: lower = {lo!r} must be < upper = {hi!r}")
                continue
            a, c = abs(self.A[i]), self.offset[i]
            if c - a < lo or c + a > hi:
                found.append(f"{label}: reference offset +- |A| = {c!r} +- {a!r} leaves the limits "
                             f"[{lo!r}, {hi!r}]")
            for key in ("q0", "qf0"):
                v = getattr(self, key)[i]
                if not lo <= v <= hi:
                    found.append(f"{label}: {key} = {v!r} outside the limits [{lo!r}, {hi!r}]")
        return found

    def validate(self) -> "RobotSpec":
        """Raise ``ValueError`` with a one-line message naming every offending value; return self."""
        found = self.problems()
        if found:
            raise ValueError(f"robot spec {self.name!r}: " + "; ".join(found))
        return self

    def replace(self, **changes) -> "RobotSpec":
        """A copy with some fields changed (per-joint values coerced to tuples of float)."""
        data = {f.name: getattr(self, f.name) for f in fields(self)}
        for key, value in changes.items():
            if key not in data:
                raise KeyError(f"RobotSpec has no field {key!r}")
            if key in PER_JOINT:
                value = tuple(float(v) for v in value)
            elif key in SCALARS:
                value = float(value)
            elif key == "joints":
                value = tuple(value)
            elif key == "locked":
                value = {str(k): float(v) for k, v in dict(value).items()}
            data[key] = value
        return RobotSpec(**data)
