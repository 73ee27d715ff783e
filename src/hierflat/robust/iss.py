"""Input-to-state simulation functions: the bound (7) with a disturbance (the paper's open problem).

With a disturbance ``d`` entering the linearized system Σ1 through a matrix E,

    ξ̇ = Aξ + Bu + E d,

the interface (4) ``u = Rv + Qz + K(ξ − Pz)`` leaves the error ``e = ξ − Pz`` with

    ė = (A + BK) e + (BR − PG) v + E d,        y − η = C e.

For ``V = √(eᵀMe)`` with Lemma 1's M (eq. 3: ``(A+BK)ᵀM + M(A+BK) ≼ −2λM``, ``M ≽ CᵀC``), where V > 0,

    V̇ = eᵀM ė / V ≤ −λV + ‖√M (BR − PG) v‖ + ‖√M E d‖ ≤ −λV + γ_v ‖v‖ + γ_d ‖d‖,

with ``γ_v = ‖√M (BR − PG)‖₂`` (so that the paper's γ(‖v‖) of eq. (5) is ``γ_v ‖v‖ / λ``) and
``γ_d = ‖√M E‖₂`` (the same holds for the upper Dini derivative where V = 0).  The comparison lemma gives,
for ``t ≥ t0``,

    ‖y(t) − η(t)‖ ≤ V(t) ≤ e^{−λ(t−t0)} V(z0, ξ0) + (1 − e^{−λ(t−t0)}) (γ_v ‖v‖∞ + γ_d ‖d‖∞) / λ,

and its supremum ``max{V(z0, ξ0), (γ_v ‖v‖∞ + γ_d ‖d‖∞)/λ}`` is eq. (7) with the disturbance's term
added.  Where the disturbance is known only through ``w(t) ≥ ‖√M E d(t)‖`` (a model mismatch bounded over a
region, :mod:`hierflat.robust.mismatch`), ``w`` replaces ``γ_d ‖d‖``.

Everything is evaluated with what numpy certifies, not with what was asked for: the decay λ' that M
proves (:func:`~hierflat.simfunction.certify_lemma1`'s estimate, backed off and checked by a Cholesky
factorization; it is often larger than the design's λ, which makes these bounds tighter than eq. (7) even
without a disturbance), the output factor
``max(1, √(max ‖Ce‖²/eᵀMe))``, and gains rounded up and re-checked as matrix inequalities
(``γ² I − XᵀMX ≽ 0`` by its smallest eigenvalue).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from ..simfunction import Certificate, SimulationFunction

__all__ = ["ISSGains", "iss_gains", "gain_of"]

#: Relative amount by which a computed gain is rounded up before its matrix inequality is checked.
_ROUND_UP = 1e-9


def _readonly(a) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


def gain_of(M: np.ndarray, X: np.ndarray) -> float:
    """``‖√M X‖₂`` rounded up, and checked: ``γ² I − XᵀMX ≽ 0`` holds for the returned γ.

    Parameters
    ----------
    M : (n, n) ndarray
        Symmetric positive definite.
    X : (n, q) ndarray

    Returns
    -------
    float
        γ ≥ ‖√M X‖₂ (0 for an empty X).

    Raises
    ------
    ArithmeticError
        If the rounded-up gain fails its own check (a badly conditioned M; never seen on certified designs).
    """
    X = np.asarray(X, dtype=float)
    if X.size == 0:
        return 0.0
    G = X.T @ M @ X
    G = 0.5 * (G + G.T)
    top = float(np.linalg.eigvalsh(G).max())
    gamma = math.sqrt(max(top, 0.0)) * (1.0 + _ROUND_UP) + 1e-300
    slack = float(np.linalg.eigvalsh(gamma * gamma * np.eye(G.shape[0]) - G).min())
    if slack < -1e-13 * max(1.0, gamma * gamma):
        raise ArithmeticError(
            f"the gain {gamma:.6g} = ‖√M X‖ fails its check γ²I − XᵀMX ≽ 0 (λmin = {slack:.3g}); M is too badly "
            "conditioned for a certified gain: lower cond_bound in simulation_function"
        )
    return gamma


@dataclass(frozen=True)
class ISSGains:
    """Input-to-state gains of a simulation function: ``V̇ ≤ −λV + γ_v‖v‖ + γ_d‖d‖`` (see the module notes).

    Build it with :func:`iss_gains`.

    Attributes
    ----------
    decay : float
        λ': the decay rate M proves for V (``(A+BK)ᵀM + M(A+BK) ≼ −2λ'M``, checked by a Cholesky
        factorization), at least the design's λ up to the certificate's tolerance and often more (the
        pole region places A + BK's eigenvalues beyond −λ): the rate at which V(z0, ξ0) is forgotten.
    gamma_v : float
        ``‖√M (BR − PG)‖₂``: the gain of ‖v‖ (the paper's γ(‖v‖) of eq. (5) is ``gamma_v ‖v‖ / λ``).
    gamma_d : float
        ``‖√M E‖₂``: the gain of ‖d‖.
    E : (n, q) ndarray
        Where the disturbance enters ξ̇ = Aξ + Bu + E d.
    channel : str
        ``"inputs"`` (E = B: d adds to the linearized inputs u), ``"state"`` (E = I) or ``"given"``.
    output_factor : float
        ``max(1, √(max ‖Ce‖²/eᵀMe))``: 1 when M ≽ CᵀC holds exactly; it multiplies every bound.
    certificate : Certificate
        The numpy check of Lemma 1 the gains rest on.
    """

    decay: float
    gamma_v: float
    gamma_d: float
    E: np.ndarray
    channel: str
    output_factor: float
    certificate: Certificate = field(repr=False)

    def __post_init__(self):
        object.__setattr__(self, "E", _readonly(self.E))

    # ------------------------------------------------------------ the bound
    def radius(self, v_inf: float, d_inf: float = 0.0, *, weighted: float | None = None) -> float:
        """``(γ_v ‖v‖∞ + γ_d ‖d‖∞) / λ'``: where V ends up under the worst inputs (the ultimate bound of V).

        Parameters
        ----------
        v_inf : float
            ``sup ‖v(t)‖`` (or an upper bound on it), ≥ 0.
        d_inf : float
            ``sup ‖d(t)‖``, ≥ 0.
        weighted : float, optional
            ``sup ‖√M E d(t)‖`` when it is known directly (a mismatch bounded over a region): used instead
            of ``γ_d d_inf``.
        """
        v, d = _norm(v_inf, "v_inf"), _norm(d_inf, "d_inf")
        w = self.gamma_d * d if weighted is None else _norm(weighted, "weighted")
        return (self.gamma_v * v + w) / self.decay

    def bound(self, V0: float, v_inf: float, d_inf: float = 0.0, *, weighted: float | None = None) -> float:
        """Eq. (7) with the disturbance: ``max{V0, radius} · output_factor`` bounds ‖y(t) − η(t)‖ for all t."""
        return self.output_factor * max(_norm(V0, "V0"), self.radius(v_inf, d_inf, weighted=weighted))

    def bound_over_time(
        self, t: ArrayLike, V0: float, v_inf: float, d_inf: float = 0.0, *, t0: float = 0.0,
        weighted: float | None = None,
    ) -> np.ndarray:  # fmt: skip
        """``output_factor · (e^{−λ'(t−t0)} V0 + (1 − e^{−λ'(t−t0)}) radius)``: the envelope of ‖y − η‖.

        Parameters
        ----------
        t : array_like
            Times ≥ t0.
        V0 : float
            V(z0, ξ0) at t0 (``SimulationFunction.value``).
        v_inf, d_inf, weighted
            As in :meth:`radius`.
        t0 : float
            The start.
        """
        tt = np.asarray(t, dtype=float)
        if np.any(tt < t0) or not np.all(np.isfinite(tt)):
            raise ValueError(f"bound_over_time() needs finite times t >= t0 = {t0:g} (the start of the run)")
        decay = np.exp(-self.decay * (tt - t0))
        r = self.radius(v_inf, d_inf, weighted=weighted)
        return self.output_factor * (decay * _norm(V0, "V0") + (1.0 - decay) * r)

    def largest_disturbance(self, allowed: float, v_inf: float, V0: float = 0.0) -> float:
        """The largest ‖d‖∞ for which :meth:`bound` stays within ``allowed`` (0 if none; inf if γ_d = 0).

        Raises
        ------
        ValueError
            If ``allowed`` is not a positive number.
        """
        allowed = _norm(allowed, "allowed")
        if not allowed > 0:
            raise ValueError(f"allowed must be a positive error bound, got {allowed!r}")
        if self.output_factor * _norm(V0, "V0") > allowed:
            return 0.0
        room = allowed / self.output_factor * self.decay - self.gamma_v * _norm(v_inf, "v_inf")
        if room <= 0:
            return 0.0
        return math.inf if self.gamma_d == 0 else room / self.gamma_d


def _norm(value, name: str) -> float:
    v = float(value)
    if not (v >= 0 and math.isfinite(v)):
        raise ValueError(f"{name} must be a finite norm >= 0, got {value!r}")
    return v


def _decay_of(M: np.ndarray, Acl: np.ndarray, estimate: float, fallback: float) -> float:
    """The decay M proves, ``(A+BK)ᵀM + M(A+BK) ≼ −2λ'M``: the certificate's estimate backed off by 1e-8 and
    checked by a Cholesky factorization (in power-of-two equilibrated coordinates); ``fallback`` if it fails."""
    lam = estimate * (1.0 - 1e-8)
    if not lam > fallback:
        return fallback
    d = 2.0 ** np.round(-0.5 * np.log2(np.diag(M)))
    S = -(Acl.T @ M + M @ Acl + 2.0 * lam * M) * d[:, None] * d[None, :]
    try:
        np.linalg.cholesky(0.5 * (S + S.T))
    except np.linalg.LinAlgError:
        return fallback
    return lam


def iss_gains(sf: SimulationFunction, channel: Literal["inputs", "state"] | ArrayLike = "inputs") -> ISSGains:
    """The input-to-state gains of a simulation function (see the module notes for the derivation).

    Parameters
    ----------
    sf : SimulationFunction
        A design of :func:`hierflat.simulation_function`.
    channel : {"inputs", "state"} or (n, q) array_like
        Where the disturbance enters ξ̇ = Aξ + Bu + E d: ``"inputs"`` (E = B, a disturbance of the
        linearized inputs u), ``"state"`` (E = I, any disturbance of ξ̇, such as a model mismatch) or
        the matrix E itself.

    Returns
    -------
    ISSGains

    Raises
    ------
    ValueError
        If the design's certificate fails (no bound can be given), or E has the wrong shape.

    Examples
    --------
    >>> from hierflat import LinearSystem, simulation_function
    >>> g = iss_gains(simulation_function(LinearSystem.brunovsky([1]), decay=1.0))
    >>> g.gamma_d >= 1.0  # ‖√M B‖ with M ≽ CᵀC = 1
    True
    """
    cert = sf.certificate()
    if not cert.passed:
        raise ValueError(f"no input-to-state bound: the certificate of this design fails ({cert.message})")
    sys_ = sf.system
    n = sys_.n
    if isinstance(channel, str):
        if channel == "inputs":
            E = sys_.B
        elif channel == "state":
            E = np.eye(n)
        else:
            raise ValueError(f"channel must be 'inputs', 'state' or a matrix E of shape ({n}, q), got {channel!r}")
        kind = channel
    else:
        E = np.asarray(channel, dtype=float)
        if E.ndim == 1:
            E = E[:, None]
        if E.ndim != 2 or E.shape[0] != n or not np.all(np.isfinite(E)):
            raise ValueError(f"E must be a finite ({n}, q) matrix (d enters ξ̇ = Aξ + Bu + E d), got shape {E.shape}")
        kind = "given"
    M = 0.5 * (sf.M + sf.M.T)
    Acl, X = sf.closed_loop
    lam = _decay_of(M, Acl, cert.certified_decay, min(sf.decay, cert.certified_decay))
    factor = max(1.0, math.sqrt(cert.output_ratio))
    return ISSGains(lam, gain_of(M, X), gain_of(M, E), E, kind, factor, cert)
