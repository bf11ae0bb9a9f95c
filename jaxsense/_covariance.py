"""The expected estimation error: the Lyapunov equation of the error's second moment.

With `L = C*` the Galerkin error obeys `dE = F(s) E dt + (noise)`, `F(s) = M^-1 (A - Q(s))`,
whatever the true state is. If the sensor motion does not depend on the measurements
(fixed sensors, a planned path, the receding-horizon law on `P` itself), the second moment
`P = E[E E^T]` obeys `P' = F P + P F^T + S(s)` (`Observer.covariance_field`) and
`E||e(t)||^2 = tr(M P(t))` exactly, for the Galerkin model. It needs no knowledge of the
true state, so a vehicle can compute it online.

`P(0) = ebar_0 ebar_0^T + Sigma_0`: the known mean initial error (the paper's `x(0) - xhat(0)`)
plus an optional initial covariance. Without noise and with `Sigma_0 = 0`, `P = e e^T` and
`∫ tr(M P) dt` is the realised `∫ ||e||^2 dt` of `simulate`.

This module and `simulate.py` are the two places that call diffrax: this one integrates
the `n x n` matrix equation, which the receding-horizon planner also needs.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from ._fem import interpolate
from ._guidance import (
    AbstractSwitchedGuidance,
)
from ._observer import Observer
from ._problem import Scenario, SolverSettings
from .results import result_code


class ExpectedError(eqx.Module):
    """The expected error of one scenario at `num_saves` uniform times from 0 to `t_final`.

    `expected_squared_errors[j] = tr(M P(t_j)) = E||e(t_j)||^2`;
    `integrated_expected_error = ∫_0^T tr(M P) dt`, integrated by the solver.
    """

    times: Float[Array, " k"]
    expected_squared_errors: Float[Array, " k"]
    sensor_positions: Float[Array, "k m"]
    integrated_expected_error: Float[Array, ""]
    final_covariance: Float[Array, "n n"]
    num_steps: Int[Array, ""]
    result: Int[Array, ""]

    @property
    def succeeded(self) -> Array:
        return self.result == 0


def initial_second_moment(
    scenario: Scenario, initial_covariance: Float[Array, "n n"] | None = None
) -> Float[Array, "n n"]:
    """`P(0) = ebar_0 ebar_0^T + Sigma_0` for the scenario's initial condition and estimate."""
    mesh = scenario.mesh
    e0 = interpolate(mesh, scenario.process.initial_condition) - interpolate(
        mesh, scenario.process.initial_estimate
    )
    p0 = jnp.outer(e0, e0)
    if initial_covariance is None:
        return p0
    shape = (mesh.n_unknowns, mesh.n_unknowns)
    if jnp.shape(initial_covariance) != shape:
        raise ValueError(
            f"initial_covariance has shape {jnp.shape(initial_covariance)}: need {shape}, "
            "one row and column per Galerkin unknown"
        )
    return p0 + jnp.asarray(initial_covariance, p0.dtype)


def check_predictable(scenario: Scenario) -> None:
    """Refuse a policy whose motion reads the measurements: `P` would not be exact."""
    policy = scenario.policy
    if policy.reads_measurements or isinstance(policy, AbstractSwitchedGuidance):
        raise ValueError(
            f"policy={type(policy).__name__} is invalid for the expected error: its "
            "motion depends on the measured error, so P' = F P + P F^T + S does not hold; "
            "need a policy with reads_measurements = False, such as FixedGuidance, "
            "OpenLoopGuidance or RecedingHorizonGuidance (use the Monte Carlo ensemble for "
            "the others)"
        )


def predict(
    observer: Observer,
    settings: SolverSettings,
    t0,
    t1,
    covariance: Float[Array, "n n"],
    positions: Float[Array, " m"],
    ts: Float[Array, " k"] | None = None,
    *,
    throw: bool = True,
):
    """Integrate `(P, s, ∫ tr(M P))` from `t0` to `t1` under `observer.policy`.

    Returns the state at `t1` (a dict), `(tr(M P), s)` at `ts` (or `None`) and the
    solver's `(num_steps, result)`.
    """
    y0 = {
        "covariance": covariance,
        "positions": positions,
        "cost": jnp.zeros((), covariance.dtype),
    }

    def summary(t, y, args):
        p = y["covariance"]
        trace = jnp.sum(observer.mass.matvec(p).diagonal())
        return trace, observer.admissible(y["positions"])

    if settings.fixed_step:
        # The Lyapunov equation keeps the adaptive Tsit5 at the settings' tolerances: the
        # exponential methods are written for vectors, and the integrating-factor
        # (Lawson) form for matrices loses order on this stiff problem.
        settings = SolverSettings("tsit5", settings.rtol, settings.atol, settings.max_steps)
    subs = [diffrax.SubSaveAt(t1=True)]
    if ts is not None:
        subs.append(diffrax.SubSaveAt(ts=ts, fn=summary))
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(observer.covariance_field),
        settings.make_solver(),
        t0,
        t1,
        None,
        y0,
        saveat=diffrax.SaveAt(subs=subs),
        stepsize_controller=settings.controller(observer.policy),
        adjoint=diffrax.RecursiveCheckpointAdjoint(),
        max_steps=settings.max_steps,
        throw=throw,
    )
    end = jax.tree.map(lambda a: a[-1], sol.ys[0])
    saved = sol.ys[1] if ts is not None else None
    return end, saved, (sol.stats["num_steps"], result_code(sol.result))
