"""Coefficients that vary with position in the plane, a known source, and the engine's
split of the operator.

`x_t = ∇·(a1 ∇x) - a2·∇x - a3 x + f(ξ, η, t)`, with `a1(ξ, η) > 0` and `a3(ξ, η) >= 0`
given as functions of position or as `PiecewiseBilinear` values (array leaves). Their
Galerkin matrices `K(a1)_ij = ∫ a1 ∇ψ_j·∇ψ_i` and `M(a3)_ij = ∫ a3 ψ_j ψ_i` are assembled
element by element with a tensor Gauss rule (`PlaneProcess.quadrature_order` points per
axis) into 9-point stencils, as `WindField`'s advection; the source's load vector
`b(t)_i = ∫ f(·, t) ψ_i` by the same rule.

**The split (the general path).** The constant engine integrates `-M⁻¹(a1 K + a3 M)`
exactly because it is diagonal in the sine modes. With varying coefficients the engine
keeps that exact diagonal part for the reference constants `ā1 = max a1` and `ā3 = max a3`
(over the Gauss points) and moves the remainder into the explicit part of ETDRK4, beside
advection and the sensors:

    M x' = -(ā1 K + ā3 M) x - [Adv + K(a1 - ā1) + M(a3 - ā3)] x + b(t).

The bracket is one 9-point stencil (`explicit_operator`), applied once per stage: the cost
per step is the constant case's. For a scalar mode the remainder is `(ā - a)/ā` of the
stiff rate with the opposite sign, so the method's amplification tends to a value inside
the unit disc for `0 < a <= ā` (ETD1: exactly `(ā - a)/ā`); ETDRK4's was checked
numerically (`docs/plane.md`, "Coefficients that vary"). Constant coefficients keep the
fast path unchanged (`explicit_operator` returns the wind's own operator and the rates are
those of `a1`, `a3`), bit for bit.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._checks import StaticFunction, float_leaf, is_concrete
from ._grid import Grid, Kronecker, Stencil, scatter_elements


class PiecewiseBilinear(eqx.Module):
    """A field on the rectangle `[0, lx] x [0, ly]` by its values at `kx x ky` equally
    spaced knots, edges included, bilinear in between (the 2D `jaxsense.PiecewiseLinear`).

    With `(kx, ky) = (nx + 1, ny + 1)` the values are those of a `Grid`'s nodes and the
    field is the grid's Q1 function; with a few knots it is a low-dimensional profile.
    `values` is an array leaf: `jax.grad` and `jax.vmap` go through it. A `PlaneProcess`
    takes it for `diffusion` (`a1`), `decay` (`a3`), `initial` and `initial_estimate` (as
    an initial field only its values at the interior nodes enter: the boundary is held at
    0).

    Arguments:
        values (ArrayLike): the values at the knots `(i lx / (kx - 1), j ly / (ky - 1))`,
            shape `(kx, ky)`, `kx, ky >= 2`, finite (row `i` along `ξ`).
        lx (float): the rectangle's width the knots span, `> 0` (default 1); must equal
            the scenario's `Grid.lx`.
        ly (float): its height, `> 0` (default 1); must equal `Grid.ly`.

    Returns:
        (PiecewiseBilinear): a pytree whose `values` are a float leaf; calling it at arrays
            of positions `(ξ, η)` (broadcast together) gives the field there (constant
            beyond the edges).

    Raises:
        ValueError: if `values` is not a 2-D array of at least 2 x 2 finite values, or `lx`
            or `ly` not a finite length `> 0`.

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxsense import plane
        >>> field = plane.PiecewiseBilinear([[0.0, 1.0], [2.0, 3.0]])  # corners of [0, 1]²
        >>> field(jnp.array([0.5, 1.0]), jnp.array([0.5, 0.0])).tolist()
        [1.5, 2.0]
        >>> process = plane.PlaneProcess(diffusion=plane.PiecewiseBilinear([[4e-3, 6e-3],
        ...                                                                 [5e-3, 8e-3]]))
        >>> process.constant_coefficients
        False
        >>> plane.PiecewiseBilinear([1.0, 2.0])
        Traceback (most recent call last):
        ...
        ValueError: values has shape (2,): need a 2-D array of at least 2 x 2 knot values
    """

    values: Float[ArrayLike, "kx ky"]
    lx: float = eqx.field(static=True)
    ly: float = eqx.field(static=True)

    def __init__(self, values, lx: float = 1.0, ly: float = 1.0):
        if is_concrete(values):
            v = np.asarray(values)
            if v.ndim != 2 or min(v.shape) < 2:
                raise ValueError(
                    f"values has shape {v.shape}: need a 2-D array of at least 2 x 2 knot values"
                )
            if v.dtype.kind not in "biuf" or not np.all(np.isfinite(v)):
                raise ValueError(f"values is invalid: every value must be finite (shape {v.shape})")
        for name, length in (("lx", lx), ("ly", ly)):
            if not isinstance(length, int | float | np.integer | np.floating) or not (
                np.isfinite(length) and length > 0
            ):
                raise ValueError(f"{name}={length!r} is invalid: need a finite length > 0")
        self.values = float_leaf(values)
        self.lx, self.ly = float(lx), float(ly)

    def __call__(self, xi, eta) -> Float[Array, "..."]:
        values = jnp.asarray(self.values)
        kx, ky = values.shape[-2:]
        xi, eta = jnp.broadcast_arrays(
            jnp.asarray(xi, values.dtype), jnp.asarray(eta, values.dtype)
        )

        def cell(position, length, k):
            u = jnp.clip(position / length * (k - 1), 0.0, k - 1.0)
            index = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, k - 2)
            return index, u - index

        i, fx = cell(xi, self.lx, kx)
        j, fy = cell(eta, self.ly, ky)
        return (
            (1 - fx) * (1 - fy) * values[i, j]
            + fx * (1 - fy) * values[i + 1, j]
            + (1 - fx) * fy * values[i, j + 1]
            + fx * fy * values[i + 1, j + 1]
        )


def is_varying(value) -> bool:
    """Whether a coefficient is a field of position (not a scalar)."""
    return callable(value)


def gauss_rule(grid: Grid, order: int):
    """The tensor Gauss rule on every element: points `(px, py)` broadcast to `(nx, ny, q,
    q)`, weights of that shape, and the 1D hats' values `(q, 2)` and slopes `(2,)`."""
    mesh_x, mesh_y = grid.axis(0, quadrature_order=order), grid.axis(1, quadrature_order=order)
    (px, wx), (py, wy) = mesh_x.quadrature(), mesh_y.quadrature()
    points = (px[:, None, :, None], py[None, :, None, :])
    weights = wx[:, None, :, None] * wy[None, :, None, :]
    return points, weights, mesh_x.local_basis(), mesh_y.local_basis()


def at_points(coefficient, points) -> Float[Array, "nx ny q q"]:
    """A coefficient at the Gauss points: the scalar broadcast, or the field evaluated."""
    px, py = points
    shape = jnp.broadcast_shapes(px.shape, py.shape)
    if is_varying(coefficient):
        return jnp.broadcast_to(jnp.asarray(coefficient(px, py), px.dtype), shape)
    return jnp.broadcast_to(jnp.asarray(coefficient, px.dtype), shape)


def _pairs(values: Float[Array, "q 2"]) -> Float[Array, "q 4"]:
    """`ℓ_a ℓ_c` at each Gauss point, the pair `(a, c)` flattened."""
    return (values[:, :, None] * values[:, None, :]).reshape(values.shape[0], 4)


def assemble_stiffness(grid: Grid, values, order: int) -> Stencil:
    """`K(κ)_ij = ∫ κ ∇ψ_j·∇ψ_i` from `κ` at the Gauss points `(nx, ny, q, q)`."""
    _, weights, (lx_, sx), (ly_, sy) = gauss_rule(grid, order)
    wk = weights * values
    nx, ny = wk.shape[:2]
    # ∂ξ ψ ∂ξ ψ: the slopes' product times ∫ over η of the η hats' product (and likewise),
    # as two small matrix products (cheaper to compile than one six-index einsum).
    along_y = (wk.sum(axis=2) @ _pairs(ly_)).reshape(nx, ny, 1, 2, 1, 2)  # (b, d)
    along_x = (wk.sum(axis=3) @ _pairs(lx_)).reshape(nx, ny, 2, 1, 2, 1)  # (a, c)
    slopes_x = (sx[:, None] * sx[None, :])[:, None, :, None]  # (a, ·, c, ·)
    slopes_y = (sy[:, None] * sy[None, :])[None, :, None, :]  # (·, b, ·, d)
    return scatter_elements(grid, along_y * slopes_x + along_x * slopes_y)


def assemble_mass(grid: Grid, values, order: int) -> Stencil:
    """`M(κ)_ij = ∫ κ ψ_j ψ_i` from `κ` at the Gauss points `(nx, ny, q, q)`."""
    _, weights, (lx_, _), (ly_, _) = gauss_rule(grid, order)
    wk = weights * values
    nx, ny = wk.shape[:2]
    local = jnp.einsum("xyqr,qk,rl->xykl", wk, _pairs(lx_), _pairs(ly_))  # k = (a, c), l = (b, d)
    local = local.reshape(nx, ny, 2, 2, 2, 2).transpose(0, 1, 2, 4, 3, 5)
    return scatter_elements(grid, local)


def assemble_load(grid: Grid, values, order: int) -> Float[Array, "Nx Ny"]:
    """`b_i = ∫ f ψ_i` at the interior nodes, from `f` at the Gauss points."""
    _, weights, (lx_, _), (ly_, _) = gauss_rule(grid, order)
    local = jnp.einsum("xyqr,qa,rb->xyab", weights * values, lx_, ly_)
    nodal = sum(
        jnp.pad(local[:, :, a, b], ((a, 1 - a), (b, 1 - b))) for a in (0, 1) for b in (0, 1)
    )
    return nodal[1:-1, 1:-1]


def reference_coefficients(process, grid: Grid):
    """`(ā1, ā3)`: the constants of the exact diagonal part, the largest value of each
    coefficient at the Gauss points (the scalar itself when it is constant)."""
    points, *_ = gauss_rule(grid, process.quadrature_order)
    out = []
    for value in (process.diffusion, process.decay):
        out.append(jnp.max(at_points(value, points)) if is_varying(value) else value)
    return tuple(out)


def process_rates(process, grid: Grid) -> Float[Array, "Nx Ny"]:
    """The modal rates of the exact diagonal part: `-M⁻¹(a1 K + a3 M)` for constant
    coefficients (the fast path), else of the reference constants `(ā1, ā3)`."""
    if process.constant_coefficients:
        return grid.diffusion_rates(process.diffusion, process.decay)
    return grid.diffusion_rates(*reference_coefficients(process, grid))


def explicit_operator(process, grid: Grid) -> Kronecker | Stencil:
    """The explicit part's operator: the wind's own (constant coefficients), else the
    stencil `Adv + K(a1 - ā1) + M(a3 - ā3)` (the module's docstring)."""
    wind = process.wind.operator(grid)
    if process.constant_coefficients:
        return wind
    order = process.quadrature_order
    points, *_ = gauss_rule(grid, order)
    a1, a3 = reference_coefficients(process, grid)
    weights = wind.stencil().weights if isinstance(wind, Kronecker) else wind.weights
    if is_varying(process.diffusion):
        excess = at_points(process.diffusion, points) - a1
        weights = weights + assemble_stiffness(grid, excess, order).weights
    if is_varying(process.decay):
        excess = at_points(process.decay, points) - a3
        weights = weights + assemble_mass(grid, excess, order).weights
    return Stencil(weights)


def source_load(process, grid: Grid, t) -> Float[Array, "Nx Ny"]:
    """The source's load vector `∫ f(·, t) ψ_i` at the interior nodes."""
    points, *_ = gauss_rule(grid, process.quadrature_order)
    px, py = points
    shape = jnp.broadcast_shapes(px.shape, py.shape)
    values = jnp.broadcast_to(jnp.asarray(process.source(px, py, t), px.dtype), shape)
    return assemble_load(grid, values, process.quadrature_order)


def initial_values(field, grid: Grid) -> Float[Array, "Nx Ny"]:
    """An initial field at the interior nodes: a `PiecewiseBilinear` at `(ξ, η)`, a
    function at `(ξ, η, lx, ly)`."""
    xs, ys = grid.nodes()
    if isinstance(field, PiecewiseBilinear):
        return field(xs[:, None], ys[None, :])
    return field(xs[:, None], ys[None, :], grid.lx, grid.ly)


def check_process(process, grid: Grid, honest: bool = False) -> None:
    """The process's fields against the scenario's grid, before any compute: a
    `PiecewiseBilinear` spans the grid's rectangle; a coefficient function is sampled at
    the Gauss points (where the assembly reads it): finite, one value per point, `a1 > 0`,
    `a3 >= 0`; an initial field at the nodes; the source at the Gauss points at `t = 0`.
    An honest prior starts the estimate at the prior's mean, the initial field: it takes
    no `initial_estimate`."""
    if honest and process.initial_estimate is not None:
        raise ValueError(
            "initial_estimate is invalid with the honest prior (initial_state='prior'): the "
            "estimate starts at the prior's mean, the process's initial field"
        )
    points, *_ = gauss_rule(grid, process.quadrature_order)
    for name in ("diffusion", "decay", "initial", "initial_estimate", "source"):
        value = getattr(process, name)
        if isinstance(value, PiecewiseBilinear) and not (
            np.isclose(value.lx, grid.lx, rtol=1e-12) and np.isclose(value.ly, grid.ly, rtol=1e-12)
        ):
            raise ValueError(
                f"{name}=PiecewiseBilinear(..., lx={value.lx!r}, ly={value.ly!r}) is invalid: "
                f"its knots must span the grid's rectangle, lx={grid.lx!r}, ly={grid.ly!r}"
            )
    for name, rule in (("diffusion", "> 0"), ("decay", ">= 0")):
        value = getattr(process, name)
        if is_varying(value) and not isinstance(value, PiecewiseBilinear):
            sampled = _sampled(name, lambda value=value: value(*points), points)
            if sampled is not None and not (
                np.all(sampled > 0) if rule == "> 0" else np.all(sampled >= 0)
            ):
                at = np.unravel_index(np.argmin(sampled), sampled.shape)
                xi, eta = (float(np.broadcast_to(p, sampled.shape)[at]) for p in points)
                raise ValueError(
                    f"{name} is invalid: need a value {rule} everywhere, and it is "
                    f"{sampled.min()!r} at (ξ, η) = ({xi:.4g}, {eta:.4g})"
                )
    xs, ys = grid.nodes()
    nodes = (xs[:, None], ys[None, :])
    for name in ("initial", "initial_estimate"):
        value = getattr(process, name)
        if isinstance(value, StaticFunction):  # a plain function (modules check themselves)
            _sampled(name, lambda value=value: initial_values(value, grid), nodes)
    if process.source is not None:
        zero = jnp.zeros((), points[0].dtype)
        _sampled("source", lambda: process.source(*points, zero), points, call="f(ξ, η, t)")


def _sampled(name: str, evaluate, points, call: str | None = None) -> np.ndarray | None:
    """`evaluate()` at `points`, checked: it runs, returns one finite value per point."""
    shape = jnp.broadcast_shapes(*(jnp.shape(p) for p in points))
    try:
        sampled = evaluate()
    except Exception as error:  # noqa: BLE001  (any failure: the message names it)
        how = f"calling it as {call} " if call else "calling it "
        raise ValueError(
            f"{name} is invalid: {how}on arrays of positions failed "
            f"({type(error).__name__}: {error})"
        ) from error
    if not is_concrete(sampled):
        return None
    values = np.asarray(sampled)
    try:
        values = np.broadcast_to(values, shape)
    except ValueError:
        raise ValueError(
            f"{name} is invalid: at positions of shape {shape} it returned shape "
            f"{values.shape}; need a function returning one value per position"
        ) from None
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{name} is invalid: it is not finite at some of the grid's points")
    return values
