"""Many runs of one model in one compiled, parallel call.

:func:`simulate_batch` runs them, :class:`RunSpec` describes one, :class:`BatchResult` holds their figures.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..controllers import ThreeLevelController, TwoLevelController
from ..errors import SingularityError
from ..simfunction import bound_of
from ..status import ENGINE_CODES, MEMORY_LIMIT, Status, bound_held, check_memory
from .kernels import (
    DEFAULT_INTEGRATOR,
    INTEGRATOR_NAMES,
    S_LASTOUT,
    S_LASTTRK,
    S_MAXOUT,
    S_MAXREF,
    S_MAXTRK,
    S_NSING,
    S_PEAKS,
    S_TLAST,
    STATS_INFO,
    SUPPORTED,
    check_integrator,
    kernels_for,
    split_at_plan_end,
    unsupported_reason,
)
from .plant_loop import design_plant
from .run_inputs import check_hierarchy_inputs, finite_numbers, output_times, stop_message, stretch, v_sup

__all__ = ["RunSpec", "BatchResult", "simulate_batch"]


@dataclass(frozen=True, eq=False)
class RunSpec:
    """One run of a batch: a controller, a start state and what disturbs it.

    Parameters
    ----------
    controller : TwoLevelController or ThreeLevelController
        All runs of a batch must share one model structure (the same design
        linearization, plant and abstracted outputs); gains, λ, plan and
        architecture may differ.
    x0 : array_like
        Extended start state (plant states, then compensator states).
    noise : ConstantBias, UniformNoise, GaussianNoise or None
    disturbance : array (m,) or None
        Constant input disturbance.

    Examples
    --------
    >>> runs = [RunSpec(ctl, x0, noise=ConstantBias(a)) for a in (0.0, 0.1)]   # doctest: +SKIP
    """

    controller: object
    x0: object
    noise: object = None
    disturbance: object = None


def _ro(a):
    arr = np.array(a)
    arr.setflags(write=False)
    return arr.view()  # (a view of a read-only owner: its flag cannot be set back)


@dataclass(frozen=True, eq=False)
class BatchResult:
    """Outcome of :func:`simulate_batch`: one entry per run, in the order given.

    The figures of merit are those of :class:`~hierflat.simulation.Result`,
    evaluated inside the compiled kernel at the same output times (default
    100 per unit time, at least 101): ``max_output_error[i]`` equals
    ``simulate(...).max_output_error`` of run ``i``, and so on.  Arrays are
    read-only; NaN where a quantity does not apply (three-level errors of a
    two-level run) or where a run stopped before its first output.

    Attributes
    ----------
    status : tuple of Status
    message : tuple of str
    t_stop : (R,) ndarray
        Time the integration reached.
    t_final : (R,) ndarray
        The last output time reached (``Result.t[-1]``).
    x_final : (R, n) ndarray
        Extended plant state at ``t_final`` (``Result.x[-1]``).
    xi_d_final : (R, n_abs) ndarray
        ξ_d at ``t_final`` (three-level; NaN otherwise).
    max_output_error, final_output_error : (R,) ndarray
        ‖y − η‖ over the abstracted outputs.
    max_reference_error, max_tracking_error, final_tracking_error : (R,) ndarray
        Three-level: ‖y_d − η‖ and ‖y − y_d‖.
    bound : (R,) ndarray
        Bound (7) of each run, as computed by :func:`~hierflat.simulation.simulate`.
    bound_held : (R,) bool ndarray
        As ``Result.bound_held`` (the one rule, :func:`hierflat.status.bound_held`):
        True only for a run that finished (status ``ok``) with the bounded error
        below the bound at every output time.
    peak_inputs : (R, m) ndarray
        max |w_j| of the inputs reaching the plant, over the output times.
    peak_states : (R, n) ndarray
        max |x_i| of the extended plant state, over the output times.
    singular_outputs : (R,) ndarray of int
        Output times at which the input map was singular (commands NaN there).
    rhs_evaluations : (R,) ndarray of int
    architecture : tuple of str
    state_names, input_names : tuple of str
    method : str
    wall_time : float
        Seconds for the whole call (preparation included).
    integration_time : float
        Seconds of the threads that prepare (noise schedule, start state,
        bound) and integrate the runs; ``wall_time`` adds the checks and the
        kernels' loading before, and the statuses and messages after.
    bound_initial, bound_gamma : (R,) ndarray
        The two terms of bound (7): V(z0, ξ0) and γ(‖v‖∞) (as in ``Result``).
    """

    status: tuple
    message: tuple
    t_stop: np.ndarray
    t_final: np.ndarray
    x_final: np.ndarray
    xi_d_final: np.ndarray
    max_output_error: np.ndarray
    final_output_error: np.ndarray
    max_reference_error: np.ndarray
    max_tracking_error: np.ndarray
    final_tracking_error: np.ndarray
    bound: np.ndarray
    bound_held: np.ndarray
    peak_inputs: np.ndarray
    peak_states: np.ndarray
    singular_outputs: np.ndarray
    rhs_evaluations: np.ndarray
    architecture: tuple
    state_names: tuple
    input_names: tuple
    method: str
    wall_time: float = 0.0
    integration_time: float = 0.0
    bound_initial: np.ndarray | None = None
    bound_gamma: np.ndarray | None = None

    def __post_init__(self):
        for k in ("t_stop", "t_final", "x_final", "xi_d_final", "max_output_error", "final_output_error",
                  "max_reference_error", "max_tracking_error", "final_tracking_error", "bound", "bound_held",
                  "peak_inputs", "peak_states", "singular_outputs", "rhs_evaluations"):  # fmt: skip
            object.__setattr__(self, k, _ro(getattr(self, k)))
        for k in ("bound_initial", "bound_gamma"):
            v = getattr(self, k)
            object.__setattr__(self, k, _ro(np.full(len(self.status), np.nan) if v is None else np.asarray(v, float)))

    def __setstate__(self, state: dict) -> None:
        # (unpickled arrays are writeable: made read-only again, as __init__ makes them)
        self.__dict__.update(state)
        self.__post_init__()

    def __len__(self) -> int:
        return len(self.status)

    @property
    def ok(self) -> np.ndarray:
        """True for the runs that reached the end of t_span."""
        return np.array([s is Status.OK for s in self.status], dtype=bool)

    def to_pandas(self):
        """A ``pandas.DataFrame`` with one row per run."""
        import pandas as pd

        cols = {
            "status": [s.value for s in self.status],
            "message": list(self.message),
            "architecture": list(self.architecture),
            "t_stop": self.t_stop,
            "max_output_error": self.max_output_error,
            "final_output_error": self.final_output_error,
            "max_reference_error": self.max_reference_error,
            "max_tracking_error": self.max_tracking_error,
            "bound": self.bound,
            "bound_held": self.bound_held,
            "bound_initial": self.bound_initial,
            "bound_gamma": self.bound_gamma,
            "rhs_evaluations": self.rhs_evaluations,
        }
        for j, nm in enumerate(self.input_names):
            cols[f"peak_{nm}"] = self.peak_inputs[:, j]
        for i, nm in enumerate(self.state_names):
            cols[f"peak_abs_{nm}"] = self.peak_states[:, i]
        return pd.DataFrame(cols)


def _output_times(t_eval, t0: float, tf: float, memory_limit: float | None = None) -> np.ndarray:
    return output_times(t_eval, t0, tf, 8.0, memory_limit)


def simulate_batch(
    plant,
    runs: Sequence[RunSpec],
    t_span: tuple[float, float],
    *,
    t_eval=None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    noise_on_compensator: bool = False,
    divergence_limit: float = 1e6,
    max_step: float | None = math.inf,
    threads: int | None = None,
    chunk_size: int | None = None,
    memory_limit: float = MEMORY_LIMIT,
    integrator: str | None = DEFAULT_INTEGRATOR,
) -> BatchResult:
    """Integrate many runs of one model structure with the compiled loop, in parallel threads.

    Every run is integrated by the same compiled Runge–Kutta pair (``integrator``) as
    :func:`~hierflat.simulation.simulate` (method ``"compiled"``), so run
    ``i`` gives the numbers ``simulate(plant, runs[i].controller, runs[i].x0,
    t_span, noise=..., ...)`` gives, without the trajectories: errors, bound
    (7), peaks and status are evaluated inside the kernel at the output times.

    Parameters
    ----------
    plant : ControlAffineSystem
        The true plant, shared by all runs.
    runs : sequence of RunSpec
        The runs; their controllers must share one design linearization and
        layout (see :func:`structure_key`).  Gains, λ, plan, architecture,
        start state, noise and disturbance may differ.
    t_span : (t0, tf)
    t_eval : int or array, optional
        Output times at which errors and peaks are evaluated (as for
        :func:`~hierflat.simulation.simulate`; default 100 per unit time, at least 101).
    rtol, atol, noise_on_compensator, divergence_limit, max_step
        As for :func:`~hierflat.simulation.simulate` (checked the same way,
        :func:`hierflat.status.check_solver_options`).
    threads : int, optional
        Number of threads running the compiled loop, the GIL released (default:
        one per CPU this process may use).  Ctrl-C stops them after the runs they are on.
    integrator : str
        The Runge–Kutta pair, one of :data:`COMPILED_INTEGRATORS` (as for
        :func:`~hierflat.simulation.simulate`).
    chunk_size : int, optional
        Runs a thread takes at a time (default 1: runs are handed out one by
        one, so threads finish together however the runs' lengths differ).
    memory_limit : float
        Bytes the noise schedules held at once may take: one per thread, the
        largest ones counted (default :data:`hierflat.status.MEMORY_LIMIT`,
        2 GiB); more is refused with the number needed, before any run starts.

    Returns
    -------
    BatchResult
        Statuses as for :func:`~hierflat.simulation.simulate`:
        :class:`hierflat.status.Status`.  A run that starts on the singular set
        of the design's input map is its row with status ``singular`` at t0
        (where :func:`~hierflat.simulation.simulate` raises
        :class:`~hierflat.errors.SingularityError`): one bad start never costs
        the other runs.

    Raises
    ------
    ValueError
        Runs of different structures, a scenario the compiled engine does not
        support (see :data:`SUPPORTED`), bad dimensions, bad solver options, or
        noise schedules above ``memory_limit``.

    Examples
    --------
    >>> from hierflat.noise import ConstantBias
    >>> runs = [RunSpec(ctl, x0, noise=ConstantBias(a)) for a in np.linspace(0, 0.5, 100)]  # doctest: +SKIP
    >>> out = simulate_batch(plant, runs, (0.0, 20.0))                                       # doctest: +SKIP
    >>> out.max_output_error.shape                                                             # doctest: +SKIP
    (100,)
    """
    wall0 = time.perf_counter()
    from ..noise import NoiseModel, noise_schedule, schedule_bytes
    from ..status import SolverOptions, check_solver_options, check_step_budget

    runs = list(runs)
    if not runs:
        raise ValueError("runs is empty; give at least one RunSpec")
    for i, r in enumerate(runs):
        if not isinstance(r, RunSpec):
            raise TypeError(
                f"runs[{i}] must be a RunSpec(controller, x0, noise=None, disturbance=None), got {type(r).__name__}"
            )
    opts = check_solver_options(rtol, atol, max_step, divergence_limit)
    for name, value in (("threads", threads), ("chunk_size", chunk_size)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1):
            raise ValueError(f"{name} must be a positive integer or None (the default), got {value!r}")
    integrator = DEFAULT_INTEGRATOR if integrator is None else integrator
    for r in runs:
        if not isinstance(r.controller, (TwoLevelController, ThreeLevelController)):
            check_hierarchy_inputs(r.controller, r.x0, t_span)  # (says where a controller of your own runs)
    first = runs[0].controller
    lin = first.linearization
    plant = design_plant(plant, lin)  # (a design with an input transformation drives the plant through it)
    x0s, t0, tf = [], None, None
    skey = None
    keys: dict[int, tuple] = {}

    def model_key(ctl) -> tuple:
        # designs may differ in their parameters' values (their kernels are shared), not in their equations;
        # computed once per design (the equations' text is not cheap)
        lin = ctl.linearization
        hit = keys.get(id(lin))
        if hit is None:
            ext = lin.extended_system
            hit = (tuple(ext.state_names), tuple(ext.input_names), str(ext.rhs), str(ext.outputs),
                   tuple(sorted(map(str, ext.params))), ctl.simulation_function.abstraction.p)  # fmt: skip
            keys[id(lin)] = hit
        return hit

    for i, r in enumerate(runs):
        try:
            x0, t0, tf = check_hierarchy_inputs(r.controller, r.x0, t_span, opts.divergence_limit)
        except ValueError as exc:
            raise ValueError(f"runs[{i}]: {exc}") from None
        x0s.append(x0)
        reason = unsupported_reason(r.controller, r.disturbance, tf)
        if reason is not None:
            raise ValueError(f"runs[{i}]: the compiled engine does not support {reason} (it handles {SUPPORTED})")
        key = model_key(r.controller)
        skey = key if skey is None else skey
        if key != skey:
            raise ValueError(
                f"runs[{i}] has a different model structure (design linearization, plant or abstraction) from "
                f"runs[0]; split the runs into batches of one model (hierflat.sweeps does)"
            )
    # runs whose laws differ in structure (architecture, zero patterns) run on their own kernels
    check_integrator(integrator)
    kern_of = [kernels_for(r.controller, plant, integrator) for r in runs]
    lay = kern_of[0].sizes
    n = lin.n
    times = _output_times(t_eval, t0, tf, memory_limit)
    R = len(runs)
    nthreads = max(1, min(R, threads if threads is not None else _cores()))
    # each run's noise schedule is made by the thread that integrates it, and dropped after: at most one
    # per thread is held at once
    held = sorted((schedule_bytes(r.noise, n, t0, tf) for r in runs), reverse=True)[:nthreads]
    check_memory(
        sum(held),
        f"the noise schedules of {len(held)} runs over [{t0:g}, {tf:g}] (one per thread, held at once)",
        "lower the noise rate, shorten t_span, or pass fewer threads (smaller batches help only below the "
        "number of threads)",
        memory_limit,
    )
    mask = np.ones(n, dtype=bool)
    if not noise_on_compensator:
        mask[plant.n :] = False

    # per controller: parameters, z0, sup ||v|| (shared by the runs of one controller)
    per_ctl: dict[int, tuple] = {}

    def ctl_info(ctl, kern):
        hit = per_ctl.get(id(ctl))
        if hit is None:
            prm = kern.parameters(ctl, None)
            v_inf = v_sup(ctl, t0, tf, times)
            gamma = float(ctl.simulation_function.gamma(v_inf))
            hit = (ctl, prm, np.asarray(ctl.abstract_state(t0), dtype=float), gamma)
            per_ctl[id(ctl)] = hit
        return hit

    nabs = max(k.sizes.nabs for k in kern_of)
    NS = np.empty(R, dtype=np.int64)
    bounds = np.empty(R)
    b_init = np.empty(R)
    b_gamma = np.empty(R)
    arch = []
    on_reference = [False] * R  # runs whose bound (7) covers a flat reference system (y_d), not the plant's output
    status = [None] * R
    message = [""] * R
    prms = []
    for i, r in enumerate(runs):
        ctl = r.controller
        arch.append(ctl.architecture)
        _, prm, _, _ = ctl_info(ctl, kern_of[i])
        if not (r.noise is None or isinstance(r.noise, NoiseModel)):  # (checked before any run starts)
            raise TypeError(
                f"runs[{i}]: noise must be None or a noise model of hierflat.noise (ConstantBias, UniformNoise, "
                f"GaussianNoise, or a registered NoiseModel subclass), got {type(r.noise).__name__}"
            )
        if r.disturbance is not None:
            prm = prm.copy()
            try:
                d = np.asarray(r.disturbance, dtype=float).ravel()
            except (TypeError, ValueError):  # (not numbers)
                d = None
            if d is None or d.shape != (lay.m,) or not np.all(np.isfinite(d)):
                raise ValueError(f"runs[{i}]: disturbance must be {finite_numbers(lay.m)} (one per plant input)")
            own = kern_of[i].sizes  # (each structure has its own parameter layout)
            prm[own.prm["DIST"] : own.prm["DIST"] + own.m] = d
        prms.append(prm)

    def prepare(i: int):
        # run i's noise schedule, start state and bound (7); called by the thread that integrates it
        r = runs[i]
        ctl = r.controller
        _, _, z0, gamma = per_ctl[id(ctl)]
        try:
            breaks, offsets = noise_schedule(r.noise, n, t0, tf, mask, memory_limit=memory_limit)
        except Exception as exc:  # (a noise model of the user's may raise anything)
            raise _in_run(exc, i) from None
        breaks, offsets = split_at_plan_end(breaks, offsets, ctl.plan)
        try:
            check_step_budget(float(np.max(np.diff(breaks))), opts.max_step, stretch(breaks))
        except ValueError as exc:
            raise ValueError(f"runs[{i}]: {exc}") from None
        x0 = x0s[i]
        sf = ctl.simulation_function
        try:
            c0 = np.asarray(ctl.initial_state(x0 + offsets[0]), dtype=float)
            xi0 = ctl.bound_start(x0, c0)
        except SingularityError:  # (T undefined at the start, a pole of the model): the run's row says singular
            b_init[i], b_gamma[i], bounds[i] = math.nan, gamma, math.nan
            NS[i] = n
            CODE[i], TSTOP[i] = 1, t0  # (stopped at the start on the singular set, as the kernel says it)
            return None
        y0 = np.concatenate([x0, c0])
        on_reference[i] = ctl.flat_reference(c0[None, :]) is not None
        value = float(sf.value(z0, xi0))
        b_init[i], b_gamma[i], bounds[i] = value, gamma, bound_of(value, gamma)
        NS[i] = y0.size
        return y0, breaks, offsets

    nsmax = n + nabs
    nst = lay.nstats
    CODE = np.zeros(R, dtype=np.int64)
    TSTOP = np.zeros(R)
    NOUT = np.zeros(R, dtype=np.int64)
    NFEV = np.zeros(R, dtype=np.int64)
    ST = np.zeros((R, nst))
    XL = np.full((R, nsmax), np.nan)
    ti = time.perf_counter()
    chunk = 1 if chunk_size is None else int(chunk_size)
    _integrate_runs(kern_of, prepare, prms, np.ascontiguousarray(times, dtype=float), opts,
                    CODE, TSTOP, NOUT, NFEV, ST, XL, nthreads, chunk)  # fmt: skip
    t_int = time.perf_counter() - ti

    m = lay.m
    none = NOUT == 0
    three_mask = np.array(on_reference, dtype=bool)
    nan = np.nan
    max_out = np.where(none, nan, ST[:, S_MAXOUT])
    fin_out = np.where(none, nan, ST[:, S_LASTOUT])
    max_ref = np.where(none | ~three_mask, nan, ST[:, S_MAXREF])
    max_trk = np.where(none | ~three_mask, nan, ST[:, S_MAXTRK])
    fin_trk = np.where(none | ~three_mask, nan, ST[:, S_LASTTRK])
    bounded = np.where(three_mask, ST[:, S_MAXREF], ST[:, S_MAXOUT])
    peak_w = np.where(none[:, None], nan, ST[:, S_PEAKS : S_PEAKS + m])
    peak_x = np.where(none[:, None], nan, ST[:, S_PEAKS + m : S_PEAKS + m + n])
    ext = _names(plant, lin)
    so = SolverOptions(*opts)
    for i in range(R):
        code = int(CODE[i])
        status[i] = ENGINE_CODES[code][0]
        if code:
            message[i] = stop_message(
                code,
                float(TSTOP[i]),
                index=int(ST[i, STATS_INFO]),
                value=float(ST[i, STATS_INFO + 1]),
                aux=float(ST[i, STATS_INFO + 2]),
                names=ext[0],
                opts=so,
                condition=runs[i].controller.linearization.singular_condition,
                t0=t0,
            )
    held = bound_held(status, np.where(none, nan, bounded), bounds)
    xi_d = np.full((R, nabs), nan)
    if np.any(three_mask):
        xi_d[three_mask] = XL[three_mask, n : n + nabs]
    xi_d[none] = nan
    x_fin = XL[:, :n].copy()
    x_fin[none] = nan
    return BatchResult(
        status=tuple(status),
        message=tuple(message),
        t_stop=TSTOP,
        t_final=np.where(none, nan, ST[:, S_TLAST]),
        x_final=x_fin,
        xi_d_final=xi_d,
        max_output_error=max_out,
        final_output_error=fin_out,
        max_reference_error=max_ref,
        max_tracking_error=max_trk,
        final_tracking_error=fin_trk,
        bound=bounds,
        bound_held=held,
        peak_inputs=peak_w,
        peak_states=peak_x,
        singular_outputs=ST[:, S_NSING].astype(np.int64),
        rhs_evaluations=NFEV,
        architecture=tuple(arch),
        state_names=ext[0],
        input_names=ext[1],
        method=f"compiled ({INTEGRATOR_NAMES[integrator.lower()]}, batch)",
        wall_time=time.perf_counter() - wall0,
        integration_time=t_int,
        bound_initial=b_init,
        bound_gamma=b_gamma,
    )


def _in_run(exc: BaseException, i: int) -> BaseException:
    """``exc`` with ``runs[i]`` in its message: a copy of its type where that can be built, else itself with a note."""
    try:
        out = type(exc)(f"runs[{i}]: {exc}")
    except Exception:  # an exception class whose constructor takes other arguments
        out = None
    if out is None or str(out) != f"runs[{i}]: {exc}":
        if hasattr(exc, "add_note"):
            exc.add_note(f"(raised for runs[{i}])")
        return exc
    return out


def _cores() -> int:
    """The CPUs this process may run on (its affinity where the platform tells it, else the machine's)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _integrate_runs(kern_of, prepare, prms, times, opts, CODE, TSTOP, NOUT, NFEV, ST, XL, nthreads, chunk):
    """Prepare (``prepare(i)``: start, breaks, offsets) and integrate each run, ``nthreads`` threads at a time.

    A thread takes ``chunk`` runs at a time from a shared counter, prepares each
    (Python, holding the GIL) and runs its kernels' ``_run`` (GIL released), so
    one thread's preparation overlaps the others' integration.  The results go
    to row ``i`` of the output arrays.  An exception (a run's bad input) or
    KeyboardInterrupt stops the threads after their current runs and is raised
    again.
    """
    import itertools
    import threading
    from concurrent.futures import ThreadPoolExecutor

    R = len(kern_of)
    stop = threading.Event()
    claim = itertools.count(0, chunk)  # (next() of a count is atomic)

    def run(i: int) -> None:
        ready = prepare(i)
        if ready is None:  # a start on the singular set, found before integrating (its row is written)
            return
        y0, br, off = ready
        c, tr, no, nf = kern_of[i].run(prms[i], y0, br, off, times, opts.rtol, opts.atol, opts.max_step,
                                       opts.divergence_limit, ST[i], XL[i])  # fmt: skip
        CODE[i], TSTOP[i], NOUT[i], NFEV[i] = c, tr, no, nf

    def worker() -> None:
        try:
            while not stop.is_set():
                a = next(claim)
                if a >= R:
                    return
                for i in range(a, min(a + chunk, R)):
                    if stop.is_set():
                        return
                    run(i)
        except BaseException:
            stop.set()
            raise

    if nthreads == 1:
        worker()
        return
    with ThreadPoolExecutor(nthreads, thread_name_prefix="hierflat-batch") as pool:
        futures = [pool.submit(worker) for _ in range(nthreads)]
        try:
            for f in futures:
                f.result()
        except BaseException:
            stop.set()
            raise


def _names(plant, lin) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(extended state names, plant input names) of a structure (memoized with the kernels)."""
    key = ("names", plant.fingerprint)
    hit = lin._engine_memo.get(key)
    if hit is None:
        hit = (tuple(plant.state_names) + tuple(lin.compensator_states), tuple(plant.input_names))
        lin._engine_memo[key] = hit
    return hit
