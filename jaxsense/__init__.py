"""jaxsense: differentiable estimation of PDE-governed fields with mobile sensors.

Every name a user needs is importable from `jaxsense` itself. The public modules
`jaxsense.plot`, `jaxsense.paper`, `jaxsense.sweep`, `jaxsense.montecarlo`,
`jaxsense.design`, `jaxsense.comparison`, `jaxsense.results` and `jaxsense.report` group the
figures, the paper's study, batches, ensembles, designs, the fair comparison, result codes
and shared statistics; the modules whose names start with `_` are implementation.
"""

import sys as _sys

from . import _simulate  # noqa: F401  (first: it imports the implementation modules)
from ._covariance import ExpectedError
from ._fem import (
    Mesh,
    Tridiagonal,
    assemble_advection,
    assemble_mass,
    assemble_stiffness,
    assemble_weighted_mass,
    evaluate,
    interpolate,
)
from ._guidance import (
    AbstractContinuousGuidance,
    AbstractGuidance,
    AbstractPlannedGuidance,
    AbstractSwitchedGuidance,
    FixedGuidance,
    LyapunovGuidance,
    OpenLoopGuidance,
    RecedingHorizonGuidance,
    SwitchingGuidance,
)
from ._integrators import ExponentialRK, LawsonRK, StiffLinearTerm, phi_functions
from ._observer import Observer, assemble_system, error_norm, lyapunov_functional
from ._problem import (
    Noise,
    Process,
    Scenario,
    Sensors,
    SolverSettings,
    paper_initial_condition,
    zero_field,
)
from ._receding import plan
from ._sensors import (
    AbstractShape,
    QuarticNoiseProfile,
    SmoothedBox,
    admissible_bounds,
    apply_observer_gain,
    assemble_observer_gain,
    noise_input_vectors,
    output_error,
)
from ._simulate import Trajectory, expected_error, fixed_steps, simulate, simulate_static
from .design import PathResult, PlacementResult, objective_function, optimal_path, optimal_placement
from .montecarlo import Ensemble, EnsembleStatistics, run_ensemble
from .results import Result

__version__ = "0.1.0"

# The implementation modules are private (`jaxsense._fem`, ...). Their old public names
# stay importable as aliases, so that users' `from jaxsense.problem import Noise` keeps
# working. `jaxsense.simulate` was also the name of the function: the alias makes
# `from jaxsense.simulate import ...` work while the attribute stays the function.
for _name in (
    "brownian", "covariance", "fem", "guidance", "integrators", "observer", "problem",
    "receding", "sensors", "simulate",
):  # fmt: skip
    _sys.modules[f"{__name__}.{_name}"] = _sys.modules[f"{__name__}._{_name}"]
    if _name != "simulate":  # (the function)
        globals()[_name] = _sys.modules[f"{__name__}._{_name}"]
del _name

__all__ = [
    "AbstractContinuousGuidance",
    "AbstractPlannedGuidance",
    "AbstractSwitchedGuidance",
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
