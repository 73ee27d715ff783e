"""How a run ends, when its bound counts as held, and which solver options can work.

One table and one rule, shared by :func:`hierflat.simulation.simulate`,
:func:`hierflat.engine.simulate_batch` and everything that reads their
results (sweeps, scenarios, reports):

* :class:`Status` — the ways a run can end (``ok``, ``diverged``,
  ``singular``, ``integrator_failed``);
* :data:`ENGINE_CODES` — the compiled integrator's integer codes, each with
  its :class:`Status` and what it means;
* :func:`bound_held` — the bound (7) held only for a run that finished over
  its whole horizon (status ``ok``) with the bounded error below the bound at
  every output time;
* :func:`check_solver_options` — rtol, atol, max_step and divergence_limit,
  refused with the allowed range when they cannot work;
* :data:`MEMORY_LIMIT` and :func:`check_memory` — output grids and noise
  schedules that would need more memory than that are refused with the
  number of bytes needed.
"""

from __future__ import annotations

import enum
import math
import numbers
from typing import NamedTuple

import numpy as np

__all__ = [
    "Status",
    "ENGINE_CODES",
    "bound_held",
    "check_solver_options",
    "SolverOptions",
    "MEMORY_LIMIT",
    "check_memory",
    "RTOL_MIN",
    "RTOL_MAX",
    "ATOL_MAX",
    "DIVERGENCE_LIMIT_MAX",
    "MAX_STEPS",
    "check_step_budget",
]


class Status(str, enum.Enum):
    """How a run ended.

    ``OK``
        The run reached the end of ``t_span``.
    ``DIVERGED``
        A state left ``|x| < divergence_limit`` or became non-finite; the
        message names the state and its value.
    ``SINGULAR``
        The closed loop reached the singular set of the design's input map
        (det D = 0): the trajectory crossed it (located by event detection; the
        kept trajectory ends at the crossing) or an integration stage landed on
        it.
    ``INTEGRATOR_FAILED``
        The integrator gave up: its step size fell below machine precision or
        it needed more than :data:`MAX_STEPS` steps.  Nothing is said about the
        closed loop; the message says which option to change.

    The members are strings (``Status.OK == "ok"``), so callers that compare
    with ``"ok"``, ``"diverged"`` or ``"singular"`` keep working.
    """

    OK = "ok"
    DIVERGED = "diverged"
    SINGULAR = "singular"
    INTEGRATOR_FAILED = "integrator_failed"

    def __str__(self) -> str:
        return self.value

    @property
    def meaning(self) -> str:
        """What this status says about a run, in one sentence (for reports and messages)."""
        return _MEANINGS[self]


_MEANINGS = {
    Status.OK: "the run reached the end of its horizon",
    Status.DIVERGED: "a state left the divergence limit or became non-finite",
    Status.SINGULAR: "the closed loop reached the singular set of the design's input map",
    Status.INTEGRATOR_FAILED: "the integrator gave up (this says nothing about the closed loop)",
}


#: The compiled integrator's status codes: code -> (Status, what happened).
ENGINE_CODES: dict[int, tuple[Status, str]] = {
    0: (Status.OK, ""),
    1: (Status.SINGULAR, "the input map became singular or undefined at the measured state"),
    2: (Status.DIVERGED, "the state diverged"),
    3: (Status.INTEGRATOR_FAILED, "the step size fell below machine precision"),
    4: (Status.SINGULAR, "the trajectory crossed the singular set"),
    5: (Status.INTEGRATOR_FAILED, "the integrator took too many steps"),
}

#: Relative slack of the bound check (the bound and the errors are both floating-point).
BOUND_RTOL = 1e-6
#: Absolute slack of the bound check.
BOUND_ATOL = 1e-9


def bound_held(status, max_bounded_error, bound):
    """Whether bound (7) held: the one rule every result uses.

    True only for a run that finished over its whole horizon (status ``ok``)
    and whose bounded error (‖y − η‖ two-level, ‖y_d − η‖ three-level) stayed
    at or below the bound at every output time.  A run that diverged, reached
    the singular set, failed to integrate or has no output is never counted as
    holding its bound, whatever its errors were before it stopped.

    Parameters
    ----------
    status : Status or str, or a sequence of them
    max_bounded_error : float or array_like
        The largest bounded error over the output times (NaN: no output).
    bound : float or array_like

    Returns
    -------
    bool, or a bool ndarray for sequences

    Examples
    --------
    >>> bound_held("ok", 0.4, 1.0), bound_held("diverged", 0.4, 1.0)
    (True, False)
    """
    scalar = isinstance(status, str)
    if scalar and type(max_bounded_error) is float and type(bound) is float:  # (one run: no arrays needed)
        s = status.value if isinstance(status, Status) else status
        return s == Status.OK.value and max_bounded_error <= bound * (1 + BOUND_RTOL) + BOUND_ATOL
    st = np.array([status] if scalar else [str(s.value if isinstance(s, Status) else s) for s in status])
    ok = st == Status.OK.value
    err = np.asarray(max_bounded_error, dtype=float)
    b = np.asarray(bound, dtype=float)
    with np.errstate(invalid="ignore"):
        below = np.asarray(err <= b * (1 + BOUND_RTOL) + BOUND_ATOL)
    held = ok & below
    return bool(held.reshape(-1)[0]) if scalar else held


# --------------------------------------------------------------------------- solver options
#: Smallest rtol accepted: about 100 machine epsilons (double precision cannot resolve less).
RTOL_MIN = 100 * np.finfo(float).eps
#: Largest rtol accepted.  Looser tolerances let the integration error swamp the closed loop's own
#: behaviour (measured on a stable unicycle run: at rtol 0.1 it ends 1.7 m from the tight solution,
#: at 0.2 it reports a singular-set crossing that the loop never makes; at 1e-2, 0.018 m).
RTOL_MAX = 1e-2
#: Largest atol accepted.  Measured on the same stable unicycle run (README example, compared with a
#: rtol = 1e-10 / atol = 1e-12 run whose largest output error is 0.0636): at atol 0.1 the compiled
#: engine reports a largest output error of 0.70 (11 times the true one) and, with rtol 1e-2, a
#: singular-set crossing the loop never makes; at atol 1 or more both engines report ``singular`` or
#: ``diverged``.  At atol 1e-2 both engines give the largest error within 1% and the end point within
#: 1 mm (of 5.8 m travelled), for rtol 1e-6 and 1e-2 alike.  atol is absolute: scale it to the smallest
#: state magnitude that matters, which is usually far below this cap.
ATOL_MAX = 1e-2
#: Largest divergence_limit accepted: beyond it, products of two states can overflow to inf
#: before a run is stopped.
DIVERGENCE_LIMIT_MAX = 1e150
#: Steps an integrator may take in one noise segment before it gives up (``integrator_failed``).
MAX_STEPS = 1_000_000


_RTOL_RANGE = f"{RTOL_MIN:.3g} <= rtol <= {RTOL_MAX:g}"
_ATOL_RANGE = f"0 < atol <= {ATOL_MAX:g}"
_DIVERGENCE_RANGE = f"0 < divergence_limit <= {DIVERGENCE_LIMIT_MAX:g}"


class SolverOptions(NamedTuple):
    """Checked integration options (floats; ``max_step`` is ``inf`` for no limit)."""

    rtol: float
    atol: float
    max_step: float
    divergence_limit: float


def _real(name: str, value, allowed: str) -> float:
    if type(value) is float and value == value:  # (the common case, without the number ABCs)
        return value
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, np.floating, np.integer)):
        raise TypeError(f"{name} must be a real number ({allowed}), got {type(value).__name__} {value!r}")
    v = float(value)
    if math.isnan(v):
        raise ValueError(f"{name} is NaN; it must be {allowed}")
    return v


def check_solver_options(rtol, atol, max_step=math.inf, divergence_limit=1e6) -> SolverOptions:
    """Check the integration options of a run, with the allowed range in every message.

    Parameters
    ----------
    rtol : float
        Relative tolerance, ``RTOL_MIN <= rtol <= RTOL_MAX`` (about 2.2e-14 to
        1e-2): a looser rtol lets the integration error decide the status (a
        stable loop reported as diverged or singular); below RTOL_MIN double
        precision cannot meet it.
    atol : float
        Absolute tolerance, ``0 < atol <= ATOL_MAX`` (1e-2): 0 cannot be met
        where a state is 0, and a looser atol lets the integration error decide
        the status (see :data:`ATOL_MAX` for the measurement).
    max_step : float or None
        Largest step, > 0; ``None`` or ``inf`` for no limit.
    divergence_limit : float
        A run stops as ``diverged`` when a state leaves ``|x| < divergence_limit``;
        ``0 < divergence_limit <= DIVERGENCE_LIMIT_MAX`` (1e150).

    Returns
    -------
    SolverOptions
        The four values as floats (``max_step`` is ``inf`` for no limit).

    Raises
    ------
    ValueError
        A value outside its range (NaN included).
    TypeError
        A value that is not a real number.
    """
    rng = _RTOL_RANGE
    r = _real("rtol", rtol, rng)
    if not (RTOL_MIN <= r <= RTOL_MAX):
        if 0 < r < RTOL_MIN:
            hint = "double precision cannot meet a tighter tolerance: use rtol >= 1e-13"
        elif r > RTOL_MAX:
            hint = (
                "so loose a tolerance lets the integration error decide the status (a stable loop reported as "
                "diverged or singular; rtol >= 1 allows 100% error per step); typical values are 1e-6 to 1e-10"
            )
        else:
            hint = "it must be positive"
        raise ValueError(f"rtol = {r!r} is outside {rng}: {hint}")
    arng = _ATOL_RANGE
    a = _real("atol", atol, arng)
    if not (0.0 < a <= ATOL_MAX):
        if a > ATOL_MAX:
            hint = (
                "so loose an absolute tolerance lets the integration error decide the status (a stable loop "
                "reported as diverged or singular)"
            )
        else:
            hint = "an absolute tolerance of 0 or less cannot be met where a state is 0"
        raise ValueError(
            f"atol = {a!r} is outside {arng}: {hint}; typical values are 1e-8 to 1e-12 (the default is 1e-10), "
            "scaled to the smallest state magnitude you care about"
        )
    if max_step is None:
        ms = math.inf
    else:
        ms = _real("max_step", max_step, "> 0, or inf / None for no limit")
        if not (ms > 0.0):
            raise ValueError(f"max_step = {ms!r} must be > 0 (or math.inf / None for no limit)")
    d = _real("divergence_limit", divergence_limit, _DIVERGENCE_RANGE)
    if not (0.0 < d <= DIVERGENCE_LIMIT_MAX):
        raise ValueError(
            f"divergence_limit = {d!r} must satisfy 0 < divergence_limit <= {DIVERGENCE_LIMIT_MAX:g} "
            "(beyond that, products of two states can overflow before the run is stopped)"
        )
    return SolverOptions(r, a, ms, d)


def check_step_budget(span: float, max_step: float, what: str = "the run") -> None:
    """Refuse a ``max_step`` so small that the integrator must exceed :data:`MAX_STEPS` steps.

    Both engines give up (``integrator_failed``) after :data:`MAX_STEPS` steps in one
    stretch of integration (one noise segment, the whole horizon without noise); a
    stretch of length ``span`` needs at least ``span / max_step`` steps, so such a run
    could only fail, after a long wait.

    Parameters
    ----------
    span : float
        Length of the longest stretch integrated in one go (``t_end - t0`` without noise).
    max_step : float
        The checked ``max_step`` (``inf`` for no limit).
    what : str
        What ``span`` is, for the message.

    Raises
    ------
    ValueError
        If ``span / max_step > MAX_STEPS``: says how many steps it would need and what to change.
    """
    if not math.isfinite(max_step) or not span > 0:
        return
    need = span / max_step
    if need > MAX_STEPS * (1 + 1e-9):  # (slack for the rounding of span / max_step)
        raise ValueError(
            f"max_step = {max_step:g} over {what} (length {span:g}) needs at least {need:.3g} steps, more than "
            f"the integrator's limit of {MAX_STEPS} steps, so the run could only end as integrator_failed: raise "
            f"max_step to at least {span / MAX_STEPS:.3g} (or leave it at inf) or shorten t_span"
        )


# --------------------------------------------------------------------------- memory
#: Most memory (bytes) a run's output grid, or a noise schedule, may need: 2 GiB.  Larger
#: requests are refused with the number of bytes; pass ``memory_limit=`` to raise it.
MEMORY_LIMIT = 2 * 1024**3


def check_memory(nbytes: float, what: str, fix: str, limit: float | None = None) -> None:
    """Refuse an allocation of ``nbytes`` above ``limit`` (default :data:`MEMORY_LIMIT`).

    Called before anything is allocated.

    Raises
    ------
    ValueError
        If ``nbytes > limit``: says how many bytes ``what`` needs, the limit and ``fix``.
    """
    lim = MEMORY_LIMIT if limit is None else float(limit)
    if not (lim > 0):
        raise ValueError(f"memory_limit must be a positive number of bytes, got {limit!r}")
    if not (nbytes <= lim):
        raise ValueError(
            f"{what} would need {_size(nbytes)} ({nbytes:.4g} bytes), more than the memory limit of "
            f"{_size(lim)}; {fix} (or pass a larger memory_limit)"
        )


def _size(nbytes: float) -> str:
    for unit, k in (("TiB", 1024**4), ("GiB", 1024**3), ("MiB", 1024**2), ("KiB", 1024)):
        if nbytes >= k:
            return f"{nbytes / k:.3g} {unit}"
    return f"{nbytes:.0f} bytes"
