"""jaxsense: differentiable estimation of PDE-governed fields with mobile sensors."""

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
from .guidance import AbstractGuidance, FixedGuidance, LyapunovGuidance, SwitchingGuidance
from .integrators import ExponentialRK, LawsonRK, StiffLinearTerm, phi_functions
from .observer import Observer, assemble_system, error_norm, lyapunov_functional
from .problem import (
    Process,
    Scenario,
    Sensors,
    SolverSettings,
    paper_initial_condition,
    zero_field,
)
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
from .simulate import Trajectory, simulate

__version__ = "0.1.0"

__all__ = [
    "AbstractGuidance",
    "AbstractShape",
    "ExponentialRK",
    "LawsonRK",
    "StiffLinearTerm",
    "FixedGuidance",
    "LyapunovGuidance",
    "Mesh",
    "Observer",
    "Process",
    "QuarticNoiseProfile",
    "Scenario",
    "Sensors",
    "SmoothedBox",
    "SolverSettings",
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
    "interpolate",
    "lyapunov_functional",
    "noise_input_vectors",
    "output_error",
    "paper_initial_condition",
    "phi_functions",
    "simulate",
    "zero_field",
]
