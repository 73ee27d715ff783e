"""hierflat: hierarchical planning and control of flat systems via approximate simulation.

The pipeline (see the README)::

    ControlAffineSystem --feedback_linearize--> Linearization (T, a, b, Brunovsky Σ1)
"""

from .errors import InfeasibleLMIError, ModelError, NotLinearizableError, SingularityError
from .linearization import Linearization, feedback_linearize, lie_derivative, prolong, relative_degrees
from .systems import ControlAffineSystem, LinearSystem, as_linear_system

__version__ = "0.1.0"

__all__ = [
    "ControlAffineSystem",
    "LinearSystem",
    "as_linear_system",
    "Linearization",
    "feedback_linearize",
    "lie_derivative",
    "prolong",
    "relative_degrees",
    "ModelError",
    "NotLinearizableError",
    "SingularityError",
    "InfeasibleLMIError",
]
