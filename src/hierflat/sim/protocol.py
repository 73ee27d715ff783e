"""The controller protocol: a controller is a block with states, an output and a state derivative.

As in python-control's ``NonlinearIOSystem`` and Drake's ``LeafSystem``, a
controller declares

* ``n_states`` — how many internal states it has (0 for a static law),
* ``initial_state(x_measured)`` — its state at the start, from the plant's
  measured start state,
* ``output(t, x_measured, c)`` — the command ``w`` it sends to the plant,
* ``derivative(t, x_measured, c)`` — ``ċ``, the rate of its states.

The two-level hierarchy of Fig. 1 (no states), the three-level hierarchy of
Fig. 2 (the flat reference system's ξ_d as its states) and a controller a user
writes as a plain Python class all fit it, and :func:`hierflat.simulate` runs
any of them the same way: one closed loop of plant, controller, measurement
noise and disturbance.  A user's controller may also give ``reference(t)``,
the plant outputs it tries to follow; the run then reports ``‖y − reference‖``
as its output error.

Examples
--------
A PD law on the flat outputs of a double integrator, written as a user would:

>>> import numpy as np
>>> class PD:
...     n_states = 0
...     def initial_state(self, x):
...         return np.zeros(0)
...     def output(self, t, x, c):
...         return np.array([-4.0 * (x[0] - 1.0) - 3.0 * x[1]])
...     def derivative(self, t, x, c):
...         return np.zeros(0)
>>> check_controller(PD(), n_measured=2, n_commands=1, t0=0.0, x0=np.zeros(2))
>>> isinstance(PD(), Controller)
True
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Controller", "check_controller", "controller_name"]


@runtime_checkable
class Controller(Protocol):
    """What :func:`hierflat.simulate` needs of a controller (see the module documentation).

    Attributes
    ----------
    n_states : int
        Number of internal states (0 for a static law).
    """

    n_states: int

    def initial_state(self, x_measured) -> np.ndarray:
        """The controller's state at the start, shape ``(n_states,)``."""

    def output(self, t: float, x_measured, c) -> np.ndarray:
        """The command ``w`` sent to the plant (one entry per plant input)."""

    def derivative(self, t: float, x_measured, c) -> np.ndarray:
        """The rate ``ċ`` of the controller's states, shape ``(n_states,)``."""


_METHODS = ("initial_state", "output", "derivative")


def controller_name(controller) -> str:
    """A short name of a controller for messages and results: its ``architecture`` or its class name."""
    arch = getattr(controller, "architecture", None)
    return arch if isinstance(arch, str) and arch else type(controller).__name__


def _vector(value, size: int, what: str, fix: str) -> np.ndarray:
    raw = np.asarray(value)
    if np.iscomplexobj(raw):
        raise TypeError(f"{what} returned complex values {raw}; return real numbers")
    try:
        arr = raw.astype(float)
    except (TypeError, ValueError):
        raise TypeError(f"{what} returned {type(value).__name__}, not numbers; {fix}") from None
    if arr.shape != (size,):
        raise ValueError(f"{what} returned shape {arr.shape}, expected ({size},); {fix}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} returned non-finite values {arr} at the start; a controller returns finite numbers")
    return arr


def check_controller(controller, *, n_measured: int, n_commands: int, t0: float, x0) -> None:
    """Check that ``controller`` follows the protocol, by calling it once at the start.

    Parameters
    ----------
    controller : object
        The controller to check.
    n_measured : int
        Length of the measured state it reads.
    n_commands : int
        Number of commands it must return (the plant's inputs).
    t0 : float
        Start time.
    x0 : array_like
        Measured start state.

    Raises
    ------
    TypeError
        A method or ``n_states`` is missing, or something returned is not numbers.
    ValueError
        ``n_states`` is not a non-negative integer, or a method returned the wrong shape.
    """
    name = type(controller).__name__
    missing = [m for m in _METHODS if not callable(getattr(controller, m, None))]
    if not hasattr(controller, "n_states"):
        missing.insert(0, "n_states")
    if missing:
        raise TypeError(
            f"{name} is not a controller: it lacks {', '.join(missing)}. A controller declares n_states and "
            f"defines initial_state(x_measured), output(t, x_measured, c) and derivative(t, x_measured, c) "
            f"(see hierflat.sim.protocol); hierflat's TwoLevelController and ThreeLevelController follow it"
        )
    ns = controller.n_states
    if isinstance(ns, (bool, np.bool_)) or not isinstance(ns, (int, np.integer)) or ns < 0:
        raise ValueError(f"{name}.n_states must be a non-negative integer, got {ns!r}")
    ns = int(ns)
    x0 = np.asarray(x0, dtype=float)
    if x0.shape != (n_measured,):
        raise ValueError(f"the measured start state has shape {x0.shape}, expected ({n_measured},)")
    c0 = _vector(
        controller.initial_state(x0.copy()),
        ns,
        f"{name}.initial_state(x_measured)",
        f"return the controller's {ns} start states (n_states = {ns})",
    )
    _vector(
        controller.output(float(t0), x0.copy(), c0.copy()),
        n_commands,
        f"{name}.output(t, x_measured, c)",
        f"return one command per plant input ({n_commands})",
    )
    _vector(
        controller.derivative(float(t0), x0.copy(), c0.copy()),
        ns,
        f"{name}.derivative(t, x_measured, c)",
        f"return the rate of each of the {ns} controller states (an empty array when n_states = 0)",
    )
