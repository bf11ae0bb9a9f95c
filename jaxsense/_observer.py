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
import lineax as lx
from jaxtyping import Array, Float

from ._fem import (
    Mesh,
    Tridiagonal,
    assemble_advection,
    assemble_mass,
    assemble_stiffness,
    assemble_weighted_advection,
    assemble_weighted_mass,
    assemble_weighted_stiffness,
    at_quadrature,
    integrate,
    load_vector,
    slope_per_element,
)
from ._guidance import AbstractGuidance, LyapunovGuidance
from ._integrators import StiffLinearTerm
from ._problem import DENSE_LIMIT, Process, Scenario, coefficient_values
from ._sensors import (
    AbstractShape,
    admissible_bounds,
    apply_observer_gain,
    assemble_observer_gain,
    noise_input_vectors,
    seen_error_energy,
)


def assemble_system_bands(mesh: Mesh, process: Process) -> Tridiagonal:
    """Bands of the Galerkin operator `A = -a1 K - a2 G - a3 M`.

    A constant coefficient scales its constant matrix (the paper's case, unchanged); one
    that varies with position is integrated with it by the mesh's Gauss rule
    (`-∫ a1 phi_j' phi_i'`, `-∫ a2 phi_j' phi_i`, `-∫ a3 phi_j phi_i`): A stays tridiagonal.
    """
    points, _ = mesh.quadrature()

    def term(coefficient, constant, weighted) -> Tridiagonal:
        if callable(coefficient):
            return weighted(mesh, -coefficient_values(coefficient, points))
        return (-coefficient) * constant(mesh)

    return (
        term(process.diffusion, assemble_stiffness, assemble_weighted_stiffness)
        + term(process.advection, assemble_advection, assemble_weighted_advection)
        + term(process.decay, assemble_mass, assemble_weighted_mass)
    )


def assemble_system(mesh: Mesh, process: Process) -> Float[Array, "n n"]:
    """The Galerkin operator `A = -a1 K - a2 G - a3 M` (dense).

    Arguments:
        mesh: the mesh (`Mesh`).
        process: the PDE's coefficients (`Process`: `a1` diffusion, `a2` advection, `a3`
            decay).

    Returns:
        The dense matrix `A`, shape `(n_unknowns, n_unknowns)`.

    Examples:
        Pure diffusion, `A = -a1 K`: on `js.Mesh(8)` the first row is
        `-a1 / h (2, -1, 0, ...)` with `a1 = 0.005`, `h = 1/8`:

        >>> import jaxsense as js
        >>> system = js.assemble_system(js.Mesh(8), js.Process(0.005, 0.0, 0.0))
        >>> system.shape
        (7, 7)
        >>> [round(a, 12) for a in system[0, :3].tolist()]
        [-0.08, 0.04, 0.0]
    """
    return assemble_system_bands(mesh, process).to_dense()


class Observer(eqx.Module):
    """The assembled coupled system for one scenario; `vector_field` has diffrax's signature.

    The Galerkin matrices are tridiagonal. Up to `DENSE_LIMIT` unknowns `M^-1 A` is
    precomputed densely (two small matvecs per evaluation are the fastest there); above
    it every product and every solve with `M` is banded, so a step costs O(n m) and
    `n` in the thousands is practical (`benchmarks/bench_batch.py` measures both).

    Examples:
        >>> import jax
        >>> import jax.numpy as jnp
        >>> import jaxsense as js
        >>> mesh = js.Mesh(8)
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=mesh, t_final=0.5, num_saves=3)
        >>> observer = js.Observer(scenario)
        >>> observer.banded, observer.generator.shape  # 7 unknowns: dense M^-1 A
        (False, (7, 7))
        >>> y = {"state": js.interpolate(mesh, js.paper_initial_condition),
        ...      "estimate": jnp.zeros(7), "positions": jnp.array([0.5]), "cost": jnp.zeros(())}
        >>> rates = jax.eval_shape(observer.vector_field, 0.0, y, None)  # traced, not run
        >>> {name: rate.shape for name, rate in rates.items()}
        {'cost': (), 'estimate': (7,), 'positions': (1,), 'state': (7,)}
    """

    mesh: Mesh
    shape: AbstractShape
    noise_shape: AbstractShape
    policy: AbstractGuidance
    banded: bool = eqx.field(static=True)
    mass: Tridiagonal
    system: Tridiagonal  # A
    generator: Float[Array, "n n"] | None  # M^-1 A, dense path only
    mass_inverse: Float[Array, "n n"] | None  # dense path only
    active: Float[Array, " m"]
    lower: Float[Array, ""]
    upper: Float[Array, ""]
    process_input: Float[Array, " n"]  # M^-1 B1 sqrt(q)
    measurement_scale: Float[Array, ""]  # sqrt(r)
    source: object = None  # Process.source, f(xi, t): the known input b2 u, or None

    def __init__(self, scenario: Scenario, *, banded: bool | None = None):
        self.mesh = scenario.mesh
        self.shape = scenario.sensors.shape
        self.noise_shape = scenario.sensors.noise_shape
        self.policy = scenario.policy
        if banded is None:
            banded = scenario.solver.banded
        self.banded = self.mesh.n_unknowns > DENSE_LIMIT if banded is None else banded
        self.mass = assemble_mass(self.mesh)
        self.system = assemble_system_bands(self.mesh, scenario.process)
        if self.banded:
            self.generator = self.mass_inverse = None
        else:
            # M is well conditioned (cond <= 3): its dense inverse is accurate.
            self.mass_inverse = jnp.linalg.inv(self.mass.to_dense())
            self.generator = self.mass_inverse @ self.system.to_dense()
        self.source = scenario.process.source
        self.active = scenario.sensors.active.astype(scenario.sensors.positions.dtype)
        self.lower, self.upper = admissible_bounds(self.mesh.length, self.shape.half_width)
        noise = scenario.noise
        if noise is None:
            self.process_input = jnp.zeros(self.mesh.n_unknowns)
            self.measurement_scale = jnp.zeros(())
        else:
            points, _ = self.mesh.quadrature()
            b1 = load_vector(self.mesh, noise.process_shape(points))
            self.process_input = self.solve_mass(b1) * jnp.sqrt(noise.process_intensity)
            self.measurement_scale = jnp.sqrt(noise.measurement_intensity)

    def solve_mass(self, rhs: Float[Array, "n ..."]) -> Float[Array, "n ..."]:
        """`M^-1 rhs` for a vector or the columns of a matrix."""
        if not self.banded:
            return self.mass_inverse @ rhs
        column = rhs.ndim == 1
        out = self.mass.solve(rhs[:, None] if column else rhs)
        return out[:, 0] if column else out

    def source_load(self, t) -> Float[Array, " n"]:
        """`b(t)_i = ∫ f(xi, t) phi_i`, the known input's load vector (before the mass
        solve), by the mesh's Gauss rule; zero without a source."""
        if self.source is None:
            return jnp.zeros(self.mesh.n_unknowns)
        points, _ = self.mesh.quadrature()
        t = jnp.asarray(t, points.dtype)
        return load_vector(self.mesh, jnp.broadcast_to(self.source(points, t), points.shape))

    def admissible(self, positions: Float[Array, " m"]) -> Float[Array, " m"]:
        """Positions clipped into `[dxi, l - dxi]`."""
        return jnp.clip(positions, self.lower, self.upper)

    # The vector fields are jitted functions of their own: a solver traces its field once
    # per stage of every step it traces (nine times for one ETDRK4 solve), and a jitted
    # function is traced once for each set of shapes and reused, within the same program.
    # The numbers are the same; the program is smaller and traced faster (time to the
    # first result, benchmarks/first_result.py).
    @eqx.filter_jit
    def vector_field(self, t, y: dict, args) -> dict:
        """Drift for `y = {state, estimate, positions, cost}` (and `nominal` with noise).

        The sensors move with the policy velocity, projected so that no sensor leaves
        `[dxi, l - dxi]` (a sensor on the bound may only move inwards); inactive slots
        neither sense nor move. The policy sees the nominal error `ebar = xbar - xhat`
        (3.10) when the nominal state (3.9) is carried, and `e` otherwise (noise-free,
        where `xbar = x`). `cost` accumulates `∫ ||e||^2 dt` so the time-integrated error
        is differentiable at solver accuracy.
        """
        positions = self.admissible(y["positions"])
        error = y["state"] - y["estimate"]
        gain = apply_observer_gain(self.mesh, self.shape, positions, error, self.active)
        fields = ["state", "estimate"] + (["nominal"] if "nominal" in y else [])
        if self.banded:
            rhs = jnp.stack([self.system.matvec(y[name]) for name in fields], axis=1)
            if self.source is not None:  # the known input drives every field (3.1), (3.9)
                rhs = rhs + self.source_load(t)[:, None]
            rates = self.solve_mass(rhs.at[:, 1].add(gain))
            out = {name: rates[:, i] for i, name in enumerate(fields)}
        else:
            out = {name: self.generator @ y[name] for name in fields}
            out["estimate"] = out["estimate"] + self.mass_inverse @ gain
            if self.source is not None:
                forced = self.mass_inverse @ self.source_load(t)
                out = {name: rate + forced for name, rate in out.items()}
        nominal_error = y["nominal"] - y["estimate"] if "nominal" in y else error
        out["positions"] = self.sensor_velocity(t, y["positions"], nominal_error)
        out["cost"] = error @ self.mass.matvec(error)
        return out

    @eqx.filter_jit
    def error_field(self, t, y: dict, args) -> dict:
        """Non-stiff part of the noise-free error system, for `y = {error, positions, cost}`.

        `M E' = A E - Q(s) E`: the returned `error` rate is `-Q(s) E` *before* the mass
        solve (the integrator propagates `A` exactly, see `integrators.StiffLinearTerm`).
        The true state does not depend on the sensors, so it is not integrated here.
        """
        positions = self.admissible(y["positions"])
        error = y["error"]
        gain = apply_observer_gain(self.mesh, self.shape, positions, error, self.active)
        return {
            "error": -gain,
            "positions": self.sensor_velocity(t, y["positions"], error),
            "cost": error @ self.mass.matvec(error),
        }

    @eqx.filter_jit
    def covariance_rest(self, t, y: dict, args) -> dict:
        """`covariance_field` without the constant part `F0 P + P F0^T` (`F0 = M^-1 A`),
        for the integrating-factor solvers."""
        p = y["covariance"]
        positions = self.admissible(y["positions"])
        gain = assemble_observer_gain(self.mesh, self.shape, positions, self.active)
        h = -self.solve_mass(gain.matvec(p).T)
        return {
            "covariance": h + h.T + self.noise_intensity(positions),
            "positions": self.sensor_velocity(t, y["positions"], jnp.zeros(p.shape[0], p.dtype)),
            "cost": jnp.sum(self.mass.matvec(p).diagonal()),
        }

    def linear_term(self, leaf: str, form: str = "vector"):
        """The constant stiff part as an `integrators.StiffLinearTerm`."""
        if self.generator is not None:  # dense path: M^-1 and M^-1 A are already here
            return StiffLinearTerm(self.generator, self.mass_inverse, leaf, form)
        return StiffLinearTerm.from_bands(self.mass, self.system, leaf, form)

    def sensor_velocity(
        self, t, positions: Float[Array, " m"], error: Float[Array, " n"]
    ) -> Float[Array, " m"]:
        """The policy velocity, zero for inactive slots and projected onto `[dxi, l - dxi]`.

        A sensor on a bound may only move inwards (docs/reproduction.md §8). The integrated
        coordinate can pass the bound within the one step that straddles it (at most
        `|v| dt`, measured `|v| dt / 6` for ETDRK4); the sensors sense, and `Trajectory`
        reports, the position clipped onto the bound, so a sensor leaving the bound
        again starts at most one step late.
        """
        velocity = self.active * self.policy.velocity(
            self.mesh, self.shape, self.admissible(positions), error, t=t
        )
        blocked = ((positions <= self.lower) & (velocity < 0)) | (
            (positions >= self.upper) & (velocity > 0)
        )
        return jnp.where(blocked, 0.0, velocity)

    def noise_columns(self, positions: Float[Array, " m"]) -> Float[Array, "n 1+m"]:
        """`[sqrt(q) bbar, sqrt(r) nbar_1, ..., sqrt(r) nbar_m]`: `S(s)` is their outer product."""
        return jnp.concatenate(
            [self.process_input[:, None], self.measurement_inputs(positions)], axis=1
        )

    def noise_intensity(self, positions: Float[Array, " m"]) -> Float[Array, "n n"]:
        """`S(s) = q bbar bbar^T + r sum_k nbar_k nbar_k^T`, the error's noise intensity."""
        columns = self.noise_columns(positions)
        return columns @ columns.T

    @eqx.filter_jit
    def covariance_field(self, t, y: dict, args) -> dict:
        """Drift for `y = {covariance, positions, cost}`: the error's Lyapunov equation.

        With `L = C*` and positions that do not depend on the measurements, the Galerkin
        error `dE = F(s) E dt + noise`, `F(s) = M^-1 (A - Q(s))`, has the second moment
        `P = E[E E^T]` with

            P' = F(s) P + P F(s)^T + S(s),       E||e||^2 = tr(M P),

        so `cost` accumulates `∫ tr(M P) dt`. `F P` is formed without a dense `F`:
        `A P` and `Q P` are band products, then one product (or banded solve) with `M^-1`.
        `P` stays symmetric because the rate is `H + H^T`.
        """
        p = y["covariance"]
        positions = self.admissible(y["positions"])
        gain = assemble_observer_gain(self.mesh, self.shape, positions, self.active)
        # Band products act on the last axis: for symmetric P, band.matvec(P).T = band @ P.
        coupled = self.system.matvec(p).T - gain.matvec(p).T
        h = self.solve_mass(coupled)
        return {
            "covariance": h + h.T + self.noise_intensity(positions),
            "positions": self.sensor_velocity(t, y["positions"], jnp.zeros(p.shape[0], p.dtype)),
            "cost": jnp.sum(self.mass.matvec(p).diagonal()),
        }

    def measurement_inputs(self, positions: Float[Array, " m"]) -> Float[Array, "n m"]:
        """Columns `sqrt(r) M^-1 ∫ c_k d_k phi_i`: how each channel `dV_k` enters `xhat`."""
        rows = noise_input_vectors(self.mesh, self.shape, self.noise_shape, positions)
        return self.measurement_scale * self.solve_mass((self.active[:, None] * rows).T)

    def diffusion(self, t, y: dict, args) -> lx.PyTreeLinearOperator:
        """Noise term for the Brownian channels `(w, v_1, ..., v_m)` (unit intensity).

        `dX += M^-1 B1 sqrt(q) dW_0` and `dXhat += sum_k sqrt(r) M^-1 C*D_k dW_k`; it
        depends on the state only through the sensor positions, which carry no noise.
        """
        positions = self.admissible(y["positions"])
        m = positions.shape[0]
        zeros = jax.tree.map(lambda a: jnp.zeros(a.shape + (1 + m,), a.dtype), y)
        columns = {
            **zeros,
            "state": zeros["state"].at[:, 0].set(self.process_input),
            "estimate": zeros["estimate"].at[:, 1:].set(self.measurement_inputs(positions)),
        }
        return lx.PyTreeLinearOperator(columns, jax.eval_shape(lambda: y))


def error_norm(
    mass: Tridiagonal | Float[Array, "n n"], error: Float[Array, "... n"]
) -> Float[Array, "..."]:
    """`||e|| = sqrt(E^T M E)`, the L2 norm of a Galerkin field (`M` banded or dense).

    Arguments:
        mass: the mass matrix `M`, as a `Tridiagonal` or dense of shape `(n, n)`.
        error: Galerkin coefficients `E`, shape `(..., n)` (leading axes are batched).

    Returns:
        `||E||`, shape `(...)`.

    Examples:
        >>> import jax.numpy as jnp
        >>> import jaxsense as js
        >>> mesh = js.Mesh(8)
        >>> e = js.interpolate(mesh, lambda xi: jnp.sin(jnp.pi * xi))
        >>> round(float(js.error_norm(js.assemble_mass(mesh), e)), 6)  # ~ sqrt(1/2)
        0.698078
        >>> js.error_norm(js.assemble_mass(mesh).to_dense(), jnp.stack([e, 2 * e])).shape
        (2,)
    """
    if isinstance(mass, Tridiagonal):
        return jnp.sqrt(jnp.sum(error * mass.matvec(error), axis=-1))
    return jnp.sqrt(jnp.einsum("...i,ij,...j->...", error, mass, error))


def lyapunov_functional(
    mesh: Mesh,
    process: Process,
    shape: AbstractShape,
    positions: Float[Array, " m"],
    error: Float[Array, " n"],
    policy: LyapunovGuidance | None = None,
    active: Float[Array, " m"] | None = None,
) -> Float[Array, ""]:
    """`V = -<ebar, A_o(s) ebar>_g` of (3.12), `A_o = A - C*C`, for a Galerkin `ebar`.

    Integrating by parts with `ebar(0) = ebar(l) = 0`,

        V = ∫ a1 g ebar'^2 + ∫ (a1 g' + a2 g) ebar ebar' + ∫ a3 g ebar^2
            + ∫ g sum_k c_k^2 ebar^2,

    with `g'` from autodiff and the coefficients constants or functions of `xi` (the
    divergence form of `Process`). For `g = 1`, `V = -(1/2) d/dt ||ebar||^2`: the rate at which the
    error norm falls.

    Arguments:
        mesh: the mesh (`Mesh`).
        process: the PDE's coefficients (`Process`).
        shape: the sensors' shaping function (`AbstractShape`).
        positions: the sensor centres, shape `(m,)`, in units of length.
        error: the Galerkin error `E`, shape `(n_unknowns,)`.
        policy: the Lyapunov law whose weight `g` is used; `None` (default):
            `LyapunovGuidance()`, whose `g = 1`.
        active: per-sensor weights, shape `(m,)`; `None` (default): all on.

    Returns:
        `V`, a scalar (per unit of time, like `-(1/2) d/dt ||ebar||^2` for `g = 1`).

    Examples:
        With `g = 1` (the default law's weight), `V = -E^T (A - Q(s)) E`:

        >>> import jax.numpy as jnp
        >>> import jaxsense as js
        >>> mesh, box, s = js.Mesh(8), js.SmoothedBox(), jnp.array([0.5])
        >>> e = js.interpolate(mesh, lambda xi: jnp.sin(jnp.pi * xi))
        >>> v = js.lyapunov_functional(mesh, js.Process(), box, s, e)
        >>> a = js.assemble_system(mesh, js.Process())
        >>> q = js.assemble_observer_gain(mesh, box, s).to_dense()
        >>> round(float(v), 6), bool(jnp.isclose(v, -e @ (a - q) @ e, rtol=1e-12))
        (0.168751, True)
    """
    points, _ = mesh.quadrature()
    weight = (policy or LyapunovGuidance()).weight_at
    g = weight(points)
    dg = jax.vmap(jax.vmap(jax.grad(lambda x: weight(x[None])[0])))(points)
    e = at_quadrature(mesh, error)
    de = slope_per_element(mesh, error)[:, None]
    a1, a2, a3 = (
        coefficient_values(c, points) for c in (process.diffusion, process.advection, process.decay)
    )
    integrand = a1 * g * de**2 + (a1 * dg + a2 * g) * e * de + a3 * g * e**2
    # The sensor term by the mesh's sensor rule, like Q(s) in the vector field.
    return integrate(mesh, integrand) + seen_error_energy(
        mesh, shape, positions, error, weight, active
    )
