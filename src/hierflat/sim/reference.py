"""A plain numpy adaptive Runge–Kutta integrator assembled from a tableau and a step size controller.

:func:`integrate` is the reference for integrators generated from the same
parts: with :data:`~hierflat.sim.tableau.DOPRI5` and the default
:class:`~hierflat.sim.stepsize.StepSizeController` it takes the steps of
hierflat's compiled engine (:mod:`hierflat.engine`) on the same right-hand
side — same first step, same accept/reject rule, same landing on the end
time — so its number of right-hand-side evaluations is the engine's.  It is
slow (one Python call per stage) and meant for tests, benchmarks and
comparing tableaus, not for production runs.

What one step does, for a tableau with ``s`` stages:

1. the stages ``k_i = f(t + c_i h, y + h Σ_j a_ij k_j)`` (for an FSAL
   tableau ``k_1`` is the last stage of the previous step);
2. ``y_new = y + h Σ_i b_i k_i`` and the error estimate(s)
   ``h Σ_i b_error[i] k_i`` (and ``b_error3``);
3. the error norm (:meth:`StepSizeController.error_norm`); accepted when
   ``<= 1``; either way the next step is ``h·factor`` (:meth:`StepSizeController.factor`);
4. on acceptance, the output times inside the step are filled from the dense
   output (computing the tableau's extra stages first when it has any, and
   only for steps that contain an output time).

A step that would end within ``1e-12·max(1, |t_end|)`` of the end, or past
it, is cut to land on it; the step proposed before the cut is kept for the
next call (as the engine does at noise sample instants).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from ..status import MAX_STEPS
from .stepsize import StepSizeController
from .tableau import DOPRI5, ButcherTableau

__all__ = ["integrate", "ReferenceSolution", "IntegrationError", "compiled_closed_loop_rhs"]


class IntegrationError(RuntimeError):
    """The reference integrator could not reach the last output time (the message says why and what to change)."""


class ReferenceSolution(NamedTuple):
    """Result of :func:`integrate` (a tuple: ``y, nfev, n_steps = integrate(...)``).

    Attributes
    ----------
    y : (len(t_out), n) ndarray
        The solution at the output times (read-only).
    nfev : int
        Right-hand-side evaluations, the first step's selection and the
        dense output's extra stages included.
    n_steps : int
        Accepted steps.
    """

    y: np.ndarray
    nfev: int
    n_steps: int


def _terms(coefs) -> tuple[tuple[int, float], ...]:
    return tuple((j, float(v)) for j, v in enumerate(coefs) if v != 0.0)


def _combine(terms, K: np.ndarray, n: int) -> np.ndarray:
    # Σ_j coef_j K[j], summed in stage order from 0 (zero coefficients skipped), as the compiled engine
    # sums: so that the same right-hand side gives the same numbers to the last bit
    acc = np.zeros(n)
    with np.errstate(over="ignore", invalid="ignore"):  # non-finite stages are caught by the error norm
        for j, v in terms:
            acc = acc + v * K[j]
    return acc


def _check_times(t0: float, t_out) -> np.ndarray:
    t = np.array(t_out, dtype=float).reshape(-1)
    if t.size == 0:
        raise ValueError("t_out is empty: give at least one output time >= t0")
    if not np.all(np.isfinite(t)):
        raise ValueError("t_out has non-finite entries: give finite output times")
    if np.any(np.diff(t) < 0.0):
        raise ValueError("t_out must be sorted in increasing order (the integrator runs forward in time)")
    if t[0] < t0:
        raise ValueError(f"t_out starts at {t[0]!r}, before t0 = {t0!r}: output times must be >= t0")
    return t


def integrate(
    rhs: Callable[[float, np.ndarray], np.ndarray],
    t0: float,
    y0,
    t_out,
    *,
    tableau: ButcherTableau = DOPRI5,
    controller: StepSizeController | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    max_step: float = math.inf,
) -> ReferenceSolution:
    """Integrate ``y' = rhs(t, y)`` from ``(t0, y0)`` and return the solution at ``t_out``.

    Parameters
    ----------
    rhs : callable ``(t, y) -> (n,) array_like``
    t0 : float
    y0 : (n,) array_like
    t_out : (m,) array_like
        Increasing output times ``>= t0``; the integration ends at ``t_out[-1]``.
    tableau : ButcherTableau
        Default :data:`~hierflat.sim.tableau.DOPRI5`.
    controller : StepSizeController, optional
        Default ``StepSizeController()`` (the compiled engine's constants).
    rtol, atol : float
        Tolerances of the error norm (``atol`` may be an ``(n,)`` array).
    max_step : float
        Largest step, ``> 0``.

    Returns
    -------
    ReferenceSolution
        ``(y, nfev, n_steps)``.

    Raises
    ------
    ValueError
        Bad times, tolerances or ``max_step``.
    IntegrationError
        The step size underflowed, the solution stopped being finite, or more
        than :data:`hierflat.status.MAX_STEPS` steps were needed.

    Examples
    --------
    >>> import numpy as np
    >>> sol = integrate(lambda t, y: -y, 0.0, [1.0], [0.0, 1.0], rtol=1e-10, atol=1e-12)
    >>> bool(abs(sol.y[-1, 0] - np.exp(-1.0)) < 1e-9), sol.nfev > 0
    (True, True)
    """
    ctl = StepSizeController() if controller is None else controller
    tb = tableau
    t0 = float(t0)
    y = np.array(y0, dtype=float).reshape(-1)
    times = _check_times(t0, t_out)
    if not (rtol > 0.0 and np.all(np.asarray(atol) > 0.0)):
        raise ValueError(f"rtol and atol must be > 0, got rtol={rtol!r}, atol={atol!r}")
    if not (max_step > 0.0):
        raise ValueError(f"max_step must be > 0 (math.inf for no limit), got {max_step!r}")
    n = y.size
    s, sd = tb.stages, tb.dense_stages
    Y = np.empty((times.size, n))
    nout = 0
    while nout < times.size and times[nout] <= t0:
        Y[nout] = y
        nout += 1
    t_end = float(times[-1])
    nfev = 0
    n_steps = 0

    def f(t, v):
        nonlocal nfev
        nfev += 1
        return np.asarray(rhs(t, v), dtype=float).reshape(n)

    K = np.zeros((sd, n))
    a_terms = [_terms(tb.a[i, :i]) for i in range(s)]
    x_terms = [_terms(tb.a_extra[i - s, :i]) for i in range(s, sd)]
    b_terms = _terms(tb.b)
    e_terms = _terms(tb.b_error)
    e3_terms = None if tb.b_error3 is None else _terms(tb.b_error3)
    t = t0
    if t < t_end:
        K[0] = f(t, y)
        h = ctl.initial_step(f, t, y, K[0], t_end, rtol, atol, tb.error_order)
    have_k1 = True
    c = tb.c
    attempts = 0
    while t < t_end:
        attempts += 1
        if attempts > MAX_STEPS:
            raise IntegrationError(
                f"more than {MAX_STEPS} step attempts before t = {t_end!r} (stopped at t = {t!r}): "
                "loosen rtol/atol or raise max_step"
            )
        if not have_k1:
            K[0] = f(t, y)
            have_k1 = True
        h = min(h, max_step)
        h_prop = h
        last = False
        if t + h >= t_end - 1e-12 * max(1.0, abs(t_end)):
            h = t_end - t
            last = True
        yt = y
        for i in range(1, s):
            yt = y + h * _combine(a_terms[i], K, n)
            K[i] = f(t + c[i] * h, yt)
        y_new = yt if tb.fsal else y + h * _combine(b_terms, K, n)
        err = h * _combine(e_terms, K, n)
        err3 = None if e3_terms is None else h * _combine(e3_terms, K, n)
        en = ctl.error_norm(err, y, y_new, rtol, atol, err3)
        if not (en == en):  # NaN: a stage or y_new is not finite
            if h >= 1e-10 * max(1.0, abs(t)):
                h *= 0.25
                continue
            raise IntegrationError(
                f"the solution is not finite after the step from t = {t!r} (h = {h!r}): "
                "the problem diverges or leaves the domain of rhs"
            )
        if en <= 1.0:
            t_new = t_end if last else t + h
            extra_done = sd == s
            while nout < times.size and times[nout] <= t_new:
                tq = times[nout]
                if tq == t_new:
                    Y[nout] = y_new
                else:
                    if not extra_done:
                        for i in range(s, sd):
                            K[i] = f(t + tb.c_extra[i - s] * h, y + h * _combine(x_terms[i - s], K, n))
                        extra_done = True
                    w = tb.dense_weights((tq - t) / h)
                    Y[nout] = y + h * (w @ K)
                nout += 1
            y = y_new
            if tb.fsal:
                K[0] = K[s - 1]
            else:
                have_k1 = False
            t = t_new
            n_steps += 1
            h = h * ctl.factor(en, tb.error_order)
            if last:
                h = max(h, h_prop)
        else:
            h = h * ctl.factor(en, tb.error_order)
            if ctl.underflow(h, t):
                raise IntegrationError(
                    f"step size underflow at t = {t!r} (h = {h!r}): the problem is stiff or singular there; "
                    "loosen rtol/atol or use an implicit method"
                )
    Y.setflags(write=False)
    return ReferenceSolution(Y, nfev, n_steps)


def compiled_closed_loop_rhs(controller, plant, disturbance=None) -> Callable[[float, np.ndarray], np.ndarray]:
    """The compiled engine's closed-loop right-hand side, callable from Python.

    The generated kernel that :mod:`hierflat.engine` integrates (the same bits,
    so :func:`integrate` with :data:`~hierflat.sim.tableau.DOPRI5` takes exactly
    the engine's steps on it), evaluated on a buffer laid out as the engine's
    run loop lays it, without measurement noise.  For comparing integrators on
    a real closed loop at the speed of compiled code; it depends on the
    engine's internal buffer layout.

    Parameters
    ----------
    controller : TwoLevelController or ThreeLevelController
    plant : ControlAffineSystem
    disturbance : (m,) array_like, optional
        Constant input disturbance.

    Returns
    -------
    callable ``(t, y) -> (n,) ndarray``
        ``y``: the extended plant state, then the controller's states.  Raises
        ``ValueError`` where the design's input map is singular.
    """
    from ..engine import kernels_for, unsupported_reason

    why = unsupported_reason(controller, None if disturbance is None else np.asarray(disturbance, dtype=float))
    if why is not None:
        raise ValueError(f"the compiled engine does not handle this closed loop ({why}); use a Python right-hand side")
    kern = kernels_for(controller, plant)
    mod = kern.module
    prm = kern.parameters(controller, None if disturbance is None else np.asarray(disturbance, dtype=float))
    buf = np.zeros(mod.P_BASE + prm.size + 16)
    buf[mod.P_BASE : mod.P_BASE + prm.size] = prm
    y_at, out_at = int(mod.B_Y), int(mod.B_K)

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        ns = y.size
        buf[y_at : y_at + ns] = y
        if mod._rhs(float(t), buf, y_at, out_at):
            raise ValueError(f"the closed loop is singular at t = {t!r} (the measured state is on the singular set)")
        return buf[out_at : out_at + ns].copy()

    return rhs
