"""Gradient designs in the plane (optax): placements of fixed vehicles and open-loop paths.

The objective is `∫_0^T ‖e‖² dt` of the noise-free run (trapezoid over the saves), or,
with a Kalman filter, `∫_0^T tr(M P) dt` of its reduced covariance (what the filter's
model expects). Gradients run through the whole solve, the vehicles included.

- `optimal_placement`: Adam on the positions of fixed vehicles, each step followed by
  the projection onto the admissible set (box and separation, `_vehicles.project`).
- `optimal_path`: Adam on unconstrained knots `u`; the commanded velocity at a knot is
  `v_max u / sqrt(1 + |u|²)` (inside the speed limit, smooth), interpolated linearly in
  time (`PlannedVelocities`); the autopilot enforces the limits and the separation.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..design import _check_iterations, _descend  # the 1D designs' projected Adam
from ._guidance import FixedVehicles, PlannedVelocities
from ._simulate import PlaneScenario, simulate
from ._vehicles import project


def objective(scenario: PlaneScenario) -> Float[Array, ""]:
    run = simulate(scenario)
    norms = run.error_norms if run.expected_error_norms is None else run.expected_error_norms
    return jnp.trapezoid(norms**2, run.times)


class PlaneDesign(eqx.Module):
    """A design's result: the placement or path, its objective and the history (0: start)."""

    positions: Float[Array, "m 2"]
    policy: FixedVehicles | PlannedVelocities
    objective: Float[Array, ""]
    history: Float[Array, " iterations+1"]


def optimal_placement(
    scenario: PlaneScenario, *, iterations: int = 25, learning_rate: float = 0.01
) -> PlaneDesign:
    """The best placement of fixed vehicles from `scenario.positions` (projected Adam;
    `learning_rate` in units of length, cosine-decayed)."""
    _check_iterations(iterations, learning_rate)
    fixed = eqx.tree_at(lambda s: s.policy, scenario, FixedVehicles())
    r = scenario.shape.support_bound
    low = jnp.array([r, r])
    high = jnp.array([scenario.grid.lx - r, scenario.grid.ly - r])

    def cost(p):
        return objective(eqx.tree_at(lambda s: s.positions, fixed, p))

    def constrain(p):
        return project(p, jnp.zeros_like(p), low, high, scenario.vehicles)[0]

    start = jnp.asarray(scenario.positions, float)
    history, best = _descend(cost, start, iterations, learning_rate, constrain, lambda it: it)
    return PlaneDesign(best, FixedVehicles(), jnp.min(history), history)


def planned_velocities(controls, scenario: PlaneScenario) -> PlannedVelocities:
    """Knot velocities `v_max u / sqrt(1 + |u|²)` of unconstrained controls `u`."""
    scale = jnp.sqrt(1.0 + jnp.sum(controls**2, axis=-1, keepdims=True))
    return PlannedVelocities(scenario.vehicles.max_speed * controls / scale, scenario.t_final)


def optimal_path(
    scenario: PlaneScenario, *, knots: int = 11, iterations: int = 30, learning_rate: float = 0.2
) -> PlaneDesign:
    """The best open-loop velocity plan from the scenario's positions (Adam on `u`,
    starting at rest: the fixed vehicles' objective is the history's first entry)."""
    _check_iterations(iterations, learning_rate)
    if not isinstance(knots, int) or knots < 2:
        raise ValueError(f"knots={knots!r} is invalid: need an integer >= 2")

    def cost(u):
        return objective(eqx.tree_at(lambda s: s.policy, scenario, planned_velocities(u, scenario)))

    start = jnp.zeros((knots, len(scenario.positions), 2))
    history, best = _descend(cost, start, iterations, learning_rate, lambda u: u, lambda it: it)
    return PlaneDesign(
        jnp.asarray(scenario.positions),
        planned_velocities(best, scenario),
        jnp.min(history),
        history,
    )
