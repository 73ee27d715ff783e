"""hierflat: hierarchical planning and control of flat systems via approximate simulation.

The pipeline (see the README)::

    ControlAffineSystem --feedback_linearize--> Linearization (T, a, b, Brunovsky Σ1)
    Σ1 --abstract--> Abstraction Σ2 (Theorems 1, 3)
    Σ1, Σ2 --simulation_function--> SimulationFunction (M, K, λ, R, γ, bound (7))
    Σ2 --planning--> plan z(t), v(t)
    all --TwoLevelController / ThreeLevelController--> w = a(x) + b(x) u
    plant + controller --simulate--> Result (trajectories, bound check, status)
"""

from . import models, noise, planning, scenario
from .abstraction import Abstraction, AbstractionReport, abstract
from .controllers import Interface, ThreeLevelController, TrackingLoop, TwoLevelController, hurwitz_gains
from .design_file import DesignFileError, DesignVerificationError, load_design, save_design
from .engine import BatchResult, RunSpec, simulate_batch
from .errors import (
    CacheWarning,
    CodegenMismatchError,
    FallbackWarning,
    InfeasibleLMIError,
    ModelError,
    NotLinearizableError,
    SingularityError,
)
from .linearization import (
    Linearization,
    LinearizationCheck,
    feedback_linearize,
    lie_derivative,
    prolong,
    relative_degrees,
)
from .models.catalog import register_model
from .noise import ConstantBias, GaussianNoise, UniformNoise
from .planning import (
    InfeasiblePlanError,
    Plan,
    check_plan,
    constrained,
    polynomial,
    polynomial_from_states,
    straight_line,
)
from .scenario import Scenario, ScenarioError, load_scenarios, run_file
from .sim.protocol import Controller
from .simfunction import Certificate, SimulationFunction, certify_lemma1, simulation_function
from .simulation import Result, Status, simulate
from .sweeps import (
    SweepFileError,
    SweepInfrastructureError,
    SweepInterrupted,
    SweepLockedError,
    SweepResult,
    plot_sweep,
    sweep,
)
from .systems import ControlAffineSystem, LinearSystem, as_linear_system

__version__ = "0.1.0"

__all__ = [
    # systems and linearization
    "ControlAffineSystem",
    "LinearSystem",
    "as_linear_system",
    "Linearization",
    "LinearizationCheck",
    "feedback_linearize",
    "lie_derivative",
    "prolong",
    "relative_degrees",
    # abstraction and simulation functions
    "Abstraction",
    "AbstractionReport",
    "abstract",
    "SimulationFunction",
    "Certificate",
    "certify_lemma1",
    "simulation_function",
    # planning
    "planning",
    "Plan",
    "straight_line",
    "polynomial",
    "polynomial_from_states",
    "constrained",
    "check_plan",
    "InfeasiblePlanError",
    # controllers and simulation
    "Controller",
    "TwoLevelController",
    "ThreeLevelController",
    "Interface",
    "TrackingLoop",
    "hurwitz_gains",
    "simulate",
    "Result",
    "Status",
    "noise",
    "ConstantBias",
    "UniformNoise",
    "GaussianNoise",
    "models",
    "simulate_batch",
    "RunSpec",
    "BatchResult",
    # sweeps
    "sweep",
    "SweepResult",
    "plot_sweep",
    "SweepFileError",
    "SweepInfrastructureError",
    "SweepInterrupted",
    "SweepLockedError",
    # scenarios (YAML)
    "scenario",
    "Scenario",
    "ScenarioError",
    "load_scenarios",
    "run_file",
    "register_model",
    # designs persist: pickle for trusted transport, the design file (data only, verified on load) for exchange
    "save_design",
    "load_design",
    "DesignFileError",
    "DesignVerificationError",
    # errors
    "ModelError",
    "NotLinearizableError",
    "SingularityError",
    "InfeasibleLMIError",
    "CodegenMismatchError",
    "CacheWarning",
    "FallbackWarning",
]
