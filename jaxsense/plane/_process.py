"""The plane's process: `x_t = ∇·(a1 ∇x) - a2(ξ)·∇x - a3 x + f` on a rectangle with a
Dirichlet boundary, and its default initial field (a Gaussian `Blob`). Coefficients that
vary with position and the source are assembled in `_coefficients`."""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float

from .._checks import StaticFunction, check_scalar, float_leaf, is_concrete
from .._defaults import PLANE
from ._coefficients import PiecewiseBilinear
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
    """`x_t = ∇·(a1 ∇x) - a2(ξ)·∇x - a3 x + f(ξ, η, t)` with Dirichlet boundary and `x(0)`
    given.

    The model is nondimensional, like the line's: lengths in units of the domain, times
    in the same time units. `a1` and `a3` are scalars (the fast path: the diffusion is
    diagonal in the sine modes and integrated exactly), functions of position or
    `PiecewiseBilinear` values (array leaves that `jax.grad` and `jax.vmap` go through),
    assembled by a tensor Gauss rule of `quadrature_order` points per axis (the general
    path, `_coefficients`: the same cost per step; `docs/guide/plane.md`). The known input
    `f` (the `b2 u` of (2.1)) drives the true field and, since the observer knows it, the
    estimate alike: the error does not see it.

    Arguments:
        diffusion (float | ArrayLike | Callable | PiecewiseBilinear): `a1 > 0`, a scalar,
            a function `(ξ, η) -> a1` of arrays of positions, or a `PiecewiseBilinear`
            (default `PLANE["diffusion"]` = 5e-3).
        decay (float | ArrayLike | Callable | PiecewiseBilinear): `a3 >= 0`, likewise
            (default `PLANE["decay"]` = 3e-3).
        wind (ConstantWind | Swirl | WindField | None): the velocity field `a2(ξ)`
            (default `ConstantWind()`, `PLANE["wind"]` = (0.15, 0.05)); `WindField` takes
            any velocity function.
        initial (Callable | PiecewiseBilinear | None): `x(0)` as a function `(ξ, η, lx,
            ly)` or a `PiecewiseBilinear` (default `Blob()`, a Gaussian at
            `PLANE["blob_center"]`).
        initial_estimate (Callable | PiecewiseBilinear | None): `x̂(0)`, likewise
            (default `None`: `x̂(0) = 0`, the paper's).
        source (Callable | None): the known input `f(ξ, η, t)`, a function of arrays of
            positions and a time (default `None`: none).
        quadrature_order (int): Gauss points per axis and element for varying `a1`, `a3`
            and the source, 1..8 (default `PLANE["coefficient_quadrature"]` = 4; static).

    Returns:
        (PlaneProcess): a pytree; scalar coefficients are float leaves (differentiable);
            `constant_coefficients` says whether `a1` and `a3` are scalars.

    Raises:
        ValueError: if `diffusion` is not `> 0` or `decay` not `>= 0` (a scalar, or a
            `PiecewiseBilinear`'s values), a coefficient is an array (give a
            `PiecewiseBilinear`) or not finite, or `quadrature_order` not in 1..8. A
            function's values are checked where the scenario's grid samples them
            (`Scenario`).
        TypeError: if `wind` is not a `ConstantWind`, `Swirl` or `WindField`, an initial
            field not a function or a `PiecewiseBilinear`, or `source` not a function or
            `None`.

    Examples:
        >>> import jax.numpy as jnp
        >>> import jaxsense as js
        >>> from jaxsense import plane
        >>> process = plane.PlaneProcess(wind=plane.Swirl())
        >>> scenario = js.Scenario(plane.Sensors(), process=process, mesh=plane.Grid(8, 8),
        ...                        t_final=0.5, num_saves=3)
        >>> js.simulate(scenario).error_norms.shape
        (3,)
        >>> soil = plane.PlaneProcess(diffusion=lambda xi, eta: 5e-3 * (1 + eta),
        ...                           source=lambda xi, eta, t: jnp.exp(-t) * jnp.sin(jnp.pi * xi))
        >>> soil.constant_coefficients
        False
        >>> plane.PlaneProcess(diffusion=0.0)
        Traceback (most recent call last):
        ...
        ValueError: diffusion=0.0 is invalid: need a finite scalar > 0
    """

    diffusion: Float[ArrayLike, ""] | Callable
    decay: Float[ArrayLike, ""] | Callable
    wind: ConstantWind | Swirl | WindField
    initial: Callable  # (ξ, η, lx, ly) -> x(0) at those points; a Blob by default
    initial_estimate: Callable | None = None  # x̂(0), likewise; None: 0
    source: Callable | None = None  # (ξ, η, t) -> f there
    quadrature_order: int = eqx.field(static=True, default=PLANE["coefficient_quadrature"])

    def __init__(
        self,
        diffusion=PLANE["diffusion"],
        decay=PLANE["decay"],
        wind=None,
        initial=None,
        initial_estimate=None,
        source=None,
        quadrature_order: int = PLANE["coefficient_quadrature"],
    ):
        self.diffusion = _coefficient("diffusion", diffusion)
        self.decay = _coefficient("decay", decay)
        self.wind = ConstantWind() if wind is None else wind
        self.initial = Blob() if initial is None else _field("initial", initial)
        self.initial_estimate = (
            None if initial_estimate is None else _field("initial_estimate", initial_estimate)
        )
        self.source = None if source is None else _field("source", source, of="(ξ, η, t)")
        if not isinstance(quadrature_order, int | np.integer) or not 1 <= quadrature_order <= 8:
            raise ValueError(
                f"quadrature_order={quadrature_order!r} is invalid: need an integer in 1..8"
            )
        self.quadrature_order = int(quadrature_order)

    def __check_init__(self):
        for name in ("diffusion", "decay"):
            value = getattr(self, name)
            positive = name == "diffusion"
            if isinstance(value, PiecewiseBilinear):
                if is_concrete(value.values):
                    v = np.asarray(value.values)
                    if not (np.all(v > 0) if positive else np.all(v >= 0)):
                        raise ValueError(
                            f"{name}=PiecewiseBilinear(...) is invalid: need every value "
                            f"{'> 0' if positive else '>= 0'}, and its least is {v.min()!r}"
                        )
            elif not callable(value):
                check_scalar(name, value, positive=positive, nonnegative=not positive)
        if not isinstance(self.wind, ConstantWind | Swirl | WindField):
            raise TypeError(
                f"wind={self.wind!r} is invalid: need a ConstantWind, a Swirl or a WindField"
            )

    @property
    def constant_coefficients(self) -> bool:
        """Whether `a1` and `a3` are scalars (the fast path)."""
        return not (callable(self.diffusion) or callable(self.decay))


def _coefficient(name: str, value):
    """A coefficient: a scalar (a float leaf, as always), a `PiecewiseBilinear` (or any
    module field, with its leaves) or a plain function (static)."""
    if isinstance(value, eqx.Module) and callable(value):
        return value
    if callable(value) and not isinstance(value, jax.Array | np.ndarray):
        return StaticFunction(value)
    if is_concrete(value) and np.ndim(value) != 0:
        raise ValueError(
            f"{name} is invalid: an array of shape {np.shape(value)} was given; need a scalar, "
            "a function (ξ, η) -> values or PiecewiseBilinear(values) (values at equally "
            "spaced knots of the rectangle, edges included)"
        )
    return float_leaf(value)


def _field(name: str, value, *, of: str = "(ξ, η, lx, ly)"):
    if isinstance(value, eqx.Module) and callable(value):
        return value
    if callable(value) and not isinstance(value, jax.Array | np.ndarray):
        return StaticFunction(value)
    arrays = "" if name == "source" else " or PiecewiseBilinear(values) (values at knots)"
    shown = f"an array of shape {np.shape(value)}" if np.ndim(value) else repr(value)
    raise TypeError(f"{name}={shown} is invalid: need a function of {of}{arrays}")
