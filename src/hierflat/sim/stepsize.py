"""Step size control of an embedded Runge–Kutta pair: error norm, step factor, initial step.

:class:`StepSizeController` holds the rules of hierflat's compiled engine
(:mod:`hierflat.engine`), which are those of Hairer's DOPRI5 code and of
scipy's ``RK45``/``DOP853``:

* the error norm is the RMS norm of ``err / (atol + rtol·max(|y|, |y_new|))``
  (for DOP853, Hairer's combination of its two estimates, see
  :meth:`StepSizeController.error_norm`);
* a step is accepted when the norm is ``<= 1``; after every attempt, accepted
  or not, the next step is
  ``h·min(max_factor, max(min_factor, safety·err^(−1/(error_order+1))))``
  (``max_factor`` when ``err = 0``);
* the first step is chosen as in Hairer, Nørsett & Wanner, *Solving Ordinary
  Differential Equations I*, Sec. II.4 (one extra right-hand-side evaluation).

Unlike scipy, the engine does not cap the factor at 1 on the step that
follows a rejection; neither does this controller.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["StepSizeController", "H_MIN_REL", "H_MIN_ABS"]

#: A rejected step below ten spacings of the doubles at t ends the run (scipy's ``solve_ivp`` rule,
#: ``10·|nextafter(t, ∞) − t|``, with ε|t| for the spacing and the smallest subnormal at t = 0):
#: ``h < max(H_MIN_REL·|t|, H_MIN_ABS)`` (the compiled engine's kernel reads these two).
H_MIN_REL = 10.0 * float(np.finfo(float).eps)
H_MIN_ABS = 10.0 * float(np.finfo(float).smallest_subnormal)


def _sumsq(x: np.ndarray) -> float:
    # Σ x_i², summed in order (as the compiled engine does: same inputs, same bits)
    return float(np.cumsum(x * x)[-1]) if x.size else 0.0


def _rms(x: np.ndarray) -> float:
    return math.sqrt(_sumsq(x) / x.size)


@dataclass(frozen=True)
class StepSizeController:
    """The classical (I-)controller of an embedded pair, with the engine's constants.

    Parameters
    ----------
    safety : float
        Factor on the optimal step, in (0, 1].
    min_factor : float
        Smallest ratio of two consecutive steps, in (0, 1).
    max_factor : float
        Largest ratio of two consecutive steps, > 1.

    Examples
    --------
    >>> ctl = StepSizeController()
    >>> ctl.factor(1.0, error_order=4)
    0.9
    >>> ctl.factor(0.0, error_order=4), ctl.factor(1e9, error_order=4)
    (10.0, 0.2)
    """

    safety: float = 0.9
    min_factor: float = 0.2
    max_factor: float = 10.0

    def __post_init__(self):
        if not (0.0 < self.safety <= 1.0):
            raise ValueError(f"StepSizeController.safety must lie in (0, 1], got {self.safety!r}")
        if not (0.0 < self.min_factor < 1.0):
            raise ValueError(f"StepSizeController.min_factor must lie in (0, 1), got {self.min_factor!r}")
        if not (self.max_factor > 1.0 and math.isfinite(self.max_factor)):
            raise ValueError(f"StepSizeController.max_factor must be finite and > 1, got {self.max_factor!r}")

    @staticmethod
    def scale(y, y_new, rtol: float, atol: float) -> np.ndarray:
        """Componentwise tolerance ``atol + rtol·max(|y|, |y_new|)``."""
        return atol + rtol * np.maximum(np.abs(y), np.abs(y_new))

    def error_norm(self, err, y, y_new, rtol: float, atol: float, err3=None) -> float:
        """The error norm of a step: accept the step when it is ``<= 1``.

        Parameters
        ----------
        err : (n,) array_like
            The local error estimate ``h Σ_i b_error[i] k_i``.
        y, y_new : (n,) array_like
            The state at the start and at the end of the step.
        rtol, atol : float
        err3 : (n,) array_like, optional
            The second estimate of a tableau with ``error_combination ==
            "dop853"`` (``h Σ_i b_error3[i] k_i``).  Then the norm is
            ``‖e‖² / sqrt(‖e‖² + 0.01 ‖e3‖²)`` with ``‖·‖`` the RMS norm of the
            scaled vectors (Hairer's DOP853, scipy's ``DOP853``); 0 when both
            vanish.

        Returns
        -------
        float
            NaN when an estimate is not finite.
        """
        sc = self.scale(y, y_new, rtol, atol)
        e = np.asarray(err, dtype=float) / sc
        if err3 is None:
            return _rms(e)
        e3 = np.asarray(err3, dtype=float) / sc
        n5, n3 = _sumsq(e), _sumsq(e3)
        if n5 == 0.0 and n3 == 0.0:
            return 0.0
        return n5 / math.sqrt((n5 + 0.01 * n3) * e.size)

    @staticmethod
    def underflow(h: float, t: float) -> bool:
        """Whether a rejected step ``h`` at ``t`` is too small to go on: ``h < max(H_MIN_REL·|t|, H_MIN_ABS)``.

        Ten spacings of the doubles at ``t``, as scipy's ``solve_ivp``: at ``t = 0`` a start whose solution is
        not smooth there (a current that starts at 1e-8 and jumps) is integrated with tiny first steps, as
        scipy does, not refused.
        """
        return h < max(H_MIN_REL * abs(t), H_MIN_ABS)

    def factor(self, err_norm: float, error_order: int) -> float:
        """Ratio of the next step to this one: ``min(max_factor, max(min_factor, safety·err^(−1/(q+1))))``.

        ``q = error_order``; ``max_factor`` when ``err_norm`` is 0.  The same rule serves after an accepted
        and after a rejected step (then ``err_norm > 1``, so the factor is below ``safety``).
        """
        if err_norm <= 0.0:
            return self.max_factor
        return min(self.max_factor, max(self.min_factor, self.safety * err_norm ** (-1.0 / (error_order + 1))))

    def initial_step(
        self,
        rhs: Callable[[float, np.ndarray], np.ndarray],
        t0: float,
        y0,
        f0,
        t_end: float,
        rtol: float,
        atol: float,
        error_order: int,
    ) -> float:
        """First step size (Hairer, Nørsett & Wanner, Sec. II.4), as the compiled engine computes it.

        With ``d0 = ‖y0‖``, ``d1 = ‖f0‖`` (RMS norms scaled by ``atol + rtol·|y0|``):
        ``h0 = 0.01·d0/d1`` (``1e-6`` if ``d0`` or ``d1`` is below ``1e-5`` or not finite), at most
        ``t_end − t0``; one Euler step gives ``d2 = ‖f(t0 + h0, y0 + h0 f0) − f0‖ / h0``, and the step is
        ``min(100 h0, (0.01 / max(d1, d2))^(1/(error_order+1)))`` (the second term ``max(1e-6, 1e-3 h0)``
        when ``max(d1, d2) <= 1e-15`` or not finite).  ``rhs`` is called once; the caller bounds the result
        by its ``max_step`` and the end of the interval.

        Parameters
        ----------
        rhs : callable ``(t, y) -> (n,) array``
        t0 : float
        y0, f0 : (n,) array_like
            The start state and ``rhs(t0, y0)``.
        t_end : float
            End of the interval (``> t0``).
        rtol, atol : float
        error_order : int
            The tableau's ``error_order``.

        Returns
        -------
        float
        """
        y0 = np.asarray(y0, dtype=float)
        f0 = np.asarray(f0, dtype=float)
        sc = atol + rtol * np.abs(y0)
        d0 = _rms(y0 / sc)
        d1 = _rms(f0 / sc)
        if d0 < 1e-5 or d1 < 1e-5 or not (d0 < math.inf and d1 < math.inf):
            h0 = 1e-6
        else:
            h0 = 0.01 * d0 / d1
        h0 = min(h0, t_end - t0)
        f1 = np.asarray(rhs(t0 + h0, y0 + h0 * f0), dtype=float)
        d2 = _rms((f1 - f0) / h0 / sc)
        mx = max(d1, d2)
        if mx <= 1e-15 or not (mx < math.inf):
            h1 = max(1e-6, h0 * 1e-3)
        else:
            h1 = (0.01 / mx) ** (1.0 / (error_order + 1))
        return min(100.0 * h0, h1)
