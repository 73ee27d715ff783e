"""The compiled backend of :func:`hierflat.simulate`: one run on the generated kernels, its Result as views."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from .._frozen import FrozenMap
from ..errors import SingularityError
from ..noise import noise_schedule
from ..simfunction import bound_of
from ..status import ENGINE_CODES, bound_held, check_step_budget
from .kernels import (
    INTEGRATOR_NAMES,
    STATS_INFO,
    SUPPORTED,
    kernels_for,
    run_single,
    split_at_plan_end,
    stopped_state,
    unsupported_reason,
)
from .memo import memoize_on
from .native import jit_choice
from .plant_loop import PlantLoop
from .protocol import controller_name
from .result import Result
from .run_inputs import check_hierarchy_inputs, output_times, plan_start, stretch, time_span, times_key
from .setup import RunSetup, describe_disturbance, describe_noise, near_singular_note, run_stop_message, start_check

__all__ = ["Prepared", "prepared", "result_labels", "simulate_compiled", "try_compiled", "row_bytes"]


def row_bytes(loop, controller) -> float:
    """About how many bytes a run's results take per output time (trajectories and work arrays)."""
    n, m, p = loop.n, loop.plant.m, loop.plant.p
    lay = getattr(controller, "layout", None)
    mabs = len(lay.abstracted) if lay is not None else p
    ns = n + int(controller.n_states)
    return 8.0 * (3 * ns + 2 * n + 2 * p + 4 * m + 4 * mabs + 8)


def try_compiled(setup: RunSetup, method: str) -> Result | None:
    """The run on the compiled engine, or None (after a warning) where it cannot run it."""
    controller = setup.controller
    reason = unsupported_reason(controller, setup.disturbance, setup.tf)
    if reason is None:
        try:
            return simulate_compiled(setup)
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

        from ..errors import FallbackWarning

        warnings.warn(
            f"this run uses scipy's RK45 reference loop, about 100 times slower than the compiled engine, which "
            f"does not support {reason} (it handles {SUPPORTED}); pass method='RK45' to choose it knowingly",
            FallbackWarning,
            stacklevel=3,
        )
    return None


@dataclass(frozen=True, eq=False)
class Prepared:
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
    labels: MappingProxyType  # the Result's fields that depend on the structure only (result_labels)


def prepared(controller, plant, t_span, t_eval, opts, integrator: str, memory_limit) -> Prepared | None:
    """The run's preparation, memoized per controller and options (None: the compiled engine cannot run it).

    Only for an evenly spaced output grid (``t_eval`` None or a count): an array of times is the user's
    and may change between calls.  Everything is checked exactly as on the first call.
    """
    if not (t_eval is None or (isinstance(t_eval, (int, np.integer)) and not isinstance(t_eval, (bool, np.bool_)))):
        return None
    try:
        span = time_span(t_span)
    except ValueError:  # (the checked path names the problem)
        return None
    key = ("prepared", plant.fingerprint, span, t_eval, opts, integrator, memory_limit, jit_choice())

    def make():
        t0, tf = span
        lin = controller.linearization
        check_hierarchy_inputs(controller, np.zeros(lin.n), span)  # (horizon and plan; the start state is per run)
        if unsupported_reason(controller, None, tf) is not None:
            return None
        loop = PlantLoop.build(plant, lin)
        times = output_times(t_eval, t0, tf, row_bytes(loop, controller), memory_limit)
        breaks, offsets = noise_schedule(None, loop.n, t0, tf, np.zeros(loop.n, dtype=bool), memory_limit=memory_limit)
        breaks, offsets = split_at_plan_end(breaks, offsets, controller.plan)
        check_step_budget(float(np.max(np.diff(breaks))), opts.max_step, stretch(breaks))
        try:
            kern = kernels_for(controller, plant, integrator)
        except Exception as exc:  # numba could not compile: the general path warns and falls back
            if type(exc).__module__.startswith("numba"):
                return None
            raise
        tkey = times_key(t_eval, times)
        z0, v_sup = plan_start(controller, t0, tf, times, tkey)
        gamma = float(controller.simulation_function.gamma(v_sup))
        prm = kern.parameters(controller)
        labels = result_labels(loop, controller, integrator)
        return Prepared(loop, t0, tf, times, tkey, breaks, offsets, kern, prm, z0, v_sup, gamma, labels)

    return memoize_on(controller.linearization, key, controller, make)


def simulate_compiled(setup: RunSetup, prep: Prepared | None = None) -> Result:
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
        start_check(controller, setup.t0, setup.x0 + setup.offsets[0], setup.c0)
    info = (int(st[STATS_INFO]), float(st[STATS_INFO + 1]), float(st[STATS_INFO + 2]))
    message = run_stop_message(setup, code, t_stop, *info)
    status = ENGINE_CODES[code][0]
    loop, lay = setup.loop, kern.sizes
    n, p, mabs = loop.n, plant.p, lay.mabs
    X, C = S[:, :n], S[:, n:]
    if code:
        message = near_singular_note(setup, code, message, y0, stopped_state(st, lay))
    Wp = loop.plant_inputs(X, W, dconst)  # the prolongation's integrator states where it has them, else commands
    Wp.setflags(write=False)
    Wp = Wp.view()  # (read-only for good: a view's flag cannot be set back while its owner is read-only)
    fig = p + 2 * mabs  # the observation vector: y, eta, y_d, then the three figures (see hierflat.engine)
    sf = controller.simulation_function
    if prep is not None:
        z0, gamma, labels = prep.z0, prep.gamma, prep.labels
    else:
        z0, v_sup = plan_start(controller, setup.t0, setup.tf, setup.times, setup.times_key)
        gamma = float(sf.gamma(v_sup))
        labels = result_labels(loop, controller, setup.integrator)
    xi0 = controller.bound_start(setup.x0, setup.c0)
    on_reference = controller.n_states > 0 and controller.flat_reference(setup.c0[None, :]) is not None
    bounded = O[:, fig + 1] if on_reference else O[:, fig]
    value = float(sf.value(z0, xi0))
    bound = bound_of(value, gamma)
    return Result._of_engine(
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
        bound_held=bound_held(status, float(bounded.max()) if T.size else math.nan, bound),
        status=status,
        message=message,
        t_stop=float(t_stop),
        noise=describe_noise(setup),
        disturbance=describe_disturbance(setup.disturbance),
        bound_initial=value,
        bound_gamma=gamma,
        wall_time=time.perf_counter() - setup.wall0,
        rhs_evaluations=int(nfev),
        controller_states=C,
        **labels,
    )


def result_labels(loop: PlantLoop, controller, integrator: str) -> MappingProxyType:
    """The fields of a compiled run's :class:`Result` that depend on the structure only (names, units, method)."""
    plant, lab = loop.plant, controller.layout
    return MappingProxyType(
        dict(
            architecture=controller_name(controller),
            state_names=loop.extended.state_names,
            output_names=tuple(plant.output_names),
            abstracted_outputs=tuple(lab.names[i] for i in lab.abstracted),
            input_names=plant.input_names,
            command_names=tuple(loop.extended.input_names),
            method=f"compiled ({INTEGRATOR_NAMES[integrator]})",
            units=FrozenMap(loop.extended.units),
        )
    )
