"""Q1 Galerkin on a rectangle, applied through its tensor-product structure.

The rectangle `[0, lx] x [0, ly]` carries `nx x ny` equal elements; the unknowns are the
values at the `(nx - 1) x (ny - 1)` interior nodes (Dirichlet boundary), stored as a 2D
array `U[i, j]` (`i` along x). Q1 hats are products of the 1D P1 hats, so every constant
matrix is a sum of Kronecker products of 1D tridiagonal matrices (`jaxsense._fem`):

    M = Mx ⊗ My,    K = Kx ⊗ My + Mx ⊗ Ky,    (A ⊗ B) vec(U) = A U Bᵀ.

On a uniform mesh `K1` and `M1` share the discrete sine vectors as eigenvectors, so in the
orthonormal DST-I basis (`U = Sx Z Sy`) the mass matrix and the diffusion are diagonal:
`M⁻¹(a1 K + a3 M)` has the rates `a1 (κx_i/μx_i + κy_j/μy_j) + a3`. The state is kept in
that modal basis; the transforms are FFTs (O(n log n) for n unknowns) and everything local
(advection stencils, sensors) is applied to nodal values in O(n). No sparse solve appears,
so everything vmaps and differentiates.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._checks import StaticFunction, check_scalar, float_leaf, is_concrete
from .._defaults import PLANE
from .._fem import (
    Mesh,
    Tridiagonal,
    assemble_advection,
    assemble_tridiagonal,
    assemble_weighted_mass,
)
from .._space import AbstractSpace

# Elements per side: at least 2 (one interior node); at most what a sane memory holds
# (4096^2 unknowns is 134 MB per field in float64).
MAX_ELEMENTS = 4096


class Grid(AbstractSpace):
    """A uniform `nx x ny` element grid on `[0, lx] x [0, ly]`.

    `gauss_points` per element and axis integrate the sensor terms (the radial shapes are
    not polynomials on the elements; the composite rule is smooth in the sensor position
    because the shapes are C¹, see `_sensors`). All fields are static: they fix shapes.
    The unknowns are the `(nx - 1) x (ny - 1)` interior nodes (`x = 0` on the boundary).
    The fields, which are also the constructor's arguments (in this order):

    Attributes:
        nx: elements along `ξ`, an integer in 2..4096 (a scenario's default is
            `PLANE["grid"]` = 64).
        ny: elements along `η`, likewise.
        lx: the rectangle's width, `> 0` (default `PLANE["length"]` = 1).
        ly: its height, `> 0` (default 1).
        gauss_points: Gauss points per element and axis for the sensor terms, 1..8
            (default `PLANE["gauss_points"]` = 3).

    Returns:
        (Grid): the grid; `shape` is `(nx - 1, ny - 1)`, `spacing` `(lx / nx, ly / ny)`.

    Raises:
        ValueError: if `nx` or `ny` is not an integer in 2..4096, `lx` or `ly` not a
            finite length `> 0`, or `gauss_points` not an integer in 1..8.

    Examples:
        >>> from jaxsense import plane
        >>> grid = plane.Grid(8, 8)
        >>> grid.shape, grid.spacing, grid.n_unknowns
        ((7, 7), (0.125, 0.125), 49)
        >>> plane.Grid(1, 8)
        Traceback (most recent call last):
        ...
        ValueError: nx=1 is invalid: need an integer number of elements in 2..4096
    """

    dimension: ClassVar[int] = 2

    nx: int = eqx.field(static=True)
    ny: int = eqx.field(static=True)
    lx: float = eqx.field(static=True, default=PLANE["length"])
    ly: float = eqx.field(static=True, default=PLANE["length"])
    gauss_points: int = eqx.field(static=True, default=PLANE["gauss_points"])

    def __check_init__(self):
        for name in ("nx", "ny"):
            value = getattr(self, name)
            if not isinstance(value, int | np.integer) or not 2 <= value <= MAX_ELEMENTS:
                raise ValueError(
                    f"{name}={value!r} is invalid: need an integer number of elements in "
                    f"2..{MAX_ELEMENTS}"
                )
        for name in ("lx", "ly"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value!r} is invalid: need a finite length > 0")
        if not isinstance(self.gauss_points, int | np.integer) or not 1 <= self.gauss_points <= 8:
            raise ValueError(
                f"gauss_points={self.gauss_points!r} is invalid: need an integer in 1..8"
            )

    @property
    def shape(self) -> tuple[int, int]:
        """Shape of a nodal or modal field: the interior nodes, `(nx - 1, ny - 1)`."""
        return (self.nx - 1, self.ny - 1)

    @property
    def spacing(self) -> tuple[float, float]:
        return (self.lx / self.nx, self.ly / self.ny)

    @property
    def n_unknowns(self) -> int:
        return (self.nx - 1) * (self.ny - 1)

    def axis(self, which: int, quadrature_order: int = 4) -> Mesh:
        """The 1D mesh along x (`which=0`) or y (`which=1`)."""
        n, length = ((self.nx, self.lx), (self.ny, self.ly))[which]
        return Mesh(n_elements=n, length=length, quadrature_order=quadrature_order)

    def nodes(self) -> tuple[Float[Array, " Nx"], Float[Array, " Ny"]]:
        """Coordinates of the interior nodes along each axis."""
        hx, hy = self.spacing
        return hx * jnp.arange(1, self.nx), hy * jnp.arange(1, self.ny)

    def mass_eigenvalues(self) -> tuple[Array, Array, Array, Array]:
        """`(μx, κx, μy, κy)`: eigenvalues of the 1D mass and stiffness matrices on the
        sine vectors, `μ = h/3 (2 + cos θ_k)`, `κ = 2/h (1 - cos θ_k)`, `θ_k = π k / n`."""
        out = []
        for n, h in ((self.nx, self.spacing[0]), (self.ny, self.spacing[1])):
            theta = jnp.pi * jnp.arange(1, n) / n
            out += [h / 3.0 * (2.0 + jnp.cos(theta)), 2.0 / h * (1.0 - jnp.cos(theta))]
        return tuple(out)

    def mass(self) -> Float[Array, "Nx Ny"]:
        """Eigenvalues of `M = Mx ⊗ My` on the modal basis: `‖u‖²_L2 = Σ mass ∘ Z²`."""
        mx, _, my, _ = self.mass_eigenvalues()
        return mx[:, None] * my[None, :]

    def diffusion_rates(self, a1, a3) -> Float[Array, "Nx Ny"]:
        """Modal rates of `-M⁻¹(a1 K + a3 M)`: `-(a1 (κx/μx + κy/μy) + a3)`."""
        mx, kx, my, ky = self.mass_eigenvalues()
        return -(a1 * ((kx / mx)[:, None] + (ky / my)[None, :]) + a3)

    def interpolate(self, function) -> Float[Array, "Nx Ny"]:
        """Nodal values `f(ξ_i, η_j)` at the interior nodes (the Q1 interpolant)."""
        xs, ys = self.nodes()
        return function(xs[:, None], ys[None, :])


def noise_spectrum(grid: Grid, length_scale, block: tuple[int, int] | None = None) -> Array:
    """Modal intensities (per unit intensity `q`) of a smooth random field white in time,
    `w = Σ_ij sqrt(q g_ij) φ_ij dW_ij/dt` with `φ_ij` the L2-orthonormal sine modes of
    the rectangle and `g_ij = exp(-½ ℓ² π² (i²/lx² + j²/ly²))` (a squared-exponential
    spectrum of length scale `ℓ`), on the lowest `block` modes (default: all of them).

    The modal coefficients `Z` of `_grid` are those of nodal values, `φ_ij` has
    coefficient `1 / sqrt(hx hy)` in them: the intensities are `g_ij / (hx hy)`, so that `q`
    means the same field whatever the grid."""
    kx, ky = grid.shape if block is None else block
    i = jnp.arange(1, kx + 1)[:, None] / grid.lx
    j = jnp.arange(1, ky + 1)[None, :] / grid.ly
    hx, hy = grid.spacing
    return jnp.exp(-0.5 * (length_scale * jnp.pi) ** 2 * (i**2 + j**2)) / (hx * hy)


def dst(x: Float[Array, "..."]) -> Float[Array, "..."]:
    """Orthonormal DST-I along the last axis (its own inverse), by a real FFT of the
    zero-padded input: `X_k = sqrt(2/(N+1)) Σ_j x_j sin(π j k / (N+1))`, `j, k = 1..N`
    (`-Im` of the length-`2(N+1)` transform of `(0, x, 0, ..., 0)`)."""
    n = x.shape[-1]
    padded = jnp.pad(x, [(0, 0)] * (x.ndim - 1) + [(1, 0)])
    spectrum = jnp.fft.rfft(padded, n=2 * (n + 1), axis=-1)
    return -spectrum.imag[..., 1 : n + 1] * math.sqrt(2.0 / (n + 1))


def to_nodal(modal: Float[Array, "... Nx Ny"]) -> Float[Array, "... Nx Ny"]:
    """Nodal values `U = Sx Z Sy` of modal coefficients `Z` (and back: the same map).

    Both passes run along the last (contiguous) axis with explicit transposes between
    them: an FFT along the first axis of a freshly computed field (a stencil's output)
    was measured 5x slower on 511 x 511, XLA reading it across the grain.
    """
    once = jnp.swapaxes(dst(modal), -1, -2)
    return jnp.swapaxes(dst(once), -1, -2)


to_modal = to_nodal


def along(matrix: Tridiagonal, u: Float[Array, "Nx Ny"], axis: int) -> Float[Array, "Nx Ny"]:
    """Apply a 1D tridiagonal matrix along `axis` of a nodal field."""
    if axis == 1:
        return matrix.matvec(u)
    return matrix.matvec(u.T).T


class Kronecker(eqx.Module):
    """`Σ_k A_k ⊗ B_k` with tridiagonal factors, applied in O(n): `Σ_k A_k U B_kᵀ`.

    Applied as the 9-point stencil it is, `(Σ_k A_k ⊗ B_k) U = Σ_{a,b ∈ {-1,0,1}} W_ab ∘
    U[i+a, j+b]` with `W_ab = Σ_k A_k[band a] ⊗ B_k[band b]`: one pass over the padded
    field that XLA fuses (measured 10x faster here than two banded products per term,
    whose transposes and concatenations it does not fuse).
    """

    x_factors: tuple[Tridiagonal, ...]
    y_factors: tuple[Tridiagonal, ...]

    def __call__(self, u: Float[Array, "Nx Ny"]) -> Float[Array, "Nx Ny"]:
        nx, ny = u.shape
        padded = jnp.pad(u, 1)
        out = jnp.zeros_like(u)
        for a in (-1, 0, 1):
            for b in (-1, 0, 1):
                weight = sum(
                    _band(fa, a)[:, None] * _band(fb, b)[None, :]
                    for fa, fb in zip(self.x_factors, self.y_factors, strict=True)
                )
                out = out + weight * padded[1 + a : 1 + a + nx, 1 + b : 1 + b + ny]
        return out

    def stencil(self) -> Stencil:
        """The same operator as a general 9-point `Stencil` (to add it to one)."""
        rows = [
            jnp.stack(
                [
                    sum(
                        _band(fa, a)[:, None] * _band(fb, b)[None, :]
                        for fa, fb in zip(self.x_factors, self.y_factors, strict=True)
                    )
                    for b in (-1, 0, 1)
                ]
            )
            for a in (-1, 0, 1)
        ]
        return Stencil(jnp.stack(rows))

    def to_dense(self) -> Float[Array, "n n"]:
        """The matrix on `vec(U)` (row-major: index `i * Ny + j`), for tests."""
        return sum(
            jnp.kron(a.to_dense(), b.to_dense())
            for a, b in zip(self.x_factors, self.y_factors, strict=True)
        )


def _band(matrix: Tridiagonal, offset: int):
    """Row `i`'s coefficient of `u[i + offset]`."""
    return {-1: matrix.lower, 0: matrix.diagonal, 1: matrix.upper}[offset]


def weighted_advection(mesh: Mesh, coefficient) -> Tridiagonal:
    """Bands of `∫ κ(ξ) φ_j' φ_i dξ` for `κ` at the Gauss points (`_fem.assemble_advection`
    with a weight: the 1D factor of a separable velocity component)."""
    _, weights = mesh.quadrature()
    values, slopes = mesh.local_basis()
    kw = weights * jnp.asarray(coefficient, dtype=weights.dtype)
    return assemble_tridiagonal(jnp.einsum("eq,qa,b->eab", kw, values, slopes))


class ConstantWind(eqx.Module):
    """A uniform velocity `a2 = (vx, vy)`.

    Arguments:
        vx (float | ArrayLike): the `ξ` component, in units of length per time unit
            (default `PLANE["wind"][0]` = 0.15).
        vy (float | ArrayLike): the `η` component (default `PLANE["wind"][1]` = 0.05).

    Returns:
        (ConstantWind): the wind, for `PlaneProcess(wind=...)`; calling it at points
            `(ξ, η)` gives `(vx, vy)` there.

    Raises:
        ValueError: if a component is not a finite scalar.

    Examples:
        >>> from jaxsense import plane
        >>> wind = plane.ConstantWind(0.1, 0.0)
        >>> [float(v) for v in wind(0.2, 0.7)]
        [0.1, 0.0]
        >>> plane.PlaneProcess(wind=wind).wind is wind
        True
    """

    vx: Float[ArrayLike, ""]
    vy: Float[ArrayLike, ""]

    def __init__(self, vx=PLANE["wind"][0], vy=PLANE["wind"][1]):
        self.vx = float_leaf(vx)
        self.vy = float_leaf(vy)

    def __check_init__(self):
        check_scalar("vx", self.vx)
        check_scalar("vy", self.vy)

    def operator(self, grid: Grid) -> Kronecker:
        """`Adv_ij = ∫ (a2·∇φ_j) φ_i = vx Gx ⊗ My + vy Mx ⊗ Gy`."""
        mx_, my_ = grid.axis(0), grid.axis(1)
        gx, gy = assemble_advection(mx_), assemble_advection(my_)
        mx, my = assemble_weighted_mass(mx_), assemble_weighted_mass(my_)
        return Kronecker((self.vx * gx, mx), (my, self.vy * gy))

    def __call__(self, xi, eta):
        return jnp.broadcast_to(self.vx, jnp.shape(xi)), jnp.broadcast_to(self.vy, jnp.shape(xi))


class Swirl(eqx.Module):
    """A divergence-free cellular vortex filling the rectangle.

    Stream function `ψ = strength · sin(π ξ/lx) sin(π η/ly)`, velocity
    `(∂ψ/∂η, -∂ψ/∂ξ)`, tangent to the boundary (no flux through it), counter-clockwise
    for `strength > 0`. Each component is a product of a function of `ξ` and one of `η`,
    so the advection matrix stays a sum of Kronecker products (weighted 1D matrices).
    `strength = 0.05` gives a largest speed of `π · 0.05 ≈ 0.16` on the unit square.

    Arguments:
        strength (float | ArrayLike): the stream function's amplitude, in units of
            length² per time unit (default `PLANE["swirl"]` = 0.05); negative turns
            clockwise.

    Returns:
        (Swirl): the wind, for `PlaneProcess(wind=...)`; calling it at `(ξ, η, lx, ly)`
            gives the velocity there.

    Raises:
        ValueError: if `strength` is not a finite scalar.

    Examples:
        >>> from jaxsense import plane
        >>> vx, vy = plane.Swirl(0.05)(0.5, 0.0)  # the bottom wall's midpoint
        >>> round(float(vx), 4), bool(abs(vy) < 1e-12)  # tangent to the wall
        (0.1571, True)
    """

    strength: Float[ArrayLike, ""]

    def __init__(self, strength=PLANE["swirl"]):
        self.strength = float_leaf(strength)

    def __check_init__(self):
        check_scalar("strength", self.strength)

    def __call__(self, xi, eta, lx=1.0, ly=1.0):
        kx, ky = jnp.pi / lx, jnp.pi / ly
        vx = self.strength * ky * jnp.sin(kx * xi) * jnp.cos(ky * eta)
        vy = -self.strength * kx * jnp.cos(kx * xi) * jnp.sin(ky * eta)
        return vx, vy

    def operator(self, grid: Grid) -> Kronecker:
        mesh_x, mesh_y = grid.axis(0, quadrature_order=6), grid.axis(1, quadrature_order=6)
        (px, _), (py, _) = mesh_x.quadrature(), mesh_y.quadrature()
        kx, ky = jnp.pi / grid.lx, jnp.pi / grid.ly
        # vx = s ky sin(kx ξ) cos(ky η): (∫ sin φ_j' φ_i) ⊗ (∫ cos ψ_j ψ_i)
        ax = weighted_advection(mesh_x, jnp.sin(kx * px))
        bx = assemble_weighted_mass(mesh_y, jnp.cos(ky * py))
        # vy = -s kx cos(kx ξ) sin(ky η): (∫ cos φ_j φ_i) ⊗ (∫ sin ψ_j' ψ_i)
        ay = assemble_weighted_mass(mesh_x, jnp.cos(kx * px))
        by = weighted_advection(mesh_y, jnp.sin(ky * py))
        return Kronecker(((self.strength * ky) * ax, (-self.strength * kx) * ay), (bx, by))


class Stencil(eqx.Module):
    """A general 9-point operator on the interior nodes: `(W U)[i, j] = Σ_{a,b ∈ {-1,0,1}}
    weights[a+1, b+1, i, j] U[i+a, j+b]` (neighbours on the boundary are 0), applied in
    O(n) like `Kronecker`; the matrix of a Q1 form whose coefficients are not separable."""

    weights: Float[Array, "3 3 Nx Ny"]

    def __call__(self, u: Float[Array, "Nx Ny"]) -> Float[Array, "Nx Ny"]:
        nx, ny = u.shape
        padded = jnp.pad(u, 1)
        out = jnp.zeros_like(u)
        for a in (-1, 0, 1):
            for b in (-1, 0, 1):
                shifted = padded[1 + a : 1 + a + nx, 1 + b : 1 + b + ny]
                out = out + self.weights[a + 1, b + 1] * shifted
        return out

    def to_dense(self) -> Float[Array, "n n"]:
        """The matrix on `vec(U)` (row-major: index `i * Ny + j`), for tests."""
        nx, ny = self.weights.shape[2:]
        columns = jnp.eye(nx * ny).reshape(nx * ny, nx, ny)
        return jax.vmap(self)(columns).reshape(nx * ny, nx * ny).T


class WindField(eqx.Module):
    """Any velocity field `a2(ξ, η) = (vx, vy)`, given as a function of the positions.

    Its advection matrix `Adv_ij = ∫ (a2·∇φ_j) φ_i` is assembled element by element with a
    tensor Gauss rule of `quadrature_order` points per axis into a 9-point `Stencil` (not
    a sum of Kronecker products: the field need not be separable). The plane's engine
    treats advection as the explicit part of its step in either form, so the cost per
    step is that of `ConstantWind` (one 9-point pass); the Kalman gain's and the expected
    error's block `M⁻¹ Adv` on the lowest modes is formed once per solve by applying the
    stencil to each of the block's `Kx Ky` modes (`O(Kx Ky n)`).

    Arguments:
        velocity (Callable): `(ξ, η) -> (vx, vy)`, JAX-traceable, on arrays of positions of
            one shape (units of length per time unit); an `equinox.Module` keeps its
            array leaves (differentiable), a plain function is static.
        quadrature_order (int): Gauss points per axis and element, 1..8 (default 4).

    Returns:
        (WindField): the wind, for `PlaneProcess(wind=...)`; calling it at `(ξ, η)` gives
            the velocity there.

    Raises:
        ValueError: if `velocity` is not callable or `quadrature_order` not in 1..8.

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxsense import plane
        >>> shear = plane.WindField(lambda xi, eta: (0.1 + 0.2 * eta, 0.05 * jnp.sin(3 * xi)))
        >>> [round(float(v), 3) for v in shear(0.5, 0.5)]
        [0.2, 0.05]
        >>> plane.PlaneProcess(wind=shear).wind is shear
        True
    """

    velocity: Callable
    quadrature_order: int = eqx.field(static=True, default=4)

    def __init__(self, velocity, quadrature_order: int = 4):
        if not callable(velocity):
            raise ValueError(
                f"velocity={velocity!r} is invalid: need a function (ξ, η) -> (vx, vy)"
            )
        if not isinstance(quadrature_order, int | np.integer) or not 1 <= quadrature_order <= 8:
            raise ValueError(
                f"quadrature_order={quadrature_order!r} is invalid: need an integer in 1..8"
            )
        self.velocity = velocity if isinstance(velocity, eqx.Module) else StaticFunction(velocity)
        self.quadrature_order = int(quadrature_order)

    def __call__(self, xi, eta):
        vx, vy = self.velocity(xi, eta)
        shape = jnp.broadcast_shapes(jnp.shape(xi), jnp.shape(eta))
        return jnp.broadcast_to(vx, shape), jnp.broadcast_to(vy, shape)

    def operator(self, grid: Grid) -> Stencil:
        """`Adv_ij = ∫ (a2·∇φ_j) φ_i` as a 9-point stencil on the interior nodes."""
        mesh_x = grid.axis(0, quadrature_order=self.quadrature_order)
        mesh_y = grid.axis(1, quadrature_order=self.quadrature_order)
        (px, wx), (py, wy) = mesh_x.quadrature(), mesh_y.quadrature()
        (lx_, sx), (ly_, sy) = mesh_x.local_basis(), mesh_y.local_basis()
        # Velocity at every element's Gauss points: (ex, ey, q, r).
        vx, vy = self(px[:, None, :, None], py[None, :, None, :])
        w = wx[:, None, :, None] * wy[None, :, None, :]
        # local[ex, ey, a, b, c, d] = ∫_e (vx ℓc' ℓd + vy ℓc ℓd') ℓa ℓb: row node (a, b)
        # (the test hat), column node (c, d) (the trial hat).
        local = jnp.einsum("xyqr,qa,rb,c,rd->xyabcd", w * vx, lx_, ly_, sx, ly_) + jnp.einsum(
            "xyqr,qa,rb,qc,d->xyabcd", w * vy, lx_, ly_, lx_, sy
        )
        return scatter_elements(grid, local)


def scatter_elements(grid: Grid, local: Float[Array, "nx ny 2 2 2 2"]) -> Stencil:
    """The 9-point `Stencil` of a Q1 form from its element matrices: `local[ex, ey, a, b,
    c, d]` couples the test hat of the element's corner `(a, b)` (the row) with the trial
    hat of its corner `(c, d)` (the column); rows and columns on the boundary are dropped
    (Dirichlet)."""
    # Each element's row-node corner (a, b) shifted into place by a pad (cheaper to compile
    # than indexed updates), summed per neighbour offset (c - a, d - b).
    offsets = {}
    for a in (0, 1):
        for b in (0, 1):
            for c in (0, 1):
                for d in (0, 1):
                    placed = jnp.pad(local[:, :, a, b, c, d], ((a, 1 - a), (b, 1 - b)))
                    key = (c - a + 1, d - b + 1)
                    offsets[key] = placed if key not in offsets else offsets[key] + placed
    weights = jnp.stack([jnp.stack([offsets[i, j] for j in range(3)]) for i in range(3)])
    return Stencil(weights[:, :, 1:-1, 1:-1])


def wind_speed_bound(wind, grid: Grid) -> float:
    """An upper bound of `|a2|` over the rectangle (sets the default time step). The wind's
    leaves must be concrete (NumPy), since the bound fixes the number of steps."""
    if isinstance(wind, WindField):
        # Sampled at the nodes and the element midpoints (a bound of the sampled field).
        hx, hy = grid.spacing
        xs = jnp.arange(2 * grid.nx + 1) * (hx / 2)
        ys = jnp.arange(2 * grid.ny + 1) * (hy / 2)
        vx, vy = wind(xs[:, None], ys[None, :])
        if not is_concrete(vx, vy):
            raise ValueError(
                "dt=None needs a concrete wind (it fixes the number of steps): give dt when "
                "the wind is traced (under jit, vmap or grad over the wind)"
            )
        speed = np.hypot(np.asarray(vx), np.asarray(vy))
        if not np.all(np.isfinite(speed)):
            raise ValueError("wind is invalid: its velocity is not finite on the grid")
        return float(speed.max())
    leaves = (wind.strength,) if isinstance(wind, Swirl) else (wind.vx, wind.vy)
    if not is_concrete(*leaves):
        raise ValueError(
            "dt=None needs a concrete wind (it fixes the number of steps): give dt when the "
            "wind is traced (under jit, vmap or grad over the wind)"
        )
    if isinstance(wind, Swirl):
        return float(abs(np.asarray(wind.strength)) * np.pi * np.hypot(1 / grid.lx, 1 / grid.ly))
    return float(np.hypot(np.asarray(wind.vx), np.asarray(wind.vy)))
