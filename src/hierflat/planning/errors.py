"""The errors of planning: no feasible plan, and x = T⁻¹(ξ) not found."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .check import PlanReport


class InfeasiblePlanError(ValueError):
    """No plan satisfying the constraints was found (see :func:`constrained`).

    Attributes
    ----------
    report : PlanReport or None
        Evaluation of the best plan the optimizer reached (or of the
        unconstrained starting plan when the request was refused before
        optimizing), so the caller can see which constraint failed, where.
    """

    def __init__(self, message: str, *, report: PlanReport | None = None):
        super().__init__(message)
        self.report = report


class InversionError(ArithmeticError):
    """x = T⁻¹(ξ) could not be computed (Newton did not converge).

    Usually the guess is too far from a solution, or ξ is near the image of the
    singular set of b(x), where ∂T/∂x is singular and Newton stalls (for the
    quadrotor: zero thrust).
    """


# tracebacks and reprs name the classes where users import them from
InfeasiblePlanError.__module__ = InversionError.__module__ = "hierflat.planning"
