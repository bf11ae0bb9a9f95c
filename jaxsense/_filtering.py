"""Filters with moving sensors: the Kalman–Bucy filter and the gains it is compared with.

**Measurement model.** The paper's distributed output `y_k(xi) = c_k x + d_k v_k` carries one
scalar noise channel per sensor spread by `d_k`, so its noise covariance on the output space
has rank one and `R^-1` does not exist: a Kalman gain is not defined for it. The filters
here use the model of most of the mobile-sensor literature, one *averaged* scalar output per
sensor,

    y_k(t) = ∫ c(xi; s_k) x(xi, t) dxi + v_k(t),     E[v_k v_l] = r delta_kl delta(t - t'),

with `r = Noise.measurement_intensity` and the process noise `b1 w` of the SDE path. In the
Galerkin basis `y = C(s) X + v`, `C_ki = ∫ c_k phi_i` (`output_matrix`, exact and smooth in
`s`), and `X' = F0 X + G w`, `F0 = M^-1 A`, `G = M^-1 B1`. Every gain gets this model, so
the comparison between gains is like for like (docs/optimal_filtering.md):

- `Gain("adjoint")`: `L = M^-1 C^T`, the Galerkin `C*` (the paper's choice of gain);
- `Gain("scaled", scale=kappa)`: `L = kappa M^-1 C^T`;
- `Gain("kalman")`: `L = Pi C^T / r` with the Riccati equation
  `Pi' = F0 Pi + Pi F0^T + q G G^T - Pi C^T C Pi / r`, `Pi(0) = Sigma_0` (the prior).

The estimate obeys `X^' = F0 X^ + L (y - C X^)`, so the error `E = X - X^` obeys
`E' = (F0 - L C) E + G w - L v` whatever the state, and its second moment
`P' = (F0 - LC) P + P (F0 - LC)^T + q G G^T + r L L^T`, `P(0) = ebar_0 ebar_0^T + Sigma_0`:
`E||e||^2 = tr(M P)`. For the Kalman gain `P = Pi` when the prior is honest (`ebar_0 = 0`).

Everything is integrated in the diffusion modes of `_covariance.ModalBasis` (the stiff part
element-wise, `DiagonalExponentialRK`), noise-free or, for sample paths, with the
exponential Euler–Maruyama step of `ExponentialEulerMaruyama`.
"""

from __future__ import annotations

import warnings
from typing import ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
from jaxtyping import Array, Float, Int, PRNGKeyArray

from ._covariance import (
    ModalBasis,
    check_predictable,
    initial_error,
    initial_second_moment,
    solve_modal,
    time_invariant_saves,
)
from ._fem import Mesh, load_vector
from ._guidance import (
    AbstractSwitchedGuidance,
    FixedGuidance,
    OpenLoopGuidance,
    RecedingHorizonGuidance,
)
from ._integrators import DiagonalExponentialRK, DiagonalLinearTerm, phi_scalars
from ._observer import Observer
from ._observers import GAINS, KALMAN, AveragedOutputs, Gain  # noqa: F401
from ._problem import FIXED_STEP_LIMIT, Scenario, SolverSettings
from ._receding import plan_with, planned_scenario, prediction_model
from ._sensors import AbstractShape, active_weights, on_support, shapes_at_quadrature
from ._steps import grid_steps
from .results import AbstractRun, Result, result_code

# (the gain is part of the observer model, `_observers`; kept importable from here)


def output_matrix(
    mesh: Mesh,
    shape: AbstractShape,
    positions: Float[Array, " m"],
    active: Float[Array, " m"] | None = None,
) -> Float[Array, "m n_unknowns"]:
    """`C(s)_ki = ∫ c(xi; s_k) phi_i dxi`: sensor `k`'s averaged output of the Galerkin field
    (zero rows for inactive slots). Exact and smooth in `s` with `sensor_rule="exact"`.

    Arguments:
        mesh: the mesh (its `sensor_rule` chooses the quadrature).
        shape: the output shaping `c`, e.g. `Sensors(...).shape`.
        positions: the sensor centres, shape `(m,)`, in units of length.
        active: one weight per slot, shape `(m,)` (`None`: all active).

    Returns:
        `C`, shape `(m, n)` with `n = mesh.n_unknowns`.

    Examples:
        >>> import jaxsense as js
        >>> sensors = js.Sensors([0.3, 0.7])
        >>> js.output_matrix(js.Mesh(8), sensors.shape, sensors.positions).shape
        (2, 7)
    """
    weight = active_weights(positions, active)
    if mesh.sensor_rule == "gauss":
        c = shapes_at_quadrature(mesh, shape, positions)
        return weight[:, None] * jax.vmap(lambda f: load_vector(mesh, f))(c)

    def integrand(rule, shapes, positions, weight):
        c = shapes[0](rule.points, positions[:, None, None])
        return rule.loads(mesh, c * weight[:, None, None])

    return on_support(integrand, mesh, (shape,), positions, weight)


class FilterError(AbstractRun):
    """The expected error of one filter at `num_saves` uniform times from 0 to `t_final`.

    `expected_squared_errors[j] = tr(M P(t_j)) = E||e(t_j)||^2` for the chosen gain;
    `filter_variances[j] = tr(M Pi(t_j))`, the Kalman filter's own error variance (equal to
    the expected error for an honest prior; the expected error again for the other gains).

    Examples:
        >>> import numpy as np
        >>> import jaxsense as js
        >>> mesh = js.Mesh(8)
        >>> observer = js.AveragedOutputs(js.KALMAN, js.squared_exponential_prior(mesh),
        ...                               initial_state="prior")
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=mesh, t_final=0.5, num_saves=3,
        ...                        noise=js.Noise(), observer=observer)
        >>> expected = js.expected_error(scenario)
        >>> type(expected).__name__, expected.expected_squared_errors.shape
        ('FilterError', (3,))
        >>> # The honest prior: the Kalman filter's own variance is its expected error.
        >>> bool(np.allclose(expected.expected_squared_errors, expected.filter_variances))
        True
    """

    times: Float[Array, " k"]
    expected_squared_errors: Float[Array, " k"]
    filter_variances: Float[Array, " k"]
    sensor_positions: Float[Array, "k m"]
    integrated_expected_error: Float[Array, ""]
    final_covariance: Float[Array, "n n"]
    num_steps: Int[Array, ""]
    result: Int[Array, ""]

    @property
    def error_norms(self) -> Float[Array, " k"]:
        """The root-mean-square error norms `sqrt(E||e(t_j)||^2)` at the saves."""
        return jnp.sqrt(jnp.maximum(self.expected_squared_errors, 0.0))


class _FilterModel(eqx.Module):
    """The filter's matrices in the modal basis: `C~ = C V`, `G~ = V^-1 G`, `K~ = V^-1 L`."""

    observer: Observer
    basis: ModalBasis
    gain: Gain
    process_column: Float[Array, " n"]  # V^T M G sqrt(q) = V^T B1 sqrt(q)
    measurement_intensity: Float[Array, ""]

    def __init__(self, scenario: Scenario, gain: Gain):
        self.observer = Observer(scenario, banded=False)
        self.basis = ModalBasis(self.observer)
        self.gain = gain
        self.process_column = self.basis.vectors.T @ self.observer.mass.matvec(
            self.observer.process_input
        )
        self.measurement_intensity = jnp.asarray(scenario.noise.measurement_intensity)

    def outputs(self, positions) -> Float[Array, "m n"]:
        o = self.observer
        return output_matrix(o.mesh, o.shape, positions, o.active) @ self.basis.vectors

    def modal_gain(self, outputs, riccati) -> Float[Array, "n m"]:
        # V^-1 M^-1 C^T = V^T C^T (V^T M V = I); V^-1 Pi C^T / r = Pi~ C~^T / r.
        if self.gain.kind == "kalman":
            return riccati @ outputs.T / self.measurement_intensity
        return self.gain.scale * outputs.T

    def velocity(self, t, positions, error):
        return self.observer.sensor_velocity(t, positions, error)


class _MomentRest(eqx.Module):
    """Non-stiff rest of `(Pi~, P~)` (stacked as `covariance[0], [1]`; `P~` only without a
    Riccati equation): see the module docstring, in the modal basis."""

    model: _FilterModel

    def __call__(self, t, y: dict, args) -> dict:
        model = self.model
        stack = y["covariance"]
        n = stack.shape[-1]
        positions = model.observer.admissible(y["positions"])
        c = model.outputs(positions)
        advection = model.basis.advection
        forcing = jnp.outer(model.process_column, model.process_column)
        riccati = stack[0]
        gain = model.modal_gain(c, riccati)
        p = stack[-1]
        h = advection @ p - gain @ (c @ p)
        second = h + h.T + forcing + model.measurement_intensity * gain @ gain.T
        if model.gain.kind == "kalman":
            a = advection @ riccati
            rates = jnp.stack([a + a.T + forcing - gain @ (c @ riccati), second])
        else:
            rates = second[None]
        return {
            "covariance": rates,
            "positions": model.velocity(t, y["positions"], jnp.zeros(n, p.dtype)),
            "cost": jnp.trace(p),
        }


def check_filter(scenario: Scenario, gain: Gain, prior) -> None:
    scenario.check_memory()
    if not isinstance(gain, Gain):
        raise ValueError(f"gain={gain!r} is invalid: need a jaxsense.Gain")
    n = scenario.mesh.n_unknowns
    if n > FIXED_STEP_LIMIT:
        raise ValueError(
            f"elements={scenario.mesh.n_elements} is invalid for a filter: its covariance is "
            f"a dense {n} x {n} matrix in the modal basis, allowed up to {FIXED_STEP_LIMIT} "
            "unknowns (a low-rank representation for larger meshes is not implemented)"
        )
    if scenario.noise is None:
        raise ValueError(
            "scenario.noise=None is invalid for a filter: the gains and the expected error "
            "need the noise intensities q and r (give a jaxsense.Noise)"
        )
    if gain.kind == "kalman" and not float(scenario.noise.measurement_intensity) > 0:
        raise ValueError(
            f"measurement_intensity={float(scenario.noise.measurement_intensity)!r} is "
            "invalid for the Kalman gain: R = r I must be invertible, need r > 0"
        )
    if prior is not None:
        initial_second_moment(scenario, prior)  # validates the shape
    policy = scenario.policy
    if isinstance(policy, AbstractSwitchedGuidance):
        raise ValueError(
            f"policy={type(policy).__name__} (Case 1) is invalid for a filter: its jumps go "
            "to the largest distributed output error over the support, which the averaged "
            "outputs y_k = ∫ c_k x + v_k do not measure (use it with the paper's observer, "
            "outputs 'distributed')"
        )
    if (
        isinstance(policy, RecedingHorizonGuidance)
        and prior is not None
        and policy.model_elements not in (None, scenario.mesh.n_elements)
    ):
        raise ValueError(
            f"model_elements={policy.model_elements} is invalid with a prior here: the prior "
            "is given on the scenario's mesh, and the receding-horizon plan is made on its "
            "model's; plan first with plan_filter(scenario, gain, prior_on_the_model_mesh) "
            "and follow the returned path, or set model_elements=None (on the command line: "
            "--model-elements equal to --elements)"
        )


def plan_filter(scenario: Scenario, gain: Gain = KALMAN, prior=None) -> OpenLoopGuidance:
    """The path of the receding-horizon law of `scenario.policy` for the filter with `gain`:
    every plan minimises that filter's predicted `∫ tr(M P) dt` over the horizon (for the
    Kalman gain, the Riccati equation is predicted alongside; with an honest prior
    `P = Pi`). Like `jaxsense.plan` for `C*`, the plan reads only the information state,
    which no measurement changes. `prior` is `Sigma_0` on the prediction model's mesh
    (`policy.model_elements`), or a function of that mesh.

    Arguments:
        scenario: the scenario (`Scenario`); `scenario.policy` must be a
            `RecedingHorizonGuidance` and `scenario.noise` a `Noise` (its `q` and `r`).
        gain: the filter's gain (`Gain`), default `KALMAN`.
        prior (Array | Callable[[Mesh], Array] | None): the prior covariance `Sigma_0`,
            shape `(n, n)` with `n` the prediction mesh's unknowns, or a function of that
            `Mesh` returning it (e.g. `jaxsense.squared_exponential_prior`); `None`
            (default): `Sigma_0 = 0`.

    Returns:
        (OpenLoopGuidance): the planned path, its knot velocities of shape
            `(m, n_knots)` (units of length per unit of time, within `policy.max_speed`).

    Raises:
        ValueError: if `gain` is not a `Gain`, the mesh is too large for a dense covariance,
            `scenario.noise` is `None`, `r = 0` for the Kalman gain, `prior` has the wrong
            shape, or the policy is not one a filter can plan with.

    Examples:
        >>> import jaxsense as js
        >>> law = js.RecedingHorizonGuidance(max_speed=0.2, update_period=0.25,
        ...                                  horizon_updates=2, iterations=1)
        >>> scenario = js.Scenario(js.Sensors([0.3]), mesh=js.Mesh(8), policy=law,
        ...                        t_final=0.5, num_saves=3, noise=js.Noise())
        >>> path = js.plan_filter(scenario, js.KALMAN, prior=js.squared_exponential_prior)
        >>> path.knot_velocities.shape, bool(abs(path.knot_velocities).max() <= 0.2)
        ((1, 3), True)
    """
    model = prediction_model(scenario)
    prior = prior(model.mesh) if callable(prior) else prior
    check_filter(model, gain, prior)
    return _plan_filter_jit(scenario, gain, prior)


def _plan_filter(scenario, gain, prior) -> OpenLoopGuidance:
    model = prediction_model(scenario)
    fixed = _FilterModel(eqx.tree_at(lambda s: s.policy, model, FixedGuidance()), gain)
    mass = fixed.observer.mass
    n = model.mesh.n_unknowns
    dtype = model.sensors.positions.dtype
    sigma = jnp.zeros((n, n), dtype) if prior is None else jnp.asarray(prior, dtype)
    second = fixed.basis.to_modal(initial_second_moment(model, prior), mass)
    start = [fixed.basis.to_modal(sigma, mass), second] if gain.kind == "kalman" else [second]

    def prediction(path, t0, t1, stack, positions, steps):
        following = eqx.tree_at(lambda m: m.observer.policy, fixed, path)
        y0 = {"covariance": stack, "positions": positions, "cost": jnp.zeros((), dtype)}
        end, _, _ = solve_modal(
            _MomentRest(following), fixed.basis, ("covariance",), t0, t1, y0, None, None,
            steps, True,
        )  # fmt: skip
        return end["covariance"], end["positions"], end["cost"]

    settings = SolverSettings("etdrk4", dt=scenario.solver.dt)
    return plan_with(scenario, prediction, jnp.stack(start), settings)


# Compiled once per shape (like `jaxsense.plan`): eager, every call compiles anew.
_plan_filter_jit = eqx.filter_jit(_plan_filter)


def planned_for_filter(scenario: Scenario, gain: Gain, prior) -> Scenario:
    # The receding horizon plans for this filter, not for the paper's observer.
    if isinstance(scenario.policy, RecedingHorizonGuidance):
        path = _plan_filter(scenario, gain, prior)  # validated by the caller's check_filter
        return eqx.tree_at(lambda s: s.policy, scenario, path)
    return planned_scenario(scenario)


def _run_steps(scenario: Scenario, key) -> int:
    # A noise-free run steps on the covariance's grid; a noisy one at the filters' step.
    return filter_steps(scenario) if key is None else noisy_filter_steps(scenario)


def noisy_filter_steps(scenario: Scenario) -> int:
    # A noisy filter run's steps: `noise.filter_time_step`, whatever the scenario's observer
    # (the filter functions take the gain as an argument).
    return round(scenario.t_final / scenario.noise.filter_time_step)


def filter_steps(scenario: Scenario) -> int:
    # The grid of the default fixed-step solve, with the scenario's step `dt`.
    settings = SolverSettings("etdrk4", dt=scenario.solver.dt)
    return grid_steps(eqx.tree_at(lambda s: s.solver, scenario, settings))


def filter_error(
    scenario: Scenario,
    gain: Gain = KALMAN,
    *,
    prior: Float[Array, "n n"] | None = None,
    throw: bool = True,
) -> FilterError:
    """`E||e(t)||^2 = tr(M P(t))` and `∫ tr(M P) dt` of the filter with `gain`.

    `prior` is `Sigma_0`, the covariance of the initial error about the known mean
    `ebar_0 = x(0) - xhat(0)` (`None`: zero). The Kalman filter starts its Riccati equation
    at `Pi(0) = Sigma_0`. The sensor motion must not read the measurements (fixed, open loop,
    receding horizon), else `P` would not be exact. Differentiable (`jax.grad` through the
    fixed-step solve) and `vmap`-able like `expected_error`.

    Arguments:
        scenario: a line `Scenario` with `noise` set (the intensities set the gains).
        gain: the observer gain (default `jaxsense.KALMAN`).
        prior: `Sigma_0`, shape `(n, n)` on the scenario's mesh, or `None` (zero).
        throw: raise on a solver failure (`True`) or report it in `result`.

    Returns:
        A `FilterError`: `times` `(num_saves,)`, `expected_squared_errors` `(num_saves,)`,
        `filter_variances` `(num_saves,)` (the Kalman filter's own `tr(M Pi)`),
        `sensor_positions` `(num_saves, m)`, `integrated_expected_error`,
        `final_covariance` `(n, n)`, `num_steps`, `result`.

    Raises:
        ValueError: if `scenario.noise` is `None`; if `prior` does not have shape
            `(n, n)`; if the policy reads the measurements; if one run would not fit in
            memory.

    Examples:
        >>> import jaxsense as js
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3, noise=js.Noise())
        >>> prior = js.squared_exponential_prior(scenario.mesh)
        >>> error = js.filter_error(scenario, js.KALMAN, prior=prior)
        >>> error.expected_squared_errors.shape, error.filter_variances.shape
        ((3,), (3,))
        >>> js.filter_error(js.Scenario(js.Sensors([0.5])))
        Traceback (most recent call last):
        ...
        ValueError: scenario.noise=None is invalid for a filter: ...
    """
    check_filter(scenario, gain, prior)
    check_predictable(scenario)
    return _filter_error_jit(scenario, gain, prior, throw, filter_steps(scenario))


def integrate_filter_error(scenario, gain, prior, throw, steps) -> FilterError:
    scenario = planned_for_filter(scenario, gain, prior)
    model = _FilterModel(scenario, gain)
    n = scenario.mesh.n_unknowns
    dtype = scenario.sensors.positions.dtype
    mass = model.observer.mass
    second = model.basis.to_modal(initial_second_moment(scenario, prior), mass)
    ts = scenario.save_times()
    if gain.kind != "kalman" and isinstance(scenario.policy, FixedGuidance):
        # A fixed gain and fixed sensors: constant coefficients, exact from save to save
        # (as `expected_error` solves the paper's observer with fixed sensors).
        return _fixed_filter_error(model, scenario, second, ts)

    sigma = jnp.zeros((n, n), dtype) if prior is None else jnp.asarray(prior, dtype)
    stack = [model.basis.to_modal(sigma, mass), second] if gain.kind == "kalman" else [second]
    y0 = {
        "covariance": jnp.stack(stack),
        "positions": scenario.sensors.positions,
        "cost": jnp.zeros((), dtype),
    }

    def summary(t, y, args):
        traces = jnp.trace(y["covariance"], axis1=-2, axis2=-1)
        return traces[-1], traces[0], model.observer.admissible(y["positions"])

    end, (traces, variances, positions), (num_steps, result) = solve_modal(
        _MomentRest(model), model.basis, ("covariance",), 0.0, scenario.t_final, y0, ts,
        summary, steps, throw,
    )  # fmt: skip
    return FilterError(
        times=ts,
        expected_squared_errors=traces,
        filter_variances=variances,
        sensor_positions=positions,
        integrated_expected_error=end["cost"],
        final_covariance=model.basis.from_modal(end["covariance"][-1]),
        num_steps=jnp.asarray(num_steps),
        result=result,
    )


def _fixed_filter_error(model: _FilterModel, scenario: Scenario, second, ts) -> FilterError:
    """`integrate_filter_error` for a gain that is not the Kalman gain and sensors that do not move:
    `P~' = F P~ + P~ F^T + S~` with `F = Lambda + B - K~ C~`, `S~ = q G~ G~^T + r K~ K~^T`
    constant, solved exactly (`time_invariant_saves`)."""
    positions = model.observer.admissible(scenario.sensors.positions)
    c = model.outputs(positions)
    gain = model.modal_gain(c, None)
    generator = jnp.diag(model.basis.eigenvalues) + model.basis.advection - gain @ c
    column = model.process_column
    forcing = jnp.outer(column, column) + model.measurement_intensity * gain @ gain.T
    end, integrated, traces = time_invariant_saves(
        generator, forcing, second, scenario.t_final, scenario.num_saves
    )
    return FilterError(
        times=ts,
        expected_squared_errors=traces,
        filter_variances=traces,  # not the Kalman gain: its own expected error again
        sensor_positions=jnp.broadcast_to(positions, (ts.shape[0], positions.shape[0])),
        integrated_expected_error=integrated,
        final_covariance=model.basis.from_modal(end),
        num_steps=jnp.asarray(scenario.num_saves - 1),
        result=jnp.where(jnp.isfinite(integrated), 0, int(Result.NONFINITE_STATE)),
    )


_filter_error_jit = eqx.filter_jit(integrate_filter_error)


class FilterRun(AbstractRun):
    """One sample path of a filter's error (`errors`: Galerkin coefficients of `x - xhat`).

    Examples:
        >>> import jax
        >>> import jaxsense as js
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3, noise=js.Noise(),
        ...                        observer=js.AveragedOutputs(js.Gain("scaled", 2.0)))
        >>> run = js.simulate(scenario, jax.random.key(0))
        >>> type(run).__name__, run.errors.shape, run.error_norms.shape
        ('FilterRun', (3, 7), (3,))
    """

    times: Float[Array, " k"]
    errors: Float[Array, "k n"]
    error_norms: Float[Array, " k"]
    sensor_positions: Float[Array, "k m"]
    integrated_squared_error: Float[Array, ""]
    num_steps: Int[Array, ""]
    result: Int[Array, ""]

    def to_json(self) -> dict:
        return super().to_json() | {
            "integrated_squared_error": float(self.integrated_squared_error)
        }


class _PathRest(eqx.Module):
    """Drift of `{error~, riccati~ (Kalman), positions, cost}` without the stiff part, and
    the noise `G~ dw - K~ dv` (unit Brownian channels `(w, v_1 ... v_m)`)."""

    model: _FilterModel

    def gain(self, y):
        positions = self.model.observer.admissible(y["positions"])
        c = self.model.outputs(positions)
        return c, self.model.modal_gain(c, y.get("riccati"))

    def drift(self, t, y, args) -> dict:
        model = self.model
        c, gain = self.gain(y)
        e = y["error"]
        out = {
            "error": model.basis.advection @ e - gain @ (c @ e),
            "positions": model.velocity(t, y["positions"], model.basis.vectors @ e),
            "cost": e @ e,  # ||e||^2 = E^T M E = e~^T e~ (V^T M V = I)
        }
        if "riccati" in y:
            pi = y["riccati"]
            a = model.basis.advection @ pi
            out["riccati"] = (
                a + a.T + jnp.outer(model.process_column, model.process_column)
                - gain @ (c @ pi)
            )  # fmt: skip
        return out

    def diffusion(self, t, y, args):
        _, gain = self.gain(y)
        scale = jnp.sqrt(self.model.measurement_intensity)
        columns = jnp.concatenate([self.model.process_column[:, None], -scale * gain], axis=1)
        zeros = jax.tree.map(lambda a: jnp.zeros(a.shape + columns.shape[1:], a.dtype), y)
        return lx.PyTreeLinearOperator({**zeros, "error": columns}, jax.eval_shape(lambda: y))


class ExponentialEulerMaruyama(diffrax.AbstractItoSolver):
    """`y_{n+1} = exp(h L) (y_n + g(y_n) dW) + h phi_1(h L) f(y_n)` for
    `dy = (L y + f(y)) dt + g(y) dW` with `L` diagonal (`DiagonalLinearTerm`).

    Exact for the stiff linear part (stable at any step), first order for the rest; for
    additive noise (as here: the noise does not depend on the error) weak order one.
    `terms` is `MultiTerm(DiagonalLinearTerm, ODETerm, ControlTerm)`.

    Examples:
        Two Ornstein–Uhlenbeck modes, `dx = diag(-1, -4) x dt + sigma dW`; with
        `sigma = 0` the step is the exact decay `exp(t L) x0`, whatever the step size.

        >>> import diffrax, jax, lineax as lx
        >>> import jax.numpy as jnp
        >>> import jaxsense as js
        >>> rates, y0 = jnp.array([-1.0, -4.0]), {"x": jnp.ones(2)}
        >>> def solve(sigma):
        ...     def diffusion(t, y, args):
        ...         return lx.PyTreeLinearOperator({"x": sigma * jnp.eye(2)},
        ...                                        jax.eval_shape(lambda: y))
        ...     path = diffrax.VirtualBrownianTree(0.0, 1.0, tol=0.05, shape=(2,),
        ...         key=jax.random.key(0), levy_area=diffrax.BrownianIncrement)
        ...     terms = diffrax.MultiTerm(js.DiagonalLinearTerm({"x": rates}),
        ...         diffrax.ODETerm(lambda t, y, args: {"x": jnp.zeros(2)}),
        ...         diffrax.ControlTerm(diffusion, path))
        ...     return diffrax.diffeqsolve(terms, js.ExponentialEulerMaruyama(), 0.0, 1.0,
        ...                                0.25, y0).ys["x"][-1]
        >>> bool(jnp.allclose(solve(0.0), jnp.exp(rates), rtol=1e-12))
        True
        >>> bool(jnp.any(solve(0.1) != jnp.exp(rates)))  # a sample path moves off it
        True
    """

    term_structure: ClassVar = diffrax.MultiTerm[
        tuple[DiagonalLinearTerm, diffrax.AbstractTerm, diffrax.AbstractTerm]
    ]
    interpolation_cls: ClassVar = diffrax.LocalLinearInterpolation

    def order(self, terms):
        return 1

    def strong_order(self, terms):
        return 0.5

    def init(self, terms, t0, t1, y0, args):
        return None

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del made_jump
        linear, drift, noise = terms.terms
        while not isinstance(linear, DiagonalLinearTerm):
            linear = linear.term
        h = t1 - t0
        f = drift.vf(t0, y0, args)
        kick = noise.vf_prod(t0, y0, args, noise.contr(t0, t1))
        y1 = {}
        for name, value in y0.items():
            if name in linear.rates:
                exp, phi1, _, _ = phi_scalars(h * linear.rates[name])
                y1[name] = exp * (value + kick[name]) + h * phi1 * f[name]
            else:
                y1[name] = value + h * f[name] + kick[name]
        return y1, None, dict(y0=y0, y1=y1), None, diffrax.RESULTS.successful

    def func(self, terms, t0, y0, args):
        linear, drift, _ = terms.terms
        return jax.tree.map(jnp.add, linear.vf(t0, y0, args), drift.vf(t0, y0, args))


def simulate_filter(
    scenario: Scenario,
    gain: Gain = KALMAN,
    key: PRNGKeyArray | None = None,
    *,
    prior: Float[Array, "n n"] | None = None,
    initial_error: Float[Array, " n"] | None = None,
) -> FilterRun:
    """One run of the filter's error `E = X - X^` with `gain` (see the module docstring).

    Without `key` the run is noise-free (`DiagonalExponentialRK`, the scenario's `dt`); with
    a key, the process and output noise of `scenario.noise` drive it
    (`ExponentialEulerMaruyama` with `noise.filter_time_step`, a `VirtualBrownianTree` from
    `key`).
    `initial_error` replaces the known initial error `ebar_0` (e.g. a draw from the prior,
    for Monte Carlo checks of `filter_error`). Policies may read the error (Case 2).

    Arguments:
        scenario: a line `Scenario` with `noise` set (its intensities set the gains).
        gain: the observer gain (default `jaxsense.KALMAN`).
        key: a `jax.random.key` for a noisy run, or `None` (noise-free).
        prior: `Sigma_0`, shape `(n, n)`, the Kalman gain's `Pi(0)` (`None`: zero).
        initial_error: the initial error, shape `(n,)` (`None`: `ebar_0`).

    Returns:
        A `FilterRun`: `times` `(num_saves,)`, `errors` `(num_saves, n)`, `error_norms`
        `(num_saves,)`, `sensor_positions` `(num_saves, m)`, `integrated_squared_error`,
        `num_steps`, `result`.

    Raises:
        ValueError: if `scenario.noise` is `None`, a shape is wrong, or one run would
            not fit in memory.

    Examples:
        >>> import jax
        >>> import jaxsense as js
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3, noise=js.Noise())
        >>> run = js.simulate_filter(scenario, js.Gain(), jax.random.key(1))
        >>> run.error_norms.shape, run.errors.shape
        ((3,), (3, 7))
    """
    check_filter(scenario, gain, prior)
    if initial_error is not None and jnp.shape(initial_error) != (scenario.mesh.n_unknowns,):
        raise ValueError(
            f"initial_error has shape {jnp.shape(initial_error)}: need "
            f"({scenario.mesh.n_unknowns},), one entry per Galerkin unknown"
        )
    steps = _run_steps(scenario, key)
    return _simulate_filter_jit(scenario, gain, key, prior, initial_error, steps)


def integrate_filter(scenario, gain, key, prior, error0, steps) -> FilterRun:
    scenario = planned_for_filter(scenario, gain, prior)
    model = _FilterModel(scenario, gain)
    basis, mass = model.basis, model.observer.mass
    n = scenario.mesh.n_unknowns
    dtype = scenario.sensors.positions.dtype
    if error0 is None:
        error0 = initial_error(scenario)
    y0 = {
        "error": basis.vectors.T @ mass.matvec(jnp.asarray(error0, dtype)),
        "positions": scenario.sensors.positions,
        "cost": jnp.zeros((), dtype),
    }
    lam = basis.eigenvalues
    rates = {"error": lam}
    if gain.kind == "kalman":
        sigma = jnp.zeros((n, n), dtype) if prior is None else jnp.asarray(prior, dtype)
        y0["riccati"] = basis.to_modal(sigma, mass)
        rates["riccati"] = lam[:, None] + lam[None, :]
    rest = _PathRest(model)
    ts = scenario.save_times()
    t1 = scenario.t_final
    dt = t1 / steps
    linear = DiagonalLinearTerm(rates)
    if key is None:
        terms = diffrax.MultiTerm(linear.with_step(dt), diffrax.ODETerm(rest.drift))
        solver = DiagonalExponentialRK()
    else:
        channels = 1 + scenario.sensors.positions.shape[0]
        brownian = diffrax.VirtualBrownianTree(
            0.0, t1, tol=dt / 2, shape=(channels,), key=key, levy_area=diffrax.BrownianIncrement
        )
        control = diffrax.ControlTerm(rest.diffusion, brownian)
        terms = diffrax.MultiTerm(linear, diffrax.ODETerm(rest.drift), control)
        solver = ExponentialEulerMaruyama()
    sol = diffrax.diffeqsolve(
        terms,
        solver,
        0.0,
        t1,
        dt,
        y0,
        saveat=diffrax.SaveAt(ts=ts, t1=True),
        stepsize_controller=diffrax.ConstantStepSize(),
        adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints=steps),
        max_steps=steps,
        throw=False,
    )
    modal = sol.ys["error"][:-1]
    return FilterRun(
        times=ts,
        errors=modal @ basis.vectors.T,
        error_norms=jnp.sqrt(jnp.sum(modal**2, axis=-1)),
        sensor_positions=model.observer.admissible(sol.ys["positions"][:-1]),
        integrated_squared_error=sol.ys["cost"][-1],
        num_steps=sol.stats["num_steps"],
        result=result_code(sol.result),
    )


_simulate_filter_jit = eqx.filter_jit(integrate_filter)


def older_gain_arguments(scenario: Scenario, gain, prior, where: str) -> bool:
    """Whether the older `gain=`/`prior=` arguments of `where` were given (deprecated: then a
    `DeprecationWarning` naming the scenario's `observer`); refuses them beside an
    `AveragedOutputs` observer, and a prior without a gain."""
    if gain is None and prior is None:
        return False
    if isinstance(scenario.observer, AveragedOutputs):
        raise ValueError(
            "gain and prior are given twice: the scenario's observer is AveragedOutputs(...), "
            "which holds them; pass neither"
        )
    if gain is None:
        raise ValueError("prior is invalid without a gain: give gain=jaxsense.Gain(...)")
    warnings.warn(
        f"{where}(..., gain=, prior=) is deprecated: give the scenario "
        "observer=jaxsense.AveragedOutputs(gain, prior)",
        DeprecationWarning,
        stacklevel=3,
    )
    return True


def check_observed(scenario: Scenario) -> None:
    """Every check of a filter run of `scenario` (whose observer is `AveragedOutputs`)
    before any compute: sizes, noise, gain, prior and policy."""
    check_filter(scenario, scenario.observer.gain, scenario.observer.prior)


def prior_draw(scenario: Scenario, factor: Array, key: PRNGKeyArray) -> Float[Array, " n"]:
    """An initial error drawn from the prior: `ebar_0 + F z`, `F = prior_factor(Sigma_0)`,
    `z` standard normal from `key` (folded, so that the noise of the run drawn from the same
    key is independent); the draw of run `i` of `run_ensemble` is the one of its key."""
    error0 = initial_error(scenario)
    draw = jax.random.normal(jax.random.fold_in(key, 1), error0.shape, error0.dtype)
    return error0 + factor @ draw


def _observed_arguments(scenario: Scenario, key, brownian):
    # The filter's arguments from `scenario.observer` (AveragedOutputs), for `simulate`.
    observer = scenario.observer
    if brownian is not None:
        raise ValueError(
            "brownian is invalid with averaged outputs: the filter's noise is drawn from key"
        )
    error0 = None
    if observer.honest:
        if key is None:
            raise ValueError(
                "key=None is invalid with initial_state='prior': the true initial state is "
                "drawn from the prior, give a PRNG key (jax.random.key(seed))"
            )
        dtype = scenario.sensors.positions.dtype
        error0 = prior_draw(scenario, prior_factor(jnp.asarray(observer.prior, dtype)), key)
    return observer.gain, key, observer.prior, error0


def simulate_observed(scenario: Scenario, key=None, brownian=None) -> FilterRun:
    """`simulate` of a scenario whose observer is `AveragedOutputs`: `simulate_filter` with
    its gain and prior (an honest prior draws the initial error from `key`)."""
    gain, key, prior, error0 = _observed_arguments(scenario, key, brownian)
    return simulate_filter(scenario, gain, key, prior=prior, initial_error=error0)


def lower_simulate_observed(scenario: Scenario, key=None, brownian=None):
    """`simulate.lower` for averaged outputs (see `simulate_observed`)."""
    gain, key, prior, error0 = _observed_arguments(scenario, key, brownian)
    check_filter(scenario, gain, prior)
    steps = _run_steps(scenario, key)
    return _simulate_filter_jit.lower(scenario, gain, key, prior, error0, steps)


def _observed_error_arguments(scenario: Scenario, initial_covariance):
    if initial_covariance is not None:
        raise ValueError(
            "initial_covariance is invalid with averaged outputs: their prior is "
            "scenario.observer.prior"
        )
    return scenario.observer.gain, scenario.observer.prior


def expected_error_observed(scenario: Scenario, initial_covariance=None, throw=True):
    """`expected_error` of a scenario whose observer is `AveragedOutputs`: `filter_error`
    with its gain and prior."""
    gain, prior = _observed_error_arguments(scenario, initial_covariance)
    return filter_error(scenario, gain, prior=prior, throw=throw)


def lower_expected_error_observed(scenario: Scenario, initial_covariance=None, throw=True):
    """`expected_error.lower` for averaged outputs."""
    gain, prior = _observed_error_arguments(scenario, initial_covariance)
    check_filter(scenario, gain, prior)
    check_predictable(scenario)
    return _filter_error_jit.lower(scenario, gain, prior, throw, filter_steps(scenario))


def squared_exponential_prior(
    mesh: Mesh, variance: float = 0.01, length_scale: float = 0.1
) -> Float[Array, "n n"]:
    """`Sigma_0` of a Gaussian field with covariance `variance exp(-|xi - xi'|^2 / (2 l^2))`,
    restricted to the Galerkin basis by its nodal values (the interpolant of the field):
    `Sigma_0[i, j] = k(xi_i, xi_j)` at the interior nodes.

    Arguments:
        mesh: the mesh the prior lives on (the scenario's, or a design model's).
        variance: the field's pointwise variance, `> 0` (default 1e-2).
        length_scale: the correlation length `l`, in units of length, `> 0` (default
            0.1).

    Returns:
        `Sigma_0`, shape `(n, n)` with `n = mesh.n_unknowns`, symmetric positive
        semi-definite: the `prior` of `AveragedOutputs` or `filter_error`.

    Raises:
        ValueError: if `variance` or `length_scale` is not a finite value `> 0`.

    Examples:
        >>> import jaxsense as js
        >>> prior = js.squared_exponential_prior(js.Mesh(8))
        >>> prior.shape, float(prior[0, 0])
        ((7, 7), 0.01)
        >>> js.squared_exponential_prior(js.Mesh(8), variance=-1.0)
        Traceback (most recent call last):
        ...
        ValueError: variance=-1.0 is invalid: need a finite value > 0
    """
    for name, value in (("variance", variance), ("length_scale", length_scale)):
        if not isinstance(value, int | float | np.floating) or not (
            np.isfinite(value) and value > 0
        ):
            raise ValueError(f"{name}={value!r} is invalid: need a finite value > 0")
    nodes = mesh.nodes()
    gap = nodes[:, None] - nodes[None, :]
    return variance * jnp.exp(-0.5 * (gap / length_scale) ** 2)


def prior_factor(prior: Array) -> Array:
    """A Cholesky factor of `Sigma_0`; the jitter keeps a merely semidefinite prior (a smooth
    squared-exponential field is numerically singular) factorisable."""
    n = prior.shape[0]
    return jnp.linalg.cholesky(prior + 1e-12 * jnp.trace(prior) / n * jnp.eye(n, dtype=prior.dtype))
