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

import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np

from .controllers import Hierarchy, ThreeLevelController, TwoLevelController
from .engine import DEFAULT_INTEGRATOR, SUPPORTED, check_integrator, split_at_plan_end
from .errors import SingularityError
from .noise import noise_schedule
from .sim.compiled_backend import prepared, row_bytes, simulate_compiled, try_compiled
from .sim.plant_loop import PlantLoop, design_plant
from .sim.protocol import check_controller
from .sim.result import Result
from .sim.run_inputs import (
    check_hierarchy_inputs,
    check_start_state,
    finite_numbers,
    output_times,
    real_vector,
    stretch,
    time_span,
    times_key,
)
from .sim.scipy_backend import ControllerRaised, run_scipy
from .sim.setup import RunSetup, refuse_singular_start, start_check
from .status import MEMORY_LIMIT, Status, check_solver_options, check_step_budget
from .systems import ControlAffineSystem

__all__ = ["Status", "Result", "simulate", "PlantLoop"]


def _with_robust(robust, plant, controller, x0, t_span, kw: dict) -> Result:
    """:func:`simulate` with ``robust=``: the certificate (given, or computed over a region), the run on an output
    grid fine enough for its check, and the check attached to the result."""
    from collections.abc import Mapping

    from .robust import MismatchBound, Region, mismatch_bound

    if kw["noise_on_compensator"] and kw["noise"] is not None:
        raise ValueError("the robust bound assumes exact compensator states; drop noise_on_compensator")
    if isinstance(robust, MismatchBound):
        if robust.controller is not controller:
            raise ValueError(
                "robust= holds a MismatchBound computed for another controller; compute it for this one with "
                "hierflat.robust.mismatch_bound(controller, plant, region)"
            )
        mb = robust
        _within_assumptions(mb, kw["noise"], kw["disturbance"], controller.linearization.system.n)
    elif isinstance(robust, (Region, Mapping)):
        d = kw["disturbance"]
        if callable(d):
            raise ValueError(
                "robust= with a region cannot bound a disturbance given as a function of time: compute the "
                "certificate with mismatch_bound(..., disturbance=<a bound on |d_j|>) and pass it as robust="
            )
        dbar = None if d is None else np.abs(np.asarray(d, dtype=float))
        mb = mismatch_bound(controller, plant, robust, noise=kw["noise"], disturbance=dbar)
    else:
        raise TypeError(
            f"robust must be a hierflat.robust.MismatchBound, a Region or a mapping {{state: (lower, upper)}}, "
            f"got {type(robust).__name__}"
        )
    from .sim.run_inputs import default_output_count, time_span

    rb = mb.bound(x0, t_span)
    t0, tf = time_span(t_span)
    need = int(math.ceil((tf - t0) / rb.max_step)) + 1
    if kw["t_eval"] is None:  # the default grid, made fine enough to check the region between samples
        kw["t_eval"] = max(default_output_count(t0, tf), need)
    elif isinstance(kw["t_eval"], (int, np.integer)) and not isinstance(kw["t_eval"], bool) and kw["t_eval"] < need:
        raise ValueError(
            f"t_eval={kw['t_eval']} is too coarse to check that the state stays in the region between output "
            f"times (the loop's fastest time scale asks for {need} or more); give t_eval={need} or leave it out"
        )
    res = simulate(plant, controller, x0, t_span, **kw)
    return dataclasses.replace(res, robust=rb.check(res))


def _within_assumptions(mb, noise, disturbance, n: int) -> None:
    """Refuse a run whose noise or constant disturbance is larger than the certificate ``mb`` assumed."""
    if noise is not None:
        own = noise.bound(n)
        if own is None:
            raise ValueError(f"the run's noise ({noise.describe()}) has no bound, so no robust bound covers it")
        assumed = np.zeros(n) if mb.noise is None else mb.noise.eps[:n]
        if np.any(np.broadcast_to(np.asarray(own, dtype=float), (n,)) > assumed * (1 + 1e-12)):
            raise ValueError(
                f"the run's noise ({noise.describe()}) is larger than the certificate assumed (|n_i| <= "
                f"{np.array2string(assumed, precision=4)}): compute it with mismatch_bound(..., noise=<the run's "
                "bound>) or give robust= a region"
            )
    if disturbance is not None and not callable(disturbance):
        d = np.abs(np.asarray(disturbance, dtype=float))
        assumed = np.zeros(d.size) if mb.disturbance is None else mb.disturbance.dbar
        if np.any(d > assumed * (1 + 1e-12)):
            raise ValueError(
                f"the run's disturbance {np.array2string(d, precision=4)} is larger than the certificate assumed "
                f"(|d_j| <= {np.array2string(assumed, precision=4)}): compute it with mismatch_bound(..., "
                "disturbance=<the run's bound>) or give robust= a region"
            )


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
        raise ValueError(f"disturbance must be {finite_numbers(m)} (one per plant input) or a callable t -> array")
    return lambda t: d


def _check_user_inputs(plant, controller, x0, t_span, divergence_limit: float):
    """Start state and horizon of a run with a controller of the user's own (on the plant's own states)."""
    t0, tf = time_span(t_span)
    x0 = real_vector(x0, "x0")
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
    robust=None,
) -> Result:
    """Run ``controller`` on ``plant`` from ``x0`` over ``t_span``.

    Parameters
    ----------
    plant : ControlAffineSystem
        The true plant (may differ from the design model, with the same states
        and inputs).  The design's prolongation is put in front of it.
    controller : TwoLevelController, ThreeLevelController or a controller of your own
        Anything that follows the controller protocol (:mod:`hierflat.sim.protocol`);
        a controller of your own runs on the scipy backend, on the plant's own states.
    x0 : array_like
        Initial extended state, 1-D: plant states, then compensator states (14
        components for the prolonged quadrotor).
    t_span : (t0, tf)
        Must lie inside the plan's interval.
    t_eval : int or array, optional
        Output times as a 1-D array, or their count as an integer (>= 2, spread
        evenly over ``t_span``); default: 100 per unit time, at least 101.  A float is refused.
    method : str
        ``"auto"`` (default): the compiled engine (generated kernels and a
        Tsitouras 5(4) integrator (see ``integrator``) compiled with numba, see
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
        Added to the plant's inputs.  For a design found with an input transformation
        (``controller.linearization.input_transform``) these are the transformed inputs w̃, as are the
        result's ``w`` and ``input_names``: the model's own inputs are ``w = α(x) + β(x) w̃``.
    divergence_limit : float
        A run whose state leaves ``|x| < divergence_limit`` (or becomes
        non-finite) stops with status ``diverged``; ``0 < divergence_limit <=
        1e150``, and x0 must lie inside it.  The run stops at the end of the
        first integration step that ends outside (the time is not located
        between steps, as a singular crossing is), so two methods, with their
        own steps, stop up to a step apart.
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
    robust : MismatchBound, Region or mapping, optional
        Check the run against a certified bound on the true plant (:mod:`hierflat.robust`) and report it
        as the result's ``robust`` (and in its ``summary()``).  A region (``{state: (lower, upper)}``)
        computes the certificate here, with the noise's own bound and a constant disturbance's size;
        a :class:`~hierflat.robust.MismatchBound` is used as given (compute it with ``noise=`` and
        ``disturbance=`` for a run that has them).  Without ``t_eval`` the output grid is made fine enough
        to check the region between samples.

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
    if robust is not None:
        return _with_robust(
            robust, plant, controller, x0, t_span,
            dict(t_eval=t_eval, method=method, rtol=rtol, atol=atol, noise=noise,
                 noise_on_compensator=noise_on_compensator, disturbance=disturbance,
                 divergence_limit=divergence_limit, max_step=max_step, memory_limit=memory_limit,
                 integrator=integrator),
        )  # fmt: skip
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
    chosen, integrator = integrator, DEFAULT_INTEGRATOR if integrator is None else integrator.lower()
    hierarchy = isinstance(controller, Hierarchy)
    given = plant
    if hierarchy:  # a design found with an input transformation drives the plant through it
        plant = design_plant(plant, controller.linearization)
    if plant is not given:
        return _with_model_inputs(
            simulate(plant, controller, x0, t_span, t_eval=t_eval, noise=noise,
                     noise_on_compensator=noise_on_compensator, disturbance=disturbance, method=method,
                     integrator=chosen, rtol=rtol, atol=atol, max_step=max_step,
                     divergence_limit=divergence_limit, memory_limit=memory_limit),
            controller.linearization, given,
        )  # fmt: skip
    if chosen is not None and not hierarchy:
        raise ValueError(
            f"integrator={integrator!r} chooses the compiled engine's pair, which runs the two hierarchies; a "
            f"controller of your own ({type(controller).__name__}) runs on scipy: choose its method instead "
            f"(method='RK45', 'DOP853', 'Radau', ...)"
        )
    if hierarchy and noise is None and disturbance is None and method in ("auto", "compiled"):
        prep = prepared(controller, plant, t_span, t_eval, opts, integrator, memory_limit)
        if prep is not None:  # the common case: all but the start state prepared once per controller and options
            x0 = check_start_state(controller.linearization, x0, opts.divergence_limit)
            c0 = np.asarray(controller.initial_state(x0), dtype=float).reshape(int(controller.n_states))
            setup = RunSetup(plant, prep.loop, controller, True, x0, c0, prep.t0, prep.tf, prep.times, prep.breaks,
                           prep.offsets, None, None, None, *opts, wall0, prep.times_key, integrator)  # fmt: skip
            return simulate_compiled(setup, prep)
    if method == "compiled" and not hierarchy:
        raise ValueError(
            f"the compiled engine does not support a controller of the user's own ({type(controller).__name__}); "
            f"use method='auto' or a scipy method such as 'RK45' (the compiled engine handles {SUPPORTED})"
        )
    if hierarchy:
        x0, t0, tf = check_hierarchy_inputs(controller, x0, t_span, opts.divergence_limit)
        loop = PlantLoop.build(plant, controller.linearization)
    else:
        loop = PlantLoop.plain(plant)
        x0, t0, tf = _check_user_inputs(plant, controller, x0, t_span, opts.divergence_limit)
        check_controller(controller, n_measured=plant.n, n_commands=plant.m, t0=t0, x0=x0)
    times = output_times(t_eval, t0, tf, row_bytes(loop, controller), memory_limit)
    mask = np.ones(loop.n, dtype=bool)
    if not noise_on_compensator:
        mask[plant.n :] = False
    breaks, offsets = noise_schedule(noise, loop.n, t0, tf, mask, memory_limit=memory_limit)
    if hierarchy:
        breaks, offsets = split_at_plan_end(breaks, offsets, controller.plan)
    check_step_budget(float(np.max(np.diff(breaks))), opts.max_step, stretch(breaks))
    dist = _disturbance_fn(disturbance, plant.m)

    xm0 = x0 + offsets[0]
    try:
        c0 = np.asarray(controller.initial_state(xm0), dtype=float).reshape(int(controller.n_states))
    except SingularityError as exc:
        refuse_singular_start(exc)
    setup = RunSetup(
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
        times_key(t_eval, times),
        integrator,
        bool(noise_on_compensator),
    )
    if method in ("auto", "compiled") and hierarchy:
        result = try_compiled(setup, method)
        if result is not None:
            return result
        method = "RK45"
    start_check(controller, t0, xm0, c0)
    try:
        return run_scipy(setup, method)
    except ControllerRaised as exc:  # a bug or a wrong value in the user's controller: its own error
        raise exc.original from None


def _with_model_inputs(result: Result, lin, plant) -> Result:
    """``result`` of a transformed design with the model's own inputs ``w = α(x) + β(x) w̃`` (``plant``'s)."""
    idx = [result.state_names.index(str(s)) for s in lin.original_system.states]
    w = lin.model_inputs(result.x[:, idx], result.w)
    return dataclasses.replace(result, model_inputs=w, model_input_names=tuple(plant.input_names))


def _check_method(method) -> None:
    if method in ("auto", "compiled"):
        return
    from scipy.integrate import OdeSolver
    from scipy.integrate._ivp.ivp import METHODS

    if (isinstance(method, str) and method in METHODS) or (isinstance(method, type) and issubclass(method, OdeSolver)):
        return
    names = ["auto", "compiled", *sorted(METHODS)]
    raise ValueError(f"method must be one of {names} or a scipy OdeSolver class, got {method!r}")
