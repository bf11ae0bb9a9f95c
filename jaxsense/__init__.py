"""jaxsense: differentiable estimation of PDE-governed fields with mobile sensors.

Every name a user needs is importable from `jaxsense` itself. The public modules
`jaxsense.sweep`, `jaxsense.montecarlo`, `jaxsense.design`, `jaxsense.results` and
`jaxsense.report` group batches, ensembles, designs, result codes and shared statistics; the
packages `jaxsense.studies` (the paper's study, the fair comparison, the filter comparison),
`jaxsense.plot` (the figures) and `jaxsense.cli` (the command line) are the wings, which
nothing numerical imports; the modules whose names start with `_` are implementation.

The names are loaded on first use (PEP 562), so that `import jaxsense` and the command
line's `--help` do not import JAX. Importing changes no setting: `configure_xla()` applies
the one XLA flag jaxsense recommends (call it before JAX starts its backend), and
`configure_cache()` keeps compiled programs on disk between processes (with
`EQX_ON_ERROR=nan` set before the import, see `jaxsense._cache`).

The old paths of the implementation modules (`jaxsense.problem`, `jaxsense.fem`, ...,
`jaxsense.simulate` as a module) still import, with a `DeprecationWarning` that names the
import from `jaxsense`: nine small alias files (`jaxsense/problem.py`, ...) and, for
`jaxsense.simulate`, whose name is the function, a stand-in module at the end of this file.
The studies' old paths (`jaxsense.paper`, `jaxsense.comparison`,
`jaxsense.filter_comparison`) are three more alias files, warning with the new path in
`jaxsense.studies`.
"""

import importlib as _importlib
import sys as _sys
import types as _types
import warnings as _warnings

__version__ = "0.1.0"

# Where each public name lives.
_HOMES = {
    "_covariance": ("ExpectedError", "ModalBasis"),
    "_estimate": ("Estimate", "draw_data", "estimate", "log_likelihood"),
    "_identify": ("Identification", "identify"),
    "_fisher": ("fisher_information",),
    "data": ("DataError", "SensorData", "read_data", "write_data"),
    "_filtering": (
        "ExponentialEulerMaruyama",
        "FilterError",
        "FilterRun",
        "GAINS",
        "Gain",
        "KALMAN",
        "filter_error",
        "output_matrix",
        "plan_filter",
        "simulate_filter",
        "squared_exponential_prior",
    ),
    "_fem": (
        "Mesh",
        "Tridiagonal",
        "assemble_advection",
        "assemble_mass",
        "assemble_stiffness",
        "assemble_weighted_advection",
        "assemble_weighted_mass",
        "assemble_weighted_stiffness",
        "evaluate",
        "interpolate",
    ),
    "_guidance": (
        "AbstractContinuousGuidance",
        "AbstractGuidance",
        "AbstractPlannedGuidance",
        "AbstractSwitchedGuidance",
        "FixedGuidance",
        "LyapunovGuidance",
        "OpenLoopGuidance",
        "RecedingHorizonGuidance",
        "SwitchingGuidance",
    ),
    "_integrators": (
        "DiagonalExponentialRK",
        "DiagonalLinearTerm",
        "ExponentialRK",
        "LawsonRK",
        "StiffLinearTerm",
        "phi_functions",
        "phi_scalars",
    ),
    "_space": ("AbstractMotion", "AbstractSensors", "AbstractSpace", "Kinematic"),
    "_observers": (
        "AbstractObserver",
        "AveragedOutputs",
        "DistributedOutputs",
    ),
    "_observer": (
        "Observer",
        "assemble_system",
        "error_norm",
        "lyapunov_functional",
    ),
    "_problem": (
        "Noise",
        "PiecewiseLinear",
        "Process",
        "Scenario",
        "Sensors",
        "SolverSettings",
        "paper_initial_condition",
        "zero_field",
    ),
    "_receding": ("plan",),
    "_sensors": (
        "AbstractShape",
        "QuarticNoiseProfile",
        "SmoothedBox",
        "admissible_bounds",
        "apply_observer_gain",
        "assemble_observer_gain",
        "noise_input_vectors",
        "output_error",
    ),
    "_steps": ("fixed_steps",),
    "_simulate": (
        "Trajectory",
        "expected_error",
        "simulate",
        "simulate_static",
    ),
    "design": (
        "Objective",
        "PathResult",
        "PlacementResult",
        "objective_function",
        "optimal_path",
        "optimal_placement",
    ),
    "montecarlo": (
        "Ensemble",
        "EnsembleStatistics",
        "run_ensemble",
    ),
    "results": ("AbstractRun", "Result"),
    # JAX-free: `jaxsense.configure_xla()` runs before JAX starts its backend.
    "_xla_flags": ("configure_xla",),
    # JAX-free until called: the persistent compilation cache (`jaxsense._cache`).
    "_cache": ("configure_cache",),
}
_EXPORTS = {name: module for module, names in _HOMES.items() for name in names}

# The deprecated old module paths (`jaxsense/problem.py`, ...: each a file that warns and
# re-exports `jaxsense._problem`, ...). While `import jaxsense` imported every module,
# `jaxsense.fem.Mesh` worked without `import jaxsense.fem`. That attribute still works, with
# the warning at the caller's line, and gives the private module itself (importing the
# alias file from here would put the warning at this file's line instead).
_OLD_MODULE_PATHS = (
    "brownian", "covariance", "fem", "guidance", "integrators", "observer", "problem",
    "receding", "sensors",
)  # fmt: skip


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(_importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    elif name in _OLD_MODULE_PATHS:
        _warnings.warn(
            f"jaxsense.{name} is deprecated: import its public names from jaxsense "
            f"(the module is private now: jaxsense._{name})",
            DeprecationWarning,
            stacklevel=2,
        )
        value = _importlib.import_module(f"._{name}", __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))


# `jaxsense.simulate` is the function, and it was also the module path of
# `from jaxsense.simulate import expected_error` (the module is `jaxsense._simulate` now).
# A file `jaxsense/simulate.py` cannot serve that path: the import system binds a submodule
# onto its package's attribute, which would replace the function. Instead this stand-in is
# put in `sys.modules` when `jaxsense` is imported. An import of `jaxsense.simulate` imports
# `jaxsense` first, then finds the stand-in in `sys.modules`, so it loads and binds nothing
# and the attribute stays the function. Every name taken from the stand-in comes from
# `jaxsense._simulate`, with a `DeprecationWarning` naming the new import. The warning comes
# at each name taken (`from jaxsense.simulate import a, b` takes two), not at `import
# jaxsense.simulate` alone: that gives the package, whose `simulate` is the function.
def _from_old_simulate_module(name: str):
    if name.startswith("__"):  # `__path__`, `__file__`: asked by the import system, tools
        raise AttributeError(f"module {__name__ + '.simulate'!r} has no attribute {name!r}")
    home = "jaxsense" if name in _HOMES["_simulate"] else "jaxsense._simulate (private)"
    _warnings.warn(
        f"jaxsense.simulate (the module path) is deprecated: import {name} from {home}",
        DeprecationWarning,
        stacklevel=2,  # the line that takes the name
    )
    return getattr(_importlib.import_module("._simulate", __name__), name)


_old_simulate_module = _types.ModuleType(
    f"{__name__}.simulate", "Deprecated module path of `jaxsense._simulate` (see above)."
)
_old_simulate_module.__getattr__ = _from_old_simulate_module
_sys.modules[_old_simulate_module.__name__] = _old_simulate_module

# Every public name, from the table above (one list, so the two cannot drift).
__all__ = sorted(_EXPORTS)
