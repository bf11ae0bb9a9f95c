"""Structure-exploiting time stepping, written as diffrax solvers.

The coupled systems of jaxsense have a constant, stiff linear part and a non-stiff,
sensor-dependent rest. For the error of the observer with `L = C*`,

    M E' = A E + r(t, E, s),      r = -Q(s) E        (rates O(1): c^2 <= 1),
    s'   = v(t, E, s),            cost' = E^T M E,

with `A = -a1 K - a2 G - a3 M` (eigenvalues down to `-12 a1 / h^2`, about -400 at n = 80),
and for the error covariance `P' = F0 P + P F0^T + R(t, P, s)`, `F0 = M^-1 A`.

Both methods here propagate the linear part exactly and integrate the rest to fourth
order, so their step is limited by the accuracy of the sensor terms, not by the stiffness:

- `ExponentialRK` (Krogstad's ETDRK4-B, the default of `simulate`) brings the linear part in
  through the `phi` functions of `h F0` (`phi_functions`: Taylor series, scaling and
  doubling), which keeps its order on this stiff problem (measured ~4.9). Vectors only.
- `DiagonalExponentialRK` is the same ETDRK4-B for a linear part that acts element by
  element (`DiagonalLinearTerm`): the covariance in the diffusion modes
  (`_covariance.ModalBasis`), where `phi_k` are numbers per entry (`phi_scalars`).
- `LawsonRK` is an integrating-factor ("Lawson") method: an explicit tableau in the
  variable `exp(-t F0) y`. It needs only exponentials, which act on vectors
  (`E -> exp(h F0) E`) and on covariances (`P -> exp(h F0) P exp(h F0)^T`) alike, but it
  loses order on stiff problems (measured ~3 for RK4 here, 2.5 on the covariance).

The steps are fixed and equal: the matrices of a step are computed once per solve in
`init` (or once per scenario, `StiffLinearTerm.with_step`), so a solve must use
`diffrax.ConstantStepSize` with steps that land on every save time and every kink of the
velocity (`simulate.fixed_steps` chooses them). `StiffLinearTerm` carries the linear part;
the rest is an ordinary `diffrax.ODETerm`:

    terms = diffrax.MultiTerm(StiffLinearTerm(...), diffrax.ODETerm(rest))
    diffrax.diffeqsolve(terms, ExponentialRK(), t0, t1, dt0, y0,
                        stepsize_controller=diffrax.ConstantStepSize())

Both compose with `SaveAt`, `RecursiveCheckpointAdjoint`, `jit`, `vmap` and `grad` like
diffrax's own solvers.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._fem import Tridiagonal

# Explicit Runge-Kutta tableaus (c, a, b) for the Lawson methods.
TABLEAUS: dict[str, tuple[tuple[float, ...], tuple[tuple[float, ...], ...], tuple[float, ...]]] = {
    # Kutta's third-order method.
    "rk3": ((0.0, 0.5, 1.0), ((), (0.5,), (-1.0, 2.0)), (1 / 6, 2 / 3, 1 / 6)),
    # The classical fourth-order method: its nodes need only exp(h F0 / 2) and exp(h F0).
    "rk4": (
        (0.0, 0.5, 0.5, 1.0),
        ((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)),
        (1 / 6, 1 / 3, 1 / 3, 1 / 6),
    ),
}
ORDERS = {"rk3": 3, "rk4": 4}


class StiffLinearTerm(diffrax.AbstractTerm):
    """The constant linear part `M y' = A y` of one leaf (`leaf`) of the state.

    `form="vector"`: that leaf is a vector `E` and the non-stiff rate of that leaf is
    given *before* the mass solve (`M E' = A E + r`), so every propagated rate is one
    product with `exp(c h F0) M^-1`. `form="lyapunov"`: the leaf is a symmetric matrix
    `P`, the linear part is `P -> F0 P + P F0^T` and the non-stiff rate is given as it is.
    Other leaves have no linear part.

    Examples:
        The heat equation `M E' = -K E` on `js.Mesh(8)`, in the leaf `"e"`:

        >>> import jax.numpy as jnp
        >>> import jaxsense as js
        >>> mesh = js.Mesh(8)
        >>> mass, stiffness = js.assemble_mass(mesh), js.assemble_stiffness(mesh)
        >>> linear = js.StiffLinearTerm.from_bands(mass, -1.0 * stiffness, "e")
        >>> linear.generator.shape  # F0 = M^-1 A
        (7, 7)
        >>> rate = linear.vf(0.0, {"e": jnp.ones(7), "cost": jnp.zeros(())}, None)
        >>> rate["e"].shape, float(rate["cost"])  # no linear part in other leaves
        ((7,), 0.0)
        >>> js.StiffLinearTerm(linear.generator, linear.mass_inverse, "e", form="matrix")
        Traceback (most recent call last):
        ...
        ValueError: form='matrix' is invalid: choose 'vector' or 'lyapunov'
    """

    generator: Float[Array, "n n"]  # F0 = M^-1 A
    mass_inverse: Float[Array, "n n"]
    leaf: str = eqx.field(static=True)
    form: str = eqx.field(static=True, default="vector")
    cached_step: Float[Array, ""] | None = None
    cached_phis: tuple | None = None  # phi_functions(cached_step * F0)
    cached_coefficients: tuple | None = None  # exponential_coefficients at cached_step
    cached_method: str | None = eqx.field(static=True, default=None)
    # True when every solve with this term steps by exactly `cached_step` (each step
    # checks it): `ExponentialRK` then reads the cached matrices from the term and does
    # not carry them in its state, where a reverse-mode solve would checkpoint (copy)
    # them at every step. False: a solve of another step size recomputes them in `init`.
    cached_only: bool = eqx.field(static=True, default=False)

    def __check_init__(self):
        if self.form not in ("vector", "lyapunov"):
            raise ValueError(f"form={self.form!r} is invalid: choose 'vector' or 'lyapunov'")

    @classmethod
    def from_bands(cls, mass: Tridiagonal, system: Tridiagonal, leaf: str, form="vector"):
        """The term for `M y' = A y` from the bands of `M` and `A`."""
        mass_inverse = jnp.linalg.inv(mass.to_dense())  # cond(M) <= 3: accurate
        return cls(mass_inverse @ system.to_dense(), mass_inverse, leaf, form)

    def vf(self, t, y, args):
        """The linear rate alone (`F0 E`, or `F0 P + P F0^T`); other leaves zero."""
        out = jax.tree.map(jnp.zeros_like, y)
        x = y[self.leaf]
        rate = self.generator @ x
        out[self.leaf] = rate + rate.T if self.form == "lyapunov" else rate
        return out

    def contr(self, t0, t1, **kwargs):
        return t1 - t0

    def prod(self, vf, control):
        return jax.tree.map(lambda v: control * v, vf)

    def with_step(self, dt, method: str | None = None, only: bool = False) -> StiffLinearTerm:
        """The same term with the `phi` functions of `dt F0` (and, given an
        `ExponentialRK` method, its step matrices) computed once: every solve whose steps
        have that size reuses them (Case 1 intervals, receding horizons). `only=True`
        promises that every solve steps by `dt` (see `cached_only`)."""
        dt = jnp.asarray(dt, self.generator.dtype)
        cached = dataclasses.replace(
            self, cached_step=dt, cached_phis=phi_functions(dt * self.generator)
        )
        if method is None:
            return cached
        return dataclasses.replace(
            cached,
            cached_coefficients=exponential_coefficients(cached, dt, method),
            cached_method=method,
            cached_only=only,
        )

    def _same_step(self, dt):
        return jnp.abs(dt - self.cached_step) <= 1e-12 * jnp.abs(self.cached_step)

    def coefficients(self, dt, method: str):
        """`exponential_coefficients(self, dt, method)`, from the cache when it matches."""
        if self.cached_coefficients is None or self.cached_method != method:
            return exponential_coefficients(self, dt, method)
        return jax.lax.cond(
            self._same_step(dt),
            lambda: self.cached_coefficients,
            lambda: exponential_coefficients(self, dt, method),
        )

    def phis(self, dt):
        """`phi_functions(dt F0)`, from the cache when `dt` is its step."""
        if self.cached_phis is None:
            return phi_functions(dt * self.generator)
        return jax.lax.cond(
            self._same_step(dt),
            lambda: self.cached_phis,
            lambda: phi_functions(dt * self.generator),
        )

    def exponentials(self, dt, fractions) -> dict:
        """`exp(c dt F0)` (and `exp(c dt F0) M^-1` for vectors) for each fraction `c`."""
        half, full = self.phis(dt)
        out = {}
        for c in fractions:
            if c == 0.0:
                e = jnp.eye(self.generator.shape[0], dtype=self.generator.dtype)
            elif c in (0.5, 1.0):
                e = (half if c == 0.5 else full)[0]
            else:
                e = jax.scipy.linalg.expm((c * dt) * self.generator)
            out[c] = (e, e @ self.mass_inverse if self.form == "vector" else None)
        return out

    def propagate(self, exps: dict, c: float, y: dict) -> dict:
        """`y` carried by the linear flow over `c dt` (other leaves unchanged)."""
        if c == 0.0:
            return y
        e, _ = exps[c]
        x = y[self.leaf]
        x = e @ x if self.form == "vector" else e @ x @ e.T
        return {**y, self.leaf: x}

    def propagate_rate(self, exps: dict, c: float, r: dict) -> dict:
        """A non-stiff rate carried by the linear flow over `c dt`."""
        if self.form == "lyapunov":
            return self.propagate(exps, c, r)
        _, g = exps[c]
        return {**r, self.leaf: g @ r[self.leaf]}


_SCALINGS = 16  # doublings available to phi_functions: ||Z||_1 up to 0.5 * 2^16
_TAYLOR_TERMS = 14  # at ||X||_1 <= 1/2 the truncation is below 0.5^14 / 14! ~ 7e-16


def doublings(z: Float[Array, "n n"], bound: float, most: int, message: str) -> Array:
    """The fewest halvings `s` (a float, `0 <= s <= most`) with `||z / 2^s||_1 <= bound`,
    for a scaling-and-doubling method; more than `most` raises `message`."""
    norm = jnp.max(jnp.sum(jnp.abs(z), axis=0))
    s = jnp.ceil(jnp.log2(jnp.maximum(norm, 1e-300) / bound))
    s = eqx.error_if(s, s > most, message)
    return jnp.maximum(s, 0.0)


def phi_functions(z: Float[Array, "n n"]) -> tuple[Array, Array, Array, Array, Array]:
    """`(phi_0(z / 2), ..., phi_3(z / 2)) ` and `phi_k(z)` for `k = 0 ... 3`, the functions of
    exponential integrators: `phi_0 = exp`, `phi_{k+1}(z) = (phi_k(z) - 1/k!) / z`.

    Scaling and doubling: a Taylor series at `x = z / 2^s` (`||x||_1 <= 1/2`), then `s`
    doublings `phi(2x)` from `phi(x)`:

        e(2x)    = e^2,                 phi1(2x) = (e phi1 + phi1) / 2,
        phi2(2x) = (phi1^2 + 2 phi2) / 4,  phi3(2x) = (phi1 phi2 + 2 phi3 + phi2) / 8.

    No inverse of `z` is formed, so a singular or near-singular `z` (a slow mode) is fine.
    Returns `(half, full)`, each a tuple `(phi_0, ..., phi_3)`.

    Arguments:
        z: a square matrix, shape `(n, n)` (typically `dt` times a system matrix, so
            dimensionless).

    Returns:
        `(half, full)`: `half = (phi_0(z/2), ..., phi_3(z/2))` and `full = (phi_0(z), ...,
            phi_3(z))`, each entry of shape `(n, n)`.

    Raises:
        equinox.EquinoxRuntimeError: (`eqx.error_if`; NaNs with `EQX_ON_ERROR=nan`) if `z`
            is so large that it needs more doublings than allowed: reduce
            `SolverSettings.dt`.

    Examples:
        >>> import jax.numpy as jnp
        >>> import jax.scipy.linalg
        >>> import jaxsense as js
        >>> z = jnp.array([[-1.0, 0.5], [0.0, -2.0]])
        >>> half, full = js.phi_functions(z)
        >>> len(half), full[0].shape
        (4, (2, 2))
        >>> bool(jnp.allclose(full[0], jax.scipy.linalg.expm(z)))  # phi_0 = exp
        True
        >>> bool(jnp.allclose(half[0], jax.scipy.linalg.expm(z / 2)))
        True
    """
    s = doublings(
        z, 0.5, _SCALINGS, "the step is too large for phi_functions: reduce SolverSettings.dt"
    )
    x = z / 2.0**s
    powers = [jnp.eye(z.shape[0], dtype=z.dtype)]
    for _ in range(_TAYLOR_TERMS - 1):
        powers.append(powers[-1] @ x)
    phis = tuple(sum(p / math.factorial(j + k) for j, p in enumerate(powers)) for k in range(4))

    def double(ph):
        e, p1, p2, p3 = ph
        return (
            e @ e,
            0.5 * (e @ p1 + p1),
            0.25 * (p1 @ p1 + 2 * p2),
            0.125 * (p1 @ p2 + 2 * p3 + p2),
        )

    def body(carry, i):
        ph, half = carry
        # `half` is the value one doubling before the last. `cond`, not `where`: the
        # doublings past `s` are skipped, not computed and discarded.
        half = jax.lax.cond(i == s - 1, lambda: ph, lambda: half)
        ph = jax.lax.cond(i < s, lambda: double(ph), lambda: ph)
        return (ph, half), None

    (full, half), _ = jax.lax.scan(body, (phis, phis), jnp.arange(_SCALINGS))
    # With s = 0 no doubling ran: the half-step functions come from a direct series.
    half = jax.lax.cond(s == 0, lambda: _taylor(z / 2.0), lambda: half)
    return half, full


def _taylor(x):
    powers = [jnp.eye(x.shape[0], dtype=x.dtype)]
    for _ in range(_TAYLOR_TERMS - 1):
        powers.append(powers[-1] @ x)
    return tuple(sum(p / math.factorial(j + k) for j, p in enumerate(powers)) for k in range(4))


# Exponential Runge-Kutta methods in the convention of Hochbruck & Ostermann (Acta Numerica
# 2010): Y_i = exp(c_i h F0) y_n + h sum_j a_ij(h F0) N_j, y_{n+1} = exp(h F0) y_n +
# h sum_i b_i(h F0) N_i. A coefficient is a list of (node, k, weight): sum weight *
# phi_k(node * h F0).
_P = tuple[tuple[float, int, float], ...]
EXPONENTIAL_METHODS: dict[
    str, tuple[tuple[float, ...], tuple[tuple[_P, ...], ...], tuple[_P, ...]]
] = {
    # Krogstad's ETDRK4-B (J. Comput. Phys. 203, 2005): stiff order 3 (Hochbruck &
    # Ostermann), measured order 4-5 on the paper run.
    "krogstad": (
        (0.0, 0.5, 0.5, 1.0),
        (
            (),
            (((0.5, 1, 0.5),),),
            (((0.5, 1, 0.5), (0.5, 2, -1.0)), ((0.5, 2, 1.0),)),
            (((1.0, 1, 1.0), (1.0, 2, -2.0)), (), ((1.0, 2, 2.0),)),
        ),
        (
            ((1.0, 1, 1.0), (1.0, 2, -3.0), (1.0, 3, 4.0)),
            ((1.0, 2, 2.0), (1.0, 3, -4.0)),
            ((1.0, 2, 2.0), (1.0, 3, -4.0)),
            ((1.0, 2, -1.0), (1.0, 3, 4.0)),
        ),
    ),
}


def _equal_step(h, h0, solver: str):
    # A step's matrices belong to the first step's size: refuse any other step.
    return eqx.error_if(
        h,
        jnp.abs(h - h0) > 1e-9 * jnp.abs(h0),
        f"{solver} needs equal steps: use diffrax.ConstantStepSize (and t1 - t0 a whole "
        "multiple of dt0)",
    )


def _unwrap(term):
    # diffeqsolve wraps every term for the direction of time (forward only here).
    while not isinstance(term, StiffLinearTerm | DiagonalLinearTerm):
        term = term.term
    return term


def _axpy(scale, x: dict, y: dict) -> dict:
    return jax.tree.map(lambda a, b: scale * a + b, x, y)


class LawsonRK(diffrax.AbstractSolver):
    """An integrating-factor (Lawson) Runge-Kutta method with fixed steps.

    For `y' = F0 y + N(t, y)` and an explicit tableau `(c, a, b)`, one step of size `h` is

        Y_i     = exp(c_i h F0) y_n + h sum_j a_ij exp((c_i - c_j) h F0) N(t_n + c_j h, Y_j),
        y_{n+1} = exp(h F0) y_n + h sum_i b_i exp((1 - c_i) h F0) N(t_n + c_i h, Y_i),

    exact for the linear part and of the tableau's order in the step for the rest
    (`"rk4"`: 4, `"rk3"`: 3). `terms` is `MultiTerm(StiffLinearTerm, ODETerm)`. Every step must have
    the size of the first one (use `diffrax.ConstantStepSize`); the step is checked at run
    time. Dense output between steps is linear: make the save times fall on steps.

    Examples:
        The heat equation alone is propagated exactly, whatever the step:

        >>> import diffrax
        >>> import jax
        >>> import jax.numpy as jnp
        >>> import jaxsense as js
        >>> mesh = js.Mesh(8)
        >>> linear = js.StiffLinearTerm.from_bands(
        ...     js.assemble_mass(mesh), -1.0 * js.assemble_stiffness(mesh), "e")
        >>> rest = diffrax.ODETerm(lambda t, y, args: jax.tree.map(jnp.zeros_like, y))
        >>> y0 = {"e": js.interpolate(mesh, lambda xi: jnp.sin(jnp.pi * xi))}
        >>> solution = diffrax.diffeqsolve(
        ...     diffrax.MultiTerm(linear, rest), js.LawsonRK(), 0.0, 0.1, 0.05, y0,
        ...     stepsize_controller=diffrax.ConstantStepSize())
        >>> exact = jax.scipy.linalg.expm(0.1 * linear.generator) @ y0["e"]
        >>> bool(jnp.allclose(solution.ys["e"][-1], exact, rtol=1e-12))
        True
        >>> js.LawsonRK("rk5")
        Traceback (most recent call last):
        ...
        ValueError: tableau='rk5' is invalid: choose one of ('rk3', 'rk4')
    """

    tableau: str = eqx.field(static=True, default="rk4")

    term_structure: ClassVar = diffrax.MultiTerm[tuple[StiffLinearTerm, diffrax.AbstractTerm]]
    interpolation_cls: ClassVar[Callable[..., diffrax.LocalLinearInterpolation]] = (
        diffrax.LocalLinearInterpolation
    )

    def __check_init__(self):
        if self.tableau not in TABLEAUS:
            raise ValueError(
                f"tableau={self.tableau!r} is invalid: choose one of {tuple(TABLEAUS)}"
            )

    def order(self, terms):
        return ORDERS[self.tableau]

    def _fractions(self) -> list[float]:
        c, a, b = TABLEAUS[self.tableau]
        needed = set(c) | {1.0}
        needed |= {c[i] - c[j] for i, row in enumerate(a) for j, aij in enumerate(row) if aij}
        needed |= {1.0 - ci for ci, bi in zip(c, b, strict=True) if bi}
        return sorted(needed)

    def init(self, terms, t0, t1, y0, args):
        linear = _unwrap(terms.terms[0])
        dt = t1 - t0
        return dt, linear.exponentials(dt, self._fractions())

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del made_jump
        linear, rest = _unwrap(terms.terms[0]), terms.terms[1]
        h0, exps = solver_state
        c, a, b = TABLEAUS[self.tableau]
        h = t1 - t0
        h = _equal_step(h, h0, "LawsonRK")
        carried = {}  # exp(c_i h F0) y_n, shared between stages with equal nodes

        def at(ci):
            if ci not in carried:
                carried[ci] = linear.propagate(exps, ci, y0)
            return carried[ci]

        def combine(target, coefficients, rates):
            # Group the rates by their propagation fraction: one product per fraction.
            groups: dict[float, dict] = {}
            for cj, coef, r in zip(c, coefficients, rates, strict=False):
                if coef:
                    scaled = jax.tree.map(lambda v, coef=coef: coef * v, r)
                    frac = target - cj
                    groups[frac] = (
                        scaled if frac not in groups else _axpy(1.0, scaled, groups[frac])
                    )
            y = at(target)
            for frac, r in groups.items():
                y = _axpy(h, linear.propagate_rate(exps, frac, r), y)
            return y

        rates = []
        for i, ci in enumerate(c):
            stage = y0 if i == 0 else combine(ci, a[i], rates)
            rates.append(rest.vf(t0 + ci * h, stage, args))
        y1 = combine(1.0, b, rates)
        return y1, None, dict(y0=y0, y1=y1), solver_state, diffrax.RESULTS.successful

    def func(self, terms, t0, y0, args):
        linear, rest = _unwrap(terms.terms[0]), terms.terms[1]
        vf = rest.vf(t0, y0, args)
        if linear.form == "vector":
            vf = {**vf, linear.leaf: linear.mass_inverse @ vf[linear.leaf]}
        return _axpy(1.0, linear.vf(t0, y0, args), vf)


class ExponentialRK(diffrax.AbstractSolver):
    """An exponential Runge-Kutta method with fixed steps, for `M E' = A E + r(t, y)`.

    `method="krogstad"` is Krogstad's fourth-order ETDRK4-B. The coefficients
    `a_ij(h F0) M^-1` and `b_i(h F0) M^-1` are dense matrices computed once per solve from
    `phi_functions` (or taken from `StiffLinearTerm`'s cache for the same step), so a step
    is four evaluations of the sensor terms and eleven matrix-vector products; for the
    non-stiff leaves (positions, cost) the coefficients are their `h F0 -> 0` limits, the
    classical RK4 tableau. Unlike the Lawson methods the linear part enters the
    coefficients through `phi_k`, which removes the order reduction of integrating factors
    on stiff problems (measured: 1.6e-7 against 8.8e-5 for Lawson RK4 at h = 0.05 on the
    paper run). Vector form only (`StiffLinearTerm(form="vector")`).

    Examples:
        One step of `M E' = -K E` with no other rate is `exp(h F0) E`:

        >>> import diffrax
        >>> import jax
        >>> import jax.numpy as jnp
        >>> import jaxsense as js
        >>> mesh = js.Mesh(8)
        >>> linear = js.StiffLinearTerm.from_bands(
        ...     js.assemble_mass(mesh), -1.0 * js.assemble_stiffness(mesh), "e")
        >>> rest = diffrax.ODETerm(lambda t, y, args: jax.tree.map(jnp.zeros_like, y))
        >>> y0 = {"e": js.interpolate(mesh, lambda xi: jnp.sin(jnp.pi * xi))}
        >>> solution = diffrax.diffeqsolve(
        ...     diffrax.MultiTerm(linear, rest), js.ExponentialRK(), 0.0, 0.1, 0.1, y0,
        ...     stepsize_controller=diffrax.ConstantStepSize())
        >>> solution.ys["e"].shape
        (1, 7)
        >>> exact = jax.scipy.linalg.expm(0.1 * linear.generator) @ y0["e"]
        >>> bool(jnp.allclose(solution.ys["e"][-1], exact, rtol=1e-12))
        True
    """

    method: str = eqx.field(static=True, default="krogstad")

    term_structure: ClassVar = diffrax.MultiTerm[tuple[StiffLinearTerm, diffrax.AbstractTerm]]
    interpolation_cls: ClassVar[Callable[..., diffrax.LocalLinearInterpolation]] = (
        diffrax.LocalLinearInterpolation
    )

    def __check_init__(self):
        if self.method not in EXPONENTIAL_METHODS:
            raise ValueError(
                f"method={self.method!r} is invalid: choose one of {tuple(EXPONENTIAL_METHODS)}"
            )

    def order(self, terms):
        return 4

    def init(self, terms, t0, t1, y0, args):
        linear = _unwrap(terms.terms[0])
        if linear.form != "vector":
            raise ValueError("ExponentialRK integrates the vector form only: use LawsonRK")
        if linear.cached_only and linear.cached_method == self.method:
            # The matrices stay in the term, outside the loop carry: in the solver state
            # a reverse-mode solve would checkpoint (copy) them at every step, 400 x 158
            # x 79 floats for the paper run (measured: gradient 11x the forward, 3-4x
            # without). Each step checks it has the cached size (`_equal_step`).
            return linear.cached_step, None
        dt = t1 - t0
        return dt, linear.coefficients(dt, self.method)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del made_jump
        linear, rest = _unwrap(terms.terms[0]), terms.terms[1]
        h0, coefficients = solver_state
        if coefficients is None:
            coefficients = linear.cached_coefficients
        node_stack, source_stacks = coefficients
        c, a_spec, b_spec = EXPONENTIAL_METHODS[self.method]
        nodes, targets = _plan(self.method)
        h = t1 - t0
        h = _equal_step(h, h0, "ExponentialRK")
        leaf = linear.leaf
        stages = len(c)
        specs = [*a_spec, b_spec]  # row `stages` is the update
        # One product per source vector: y0 by every propagator, each rate by every
        # coefficient matrix it enters (stacked, so a batch makes a few large GEMMs).
        carried = dict(zip(nodes, _split(node_stack @ y0[leaf], len(nodes)), strict=True))
        parts: dict[int, list] = {i: [] for i in range(1, stages + 1)}
        rates = []
        for i in range(stages):
            if i == 0:
                y = y0
            else:
                node = c[i] if i < stages else 1.0
                y = _stage(y0, leaf, carried[node], parts[i], specs[i], rates, h)
            r = rest.vf(t0 + c[i] * h, y, args)
            rates.append(r)
            products = _split(source_stacks[i] @ r[leaf], len(targets[i]))
            for target, product in zip(targets[i], products, strict=True):
                parts[target].append(product)
        y1 = _stage(y0, leaf, carried[1.0], parts[stages], specs[stages], rates, h)
        return y1, None, dict(y0=y0, y1=y1), solver_state, diffrax.RESULTS.successful

    def func(self, terms, t0, y0, args):
        linear, rest = _unwrap(terms.terms[0]), terms.terms[1]
        vf = rest.vf(t0, y0, args)
        vf = {**vf, linear.leaf: linear.mass_inverse @ vf[linear.leaf]}
        return _axpy(1.0, linear.vf(t0, y0, args), vf)


def _plan(method: str) -> tuple[tuple[float, ...], tuple[tuple[int, ...], ...]]:
    """The static layout of a step: the nonzero nodes, and for each stage's rate the rows
    (stages, and `len(c)` for the update) whose coefficient is nonzero."""
    c, a_spec, b_spec = EXPONENTIAL_METHODS[method]
    specs = [*a_spec, b_spec]
    nodes = tuple(sorted({node for node in c if node} | {1.0}))
    targets = tuple(
        tuple(i for i in range(j + 1, len(specs)) if j < len(specs[i]) and specs[i][j])
        for j in range(len(c))
    )
    return nodes, targets


def _split(stacked, parts: int):
    return list(stacked.reshape(parts, -1))


def _stage(y0, leaf, carried, products, spec_row, rates, h):
    # Y = exp(c h F0) y0 + h sum_j a_ij(h F0) M^-1 r_j; other leaves by the RK4 limit.
    y = {leaf: carried + h * sum(products)} if products else {leaf: carried}
    for name, value in y0.items():
        if name == leaf:
            continue
        for spec, r in zip(spec_row, rates, strict=False):
            if spec:
                value = value + h * sum(w / math.factorial(k) for _, k, w in spec) * r[name]
        y[name] = value
    return y


def exponential_coefficients(linear: StiffLinearTerm, dt, method: str = "krogstad"):
    """The matrices of one step of `method` with step `dt`, stacked as `_plan` lays them
    out: `[exp(c dt F0) for c in nodes]`, and for each stage's rate the matrices
    `a_ij(dt F0) M^-1` (and `b_j(dt F0) M^-1`) it is multiplied by."""
    c, a_spec, b_spec = EXPONENTIAL_METHODS[method]
    specs = [*a_spec, b_spec]
    nodes, targets = _plan(method)
    half, full = linear.phis(dt)
    table = {0.5: half, 1.0: full}

    def matrix(spec):
        return sum(w * table[node][k] for node, k, w in spec) @ linear.mass_inverse

    node_stack = jnp.concatenate([table[node][0] for node in nodes])
    source_stacks = tuple(
        jnp.concatenate([matrix(specs[i][j]) for i in targets[j]])
        if targets[j]
        else jnp.zeros((0, linear.generator.shape[0]), linear.generator.dtype)
        for j in range(len(c))
    )
    return node_stack, source_stacks


def phi_scalars(z: Float[Array, "..."]) -> tuple[Array, Array, Array, Array]:
    """`(phi_0(z), ..., phi_3(z))` element by element (see `phi_functions`).

    A Taylor series below `|z| = 1` (18 terms: truncation below 1/18! ~ 2e-16), the
    recurrence `phi_{k+1} = (phi_k - 1/k!) / z` above, where it loses at most a digit.

    Arguments:
        z: the arguments, any shape (dimensionless).

    Returns:
        `(phi_0(z), phi_1(z), phi_2(z), phi_3(z))`, each of the shape of `z`.

    Examples:
        At `z = 0` the values are `1/k!`:

        >>> import jax.numpy as jnp
        >>> import jaxsense as js
        >>> phis = js.phi_scalars(jnp.array([0.0, -2.0]))
        >>> [round(float(phi[0]), 6) for phi in phis]
        [1.0, 1.0, 0.5, 0.166667]
        >>> round(float(phis[1][1]), 6)  # phi_1(-2) = (exp(-2) - 1) / -2
        0.432332
    """
    small = jnp.abs(z) < 1.0
    near = jnp.where(small, z, 0.0)
    far = jnp.where(small, 1.0, z)  # keeps both branches finite (and their gradients)
    taylor = []
    for k in range(4):
        term = jnp.full_like(z, 1.0 / math.factorial(k + 17))
        for j in range(16, -1, -1):  # Horner: sum_j near^j / (j + k)!
            term = term * near + 1.0 / math.factorial(j + k)
        taylor.append(term)
    recurrence = [jnp.exp(far)]
    for k in range(3):
        recurrence.append((recurrence[-1] - 1.0 / math.factorial(k)) / far)
    return tuple(jnp.where(small, t, r) for t, r in zip(taylor, recurrence, strict=True))


class DiagonalLinearTerm(diffrax.AbstractTerm):
    """A constant linear part that acts element by element: `y_leaf' = rates[leaf] * y_leaf`.

    This is what a diagonalisable operator becomes in its eigenbasis: for a covariance,
    `P -> F0 P + P F0^T` is `P~_ij -> (lambda_i + lambda_j) P~_ij` in the eigenvectors of
    `F0` (`_covariance.ModalBasis`); for a vector, `E~_i -> lambda_i E~_i`. `rates` maps
    each stiff leaf to its rates (broadcast against the leaf: a stack of covariances
    shares one array); leaves not in `rates` have no linear part.

    Examples:
        >>> import jax.numpy as jnp
        >>> import jaxsense as js
        >>> linear = js.DiagonalLinearTerm({"p": jnp.array([-1.0, -2.0, -4.0])})
        >>> rate = linear.vf(0.0, {"p": jnp.ones(3), "cost": jnp.ones(())}, None)
        >>> rate["p"].tolist(), float(rate["cost"])
        ([-1.0, -2.0, -4.0], 0.0)
    """

    rates: dict[str, Float[Array, "..."]]
    cached_step: Float[Array, ""] | None = None
    cached_coefficients: dict | None = None  # coefficients(cached_step, "krogstad")

    def vf(self, t, y, args):
        out = jax.tree.map(jnp.zeros_like, y)
        for leaf, rates in self.rates.items():
            out[leaf] = rates * y[leaf]
        return out

    def contr(self, t0, t1, **kwargs):
        return t1 - t0

    def prod(self, vf, control):
        return jax.tree.map(lambda v: control * v, vf)

    def with_step(self, dt) -> DiagonalLinearTerm:
        """The same term with the step's coefficients computed once, outside the time loop
        (in the solver state they would be carried, and copied, through every step)."""
        dt = jnp.asarray(dt, next(iter(self.rates.values())).dtype)
        return dataclasses.replace(self, cached_step=dt, cached_coefficients=self.coefficients(dt))

    def coefficients(self, dt, method: str = "krogstad") -> dict:
        """Per stiff leaf: `(exp(c dt rates) for c in nodes)` and, per stage and update
        row, the arrays `a_ij(dt rates)` (`None` where the tableau has a zero)."""
        c, a_spec, b_spec = EXPONENTIAL_METHODS[method]
        nodes, _ = _plan(method)

        def of(rates):
            table = {node: phi_scalars((node * dt) * rates) for node in nodes}

            def coefficient(spec):
                return sum(w * table[node][k] for node, k, w in spec) if spec else None

            rows = tuple(tuple(coefficient(spec) for spec in row) for row in (*a_spec, b_spec))
            return tuple(table[node][0] for node in nodes), rows

        return {leaf: of(rates) for leaf, rates in self.rates.items()}


class DiagonalExponentialRK(diffrax.AbstractSolver):
    """`ExponentialRK` for a linear part that is diagonal (`DiagonalLinearTerm`).

    The same tableau (`method="krogstad"`: ETDRK4-B), but every `phi_k(h lambda)` is a
    number per entry, so the coefficients cost O(size) to compute and a step adds only
    element-wise products to the four evaluations of the rest: for an `n x n` covariance
    it is the whole point of the eigenbasis, whose `phi` functions would otherwise be
    `n^2 x n^2` operators. Leaves without a linear part take the classical RK4 limit.
    Fixed, equal steps (`diffrax.ConstantStepSize`) as for `ExponentialRK`.

    Examples:
        `y' = rates * y` alone is propagated exactly, `y(t) = exp(t rates) y(0)`:

        >>> import diffrax
        >>> import jax
        >>> import jax.numpy as jnp
        >>> import jaxsense as js
        >>> rates = jnp.array([-1.0, -2.0, -4.0])
        >>> rest = diffrax.ODETerm(lambda t, y, args: jax.tree.map(jnp.zeros_like, y))
        >>> terms = diffrax.MultiTerm(js.DiagonalLinearTerm({"p": rates}), rest)
        >>> solution = diffrax.diffeqsolve(
        ...     terms, js.DiagonalExponentialRK(), 0.0, 0.5, 0.25, {"p": jnp.ones(3)},
        ...     stepsize_controller=diffrax.ConstantStepSize())
        >>> bool(jnp.allclose(solution.ys["p"][-1], jnp.exp(0.5 * rates), rtol=1e-12))
        True
    """

    method: str = eqx.field(static=True, default="krogstad")

    term_structure: ClassVar = diffrax.MultiTerm[tuple[DiagonalLinearTerm, diffrax.AbstractTerm]]
    interpolation_cls: ClassVar[Callable[..., diffrax.LocalLinearInterpolation]] = (
        diffrax.LocalLinearInterpolation
    )

    def __check_init__(self):
        if self.method not in EXPONENTIAL_METHODS:
            raise ValueError(
                f"method={self.method!r} is invalid: choose one of {tuple(EXPONENTIAL_METHODS)}"
            )

    def order(self, terms):
        return 4

    def init(self, terms, t0, t1, y0, args):
        linear = _unwrap(terms.terms[0])
        if linear.cached_coefficients is not None and self.method == "krogstad":
            return linear.cached_step, None
        return t1 - t0, linear.coefficients(t1 - t0, self.method)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del made_jump
        linear, rest = _unwrap(terms.terms[0]), terms.terms[1]
        h0, coefficients = solver_state
        if coefficients is None:
            coefficients = linear.cached_coefficients
        c, a_spec, b_spec = EXPONENTIAL_METHODS[self.method]
        nodes, _ = _plan(self.method)
        h = _equal_step(t1 - t0, h0, "DiagonalExponentialRK")
        specs = [*a_spec, b_spec]
        rates = []

        def stage(i, node):
            # Stiff leaves: exp(c h Lambda) y0 + h sum_j a_ij(h Lambda) N_j; others: RK4.
            y = {}
            for name, value in y0.items():
                if name in coefficients:
                    exponentials, rows = coefficients[name]
                    value = dict(zip(nodes, exponentials, strict=True))[node] * value
                    for coef, r in zip(rows[i], rates, strict=False):
                        if coef is not None:
                            value = value + h * coef * r[name]
                else:
                    for spec, r in zip(specs[i], rates, strict=False):
                        if spec:
                            weight = sum(w / math.factorial(k) for _, k, w in spec)
                            value = value + h * weight * r[name]
                y[name] = value
            return y

        for i, ci in enumerate(c):
            # The barrier materialises the stage: without it XLA fuses the element-wise
            # combination into the matrix products of the rest, whose fused CPU loops
            # were measured several times slower than a plain GEMM.
            y = y0 if i == 0 else jax.lax.optimization_barrier(stage(i, ci))
            rates.append(rest.vf(t0 + ci * h, y, args))
        y1 = stage(len(c), 1.0)
        return y1, None, dict(y0=y0, y1=y1), solver_state, diffrax.RESULTS.successful

    def func(self, terms, t0, y0, args):
        linear, rest = _unwrap(terms.terms[0]), terms.terms[1]
        return _axpy(1.0, linear.vf(t0, y0, args), rest.vf(t0, y0, args))


# Substeps per step of a known input (`exponential_inputs`): its error 2e-11 relative on the
# paper's line with a source 1 + sin 3t sampled every 0.05 (tests/test_estimate.py).
INPUT_SUBSTEPS = 8


def exponential_inputs(generator, mass_inverse, load, times, step, substeps=INPUT_SUBSTEPS):
    """`u_i = ∫_0^D exp((D - t) F) M^-1 b(t_i + t) dt` for each `t_i` of `times` (`F`:
    `generator`, `D`: `step`, `b(t)`: `load(t)`, a vector before the mass solve): a known
    input's contribution to the exact one-step map `X_{i+1} = exp(D F) X_i + u_i`.

    `substeps` exponential substeps per step: over each, of length `h`, the load is its
    quadratic through the substep's ends and midpoint, integrated exactly against the
    exponential: with `s = t / h` and `∫_0^h exp((h - t) F) s^k dt = k! h phi_{k+1}(h F)`,
    the input is `h phi1 b_0 + h phi2 (4 b_m - 3 b_0 - b_1) + 4 h phi3 (b_0 - 2 b_m + b_1)`
    (after `M^-1`). Exact in the stiff modes and for a load quadratic in time; otherwise
    its error falls like `h^4` (Simpson's rule's order, tests/test_estimate.py).
    """
    n = generator.shape[0]
    h = step / substeps
    _, (e, p1, p2, p3) = phi_functions(h * generator)
    p1, p2, p3 = (h * p @ mass_inverse for p in (p1, p2, p3))

    def one(t):
        def sub(x, j):
            t0 = t + j * h
            b0, bm, b1 = (load(t0 + c * h) for c in (0.0, 0.5, 1.0))
            forced = p1 @ b0 + p2 @ (4 * bm - 3 * b0 - b1) + 4 * p3 @ (b0 - 2 * bm + b1)
            return e @ x + forced, None

        x, _ = jax.lax.scan(sub, jnp.zeros(n, times.dtype), jnp.arange(substeps))
        return x

    return jax.vmap(one)(times)
