"""Galerkin vector fields of the true state, the estimate and the sensors; the functional V.

With `L = C*` the Galerkin system of section 4 is

    M X'    = A X,                         A = -a1 K - a2 G - a3 M,
    M Xhat' = A Xhat + Q(s) (X - Xhat),    Q(s)_ij = sum_k ∫ c_k^2 phi_i phi_j,
    s'      = policy velocity,

so the error `E = X - Xhat` obeys `M E' = (A - Q(s)) E` (3.6). In the noise-free setting
the nominal process (3.9) equals the true one, so `ebar = e` drives Case 2.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .fem import (
    Mesh,
    assemble_advection,
    assemble_mass,
    assemble_stiffness,
    at_quadrature,
    integrate,
    slope_per_element,
)
from .guidance import AbstractGuidance, LyapunovGuidance
from .problem import Process, Scenario
from .sensors import AbstractShape, admissible_bounds, apply_observer_gain, coverage


def assemble_system(mesh: Mesh, process: Process) -> Float[Array, "n n"]:
    """The Galerkin operator `A = -a1 K - a2 G - a3 M` (dense)."""
    return (
        -process.diffusion * assemble_stiffness(mesh).to_dense()
        - process.advection * assemble_advection(mesh).to_dense()
        - process.decay * assemble_mass(mesh).to_dense()
    )


class Observer(eqx.Module):
    """The assembled coupled system for one scenario; `vector_field` has diffrax's signature."""

    mesh: Mesh
    shape: AbstractShape
    policy: AbstractGuidance
    mass: Float[Array, "n n"]
    generator: Float[Array, "n n"]  # M^-1 A
    mass_inverse: Float[Array, "n n"]
    lower: Float[Array, ""]
    upper: Float[Array, ""]

    def __init__(self, scenario: Scenario):
        self.mesh = scenario.mesh
        self.shape = scenario.sensors.shape
        self.policy = scenario.policy
        self.mass = assemble_mass(self.mesh).to_dense()
        # Dense inverse is exact enough (M is well conditioned: cond <= 3) and makes the
        # vector field two small matvecs.
        self.mass_inverse = jnp.linalg.inv(self.mass)
        self.generator = self.mass_inverse @ assemble_system(self.mesh, scenario.process)
        self.lower, self.upper = admissible_bounds(self.mesh.length, self.shape.half_width)

    def admissible(self, positions: Float[Array, " m"]) -> Float[Array, " m"]:
        """Positions clipped into `[dxi, l - dxi]`."""
        return jnp.clip(positions, self.lower, self.upper)

    def vector_field(self, t, y: dict, args) -> dict:
        """Right-hand side for `y = {state, estimate, positions, cost}`.

        The sensors move with the policy velocity, projected so that no sensor leaves
        `[dxi, l - dxi]` (a sensor on the bound may only move inwards). `cost` accumulates
        `∫ ||e||^2 dt` so the time-integrated error is differentiable at solver accuracy.
        """
        positions = self.admissible(y["positions"])
        error = y["state"] - y["estimate"]
        injection = self.mass_inverse @ apply_observer_gain(self.mesh, self.shape, positions, error)
        velocity = self.policy.velocity(self.mesh, self.shape, positions, error)
        blocked = ((y["positions"] <= self.lower) & (velocity < 0)) | (
            (y["positions"] >= self.upper) & (velocity > 0)
        )
        return {
            "state": self.generator @ y["state"],
            "estimate": self.generator @ y["estimate"] + injection,
            "positions": jnp.where(blocked, 0.0, velocity),
            "cost": error @ self.mass @ error,
        }


def error_norm(mass: Float[Array, "n n"], error: Float[Array, "... n"]) -> Float[Array, "..."]:
    """`||e|| = sqrt(E^T M E)`, the L2 norm of a Galerkin field."""
    return jnp.sqrt(jnp.einsum("...i,ij,...j->...", error, mass, error))


def lyapunov_functional(
    mesh: Mesh,
    process: Process,
    shape: AbstractShape,
    positions: Float[Array, " m"],
    error: Float[Array, " n"],
    policy: LyapunovGuidance | None = None,
) -> Float[Array, ""]:
    """`V = -<ebar, A_o(s) ebar>_g` of (3.12), `A_o = A - C*C`, for a Galerkin `ebar`.

    Integrating by parts with `ebar(0) = ebar(l) = 0`,

        V = a1 ∫ g ebar'^2 + ∫ (a1 g' + a2 g) ebar ebar' + a3 ∫ g ebar^2
            + ∫ g sum_k c_k^2 ebar^2,

    with `g'` from autodiff. For `g = 1`, `V = -(1/2) d/dt ||ebar||^2`: the rate at which the
    error norm falls.
    """
    points, _ = mesh.quadrature()
    weight = (policy or LyapunovGuidance()).weight_at
    g = weight(points)
    dg = jax.vmap(jax.vmap(jax.grad(lambda x: weight(x[None])[0])))(points)
    e = at_quadrature(mesh, error)
    de = slope_per_element(mesh, error)[:, None]
    integrand = (
        process.diffusion * g * de**2
        + (process.diffusion * dg + process.advection * g) * e * de
        + process.decay * g * e**2
        + g * coverage(mesh, shape, positions) * e**2
    )
    return integrate(mesh, integrand)
