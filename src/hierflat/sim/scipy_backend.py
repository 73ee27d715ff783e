"""The scipy backend of :func:`hierflat.simulate`: the closed loop of the controller protocol on ``solve_ivp``'s
steppers, with the same statuses, singular-set crossings and domain retries as the compiled engine."""

from __future__ import annotations

import math
import time

import numpy as np

from ..errors import SingularityError
from ..status import ENGINE_CODES, MAX_STEPS, SolverOptions, bound_held
from .protocol import controller_name
from .result import Result
from .run_inputs import plan_start, plan_values
from .setup import RunSetup, describe_disturbance, describe_noise, near_singular_note, run_stop_message

__all__ = ["run_scipy", "locate_crossing", "ControllerRaised", "user_call"]


class ControllerRaised(Exception):
    """What a controller of the user's own raised (or returned wrongly) inside a run; ``original`` is re-raised.

    It passes through the run loop, which turns only the plant's and the design's arithmetic
    failures into statuses, so that a bug in the user's controller is never reported as a diverged run.
    """

    def __init__(self, original: BaseException):
        super().__init__(str(original))
        self.original = original


def user_call(controller, t: float, xm: np.ndarray, c: np.ndarray, n_commands: int) -> tuple[np.ndarray, np.ndarray]:
    """``output`` and ``derivative`` of a controller of the user's own, checked (shape, real, finite)."""
    name = type(controller).__name__
    try:
        w = controller.output(t, xm, c)
        dc = controller.derivative(t, xm, c)
        w = _checked(w, (n_commands,), f"{name}.output(t, x_measured, c)", t, "one command per plant input")
        dc = _checked(dc, c.shape, f"{name}.derivative(t, x_measured, c)", t, "the rate of each controller state")
    except Exception as exc:
        if not isinstance(exc, ControllerRaised):
            exc.add_note(f"(raised by the controller {name} at t = {t:.6g}; the run stops there)")
            raise ControllerRaised(exc) from exc
        raise
    return w, dc


def _checked(value, shape, what: str, t: float, fix: str) -> np.ndarray:
    arr = np.asarray(value)
    if np.iscomplexobj(arr):
        raise ControllerRaised(TypeError(f"{what} returned complex values {arr} at t = {t:.6g}; return real numbers"))
    try:
        arr = arr.astype(float)
    except (TypeError, ValueError):
        raise ControllerRaised(
            TypeError(f"{what} returned {arr!r} at t = {t:.6g}, not numbers; return {fix}")
        ) from None
    if arr.shape != shape:
        raise ControllerRaised(
            ValueError(f"{what} returned shape {arr.shape} at t = {t:.6g}, expected {shape}; return {fix}")
        )
    if not np.all(np.isfinite(arr)):
        raise ControllerRaised(
            ValueError(
                f"{what} returned non-finite values {arr} at t = {t:.6g}; a controller must return finite numbers"
            )
        )
    return arr


def run_scipy(setup: RunSetup, method) -> Result:
    """Integrate one run with a scipy ``OdeSolver`` (``method``: a name of ``solve_ivp`` or a class)."""
    controller, loop, dist = setup.controller, setup.loop, setup.dist
    breaks, offsets, times = setup.breaks, setup.offsets, setup.times
    t0, hierarchy, x0, c0 = setup.t0, setup.hierarchy, setup.x0, setup.c0
    opts = SolverOptions(setup.rtol, setup.atol, setup.max_step, setup.divergence_limit)
    state0 = np.concatenate([x0, c0])
    counter = [0]
    current = {"off": offsets[0]}

    n_loop = loop.n

    def rhs(t, s):
        counter[0] += 1
        x = s[:n_loop]
        c = s[n_loop:]
        xm = x + current["off"]
        if not hierarchy:  # a controller of the user's own: checked at every call, its errors are its own
            w_ext, cdot = user_call(controller, t, xm, c, n_commands)
        try:
            if hierarchy:
                w_ext = controller.output(t, xm, c)
                cdot = controller.derivative(t, xm, c)
            d = dist(t) if dist is not None else None
            xdot = loop.derivative(x, w_ext, d)
            out = np.concatenate([xdot, cdot]) if cdot.size else xdot
        except (TypeError, ValueError) as exc:
            if not no_real_value(exc):
                raise
            raise OutsideDomain(t, np.array(s, dtype=float), f"{type(exc).__name__}: {exc}") from exc
        if np.iscomplexobj(out) and np.any(np.imag(out) != 0):
            raise OutsideDomain(t, np.array(s, dtype=float), "a complex derivative")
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
        guard_kernel = controller.linearization.kernels["guard"]  # (the singular set's factors, each on its own)

        def guards_at(y, off) -> np.ndarray:
            return np.atleast_1d(np.asarray(guard_kernel(y[: loop.n] + off), dtype=float))
    else:  # a controller of the user's own has no singular set that hierflat knows of

        def guards_at(y, off) -> np.ndarray:
            return np.ones(1)

    def changed(before: np.ndarray, after: np.ndarray) -> int:
        """The first guard whose sign differs between two points, or -1 (two factors that cross zero together
        leave their product's sign unchanged: each is followed on its own)."""
        hit = np.flatnonzero(before * after < 0.0)
        return int(hit[0]) if hit.size else -1

    n_commands = loop.plant.m

    def keep(t, y):
        out_t.append(float(t))
        out_s.append(np.array(y, dtype=float))

    undefined = ""  # why the closed loop could not be evaluated (an arithmetic error in the model)
    outside = None  # an OutsideDomain: the model had no real value at a stage of a step
    det_prev = np.zeros(1)
    s = state0
    ti = 0  # next output time index
    for seg in range(len(breaks) - 1):
        ta, tb = breaks[seg], breaks[seg + 1]
        off = offsets[seg]
        current["off"] = off
        while ti < times.size and times[ti] <= ta + 1e-14 * max(1.0, abs(ta)) and (not out_t or times[ti] > out_t[-1]):
            keep(times[ti], s)
            ti += 1
        det_seg = guards_at(s, off)
        if det_prev.size == det_seg.size and changed(det_prev, det_seg) >= 0:
            # the measured state jumped across the singular set at this noise sample instant
            if not out_t or out_t[-1] < ta:
                keep(ta, s)
            code, t_stop = 4, ta
            break
        det_prev = det_seg
        try:
            solver = solver_cls(rhs, ta, s, tb, rtol=opts.rtol, atol=opts.atol, max_step=opts.max_step)
        except OutsideDomain as exc:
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
            except OutsideDomain as exc:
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
                    except OutsideDomain:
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
            det_now = guards_at(y, off) if bad.size == 0 else None
            k = changed(det_prev, det_now) if det_now is not None and det_prev.size == det_now.size else -1
            cross = k >= 0
            t_end = solver.t
            dense = None
            if cross:  # locate the crossing on the dense output; the run ends there
                dense = solver.dense_output()
                g = lambda tt, d=dense, o=off, k=k: guards_at(d(tt), o)[k]  # noqa: E731
                t_end = locate_crossing(g, t_prev, solver.t, float(det_prev[k]), float(det_now[k]))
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
    message = run_stop_message(setup, code, t_stop, *info)
    if code:
        message = near_singular_note(setup, code, message, state0, s)  # (s: the state where it stopped)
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
    return assemble(setup, T, S, ENGINE_CODES[code][0], message, t_stop, method_name, counter[0], crossed=code == 4)


class OutsideDomain(Exception):
    """The plant or controller had no real value at a stage of a step (state outside the model's domain)."""

    def __init__(self, t: float, state: np.ndarray, cause: str):
        super().__init__(cause)
        self.t, self.state, self.cause = float(t), state, cause


def no_real_value(exc: BaseException) -> bool:
    """Whether ``exc`` says that a model expression had no real value (complex result or math domain error)."""
    text = str(exc).lower()
    return "complex" in text or "math domain" in text


def locate_crossing(g, a: float, b: float, ga: float, gb: float) -> float:
    """Where ``g`` (the crossing guard along a step's dense output) changes sign in ``[a, b]`` (``ga``, ``gb``
    of opposite signs).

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


def assemble(setup: RunSetup, T, S, status, message, t_stop, method_name, nfev, w_ext=None, crossed=False) -> Result:
    """Post-process a run's states at the output times into a :class:`Result`.

    ``crossed``: the last sample is a located crossing of the singular set, where the commands are
    undefined (NaN, as the compiled engine records them).
    """
    controller, loop = setup.controller, setup.loop
    breaks, offsets, dist = setup.breaks, setup.offsets, setup.dist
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
        units=dict(loop.extended.units),
        output_names=tuple(loop.plant.output_names), input_names=loop.plant.input_names,
        command_names=tuple(loop.extended.input_names),
        noise=describe_noise(setup), method=method_name,
        disturbance=describe_disturbance(setup.disturbance),
        wall_time=time.perf_counter() - setup.wall0, rhs_evaluations=int(nfev), controller_states=C,
    )  # fmt: skip
    if not setup.hierarchy:
        return assemble_user(controller, T, Y, common)
    lin = controller.linearization
    lay = controller.layout
    XI = lin.T(X) if N else np.zeros((0, lin.n))
    Z, _ = plan_values(controller, T)
    ETA = Z @ controller.simulation_function.abstraction.H.T
    y_abs = Y[:, list(lay.abstracted)]
    out_err = np.linalg.norm(y_abs - ETA, axis=1)
    sf = controller.simulation_function
    z0, v_sup = plan_start(controller, t0, tf, times, setup.times_key)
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


def assemble_user(controller, T, Y, common: dict) -> Result:
    """The :class:`Result` of a controller of the user's own: no bound; its ``reference(t)``, if any, as η."""
    reference = getattr(controller, "reference", None)
    if reference is not None and not callable(reference):
        raise TypeError(
            f"{type(controller).__name__}.reference is {type(reference).__name__}, not a method; define "
            f"reference(t) returning the plant outputs the controller follows, or leave it out"
        )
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
