"""Piecewise-linear (P1) Galerkin discretisation of `[0, l]` with Dirichlet ends.

The unknowns are the coefficients of the `n - 1` interior hat functions
`phi_1 ... phi_{n-1}` of the paper's section 4. The constant matrices are integrated by a
composite Gauss-Legendre rule with `quadrature_order` points per element (exact for
them). The sensor-dependent integrals follow `sensor_rule`: `"exact"` (the default)
integrates them piece by piece between the mesh nodes and the breakpoints of the shaping
functions, exactly and smoothly in the sensor positions; `"gauss"` is the paper's
composite rule, whose result is only piecewise smooth in the positions (docs/reproduction.md §5).
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._defaults import LIBRARY, SENSOR_RULES
from ._space import AbstractSpace


class Mesh(AbstractSpace):
    """A uniform mesh of `n_elements` elements on `[0, length]` with a quadrature rule.

    All fields are static: they fix array shapes, so changing one recompiles. The
    unknowns are the `n_elements - 1` interior nodes (`x = 0` at both ends). The fields,
    which are also the constructor's arguments (in this order):

    Attributes:
        n_elements: the number of elements, an integer `>= 2` (the scenario's default is
            `LIBRARY["elements"]` = 80).
        length: the domain length `l`, `> 0` (default `LIBRARY["length"]` = 1).
        quadrature_order: Gauss points per element, 2..64 (default
            `LIBRARY["quadrature"]` = 2, exact for `M`, `K` and the advection matrix).
        sensor_rule: how the sensor integrals are computed: `"exact"` (default,
            `LIBRARY["sensor_rule"]`, piecewise-exact on the supports) or `"gauss"` (the
            paper's composite rule).

    Returns:
        (Mesh): a pytree of static fields; `h` is the element size, `n_unknowns` the
            number of unknowns.

    Raises:
        ValueError: if `n_elements` is not an integer `>= 2`, `length` not a finite value
            `> 0`, `quadrature_order` not an integer in 2..64, or `sensor_rule` not
            `"exact"` or `"gauss"`.

    Examples:
        >>> import jaxsense as js
        >>> mesh = js.Mesh(8)
        >>> mesh.n_unknowns, mesh.h
        (7, 0.125)
        >>> js.Mesh(1)
        Traceback (most recent call last):
        ...
        ValueError: n_elements=1 is invalid: need an integer >= 2 (one interior node at least)
    """

    dimension: ClassVar[int] = 1

    n_elements: int = eqx.field(static=True)
    length: float = eqx.field(static=True, default=LIBRARY["length"])
    quadrature_order: int = eqx.field(static=True, default=LIBRARY["quadrature"])
    sensor_rule: str = eqx.field(static=True, default=LIBRARY["sensor_rule"])

    def __check_init__(self):
        if self.sensor_rule not in SENSOR_RULES:
            raise ValueError(
                f"sensor_rule={self.sensor_rule!r} is invalid: choose one of {SENSOR_RULES} "
                "('exact': piecewise-exact on the supports; 'gauss': the paper's composite "
                "rule with quadrature_order points per element)"
            )
        if not isinstance(self.n_elements, int | np.integer) or self.n_elements < 2:
            raise ValueError(
                f"n_elements={self.n_elements!r} is invalid: need an integer >= 2 "
                "(one interior node at least)"
            )
        if not np.isfinite(self.length) or self.length <= 0:
            raise ValueError(f"length={self.length!r} is invalid: need a finite value > 0")
        # One point per element under-integrates the mass matrix (h/4 tridiag(1, 2, 1),
        # condition number ~ n^2), which makes the system needlessly stiff.
        if (
            not isinstance(self.quadrature_order, int | np.integer)
            or not 2 <= self.quadrature_order <= 64
        ):
            raise ValueError(
                f"quadrature_order={self.quadrature_order!r} is invalid: need an integer "
                "number of Gauss points per element in 2..64 (2 integrates M, K and the "
                "advection matrix exactly)"
            )

    @property
    def h(self) -> float:
        """Element width `l / n`."""
        return self.length / self.n_elements

    @property
    def n_unknowns(self) -> int:
        """Number of interior nodes, `n - 1`."""
        return self.n_elements - 1

    def nodes(self) -> Float[Array, " n_unknowns"]:
        """Coordinates of the interior nodes `i l / n`, `i = 1 ... n-1`."""
        return jnp.arange(1, self.n_elements) * self.h

    def quadrature(self) -> tuple[Float[Array, "n_elements q"], Float[Array, "n_elements q"]]:
        """Composite Gauss-Legendre points and weights, one row per element."""
        tau, w = np.polynomial.legendre.leggauss(self.quadrature_order)
        left = np.arange(self.n_elements)[:, None] * self.h
        points = left + 0.5 * self.h * (1.0 + tau)[None, :]
        weights = np.broadcast_to(0.5 * self.h * w, points.shape)
        return jnp.asarray(points), jnp.asarray(weights)

    def local_basis(self) -> tuple[Float[Array, "q 2"], Float[Array, " 2"]]:
        """Values at the Gauss points of the element's two hats, and their slopes.

        Column 0 is the hat of the element's left node, column 1 of its right node.
        """
        tau, _ = np.polynomial.legendre.leggauss(self.quadrature_order)
        values = np.stack([0.5 * (1.0 - tau), 0.5 * (1.0 + tau)], axis=1)
        slopes = np.array([-1.0, 1.0]) / self.h
        return jnp.asarray(values), jnp.asarray(slopes)


class Tridiagonal(eqx.Module):
    """A tridiagonal matrix by its bands: `lower[i] = A[i, i-1]`, `upper[i] = A[i, i+1]`.

    The convention (`lower[0] = upper[-1] = 0`) is that of `jax.lax.linalg.tridiagonal_solve`.

    Examples:
        >>> import jax.numpy as jnp
        >>> import jaxsense as js
        >>> a = js.Tridiagonal(jnp.array([0.0, 1.0, 1.0]), jnp.array([2.0, 2.0, 2.0]),
        ...                    jnp.array([1.0, 1.0, 0.0]))
        >>> a.to_dense().tolist()
        [[2.0, 1.0, 0.0], [1.0, 2.0, 1.0], [0.0, 1.0, 2.0]]
        >>> a.matvec(jnp.ones(3)).tolist()
        [3.0, 4.0, 3.0]
        >>> a.solve(jnp.ones((3, 1))).ravel().tolist()
        [0.5, 0.0, 0.5]
    """

    lower: Float[Array, "... n"]
    diagonal: Float[Array, "... n"]
    upper: Float[Array, "... n"]

    def to_dense(self) -> Float[Array, "n n"]:
        return (
            jnp.diag(self.diagonal)
            + jnp.diag(self.lower[1:], k=-1)
            + jnp.diag(self.upper[:-1], k=1)
        )

    def matvec(self, x: Float[Array, "... n"]) -> Float[Array, "... n"]:
        """`A x` in O(n), over the last axis of `x`."""
        zero = jnp.zeros_like(x[..., :1])
        below = jnp.concatenate([zero, x[..., :-1]], axis=-1)
        above = jnp.concatenate([x[..., 1:], zero], axis=-1)
        return self.lower * below + self.diagonal * x + self.upper * above

    def solve(self, rhs: Float[Array, "n k"]) -> Float[Array, "n k"]:
        """`A^-1 rhs` in O(n k) (Thomas algorithm; no pivoting, fine for M)."""
        return jax.lax.linalg.tridiagonal_solve(self.lower, self.diagonal, self.upper, rhs)

    def __add__(self, other: Tridiagonal) -> Tridiagonal:
        return Tridiagonal(
            self.lower + other.lower, self.diagonal + other.diagonal, self.upper + other.upper
        )

    def __rmul__(self, scale) -> Tridiagonal:
        return Tridiagonal(scale * self.lower, scale * self.diagonal, scale * self.upper)


def assemble_tridiagonal(local: Float[Array, "n_elements 2 2"]) -> Tridiagonal:
    """Sum element matrices into the interior-node bands (boundary rows dropped)."""
    diagonal = local[:-1, 1, 1] + local[1:, 0, 0]
    upper = jnp.concatenate([local[1:-1, 0, 1], jnp.zeros(1, local.dtype)])
    lower = jnp.concatenate([jnp.zeros(1, local.dtype), local[1:-1, 1, 0]])
    return Tridiagonal(lower, diagonal, upper)


def assemble_weighted_mass(
    mesh: Mesh, coefficient: Float[ArrayLike, "n_elements q"] | float = 1.0
) -> Tridiagonal:
    """Bands of `W_ij = ∫ kappa(xi) phi_i phi_j dxi` for `kappa` given at the Gauss points.

    With `kappa = 1` this is the mass matrix `M`; with `kappa = sum_k c_k^2` it is the
    observer matrix `Q(s)` of `C*C` (section 2.2 with `L = C*`).

    Arguments:
        mesh: the mesh (`Mesh`): its elements, Gauss points and P1 basis.
        coefficient: `kappa` at the Gauss points, shape `(n_elements, q)` with `q` the mesh's
            `quadrature_order`, or a scalar (broadcast); default 1 (the mass matrix).

    Returns:
        (Tridiagonal): the bands of `W`, each of shape `(n_unknowns,)`, in units of length
            (`∫ dxi` times `kappa`).

    Examples:
        >>> import jaxsense as js
        >>> weighted = js.assemble_weighted_mass(js.Mesh(4), 2.0)
        >>> (weighted.to_dense() * 24).tolist()  # 2 h/6 tridiag(1, 4, 1), h = 1/4
        [[8.0, 2.0, 0.0], [2.0, 8.0, 2.0], [0.0, 2.0, 8.0]]
    """
    _, weights = mesh.quadrature()
    values, _ = mesh.local_basis()
    kw = weights * jnp.asarray(coefficient, dtype=weights.dtype)
    local = jnp.einsum("eq,qa,qb->eab", kw, values, values)
    return assemble_tridiagonal(local)


def assemble_mass(mesh: Mesh) -> Tridiagonal:
    """Mass (Gram) matrix `M_ij = ∫ phi_i phi_j`; equals `h/6 tridiag(1, 4, 1)`.

    Arguments:
        mesh: the mesh (`Mesh`).

    Returns:
        (Tridiagonal): the bands of `M`, each of shape `(n_unknowns,)` (units of length).

    Examples:
        >>> import jaxsense as js
        >>> mass = js.assemble_mass(js.Mesh(4))
        >>> mass.diagonal.shape
        (3,)
        >>> (mass.to_dense() * 24).tolist()  # h = 1/4
        [[4.0, 1.0, 0.0], [1.0, 4.0, 1.0], [0.0, 1.0, 4.0]]
    """
    return assemble_weighted_mass(mesh)


def assemble_stiffness(mesh: Mesh) -> Tridiagonal:
    """Stiffness matrix `K_ij = ∫ phi_i' phi_j'`; equals `1/h tridiag(-1, 2, -1)`.

    Arguments:
        mesh: the mesh (`Mesh`).

    Returns:
        (Tridiagonal): the bands of `K`, each of shape `(n_unknowns,)` (units of 1/length).

    Examples:
        >>> import jaxsense as js
        >>> (js.assemble_stiffness(js.Mesh(4)).to_dense() / 4).tolist()  # 1/h = 4
        [[2.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 2.0]]
    """
    _, weights = mesh.quadrature()
    _, slopes = mesh.local_basis()
    length = jnp.sum(weights, axis=1)
    local = length[:, None, None] * slopes[None, :, None] * slopes[None, None, :]
    return assemble_tridiagonal(local)


def assemble_advection(mesh: Mesh) -> Tridiagonal:
    """Advection matrix `G_ij = ∫ phi_j' phi_i`, the weak form of `x_xi` tested with `phi_i`.

    This is the transpose of the paper's printed `L^n_ij = ∫ phi_i' phi_j`
    (docs/reproduction.md §1): with `G`, `-a2 G` transports the field towards `xi = l`
    when `a2 > 0`. It equals `1/2 tridiag(-1, 0, 1)` and is skew-symmetric.

    Arguments:
        mesh: the mesh (`Mesh`).

    Returns:
        (Tridiagonal): the bands of `G`, each of shape `(n_unknowns,)` (dimensionless).

    Examples:
        >>> import jaxsense as js
        >>> (js.assemble_advection(js.Mesh(4)).to_dense() * 2).tolist()
        [[0.0, 1.0, 0.0], [-1.0, 0.0, 1.0], [0.0, -1.0, 0.0]]
    """
    _, weights = mesh.quadrature()
    values, slopes = mesh.local_basis()
    # local[e, a, b] = ∫_e phi_b' phi_a
    local = jnp.einsum("eq,qa,b->eab", weights, values, slopes)
    return assemble_tridiagonal(local)


def assemble_weighted_stiffness(
    mesh: Mesh, coefficient: Float[ArrayLike, "n_elements q"] | float
) -> Tridiagonal:
    """Bands of `K_ij = ∫ kappa(xi) phi_i' phi_j' dxi` for `kappa` given at the Gauss points.

    With `kappa = a1(xi)` it is the stiffness of the divergence-form diffusion
    `(a1 x_xi)_xi`; the mesh's composite Gauss rule integrates it exactly for `kappa` a
    polynomial of degree `2 q - 1` on each element, and otherwise with an error that
    leaves the P1 element's order (2 in the L2 error) intact.

    Arguments:
        mesh: the mesh (`Mesh`): its elements, Gauss points and P1 basis.
        coefficient: `kappa` at the Gauss points, shape `(n_elements, q)` with `q` the
            mesh's `quadrature_order`, or a scalar (broadcast).

    Returns:
        (Tridiagonal): the bands, each of shape `(n_unknowns,)` (units of `kappa` per
            length).

    Examples:
        >>> import jaxsense as js
        >>> mesh = js.Mesh(4)
        >>> stiffness = js.assemble_weighted_stiffness(mesh, 2.0)
        >>> (stiffness.to_dense() / 8).tolist()  # 2/h tridiag(-1, 2, -1), h = 1/4
        [[2.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 2.0]]
    """
    _, weights = mesh.quadrature()
    _, slopes = mesh.local_basis()
    length = jnp.sum(weights * jnp.asarray(coefficient, dtype=weights.dtype), axis=1)
    local = length[:, None, None] * slopes[None, :, None] * slopes[None, None, :]
    return assemble_tridiagonal(local)


def assemble_weighted_advection(
    mesh: Mesh, coefficient: Float[ArrayLike, "n_elements q"] | float
) -> Tridiagonal:
    """Bands of `G_ij = ∫ kappa(xi) phi_j' phi_i dxi` for `kappa` given at the Gauss points.

    With `kappa = a2(xi)` it is the weak form of `a2 x_xi` tested with `phi_i` (the
    orientation of `assemble_advection`); it is skew-symmetric only for constant `kappa`
    (its symmetric part is `-1/2 ∫ kappa' phi_i phi_j`).

    Arguments:
        mesh: the mesh (`Mesh`): its elements, Gauss points and P1 basis.
        coefficient: `kappa` at the Gauss points, shape `(n_elements, q)` with `q` the
            mesh's `quadrature_order`, or a scalar (broadcast).

    Returns:
        (Tridiagonal): the bands, each of shape `(n_unknowns,)` (units of `kappa`).

    Examples:
        >>> import jaxsense as js
        >>> (js.assemble_weighted_advection(js.Mesh(4), 2.0).to_dense()).tolist()
        [[0.0, 1.0, 0.0], [-1.0, 0.0, 1.0], [0.0, -1.0, 0.0]]
    """
    _, weights = mesh.quadrature()
    values, slopes = mesh.local_basis()
    kw = weights * jnp.asarray(coefficient, dtype=weights.dtype)
    local = jnp.einsum("eq,qa,b->eab", kw, values, slopes)
    return assemble_tridiagonal(local)


def interpolate(mesh: Mesh, function) -> Float[Array, " n_unknowns"]:
    """Nodal interpolant: coefficients `X_i = f(xi_i)` at the interior nodes.

    In 1D the `H_0^1`-orthogonal projection `P_n` onto the P1 space (the paper's choice)
    coincides with the nodal interpolant for any `f` in `H_0^1` (docs/reproduction.md §4).

    Arguments:
        mesh: the mesh (`Mesh`) whose interior nodes `xi_i = i h` are sampled.
        function (Callable[[Array], Array]): `f(xi)`, a JAX-traceable callable mapping an array of
            positions (units of length, shape `(n_unknowns,)`) to the field's values there, same
            shape.

    Returns:
        The coefficients `X_i = f(xi_i)`, shape `(n_unknowns,)`.

    Examples:
        >>> import jaxsense as js
        >>> js.interpolate(js.Mesh(4), lambda xi: xi * (1 - xi)).tolist()
        [0.1875, 0.25, 0.1875]
    """
    return jnp.asarray(function(mesh.nodes()))


def evaluate(
    mesh: Mesh, coefficients: Float[Array, " n_unknowns"], points: Float[ArrayLike, "..."]
) -> Float[Array, "..."]:
    """Value of the Galerkin field `sum_i X_i phi_i` at arbitrary points of `[0, l]`.

    Arguments:
        mesh: the mesh (`Mesh`) the coefficients belong to.
        coefficients: the nodal values `X_i` at the interior nodes, shape `(n_unknowns,)`.
        points: where to evaluate, in units of length, any shape; the field is 0 at `0` and
            `l`, and points outside `[0, l]` take the end values (`jnp.interp`), i.e. 0.

    Returns:
        The field's values at `points` (piecewise-linear interpolation), same shape as
            `points`.

    Examples:
        >>> import jax.numpy as jnp
        >>> import jaxsense as js
        >>> mesh = js.Mesh(4)
        >>> x = js.interpolate(mesh, lambda xi: xi * (1 - xi))
        >>> js.evaluate(mesh, x, jnp.array([0.0, 0.125, 0.5, 1.0])).tolist()  # 0 at the ends
        [0.0, 0.09375, 0.25, 0.0]
    """
    full = jnp.concatenate([jnp.zeros(1), coefficients, jnp.zeros(1)]).astype(coefficients.dtype)
    grid = jnp.arange(mesh.n_elements + 1) * mesh.h
    return jnp.interp(jnp.asarray(points), grid, full)


def at_quadrature(
    mesh: Mesh, coefficients: Float[Array, " n_unknowns"]
) -> Float[Array, "n_elements q"]:
    """Values of the Galerkin field at the Gauss points of every element."""
    values, _ = mesh.local_basis()
    zero = jnp.zeros(1, coefficients.dtype)
    left = jnp.concatenate([zero, coefficients])
    right = jnp.concatenate([coefficients, zero])
    return left[:, None] * values[None, :, 0] + right[:, None] * values[None, :, 1]


def slope_per_element(
    mesh: Mesh, coefficients: Float[Array, " n_unknowns"]
) -> Float[Array, " n_elements"]:
    """Derivative of the Galerkin field, constant on each element."""
    zero = jnp.zeros(1, coefficients.dtype)
    full = jnp.concatenate([zero, coefficients, zero])
    return jnp.diff(full) / mesh.h


def load_vector(mesh: Mesh, values: Float[Array, "n_elements q"]) -> Float[Array, " n_unknowns"]:
    """Galerkin load vector `b_i = ∫ f phi_i` for `f` given at the Gauss points."""
    basis, _ = mesh.local_basis()
    _, weights = mesh.quadrature()
    local = jnp.einsum("eq,qa->ea", weights * values, basis)
    return local[:-1, 1] + local[1:, 0]


def integrate(mesh: Mesh, values: Float[Array, "n_elements q"]) -> Float[Array, ""]:
    """`∫_0^l f` for `f` given at the Gauss points."""
    _, weights = mesh.quadrature()
    return jnp.sum(weights * values)
