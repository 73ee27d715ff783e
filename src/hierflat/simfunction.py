"""Simulation functions and interfaces (paper Lemma 1, Theorem 2, eqs. 3–7).

Given the concrete system Σ1 (eq. 1) and an abstraction Σ2 (eq. 2) built by
:func:`hierflat.abstraction.abstract`, this module finds

* a gain K and a matrix M ≻ 0 with (Lemma 1, eq. 3)

      M ≽ CᵀC,    (A + BK)ᵀM + M(A + BK) ≼ −2λM,

* the simulation function ``V(z, ξ) = √((Pz − ξ)ᵀ M (Pz − ξ))`` and the
  interface ``u = Rv + Qz + K(ξ − Pz)`` of Theorem 2, eq. (4),
* ``γ(‖v‖) = ‖√M (BR − PG)‖₂ ‖v‖ / λ`` (eq. 5) and the bound (eq. 7)

      ‖y(t) − η(t)‖ ≤ max{V(z(0), ξ(0)), γ(‖v‖∞)}.

Sign convention: Theorem 1 writes ``AP = PF − BQ`` and Theorem 2
``PF = AP + BQ``; they are the same equation, and the Q stored in the
:class:`~hierflat.abstraction.Abstraction` is used unchanged in eq. (4).  With
it the tracking error ``e = ξ − Pz`` obeys exactly

    ė = (A + BK) e + (BR − PG) v,    y − η = C e,

so ``V = ‖√M e‖`` satisfies ``V̇ ≤ −λV + λγ(‖v(t)‖)``, hence
``V(t) ≤ e^{−λt} V(0) + (1 − e^{−λt}) γ(‖v‖∞)`` and, because
``‖Ce‖ ≤ ‖√M e‖`` when ``M ≽ CᵀC``, the bound (7).  (The paper's "γ(‖v‖) <
V(z, ξ)" is the condition under which V decreases.)

The LMIs are solved with Clarabel through cvxpy, in the change of variables
``W = M⁻¹, Y = KW``.  The solver's status is never trusted: M, K and R are
recomputed from its W and Y, and :func:`certify_lemma1` checks eq. (3) with
numpy eigenvalues before a design is returned.
"""

from __future__ import annotations

import functools
import math
import time
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np
import scipy.linalg as sla

from ._frozen import ReadOnlyArrays
from .abstraction import Abstraction, abstract, brunovsky_chains
from .errors import InfeasibleLMIError
from .systems import LinearSystem, as_linear_system

if TYPE_CHECKING:
    import control
    from numpy.typing import ArrayLike

    SystemLike = LinearSystem | control.StateSpace | tuple

__all__ = [
    "Certificate",
    "SimulationFunction",
    "certify_lemma1",
    "simulation_function",
    "default_R_rule",
    "min_gamma_R",
    "min_gamma_R_range",
    "zero_lag_R",
    "gamma_gain",
    "bound_of",
]

RRule = Literal["min_gamma", "zero_lag", "given"]

#: LMI margins tried in turn: the LMIs are solved for decay λ(1+δ) and
#: M ≽ (1+δ)CᵀC so that the certificate at λ holds strictly.
_MARGINS = (1e-6, 1e-4, 1e-2)
#: Default bound on cond(M̃) (in reference coordinates) for blocks that are not integrator chains.
_DEFAULT_COND_BOUND = 1e3


def _readonly(a) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


def _sym(X: np.ndarray) -> np.ndarray:
    return 0.5 * (X + X.T)


# --------------------------------------------------------------------------- certificate
@dataclass(frozen=True)
class Certificate:
    """Independent numpy check of Lemma 1, eq. (3), for given M, K and λ.

    Attributes
    ----------
    min_eig_output : float
        Smallest eigenvalue of ``M − CᵀC`` (must be ≥ 0).
    min_eig_decay : float
        Smallest eigenvalue of ``−((A+BK)ᵀM + M(A+BK) + 2λM)`` (must be ≥ 0).
    output_ratio : float
        Largest generalized eigenvalue of ``(CᵀC, M)``, i.e. ``max ‖Ce‖²/(eᵀMe)``:
        ``M ≽ CᵀC`` exactly when it is ≤ 1.  Scale-free version of
        ``min_eig_output``.
    certified_decay : float
        Largest λ' with ``(A+BK)ᵀM + M(A+BK) ≼ −2λ'M`` (the decay rate of V
        that M actually proves).  Scale-free version of ``min_eig_decay``.
    decay : float
        The λ that was asked for.
    spectral_abscissa : float
        Largest real part of the eigenvalues of A + BK.
    positive_definite : bool
        Whether M is symmetric positive definite (Cholesky succeeded).
    tol : float
        Relative tolerance of the test.
    passed : bool
        ``positive_definite and output_ratio ≤ 1 + tol and
        certified_decay ≥ λ(1 − tol)``.  In the form of the raw eigenvalues
        this is ``M − CᵀC ≽ −tol·M`` and
        ``−((A+BK)ᵀM + M(A+BK) + 2λM) ≽ −2λ·tol·M``: the tolerance is
        measured against M itself, which is meaningful even when M is badly
        scaled (as it is for fast integrator chains).
    message : str
        What failed and how to fix it, or "ok".
    """

    min_eig_output: float
    min_eig_decay: float
    output_ratio: float
    certified_decay: float
    decay: float
    spectral_abscissa: float
    positive_definite: bool
    tol: float
    passed: bool
    message: str

    def __bool__(self) -> bool:
        return self.passed


def _pow2_equilibrator(M: np.ndarray) -> np.ndarray | None:
    """Diagonal of powers of two making diag(DMD) ≈ 1 (exact in floating point)."""
    d = np.diag(M)
    if np.any(~np.isfinite(d)) or np.any(d <= 0):
        return None
    return 2.0 ** np.round(-0.5 * np.log2(d))


def certify_lemma1(
    linear_system: SystemLike, M: ArrayLike, K: ArrayLike, decay: float, *, tol: float = 1e-9
) -> Certificate:
    """Check Lemma 1, eq. (3), with numpy, independently of any solver.

    Computes the smallest eigenvalues of ``M − CᵀC`` and of
    ``−((A+BK)ᵀM + M(A+BK) + 2λM)`` and their scale-free forms (see
    :class:`Certificate`).  The generalized eigenvalue problems are solved
    after an exact power-of-two diagonal equilibration of M, which changes
    nothing mathematically (a congruence) but keeps the numbers accurate for
    badly scaled M.

    Parameters
    ----------
    linear_system : LinearSystem, python-control StateSpace or (A, B, C)
    M : (n, n) array_like
    K : (m, n) array_like
    decay : float
        λ > 0.
    tol : float
        Relative tolerance (see :attr:`Certificate.passed`).

    Returns
    -------
    Certificate

    Examples
    --------
    >>> sys = LinearSystem.brunovsky([1])
    >>> certify_lemma1(sys, [[1.0]], [[-3.0]], decay=2.0).passed
    True
    >>> certify_lemma1(sys, [[1.0]], [[-1.0]], decay=2.0).certified_decay
    1.0
    """
    sys = as_linear_system(linear_system)
    A, B, C = sys.A, sys.B, sys.C
    n, m = sys.n, sys.m
    M = np.asarray(M, dtype=float)
    K = np.asarray(K, dtype=float)
    if M.shape != (n, n):
        raise ValueError(f"M has shape {M.shape}; expected ({n}, {n})")
    if K.shape != (m, n):
        raise ValueError(f"K has shape {K.shape}; expected ({m}, {n}) (inputs x states)")
    lam = float(decay)
    Acl = A + B @ K
    abscissa = float(np.max(np.linalg.eigvals(Acl).real))
    finite = bool(np.all(np.isfinite(M)) and np.all(np.isfinite(K)))
    nan = float("nan")
    if not finite:
        msg = "M or K has non-finite entries"
        return Certificate(nan, nan, nan, nan, lam, abscissa, False, tol, False, msg)
    asym = float(np.max(np.abs(M - M.T))) if n else 0.0
    mscale = float(np.max(np.abs(M))) if n else 0.0
    Ms = _sym(M)
    min_out = float(np.linalg.eigvalsh(Ms - C.T @ C).min())
    lyap = Acl.T @ Ms + Ms @ Acl + 2 * lam * Ms
    min_dec = float(np.linalg.eigvalsh(-_sym(lyap)).min())
    pd = asym <= 1e-12 * mscale
    ratio, cert = nan, nan
    d = _pow2_equilibrator(Ms) if pd else None
    if d is not None:
        Mh = Ms * d[:, None] * d[None, :]
        try:
            L = np.linalg.cholesky(Mh)
        except np.linalg.LinAlgError:
            pd = False
        else:
            # numpy's solve, not scipy's solve_triangular: the latter's threaded BLAS call
            # costs milliseconds on a busy machine even for 4 x 4 matrices.
            Ch = C * d[None, :]
            X = np.linalg.solve(L, Ch.T)
            ratio = float(np.linalg.norm(X, 2) ** 2) if X.size else 0.0
            Ah = Acl * d[None, :] / d[:, None]  # D⁻¹ A_cl D
            S = _sym(Mh @ Ah)
            Z = np.linalg.solve(L, np.linalg.solve(L, S).T)
            cert = float(-np.linalg.eigvalsh(_sym(Z)).max())
    else:
        pd = False
    problems = []
    if not pd:
        problems.append("M is not symmetric positive definite")
    else:
        if not ratio <= 1 + tol:
            problems.append(f"M ≽ CᵀC fails (max ‖Ce‖²/eᵀMe = {ratio:.10g} > 1; λmin(M − CᵀC) = {min_out:.3g})")
        if not cert >= lam * (1 - tol):
            problems.append(
                f"the decay inequality (A+BK)ᵀM + M(A+BK) ≼ −2λM fails: M certifies decay "
                f"{cert:.10g} < λ = {lam:g} (λmin = {min_dec:.3g}; spectral abscissa of A+BK "
                f"{abscissa:.6g})"
            )
    passed = not problems
    msg = "ok" if passed else "; ".join(problems)
    return Certificate(min_out, min_dec, ratio, cert, lam, abscissa, bool(pd), float(tol), passed, msg)


# --------------------------------------------------------------------------- R choices
def min_gamma_R(linear_system: SystemLike, abstraction: Abstraction, M: ArrayLike) -> np.ndarray:
    """R of eq. (6), ``R = (BᵀMB)⁻¹ BᵀMPG``: the R that minimises γ of eq. (5) for this M.

    ``√M BR`` is then the orthogonal projection of ``√M PG`` onto
    ``im(√M B)``, which minimises ``‖√M (BR − PG) w‖`` for every w at once,
    hence the induced norm in eq. (5).

    Examples
    --------
    >>> sys = LinearSystem.brunovsky([2])
    >>> min_gamma_R(sys, abstract(sys), [[2.0, 0.5], [0.5, 1.0]]).tolist()
    [[0.5]]
    """
    sys = as_linear_system(linear_system)
    M = np.asarray(M, dtype=float)
    B = sys.B
    PG = abstraction.P @ abstraction.G
    return np.linalg.solve(B.T @ M @ B, B.T @ M @ PG)


def min_gamma_R_range(chain_gain: ArrayLike, decay: float) -> tuple[float, float]:
    """The range of eq. (6)'s R over every M that certifies ``decay`` for one integrator chain.

    For a chain of length r (``ξ⁽ʳ⁾ = u``, η = ξ₁, abstraction ż = v) with the
    gain ``u = K_b ξ`` (``K_b`` constant term first), eq. (6) gives
    ``R = (BᵀMB)⁻¹BᵀMPG = M[r−1, 0] / M[r−1, r−1]``, which depends on M.  This
    returns its smallest and largest value over all ``M ≻ 0`` with
    ``(A+BK)ᵀM + M(A+BK) ≼ −2λM`` (``M ≽ CᵀC`` only fixes the scale of M, which
    R does not depend on).  A published R outside the range cannot come from
    eq. (6) with any valid M.

    The two semidefinite programs are solved with Clarabel in the chain's
    time-scale coordinates (``ξ̃ⱼ = ξⱼ/cʲ``, ``c = |det(A+BK)|^(1/r)``) for
    accuracy; the extreme M of each is re-checked with numpy eigenvalues.

    Parameters
    ----------
    chain_gain : (r,) array_like
        ``K_b``, the gain of the chain (constant term first).
    decay : float
        λ.

    Returns
    -------
    (float, float)
        The smallest and the largest R.

    Raises
    ------
    InfeasibleLMIError
        If no M certifies the decay for this gain (A + BK is not faster than −λ).
    """
    import cvxpy as cp

    kb = np.asarray(chain_gain, dtype=float).ravel()
    r = kb.size
    lam = _check_pos(decay, "decay")
    if r < 1 or not np.all(np.isfinite(kb)):
        raise ValueError("chain_gain must be a finite, non-empty vector (K_b, constant term first)")
    chain = LinearSystem.brunovsky([r])
    Acl = chain.A + chain.B @ kb[None, :]
    abscissa = float(np.max(np.linalg.eigvals(Acl).real))
    if abscissa >= -lam:
        raise InfeasibleLMIError(
            f"the chain gain {kb.tolist()} gives closed-loop poles with real part up to {abscissa:.4g}, not faster "
            f"than -λ = {-lam:g}: no M certifies this decay; choose a smaller decay or a faster gain"
        )
    c = abs(float(np.linalg.det(Acl))) ** (1.0 / r)
    s = c ** np.arange(r)
    At = Acl * s[None, :] / s[:, None]
    Mt = cp.Variable((r, r), symmetric=True)
    cons = [At.T @ Mt + Mt @ At + 2 * lam * Mt << 0, Mt >> 0, Mt[r - 1, r - 1] == 1]
    out = []
    for sense in (cp.Minimize, cp.Maximize):
        prob = cp.Problem(sense(Mt[0, r - 1]), cons)
        prob.solve(solver="CLARABEL")
        if Mt.value is None:
            raise InfeasibleLMIError(f"the range of eq. (6)'s R could not be computed (solver status {prob.status})")
        Mv = _sym(Mt.value) * np.outer(1 / s, 1 / s)  # back to ξ coordinates
        Mv = Mv / Mv[r - 1, r - 1]
        lyap = -(Acl.T @ Mv + Mv @ Acl + 2 * lam * Mv)
        if np.min(np.linalg.eigvalsh(_sym(lyap))) < -1e-6 * np.max(np.abs(lyap)):
            raise InfeasibleLMIError("the solver's extreme M does not certify the decay (re-checked with numpy)")
        out.append(float(Mv[r - 1, 0]))
    return out[0], out[1]


def default_R_rule(linear_system: SystemLike) -> Literal["min_gamma", "zero_lag"]:
    """The interface rule ``R="auto"`` resolves to: ``"zero_lag"`` where it exists, else ``"min_gamma"``.

    ``"zero_lag"`` (:func:`zero_lag_R`) needs ``C(A+BK)⁻¹B`` invertible, i.e. as many
    outputs as inputs and no transmission zero of Σ1 at s = 0.  State feedback does
    not move zeros, so this is decided from (A, B, C) alone, before any K is known:
    the Rosenbrock matrix ``[[A, B], [C, 0]]`` must have full rank n + m.

    Why this default: eq. (6) minimises the worst-case γ of bound (7) but leaves a
    constant output lag behind a plan that moves at constant speed (for an
    integrator chain the lag is proportional to the speed), so a run can end far
    from its goal while the bound holds.  ``"zero_lag"`` follows such a plan with no
    steady error at a somewhat larger γ.

    Examples
    --------
    >>> default_R_rule(LinearSystem.brunovsky([4, 2]))
    'zero_lag'
    >>> default_R_rule((np.zeros((2, 2)), np.eye(2)[:, :1], np.eye(2)))   # 2 outputs, 1 input
    'min_gamma'
    """
    sys = as_linear_system(linear_system)
    if sys.p != sys.m:
        return "min_gamma"
    rosenbrock = np.block([[sys.A, sys.B], [sys.C, np.zeros((sys.p, sys.m))]])
    full = np.linalg.matrix_rank(rosenbrock, tol=1e-9 * max(1.0, np.abs(rosenbrock).max())) == sys.n + sys.m
    return "zero_lag" if full else "min_gamma"


def zero_lag_R(linear_system: SystemLike, abstraction: Abstraction, K: ArrayLike) -> np.ndarray:
    """The R that leaves no steady output error under a constant abstract input v.

    With ``e = ξ − Pz``, ``ė = (A+BK)e + (BR − PG)v``; for constant v the
    error settles at ``e∞ = −(A+BK)⁻¹(BR − PG)v`` and ``y − η → Ce∞``.
    ``C e∞ = 0`` for every v exactly when ``C(A+BK)⁻¹(BR − PG) = 0``, i.e.

        R = (C(A+BK)⁻¹B)⁻¹ C(A+BK)⁻¹PG.

    ``C(A+BK)⁻¹B`` is minus the DC gain of the closed loop; it is invertible
    when Σ1 has as many outputs as inputs and no transmission zero at s = 0
    (state feedback does not move zeros).  For an integrator chain of
    length r ≥ 2 with ``K = [k1, …, kr]`` this is ``R = −k2``: a straight-line
    (ramp) plan is then followed without lag.  It buys zero ramp lag, not the
    smallest γ: eq. (6) minimises γ for the same M.

    Examples
    --------
    >>> sys = LinearSystem.brunovsky([4])
    >>> zero_lag_R(sys, abstract(sys), [[-81.0, -108.0, -54.0, -12.0]]).round(9).tolist()
    [[108.0]]
    """
    sys = as_linear_system(linear_system)
    K = np.asarray(K, dtype=float)
    if sys.p != sys.m:
        raise ValueError(
            f"R='zero_lag' needs as many outputs as inputs (got {sys.p} outputs, {sys.m} inputs); use R='min_gamma'"
        )
    Acl = sys.A + sys.B @ K
    PG = abstraction.P @ abstraction.G
    CAinvB = sys.C @ np.linalg.solve(Acl, sys.B)
    CAinvPG = sys.C @ np.linalg.solve(Acl, PG)
    if np.linalg.cond(CAinvB) > 1e12:
        raise ValueError(
            "C(A+BK)⁻¹B is singular: the system has a transmission zero at s = 0, so no R removes the "
            "steady lag; use R='min_gamma'"
        )
    return np.linalg.solve(CAinvB, CAinvPG)


# --------------------------------------------------------------------------- result
@dataclass(frozen=True, eq=False)
class SimulationFunction(ReadOnlyArrays):
    """A certified simulation function of Σ2 by Σ1 with its interface (Theorem 2).

    All arrays are read-only.  Build it with :func:`simulation_function`.

    Attributes
    ----------
    system : LinearSystem
        Σ1.
    abstraction : Abstraction
        Σ2 and the matrices P, Q, G used in eq. (4).
    M : (n, n) ndarray
        Lemma 1's matrix: ``M ≽ CᵀC``, ``(A+BK)ᵀM + M(A+BK) ≼ −2λM``.
    K : (m, n) ndarray
        Feedback gain of the interface.
    R : (m, k) ndarray
        Feed-forward of the interface (see ``R_rule``).
    decay : float
        λ of eq. (3).
    gamma_gain : float
        ``‖√M (BR − PG)‖₂ / λ``, so ``γ(‖v‖) = gamma_gain·‖v‖`` (eq. 5).
    R_rule : {"min_gamma", "zero_lag", "given"}
        How R was chosen.
    K_given : bool
        True when K was supplied (then only M was found).
    region : tuple of float or None
        ``(centre, radius)`` of the pole disk used in synthesis; None when K
        was given.
    blocks : tuple of tuple of int
        State indices of the independent blocks that were designed separately.
    lmi_margin : float
        Largest relative margin δ the LMIs were solved with (λ(1+δ), M ≽ (1+δ)CᵀC).
    tol : float
        Tolerance of :meth:`certificate`.
    solve_time : float
        Seconds spent building and solving the LMIs.
    """

    system: LinearSystem
    abstraction: Abstraction
    M: np.ndarray
    K: np.ndarray
    R: np.ndarray
    decay: float
    gamma_gain: float
    R_rule: RRule
    K_given: bool
    region: tuple[float, float] | None
    blocks: tuple[tuple[int, ...], ...]
    lmi_margin: float
    tol: float
    solve_time: float = field(default=0.0, compare=False)

    def __post_init__(self):
        for name in ("M", "K", "R"):
            object.__setattr__(self, name, _readonly(getattr(self, name)))

    # ------------------------------------------------------------ Theorem 2
    def value(self, z: ArrayLike, xi: ArrayLike) -> float | np.ndarray:
        """The simulation function ``V(z, ξ) = √((Pz − ξ)ᵀ M (Pz − ξ))`` (Theorem 2).

        ``z`` has shape ``(..., p)`` and ``ξ`` shape ``(..., n)``; leading axes
        broadcast (a trajectory gives one value per sample).

        Examples
        --------
        >>> sys = LinearSystem.brunovsky([1])
        >>> sf = simulation_function(sys, decay=1.0)
        >>> float(sf.value([0.0], [0.0]))
        0.0
        """
        if type(z) is np.ndarray and type(xi) is np.ndarray and z.ndim == 1 == xi.ndim:  # (one point)
            e = xi.astype(float, copy=False) - self.abstraction.P @ z.astype(float, copy=False)
            return math.sqrt(max(float(e @ (self.M @ e)), 0.0))
        e = np.asarray(xi, dtype=float) - np.asarray(z, dtype=float) @ self.abstraction.P.T
        q = np.einsum("...i,ij,...j->...", e, self.M, e)
        out = np.sqrt(np.maximum(q, 0.0))
        return float(out) if out.ndim == 0 else out

    def gamma(self, v_norm: float | ArrayLike) -> float | np.ndarray:
        """γ of eq. (5): ``γ(‖v‖) = ‖√M (BR − PG)‖₂ ‖v‖ / λ``.

        The paper writes γ(v); it is a class-K function of the norm ‖v‖,
        linear in it.

        Parameters
        ----------
        v_norm : float or array_like
            ‖v‖ (Euclidean), ≥ 0.
        """
        v = np.asarray(v_norm, dtype=float)
        if np.any(v < 0) or not np.all(np.isfinite(v)):
            raise ValueError("gamma() takes a norm ‖v‖ ≥ 0 (finite); pass np.linalg.norm(v)")
        out = self.gamma_gain * v
        return float(out) if out.ndim == 0 else out

    def bound(self, z0: ArrayLike, xi0: ArrayLike, v_inf: float) -> float:
        """The bound of eq. (7): ``max{V(z0, ξ0), γ(‖v‖∞)}``.

        For Σ2 driven by v(t) from z0 and Σ1 driven by the interface (4) from
        ξ0, ``‖y(t) − η(t)‖`` never exceeds it.

        Parameters
        ----------
        z0 : (p,) array_like
        xi0 : (n,) array_like
        v_inf : float
            ``sup_t ‖v(t)‖`` (or an upper bound on it).
        """
        return bound_of(float(self.value(z0, xi0)), float(self.gamma(v_inf)))

    def bound_over_time(self, t: ArrayLike, z0: ArrayLike, xi0: ArrayLike, v_inf: float, t0: float = 0.0) -> np.ndarray:
        """The decaying form of the bound (7): ``e^{−λ(t−t0)} V(z0, ξ0) + (1 − e^{−λ(t−t0)}) γ(‖v‖∞)``.

        From ``V̇ ≤ −λV + λγ(‖v(t)‖)`` (Lemma 1 with the interface (4), see the
        module notes) the comparison lemma gives ``‖y(t) − η(t)‖ ≤ V(t) ≤`` this
        envelope, which starts at ``V(z0, ξ0)``, tends to ``γ(‖v‖∞)`` and never
        exceeds :meth:`bound`: the bound (7) is its supremum.  It is evaluated with
        what the numpy certificate proves, not with the λ asked for: the decay
        ``λ' = min(λ, certified decay)`` (so γ becomes ``γ·λ/λ'``) and the output
        factor ``√(max ‖Ce‖²/eᵀMe)`` when that exceeds 1; both differ from λ and 1
        by at most the certificate's tolerance when it passes.

        Parameters
        ----------
        t : array_like
            Times, ``≥ t0``.
        z0, xi0 : array_like
            The start of Σ2 and of Σ1 (at ``t0``).
        v_inf : float
            ``sup ‖v(t)‖`` over the run (or an upper bound on it).
        t0 : float
            Start time.

        Returns
        -------
        ndarray
            The envelope at ``t`` (same shape).

        Raises
        ------
        ValueError
            If a time lies before ``t0``, or the certificate fails (there is no bound to give).
        """
        return self.envelope(t, float(self.value(z0, xi0)), v_inf, t0)

    def envelope(self, t: ArrayLike, v0: float, v_inf: float, t0: float = 0.0) -> np.ndarray:
        """:meth:`bound_over_time` from the start value ``V(z0, ξ0) ≤ v0`` instead of the two states.

        Every start with ``V(z0, ξ0) ≤ v0`` gets this envelope (it is increasing in
        ``v0``): a planner uses it to keep a margin for a whole set of starts.  It is
        monotone in ``t`` (decreasing when ``v0`` exceeds the limit it tends to,
        increasing otherwise), so its largest value over an interval is at one end.

        Raises
        ------
        ValueError
            If a time lies before ``t0``, ``v0`` or ``v_inf`` is negative, or the certificate fails.
        """
        tt = np.asarray(t, dtype=float)
        if np.any(tt < t0) or not np.all(np.isfinite(tt)):
            raise ValueError(f"bound_over_time() needs finite times t >= t0 = {t0:g} (the start of the run)")
        if not (np.isfinite(v0) and v0 >= 0.0):
            raise ValueError(f"the start value V(z0, xi0) must be a number >= 0, got {v0!r}")
        lam, scale = self._certified_constants
        g = float(self.gamma(v_inf)) * self.decay / lam
        decay = np.exp(-lam * (tt - t0))
        return scale * (decay * float(v0) + (1.0 - decay) * g)

    @functools.cached_property
    def _certified_constants(self) -> tuple[float, float]:
        # (decay λ' the numpy certificate proves, output factor): checked once per design (M, K, λ are frozen)
        cert = self.certificate()
        if not cert.passed:
            raise ValueError(f"no bound: the certificate of this design fails ({cert.message})")
        return min(self.decay, cert.certified_decay), max(1.0, float(np.sqrt(cert.output_ratio)))

    def interface(self, v: ArrayLike, z: ArrayLike, xi: ArrayLike) -> np.ndarray:
        """The interface of Theorem 2, eq. (4): ``u = Rv + Qz + K(ξ − Pz)``.

        Arguments broadcast over leading axes: ``v (..., k)``, ``z (..., p)``,
        ``ξ (..., n)`` give ``u (..., m)``.
        """
        ab = self.abstraction
        v = np.asarray(v, dtype=float)
        z = np.asarray(z, dtype=float)
        xi = np.asarray(xi, dtype=float)
        return v @ self.R.T + z @ ab.Q.T + (xi - z @ ab.P.T) @ self.K.T

    def certificate(self, tol: float | None = None) -> Certificate:
        """Re-check Lemma 1 (eq. 3) for this M, K, λ with numpy (see :func:`certify_lemma1`)."""
        return certify_lemma1(self.system, self.M, self.K, self.decay, tol=self.tol if tol is None else tol)

    # ------------------------------------------------------------ helpers
    @property
    def closed_loop(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A + BK, BR − PG)``: the error dynamics ``ė = (A+BK)e + (BR − PG)v`` of e = ξ − Pz."""
        A, B = self.system.A, self.system.B
        return A + B @ self.K, B @ self.R - self.abstraction.P @ self.abstraction.G

    def steady_output_error(self, v: ArrayLike) -> np.ndarray:
        """``y − η`` in steady state under a constant abstract input v: ``−C(A+BK)⁻¹(BR − PG)v``.

        Zero for ``R_rule == "zero_lag"``; generally nonzero for eq. (6).
        """
        Acl, Bv = self.closed_loop
        return -self.system.C @ np.linalg.solve(Acl, Bv @ np.asarray(v, dtype=float))

    def __repr__(self) -> str:
        return (
            f"SimulationFunction(n={self.system.n}, decay={self.decay:g}, R_rule={self.R_rule!r}, "
            f"gamma_gain={self.gamma_gain:.6g}, K_given={self.K_given})"
        )


# --------------------------------------------------------------------------- blocks
@dataclass(frozen=True)
class _Block:
    states: tuple[int, ...]
    inputs: tuple[int, ...]
    outputs: tuple[int, ...]
    zs: tuple[int, ...]
    vs: tuple[int, ...]


def _blocks(sys: LinearSystem, ab: Abstraction, K, R) -> list[_Block]:
    """Connected components of the sparsity graph of (A, B, C, P, G, Q, F, H[, K, R])."""
    n, m, q, p, k = sys.n, sys.m, sys.p, ab.p, ab.k
    off = {"x": 0, "u": n, "y": n + m, "z": n + m + q, "v": n + m + q + p}
    parent = list(range(n + m + q + p + k))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    def link(mat, a, b):
        rows, cols = np.nonzero(np.asarray(mat))
        for i, j in zip(rows, cols, strict=True):
            ri, rj = find(off[a] + int(i)), find(off[b] + int(j))
            if ri != rj:
                parent[ri] = rj

    link(sys.A, "x", "x")
    link(sys.B, "x", "u")
    link(sys.C, "y", "x")
    link(ab.P, "x", "z")
    link(ab.G, "z", "v")
    link(ab.Q, "u", "z")
    link(ab.F, "z", "z")
    link(ab.H, "y", "z")
    if K is not None:
        link(K, "u", "x")
    if isinstance(R, np.ndarray):
        link(R, "u", "v")
    groups: dict[int, dict[str, list[int]]] = {}
    for kind, size in (("x", n), ("u", m), ("y", q), ("z", p), ("v", k)):
        for i in range(size):
            root = find(off[kind] + i)
            groups.setdefault(root, {"x": [], "u": [], "y": [], "z": [], "v": []})[kind].append(i)
    comps = [g for g in groups.values() if g["x"]]
    # Components without states can only be abstract inputs with a zero column
    # in G (they do not enter the error dynamics); attach them to the first block.
    loose = sorted(i for g in groups.values() if not g["x"] for i in g["v"])
    if len(comps) > 1 and all(g["u"] and g["y"] for g in comps):
        comps.sort(key=lambda g: g["x"][0])
        comps[0]["v"] = sorted(comps[0]["v"] + loose)
        return [_Block(*(tuple(g[key]) for key in "xuyzv")) for g in comps]
    return [_Block(*(tuple(range(s)) for s in (n, m, q, p, k)))]


# --------------------------------------------------------------------------- LMIs
@dataclass
class _Coords:
    """Σ1 and PG in the coordinates the LMIs are solved in: ξ = T ξ̃, u = σ ũ (σ diagonal)."""

    T: np.ndarray
    Tinv: np.ndarray
    sigma: np.ndarray
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    PG: np.ndarray

    @classmethod
    def make(cls, A, B, C, PG, T, sigma) -> _Coords:
        Tinv = np.linalg.inv(T)
        return cls(T, Tinv, sigma, Tinv @ A @ T, Tinv @ B * sigma[None, :], C @ T, Tinv @ PG)

    def gain_in(self, K: np.ndarray) -> np.ndarray:
        """K̃ = σ⁻¹ K T."""
        return (K @ self.T) / self.sigma[:, None]

    def unscale(self, Wt: np.ndarray, Yt: np.ndarray | None, K_fixed: np.ndarray | None):
        """M = T⁻ᵀ W̃⁻¹ T⁻¹ and K = σ (Ỹ W̃⁻¹) T⁻¹ (or the fixed K, unchanged)."""
        Wt = _sym(Wt)
        ev = np.linalg.eigvalsh(Wt)
        if not np.all(np.isfinite(ev)) or ev.min() <= 0:
            return None, None
        Mt = _sym(np.linalg.inv(Wt))
        M = _sym(self.Tinv.T @ Mt @ self.Tinv)
        if Yt is None:
            return M, K_fixed
        return M, (Yt @ Mt @ self.Tinv) * self.sigma[:, None]


def _chain_coords(A, B, C, PG, chains, c: float) -> _Coords:
    """Time-scale coordinates of integrator chains: ξ_{ij} = c^{j} ξ̃_{ij}, u_i = c^{r_i} ũ_i.

    In them a chain with poles of size ~c has all entries ~c, and M̃ is well
    conditioned although M is not (its entries span c^{2(r−1)}).
    """
    n, m = B.shape
    s = np.ones(n)
    sigma = np.ones(m)
    if c > 0 and np.isfinite(c):
        for chain in chains:
            for j, idx in enumerate(chain):
                s[idx] = c**j
            sigma[int(np.flatnonzero(B[chain[-1]])[0])] = c ** len(chain)
    return _Coords.make(A, B, C, PG, np.diag(s), sigma)


def _reference_coords(A, B, C, PG, lam: float, K, region) -> _Coords:
    """Coordinates in which a reference Lyapunov matrix X is the identity.

    Synthesis: X solves the discrete Riccati equation of the Möbius image
    ``Φ = (A + BK − c)/ρ`` of the pole disk, so the LQR gain of that
    problem puts the poles in the disk and ``ΦᵀXΦ < X`` — which is the disk
    LMI (and implies decay ``−c − ρ``).  Given K: X solves
    ``(A+BK+λ'I)ᵀX + X(A+BK+λ'I) = −I`` with λ' between λ and the spectral
    abscissa.  Systems that are chains in disguise (e.g. single-input
    systems) need M with entries of very different sizes; in these
    coordinates the solver starts from a well-conditioned feasible point.
    Falls back to the given coordinates if the reference cannot be computed.
    """
    n, m = B.shape
    try:
        if K is None:
            c, r = region
            X = sla.solve_discrete_are((A - c * np.eye(n)) / r, B / r, np.eye(n), np.eye(m))
        else:
            Acl = A + B @ K
            alpha = float(np.max(np.linalg.eigvals(Acl).real))
            lam_ref = 0.5 * (lam - alpha)
            X = sla.solve_continuous_lyapunov((Acl + lam_ref * np.eye(n)).T, -np.eye(n))
        X = _sym(X)
        L = np.linalg.cholesky(X)
        T = np.linalg.inv(L).T  # T Tᵀ = X⁻¹
        if not np.all(np.isfinite(T)):
            raise np.linalg.LinAlgError("non-finite reference")
    except (np.linalg.LinAlgError, ValueError):
        T = np.eye(n)
    Bt = np.linalg.solve(T, B)
    norms = np.linalg.norm(Bt, axis=0)
    sigma = np.where(norms > 0, 2.0 ** np.round(-np.log2(np.where(norms > 0, norms, 1.0))), 1.0)
    return _Coords.make(A, B, C, PG, T, sigma)


def _solve_lmi(
    sc: _Coords,
    lam: float,
    delta: float,
    *,
    K_t: np.ndarray | None,
    R_t: np.ndarray | None,
    region: tuple[float, float] | None,
    kappa: float | None,
    use_gamma: bool = True,
):
    """Solve the Lemma 1 LMIs in scaled coordinates; return (W, Y or None, status)."""
    import cvxpy as cp

    A, B, C, PG = sc.A, sc.B, sc.C, sc.PG
    n, m = B.shape
    q, k = C.shape[0], PG.shape[1]
    W = cp.Variable((n, n), symmetric=True)
    cons = []
    if K_t is None:
        Y = cp.Variable((m, n))
        AW = A @ W + B @ Y
    else:
        Y = None
        AW = (A + B @ K_t) @ W
    lam_eff = lam * (1 + delta)
    cons.append(AW + AW.T + 2 * lam_eff * W << 0)
    if q:
        cons.append(cp.bmat([[W, W @ C.T], [C @ W, np.eye(q) / (1 + delta)]]) >> 0)
    else:
        cons.append(W >> 0)
    if K_t is None and region is not None:
        centre, radius = region
        X = AW - centre * W
        cons.append(cp.bmat([[-radius * W, X], [X.T, -radius * W]]) << 0)
    if kappa is not None:
        mu = cp.Variable()
        cons += [W - mu * np.eye(n) >> 0, kappa * mu * np.eye(n) - W >> 0]
    objective = 0
    if use_gamma and k:
        # γ-LMI divided by g = ‖PG‖ (s' = s/g², R' = R/g) so that its numbers are O(1).
        g = float(np.linalg.norm(PG, 2)) or 1.0
        s = cp.Variable()
        X = (B @ cp.Variable((m, k)) if R_t is None else B @ (R_t / g)) - PG / g
        cons.append(cp.bmat([[W, X], [X.T, s * np.eye(k)]]) >> 0)
        objective = s
    prob = cp.Problem(cp.Minimize(objective), cons)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Solution may be inaccurate", category=UserWarning)
        try:
            prob.solve(solver="CLARABEL")
        except cp.error.SolverError as exc:
            return None, None, f"solver error ({exc})"
    status = str(prob.status)
    Wv = W.value
    if Wv is None or status in ("infeasible", "infeasible_inaccurate", "unbounded", "unbounded_inaccurate"):
        return None, None, status
    return np.array(Wv), (None if Y is None else np.array(Y.value)), status


def _diagnose(sc, lam, delta, K_t, R_t, region, kappa) -> str:
    """Name the constraint that makes the LMIs infeasible (called only on failure)."""
    base = f"decay λ = {lam:g}"
    if kappa is not None:
        W, _, _ = _solve_lmi(sc, lam, delta, K_t=K_t, R_t=R_t, region=region, kappa=None, use_gamma=False)
        if W is not None:
            return (
                f"the conditioning bound cond(W̃) ≤ {kappa:g} (cond_bound) cannot hold together with "
                f"{base}; pass a larger cond_bound (or cond_bound=None) or a smaller decay"
            )
    if K_t is None and region is not None:
        W, _, _ = _solve_lmi(sc, lam, delta, K_t=None, R_t=R_t, region=None, kappa=None, use_gamma=False)
        if W is not None:
            c, r = region
            return (
                f"the pole-region (disk) LMI, disk centre {c:g} radius {r:g}, cannot hold together with "
                f"{base} for a common M; loosen the region (larger radius) or use a smaller decay"
            )
    if K_t is not None:
        return (
            f"the decay LMI (A+BK)ᵀM + M(A+BK) ≼ −2λM with M ≽ CᵀC is numerically infeasible for {base} "
            f"(the given K is barely fast enough); use a smaller decay"
        )
    return f"the decay LMI of Lemma 1 (eq. 3) is infeasible for {base}; use a smaller decay"


def _design_block(
    A, B, C, P, G, *, decay, K, R, region, cond_bound, tol
) -> tuple[np.ndarray, np.ndarray, np.ndarray, RRule, float]:
    """Design one block: return (M, K, R, R_rule, margin)."""
    n = A.shape[0]
    PG = P @ G
    chains = brunovsky_chains((A, B, C))
    if cond_bound == "auto":
        kappa = None if chains is not None else _DEFAULT_COND_BOUND
    else:
        kappa = cond_bound
    ab_stub = _PGView(P, G)

    def coords(K_fixed) -> _Coords:
        if chains is not None:
            if K_fixed is None:
                c = abs(region[0])
            else:  # geometric mean of the closed-loop pole magnitudes
                c = float(abs(np.linalg.det(A + B @ K_fixed)) ** (1.0 / n))
            return _chain_coords(A, B, C, PG, chains, c)
        return _reference_coords(A, B, C, PG, decay, K_fixed, region)

    def one_design(K_fixed, R_fixed):
        """Solve with increasing margins until the certificate passes."""
        sc = coords(K_fixed)
        K_t = None if K_fixed is None else sc.gain_in(K_fixed)
        R_t = None if R_fixed is None else R_fixed / sc.sigma[:, None]
        reg = None if K_fixed is not None else region
        last = None
        for delta in _MARGINS:
            Wt, Yt, status = _solve_lmi(sc, decay, delta, K_t=K_t, R_t=R_t, region=reg, kappa=kappa)
            if Wt is None:
                if last is None:
                    raise InfeasibleLMIError(
                        "Lemma 1 LMIs are infeasible (solver status "
                        f"{status!r}): {_diagnose(sc, decay, delta, K_t, R_t, reg, kappa)}"
                    )
                break
            Mb, Kb = sc.unscale(Wt, Yt, K_fixed)
            if Mb is None:
                last = "the solver returned a W that is not positive definite"
                continue
            cert = certify_lemma1((A, B, C), Mb, Kb, decay, tol=tol)
            if cert.passed:
                return Mb, Kb, delta
            last = cert.message
        raise InfeasibleLMIError(
            f"the solver's design fails the independent certificate at decay λ = {decay:g}: {last}. "
            f"Use a smaller decay, a looser pole region or a larger cond_bound"
        )

    if isinstance(R, np.ndarray):
        Mb, Kb, delta = one_design(K, R)
        return Mb, Kb, R, "given", delta
    if R == "min_gamma":
        Mb, Kb, delta = one_design(K, None)
        return Mb, Kb, min_gamma_R((A, B, C), ab_stub, Mb), "min_gamma", delta
    # zero_lag: K is the given one or that of the min-γ synthesis; M is then
    # re-optimised for the zero-lag R.  If that second problem is numerically
    # hard (K barely fast enough), keep the first M: it certifies the same K.
    first = None
    if K is None:
        first = one_design(None, None)
        K1 = first[1]
    else:
        K1 = K
    Rz = zero_lag_R((A, B, C), ab_stub, K1)
    try:
        Mb, Kb, delta = one_design(K1, Rz)
    except InfeasibleLMIError:
        if first is None:
            first = one_design(K1, None)
        Mb, Kb, delta = first
    return Mb, K1, Rz, "zero_lag", delta


@dataclass(frozen=True)
class _PGView:
    """The part of an Abstraction that eqs. (5)–(6) use (P and G of one block)."""

    P: np.ndarray
    G: np.ndarray


def bound_of(value: float, gamma: float) -> float:
    """The bound of eq. (7) from its two terms: ``max{V(z0, ξ0), γ(‖v‖∞)}``.

    The one place the bound is formed (:meth:`SimulationFunction.bound`, a run and a batch use it).

    Examples
    --------
    >>> bound_of(0.2, 0.5)
    0.5
    """
    return max(value, gamma)


def gamma_gain(M, B, R, PG, lam) -> float:
    """The gain of γ in eq. (5): ``‖√M (BR − PG)‖₂ / λ`` (so that γ(‖v‖) = gain · ‖v‖).

    Parameters
    ----------
    M : (n, n) ndarray
        The simulation function's matrix.
    B, R, PG : ndarray
        Σ1's input matrix, the interface's R, and P G of the abstraction.
    lam : float
        The decay rate λ.

    Examples
    --------
    >>> float(gamma_gain(np.eye(1), np.eye(1), np.eye(1), np.zeros((1, 1)), 2.0))
    0.5
    """
    X = B @ R - PG
    if X.size == 0:
        return 0.0
    ev = np.linalg.eigvalsh(_sym(X.T @ M @ X))
    return float(np.sqrt(max(ev.max(), 0.0)) / lam)


def _check_pos(value, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number, got {value!r}") from None
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


def _check_abstraction(sys: LinearSystem, ab: Abstraction, tol: float) -> None:
    if not isinstance(ab, Abstraction):
        raise TypeError(
            f"abstraction must be a hierflat Abstraction (from hierflat.abstraction.abstract), got {type(ab).__name__}"
        )
    same = (
        ab.system.A.shape == sys.A.shape
        and ab.system.B.shape == sys.B.shape
        and ab.system.C.shape == sys.C.shape
        and np.array_equal(ab.system.A, sys.A)
        and np.array_equal(ab.system.B, sys.B)
        and np.array_equal(ab.system.C, sys.C)
    )
    if not same:
        raise ValueError(
            "the abstraction was built for a different system; call abstract(linear_system) on the "
            "system passed to simulation_function"
        )
    rep = ab.verify(tol=max(tol, 1e-9))
    bad = [k for k in ("A P = P F - B Q", "H = C P", "C = H Pi") if rep.residuals[k] > max(tol, 1e-9)]
    if bad:
        raise ValueError(
            "Theorem 2 needs PF = AP + BQ and H = CP, but the abstraction violates "
            + ", ".join(f"{k} (residual {rep.residuals[k]:.2e})" for k in bad)
        )


def simulation_function(
    linear_system: SystemLike,
    abstraction: Abstraction | None = None,
    *,
    decay: float,
    K: ArrayLike | None = None,
    R: Literal["auto", "min_gamma", "zero_lag"] | ArrayLike | None = None,
    region: tuple[float, float] | None = None,
    cond_bound: float | Literal["auto"] | None = "auto",
    split_blocks: bool = True,
    tol: float = 1e-9,
) -> SimulationFunction:
    """Find M, K, R of Lemma 1 / Theorem 2 and certify them (eqs. 3–7).

    Solves the LMIs of Lemma 1 (eq. 3) in the variables ``W = M⁻¹`` and
    ``Y = KW``:

    * ``AW + WAᵀ + BY + YᵀBᵀ + 2λW ≼ 0``   (decay λ of V),
    * ``[[W, WCᵀ], [CW, I]] ≽ 0``          (⇔ ``M ≽ CᵀC``),
    * ``[[W, BR − PG], [(BR − PG)ᵀ, sI]] ≽ 0``, minimising s
      (⇔ ``γ = √s / λ``, eq. 5, with R free or fixed),
    * a **pole-region (disk) LMI** ``[[−ρW, (A+BK−c)W], [·, −ρW]] ≼ 0`` placing
      the eigenvalues of A + BK in the disk of centre c and radius ρ
      (Chilali–Gahinet).  Minimising γ alone is ill-posed (the gains grow
      without bound while γ creeps down to its infimum); the disk is the
      regularizer.  Default: centre ``−3λ``, radius ``2λ`` (the disk through
      ``−λ`` and ``−5λ``).  For a 4-chain with the disk through −λ and
      −(1+2β)λ, γ·λ = ((1+β)/β)²: 4 (β = 1), 2.25 (β = 2, the default),
      1.56 (β = 4), 1.13 (β = 16), while k₁ grows from −12.8 to −1.05e4
      (λ = 1);
    * for blocks that are **not** integrator chains, ``μI ≼ W̃ ≼ κμI``
      (default ``κ = 1e3``): γ alone does not see every direction of M, which
      otherwise blows up or collapses (cond(M) of 1e5 and more on random
      systems, and solver failures).  W̃ is W in *reference coordinates*
      ``ξ = Tξ̃`` in which a reference Lyapunov matrix X is the identity (X
      from the discrete Riccati equation of the disk's Möbius image, or from a
      Lyapunov equation when K is given), so the bound says
      ``μ'X ≼ M ≼ κμ'X``: M keeps the shape of a well-posed reference design
      up to a factor κ, and the solver starts from a well-conditioned
      feasible point even for systems that are chains in disguise.
      Integrator chains are solved in the exact time-scale coordinates
      ``ξ̃_{ij} = ξ_{ij}/c^{j}``, ``ũ_i = u_i/c^{r_i}`` (c = |disk centre|, or
      the geometric mean of the closed-loop pole magnitudes when K is
      given), where M̃ is well conditioned although M is not, and get no κ
      bound by default.

    The solver's status is not trusted.  M = W⁻¹ and K = YM are recomputed,
    R is set by its rule, and :func:`certify_lemma1` must pass; the LMIs are
    solved with a margin δ (decay λ(1+δ), ``M ≽ (1+δ)CᵀC``; δ = 1e-6, then
    1e-4, 1e-2 if the certificate fails).

    **K given** (for example the paper's gains): A + BK must have spectral
    abscissa < −λ; then M is the solution of the same LMIs (without the disk)
    that minimises γ, i.e. the M giving the smallest worst-case bound (7)
    for large inputs, with R by its rule for that M.

    **Block-diagonal systems** (no coupling between groups of states, inputs,
    outputs and abstract variables, e.g. one chain per flat output) are
    designed block by block and assembled (identical blocks are solved once),
    so a 12-state quadrotor costs about what one 4-state chain does.

    Parameters
    ----------
    linear_system : LinearSystem, python-control StateSpace or (A, B, C)
        Σ1 (eq. 1).  (A + λI, B) must be stabilizable.
    abstraction : Abstraction, optional
        Σ2 from :func:`~hierflat.abstraction.abstract`; built if omitted.
    decay : float
        λ > 0 of eq. (3).
    K : (m, n) array_like, optional
        Feedback gain; synthesized when omitted.
    R : {"auto", "min_gamma", "zero_lag"} or (m, k) array_like, optional
        ``"auto"`` (default, also for None): ``"zero_lag"`` where it exists
        (as many outputs as inputs and no transmission zero at s = 0, see
        :func:`default_R_rule`), else ``"min_gamma"``.  The default tracks a
        moving plan without a steady lag; the bound (7) then has a somewhat
        larger γ.
        ``"min_gamma"``: eq. (6), ``R = (BᵀMB)⁻¹BᵀMPG``, the smallest
        worst-case γ for the M found, at the price of a constant output lag
        behind a plan moving at constant speed (the paper's choice; name it
        explicitly to reproduce the paper).
        ``"zero_lag"``: ``R = (C(A+BK)⁻¹B)⁻¹C(A+BK)⁻¹PG`` (see
        :func:`zero_lag_R`), zero steady output error under a constant v
        (no lag behind a straight-line plan) at a larger γ; K is that of the
        min-γ design (or the given one) and M is re-optimised for this R.
        An array: that R (M and, if not given, K are optimised for it).
    region : (centre, radius), optional
        Pole disk for synthesis, ``centre`` real (< 0), ``radius`` > 0; the
        disk must reach left of −λ.  Ignored when K is given.
    cond_bound : float, "auto" or None
        κ in ``cond(W̃) ≤ κ``, in the coordinates the LMIs are solved in
        (reference coordinates, or chain coordinates for integrator chains).
        ``"auto"``: 1e3 for blocks that are not integrator chains, none for
        chains; None: no bound.
    split_blocks : bool
        Design independent blocks separately (default True).
    tol : float
        Tolerance of the certificate (see :class:`Certificate`).

    Returns
    -------
    SimulationFunction

    Raises
    ------
    ValueError
        Bad shapes, λ ≤ 0, a region that cannot contain a closed loop with
        decay λ, or R="zero_lag" for a system with a zero at s = 0.
    InfeasibleLMIError
        The LMIs are infeasible, or a K is given whose A + BK is not faster
        than −λ, or (A + λI, B) is not stabilizable; the message names the
        constraint and suggests a smaller λ, a looser region or a larger κ.

    Examples
    --------
    >>> sys = LinearSystem.brunovsky([4])
    >>> sf = simulation_function(sys, abstract(sys), decay=3.0, R="min_gamma")
    >>> sf.certificate().passed, round(sf.gamma_gain * 3.0, 3)
    (True, 2.25)
    >>> Kb = 1e3 * np.array([[-3.129, -1.678, -0.3294, -0.025]])   # paper, λ = 3
    >>> simulation_function(sys, decay=3.0, K=Kb).certificate().passed
    True
    """
    t_start = time.perf_counter()
    sys = as_linear_system(linear_system)
    n, m = sys.n, sys.m
    lam = _check_pos(decay, "decay λ")
    tol = _check_pos(tol, "tol")
    if abstraction is None:
        abstraction = abstract(sys)
    _check_abstraction(sys, abstraction, tol)
    ab = abstraction
    k = ab.k
    if K is not None:
        K = np.array(K, dtype=float)
        if K.ndim == 1 and m == 1:
            K = K[None, :]
        if K.shape != (m, n) or not np.all(np.isfinite(K)):
            raise ValueError(f"K must be a finite {m} x {n} matrix (inputs x states), got shape {K.shape}")
        alpha = float(np.max(np.linalg.eigvals(sys.A + sys.B @ K).real))
        if not alpha < -lam:
            stab = "A + BK is not Hurwitz (K does not stabilize Σ1)" if alpha >= 0 else "A + BK is too slow"
            raise InfeasibleLMIError(
                f"{stab}: its spectral abscissa is {alpha:.6g} ≥ −λ = {-lam:g}, so no M can certify "
                f"decay λ with this K (Lemma 1 needs A + BK + λI Hurwitz); use decay < {-alpha:.6g} "
                f"or a faster K"
                if alpha < 0
                else f"{stab}: its spectral abscissa is {alpha:.6g} ≥ 0, so no M can certify any decay "
                f"(Lemma 1 needs A + BK + λI Hurwitz); give a stabilizing K or let K be synthesized"
            )
    if R is None:
        R = "auto"
    if isinstance(R, str):
        if R not in ("auto", "min_gamma", "zero_lag"):
            raise ValueError(f"R must be 'auto', 'min_gamma', 'zero_lag' or an {m} x {k} array, got {R!r}")
        if R == "auto":
            R = default_R_rule(sys)
        if R == "zero_lag" and sys.p != m:
            raise ValueError(
                f"R='zero_lag' needs as many outputs as inputs (got {sys.p} outputs, {m} inputs); use R='min_gamma'"
            )
    else:
        R = np.array(R, dtype=float)
        if R.ndim == 1 and m == 1:
            R = R[None, :]
        if R.shape != (m, k) or not np.all(np.isfinite(R)):
            raise ValueError(f"R must be a finite {m} x {k} matrix (inputs x abstract inputs), got shape {R.shape}")
    if K is None:
        if region is None:
            region = (-3.0 * lam, 2.0 * lam)
        try:
            centre, radius = (float(x) for x in region)
        except (TypeError, ValueError):
            raise ValueError(f"region must be a pair (centre, radius) of numbers, got {region!r}") from None
        if not (np.isfinite(centre) and np.isfinite(radius) and radius > 0):
            raise ValueError(f"region needs a finite centre and a radius > 0, got {region!r}")
        if not centre - radius < -lam:
            raise ValueError(
                f"the pole disk (centre {centre:g}, radius {radius:g}) lies right of −λ = {-lam:g}: no "
                f"closed loop with poles in it decays at rate λ; move the centre left of {-lam - radius:g} "
                f"or enlarge the radius"
            )
        region = (centre, radius)
        _check_stabilizable(sys, lam)
    else:
        region = None
    if cond_bound not in ("auto", None):
        cond_bound = _check_pos(cond_bound, "cond_bound")
        if cond_bound < 1:
            raise ValueError(f"cond_bound is a bound on cond(W̃) and must be ≥ 1, got {cond_bound!r}")

    blocks = _blocks(sys, ab, K, R) if split_blocks else _blocks_whole(sys, ab)
    M_full = np.zeros((n, n))
    K_full = np.zeros((m, n))
    R_full = np.zeros((m, k))
    rules = set()
    margin = 0.0
    done: dict[bytes, tuple] = {}
    for b in blocks:
        ix, iu, iy, iz, iv = (np.array(t, dtype=int) for t in (b.states, b.inputs, b.outputs, b.zs, b.vs))
        Ab = sys.A[np.ix_(ix, ix)]
        Bb = sys.B[np.ix_(ix, iu)]
        Cb = sys.C[np.ix_(iy, ix)]
        Pb = ab.P[np.ix_(ix, iz)]
        Gb = ab.G[np.ix_(iz, iv)]
        Kb = None if K is None else K[np.ix_(iu, ix)]
        Rb = R if isinstance(R, str) else R[np.ix_(iu, iv)]
        # identical blocks (same data and options) are solved once, within this call only
        parts = (
            Ab,
            Bb,
            Cb,
            Pb,
            Gb,
            np.zeros(0) if Kb is None else Kb,
            np.zeros(0) if isinstance(Rb, str) else Rb,
        )
        key = b"|".join(np.ascontiguousarray(x).tobytes() + str(np.shape(x)).encode() for x in parts)
        key += str(Rb if isinstance(Rb, str) else "").encode()
        if key not in done:
            done[key] = _design_block(
                Ab, Bb, Cb, Pb, Gb, decay=lam, K=Kb, R=Rb, region=region, cond_bound=cond_bound, tol=tol
            )
        Mb, Kb_out, Rb_out, rule, delta = done[key]
        M_full[np.ix_(ix, ix)] = Mb
        K_full[np.ix_(iu, ix)] = Kb_out
        R_full[np.ix_(iu, iv)] = Rb_out
        rules.add(rule)
        margin = max(margin, delta)
    rule = rules.pop() if len(rules) == 1 else "given"
    M_full = _sym(M_full)
    gain = gamma_gain(M_full, sys.B, R_full, ab.P @ ab.G, lam)
    sf = SimulationFunction(
        system=sys,
        abstraction=ab,
        M=M_full,
        K=K_full,
        R=R_full,
        decay=lam,
        gamma_gain=gain,
        R_rule=rule,
        K_given=K is not None,
        region=region,
        blocks=tuple(b.states for b in blocks),
        lmi_margin=margin,
        tol=tol,
        solve_time=time.perf_counter() - t_start,
    )
    cert = sf.certificate()
    if not cert.passed:  # pragma: no cover - every block passed its own certificate
        raise InfeasibleLMIError(f"the assembled design fails its certificate: {cert.message}")
    return sf


def _blocks_whole(sys: LinearSystem, ab: Abstraction) -> list[_Block]:
    sizes = (sys.n, sys.m, sys.p, ab.p, ab.k)
    return [_Block(*(tuple(range(s)) for s in sizes))]


def _check_stabilizable(sys: LinearSystem, lam: float) -> None:
    """PBH test: every mode with Re s ≥ −λ must be controllable (else no K gives decay λ)."""
    A, B = sys.A, sys.B
    n = sys.n
    scale = max(1.0, float(np.linalg.norm(A, 2)), float(np.linalg.norm(B, 2)))
    for mu in np.linalg.eigvals(A):
        if mu.real < -lam:
            continue
        sv = np.linalg.svd(np.hstack([A - mu * np.eye(n), B]), compute_uv=False)
        if sv[n - 1] < 1e-9 * scale:
            raise InfeasibleLMIError(
                f"the mode at s = {mu:.6g} is not controllable and not faster than −λ = {-lam:g}: "
                f"(A + λI, B) is not stabilizable, so no K certifies decay λ; use decay < {-mu.real:.6g} "
                f"(if positive) or add an input that reaches this mode"
            )
