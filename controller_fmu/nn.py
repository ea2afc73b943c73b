"""First-layer-fixed MLP of the paper, eqs. (7)-(10), (32)-(33), (47).

The paper's networks are three-layer perceptrons whose input-to-hidden weights
``V`` are "selected randomly and not tuned"; only the output layer ``W`` adapts::

    F^ = W^T sigma(V^T x)                                                (9), (33)

Conventions used throughout this package
----------------------------------------
* ``sigma`` is the logistic sigmoid ``1 / (1 + exp(-a))``, applied elementwise.
* ``V`` has shape ``(m, s)`` (m inputs, s hidden units) as in the paper's
  ``V^T x``; ``W`` has shape ``(s, n)`` (n outputs), so ``F^ = W^T sigma`` has
  shape ``(n,)``.
* The input bias of (7) is folded into ``V`` as in (9): the constant ``1`` is
  the *last* entry of the input vectors x (33) and y (47), and the last row of
  ``V`` holds the hidden biases ``d_j``.
* There is no output bias ``theta_k``: the hidden layer is not augmented with a
  constant unit. The specification sizes y (47) with ``vec(W1)`` of ``s1 * n``
  entries, which fixes ``W1`` to shape ``(s1, n)``; ``W0`` follows the same rule.

Draw of V (docs/model.md, section 3.2: seeded; decision "two input layers")
--------------------------------------------------------------------------
Every entry of ``V0`` then ``V1`` is drawn independently and uniformly on
``[-v_scale, v_scale]`` as ``v_scale * (2 u - 1)``, with ``u`` the successive
outputs of ``random.Random(seed).random()``, ``V0`` first, each matrix in
row-major order (input index outer, hidden index inner). That generator's
``random()`` stream for an integer seed is guaranteed by the Python language
to stay the same across versions and platforms, and ``2 u - 1`` is exact, so
the same seed gives the same first layers everywhere, without numpy.
"""
from __future__ import annotations

import math
import random
from typing import List, Optional, Sequence, Tuple

import numpy as np


def sigmoid(a: float) -> float:
    """Logistic sigmoid of a scalar, ``1 / (1 + exp(-a))``; never overflows.

    Parameters
    ----------
    a : float

    Returns
    -------
    float
        In ``[0, 1]``.
    """
    # tanh form: math.exp(-a) raises OverflowError for a < -709.
    return 0.5 + 0.5 * math.tanh(0.5 * a)


def draw_first_layers(seed: int, shapes: Sequence[Tuple[int, int]], v_scale: float = 1.0
                      ) -> List[np.ndarray]:
    """Draw the fixed input-layer matrices ``V0, V1, ...`` from one seeded stream.

    Parameters
    ----------
    seed : int
        Seed of ``random.Random``; the same seed always gives the same matrices.
    shapes : sequence of (m, s)
        Shape of each matrix, drawn in this order.
    v_scale : float
        Half-width of the uniform distribution.

    Returns
    -------
    list of ndarray
        One float64 array per entry of ``shapes``.
    """
    rng = random.Random(seed)
    out = []
    for m, s in shapes:
        values = [v_scale * (2.0 * rng.random() - 1.0) for _ in range(m * s)]
        out.append(np.array(values, dtype=np.float64).reshape(m, s))
    return out


class HiddenLayer:
    """The fixed first layer ``x -> sigma(V^T x)`` with preallocated buffers.

    Parameters
    ----------
    V : array_like, shape (m, s)
        Input-layer weights (bias in the last row). Copied.

    Attributes
    ----------
    V : ndarray, shape (m, s)
        Read-only copy of the weights as given.
    sigma : ndarray, shape (s,)
        The activation of the last :meth:`activate` call (overwritten by the next).
    """

    def __init__(self, V) -> None:
        V = np.array(V, dtype=np.float64)
        if V.ndim != 2 or V.shape[0] < 1 or V.shape[1] < 1:
            raise ValueError(f"V must be a non-empty matrix, got shape {V.shape}")
        V.setflags(write=False)
        self.V = V
        # sigma(a) = 1/2 + 1/2 tanh(a/2); halving V is exact in binary, so
        # tanh((V/2)^T x) equals tanh((V^T x)/2) bit for bit and saves a call.
        self._half_VT = np.ascontiguousarray(0.5 * V.T)
        self.sigma = np.zeros(V.shape[1])

    @property
    def n_inputs(self) -> int:
        return self.V.shape[0]

    @property
    def n_hidden(self) -> int:
        return self.V.shape[1]

    def activate(self, x: np.ndarray) -> np.ndarray:
        """Compute ``sigma(V^T x)`` into :attr:`sigma` and return it.

        Parameters
        ----------
        x : ndarray, shape (m,)

        Returns
        -------
        ndarray, shape (s,)
            The internal buffer :attr:`sigma` (no allocation).
        """
        out = self.sigma
        np.dot(self._half_VT, x, out)
        np.tanh(out, out)
        np.multiply(out, 0.5, out)
        np.add(out, 0.5, out)
        return out


def emod_gains(rate: float, h: float) -> Tuple[float, float]:
    """Exact zero-order-hold coefficients of ``W' = A - rate W`` over a step ``h``.

    With ``A`` and ``rate >= 0`` held over ``[t, t + h]`` the solution is
    ``W(t + h) = decay W(t) + gain A`` with ``decay = exp(-rate h)`` and
    ``gain = (1 - exp(-rate h)) / rate`` (``= h`` at ``rate = 0``).

    Parameters
    ----------
    rate : float
        The e-modification rate ``k Gamma |xi|`` [1/s], >= 0.
    h : float
        Step [s].

    Returns
    -------
    decay, gain : float
    """
    if rate > 0.0:
        x = rate * h
        return math.exp(-x), -math.expm1(-x) / rate
    return 1.0, h


def output_layer_update(WT: np.ndarray, sigma: np.ndarray, v: Sequence[float], rate: float,
                        Gamma: float, h: float, scratch: np.ndarray, work: np.ndarray) -> None:
    """Advance ``W' = Gamma sigma v^T - rate W`` (eqs. (56)-(57)) over ``h``, in place.

    Parameters
    ----------
    WT : ndarray, shape (n, s)
        The transpose of ``W`` (so rows are the per-output weight vectors);
        overwritten.
    sigma : ndarray, shape (s,)
        Held hidden activation.
    v : sequence of float, length n
        Held error signal (``r`` for (56), ``phi + r`` for (57)).
    rate : float
        ``k Gamma |xi|``.
    Gamma : float
        Adaptation gain (``Gamma = Gamma I``).
    h : float
        Step [s].
    scratch, work : ndarray, shapes (n, 1) and (n, s)
        Work buffers (so the hot path allocates nothing); ``scratch`` is a
        column, so that ``scratch * sigma`` broadcasts to the outer product.
    """
    decay, gain = emod_gains(rate, h)
    g = gain * Gamma
    for i in range(len(v)):
        scratch[i, 0] = g * v[i]
    # positional out= and a broadcast product: at these sizes keyword
    # parsing and ufunc.outer cost more than the arithmetic
    np.multiply(WT, decay, WT)
    np.multiply(scratch, sigma, work)
    np.add(WT, work, WT)


# ------------------------------------------------------------------ robust adaptation
#: ``epsilon`` of the smooth projection (:func:`project_increment`): the
#: projection starts to act at ``|W| = M / sqrt(1 + epsilon)`` (0.953 M) and
#: has removed the whole outward part of the update at ``|W| = M``.
PROJECTION_EPSILON = 0.1


def deadzone_scale(r_norm: float, width: float) -> float:
    """Factor of the continuous dead-zone on ``|r|``: 0 up to ``width``, 1 from ``2 width``.

    ``kappa(|r|) = min(1, max(0, |r| / width - 1))``; ``width = 0`` switches the
    dead-zone off (always 1). Linear in between, so the law stays Lipschitz
    in ``r`` (a hard switch would chatter at ``|r| = width`` under noise).

    Parameters
    ----------
    r_norm : float
        ``|r|``, Euclidean [rad/s].
    width : float
        Dead-zone width ``d`` [rad/s], >= 0.

    Returns
    -------
    float
        In ``[0, 1]``.
    """
    if width <= 0.0:
        return 1.0
    return min(1.0, max(0.0, r_norm / width - 1.0))


def project_increment(WT: np.ndarray, before: np.ndarray, bound: float) -> None:
    """Smooth norm-ball projection of the step ``WT - before``, in place on ``WT``.

    The discrete form of the projection operator of Pomet & Praly (1992) in the
    form of Lavretsky & Gibson (2011)::

        f(W) = ((1 + eps) |W|^2 - M^2) / (eps M^2)         (0 at M/sqrt(1+eps), 1 at M)
        dW  <- dW - f(W) <dW, W> / |W|^2 W   if f(W) > 0 and <dW, W> > 0

    (``|.|`` Frobenius, ``eps`` = :data:`PROJECTION_EPSILON`). The part of the
    step that points out of the ball is scaled down as ``|W|`` nears ``M`` and
    removed at ``M``; what points inwards or along the sphere is kept, so the
    law is unchanged inside ``M / sqrt(1 + eps)`` and Lipschitz everywhere. A
    finite step along the sphere still grows ``|W|`` by second order in the
    step, so the result is finally scaled back onto ``|W| <= M`` if it left
    it: that keeps the bound exact for any input, at a cost of O(h^2).

    Parameters
    ----------
    WT : ndarray
        The weights after the unconstrained step; overwritten.
    before : ndarray, same shape
        The weights before the step (``|before| <= M`` assumed).
    bound : float
        ``M`` > 0.
    """
    w2 = float(np.vdot(before, before))
    m2 = bound * bound
    f = ((1.0 + PROJECTION_EPSILON) * w2 - m2) / (PROJECTION_EPSILON * m2)
    if f > 0.0:
        np.subtract(WT, before, WT)          # WT holds the step dW now
        outward = float(np.vdot(WT, before))
        if outward > 0.0:
            WT -= (min(f, 1.0) * outward / w2) * before
        WT += before
    norm2 = float(np.vdot(WT, WT))
    if norm2 > m2:
        WT *= bound / math.sqrt(norm2)


def robust_layer_update(WT: np.ndarray, sigma: np.ndarray, v: Sequence[float], rate: float,
                        Gamma: float, h: float, scratch: np.ndarray, work: np.ndarray,
                        bound: float = 0.0, scale: float = 1.0,
                        before: Optional[np.ndarray] = None) -> None:
    """:func:`output_layer_update` with a dead-zone factor and a norm bound.

    Advances ``W' = Proj_M(kappa (Gamma sigma v^T - rate W))`` over ``h``:
    the held linear law is integrated exactly over ``kappa h`` (a factor
    ``kappa`` on the whole right-hand side is a slower clock, and every step
    stays a convex combination of ``W`` and the held equilibrium, as in
    :func:`emod_gains`), then the step is projected
    (:func:`project_increment`). With ``bound = 0`` and ``scale = 1`` this
    is :func:`output_layer_update`, operation for operation.

    Parameters
    ----------
    WT, sigma, v, rate, Gamma, h, scratch, work
        As :func:`output_layer_update`; ``rate`` is the whole leak
        ``Gamma (k |xi| + sigma_mod)``.
    bound : float
        Norm bound ``M`` of the projection; 0 switches it off.
    scale : float
        Dead-zone factor ``kappa`` in ``[0, 1]`` (:func:`deadzone_scale`).
    before : ndarray, optional
        Buffer of ``WT``'s shape for the weights before the step (needed
        when ``bound > 0``).
    """
    if scale <= 0.0:
        return
    if bound > 0.0:
        before[...] = WT
    output_layer_update(WT, sigma, v, rate, Gamma, h if scale == 1.0 else scale * h, scratch, work)
    if bound > 0.0:
        project_increment(WT, before, bound)
