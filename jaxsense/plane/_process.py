"""The plane's process: `x_t = ∇·(a1 ∇x) - a2(ξ)·∇x - a3 x` on a rectangle with a
Dirichlet boundary, and its default initial field (a Gaussian `Blob`)."""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float

from .._checks import check_scalar, float_leaf
from .._defaults import PLANE
from ._grid import ConstantWind, Swirl, WindField


class Blob(eqx.Module):
    """`x(0) = amplitude · sin(π ξ/lx) sin(π η/ly) · exp(-|ξ - centre|² / (2 width²))`: a
    Gaussian blob, made to vanish on the boundary as the paper's `sin · exp` does in 1D.

    Arguments:
        center (ArrayLike): the blob's centre `(ξ, η)`, in units of length (default
            `PLANE["blob_center"]` = (0.3, 0.4)).
        width (float | ArrayLike): its standard deviation, `> 0` (default
            `PLANE["blob_width"]` = 0.1).
        amplitude (float | ArrayLike): its height (default `PLANE["blob_amplitude"]` = 1).

    Returns:
        (Blob): the initial field, for `PlaneProcess(initial=...)`; calling it at
            `(ξ, η, lx, ly)` gives `x(0)` there.

    Raises:
        ValueError: if `width` is not a finite value `> 0`, `amplitude` not finite, or
            `center` not two coordinates.

    Examples:
        >>> from jaxsense import plane
        >>> blob = plane.Blob(center=(0.5, 0.5), width=0.2)
        >>> round(float(blob(0.5, 0.5)), 6), round(float(blob(0.0, 0.5)), 6)
        (1.0, 0.0)
        >>> plane.Blob(center=(0.5,))
        Traceback (most recent call last):
        ...
        ValueError: center=... is invalid: need two coordinates
    """

    center: Float[ArrayLike, "2"]
    width: Float[ArrayLike, ""]
    amplitude: Float[ArrayLike, ""]

    def __init__(
        self,
        center=PLANE["blob_center"],
        width=PLANE["blob_width"],
        amplitude=PLANE["blob_amplitude"],
    ):
        self.center = float_leaf(center)
        self.width = float_leaf(width)
        self.amplitude = float_leaf(amplitude)

    def __check_init__(self):
        check_scalar("width", self.width, positive=True)
        check_scalar("amplitude", self.amplitude)
        if np.shape(self.center) != (2,):
            raise ValueError(f"center={self.center!r} is invalid: need two coordinates")

    def __call__(self, xi, eta, lx=1.0, ly=1.0):
        r2 = (xi - self.center[0]) ** 2 + (eta - self.center[1]) ** 2
        bump = jnp.sin(jnp.pi * xi / lx) * jnp.sin(jnp.pi * eta / ly)
        return self.amplitude * bump * jnp.exp(-r2 / (2.0 * self.width**2))


class PlaneProcess(eqx.Module):
    """`x_t = ∇·(a1 ∇x) - a2(ξ)·∇x - a3 x` with Dirichlet boundary and `x(0)` given.

    The model is nondimensional, like the line's: lengths in units of the domain, times
    in the same time units.

    Arguments:
        diffusion (float | ArrayLike): `a1 > 0` (default `PLANE["diffusion"]` = 5e-3).
        decay (float | ArrayLike): `a3 >= 0` (default `PLANE["decay"]` = 3e-3).
        wind (ConstantWind | Swirl | WindField | None): the velocity field `a2(ξ)`
            (default `ConstantWind()`, `PLANE["wind"]` = (0.15, 0.05)); `WindField` takes
            any velocity function.
        initial (Callable | None): `x(0)` as a function `(ξ, η, lx, ly)` (default
            `Blob()`, a Gaussian at `PLANE["blob_center"]`).

    Returns:
        (PlaneProcess): a pytree; the coefficients are float leaves (differentiable).

    Raises:
        ValueError: if `diffusion` is not a finite value `> 0` or `decay` not `>= 0`, or
            either is a function or an array (coefficients that vary with position are
            the line's only, for now).
        TypeError: if `wind` is not a `ConstantWind`, `Swirl` or `WindField`, or `initial` is not
            callable.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import plane
        >>> process = plane.PlaneProcess(wind=plane.Swirl())
        >>> scenario = js.Scenario(plane.Sensors(), process=process, mesh=plane.Grid(8, 8),
        ...                        t_final=0.5, num_saves=3)
        >>> js.simulate(scenario).error_norms.shape
        (3,)
        >>> plane.PlaneProcess(diffusion=0.0)
        Traceback (most recent call last):
        ...
        ValueError: diffusion=0.0 is invalid: need a finite scalar > 0
    """

    diffusion: Float[ArrayLike, ""]
    decay: Float[ArrayLike, ""]
    wind: ConstantWind | Swirl | WindField
    initial: Callable  # (ξ, η, lx, ly) -> x(0) at those points; a Blob by default

    def __init__(self, diffusion=PLANE["diffusion"], decay=PLANE["decay"], wind=None, initial=None):
        for name, value in (("diffusion", diffusion), ("decay", decay)):
            if callable(value) or np.ndim(value) != 0:
                raise ValueError(
                    f"{name}={value!r} is invalid in the plane: coefficients that vary with "
                    "position are not supported yet in the plane (its engine is diagonal in "
                    "the sine modes of constant a1 and a3); need a scalar. The line's "
                    "Process takes functions of position and PiecewiseLinear values"
                )
        self.diffusion = float_leaf(diffusion)
        self.decay = float_leaf(decay)
        self.wind = ConstantWind() if wind is None else wind
        self.initial = Blob() if initial is None else initial

    def __check_init__(self):
        check_scalar("diffusion", self.diffusion, positive=True)
        check_scalar("decay", self.decay, nonnegative=True)
        if not isinstance(self.wind, ConstantWind | Swirl | WindField):
            raise TypeError(
                f"wind={self.wind!r} is invalid: need a ConstantWind, a Swirl or a WindField"
            )
        if not callable(self.initial):
            raise TypeError(f"initial={self.initial!r} is invalid: need a function (ξ, η, lx, ly)")
