"""Closed-loop simulation of a hierarchy on a plant, with the bound (7) checked.

:func:`simulate` runs a :class:`~hierflat.controllers.TwoLevelController` or
:class:`~hierflat.controllers.ThreeLevelController` against a plant (a
:class:`~hierflat.systems.ControlAffineSystem`, possibly a different model from
the design one), prolonged exactly as the design was.  It returns a frozen
:class:`Result` with the trajectories, the bound of eq. (7), whether it held,
and a status (:class:`~hierflat.status.Status`: ``ok``, ``diverged``,
``singular``, ``integrator_failed``) that keeps the partial trajectory when a
run fails.  The bound counts as held only for a run that finished
(:func:`hierflat.status.bound_held`); a crossing of the singular set is
located to the integrator's tolerance and the kept trajectory ends there.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .controllers import Hierarchy, ThreeLevelController, TwoLevelController
from .engine import (
    DEFAULT_INTEGRATOR,
    INTEGRATOR_NAMES,
    STATS_INFO,
    SUPPORTED,
    check_integrator,
    kernels_for,
    run_single,
    split_at_plan_end,
    unsupported_reason,
)
from .errors import ModelError, SingularityError
from .linearization import prolong as prolong_system
from .noise import noise_schedule
from .sim.memo import memoize_on
from .sim.protocol import check_controller, controller_name
from .sim.run_inputs import check_hierarchy_inputs as _check_inputs
from .sim.run_inputs import check_start_state, stop_message
from .sim.run_inputs import output_times as _output_times
from .sim.run_inputs import plan_values as _plan_values
from .sim.run_inputs import stretch as _stretch
from .sim.run_inputs import time_span as _time_span
from .sim.run_inputs import times_key as _times_key
from .sim.run_inputs import v_sup as _v_sup
from .status import (
    ENGINE_CODES,
    MAX_STEPS,
    MEMORY_LIMIT,
    SolverOptions,
    Status,
    bound_held,
    check_solver_options,
    check_step_budget,
)
from .systems import ControlAffineSystem

__all__ = ["Status", "Result", "simulate", "PlantLoop"]


def _frozen_all_the_way(a) -> bool:
    """A float array that nothing can write to: it and every array it views are read-only."""
    while isinstance(a, np.ndarray):
        if a.flags.writeable:
            return False
        a = a.base
    return a is None


def _ro(a):
    if a is None:
        return None
    if isinstance(a, np.ndarray) and a.dtype == np.float64 and _frozen_all_the_way(a):
        return a  # (the compiled engine's own arrays: no copy)
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Result:
    """Outcome of :func:`simulate`.  Arrays are read-only; time is the first axis.

    Attributes
    ----------
    t : (N,) ndarray
    x : (N, n) ndarray
        Extended plant state: the plant's states, then the compensator states
        of the prolongation (``w1, w1_dot`` for the quadrotor).
    y : (N, m) ndarray
        The plant's outputs h(x) (all flat outputs).
    eta : (N, p) ndarray or None
        The abstract output η = Hz(t) of the plan (a controller of the user's
        own: its ``reference(t)`` if it gives one, else None).
    xi : (N, n) ndarray or None
        ξ = T(x) of the true state, with the design model's T (None for a
        controller that is not a hierarchy).
    xi_d : (N, n_abs) ndarray or None
        The flat reference state (three-level only).
    y_d : (N, p) ndarray or None
        The flat reference output y_d = Cξ_d (three-level only).
    w : (N, m) ndarray
        The inputs that reached the plant (after the prolongation's integrators,
        disturbances included).
    w_ext : (N, m) ndarray
        The controller's commands, inputs of the extended system.
    output_error : (N,) ndarray or None
        ‖y − η‖ over the abstracted outputs (Euclidean norm, as in eq. 7);
        None for a controller with no reference.
    reference_error : (N,) ndarray or None
        Three-level: ‖y_d − η‖, the quantity bound (7) covers.
    tracking_error : (N,) ndarray or None
        Three-level: ‖y − y_d‖, the tracking loop's error on the true plant.
    bound : float
        max{V(z0, ξ0), γ(‖v‖∞)} of eq. (7), with ξ0 = T(x0) (two-level) or
        ξ_d(t0) (three-level) and ‖v‖∞ over the plan on the run's interval;
        NaN for a controller that is not a hierarchy (no bound is claimed).
    bound_held : bool
        True only when the run finished over its whole horizon (status ``ok``)
        and the bounded quantity (output_error for two-level, reference_error
        for three-level) stayed below ``bound`` at every output time (see
        :func:`hierflat.status.bound_held`).  A run that diverged, reached the
        singular set or failed to integrate never holds its bound.
    status : Status
        ``ok``, ``diverged``, ``singular`` or ``integrator_failed``.
    message : str
        Why the run stopped early, with the time and the condition (the state
        that diverged and its value; the option to change when the integrator
        failed).
    t_stop : float
        Time the integration reached; for a crossing of the singular set, the
        crossing (located to the integrator's tolerance), which is then also
        the last entry of ``t``.
    bound_initial : float
        V(z0, ξ0): the start's term of bound (7), which the error forgets at
        the rate λ.
    bound_gamma : float
        γ(‖v‖∞): the plan's term of bound (7), proportional to its speed.
    controller_states : (N, n_c) ndarray
        The controller's states (controller protocol: ξ_d for the three-level
        hierarchy, none for the two-level one).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    eta: np.ndarray
    xi: np.ndarray
    xi_d: np.ndarray | None
    y_d: np.ndarray | None
    w: np.ndarray
    w_ext: np.ndarray
    output_error: np.ndarray
    reference_error: np.ndarray | None
    tracking_error: np.ndarray | None
    bound: float
    bound_held: bool
    status: Status
    message: str
    t_stop: float
    architecture: str
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    abstracted_outputs: tuple[str, ...]
    input_names: tuple[str, ...]
    noise: str
    method: str
    bound_initial: float = math.nan
    bound_gamma: float = math.nan
    wall_time: float = field(compare=False, default=0.0)
    rhs_evaluations: int = field(compare=False, default=0)
    controller_states: np.ndarray | None = None

    def __post_init__(self):
        for k in (
            "t",
            "x",
            "y",
            "eta",
            "xi",
            "xi_d",
            "y_d",
            "w",
            "w_ext",
            "output_error",
            "reference_error",
            "tracking_error",
            "controller_states",
        ):
            object.__setattr__(self, k, _ro(getattr(self, k)))

    @property
    def ok(self) -> bool:
        """True when the run reached the end of t_span."""
        return self.status is Status.OK

    @property
    def max_output_error(self) -> float:
        e = self.output_error
        return float(np.max(e)) if e is not None and e.size else math.nan

    @property
    def final_output_error(self) -> float:
        e = self.output_error
        return float(e[-1]) if e is not None and e.size else math.nan

    @property
    def max_tracking_error(self) -> float | None:
        if self.tracking_error is None:
            return None
        return float(np.max(self.tracking_error)) if self.tracking_error.size else math.nan

    # ------------------------------------------------ the figures a batch gives per run (same names)
    @property
    def max_reference_error(self) -> float:
        """max ‖y_d − η‖ (three-level; NaN otherwise)."""
        e = self.reference_error
        return float(np.max(e)) if e is not None and e.size else math.nan

    @property
    def final_tracking_error(self) -> float:
        """‖y − y_d‖ at the last output time (three-level; NaN otherwise)."""
        e = self.tracking_error
        return float(e[-1]) if e is not None and e.size else math.nan

    @property
    def t_final(self) -> float:
        """The last output time reached."""
        return float(self.t[-1]) if self.t.size else math.nan

    @property
    def x_final(self) -> np.ndarray:
        """The extended plant state at :attr:`t_final`."""
        return self.x[-1] if self.t.size else np.full(self.x.shape[1], np.nan)

    @property
    def xi_d_final(self) -> np.ndarray | None:
        """ξ_d at :attr:`t_final` (three-level; None otherwise)."""
        if self.xi_d is None:
            return None
        return self.xi_d[-1] if self.t.size else np.full(self.xi_d.shape[1], np.nan)

    @property
    def peak_inputs(self) -> np.ndarray:
        """max |w_j| of the inputs reaching the plant, over the output times (NaN samples skipped)."""
        if not self.t.size:
            return np.full(len(self.input_names), np.nan)
        w = np.abs(self.w)
        return np.where(np.all(np.isnan(w), axis=0), np.nan, np.nanmax(np.where(np.isnan(w), -np.inf, w), axis=0))

    @property
    def peak_states(self) -> np.ndarray:
        """max |x_i| of the extended plant state, over the output times."""
        return np.max(np.abs(self.x), axis=0) if self.t.size else np.full(len(self.state_names), np.nan)

    @property
    def singular_outputs(self) -> int:
        """Output times at which the commands are undefined (NaN: the input map was singular there)."""
        return int(np.count_nonzero(np.any(np.isnan(self.w_ext), axis=1))) if self.t.size else 0

    def state(self, name: str) -> np.ndarray:
        """The trajectory of one state by name."""
        try:
            return self.x[:, self.state_names.index(name)]
        except ValueError:
            raise KeyError(f"no state {name!r}; states: {list(self.state_names)}") from None

    def to_pandas(self):
        """A ``pandas.DataFrame`` indexed by time: states, outputs, η, inputs, errors."""
        import pandas as pd

        cols = {}
        for i, nm in enumerate(self.state_names):
            cols[nm] = self.x[:, i]
        for i, nm in enumerate(self.output_names):
            cols[f"y_{nm}"] = self.y[:, i]
        if self.eta is not None:
            for i, nm in enumerate(self.abstracted_outputs):
                cols[f"eta_{nm}"] = self.eta[:, i]
        for i, nm in enumerate(self.input_names):
            cols[f"w_{nm}"] = self.w[:, i]
        if self.output_error is not None:
            cols["output_error"] = self.output_error
        if self.reference_error is not None:
            cols["reference_error"] = self.reference_error
            cols["tracking_error"] = self.tracking_error
        return pd.DataFrame(cols, index=pd.Index(self.t, name="t"))

    def plot(
        self, states: Sequence[str] | None = None, *, labels: dict | None = None, ax=None, title: str | None = None
    ):
        """The paper's figure style: chosen states against t, planned outputs dashed.

        Parameters
        ----------
        states : sequence of str, optional
            Which states to draw (default: the first six, e.g. x, y, z, φ, θ, ψ).
        labels : dict, optional
            Display names (default: Greek letters for phi, theta, psi).
        ax : matplotlib Axes, optional
        title : str, optional

        Returns
        -------
        matplotlib.figure.Figure
        """
        from .plotting import plot_result

        return plot_result(self, states=states, labels=labels, ax=ax, title=title)

    @property
    def bound_term(self) -> str:
        """Which term of bound (7) is the larger: ``"initial"`` (V(z0, ξ0)) or ``"gamma"`` (γ(‖v‖∞))."""
        return "initial" if self.bound_initial > self.bound_gamma else "gamma"

    def summary(self) -> str:
        """One paragraph: status, bound and what dominates it, errors against it.

        Examples
        --------
        >>> print(res.summary())  # doctest: +SKIP
        two-level run: ok at t = 4; bound (7) = 9.5, held: True; bound dominated by gamma(||v||inf) = 9.5,
        the plan's speed term (V(z0, xi0) = 0.36, the start's term); final ||y - eta|| = 4.42 = 47% of
        the bound; max ||y - eta|| = 4.5 = 47% of the bound
        """
        if not math.isfinite(self.bound):  # a controller of the user's own: no bound is claimed
            parts = [f"{self.architecture} run: {self.status.value} at t = {self.t_stop:g}",
                     "no bound (7): the controller is not a hierarchy"]  # fmt: skip
            if self.output_error is not None:
                parts.append(f"final ||y - reference|| = {self.final_output_error:.4g}")
                parts.append(f"max ||y - reference|| = {self.max_output_error:.4g}")
            if self.message:
                parts.append(self.message)
            return "; ".join(parts)
        bounded = "||y_d - eta||" if self.reference_error is not None else "||y - eta||"
        err = self.reference_error if self.reference_error is not None else self.output_error
        fin = float(err[-1]) if err.size else math.nan
        mx = float(np.max(err)) if err.size else math.nan

        def share(e: float) -> str:
            if not (self.bound > 0 and math.isfinite(e)):
                return ""
            return f" = {100 * e / self.bound:.3g}% of the bound"

        parts = [
            f"{self.architecture} run: {self.status.value} at t = {self.t_stop:g}",
            f"bound (7) = {self.bound:.4g}, held: {self.bound_held}"
            + ("" if self.ok else " (a run that stopped early never holds its bound)"),
        ]
        if math.isfinite(self.bound_initial) and math.isfinite(self.bound_gamma):
            if self.bound_term == "initial":
                parts.append(
                    f"bound dominated by V(z0, xi0) = {self.bound_initial:.4g}, the start's term, forgotten at "
                    f"the rate lambda (gamma(||v||inf) = {self.bound_gamma:.4g}, the plan's speed term)"
                )
            else:
                parts.append(
                    f"bound dominated by gamma(||v||inf) = {self.bound_gamma:.4g}, the plan's speed term "
                    f"(V(z0, xi0) = {self.bound_initial:.4g}, the start's term)"
                )
        parts.append(f"final {bounded} = {fin:.4g}{share(fin)}")
        parts.append(f"max {bounded} = {mx:.4g}{share(mx)}")
        if self.tracking_error is not None:
            parts.append(f"final ||y - eta|| = {self.final_output_error:.4g}")
            parts.append(f"max ||y - y_d|| = {self.max_tracking_error:.4g}")
        if self.message:
            parts.append(self.message)
        return "; ".join(parts)


# --------------------------------------------------------------------------- plant + compensator
@dataclass(frozen=True, eq=False)
class PlantLoop:
    """The plant with the design's prolongation in front of it.

    The extended state is ``[plant states, compensator states]``; the plant
    receives, for each prolonged input, the first compensator state of its
    chain, and the command for the others.
    """

    plant: ControlAffineSystem
    extended: ControlAffineSystem
    input_source: np.ndarray  # for each plant input: -1 (command) or the compensator state index
    chain_ends: np.ndarray  # for each command: -1, or the index of the state it drives

    @classmethod
    def build(cls, plant: ControlAffineSystem, design) -> PlantLoop:
        """The plant prolonged as ``design`` (a Linearization) was; memoized on the design (immutable)."""
        if not isinstance(plant, ControlAffineSystem):
            raise TypeError(f"plant must be a ControlAffineSystem, got {type(plant).__name__}")
        memo = getattr(design, "_engine_memo", None)
        key = ("plant_loop", plant.fingerprint)
        if memo is not None and key in memo:
            return memo[key]
        loop = cls._build(plant, design)
        if memo is not None:
            memo[key] = loop
        return loop

    @classmethod
    def plain(cls, plant: ControlAffineSystem) -> PlantLoop:
        """The plant alone (no prolongation), for a controller of the user's own."""
        if not isinstance(plant, ControlAffineSystem):
            raise TypeError(f"plant must be a ControlAffineSystem, got {type(plant).__name__}")
        none = -np.ones(plant.m, dtype=int)
        return cls(plant, plant, none, none.copy())

    @classmethod
    def _build(cls, plant: ControlAffineSystem, design) -> PlantLoop:
        dsys = design.system
        if plant.state_names != dsys.state_names:
            raise ModelError(
                f"the plant's states {list(plant.state_names)} differ from the design model's "
                f"{list(dsys.state_names)}; the controller reads the plant's state in the design's order"
            )
        if plant.input_names != dsys.input_names:
            raise ModelError(
                f"the plant's inputs {list(plant.input_names)} differ from the design model's {list(dsys.input_names)}"
            )
        spec = dict(design.prolongation)
        ext = prolong_system(plant, spec)
        n0 = plant.n
        src = -np.ones(plant.m, dtype=int)
        ends = -np.ones(plant.m, dtype=int)
        k = n0
        for j, w in enumerate(plant.input_names):
            kj = spec.get(w, 0)
            if kj:
                src[j] = k
                ends[j] = k + kj - 1
                k += kj
        return cls(plant, ext, src, ends)

    @property
    def n(self) -> int:
        return self.extended.n

    def plant_inputs(self, x, w_ext, disturbance=None) -> np.ndarray:
        """Inputs reaching the plant: compensator states or commands, plus disturbance."""
        x = np.asarray(x, dtype=float)
        w = np.array(w_ext, dtype=float, copy=True)
        for j, s in enumerate(self.input_source):
            if s >= 0:
                w[..., j] = x[..., s]
        if disturbance is not None:
            w = w + disturbance
        return w

    def derivative(self, x, w_ext, disturbance=None) -> np.ndarray:
        """ẋ of the extended state."""
        n0 = self.plant.n
        w = self.plant_inputs(x, w_ext, disturbance)
        out = np.empty(self.n)
        out[:n0] = self.plant.dynamics(x[:n0], w)
        if self.n > n0:
            out[n0:] = 0.0
            for j, s in enumerate(self.input_source):
                if s < 0:
                    continue
                e = self.chain_ends[j]
                out[s:e] = x[s + 1 : e + 1]
                out[e] = w_ext[j]
        return out


@dataclass(frozen=True, eq=False)
class _Setup:
    """Everything one run needs, checked once by :func:`simulate` and shared by both engines."""

    plant: ControlAffineSystem
    loop: PlantLoop
    controller: object
    hierarchy: bool
    x0: np.ndarray
    c0: np.ndarray
    t0: float
    tf: float
    times: np.ndarray
    breaks: np.ndarray
    offsets: np.ndarray
    disturbance: object
    dist: Callable | None
    noise: object
    rtol: float
    atol: float
    max_step: float
    divergence_limit: float
    wall0: float
    times_key: str | None = None
    integrator: str = "tsit5"


# --------------------------------------------------------------------------- simulate
def _disturbance_fn(disturbance, m: int) -> Callable[[float], np.ndarray] | None:
    if disturbance is None:
        return None
    if callable(disturbance):

        def fn(t):
            d = np.asarray(disturbance(t), dtype=float)
            if d.shape != (m,):
                raise ValueError(f"disturbance(t) must return {m} values (one per plant input), got shape {d.shape}")
            return d

        return fn
    d = np.asarray(disturbance, dtype=float)
    if d.shape != (m,) or not np.all(np.isfinite(d)):
        raise ValueError(f"disturbance must be {m} finite numbers (one per plant input) or a callable t -> array")
    return lambda t: d


def _check_user_inputs(plant, controller, x0, t_span, divergence_limit: float):
    """Start state and horizon of a run with a controller of the user's own (on the plant's own states)."""
    t0, tf = _time_span(t_span)
    x0 = np.asarray(x0, dtype=float)
    names = list(plant.state_names)
    if x0.ndim != 1 or x0.size != plant.n:
        raise ValueError(
            f"x0 has shape {x0.shape}; give it as a 1-D array of the plant's {plant.n} initial states {names} "
            f"(a controller of your own reads the plant's state; its own states start at its initial_state)"
        )
    bad = np.flatnonzero(~(np.abs(x0) < divergence_limit))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"x0 has {names[i]} (x0[{i}]) = {x0[i]}: give finite numbers inside the divergence limit "
            f"|x| < {divergence_limit:g}"
        )
    return x0, t0, tf


def _row_bytes(loop, controller) -> float:
    """About how many bytes a run's results take per output time (trajectories and work arrays)."""
    n, m, p = loop.n, loop.plant.m, loop.plant.p
    lay = getattr(controller, "layout", None)
    mabs = len(lay.abstracted) if lay is not None else p
    ns = n + int(controller.n_states)
    return 8.0 * (3 * ns + 2 * n + 2 * p + 4 * m + 4 * mabs + 8)


def simulate(
    plant: ControlAffineSystem,
    controller: TwoLevelController | ThreeLevelController,
    x0,
    t_span: tuple[float, float],
    *,
    t_eval=None,
    method: str = "auto",
    rtol: float = 1e-8,
    atol: float = 1e-10,
    noise=None,
    noise_on_compensator: bool = False,
    disturbance=None,
    divergence_limit: float = 1e6,
    max_step: float | None = math.inf,
    memory_limit: float = MEMORY_LIMIT,
    integrator: str | None = None,
) -> Result:
    """Run ``controller`` on ``plant`` from ``x0`` over ``t_span``.

    Parameters
    ----------
    plant : ControlAffineSystem
        The true plant (may differ from the design model, with the same states
        and inputs).  The design's prolongation is put in front of it.
    controller : TwoLevelController or ThreeLevelController
    x0 : array_like
        Initial extended state, 1-D: plant states, then compensator states (14
        components for the prolonged quadrotor).
    t_span : (t0, tf)
        Must lie inside the plan's interval.
    t_eval : int or array, optional
        Output times as a 1-D array, or their count as an integer (>= 2, spread
        evenly over ``t_span``); default: 100 per unit time.  A float is refused.
    method : str
        ``"auto"`` (default): the compiled engine (generated kernels and a
        Dormand–Prince 5(4) integrator compiled with numba, see
        :mod:`hierflat.engine`) when the scenario allows it, else scipy's RK45.
        ``"compiled"`` insists on the compiled engine; a scipy ``solve_ivp``
        method name (``"RK45"``, ``"DOP853"``, ``"LSODA"``, ...) runs the
        reference Python loop with that solver.
    rtol, atol : float
        Integration tolerances: ``2.2e-14 <= rtol <= 1e-2`` (at least 100 machine
        epsilons) and ``0 < atol <= 1e-2`` (see
        :func:`hierflat.status.check_solver_options`).
    noise : ConstantBias, UniformNoise, GaussianNoise or None
        Measurement noise on the state the controller reads (see
        :mod:`hierflat.noise`).  Sampled noise is held between samples and the
        integrator restarts at each sample instant.
    noise_on_compensator : bool
        Whether the compensator states (which live in the controller) are
        measured with noise too (default False).
    disturbance : array (m,) or callable t -> array, optional
        Added to the plant's inputs.
    divergence_limit : float
        A run whose state leaves ``|x| < divergence_limit`` (or becomes
        non-finite) stops with status ``diverged``; ``0 < divergence_limit <=
        1e150``, and x0 must lie inside it.
    max_step : float or None
        Largest integration step, > 0 (``inf`` or None: no limit).  A
        ``max_step`` that would need more than :data:`hierflat.status.MAX_STEPS`
        steps over ``t_span`` (over the longest noise segment, with sampled
        noise) is refused: the integrator would give up anyway.
    memory_limit : float
        Bytes the output grid and the noise schedule may each take (default
        :data:`hierflat.status.MEMORY_LIMIT`, 2 GiB); more is refused with the
        number needed, before anything is allocated.
    integrator : str, optional
        The compiled engine's Runge–Kutta pair: ``"dopri5"`` (Dormand–Prince
        5(4)) or ``"tsit5"`` (Tsitouras 5(4)); default
        :data:`hierflat.engine.DEFAULT_INTEGRATOR`.  Only for the compiled
        engine (a scipy ``method`` names its own).

    Returns
    -------
    Result
        Its ``status`` is ``ok``, ``diverged`` (the message names the state
        and its value), ``singular`` (the kept trajectory ends at the located
        crossing) or ``integrator_failed`` (step size underflow or too many
        steps; the message says which option to change).

    Raises
    ------
    ValueError
        Wrong dimensions, a plan that does not cover ``t_span``, bad options
        (tolerances, max_step, divergence_limit, NaN anywhere, x0 outside the
        divergence limit), an output grid or noise schedule above
        ``memory_limit``.
    SingularityError
        If the start state is on the singular set of the design's b(x).
    """
    wall0 = time.perf_counter()
    opts = check_solver_options(rtol, atol, max_step, divergence_limit)
    _check_method(method)
    if integrator is not None:
        check_integrator(integrator)
        if method not in ("auto", "compiled"):
            raise ValueError(
                f"integrator={integrator!r} chooses the compiled engine's pair; method={method!r} runs scipy's "
                f"own: give one of the two"
            )
    integrator = DEFAULT_INTEGRATOR if integrator is None else integrator.lower()
    hierarchy = isinstance(controller, Hierarchy)
    if hierarchy and noise is None and disturbance is None and method in ("auto", "compiled"):
        prep = _prepared(controller, plant, t_span, t_eval, opts, integrator, memory_limit)
        if prep is not None:  # the common case: all but the start state prepared once per controller and options
            x0 = check_start_state(controller.linearization, x0, opts.divergence_limit)
            c0 = np.asarray(controller.initial_state(x0), dtype=float).reshape(int(controller.n_states))
            setup = _Setup(plant, prep.loop, controller, True, x0, c0, prep.t0, prep.tf, prep.times, prep.breaks,
                           prep.offsets, None, None, None, *opts, wall0, prep.times_key, integrator)  # fmt: skip
            return _simulate_compiled(setup, prep)
    if method == "compiled" and not hierarchy:
        raise ValueError(
            f"the compiled engine does not support a controller of the user's own ({type(controller).__name__}); "
            f"use method='auto' or a scipy method such as 'RK45' (the compiled engine handles {SUPPORTED})"
        )
    if hierarchy:
        x0, t0, tf = _check_inputs(controller, x0, t_span, opts.divergence_limit)
        loop = PlantLoop.build(plant, controller.linearization)
    else:
        loop = PlantLoop.plain(plant)
        x0, t0, tf = _check_user_inputs(plant, controller, x0, t_span, opts.divergence_limit)
        check_controller(controller, n_measured=plant.n, n_commands=plant.m, t0=t0, x0=x0)
    times = _output_times(t_eval, t0, tf, _row_bytes(loop, controller), memory_limit)
    mask = np.ones(loop.n, dtype=bool)
    if not noise_on_compensator:
        mask[plant.n :] = False
    breaks, offsets = noise_schedule(noise, loop.n, t0, tf, mask, memory_limit=memory_limit)
    if hierarchy:
        breaks, offsets = split_at_plan_end(breaks, offsets, controller.plan)
    check_step_budget(float(np.max(np.diff(breaks))), opts.max_step, _stretch(breaks))
    dist = _disturbance_fn(disturbance, plant.m)

    xm0 = x0 + offsets[0]
    try:
        c0 = np.asarray(controller.initial_state(xm0), dtype=float).reshape(int(controller.n_states))
    except SingularityError as exc:
        _refuse_singular_start(exc)
    setup = _Setup(
        plant,
        loop,
        controller,
        hierarchy,
        x0,
        c0,
        t0,
        tf,
        times,
        breaks,
        offsets,
        disturbance,
        dist,
        noise,
        opts.rtol,
        opts.atol,
        opts.max_step,
        opts.divergence_limit,
        wall0,
        _times_key(t_eval, times),
        integrator,
    )
    if method in ("auto", "compiled") and hierarchy:
        result = _try_compiled(setup, method)
        if result is not None:
            return result
        method = "RK45"
    _start_check(controller, t0, xm0, c0)
    state0 = np.concatenate([x0, c0])
    counter = [0]
    current = {"off": offsets[0]}

    n_loop = loop.n

    def rhs(t, s):
        counter[0] += 1
        x = s[:n_loop]
        c = s[n_loop:]
        xm = x + current["off"]
        try:
            w_ext = controller.output(t, xm, c)
            cdot = controller.derivative(t, xm, c)
            d = dist(t) if dist is not None else None
            xdot = loop.derivative(x, w_ext, d)
            out = np.concatenate([xdot, cdot]) if cdot.size else xdot
        except (TypeError, ValueError) as exc:
            if not _no_real_value(exc):
                raise
            raise _OutsideDomain(t, np.array(s, dtype=float), f"{type(exc).__name__}: {exc}") from exc
        if np.iscomplexobj(out) and np.any(np.imag(out) != 0):
            raise _OutsideDomain(t, np.array(s, dtype=float), "a complex derivative")
        return out

    from scipy.integrate._ivp.ivp import METHODS
    if method in ("auto", "compiled"):
        method = "RK45"  # (a controller of the user's own: the compiled engine runs the hierarchies)
    solver_cls = METHODS[method] if isinstance(method, str) else method

    out_t, out_s = [], []
    code, info = 0, (-1, math.nan, math.nan)  # ENGINE_CODES code; (state index, its value, step info)
    t_stop = t0
    limit = opts.divergence_limit
    if hierarchy:
        det_kernel = controller.linearization.kernels["input"]

        def det_at(y, off) -> float:
            return float(det_kernel(y[: loop.n] + off)[0])
    else:  # a controller of the user's own has no singular set that hierflat knows of

        def det_at(y, off) -> float:
            return 1.0

    def keep(t, y):
        out_t.append(float(t))
        out_s.append(np.array(y, dtype=float))

    undefined = ""  # why the closed loop could not be evaluated (an arithmetic error in the model)
    outside = None  # an _OutsideDomain: the model had no real value at a stage of a step
    det_prev = 0.0
    s = state0
    ti = 0  # next output time index
    for seg in range(len(breaks) - 1):
        ta, tb = breaks[seg], breaks[seg + 1]
        off = offsets[seg]
        current["off"] = off
        while ti < times.size and times[ti] <= ta + 1e-14 * max(1.0, abs(ta)) and (not out_t or times[ti] > out_t[-1]):
            keep(times[ti], s)
            ti += 1
        det_seg = det_at(s, off)
        if det_prev != 0.0 and det_seg * det_prev < 0.0:
            # the measured state jumped across the singular set at this noise sample instant
            if not out_t or out_t[-1] < ta:
                keep(ta, s)
            code, t_stop = 4, ta
            break
        det_prev = det_seg
        try:
            solver = solver_cls(rhs, ta, s, tb, rtol=opts.rtol, atol=opts.atol, max_step=opts.max_step)
        except _OutsideDomain as exc:
            outside = exc
            code, t_stop = 2, ta
            break
        steps = 0
        narrowed = 0  # steps left on a solver restarted with a smaller max_step after a stage left the domain
        while solver.status == "running":
            steps += 1
            if steps > MAX_STEPS:
                code, info = 5, (-1, math.nan, float(MAX_STEPS))
                break
            t_prev = solver.t
            if narrowed == 1:  # the trouble is behind: back to the user's max_step
                solver = solver_cls(rhs, solver.t, solver.y, tb, rtol=opts.rtol, atol=opts.atol, max_step=opts.max_step)
            narrowed = max(0, narrowed - 1)
            try:
                solver.step()
            except SingularityError:
                code = 1
                break
            except _OutsideDomain as exc:
                # a trial stage may leave the model's domain (sqrt, log, cbrt of a negative number) although
                # the solution does not: retry from the last accepted state with a smaller step, as the
                # compiled engine does, and stop only when a tiny step still leaves it
                h_try = float(getattr(solver, "h_abs", math.nan) or math.nan)
                if math.isfinite(h_try) and h_try >= 1e-10 * max(1.0, abs(t_prev)):
                    try:
                        solver = solver_cls(
                            rhs, t_prev, solver.y, tb, rtol=opts.rtol, atol=opts.atol, max_step=0.25 * h_try
                        )
                        narrowed = 20
                        continue
                    except _OutsideDomain:
                        pass
                outside = exc
                code, info = 2, (-1, math.nan, math.nan)
                break
            except (ZeroDivisionError, OverflowError, FloatingPointError) as exc:
                code, info = 2, (-1, math.nan, math.nan)
                undefined = f"{type(exc).__name__}: {exc}"
                break
            if solver.status == "failed":
                code, info = 3, (-1, math.nan, float(getattr(solver, "h_abs", math.nan)))
                break
            y = solver.y
            bad = np.flatnonzero(~(np.abs(y) < limit))
            det_now = det_at(y, off) if bad.size == 0 else math.nan
            cross = bad.size == 0 and det_prev * det_now < 0.0
            t_end = solver.t
            dense = None
            if cross:  # locate the crossing on the dense output; the run ends there
                dense = solver.dense_output()
                g = lambda tt, d=dense, o=off: det_at(d(tt), o)  # noqa: E731
                t_end = _locate_crossing(g, t_prev, solver.t, det_prev, det_now)
            while ti < times.size and (times[ti] < t_end or (not cross and times[ti] <= t_end)):
                if times[ti] >= t_prev:
                    if dense is None:
                        dense = solver.dense_output()
                    keep(times[ti], dense(times[ti]))
                ti += 1
            if cross:
                s = dense(t_end)
                if not out_t or t_end > out_t[-1]:  # (a crossing at the step's start: that output is it)
                    keep(t_end, s)
                code, t_stop = 4, t_end
                break
            if bad.size:
                i = int(bad[0])
                code, info = 2, (i, float(y[i]), math.nan)
                break
            det_prev = det_now
        if code == 4:
            break
        t_stop = solver.t
        s = solver.y
        if code:
            break

    T = np.array(out_t)
    S = np.array(out_s).reshape(len(out_t), -1)
    method_name = method if isinstance(method, str) else method.__name__
    message = _stop_message(setup, code, t_stop, *info)
    if undefined:
        message = (
            f"diverged at t = {t_stop:.6g}: the closed loop could not be evaluated ({undefined}); the state "
            f"reached a point where the model's equations are undefined"
        )
    if outside is not None:
        names = list(loop.extended.state_names)
        at = ", ".join(f"{nm} = {v:.6g}" for nm, v in zip(names, outside.state[: loop.n]))
        message = (
            f"diverged at t = {t_stop:.6g}: the next step reached t = {outside.t:.6g}, state {at}, where the "
            f"model has no real value ({outside.cause}): the state left the model's domain (cbrt, sqrt, log or a "
            f"fractional power of a negative number?). The trajectory is kept up to t = {t_stop:.6g}; restrict "
            f"the model to its domain (e.g. sympy's real_root or Abs) or keep the plan inside it"
        )
    return _assemble(setup, T, S, ENGINE_CODES[code][0], message, t_stop, method_name, counter[0], crossed=code == 4)


def _check_method(method) -> None:
    if method in ("auto", "compiled"):
        return
    from scipy.integrate import OdeSolver
    from scipy.integrate._ivp.ivp import METHODS

    if (isinstance(method, str) and method in METHODS) or (isinstance(method, type) and issubclass(method, OdeSolver)):
        return
    names = ["auto", "compiled", *sorted(METHODS)]
    raise ValueError(f"method must be one of {names} or a scipy OdeSolver class, got {method!r}")


def _refuse_singular_start(exc: SingularityError):
    raise SingularityError(
        f"the start state is on the singular set of the design's input map: {exc}",
        condition=exc.condition,
        value=exc.value,
    ) from None


def _start_check(controller, t0: float, xm0: np.ndarray, c0: np.ndarray) -> None:
    """The controller's command at the start, to refuse a start on the singular set before integrating."""
    try:
        controller.output(t0, xm0, c0)
    except SingularityError as exc:
        _refuse_singular_start(exc)


def _try_compiled(setup: _Setup, method: str) -> Result | None:
    """The run on the compiled engine, or None (after a warning) where it cannot run it."""
    controller = setup.controller
    reason = unsupported_reason(controller, setup.disturbance, setup.tf)
    if reason is None:
        try:
            return _simulate_compiled(setup)
        except SingularityError:
            raise
        except Exception as exc:  # numba could not type or compile the generated kernels
            if not type(exc).__module__.startswith("numba"):
                raise
            if method == "compiled":
                raise RuntimeError(
                    f"the compiled engine could not compile this model's kernels ({type(exc).__name__}: "
                    f"{str(exc).splitlines()[0] if str(exc) else ''}); run with method='RK45' instead"
                ) from exc
            import warnings

            warnings.warn(
                f"the compiled engine could not compile this model's kernels ({type(exc).__name__}); "
                "running the scipy RK45 reference loop instead",
                RuntimeWarning,
                stacklevel=3,
            )
            reason = "kernels that numba could not compile"
    if method == "compiled":
        raise ValueError(
            f"the compiled engine does not support {reason}; use method='auto' or a scipy method "
            f"such as 'RK45' (the compiled engine handles {SUPPORTED})"
        )
    if reason != "kernels that numba could not compile":  # (that one has warned already)
        import warnings

        from .errors import FallbackWarning

        warnings.warn(
            f"this run uses scipy's RK45 reference loop, about 100 times slower than the compiled engine, which "
            f"does not support {reason} (it handles {SUPPORTED}); pass method='RK45' to choose it knowingly",
            FallbackWarning,
            stacklevel=3,
        )
    return None


class _OutsideDomain(Exception):
    """The plant or controller had no real value at a stage of a step (state outside the model's domain)."""

    def __init__(self, t: float, state: np.ndarray, cause: str):
        super().__init__(cause)
        self.t, self.state, self.cause = float(t), state, cause


def _no_real_value(exc: BaseException) -> bool:
    """Whether ``exc`` says that a model expression had no real value (complex result or math domain error)."""
    text = str(exc).lower()
    return "complex" in text or "math domain" in text


def _locate_crossing(g, a: float, b: float, ga: float, gb: float) -> float:
    """Where ``g`` (det D along a step's dense output) changes sign in ``[a, b]`` (``ga``, ``gb`` of opposite signs).

    Illinois (modified regula falsi) to a bracket of a few ulps of ``b``; returns the end of the
    final bracket on the side of ``ga``, so a trajectory kept up to it never passes the crossing.
    The compiled engine runs the same iteration (``_crossing`` in :mod:`hierflat.engine`).
    """
    side = 0
    tol = 4.0 * np.finfo(float).eps * max(1.0, abs(b))
    for _ in range(200):
        if b - a <= tol:
            break
        c = b - gb * (b - a) / (gb - ga) if gb != ga else 0.5 * (a + b)
        if not (a < c < b):
            c = 0.5 * (a + b)
        gc = g(c)
        if gc == 0.0:
            return c
        if (gc > 0.0) == (ga > 0.0):
            a, ga = c, gc
            if side == -1:
                gb *= 0.5
            side = -1
        else:
            b, gb = c, gc
            if side == 1:
                ga *= 0.5
            side = 1
    return a


def _stop_message(setup: _Setup, code: int, t: float, index: int = -1, value: float = math.nan,
                  aux: float = math.nan) -> str:  # fmt: skip
    """Why a run stopped (empty for ``ok``), worded once for both engines and batches."""
    if code == 0:
        return ""
    return stop_message(
        code,
        t,
        index=index,
        value=value,
        aux=aux,
        names=tuple(setup.loop.extended.state_names),
        opts=SolverOptions(setup.rtol, setup.atol, setup.max_step, setup.divergence_limit),
        condition=setup.controller.linearization.singular_condition if setup.hierarchy else "",
        t0=setup.t0,
    )


@dataclass(frozen=True, eq=False)
class _Prepared:
    """What a noise- and disturbance-free compiled run needs besides its start state (memoized)."""

    loop: PlantLoop
    t0: float
    tf: float
    times: np.ndarray
    times_key: str | None
    breaks: np.ndarray
    offsets: np.ndarray
    kern: object
    prm: np.ndarray
    z0: np.ndarray
    v_sup: float
    gamma: float


def _prepared(controller, plant, t_span, t_eval, opts, integrator: str, memory_limit) -> _Prepared | None:
    """The run's preparation, memoized per controller and options (None: the compiled engine cannot run it).

    Only for an evenly spaced output grid (``t_eval`` None or a count): an array of times is the user's
    and may change between calls.  Everything is checked exactly as on the first call.
    """
    if not (t_eval is None or (isinstance(t_eval, (int, np.integer)) and not isinstance(t_eval, (bool, np.bool_)))):
        return None
    try:
        span = (float(t_span[0]), float(t_span[1]))
    except (TypeError, ValueError, IndexError):
        return None
    key = ("prepared", plant.fingerprint, span, t_eval, tuple(opts), integrator, memory_limit)

    def make():
        t0, tf = _time_span(span)
        lin = controller.linearization
        _check_inputs(controller, np.zeros(lin.n), span)  # (the horizon and the plan; the start state is per run)
        if unsupported_reason(controller, None, tf) is not None:
            return None
        loop = PlantLoop.build(plant, lin)
        times = _output_times(t_eval, t0, tf, _row_bytes(loop, controller), memory_limit)
        breaks, offsets = noise_schedule(None, loop.n, t0, tf, np.zeros(loop.n, dtype=bool), memory_limit=memory_limit)
        breaks, offsets = split_at_plan_end(breaks, offsets, controller.plan)
        check_step_budget(float(np.max(np.diff(breaks))), opts.max_step, _stretch(breaks))
        try:
            kern = kernels_for(controller, plant, integrator)
        except Exception as exc:  # numba could not compile: the general path warns and falls back
            if type(exc).__module__.startswith("numba"):
                return None
            raise
        tkey = _times_key(t_eval, times)
        z0, v_sup = _plan_start(controller, t0, tf, times, tkey)
        gamma = float(controller.simulation_function.gamma(v_sup))
        prm = kern.parameters(controller)
        return _Prepared(loop, t0, tf, times, tkey, breaks, offsets, kern, prm, z0, v_sup, gamma)

    return memoize_on(controller.linearization, key, controller, make)


def _simulate_compiled(setup: _Setup, prep: _Prepared | None = None) -> Result:
    """One run on the compiled engine; the :class:`Result` is views of what the kernel stored."""
    controller, plant, disturbance = setup.controller, setup.plant, setup.disturbance
    kern = prep.kern if prep is not None else kernels_for(controller, plant, setup.integrator)
    dconst = None if disturbance is None else np.asarray(disturbance, dtype=float)
    if prep is not None:
        prm = prep.prm
    elif dconst is None:  # (the kernel only reads it)
        key = ("parameters", id(kern))
        prm = memoize_on(controller.linearization, key, controller, lambda: kern.parameters(controller))
    else:
        prm = kern.parameters(controller, dconst)
    y0 = np.concatenate([setup.x0, setup.c0])
    code, t_stop, nfev, T, S, W, _, st, O, XI = run_single(
        kern,
        prm,
        y0,
        setup.breaks,
        setup.offsets,
        setup.times,
        setup.rtol,
        setup.atol,
        setup.max_step,
        setup.divergence_limit,
    )
    if code == 1 and t_stop <= setup.t0:  # the start is on the singular set: refused, as on the scipy path
        _start_check(controller, setup.t0, setup.x0 + setup.offsets[0], setup.c0)
    info = (int(st[STATS_INFO]), float(st[STATS_INFO + 1]), float(st[STATS_INFO + 2]))
    message = _stop_message(setup, code, t_stop, *info)
    status = ENGINE_CODES[code][0]
    loop, lay = setup.loop, kern.sizes
    n, p, mabs = loop.n, plant.p, lay.mabs
    X, C = S[:, :n], S[:, n:]
    # the plant's inputs: the prolongation's integrator states where it has them, else the commands
    Wp = W.copy()
    for j, k in enumerate(loop.input_source):
        if k >= 0:
            Wp[:, j] = X[:, k]
    if dconst is not None:
        Wp += dconst
    fig = p + 2 * mabs  # the observation vector: y, eta, y_d, then the three figures (see hierflat.engine)
    sf = controller.simulation_function
    if prep is not None:
        z0, gamma = prep.z0, prep.gamma
    else:
        z0, v_sup = _plan_start(controller, setup.t0, setup.tf, setup.times, setup.times_key)
        gamma = float(sf.gamma(v_sup))
    xi0 = controller.bound_start(setup.x0, setup.c0)
    on_reference = controller.n_states > 0 and controller.flat_reference(setup.c0[None, :]) is not None
    bounded = O[:, fig + 1] if on_reference else O[:, fig]
    value = float(sf.value(z0, xi0))
    bound = max(value, gamma)  # eq. (7)
    lab = controller.layout
    return Result(
        t=T,
        x=X,
        y=O[:, :p],
        eta=O[:, p : p + mabs],
        xi=XI,
        xi_d=C if on_reference else None,
        y_d=O[:, p + mabs : fig] if on_reference else None,
        w=Wp,
        w_ext=W,
        output_error=O[:, fig],
        reference_error=O[:, fig + 1] if on_reference else None,
        tracking_error=O[:, fig + 2] if on_reference else None,
        bound=bound,
        bound_held=bound_held(status, float(np.max(bounded)) if T.size else math.nan, bound),
        status=status,
        message=message,
        t_stop=float(t_stop),
        architecture=controller_name(controller),
        state_names=loop.extended.state_names,
        output_names=tuple(plant.output_names),
        abstracted_outputs=tuple(lab.names[i] for i in lab.abstracted),
        input_names=plant.input_names,
        noise=setup.noise.describe() if setup.noise is not None else "none",
        method=f"compiled ({INTEGRATOR_NAMES[setup.integrator]})",
        bound_initial=value,
        bound_gamma=gamma,
        wall_time=time.perf_counter() - setup.wall0,
        rhs_evaluations=int(nfev),
        controller_states=C,
    )


def _plan_start(controller, t0: float, tf: float, times: np.ndarray, times_key=None) -> tuple[np.ndarray, float]:
    """z(t0) and sup ‖v‖ of a run's plan (both memoized per plan)."""
    z0 = memoize_on(
        controller.linearization,
        ("z0", float(t0)),
        controller.plan,
        lambda: np.asarray(controller.abstract_state(t0), dtype=float),
    )
    return z0, _v_sup(controller, t0, tf, times, times_key)


def _assemble(setup: _Setup, T, S, status, message, t_stop, method_name, nfev, w_ext=None, crossed=False) -> Result:
    """Post-process a run's states at the output times into a :class:`Result`.

    ``crossed``: the last sample is a located crossing of the singular set, where the commands are
    undefined (NaN, as the compiled engine records them).
    """
    controller, loop = setup.controller, setup.loop
    breaks, offsets, dist, noise = setup.breaks, setup.offsets, setup.dist, setup.noise
    x0, t0, tf, times = setup.x0, setup.t0, setup.tf, setup.times
    n, nc = loop.n, int(controller.n_states)
    N = T.size
    S = S.reshape(N, n + nc)
    X, C = S[:, :n], S[:, n:]
    seg = np.clip(np.searchsorted(breaks, T, side="right") - 1, 0, offsets.shape[0] - 1)
    Xm = X + offsets[seg] if N else X
    if w_ext is None:
        w_ext = np.zeros((N, loop.plant.m))
        for k in range(N):
            try:
                w_ext[k] = controller.output(T[k], Xm[k], C[k])
            except SingularityError:
                w_ext[k] = np.nan
        if crossed and N:
            w_ext[-1] = np.nan
    D = np.array([dist(t) for t in T]) if (dist is not None and N) else None
    W = loop.plant_inputs(X, w_ext, D) if N else np.zeros((0, loop.plant.m))
    Y = loop.plant.output(X[:, : loop.plant.n]) if N else np.zeros((0, loop.plant.p))
    common = dict(
        t=T, x=X, y=Y, w=W, w_ext=w_ext, status=status, message=message, t_stop=float(t_stop),
        architecture=controller_name(controller), state_names=loop.extended.state_names,
        output_names=tuple(loop.plant.output_names), input_names=loop.plant.input_names,
        noise=noise.describe() if noise is not None else "none", method=method_name,
        wall_time=time.perf_counter() - setup.wall0, rhs_evaluations=int(nfev), controller_states=C,
    )  # fmt: skip
    if not setup.hierarchy:
        return _assemble_user(controller, T, Y, common)
    lin = controller.linearization
    lay = controller.layout
    XI = lin.T(X) if N else np.zeros((0, lin.n))
    Z, _ = _plan_values(controller, T)
    ETA = Z @ controller.simulation_function.abstraction.H.T
    y_abs = Y[:, list(lay.abstracted)]
    out_err = np.linalg.norm(y_abs - ETA, axis=1)
    sf = controller.simulation_function
    z0, v_sup = _plan_start(controller, t0, tf, times, setup.times_key)
    xi0 = controller.bound_start(x0, setup.c0)
    y_d = controller.flat_reference(C)
    if y_d is not None:  # the bound covers the flat reference system (three-level)
        ref_err = np.linalg.norm(y_d - ETA, axis=1)
        trk_err = np.linalg.norm(y_abs - y_d, axis=1)
        bounded, xi_d = ref_err, C
    else:
        ref_err = trk_err = xi_d = None
        bounded = out_err
    bound = float(sf.bound(z0, xi0, v_sup))
    held = bound_held(status, float(np.max(bounded)) if N else math.nan, bound)
    return Result(
        eta=ETA,
        xi=XI,
        xi_d=xi_d,
        y_d=y_d,
        output_error=out_err,
        reference_error=ref_err,
        tracking_error=trk_err,
        bound=bound,
        bound_held=held,
        abstracted_outputs=tuple(lay.names[i] for i in lay.abstracted),
        bound_initial=float(sf.value(z0, xi0)),
        bound_gamma=float(sf.gamma(v_sup)),
        **common,
    )


def _assemble_user(controller, T, Y, common: dict) -> Result:
    """The :class:`Result` of a controller of the user's own: no bound; its ``reference(t)``, if any, as η."""
    reference = getattr(controller, "reference", None)
    eta = err = None
    outputs: tuple[str, ...] = ()
    if callable(reference):
        eta = np.array([np.asarray(reference(t), dtype=float).ravel() for t in T]).reshape(T.size, -1)
        if eta.shape[1] != Y.shape[1]:
            raise ValueError(
                f"{type(controller).__name__}.reference(t) returned {eta.shape[1]} values; the plant has "
                f"{Y.shape[1]} outputs {list(common['output_names'])}: return one reference per output"
            )
        err = np.linalg.norm(Y - eta, axis=1)
        outputs = tuple(common["output_names"])
    return Result(
        eta=eta,
        xi=None,
        xi_d=None,
        y_d=None,
        output_error=err,
        reference_error=None,
        tracking_error=None,
        bound=math.nan,
        bound_held=False,
        abstracted_outputs=outputs,
        **common,
    )
