"""Simulation in the plane: the process, the `L = C*` observer and the vehicles together.

The Galerkin system (modal basis of `_grid`) for the true field `x` and the observer error
`e = x - x̂` (`x̂(0) = 0`), noise-free:

    M x' = -(a1 K + a3 M) x - Adv x,        M e' = -(a1 K + a3 M) e - Adv e - Q(s) e,

with `Q(s)` the Galerkin form of `C*C` (`_sensors.SensorTerms.gram`). With a `PlaneNoise`
both receive the process noise and `e` the gain times the output noise (`_noise`); the
run then also carries the process's deviation from its noise-free nominal, `d = x - x̄`
(same dynamics, driven by the noise alone), because the laws read what the estimator
can compute, the nominal error `ē = x̄ - x̂ = e - d` (1D: (3.9)), and Case 1 the
measured output error. The diffusion is
diagonal in the modal basis and integrated exactly by the exponential RK4 of the 1D engine
(`DiagonalExponentialRK`, ETDRK4-B); advection, the sensor terms and the vehicles are its
explicit part. `PlaneStepper` wraps that solver as a diffrax solver and adds the vehicles'
sampled-data autopilot (`_vehicles`): commands are held over each step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from .._checks import check_memory, check_scalar, float_leaf, require_float64
from .._integrators import DiagonalExponentialRK, DiagonalLinearTerm
from ..results import AbstractRun, Result, result_code
from ._filtering import PlaneFilter, block_outputs, modal_advection
from ._grid import ConstantWind, Grid, Kronecker, Swirl, to_modal, to_nodal, wind_speed_bound
from ._guidance import AbstractPlanePolicy, FixedGuidance, SwitchingGuidance
from ._noise import PlaneNoise, process_increment, report_noise
from ._sensors import RadialNoiseProfile, RadialSmoothedBox, check_positions, sensor_terms
from ._vehicles import Vehicles, acceleration, braking_cap, check_separation, project

# The default step's advective CFL bound (PlaneScenario): RK4 is stable to about 1.6.
MAX_CFL = 1.25


class Blob(eqx.Module):
    """`x(0) = amplitude · sin(π ξ/lx) sin(π η/ly) · exp(-|ξ - centre|² / (2 width²))`: a
    Gaussian blob, made to vanish on the boundary as the paper's `sin · exp` does in 1D."""

    center: Float[ArrayLike, "2"]
    width: Float[ArrayLike, ""]
    amplitude: Float[ArrayLike, ""]

    def __init__(self, center=(0.3, 0.4), width=0.1, amplitude=1.0):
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
    """`x_t = ∇·(a1 ∇x) - a2(ξ)·∇x - a3 x` with Dirichlet boundary and `x(0)` given."""

    diffusion: Float[ArrayLike, ""]
    decay: Float[ArrayLike, ""]
    wind: ConstantWind | Swirl
    initial: Callable  # (ξ, η, lx, ly) -> x(0) at those points; a Blob by default

    def __init__(self, diffusion=5e-3, decay=3e-3, wind=None, initial=None):
        self.diffusion = float_leaf(diffusion)
        self.decay = float_leaf(decay)
        self.wind = ConstantWind() if wind is None else wind
        self.initial = Blob() if initial is None else initial

    def __check_init__(self):
        check_scalar("diffusion", self.diffusion, positive=True)
        check_scalar("decay", self.decay, nonnegative=True)
        if not isinstance(self.wind, ConstantWind | Swirl):
            raise TypeError(f"wind={self.wind!r} is invalid: need a ConstantWind or a Swirl")
        if not callable(self.initial):
            raise TypeError(f"initial={self.initial!r} is invalid: need a function (ξ, η, lx, ly)")


class PlaneScenario(eqx.Module):
    """Everything a planar run needs. Sizes (grid, sensor count, saves) are static.

    Time is in two levels. The vehicles' autopilot runs every `control_period` (commands
    held in between: a sampled-data loop, as on a real vehicle); the solver takes `dt`, a
    whole fraction of it, so that refining `dt` converges at the integrator's order to one
    and the same closed loop. `dt` (an upper bound; default `1.25 h / max|a2|`, an
    advective CFL number of at most 1.25, inside the explicit part's RK4 stability region:
    |λ dt| <= 2.8 on the imaginary axis against the largest advective eigenvalue
    `≈ √3 |a2| / h` of `M⁻¹Adv`, i.e. CFL <= 1.6; the accuracy it buys is measured in
    `benchmarks/plane.py`'s work-precision section) is shrunk to divide the control
    period, and the control period to divide `t_final`.
    Saves fall on steps (exact) when the save interval is a multiple of `dt`, as at the
    defaults; otherwise they are interpolated linearly.
    """

    grid: Grid
    process: PlaneProcess
    positions: Float[Array, "m 2"]
    shape: RadialSmoothedBox
    vehicles: Vehicles
    policy: AbstractPlanePolicy
    t_final: float = eqx.field(static=True, default=10.0)
    dt: float = eqx.field(static=True, default=0.05)
    num_saves: int = eqx.field(static=True, default=101)
    control_period: float = eqx.field(static=True, default=0.05)
    filter: PlaneFilter | None = None
    noise: PlaneNoise | None = None

    def __init__(
        self,
        grid: Grid | None = None,
        process: PlaneProcess | None = None,
        positions=((0.5, 0.5),),
        shape: RadialSmoothedBox | None = None,
        vehicles: Vehicles | None = None,
        policy: AbstractPlanePolicy | None = None,
        t_final: float = 10.0,
        dt: float | None = None,
        num_saves: int = 101,
        control_period: float = 0.05,
        filter: PlaneFilter | None = None,
        noise: PlaneNoise | None = None,
    ):
        require_float64("PlaneScenario")
        self.grid = Grid(64, 64) if grid is None else grid
        self.process = PlaneProcess() if process is None else process
        self.shape = RadialSmoothedBox() if shape is None else shape
        self.vehicles = Vehicles() if vehicles is None else vehicles
        self.policy = FixedGuidance() if policy is None else policy
        if filter is not None and not isinstance(filter, PlaneFilter):
            raise TypeError(f"filter={filter!r} is invalid: need None or a PlaneFilter")
        if filter is not None and isinstance(self.policy, SwitchingGuidance):
            raise ValueError(
                "policy=SwitchingGuidance (Case 1) is invalid with a filter: it steers to the "
                "largest distributed output error, which averaged outputs do not measure"
            )
        self.filter = filter
        if noise is not None and not isinstance(noise, PlaneNoise):
            raise TypeError(f"noise={noise!r} is invalid: need None or a PlaneNoise")
        self.noise = noise
        if isinstance(positions, jax.core.Tracer):  # validated where it was concrete
            self.positions = positions
        else:
            p = check_positions(self.grid, self.shape.half_width, positions)
            check_separation(p, self.vehicles)
            self.positions = np.asarray(p)
        if not (isinstance(t_final, int | float) and math.isfinite(t_final) and t_final > 0):
            raise ValueError(f"t_final={t_final!r} is invalid: need a finite time > 0")
        if dt is not None and not (isinstance(dt, int | float) and 0 < dt <= t_final):
            raise ValueError(f"dt={dt!r} is invalid: need None or 0 < dt <= t_final")
        if not isinstance(num_saves, int) or num_saves < 2:
            raise ValueError(f"num_saves={num_saves!r} is invalid: need an integer >= 2")
        if not (isinstance(control_period, int | float) and 0 < control_period <= t_final):
            raise ValueError(
                f"control_period={control_period!r} is invalid: need 0 < value <= t_final"
            )
        # Resolved here, while the wind is concrete: the step count fixes array shapes.
        periods = max(1, math.ceil(t_final / control_period - 1e-9))
        control = float(t_final) / periods
        if dt is None:
            speed = wind_speed_bound(self.process.wind, self.grid)
            dt = MAX_CFL * min(self.grid.spacing) / max(speed, 1e-12)
        per_period = max(1, math.ceil(control / dt - 1e-9))
        self.t_final, self.num_saves = float(t_final), num_saves
        self.control_period, self.dt = control, control / per_period

    def check_memory(self) -> None:
        """Raise `ValueError` when one run would not fit in this machine's memory (called by
        `simulate`, the ensembles and the designs before any compute)."""
        # Fields of the grid's size per stage, the saved fields and, for the Kalman gain,
        # a few covariances of the kept modes dominate memory.
        kept = 0
        if self.filter is not None and self.filter.gain == "kalman":
            kept = math.prod(self.filter.block(self.grid))
        check_memory(
            f"a {self.grid.nx} x {self.grid.ny} planar run",
            8 * (self.grid.n_unknowns * (2 * self.num_saves + 40) + 12 * kept**2),
            "use a coarser grid, fewer saves or fewer Kalman modes",
        )

    def steps(self) -> tuple[int, float]:
        """`(number of steps, dt)`; the step divides `t_final`."""
        return round(self.t_final / self.dt), self.dt

    @property
    def steps_per_control(self) -> int:
        return round(self.control_period / self.dt)


class PlaneModel(eqx.Module):
    """What the vector field and the autopilot read at every step (diffrax's `args`)."""

    grid: Grid
    shape: RadialSmoothedBox
    vehicles: Vehicles
    policy: AbstractPlanePolicy
    wind: Kronecker
    mass: Float[Array, "Nx Ny"]
    low: Float[Array, "2"]
    high: Float[Array, "2"]
    dt: Float[Array, ""]
    control_period: Float[Array, ""]
    steps_per_control: int = eqx.field(static=True)
    filter: PlaneFilter | None = None
    advection_block: Float[Array, "r r"] | None = None  # the Kalman gain's F_r (advection)
    noise_block: Float[Array, " r"] | None = None  # q g on the block's modes
    key: Array | None = None  # the noise's PRNG key (None: noise-free)
    process_scale: Float[Array, "Nx Ny"] | None = None  # per-step std of each mode
    report_scale: Float[Array, ""] | None = None  # std of a period's mean output noise
    noise_shape: RadialNoiseProfile | None = None  # d(ξ; s) of distributed outputs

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
        field `x` is carried only when it is saved: noise-free, `e` does not depend on it."""
        del t, args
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
        for name in ("x", "dev"):
            if name in y:
                out[name] = to_modal(-self.wind(to_nodal(y[name]))) / self.mass
        out["pos"], out["vel"] = y["vel"], y["accel"]
        out["effort"] = jnp.sum(y["accel"] ** 2)  # held over the step: integrated exactly
        return out

    def _filtered(self, e, terms, y):
        """Averaged outputs `ε_k = ∫ c_k e` and the correction of the gain; the Kalman
        gain's Riccati rate (its diffusion part is in the linear term)."""
        weights = terms.c * terms.weights
        output_error = jnp.sum(weights * terms.observe(e), axis=(1, 2))  # (m,)
        if self.key is not None:
            output_error = output_error + y["nu"]
        if self.filter.gain == "adjoint":  # L = C*: the loads Σ_k c_k ε_k
            load = terms.windows.spread(weights * output_error[:, None, None], e.shape)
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
    `control_effort[j]` is the vehicles' mobility cost so far, `∫_0^{t_j} Σ_k |u_k|² dt`
    with `u_k` the acceleration (the double integrator's input), exact.
    `expected_error_norms` is `sqrt(tr(M P))` of the Kalman gain's reduced covariance (the
    error the filter's model expects; `None` for other gains), `final_covariance` its
    `P_r(T)` on the block's modes (row-major `(i, j)`).
    """

    times: Float[Array, " k"]
    error_norms: Float[Array, " k"]
    sensor_positions: Float[Array, "k m 2"]
    velocities: Float[Array, "k m 2"]
    accelerations: Float[Array, "k m 2"]
    control_effort: Float[Array, " k"]
    states: Float[Array, "k Nx Ny"] | None
    errors: Float[Array, "k Nx Ny"] | None
    expected_error_norms: Float[Array, " k"] | None
    final_covariance: Float[Array, "r r"] | None
    contacts: Float[Array, ""]
    num_steps: Int[Array, ""]
    result: Int[Array, ""]
    dt: float = eqx.field(static=True)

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
            }
            | ({} if expected is None else {"expected_error_l2": expected.tolist()})
        )


def initial_state(scenario: PlaneScenario, with_field: bool = True) -> dict:
    """The run's state at `t = 0` (modal fields; `nu`, the output noise, with noise)."""
    grid = scenario.grid
    xs, ys = grid.nodes()
    x0 = scenario.process.initial(xs[:, None], ys[None, :], grid.lx, grid.ly)
    z0 = to_modal(x0)
    p = jnp.asarray(scenario.positions, dtype=z0.dtype)
    zero = jnp.zeros_like(p)
    state = dict(
        e=z0, pos=p, vel=zero, accel=zero, target=p, contacts=jnp.zeros(()), effort=jnp.zeros(())
    )
    if scenario.noise is not None:  # output noise; the process's noise-driven deviation
        state.update(nu=jnp.zeros(p.shape[0], z0.dtype), dev=jnp.zeros_like(z0))
    return {"x": z0, **state} if with_field else state  # x̂(0) = 0: e(0) = x(0)


def model(scenario: PlaneScenario, key=None) -> PlaneModel:
    grid = scenario.grid
    r = scenario.shape.half_width
    _, dt = scenario.steps()
    noise = scenario.noise
    noise_parts = {}
    if noise is not None:
        rates = grid.diffusion_rates(scenario.process.diffusion, scenario.process.decay)
        shape = noise.noise_shape
        noise_parts = dict(
            key=key,
            process_scale=noise.step_scale(grid, rates, dt),
            report_scale=jnp.sqrt(noise.measurement_intensity / scenario.control_period),
            noise_shape=RadialNoiseProfile(scenario.shape.half_width) if shape is None else shape,
        )
    return PlaneModel(
        grid=grid,
        shape=scenario.shape,
        vehicles=scenario.vehicles,
        policy=scenario.policy,
        wind=scenario.process.wind.operator(grid),
        mass=grid.mass(),
        low=jnp.stack([r, r]).astype(jnp.float64) * jnp.ones(2),
        high=jnp.asarray([grid.lx, grid.ly]) - r,
        dt=jnp.asarray(dt),
        control_period=jnp.asarray(scenario.control_period),
        steps_per_control=scenario.steps_per_control,
        **_filter_parts(scenario),
        **noise_parts,
    )


def _filter_parts(scenario: PlaneScenario) -> dict:
    f = scenario.filter
    if f is None or f.gain != "kalman":
        return {"filter": f}
    block = f.block(scenario.grid)
    wind = scenario.process.wind.operator(scenario.grid)
    return {
        "filter": f,
        "advection_block": modal_advection(scenario.grid, wind, block),
        "noise_block": (f.process_noise * f.spectrum(scenario.grid)).reshape(-1),
    }


@eqx.filter_jit
def simulate_traced(scenario: PlaneScenario, save_fields: bool, key=None) -> PlaneTrajectory:
    n_steps, dt = scenario.steps()
    args = model(scenario, key)
    rates = scenario.grid.diffusion_rates(scenario.process.diffusion, scenario.process.decay)
    y0 = initial_state(scenario, with_field=save_fields)
    stiff = {name: rates for name in ("x", "e", "dev") if name in y0}
    kalman = scenario.filter is not None and scenario.filter.gain == "kalman"
    if kalman:
        kx, ky = scenario.filter.block(scenario.grid)
        block_rates = rates[:kx, :ky].reshape(-1)
        stiff["P"] = block_rates[:, None] + block_rates[None, :]
        prior = scenario.filter.prior_variance * scenario.filter.spectrum(scenario.grid)
        y0["P"] = jnp.diag(prior.reshape(-1))
        block_mass = args.mass[:kx, :ky].reshape(-1)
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
        )
        if save_fields:
            out["x"], out["e"] = to_nodal(y["x"]), to_nodal(y["e"])
        if kalman:  # the reduced model's expected error, sqrt(tr(M P))
            out["expected"] = jnp.sqrt(jnp.sum(block_mass * jnp.diag(y["P"])))
        return out

    saves = diffrax.SubSaveAt(ts=times, fn=observed)
    if kalman:  # and the final covariance
        saveat = diffrax.SaveAt(subs=[saves, diffrax.SubSaveAt(t1=True, fn=lambda t, y, a: y["P"])])
    else:
        saveat = diffrax.SaveAt(subs=saves)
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
    ys = solution.ys[0] if kalman else solution.ys
    finite = jnp.all(jnp.isfinite(ys["norm"]))
    result = jnp.where(finite, result_code(solution.result), int(Result.NONFINITE_STATE))
    return PlaneTrajectory(
        times=times,
        error_norms=ys["norm"],
        sensor_positions=ys["pos"],
        velocities=ys["vel"],
        accelerations=ys["accel"],
        control_effort=ys["effort"],
        states=ys.get("x"),
        errors=ys.get("e"),
        expected_error_norms=ys.get("expected"),
        final_covariance=solution.ys[1][-1] if kalman else None,
        contacts=ys["contacts"][-1],
        num_steps=solution.stats["num_steps"],
        result=result,
        dt=dt,
    )


def simulate(scenario: PlaneScenario, *, save_fields: bool = False, key=None) -> PlaneTrajectory:
    """Run a planar scenario (jit-compiled; `jax.grad` and `jax.vmap` go through it).

    With `scenario.noise`, `key` (`jax.random.key(seed)`) draws the noise: the same key
    gives the same run, and `jax.vmap` over keys gives an ensemble (`plane.run_ensemble`).
    """
    if not isinstance(scenario, PlaneScenario):
        raise TypeError(f"scenario={type(scenario).__name__} is invalid: need a PlaneScenario")
    if scenario.noise is None and key is not None:
        raise ValueError("key was given but scenario.noise is None: the run is noise-free")
    if scenario.noise is not None:
        if key is None:
            raise ValueError(
                "scenario.noise is set: pass key=jax.random.key(seed) to draw its noise"
            )
        if not jax.dtypes.issubdtype(getattr(key, "dtype", None), jax.dtypes.prng_key):
            raise TypeError(f"key={key!r} is invalid: need a typed key, jax.random.key(seed)")
    scenario.check_memory()
    return simulate_traced(scenario, save_fields, key)


def lower_plane(scenario: PlaneScenario, key=None, *, save_fields: bool = False):
    """`plane.simulate`'s program for these arguments, lowered, not run (as
    `jaxsense.simulate.lower`)."""
    scenario.check_memory()
    return simulate_traced.lower(scenario, save_fields, key)
