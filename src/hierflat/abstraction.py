"""Linear abstractions Σ2 of a linear system Σ1 (paper Section II-A and III-A).

Given the concrete system Σ1 of eq. (1),

    ξ̇ = Aξ + Bu,    y = Cξ,

an *abstraction* is a smaller linear system Σ2 of eq. (2),

    ż = Fz + Gv,    η = Hz,

that is Π-related to Σ1: for every ξ and u there is a v with
``Π(Aξ + Bu) = FΠξ + Gv``, and ``C = HΠ``.  This module builds one

* for any linear system by the construction of **Theorem 1** (Girard and
  Pappas): an injective P with ``im(AP) ⊆ im(B) + im(P)`` and
  ``im(P) + ker(C) = Rⁿ``, then D, E, Π, F, Q, H and G as the theorem says;
* for a system in Brunovsky form (chains of integrators, eq. 9) by
  **Theorem 3**: one integrator per flat output, ``ż = v, η = z`` (eq. 11).

Sign convention.  Theorem 1 writes ``AP = PF − BQ`` and Theorem 2 writes
``PF = AP + BQ``.  These are the same equation (move ``BQ`` across); hierflat
stores the F and Q that satisfy it, so the interface of Theorem 2, eq. (4),
``u = Rv + Qz + K(ξ − Pz)``, uses this Q unchanged.

Every result can re-check itself numerically with :meth:`Abstraction.verify`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from ._frozen import FrozenMap, ReadOnlyArrays
from .systems import LinearSystem, as_linear_system

if TYPE_CHECKING:
    import control
    from numpy.typing import ArrayLike

__all__ = ["Abstraction", "AbstractionReport", "abstract", "brunovsky_chains"]

Form = Literal["theorem1", "theorem3"]


def _readonly(a) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


def _rel_norm(residual: np.ndarray, scale: float) -> float:
    """‖residual‖₂ / (1 + scale); 0 for empty matrices."""
    if residual.size == 0:
        return 0.0
    return float(np.linalg.norm(residual, 2) / (1.0 + scale))


def _n2(a: np.ndarray) -> float:
    return float(np.linalg.norm(a, 2)) if a.size else 0.0


# --------------------------------------------------------------------------- chains
def brunovsky_chains(system: LinearSystem | control.StateSpace | tuple) -> tuple[tuple[int, ...], ...] | None:
    """The integrator chains of a system in Brunovsky form (eq. 9), or None.

    A system is in Brunovsky form when, up to a permutation of the states,
    it is ``LinearSystem.brunovsky(relative_degrees)``: every output reads
    the first state of one chain ``ξ_{i1} → ξ_{i2} → … → ξ_{ir_i}``
    (``ξ̇_{ij} = ξ_{i,j+1}``) and one input drives its last state.  All
    entries of A, B and C are exactly 0 or 1.

    Parameters
    ----------
    system : LinearSystem, python-control StateSpace or (A, B, C)

    Returns
    -------
    tuple of tuple of int or None
        For output ``i`` (in the order of the rows of C) the state indices of
        its chain, first (the output) to last (the one the input drives).
        None when the system is not in Brunovsky form.

    Examples
    --------
    >>> brunovsky_chains(LinearSystem.brunovsky([2, 3]))
    ((0, 1), (2, 3, 4))
    >>> brunovsky_chains(([[0.0, 1.0], [-1.0, 0.0]], [[0.0], [1.0]], [[1.0, 0.0]])) is None
    True
    """
    sys = as_linear_system(system)
    A, B, C = sys.A, sys.B, sys.C
    n, m, p = sys.n, sys.m, sys.p
    if p != m:
        return None
    for mat in (A, B, C):
        if not np.all((mat == 0.0) | (mat == 1.0)):
            return None
    if np.any(A.sum(axis=1) > 1) or np.any(A.sum(axis=0) > 1):
        return None
    if np.any(C.sum(axis=1) != 1) or np.any(B.sum(axis=0) != 1) or np.any(B.sum(axis=1) > 1):
        return None
    seen: set[int] = set()
    chains = []
    used_inputs: set[int] = set()
    for i in range(p):
        s = int(np.flatnonzero(C[i])[0])
        if A[:, s].any():  # the output state must start its chain
            return None
        chain = [s]
        while A[s].any():
            s = int(np.flatnonzero(A[s])[0])
            if s in chain:
                return None
            chain.append(s)
        # only the last state of the chain may be driven, by exactly one input
        if any(B[j].any() for j in chain[:-1]) or not B[chain[-1]].any():
            return None
        used_inputs.add(int(np.flatnonzero(B[chain[-1]])[0]))
        if seen & set(chain):
            return None
        seen.update(chain)
        chains.append(tuple(chain))
    if len(seen) != n or len(used_inputs) != m:
        return None
    return tuple(chains)


# --------------------------------------------------------------------------- report
@dataclass(frozen=True)
class AbstractionReport:
    """Outcome of :meth:`Abstraction.verify`: residuals of the identities of Theorem 1.

    Every residual is a relative 2-norm, ``‖lhs − rhs‖₂ / (1 + scale)`` with
    ``scale`` the norm of the terms involved, so 0 is exact and values near
    machine precision mean the identity holds.

    Attributes
    ----------
    residuals : Mapping[str, float]
        ``"Pi P = I"`` (ΠP = I), ``"P Pi + D E = I"``, ``"[Pi; E][P D] = I"``
        (with the previous one: ``[P D]`` is invertible, i.e.
        ``im P ⊕ im D = Rⁿ``), ``"A P = P F - B Q"``, ``"C = H Pi"``,
        ``"H = C P"``, ``"C D = 0"`` (``im D ⊆ ker C``),
        ``"Pi-related"`` (distance of ``im[ΠA − FΠ, ΠB]`` from ``im G``), and,
        for the Theorem 1 form only, ``"G = [Pi B, Pi A D]"``.
    p_rcond : float
        Reciprocal condition number ``σ_min(P)/σ_max(P)``; it must exceed
        tol (P injective).
    tol : float
        Threshold every residual was compared with.
    passed : bool
        True when every residual is ≤ tol and P is injective.
    failed : tuple of str
        Names of the identities that failed.
    """

    residuals: Mapping[str, float]
    p_rcond: float
    tol: float
    passed: bool
    failed: tuple[str, ...]

    @property
    def max_residual(self) -> float:
        """Largest residual."""
        return max(self.residuals.values()) if self.residuals else 0.0

    def __str__(self) -> str:
        rows = [f"  {k:<22s} {v:.2e}" for k, v in self.residuals.items()]
        head = "passed" if self.passed else "FAILED: " + ", ".join(self.failed)
        return f"AbstractionReport ({head}, tol={self.tol:g})\n" + "\n".join(rows)


# --------------------------------------------------------------------------- result
@dataclass(frozen=True, eq=False)
class Abstraction(ReadOnlyArrays):
    """An abstraction Σ2 of Σ1 (eq. 2) with the matrices of Theorem 1.

    ``ż = Fz + Gv, η = Hz`` is Π-related to ``ξ̇ = Aξ + Bu, y = Cξ``.
    All arrays are read-only.

    Attributes
    ----------
    system : LinearSystem
        The concrete system Σ1.
    P : (n, p) ndarray
        Injective; ``z ↦ Pz`` embeds the abstract state (pseudo-inverse of Π).
    Pi : (p, n) ndarray
        The map Π with ``z = Πξ``.
    D : (n, n−p) ndarray
        ``im P ⊕ im D = Rⁿ`` and ``im D ⊆ ker C``.
    E : (n−p, n) ndarray
        ``PΠ + DE = I``.
    F : (p, p) ndarray
    G : (p, k) ndarray
        ``[ΠB, ΠAD]`` for Theorem 1; the identity (one abstract input per
        flat output) for Theorem 3, where the paper redefines G.
    H : (m_out, p) ndarray
        ``H = CP``.
    Q : (m, p) ndarray
        With F: ``AP = PF − BQ`` (Theorem 1), i.e. ``PF = AP + BQ`` (Theorem 2).
    form : {"theorem1", "theorem3"}
        Which construction produced it.
    chains : tuple of tuple of int or None
        For the Theorem 3 form, the state indices of each integrator chain.

    Examples
    --------
    >>> ab = abstract(LinearSystem.brunovsky([4, 4, 4]))
    >>> ab.form, ab.P.shape, ab.G.tolist() == np.eye(3).tolist()
    ('theorem3', (12, 3), True)
    >>> ab.verify().passed
    True
    """

    system: LinearSystem
    P: np.ndarray
    Pi: np.ndarray
    D: np.ndarray
    E: np.ndarray
    F: np.ndarray
    G: np.ndarray
    H: np.ndarray
    Q: np.ndarray
    form: Form
    chains: tuple[tuple[int, ...], ...] | None = None

    def __post_init__(self):
        for name in ("P", "Pi", "D", "E", "F", "G", "H", "Q"):
            object.__setattr__(self, name, _readonly(getattr(self, name)))

    # ------------------------------------------------------------ sizes
    @property
    def n(self) -> int:
        """Dimension of the concrete state ξ."""
        return self.P.shape[0]

    @property
    def p(self) -> int:
        """Dimension of the abstract state z."""
        return self.P.shape[1]

    @property
    def k(self) -> int:
        """Dimension of the abstract input v."""
        return self.G.shape[1]

    @property
    def abstract_system(self) -> LinearSystem:
        """Σ2 as a :class:`~hierflat.systems.LinearSystem` ``(F, G, H)``."""
        return LinearSystem(self.F, self.G, self.H)

    def project(self, xi: ArrayLike) -> np.ndarray:
        """``z = Πξ`` (works on arrays of shape ``(..., n)``)."""
        return np.asarray(xi, dtype=float) @ self.Pi.T

    # ------------------------------------------------------------ checks
    def verify(self, tol: float = 1e-9) -> AbstractionReport:
        """Check the identities of Theorem 1 (and Π-relatedness) numerically.

        Checks ``ΠP = I``, ``PΠ + DE = I``, ``[Π; E][P D] = I`` (hence
        ``im P ⊕ im D = Rⁿ``), ``AP = PF − BQ``, ``C = HΠ``, ``H = CP``,
        ``im D ⊆ ker C``, injectivity of P, and Π-relatedness of Section
        II-A: for all ξ, u there is v with ``Π(Aξ + Bu) = FΠξ + Gv``, i.e.
        ``im[ΠA − FΠ, ΠB] ⊆ im G``.  For the Theorem 1 form it also checks
        ``G = [ΠB, ΠAD]``; the Theorem 3 form redefines G (the paper's
        "one can simply take G = 1"), so only Π-relatedness applies to G.

        Parameters
        ----------
        tol : float
            Largest relative residual accepted.

        Returns
        -------
        AbstractionReport
        """
        A, B, C = self.system.A, self.system.B, self.system.C
        P, Pi, D, E, F, G, H, Q = self.P, self.Pi, self.D, self.E, self.F, self.G, self.H, self.Q
        n, p = P.shape
        res: dict[str, float] = {}
        res["Pi P = I"] = _rel_norm(Pi @ P - np.eye(p), _n2(Pi) * _n2(P))
        res["P Pi + D E = I"] = _rel_norm(P @ Pi + D @ E - np.eye(n), _n2(P) * _n2(Pi) + _n2(D) * _n2(E))
        left = np.vstack([Pi, E]) @ np.hstack([P, D])
        scale_l = (_n2(Pi) + _n2(E)) * (_n2(P) + _n2(D))
        res["[Pi; E][P D] = I"] = (
            _rel_norm(left - np.eye(left.shape[0]), scale_l) if left.shape[0] == left.shape[1] else np.inf
        )
        res["A P = P F - B Q"] = _rel_norm(A @ P - P @ F + B @ Q, _n2(A) * _n2(P) + _n2(P) * _n2(F) + _n2(B) * _n2(Q))
        res["C = H Pi"] = _rel_norm(C - H @ Pi, _n2(C) + _n2(H) * _n2(Pi))
        res["H = C P"] = _rel_norm(H - C @ P, _n2(H) + _n2(C) * _n2(P))
        res["C D = 0"] = _rel_norm(C @ D, _n2(C) * _n2(D))
        # Π-relatedness: columns of [ΠA − FΠ, ΠB] lie in im G.
        target = np.hstack([Pi @ A - F @ Pi, Pi @ B])
        if G.size:
            U, sv, _ = np.linalg.svd(G, full_matrices=False)
            rank = int(np.sum(sv > max(G.shape) * np.finfo(float).eps * (sv[0] if sv.size else 0.0)))
            Ur = U[:, :rank]
            miss = target - Ur @ (Ur.T @ target)
        else:
            miss = target
        res["Pi-related"] = _rel_norm(miss, _n2(target))
        if self.form == "theorem1":
            res["G = [Pi B, Pi A D]"] = _rel_norm(
                G - np.hstack([Pi @ B, Pi @ A @ D]), _n2(G) + _n2(Pi) * (_n2(B) + _n2(A) * _n2(D))
            )
        sv_p = np.linalg.svd(P, compute_uv=False) if P.size else np.zeros(0)
        rcond = float(sv_p[-1] / sv_p[0]) if sv_p.size and sv_p[0] > 0 else 0.0
        failed = [k for k, v in res.items() if not v <= tol]
        if rcond <= tol:
            failed.append("P injective")
        return AbstractionReport(FrozenMap(res), rcond, float(tol), not failed, tuple(failed))

    def __repr__(self) -> str:
        return f"Abstraction(form={self.form!r}, n={self.n}, p={self.p}, k={self.k})"


# --------------------------------------------------------------------------- construction
def _orth(M: np.ndarray, tol: float) -> np.ndarray:
    """Orthonormal basis of im M (columns), rank decided relative to tol."""
    if M.size == 0:
        return np.zeros((M.shape[0], 0))
    U, sv, _ = np.linalg.svd(M, full_matrices=False)
    r = int(np.sum(sv > tol * max(1.0, sv[0])))
    return U[:, :r]


def _theorem1_subspace(A: np.ndarray, B: np.ndarray, C: np.ndarray, tol: float) -> np.ndarray:
    """An orthonormal basis P of a subspace S with ``AS ⊆ S + im B`` and ``S ⊇ im Cᵀ``.

    Start from ``S = im Cᵀ`` (a complement of ker C, so ``S + ker C = Rⁿ``)
    and add the part of ``A S`` that is not in ``S + im B`` until nothing is
    left.  Each step adds at least one dimension, so it stops within n steps.
    The first columns of P are the orthonormalised rows of C (a QR
    factorisation with positive diagonal, so ``P = Cᵀ`` when C has
    orthonormal rows and then ``H = CP = I``).
    """
    n = A.shape[0]
    q, r = np.linalg.qr(C.T)
    rank = int(np.sum(np.abs(np.diag(r)) > tol * max(1.0, np.abs(r).max())))
    if rank == C.shape[0]:
        S = q * np.where(np.diag(r) < 0, -1.0, 1.0) + 0.0
    else:  # pragma: no cover - C is checked to have full row rank before
        S = _orth(C.T, tol)
    Bo = _orth(B, tol)
    scale = max(1.0, float(np.linalg.norm(A, 2)))
    for _ in range(n + 1):
        T = _orth(np.hstack([S, Bo]), tol)
        AS = A @ S
        miss = AS - T @ (T.T @ AS)
        if miss.size == 0:
            break
        U, sv, _ = np.linalg.svd(miss, full_matrices=False)
        r_new = int(np.sum(sv > tol * scale))
        if r_new == 0:
            break
        # U's leading columns are orthogonal to T ⊇ S: S stays orthonormal.
        S = np.hstack([S, U[:, :r_new]])
    return S


def _complete(A: np.ndarray, B: np.ndarray, C: np.ndarray, P: np.ndarray, tol: float) -> Abstraction:
    """Given P, choose D, E, Π, F, Q, H, G as in Theorem 1."""
    n, p = P.shape
    sys = LinearSystem(A, B, C)
    # D: a complement of (im P ∩ ker C) inside ker C.
    _, sc, vct = np.linalg.svd(C)
    rank_c = int(np.sum(sc > tol * max(1.0, sc[0] if sc.size else 0.0)))
    N = vct[rank_c:].T  # orthonormal basis of ker C
    if N.shape[1]:
        proj = N - P @ np.linalg.lstsq(P, N, rcond=None)[0]  # (I − P P⁺) N
        _, sv, vt = np.linalg.svd(proj, full_matrices=True)
        r = int(np.sum(sv > tol * max(1.0, sv[0] if sv.size else 0.0)))
        D = N @ vt[:r].T
    else:
        D = np.zeros((n, 0))
    if p + D.shape[1] != n:
        raise ValueError(
            f"im(P) + ker(C) has dimension {p + D.shape[1]} < n = {n}: the abstraction would not "
            f"see every output.  P must satisfy im(P) + ker(C) = Rⁿ (Theorem 1); "
            f"include a complement of ker(C) (e.g. the rows of C) in im(P)"
        )
    PD = np.hstack([P, D])
    cond = np.linalg.cond(PD)
    if not np.isfinite(cond) or cond > 1 / tol:
        raise ValueError(
            f"[P D] is singular (condition number {cond:.3g}): im(P) and im(D) do not form a "
            f"direct sum; pass a P with full column rank"
        )
    inv = np.linalg.inv(PD)
    Pi, E = inv[:p], inv[p:]
    # AP = PF − BQ  ⇔  [P, −B] [F; Q] = AP  (solved exactly; residual checked).
    lhs = np.hstack([P, -B])
    sol = np.linalg.lstsq(lhs, A @ P, rcond=None)[0]
    F, Q = sol[:p], sol[p:]
    miss = np.linalg.norm(lhs @ sol - A @ P, 2) / (1.0 + np.linalg.norm(A, 2) * np.linalg.norm(P, 2))
    if miss > 1e3 * tol:
        raise ValueError(
            f"im(AP) is not contained in im(B) + im(P) (residual {miss:.2e}): no F, Q with "
            f"AP = PF − BQ exist (Theorem 1).  Enlarge im(P) to a subspace S with "
            f"A S ⊆ S + im(B), or let abstract() construct P"
        )
    G = np.hstack([Pi @ B, Pi @ A @ D])
    return Abstraction(sys, P, Pi, D, E, F, G, C @ P, Q, "theorem1", None)


def abstract(
    linear_system: LinearSystem | control.StateSpace | tuple,
    *,
    form: Literal["auto", "theorem1", "theorem3"] = "auto",
    P: ArrayLike | None = None,
    tol: float = 1e-9,
) -> Abstraction:
    """Build an abstraction Σ2 of Σ1 (Theorem 1, or Theorem 3 for Brunovsky systems).

    **Theorem 1** (general construction).  P is an orthonormal basis of a
    subspace S with ``A S ⊆ S + im(B)`` and ``S + ker(C) = Rⁿ``, found by
    starting from ``S = im(Cᵀ)`` and adding the part of ``A S`` outside
    ``S + im(B)`` until S stops growing.  Then D spans a complement of
    ``im P ∩ ker C`` inside ``ker C`` (so ``im P ⊕ im D = Rⁿ`` and
    ``im D ⊆ ker C``), ``[Π; E] = [P D]⁻¹`` (so ``ΠP = I``,
    ``PΠ + DE = I``), F and Q solve ``AP = PF − BQ`` exactly (equivalently
    ``PF = AP + BQ`` of Theorem 2), ``H = CP`` and ``G = [ΠB, ΠAD]``.  The
    abstract input is ``v = (u − QΠξ, Eξ)`` along related trajectories.

    **Theorem 3** (Brunovsky form, eq. 9).  P selects the first state of
    each integrator chain, ``Π = Pᵀ``, D selects the other states,
    ``E = Dᵀ``, ``F = 0``, ``Q = 0``, ``H = I`` and G is redefined as the
    identity, so that Σ2 is ``ż = v, η = z`` (eq. 11), one integrator per
    flat output.  Π-relatedness holds with ``v = Π(Aξ + Bu)``.

    Parameters
    ----------
    linear_system : LinearSystem, python-control StateSpace or (A, B, C)
        The concrete system Σ1 (eq. 1).  B must have full column rank and C
        full row rank.
    form : {"auto", "theorem1", "theorem3"}
        ``"auto"`` uses Theorem 3 when the system is in Brunovsky form
        (see :func:`brunovsky_chains`), Theorem 1 otherwise.
    P : (n, p) array_like, optional
        Use this P in the Theorem 1 construction instead of building one.
        It must be injective with ``im(AP) ⊆ im(B) + im(P)`` and
        ``im(P) + ker(C) = Rⁿ``.
    tol : float
        Relative tolerance for ranks and for the final :meth:`Abstraction.verify`.

    Returns
    -------
    Abstraction

    Raises
    ------
    ValueError
        When B or C is rank deficient, when a given P violates the
        conditions of Theorem 1, when ``form="theorem3"`` is asked for a
        system that is not in Brunovsky form, or when the identities fail
        to verify.

    Examples
    --------
    >>> ab = abstract(LinearSystem.brunovsky([4]))
    >>> ab.P.ravel().tolist(), ab.F.tolist(), ab.G.tolist(), ab.H.tolist()
    ([1.0, 0.0, 0.0, 0.0], [[0.0]], [[1.0]], [[1.0]])
    >>> A = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, -2.0, -3.0]]
    >>> ab = abstract((A, [[0.0], [0.0], [1.0]], [[1.0, 1.0, 0.0]]))
    >>> ab.form, ab.p, ab.verify().passed
    ('theorem1', 2, True)
    """
    sys = as_linear_system(linear_system)
    if form not in ("auto", "theorem1", "theorem3"):
        raise ValueError(f"form must be 'auto', 'theorem1' or 'theorem3', got {form!r}")
    if not (np.isfinite(tol) and 0 < tol < 1):
        raise ValueError(f"tol must be in (0, 1), got {tol!r}")
    A, B, C = np.array(sys.A), np.array(sys.B), np.array(sys.C)
    n, m, q = sys.n, sys.m, sys.p
    if m == 0 or q == 0:
        raise ValueError(f"the system needs at least one input and one output (got m={m}, outputs={q})")
    rank_b = np.linalg.matrix_rank(B)
    if rank_b != m:
        raise ValueError(
            f"rank(B) = {rank_b} < m = {m}: the inputs are redundant (paper Section II-A assumes "
            f"rank B = m); remove dependent columns of B"
        )
    rank_c = np.linalg.matrix_rank(C)
    if rank_c != q:
        raise ValueError(
            f"rank(C) = {rank_c} < {q} outputs: the outputs are redundant (paper Section II-A assumes "
            f"rank C = m); remove dependent rows of C"
        )
    chains = brunovsky_chains(sys)
    if form == "theorem3" or (form == "auto" and chains is not None and P is None):
        if chains is None:
            raise ValueError(
                "form='theorem3' needs a system in Brunovsky form (chains of integrators, eq. 9, as "
                "built by LinearSystem.brunovsky); use form='theorem1' for a general linear system"
            )
        if P is not None:
            raise ValueError("P cannot be given with form='theorem3' (Theorem 3 fixes P); use form='theorem1'")
        first = [c[0] for c in chains]
        rest = sorted(set(range(n)) - set(first))
        Pm = np.eye(n)[:, first]
        Dm = np.eye(n)[:, rest]
        ab = Abstraction(
            sys,
            Pm,
            Pm.T,
            Dm,
            Dm.T,
            np.zeros((m, m)),
            np.eye(m),
            C @ Pm,
            np.zeros((m, m)),
            "theorem3",
            chains,
        )
    else:
        if P is None:
            Pm = _theorem1_subspace(A, B, C, tol)
        else:
            Pm = np.array(P, dtype=float)
            if Pm.ndim != 2 or Pm.shape[0] != n or not np.all(np.isfinite(Pm)):
                raise ValueError(f"P must be a finite {n} x p matrix, got shape {Pm.shape}")
            if Pm.shape[1] == 0 or np.linalg.matrix_rank(Pm) != Pm.shape[1]:
                raise ValueError("P must be injective (full column rank) (Theorem 1)")
            if Pm.shape[1] > n:
                raise ValueError(f"P has {Pm.shape[1]} columns > n = {n}; it cannot be injective")
        ab = _complete(A, B, C, Pm, tol)
    report = ab.verify(tol=max(tol, 1e-12) * 10)
    if not report.passed:
        raise ValueError(
            "the abstraction does not satisfy Theorem 1 numerically: "
            + ", ".join(f"{k} (residual {report.residuals.get(k, float('nan')):.2e})" for k in report.failed)
            + "; the system may be badly scaled: rescale states so A, B, C have entries of similar size"
        )
    return ab
