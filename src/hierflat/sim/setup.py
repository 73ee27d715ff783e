"""One run's checked inputs (:class:`RunSetup`), shared by the compiled and scipy backends, and what both say
when a run stops or starts on the singular set."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from ..errors import SingularityError
from ..status import SolverOptions
from ..systems import ControlAffineSystem
from .plant_loop import PlantLoop
from .run_inputs import NOT_THE_LOOP, stop_message

__all__ = ["RunSetup", "run_stop_message", "start_check", "refuse_singular_start", "near_singular_note"]


class RunSetup(NamedTuple):
    """Everything one run needs, checked once by :func:`simulate` and shared by both engines.

    (A named tuple: immutable, and made in a sixth of a frozen dataclass's time, which a short run notices.)
    """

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
    noise_on_compensator: bool = False


#: What a result's ``noise`` says when the compensator states were measured with noise too.
ON_COMPENSATOR = "; the compensator states too"


def describe_noise(setup: RunSetup) -> str:
    """A run's measurement noise, as results record it."""
    if setup.noise is None:
        return "none"
    return setup.noise.describe() + (ON_COMPENSATOR if setup.noise_on_compensator else "")


def describe_disturbance(disturbance) -> str:
    """A run's disturbance of the plant's inputs, as results record it."""
    if disturbance is None:
        return "none"
    if callable(disturbance):
        return "a function of time"
    return "constant " + np.array2string(np.asarray(disturbance, dtype=float), precision=6, separator=", ")


def refuse_singular_start(exc: SingularityError):
    raise SingularityError(
        f"the start state is on the singular set of the design's input map: {exc}",
        condition=exc.condition,
        value=exc.value,
    ) from None


def start_check(controller, t0: float, xm0: np.ndarray, c0: np.ndarray) -> None:
    """The controller's command at the start, to refuse a start on the singular set before integrating."""
    try:
        controller.output(t0, xm0, c0)
    except SingularityError as exc:
        refuse_singular_start(exc)


def run_stop_message(setup: RunSetup, code: int, t: float, index: int = -1, value: float = math.nan,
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


def near_singular_note(setup: RunSetup, code: int, message: str, x_start: np.ndarray, x_last: np.ndarray) -> str:
    """``message`` of a run that diverged or whose integrator failed, with a note when the state where it
    stopped (``x_last``) lies near the singular set.

    Near it the commands grow without bound (w = adj D (u − L_f^r h) / det D), which is then the likely cause,
    not the integrator (the message then no longer says that the failure says nothing about the closed loop).
    "Near": a factor of the singular set (``Linearization.guard_exprs``) has fallen below 5 % of its value at
    the start.  ``message`` unchanged otherwise.
    """
    note = _near_singular(setup, code, x_start, x_last)
    if not note:
        return message
    return message.replace(NOT_THE_LOOP, "") + note


def _near_singular(setup: RunSetup, code: int, x_start: np.ndarray, x_last: np.ndarray) -> str:
    if not setup.hierarchy or code not in (2, 3, 5):
        return ""
    lin = setup.controller.linearization
    n = lin.n
    try:
        g0 = np.atleast_1d(np.asarray(lin.kernels["guard"](np.asarray(x_start, dtype=float)[:n]), dtype=float))
        g1 = np.atleast_1d(np.asarray(lin.kernels["guard"](np.asarray(x_last, dtype=float)[:n]), dtype=float))
    except (ArithmeticError, ValueError):
        return ""
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.abs(g1) / np.abs(g0)
    k = int(np.nanargmin(ratio)) if np.any(np.isfinite(ratio)) else -1
    if k < 0 or not ratio[k] < 0.05:
        return ""
    return (
        f"; but where it stopped the state was near the singular set ({lin.guard_exprs[k]} had fallen to "
        f"{g1[k]:.3g} from {g0[k]:.3g} at the start), where the commands grow without bound: that is the likely "
        f"cause (a plan or gains that ask for more than the model can give there)"
    )
