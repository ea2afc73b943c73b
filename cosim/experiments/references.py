"""Reference trajectories a user gives: a sine, a multi-sine, or a table of q_d(t) from a CSV file.

Each reference gives ``q_d, q_d', q_d''`` per joint, the three signals the controller FMUs take
on their external reference inputs ``qd[i], dqd[i], ddqd[i]`` (docs/model.md, section 2.1):

* :class:`Sine`: ``q_d = offset + A sin(omega t)``, the FMUs' internal reference (its values are
  those of :class:`controller_fmu.reference.SineReference`, bit for bit);
* :class:`MultiSine`: ``q_d,i = offset_i + sum_k A_ik sin(omega_k t + phase_ik)``, with
  derivatives in closed form; :func:`random_multisine` draws one within joint and rate limits;
* :class:`PointToPoint`: moves between ``offset - A`` and ``offset + A`` along quintic
  (minimum-jerk) profiles, with rests at both ends: the pick-and-place motion of a real arm,
  where the joints stop and friction sticks;
* :class:`TableReference`: a CSV of ``time, qd[1], ..., qd[n]`` and, optionally, ``dqd[i]`` and
  ``ddqd[i]``. Derivatives a file does not give are the exact derivatives of a cubic smoothing
  spline through its samples (:func:`scipy.interpolate.make_smoothing_spline`, smoothing chosen
  by generalised cross-validation), so a measured or hand-made trajectory gets a continuous
  ``q_d'`` and a piecewise-linear, continuous ``q_d''`` instead of the noise of finite
  differences; ``q_d`` itself comes from that spline too, so the three are consistent.

:func:`parse_reference` reads the command line's ``--reference`` and raises
:class:`ReferenceError` (a ``ValueError``) with one line naming what is wrong.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Optional, Sequence, Tuple

import numpy as np

from controller_fmu.reference import DEFAULT_AMPLITUDE, DEFAULT_OMEGA, SineReference

Vec = Tuple[float, ...]
#: The signals of a reference, as the controller FMUs' external inputs are named.
SIGNALS = ("qd", "dqd", "ddqd")


class ReferenceError(ValueError):
    """A reference specification or file is unusable (the message names the value).

    Attributes
    ----------
    reason : str
        What is wrong, without the file.
    source : str or None
        The file (or table) it is about, named once in ``str(error)``:
        ``"q.csv: row 3, column 'qd[1]': 'x' is not a number"``; the command
        line names it as its ``--reference`` instead.
    """

    def __init__(self, reason: str, source=None):
        super().__init__(reason, source)  # both in args: the error survives pickling (dask workers)
        self.reason = reason
        self.source = None if source is None else str(source)

    def __str__(self) -> str:
        return self.reason if self.source is None else f"{self.source}: {self.reason}"


class Reference:
    """What every reference offers.

    Attributes
    ----------
    n : int
        Number of joints.
    period : float or None
        Repetition period [s] (None: not periodic); learning curves cut runs into it.
    """

    n: int = 0
    period: Optional[float] = None

    def evaluate(self, t: float) -> Tuple[Vec, Vec, Vec]:
        """``(q_d, q_d', q_d'')`` at ``t``, each an (n,) tuple."""
        a = self.sample(np.array([float(t)]))
        return tuple(tuple(float(v) for v in a[k, 0]) for k in range(3))

    def sample(self, t: np.ndarray) -> np.ndarray:
        """``q_d, q_d', q_d''`` at the times ``t`` (N,), as an array of shape (3, N, n)."""
        raise NotImplementedError

    def end_time(self) -> float:
        """Last time [s] the reference is defined at (``inf`` for the analytic ones)."""
        return math.inf

    def input_table(self, times: np.ndarray, instance: str = "ctrl") -> np.ndarray:
        """The reference at ``times`` as a master input table (``time`` first, then
        ``<instance>.qd[i]``, ``.dqd[i]``, ``.ddqd[i]``)."""
        values = self.sample(np.asarray(times, dtype=float))
        names = [f"{instance}.{s}[{i}]" for s in SIGNALS for i in range(1, self.n + 1)]
        table = np.zeros(len(times), dtype=[("time", np.float64)] + [(name, np.float64) for name in names])
        table["time"] = times
        for k, s in enumerate(SIGNALS):
            for i in range(1, self.n + 1):
                table[f"{instance}.{s}[{i}]"] = values[k, :, i - 1]
        return table

    def describe(self) -> str:
        raise NotImplementedError


@dataclass(frozen=True)
class Sine(Reference):
    """``q_d = offset + A sin(omega t)`` (the FMUs' internal reference)."""

    A: Vec = DEFAULT_AMPLITUDE
    omega: float = DEFAULT_OMEGA
    offset: Vec = ()

    def __post_init__(self):
        _check_strokes(self.A, self.offset)
        if not (math.isfinite(self.omega) and self.omega > 0.0):
            raise ReferenceError(f"omega = {self.omega!r} must be a finite number > 0 [rad/s]")

    @property
    def n(self) -> int:
        return len(self.A)

    @property
    def period(self) -> float:
        return 2.0 * math.pi / self.omega

    def evaluate(self, t: float):
        return SineReference(self.A, self.omega, self.offset).evaluate(t)

    def sample(self, t: np.ndarray) -> np.ndarray:
        A = np.asarray(self.A)
        c = np.asarray(self.offset) if self.offset else np.zeros(self.n)
        s, co = np.sin(self.omega * t)[:, None], np.cos(self.omega * t)[:, None]
        return np.stack([c + A * s, A * self.omega * co, -A * self.omega ** 2 * s])

    def describe(self) -> str:
        centres = f", offset {list(self.offset)}" if any(self.offset) else ""
        return f"sine: A {list(self.A)} rad, omega {self.omega:g} rad/s{centres}"


@dataclass(frozen=True)
class MultiSine(Reference):
    """``q_d,i = offset_i + sum_k A[i][k] sin(omega[k] t + phase[i][k])``.

    Parameters
    ----------
    omega : (K,) tuple of float
        Angular frequencies [rad/s], > 0.
    A, phase : (n, K) tuples of tuples of float
        Amplitudes [rad] and phases [rad] per joint and frequency.
    offset : (n,) tuple of float
    period : float or None
        The common period when the frequencies are multiples of one (set by
        :func:`random_multisine`); None otherwise.
    """

    omega: Vec = (DEFAULT_OMEGA,)
    A: Tuple[Vec, ...] = ((2.0,), (3.0,))
    phase: Tuple[Vec, ...] = ((0.0,), (0.0,))
    offset: Vec = (0.0, 0.0)
    period: Optional[float] = None

    def __post_init__(self):
        _check_finite("omega", self.omega)
        if not self.omega or min(self.omega) <= 0.0:
            raise ReferenceError(f"omega = {list(self.omega)} must be one or more frequencies > 0 [rad/s]")
        K = len(self.omega)
        for name in ("A", "phase"):
            rows = getattr(self, name)
            if len(rows) != len(self.offset) or any(len(r) != K for r in rows):
                raise ReferenceError(f"{name} must have {len(self.offset)} joints x {K} frequencies")
            for r in rows:
                _check_finite(name, r)
        _check_finite("offset", self.offset)

    @property
    def n(self) -> int:
        return len(self.offset)

    def sample(self, t: np.ndarray) -> np.ndarray:
        w = np.asarray(self.omega)                       # (K,)
        arg = t[:, None, None] * w + np.asarray(self.phase)  # (N, n, K)
        A = np.asarray(self.A)
        s, c = np.sin(arg), np.cos(arg)
        return np.stack([np.asarray(self.offset) + (A * s).sum(-1), (A * w * c).sum(-1),
                         -(A * w * w * s).sum(-1)])

    def describe(self) -> str:
        period = f", period {self.period:g} s" if self.period else ""
        return (f"multi-sine: omega {[round(float(w), 6) for w in self.omega]} rad/s, "
                f"A {[[round(float(a), 4) for a in r] for r in self.A]} rad{period}")


@dataclass(frozen=True)
class PointToPoint(Reference):
    """Moves between ``offset - A`` and ``offset + A`` with rests at both ends, periodic.

    One period of ``2 (move + dwell)`` seconds: from ``offset - A`` up to ``offset + A`` in
    ``move`` seconds, rest ``dwell`` seconds, back down in ``move`` seconds, rest ``dwell``.
    Each move is the minimum-jerk quintic ``s(u) = 10 u^3 - 15 u^4 + 6 u^5`` of ``u`` in
    [0, 1], so ``q_d, q_d', q_d''`` are continuous and the moves start and end at rest with
    zero acceleration; the largest rate is ``1.875 * 2 A / move``.

    Parameters
    ----------
    A : (n,) tuple of float
        Half the stroke per joint [rad].
    move, dwell : float
        Duration of each move and each rest [s]; ``move > 0``, ``dwell >= 0``.
    offset : (n,) tuple of float
        Centre of the strokes [rad]; empty: zero.
    """

    A: Vec = (1.0, 1.5)
    move: float = 4.0
    dwell: float = 6.0
    offset: Vec = ()

    def __post_init__(self):
        _check_strokes(self.A, self.offset)
        if not (math.isfinite(self.move) and self.move > 0.0):
            raise ReferenceError(f"move = {self.move!r} must be a finite number > 0 [s]")
        if not (math.isfinite(self.dwell) and self.dwell >= 0.0):
            raise ReferenceError(f"dwell = {self.dwell!r} must be a finite number >= 0 [s]")

    @property
    def n(self) -> int:
        return len(self.A)

    @property
    def period(self) -> float:
        return 2.0 * (self.move + self.dwell)

    def sample(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        half = self.move + self.dwell
        phase = np.mod(t, 2.0 * half)
        down = phase >= half                      # the second half: from +A back to -A
        u = np.clip(np.where(down, phase - half, phase) / self.move, 0.0, 1.0)
        moving = u < 1.0
        s = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
        ds = np.where(moving, 30.0 * u * u * (1.0 - u) ** 2, 0.0) / self.move
        dds = np.where(moving, 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u), 0.0) / self.move ** 2
        sign = np.where(down, -1.0, 1.0)
        A = np.asarray(self.A)
        c = np.asarray(self.offset) if self.offset else np.zeros(self.n)
        # up: -A + 2 A s(u); down: +A - 2 A s(u)
        q = c + A * (sign * (2.0 * s - 1.0))[:, None]
        return np.stack([q, A * (2.0 * sign * ds)[:, None], A * (2.0 * sign * dds)[:, None]])

    def describe(self) -> str:
        centres = f", offset {list(self.offset)}" if self.offset and any(self.offset) else ""
        return (f"point to point: +-A {list(self.A)} rad, moves of {self.move:g} s, rests of {self.dwell:g} s"
                f"{centres}")


def random_multisine(seed: int, n: int = 2, harmonics: Sequence[int] = (1, 2, 3), base_period: float = 20.0,
                     q_limit: Sequence[float] = DEFAULT_AMPLITUDE, rate_limit: Sequence[float] = (1.0, 1.5),
                     offset: Optional[Sequence[float]] = None) -> MultiSine:
    """A random multi-sine that stays within joint and rate limits.

    The frequencies are ``h * 2 pi / base_period`` for the harmonics ``h``, so the result
    repeats every ``base_period``. Amplitudes and phases are drawn from ``numpy.random.default_rng(seed)``
    (amplitudes uniform on [0.2, 1] before scaling, phases uniform on [0, 2 pi)), then each
    joint's amplitudes are scaled together so that, over one period sampled at 1 ms, the
    largest ``|q_d - offset|`` is ``q_limit`` or the largest ``|q_d'|`` is ``rate_limit``,
    whichever binds first.

    Returns
    -------
    MultiSine
    """
    rng = np.random.default_rng(seed)
    w0 = 2.0 * math.pi / base_period
    omega = tuple(h * w0 for h in harmonics)
    K = len(omega)
    raw = rng.uniform(0.2, 1.0, size=(n, K))
    phase = rng.uniform(0.0, 2.0 * math.pi, size=(n, K))
    t = np.arange(0.0, base_period, 1e-3)
    trial = MultiSine(omega, tuple(map(tuple, raw)), tuple(map(tuple, phase)), (0.0,) * n)
    q, dq, _ = trial.sample(t)
    scale = np.minimum(np.asarray(q_limit[:n]) / np.abs(q).max(0), np.asarray(rate_limit[:n]) / np.abs(dq).max(0))
    A = (raw * scale[:, None]).tolist()
    return MultiSine(omega, tuple(map(tuple, A)), tuple(map(tuple, phase.tolist())),
                     tuple(offset) if offset is not None else (0.0,) * n, base_period)


@dataclass(frozen=True, eq=False)
class TableReference(Reference):
    """A sampled ``q_d(t)`` and its derivatives (see the module docstring).

    Parameters
    ----------
    time : ndarray, shape (N,)
        Strictly increasing sample times [s].
    qd : ndarray, shape (N, n)
    dqd, ddqd : ndarray, shape (N, n), optional
        Derivatives from the file; None: from the smoothing spline.
    source : str
        Where it came from, for messages.
    """

    time: np.ndarray
    qd: np.ndarray
    dqd: Optional[np.ndarray] = None
    ddqd: Optional[np.ndarray] = None
    source: str = "table"

    def __post_init__(self):
        from scipy.interpolate import CubicSpline, make_interp_spline, make_smoothing_spline

        where = self.source
        t = self.time
        if t.ndim != 1 or t.size < 5:
            raise ReferenceError(f"needs at least 5 rows, has {t.size}", where)
        if not np.all(np.isfinite(t)) or not np.all(np.diff(t) > 0.0):
            bad = int(np.argmin(np.diff(t) > 0.0)) + 2
            raise ReferenceError(f"time must be finite and strictly increasing (row {bad})", where)
        if t[0] != 0.0:
            # every run starts at t = 0: a table that starts later would fail at the first step
            raise ReferenceError(f"the table starts at t = {t[0]:g} s; it must start at 0 (a run starts "
                                 "at t = 0)", where)
        splines = []
        for i in range(self.qd.shape[1]):
            given = [self.qd[:, i]] + [d[:, i] for d in (self.dqd, self.ddqd) if d is not None]
            if len(given) == 3:
                # all three given: interpolate each (a cubic through q_d'' keeps it continuous)
                splines.append(tuple(CubicSpline(t, y) for y in given))
            elif len(given) == 2:
                # q_d and q_d' given: q_d'' is the exact derivative of a cubic through q_d'
                d1 = make_interp_spline(t, given[1], k=3)
                splines.append((CubicSpline(t, given[0]), d1, d1.derivative()))
            else:
                s = make_smoothing_spline(t, given[0])
                splines.append((s, s.derivative(), s.derivative(2)))
        object.__setattr__(self, "_splines", tuple(splines))

    @property
    def n(self) -> int:
        return self.qd.shape[1]

    def end_time(self) -> float:
        return float(self.time[-1])

    def sample(self, t: np.ndarray) -> np.ndarray:
        lo, hi = self.time[0], self.time[-1]
        if t.size and (t.min() < lo - 1e-12 or t.max() > hi + 1e-9 * max(1.0, abs(hi))):
            raise ReferenceError(f"defined on [{lo:g}, {hi:g}] s, asked for [{t.min():g}, {t.max():g}] s",
                                 self.source)
        return np.stack([np.stack([f(t) for f in (s[k] for s in self._splines)], axis=-1) for k in range(3)])

    @classmethod
    def from_csv(cls, path, n: Optional[int] = None) -> "TableReference":
        """Read ``time, qd[1..n]`` (and optionally ``dqd[i]``, ``ddqd[i]``) from a CSV with a header.

        Raises
        ------
        ReferenceError
            One line: the file, and the missing column, the bad cell or the bad time.
        """
        path = Path(path)
        try:
            with open(path, newline="") as f:
                rows = list(csv.reader(f))
        except OSError as exc:
            raise ReferenceError(f"cannot read it ({exc.strerror})", path) from None
        rows = [r for r in rows if r and not r[0].lstrip().startswith("#")]
        if not rows:
            raise ReferenceError("empty", path)
        header = [h.strip() for h in rows[0]]
        if "time" not in header:
            raise ReferenceError(f"no column 'time' in the header {header}", path)
        joints = sorted(int(h[3:-1]) for h in header if h.startswith("qd[") and h.endswith("]") and h[3:-1].isdigit())
        if not joints or joints != list(range(1, len(joints) + 1)):
            raise ReferenceError(f"needs the columns qd[1] .. qd[n], found {header}", path)
        if n is not None and len(joints) != n:
            raise ReferenceError(f"has {len(joints)} joints (qd[1] .. qd[{len(joints)}]), the arm has {n}", path)
        data = np.empty((len(rows) - 1, len(header)))
        for r, row in enumerate(rows[1:], start=2):
            if len(row) != len(header):
                raise ReferenceError(f"row {r} has {len(row)} cells, the header {len(header)}", path)
            for c, cell in enumerate(row):
                try:
                    data[r - 2, c] = float(cell)
                except ValueError:
                    raise ReferenceError(f"row {r}, column {header[c]!r}: {cell!r} is not a number", path) from None
                if not math.isfinite(data[r - 2, c]):
                    raise ReferenceError(f"row {r}, column {header[c]!r}: {cell!r} is not finite", path)
        col = {h: data[:, k] for k, h in enumerate(header)}

        def block(signal):
            names = [f"{signal}[{i}]" for i in joints]
            present = [name in col for name in names]
            if not any(present):
                return None
            if not all(present):
                missing = [name for name, p in zip(names, present) if not p]
                raise ReferenceError(f"has some {signal} columns but not {', '.join(missing)}", path)
            return np.stack([col[name] for name in names], axis=1)

        dqd, ddqd = block("dqd"), block("ddqd")
        if ddqd is not None and dqd is None:
            raise ReferenceError("gives ddqd without dqd", path)
        return cls(col["time"], block("qd"), dqd, ddqd, source=str(path))

    def describe(self) -> str:
        how = ("q_d', q_d'' from the file" if self.ddqd is not None else
               "q_d'' from a spline through q_d'" if self.dqd is not None else
               "q_d', q_d'' by differentiating a smoothing spline")
        return f"table {self.source}: {self.time.size} rows on [{self.time[0]:g}, {self.time[-1]:g}] s, {how}"


def _check_strokes(A, offset) -> None:
    """Amplitudes and (optional) centres finite, one centre per joint when given."""
    _check_finite("A", A)
    _check_finite("offset", offset)
    if offset and len(offset) != len(A):
        raise ReferenceError(f"offset = {list(offset)} needs one value per joint ({len(A)})")


def _check_finite(name: str, values) -> None:
    for v in values:
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise ReferenceError(f"{name} = {list(values)}: {v!r} is not a finite number")


def _numbers(key: str, text: str) -> Vec:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ReferenceError(f"{key}={text}: not a comma-separated list of numbers") from None


def _fields(kind: str, body: str, known: Sequence[str]) -> Dict[str, str]:
    out = {}
    for part in filter(None, (p.strip() for p in body.split(";"))):
        key, sep, value = part.partition("=")
        if not sep or key.strip() not in known:
            raise ReferenceError(f"{kind}: {part!r} is not one of {', '.join(k + '=...' for k in known)}")
        out[key.strip()] = value.strip()
    return out


def parse_reference(text: str, n: int = 2) -> Reference:
    """A reference from its command-line form.

    * ``sine:A=1,1.5;omega=0.628;offset=0,0`` (any field may be left out: the FMUs' defaults);
    * ``multisine:omega=0.314,0.942;A1=1,0.3;A2=1.5,0.2;phase1=0,1;phase2=0,0.5;offset=0,0``
      (``A<i>`` and ``phase<i>``: joint i's amplitude and phase per frequency; phases default to 0);
    * ``p2p:A=1,1.5;move=4;dwell=6;offset=0,0`` (:class:`PointToPoint`; fields may be left out);
    * ``random:SEED`` or ``random:SEED;period=P`` (:func:`random_multisine` with that seed and
      base period, 20 s by default);
    * ``FILE.csv`` or ``csv:FILE`` (:meth:`TableReference.from_csv`).

    Raises
    ------
    ReferenceError
    """
    text = text.strip()
    kind, sep, body = text.partition(":")
    if not sep or kind not in ("sine", "multisine", "random", "csv", "p2p"):
        if text.lower().endswith(".csv"):
            return TableReference.from_csv(text, n)
        raise ReferenceError(f"--reference {text!r}: give sine:..., multisine:..., p2p:..., random:SEED "
                             "or a .csv file")
    if kind == "csv":
        return TableReference.from_csv(body, n)
    if kind == "random":
        seed, _, rest = body.partition(";")
        f = _fields(kind, rest, ("period",))
        try:
            seed = int(seed)
        except ValueError:
            raise ReferenceError(f"random:{body}: the seed must be an integer") from None
        period = _numbers("period", f["period"])[0] if "period" in f else 20.0
        if not (math.isfinite(period) and period > 0.0):
            raise ReferenceError(f"random:{body}: period = {period!r} must be > 0 [s]")
        return random_multisine(seed, n, base_period=period)
    if kind == "p2p":
        f = _fields(kind, body, ("A", "move", "dwell", "offset"))
        A = _numbers("A", f["A"]) if "A" in f else PointToPoint.A
        if len(A) != n:
            raise ReferenceError(f"p2p: A={f.get('A', ','.join(map(str, A)))} needs {n} values, one per joint")
        timing = {k: _numbers(k, f[k])[0] for k in ("move", "dwell") if k in f}
        return PointToPoint(A, offset=_numbers("offset", f["offset"]) if "offset" in f else (), **timing)
    if kind == "sine":
        f = _fields(kind, body, ("A", "omega", "offset"))
        A = _numbers("A", f["A"]) if "A" in f else DEFAULT_AMPLITUDE
        if len(A) != n:
            raise ReferenceError(f"sine: A={f.get('A')} needs {n} values, one per joint")
        omega = _numbers("omega", f["omega"])[0] if "omega" in f else DEFAULT_OMEGA
        offset = _numbers("offset", f["offset"]) if "offset" in f else ()
        return Sine(A, omega, offset)
    joints = [str(i) for i in range(1, n + 1)]
    f = _fields(kind, body, ["omega", "offset"] + [f"A{i}" for i in joints] + [f"phase{i}" for i in joints])
    if "omega" not in f:
        raise ReferenceError("multisine: needs omega=W1,W2,...")
    omega = _numbers("omega", f["omega"])
    missing = [f"A{i}" for i in joints if f"A{i}" not in f]
    if missing:
        raise ReferenceError(f"multisine: needs {', '.join(missing)} (one amplitude per frequency)")
    A = tuple(_numbers(f"A{i}", f[f"A{i}"]) for i in joints)
    phase = tuple(_numbers(f"phase{i}", f[f"phase{i}"]) if f"phase{i}" in f else (0.0,) * len(omega)
                  for i in joints)
    offset = _numbers("offset", f["offset"]) if "offset" in f else (0.0,) * n
    if len(offset) != n:
        raise ReferenceError(f"multisine: offset={f['offset']} needs {n} values")
    # a common period when every frequency is a whole multiple of the lowest (to 1e-9)
    base = min(omega)
    ratios = [w / base for w in omega]
    period = 2.0 * math.pi / base if all(abs(r - round(r)) < 1e-9 for r in ratios) else None
    return MultiSine(omega, A, phase, offset, period)
