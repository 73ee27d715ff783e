"""Interoperability with python-control.

* :func:`controller_iosystem` — a hierarchy as a ``control.NonlinearIOSystem``
  (inputs: the measured extended state; outputs: the commands; states: ξ_d for
  the three-level architecture, none for the two-level one);
* :func:`plant_iosystem` — the plant with the design's prolongation in front;
* :func:`closed_loop_iosystem` — the two connected in feedback, ready for
  ``control.input_output_response``.

These wrap the same Python-level parts that :func:`hierflat.simulate` uses as
its reference (``method="RK45"``); the compiled engine is separate.
"""

from __future__ import annotations

import numpy as np

from .errors import SingularityError
from .simulation import PlantLoop

__all__ = ["controller_iosystem", "plant_iosystem", "closed_loop_iosystem"]


def _ct():
    import control

    return control


def controller_iosystem(controller, name: str = "controller"):
    """The controller as a python-control ``NonlinearIOSystem``.

    Any controller that follows the controller protocol (:mod:`hierflat.sim.protocol`):
    inputs are the measured extended state, outputs the commands, states the
    controller's own (ξ_d for the three-level hierarchy, none for the two-level one).

    Examples
    --------
    >>> # ctrl = controller_iosystem(TwoLevelController(lin, sf, plan))
    >>> # ctrl.ninputs == lin.n, ctrl.noutputs == lin.m
    """
    ct = _ct()
    lin = getattr(controller, "linearization", None)
    if lin is None:
        raise TypeError(
            f"controller_iosystem wraps a hierarchy (it names its inputs after the design's states); for a "
            f"controller of your own ({type(controller).__name__}) use closed_loop_iosystem(plant, controller)"
        )
    ins = [f"{s}_meas" for s in lin.extended_system.state_names]

    def out(t, c, xm, params):
        try:
            return controller.output(t, xm, c)
        except SingularityError:
            # python-control's interconnect primes its static-I/O fixed point with zero
            # inputs; a zero measured state is on the quadrotor's singular set (w1 = 0).
            # Only that exact all-zero priming call is answered with zero commands.
            if not np.any(xm):
                return np.zeros(lin.m)
            raise

    outs = [f"cmd_{w}" for w in lin.extended_system.input_names]
    nc = int(controller.n_states)
    if nc == 0:
        return ct.nlsys(None, out, inputs=ins, outputs=outs, name=name)
    names = _state_names(controller, nc)

    def upd(t, c, xm, params):
        return controller.derivative(t, xm, c)

    return ct.nlsys(upd, out, inputs=ins, outputs=outs, states=names, name=name)


def _state_names(controller, nc: int):
    """Names of a controller's states: ξ_d's of a three-level hierarchy, else their count."""
    lay = getattr(controller, "layout", None)
    if lay is not None and controller.flat_reference(np.zeros((0, nc))) is not None:
        xi_names = controller.linearization.xi_names
        names = [f"{xi_names[i]}_d" for i in lay.abstract_xi]
        if len(names) == nc:
            return names
    return nc


def plant_iosystem(plant, linearization, name: str = "plant"):
    """The plant, prolonged as the design was, as a ``NonlinearIOSystem`` with full-state output."""
    ct = _ct()
    loop = PlantLoop.build(plant, linearization)
    states = list(loop.extended.state_names)
    cmds = [f"cmd_{w}" for w in linearization.extended_system.input_names]

    def upd(t, x, w_ext, params):
        return loop.derivative(x, w_ext)

    def out(t, x, w_ext, params):
        return np.asarray(x, dtype=float)

    return ct.nlsys(upd, out, inputs=cmds, outputs=[f"{s}_meas" for s in states], states=states, name=name)


def closed_loop_iosystem(plant, controller, name: str = "closed_loop"):
    """Plant and controller in feedback as one ``NonlinearIOSystem``.

    States: the plant's extended state, then the controller's (ξ_d for the
    three-level architecture); no inputs; outputs: the extended plant state.
    The update function is the closed loop of the controller protocol, as
    :func:`hierflat.simulate` integrates it with a scipy method.

    Examples
    --------
    >>> # cl = closed_loop_iosystem(plant, controller)
    >>> # resp = control.input_output_response(cl, T, 0, X0)
    """
    ct = _ct()
    lin = getattr(controller, "linearization", None)
    # a controller of the user's own reads the plant's own state (no prolongation in front of it)
    loop = PlantLoop.build(plant, lin) if lin is not None else PlantLoop.plain(plant)
    n = loop.n
    nc = int(controller.n_states)
    cnames = _state_names(controller, nc) if nc else []
    states = list(loop.extended.state_names) + (cnames if isinstance(cnames, list) else [f"c{k}" for k in range(nc)])

    def upd(t, s, u, params):
        x, c = s[:n], s[n:]
        xdot = loop.derivative(x, controller.output(t, x, c))
        return np.concatenate([xdot, controller.derivative(t, x, c)]) if nc else xdot

    def out(t, s, u, params):
        return s[:n]

    return ct.nlsys(upd, out, inputs=0, outputs=list(loop.extended.state_names), states=states, name=name)
