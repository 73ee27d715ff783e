"""Software in the loop: the exported C controller ticking at a fixed rate against the plant integrated in Python.

At each tick ``t_k = t0 + k/rate`` the C controller's ``NAME_step`` reads the
plant's state, returns the plant's inputs ``w`` (held until the next tick:
sample and hold) and advances its own state ``c``; the plant is integrated over
the tick by classical Runge–Kutta 4 with ``substeps`` steps.  The run is set
beside the continuous-time closed loop (:func:`hierflat.simulate` on the same
design and start) and reports how far it moved from it, and whether the bound
(7) of the design still held on the sampled run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..planning.plans import values_at
from ..sim.emit_c import RETURN_CODES
from ..sim.run_inputs import time_span
from ..status import Status, bound_held

__all__ = ["SILResult", "software_in_the_loop"]


@dataclass(frozen=True)
class SILResult:
    """A software-in-the-loop run (see the module documentation).  Arrays: time first.

    Attributes
    ----------
    t : (N,) ndarray
        The ticks reached.
    x, w, c : ndarray
        Plant state, the inputs the C controller sent, its state, at each tick.
    bounded_error : (N,) ndarray
        The figure bound (7) covers: ‖y − η‖ (two-level) or ‖y_d − η‖ (three-level, y_d of the C's ξ_d).
    output_error : (N,) ndarray
        ‖y − η‖ of the plant.
    bound : float
        The design's bound (7) for this start (from the continuous-time run).
    bound_held : bool
        The run finished and ``bounded_error`` stayed at or below ``bound``.
    status : Status
    message : str
    rate : float
    continuous : Result
        The continuous-time run at the same ticks.
    output_deviation : float
        Largest ‖y − y_continuous‖ of the abstracted outputs over the ticks.
    error_change : float
        max bounded error of this run minus that of the continuous run.
    y_abstracted : ndarray
        The plant's abstracted outputs at each tick.
    state_deviation : float
        Largest |x_i − x_i,continuous| over the plant's states and the ticks; ``state_deviation_at`` names
        the state, the time and both values (the outputs alone can hide a plant that, say, turned around).
    """

    t: np.ndarray
    x: np.ndarray
    w: np.ndarray
    c: np.ndarray
    bounded_error: np.ndarray
    output_error: np.ndarray
    bound: float
    bound_held: bool
    status: Status
    message: str
    rate: float
    continuous: object
    output_deviation: float
    error_change: float
    y_abstracted: np.ndarray = None
    _abstracted: tuple = ()
    state_deviation: float = math.nan
    state_deviation_at: str = ""

    def summary(self) -> str:
        """One paragraph: the bound, the plant's error, and how far the sampled run moved from continuous time."""
        ct = self.continuous
        three = ct.reference_error is not None
        ct_max = float(np.max(ct.reference_error if three else ct.output_error))
        peak = float(np.max(self.bounded_error)) if self.bounded_error.size else math.nan
        held = "held" if self.bound_held else "did NOT hold"
        covers = " on the reference ‖y_d − η‖ (the three-level bound covers the reference only)" if three else ""
        stop = f" ({self.message})" if self.message else ""
        text = (
            f"C controller at {self.rate:g} Hz (sample and hold), {self.status.value}{stop}: bound (7) "
            f"{self.bound:.4g} "
            f"{held}{covers} (largest bounded error {peak:.4g}; continuous time {ct_max:.4g}, change "
            f"{self.error_change:+.2e})."
        )
        if three:
            own = float(np.max(self.output_error)) if self.output_error.size else math.nan
            text += f" The plant's ‖y − η‖ reached {own:.4g} (continuous time {float(np.max(ct.output_error)):.4g})."
        text += f" The abstracted outputs moved from the continuous-time run by at most {self.output_deviation:.3e}"
        if self.state_deviation_at:
            text += f"; the state by at most {self.state_deviation:.3e} ({self.state_deviation_at})"
        return text + "."

    def plot(self, path=None, *, others=()):
        """The bounded error of this run (and of ``others``, e.g. slower rates) beside the continuous-time run
        and the bound (7), and the outputs' distance from the continuous-time run.  Saved to ``path`` if given.

        Returns
        -------
        matplotlib.figure.Figure
        """
        import matplotlib

        if path is not None:
            matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        ct = self.continuous
        ct_b = ct.reference_error if ct.reference_error is not None else ct.output_error
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
        what = "‖y_d − η‖" if ct.reference_error is not None else "‖y − η‖"
        a1.plot(ct.t, ct_b, color="k", lw=2.2, label="continuous time (Python)")
        for run in (self, *others):
            a1.plot(run.t, run.bounded_error, lw=1.1, ls="--", label=f"C controller at {run.rate:g} Hz")
            rc = run.continuous  # (at the run's own ticks)
            m = min(run.t.size, rc.t.size)
            dev = np.linalg.norm(run.y_abstracted[:m] - np.asarray(rc.y)[:m][:, list(run._abstracted)], axis=1)
            a2.semilogy(run.t[:m], np.maximum(dev, 1e-16), lw=1.1, label=f"{run.rate:g} Hz")
        a1.axhline(self.bound, color="tab:red", lw=1.2, label=f"bound (7) = {self.bound:.3g}")
        a1.set_ylabel(f"{what} (output units)")
        a1.set_title("Software in the loop: the exported C controller, sample and hold")
        a1.legend(loc="upper right", fontsize=8)
        floor = [float(np.median(np.linalg.norm(r.y_abstracted - np.asarray(r.continuous.y)[: r.t.size][:, list(
            r._abstracted)], axis=1))) for r in (self, *others) if r.t.size]  # fmt: skip
        if floor and max(floor) > 0:
            a2.set_ylim(bottom=1e-2 * min(f for f in floor if f > 0) if any(f > 0 for f in floor) else None)
        a2.set_ylabel("‖y − y_continuous‖")
        a2.set_xlabel("t (s)")
        a2.legend(loc="lower right", fontsize=8)
        if path is not None:
            fig.savefig(path, dpi=150)
            plt.close(fig)
        return fig


def _rk4(f, x, w, h: float, steps: int) -> np.ndarray:
    for _ in range(steps):
        k1 = f(x, w)
        k2 = f(x + 0.5 * h * k1, w)
        k3 = f(x + 0.5 * h * k2, w)
        k4 = f(x + h * k3, w)
        x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def software_in_the_loop(export, plant, x0, t_span=None, *, rate: float = 500.0, substeps: int = 4,
                         library=None) -> SILResult:  # fmt: skip
    """Fly ``plant`` with the exported C controller at ``rate`` Hz (see the module documentation).

    Parameters
    ----------
    export : CExport
        What :func:`hierflat.export_c` returned (it knows its controller).
    plant : ControlAffineSystem
        The true plant, with the model's own inputs.
    x0 : array_like
        The extended start state (plant states, then the compensators), as :func:`hierflat.simulate` takes it;
        the C controller reads the plant's part and starts its compensators from its own start values.
    t_span : (float, float), optional
        Default: the plan's [t0, tf].
    rate : float
        Control rate in Hz.
    substeps : int
        Runge–Kutta 4 steps of the plant per tick.
    library : CLibrary, optional
        An already built library of the export.

    Returns
    -------
    SILResult
    """
    from ..simulation import simulate

    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be a positive number of Hz, got {rate!r}")
    if not (isinstance(substeps, int) and substeps >= 1):
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    controller = export.controller
    lib = library if library is not None else export.build()
    code = export.code
    t0, tf = (code.t0, code.tf) if t_span is None else time_span(t_span)
    dt = 1.0 / float(rate)
    nt = int(round((tf - t0) / dt))
    if nt < 1 or not math.isclose(t0 + nt * dt, tf, rel_tol=0, abs_tol=1e-9 * max(1.0, abs(tf))):
        raise ValueError(f"t_span [{t0:g}, {tf:g}] is not a whole number of ticks at {rate:g} Hz")
    x0 = np.asarray(x0, dtype=float).ravel()
    lin = controller.linearization
    n0 = lin.system.n
    times = t0 + dt * np.arange(nt + 1)
    cont = simulate(plant, controller, x0, (t0, tf), t_eval=times, rtol=1e-10, atol=1e-12)
    f = plant.dynamics.scalar_kernel  # (1-d float arrays, as _rk4 passes them)
    x = x0[:n0].copy()
    ci, c = lib.init(x)
    if ci:
        raise ValueError(f"{export.name}_init returned {ci} at the start: {RETURN_CODES.get(ci, '?')}")
    X, W, C, T = [], [], [], []
    status, message = Status.OK, ""
    for k in range(nt + 1):
        t = float(times[k])
        if k == nt:  # the last tick: its output, no step beyond the span
            cw, w = lib.output(t, x, c)
        else:
            cw, w, c_next = lib.step(t, dt, x, c)
        if cw:
            status = {1: Status.SINGULAR, 4: Status.DIVERGED}.get(cw, Status.INTEGRATOR_FAILED)
            message = f"{export.name}_step returned {cw} at t = {t:g}: {RETURN_CODES.get(cw, '?')}"
            break
        T.append(t)
        X.append(x.copy())
        W.append(w)
        C.append(c.copy())
        if k == nt:
            break
        x = _rk4(f, x, w, dt / substeps, substeps)
        c = c_next
        if not np.all(np.isfinite(x)):
            status, message = Status.DIVERGED, f"the plant's state became non-finite after t = {t:g}"
            break
    T, X, W = np.array(T), np.array(X).reshape(-1, n0), np.array(W).reshape(len(T), -1)
    C = np.array(C).reshape(len(T), -1)
    lay = controller.layout
    ab = controller.simulation_function.abstraction
    Y = np.array([plant.output(xx) for xx in X]).reshape(len(T), -1)
    idx = [list(plant.output_names).index(lay.names[i]) for i in lay.abstracted]
    y_abs = Y[:, idx]
    eta = values_at(controller.plan.z, T, ab.p, "plan.z") @ np.asarray(ab.H, dtype=float).T
    out_err = np.linalg.norm(y_abs - eta, axis=1)
    n_prol = lin.n - n0
    if controller.n_states:
        yd = C[:, n_prol:] @ np.asarray(controller.reference_system.C, dtype=float).T
        bounded = np.linalg.norm(yd - eta, axis=1)
        ct_bounded = cont.reference_error
    else:
        bounded, ct_bounded = out_err, cont.output_error
    m = min(len(T), cont.t.size)
    ct_y = np.asarray(cont.y)[:m][:, idx]
    deviation = float(np.max(np.linalg.norm(y_abs[:m] - ct_y, axis=1))) if m else math.nan
    dx = np.abs(X[:m] - np.asarray(cont.x)[:m, :n0]) if m else np.zeros((0, n0))
    dev_at, dev_x = "", math.nan
    if dx.size:
        k_, i_ = np.unravel_index(int(np.argmax(dx)), dx.shape)
        dev_x = float(dx[k_, i_])
        names = tuple(getattr(plant, "state_names", ()))
        nm = names[i_] if i_ < len(names) else f"x[{i_}]"
        dev_at = f"in {nm} at t = {T[k_]:g}: {X[k_, i_]:.4g} against {float(np.asarray(cont.x)[k_, i_]):.4g}"
    peak = float(np.max(bounded)) if bounded.size else math.nan
    change = peak - float(np.max(ct_bounded)) if ct_bounded is not None and ct_bounded.size else math.nan
    if status is Status.OK and len(T) < nt + 1:
        status = Status.INTEGRATOR_FAILED
    return SILResult(
        t=T,
        x=X,
        w=W,
        c=C,
        bounded_error=bounded,
        output_error=out_err,
        bound=float(cont.bound),
        bound_held=bool(bound_held(status, peak, float(cont.bound))),
        status=status,
        message=message,
        rate=float(rate),
        continuous=cont,
        output_deviation=deviation,
        error_change=change,
        y_abstracted=y_abs,
        _abstracted=tuple(idx),
        state_deviation=dev_x,
        state_deviation_at=dev_at,
    )
