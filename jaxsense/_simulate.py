"""The solves: `simulate(scenario) -> Trajectory`, `expected_error(scenario) -> ExpectedError`.

`simulate` integrates one realisation of the coupled system; `expected_error` integrates
the Lyapunov equation of the error's second moment (`_covariance.py`).
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int, PRNGKeyArray

from ._brownian import GridBrownianPath
from ._covariance import (
    ExpectedError,
    check_predictable,
    head_modes,
    initial_second_moment,
    predict,
    predict_fixed,
    second_moment_view,
)
from ._exponential_noise import (
    NoisyRest,
    StochasticExponentialRK2,
    StochasticLinearTerm,
    nominal_table,
)
from ._fem import interpolate
from ._filtering import (
    FilterError,
    expected_error_observed,
    lower_expected_error_observed,
    lower_simulate_observed,
    simulate_observed,
)
from ._guidance import (
    AbstractSwitchedGuidance,
    FixedGuidance,
    RecedingHorizonGuidance,
)
from ._integrators import DiagonalLinearTerm
from ._observer import Observer, error_norm
from ._observers import AveragedOutputs
from ._problem import Scenario, SolverSettings, check_noise_method
from ._program import Program
from ._receding import planned_scenario
from ._shark import UnrolledShARK
from ._steps import concrete_float, fixed_steps, grid_steps
from .plane._design import planned_scenario as planned_plane
from .plane._filtering import PlaneFilter
from .plane._guidance import LyapunovGuidance as PlaneLyapunov
from .plane._guidance import SwitchingGuidance as PlaneSwitching
from .plane._simulate import expected_traced as expected_plane
from .plane._simulate import lower_plane
from .plane._simulate import simulate as simulate_plane
from .results import AbstractRun, Result, result_code


class Trajectory(AbstractRun):
    """A finished simulation, sampled at `num_saves` uniform times from 0 to `t_final`.

    `sensor_positions[j]` is right-continuous at Case 1 switching instants (the position
    just after a jump). `nominal_states` is the noise-free nominal process (3.9), equal to
    `states` without noise. `integrated_squared_error` is `∫_0^T ||e||^2 dt`, integrated
    by the solver alongside the state. `num_steps` counts accepted and rejected steps over
    all solves; `result` is diffrax's code (0 on success), or `NONFINITE` (-1) when the
    state became non-finite.

    Returned by `simulate` (never built by hand); `k = num_saves`, `n` the mesh's
    unknowns, `m` the sensors. A batch (`sweep.run`) has a leading member axis on every
    field.

    Attributes:
        times: the save times, `(k,)`.
        states: the true state's Galerkin coefficients, `(k, n)`.
        estimates: the estimate's, `(k, n)`.
        nominal_states: the nominal process's, `(k, n)`.
        sensor_positions: `(k, m)`, in units of length.
        error_norms: `||x - xhat||` in L2, `(k,)`.
        integrated_squared_error: `∫_0^T ||e||^2 dt`, a scalar.
        num_steps: solver steps, a scalar.
        num_rejected_steps: rejected adaptive steps, a scalar.
        result: 0 on success, else a failure code (`jaxsense.Result`).

    Examples:
        >>> import jaxsense as js
        >>> run = js.simulate(js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5,
        ...                               num_saves=3))
        >>> run.times.tolist(), run.states.shape, run.sensor_positions.shape
        ([0.0, 0.25, 0.5], (3, 7), (3, 1))
        >>> bool(run.integrated_squared_error > 0), int(run.result)
        (True, 0)
    """

    times: Float[Array, " k"]
    states: Float[Array, "k n"]
    estimates: Float[Array, "k n"]
    nominal_states: Float[Array, "k n"]
    sensor_positions: Float[Array, "k m"]
    error_norms: Float[Array, " k"]
    integrated_squared_error: Float[Array, ""]
    num_steps: Int[Array, ""]
    num_rejected_steps: Int[Array, ""]
    result: Int[Array, ""]

    @property
    def errors(self) -> Float[Array, "k n"]:
        """Galerkin coefficients of `e = x - xhat` at the save times."""
        return self.states - self.estimates

    def to_json(self) -> dict:
        return super().to_json() | {
            "integrated_squared_error": float(self.integrated_squared_error)
        }


NONFINITE = int(Result.NONFINITE_STATE)  # Trajectory.result when the state became non-finite


# cond(V) above which `SolverSettings("eigen")` refuses the basis: rounding in `V z` and
# `V^-1 r` is amplified by up to cond(V), which at this bound leaves ~1e-6 of float64.
EIGEN_CONDITION_LIMIT = 1e10


class _EigenError(eqx.Module):
    """The noise-free error system in the eigenvectors of `F0 = M^-1 A`
    (`SolverSettings("eigen")`).

    With `F0 V = V diag(lambda)` (real at the paper's values) and `E = V z`,
    `M E' = A E - Q(s) E` becomes `z' = diag(lambda) z + W (-Q(s) E)`, `W = V^-1 M^-1`:
    `DiagonalExponentialRK` takes the whole linear part (diffusion, advection and decay)
    exactly and element by element, and the sensor terms (the observer's `error_field`, in
    nodal form) to fourth order, as `ExponentialRK` does with its dense `phi(h F0)`
    matrices; a stage costs the two `n x n` products `V z` and `W r`, and the two
    matrices stay in cache where the nodal step reads eleven. `V` is ill-conditioned
    (`cond(V)` grows like `exp(a2 l / (2 a1))`, 8.5e5 at the paper's values): the basis is
    refused, with an error naming the alternative, if an eigenvalue is complex or
    `cond(V) > EIGEN_CONDITION_LIMIT`.
    """

    observer: Observer
    vectors: Float[Array, "n n"]  # V, unit columns
    inverse: Float[Array, "n n"]  # W = V^-1 M^-1
    eigenvalues: Float[Array, " n"]

    def __init__(self, observer: Observer):
        generator = observer.linear_term("error").generator
        # Distinct eigenvalues (a tridiagonal Toeplitz pencil), so the eigenvectors are
        # differentiable (d/d a1 of a solve goes through them).
        values, vectors = jax.lax.linalg.eig(
            generator, compute_left_eigenvectors=False, enable_eigvec_derivs=True
        )[:2]
        imaginary = jnp.max(jnp.abs(values.imag)) > 1e-10 * jnp.max(jnp.abs(values.real))
        vectors = vectors.real / jnp.linalg.norm(vectors.real, axis=0)
        condition = jnp.linalg.cond(vectors)
        vectors = eqx.error_if(
            vectors,
            imaginary,
            "SolverSettings('eigen') needs real eigenvalues of M^-1 A (advection too strong "
            "for the mesh): use solver='etdrk4'",
        )
        self.vectors = eqx.error_if(
            vectors,
            ~(condition <= EIGEN_CONDITION_LIMIT),
            f"SolverSettings('eigen'): the eigenvectors of M^-1 A are too ill-conditioned "
            f"(cond > {EIGEN_CONDITION_LIMIT:g}: transport too strong against diffusion): "
            "use solver='etdrk4'",
        )
        mass_inverse = observer.linear_term("error").mass_inverse
        self.inverse = jnp.linalg.solve(self.vectors, mass_inverse)
        self.eigenvalues = values.real
        self.observer = observer

    def to_modal(self, error: Float[Array, "... n"]) -> Float[Array, "... n"]:
        """`z = V^-1 E = W M E` (over the last axis)."""
        return self.observer.mass.matvec(error) @ self.inverse.T

    def to_nodal(self, modes: Float[Array, "... n"]) -> Float[Array, "... n"]:
        """`E = V z` (over the last axis)."""
        return modes @ self.vectors.T

    def __call__(self, t, y: dict, args) -> dict:
        rest = self.observer.error_field(t, {**y, "error": self.vectors @ y["error"]}, args)
        return {**rest, "error": self.inverse @ rest["error"]}


class _Solver(eqx.Module):
    """How one stretch `[t0, t1]` of the coupled system is integrated.

    Noise-free with a fixed-step solver (the default) the state is the error form
    `{error, positions, cost}` and `steps` equal steps cover the stretch; otherwise it is
    `{state, estimate, positions, cost}` (and `nominal` with noise).
    """

    observer: Observer
    settings: SolverSettings
    brownian: GridBrownianPath | None
    throw: bool = eqx.field(static=True, default=True)
    steps: int = eqx.field(static=True, default=0)
    linear: object = None  # integrators.StiffLinearTerm of the error, with its step cached
    # SolverSettings("eigen"): the error system in the eigenvectors of M^-1 A; `linear` is
    # then their DiagonalLinearTerm, and the `error` leaf is `z` inside a solve only.
    eigen: _EigenError | None = None
    # Noise(method="exponential"): (StochasticLinearTerm, NoisyRest), built once per run.
    stochastic: tuple | None = None

    @property
    def error_form(self) -> bool:
        return self.brownian is None and self.settings.fixed_step

    def adjoint(self, max_steps: int) -> diffrax.RecursiveCheckpointAdjoint:
        # A fixed-step solve knows its step count: with a checkpoint at every step the
        # backward pass replays no step (memory: one small state per step). diffrax's
        # default, ~sqrt(2 max_steps) checkpoints, replays each step about once more, which
        # the gradient pays for in time (benchmarks/bench_batch.py, section `gradient`,
        # times the paper run's gradient with this adjoint).
        if self.error_form:
            return diffrax.RecursiveCheckpointAdjoint(checkpoints=max_steps)
        return diffrax.RecursiveCheckpointAdjoint()

    def __call__(self, t0, t1, y0, ts, max_steps: int):
        if self.eigen is not None:
            terms = diffrax.MultiTerm(self.linear, diffrax.ODETerm(self.eigen))
            solver = self.settings.make_solver()
            controller = diffrax.ConstantStepSize()
            dt0 = jnp.where(t1 > t0, (t1 - t0) / self.steps, 1.0)
            max_steps = self.steps
            y0 = {**y0, "error": self.eigen.to_modal(y0["error"])}
        elif self.error_form:
            terms = diffrax.MultiTerm(self.linear, diffrax.ODETerm(self.observer.error_field))
            solver = self.settings.make_solver()
            controller = diffrax.ConstantStepSize()
            # Empty stretches (Case 1 intervals past t_final) take no step.
            dt0 = jnp.where(t1 > t0, (t1 - t0) / self.steps, 1.0)
            max_steps = self.steps
        elif self.brownian is None:
            terms = diffrax.ODETerm(self.observer.vector_field)
            solver = self.settings.make_solver()
            controller = self.settings.controller(self.observer.policy)
            dt0 = None
        elif self.stochastic is not None:
            linear, rest = self.stochastic
            terms = diffrax.MultiTerm(
                linear,
                diffrax.ODETerm(rest.drift),
                diffrax.ControlTerm(rest.diffusion, self.brownian),
            )
            solver = StochasticExponentialRK2()
            controller = diffrax.ConstantStepSize()
            # The stretch's whole number of steps: diffrax takes ceil(stretch / dt0), and a
            # Case 1 interval a few ulps longer than its k steps (k * 0.1 + 0.1 in floats)
            # would take k + 1 shorter ones, which this step refuses.
            count = jnp.round((t1 - t0) / self.brownian.dt)
            dt0 = jnp.where(count > 0, (t1 - t0) / jnp.maximum(count, 1), self.brownian.dt)
        else:
            terms = diffrax.MultiTerm(
                diffrax.ODETerm(self.observer.vector_field),
                diffrax.ControlTerm(self.observer.diffusion, self.brownian),
            )
            # GeneralShARK (strong order 1.5 for additive noise; ShARK itself refuses a
            # diffusion that reads the state, even only through the noise-free sensor
            # positions), its stages written out: the same numbers (1e-15 on a paper run)
            # at 1.4x less per run and 2.2x less per member of a batch (_shark.py;
            # benchmarks/bench_noise.py).
            solver = UnrolledShARK(reuse_first_diffusion=True)
            controller = diffrax.ConstantStepSize()
            dt0 = self.brownian.dt
        sol = diffrax.diffeqsolve(
            terms,
            solver,
            t0,
            t1,
            dt0,
            y0,
            saveat=diffrax.SaveAt(ts=ts, t1=True),
            stepsize_controller=controller,
            adjoint=self.adjoint(max_steps),
            max_steps=max_steps,
            throw=self.throw,
        )
        ys = sol.ys
        if self.eigen is not None:
            ys = {**ys, "error": self.eigen.to_nodal(ys["error"])}
        saved = jax.tree.map(lambda a: a[:-1], ys)
        end = jax.tree.map(lambda a: a[-1], ys)
        stats = (
            sol.stats["num_steps"],
            sol.stats["num_rejected_steps"],
            result_code(sol.result),
        )
        return saved, end, stats


def simulate(
    scenario: Scenario,
    key: PRNGKeyArray | None = None,
    *,
    brownian: GridBrownianPath | None = None,
    throw: bool = True,
) -> Trajectory:
    """Integrate the coupled true state, estimate and sensors of `scenario`.

    Without noise (`scenario.noise is None`), continuous policies (fixed, Case 2) are one
    ODE solve of the whole system, by default with the fixed-step exponential integrator
    ETDRK4 (`SolverSettings(solver="etdrk4", dt=0.025)`, equal steps landing on every save
    time and knot); the adaptive diffrax solvers (`"tsit5"`, `"dopri5"`, `"dopri8"`,
    `"kvaerno5"`) are chosen with `scenario.solver`. With noise, the true state, the nominal
    process (3.9) and the estimate form an SDE with additive noise, integrated at the fixed
    step `noise.time_step` on a `GridBrownianPath` drawn from `key`; the same key gives the
    same run, bit for bit. By default (`Noise(method="exponential")`) the step is
    `StochasticExponentialRK2` (exact in the stiff part and in the process noise's law:
    stable at the noise-free step), its path has `n` more channels, and the nominal
    process is propagated once, outside the steps (`_exponential_noise.py`); with
    `Noise(method="shark")` it is GeneralShARK (strong order 1.5 for additive noise;
    written out in `_shark.UnrolledShARK`).

    Case 1 is a switched system (3.6)-(3.8): one solve per interval of constant positions,
    the state carried across each switch unchanged (Assumption 3.1), the jump of (3.5)
    taken from the output error at the end of the interval.

    Instead of `key`, a ready `brownian` path with `1 + m` channels (`1 + m + n` for the
    exponential step) on the grid of `noise.time_step` may be given (e.g. one path
    coarsened to several steps, for a convergence study).

    With `throw=True` a solver failure (e.g. `max_steps` reached) raises; with
    `throw=False` it is reported in `Trajectory.result` (useful inside `vmap`).

    With `scenario.observer` an `AveragedOutputs`, the run is that filter's
    (`simulate_filter` with its gain and prior; an honest prior draws the true initial
    error from `key`), and the result a `FilterRun`.

    A plane scenario (`Scenario(plane.Sensors(...))`) runs in the plane
    (`jaxsense.plane.simulate(scenario, key=key)`, a `PlaneTrajectory`): the same call for
    both spaces. A planar run reports a failure in its `result` whatever `throw` says.

    Arguments:
        scenario (Scenario): the `Scenario` to run (line or plane).
        key (PRNGKeyArray | None): a `jax.random.key`, needed when `scenario.noise` is set (it draws
            the Brownian path) and for an honest `AveragedOutputs` prior; ignored otherwise.
        brownian (GridBrownianPath | None): a ready Brownian path instead of `key` (line only).
        throw (bool): raise on a solver failure (`True`, the default) or report it in `result`.

    Returns:
        A `Trajectory` on the line: `times` `(num_saves,)`, `states`, `estimates` and
        `nominal_states` `(num_saves, n)` (Galerkin coefficients at the `n` interior
        nodes), `sensor_positions` `(num_saves, m)`, `error_norms` `(num_saves,)` (the
        L2 norm of `x - xhat`), `integrated_squared_error` (`∫_0^T ||e||^2 dt`),
        `num_steps`, `result` (0: success). A `FilterRun` with an `AveragedOutputs`
        observer, a `PlaneTrajectory` in the plane.

    Raises:
        ValueError: if one run would not fit in memory (`Scenario.check_memory`), if a
            noisy scenario is given no `key` (nor `brownian`), or `brownian` is given for
            a plane scenario.
        equinox.EquinoxRuntimeError: with `throw=True`, when the solver fails (e.g.
            `max_steps` reached).

    Examples:
        >>> import jaxsense as js
        >>> scenario = js.Scenario(js.Sensors([0.3, 0.7]), mesh=js.Mesh(8),
        ...                        policy=js.LyapunovGuidance(), t_final=0.5, num_saves=3)
        >>> run = js.simulate(scenario)
        >>> run.error_norms.shape, run.sensor_positions.shape, int(run.result)
        ((3,), (3, 2), 0)
        >>> bool(run.error_norms[-1] < run.error_norms[0])
        True
    """
    if isinstance(scenario, Scenario) and scenario.dimension == 2:
        _check_plane_options(brownian)
        return simulate_plane(planned_plane(scenario), key=key)
    scenario.check_memory()
    if isinstance(scenario.observer, AveragedOutputs):
        return simulate_observed(scenario, key, brownian)
    return _integrate_jit(
        scenario, key, brownian, throw, _interval_count(scenario), fixed_steps(scenario)
    )


def simulate_static(
    scenario: Scenario, key=None, *, brownian=None, throw: bool = True, steps: int = 0
) -> Trajectory:
    """`simulate` with the fixed-step count given (for callers that trace the scenario,
    e.g. `sweep.run` under `vmap`, where `fixed_steps` cannot read the values).

    Arguments:
        scenario: the `Scenario` to run (its values may be traced).
        key (PRNGKeyArray | None): a `jax.random.key`, needed when `scenario.noise` is set; `None`
            (default) otherwise.
        brownian (GridBrownianPath | None): a ready Brownian path instead of `key`
            (`GridBrownianPath`, line only).
        throw: raise on a solver failure (`True`, the default) or report it in `result`.
        steps: the fixed-step count, as `fixed_steps` gives it for the concrete scenario;
            0 (default): `fixed_steps(scenario)`, which needs concrete values.

    Returns:
        A `Trajectory`, as `simulate` returns it (`error_norms` of shape `(num_saves,)`,
        ...).

    Raises:
        ValueError: if `key` or `brownian` is given without `scenario.noise`, or a noisy
            scenario is not given exactly one of them.
        equinox.EquinoxRuntimeError: with `throw=True`, when the solver fails.

    Examples:
        >>> import jax
        >>> import jax.numpy as jnp
        >>> import jaxsense as js
        >>> from jaxsense._steps import fixed_steps
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3)
        >>> steps = fixed_steps(scenario)  # read while the values are concrete
        >>> norms = jax.vmap(lambda p: js.simulate_static(
        ...     js.Scenario(js.Sensors(p), mesh=js.Mesh(8), t_final=0.5, num_saves=3),
        ...     steps=steps).error_norms)(jnp.array([[0.3], [0.5]]))
        >>> bool(jnp.allclose(norms[1], js.simulate(scenario).error_norms, rtol=1e-12))
        True
    """
    steps = steps if steps else fixed_steps(scenario)
    return _integrate(scenario, key, brownian, throw, _interval_count(scenario), steps)


def _simulate_eager(scenario, key=None, *, brownian=None, throw=True) -> Trajectory:
    """`simulate` without `jit` (debugging, and the jit-equivalence test)."""
    scenario.check_memory()
    return _integrate(
        scenario, key, brownian, throw, _interval_count(scenario), fixed_steps(scenario)
    )


def _check_plane_options(brownian) -> None:
    # A ready Brownian path is the line's; a planar run draws its noise from the key.
    if brownian is not None:
        raise ValueError("brownian is invalid for a plane scenario: its noise is drawn from key")


def _lower_simulate(scenario, key=None, *, brownian=None, throw=True):
    """`simulate.lower`: its program for these arguments (`_program.Program.lower`)."""
    if isinstance(scenario, Scenario) and scenario.dimension == 2:
        _check_plane_options(brownian)
        if isinstance(scenario.policy, RecedingHorizonGuidance):
            raise ValueError(
                "policy=RecedingHorizonGuidance is invalid for simulate.lower in the plane: "
                "lower the planned scenario (its policy jaxsense.plan(scenario))"
            )
        return lower_plane(scenario, key)
    scenario.check_memory()
    if isinstance(scenario.observer, AveragedOutputs):
        return lower_simulate_observed(scenario, key, brownian)
    return _integrate_jit.lower(
        scenario, key, brownian, throw, _interval_count(scenario), fixed_steps(scenario)
    )


simulate = Program(simulate, lower=_lower_simulate, unjitted=_simulate_eager)


def _interval_count(scenario: Scenario) -> int:
    # Static: the number of Case 1 intervals fixes the shape of the scan.
    if isinstance(scenario.policy, AbstractSwitchedGuidance):
        return scenario.policy.intervals(scenario.t_final)
    return 0


def _whole_periods(policy: AbstractSwitchedGuidance, t_final: float) -> bool:
    """Whether `t_final` is a whole number of (concrete) switching periods."""
    period = concrete_float(policy.switch_period)
    if period is None:
        return False
    ratio = t_final / period
    whole = round(ratio) >= 1 and abs(ratio - round(ratio)) < 1e-9 * ratio
    return whole or period >= t_final


def _true_states(observer: Observer, state0, num_saves: int, t_final: float):
    """The noise-free true state at the save times: `X_j = exp(j dt F0) X_0`, exact.

    It does not depend on the sensors, so batches that share the process and the initial
    condition compute it once (under `vmap` it is not batched).
    """
    linear = observer.linear_term("state")
    spacing = t_final / (num_saves - 1)
    # expm, not the integrator's phi functions: only exp is needed, and a long save
    # spacing makes `||spacing F0||` far larger than any step (2 saves over T = 7.5 at
    # n = 1280: ~7e5, 18 squarings; JAX's default of 16 returns NaN beyond that). 48
    # squarings reach norms of ~1e15; exp of this dissipative F0 only decays.
    propagator = jax.scipy.linalg.expm(spacing * linear.generator, max_squarings=48)

    def advance(x, _):
        x = propagator @ x
        return x, x

    _, later = jax.lax.scan(advance, state0, None, length=num_saves - 1)
    return jnp.concatenate([state0[None], later])


def _forced_states(
    observer: Observer, settings: SolverSettings, state0, ts, t_final: float, steps: int
):
    """The noise-free true state driven by the known input: `M X' = A X + b(t)`.

    The scenario's exponential method on `steps` equal steps of `[0, T]` (the error run's
    step or finer), `A` exact and the load `b(t)` its non-stiff rest. Like `_true_states`
    it does not depend on the sensors.
    """
    solver = settings.make_solver()
    linear = observer.linear_term("state").with_step(
        t_final / steps, getattr(solver, "method", None), True
    )
    forcing = diffrax.ODETerm(lambda t, y, args: {"state": observer.source_load(t)})
    sol = diffrax.diffeqsolve(
        diffrax.MultiTerm(linear, forcing),
        solver,
        0.0,
        t_final,
        t_final / steps,
        {"state": state0},
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.ConstantStepSize(),
        adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints=steps),
        max_steps=steps,
    )
    return sol.ys["state"]


def _integrate(scenario, key, brownian, throw, intervals, steps=0) -> Trajectory:
    scenario = planned_scenario(scenario)
    observer = Observer(scenario)
    mesh = scenario.mesh
    ts = scenario.save_times()
    dtype = scenario.sensors.positions.dtype
    y0 = {
        "state": interpolate(mesh, scenario.process.initial_condition),
        "estimate": interpolate(mesh, scenario.process.initial_estimate),
        "positions": scenario.sensors.positions,
        "cost": jnp.zeros((), dtype),
    }
    if steps:
        if key is not None or brownian is not None:
            raise ValueError("key or brownian was given but scenario.noise is None")
        state0 = y0.pop("state")
        y0 = {"error": state0 - y0.pop("estimate"), **y0}
        max_steps = steps
    elif scenario.noise is None:
        if key is not None or brownian is not None:
            raise ValueError("key or brownian was given but scenario.noise is None")
        max_steps = scenario.solver.max_steps
    else:
        check_noise_method(scenario)
        exponential = scenario.noise.method == "exponential"
        # The exponential step's exact process noise reads n auxiliary channels.
        channels = 1 + scenario.sensors.count + (mesh.n_unknowns if exponential else 0)
        if (key is None) == (brownian is None):
            raise ValueError(
                "scenario.noise is set: pass exactly one of key=jax.random.key(seed) "
                "or brownian=GridBrownianPath(...)"
            )
        if brownian is None:
            brownian = GridBrownianPath.sample(
                key, 0.0, scenario.noise.time_step, scenario.steps, channels, dtype
            )
        expected = (scenario.steps + 1, channels)
        if (
            brownian.values.shape != expected
            or brownian.dt != scenario.noise.time_step
            or brownian.t0 != 0.0
        ):
            raise ValueError(
                f"brownian has shape {brownian.values.shape}, t0={brownian.t0} and "
                f"dt={brownian.dt}: need shape {expected}, t0=0 and "
                f"dt=noise.time_step={scenario.noise.time_step}"
            )
        if not exponential:
            y0["nominal"] = y0["state"]
        max_steps = scenario.steps + 1
    policy = scenario.policy
    linear = eigen = None
    if steps:
        stretch = scenario.t_final
        # One stretch, or Case 1 intervals of one length, all step by the cached size;
        # a last, shorter Case 1 interval recomputes the step matrices.
        only = True
        if isinstance(policy, AbstractSwitchedGuidance):
            stretch = jnp.minimum(jnp.asarray(policy.switch_period, dtype), scenario.t_final)
            only = _whole_periods(policy, scenario.t_final)
        if scenario.solver.solver == "eigen":
            eigen = _EigenError(observer)
            linear = DiagonalLinearTerm({"error": eigen.eigenvalues})
            # Cached only when every solve steps by this size (each step checks it); a
            # last, shorter Case 1 interval computes its O(n) coefficients in `init`.
            linear = linear.with_step(stretch / steps) if only else linear
        else:
            method = getattr(scenario.solver.make_solver(), "method", None)
            linear = observer.linear_term("error").with_step(stretch / steps, method, only)
    stochastic = None
    if scenario.noise is not None and scenario.noise.method == "exponential":
        stiff = observer.linear_term("state")
        dt = scenario.noise.time_step
        term = StochasticLinearTerm.with_noise(
            stiff.generator,
            stiff.mass_inverse,
            ("state", "estimate"),
            {"state": observer.process_input},
            dt,
        )
        # The nominal process reads neither sensors nor noise: once for every member.
        forcing = None if observer.source is None else (term, observer.source_load)
        nominal = nominal_table(term.propagator, y0["state"], scenario.steps, forcing)
        stochastic = (term, NoisyRest(observer, nominal, dt))
    solve = _Solver(
        observer,
        scenario.solver,
        brownian,
        throw=throw,
        steps=steps,
        linear=linear,
        eigen=eigen,
        stochastic=stochastic,
    )
    if isinstance(policy, AbstractSwitchedGuidance):
        ys, final, (taken, rejected, result) = _simulate_switching(
            scenario, observer, policy, solve, y0, ts, max_steps, intervals
        )
    else:
        ys, final, (taken, rejected, result) = solve(0.0, scenario.t_final, y0, ts, max_steps)
    if solve.error_form:
        if observer.source is None:
            states = _true_states(observer, state0, scenario.num_saves, scenario.t_final)
        else:
            states = _forced_states(
                observer, scenario.solver, state0, ts, scenario.t_final, steps * max(1, intervals)
            )
        ys = {**ys, "state": states, "estimate": states - ys["error"]}
    if stochastic is not None:
        if observer.source is None:
            nominal = _true_states(observer, y0["state"], scenario.num_saves, scenario.t_final)
        else:
            nominal = _forced_states(
                observer, scenario.solver, y0["state"], ts, scenario.t_final, scenario.steps
            )
        ys = {**ys, "nominal": nominal}
    errors = ys["state"] - ys["estimate"]
    norms = error_norm(observer.mass, errors)
    # A fixed step beyond the stability limit blows up without any solver error.
    finite = jnp.all(jnp.isfinite(norms)) & jnp.isfinite(final["cost"])
    result = jnp.where((result == 0) & ~finite, NONFINITE, result)
    if throw:
        norms = eqx.error_if(
            norms,
            ~finite,
            "the state became non-finite: reduce SolverSettings.dt (noise-free fixed steps), "
            "noise.time_step (noisy runs) or the tolerances",
        )
    return Trajectory(
        times=ts,
        states=ys["state"],
        estimates=ys["estimate"],
        nominal_states=ys.get("nominal", ys["state"]),
        sensor_positions=observer.admissible(ys["positions"]),
        error_norms=norms,
        integrated_squared_error=final["cost"],
        num_steps=jnp.asarray(taken),
        num_rejected_steps=jnp.asarray(rejected),
        result=result,
    )


def _simulate_switching(scenario, observer, policy, solve, y0, ts, max_steps, n_intervals):
    t_final = scenario.t_final
    period = jnp.asarray(policy.switch_period, dtype=y0["positions"].dtype)
    # With a traced period (batches over periods) the scan runs `max_switches` intervals;
    # those past t_final have zero length and change nothing.
    needed = jnp.maximum(jnp.ceil(t_final / period - 1e-9), 1)
    period = eqx.error_if(
        period, needed > n_intervals, "max_switches is too small for this switch_period"
    )
    starts = jnp.minimum(jnp.arange(n_intervals) * period, t_final)
    ends = jnp.minimum(starts + period, t_final)
    ends = jnp.where(jnp.arange(n_intervals) == needed - 1, t_final, ends)
    sensors = scenario.sensors
    bounds = (observer.lower, observer.upper)

    def measured_noise(t1):
        # The sensors' outputs averaged over the last sample window (see `Noise`).
        if solve.brownian is None:
            return jnp.zeros(sensors.count, y0["positions"].dtype)
        window = scenario.noise.sample_window
        increment = solve.brownian.evaluate(t1 - window, t1)[1 : 1 + sensors.count]
        return observer.measurement_scale * increment / window

    def interval(y, bounds_k):
        t0, t1 = bounds_k
        saved, end, stats = solve(t0, t1, y, jnp.clip(ts, t0, t1), max_steps)
        error = end["error"] if solve.error_form else end["state"] - end["estimate"]
        jumped = policy.next_positions(
            scenario.mesh,
            sensors.shape,
            sensors.noise_shape,
            end["positions"],
            error,
            bounds,
            measured_noise(t1),
        )
        # Inactive slots and the empty intervals past t_final do not jump.
        jumped = jnp.where((observer.active > 0) & (t1 > t0), jumped, end["positions"])
        return {**end, "positions": jumped}, (saved, stats)

    final, (saved, (steps, rejected, results)) = jax.lax.scan(interval, y0, (starts, ends))
    # Save j belongs to the interval that contains t_j (right-continuous at switches).
    save_times = jnp.linspace(0.0, t_final, scenario.num_saves)
    owner = jnp.clip(jnp.floor(save_times / period + 1e-9), 0, needed - 1).astype(int)
    picks = np.arange(scenario.num_saves)
    ys = jax.tree.map(lambda a: a[owner, picks], saved)
    return ys, final, (jnp.sum(steps), jnp.sum(rejected), jnp.max(results))


_integrate_jit = eqx.filter_jit(_integrate)


def expected_error(
    scenario: Scenario,
    *,
    initial_covariance: Float[Array, "n n"] | None = None,
    throw: bool = True,
) -> ExpectedError:
    """`E||e(t)||^2 = tr(M P(t))` and `∫_0^T tr(M P) dt` for `scenario` (see `covariance`).

    `P(0)` is the known initial error's `ebar_0 ebar_0^T` plus `initial_covariance`; the
    noise intensities are the scenario's (`noise=None`: no noise, and with no initial
    covariance the result is the realised error of `simulate`). The policy must not read
    the measurements: fixed, open loop or receding horizon. Fixed sensors are solved
    exactly from save to save with any `SolverSettings` (`num_steps` is then the number of
    save intervals); moving ones with the scenario's solver. With the default fixed-step
    solver, moving sensors' modes faster than `_covariance.TAIL_RATE` = 200 (1 / time) are
    quasi-static: only the slower ones are time-stepped (54 of 79 at n = 80, all up to
    n = 40; measured within 3e-7 of every mode stepped on `∫ tr(M P)`, 2e-6 save by save
    in the first save interval, `tests/test_covariance_tail.py`), and `final_covariance`'s
    fast blocks are their quasi-steady values. Differentiable like `simulate`.

    With `scenario.observer` an `AveragedOutputs`, it is that filter's expected error
    (`filter_error` with its gain and prior, a `FilterError`).

    **In the plane** (`Scenario(plane.Sensors(...))`), `E||e(t)||^2 = ||ebar(t)||^2 +
    tr(M P_c(t))`: the mean part is the noise-free run's squared error on the whole grid
    (`ebar_0` the known initial error; zero for an honest prior), integrated in the same
    solve as the covariance part, `P_c' = (F - L H) P_c + P_c (F - L H)^T + Q + r L L^T` on
    the `Kx x Ky` lowest modes (`plane.SolverSettings.modes`; a `PlaneFilter`'s own
    `modes`), from `P_c(0) = p0 g_ij` (`AveragedOutputs(prior=p0)`; zero without one, and
    for a `PlaneFilter`, whose prior is only its gain's model). With distributed outputs
    (`L = C*`) the output noise enters as `d(.; s_k) v_k`, so `r L L^T` is `r Σ_k (C* d_k)
    (C* d_k)^T`; `q`, `r` and `l` are the scenario's `PlaneNoise` (none: zero). **What is
    truncated**: the covariance outside the block and its coupling into it (advection, the
    sensors), so the prior's and the noises' variance on the higher modes is missing; the
    mean part is not truncated. `tests/test_plane_expected_error.py` measures it against
    the full grid's solution (8 x 8: 1e-8 with every mode kept; with 4 x 4 of the 7 x 7
    modes 5 % for distributed outputs). The result is an `ExpectedError` (distributed
    outputs) or a `FilterError` (averaged; `filter_variances` the Kalman gain's own
    `tr(M Pi)`), `sensor_positions` `(num_saves, m, 2)`, `final_covariance` `P_c(T)` on
    the block `(r, r)`, row-major modes.

    Arguments:
        scenario (Scenario): a `Scenario` (line or plane) whose policy does not read the
            measurements (`FixedGuidance`, `OpenLoopGuidance`, `RecedingHorizonGuidance`;
            the plane's laws of those names).
        initial_covariance (Float[Array, 'n n'] | None): `Sigma_0`, shape `(n, n)` on the scenario's
            mesh (`None`: zero), added to `ebar_0 ebar_0^T`; line only (the plane's prior
            is its observer's).
        throw (bool): raise on a solver failure (`True`) or report it in `result`.

    Returns:
        An `ExpectedError`: `times` `(num_saves,)`, `expected_squared_errors`
        `(num_saves,)` (`E||e(t)||^2`), `sensor_positions` `(num_saves, m)`,
        `integrated_expected_error` (`∫_0^T E||e||^2 dt`), `final_covariance` `(n, n)`,
        `num_steps`, `result`; a `FilterError` with an `AveragedOutputs` observer (and a
        `PlaneFilter`); in the plane as said above.

    Raises:
        ValueError: for a policy that reads the measurements (Case 1, Case 2: their motion
            depends on the measured error); if `initial_covariance` does not have shape
            `(n, n)`, or is given for a plane scenario; if one run would not fit in memory.
        equinox.EquinoxRuntimeError: in the plane with `throw=True`, when the solve fails
            or becomes non-finite.

    Examples:
        >>> import jaxsense as js
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3, noise=js.Noise())
        >>> expected = js.expected_error(scenario)
        >>> expected.expected_squared_errors.shape, expected.final_covariance.shape
        ((3,), (7, 7))
        >>> js.expected_error(js.Scenario(js.Sensors([0.5]), policy=js.LyapunovGuidance()))
        Traceback (most recent call last):
        ...
        ValueError: policy=LyapunovGuidance is invalid for the expected error: ...

        In the plane, on the 3 x 3 lowest modes:

        >>> from jaxsense import plane
        >>> flat = js.Scenario(plane.Sensors(), mesh=plane.Grid(8, 8), t_final=0.5,
        ...                    num_saves=3, noise=plane.PlaneNoise(),
        ...                    solver=plane.SolverSettings(modes=(3, 3)))
        >>> expected = js.expected_error(flat)
        >>> expected.expected_squared_errors.shape, expected.final_covariance.shape
        ((3,), (9, 9))
    """
    if isinstance(scenario, Scenario) and scenario.dimension == 2:
        return _expected_plane(scenario, initial_covariance, throw)
    scenario.check_memory()
    if isinstance(scenario.observer, AveragedOutputs):
        return expected_error_observed(scenario, initial_covariance, throw)
    check_predictable(scenario)
    if initial_covariance is not None:
        initial_second_moment(scenario, initial_covariance)  # validates the shape eagerly
    view = second_moment_view(scenario)
    return _expected_jit(view, initial_covariance, throw, grid_steps(view), _modes(view))


def _expected(scenario, initial_covariance, throw, steps: int = 0, modes: int = 0) -> ExpectedError:
    # `steps` is read outside any trace, where the knots of a planned path are concrete.
    steps = steps if steps else grid_steps(scenario)
    scenario = planned_scenario(scenario)
    observer = Observer(scenario)
    ts = scenario.save_times()
    p0 = initial_second_moment(scenario, initial_covariance)
    if isinstance(scenario.policy, FixedGuidance):
        # Constant coefficients: exact steps from one save to the next, whatever the
        # solver (an adaptive one would only approximate this, with many steps of the
        # n x n covariance per save interval at the paper study's rtol 1e-10 where the
        # exact map takes one; benchmarks/bench_covariance.py, `expected`, times this path).
        final, integrated, traces, positions = predict_fixed(
            observer, p0, scenario.sensors.positions, scenario.t_final, scenario.num_saves
        )
        return ExpectedError(
            times=ts,
            expected_squared_errors=traces,
            sensor_positions=jnp.broadcast_to(positions, (ts.shape[0], positions.shape[0])),
            integrated_expected_error=integrated,
            final_covariance=final,
            num_steps=jnp.asarray(scenario.num_saves - 1),
            result=jnp.where(jnp.isfinite(integrated), 0, NONFINITE),
        )
    end, (traces, positions), (steps, result) = predict(
        observer,
        scenario.solver,
        0.0,
        scenario.t_final,
        p0,
        scenario.sensors.positions,
        ts,
        steps=steps,
        throw=throw,
        modes=modes,
    )
    return ExpectedError(
        times=ts,
        expected_squared_errors=traces,
        sensor_positions=positions,
        integrated_expected_error=end["cost"],
        final_covariance=end["covariance"],
        num_steps=jnp.asarray(steps),
        result=result,
    )


_expected_jit = eqx.filter_jit(_expected)


def _lower_expected_error(scenario, *, initial_covariance=None, throw=True):
    """`expected_error`'s program, lowered, not run (see `simulate.lower`)."""
    if isinstance(scenario, Scenario) and scenario.dimension == 2:
        _check_plane_expected(scenario, initial_covariance)
        return expected_plane.lower(planned_plane(scenario))
    if isinstance(scenario.observer, AveragedOutputs):
        return lower_expected_error_observed(scenario, initial_covariance, throw)
    check_predictable(scenario)
    view = second_moment_view(scenario)
    return _expected_jit.lower(view, initial_covariance, throw, grid_steps(view), _modes(view))


def _modes(scenario: Scenario) -> int:
    # The modes the moving-sensor covariance time-steps (the others are quasi-static);
    # 0 (all) where the solve is exact (fixed sensors) or adaptive.
    if isinstance(scenario.policy, FixedGuidance) or not scenario.solver.fixed_step:
        return 0
    return head_modes(scenario)


def _check_plane_expected(scenario: Scenario, initial_covariance) -> None:
    if initial_covariance is not None:
        raise ValueError(
            "initial_covariance is invalid for a plane scenario: its prior is the observer's, "
            "AveragedOutputs(prior=p0) (a variance p0 of the modes, p0 g_ij)"
        )
    policy = scenario.policy
    if isinstance(policy, PlaneSwitching | PlaneLyapunov):
        raise ValueError(
            f"policy={type(policy).__name__} is invalid for the expected error: its motion "
            "depends on the measured error, so P' = F P + P F^T + S does not hold; need "
            "plane.FixedGuidance, plane.OpenLoopGuidance or RecedingHorizonGuidance (use the "
            "Monte Carlo ensemble for the others)"
        )
    scenario.check_memory()


def _expected_plane(scenario: Scenario, initial_covariance, throw: bool):
    # expected_error in the plane: plane._simulate.expected_traced, wrapped in the line's
    # result classes (the plane's numerics cannot import _filtering: _receding imports them).
    _check_plane_expected(scenario, initial_covariance)
    raw = expected_plane(planned_plane(scenario))
    if throw:
        raw = eqx.error_if(
            raw, raw.result != 0, "the expected error's solve failed or became non-finite"
        )
    fields = dict(
        times=raw.times,
        expected_squared_errors=raw.expected_squared_errors,
        sensor_positions=raw.sensor_positions,
        integrated_expected_error=raw.integrated_expected_error,
        final_covariance=raw.final_covariance,
        num_steps=raw.num_steps,
        result=raw.result,
    )
    if isinstance(scenario.observer, AveragedOutputs | PlaneFilter):
        variances = raw.filter_variances
        return FilterError(
            filter_variances=raw.expected_squared_errors if variances is None else variances,
            **fields,
        )
    return ExpectedError(**fields)


expected_error = Program(expected_error, lower=_lower_expected_error)
