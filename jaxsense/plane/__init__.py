"""jaxsense in the plane: a 2D diffusion–advection field watched by sensor vehicles.

`PlaneScenario` holds the model (`Grid`, `PlaneProcess` with a `ConstantWind` or a
`Swirl`, a `Blob` initial field), the sensors (`RadialSmoothedBox` at `positions`), the
vehicles' limits (`Vehicles`) and a guidance law (`FixedGuidance`, `SwitchingGuidance` —
Case 1, `LyapunovGuidance` — Case 2, `OpenLoopGuidance`: the line's names), optionally a
`PlaneFilter` and a `PlaneNoise`; `simulate` runs it and returns a `PlaneTrajectory`,
`run_ensemble` a Monte Carlo ensemble of noisy runs.

Names load on first use (PEP 562), as in `jaxsense`: the command line imports no JAX
before it has parsed its arguments. The plane's old names of the laws (`_DEPRECATED`) are
the new classes under another name: reading one warns `DeprecationWarning` naming the new
one (docs/architecture.md, "One vocabulary").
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
        "FixedGuidance",
        "LyapunovGuidance",
        "OpenLoopGuidance",
        "SwitchingGuidance",
    ),
    "_sensors": ("RadialNoiseProfile", "RadialSmoothedBox"),
    "_simulate": ("Blob", "PlaneProcess", "PlaneScenario", "PlaneTrajectory", "simulate"),
    "_vehicles": ("Vehicles",),
}
_WHERE = {name: module for module, names in _HOMES.items() for name in names}
__all__ = sorted(_WHERE)

# Old name -> new name. Not in `__all__` and never cached in the module: every read warns.
_DEPRECATED = {
    "ErrorGradient": "LyapunovGuidance",
    "FixedVehicles": "FixedGuidance",
    "LargestError": "SwitchingGuidance",
    "PlannedVelocities": "OpenLoopGuidance",
}


def __getattr__(name):
    if name in _DEPRECATED:
        new = _DEPRECATED[name]
        import warnings

        warnings.warn(
            f"{__name__}.{name} is deprecated: use {__name__}.{new}",
            DeprecationWarning,
            stacklevel=2,
        )
        return __getattr__(new)
    if name in _WHERE:
        value = getattr(_importlib.import_module(f".{_WHERE[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
