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

from .controllers import ThreeLevelController, TwoLevelController
from .errors import SingularityError
from .simulation import PlantLoop

__all__ = ["controller_iosystem", "plant_iosystem", "closed_loop_iosystem"]


def _ct():
    import control

    return control


def controller_iosystem(controller: TwoLevelController | ThreeLevelController, name: str = "controller"):
    """The controller as a python-control ``NonlinearIOSystem``.

    Examples
    --------
    >>> # ctrl = controller_iosystem(TwoLevelController(lin, sf, plan))
    >>> # ctrl.ninputs == lin.n, ctrl.noutputs == lin.m
    """
    ct = _ct()
    lin = controller.linearization
    ins = [f"{s}_meas" for s in lin.extended_system.state_names]

    def guarded(fn):
        # python-control's interconnect primes its static-I/O fixed point with zero
        # inputs; a zero measured state is on the quadrotor's singular set (w1 = 0).
        # Only that exact all-zero priming call is answered with zero commands.
        def wrapped(t, c, xm, params):
            try:
                return fn(t, c, xm, params)
            except SingularityError:
                if not np.any(xm):
                    return np.zeros(lin.m)
                raise

        return wrapped

    outs = [f"cmd_{w}" for w in lin.extended_system.input_names]
    if isinstance(controller, ThreeLevelController):
        n_abs = controller.n_states
        names = [f"{lin.xi_names[i]}_d" for i in controller.layout.abstract_xi]

        def upd(t, c, xm, params):
            return controller.reference_derivative(t, c)

        def out(t, c, xm, params):
            return controller(t, xm, c)

        return ct.nlsys(
            upd, guarded(out), inputs=ins, outputs=outs, states=names if len(names) == n_abs else n_abs, name=name
        )

    def out2(t, c, xm, params):
        return controller(t, xm)

    return ct.nlsys(None, guarded(out2), inputs=ins, outputs=outs, name=name)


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
    The update function is the same closed loop :func:`hierflat.simulate`
    integrates with a scipy method.

    Examples
    --------
    >>> # cl = closed_loop_iosystem(plant, controller)
    >>> # resp = control.input_output_response(cl, T, 0, X0)
    """
    ct = _ct()
    lin = controller.linearization
    loop = PlantLoop.build(plant, lin)
    n = loop.n
    three = isinstance(controller, ThreeLevelController)
    states = list(loop.extended.state_names)
    if three:
        states += [f"{lin.xi_names[i]}_d" for i in controller.layout.abstract_xi]

    def upd(t, s, u, params):
        x = s[:n]
        if three:
            c = s[n:]
            return np.concatenate([loop.derivative(x, controller(t, x, c)), controller.reference_derivative(t, c)])
        return loop.derivative(x, controller(t, x))

    def out(t, s, u, params):
        return s[:n]

    return ct.nlsys(upd, out, inputs=0, outputs=list(loop.extended.state_names), states=states, name=name)
