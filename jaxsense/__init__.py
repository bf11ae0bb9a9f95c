"""jaxsense: differentiable estimation of PDE-governed fields with mobile sensors.

Every name a user needs is importable from `jaxsense` itself. The public modules
`jaxsense.plot`, `jaxsense.paper`, `jaxsense.sweep`, `jaxsense.montecarlo`,
`jaxsense.design` and `jaxsense.comparison` group the figures, the paper's study, batches,
ensembles, designs and the fair comparison; everything else is implementation.
"""

import sys as _sys

from . import _simulate
from ._simulate import Trajectory, expected_error, fixed_steps, simulate, simulate_static
from .covariance import ExpectedError
from .design import PathResult, PlacementResult, objective_function, optimal_path, optimal_placement
from .fem import (
    Mesh,
    Tridiagonal,
    assemble_advection,
    assemble_mass,
    assemble_stiffness,
    assemble_weighted_mass,
    evaluate,
    interpolate,
)
from .guidance import (
    AbstractGuidance,
    FixedGuidance,
    LyapunovGuidance,
    OpenLoopGuidance,
    RecedingHorizonGuidance,
    SwitchingGuidance,
)
from .integrators import ExponentialRK, LawsonRK, StiffLinearTerm, phi_functions
from .montecarlo import Ensemble, EnsembleStatistics, run_ensemble
from .observer import Observer, assemble_system, error_norm, lyapunov_functional
from .problem import (
    Noise,
    Process,
    Scenario,
    Sensors,
    SolverSettings,
    paper_initial_condition,
    zero_field,
)
from .receding import plan
from .results import Result
from .sensors import (
    AbstractShape,
    QuarticNoiseProfile,
    SmoothedBox,
    admissible_bounds,
    apply_observer_gain,
    assemble_observer_gain,
    noise_input_vectors,
    output_error,
)

__version__ = "0.1.0"

# The module that defines `simulate` was `jaxsense.simulate`, the same name as the
# function. It is now `jaxsense._simulate`; `from jaxsense.simulate import ...` keeps
# working through this alias, while the attribute `jaxsense.simulate` is the function.
_sys.modules[f"{__name__}.simulate"] = _simulate

__all__ = [
    "AbstractGuidance",
    "AbstractShape",
    "Ensemble",
    "EnsembleStatistics",
    "ExpectedError",
    "ExponentialRK",
    "FixedGuidance",
    "LawsonRK",
    "LyapunovGuidance",
    "Mesh",
    "Noise",
    "Observer",
    "OpenLoopGuidance",
    "PathResult",
    "PlacementResult",
    "Process",
    "QuarticNoiseProfile",
    "RecedingHorizonGuidance",
    "Result",
    "Scenario",
    "Sensors",
    "SmoothedBox",
    "SolverSettings",
    "StiffLinearTerm",
    "SwitchingGuidance",
    "Trajectory",
    "Tridiagonal",
    "admissible_bounds",
    "apply_observer_gain",
    "assemble_advection",
    "assemble_mass",
    "assemble_observer_gain",
    "assemble_stiffness",
    "assemble_system",
    "assemble_weighted_mass",
    "error_norm",
    "evaluate",
    "expected_error",
    "fixed_steps",
    "interpolate",
    "lyapunov_functional",
    "noise_input_vectors",
    "objective_function",
    "optimal_path",
    "optimal_placement",
    "output_error",
    "paper_initial_condition",
    "phi_functions",
    "plan",
    "run_ensemble",
    "simulate",
    "simulate_static",
    "zero_field",
]
