"""Gradient-based design with optax: optimal fixed placement and optimal open-loop paths.

Three objectives, all differentiable through diffrax:

- `"expected"`: `∫_0^T tr(M P) dt = ∫_0^T E||e||^2 dt` from the error's Lyapunov equation
  (`expected_error`), with the scenario's noise and the known initial error;
- `"realised"`: `∫_0^T ||e||^2 dt` of the noise-free run from the paper's known initial
  condition (`simulate` with `noise=None`); it equals `"expected"` without noise;
- `"filter"`: `∫_0^T tr(M P) dt` of the averaged-output filter with `gain` (`filter_error`;
  for the Kalman gain and an honest prior `P = Pi`, the Riccati solution), from the known
  initial error plus a Gaussian prior `Sigma_0` (`prior`).

Admissibility: placements are projected onto `[dxi, l - dxi]` after every step (projected
L-BFGS by default, projected Adam on request, `jaxsense._descent`); paths keep it through
the sensor-velocity projection of the observer. Every descent stops when the relative
projected gradient is below its tolerance, or at its iteration cap, and says which
(`converged`, `iterations`). The speed limit of a path holds by construction: its knot
velocities are `max_speed * tanh(u)` and the optimiser works on `u`.

`model_elements` optimises on a coarser Galerkin model than the scenario's (the
covariance equation costs `O(n^3)` per step); the returned design is then evaluated on
whatever mesh the caller chooses.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Bool, Float, Int

from ._checks import float_leaf
from ._defaults import LIBRARY, PLANE
from ._descent import Descent, check_iterations, check_method, descend, lower_descent
from ._ensemble import check_devices, local_devices, on_device
from ._fem import Mesh
from ._filtering import KALMAN, Gain, check_filter, filter_steps, integrate_filter_error
from ._guidance import FixedGuidance, OpenLoopGuidance, check_speed
from ._problem import Scenario
from ._program import Program
from ._sensors import admissible_bounds
from ._simulate import expected_error, simulate
from .plane._design import optimal_path as plane_optimal_path
from .plane._design import optimal_placement as plane_optimal_placement

OBJECTIVES = ("expected", "realised", "filter")

# A prior is given as an array on the design model's mesh or as a function of the mesh
# (e.g. `functools.partial(squared_exponential_prior, variance=0.01, length_scale=0.1)`),
# so that it follows `model_elements`.
Prior = Float[Array, "n n"] | Callable[[Mesh], Float[Array, "n n"]] | None


class Objective(eqx.Module):
    """`J(scenario)`: one of `OBJECTIVES`; `gain` and `prior` (an array on the scenario's
    mesh) belong to `"filter"`. A module rather than a closure, so that the jitted
    functions below compile once per shape, not once per design.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense.design import Objective
        >>> scenario = js.Scenario(js.Sensors([0.3]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3, noise=js.Noise())
        >>> cost = Objective("realised")  # ∫ ||e||^2 dt of the noise-free run
        >>> cost.name, bool(cost(scenario) > 0)
        ('realised', True)
    """

    name: str = eqx.field(static=True)
    gain: Gain | None = None
    prior: Float[Array, "n n"] | None = None

    def __call__(self, scenario: Scenario) -> Float[Array, ""]:
        if self.name == "filter":  # validated by objective_function, outside any trace
            error = integrate_filter_error(
                scenario, self.gain, self.prior, True, filter_steps(scenario)
            )
            return error.integrated_expected_error
        if self.name == "expected":
            return expected_error(scenario).integrated_expected_error
        noise_free = scenario
        if scenario.noise is not None:
            noise_free = eqx.tree_at(lambda x: x.noise, scenario, None)
        return simulate(noise_free).integrated_squared_error


def objective_function(
    scenario: Scenario,
    objective: str | Callable[[Scenario], Array] = "expected",
    *,
    gain: Gain | None = None,
    prior: Prior = None,
) -> Objective:
    """`scenario -> J(scenario)` for `objective` in `OBJECTIVES` (validated here, with
    `gain` (default: Kalman) and `prior` for `"filter"`, on `scenario`'s mesh).

    Arguments:
        scenario: the scenario (`Scenario`) the cost is built for (its mesh fixes the prior's
            shape; `"filter"` validates it with `gain` and `prior`).
        objective: one of `OBJECTIVES`: `"expected"` (default, `∫ E||e||^2 dt`),
            `"realised"` (one run's `∫ ||e||^2 dt`) or `"filter"` (a filter's
            `∫ tr(M P) dt`); or a differentiable callable `scenario -> J`, returned as
            it is (e.g. `1 / I` of `jaxsense.fisher_information`).
        gain: the filter's gain (`Gain`), `"filter"` only; `None` (default): `KALMAN`.
        prior: the filter's `Sigma_0`, shape `(n, n)` on `scenario`'s mesh, or a function of
            the `Mesh` returning it; `"filter"` only; `None` (default): zero.

    Returns:
        (Objective): the callable `scenario -> J`, a scalar (units of length times time:
            squared field norm integrated over time).

    Raises:
        ValueError: if `objective` is not one of `OBJECTIVES`, `gain` or `prior` is given for
            an objective other than `"filter"`, `prior` has the wrong shape, or the scenario
            cannot be filtered (`plan_filter`'s checks).

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense.design import objective_function
        >>> scenario = js.Scenario(js.Sensors([0.3]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3, noise=js.Noise())
        >>> cost = objective_function(scenario)  # "expected": ∫ E||e||^2 dt
        >>> expected = js.expected_error(scenario).integrated_expected_error
        >>> bool(abs(cost(scenario) - expected) <= 1e-12 * expected)
        True
        >>> objective_function(scenario, "expected", gain=js.KALMAN)
        Traceback (most recent call last):
        ...
        ValueError: gain and prior are invalid for objective='expected': they belong to ...
    """
    if callable(objective):  # the caller's own differentiable `scenario -> J`
        if any(given is not None for given in (gain, prior)):
            raise ValueError("gain and prior are invalid with a callable objective: they "
                             "belong to objective='filter'")  # fmt: skip
        return objective
    if objective not in OBJECTIVES:
        raise ValueError(f"objective={objective!r} is invalid: choose one of {OBJECTIVES}")
    if objective != "filter":
        if any(given is not None for given in (gain, prior)):
            raise ValueError(
                f"gain and prior are invalid for objective={objective!r}: they belong to "
                "objective='filter'"
            )
        return Objective(objective)
    gain = KALMAN if gain is None else gain
    if callable(prior):
        prior = prior(scenario.mesh)
    n = scenario.mesh.n_unknowns
    if prior is not None and jnp.shape(prior) != (n, n):
        raise ValueError(
            f"prior has shape {jnp.shape(prior)}: need ({n}, {n}) on the design model's mesh "
            "(or give a function of the mesh, which follows model_elements)"
        )
    prior = None if prior is None else jnp.asarray(prior, float)
    check_filter(scenario, gain, prior)
    return Objective(objective, gain, prior)


class _PlacementCost(eqx.Module):
    model: Scenario
    objective: Objective

    def __call__(self, positions):
        placed = eqx.tree_at(lambda s: s.sensors.positions, self.model, positions)
        return self.objective(placed)


class _PathCost(eqx.Module):
    # `max_speed` is a leaf, so that one compilation serves every speed limit: the path
    # is inside the limit by construction (`max_speed * tanh(u)`), no clip is needed.
    model: Scenario
    objective: Objective
    max_speed: Float[Array, ""] = eqx.field(converter=float_leaf)

    def __call__(self, controls):
        knots = controls.shape[1]
        spacing = self.model.t_final / max(knots - 1, 1)
        path = OpenLoopGuidance(self.max_speed * jnp.tanh(controls), spacing, 0.0)
        return self.objective(eqx.tree_at(lambda s: s.policy, self.model, path))


class PlacementResult(eqx.Module):
    """The descent from each start; `positions` is the best placement found.

    `histories[i, j]` is the objective at iteration `j` of start `i` (`j = 0`: the
    start; after its last iteration, `iterations[i]`, the final value is repeated up to
    the longest start's); `final_positions[i]` is the best iterate of start `i`.
    `converged[i]` says whether start `i` met the stopping rule (else it stopped at the
    iteration cap, or where its line search found no decrease), `iterations[i]` how many
    steps it took, `evaluations[i]` how many objective-with-gradient calls.

    Examples:
        >>> import jaxsense as js
        >>> scenario = js.Scenario(js.Sensors([0.3]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3, noise=js.Noise())
        >>> result = js.optimal_placement(scenario)  # three default starts
        >>> result.final_positions.shape, result.histories.shape[0]
        ((3, 1), 3)
        >>> bool(result.objective == result.histories.min())  # the best start's best
        True
    """

    positions: Float[Array, " m"]
    objective: Float[Array, ""]
    starts: Float[Array, "k m"]
    final_positions: Float[Array, "k m"]
    final_objectives: Float[Array, " k"]
    histories: Float[Array, "k iterations+1"]
    converged: Bool[Array, " k"]
    iterations: Int[Array, " k"]
    evaluations: Int[Array, " k"]


def placement_starts(positions, lower: float, upper: float) -> np.ndarray:
    """The default starts: `positions`, `m` centres evenly spread over `[lower, upper]`,
    and that spread pulled 40 % of the way to `lower` (upstream: the paper's advection
    carries the error toward `l`, and the optimal placements found lie left of the
    even spread, `benchmarks/results/design_convergence.json`); a repeated row once.

    Arguments:
        positions (ArrayLike): the given centres, `m` values in units of length.
        lower: the lower end of the admissible interval, in units of length.
        upper: the upper end, in units of length.

    Returns:
        The distinct starts, a NumPy array of shape `(k, m)` with `k <= 3`.

    Examples:
        >>> from jaxsense.design import placement_starts
        >>> placement_starts([0.5, 0.5], 0.1, 0.9).round(4).tolist()
        [[0.5, 0.5], [0.3667, 0.6333], [0.26, 0.42]]
        >>> placement_starts([0.1 + 0.8 / 3, 0.1 + 1.6 / 3], 0.1, 0.9).shape  # already even
        (2, 2)
    """
    positions = np.asarray(positions, float)
    m = positions.size
    spread = lower + (upper - lower) * (np.arange(m) + 1) / (m + 1)
    shifted = lower + 0.6 * (spread - lower)
    rows = [positions, spread, shifted]
    unique = [r for i, r in enumerate(rows) if not any(np.allclose(r, q) for q in rows[:i])]
    return np.stack(unique)


def optimal_placement(
    scenario: Scenario,
    starts: Float[Array, "k m"] | None = None,
    *,
    objective: str | None = None,
    iterations: int | None = None,
    learning_rate: float | None = None,
    model_elements: int | None = None,
    gain: Gain | None = None,
    prior: Prior = None,
    progress: Callable[[Iterable], Iterable] | None = None,
    method: str | None = None,
    tolerance: float | None = None,
    devices: int | Sequence[jax.Device] | None = None,
) -> PlacementResult:
    """Minimise the objective over the positions of `m` fixed sensors, from every start.

    `starts` has one row of `m` admissible centres per start (default:
    `placement_starts`, three starts: the scenario's own positions, the even spread and
    the spread pulled upstream). By default each iteration is one projected L-BFGS step
    (`method="lbfgs"`: optax's L-BFGS direction on the free components, a backtracking
    search along the path projected onto `[dxi, l - dxi]`; its first step moves
    `learning_rate`, in units of length); `method="adam"` is the old projected Adam
    (`learning_rate` decays to 0 on a cosine schedule over `iterations`). Each start
    stops when `‖projected gradient‖_∞ · l ≤ tolerance · J` (`_descent.stationarity`), or
    after `iterations` steps: `PlacementResult.converged` says which, and a
    `UserWarning` names the starts that did not converge (unless `tolerance` is 0, which
    asks for every iteration). The best iterate of each start
    is kept. `objective` is `"expected"` by default; `gain` and `prior` go with
    `objective="filter"` (see `objective_function`). `iterations`, `learning_rate`,
    `method` and `tolerance` default to `jaxsense._defaults.LIBRARY`'s.

    Over several devices (`devices`, this process's of them) the starts run side by
    side, start `i` on device `i mod D`, each from its own thread: every start is the
    same one-device computation wherever it runs, so the result is the same bit for bit
    (docs/guide/scale-out.md). With one device they run one after another.

    The default converges in 5-13 iterations on one to four sensors (`Mesh(24)`, the
    paper's horizon and noise) where 40 Adam steps stopped up to 0.02 % above the
    minimum; its three starts cost about three times one start
    (`benchmarks/results/design_convergence.json`).

    A plane scenario is designed in the plane (`jaxsense.plane.optimal_placement`, from
    each start `(m, 2)`; the best start's `plane.PlaneDesign`): it minimises `∫‖e‖² dt` of
    the noise-free run (`∫ tr(M Π) dt` with a Kalman `PlaneFilter`), with the plane's
    defaults; `objective`, `model_elements`, `gain` and `prior` are the line's (`progress`
    wraps each start's iterations there too).

    Arguments:
        scenario (Scenario): the scenario to design for (its policy is ignored: the
            sensors are fixed).
        starts (Float[Array, 'k m'] | None): `k` starts of `m` centres each, in units of
            length, inside `[dxi, l - dxi]` (default: `placement_starts`; plane: `(m, 2)`
            or `(k, m, 2)`, default the scenario's positions).
        objective (str | None): `"expected"` (default: `∫ E||e||^2 dt`, `expected_error`),
            or another of `OBJECTIVES` (`objective_function`).
        iterations (int | None): the most steps per start (default
            `LIBRARY["placement_iterations"]` = 100; `PLANE`'s in the plane).
        learning_rate (float | None): L-BFGS's first step, or Adam's initial rate, in
            units of length (default `LIBRARY["placement_learning_rate"]` = 0.01).
        model_elements (int | None): design on a reduced mesh of this many elements
            (`None`: the scenario's).
        gain (Gain | None): the observer gain of `objective="filter"`.
        prior (Prior): `Sigma_0` of `objective="filter"`, `(n, n)` on the design mesh, or
            a function of the mesh.
        progress (Callable[[Iterable], Iterable] | None): wraps the iterations (e.g.
            `tqdm`).
        method (str | None): `"lbfgs"` (default `LIBRARY["placement_method"]`) or
            `"adam"`.
        tolerance (float | None): the stopping rule's relative projected gradient
            (default `LIBRARY["placement_tolerance"]` = 1e-4; 0: run every iteration).
        devices (int | Sequence[jax.Device] | None): the devices the starts run on (those
            of this process): `None` (default): every device (on the CPU one); an integer
            `k`: the first `k`; or a sequence of distinct devices (as `run_ensemble`'s).

    Returns:
        A `PlacementResult`: `positions` `(m,)` (the best found) and its `objective`,
        `starts` `(k, m)`, `final_positions` `(k, m)`, `final_objectives` `(k,)`,
        `histories` `(k, max(iterations) + 1)`, `converged`, `iterations` and
        `evaluations` `(k,)`. A `plane.PlaneDesign` in the plane.

    Raises:
        ValueError: for an unknown `objective` or `method`; a negative `tolerance`;
            `gain` or `prior` without `objective="filter"`; a `prior` of the wrong shape;
            `starts` of the wrong shape or outside `[dxi, l - dxi]`; `devices` not one of
            the above, or none of them this process's; line-only options for a plane
            scenario.

    Examples:
        >>> import jaxsense as js
        >>> scenario = js.Scenario(js.Sensors([0.3]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3, noise=js.Noise())
        >>> result = js.optimal_placement(scenario)
        >>> result.positions.shape, result.starts.shape
        ((1,), (3, 1))
        >>> result.converged.tolist()
        [True, True, True]
        >>> bool(result.objective <= result.histories[:, 0].min())
        True
    """
    if scenario.dimension == 2:
        refuse_line_options(
            "optimal_placement",
            objective=objective,
            model_elements=model_elements,
            gain=gain,
            prior=prior,
            method=method,
            tolerance=tolerance,
            devices=devices,
        )
        return _plane_placement(scenario, starts, iterations, learning_rate, progress)
    objective = "expected" if objective is None else objective
    iterations = LIBRARY["placement_iterations"] if iterations is None else iterations
    learning_rate = LIBRARY["placement_learning_rate"] if learning_rate is None else learning_rate
    method = LIBRARY["placement_method"] if method is None else method
    tolerance = LIBRARY["placement_tolerance"] if tolerance is None else tolerance
    progress = _unchanged if progress is None else progress
    asked, devices = devices, local_devices(check_devices(devices))
    if not devices:
        raise ValueError(
            f"devices={asked!r} is invalid: none is this process's (process "
            f"{jax.process_index()}), and a design runs on this process's devices"
        )
    scenario.check_memory()
    cost = _placement_cost(scenario, objective, model_elements, gain, prior)
    check_iterations(iterations, learning_rate)
    check_method(method, tolerance)
    bounds = admissible_bounds(scenario.mesh.length, scenario.sensors.shape.half_width)
    lower, upper = (float(b) for b in bounds)
    if starts is None:
        starts = placement_starts(scenario.sensors.positions, lower, upper)
    starts = jnp.atleast_2d(jnp.asarray(starts, float))
    m = scenario.sensors.count
    if starts.ndim != 2 or starts.shape[1] != m:
        raise ValueError(f"starts has shape {starts.shape}: need (starts, {m}), one row per start")
    outside = np.asarray((starts < lower - 1e-12) | (starts > upper + 1e-12))
    if outside.any():
        raise ValueError(
            f"starts={np.asarray(starts).tolist()} is invalid: every centre must lie in "
            f"[{lower:g}, {upper:g}]"
        )

    project = _Box(lower, upper)
    options = {"method": method, "tolerance": tolerance, "scale": float(scenario.mesh.length)}

    def from_start(i: int) -> Descent:
        start = on_device(starts[i], devices[i % len(devices)])
        run = descend(cost, start, iterations, learning_rate, project, progress, **options)
        home = devices[0]  # the starts' results side by side, on one device
        return run._replace(history=on_device(run.history, home), best=on_device(run.best, home))

    if len(devices) == 1:
        runs = [
            descend(cost, start, iterations, learning_rate, project, progress, **options)
            for start in starts
        ]
    else:
        with ThreadPoolExecutor(min(len(devices), len(starts))) as pool:
            runs = list(pool.map(from_start, range(len(starts))))
    longest = max(run.history.size for run in runs)
    histories = jnp.stack(
        [jnp.pad(run.history, (0, longest - run.history.size), "edge") for run in runs]
    )
    final_positions = jnp.stack([run.best for run in runs])
    final_objectives = jnp.min(histories, axis=1)
    winner = jnp.argmin(final_objectives)
    converged = np.asarray([run.converged for run in runs])
    if tolerance > 0 and not converged.all():  # tolerance 0 asks for every iteration
        warnings.warn(
            f"optimal_placement: start(s) {np.flatnonzero(~converged).tolist()} stopped "
            f"after {[run.iterations for run in runs if not run.converged]} iterations "
            f"without meeting the stopping rule (tolerance={tolerance:g}, "
            f"iterations={iterations}): raise iterations, or see PlacementResult.converged",
            UserWarning,
            stacklevel=3,
        )
    return PlacementResult(
        positions=final_positions[winner],
        objective=final_objectives[winner],
        starts=starts,
        final_positions=final_positions,
        final_objectives=final_objectives,
        histories=histories,
        converged=jnp.asarray(converged),
        iterations=jnp.asarray([run.iterations for run in runs]),
        evaluations=jnp.asarray([run.evaluations for run in runs]),
    )


def _unchanged(iterable):
    return iterable


def refuse_line_options(design: str, **given) -> None:
    """`ValueError` naming the line-only design options given for a plane scenario.

    Arguments:
        design: the design function's name, for the message.
        **given (Any): the line-only options by name; those not `None` count as given.

    Returns:
        `None`, when none is given.

    Raises:
        ValueError: naming the options given (not `None`).

    Examples:
        >>> from jaxsense.design import refuse_line_options
        >>> refuse_line_options("optimal_placement", objective=None)  # none given: passes
        >>> refuse_line_options("optimal_placement", objective="expected", gain=None)
        Traceback (most recent call last):
        ...
        ValueError: objective is invalid for a plane scenario: optimal_placement in the plane ...
    """
    named = [name for name, value in given.items() if value is not None]
    if named:
        raise ValueError(
            f"{', '.join(named)} {'is' if len(named) == 1 else 'are'} invalid for a plane "
            f"scenario: {design} in the plane minimises ∫‖e‖² dt of the noise-free run "
            "(∫ tr(M Π) dt with a Kalman PlaneFilter) on the scenario's own grid"
        )


def _plane_placement(scenario, starts, iterations, learning_rate, progress=None):
    """The best of the plane's placements from each start (`(m, 2)` or `(k, m, 2)`)."""
    options = {
        "progress": progress,
        "iterations": PLANE["placement_iterations"] if iterations is None else iterations,
        "learning_rate": (
            PLANE["placement_learning_rate"] if learning_rate is None else learning_rate
        ),
    }
    if starts is None:
        return plane_optimal_placement(scenario, **options)
    starts = np.asarray(starts, float)
    starts = starts[None] if starts.ndim == 2 else starts
    m = scenario.sensors.count
    if starts.ndim != 3 or starts.shape[1:] != (m, 2):
        raise ValueError(
            f"starts has shape {starts.shape}: need ({m}, 2) or (starts, {m}, 2), one "
            "placement per start"
        )
    designs = [
        plane_optimal_placement(eqx.tree_at(lambda s: s.sensors.positions, scenario, p), **options)
        for p in starts
    ]
    return min(designs, key=lambda design: float(design.objective))


def _placement_cost(scenario, objective, model_elements, gain, prior) -> _PlacementCost:
    model = eqx.tree_at(lambda s: s.policy, scenario.with_elements(model_elements), FixedGuidance())
    return _PlacementCost(model, objective_function(model, objective, gain=gain, prior=prior))


def _lower_placement(
    scenario: Scenario,
    starts: Float[Array, "k m"] | None = None,
    *,
    objective: str = "expected",
    model_elements: int | None = None,
    gain: Gain | None = None,
    prior: Prior = None,
):
    """`optimal_placement`'s programs for these arguments, lowered, not run (see
    `jaxsense.simulate.lower`); `.compile()` compiles them all."""
    _line_only(scenario, "optimal_placement.lower")
    cost = _placement_cost(scenario, objective, model_elements, gain, prior)
    starts = scenario.sensors.positions if starts is None else starts  # one shape for all
    return lower_descent(cost, jnp.atleast_2d(jnp.asarray(starts, float))[0])


def _line_only(scenario: Scenario, name: str) -> None:
    if scenario.dimension != 1:
        raise ValueError(f"{name} is invalid for a plane scenario: it lowers the line's design")


optimal_placement = Program(optimal_placement, lower=_lower_placement)


class _Box(NamedTuple):
    """The projection onto `[lower, upper]` (hashable: see `_adam_step`)."""

    lower: float
    upper: float

    def __call__(self, params):
        return optax.projections.projection_box(params, self.lower, self.upper)


def _unconstrained(params):
    return params


class PathResult(eqx.Module):
    """The optimised open-loop path and the objective at every iteration (0: at rest);
    `converged` says whether Adam met the stopping rule before the cap, `iterations` how
    many steps it took (`history` has `iterations + 1` entries).

    Examples:
        >>> import jaxsense as js
        >>> scenario = js.Scenario(js.Sensors([0.3]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3, noise=js.Noise())
        >>> result = js.optimal_path(scenario, max_speed=0.2, knots=3, iterations=2)
        >>> result.iterations, len(result.history), type(result.policy).__name__
        (2, 3, 'OpenLoopGuidance')
    """

    policy: OpenLoopGuidance
    objective: Float[Array, ""]
    history: Float[Array, " iterations+1"]
    converged: bool = False
    iterations: int = 0


def open_loop_path(
    controls: Float[Array, "m k"], t_final: float, max_speed: float
) -> OpenLoopGuidance:
    """The path with knot velocities `max_speed * tanh(controls)` spread over `[0, t_final]`.

    Arguments:
        controls: the unconstrained knot controls `u`, shape `(m, k)`: `m` sensors, `k`
            knots.
        t_final: the horizon `T` the knots span evenly, in units of time.
        max_speed: the speed limit, in units of length per unit of time.

    Returns:
        (OpenLoopGuidance): the path, knot velocities `max_speed * tanh(controls)` of shape
            `(m, k)`, knot spacing `T / (k - 1)` (or `T` for one knot), starting at `t = 0`.

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxsense.design import open_loop_path
        >>> path = open_loop_path(jnp.array([[0.0, 10.0, -10.0]]), t_final=1.0, max_speed=0.2)
        >>> [round(v, 6) for v in path.knot_velocities[0].tolist()], float(path.knot_spacing)
        ([0.0, 0.2, -0.2], 0.5)
    """
    knots = controls.shape[1]
    spacing = t_final / max(knots - 1, 1)
    return OpenLoopGuidance(max_speed * jnp.tanh(controls), spacing, 0.0, max_speed=max_speed)


def optimal_path(
    scenario: Scenario,
    *,
    max_speed: float | None = None,
    knots: int | None = None,
    objective: str | None = None,
    iterations: int | None = None,
    learning_rate: float | None = None,
    model_elements: int | None = None,
    initial_velocities: Float[Array, "m knots"] | None = None,
    gain: Gain | None = None,
    prior: Prior = None,
    progress: Callable[[Iterable], Iterable] | None = None,
    tolerance: float | None = None,
) -> PathResult:
    """Minimise the objective over open-loop paths from the scenario's initial positions.

    Each sensor's velocity is piecewise linear between `knots` knots uniformly spread over
    `[0, T]`, with knot values `max_speed * tanh(u)`; Adam works on `u` (`learning_rate`
    in those units, cosine-decayed). It starts from `initial_velocities` at the knots
    (e.g. another policy's path; speeds within 1e-6 of the limit are pulled inside it so
    that `u` is finite), or, by default, from rest: fixed sensors at the initial
    positions. The gradient runs through the whole diffrax solve. The best iterate wins.
    `gain` and `prior` go with `objective="filter"` (see `objective_function`). On the
    line `max_speed` is required; `knots`, `iterations` and `learning_rate` default to
    `jaxsense._defaults.LIBRARY`'s, `objective` to `"expected"`.

    A plane scenario is designed in the plane (`jaxsense.plane.optimal_path`: knot
    velocities for its vehicles, whose limits are the scenario's `motion`; a
    `plane.PlaneDesign`), with the plane's defaults; `max_speed` (the vehicles'),
    `objective`, `model_elements`, `initial_velocities`, `gain` and `prior` are the line's
    (`progress` wraps the iterations there too).

    Arguments:
        scenario (Scenario): the scenario to design for; the path starts from its
            sensors' positions.
        max_speed (float | None): the speed limit, in units of length per time unit
            (required on the line; the plane's is `scenario.motion.max_speed`).
        knots (int | None): velocity knots over `[0, T]`, an integer `>= 2` (default
            `LIBRARY["path_knots"]` = 21).
        objective (str | None): `"expected"` (default) or another of `OBJECTIVES`, or a
            differentiable callable `scenario -> J` to minimise (`objective_function`).
        iterations (int | None): the most Adam steps (default `LIBRARY["path_iterations"]`
            = 60; fewer if the stopping rule, `LIBRARY["path_tolerance"]`, is met).
        learning_rate (float | None): Adam's initial rate on `u` (default
            `LIBRARY["path_learning_rate"]` = 0.1).
        model_elements (int | None): design on a reduced mesh (`None`: the scenario's).
        initial_velocities (Float[Array, 'm knots'] | None): the start, shape
            `(m, knots)` (default: at rest).
        gain (Gain | None): the observer gain of `objective="filter"`.
        prior (Prior): `Sigma_0` of `objective="filter"`.
        progress (Callable[[Iterable], Iterable] | None): wraps the iterations.
        tolerance (float | None): the stopping rule's relative gradient (default
            `LIBRARY["path_tolerance"]` = 1e-4; 0: run every iteration).

    Returns:
        A `PathResult`: `policy` (the best `OpenLoopGuidance`; put it in the scenario to
        follow it), its `objective` and the `history` `(iterations + 1,)` (entry 0: at
        rest). A `plane.PlaneDesign` in the plane.

    Raises:
        ValueError: if `max_speed` is missing on the line; for `knots < 2`; an
            `initial_velocities` of the wrong shape; an unknown `objective`; `gain` or
            `prior` without `objective="filter"`; line-only options in the plane.

    Examples:
        >>> import equinox as eqx
        >>> import jaxsense as js
        >>> scenario = js.Scenario(js.Sensors([0.3]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3, noise=js.Noise())
        >>> result = js.optimal_path(scenario, max_speed=0.2, knots=3, iterations=2)
        >>> result.history.shape, result.policy.knot_velocities.shape
        ((3,), (1, 3))
        >>> moving = eqx.tree_at(lambda s: s.policy, scenario, result.policy)
        >>> js.expected_error(moving).sensor_positions.shape
        (3, 1)
        >>> js.optimal_path(scenario)
        Traceback (most recent call last):
        ...
        ValueError: max_speed is required for a line scenario: the sensors' speed limit
    """
    if scenario.dimension == 2:
        refuse_line_options(
            "optimal_path",
            max_speed=max_speed,
            objective=objective,
            model_elements=model_elements,
            initial_velocities=initial_velocities,
            gain=gain,
            prior=prior,
            tolerance=tolerance,
        )
        given = {"knots": knots, "iterations": iterations, "learning_rate": learning_rate}
        return plane_optimal_path(
            scenario,
            progress=progress,
            **{name: value for name, value in given.items() if value is not None},
        )
    if max_speed is None:
        raise ValueError("max_speed is required for a line scenario: the sensors' speed limit")
    objective = "expected" if objective is None else objective
    knots = LIBRARY["path_knots"] if knots is None else knots
    iterations = LIBRARY["path_iterations"] if iterations is None else iterations
    learning_rate = LIBRARY["path_learning_rate"] if learning_rate is None else learning_rate
    tolerance = LIBRARY["path_tolerance"] if tolerance is None else tolerance
    progress = _unchanged if progress is None else progress
    scenario.check_memory()
    cost = _path_cost(scenario, max_speed, knots, objective, model_elements, gain, prior)
    check_iterations(iterations, learning_rate)
    check_method("adam", tolerance)
    t_final = scenario.t_final
    shape = (scenario.sensors.count, knots)
    if initial_velocities is None:
        controls = jnp.zeros(shape)
    else:
        if jnp.shape(initial_velocities) != shape:
            raise ValueError(
                f"initial_velocities has shape {jnp.shape(initial_velocities)}: need {shape} "
                "(sensors, knots)"
            )
        ratio = jnp.clip(jnp.asarray(initial_velocities, float) / max_speed, -1 + 1e-6, 1 - 1e-6)
        controls = jnp.arctanh(ratio)
    run = descend(
        cost, controls, iterations, learning_rate, _unconstrained, progress, tolerance=tolerance
    )
    return PathResult(
        policy=open_loop_path(run.best, t_final, max_speed),
        objective=jnp.min(run.history),
        history=run.history,
        converged=run.converged,
        iterations=run.iterations,
    )


def _path_cost(scenario, max_speed, knots, objective, model_elements, gain, prior) -> _PathCost:
    model = scenario.with_elements(model_elements)
    objective = objective_function(model, objective, gain=gain, prior=prior)
    check_speed(max_speed)
    if not isinstance(knots, int | np.integer) or knots < 2:
        raise ValueError(f"knots={knots!r} is invalid: need an integer >= 2")
    return _PathCost(model, objective, max_speed)


def _lower_path(
    scenario: Scenario,
    *,
    max_speed: float,
    knots: int = LIBRARY["path_knots"],
    objective: str = "expected",
    model_elements: int | None = None,
    gain: Gain | None = None,
    prior: Prior = None,
):
    """`optimal_path`'s programs for these arguments, lowered, not run (see
    `jaxsense.simulate.lower`); `.compile()` compiles them all."""
    _line_only(scenario, "optimal_path.lower")
    cost = _path_cost(scenario, max_speed, knots, objective, model_elements, gain, prior)
    return lower_descent(cost, jnp.zeros((scenario.sensors.count, knots)))


optimal_path = Program(optimal_path, lower=_lower_path)
