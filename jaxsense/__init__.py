"""jaxsense: differentiable estimation of PDE-governed fields with mobile sensors.

Every name a user needs is importable from `jaxsense` itself. The public modules
`jaxsense.plot`, `jaxsense.paper`, `jaxsense.sweep`, `jaxsense.montecarlo`,
`jaxsense.design`, `jaxsense.comparison`, `jaxsense.results` and `jaxsense.report` group the
figures, the paper's study, batches, ensembles, designs, the fair comparison, result codes
and shared statistics; the modules whose names start with `_` are implementation.

The names are loaded on first use (PEP 562), so that `import jaxsense` and the command
line's `--help` do not import JAX. Importing changes no setting: `configure_xla()` applies
the one XLA flag jaxsense recommends (call it before JAX starts its backend).
"""

import importlib as _importlib
import importlib.abc as _abc
import importlib.util as _util
import sys as _sys
import types as _types

__version__ = "0.1.0"

# Where each public name lives.
_HOMES = {
    "_covariance": ("ExpectedError", "ModalBasis"),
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
        "assemble_weighted_mass",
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
}
_EXPORTS = {name: module for module, names in _HOMES.items() for name in names}

# The implementation modules are private (`jaxsense._fem`, ...). Their old public names
# stay importable as aliases, so that users' `from jaxsense.problem import Noise` keeps
# working. `jaxsense.simulate` was also the name of the function: the alias makes
# `from jaxsense.simulate import ...` work while the attribute stays the function.
_ALIASES = (
    "brownian", "covariance", "fem", "guidance", "integrators", "observer", "problem",
    "receding", "sensors", "simulate",
)  # fmt: skip


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(_importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    elif name in _ALIASES:  # `jaxsense.problem`, ...: the private module
        value = _importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))


class _AliasFinder(_abc.MetaPathFinder, _abc.Loader):
    """Imports `jaxsense.<old name>` as the module `jaxsense._<old name>`."""

    _specs: dict = {}

    def find_spec(self, fullname, path=None, target=None):
        package, _, name = fullname.rpartition(".")
        if package == __name__ and name in _ALIASES:
            return _util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        module = _importlib.import_module(f"{__name__}._{spec.name.rpartition('.')[2]}")
        self._specs[module.__name__] = module.__spec__
        return module

    def exec_module(self, module):
        # Already executed as the private module; the import system gave it the alias's
        # spec, which it must not keep.
        module.__spec__ = self._specs.pop(module.__name__, module.__spec__)


class _Package(_types.ModuleType):
    # The import system binds a submodule to its parent's attribute; `jaxsense.simulate`
    # must stay the function when the alias module `jaxsense.simulate` is imported.
    def __setattr__(self, name, value):
        if name == "simulate" and isinstance(value, _types.ModuleType):
            return
        super().__setattr__(name, value)


_sys.meta_path.insert(0, _AliasFinder())
_sys.modules[__name__].__class__ = _Package

# Every public name, from the table above (one list, so the two cannot drift).
__all__ = sorted(_EXPORTS)
