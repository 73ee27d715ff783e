"""Model mismatch as a disturbance: a certified bound for a plant that differs from the design model.

A design (T, a, b of the design model D, the interface (4)) flies a plant P whose equations differ
(another parameter value, a term the design neglected).  In the design's coordinates ξ = T(x), with the
design's command ``w = a(x) + b(x) u``,

    ξ̇ = J(x) (f_P + g_P w) = Aξ + Bu + δ(x, u),    δ = J (f_P − f_D) + J (g_P − g_D)(a(x) + b(x) u),

(J = ∂T/∂x; the identity ``J (f_D + g_D w) = Aξ + Bu`` is the design's exact linearization), so δ is a
disturbance of ξ̇ (E = I in :mod:`hierflat.robust.iss`) and it is affine in u:
``δ = δ0(x) + δ1(x) u``.  Over a region X of the state space (a box the user gives),

    ‖√M δ‖ ≤ w0 + Σ_j c_j |u_j|,    w0 ≥ sup_X ‖√M δ0‖,  c_j ≥ sup_X ‖√M δ1[:, j]‖,

with w0 and c_j from :func:`hierflat.robust.enclosure.sup_norm` (interval arithmetic: sound).  Split the
error as ``e = e_nom + ε``, where e_nom is the error of the design's own loop (no mismatch) from the same
start, ``ė_nom = (A + BK) e_nom + (BR − PG) v``, and ``u_nom = Rv + Qz + K e_nom`` is the linearized input
along it (the flat outputs' highest derivatives the design commands).  Then ε(t0) = 0 and

    ε̇ = (A + BK + δ1(x) K) ε + δ0(x) + δ1(x) u_nom(t).

The part ``δ1(x) K ε`` changes the closed loop itself (K is large where λ is: bounding it by a gain times V
is hopeless).  The state-dependent functions in δ1 are enclosed in intervals over the region, so δ1(x)
lies in the convex hull of finitely many vertex matrices Δ_i, and one matrix M is found (an LMI, cvxpy
with Clarabel, K kept) with

    M ≽ CᵀC,    (A + (B + Δ_i) K)ᵀ M + M (A + (B + Δ_i) K) ≼ −2μ M   for every vertex i,

which then holds for every x in the region (the inequality is affine in Δ).  M is re-checked with numpy
(the decay μ it proves at each vertex, through its Cholesky factor), never taken from the solver's
status.  Beyond :data:`MAX_VERTEX_FUNCTIONS` functions δ1(x) is enclosed in a ball around the centre of
their intervals instead, and one LMI of the S-procedure covers the ball (:func:`_decay_in_ball`).
With ``V_ε = √(εᵀMε)``, while x(t) stays in X,

    V̇_ε ≤ −μ V_ε + w0 + Σ_j c_j |u_nom,j(t)|     (w0, c_j computed with this M),

so ``‖y − η‖ ≤ ‖C e_nom(t)‖ + c_out V_ε(t)`` with ``V_ε(t) ≤ ∫ e^{−μ(t−s)} a(s) ds`` and
``a(s) = w0 + Σ_j c_j |u_nom,j(s)|``, evaluated on the grid with a held at its larger end on each interval
(exact for a constant forcing); ``(w0 + Σ c_j r_j)/μ`` bounds it for all t.  The first term is the design's
own error, which the nominal bound (7) bounds; it and u_nom are computed from the linear loop (integrated at
rtol 1e-11 on the same 2001-point grid as ‖v‖∞ of the nominal bound), not enclosed: that part is
numerical, like ‖v‖∞.  The bound is valid *while the state stays in X*: every check of a run reports
whether it did.

The numerical constants are rounded up (``√M`` and ``M^{-1/2}`` are computed in floating point: the gains
are multiplied by 1 + 1e-9), so that the rounding of the weights cannot make the bound smaller than the
exact one.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import sympy as sp

from ..sim.run_inputs import time_span
from ..status import BOUND_RTOL
from .enclosure import SupBound, sup_norm
from .iss import gain_of, iss_gains

__all__ = ["Region", "MismatchBound", "NoiseTerms", "RobustBound", "RobustCheck", "UncertifiedNoise", "mismatch_bound",
           "MAX_VERTEX_FUNCTIONS",
           "largest_noise"]  # fmt: skip

_INFLATE = 1.0 + 1e-9

#: The absolute part of a run check's slack for the run's own integration error (:meth:`RobustBound.check`).
CHECK_ATOL = 1e-8


class UncertifiedNoise(ValueError):
    """The measurement noise is too large for any robust certificate over the region.

    Attributes
    ----------
    factor : float
        About how many times the noise would be certified (< 1): the decay M proves without noise over the
        loss this noise costs it, for the best M tried.
    """

    def __init__(self, factor: float, message: str):
        super().__init__(message)
        self.factor = float(factor)

    def __reduce__(self):
        return (type(self), (self.factor, str(self)))


def _readonly(a) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Region:
    """A box of the (extended) state space: ``lower[i] ≤ x_i ≤ upper[i]`` for the named states.

    States not named are unbounded; a bound that needs one of them says so.
    """

    names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "lower", _readonly(self.lower))
        object.__setattr__(self, "upper", _readonly(self.upper))
        if not (len(self.names) == self.lower.size == self.upper.size):
            raise ValueError("a Region needs one lower and one upper end per named state")
        bad = [n for n, a, b in zip(self.names, self.lower, self.upper) if not (a <= b)]
        if bad:
            raise ValueError(f"the region is empty for {bad}: give (lower, upper) with lower <= upper")

    @classmethod
    def box(cls, ranges: Mapping[str, tuple[float, float]]) -> Region:
        """A region from ``{state name: (lower, upper)}``."""
        names = tuple(ranges)
        lo, hi = [], []
        for n in names:
            try:
                a, b = ranges[n]
                a, b = float(a), float(b)
            except (TypeError, ValueError):
                raise ValueError(
                    f"the range of {n} must be a pair (lower, upper) of numbers, got {ranges[n]!r}"
                ) from None
            if not (math.isfinite(a) and math.isfinite(b)):
                raise ValueError(f"the range of {n} must be finite, got ({a}, {b})")
            lo.append(a)
            hi.append(b)
        return cls(names, np.array(lo), np.array(hi))

    @classmethod
    def around(cls, result, widen: float = 0.25, states: Sequence[str] | None = None, pad: float = 0.0) -> Region:
        """The box a run's states swept, widened: a region derived from a run (a noise-free one, say).

        Each state's range ``[min, max]`` over the run is widened on both sides by ``widen`` times the larger
        of its span and 1 % of its size (``max(1, |x|max)``), so that a state the run holds still (the
        quadrotor's yaw) gets a margin too, and by ``pad`` more (an absolute margin: what a measurement bias
        of that size moves a regulated state by).  The bound computed over it still holds only while a run stays
        in it, and each check says whether it did.

        Parameters
        ----------
        result : Result
            A finished run (its extended states, at its output times).
        widen : float
            The margin, as a share of each state's span (> 0).
        states : sequence of str, optional
            The states to bound (default: all of the run's).
        pad : float
            An absolute margin added on both sides of every state (>= 0).
        """
        if not (isinstance(widen, (int, float)) and math.isfinite(widen) and widen > 0):
            raise ValueError(f"widen must be a number > 0 (a share of each state's span), got {widen!r}")
        if not (isinstance(pad, (int, float)) and math.isfinite(pad) and pad >= 0):
            raise ValueError(f"pad must be a number >= 0 (an absolute margin), got {pad!r}")
        names = list(result.state_names)
        x = np.asarray(result.x, dtype=float)
        if not x.shape[0] or not np.all(np.isfinite(x)):
            raise ValueError(
                f"a region is derived from a finished run with finite states; this one ended {result.status.value}"
            )
        pick = names if states is None else list(states)
        missing = [n for n in pick if n not in names]
        if missing:
            raise ValueError(f"{missing} are not states of the run: {names}")
        idx = [names.index(n) for n in pick]
        lo, hi = x[:, idx].min(axis=0), x[:, idx].max(axis=0)
        size = np.maximum(1.0, np.maximum(np.abs(lo), np.abs(hi)))
        margin = widen * np.maximum(hi - lo, 0.01 * size) + pad
        return cls(tuple(pick), lo - margin, hi + margin)

    def _index(self, state_names: Sequence[str]) -> np.ndarray:
        missing = [n for n in self.names if n not in state_names]
        if missing:
            raise ValueError(
                f"the region names {missing}, which are not states of the run (states: {list(state_names)})"
            )
        return np.array([list(state_names).index(n) for n in self.names], dtype=int)

    def exit(self, state_names: Sequence[str], t: np.ndarray, x: np.ndarray) -> tuple[float, str, float] | None:
        """The first sample outside the region: ``(time, state name, value)``, or None if all are inside."""
        idx = self._index(state_names)
        X = np.asarray(x, dtype=float)[:, idx]
        out = (X < self.lower) | (X > self.upper) | ~np.isfinite(X)
        rows = np.flatnonzero(np.any(out, axis=1))
        if not rows.size:
            return None
        r = int(rows[0])
        j = int(np.flatnonzero(out[r])[0])
        return float(np.asarray(t)[r]), self.names[j], float(X[r, j])

    def describe(self) -> str:
        return ", ".join(f"{a:g} <= {n} <= {b:g}" for n, a, b in zip(self.names, self.lower, self.upper))


@dataclass(frozen=True)
class RobustCheck:
    """A run checked against its robust bound (:meth:`RobustBound.check`).

    Attributes
    ----------
    held : bool
        The run finished, stayed in the region, and its error stayed under the envelope at every output time.
    region_held : bool
        Whether every sample of the run lay in the region (the bound's assumption), at the run's output
        times: a dense output grid (``t_eval``) checks it more closely between them.
    exit : tuple or None
        ``(time, state, value)`` of the first sample outside the region.
    max_ratio : float
        max over the run of error / (envelope + the check's slack for the run's integration error): ≤ 1
        exactly when the error stayed under the envelope.
    max_error : float
    bound : float
        The supremum of the envelope.
    """

    held: bool
    region_held: bool
    exit: tuple | None
    max_ratio: float
    max_error: float
    bound: float
    excess: tuple | None = None  # (time, by how much) of the largest excess over the envelope, if any

    def summary(self) -> str:
        where = "stayed in the region" if self.region_held else (
            f"left the region at t = {self.exit[0]:.4g} ({self.exit[1]} = {self.exit[2]:.4g}): the bound does not apply"
        )  # fmt: skip
        if self.held and self.max_error > self.bound:  # (within the slack for the run's integration error)
            share = (
                f"above the bound by {self.max_error - self.bound:.3g}, within the check's slack for the run's own "
                f"integration error ({BOUND_RTOL:g} relative + {CHECK_ATOL:g})"
            )
        else:
            share = f"at most {100 * self.max_ratio:.3g}% of the envelope at any output time"
        text = (
            f"robust bound {self.bound:.4g}, held: {self.held}; the run {where}; max error {self.max_error:.4g}, "
            f"{share}"
        )
        if self.excess is not None and self.region_held:
            text += (
                f"; the error exceeded the envelope by {self.excess[1]:.3g} at t = {self.excess[0]:.4g} (a run "
                "integrated at loose tolerances can exceed a tight envelope by its own integration error: "
                "rtol=1e-8 or finer)"
            )
        return text


@dataclass(frozen=True)
class RobustBound:
    """The certified bound of one run of a mismatched plant (:meth:`MismatchBound.bound`).

    Attributes
    ----------
    rate : float
        μ: the decay rate M proves over the region.
    drive : float
        ``w0 + Σ c_j r_j``: what the mismatch feeds into V_ε.
    output_factor : float
    t0 : float
    nominal_peak : float
        ``max_t ‖C e_nom(t)‖``: the design's own error from this start (no mismatch).
    """

    rate: float
    drive: float
    output_factor: float
    t0: float
    nominal_peak: float
    mismatch: MismatchBound = field(repr=False)
    _nominal: object = field(repr=False, default=None)  # t -> ‖C e_nom(t)‖
    _grid: np.ndarray = field(repr=False, default=None)
    _cap: np.ndarray = field(repr=False, default=None)  # on each grid interval: max of V_ε there
    x0: np.ndarray = field(repr=False, default=None)
    output_gap: float = 0.0  # sup over the region of ‖h_P − C T_D‖: the plant's outputs are not the design's
    max_step: float = math.inf  # the coarsest output grid that checks the region between samples

    @property
    def radius(self) -> float:
        """``c_out · max_t V_ε(t)``: the mismatch's share of the bound."""
        return self.output_factor * float(np.max(self._cap))

    @property
    def value(self) -> float:
        """``max_t ‖C e_nom‖ + c_out max_t V_ε (+ the output gap)``: ‖y(t) − η(t)‖ never exceeds it while the state
        stays in the region."""
        return self.nominal_peak + self.radius + self.output_gap

    def over_time(self, t) -> np.ndarray:
        """``‖C e_nom(t)‖ + c_out V_ε(t)`` (V_ε bounded on each grid interval by its larger end's bound)."""
        tt = np.asarray(t, dtype=float)
        if np.any(tt < self.t0 - 1e-12) or np.any(tt > self._grid[-1] + 1e-9 * max(1.0, abs(self._grid[-1]))):
            raise ValueError(
                f"the bound covers [{self.t0:g}, {self._grid[-1]:g}]; got times outside it: compute the bound over "
                "the run's own t_span (MismatchBound.bound(x0, t_span))"
            )
        k = np.clip(np.searchsorted(self._grid, tt, side="right") - 1, 0, self._cap.size - 1)
        return self._nominal(tt) + self.output_factor * self._cap[k] + self.output_gap

    def check(self, result) -> RobustCheck:
        """Whether ``result`` (a :class:`~hierflat.Result` of this run) stayed in the region and under the bound.

        Raises
        ------
        ValueError
            If ``result`` is not a run this bound was computed for (another start or start time, noise when the
            bound assumed none), or its output grid is too coarse to check the region between samples (the
            message gives the ``t_eval`` to simulate with).  A plant or noise magnitude other than the
            bound's cannot be told from a Result: that is the caller's to keep.
        """
        from ..sim.result import Result

        if not isinstance(result, Result):
            raise TypeError(f"check takes the Result of a run (hierflat.simulate), got {type(result).__name__}")
        if result.x.shape[0] and self.x0 is not None:
            if not np.allclose(result.x[0], self.x0, rtol=1e-12, atol=1e-12) or abs(result.t[0] - self.t0) > 1e-12:
                raise ValueError(
                    "this bound was computed for another run (its start is x0 at t0 = "
                    f"{self.t0:g}); compute the bound of this run with MismatchBound.bound(x0, t_span)"
                )
        ctl = self.mismatch.controller
        if result.architecture != getattr(type(ctl), "architecture", result.architecture):
            raise ValueError(
                f"this bound was computed for a {type(ctl).architecture} design, and the run is {result.architecture}"
            )
        if result.t.size:  # the plan this bound follows: η = H z(t) of the run must be the controller's
            from ..sim.run_inputs import plan_values

            Z, _ = plan_values(ctl, np.asarray(result.t, dtype=float))
            eta = Z @ np.asarray(ctl.simulation_function.abstraction.H, dtype=float).T
            if result.eta.shape != eta.shape or not np.allclose(result.eta, eta, rtol=1e-9, atol=1e-9):
                raise ValueError(
                    "this bound was computed for another controller: the run's abstract output η(t) is not this "
                    "design's plan; compute the bound with the controller the run flew"
                )
        if self.mismatch.disturbance is None and result.disturbance != "none":
            raise ValueError(
                f"this bound assumes no disturbance of the plant's inputs, and the run had {result.disturbance}: "
                "compute it with mismatch_bound(..., disturbance=<a bound on |d_j|>)"
            )
        from ..sim.setup import ON_COMPENSATOR

        if ON_COMPENSATOR in result.noise:
            raise ValueError(
                "the run measured the compensator states with noise too; the robust bound assumes them exact "
                "(they are the controller's own): simulate without noise_on_compensator"
            )
        if self.mismatch.noise is None and result.noise != "none":
            raise ValueError(
                f"this bound assumes no measurement noise, and the run had {result.noise}: compute it with "
                "mismatch_bound(..., noise=<the noise's bound>)"
            )
        steps = np.diff(np.asarray(result.t, dtype=float))
        if steps.size and float(np.max(steps)) > self.max_step * (1 + 1e-9):
            n = int(math.ceil((result.t[-1] - result.t[0]) / self.max_step)) + 1
            raise ValueError(
                f"the run's output times are up to {float(np.max(steps)):.3g} apart, too coarse to check that the "
                f"state stayed in the region between them (the loop's fastest time scale asks for "
                f"{self.max_step:.3g}): simulate with t_eval={n} or more"
            )
        dist = self.mismatch.disturbance
        global_ = (not self.mismatch.variables and self.mismatch.noise is None
                   and (dist is None or not dist.state_dependent))  # (a constant mismatch: no region)  # fmt: skip
        exit_ = None if global_ else self.mismatch.region.exit(result.state_names, result.t, result.x)
        env = self.over_time(result.t)
        err = np.asarray(result.output_error, dtype=float)
        # the run's own integration error: relative to the envelope's peak (an envelope that touches 0, the
        # design's own error with no mismatch, is matched only to the run's accuracy), as the nominal bound's
        # check (BOUND_RTOL), and CHECK_ATOL absolute
        peak = float(np.max(env)) if env.size else 0.0
        slack = BOUND_RTOL * peak + CHECK_ATOL * max(1.0, peak)
        ratio = float(np.max(err / (env + slack))) if err.size else math.nan  # (≤ 1 exactly when within)
        within = bool(err.size) and bool(np.all(err <= env + slack))
        held = bool(result.ok) and exit_ is None and within
        worst = None
        if err.size and not within:
            k = int(np.argmax(err - env))
            worst = (float(result.t[k]), float(err[k] - env[k]))
        return RobustCheck(held, exit_ is None, exit_, ratio, float(np.max(err)) if err.size else math.nan,
                           self.value, worst)  # fmt: skip


@dataclass(frozen=True)
class NoiseTerms:
    """Entrywise bounds of what measurement noise ``|n| ≤ ε`` adds to the mismatch (:func:`mismatch_bound`).

    With the measured state ``x + n`` the design commands ``w = a(x+n) + b(x+n) u_m`` and computes
    ``u_m = u_nom + K ε + K ΔT`` with ``ΔT = T(x+n) − T(x)``.  By the mean-value theorem, with ∂a/∂x, ∂b/∂x and
    ∂T/∂x enclosed over the region widened by ε (interval arithmetic), ``|ΔT| ≤ NT``, and the changes of δ0 and
    δ1 are ``|J g_P (a(x+n) − a(x))| ≤ N0`` and ``|J g_P (b(x+n) − b(x))| ≤ N1`` entrywise.  Then
    ``ε̇ = (A + BK + (δ1 + δ1n) K) ε + … + (δ1 + δ1n) u_nom + (B + δ1 + δ1n) K ΔT``: δ1n K lowers the decay by
    ``‖|√M| N1 |K M^{-1/2}|‖`` and the rest adds to the forcing (``‖√M X‖ ≤ ‖|√M| N‖`` for ``|X| ≤ N``).
    """

    eps: np.ndarray  # per extended state (0 for the compensator states, which the controller knows)
    N0: np.ndarray
    N1: np.ndarray
    NT: np.ndarray
    D1: np.ndarray  # |δ1| over the region (the mismatch's own)
    B: np.ndarray
    K: np.ndarray

    def rate_loss(self, M: np.ndarray) -> float:
        ev, U = np.linalg.eigh(M)
        S = np.abs((U * np.sqrt(ev)) @ U.T)
        Si = (U / np.sqrt(ev)) @ U.T
        return float(np.linalg.norm(S @ self.N1 @ np.abs(self.K @ Si), 2)) * _INFLATE

    def forcing(self, M: np.ndarray, U_abs: np.ndarray) -> np.ndarray:
        """The noise's forcing of V_ε at the grid points (``U_abs``: |u_nom| there)."""
        ev, U = np.linalg.eigh(M)
        S = np.abs((U * np.sqrt(ev)) @ U.T) * _INFLATE
        const = np.linalg.norm(S @ self.N0) + np.linalg.norm(
            S @ (np.abs(self.B) + self.D1 + self.N1) @ np.abs(self.K) @ self.NT
        )
        return const + np.linalg.norm(U_abs @ (S @ self.N1).T, axis=1)


def _measured_start_forcing(noise: NoiseTerms, M: np.ndarray, loop: _Loop, sf, grid: np.ndarray) -> np.ndarray:
    """What a three-level reference started from the *measured* state adds to the forcing of V_ε, on the grid.

    With ``xi_d0="measured"`` the controller starts ξ_d at ``T(x0 + n0) = ξ_d,nom(t0) + ΔT0``, ``|ΔT0| ≤ NT``;
    the reference then carries ``Φ(t) ΔT0`` (Φ = e^{(A+BK)(t−t0)}, its own loop), and the command
    ``u_v(ξ_d) + K_t(T(x+n) − ξ_d)`` gets ``(K − K_t) Φ(t) ΔT0`` more than the nominal one, which reaches ξ̇
    through ``B + δ1 + δ1n``: ``‖|√M| (|B| + D1 + N1) |(K − K_t) Φ(t)| NT‖``.
    """
    from scipy.linalg import expm

    ev, U = np.linalg.eigh(M)
    S = np.abs((U * np.sqrt(ev)) @ U.T) * _INFLATE
    m, n = sf.K.shape
    G = S @ (np.abs(noise.B) + noise.D1 + noise.N1)[:, :m]
    dK = np.asarray(sf.K, dtype=float) - loop.Kt
    NT = noise.NT[:n]
    step = expm(sf.closed_loop[0] * float(grid[1] - grid[0])) if grid.size > 1 else np.eye(n)
    P = np.eye(n)
    out = np.empty(grid.size)
    for k in range(grid.size):  # (the grid is uniform: Φ(t_k) = step^k)
        out[k] = np.linalg.norm(G @ (np.abs(dK @ P) @ NT))
        P = P @ step
    return out * _INFLATE


def _noise_terms(lin, loop: _Loop, J, gP, region: Region, eps: np.ndarray, d1) -> NoiseTerms:
    """The entrywise bounds of :class:`NoiseTerms` (interval arithmetic over the region, widened by ε)."""
    from .enclosure import enclose

    ext = lin.extended_system
    states = list(ext.states)
    xi = list(loop.xi)
    dvals = {k: sp.Float(float(v)) for k, v in ext.params.items()}
    a = sp.Matrix(lin.a_expr).xreplace(dvals)
    b = sp.Matrix(lin.b_expr).xreplace(dvals)
    n = len(states)
    m = a.shape[0]

    def absmax(exprs, widen: bool) -> np.ndarray:
        exprs = [sp.sympify(e) for e in exprs]
        used = set().union(*(e.free_symbols for e in exprs)) if exprs else set()
        syms = [s for s in states if s in used]
        if not syms:
            return np.array([abs(float(e)) for e in exprs])
        missing = [str(s) for s in syms if str(s) not in region.names]
        if missing:
            raise ValueError(
                f"the noise bound depends on {missing}, which the region does not bound; give their ranges"
            )
        idx = [region.names.index(str(s)) for s in syms]
        w = np.array([eps[states.index(s)] for s in syms]) if widen else 0.0
        enc = enclose(exprs, syms, region.lower[idx] - w, region.upper[idx] + w)
        out = np.maximum(np.abs(enc.lower), np.abs(enc.upper))
        if not np.all(np.isfinite(out)):
            raise ValueError(
                "no robust bound: the noise's effect is unbounded over the region (widened by the noise); "
                "shrink the region away from where the model is undefined"
            )
        return out

    Ga = absmax(list((J * gP)[xi, :]), False).reshape(len(xi), m)
    DA = absmax(list(a.jacobian(states)), True).reshape(m, n)
    DB = absmax([b[i, j].diff(s) for i in range(m) for j in range(m) for s in states], True).reshape(m, m, n)
    DT = absmax(list(J[xi, :]), True).reshape(len(xi), n)
    D1 = absmax(list(d1), False).reshape(d1.shape)
    return NoiseTerms(
        eps=_readonly(eps),
        N0=_readonly(Ga @ (DA @ eps)),
        N1=_readonly((Ga @ (DB @ eps))[:, list(loop.inputs)]),  # (columns: u in the loop's order, as K's rows)
        NT=_readonly(DT @ eps),
        D1=_readonly(D1),
        B=_readonly(loop.B),
        K=_readonly(loop.K),
    )


@dataclass(frozen=True)
class MismatchBound:
    """A plant's mismatch with a design over a region, and the matrix that certifies it (:func:`mismatch_bound`).

    Attributes
    ----------
    region : Region
    M : (n, n) ndarray
        The robust simulation function's matrix (``V = √(eᵀMe)``), valid for every x in the region.
    rate : float
        μ: the decay of V that M proves at every vertex (checked with numpy).
    gamma_v : float
        ``‖√M (BR − PG)‖``.
    w0 : SupBound
        ``sup ‖√M δ0‖`` over the region.
    c : tuple of SupBound
        ``sup ‖√M δ1[:, j]‖`` for each linearized input u_j.
    output_factor : float
        ``max(1, √(max ‖Ce‖²/eᵀMe))``.
    vertices : tuple of ndarray
        The vertex matrices Δ_i whose hull contains δ1(x) over the region (M proves μ at each); empty when δ1
        depends on more than :data:`MAX_VERTEX_FUNCTIONS` functions of the state, and is then enclosed in a
        ball (``mismatch_radius``).
    mismatch_radius : float
        0 with vertices; else ρ with ``‖δ1(x) − Δ_c‖₂ ≤ ρ`` over the region, for the centre Δ_c of the
        functions' intervals (M proves μ for every matrix of that ball, through the S-procedure).
    variables : tuple of str
        The states the mismatch depends on (each bounded by the region).
    """

    region: Region
    M: np.ndarray
    rate: float
    gamma_v: float
    w0: SupBound
    c: tuple[SupBound, ...]
    output_factor: float
    vertices: tuple[np.ndarray, ...]
    variables: tuple[str, ...]
    controller: object = field(repr=False)
    mismatch_radius: float = 0.0
    noise: NoiseTerms | None = None
    output_gap: SupBound | None = None  # sup ‖h_P − h_D‖ over the region when the plant's outputs differ
    #: With noise: about how many times this noise the certificate would tolerate (the decay M proves without
    #: noise over the loss the noise costs it, for the best M; the loss is linear in ε but for the widening
    #: of the region by ε, so this is an upper estimate).  inf when the noise costs no decay.
    noise_headroom: float | None = None
    disturbance: DisturbanceTerms | None = None  # a bound on a disturbance of the plant's inputs
    _setup: object = field(default=None, repr=False, compare=False)  # (:func:`_prepare`: for other noise bounds)
    # the plan's forced part of the nominal loop per (t0, tf) (:func:`_forced_part`): the same for every start
    _forced: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "M", _readonly(self.M))

    def with_plan(self, plan) -> MismatchBound:
        """The same certificate (plant, design, region, M) for the controller flying another plan.

        Only the plan's forced part of the nominal loop depends on the plan; it is computed again by
        :meth:`bound`.  (This is what :func:`hierflat.planning.reach_avoid` uses with ``bound=`` a
        MismatchBound.)
        """
        return replace(self, controller=self.controller.with_plan(plan), _forced={})

    def with_noise(self, noise) -> MismatchBound:
        """The same plant, design and region with another measurement-noise bound (see :func:`mismatch_bound`):
        only the noise's part is computed again (the mismatch, the matrices M and their sup bounds are kept).

        Raises
        ------
        UncertifiedNoise
            If no M keeps a decay with this noise (it says by how much).
        """
        dist = None if self.disturbance is None else self.disturbance.dbar
        return _certify(self._setup, _noise_bound_of(noise, self.controller.linearization), dist)

    def largest_noise(self, *, x0=None, t_span: tuple[float, float] | None = None, allowed: float | None = None,
                      rtol: float = 0.05) -> float:  # fmt: skip
        """:func:`largest_noise` for this plant, design and region, reusing this certificate's noise-free part."""
        _check_search(allowed, x0, t_span, rtol)
        dist = None if self.disturbance is None else self.disturbance.dbar
        return _largest_noise(self._setup, x0, t_span, allowed, rtol, dist)

    def bound(self, x0, t_span: tuple[float, float]) -> RobustBound:
        """The robust bound of a run from ``x0`` (the extended start state) over ``t_span``.

        Raises
        ------
        ValueError
            If the start is outside the region (which state, by how much).
        """
        ctl = self.controller
        lin, sf = ctl.linearization, ctl.simulation_function
        x0 = np.asarray(x0, dtype=float).ravel()
        names = tuple(lin.extended_system.state_names)
        if x0.size != len(names):
            raise ValueError(
                f"x0 has {x0.size} components; the design's extended state has {len(names)}: {list(names)}"
            )
        if not np.all(np.isfinite(x0)):
            bad = names[int(np.flatnonzero(~np.isfinite(x0))[0])]
            raise ValueError(f"x0 must be finite; {bad} = {x0[names.index(bad)]}")
        t0, tf = time_span(t_span)
        p0, p1 = float(ctl.plan.t0), float(ctl.plan.tf)
        if t0 < p0 or (tf > p1 and not getattr(ctl.plan, "hold", False)):
            raise ValueError(
                f"t_span {t_span!r} leaves the plan's interval [{p0:g}, {p1:g}] (a plan with hold=True extends it)"
            )
        out = self.region.exit(names, np.zeros(1), x0[None, :])
        if out is not None:
            idx = self.region.names.index(out[1])
            lo, hi = self.region.lower[idx], self.region.upper[idx]
            by = lo - out[2] if out[2] < lo else out[2] - hi
            raise ValueError(
                f"the start is outside the region: {out[1]} = {out[2]:.6g} is {by:.3g} beyond [{lo:g}, {hi:g}]; "
                "enlarge the region to contain the start"
            )
        Pz0 = np.asarray(ctl.abstract_state(t0), dtype=float) @ sf.abstraction.P.T
        loop = _loop_of(ctl)
        xi_all = lin.T(x0)
        xi0 = xi_all[ctl._xi_abs]
        if loop.Kt is None:  # two-level: the design's own error from ξ0 − Pz0
            e_ref0, e_trk0 = xi0 - Pz0, None
        else:  # three-level: the flat reference from ξ_d0 − Pz0, and the tracking error ξ0 − ξ_d0
            xi_d0 = np.asarray(ctl.initial_state(x0), dtype=float)
            e_ref0, e_trk0 = xi_d0 - Pz0, xi0 - xi_d0
        # the auxiliary chains' own errors ξ_x0 − (y_d, …, y_d^(r−1))(t0)
        e_aux0 = np.concatenate(
            [xi_all[loop.xi[k : k + r]] - aux.reference_derivatives(t0)[:r] for k, r, aux in loop.aux] or [np.zeros(0)]
        )
        key = (t0, tf)
        if key not in self._forced:
            self._forced[key] = _forced_part(ctl, t0, tf)
        nominal, grid, U = _nominal_loop(ctl, e_ref0, t0, tf, e_trk0, e_aux0, self._forced[key])
        c = np.array([ci.upper for ci in self.c])
        a = self.w0.upper + np.abs(U) @ c  # the forcing of V_ε at the grid points
        if self.noise is not None:
            a = a + self.noise.forcing(self.M, np.abs(U))
            if loop.Kt is not None and isinstance(getattr(ctl, "xi_d0", None), str):  # ξ_d0 = T(x0 + n0)
                a = a + _measured_start_forcing(self.noise, self.M, loop, sf, grid)
        if self.disturbance is not None:
            a = a + self.disturbance.forcing(self.M)
        if not np.all(np.isfinite(a)):
            raise ValueError(
                f"no robust bound: the mismatch is unbounded over the region (sup ‖√M δ0‖ = {self.w0.upper:.3g}, "
                f"gains {c.tolist()}): shrink the region away from where the model is undefined"
            )
        a_int = np.maximum(a[:-1], a[1:])  # held at its larger end on each interval
        ff_cap = self._forced[key][3]  # a moving auxiliary reference's y_d^(r) between the grid's points
        if ff_cap.size and np.any(ff_cap):
            a_int = a_int + ff_cap @ c[c.size - ff_cap.shape[1] :]
        mu = self.rate
        decay = np.exp(-mu * np.diff(grid))
        Vk = np.zeros(grid.size)
        for k in range(grid.size - 1):  # exact for the held forcing: V' = -mu V + a_k
            Vk[k + 1] = decay[k] * Vk[k] + (1.0 - decay[k]) * a_int[k] / mu
        cap = np.maximum(Vk[:-1], a_int / mu)  # V_ε on [t_k, t_k+1] lies between V_k and a_k/mu
        cap = np.minimum(cap, np.maximum(Vk[:-1], Vk[1:]) + (1.0 - decay) * a_int / mu) * _INFLATE
        fine = np.linspace(t0, tf, 10 * grid.size - 9)
        gap = 0.0 if self.output_gap is None else self.output_gap.upper
        return RobustBound(mu, float(np.max(a)), self.output_factor, t0, float(np.max(nominal(fine))), self,
                           nominal, grid, cap, _readonly(x0), gap, _check_step(ctl))  # fmt: skip


#: Expressions up to this many operations are simplified (sympy's ``simplify``, whose cost grows steeply: 90 s
#: was seen for one 261-operation entry of a planar arm's mismatch); larger ones only have their fractions
#: cancelled.  Either way the enclosure is sound: simplifying only makes it tighter.
SIMPLIFY_OPS = 120


def _tidy(expr):
    """An entry of the mismatch made smaller before it is enclosed (see :data:`SIMPLIFY_OPS`)."""
    e = sp.sympify(expr)
    if e.is_number:
        return e
    if sp.count_ops(e) <= SIMPLIFY_OPS:
        return sp.simplify(e)
    out = sp.cancel(sp.together(e))
    return out if sp.count_ops(out) < sp.count_ops(e) else e


def _by_name(expr, table: Mapping[str, sp.Symbol]):
    e = sp.sympify(expr)
    return e.xreplace({s: table[str(s)] for s in e.free_symbols if str(s) in table})


#: Up to this many distinct state functions in δ1 the mismatch is enclosed in the hull of the 2^k vertex
#: matrices of their intervals (one LMI per vertex); beyond it, in a ball around their centre (one LMI, more
#: conservative: the triangle inequality over the functions' ranges).
MAX_VERTEX_FUNCTIONS = 12


@dataclass(frozen=True, eq=False)
class _MismatchSet:
    """Where δ1(x) lies for every x in the region: the hull of ``vertices``, or (no vertices) the ball
    ``‖δ1(x) − center‖₂ ≤ radius``."""

    vertices: list
    center: np.ndarray
    radius: float
    rows: tuple = ()  # (the rows and columns of δ1 that are not identically zero)
    cols: tuple = ()


def _mismatch_set(d1: sp.Matrix, variables, lo, hi) -> _MismatchSet:
    """A set of matrices that contains δ1(x) for every x in the box.

    δ1 is written as ``Σ_k p_k(x) E_k``: entries that are the same function up to a constant factor share one
    parameter p_k (the PVTOL's sin 2θ/u1 in two places), which keeps the set close to the true one; each p_k
    is enclosed in an interval [l_k, u_k] by interval arithmetic.  Up to :data:`MAX_VERTEX_FUNCTIONS`
    parameters the set is the hull of the 2^k combinations of ends; beyond, the ball around
    ``Σ_k (l_k + u_k)/2 E_k`` of radius ``Σ_k (u_k − l_k)/2 ‖E_k‖₂`` (rounded up).
    """
    import itertools

    from .enclosure import enclose

    groups: dict = {}
    for i in range(d1.shape[0]):
        for j in range(d1.shape[1]):
            e = sp.sympify(d1[i, j])
            if e == 0:
                continue
            coeff, rest = e.as_coeff_Mul()
            groups.setdefault(rest, []).append((i, j, float(coeff)))
    base = np.zeros(d1.shape)
    if not groups:
        return _MismatchSet([base], base, 0.0)
    funcs = list(groups)
    enc = enclose(funcs, variables, lo, hi)
    if not (np.all(np.isfinite(enc.lower)) and np.all(np.isfinite(enc.upper))):
        raise ValueError(
            "no robust bound: δ1 is unbounded over the region (the model is undefined inside it); shrink it"
        )

    def matrix(f) -> np.ndarray:
        E = np.zeros(d1.shape)
        for i, j, coeff in groups[f]:
            E[i, j] += coeff
        return E

    E = [matrix(f) for f in funcs]
    if len(funcs) > MAX_VERTEX_FUNCTIONS:
        mid = 0.5 * (enc.lower + enc.upper)
        half = 0.5 * (enc.upper - enc.lower)
        center = sum((m * Ek for m, Ek in zip(mid, E)), base.copy())
        radius = sum(float(h) * float(np.linalg.norm(Ek, 2)) for h, Ek in zip(half, E))
        used = np.any([Ek != 0 for Ek in E], axis=0)
        rows = tuple(int(i) for i in np.flatnonzero(used.any(axis=1)))
        cols = tuple(int(j) for j in np.flatnonzero(used.any(axis=0)))
        return _MismatchSet([], center, radius * (1.0 + 1e-9) + 1e-300, rows, cols)
    out = []
    for ends in itertools.product((0, 1), repeat=len(funcs)):
        D = base.copy()
        for Ek, e, lo_, hi_ in zip(E, ends, enc.lower, enc.upper):
            D += Ek * (hi_ if e else lo_)
        out.append(D)
    return _MismatchSet(out, sum(out) / len(out), 0.0)


def _shifted_lyapunov(Acl: np.ndarray) -> tuple[np.ndarray, float]:
    """A Lyapunov matrix of ``Acl`` shifted by half its abscissa (repeated poles make the plain one prove little),
    and 90 % of the abscissa: the first decay tried."""
    from scipy.linalg import solve_continuous_lyapunov

    n = Acl.shape[0]
    abscissa = -float(np.max(np.linalg.eigvals(Acl).real))
    return solve_continuous_lyapunov((Acl + 0.5 * abscissa * np.eye(n)).T, -np.eye(n)), 0.9 * abscissa


def _decay_at(M: np.ndarray, Acl: np.ndarray) -> float:
    """The largest μ with AclᵀM + M Acl ≼ −2μM (a generalized eigenvalue problem through M's Cholesky factor)."""
    L = np.linalg.cholesky(M)
    S = Acl.T @ M + M @ Acl
    Z = np.linalg.solve(L, np.linalg.solve(L, 0.5 * (S + S.T)).T)
    return float(-np.linalg.eigvalsh(0.5 * (Z + Z.T)).max() / 2.0)


def _decay_in_ball(M: np.ndarray, Acl: np.ndarray, K: np.ndarray, rho: float, eps: float, rows, cols) -> float:
    """The largest μ that M proves for every ``A + (B + D)K`` with ‖D − D_c‖₂ ≤ ρ, D − D_c nonzero only in
    ``rows`` and ``cols`` (``Acl = A + (B + D_c)K``).

    With Δ = D − D_c = L Δᵣ R (L, R selecting those rows and columns, ‖Δᵣ‖₂ ≤ ρ):
    ``2xᵀMΔKx ≤ xᵀMLLᵀMx/ε + ερ²xᵀ(RK)ᵀ(RK)x`` for any ε > 0, so
    ``AclᵀM + M Acl + ερ²(RK)ᵀ(RK) + MLLᵀM/ε ≼ −2μM`` proves μ for every such Δ (a generalized eigenvalue
    problem through M's Cholesky factor, as :func:`_decay_at`).
    """
    L = np.linalg.cholesky(M)
    ML, RK = M[:, rows], K[cols, :]
    S = Acl.T @ M + M @ Acl + eps * rho**2 * (RK.T @ RK) + (ML @ ML.T) / eps
    Z = np.linalg.solve(L, np.linalg.solve(L, 0.5 * (S + S.T)).T)
    return float(-np.linalg.eigvalsh(0.5 * (Z + Z.T)).max() / 2.0)


def _robust_Ms(loop: _Loop, mset: _MismatchSet, rate_hint: float, M0: np.ndarray
               ) -> list[tuple[np.ndarray, float]]:  # fmt: skip
    """Matrices M ≽ CᵀC with a decay μ over the mismatch set (every vertex, or the whole ball), for a few μ
    (γ_v kept small); each checked with numpy.

    Returns ``[(M, μ proven), …]`` (a larger μ costs a larger M: the caller keeps the one whose bound is least).
    """
    import warnings

    import cvxpy as cp

    A, B, C, X, K = loop.A, loop.B, loop.C, loop.X, loop.K
    n = A.shape[0]
    vertices, ball = mset.vertices, not mset.vertices
    ev, U = np.linalg.eigh(0.5 * (M0 + M0.T))
    S = (U * np.sqrt(ev)) @ U.T  # coordinates ẽ = S e, where the nominal M is the identity: M = S M̃ S
    Si = (U / np.sqrt(ev)) @ U.T
    Acl_c = A + (B + mset.center) @ K
    tilde = [S @ (A + (B + D) @ K) @ Si for D in vertices] if not ball else [S @ Acl_c @ Si]
    Ct, Xt = C @ Si, S @ X
    rho = mset.radius
    # the ball's matrices are nonzero only in the rows and columns the mismatch has (the chains' ends): Δ = Lₛ Δᵣ Rₛ
    rows, cols = mset.rows, mset.cols
    Ls = np.eye(n)[:, rows]
    RKt = K[cols, :] @ Si
    out = []
    for frac in (1.0, 0.8, 0.6, 0.4, 0.25, 0.1):
        mu = rate_hint * frac
        Mt = cp.Variable((n, n), symmetric=True)
        t = cp.Variable()
        cons = [Mt - Ct.T @ Ct >> 0]
        if Xt.size:
            cons.append(t * np.eye(Xt.shape[1]) - Xt.T @ Mt @ Xt >> 0)
        if not ball:
            cons += [-(At.T @ Mt + Mt @ At + 2 * mu * Mt) >> 0 for At in tilde]
        else:  # [[ÃᵀM̃ + M̃Ã + 2μM̃ + ερ²K̃ᵀK̃, M̃S], [SM̃, −εI]] ≼ 0 (see _decay_in_ball)
            eps = cp.Variable(nonneg=True)
            At, SL = tilde[0], S @ Ls
            Z = cp.bmat([[At.T @ Mt + Mt @ At + 2 * mu * Mt + eps * rho**2 * (RKt.T @ RKt), Mt @ SL],
                         [SL.T @ Mt, -eps * np.eye(len(rows))]])  # fmt: skip
            cons.append(-0.5 * (Z + Z.T) >> 0)
        obj = cp.Minimize((t if Xt.size else 0) + cp.trace(Mt) / n * 1e-3)
        with warnings.catch_warnings():  # (an inaccurate solution is checked below like any other)
            warnings.simplefilter("ignore")
            try:
                cp.Problem(obj, cons).solve(solver=cp.CLARABEL)
            except cp.error.SolverError:
                continue
        if Mt.value is None:
            continue
        M = S @ (0.5 * (Mt.value + Mt.value.T)) @ S
        try:
            if not ball:
                proven = min(_decay_at(M, A + (B + D) @ K) for D in vertices)
            else:  # (any ε > 0 proves what it proves: the solver's, and a few around it)
                e0 = float(eps.value) if eps.value is not None and float(eps.value) > 0 else 1.0
                proven = max(_decay_in_ball(M, Acl_c, K, rho, e0 * f, rows, cols) for f in (0.5, 1.0, 2.0))
            proven *= 1.0 - 1e-8
        except np.linalg.LinAlgError:
            continue
        if proven > 0:
            out.append((M, proven))
    if not out:
        if ball:
            own = float(np.max(np.linalg.eigvals(Acl_c).real))
            raise ValueError(
                f"no robust bound: no matrix M proves a decay for every x in the region (the mismatch depends on "
                f"more than {MAX_VERTEX_FUNCTIONS} functions of the state and is enclosed in a ball of radius "
                f"{rho:.3g} around its centre, whose own loop {'is unstable' if own >= 0 else 'decays'} at "
                f"{abs(own):.3g}; decays tried down to {0.1 * rate_hint:.3g}); shrink the region, or fly a design "
                "closer to the plant"
            )
        # by how much: the worst vertex's own loop (no common M can exist when one vertex is unstable)
        abscissae = [float(np.max(np.linalg.eigvals(A + (B + D) @ K).real)) for D in vertices]
        worst = max(abscissae)
        how = (
            f"at the worst vertex the loop itself is unstable (an eigenvalue with real part {worst:+.3g})"
            if worst >= 0
            else f"every vertex's loop is stable (the worst decays at {-worst:.3g}), but no one M proves it at all "
            f"{len(vertices)} vertices together"
        )
        raise ValueError(
            f"no robust bound: no matrix M proves a decay for every x in the region ({len(vertices)} vertex "
            f"matrices of the mismatch, decays tried down to {0.1 * rate_hint:.3g}): {how}; shrink the region, or "
            "fly a design closer to the plant"
        )
    return out


def mismatch_bound(
    controller, plant, region: Region | Mapping, *, noise: float | Mapping[str, float] | None = None,
    disturbance: float | Mapping[str, float] | None = None, max_boxes: int = 400,
) -> MismatchBound:  # fmt: skip
    """Bound the mismatch between ``plant`` and the design of ``controller`` over ``region`` (module notes).

    Parameters
    ----------
    controller : TwoLevelController or ThreeLevelController
        The design.  Its auxiliary loops (outputs left out of the abstraction, the quadrotor's yaw) are part of
        the loop the bound follows: the mismatch and the noise may drive them, and their errors feed back
        through δ1 like the abstracted chains' (:class:`_Loop`).  For the three-level hierarchy the
        loop that the mismatch perturbs is the tracking loop (12), ``u = u_v + K_t (ξ − ξ_d)``: the bound
        is ``‖y − η‖ ≤ ‖C(ξ_d − Pz) + C e_trk‖ + c_out V_ε`` on the true plant, not only on the flat
        reference system.
    plant : ControlAffineSystem
        The plant flown, with the design model's state and input names.
    region : Region or mapping
        The box of the extended state (``{name: (lower, upper)}``) over which the mismatch is bounded.
    noise : float, sequence or mapping, optional
        A bound on the measurement noise, ``|n_i| ≤ ε_i`` on the model's states (a number for all of them, one
        per state, or ``{state: ε}``; a noise model's ``bound(n)`` gives it; the compensator states are the
        controller's own and exact): the design then computes its command from ``x + n`` (see
        :class:`NoiseTerms`).  In the three-level hierarchy the noise enters through the tracking loop:
        ``u = u_v(ξ_d) + K_t (T(x+n) − ξ_d) = u_nom + K_t ε + K_t ΔT`` (ξ_d is the controller's own, exact).
    disturbance : float, sequence or mapping, optional
        A bound on a disturbance of the plant's inputs (``simulate(..., disturbance=d)``: ``w + d`` reaches the
        plant), ``|d_j(t)| ≤ d̄_j``: a number for all inputs, one per plant input, or ``{input: d̄}``.  In the
        design's coordinates it is ``J g_P d``; with ``|J g_P|`` enclosed entrywise over the region (G), it
        adds ``‖|√M| G d̄‖`` to the forcing of V_ε.
    max_boxes : int
        Work limit of each enclosure.

    Returns
    -------
    MismatchBound

    Raises
    ------
    ValueError
        If the mismatch depends on a state the region does not bound, is unbounded over it, or no M
        certifies a decay over it.
    UncertifiedNoise
        (a ValueError) If the noise lowers the decay below 0 for every M: it says by how much, and about how
        many times the noise would be certified.
    """
    region = _checked_region(controller, region, max_boxes)
    noise = _noise_bound_of(noise, controller.linearization)
    return _certify(_prepare(controller, plant, region, max_boxes), noise, disturbance)


def _noise_bound_of(noise, lin):
    """A noise model's own bound (a constant bias's value, a uniform noise's magnitude), or ``noise`` itself."""
    if noise is not None and hasattr(noise, "bound") and callable(noise.bound):
        own = noise.bound(lin.system.n)
        if own is None:
            raise ValueError(f"the noise ({noise.describe()}) has no bound; give noise as a number or one per state")
        return own
    return noise


def _checked_region(controller, region, max_boxes) -> Region:
    """The arguments of :func:`mismatch_bound` checked; the region as a :class:`Region`."""
    from ..controllers import ThreeLevelController, TwoLevelController

    if not isinstance(controller, (TwoLevelController, ThreeLevelController)):
        raise TypeError(f"mismatch_bound takes a hierarchy (two- or three-level), got {type(controller).__name__}")
    lin = controller.linearization
    if not isinstance(region, Region):
        if not isinstance(region, Mapping):
            raise TypeError(
                f"region must be a Region or a mapping {{state: (lower, upper)}}, got {type(region).__name__}"
            )
        region = Region.box(region)
    if not (isinstance(max_boxes, int) and max_boxes >= 1):
        raise ValueError(f"max_boxes must be a whole number >= 1, got {max_boxes!r}")
    ext = lin.extended_system
    unknown = [n for n in region.names if n not in ext.state_names]
    if unknown:
        import difflib

        hints = [f"{n!r} (did you mean {difflib.get_close_matches(n, ext.state_names, n=1)[0]!r}?)"
                 if difflib.get_close_matches(n, ext.state_names, n=1) else repr(n) for n in unknown]  # fmt: skip
        raise ValueError(f"the region names {', '.join(hints)}, not states of the design: {list(ext.state_names)}")
    return region


@dataclass(frozen=True, eq=False)
class _Setup:
    """What a certificate needs that does not depend on the noise (:func:`_prepare`): the mismatch in the
    design's coordinates, its vertices, the nominal loop's forced part, and the candidate matrices M with
    their sup bounds (computed once, on first use), so that :func:`largest_noise` pays for them once."""

    controller: object
    region: Region
    loop: _Loop
    J: sp.Matrix
    gP: sp.Matrix
    d0: sp.Matrix
    d1: sp.Matrix
    variables: tuple
    lo: np.ndarray
    hi: np.ndarray
    mismatch: _MismatchSet
    gap: SupBound | None
    rate_hint: float
    M0: np.ndarray
    forced: tuple
    U_sel: np.ndarray
    max_boxes: int
    g_plant: sp.Matrix  # the plant's own g (n0 × m), in the design's state symbols
    _candidates: list = field(default_factory=list)

    def candidates(self) -> list[tuple[np.ndarray, float, SupBound, tuple, float]]:
        """``[(M, μ proven without noise, w0, c, output factor), …]`` (the robust LMI's matrices)."""
        if not self._candidates:
            C = self.loop.C
            for M, rate in _robust_Ms(self.loop, self.mismatch, self.rate_hint, self.M0):
                ev, U = np.linalg.eigh(M)
                W = ((U * np.sqrt(ev)) @ U.T) * _INFLATE  # √M, rounded up

                def sup(exprs, W=W) -> SupBound:
                    if all(sp.sympify(e) == 0 for e in exprs):
                        return SupBound(0.0, 0.0, 0, "identically zero")
                    return sup_norm(list(exprs), self.variables, self.lo, self.hi, weight=W, max_boxes=self.max_boxes)

                L = np.linalg.cholesky(M)
                Y = np.linalg.solve(L, C.T)
                ratio = float(np.max(np.linalg.eigvalsh(Y.T @ Y))) if C.size else 0.0
                c = tuple(sup(list(self.d1[:, j])) for j in range(self.d1.shape[1]))
                self._candidates.append((M, rate, sup(list(self.d0)), c, max(1.0, math.sqrt(ratio))))
        return self._candidates


def _prepare(controller, plant, region: Region, max_boxes: int) -> _Setup:
    """The noise-independent part of :func:`mismatch_bound` (its arguments already checked)."""
    from ..sim.plant_loop import PlantLoop

    lin, sf = controller.linearization, controller.simulation_function
    loop = _loop_of(controller)
    ext = lin.extended_system
    pext = PlantLoop.build(plant, lin).extended
    if tuple(pext.state_names) != tuple(ext.state_names):
        raise ValueError(
            f"the plant's extended states {list(pext.state_names)} are not the design's {list(ext.state_names)}"
        )
    table = {str(s): s for s in ext.states}
    dvals = {k: sp.Float(float(v)) for k, v in ext.params.items()}
    pvals = {k: sp.Float(float(v)) for k, v in pext.params.items()}
    fD = sp.Matrix(ext.f).xreplace(dvals)
    gD = sp.Matrix(ext.g).xreplace(dvals)
    fP = sp.Matrix(pext.f).xreplace(pvals).applyfunc(lambda e: _by_name(e, table))
    gP = sp.Matrix(pext.g).xreplace(pvals).applyfunc(lambda e: _by_name(e, table))
    # the plant's own input matrix (a disturbance adds to the inputs reaching the plant, prolonged ones too),
    # through the design's input transformation when it has one (d is added to the transformed inputs)
    from ..sim.plant_loop import design_plant

    driven = design_plant(plant, lin)
    g_plant = sp.Matrix(driven.g).xreplace({k: sp.Float(float(v)) for k, v in driven.params.items()})
    g_plant = g_plant.applyfunc(lambda e: _by_name(e, table))
    J = sp.Matrix(lin.T_expr).xreplace(dvals).jacobian(list(ext.states))
    a = sp.Matrix(lin.a_expr).xreplace(dvals)
    b = sp.Matrix(lin.b_expr).xreplace(dvals)
    dF = (fP - fD).applyfunc(_tidy)
    dG = (gP - gD).applyfunc(_tidy)
    xi = list(loop.xi)  # (the abstracted chains in the simulation function's order, then the auxiliary ones)
    d0 = (J * (dF + dG * a))[xi, :].applyfunc(_tidy)
    d1 = (J * dG * b)[xi, list(loop.inputs)].applyfunc(_tidy)
    used = set().union(*(sp.sympify(e).free_symbols for e in (*d0, *d1)))
    variables = tuple(s for s in ext.states if s in used)
    unbounded = [str(s) for s in variables if str(s) not in region.names]
    if unbounded:
        raise ValueError(f"the mismatch depends on {unbounded}, which the region does not bound; give their ranges")
    idx = [region.names.index(str(s)) for s in variables]
    lo, hi = region.lower[idx], region.upper[idx]
    mset = _mismatch_set(d1, variables, lo, hi)
    gap = _output_gap(lin, pext, controller, region, table, dvals, pvals, max_boxes)
    Kt = loop.Kt
    if Kt is None:  # two-level: the interface's K closes the loop on ξ; scaled by Lemma 1's M
        M0, rate_hint = sf.M, iss_gains(sf, "state").decay
    else:  # three-level: the tracking loop (12) closes it on ξ − ξ_d; scaled by its Lyapunov matrix
        M0, rate_hint = _shifted_lyapunov(sf.system.A + sf.system.B @ Kt)
    if loop.aux:  # the auxiliary loops (the quadrotor's yaw PD): their own closed loop, scaled the same way
        from scipy.linalg import block_diag

        Mx, hint_x = _shifted_lyapunov(loop.aux_matrix())
        M0, rate_hint = block_diag(M0, Mx), min(rate_hint, hint_x)
    t0, tf = float(controller.plan.t0), float(controller.plan.tf)  # (the M kept: least bound from the plan's start)
    zero = np.zeros(loop.n_abs)
    forced = _forced_part(controller, t0, tf)
    _, _, U_sel = _nominal_loop(controller, zero, t0, tf, None if loop.Kt is None else zero, forced=forced)
    return _Setup(controller, region, loop, J, gP, d0, d1, variables, lo, hi, mset, gap, rate_hint, M0, forced,
                  U_sel, max_boxes, g_plant)  # fmt: skip


def _disturbance_terms(setup: _Setup, disturbance) -> DisturbanceTerms | None:
    """The bound of a plant-input disturbance in the design's coordinates (see :func:`mismatch_bound`)."""
    if disturbance is None:
        return None
    lin = setup.controller.linearization
    inputs = list(lin.system.input_names)
    dbar = np.zeros(len(inputs))
    if isinstance(disturbance, Mapping):
        for name, value in disturbance.items():
            if name not in inputs:
                raise ValueError(f"disturbance names {name!r}, which is not an input of the plant: {inputs}")
            dbar[inputs.index(name)] = float(value)
    elif np.ndim(disturbance) == 0:
        dbar[:] = float(disturbance)
    else:
        vec = np.abs(np.asarray(disturbance, dtype=float).ravel())
        if vec.size != len(inputs):
            raise ValueError(f"disturbance has {vec.size} bounds; give one per plant input {inputs}")
        dbar[:] = vec
    if not (np.all(dbar >= 0) and np.all(np.isfinite(dbar))):
        raise ValueError(f"disturbance bounds must be finite and >= 0, got {disturbance!r}")
    n0 = lin.system.n
    Gd = sp.zeros(setup.gP.shape[0], setup.g_plant.shape[1])  # w + d reaches the plant; the compensator is exact
    Gd[:n0, :] = setup.g_plant
    exprs = list((setup.J * Gd)[list(setup.loop.xi), :])
    states = list(lin.extended_system.states)
    used = set().union(*(sp.sympify(e).free_symbols for e in exprs))
    syms = [x for x in states if x in used]
    rows = len(setup.loop.xi)
    if not syms:
        G = np.abs(np.array([float(e) for e in exprs])).reshape(rows, len(inputs))
        return DisturbanceTerms(_readonly(dbar), _readonly(G), state_dependent=False)
    else:
        missing = [str(x) for x in syms if str(x) not in setup.region.names]
        if missing:
            raise ValueError(
                f"the disturbance's effect depends on {missing}, which the region does not bound; give their ranges"
            )
        from .enclosure import enclose

        idx = [setup.region.names.index(str(x)) for x in syms]
        enc = enclose(exprs, syms, setup.region.lower[idx], setup.region.upper[idx])
        G = np.maximum(np.abs(enc.lower), np.abs(enc.upper)).reshape(rows, len(inputs))
        if not np.all(np.isfinite(G)):
            raise ValueError("no robust bound: the disturbance's effect is unbounded over the region; shrink it")
    return DisturbanceTerms(_readonly(dbar), _readonly(G))


@dataclass(frozen=True)
class DisturbanceTerms:
    """A plant-input disturbance ``|d_j| ≤ d̄_j`` in the design's coordinates: ``|J g_P| ≤ G`` over the region."""

    dbar: np.ndarray
    G: np.ndarray
    state_dependent: bool = True  # whether G was enclosed over the region (else it holds everywhere)

    def forcing(self, M: np.ndarray) -> float:
        """``‖|√M| G d̄‖`` (rounded up): what the disturbance adds to the forcing of V_ε."""
        ev, U = np.linalg.eigh(M)
        S = np.abs((U * np.sqrt(ev)) @ U.T) * _INFLATE
        return float(np.linalg.norm(S @ self.G @ self.dbar)) * _INFLATE


def _certify(setup: _Setup, noise, disturbance=None) -> MismatchBound:
    """The certificate with a noise bound (None, a number, one per measured state or a mapping) and a bound on a
    disturbance of the plant's inputs."""
    controller, loop, region = setup.controller, setup.loop, setup.region
    lin = controller.linearization
    ext = lin.extended_system
    dist = _disturbance_terms(setup, disturbance)
    terms = None
    if noise is not None:
        eps = np.zeros(len(ext.states))
        plant_states = list(lin.system.state_names)
        if isinstance(noise, Mapping):
            for name, value in noise.items():
                if name not in plant_states:
                    raise ValueError(f"noise names {name!r}, which is not a measured state of {plant_states}")
                try:
                    eps[plant_states.index(name)] = float(value)
                except (TypeError, ValueError):
                    raise ValueError(f"the noise bound of {name} must be a number >= 0, got {value!r}") from None
        elif np.ndim(noise) == 0:
            try:
                eps[: len(plant_states)] = float(noise)
            except (TypeError, ValueError):
                raise ValueError(
                    f"noise must be a number, one per measured state or a mapping, got {noise!r}"
                ) from None
        else:
            try:
                vec = np.asarray(noise, dtype=float).ravel()
            except (TypeError, ValueError):
                raise ValueError(f"noise bounds must be numbers, got {noise!r}") from None
            if vec.size != len(plant_states):
                raise ValueError(f"noise has {vec.size} bounds; give one per measured state {plant_states}")
            eps[: len(plant_states)] = vec
        if not (np.all(eps >= 0) and np.all(np.isfinite(eps))):
            raise ValueError(f"noise bounds must be finite and >= 0, got {noise!r}")
        terms = _noise_terms(lin, loop, setup.J, setup.gP, region, eps, setup.d1)
    U_sel = setup.U_sel
    r = np.max(np.abs(U_sel), axis=0)
    best, short, headroom, unbounded = None, [], 0.0, None
    for M, rate, w0, c, output_factor in setup.candidates():
        if terms is not None:
            loss = terms.rate_loss(M)
            headroom = max(headroom, rate / loss if loss > 0 else math.inf)
            if not rate > loss:
                short.append((rate, loss))
                continue
            rate = rate - loss
        cand = MismatchBound(
            region=region,
            M=M,
            rate=rate,
            gamma_v=gain_of(M, loop.X),
            w0=w0,
            c=c,
            output_factor=output_factor,
            vertices=tuple(_readonly(D) for D in setup.mismatch.vertices),
            mismatch_radius=setup.mismatch.radius,
            variables=tuple(str(s) for s in setup.variables),
            controller=controller,
            noise=terms,
            output_gap=setup.gap,
            disturbance=dist,
        )
        drive = cand.w0.upper + sum(ci.upper * rj for ci, rj in zip(cand.c, r))
        if terms is not None:
            drive += float(np.max(terms.forcing(M, np.abs(U_sel))))
        if dist is not None:
            drive += dist.forcing(M)
        radius = cand.output_factor * drive / rate
        if not math.isfinite(radius):
            unbounded = (cand.w0.upper, [ci.upper for ci in cand.c])
            continue
        if best is None or radius < best[0]:
            best = (radius, cand)
    if best is None and not short:
        w0, cs = unbounded
        raise ValueError(
            f"no robust bound: the mismatch is unbounded over the region (sup ‖√M δ0‖ = {w0:.3g}, gains {cs}): the "
            "model is undefined inside it (a division by zero?); shrink the region away from where it is"
        )
    if best is None:
        # the loss is (nearly) linear in ε: the best matrix's proven decay over its loss scales the noise down
        mu, loss = max(short, key=lambda p: p[0] / p[1])
        raise UncertifiedNoise(
            mu / loss,
            f"no robust bound: the noise (|n_i| <= {_eps_text(terms.eps)}) lowers the decay M proves over the region "
            f"by {loss:.3g}, more than "
            f"the {mu:.3g} it proves without noise (by {loss - mu:.3g}, for the best of {len(short)} matrices); the "
            f"loss grows with the noise, so about {mu / loss:.2g} times this noise would be certified "
            "(largest_noise finds it): a smaller noise, a smaller region, or a design with a larger λ",
        )
    best[1]._forced[(float(controller.plan.t0), float(controller.plan.tf))] = setup.forced
    if terms is not None:
        object.__setattr__(best[1], "noise_headroom", headroom)
    object.__setattr__(best[1], "_setup", setup)
    return best[1]


@dataclass(frozen=True)
class _Loop:
    """The linear loop the bound follows, on every chain of ξ: the abstracted ones (in the simulation function's
    order), then the auxiliary loops' (the quadrotor's yaw), each with its own tracking law.

    ``A, B`` are the Brunovsky matrices of all chains, ``C`` reads the abstracted outputs only (the bound covers
    ‖y − η‖ there), ``X = [BR − PG; 0]`` feeds the plan's input, and ``K`` is the gain a state error ε sees:
    blockdiag(K, K_x) for the two-level interface, blockdiag(K_t, K_x) for the three-level tracking loop (12),
    with ``K_x = −[c_0 … c_(r−1)]`` of each auxiliary loop.
    """

    xi: np.ndarray  # indices into ξ = T(x): abstracted chains first, then the auxiliary chains
    inputs: np.ndarray  # indices into u, in the same order
    n_abs: int
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    X: np.ndarray
    K: np.ndarray
    Kt: np.ndarray | None  # the tracking gain on the abstracted chains (three-level), else None
    aux: tuple  # (offset in the loop's ξ, r, TrackingLoop) for each auxiliary chain

    @property
    def n(self) -> int:
        return self.A.shape[0]

    def aux_matrix(self) -> np.ndarray:
        """``A_x + B_x K_x`` of the auxiliary chains (their own closed loop), in the loop's coordinates."""
        s = slice(self.n_abs, self.n)
        return (self.A + self.B @ self.K)[s, s]


def _loop_of(controller) -> _Loop:
    """The :class:`_Loop` of a two- or three-level controller."""
    from scipy.linalg import block_diag

    sf, lay = controller.simulation_function, controller.layout
    aux_idx = [i for i in range(len(lay.names)) if i in controller.auxiliary]
    xi = np.concatenate([np.asarray(controller._xi_abs, dtype=int), lay.xi_index(aux_idx).astype(int)])
    inputs = np.array(list(lay.abstracted) + aux_idx, dtype=int)
    Kt = _tracking_gain(controller)
    blocks_A, blocks_B, blocks_K, aux = [sf.system.A], [sf.system.B], [sf.K if Kt is None else Kt], []
    k = sf.system.n
    for i in aux_idx:
        r, loop = lay.degrees[i], controller.auxiliary[i]
        Ai = np.diag(np.ones(r - 1), 1)
        Bi = np.zeros((r, 1))
        Bi[-1, 0] = 1.0
        blocks_A.append(Ai)
        blocks_B.append(Bi)
        blocks_K.append(-np.asarray(loop.gains, dtype=float)[None, :])
        aux.append((k, r, loop))
        k += r
    A, B, K = block_diag(*blocks_A), block_diag(*blocks_B), block_diag(*blocks_K)
    n_abs = sf.system.n
    C = np.zeros((sf.system.C.shape[0], A.shape[0]))
    C[:, :n_abs] = sf.system.C
    X = np.zeros((A.shape[0], sf.closed_loop[1].shape[1]))
    X[:n_abs] = sf.closed_loop[1]
    return _Loop(xi, inputs, n_abs, A, B, C, X, K, Kt, tuple(aux))


def _eps_text(eps: np.ndarray) -> str:
    """The noise bounds of the measured states, briefly: one number when they are all the same."""
    vals = np.unique(eps[eps > 0])
    if vals.size <= 1:
        return f"{vals[0]:g}" if vals.size else "0"
    return ", ".join(f"{v:g}" for v in eps)


def _fastest_rate(controller) -> float:
    """The largest |eigenvalue| of the loops the bound follows (A + BK; A + BK_t for three-level; the auxiliary
    loops)."""
    loop = _loop_of(controller)
    rates = [np.abs(np.linalg.eigvals(controller.simulation_function.closed_loop[0])).max()]
    rates.append(np.abs(np.linalg.eigvals(loop.A + loop.B @ loop.K)).max())
    return float(max(rates))


def _time_grid(controller, t0: float, tf: float) -> np.ndarray:
    """The grid u_nom and the forcing are evaluated on: 2001 points, or finer so that a step is at most a 20th of
    the loop's fastest time scale (a coarse grid would hold the forcing over transients it does not see)."""
    step = 1.0 / (20.0 * max(_fastest_rate(controller), 1e-12))
    n = int(min(max(2001, math.ceil((tf - t0) / step) + 1), 2_000_001))
    return np.linspace(t0, tf, n)


def _check_step(controller) -> float:
    """The coarsest output grid a run's check accepts: two steps per fastest time scale of the loop."""
    return 1.0 / (2.0 * max(_fastest_rate(controller), 1e-12))


def _tracking_gain(controller) -> np.ndarray | None:
    """K_t of the three-level tracking loop (12), ``u = u_v + K_t (ξ − ξ_d)``, on the abstracted chains; None for
    the two-level hierarchy."""
    gains = getattr(controller, "tracking_gains", None)
    if gains is None:
        return None
    m, n = len(gains), sum(g.size for g in gains)
    Kt = np.zeros((m, n))
    k = 0
    for j, g in enumerate(gains):
        Kt[j, k : k + g.size] = -np.asarray(g, dtype=float)
        k += g.size
    return Kt


def _output_gap(lin, pext, controller, region: Region, table, dvals, pvals, max_boxes: int) -> SupBound | None:
    """``sup_X ‖h_P − h_D‖`` on the abstracted outputs when the plant's output map is not the design's (a sensor
    off the centre, other flat outputs): the bound covers the design's C T(x) − η, and this is the rest."""
    hD = sp.Matrix(lin.extended_system.outputs).xreplace(dvals)
    hP = sp.Matrix(pext.outputs).xreplace(pvals).applyfunc(lambda e: _by_name(e, table))
    rows = list(controller.layout.abstracted)
    diff = [_tidy(hP[i] - hD[i]) for i in rows]
    if all(d == 0 for d in diff):
        return None
    states = list(lin.extended_system.states)
    used = [s for s in states if s in set().union(*(d.free_symbols for d in diff))]
    missing = [str(s) for s in used if str(s) not in region.names]
    if missing:
        raise ValueError(
            f"the plant's outputs differ from the design's and depend on {missing}, which the region does not bound"
        )
    if not used:
        v = float(np.linalg.norm([float(d) for d in diff])) * _INFLATE
        return SupBound(v, v, 0, "constant")
    idx = [region.names.index(str(s)) for s in used]
    return sup_norm(diff, used, region.lower[idx], region.upper[idx], max_boxes=max_boxes)


#: Points per step of the bound's grid at which a moving auxiliary reference's y_d^(r) is also sampled.
AUX_SUBSAMPLES = 16


def _forced_part(controller, t0: float, tf: float):
    """The part of the design's own loop that the plan drives, from zero: ``(solution, grid, u on the grid)``.

    ``ė_p = (A + BK) e_p + (BR − PG) v(t)``, ``e_p(t0) = 0``, integrated at rtol 1e-11 (DOP853), and the
    inputs it gives on the grid (:func:`_time_grid`): ``Rv + Qz + K e_p`` on the abstracted chains,
    ``y_d^(r)`` on the auxiliary ones.  It does not depend on the start, so a bound computes it once for all
    the runs it bounds.  A moving auxiliary reference's y_d^(r) is also sampled :data:`AUX_SUBSAMPLES` times
    per step; the largest |y_d^(r)| within each step is returned as the fourth item (added to the forcing).
    """
    from scipy.integrate import solve_ivp

    from ..sim.run_inputs import plan_values

    sf = controller.simulation_function
    loop = _loop_of(controller)
    Acl, X = sf.closed_loop
    plan, ab = controller.plan, sf.abstraction
    XGp = X @ np.linalg.pinv(ab.G)  # v = G⁺(ż − Fz), as plan_values computes it
    F = np.asarray(ab.F)

    def rhs(t, e):
        z = np.asarray(plan.z(t), dtype=float)
        return Acl @ e + XGp @ (np.asarray(plan.v(t), dtype=float) - F @ z)

    sol = solve_ivp(rhs, (t0, tf), np.zeros(Acl.shape[0]), method="DOP853", rtol=1e-11, atol=1e-13,
                    dense_output=True)  # fmt: skip
    if not sol.success:
        raise ArithmeticError(f"the nominal error loop could not be integrated: {sol.message}")
    grid = _time_grid(controller, t0, tf)
    Z, V = plan_values(controller, grid)
    u_abs = V @ sf.R.T + Z @ ab.Q.T + sol.sol(grid).T @ sf.K.T
    u_aux = np.zeros((grid.size, len(loop.aux)))
    cap = np.zeros((grid.size - 1, len(loop.aux)))
    sub = np.linspace(0.0, 1.0, AUX_SUBSAMPLES + 1)[1:-1]
    for j, (_, r, aux) in enumerate(loop.aux):  # u_x = y_d^(r) − c·(ξ_x − y_d): its y_d^(r)
        if callable(aux.reference):
            u_aux[:, j] = [aux.reference_derivatives(float(t))[r] for t in grid]
            # within each step too: a moving reference may turn between the grid's points (one at a multiple
            # of the grid's Nyquist frequency is ~0 at every point of it)
            inner = grid[:-1, None] + sub[None, :] * np.diff(grid)[:, None]
            vals = np.array([aux.reference_derivatives(float(t))[r] for t in inner.ravel()]).reshape(inner.shape)
            cap[:, j] = np.max(np.abs(vals), axis=1)
    return sol, grid, np.hstack([u_abs, u_aux]), cap


def _nominal_loop(controller, e0: np.ndarray, t0: float, tf: float, e_trk0: np.ndarray | None = None,
                  e_aux0: np.ndarray | None = None, forced=None):  # fmt: skip
    """The design's own errors (no mismatch): ``(t ↦ ‖C (e_ref + e_trk)(t)‖, grid, u_nom on the grid)``.

    ``ė_ref = (A + BK) e_ref + (BR − PG) v(t)`` from ``e0`` (the two-level error, or the three-level flat
    reference's), for the three-level hierarchy the tracking error ``ė_trk = (A + BK_t) e_trk`` from
    ``e_trk0``, and the auxiliary chains' errors ``ė_x = (A_x + B_x K_x) e_x`` from ``e_aux0`` (zero if not
    given); ``u_nom`` on the grid (:func:`_time_grid`), in the order of :class:`_Loop`:
    ``Rv + Qz + K e_ref (+ K_t e_trk)`` on the abstracted chains, ``y_d^(r) + K_x e_x`` on the auxiliary ones.
    By superposition, e_ref is the plan's forced part (:func:`_forced_part`, given as ``forced`` when it is
    already known) plus the free response from ``e0``; the free responses of all blocks are integrated
    together at rtol 1e-11 (DOP853).
    """
    from scipy.integrate import solve_ivp
    from scipy.linalg import block_diag

    sf = controller.simulation_function
    loop = _loop_of(controller)
    Acl = sf.closed_loop[0]
    C = sf.system.C
    sol_p, grid, u_p, _ = _forced_part(controller, t0, tf) if forced is None else forced

    n, nx = Acl.shape[0], loop.n - loop.n_abs
    Kt = loop.Kt if e_trk0 is not None else None
    blocks = [Acl] + ([] if Kt is None else [sf.system.A + sf.system.B @ Kt]) + ([loop.aux_matrix()] if nx else [])
    Afree = block_diag(*blocks)
    ex0 = np.zeros(nx) if e_aux0 is None else np.asarray(e_aux0, dtype=float)
    start = np.concatenate([np.asarray(e0, dtype=float), *(() if Kt is None else (e_trk0,)), ex0])
    sol = solve_ivp(lambda t, e: Afree @ e, (t0, tf), start, method="DOP853", rtol=1e-11, atol=1e-13,
                    dense_output=True)  # fmt: skip
    if not sol.success:
        raise ArithmeticError(f"the nominal error loop could not be integrated: {sol.message}")
    E = sol.sol(grid).T
    Kfree = block_diag(*([sf.K] + ([] if Kt is None else [Kt]) + ([loop.K[sf.K.shape[0] :, n:]] if nx else [])))
    u_free = E @ Kfree.T
    if Kt is not None:  # the abstracted chains' inputs get K e_ref + K_t e_trk
        u_free = np.hstack([u_free[:, : sf.K.shape[0]] + u_free[:, sf.K.shape[0] : 2 * sf.K.shape[0]],
                            u_free[:, 2 * sf.K.shape[0] :]])  # fmt: skip
    u_nom = u_p + u_free

    def nominal(t):
        tt = np.clip(np.asarray(t, dtype=float), t0, tf)
        flat = tt.ravel()
        Et = np.atleast_2d(sol.sol(flat).T)
        err = Et[:, :n] + np.atleast_2d(sol_p.sol(flat).T)
        if Kt is not None:  # y − η = C(ξ_d − Pz) + C(ξ − ξ_d)
            err = err + Et[:, n : 2 * n]
        return np.linalg.norm(err @ C.T, axis=-1).reshape(tt.shape)

    return nominal, grid, u_nom


def largest_noise(
    controller, plant, region: Region | Mapping, *, x0=None, t_span: tuple[float, float] | None = None,
    allowed: float | None = None, rtol: float = 0.05, max_boxes: int = 400,
) -> float:  # fmt: skip
    """The largest noise bound ε (the same on every measured state) for which the design stays certified.

    Certified: :func:`mismatch_bound` proves a decay over the region with noise ε, and, when ``allowed``
    is given, the bound of the run from ``x0`` over ``t_span`` stays within ``allowed``.  The decay the noise
    costs is nearly linear in ε, so each certificate's :attr:`~MismatchBound.noise_headroom` (or an
    :class:`UncertifiedNoise`'s ``factor``) predicts the boundary; the next try aims there, and a bisection
    closes the bracket to the relative tolerance ``rtol`` (a few certificates instead of a dozen).  0 when
    even a tiny noise (1e-9) is not certified, and inf when every noise is (a plant whose a, b and T are
    affine: the noise then moves the bound but never breaks the certificate; give ``allowed`` to cap the
    bound as well).

    Raises
    ------
    ValueError
        If the certificate fails without the noise (the mismatch unbounded over the region, no M): it says why.
    """
    _check_search(allowed, x0, t_span, rtol)
    setup = _prepare(controller, plant, _checked_region(controller, region, max_boxes), max_boxes)
    return _largest_noise(setup, x0, t_span, allowed, rtol)


def _check_search(allowed, x0, t_span, rtol) -> None:
    """The arguments of a largest-noise search."""
    if allowed is not None:
        if not (isinstance(allowed, (int, float)) and math.isfinite(allowed) and allowed > 0):
            raise ValueError(f"allowed must be a finite number > 0 (the largest bound accepted), got {allowed!r}")
        if x0 is None or t_span is None:
            raise ValueError("largest_noise(allowed=...) needs the run it bounds: give x0 and t_span")
    if not (isinstance(rtol, (int, float)) and 0 < rtol < 1):
        raise ValueError(f"rtol must be a number in (0, 1), got {rtol!r}")


def _largest_noise(setup: _Setup, x0, t_span, allowed: float | None, rtol: float, disturbance=None) -> float:
    """The search of :func:`largest_noise` on a prepared certificate."""

    def attempt(eps: float) -> tuple[bool, float | None]:
        """(certified, the predicted factor to the boundary)."""
        try:
            mb = _certify(setup, eps, disturbance)
        except UncertifiedNoise as exc:
            return False, exc.factor
        except ValueError:
            return False, None
        if allowed is not None and mb.bound(x0, t_span).value > allowed:
            return False, None
        return True, mb.noise_headroom

    lo, hi = 1e-9, math.inf
    try:  # (a certificate that fails for another reason than the noise says so)
        _certify(setup, lo, disturbance)
    except UncertifiedNoise:
        return 0.0
    ok, factor = attempt(lo)
    if not ok:
        return 0.0

    def predicted(eps: float, ok: bool, factor: float | None) -> float | None:
        # aim just past the predicted boundary from a certified ε, just inside it from an uncertified one, so
        # that the next try closes the bracket from the other side
        if factor is None or not math.isfinite(factor) or factor <= 0:
            return None
        return eps * factor * (1.0 + 0.5 * rtol if ok else 1.0 - 0.5 * rtol)

    guess = predicted(lo, True, factor)
    for _ in range(60):
        if math.isfinite(hi) and hi - lo <= rtol * lo:
            break
        if not math.isfinite(hi) and lo > 1e6:
            return math.inf
        if math.isfinite(hi):  # inside the bracket, at least 15 % of it from either end (it shrinks every try)
            guess = math.sqrt(lo * hi) if guess is None else guess
            guess = min(max(guess, lo + 0.15 * (hi - lo)), hi - 0.15 * (hi - lo))
        elif guess is None or not guess > lo:
            guess = lo * 10.0
        ok, factor = attempt(guess)
        if ok:
            lo = guess
        else:
            hi = guess
        guess = predicted(guess, ok, factor)
    return lo
