"""Simulation in the plane: the process, the `L = C*` observer and the vehicles together.

The Galerkin system (modal basis of `_grid`) for the true field `x` and the observer error
`e = x - x̂` (`x̂(0) = 0` unless the process gives `initial_estimate`), noise-free:

    M x' = -(a1 K + a3 M) x - Adv x + b(t),        M e' = -(a1 K + a3 M) e - Adv e - Q(s) e,

with `Q(s)` the Galerkin form of `C*C` (`_sensors.SensorTerms.gram`) and `b(t)` the known
source's load (the estimate receives it too, so the error does not). With a `PlaneNoise`
both receive the process noise and `e` the gain times the output noise (`_noise`); the
run then also carries the process's deviation from its noise-free nominal, `d = x - x̄`
(same dynamics, driven by the noise alone), because the laws read what the estimator
can compute, the nominal error `ē = x̄ - x̂ = e - d` (1D: (3.9)), and Case 1 the
measured output error. The diffusion is
diagonal in the modal basis and integrated exactly by the exponential RK4 of the 1D engine
(`DiagonalExponentialRK`, ETDRK4-B); advection, the sensor terms and the vehicles are its
explicit part. Coefficients `a1`, `a3` that vary with position keep the constants `ā1 =
max a1`, `ā3 = max a3` in that exact diagonal part and move `K(a1 - ā1) + M(a3 - ā3)` into
the explicit stencil beside advection (`_coefficients`: one 9-point pass per stage, the
constant case's cost; `docs/plane.md`, "Coefficients that vary", for its measured stability,
order and cost). `PlaneStepper` wraps that solver as a diffrax solver and adds the vehicles'
sampled-data autopilot (`_vehicles`): commands are held over each step.

Averaged outputs (`AveragedOutputs`, `PlaneFilter`: one `FilterModel`) replace `Q(s) e`
by the gain's correction. `expected_traced`, `jaxsense.expected_error` in the plane, runs
the same solve noise-free with the error covariance's Lyapunov equation on the block of
lowest modes beside it (`Lyapunov`).
"""

from __future__ import annotations

from typing import ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from .._defaults import PLANE
from .._guidance import RecedingHorizonGuidance
from .._integrators import DiagonalExponentialRK, DiagonalLinearTerm
from .._observers import AveragedOutputs
from .._problem import Scenario
from ..results import AbstractRun, Result, result_code
from ._coefficients import explicit_operator, initial_values, process_rates, source_load
from ._filtering import (
    FilterModel,
    block_outputs,
    filter_model,
    kept_modes,
    modal_advection,
    sine_columns,
)
from ._grid import Grid, Kronecker, Stencil, noise_spectrum, to_modal, to_nodal
from ._guidance import AbstractPlanePolicy
from ._noise import process_increment, report_noise
from ._process import PlaneProcess
from ._sensors import RadialNoiseProfile, RadialSmoothedBox, sensor_terms
from ._vehicles import Vehicles, acceleration, braking_cap, project

PLANE_LENGTH_SCALE = PLANE["length_scale"]


class PlaneModel(eqx.Module):
    """What the vector field and the autopilot read at every step (diffrax's `args`)."""

    grid: Grid
    shape: RadialSmoothedBox
    vehicles: Vehicles
    policy: AbstractPlanePolicy
    wind: Kronecker | Stencil  # the explicit part's operator (`_coefficients`)
    mass: Float[Array, "Nx Ny"]
    low: Float[Array, "2"]
    high: Float[Array, "2"]
    dt: Float[Array, ""]
    control_period: Float[Array, ""]
    steps_per_control: int = eqx.field(static=True)
    filter: FilterModel | None = None
    advection_block: Float[Array, "r r"] | None = None  # the Kalman gain's F_r (advection)
    noise_block: Float[Array, " r"] | None = None  # q g on the block's modes
    block_mass: Float[Array, " r"] | None = None  # M on the block's modes
    lyapunov: Lyapunov | None = None  # expected_error's covariance P_c on the block
    key: Array | None = None  # the noise's PRNG key (None: noise-free)
    process_scale: Float[Array, "Nx Ny"] | None = None  # per-step std of each mode
    report_scale: Float[Array, ""] | None = None  # std of a period's mean output noise
    noise_shape: RadialNoiseProfile | None = None  # d(ξ; s) of distributed outputs
    forcing: PlaneProcess | None = None  # the process, when it has a source f(ξ, η, t)

    def output_error(self, terms, e, y) -> Float[Array, "m P Q"]:
        """The distributed output error the vehicles report, `c_k e + d(·; s_k) ν_k`, at
        their Gauss points (`ν`: the period's output noise, when there is noise)."""
        error = terms.c * terms.observe(e)
        if self.key is None:
            return error
        px, py = terms.points
        dx = px[:, :, None] - y["pos"][:, 0, None, None]
        dy = py[:, None, :] - y["pos"][:, 1, None, None]
        return error + self.noise_shape(dx, dy) * y["nu"][:, None, None]

    def vector_field(self, t, y, args):
        """The explicit part: advection, the sensors' `-Q(s) e`, and the vehicles. The true
        field `x` is carried only when it is saved: noise-free, `e` does not depend on it;
        the source drives `x` alone (the estimate knows it, so `e` and `d` do not see it)."""
        del args
        e = to_nodal(y["e"])
        terms = sensor_terms(self.grid, self.shape, y["pos"])
        out = {name: jnp.zeros_like(value) for name, value in y.items()}
        if self.filter is None:  # distributed outputs, L = C*: the paper's observer
            if self.key is None:
                correction = terms.gram(e)
            else:  # C* of the measured output error
                values = terms.c * terms.weights * self.output_error(terms, e, y)
                correction = terms.windows.spread(values, e.shape)
            out["e"] = to_modal(-self.wind(e) - correction) / self.mass
        else:
            out["e"], out_p = self._filtered(e, terms, y)
            if out_p is not None:
                out["P"] = out_p
        if "C" in y:
            out["C"] = self.lyapunov.rate(self, terms, y)
            out["covariance_ise"] = jnp.sum(self.block_mass * jnp.diag(y["C"]))
        for name in ("x", "dev"):
            if name in y:
                rate = -self.wind(to_nodal(y[name]))
                if name == "x" and self.forcing is not None:  # the known input drives x only
                    rate = rate + source_load(self.forcing, self.grid, t)
                out[name] = to_modal(rate) / self.mass
        out["pos"], out["vel"] = y["vel"], y["accel"]
        out["effort"] = jnp.sum(y["accel"] ** 2)  # held over the step: integrated exactly
        # ∫‖e‖² dt (and the Kalman model's ∫ tr(M P) dt) by the solver alongside the state,
        # as on the line: the explicit part's RK4 integrates it at the run's order.
        out["ise"] = jnp.sum(self.mass * y["e"] ** 2)
        if "P" in y:
            out["expected_ise"] = jnp.sum(self.block_mass * jnp.diag(y["P"]))
        return out

    def _filtered(self, e, terms, y):
        """Averaged outputs `ε_k = ∫ c_k e` and the correction of the gain; the Kalman
        gain's Riccati rate (its diffusion part is in the linear term)."""
        weights = terms.c * terms.weights
        output_error = jnp.sum(weights * terms.observe(e), axis=(1, 2))  # (m,)
        if self.key is not None:
            output_error = output_error + y["nu"]
        if self.filter.gain != "kalman":  # L = κ C*: the loads κ Σ_k c_k ε_k (C*: κ = 1)
            scaled = self.filter.scale * output_error
            load = terms.windows.spread(weights * scaled[:, None, None], e.shape)
            return to_modal(-self.wind(e) - load) / self.mass, None
        kx, ky = self.filter.block(self.grid)
        h = block_outputs(terms.windows, weights, self.grid, (kx, ky))  # (m, r)
        p = y["P"]
        r = self.filter.measurement_noise
        ph = p @ h.T
        correction = (ph @ output_error / r).reshape(kx, ky)
        rate = (to_modal(-self.wind(e)) / self.mass).at[:kx, :ky].add(-correction)
        a = self.advection_block
        riccati = -(a @ p) - (p @ a.T) + jnp.diag(self.noise_block) - (ph @ ph.T) / r
        return rate, riccati

    def hold(self, t0, y):
        """The autopilot, at the start of every control period: the acceleration (and
        Case 1 target) held until the next one."""
        step = jnp.round(t0 / self.dt).astype(jnp.int32)

        def command(y):
            tick = step // self.steps_per_control
            nominal = y["e"] - y["dev"] if "dev" in y else y["e"]
            v_cmd, target = self.policy.command(self, tick, to_nodal(nominal), y)
            period = self.control_period
            v_cmd, braking = braking_cap(
                v_cmd, y["pos"], y["vel"], self.low, self.high, self.vehicles, period
            )
            accel = acceleration(v_cmd, y["vel"], self.vehicles, period, braking)
            held = {**y, "accel": accel, "target": target}
            if self.key is not None:  # the coming period's output noise
                m = y["pos"].shape[0]
                held["nu"] = report_noise(self.key, tick, m, self.report_scale, y["nu"].dtype)
            return held

        if self.steps_per_control == 1:
            return command(y)
        return jax.lax.cond(step % self.steps_per_control == 0, command, lambda y: y, y)

    def add_process_noise(self, t0, y):
        """The step's process-noise increment, on the true field and so on the error."""
        if self.key is None:
            return y
        step = jnp.round(t0 / self.dt).astype(jnp.int32)
        increment = process_increment(self.key, step, self.process_scale)
        return {**y, **{k: y[k] + increment for k in ("e", "x", "dev") if k in y}}

    def project(self, y):
        p, v, contacts = project(y["pos"], y["vel"], self.low, self.high, self.vehicles)
        return {**y, "pos": p, "vel": v, "contacts": y["contacts"] + contacts}


def block_gram(windows, c2_weights, grid: Grid, block: tuple[int, int]) -> Array:
    """`G[(i, j), (k, l)] = Σ_s ∫ c_s² ψ_ij ψ_kl`, the block of `Q(s)` (`C*C`'s Galerkin
    form) on the block's modes, from each sensor's window: `(r, r)`.

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxsense import plane
        >>> from jaxsense.plane._sensors import sensor_terms
        >>> grid, shape = plane.Grid(8, 8), plane.RadialSmoothedBox(0.15)
        >>> terms = sensor_terms(grid, shape, jnp.asarray([[0.5, 0.5]]))
        >>> gram = block_gram(terms.windows, terms.c**2 * terms.weights, grid, (2, 3))
        >>> gram.shape, bool(jnp.allclose(gram, gram.T))
        ((6, 6), True)
    """
    kx, ky = block
    sx, sy = jnp.asarray(sine_columns(grid.nx, kx)), jnp.asarray(sine_columns(grid.ny, ky))
    rows = (windows.size[0] + 1, kx)
    cols = (windows.size[1] + 1, ky)

    def one(start, weights):
        zero = jnp.zeros((), start.dtype)
        wx = jax.lax.dynamic_slice(sx, (start[0], zero), rows)
        wy = jax.lax.dynamic_slice(sy, (start[1], zero), cols)
        at_x, at_y = windows.to_points(wx, 0, 0), windows.to_points(wy, 0, 1)  # points x modes
        # The modes are products: contract y first, then x (P Q Ky² + P Kx² Ky² products
        # instead of P Q (Kx Ky)²).
        along_y = jnp.einsum("pq,qj,ql->pjl", weights, at_y, at_y)
        return jnp.einsum("pi,pk,pjl->ijkl", at_x, at_x, along_y).reshape(kx * ky, kx * ky)

    return jnp.sum(jax.vmap(one)(windows.starts, c2_weights), axis=0)


class Lyapunov(eqx.Module):
    """The error covariance's equation on the block's modes, for `expected_error`:

        P_c' = (F - L H) P_c + P_c (F - L H)ᵀ + Q + r L Lᵀ

    (`F`: the modal block of `-M⁻¹(a1 K + a3 M + Adv)`, its diagonal in the linear term;
    `Q = q g` the process noise). Averaged outputs: `L H` with `H` their outputs and `L`
    the gain (`κ M⁻¹ Hᵀ`, or the Kalman `Π Hᵀ / r`). Distributed outputs (`L = C*`):
    `L H = M⁻¹ Q(s)` and the output noise `d(·; s_k) v_k` enters through `C* d_k`, so
    `r L Lᵀ` is `r Σ_k (M⁻¹ D_k)(M⁻¹ D_k)ᵀ` with `D_k = ∫ c_k d_k ψ`. `q, r` are the
    scenario's `PlaneNoise` (the truth), whatever a gain's model says.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import plane
        >>> scenario = js.Scenario(plane.Sensors(), mesh=plane.Grid(8, 8), t_final=0.5,
        ...                        solver=plane.SolverSettings(modes=(3, 3)))
        >>> model(scenario, covariance=True).lyapunov.block
        (3, 3)
    """

    block: tuple[int, int] = eqx.field(static=True)
    process_block: Float[Array, " r"]  # q g on the block's modes
    measurement_intensity: Float[Array, ""]
    noise_shape: RadialNoiseProfile

    def rate(self, model: PlaneModel, terms, y) -> Float[Array, "r r"]:
        weights = terms.c * terms.weights
        mass = model.block_mass
        if model.filter is None:  # distributed outputs, L = C*
            closed = block_gram(terms.windows, terms.c * weights, model.grid, self.block)
            closed = closed / mass[:, None]
            px, py = terms.points
            dx = px[:, :, None] - y["pos"][:, 0, None, None]
            dy = py[:, None, :] - y["pos"][:, 1, None, None]
            d = self.noise_shape(dx, dy)
            gain = block_outputs(terms.windows, weights * d, model.grid, self.block).T
            gain = gain / mass[:, None]
        else:
            h = block_outputs(terms.windows, weights, model.grid, self.block)
            if model.filter.gain == "kalman":
                gain = y["P"] @ h.T / model.filter.measurement_noise
            else:
                gain = model.filter.scale * h.T / mass[:, None]
            closed = gain @ h
        closed = closed + model.advection_block
        p = y["C"]
        noise = self.measurement_intensity * (gain @ gain.T)
        return -(closed @ p) - (p @ closed.T) + jnp.diag(self.process_block) + noise


class PlaneStepper(diffrax.AbstractSolver):
    """`DiagonalExponentialRK` with the vehicles' sampled-data autopilot around each step.

    `args` must be a `PlaneModel`: before the step its `hold` fixes the acceleration (and
    Case 1 target) for the step; after it, the process noise is added and `project`
    enforces the admissible set. Fixed,
    equal steps (`diffrax.ConstantStepSize`).
    """

    inner: DiagonalExponentialRK = DiagonalExponentialRK()

    term_structure: ClassVar = DiagonalExponentialRK.term_structure
    interpolation_cls: ClassVar = diffrax.LocalLinearInterpolation

    def order(self, terms):
        return 4

    def init(self, terms, t0, t1, y0, args):
        return self.inner.init(terms, t0, t1, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        held = args.hold(t0, y0)
        y1, _, dense, state, result = self.inner.step(
            terms, t0, t1, held, args, solver_state, made_jump
        )
        y1 = args.project(args.add_process_noise(t0, y1))
        return y1, None, dict(y0=held, y1=y1), state, result

    def func(self, terms, t0, y0, args):
        return self.inner.func(terms, t0, y0, args)


class PlaneTrajectory(AbstractRun):
    """A finished planar run, sampled at `num_saves` uniform times.

    `error_norms[j] = ‖e(t_j)‖_L2`; `states` and `errors` are nodal fields at the interior
    nodes (`None` unless `simulate(..., save_fields=True)`); `contacts` counts the vehicles
    moved by the last-resort projection over the run (`_vehicles`).
    `squared_error_so_far[j]` is `∫_0^{t_j} ‖e‖² dt`, integrated by the solver with the
    state (as the line's `Trajectory.integrated_squared_error`, which is its last value,
    `integrated_squared_error` here too); `expected_squared_error_so_far` the same of the
    Kalman model's `tr(M P)`.
    `control_effort[j]` is the vehicles' mobility cost so far, `∫_0^{t_j} Σ_k |u_k|² dt`
    with `u_k` the acceleration (the double integrator's input), exact.
    `expected_error_norms` is `sqrt(tr(M P))` of the Kalman gain's reduced covariance (the
    error the filter's model expects; `None` for other gains), `final_covariance` its
    `P_r(T)` on the block's modes (row-major `(i, j)`).

    Returned by `plane.simulate` / `jaxsense.simulate` (never built by hand); `k =
    num_saves`, `m` vehicles, `(Nx, Ny) = (nx - 1, ny - 1)`.

    Attributes:
        times: the save times, `(k,)`.
        error_norms: `‖e(t_j)‖` in L2, `(k,)`.
        sensor_positions: `(k, m, 2)`, in units of length.
        velocities: `(k, m, 2)`.
        accelerations: `(k, m, 2)`.
        control_effort: `∫_0^{t_j} Σ_k |u_k|² dt`, `(k,)`.
        squared_error_so_far: `∫_0^{t_j} ‖e‖² dt`, `(k,)`.
        expected_squared_error_so_far: the Kalman model's, `(k,)`, or `None`.
        states: the true field, `(k, Nx, Ny)`, or `None`.
        errors: the error field, `(k, Nx, Ny)`, or `None`.
        expected_error_norms: `sqrt(tr(M P))`, `(k,)`, or `None`.
        final_covariance: `P_r(T)`, `(r, r)`, or `None`.
        contacts: vehicles moved by the last-resort projection, a scalar.
        num_steps: solver steps, a scalar.
        result: 0 on success, else a failure code.

    Examples:
        >>> from jaxsense import Scenario, plane, simulate
        >>> run = simulate(Scenario(plane.Sensors(), mesh=plane.Grid(8, 8), t_final=0.5,
        ...                         num_saves=3))
        >>> run.times.tolist(), run.velocities.shape, run.states is None
        ([0.0, 0.25, 0.5], (3, 1, 2), True)
        >>> bool(run.integrated_squared_error == run.squared_error_so_far[-1])
        True
    """

    times: Float[Array, " k"]
    error_norms: Float[Array, " k"]
    sensor_positions: Float[Array, "k m 2"]
    velocities: Float[Array, "k m 2"]
    accelerations: Float[Array, "k m 2"]
    control_effort: Float[Array, " k"]
    squared_error_so_far: Float[Array, " k"]
    expected_squared_error_so_far: Float[Array, " k"] | None
    states: Float[Array, "k Nx Ny"] | None
    errors: Float[Array, "k Nx Ny"] | None
    expected_error_norms: Float[Array, " k"] | None
    final_covariance: Float[Array, "r r"] | None
    contacts: Float[Array, ""]
    num_steps: Int[Array, ""]
    result: Int[Array, ""]
    dt: float = eqx.field(static=True)

    @property
    def integrated_squared_error(self) -> Float[Array, ""]:
        """`∫_0^T ‖e‖² dt`, the solver's integral (the line's quantity of the same name)."""
        return self.squared_error_so_far[..., -1]

    @property
    def estimates(self):
        return None if self.states is None else self.states - self.errors

    def to_json(self) -> dict:
        expected = self.expected_error_norms
        return (
            super().to_json()
            | {
                "velocities": self.velocities.tolist(),
                "control_effort": self.control_effort.tolist(),
                "integrated_squared_error": float(self.integrated_squared_error),
            }
            # The Kalman filter's own sqrt(tr(M Pi)): `expected_error_l2` (its name here
            # since the first plane release) and `filter_error_l2`, the line's name for it.
            | (
                {}
                if expected is None
                else {"expected_error_l2": expected.tolist(), "filter_error_l2": expected.tolist()}
            )
        )


def initial_state(scenario: Scenario, with_field: bool = True, key=None, noisy=None) -> dict:
    """The run's state at `t = 0` (modal fields; `nu`, the output noise, with noise).

    With an honest prior (`AveragedOutputs(initial_state="prior")`) the estimate starts at
    the prior's mean, the process's initial field, and the truth at that plus a draw
    `δ ~ N(0, p0 g_ij)` on every mode (from `key`; without a key, the mean: `δ = 0`), so
    `e(0) = δ` and the nominal error `ē(0) = 0` (`dev(0) = δ`).

    Examples:
        >>> import jax
        >>> import jaxsense as js
        >>> from jaxsense import plane
        >>> honest = js.AveragedOutputs(js.Gain("adjoint"), 1e-2, "prior")
        >>> scenario = js.Scenario(plane.Sensors(), mesh=plane.Grid(8, 8), observer=honest)
        >>> y0 = initial_state(scenario, key=jax.random.key(0))
        >>> bool((y0["dev"] == y0["e"]).all()), bool((initial_state(scenario)["e"] == 0).all())
        (True, True)
    """
    grid = scenario.mesh
    noisy = scenario.noise is not None if noisy is None else noisy
    process = scenario.process
    z0 = to_modal(initial_values(process.initial, grid))
    p = jnp.asarray(scenario.sensors.positions, dtype=z0.dtype)
    zero = jnp.zeros_like(p)
    f = filter_model(scenario)
    honest = f is not None and f.honest
    e0 = z0  # x̂(0) = 0: e(0) = x(0)
    if process.initial_estimate is not None:
        e0 = z0 - to_modal(initial_values(process.initial_estimate, grid))
    if honest:
        e0 = jnp.zeros_like(z0)
        if key is not None:
            spectrum = noise_spectrum(grid, f.length_scale)
            draw = jax.random.normal(jax.random.fold_in(key, 2), z0.shape).astype(z0.dtype)
            e0 = jnp.sqrt(f.prior_variance * spectrum) * draw
    state = dict(
        e=e0,
        pos=p,
        vel=zero,
        accel=zero,
        target=p,
        contacts=jnp.zeros(()),
        effort=jnp.zeros(()),
        ise=jnp.zeros(()),
    )
    if noisy:  # output noise; the process's noise-driven deviation
        state.update(nu=jnp.zeros(p.shape[0], z0.dtype), dev=jnp.zeros_like(z0))
    if honest and (noisy or key is not None):  # ē = e - dev = 0 at the start
        state["dev"] = e0
    return {"x": z0 + e0 if honest else z0, **state} if with_field else state


def model(scenario: Scenario, key=None, covariance: bool = False) -> PlaneModel:
    grid, shape, solver = scenario.mesh, scenario.sensors.shape, scenario.solver
    r, dt = shape.half_width, solver.dt
    noise = scenario.noise
    noise_parts = {}
    if noise is not None and not covariance:
        rates = process_rates(scenario.process, grid)
        noise_parts = dict(
            key=key,
            process_scale=noise.step_scale(grid, rates, dt),
            report_scale=jnp.sqrt(noise.measurement_intensity / solver.control_period),
            noise_shape=noise_profile(scenario),
        )
    return PlaneModel(
        grid=grid,
        shape=shape,
        vehicles=scenario.motion,
        policy=scenario.policy,
        wind=explicit_operator(scenario.process, grid),
        mass=grid.mass(),
        low=jnp.stack([r, r]).astype(jnp.float64) * jnp.ones(2),
        high=jnp.asarray([grid.lx, grid.ly]) - r,
        dt=jnp.asarray(dt),
        control_period=jnp.asarray(solver.control_period),
        steps_per_control=solver.steps_per_control,
        **_filter_parts(scenario, covariance),
        **noise_parts,
        forcing=None if scenario.process.source is None else scenario.process,
    )


def noise_profile(scenario: Scenario) -> RadialNoiseProfile:
    """The distributed outputs' noise shape `d(ξ; s)` (default: on the support's radius).

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import plane
        >>> float(noise_profile(js.Scenario(plane.Sensors(), mesh=plane.Grid(8, 8))).half_width)
        0.1
    """
    noise = scenario.noise
    if noise is None or noise.noise_shape is None:
        return RadialNoiseProfile(scenario.sensors.shape.half_width)
    return noise.noise_shape


def covariance_block(scenario: Scenario) -> tuple[int, int]:
    """The modes of the reduced covariances: the filter's (a `PlaneFilter` keeps its own
    `modes`; `AveragedOutputs` reads `solver.modes`), else `solver.modes`, at most the
    grid's.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import plane
        >>> covariance_block(js.Scenario(plane.Sensors(), mesh=plane.Grid(8, 8)))
        (7, 7)
        >>> covariance_block(js.Scenario(plane.Sensors(), mesh=plane.Grid(8, 8),
        ...                              observer=plane.PlaneFilter("adjoint", (2, 4))))
        (2, 4)
    """
    f = filter_model(scenario)
    modes = scenario.solver.modes if f is None else f.modes
    return kept_modes(modes, scenario.mesh)


def _filter_parts(scenario: Scenario, covariance: bool = False) -> dict:
    f = filter_model(scenario)
    kalman = f is not None and f.gain == "kalman"
    if not (kalman or covariance):
        return {"filter": f}
    grid = scenario.mesh
    block = covariance_block(scenario)
    wind = explicit_operator(scenario.process, grid)
    parts = {
        "filter": f,
        "advection_block": modal_advection(grid, wind, block),
        "block_mass": grid.mass()[: block[0], : block[1]].reshape(-1),
    }
    if kalman:
        parts["noise_block"] = (f.process_noise * f.spectrum(grid)).reshape(-1)
    if covariance:
        noise = scenario.noise
        zero = jnp.zeros(())
        q = zero if noise is None else noise.process_intensity
        length = PLANE_LENGTH_SCALE if noise is None else noise.length_scale
        parts["lyapunov"] = Lyapunov(
            block=block,
            process_block=(q * noise_spectrum(grid, length, block)).reshape(-1),
            measurement_intensity=zero if noise is None else noise.measurement_intensity,
            noise_shape=noise_profile(scenario),
        )
    return parts


def _solve(scenario: Scenario, save_fields: bool, key, covariance: bool):
    # The run's one diffeqsolve: its saves, its final covariances and its stats. With
    # `covariance` the run is the noise-free mean (ē, from ebar_0 as the observer says)
    # and the state also carries expected_error's P_c (`Lyapunov`) on the block.
    dt = scenario.solver.dt
    n_steps = scenario.solver.step_count(scenario.t_final)
    args = model(scenario, key, covariance)
    grid = scenario.mesh
    rates = process_rates(scenario.process, grid)
    noisy = scenario.noise is not None and not covariance
    y0 = initial_state(scenario, with_field=save_fields, key=key, noisy=noisy)
    stiff = {name: rates for name in ("x", "e", "dev") if name in y0}
    f = filter_model(scenario)
    kalman = f is not None and f.gain == "kalman"
    block_mass = args.block_mass
    if kalman or covariance:
        kx, ky = covariance_block(scenario)
        block_rates = rates[:kx, :ky].reshape(-1)
        pair_rates = block_rates[:, None] + block_rates[None, :]
    if kalman:
        stiff["P"] = pair_rates
        prior = f.prior_variance * f.spectrum(grid)
        y0["P"] = jnp.diag(prior.reshape(-1))
        y0["expected_ise"] = jnp.zeros(())
    if covariance:  # P_c(0): the prior's p0 g on the block (zero without one)
        stiff["C"] = pair_rates
        # A PlaneFilter's prior is only its gain's model: its truth starts at the known
        # field. AveragedOutputs' prior is the truth's, as on the line.
        p0 = f.prior_variance if isinstance(scenario.observer, AveragedOutputs) else 0.0
        y0["C"] = jnp.diag((p0 * noise_spectrum(grid, _length_scale(f), (kx, ky))).reshape(-1))
        y0["covariance_ise"] = jnp.zeros(())
    linear = DiagonalLinearTerm(rates=stiff).with_step(dt)
    terms = diffrax.MultiTerm(linear, diffrax.ODETerm(args.vector_field))
    times = jnp.linspace(0.0, scenario.t_final, scenario.num_saves)
    mass = args.mass

    def observed(t, y, args):
        out = dict(
            norm=jnp.sqrt(jnp.sum(mass * y["e"] ** 2)),
            pos=y["pos"],
            vel=y["vel"],
            accel=y["accel"],
            contacts=y["contacts"],
            effort=y["effort"],
            ise=y["ise"],
        )
        if save_fields:
            out["x"], out["e"] = to_nodal(y["x"]), to_nodal(y["e"])
        if kalman:  # the reduced model's expected error, sqrt(tr(M P))
            out["expected"] = jnp.sqrt(jnp.sum(block_mass * jnp.diag(y["P"])))
            out["expected_ise"] = y["expected_ise"]
        if covariance:
            out["covariance_trace"] = jnp.sum(block_mass * jnp.diag(y["C"]))
            out["covariance_ise"] = y["covariance_ise"]
        return out

    saves = [diffrax.SubSaveAt(ts=times, fn=observed)]
    finals = [name for name in ("P", "C") if name in y0]
    if finals:  # and the final covariances
        saves.append(
            diffrax.SubSaveAt(t1=True, fn=lambda t, y, a: {name: y[name] for name in finals})
        )
        saveat = diffrax.SaveAt(subs=saves)
    else:
        saveat = diffrax.SaveAt(subs=saves[0])
    solution = diffrax.diffeqsolve(
        terms,
        PlaneStepper(),
        t0=0.0,
        t1=scenario.t_final,
        dt0=dt,
        y0=y0,
        args=args,
        saveat=saveat,
        stepsize_controller=diffrax.ConstantStepSize(),
        max_steps=n_steps + 1,
        throw=False,
    )
    ys = solution.ys[0] if finals else solution.ys
    final = {name: value[-1] for name, value in solution.ys[1].items()} if finals else {}
    finite = jnp.all(jnp.isfinite(ys["norm"]))
    result = jnp.where(finite, result_code(solution.result), int(Result.NONFINITE_STATE))
    return times, ys, final, solution.stats["num_steps"], result


def _length_scale(f: FilterModel | None):
    return PLANE_LENGTH_SCALE if f is None else f.length_scale


@eqx.filter_jit
def simulate_traced(scenario: Scenario, save_fields: bool, key=None) -> PlaneTrajectory:
    dt = scenario.solver.dt
    times, ys, final, num_steps, result = _solve(scenario, save_fields, key, False)
    return PlaneTrajectory(
        times=times,
        error_norms=ys["norm"],
        sensor_positions=ys["pos"],
        velocities=ys["vel"],
        accelerations=ys["accel"],
        control_effort=ys["effort"],
        squared_error_so_far=ys["ise"],
        expected_squared_error_so_far=ys.get("expected_ise"),
        states=ys.get("x"),
        errors=ys.get("e"),
        expected_error_norms=ys.get("expected"),
        final_covariance=final.get("P"),
        contacts=ys["contacts"][-1],
        num_steps=num_steps,
        result=result,
        dt=dt,
    )


class PlaneExpected(eqx.Module):
    """The arrays of the plane's `expected_error` (`jaxsense.expected_error` wraps them in
    an `ExpectedError` or a `FilterError`); `mean_squared_errors` is `‖ē(t_j)‖²`, the
    mean part, and `filter_variances` the Kalman gain's `tr(M Π)` (else `None`).

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import plane
        >>> scenario = js.Scenario(plane.Sensors(), mesh=plane.Grid(8, 8), t_final=0.5,
        ...                        num_saves=3, solver=plane.SolverSettings(modes=(2, 2)))
        >>> raw = expected_traced(scenario)  # noise-free: the covariance part is zero
        >>> bool((raw.expected_squared_errors == raw.mean_squared_errors).all())
        True
    """

    times: Float[Array, " k"]
    expected_squared_errors: Float[Array, " k"]
    mean_squared_errors: Float[Array, " k"]
    filter_variances: Float[Array, " k"] | None
    sensor_positions: Float[Array, "k m 2"]
    integrated_expected_error: Float[Array, ""]
    final_covariance: Float[Array, "r r"]
    num_steps: Int[Array, ""]
    result: Int[Array, ""]


@eqx.filter_jit
def expected_traced(scenario: Scenario) -> PlaneExpected:
    """`E‖e(t)‖² = ‖ē(t)‖² + tr(M P_c(t))`: the noise-free run's error on the whole grid
    and the covariance `P_c` on the block (`Lyapunov`), in one solve.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import plane
        >>> scenario = js.Scenario(plane.Sensors(), mesh=plane.Grid(8, 8), t_final=0.5,
        ...                        num_saves=3, noise=plane.PlaneNoise(),
        ...                        solver=plane.SolverSettings(modes=(2, 2)))
        >>> raw = expected_traced(scenario)
        >>> raw.final_covariance.shape, bool(raw.integrated_expected_error > 0)
        ((4, 4), True)
    """
    times, ys, final, num_steps, result = _solve(scenario, False, None, True)
    mean = ys["norm"] ** 2
    filter_variances = None if "expected" not in ys else ys["expected"] ** 2
    finite = jnp.all(jnp.isfinite(ys["covariance_trace"]))
    return PlaneExpected(
        times=times,
        expected_squared_errors=mean + ys["covariance_trace"],
        mean_squared_errors=mean,
        filter_variances=filter_variances,
        sensor_positions=ys["pos"],
        integrated_expected_error=ys["ise"][-1] + ys["covariance_ise"][-1],
        final_covariance=final["C"],
        num_steps=num_steps,
        result=jnp.where(finite, result, int(Result.NONFINITE_STATE)),
    )


def simulate(scenario: Scenario, *, save_fields: bool = False, key=None) -> PlaneTrajectory:
    """Run a planar scenario (jit-compiled; `jax.grad` and `jax.vmap` go through it).

    With `scenario.noise`, `key` (`jax.random.key(seed)`) draws the noise: the same key
    gives the same run, and `jax.vmap` over keys gives an ensemble (`plane.run_ensemble`).
    `jaxsense.simulate(scenario, key)` calls it for a plane scenario (and plans a
    receding-horizon law first).

    Arguments:
        scenario: a plane `Scenario` (`Scenario(plane.Sensors(...))`).
        save_fields: also save the nodal `states` and `errors` `(k, nx - 1, ny - 1)`.
        key (PRNGKeyArray | None): a `jax.random.key`, required with `scenario.noise`,
            refused without it.

    Returns:
        A `PlaneTrajectory` (`k = num_saves`, `m` vehicles): `error_norms` `(k,)`,
        `sensor_positions`, `velocities`, `accelerations` `(k, m, 2)`, and the fields
        when asked for.

    Raises:
        TypeError: if `scenario` is not a plane scenario, or `key` is not a typed key
            (`jax.random.key(seed)`, not the legacy `jax.random.PRNGKey`).
        ValueError: for a `RecedingHorizonGuidance` policy (call `jaxsense.simulate`,
            which plans it); a `key` without noise or none with noise; a run that would
            not fit in memory.

    Examples:
        >>> from jaxsense import Scenario, plane
        >>> scenario = Scenario(plane.Sensors(), mesh=plane.Grid(8, 8), t_final=0.5,
        ...                     num_saves=3)
        >>> run = plane.simulate(scenario, save_fields=True)
        >>> run.error_norms.shape, run.errors.shape, run.sensor_positions.shape
        ((3,), (3, 7, 7), (3, 1, 2))
    """
    if not (isinstance(scenario, Scenario) and scenario.dimension == 2):
        raise TypeError(
            f"scenario={type(scenario).__name__} is invalid: need a Scenario of the plane "
            "(Scenario(plane.Sensors(...)))"
        )
    if isinstance(scenario.policy, RecedingHorizonGuidance):
        raise ValueError(
            "policy=RecedingHorizonGuidance is planned before the run: call jaxsense.simulate, "
            "which plans it, or give the plan, jaxsense.plan(scenario)"
        )
    f = filter_model(scenario)
    honest = f is not None and f.honest
    if scenario.noise is None and key is not None and not honest:
        raise ValueError("key was given but scenario.noise is None: the run is noise-free")
    if scenario.noise is not None or honest:
        if key is None:
            if scenario.noise is not None:
                raise ValueError(
                    "scenario.noise is set: pass key=jax.random.key(seed) to draw its noise"
                )
            raise ValueError(
                "observer.initial_state='prior' draws the true initial error: pass "
                "key=jax.random.key(seed)"
            )
        if not jax.dtypes.issubdtype(getattr(key, "dtype", None), jax.dtypes.prng_key):
            raise TypeError(f"key={key!r} is invalid: need a typed key, jax.random.key(seed)")
    scenario.check_memory()
    return simulate_traced(scenario, save_fields, key)


def lower_plane(scenario: Scenario, key=None, *, save_fields: bool = False):
    """`plane.simulate`'s program for these arguments, lowered, not run (as
    `jaxsense.simulate.lower`)."""
    scenario.check_memory()
    return simulate_traced.lower(scenario, save_fields, key)
