"""Composite adaptive NN controller of Yao, Xie & Ye, sections 3.2-3.3 (eqs. (11)-(59)).

Notation (docs/model.md, section 3.1; n = number of joints, s0, s1 = hidden sizes)
---------------------------------------------------------------------------------
``q, q'``         link angles and rates, (n,)
``qf, qf'``       motor angles and rates, (n,)
``z = qf - q``    joint deflection (16), (n,)
``e, r``          tracking error ``q_d - q`` (11) and filtered error ``e' + Lambda e`` (12)
``x``             input of the rigid network (33): ``[q_d''; q_d'; q'; q; sgn(q'); 1]``, (5n+1,)
``W0, V0``        output (s0, n, adapted) and input (5n+1, s0, fixed) weights of that network
``tau0``          rigid ("slow", order gamma^0) control (35): ``W0^T sigma(V0^T x) + Kv r``
``phi``           fictitious variable (50): ``phi' = tau0 - K_nom z``, ``phi(0) = 0``
``y``             input of the corrective network (47): ``[tau0; q; q'; vec(W1); 1]``, (3n+s1 n+1,)
``W1, V1``        output (s1, n) and input (3n+s1 n+1, s1) weights of that network
``tau1``          corrective (order gamma^1) control (48): ``W1^T sigma(V1^T y) + Ku phi``
``tau``           total torque (55): ``tau0 + gamma tau1 - Kf z'`` (``tauf = -Kf z'``, (14))
``xi``            ``[r; phi]``, whose norm drives the e-modification of (56)-(57)
``Kv, Ku, Kf``    diagonal feedback gains on r, phi and z'
``Gamma0, Gamma1`` adaptation gains (``Gamma = Gamma I``, scalars)
``k``             e-modification gain
``gamma``         the singular-perturbation parameter ``1/sqrt(K)`` (5), weighting tau1
``K_nom``         the controller's nominal joint stiffness, used in (50)

``vec(W1)`` stacks the columns of ``W1`` (the n per-output weight vectors of
length s1, one after the other). Network conventions (bias as the last input,
no output bias, how V is drawn) are in :mod:`controller_fmu.nn`.

Decisions of docs/model.md (section 3) applied here: two input layers V0, V1
("two input layers"); ``K_nom`` rather than the plant's K in (50) ("K in
(50)"); default ``Lambda = diag(20, 20)`` ("Lambda"). Decisions of this
module, where the specification is silent:

* **gamma = 0.** Then neither phi nor W1 acts on the arm (55), and their
  terms in the Lyapunov function (60) are weighted by gamma and vanish. So
  ``xi`` reduces to ``r`` ((56) becomes (36)) and W1 is not adapted ((57) is
  dropped): the ``rigid`` preset is exactly Theorem 3.1's controller plus
  fast damping, and ``pd`` exactly ``Kv r - Kf z'``. phi is still integrated
  and reported, as the signal the corrective loop would act on.
* **Discretisation** (sampled-data controller, inputs and the sampled signals
  held over ``[t, t + h]``): (50) has a right-hand side independent of phi,
  so ``phi(t + h) = phi + h (tau0 - K_nom z)`` (Euler, exact for held
  inputs). (56) and (57) are linear in W with constant coefficients once
  ``sigma, r, phi, |xi|`` are held, so they are integrated exactly
  (zero-order hold): ``W(t + h) = exp(-c h) W + (1 - exp(-c h))/c Gamma sigma v^T``
  with ``c = k Gamma |xi|``. Per step this differs from explicit Euler by
  O((c h)^2), but each step is a convex combination of W and the held
  equilibrium ``Gamma sigma v^T / c``, so the e-modification's bound
  ``|W| <= max(|W(t)|, |sigma| |v| / (k |xi|))`` holds for every ``|xi|``.
  Explicit Euler keeps it only while ``c h <= 1`` (|xi| <= 500 for W1 at
  1 ms, with the default gains) and diverges for ``c h > 2``; phi alone
  exceeds that when the arm stalls (see the frozen-plant test).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Dict, Optional, Sequence, Tuple

import numpy as np

from cosim.fmi.jit import load_kernels, use_numba

from .nn import HiddenLayer, deadzone_scale, draw_first_layers, robust_layer_update
from .params import PAPER_GAMMA, PAPER_K_NOM, PAPER_KF, PAPER_KV, PAPER_LAMBDA, ReferenceSettings, StateError
from .reference import SineReference
from .sampled import SampledController, float_vector

Vec = Tuple[float, ...]

_KERNEL_SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_composite_kernels.py")
_kernel_text: Optional[bytes] = None


def compiled_kernels():
    """The numba kernels of this law (:mod:`controller_fmu._composite_kernels`), or None.

    None when ``FLEXCOSIM_NUMBA=0`` or numba is missing (:mod:`cosim.fmi.jit`):
    the law then runs its numpy path, the reference the kernels are tested against.
    """
    global _kernel_text
    if not use_numba():
        return None
    if _kernel_text is None:
        # kept: a host may remove the unpacked FMU (this file's folder) before its next instance
        try:
            with open(_KERNEL_SOURCE, "rb") as source:
                _kernel_text = source.read()
        except OSError:
            return None
    return load_kernels(_KERNEL_SOURCE, _kernel_text)


# --------------------------------------------------------------------------- parameters
_VECTOR_GAINS = ("Lambda", "Kv", "Ku", "Kf", "K_nom")
_SCALAR_GAINS = ("Gamma0", "Gamma1", "k", "gamma")
#: Settings of the robust adaptation laws (docs/model.md, section 3.7), of the composite
#: adaptation of W0 (section 3.8) and of the lag normalisation (section 3.9); 0 switches each off.
ROBUST_SETTINGS = ("sigma_mod", "M0", "M1", "r_dead", "k_pred", "tau_lag")
#: The open settings chosen by ``flexcosim sweep gains`` (docs/studies/gains.md): the best of 30
#: random configurations on the nominal and stiff plants, to three significant digits.
TUNED_GAINS = {"k": 1.08e-4, "Gamma0": 4.84, "Gamma1": 3.32, "hidden0": 80, "hidden1": 10,
               "v_scale": 0.574, "Ku": (11.1, 11.1), "Kf": (1.67, 1.67), "seed": 1}
#: The adaptation law chosen by ``flexcosim longrun`` (docs/studies/longrun.md):
#: with those gains alone (k = 1.08e-4, e-modification only) the weights drift and the loop
#: diverges after 100-490 s; a sigma-modification of 0.005 /s with the projection onto
#: |W0| <= 28, |W1| <= 14 kept every run of the study bounded over 1000 s.
TUNED_LAW = {"sigma_mod": 0.005, "M0": 28.0, "M1": 14.0}
#: The change the frontier study chose (docs/studies/frontier.md): with that law and gains, a
#: point-to-point motion on the stiff arm (K = 300) diverged at 22 s from zero weights; more fast
#: damping, Kf = 2.2, kept all 24 members of its ranking family and 12 held out bounded over
#: 1000 s, with noise, the soft arm included.
TUNED_DAMPING = {"Kf": (2.2, 2.2)}
TUNED = {**TUNED_GAINS, **TUNED_LAW, **TUNED_DAMPING}
#: The lag normalisation (docs/model.md, section 3.9) with the rates it makes safe, the
#: configuration ``lag100-G9`` of the frontier's second round (docs/studies/frontier.md): the
#: rigid network at Gamma0 = 9, a first layer on [-1, 1], Kf = 1.9. Chosen on the presets' goals
#: on the nominal arm (period 50 below AIM's on both joints, the faster reference at most
#: 0.4 x PD). The second round's ranking keeps ``composite-tuned`` first (its weights grow least
#: over the last tenth); this one spends up to 1.42 x PD's effort, on a point-to-point motion on
#: K = 50, above the ranking's admissible 1.3 x.
LAG_SETTINGS = {"Gamma0": 9.0, "tau_lag": 100.0, "Kf": (1.9, 1.9), "v_scale": 1.0}
#: ``rigid-tuned`` with the lag normalisation, the configuration ``rigid-lag50`` that won the
#: frontier's third round (docs/studies/frontier.md): without it the rigid network alone
#: diverges on the soft arm (K = 30) within 9 s, sooner than PD; with it every member of the
#: ranking and held-out families stays bounded over 1000 s with noise.
RIGID_LAG_SETTINGS = {"gamma": 0.0, "tau_lag": 50.0}
#: Lower bounds of the gains (:meth:`~controller_fmu.params.ControllerParams.bound_problems`).
_BOUNDS = {"Lambda": (0, True, " (Lambda > 0 in (12))"), "v_scale": (0, True, ""),
           **{name: (0, False, "") for name in _VECTOR_GAINS[1:] + _SCALAR_GAINS + ROBUST_SETTINGS}}


@dataclass(frozen=True)
class CompositeParams(ReferenceSettings):
    """Gains and settings of the composite controller (docs/model.md, section 3.4).

    Attributes
    ----------
    Lambda : (n,) tuple of float
        Diagonal of Lambda in (12), > 0. Default diag(20, 20) (decision "Lambda").
    Kv, Ku, Kf : (n,) tuple of float
        Diagonals of the gains on r (35), phi (48) and z' (55), >= 0.
    Gamma0, Gamma1 : float
        Adaptation gains of (56) and (57), >= 0 (``Gamma = Gamma I``).
    k : float
        e-modification gain of (56)-(57), >= 0.
    sigma_mod : float
        sigma-modification gain [1/s], >= 0: a constant leak ``Gamma sigma_mod W``
        added to the e-modification's ``k Gamma |xi| W`` (docs/model.md, section 3.7).
    M0, M1 : float
        Norm bounds of the smooth projection of W0 and W1 (Frobenius), >= 0;
        0 means no projection.
    r_dead : float
        Width of the dead-zone on ``|r|`` [rad/s], >= 0: no adaptation below it,
        full adaptation from twice it; 0 means none.
    k_pred : float
        Weight of the torque prediction error in W0's law [rad/(N.m.s)], >= 0: W0
        adapts along ``r - k_pred eps`` instead of ``r`` (:func:`composite_signal`,
        docs/model.md, section 3.8); 0 is the paper's law.
    tau_lag : float
        Torque lag [N.m], >= 0, at which the adaptation of both networks runs at half
        speed: its rate is scaled by ``1 / (1 + |tau0 - K_nom z|^2 / tau_lag^2)``
        (:func:`lag_scale`, docs/model.md, section 3.9); 0 is the paper's law.
    gamma : float
        Weight of the corrective torque in (55), >= 0 (``1/sqrt(K)`` of (5)).
    K_nom : (n,) tuple of float
        Nominal stiffness used in (50), >= 0 (decision "K in (50)").
    hidden0, hidden1 : int
        Hidden sizes s0, s1, >= 1.
    seed : int
        Seed of the draw of V0 and V1, >= 0.
    v_scale : float
        V entries are uniform on ``[-v_scale, v_scale]``, > 0.
    A : (n,) tuple of float
        Reference amplitudes [rad].
    offset : (n,) tuple of float
        Reference centres [rad], ``q_d = offset + A sin(omega t)``; zero for
        the paper's arm, inside the joint limits on a real one.
    omega : float
        Reference angular frequency [rad/s].
    reference : {"internal", "external"}
        Where ``q_d, q_d', q_d''`` come from.
    """

    Lambda: Vec = PAPER_LAMBDA
    Kv: Vec = PAPER_KV
    Ku: Vec = (5.0, 5.0)
    Kf: Vec = PAPER_KF
    Gamma0: float = 10.0
    Gamma1: float = 20.0
    k: float = 0.1
    sigma_mod: float = 0.0
    M0: float = 0.0
    M1: float = 0.0
    r_dead: float = 0.0
    k_pred: float = 0.0
    tau_lag: float = 0.0
    gamma: float = PAPER_GAMMA
    K_nom: Vec = PAPER_K_NOM
    hidden0: int = 10
    hidden1: int = 10
    seed: int = 0
    v_scale: float = 1.0

    #: Named variants; every one is the same law with some gains changed.
    #: ``composite-tuned`` holds the open settings chosen by the gains study
    #: (docs/studies/gains.md; Kv and Lambda stay the paper's), the norm bounds
    #: chosen by the long-run study and the fast damping chosen by the frontier
    #: study, ``rigid-tuned`` the same without the corrective torque; ``composite-lag``
    #: adds the lag normalisation and the rates it allows (:data:`LAG_SETTINGS`), ``rigid-lag``
    #: adds it to ``rigid-tuned`` (:data:`RIGID_LAG_SETTINGS`).
    PRESETS = {
        "composite": {},
        "rigid": {"gamma": 0.0},                  # Theorem 3.1 NN + fast damping
        "pd": {"gamma": 0.0, "Gamma0": 0.0},      # tau = Kv r - Kf z'
        "lambda-literal": {"Lambda": (20.0, 1.0)},  # the paper's Lambda as printed
        "composite-tuned": TUNED,
        "rigid-tuned": {**TUNED, "gamma": 0.0},
        "composite-lag": {**TUNED_GAINS, **TUNED_LAW, **LAG_SETTINGS},
        "rigid-lag": {**TUNED, **RIGID_LAG_SETTINGS},
    }
    SEQUENCES = _VECTOR_GAINS + ("A", "offset")
    LABEL = "composite controller"

    @property
    def n(self) -> int:
        """Number of joints (the length of Lambda)."""
        return len(self.Lambda)

    def problems(self) -> list:
        """Everything out of range, as messages naming the field and value (empty if none)."""
        found = []
        n = len(self.Lambda) if isinstance(self.Lambda, tuple) else 0
        if n < 1:
            found.append(f"Lambda = {self.Lambda!r} must be a non-empty tuple")
        scalars = _SCALAR_GAINS + ROBUST_SETTINGS
        found += self.bound_problems(_VECTOR_GAINS + ("A", "offset"), n, scalars + ("v_scale", "omega"),
                                     _BOUNDS)
        for name in ("hidden0", "hidden1", "seed"):
            v = getattr(self, name)
            least = 0 if name == "seed" else 1
            if not isinstance(v, int) or isinstance(v, bool) or v < least:
                found.append(f"{name} = {v!r} must be an integer >= {least}")
        return found + self.reference_problems()

# ---------------------------------------------------------------- the equations, one by one
def sgn(v: float) -> float:
    """``sgn`` of (33) with ``sgn(0) = 0``."""
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


def tracking_errors(qd: Sequence[float], dqd: Sequence[float], q: Sequence[float],
                    dq: Sequence[float], Lambda: Sequence[float]) -> Tuple[Vec, Vec]:
    """Tracking error (11) ``e = q_d - q`` and filtered error (12) ``r = e' + Lambda e``.

    All arguments and both results have shape (n,).
    """
    e = tuple([a - b for a, b in zip(qd, q)])
    r = tuple([(a - b) + lam * ei for a, b, lam, ei in zip(dqd, dq, Lambda, e)])
    return e, r


def nn_input_x(ddqd: Sequence[float], dqd: Sequence[float], dq: Sequence[float],
               q: Sequence[float]) -> Vec:
    """Input of the rigid network (33): ``[q_d''; q_d'; q'; q; sgn(q'); 1]``, shape (5n+1,)."""
    return (*ddqd, *dqd, *dq, *q, *map(sgn, dq), 1.0)


def nn_input_y(tau0: Sequence[float], q: Sequence[float], dq: Sequence[float],
               W1: np.ndarray) -> Vec:
    """Input of the corrective network (47): ``[tau0; q; q'; vec(W1); 1]``, shape (3n+s1 n+1,).

    ``W1`` has shape (s1, n); ``vec`` stacks its columns.
    """
    return (*tau0, *q, *dq, *np.asarray(W1).T.reshape(-1).tolist(), 1.0)


def tau0_law(F0: Sequence[float], Kv: Sequence[float], r: Sequence[float]) -> Vec:
    """Rigid control (35): ``tau0 = F0^ + Kv r`` with ``F0^ = W0^T sigma(V0^T x)`` (33), (n,)."""
    return tuple([f + kv * ri for f, kv, ri in zip(F0, Kv, r)])


def phi_rate(tau0: Sequence[float], K_nom: Sequence[float], z: Sequence[float]) -> Vec:
    """Fictitious-variable dynamics (50): ``phi' = tau0 - K_nom z``, (n,)."""
    return tuple([t0 - kk * zi for t0, kk, zi in zip(tau0, K_nom, z)])


def tau1_law(F1: Sequence[float], Ku: Sequence[float], phi: Sequence[float]) -> Vec:
    """Corrective control (48): ``tau1 = F1^ + Ku phi`` with ``F1^ = W1^T sigma(V1^T y)``, (n,)."""
    return tuple([f + ku * p for f, ku, p in zip(F1, Ku, phi)])


def fast_damping(Kf: Sequence[float], dz: Sequence[float]) -> Vec:
    """Fast control (14): ``tauf = Kf (q' - qf') = -Kf z'``, (n,)."""
    return tuple([-kf * v for kf, v in zip(Kf, dz)])


def total_torque(tau0: Sequence[float], tau1: Sequence[float], gamma: float,
                 tauf: Sequence[float]) -> Vec:
    """Overall control (55): ``tau = tau0 + gamma tau1 + tauf``, (n,).

    At ``gamma == 0`` the corrective term is left out rather than multiplied by
    zero, so the rigid and PD presets are exactly their laws even if tau1 is
    not finite.
    """
    if gamma == 0.0:
        return tuple([a + c for a, c in zip(tau0, tauf)])
    return tuple([a + gamma * b + c for a, b, c in zip(tau0, tau1, tauf)])


def composite_signal(r: Sequence[float], phi_rate: Sequence[float], Kv: Sequence[float],
                     k_pred: float) -> Vec:
    """W0's adaptation signal of the composite law (docs/model.md, section 3.8), (n,).

    ``v0 = r - k_pred eps`` with ``eps = W0^T sigma(V0^T x) - K_nom z``, the rigid network's
    error as a prediction of the torque the springs apply to the links (the right-hand side
    of the link equation (2)). By (35) and (50), ``eps = phi' - Kv r``, so it needs no
    signal beyond the sample's.
    """
    return tuple([ri - k_pred * (pr - kv * ri) for ri, pr, kv in zip(r, phi_rate, Kv)])


def lag_scale(phi_rate: Sequence[float], tau_lag: float) -> float:
    """The factor of the lag normalisation on both networks' laws (docs/model.md, section 3.9).

    ``1 / (1 + |phi'|^2 / tau_lag^2)`` with ``phi' = tau0 - K_nom z`` (50), (n,): how far the
    spring torque lags the rigid law's demand. The rigid network's law (56) presumes the
    springs deliver tau0; while they lag, its gradient is not the rigid model's, so both laws
    run on a slower clock. In (0, 1]; 1 with ``tau_lag = 0`` (off).
    """
    if tau_lag == 0.0:
        return 1.0
    lag2 = 0.0
    for rate in phi_rate:
        lag2 += rate * rate
    return 1.0 / (1.0 + lag2 / (tau_lag * tau_lag))


def xi_norm(r: Sequence[float], phi: Sequence[float], gamma: float) -> float:
    """``|xi|`` with ``xi = [r; phi]`` (Euclidean); ``|r|`` at gamma = 0 (module docstring)."""
    s = 0.0
    for v in r:
        s += v * v
    if gamma != 0.0:
        for v in phi:
            s += v * v
    return math.sqrt(s)


# ------------------------------------------------------------------------- the controller
class CompositeNNController(SampledController):
    """Sampled-data composite NN controller, eqs. (11)-(59).

    :meth:`output` returns the torque (55); the internal reference is that of
    section 2.

    State: ``W0`` (s0, n), ``W1`` (s1, n), ``phi`` (n,) — all zero after
    :meth:`reset` (Remark 2: it starts as the PD law) — and the fixed ``V0``
    (5n+1, s0), ``V1`` (3n+s1 n+1, s1) drawn from ``params.seed``.

    Used as every :class:`~controller_fmu.sampled.SampledController`:
    :meth:`output` at each communication point, then :meth:`advance` over the step.

    Parameters
    ----------
    params : CompositeParams, optional
        Defaults to ``CompositeParams()``; validated.
    """

    STATE_FORMAT = "composite-nn-controller"
    STATE_VERSION = 1
    #: Where each signal of the sample sits in :attr:`packed_sample`: ``key -> (first, stop)``
    #: as multiples ``(a, b)`` of n for vectors, ``(offset, None)`` past the vectors (``10 n``) for scalars.
    PACKED_LAYOUT = {"tau": (0, 1), "e": (1, 2), "r": (2, 3), "phi": (3, 4), "tau0": (4, 5), "tau1": (5, 6),
                     "tauf": (6, 7), "phi_rate": (7, 8), "v1": (8, 9), "q_d": (9, 10),
                     "xi": (0, None), "W0_norm": (1, None), "W1_norm": (2, None)}

    def __init__(self, params: Optional[CompositeParams] = None) -> None:
        self._configure(CompositeParams() if params is None else params)
        self.reset()

    # --------------------------------------------------------------- configuration
    def _configure(self, params: CompositeParams, V0=None, V1=None) -> None:
        params.validate()
        n, s0, s1 = params.n, params.hidden0, params.hidden1
        shapes = [(5 * n + 1, s0), (3 * n + s1 * n + 1, s1)]
        if V0 is None or V1 is None:
            V0, V1 = draw_first_layers(params.seed, shapes, params.v_scale)
        for name, V, shape in (("V0", V0, shapes[0]), ("V1", V1, shapes[1])):
            if np.shape(V) != shape:
                raise StateError(f"{name} has shape {np.shape(V)}, expected {shape}")
        # checked first, so a rejected configuration leaves the controller as it was
        self.params = params
        self.n = n
        self._layer0 = HiddenLayer(V0)
        self._layer1 = HiddenLayer(V1)
        self._x = np.zeros(shapes[0][0])
        self._x[-1] = 1.0
        self._y = np.zeros(shapes[1][0])
        self._y[-1] = 1.0
        self._W0T = np.zeros((n, s0))
        # vec(W1) is a slice of y (47): W1^T's rows are W1's columns, so the
        # weights live in the network input and y never has to be re-packed.
        self._W1flat = self._y[3 * n:3 * n + s1 * n]
        self._W1T = self._W1flat.reshape(n, s1)
        self._W0flat = self._W0T.reshape(-1)
        self._F = np.zeros(n)
        self._scratch = np.zeros((n, 1))
        self._work0 = np.zeros((n, s0))
        self._work1 = np.zeros((n, s1))
        self._before0 = np.zeros((n, s0))
        self._before1 = np.zeros((n, s1))
        p = params
        self._Lambda, self._Kv, self._Ku, self._Kf, self._K_nom = (
            tuple([float(v) for v in getattr(p, name)]) for name in _VECTOR_GAINS)
        self._reference = SineReference(tuple([float(a) for a in p.A]), float(p.omega),
                                        tuple([float(c) for c in p.offset]))
        self._kernels = compiled_kernels()
        if self._kernels is not None:
            self._share_one_buffer(n, s0, s1)

    def _share_one_buffer(self, n: int, s0: int, s1: int) -> None:
        """Make every array of the law a view of one buffer, the kernels' only array argument."""
        p = self.params
        offsets = self._kernels.layout(n, s0, s1).tolist()
        buf = self._buf = np.zeros(offsets[-1])
        scalars = {"omega": self._reference.omega, "offset": float(any(self._reference.offset))}
        for i, name in enumerate(self._kernels.SCALARS):
            buf[i] = scalars[name] if name in scalars else float(getattr(p, name))
        part = dict(zip(("gains", "ref", "inp", "x", "y", "sigma0", "sigma1", "out", "w0t", "before0",
                         "before1", "half_vt0", "half_vt1"), zip(offsets, offsets[1:])))

        def view(name, value=None):
            a, b = part[name]
            if value is not None:
                buf[a:b] = np.ravel(value)
            return buf[a:b]
        view("gains", [self._Lambda, self._Kv, self._Ku, self._Kf, self._K_nom])
        view("ref", [self._reference.A, p.offset])
        self._inp_flat = view("inp")
        self._x = view("x", self._x)
        self._y = view("y", self._y)
        self._W1flat = self._y[3 * n:3 * n + s1 * n]
        self._W1T = self._W1flat.reshape(n, s1)
        self._layer0.sigma = view("sigma0", self._layer0.sigma)
        self._layer1.sigma = view("sigma1", self._layer1.sigma)
        # written by every sample: the sample dict keeps a reference, dropped on rollback
        self._packed = view("out")
        self._W0flat = view("w0t", self._W0T)
        self._W0T = self._W0flat.reshape(n, s0)
        self._before0 = view("before0").reshape(n, s0)
        self._before1 = view("before1").reshape(n, s1)
        view("half_vt0", self._layer0._half_VT)
        view("half_vt1", self._layer1._half_VT)
        self._sizes = (n, s0, s1)

    def reset(self) -> None:
        """Zero W0, W1 and phi (Remark 2) and forget the last sample and inputs."""
        n = self.n
        self._W0T.fill(0.0)
        self._W1T.fill(0.0)
        self._phi = [0.0] * n
        self._layer0.sigma.fill(0.0)
        self._layer1.sigma.fill(0.0)
        zero = (0.0,) * n
        self._time = 0.0
        self._fresh = False      # whether the held sample belongs to the current time
        self._inputs = None      # (q, dq, qf, dqf, external reference or None) of the last output()
        self._sample = {"e": zero, "r": zero, "phi": zero, "tau0": zero, "tau1": zero,
                        "tauf": zero, "tau": zero, "phi_rate": zero, "v1": zero, "q_d": zero, "xi": 0.0,
                        "W0_norm": 0.0, "W1_norm": 0.0}

    # ------------------------------------------------------------------- read-outs
    @property
    def V0(self) -> np.ndarray:
        """Fixed input weights of the rigid network, (5n+1, s0), read-only."""
        return self._layer0.V

    @property
    def V1(self) -> np.ndarray:
        """Fixed input weights of the corrective network, (3n+s1 n+1, s1), read-only."""
        return self._layer1.V

    @property
    def W0(self) -> np.ndarray:
        """Copy of the rigid network's output weights, (s0, n)."""
        return self._W0T.T.copy()

    @property
    def W1(self) -> np.ndarray:
        """Copy of the corrective network's output weights, (s1, n)."""
        return self._W1T.T.copy()

    @property
    def phi(self) -> Vec:
        """Current fictitious variable (50), (n,)."""
        return tuple(self._phi)

    @property
    def packed_sample(self) -> Optional[np.ndarray]:
        """The last sample as one array (:attr:`PACKED_LAYOUT`), when the compiled kernel made it; else None."""
        return self._packed if self._lazy else self._sample_dict.get("packed")

    # The compiled path leaves a sample in its packed form (_lazy) and makes the
    # dict of tuples only when something reads it; within an FMU's step nothing does.
    _lazy = False

    @property
    def _sample(self) -> Dict[str, object]:
        if self._lazy:
            self._lazy = False
            n = self.n
            v = self._packed.tolist()
            self._sample_dict = {
                "e": tuple(v[n:2 * n]), "r": tuple(v[2 * n:3 * n]), "phi": tuple(v[3 * n:4 * n]),
                "tau0": tuple(v[4 * n:5 * n]), "tau1": tuple(v[5 * n:6 * n]), "tauf": tuple(v[6 * n:7 * n]),
                "tau": tuple(v[0:n]), "phi_rate": tuple(v[7 * n:8 * n]), "v1": tuple(v[8 * n:9 * n]),
                "q_d": tuple(v[9 * n:10 * n]),
                "xi": v[10 * n], "W0_norm": v[10 * n + 1], "W1_norm": v[10 * n + 2], "packed": self._packed,
            }
        return self._sample_dict

    @_sample.setter
    def _sample(self, value: Dict[str, object]) -> None:
        self._lazy = False
        self._sample_dict = value

    @property
    def diagnostics(self) -> Dict[str, object]:
        """Quantities of the last sample: ``e, r, q_d, phi, tau0, tau1, tauf`` ((n,) tuples)
        and the Frobenius norms ``W0_norm, W1_norm`` of the weights used for it."""
        s = self._sample
        return {"e": s["e"], "r": s["r"], "q_d": s["q_d"], "phi": s["phi"], "tau0": s["tau0"],
                "tau1": s["tau1"], "tauf": s["tauf"],
                "W0_norm": s["W0_norm"], "W1_norm": s["W1_norm"]}

    # ------------------------------------------------------------------ the control law
    def _compute(self, t: float) -> Vec:
        if self._kernels is not None:
            return self._compute_compiled(t)
        q, dq, qf, dqf, ref = self._inputs
        qd, dqd, ddqd = self._reference.evaluate(t) if ref is None else ref
        n = self.n
        e, r = tracking_errors(qd, dqd, q, dq, self._Lambda)
        # (33), (35): rigid network and rigid control
        self._x[:] = nn_input_x(ddqd, dqd, dq, q)
        sigma0 = self._layer0.activate(self._x)
        F0 = np.dot(self._W0T, sigma0, self._F).tolist()
        tau0 = tau0_law(F0, self._Kv, r)
        # (47), (48): corrective network; y[3n:-1] already holds vec(W1)
        self._y[:3 * n] = (*tau0, *q, *dq)
        sigma1 = self._layer1.activate(self._y)
        F1 = np.dot(self._W1T, sigma1, self._F).tolist()
        phi = tuple(self._phi)
        tau1 = tau1_law(F1, self._Ku, phi)
        # (14), (16), (55)
        z = tuple([a - b for a, b in zip(qf, q)])
        dz = tuple([a - b for a, b in zip(dqf, dq)])
        tauf = fast_damping(self._Kf, dz)
        gamma = self.params.gamma
        tau = total_torque(tau0, tau1, gamma, tauf)
        self._sample = {
            "e": e, "r": r, "phi": phi, "tau0": tau0, "tau1": tau1, "tauf": tauf, "tau": tau,
            "phi_rate": phi_rate(tau0, self._K_nom, z),
            "v1": tuple([a + b for a, b in zip(phi, r)]),
            "q_d": tuple(qd),
            "xi": xi_norm(r, phi, gamma),
            "W0_norm": math.sqrt(np.dot(self._W0flat, self._W0flat)),
            "W1_norm": math.sqrt(np.dot(self._W1flat, self._W1flat)),
        }
        self._time = t
        self._fresh = True
        return tau

    def _compute_compiled(self, t: float) -> Vec:
        """:meth:`_compute` by the compiled kernel; the sample also keeps its packed form."""
        q, dq, qf, dqf, ref = self._inputs
        if ref is None:
            self._inp_flat[:5 * self.n] = (*q, *dq, *qf, *dqf, *self._phi)
        else:
            self._inp_flat[:] = (*q, *dq, *qf, *dqf, *self._phi, *ref[0], *ref[1], *ref[2])
        packed = self._packed
        n, s0, s1 = self._sizes
        self._kernels.sample_buffer(t, ref is None, self._buf, n, s0, s1)
        self._lazy = True
        self._time = t
        self._fresh = True
        return tuple(packed[:n].tolist())

    def _advance_compiled(self, h: float) -> None:
        """:meth:`advance` by the compiled kernel, from the held sample in its packed form."""
        self._ensure_sample(h)
        if not self._lazy:
            s = self._sample_dict
            if s.get("packed") is None:  # a sample restored by set_state() or rollback(): packed again
                self._packed[:] = [*s["tau"], *s["e"], *s["r"], *s["phi"], *s["tau0"], *s["tau1"], *s["tauf"],
                                   *s["phi_rate"], *s["v1"], *s["q_d"], s["xi"], s["W0_norm"], s["W1_norm"]]
                s["packed"] = self._packed
        n, s0, s1 = self._sizes
        self._kernels.advance_buffer(self._buf, n, s0, s1, h)
        self._phi = [ph + h * rate for ph, rate in zip(self._phi, self._packed[7 * n:8 * n].tolist())]
        self._time = self._time + h
        self._fresh = False

    def advance(self, h: float) -> None:
        """Integrate W0 (56), W1 (57) and phi (50) over ``[t, t + h]``.

        Uses the sample of the last :meth:`output` (inputs and sampled signals
        held). Discretisation: ``phi += h (tau0 - K_nom z)`` and, for W, the
        exact solution of the held linear law (module docstring, "Discretisation")::

            c = k Gamma |xi|
            W <- exp(-c h) W + (1 - exp(-c h)) / c * Gamma sigma v^T

        with ``v = r`` for W0 (``r - k_pred eps`` with the composite adaptation,
        :func:`composite_signal`) and ``v = phi + r`` for W1 (W1 is held at
        gamma = 0, see the module docstring). The robust laws change this as
        :func:`controller_fmu.nn.robust_layer_update` says: ``c`` gains
        ``Gamma sigma_mod``, the step runs over ``kappa(|r|) h`` (dead-zone, times
        :func:`lag_scale` with the lag normalisation)
        and is projected onto ``|W0| <= M0``, ``|W1| <= M1``. If no output() was
        computed at the current time (two advances in a row), it is computed
        first from the held inputs, as an FMU does when its inputs are not set.

        Parameters
        ----------
        h : float
            Step [s], finite and >= 0.
        """
        if self._kernels is not None:  # the same law, leaks and dead-zone included, in the kernel
            self._advance_compiled(h)
            return
        s = self._sample_to_advance(h)
        p = self.params
        xi = s["xi"]
        # e-modification (56)-(57), plus the robust laws of docs/model.md, section 3.7
        leak0, leak1 = p.k * p.Gamma0 * xi, p.k * p.Gamma1 * xi
        if p.sigma_mod != 0.0:
            leak0 += p.Gamma0 * p.sigma_mod
            leak1 += p.Gamma1 * p.sigma_mod
        kappa = deadzone_scale(math.sqrt(sum([v * v for v in s["r"]])), p.r_dead) if p.r_dead else 1.0
        if p.tau_lag != 0.0:
            kappa = kappa * lag_scale(s["phi_rate"], p.tau_lag)
        v0 = s["r"] if p.k_pred == 0.0 else composite_signal(s["r"], s["phi_rate"], self._Kv, p.k_pred)
        robust_layer_update(self._W0T, self._layer0.sigma, v0, leak0, p.Gamma0, h, self._scratch,
                            self._work0, p.M0, kappa, self._before0)
        if p.gamma != 0.0:
            robust_layer_update(self._W1T, self._layer1.sigma, s["v1"], leak1, p.Gamma1, h, self._scratch,
                                self._work1, p.M1, kappa, self._before1)
        self._phi = [ph + h * rate for ph, rate in zip(self._phi, s["phi_rate"])]
        self._time = self._time + h
        self._fresh = False

    # ------------------------------------------------------------------ save / restore
    def get_state(self) -> Dict[str, object]:
        """Everything that determines the future outputs, as plain Python data.

        Keys: ``format, version, params`` (dict), ``V0, V1, W0, W1`` (nested
        lists, paper orientation), ``phi, time, fresh``, ``inputs`` (the held
        inputs or None), ``sample`` (the held sampled signals, including
        ``sigma0, sigma1``). Restoring it with :meth:`set_state` reproduces the
        continuation bit for bit.
        """
        sample = {key: (list(v) if isinstance(v, tuple) else float(v)) for key, v in self._sample.items()
                  if key != "packed"}
        sample["sigma0"] = self._layer0.sigma.tolist()
        sample["sigma1"] = self._layer1.sigma.tolist()
        return {
            **self._state_header(),
            "V0": self.V0.tolist(), "V1": self.V1.tolist(),
            "W0": self._W0T.T.tolist(), "W1": self._W1T.T.tolist(),
            "phi": list(self._phi), "time": self._time, "fresh": self._fresh, "sample": sample,
        }

    def set_state(self, state: Dict[str, object]) -> None:
        """Restore a state from :meth:`get_state` (parameters included).

        Raises
        ------
        StateError
            If the state is malformed or its arrays do not fit its parameters.
        """
        def read(state):
            params = CompositeParams.from_dict(state["params"])
            V0 = np.array(state["V0"], dtype=np.float64)
            V1 = np.array(state["V1"], dtype=np.float64)
            W0 = np.array(state["W0"], dtype=np.float64)
            W1 = np.array(state["W1"], dtype=np.float64)
            n, s0, s1 = params.n, params.hidden0, params.hidden1
            for name, arr, shape in (("W0", W0, (s0, n)), ("W1", W1, (s1, n))):
                if arr.shape != shape:
                    raise StateError(f"{name} has shape {arr.shape}, expected {shape}")
            phi = [float(v) for v in state["phi"]]
            sample_in = state["sample"]
            sigma0 = np.array(sample_in["sigma0"], dtype=np.float64)
            sigma1 = np.array(sample_in["sigma1"], dtype=np.float64)
            if len(phi) != n or sigma0.shape != (s0,) or sigma1.shape != (s1,):
                raise StateError("phi, sigma0 or sigma1 has the wrong length")
            sample = {key: float_vector(sample_in[key], n, f"sample {key!r}")
                      for key in ("e", "r", "phi", "tau0", "tau1", "tauf", "tau", "phi_rate", "v1")}
            for key in ("xi", "W0_norm", "W1_norm"):
                sample[key] = float(sample_in[key])
            sample["q_d"] = self._read_reference(sample_in, state, n)
            return params, V0, V1, W0, W1, phi, sigma0, sigma1, sample, self._read_held(state, n)

        params, V0, V1, W0, W1, phi, sigma0, sigma1, sample, held = self._read_state(state, read)
        self._configure(params, V0, V1)
        self._W0T[...] = W0.T
        self._W1T[...] = W1.T
        self._phi = phi
        self._layer0.sigma[...] = sigma0
        self._layer1.sigma[...] = sigma1
        self._restore_held(sample, *held)

    def advance_is_atomic(self) -> bool:
        """Whether :meth:`advance` either fails before changing anything or succeeds.

        True on the compiled path: everything that can raise (the step's
        checks, the sample when none is fresh) comes before the kernel, which
        cannot raise, and what follows it are assignments. A host then needs
        no :meth:`checkpoint` to undo a failed advance.
        """
        return self._kernels is not None

    def checkpoint(self) -> tuple:
        """A cheap in-memory copy of the evolving state, for :meth:`rollback`.

        Unlike :meth:`get_state` it is not JSON-able and does not cover the
        parameters (a rollback keeps them); it is what a host needs to undo
        one step.
        """
        # _sample and _inputs are replaced, never mutated, so references do;
        # the activations change only when advance() has to sample first
        sigmas = None if self._fresh else (self._layer0.sigma.copy(), self._layer1.sigma.copy())
        return (self._W0T.copy(), self._W1T.copy(), list(self._phi), sigmas,
                self._sample, self._inputs, self._time, self._fresh)

    def rollback(self, checkpoint: tuple) -> None:
        """Return to the state of a :meth:`checkpoint` of this configuration."""
        W0T, W1T, phi, sigmas, sample, inputs, t, fresh = checkpoint
        self._W0T[...] = W0T
        self._W1T[...] = W1T
        self._phi = list(phi)
        if sigmas is not None:
            self._layer0.sigma[...] = sigmas[0]
            self._layer1.sigma[...] = sigmas[1]
        if "packed" in sample:
            # its packed form is the buffer later samples overwrote: rebuilt from the tuples if needed
            sample = {key: v for key, v in sample.items() if key != "packed"}
        self._sample, self._inputs, self._time, self._fresh = sample, inputs, t, fresh
