"""Exceptions raised by hierflat.

Every exception derives from a builtin so that callers who do not know hierflat
can still catch it (``except ValueError``).  Messages name what failed and how
to fix it.
"""

from __future__ import annotations

__all__ = [
    "NotLinearizableError",
    "SingularityError",
    "InfeasibleLMIError",
    "ModelError",
]


class ModelError(ValueError):
    """A user model is malformed (wrong dimensions, undeclared symbols, ...)."""


class NotLinearizableError(ValueError):
    """The model cannot be feedback linearized with the requested outputs.

    Raised when a relative degree is undefined, the decoupling matrix is
    singular everywhere, or the sum of relative degrees stays below the state
    dimension and no prolongation helps.
    """


class SingularityError(ArithmeticError):
    """A state lies on the singular set of the decoupling matrix ``b(x)``.

    Attributes
    ----------
    condition : str
        Human-readable description of the singular set (for example
        ``"L**2*w1**2*cos(psi) = 0"``).
    value : float
        The value of the determinant (or reciprocal condition number) found.
    """

    def __init__(self, message: str, *, condition: str = "", value: float = float("nan")):
        super().__init__(message)
        self.condition = condition
        self.value = value


class InfeasibleLMIError(RuntimeError):
    """A linear matrix inequality could not be satisfied."""
