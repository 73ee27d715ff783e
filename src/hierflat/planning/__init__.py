"""Planners for the abstract system Σ2: ż = v, η = z (paper Section III-B, eq. 11).

By Theorem 3 the abstraction of a feedback-linearized system is one integrator
per flat output, so a *plan* is a trajectory z(t) of (some of) the flat outputs
together with v(t) = ż(t).  Section III-B reduces steering x(t0) → x(tf) to
finding such a trajectory; the last paragraph of Section III adds that input
constraints and the singularities of b(x) are handled by optimizing the
trajectory in flat space.  This module offers three planners, from simplest to
most careful:

* :func:`straight_line` — the paper's choice (Section IV): v constant, so only
  z(t0) = Πξ(t0) and z(tf) = Πξ(tf) are met.
* :func:`polynomial` / :func:`polynomial_from_states` — the lowest-degree
  polynomial per flat output that meets derivative boundary conditions at both
  ends, so that the whole ξ(t0) = T(x0), ξ(tf) = T(xf) is honoured.
* :func:`constrained` — polynomials with extra free coefficients, minimising a
  smoothness cost subject to path constraints on the *concrete* state and input
  (thrust range, tilt limit, ...) and a margin from the singular set of b(x),
  checked on a time grid.

* :func:`reach_avoid` — among obstacles (:class:`Workspace` of :class:`Box`,
  :class:`Ball`, :class:`Polytope`): a piecewise-polynomial plan whose clearance
  to every obstacle exceeds the certified bound (a number, or the bound (7)
  decaying over time, :func:`design_margin`) at every time, with that clearance
  verified (:class:`ReachAvoidPlan`).

Every plan is a frozen :class:`Plan` with ``z(t)``, ``v(t)`` and
``derivatives(t, order)``.  :func:`check_plan` evaluates any plan (the straight
line included) against the same constraints, recovering the concrete state
x = T⁻¹(ξ) with :class:`FlatInverse` (Newton on T(x) − ξ with the symbolic
Jacobian, continued along the time grid).
"""

from __future__ import annotations

from .check import PlanReport, check_plan
from .constrained import ConstrainedPlan, constrained
from .constraints import BoundsConstraint, Constraint, TiltConstraint, bounds_constraint, tilt_constraint
from .errors import InfeasiblePlanError, InversionError
from .geometry import Ball, Box, Obstacle, Polytope, Workspace
from .inverse import FlatInverse, flat_inverse, singularity_margin
from .margins import Margin, constant_margin, design_margin
from .piecewise import PiecewisePolynomialPlan
from .plans import Plan, PolynomialPlan, StraightLinePlan, straight_line
from .polynomials import polynomial, polynomial_from_states
from .reach_avoid import ClearanceCheck, ReachAvoidPlan, Via, certify_clearance, reach_avoid

__all__ = [
    "Plan",
    "StraightLinePlan",
    "PolynomialPlan",
    "ConstrainedPlan",
    "PlanReport",
    "Constraint",
    "BoundsConstraint",
    "TiltConstraint",
    "FlatInverse",
    "InfeasiblePlanError",
    "InversionError",
    "straight_line",
    "polynomial",
    "polynomial_from_states",
    "constrained",
    "check_plan",
    "bounds_constraint",
    "tilt_constraint",
    "singularity_margin",
    "flat_inverse",
    # planning among obstacles
    "Workspace",
    "Obstacle",
    "Box",
    "Ball",
    "Polytope",
    "Via",
    "Margin",
    "constant_margin",
    "design_margin",
    "PiecewisePolynomialPlan",
    "ReachAvoidPlan",
    "ClearanceCheck",
    "reach_avoid",
    "certify_clearance",
]
