"""Butcher tableaus of explicit embedded Runge–Kutta pairs, as data.

A :class:`ButcherTableau` holds everything an integrator needs to take one
step of an explicit embedded pair and to interpolate inside it: the nodes,
the stage matrix, the weights, the error weights and the dense output as a
matrix of polynomial coefficients.  Integrators are assembled from parts (a
tableau and a :class:`~hierflat.sim.stepsize.StepSizeController`); the plain
numpy integrator :func:`hierflat.sim.reference.integrate` is one, and the
arrays are meant to be emitted as constants into compiled code.

Conventions (``s`` stages, ``k_i = f(t + c_i h, y + h Σ_j a_ij k_j)``):

* ``y_new = y + h Σ_i b_i k_i``;
* the local error estimate is ``err = h Σ_i b_error[i] k_i`` where
  ``b_error = b − b̂`` (``b̂``: the embedded weights);
* for an FSAL pair the last row of ``a`` equals ``b`` and ``c[-1] = 1``: the
  last stage is ``f(t + h, y_new)`` and is the next step's first stage, so a
  step costs ``s − 1`` new evaluations;
* the dense output is ``y(t + θh) = y + h Σ_i k_i Σ_j P[i, j] θ^(j+1)``
  with ``P = dense`` of shape ``(s_dense, q)``.  When ``s_dense > s`` the
  interpolant needs extra stages (DOP853), computed after an accepted step
  as ``k_i = f(t + c_extra[i−s] h, y + h Σ_j a_extra[i−s, j] k_j)`` for
  ``i = s, ..., s_dense − 1`` (``a_extra`` has ``s_dense`` columns and is
  strictly lower triangular in the full stage numbering).

Three pairs are provided: :data:`DOPRI5` (Dormand–Prince 5(4) with Hairer's
``contd5`` interpolant, the pair of hierflat's compiled engine),
:data:`TSIT5` (Tsitouras 5(4) with its 4th-order interpolant) and
:data:`DOP853` (Dormand–Prince 8(5,3) with its 7th-order interpolant, the
coefficients of :mod:`scipy.integrate`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from .._frozen import FrozenMap
from .._provenance import import_digest

#: The digest of this file as imported (part of the kernel cache's key: :mod:`hierflat._provenance`).
SOURCE_DIGEST = import_digest(__file__)

__all__ = ["ButcherTableau", "DOPRI5", "DOPRI5_CONTD5_D", "TSIT5", "DOP853", "TABLEAUS", "ERROR_COMBINATIONS"]

#: How the error vectors of a tableau combine into one error norm (see
#: :meth:`hierflat.sim.stepsize.StepSizeController.error_norm`):
#: ``"rms"`` — the RMS norm of ``err`` alone; ``"dop853"`` — Hairer's DOP853
#: rule ``‖e5‖² / sqrt(‖e5‖² + 0.01 ‖e3‖²)`` (RMS norms of the scaled 5th- and
#: 3rd-order estimates), which behaves like an ``O(h^8)`` estimate.
ERROR_COMBINATIONS = ("rms", "dop853")


def _ro(a, ndim: int, what: str) -> np.ndarray:
    arr = np.array(a, dtype=float)
    if arr.ndim != ndim:
        raise ValueError(f"ButcherTableau.{what} must be a {ndim}-D array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"ButcherTableau.{what} has non-finite entries; give finite coefficients")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class ButcherTableau:
    """An explicit embedded Runge–Kutta pair with a dense output.

    Parameters
    ----------
    name : str
    order : int
        Order of the propagated solution (weights ``b``).
    error_order : int
        The error norm is assumed to scale like ``h^(error_order + 1)``:
        the step size controller uses the exponent ``−1/(error_order + 1)``.
        4 for the 5(4) pairs; 7 for DOP853 (as Hairer's code and scipy).
    c : (s,) ndarray
        Nodes; ``c = a·1`` (row-sum condition).
    a : (s, s) ndarray
        Stage matrix, strictly lower triangular.
    b : (s,) ndarray
        Weights of the propagated solution.
    b_error : (s,) ndarray
        ``b − b̂``: the local error estimate is ``h Σ_i b_error[i] k_i``.
    fsal : bool
        First same as last: the last row of ``a`` is ``b`` and ``c[-1] = 1``.
    dense : (s_dense, q) ndarray
        ``P``: ``y(t + θh) = y + h Σ_i k_i Σ_j P[i, j] θ^(j+1)``.  Rows
        ``s..s_dense−1`` weigh the extra stages of ``a_extra``.
    dense_order : int
        Order of the dense output (uniformly in θ ∈ [0, 1]).
    embedded_orders : tuple of int
        Orders of the embedded solutions: ``(4,)`` for a 5(4) pair, ``(5, 3)``
        for DOP853 (``b − b_error`` and ``b − b_error3``).
    b_error3 : (s,) ndarray or None
        A second error vector (DOP853: ``b − b̂₃``, the 3rd-order estimator).
    error_combination : str
        One of :data:`ERROR_COMBINATIONS`: how ``err`` (and ``err3``) give
        the error norm.
    c_extra : (s_dense − s,) ndarray
        Nodes of the extra stages of the dense output (empty if none).
    a_extra : (s_dense − s, s_dense) ndarray
        Their coefficients in the full stage numbering (empty if none).

    Examples
    --------
    >>> from hierflat.sim.tableau import DOPRI5
    >>> DOPRI5.stages, DOPRI5.fsal, DOPRI5.dense.shape
    (7, True, (7, 4))
    >>> bool(np.allclose(DOPRI5.dense_weights(1.0), DOPRI5.b))
    True
    """

    name: str
    order: int
    error_order: int
    c: np.ndarray
    a: np.ndarray
    b: np.ndarray
    b_error: np.ndarray
    fsal: bool
    dense: np.ndarray
    dense_order: int = 0
    embedded_orders: tuple[int, ...] = ()
    b_error3: np.ndarray | None = None
    error_combination: str = "rms"
    c_extra: np.ndarray = field(default_factory=lambda: np.zeros(0))
    a_extra: np.ndarray | None = None

    def __post_init__(self):
        c = _ro(self.c, 1, "c")
        s = c.size
        if s < 1:
            raise ValueError("ButcherTableau needs at least one stage: give c of length s >= 1")
        a = _ro(self.a, 2, "a")
        b = _ro(self.b, 1, "b")
        be = _ro(self.b_error, 1, "b_error")
        if a.shape != (s, s) or b.shape != (s,) or be.shape != (s,):
            raise ValueError(
                f"ButcherTableau with {s} nodes needs a of shape ({s}, {s}) and b, b_error of shape ({s},); "
                f"got a {a.shape}, b {b.shape}, b_error {be.shape}"
            )
        if np.any(np.triu(a) != 0.0):
            raise ValueError("ButcherTableau.a must be strictly lower triangular (an explicit method)")
        be3 = None
        if self.b_error3 is not None:
            be3 = _ro(self.b_error3, 1, "b_error3")
            if be3.shape != (s,):
                raise ValueError(f"ButcherTableau.b_error3 must have shape ({s},), got {be3.shape}")
        if self.error_combination not in ERROR_COMBINATIONS:
            raise ValueError(f"error_combination must be one of {ERROR_COMBINATIONS}, got {self.error_combination!r}")
        if (self.error_combination == "dop853") != (be3 is not None):
            raise ValueError('error_combination "dop853" needs b_error3, and b_error3 needs "dop853"')
        if self.fsal and not (c[-1] == 1.0 and np.array_equal(a[-1], b)):
            raise ValueError("an FSAL tableau needs c[-1] == 1 and a[-1] == b (the last stage at y_new)")
        ce = _ro(self.c_extra, 1, "c_extra")
        sd = s + ce.size
        ae = _ro(np.zeros((0, sd)) if self.a_extra is None else self.a_extra, 2, "a_extra")
        if ae.shape != (ce.size, sd):
            raise ValueError(f"ButcherTableau.a_extra must have shape ({ce.size}, {sd}), got {ae.shape}")
        if np.any(np.triu(ae, k=s) != 0.0):
            raise ValueError("ButcherTableau.a_extra must be strictly lower triangular in the full stage numbering")
        P = _ro(self.dense, 2, "dense")
        if P.shape[0] != sd or P.shape[1] < 1:
            raise ValueError(f"ButcherTableau.dense must have shape ({sd}, q) with q >= 1, got {P.shape}")
        for name, v in (("order", self.order), ("error_order", self.error_order), ("dense_order", self.dense_order)):
            if not (isinstance(v, int) and v >= 0):
                raise ValueError(f"ButcherTableau.{name} must be a non-negative int, got {v!r}")
        set_ = object.__setattr__
        for name, v in (("c", c), ("a", a), ("b", b), ("b_error", be), ("b_error3", be3)):
            set_(self, name, v)
        set_(self, "c_extra", ce)
        set_(self, "a_extra", ae)
        set_(self, "dense", P)
        set_(self, "embedded_orders", tuple(int(o) for o in self.embedded_orders))

    @property
    def stages(self) -> int:
        """``s``: the stages of one step (with the FSAL stage)."""
        return self.c.size

    @property
    def dense_stages(self) -> int:
        """``s_dense``: the stages the dense output weighs (``s`` plus the extra ones)."""
        return self.dense.shape[0]

    @property
    def evaluations_per_step(self) -> int:
        """New right-hand-side evaluations of one step attempt: ``s − 1`` for FSAL, else ``s``."""
        return self.stages - 1 if self.fsal else self.stages

    @property
    def c_dense(self) -> np.ndarray:
        """(s_dense,) nodes of all stages, those of the step and then the extra ones."""
        out = np.concatenate([self.c, self.c_extra])
        out.setflags(write=False)
        return out

    @property
    def a_dense(self) -> np.ndarray:
        """(s_dense, s_dense) stage matrix of all stages (``a`` padded, then ``a_extra``)."""
        s, sd = self.stages, self.dense_stages
        out = np.zeros((sd, sd))
        out[:s, :s] = self.a
        out[s:] = self.a_extra
        out.setflags(write=False)
        return out

    def dense_weights(self, theta) -> np.ndarray:
        """Weights ``w(θ) = P·[θ, θ², ..., θ^q]`` with ``y(t + θh) = y + h Σ_i w_i(θ) k_i``.

        Parameters
        ----------
        theta : float or (m,) array_like
            Fractions of the step, normally in [0, 1].

        Returns
        -------
        (s_dense,) or (m, s_dense) ndarray
        """
        th = np.asarray(theta, dtype=float)
        powers = th[..., None] ** np.arange(1, self.dense.shape[1] + 1)
        return powers @ self.dense.T


def _f(x) -> float:
    return float(Fraction(x))


def _fr(rows) -> np.ndarray:
    return np.array([[_f(x) for x in r] for r in rows])


# ----------------------------------------------------------------------------- DOPRI5
# Dormand & Prince (1980), the coefficients of Hairer's DOPRI5 code (and of hierflat's compiled engine).
_DP_C = ["0", "1/5", "3/10", "4/5", "8/9", "1", "1"]
_DP_A = [
    [],
    ["1/5"],
    ["3/40", "9/40"],
    ["44/45", "-56/15", "32/9"],
    ["19372/6561", "-25360/2187", "64448/6561", "-212/729"],
    ["9017/3168", "-355/33", "46732/5247", "49/176", "-5103/18656"],
    ["35/384", "0", "500/1113", "125/192", "-2187/6784", "11/84"],
]
_DP_B = ["35/384", "0", "500/1113", "125/192", "-2187/6784", "11/84", "0"]
_DP_E = ["71/57600", "0", "-71/16695", "71/1920", "-17253/339200", "22/525", "-1/40"]
# Hairer's contd5: r5 = h Σ d_i k_i (d2 = 0)
_DP_D = [
    "-12715105075/11282082432",
    "0",
    "87487479700/32700410799",
    "-10690763975/1880347072",
    "701980252875/199316789632",
    "-1453857185/822651844",
    "69997945/29380423",
]


def _contd5_matrix() -> np.ndarray:
    # contd5: y(θ) = y + θ(u + (1−θ)(B + θ(u − g − B + (1−θ) r))) with u = y_new − y = h Σ b_i k_i,
    # B = h k1 − u, g = h k7, r = h Σ d_i k_i.  Expanded in powers of θ:
    #   θ: h k1;  θ²: 3u − 2 h k1 − g + r;  θ³: h k1 − 2u + g − 2r;  θ⁴: r
    b = [Fraction(x) for x in _DP_B]
    d = [Fraction(x) for x in _DP_D]
    e1 = [Fraction(int(i == 0)) for i in range(7)]
    e7 = [Fraction(int(i == 6)) for i in range(7)]
    cols = [
        e1,
        [3 * b[i] - 2 * e1[i] - e7[i] + d[i] for i in range(7)],
        [e1[i] - 2 * b[i] + e7[i] - 2 * d[i] for i in range(7)],
        d,
    ]
    return np.array([[float(col[i]) for col in cols] for i in range(7)])


def _lower(rows, s: int) -> np.ndarray:
    a = np.zeros((s, s))
    for i, r in enumerate(rows):
        a[i, : len(r)] = [_f(x) if isinstance(x, str) else x for x in r]
    return a


#: Dormand–Prince 5(4), FSAL, 7 stages, with Hairer's ``contd5`` dense output (order 4).
DOPRI5 = ButcherTableau(
    name="DOPRI5",
    order=5,
    error_order=4,
    c=np.array([_f(x) for x in _DP_C]),
    a=_lower(_DP_A, 7),
    b=np.array([_f(x) for x in _DP_B]),
    b_error=np.array([_f(x) for x in _DP_E]),
    fsal=True,
    dense=_contd5_matrix(),
    dense_order=4,
    embedded_orders=(4,),
)

#: Hairer's ``contd5`` coefficients d1..d7 (d2 = 0): ``r5 = h Σ d_i k_i`` (for tests and code generation).
DOPRI5_CONTD5_D = np.array([_f(x) for x in _DP_D])
DOPRI5_CONTD5_D.setflags(write=False)

# ----------------------------------------------------------------------------- TSIT5
# Ch. Tsitouras, "Runge–Kutta pairs of order 5(4) satisfying only the first column simplifying
# assumption", Comput. Math. Appl. 62 (2011) 770–775: Table 1 (c, a, b, b̂) and the interpolant's
# polynomials b_i(θ) = Σ_j r_ij θ^j (4th order).  The weights b are the last row of a (FSAL).
_TS_C = [0.0, 0.161, 0.327, 0.9, 0.9800255409045097, 1.0, 1.0]
_TS_A = [
    [],
    [0.161],
    [-0.008480655492356989, 0.335480655492357],
    [2.897153057105493, -6.359448489975075, 4.3622954328695815],
    [5.325864828439257, -11.748883564062828, 7.4955393428898365, -0.09249506636175525],
    [5.86145544294642, -12.92096931784711, 8.159367898576159, -0.071584973281401, -0.028269050394068383],
    [0.09646076681806523, 0.01, 0.4798896504144996, 1.379008574103742, -3.290069515436081, 2.324710524099774],
]
_TS_B = [*_TS_A[6], 0.0]
# b̂ − b of the paper's embedded 4th-order weights (b̂7 = 1/66); b_error = b − b̂ is its negative
_TS_BHAT_MINUS_B = [
    -0.00178001105222577714,
    -0.0008164344596567469,
    0.007880878010261995,
    -0.1447110071732629,
    0.5823571654525552,
    -0.45808210592918697,
    0.015151515151515152,
]
# r_ij, j = 1..4
_TS_R = [
    [1.0, -2.763706197274826, 2.9132554618219126, -1.0530884977290216],
    [0.0, 0.13169999999999998, -0.2234, 0.1017],
    [0.0, 3.9302962368947516, -5.941033872131505, 2.490627285651253],
    [0.0, -12.411077166933676, 30.33818863028232, -16.548102889244902],
    [0.0, 37.50931341651104, -88.1789048947664, 47.37952196281928],
    [0.0, -27.896526289197286, 65.09189467479366, -34.87065786149661],
    [0.0, 1.5, -4.0, 2.5],
]

#: Tsitouras 5(4), FSAL, 7 stages, with its 4th-order dense output.
TSIT5 = ButcherTableau(
    name="TSIT5",
    order=5,
    error_order=4,
    c=np.array(_TS_C),
    a=_lower(_TS_A, 7),
    b=np.array(_TS_B),
    b_error=-np.array(_TS_BHAT_MINUS_B),
    fsal=True,
    dense=np.array(_TS_R),
    dense_order=4,
    embedded_orders=(4,),
)


# ----------------------------------------------------------------------------- DOP853
def _dop853() -> ButcherTableau:
    # The coefficients of scipy.integrate's DOP853 (from Hairer's code), not retyped.  scipy's
    # stages: K[0..11] the 12 stages, K[12] = f(t + h, y_new) (its row of A is B: FSAL), K[13..15]
    # the 3 extra stages of the dense output.  Its interpolant (Dop853DenseOutput) is
    #   y(θ) = y + θ(F0 + (1−θ)(F1 + θ(F2 + (1−θ)(F3 + θ(F4 + (1−θ)(F5 + θ F6))))))
    # with F0 = Δ, F1 = h k0 − Δ, F2 = 2Δ − h(k12 + k0), F3..F6 = h D·K and Δ = h Σ b_i k_i:
    # every F_m is linear in the h k_i, so the interpolant is a P matrix (16, 7).
    from scipy.integrate._ivp import dop853_coefficients as dc

    s = dc.N_STAGES + 1  # 13
    sd = dc.N_STAGES_EXTENDED  # 16
    A = np.asarray(dc.A, dtype=float)
    C = np.asarray(dc.C, dtype=float)
    b = np.zeros(s)
    b[: dc.N_STAGES] = dc.B
    a = A[:s, :s].copy()
    bd = np.zeros(sd)
    bd[:s] = b
    e0 = np.eye(sd)[0]
    e12 = np.eye(sd)[s - 1]
    F = [bd, e0 - bd, 2.0 * bd - e0 - e12, *np.asarray(dc.D, dtype=float)]
    # the polynomial multiplying F_m, from the nesting above: θ for F0, then times (1−θ) for odd m
    # and times θ for even m (θ(1−θ), θ²(1−θ), θ²(1−θ)², ..., θ⁴(1−θ)³)
    q = dc.INTERPOLATOR_POWER
    P = np.zeros((sd, q))
    poly = np.polynomial.Polynomial
    th, one_minus = poly([0.0, 1.0]), poly([1.0, -1.0])
    basis = th
    for m, Fm in enumerate(F):
        if m > 0:
            basis = basis * (one_minus if m % 2 == 1 else th)
        coef = np.zeros(q + 1)
        coef[: basis.coef.size] = basis.coef
        P += np.outer(Fm, coef[1:])
    return ButcherTableau(
        name="DOP853",
        order=8,
        error_order=7,
        c=C[:s].copy(),
        a=a,
        b=b,
        b_error=np.asarray(dc.E5, dtype=float),
        fsal=True,
        dense=P,
        dense_order=7,
        embedded_orders=(5, 3),
        b_error3=np.asarray(dc.E3, dtype=float),
        error_combination="dop853",
        c_extra=C[s:sd].copy(),
        a_extra=A[s:sd, :sd].copy(),
    )


#: Dormand–Prince 8(5,3), 12 stages plus the FSAL stage (13), 3 extra stages for the 7th-order dense
#: output; error norm by Hairer's combination of the 5th- and 3rd-order estimates.
DOP853 = _dop853()

#: The tableaus by name (read-only).
TABLEAUS = FrozenMap({t.name: t for t in (DOPRI5, TSIT5, DOP853)})
