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
    "CodegenMismatchError",
    "CacheWarning",
    "FallbackWarning",
    "NativeBuildWarning",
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


class CodegenMismatchError(ArithmeticError):
    """Generated numeric code disagrees with the sympy expressions it was generated from.

    Raised when a compiled function is built (or re-checked) and one of its code
    paths gives a different number than a high-precision evaluation of the model
    at a check point.  This is a bug in hierflat's code generation, never in the
    user's model.

    Attributes
    ----------
    function : str
        Name of the compiled function (for example ``"maglev.dynamics"``).
    path : str
        The code path that disagreed: ``"scalar"``, ``"batch"`` or ``"kernel"``.
    entry : int
        Index of the entry in the flattened output.
    position : tuple of int
        Position of that entry in the output (matrix row and column, ...).
    point : tuple of tuple of float
        The check point, one tuple per argument group.
    code_value, reference_value : float
        What the generated code gave and what the model gives.
    code : str
        The printed code of that entry.
    """

    def __init__(
        self,
        message: str,
        *,
        function: str = "",
        path: str = "",
        entry: int = -1,
        position: tuple = (),
        point: tuple = (),
        code_value: float = float("nan"),
        reference_value: float = float("nan"),
        code: str = "",
    ):
        super().__init__(message)
        self.function = function
        self.path = path
        self.entry = entry
        self.position = position
        self.point = point
        self.code_value = code_value
        self.reference_value = reference_value
        self.code = code


class CacheWarning(UserWarning):
    """The kernel cache was refused or could not be used, or one of its entries was corrupt.

    The message names the folder or file and how to fix it; the run itself goes
    on (compiling in memory, or rebuilding the entry) and its results are the
    same as with a healthy cache.
    """


class FallbackWarning(RuntimeWarning):
    """A hierarchy ran on the scipy reference loop because the compiled engine cannot run it.

    The message says why (for example a time-varying auxiliary reference, or a plan that
    is not polynomial) and what would let the compiled engine run it.  The results are
    correct, only slower (about 100 times on the paper's quadrotor).  Python shows it once
    per reason; ``warnings.simplefilter("ignore", FallbackWarning)`` silences it.
    """


class NativeBuildWarning(RuntimeWarning):
    """A closed loop could not be built with the C compiler; the engine compiles it with numba instead.

    The message names the compiler and what failed.  The results are the same (the two builds run
    the same operations); only the first run is slower (numba compiles for about ten seconds).
    ``HIERFLAT_JIT=numba`` skips the C compiler.
    """
