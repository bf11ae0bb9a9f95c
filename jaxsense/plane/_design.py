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
import jax
import jax.numpy as jnp
import optax
from jaxtyping import Array, Float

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


def _check(iterations, learning_rate):
    if not isinstance(iterations, int) or iterations < 1:
        raise ValueError(f"iterations={iterations!r} is invalid: need an integer >= 1")
    if not learning_rate > 0:
        raise ValueError(f"learning_rate={learning_rate!r} is invalid: need a value > 0")


def _descend(cost, start, iterations, learning_rate, constrain):
    optimizer = optax.adam(optax.cosine_decay_schedule(learning_rate, iterations))
    value_and_grad = eqx.filter_jit(jax.value_and_grad(cost))

    @eqx.filter_jit
    def step(params, state, grads):
        updates, state = optimizer.update(grads, state, params)
        return constrain(optax.apply_updates(params, updates)), state

    params, state = start, optimizer.init(start)
    history, iterates = [], []
    for _ in range(iterations):
        value, grads = value_and_grad(params)
        history.append(value)
        iterates.append(params)
        params, state = step(params, state, grads)
    history.append(eqx.filter_jit(cost)(params))
    iterates.append(params)
    history = jnp.stack(history)
    best = int(jnp.argmin(history))
    return iterates[best], history


def optimal_placement(
    scenario: PlaneScenario, *, iterations: int = 25, learning_rate: float = 0.01
) -> PlaneDesign:
    """The best placement of fixed vehicles from `scenario.positions` (projected Adam;
    `learning_rate` in units of length, cosine-decayed)."""
    _check(iterations, learning_rate)
    fixed = eqx.tree_at(lambda s: s.policy, scenario, FixedVehicles())
    r = scenario.shape.support_bound
    low = jnp.array([r, r])
    high = jnp.array([scenario.grid.lx - r, scenario.grid.ly - r])

    def cost(p):
        return objective(eqx.tree_at(lambda s: s.positions, fixed, p))

    def constrain(p):
        return project(p, jnp.zeros_like(p), low, high, scenario.vehicles)[0]

    start = jnp.asarray(scenario.positions, float)
    best, history = _descend(cost, start, iterations, learning_rate, constrain)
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
    _check(iterations, learning_rate)
    if not isinstance(knots, int) or knots < 2:
        raise ValueError(f"knots={knots!r} is invalid: need an integer >= 2")

    def cost(u):
        return objective(eqx.tree_at(lambda s: s.policy, scenario, planned_velocities(u, scenario)))

    start = jnp.zeros((knots, len(scenario.positions), 2))
    best, history = _descend(cost, start, iterations, learning_rate, lambda u: u)
    return PlaneDesign(
        jnp.asarray(scenario.positions),
        planned_velocities(best, scenario),
        jnp.min(history),
        history,
    )
