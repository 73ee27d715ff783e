"""What a run is checked and prepared with, shared by single runs and batches (both engines).

The horizon and start state of a hierarchy's run, its output grid (refused before allocation
above the memory limit), the plan's values and sup ‖v‖ over the run (for the bound (7)), and
the message of a run that stopped early: one wording for :func:`hierflat.simulate` and
:func:`hierflat.simulate_batch`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from ..controllers import Hierarchy
from ..planning.plans import values_at
from ..status import ENGINE_CODES, MAX_STEPS, SolverOptions, Status, check_memory
from .memo import memoize_on

__all__ = [
    "time_span",
    "check_hierarchy_inputs",
    "check_start_state",
    "real_vector",
    "state_label",
    "finite_numbers",
    "output_times",
    "times_key",
    "stretch",
    "plan_values",
    "v_sup",
    "stop_message",
    "NOT_THE_LOOP",
    "plan_start",
]


def time_span(t_span) -> tuple[float, float]:
    if type(t_span) is tuple and len(t_span) == 2 and type(t_span[0]) is float is type(t_span[1]):  # (most calls)
        t0, tf = t_span
        if -math.inf < t0 < tf < math.inf:
            return t_span
    try:
        if isinstance(t_span, (str, bytes, Mapping, set, frozenset)):  # ("02", {0: 0, 1: 2}: not times)
            raise TypeError
        vals = list(t_span)
        if any(isinstance(v, (bool, np.bool_, str, bytes)) for v in vals):
            raise TypeError
        t0, tf = (float(v) for v in vals)
    except (TypeError, ValueError):
        raise ValueError(f"t_span must be a pair of real numbers (t0, tf), got {t_span!r}") from None
    if not (math.isfinite(t0) and math.isfinite(tf) and tf > t0):
        raise ValueError(f"t_span must be finite with tf > t0, got {t_span!r}")
    return t0, tf


def check_hierarchy_inputs(controller, x0, t_span, divergence_limit: float | None = None):
    if not isinstance(controller, Hierarchy):
        raise TypeError(
            f"controller must be a TwoLevelController or ThreeLevelController here, got {type(controller).__name__}; "
            f"a controller of your own runs through hierflat.simulate (on the scipy backend) or "
            f"hierflat.sweep(..., controller=factory)"
        )
    t0, tf = time_span(t_span)
    plan = controller.plan
    eps = 1e-9 * max(1.0, abs(tf))
    covers = plan.covers((t0, tf)) if hasattr(plan, "covers") else (plan.t0 <= t0 + eps and plan.tf >= tf - eps)
    if not covers:
        raise ValueError(
            f"the plan covers [{plan.t0:g}, {plan.tf:g}] but t_span is [{t0:g}, {tf:g}]; plan over the "
            f"whole run or shorten t_span"
        )
    return check_start_state(controller.linearization, x0, divergence_limit), t0, tf


def real_vector(value, what: str) -> np.ndarray:
    """``value`` as a float array, refused (TypeError) when it holds complex numbers or things that are not numbers."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):
        raw = None
    if raw is None or raw.dtype == object or raw.dtype.kind in "USb":
        raise TypeError(f"{what} must be real numbers, got {value!r}")
    if np.iscomplexobj(raw):
        raise TypeError(f"{what} has complex entries ({value!r}); give real numbers")
    return raw.astype(float)


def check_start_state(lin, x0, divergence_limit: float | None = None) -> np.ndarray:
    """The start state of a hierarchy's run as a float array, refused with the reason (shape, NaN, limit)."""
    if type(x0) is np.ndarray and x0.dtype == np.float64 and x0.shape == (lin.n,):  # (the common case, one test)
        lim = math.inf if divergence_limit is None else divergence_limit
        if all(abs(v) < lim for v in x0.tolist()) if lim < math.inf else all(map(math.isfinite, x0.tolist())):
            return x0.copy()
    x0 = real_vector(x0, "x0")
    if x0.ndim != 1:
        raise ValueError(
            f"x0 has shape {x0.shape}; give it as a 1-D array of the {lin.n} initial states "
            f"{[*lin.system.state_names, *lin.compensator_states]} (one run at a time; simulate_batch runs several)"
        )
    if x0.size != lin.n:
        extra = ""
        if lin.compensator_states:
            extra = (
                f" The design prolongs {dict(lin.prolongation)}, so x0 holds the {lin.system.n} plant states "
                f"{list(lin.system.state_names)} then the compensator states {list(lin.compensator_states)}."
            )
        raise ValueError(f"x0 has {x0.size} components; expected {lin.n}.{extra}")
    if not np.all(np.isfinite(x0)):
        bad = int(np.flatnonzero(~np.isfinite(x0))[0])
        raise ValueError(f"x0 has non-finite entries: {state_label(lin, bad)} = {x0[bad]}; give finite numbers")
    if divergence_limit is not None and not np.all(np.abs(x0) < divergence_limit):
        bad = int(np.flatnonzero(~(np.abs(x0) < divergence_limit))[0])
        raise ValueError(
            f"x0 starts outside the divergence limit: {state_label(lin, bad)} = {x0[bad]:.6g}, and a run stops "
            f"as diverged once a state leaves |x| < divergence_limit = {divergence_limit:g}; start inside the "
            f"limit or raise divergence_limit (at most 1e150)"
        )
    return x0


def finite_numbers(k: int) -> str:
    """``"1 finite number"`` or ``"k finite numbers"`` (what a message asks for)."""
    return "1 finite number" if k == 1 else f"{k} finite numbers"


def state_label(lin, i: int) -> str:
    names = tuple(lin.system.state_names) + tuple(lin.compensator_states)
    return f"{names[i]} (x0[{i}])" if i < len(names) else f"x0[{i}]"


#: The fewest output times a run gets by default: a short run (5 ms of a fast plant) is judged at this many,
#: not at its start alone.
MIN_DEFAULT_OUTPUTS = 101


def default_output_count(t0: float, tf: float) -> int:
    """The number of output times when ``t_eval`` is not given: 100 per unit time, at least 101 (at most 100001)."""
    return max(MIN_DEFAULT_OUTPUTS, int(round((tf - t0) * 100)) + 1) if tf - t0 <= 1000 else 100001


def output_times(t_eval, t0: float, tf: float, row_bytes: float = 8.0, memory_limit: float | None = None):
    """The output grid of a run, refused before allocation when ``count * row_bytes`` exceeds the limit."""

    def check(count: int) -> None:
        check_memory(
            float(count) * row_bytes,
            f"an output grid of {count} times (about {row_bytes:.0f} bytes of results per time)",
            "ask for fewer output times (t_eval as a count) or shorten t_span",
            memory_limit,
        )

    if t_eval is None:
        count = default_output_count(t0, tf)
        check(count)
        return np.linspace(t0, tf, count)
    if isinstance(t_eval, (bool, np.bool_)):
        raise TypeError("t_eval must be a count (integer >= 2), an array of times or None, not a bool")
    if isinstance(t_eval, (int, np.integer)):
        if t_eval < 2:
            raise ValueError(f"t_eval as a count must be at least 2, got {t_eval}")
        check(int(t_eval))
        return np.linspace(t0, tf, int(t_eval))
    if np.ndim(t_eval) != 1:
        if np.ndim(t_eval) == 0:
            raise TypeError(
                f"t_eval = {t_eval!r} is a single {type(t_eval).__name__}: give a count of output times as an "
                f"integer (e.g. t_eval=101), or the output times as a 1-D array (e.g. t_eval=[{t_eval!r}])"
            )
        raise ValueError(
            f"t_eval has shape {np.shape(t_eval)}; give the output times as a 1-D array (or a count as an integer)"
        )
    te = np.asarray(t_eval, dtype=float)
    check(te.size)
    if te.size == 0 or not np.all(np.isfinite(te)):
        raise ValueError(f"t_eval must be finite, increasing times inside t_span = ({t0}, {tf})")
    if np.any(np.diff(te) < 0) or te[0] < t0 - 1e-12 or te[-1] > tf + 1e-12:
        raise ValueError(f"t_eval must be increasing times inside t_span = ({t0}, {tf})")
    return te


def times_key(t_eval, times: np.ndarray) -> str | None:
    """A name for an evenly spaced output grid (t_eval None or a count), None for a grid the user gave."""
    if t_eval is None or (isinstance(t_eval, (int, np.integer)) and not isinstance(t_eval, (bool, np.bool_))):
        return f"linspace:{times.size}"
    return None


def stretch(breaks: np.ndarray) -> str:
    """What one stretch of integration is, for messages: the horizon or the longest noise segment."""
    return "t_span" if len(breaks) <= 2 else "the longest noise segment"


def plan_values(controller, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """z(t) and v(t) of the abstract system at the times ``ts`` (vectorized when the plan allows)."""
    plan = controller.plan
    ab = controller.simulation_function.abstraction
    Z = values_at(plan.z, ts, ab.p, "plan.z")
    Zd = values_at(plan.v, ts, ab.p, "plan.v")
    V = (Zd - Z @ np.asarray(ab.F).T) @ np.linalg.pinv(ab.G).T
    return Z, V


def v_sup(controller, t0: float, tf: float, times: np.ndarray, times_key: str | None = None) -> float:
    """sup ‖v(t)‖ over the run, evaluated on a fine grid and the output times (memoized per plan).

    ``times_key`` names the output grid when it is an evenly spaced one (see :func:`times_key`), so that
    its bytes need no hash.
    """
    import hashlib

    def compute() -> float:
        grid = np.union1d(np.linspace(t0, tf, 2001), times)
        _, V = plan_values(controller, grid)
        return float(np.max(np.linalg.norm(V, axis=-1)))

    if times_key is not None:
        digest = times_key
    else:
        digest = hashlib.blake2b(np.ascontiguousarray(times, dtype=float).tobytes(), digest_size=16).hexdigest()
    ab = controller.simulation_function.abstraction
    key = ("v_sup", float(t0), float(tf), digest, id(ab))
    return memoize_on(controller.linearization, key, controller.plan, compute)


#: What the message of an integrator failure says of the loop (:func:`hierflat.sim.setup.near_singular_note`
#: drops it when the loop itself ran into its singular set).
NOT_THE_LOOP = ", this says nothing about the closed loop"


def stop_message(code: int, t: float, *, index: int, value: float, aux: float, names: Sequence[str],
                 opts: SolverOptions, condition: str, t0: float) -> str:  # fmt: skip
    """The message of a run that ended with :data:`~hierflat.status.ENGINE_CODES` ``code`` at ``t``.

    ``index`` and ``value``: the state that diverged (index past ``names``: ξ_d of the
    three-level hierarchy); ``aux``: the step size at an underflow, or the step count.
    """
    status, what = ENGINE_CODES[code]
    if status is Status.OK:
        return ""
    head = f"{status.value} at t = {t:.6g}: "
    if code == 1:
        msg = head + f"{what} (singular where {condition})"
        if t <= t0:
            msg += "; the start state is on the singular set"
        return msg
    if code == 4:
        return head + (
            f"{what} (a factor of the singular set changed sign; the crossing is located to the integrator's "
            f"tolerance and the trajectory ends there; singular where {condition})"
        )
    if code == 2:
        if index < 0:
            return head + "the state became non-finite"
        name = names[index] if index < len(names) else f"xi_d[{index - len(names)}]"
        if not math.isfinite(value):
            return head + f"state {name} became non-finite ({value})"
        return head + f"state {name} = {value:.6g} left |x| < divergence_limit = {opts.divergence_limit:g}"
    tol = f"rtol = {opts.rtol:g}, atol = {opts.atol:g}"
    if code == 3:
        h = f" (h = {aux:.3g})" if math.isfinite(aux) else ""
        return head + (
            f"{what}{h}: the integrator failed{NOT_THE_LOOP}; loosen the tolerances "
            f"({tol}) or, for a stiff loop, use an implicit scipy method (method='LSODA' or 'Radau')"
        )
    return head + (
        f"{what} (more than {int(aux) if math.isfinite(aux) else MAX_STEPS} in one noise segment): the integrator "
        f"failed{NOT_THE_LOOP}; loosen the tolerances ({tol}), raise max_step (now {opts.max_step:g}) if it is "
        f"small, or lower the noise rate"
    )


def plan_start(controller, t0: float, tf: float, times: np.ndarray, times_key=None) -> tuple[np.ndarray, float]:
    """z(t0) and sup ‖v‖ of a run's plan (both memoized per plan)."""
    z0 = memoize_on(
        controller.linearization,
        ("z0", float(t0)),
        controller.plan,
        lambda: np.asarray(controller.abstract_state(t0), dtype=float),
    )
    return z0, v_sup(controller, t0, tf, times, times_key)
