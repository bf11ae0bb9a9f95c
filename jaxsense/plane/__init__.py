"""jaxsense in the plane: a 2D diffusion–advection field watched by sensor vehicles.

`PlaneScenario` holds the model (`Grid`, `PlaneProcess` with a `ConstantWind` or a
`Swirl`, a `Blob` initial field), the sensors (`RadialSmoothedBox` at `positions`), the
vehicles' limits (`Vehicles`) and a guidance law (`FixedVehicles`, `LargestError` — Case 1,
`ErrorGradient` — Case 2); `simulate` runs it and returns a `PlaneTrajectory`.
"""

from ._grid import ConstantWind, Grid, Swirl
from ._guidance import AbstractPlanePolicy, ErrorGradient, FixedVehicles, LargestError
from ._sensors import RadialNoiseProfile, RadialSmoothedBox
from ._simulate import Blob, PlaneProcess, PlaneScenario, PlaneTrajectory, simulate
from ._vehicles import Vehicles

__all__ = [
    "AbstractPlanePolicy",
    "Blob",
    "ConstantWind",
    "ErrorGradient",
    "FixedVehicles",
    "Grid",
    "LargestError",
    "PlaneProcess",
    "PlaneScenario",
    "PlaneTrajectory",
    "RadialNoiseProfile",
    "RadialSmoothedBox",
    "Swirl",
    "Vehicles",
    "simulate",
]
