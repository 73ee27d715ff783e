"""Closed-loop simulation of a hierarchy on a plant, with the bound (7) checked.

:func:`simulate` runs a :class:`~hierflat.controllers.TwoLevelController` or
:class:`~hierflat.controllers.ThreeLevelController` against a plant (a
:class:`~hierflat.systems.ControlAffineSystem`, possibly a different model from
the design one), prolonged exactly as the design was.  It returns a frozen
:class:`Result` with the trajectories, the bound of eq. (7), whether it held,
and a status (``ok``, ``diverged``, ``singular``) that keeps the partial
trajectory when a run fails.
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .controllers import ThreeLevelController, TwoLevelController
from .errors import ModelError, SingularityError
from .linearization import prolong as prolong_system
from .noise import noise_schedule
from .systems import ControlAffineSystem

__all__ = ["Status", "Result", "simulate", "PlantLoop"]


class Status(str, enum.Enum):
    """How a run ended."""

    OK = "ok"
    DIVERGED = "diverged"
    SINGULAR = "singular"

    def __str__(self) -> str:
        return self.value


def _ro(a):
    if a is None:
        return None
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
    eta : (N, p) ndarray
        The abstract output η = Hz(t) of the plan.
    xi : (N, n) ndarray
        ξ = T(x) of the true state, with the design model's T.
    xi_d : (N, n_abs) ndarray or None
        The flat reference state (three-level only).
    y_d : (N, p) ndarray or None
        The flat reference output y_d = Cξ_d (three-level only).
    w : (N, m) ndarray
        The inputs that reached the plant (after the prolongation's integrators,
        disturbances included).
    w_ext : (N, m) ndarray
        The controller's commands, inputs of the extended system.
    output_error : (N,) ndarray
        ‖y − η‖ over the abstracted outputs (Euclidean norm, as in eq. 7).
    reference_error : (N,) ndarray or None
        Three-level: ‖y_d − η‖, the quantity bound (7) covers.
    tracking_error : (N,) ndarray or None
        Three-level: ‖y − y_d‖, the tracking loop's error on the true plant.
    bound : float
        max{V(z0, ξ0), γ(‖v‖∞)} of eq. (7), with ξ0 = T(x0) (two-level) or
        ξ_d(t0) (three-level) and ‖v‖∞ over the plan on the run's interval.
    bound_held : bool
        Whether the bounded quantity (output_error for two-level, reference_error
        for three-level) stayed below ``bound`` at every output time.
    status : Status
    message : str
        Why the run stopped early, with the time and the condition.
    t_stop : float
        Time the integration reached.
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
    wall_time: float = field(compare=False, default=0.0)
    rhs_evaluations: int = field(compare=False, default=0)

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
        ):
            object.__setattr__(self, k, _ro(getattr(self, k)))

    @property
    def ok(self) -> bool:
        """True when the run reached the end of t_span."""
        return self.status is Status.OK

    @property
    def max_output_error(self) -> float:
        return float(np.max(self.output_error)) if self.output_error.size else math.nan

    @property
    def final_output_error(self) -> float:
        return float(self.output_error[-1]) if self.output_error.size else math.nan

    @property
    def max_tracking_error(self) -> float | None:
        if self.tracking_error is None:
            return None
        return float(np.max(self.tracking_error))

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
        for i, nm in enumerate(self.abstracted_outputs):
            cols[f"eta_{nm}"] = self.eta[:, i]
        for i, nm in enumerate(self.input_names):
            cols[f"w_{nm}"] = self.w[:, i]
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

    def summary(self) -> str:
        """One paragraph: status, bound, errors."""
        parts = [
            f"{self.architecture} run: {self.status.value} at t = {self.t_stop:g}",
            f"bound (7) = {self.bound:.4g}, held: {self.bound_held}",
            f"max ||y - eta|| = {self.max_output_error:.4g}, final = {self.final_output_error:.4g}",
        ]
        if self.tracking_error is not None:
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
    three: bool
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


def _output_times(t_eval, t0: float, tf: float) -> np.ndarray:
    if t_eval is None:
        return np.linspace(t0, tf, int(round((tf - t0) * 100)) + 1 if tf - t0 <= 1000 else 100001)
    if isinstance(t_eval, (int, np.integer)):
        if t_eval < 2:
            raise ValueError("t_eval as a count must be at least 2")
        return np.linspace(t0, tf, int(t_eval))
    te = np.asarray(t_eval, dtype=float).ravel()
    if te.size == 0 or np.any(np.diff(te) < 0) or te[0] < t0 - 1e-12 or te[-1] > tf + 1e-12:
        raise ValueError(f"t_eval must be increasing times inside t_span = ({t0}, {tf})")
    return te


def _check_inputs(controller, x0, t_span):
    if not isinstance(controller, (TwoLevelController, ThreeLevelController)):
        raise TypeError(
            f"controller must be a TwoLevelController or ThreeLevelController, got {type(controller).__name__}"
        )
    try:
        t0, tf = (float(v) for v in t_span)
    except (TypeError, ValueError):
        raise ValueError(f"t_span must be a pair (t0, tf), got {t_span!r}") from None
    if not (math.isfinite(t0) and math.isfinite(tf) and tf > t0):
        raise ValueError(f"t_span must be finite with tf > t0, got {t_span!r}")
    plan = controller.plan
    eps = 1e-9 * max(1.0, abs(tf))
    covers = plan.covers((t0, tf)) if hasattr(plan, "covers") else (plan.t0 <= t0 + eps and plan.tf >= tf - eps)
    if not covers:
        raise ValueError(
            f"the plan covers [{plan.t0:g}, {plan.tf:g}] but t_span is [{t0:g}, {tf:g}]; plan over the "
            f"whole run or shorten t_span"
        )
    lin = controller.linearization
    x0 = np.asarray(x0, dtype=float).ravel()
    if x0.size != lin.n:
        extra = ""
        if lin.compensator_states:
            extra = (
                f" the design prolongs {dict(lin.prolongation)}, so x0 holds the {lin.system.n} plant states "
                f"then the compensator states {list(lin.compensator_states)} (like the paper's 14-component x(t0))."
            )
        raise ValueError(f"x0 has {x0.size} components; expected {lin.n}.{extra}")
    if not np.all(np.isfinite(x0)):
        raise ValueError("x0 has non-finite entries")
    return x0, t0, tf


def _plan_values(controller, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """z(t) and v(t) of the abstract system at the times ``ts`` (vectorized when the plan allows)."""
    plan = controller.plan
    ab = controller.simulation_function.abstraction
    N = ts.size
    try:
        Z = np.asarray(plan.z(ts), dtype=float).reshape(N, ab.p)
        Zd = np.asarray(plan.v(ts), dtype=float).reshape(N, ab.p)
    except (TypeError, ValueError):
        Z = np.array([np.asarray(plan.z(t), dtype=float) for t in ts]).reshape(N, ab.p)
        Zd = np.array([np.asarray(plan.v(t), dtype=float) for t in ts]).reshape(N, ab.p)
    V = (Zd - Z @ np.asarray(ab.F).T) @ np.linalg.pinv(ab.G).T
    return Z, V


def _v_sup(controller, t0: float, tf: float, times: np.ndarray) -> float:
    """sup ‖v(t)‖ over the run, evaluated on a fine grid and the output times (memoized per plan)."""
    import hashlib

    from .engine import _memo

    def compute() -> float:
        grid = np.union1d(np.linspace(t0, tf, 2001), times)
        _, V = _plan_values(controller, grid)
        return float(np.max(np.linalg.norm(V, axis=-1)))

    digest = hashlib.blake2b(np.ascontiguousarray(times, dtype=float).tobytes(), digest_size=16).hexdigest()
    ab = controller.simulation_function.abstraction
    key = ("v_sup", float(t0), float(tf), digest, id(ab))
    return _memo(controller.linearization, key, controller.plan, compute)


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
    max_step: float = math.inf,
) -> Result:
    """Run ``controller`` on ``plant`` from ``x0`` over ``t_span``.

    Parameters
    ----------
    plant : ControlAffineSystem
        The true plant (may differ from the design model, with the same states
        and inputs).  The design's prolongation is put in front of it.
    controller : TwoLevelController or ThreeLevelController
    x0 : array_like
        Initial extended state: plant states, then compensator states (14
        components for the prolonged quadrotor).
    t_span : (t0, tf)
        Must lie inside the plan's interval.
    t_eval : int or array, optional
        Output times (default: 100 per unit time) or their count.
    method : str
        ``"auto"`` (default): the compiled engine (generated kernels and a
        Dormand–Prince 5(4) integrator compiled with numba, see
        :mod:`hierflat.engine`) when the scenario allows it, else scipy's RK45.
        ``"compiled"`` insists on the compiled engine; a scipy ``solve_ivp``
        method name (``"RK45"``, ``"DOP853"``, ``"LSODA"``, ...) runs the
        reference Python loop with that solver.
    rtol, atol : float
        Integration tolerances.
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
        non-finite) stops with status ``diverged``.
    max_step : float
        Largest integration step.

    Returns
    -------
    Result

    Raises
    ------
    ValueError
        Wrong dimensions, a plan that does not cover ``t_span``, bad options.
    SingularityError
        If the start state is on the singular set of the design's b(x).
    """
    wall0 = time.perf_counter()
    x0, t0, tf = _check_inputs(controller, x0, t_span)
    lin = controller.linearization
    loop = PlantLoop.build(plant, lin)
    three = isinstance(controller, ThreeLevelController)
    times = _output_times(t_eval, t0, tf)
    mask = np.ones(loop.n, dtype=bool)
    if not noise_on_compensator:
        mask[plant.n :] = False
    breaks, offsets = noise_schedule(noise, loop.n, t0, tf, mask)
    dist = _disturbance_fn(disturbance, plant.m)
    if not (divergence_limit > 0):
        raise ValueError("divergence_limit must be positive")

    xm0 = x0 + offsets[0]
    try:
        c0 = controller.initial_state(xm0)
        w0 = controller(t0, xm0, c0) if three else controller(t0, xm0)
    except SingularityError as exc:
        raise SingularityError(
            f"the start state is on the singular set of the design's input map: {exc}",
            condition=exc.condition,
            value=exc.value,
        ) from None
    del w0
    state0 = np.concatenate([x0, c0])
    setup = _Setup(
        plant,
        loop,
        controller,
        three,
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
        float(rtol),
        float(atol),
        float(max_step),
        float(divergence_limit),
        wall0,
    )
    counter = [0]
    current = {"off": offsets[0]}

    def rhs(t, s):
        counter[0] += 1
        x = s[: loop.n]
        xm = x + current["off"]
        if three:
            c = s[loop.n :]
            w_ext = controller(t, xm, c)
            cdot = controller.reference_derivative(t, c)
        else:
            w_ext = controller(t, xm)
        d = dist(t) if dist is not None else None
        xdot = loop.derivative(x, w_ext, d)
        return np.concatenate([xdot, cdot]) if three else xdot

    from scipy.integrate import OdeSolver
    from scipy.integrate._ivp.ivp import METHODS

    names = ["auto", "compiled", *sorted(METHODS)]
    if not (isinstance(method, str) and method in names) and not (
        isinstance(method, type) and issubclass(method, OdeSolver)
    ):
        raise ValueError(f"method must be one of {names} or a scipy OdeSolver class, got {method!r}")
    if method in ("auto", "compiled"):
        from .engine import unsupported_reason

        reason = unsupported_reason(controller, disturbance, tf)
        if reason is None:
            try:
                return _simulate_compiled(setup)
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
                    stacklevel=2,
                )
                reason = "kernels that numba could not compile"
        if method == "compiled":
            raise ValueError(
                f"the compiled engine does not support {reason}; use method='auto' or a scipy method "
                f"such as 'RK45' (the compiled engine handles {_supported()})"
            )
        method = "RK45"
    solver_cls = METHODS[method] if isinstance(method, str) else method

    out_t, out_s = [], []
    status, message, t_stop = Status.OK, "", t0
    det_kernel = lin.kernels["input"]
    det_prev = [float(det_kernel(xm0)[0])]
    s = state0
    ti = 0  # next output time index
    for seg in range(len(breaks) - 1):
        ta, tb = breaks[seg], breaks[seg + 1]
        current["off"] = offsets[seg]
        solver = solver_cls(rhs, ta, s, tb, rtol=rtol, atol=atol, max_step=max_step)
        while ti < times.size and times[ti] <= ta + 1e-14 * max(1.0, abs(ta)) and (not out_t or times[ti] > out_t[-1]):
            out_t.append(times[ti])
            out_s.append(np.array(s))
            ti += 1
        failed = False
        while solver.status == "running":
            t_prev = solver.t
            try:
                msg = solver.step()
            except SingularityError as exc:
                status, failed = Status.SINGULAR, True
                message = f"singular at t = {solver.t:.6g}: {exc}"
                break
            if solver.status == "failed":
                status, failed = Status.DIVERGED, True
                message = f"integrator failed at t = {solver.t:.6g}: {msg}"
                break
            y = solver.y
            if not np.all(np.isfinite(y)) or np.max(np.abs(y[: loop.n])) > divergence_limit:
                status, failed = Status.DIVERGED, True
                message = (
                    f"diverged at t = {solver.t:.6g}: the state left |x| < {divergence_limit:g}"
                    if np.all(np.isfinite(y))
                    else f"diverged at t = {solver.t:.6g}: non-finite state"
                )
                break
            det_now = float(det_kernel(solver.y[: loop.n] + current["off"])[0])
            if det_prev[0] * det_now < 0.0:
                status, failed = Status.SINGULAR, True
                message = (
                    f"singular at t = {solver.t:.6g}: the trajectory crossed the singular set "
                    f"(det D changed sign within the last step; singular where {lin.singular_condition})"
                )
            det_prev[0] = det_now
            dense = None
            while ti < times.size and times[ti] <= solver.t:
                if times[ti] >= t_prev:
                    if dense is None:
                        dense = solver.dense_output()
                    out_t.append(times[ti])
                    out_s.append(dense(times[ti]))
                ti += 1
            if failed:
                break
        t_stop = solver.t
        s = solver.y
        if failed:
            break

    T = np.array(out_t)
    S = np.array(out_s).reshape(len(out_t), -1)
    method_name = method if isinstance(method, str) else method.__name__
    return _assemble(setup, T, S, status, message, t_stop, method_name, counter[0])


def _supported() -> str:
    from .engine import SUPPORTED

    return SUPPORTED


_ENGINE_STATUS = {
    0: (Status.OK, ""),
    1: (Status.SINGULAR, "the decoupling matrix became singular"),
    2: (Status.DIVERGED, "the state diverged"),
    3: (Status.DIVERGED, "the step size fell below machine precision"),
    4: (Status.SINGULAR, "the trajectory crossed the singular set (det D changed sign within the last step)"),
}


def _simulate_compiled(setup: _Setup) -> Result:
    from .engine import kernels_for, run_single

    controller, plant, disturbance = setup.controller, setup.plant, setup.disturbance
    divergence_limit = setup.divergence_limit
    lin = controller.linearization
    kern = kernels_for(controller, plant)
    dconst = None if disturbance is None else np.asarray(disturbance, dtype=float)
    prm = kern.parameters(controller, dconst)
    y0 = np.concatenate([setup.x0, setup.c0])
    code, t_stop, nfev, T, S, W, _, _ = run_single(
        kern,
        prm,
        y0,
        setup.breaks,
        setup.offsets,
        setup.times,
        setup.rtol,
        setup.atol,
        setup.max_step,
        divergence_limit,
    )
    status, what = _ENGINE_STATUS[code]
    message = "" if status is Status.OK else f"{status.value} at t = {t_stop:.6g}: {what}"
    if status is Status.SINGULAR:
        message += f" (singular where {lin.singular_condition})"
    if code == 2:
        message += f" (non-finite, or |x| beyond divergence_limit = {divergence_limit:g})"
    return _assemble(setup, T, S, status, message, t_stop, "compiled (Dormand-Prince 5(4))", nfev, w_ext=W)


def _assemble(setup: _Setup, T, S, status, message, t_stop, method_name, nfev, w_ext=None) -> Result:
    """Post-process a run's states at the output times into a :class:`Result`."""
    controller, loop, three = setup.controller, setup.loop, setup.three
    breaks, offsets, dist, noise = setup.breaks, setup.offsets, setup.dist, setup.noise
    x0, t0, tf, times = setup.x0, setup.t0, setup.tf, setup.times
    lin = controller.linearization
    lay = controller.layout
    X = S[:, : loop.n] if S.size else np.zeros((0, loop.n))
    C = S[:, loop.n :] if three and S.size else None
    N = T.size
    seg = np.clip(np.searchsorted(breaks, T, side="right") - 1, 0, offsets.shape[0] - 1)
    Xm = X + offsets[seg] if N else X
    if w_ext is None:
        w_ext = np.zeros((N, lin.m))
        for k in range(N):
            try:
                w_ext[k] = controller(T[k], Xm[k], C[k]) if three else controller(T[k], Xm[k])
            except SingularityError:
                w_ext[k] = np.nan
    D = np.array([dist(t) for t in T]) if (dist is not None and N) else None
    W = loop.plant_inputs(X, w_ext, D) if N else np.zeros((0, loop.plant.m))
    Y = loop.plant.output(X[:, : loop.plant.n]) if N else np.zeros((0, loop.plant.p))
    XI = lin.T(X) if N else np.zeros((0, lin.n))
    Z, _ = _plan_values(controller, T)
    H = controller.simulation_function.abstraction.H
    ETA = Z @ H.T
    y_abs = Y[:, list(lay.abstracted)]
    out_err = np.linalg.norm(y_abs - ETA, axis=1)
    sf = controller.simulation_function
    v_sup = _v_sup(controller, t0, tf, times)
    abs_idx = lay.abstract_xi
    z0 = controller.abstract_state(t0)
    if three:
        xi0 = controller.initial_state(x0 + offsets[0]) if C is None or not N else C[0]
        rs = controller.reference_system
        y_d = C @ rs.C.T
        ref_err = np.linalg.norm(y_d - ETA, axis=1)
        trk_err = np.linalg.norm(y_abs - y_d, axis=1)
        bounded = ref_err
    else:
        xi0 = lin.T(x0)[abs_idx]
        ref_err = trk_err = y_d = None
        bounded = out_err
    bound = float(sf.bound(z0, xi0, v_sup))
    held = bool(N > 0 and np.all(bounded <= bound * (1 + 1e-6) + 1e-9))
    return Result(
        t=T,
        x=X,
        y=Y,
        eta=ETA,
        xi=XI,
        xi_d=C,
        y_d=y_d,
        w=W,
        w_ext=w_ext,
        output_error=out_err,
        reference_error=ref_err,
        tracking_error=trk_err,
        bound=bound,
        bound_held=held,
        status=status,
        message=message,
        t_stop=float(t_stop),
        architecture="three-level" if three else "two-level",
        state_names=loop.extended.state_names,
        output_names=tuple(loop.plant.output_names),
        abstracted_outputs=tuple(lay.names[i] for i in lay.abstracted),
        input_names=loop.plant.input_names,
        noise=noise.describe() if noise is not None else "none",
        method=method_name,
        wall_time=time.perf_counter() - setup.wall0,
        rhs_evaluations=int(nfev),
    )
