"""The certified distance a planner keeps from obstacles: a number, the bound (7) over time, or a robust bound.

A :class:`Margin` answers ``at(t, v_inf)``: an upper bound on ``‖y(t) − η(t)‖``
(the plant's planned outputs against the plan) at each time ``t`` when the plan's
speed never exceeds ``v_inf``.  A plan whose clearance to every obstacle is at
least the margin at every time keeps the plant off the obstacles.

* :func:`constant_margin` — a number (a tube of constant radius).
* :func:`design_margin` — the decaying form of the bound (7) of a design
  (:meth:`SimulationFunction.envelope`): ``e^{−λt} V0 + (1 − e^{−λt}) γ(v_inf)``,
  for every start with ``V(z0, ξ0) ≤ V0``.  It depends on the plan's speed
  through γ: the planner fixes a speed limit first, plans under it, and the
  certificate uses the plan's own (smaller) speed bound.

Both are monotone in time, so the largest value over an interval is at one of
its ends (:meth:`Margin.over`), which the planner and the certificate rely on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Margin", "constant_margin", "design_margin"]


@dataclass(frozen=True)
class Margin:
    """An upper bound on ‖y(t) − η(t)‖ as a function of time and of the plan's speed bound.

    Build it with :func:`constant_margin` or :func:`design_margin`.

    Attributes
    ----------
    kind : str
        ``"constant"`` or ``"design"``.
    value : float
        The constant (``kind == "constant"``); for a design, the start value V0.
    simulation_function : SimulationFunction or None
    t0 : float
        The start time of the plan the margin is for.
    """

    kind: str
    value: float
    simulation_function: object = None
    t0: float = 0.0
    z0: tuple | None = None  # the plan start V(z0, xi0) was computed with (None: a start_value, any z0)

    def at(self, t, v_inf: float) -> np.ndarray:
        """The margin at times ``t`` (array) for a plan whose ``sup ‖v‖`` is at most ``v_inf``."""
        tt = np.asarray(t, dtype=float)
        if self.kind == "constant":
            return np.full(tt.shape, self.value)
        return self.simulation_function.envelope(np.maximum(tt, self.t0), self.value, float(v_inf), self.t0)

    def over(self, ta, tb, v_inf: float) -> np.ndarray:
        """The largest margin over each interval ``[ta, tb]`` (the larger end value: the margin is monotone)."""
        return np.maximum(self.at(ta, v_inf), self.at(tb, v_inf))

    def after(self, t, v_inf: float, tf: float) -> np.ndarray:
        """The largest margin over ``[t, tf]`` (for a point reached no earlier than ``t``)."""
        return np.maximum(self.at(np.minimum(t, tf), v_inf), self.at(tf, v_inf))

    def limit(self, v_inf: float) -> float:
        """What the margin tends to (the γ(v_inf) part for a design; the constant otherwise)."""
        if self.kind == "constant":
            return self.value
        return float(self.at(self.t0 + 1e6, v_inf))

    def describe(self, v_inf: float | None = None) -> str:
        if self.kind == "constant":
            return f"a constant margin {self.value:g}"
        sf = self.simulation_function
        txt = f"the bound (7) of the design (decay {sf.decay:g}, start value V0 = {self.value:.3g}"
        if v_inf is not None:
            txt += f"; with speed <= {v_inf:.3g}: from {float(self.at(self.t0, v_inf)):.3g} to {self.limit(v_inf):.3g}"
        return txt + ")"


def constant_margin(value: float) -> Margin:
    """A tube of constant radius ``value`` (≥ 0) around the plan."""
    v = float(value)
    if not (np.isfinite(v) and v >= 0.0):
        raise ValueError(f"a margin must be a number >= 0, got {value!r}")
    return Margin("constant", v)


def design_margin(simulation_function, *, xi0=None, z0=None, start_value: float | None = None,
                  t0: float = 0.0) -> Margin:  # fmt: skip
    """The decaying bound (7) of a design as a margin, for one start or for every start with V ≤ ``start_value``.

    Parameters
    ----------
    simulation_function : SimulationFunction
        The design (its certificate is re-checked; a failing one is refused).
    xi0, z0 : array_like, optional
        The start of Σ1 (``ξ(t0) = T(x0)``, the controller's ``bound_start(x0)``) and
        of the plan (``z(t0)``): the margin then starts at ``V(z0, ξ0)``.
    start_value : float, optional
        Instead of ``xi0``: every start with ``V(z0, ξ0) ≤ start_value`` is covered.
    t0 : float
        The plan's start time.

    Examples
    --------
    >>> from hierflat import LinearSystem, simulation_function
    >>> sf = simulation_function(LinearSystem.brunovsky([2]), decay=1.0)
    >>> m = design_margin(sf, start_value=0.5)
    >>> float(m.at(0.0, 0.0))
    0.5
    """
    from ..simfunction import SimulationFunction

    if not isinstance(simulation_function, SimulationFunction):
        raise TypeError(
            f"design_margin needs a SimulationFunction (hierflat.simulation_function), got "
            f"{type(simulation_function).__name__}"
        )
    if (xi0 is None) == (start_value is None):
        raise ValueError(
            "give either xi0 (with z0: the margin starts at V(z0, xi0)) or start_value (every start with "
            "V(z0, xi0) <= start_value); a controller's bound_start(x0) gives xi0"
        )
    if start_value is None:
        if z0 is None:
            raise ValueError("xi0 needs z0 too (the plan's start z(t0)): V(z0, xi0) is the margin's start value")
        sf = simulation_function
        n, p = sf.abstraction.P.shape
        if np.size(xi0) != n or np.size(z0) != p:
            raise ValueError(
                f"this design has a {n}-state Σ1 and a {p}-dimensional plan: xi0 must have {n} numbers (got "
                f"{np.size(xi0)}; controller.bound_start(x0) gives it) and z0 {p} (got {np.size(z0)})"
            )
        v0 = float(simulation_function.value(z0, xi0))
    else:
        v0 = float(start_value)
        if not (np.isfinite(v0) and v0 >= 0.0):
            raise ValueError(f"start_value must be a number >= 0, got {start_value!r}")
    cert = simulation_function.certificate()
    if not cert.passed:
        raise ValueError(f"no margin: the certificate of this design fails ({cert.message})")
    t0 = float(t0)
    if not np.isfinite(t0):
        raise ValueError(f"t0 must be a finite number, got {t0!r}")
    z = None if start_value is not None else tuple(float(v) for v in np.ravel(z0))
    return Margin("design", v0, simulation_function, t0, z)


def as_margin(bound, *, t0: float, z0=None, xi0=None, start_value=None) -> Margin:
    """``reach_avoid``'s ``bound`` argument as a :class:`Margin` (a number, a Margin or a SimulationFunction)."""
    from ..simfunction import SimulationFunction

    if isinstance(bound, Margin):
        if xi0 is not None or start_value is not None:
            raise ValueError("xi0= and start_value= go with bound=SimulationFunction; a Margin already has its start")
        if bound.kind == "design":
            if abs(bound.t0 - t0) > 1e-9 * max(1.0, abs(t0)):
                raise ValueError(
                    f"the margin starts decaying at t0 = {bound.t0:g} but the plan starts at t0 = {t0:g}: build it "
                    f"with design_margin(..., t0={t0:g})"
                )
            if bound.z0 is not None and z0 is not None and not np.allclose(bound.z0, z0, rtol=1e-9, atol=1e-12):
                raise ValueError(
                    f"the margin's V(z0, xi0) is for the plan start z0 = {list(bound.z0)}, not {np.ravel(z0).tolist()}"
                    ": build it with design_margin(..., z0=start)"
                )
            if bound.z0 is not None and len(bound.z0) != np.size(z0):
                raise ValueError(f"the margin is for a {len(bound.z0)}-D plan; this one is {np.size(z0)}-D")
        return bound
    if isinstance(bound, SimulationFunction):
        if xi0 is None and start_value is None:
            raise ValueError(
                "bound is a SimulationFunction: give xi0= (the start of Σ1, e.g. controller.bound_start(x0)) or "
                "start_value= (cover every start with V(z0, xi0) <= start_value), so that its decaying V(0) "
                "term can be used"
            )
        return design_margin(bound, xi0=xi0, z0=z0, start_value=start_value, t0=t0)
    if xi0 is not None or start_value is not None:
        raise ValueError("xi0= and start_value= go with bound=SimulationFunction (a number is a constant tube)")
    if isinstance(bound, bool) or not isinstance(bound, (int, float, np.integer, np.floating)):
        raise TypeError(
            f"bound must be a number, a Margin (hierflat.planning.design_margin / constant_margin) or a "
            f"SimulationFunction, got {type(bound).__name__}"
        )
    return constant_margin(bound)
