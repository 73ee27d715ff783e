"""hierflat: hierarchical planning and control of flat systems via approximate simulation.

The pipeline (see the README)::

    ControlAffineSystem --feedback_linearize--> Linearization (T, a, b, Brunovsky Σ1)
    Σ1 --abstract--> Abstraction Σ2 (Theorems 1, 3)
    Σ1, Σ2 --simulation_function--> SimulationFunction (M, K, λ, R, γ, bound (7))
    Σ2 --planning--> plan z(t), v(t)
    all --TwoLevelController / ThreeLevelController (or your own Controller)--> w
    plant + controller --simulate--> Result (trajectories, bound check, status)

The top level holds the names of that pipeline (``__all__``, 31 names); the rest lives
in its module: :mod:`hierflat.linearization`, :mod:`hierflat.abstraction`,
:mod:`hierflat.simfunction`, :mod:`hierflat.planning`, :mod:`hierflat.controllers`,
:mod:`hierflat.noise`, :mod:`hierflat.sweeps`, :mod:`hierflat.scenario`, :mod:`hierflat.export`,
:mod:`hierflat.design_file` and :mod:`hierflat.errors`.  Names that used to be at the top
level still work there for one release, with a ``DeprecationWarning`` naming their module.
"""

import importlib as _importlib
import warnings as _warnings

from . import errors, models, noise, planning, scenario  # noqa: F401  (the subpackages, as attributes)
from .abstraction import abstract
from .controllers import ThreeLevelController, TrackingLoop, TwoLevelController
from .design_file import load_design, save_design
from .engine import BatchResult, RunSpec, simulate_batch
from .errors import InfeasibleLMIError, ModelError, NotLinearizableError, SingularityError
from .export import export_c
from .linearization import feedback_linearize
from .models.catalog import register_model
from .planning import check_plan, constrained, polynomial, straight_line
from .scenario import load_scenarios, run_file
from .sim.protocol import Controller
from .simfunction import simulation_function
from .simulation import Result, Status, simulate
from .sweeps import plot_sweep, sweep
from .systems import ControlAffineSystem, LinearSystem

__version__ = "0.1.0"

__all__ = [
    # models and linearization
    "ControlAffineSystem",
    "LinearSystem",
    "feedback_linearize",
    # abstraction and simulation functions
    "abstract",
    "simulation_function",
    # planning
    "straight_line",
    "polynomial",
    "constrained",
    "check_plan",
    # controllers and simulation
    "TwoLevelController",
    "ThreeLevelController",
    "TrackingLoop",
    "Controller",
    "simulate",
    "Result",
    "Status",
    "simulate_batch",
    "RunSpec",
    "BatchResult",
    # experiments
    "sweep",
    "plot_sweep",
    "load_scenarios",
    "run_file",
    "register_model",
    # designs as files, and as C
    "save_design",
    "load_design",
    "export_c",
    # errors (the others, and the warnings, are in hierflat.errors)
    "ModelError",
    "NotLinearizableError",
    "SingularityError",
    "InfeasibleLMIError",
]

#: Names that moved from the top level to their module (kept here, deprecated, for one release).
_MOVED = {
    "as_linear_system": "systems",
    "Linearization": "linearization",
    "LinearizationCheck": "linearization",
    "lie_derivative": "linearization",
    "prolong": "linearization",
    "relative_degrees": "linearization",
    "Abstraction": "abstraction",
    "AbstractionReport": "abstraction",
    "SimulationFunction": "simfunction",
    "Certificate": "simfunction",
    "certify_lemma1": "simfunction",
    "Plan": "planning",
    "polynomial_from_states": "planning",
    "InfeasiblePlanError": "planning",
    "Interface": "controllers",
    "hurwitz_gains": "controllers",
    "ConstantBias": "noise",
    "UniformNoise": "noise",
    "GaussianNoise": "noise",
    "SweepResult": "sweeps",
    "SweepFileError": "sweeps",
    "SweepInfrastructureError": "sweeps",
    "SweepInterrupted": "sweeps",
    "SweepLockedError": "sweeps",
    "Scenario": "scenario",
    "ScenarioError": "scenario",
    "DesignFileError": "design_file",
    "DesignVerificationError": "design_file",
    "CodegenMismatchError": "errors",
    "CacheWarning": "errors",
    "FallbackWarning": "errors",
}


def __getattr__(name: str):
    module = _MOVED.get(name)
    if module is None:
        raise AttributeError(f"module 'hierflat' has no attribute {name!r}")
    _warnings.warn(
        f"hierflat.{name} moved to hierflat.{module}.{name}; the top-level name goes in the next release",
        DeprecationWarning,
        stacklevel=2,
    )
    return getattr(_importlib.import_module(f"{__name__}.{module}"), name)


def __dir__():
    return sorted(set(globals()) | set(_MOVED))
