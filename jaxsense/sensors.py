"""Spatially distributed sensors: shaping functions and the operators they induce.

Sensor `k`, centred at `s_k`, sees `[s_k - dxi, s_k + dxi]` (section 2.1) through the
output shaping function `c(xi; s_k)`; its measurement noise enters through
`d(xi; s_k) v_k(t)`. Everything here is a pure function of the positions, so `jax.grad`
gives `∂c/∂s` (the Case 2 law) and `∂Q/∂s` without hand derivation.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._checks import check_scalar, float_leaf, is_concrete
from .fem import Mesh, Tridiagonal, assemble_weighted_mass, at_quadrature, load_vector


class AbstractShape(eqx.Module):
    """A shaping function `f(xi; s)` supported on `|xi - s| <= half_width`."""

    half_width: eqx.AbstractVar[Float[ArrayLike, ""]]

    @abc.abstractmethod
    def __call__(self, xi: Float[ArrayLike, "..."], center: Float[ArrayLike, "..."]) -> Array:
        """Value at `xi` of the shape centred at `center` (broadcasting)."""


class SmoothedBox(AbstractShape):
    """The cubic-smoothed box `c(xi; s)` of section 2.1.

    `c = 1` on `|xi - s| <= 0.6 dxi`; on the ramps `c = 1 - 3 z^2 + 2 z^3` with
    `z = (|xi - s| - 0.6 dxi) / (0.4 dxi)`; `c = 0` beyond `dxi`. The ramp is the paper's
    `xi_r`/`xi_l` cubic written once with `|xi - s|`; it is C¹ with zero slope at both ends.
    """

    half_width: Float[ArrayLike, ""] = eqx.field(default=0.1, converter=float_leaf)
    flat_fraction: float = eqx.field(static=True, default=0.6)

    def __check_init__(self):
        check_scalar("half_width", self.half_width, positive=True)
        if not 0.0 <= self.flat_fraction < 1.0:
            raise ValueError(
                f"flat_fraction={self.flat_fraction!r} is invalid: need 0 <= value < 1"
            )

    def __call__(self, xi, center):
        distance = jnp.abs(jnp.asarray(xi) - jnp.asarray(center)) / self.half_width
        z = jnp.clip((distance - self.flat_fraction) / (1.0 - self.flat_fraction), 0.0, 1.0)
        return 1.0 - 3.0 * z**2 + 2.0 * z**3


class QuarticNoiseProfile(AbstractShape):
    """The measurement-noise shaping `d(xi; s)`, read continuously (NOTES item 2).

    `d = sigma_min + (sigma_max - sigma_min)(2 Xi^2 - Xi^4)` for `|Xi| <= 1`,
    `Xi = (xi - s) / dxi`, and `d = sigma_max` outside the support. This is the paper's
    quartic extended over the whole support: it reaches `sigma_max` with zero slope at
    `|Xi| = 1`, so `d` is C¹ and grows from the centre outwards, as the paper's text says.
    The printed cubic ramps (falling to 0 at the edge) and the `|Xi| <= 0.6` range would
    make `d` jump twice; they are not used.
    """

    half_width: Float[ArrayLike, ""] = eqx.field(default=0.1, converter=float_leaf)
    sigma_min: Float[ArrayLike, ""] = eqx.field(default=0.1, converter=float_leaf)
    sigma_max: Float[ArrayLike, ""] = eqx.field(default=1.0, converter=float_leaf)

    def __check_init__(self):
        check_scalar("half_width", self.half_width, positive=True)
        if is_concrete(self.sigma_min, self.sigma_max):
            lo, hi = float(self.sigma_min), float(self.sigma_max)
            if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 <= lo <= hi):
                raise ValueError(
                    f"sigma_min={self.sigma_min!r}, sigma_max={self.sigma_max!r} are invalid: "
                    "need finite 0 <= sigma_min <= sigma_max"
                )

    def __call__(self, xi, center):
        r = jnp.minimum(jnp.abs(jnp.asarray(xi) - jnp.asarray(center)) / self.half_width, 1.0)
        return self.sigma_min + (self.sigma_max - self.sigma_min) * (2.0 * r**2 - r**4)


def shapes_at_quadrature(
    mesh: Mesh, shape: AbstractShape, positions: Float[Array, " m"]
) -> Float[Array, "m n_elements q"]:
    """`c(xi_q; s_k)` at every Gauss point for every sensor."""
    points, _ = mesh.quadrature()
    return shape(points[None], positions[:, None, None])


def coverage(
    mesh: Mesh,
    shape: AbstractShape,
    positions: Float[Array, " m"],
    active: Float[Array, " m"] | None = None,
) -> Float[Array, "n_elements q"]:
    """`sum_k c(xi; s_k)^2` at the Gauss points: the multiplier of `C*C`.

    `active` (1 or 0 per sensor slot) switches sensors off, so that batches with different
    sensor counts can share one padded shape.
    """
    c2 = shapes_at_quadrature(mesh, shape, positions) ** 2
    if active is not None:
        c2 = c2 * active[:, None, None]
    return jnp.sum(c2, axis=0)


def assemble_observer_gain(
    mesh: Mesh,
    shape: AbstractShape,
    positions: Float[Array, " m"],
    active: Float[Array, " m"] | None = None,
) -> Tridiagonal:
    """Bands of `Q(s)_ij = sum_k ∫ c(xi; s_k)^2 phi_i phi_j dxi`, the Galerkin `C*C`."""
    return assemble_weighted_mass(mesh, coverage(mesh, shape, positions, active))


def apply_observer_gain(
    mesh: Mesh,
    shape: AbstractShape,
    positions: Float[Array, " m"],
    coefficients: Float[Array, " n_unknowns"],
    active: Float[Array, " m"] | None = None,
) -> Float[Array, " n_unknowns"]:
    """`Q(s) E` without forming `Q`: the load vector of `sum_k c_k^2 e`, O(n m)."""
    field = at_quadrature(mesh, coefficients)
    return load_vector(mesh, coverage(mesh, shape, positions, active) * field)


def noise_input_vectors(
    mesh: Mesh,
    shape: AbstractShape,
    noise_shape: AbstractShape,
    positions: Float[Array, " m"],
) -> Float[Array, "m n_unknowns"]:
    """Galerkin columns of `C* D(s)`: row `k` is `∫ c(xi; s_k) d(xi; s_k) phi_i dxi`.

    The observer injects `sum_k row_k v_k(t)` (the term `L D v` of (3.6) with `L = C*`).
    """
    points, _ = mesh.quadrature()
    c = shape(points[None], positions[:, None, None])
    d = noise_shape(points[None], positions[:, None, None])
    return jax.vmap(lambda f: load_vector(mesh, f))(c * d)


def output_error(
    shape: AbstractShape,
    noise_shape: AbstractShape | None,
    position: Float[ArrayLike, ""],
    points: Float[Array, " p"],
    error_values: Float[Array, " p"],
    noise: Float[ArrayLike, ""] = 0.0,
) -> Float[Array, " p"]:
    """Distributed output error `eps(xi; s) = c(xi; s) e(xi) + d(xi; s) v` (3.3)."""
    eps = shape(points, position) * error_values
    if noise_shape is not None:
        eps = eps + noise_shape(points, position) * noise
    return eps


def admissible_bounds(length: float, half_width) -> tuple[Array, Array]:
    """Centres whose support stays inside `[0, l]`: `[dxi, l - dxi]` (NOTES item 8)."""
    half_width = jnp.asarray(half_width)
    return half_width, length - half_width
