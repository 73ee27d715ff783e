"""The concrete system from flat coordinates: x = T⁻¹(ξ) (:class:`FlatInverse`) and, at x, the input map
(a, b) and the distance from its singular set (:func:`singularity_margin`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from ..codegen import CompiledFunction, compile_exprs
from ..linearization import Linearization
from .errors import InversionError


@dataclass(frozen=True, eq=False)
class FlatInverse:
    """Numeric inverse x = T⁻¹(ξ) of the diffeomorphism of eq. (9).

    Newton's method on T(x) − ξ with the Jacobian ∂T/∂x derived symbolically
    once and compiled (no finite differences), with step halving when the
    residual does not decrease.  T is only locally invertible (angles,
    the sign of the thrust, ...), so a guess selects the branch:
    :meth:`solve` starts every point from its own guess, :meth:`along`
    continues along a path of ξ from a known state (the branch connected to
    it), subdividing steps where Newton struggles.  Build it with
    :func:`flat_inverse`.

    Attributes
    ----------
    linearization : Linearization
    tol : float
        Convergence test: max |T(x) − ξ| ≤ tol · (1 + max |ξ|).
    max_iter : int
        Newton iterations per solve.
    jacobian : CompiledFunction
        ∂T/∂x, shape (n, n), batched over leading axes.
    """

    linearization: Linearization
    tol: float
    max_iter: int
    jacobian: CompiledFunction = field(repr=False)

    def solve(self, xi, guess) -> np.ndarray:
        """x with T(x) = ξ, started from ``guess``; ``xi`` and ``guess`` broadcast over leading axes.

        Raises
        ------
        InversionError
            If some point does not converge; the message gives how many and
            suggests a better guess or :meth:`along`.
        """
        x, ok = self._newton(xi, guess)
        if not np.all(ok):
            bad = int(np.size(ok) - np.count_nonzero(ok))
            raise InversionError(
                f"x = T^-1(xi) did not converge at {bad} of {np.size(ok)} point(s) of "
                f"{self.linearization.system.name}: xi may be (near) the image of the singular set "
                f"({self.linearization.singular_condition}) or the guess may be on another branch. "
                f"Give a guess closer to the solution, or use FlatInverse.along from a known state."
            )
        return x

    def along(self, xi_path, x_start) -> np.ndarray:
        """Continue x = T⁻¹(ξ) along a path ``xi_path`` (shape (N, n)) from the state ``x_start``.

        Point k is started from point k − 1 (point 0 from ``x_start``, which
        need not satisfy T(x_start) = ξ_0 exactly); a step that fails is split
        into up to 64 sub-steps of the straight segment in ξ.

        Returns
        -------
        numpy.ndarray, shape (N, n)

        Raises
        ------
        InversionError
            Naming the first path index where the continuation failed.
        """
        xi_path = np.asarray(xi_path, dtype=float)
        n = self.linearization.n
        if xi_path.ndim != 2 or xi_path.shape[1] != n:
            raise ValueError(f"xi_path must have shape (N, {n}), got {xi_path.shape}")
        prev_x = np.asarray(x_start, dtype=float).reshape(n)
        prev_xi = self.linearization.T(prev_x)
        out = np.empty_like(xi_path)
        for k in range(xi_path.shape[0]):
            target = xi_path[k]
            x, ok = self._newton(target[None, :], prev_x[None, :])
            if ok[0]:
                prev_x, prev_xi = x[0], target
                out[k] = prev_x
                continue
            pieces = 2
            while pieces <= 64:
                xs, fine = prev_x, True
                for j in range(1, pieces + 1):
                    sub = prev_xi + (target - prev_xi) * (j / pieces)
                    xj, okj = self._newton(sub[None, :], xs[None, :])
                    if not okj[0]:
                        fine = False
                        break
                    xs = xj[0]
                if fine:
                    break
                pieces *= 2
            if not fine:
                raise InversionError(
                    f"x = T^-1(xi) could not be continued to path point {k} of {xi_path.shape[0]} for "
                    f"{self.linearization.system.name}: the path of xi reaches (the image of) the singular "
                    f"set ({self.linearization.singular_condition}). Change the plan (or its constraints) "
                    f"so that it stays away from that set."
                )
            prev_x, prev_xi = xs, target
            out[k] = prev_x
        return out

    # ---------------------------------------------------------------- Newton
    def _newton(self, xi, guess) -> tuple[np.ndarray, np.ndarray]:
        n = self.linearization.n
        xi = np.asarray(xi, dtype=float)
        guess = np.asarray(guess, dtype=float)
        if xi.shape[-1:] != (n,) or guess.shape[-1:] != (n,):
            raise ValueError(f"xi and guess must have length {n} on the last axis, got {xi.shape} and {guess.shape}")
        shape = np.broadcast_shapes(xi.shape, guess.shape)
        xi2 = np.broadcast_to(xi, shape).reshape(-1, n)
        x = np.array(np.broadcast_to(guess, shape).reshape(-1, n))
        T = self.linearization.kernels["T"]
        scale = 1.0 + np.max(np.abs(xi2), axis=1)
        with np.errstate(all="ignore"):
            res = T(x) - xi2
            err = np.max(np.abs(res), axis=1) / scale
            err[~np.isfinite(err)] = np.inf
            done = err <= self.tol
            for _ in range(self.max_iter):
                act = np.flatnonzero(~done)
                if act.size == 0:
                    break
                J = self.jacobian(x[act])
                try:
                    dx = np.linalg.solve(J, res[act][..., None])[..., 0]
                except np.linalg.LinAlgError:
                    dx = np.einsum("kij,kj->ki", np.linalg.pinv(J), res[act])
                lam = np.ones(act.size)
                xa, ea = x[act], err[act]
                accepted = np.zeros(act.size, dtype=bool)
                xn = xa.copy()
                rn = res[act].copy()
                en = ea.copy()
                for _halving in range(10):
                    todo = np.flatnonzero(~accepted)
                    if todo.size == 0:
                        break
                    cand = xa[todo] - lam[todo, None] * dx[todo]
                    rc = T(cand) - xi2[act[todo]]
                    ec = np.max(np.abs(rc), axis=1) / scale[act[todo]]
                    ec[~np.isfinite(ec)] = np.inf
                    good = ec < ea[todo]
                    sel = todo[good]
                    xn[sel], rn[sel], en[sel] = cand[good], rc[good], ec[good]
                    accepted[sel] = True
                    lam[todo[~good]] *= 0.5
                stuck = ~accepted
                x[act], res[act], err[act] = xn, rn, en
                done[act] = en <= self.tol
                if np.all(stuck):  # no point made progress: further iterations cannot help
                    break
        return x.reshape(shape), done.reshape(shape[:-1])


def flat_inverse(linearization: Linearization, *, tol: float = 1e-12, max_iter: int = 30) -> FlatInverse:
    """Build the numeric inverse x = T⁻¹(ξ) of eq. (9) for ``linearization``.

    The Jacobian ∂T/∂x is differentiated symbolically and compiled once (tens
    of milliseconds for the quadrotor); keep the object and pass it to
    :func:`constrained` / :func:`check_plan` to reuse it.

    Examples
    --------
    >>> from hierflat.linearization import feedback_linearize
    >>> from hierflat.models import quadrotor as q
    >>> lin = feedback_linearize(q.simplified_model(), prolong={"w1": 2})
    >>> inv = flat_inverse(lin)
    >>> x = inv.solve(lin.T(q.PAPER_X0), q.PAPER_X0 + 0.05)
    >>> bool(abs(x - q.PAPER_X0).max() < 1e-9)
    True
    """
    if not isinstance(linearization, Linearization):
        raise TypeError(f"flat_inverse needs a Linearization, got {type(linearization).__name__}")
    if not (0 < tol < 1e-3):
        raise ValueError(f"tol must be in (0, 1e-3), got {tol!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
    ext = linearization.extended_system
    J = sp.ImmutableMatrix(linearization.T_expr.jacobian(sp.Matrix(ext.states)))
    fn = compile_exprs(J, [ext.states], name=f"{linearization.system.name}.dT_dx", subs=dict(ext.params))
    return FlatInverse(linearization=linearization, tol=float(tol), max_iter=int(max_iter), jacobian=fn)


def _input_terms(lin: Linearization, x: np.ndarray):
    """(a, b, margin) at states x (..., n) from the raw kernel, without raising on the singular set."""
    m = lin.m
    mm = m * m
    vals = lin.kernels["input"](np.atleast_2d(x))
    det = vals[..., 0]
    D = vals[..., 1 : 1 + mm].reshape(vals.shape[:-1] + (m, m))
    adj = vals[..., 1 + mm : 1 + 2 * mm].reshape(vals.shape[:-1] + (m, m))
    adj_lfr = vals[..., 1 + 2 * mm :]
    with np.errstate(all="ignore"):
        scale = np.prod(np.linalg.norm(D, axis=-1), axis=-1)
        margin = np.where(scale > 0, np.abs(det) / scale, 0.0)
        b = adj / det[..., None, None]
        a = -adj_lfr / det[..., None]
    return a, b, margin


def singularity_margin(linearization: Linearization, x) -> np.ndarray | float:
    """Distance-like measure of x from the singular set of b(x): |det D(x)| / Π_i ‖D_i(x)‖ ∈ [0, 1].

    D is the decoupling matrix (b = D⁻¹, Section III).  The measure is 1 when
    the rows of D are orthogonal and 0 on the singular set; it is invariant to
    scaling each flat output, and it is the quantity that
    :meth:`Linearization.input_map` compares with ``singular_tol``.

    Examples
    --------
    >>> from hierflat.linearization import feedback_linearize
    >>> from hierflat.models import quadrotor as q
    >>> lin = feedback_linearize(q.simplified_model(), prolong={"w1": 2})
    >>> x = q.PAPER_X0.copy(); x[12] = 0.0   # zero thrust: singular
    >>> float(singularity_margin(lin, x))
    0.0
    """
    xa = np.asarray(x, dtype=float)
    if xa.shape[-1:] != (linearization.n,):
        raise ValueError(f"x must have length {linearization.n} on the last axis, got shape {xa.shape}")
    margin = _input_terms(linearization, xa)[2]
    return float(margin[0]) if xa.ndim == 1 else margin.reshape(xa.shape[:-1])
