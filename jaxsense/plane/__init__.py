"""jaxsense in the plane: a 2D diffusion–advection field watched by sensor vehicles.

A plane scenario is the one `jaxsense.Scenario`, built from the plane's `Sensors`
(`RadialSmoothedBox` supports at `positions`): its space is a `Grid`, its process a
`PlaneProcess` (a `ConstantWind`, a `Swirl` or any `WindField`, a `Blob` initial field;
`a1`, `a3` and the initial fields may vary, as functions or `PiecewiseBilinear` values, and
a source may drive it), its motion the vehicles' limits (`Vehicles`), its law one of
`FixedGuidance`, `SwitchingGuidance` (Case 1),
`LyapunovGuidance` (Case 2), `OpenLoopGuidance` (the line's names), its time stepping a
`SolverSettings(dt, control_period)`, optionally with a `PlaneFilter` as observer and a
`PlaneNoise`. `jaxsense.simulate` (or `plane.simulate`) runs it and returns a
`PlaneTrajectory`, `jaxsense.run_ensemble` a Monte Carlo ensemble of noisy runs.
`PlaneScenario(...)`, the older constructor, still builds one, with a `DeprecationWarning`.

Names load on first use (PEP 562), as in `jaxsense`: the command line imports no JAX
before it has parsed its arguments. The plane's old names of the laws (`_DEPRECATED`) are
the new classes under another name: reading one warns `DeprecationWarning` naming the new
one (docs/architecture.md, "One vocabulary").
"""

import importlib as _importlib

_HOMES = {
    "_coefficients": ("PiecewiseBilinear",),
    "_design": ("PlaneDesign", "optimal_path", "optimal_placement", "receding_horizon"),
    "_filtering": ("PlaneFilter",),
    "_grid": ("ConstantWind", "Grid", "Swirl", "WindField"),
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
    "_process": ("Blob", "PlaneProcess"),
    "_scenario": ("PlaneScenario", "Sensors", "SolverSettings"),
    "_simulate": ("PlaneTrajectory", "simulate"),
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
