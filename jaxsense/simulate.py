"""The one place that calls diffrax: `simulate(scenario) -> Trajectory`."""

from __future__ import annotations

import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .fem import interpolate
from .guidance import SwitchingGuidance
from .observer import Observer, error_norm
from .problem import Scenario, SolverSettings

_SOLVERS = {
    "tsit5": diffrax.Tsit5,
    "dopri5": diffrax.Dopri5,
    "dopri8": diffrax.Dopri8,
    "kvaerno5": diffrax.Kvaerno5,
}


class Trajectory(eqx.Module):
    """A finished simulation, sampled at `num_saves` uniform times from 0 to `t_final`.

    `sensor_positions[j]` is right-continuous at Case 1 switching instants (the position
    just after a jump). `integrated_squared_error` is `∫_0^T ||e||^2 dt`, integrated by the
    solver alongside the state. `num_steps` counts accepted and rejected steps over all
    solves; `result` is diffrax's code (0 on success).
    """

    times: Float[Array, " k"]
    states: Float[Array, "k n"]
    estimates: Float[Array, "k n"]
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

    @property
    def succeeded(self) -> Array:
        return self.result == 0


def _solve(observer: Observer, settings: SolverSettings, t0, t1, y0, ts, throw: bool):
    return diffrax.diffeqsolve(
        diffrax.ODETerm(observer.vector_field),
        _SOLVERS[settings.solver](),
        t0,
        t1,
        None,
        y0,
        saveat=diffrax.SaveAt(ts=ts, t1=True),
        stepsize_controller=diffrax.PIDController(rtol=settings.rtol, atol=settings.atol),
        adjoint=diffrax.RecursiveCheckpointAdjoint(),
        max_steps=settings.max_steps,
        throw=throw,
    )


def _result_code(result) -> Array:
    return jnp.asarray(result._value, dtype=jnp.int32)


@eqx.filter_jit
def simulate(scenario: Scenario, *, throw: bool = True) -> Trajectory:
    """Integrate the coupled true state, estimate and sensors of `scenario`.

    Continuous policies (fixed, Case 2) are one adaptive solve of the whole system.
    Case 1 is a switched system (3.6)-(3.8): one solve per interval of constant positions,
    the state carried across each switch unchanged (Assumption 3.1), the jump of (3.5)
    taken from the error at the end of the interval.

    With `throw=True` a solver failure (e.g. `max_steps` reached) raises; with
    `throw=False` it is reported in `Trajectory.result` (useful inside `vmap`).
    """
    observer = Observer(scenario)
    mesh = scenario.mesh
    ts = scenario.save_times()
    y0 = {
        "state": interpolate(mesh, scenario.process.initial_condition),
        "estimate": interpolate(mesh, scenario.process.initial_estimate),
        "positions": scenario.sensors.positions,
        "cost": jnp.zeros((), scenario.sensors.positions.dtype),
    }
    policy = scenario.policy
    if isinstance(policy, SwitchingGuidance):
        ys, final, steps, rejected, result = _simulate_switching(
            scenario, observer, policy, y0, ts, throw
        )
    else:
        sol = _solve(observer, scenario.solver, 0.0, scenario.t_final, y0, ts, throw)
        ys = jax.tree.map(lambda a: a[:-1], sol.ys)
        final = jax.tree.map(lambda a: a[-1], sol.ys)
        steps = sol.stats["num_steps"]
        rejected = sol.stats["num_rejected_steps"]
        result = _result_code(sol.result)
    errors = ys["state"] - ys["estimate"]
    return Trajectory(
        times=ts,
        states=ys["state"],
        estimates=ys["estimate"],
        sensor_positions=observer.admissible(ys["positions"]),
        error_norms=error_norm(observer.mass, errors),
        integrated_squared_error=final["cost"],
        num_steps=jnp.asarray(steps),
        num_rejected_steps=jnp.asarray(rejected),
        result=result,
    )


def _simulate_switching(scenario, observer, policy, y0, ts, throw):
    t_final = scenario.t_final
    n_intervals = max(1, math.ceil(t_final / policy.switch_period - 1e-9))
    starts = np.minimum(np.arange(n_intervals) * policy.switch_period, t_final)
    ends = np.minimum(starts + policy.switch_period, t_final)
    ends[-1] = t_final
    sensors = scenario.sensors
    bounds = (observer.lower, observer.upper)

    def interval(y, bounds_k):
        t0, t1 = bounds_k
        sol = _solve(observer, scenario.solver, t0, t1, y, jnp.clip(ts, t0, t1), throw)
        saved = jax.tree.map(lambda a: a[:-1], sol.ys)
        end = jax.tree.map(lambda a: a[-1], sol.ys)
        error = end["state"] - end["estimate"]
        jumped = policy.next_positions(
            scenario.mesh, sensors.shape, sensors.noise_shape, end["positions"], error, bounds
        )
        end = {**end, "positions": jumped}
        stats = (
            sol.stats["num_steps"],
            sol.stats["num_rejected_steps"],
            _result_code(sol.result),
        )
        return end, (saved, stats)

    final, (saved, (steps, rejected, results)) = jax.lax.scan(
        interval, y0, (jnp.asarray(starts), jnp.asarray(ends))
    )
    # Save j belongs to the interval that contains t_j (right-continuous at switches).
    save_times = np.linspace(0.0, t_final, scenario.num_saves)
    owner = np.clip(np.searchsorted(starts, save_times, side="right") - 1, 0, n_intervals - 1)
    picks = np.arange(scenario.num_saves)
    ys = jax.tree.map(lambda a: a[owner, picks], saved)
    failed = jnp.max(results)
    return ys, final, jnp.sum(steps), jnp.sum(rejected), failed
