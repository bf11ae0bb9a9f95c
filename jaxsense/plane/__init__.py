"""jaxsense in the plane: a 2D diffusion–advection field watched by sensor vehicles.

`PlaneScenario` holds the model (`Grid`, `PlaneProcess` with a `ConstantWind` or a
`Swirl`, a `Blob` initial field), the sensors (`RadialSmoothedBox` at `positions`), the
vehicles' limits (`Vehicles`) and a guidance law (`FixedVehicles`, `LargestError` — Case 1,
`ErrorGradient` — Case 2), optionally a `PlaneFilter` and a `PlaneNoise`; `simulate` runs
it and returns a `PlaneTrajectory`, `run_ensemble` a Monte Carlo ensemble of noisy runs.

Names load on first use (PEP 562), as in `jaxsense`: the command line imports no JAX
before it has parsed its arguments.
"""

import importlib as _importlib

_HOMES = {
    "_design": ("PlaneDesign", "optimal_path", "optimal_placement", "receding_horizon"),
    "_filtering": ("PlaneFilter",),
    "_grid": ("ConstantWind", "Grid", "Swirl"),
    "_montecarlo": ("run_ensemble",),
    "_noise": ("PlaneNoise",),
    "_guidance": (
        "AbstractPlanePolicy",
        "ErrorGradient",
        "FixedVehicles",
        "LargestError",
        "PlannedVelocities",
    ),
    "_sensors": ("RadialNoiseProfile", "RadialSmoothedBox"),
    "_simulate": ("Blob", "PlaneProcess", "PlaneScenario", "PlaneTrajectory", "simulate"),
    "_vehicles": ("Vehicles",),
}
_WHERE = {name: module for module, names in _HOMES.items() for name in names}
__all__ = sorted(_WHERE)


def __getattr__(name):
    if name in _WHERE:
        value = getattr(_importlib.import_module(f".{_WHERE[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
