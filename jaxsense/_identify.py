"""Learning the process from recorded data: maximum likelihood through the sampled-data filter.

`identify(scenario, data, parameters)` maximises the Kalman filter's innovation
log-likelihood `log p(y | theta)` (`jaxsense.log_likelihood`, the exact likelihood of the
sampled linear-Gaussian model) over the chosen parameters `theta`, the others held at the
scenario's values:

- `diffusion` (`a1 > 0`), `advection` (`a2`), `decay` (`a3`): the `Process` coefficients;
- `process_intensity` (`q > 0`), `measurement_intensity` (`r > 0`): the `Noise` fields;
- `prior_variance`, `prior_length_scale` (`> 0`): the filter's prior
  `Sigma_0 = squared_exponential_prior(mesh, variance, length_scale)`, rebuilt from them
  (choosing either replaces the scenario's prior matrix by that family).

Positivity is by reparametrisation: the optimiser works in `u = log theta` for the
positive parameters and `u = theta` for `a2` and `a3` (both signs are physical: transport
either way, growth or decay). The descent is optax's L-BFGS direction with a backtracking
(Armijo) search, as in `jaxsense._descent` but counting a non-finite trial value as no
decrease (every trial point one call of one compiled value-and-gradient program), finished
by Newton steps on the Hessian; `converged` says
that the Hessian is positive definite and the Newton decrement `g^T H^-1 g` (twice the
log-likelihood still to gain, to second order) is below `tolerance`.

The Hessian `H` of the negative log-likelihood in `u` is central differences of the exact
gradient (the same compiled program: `2 p` calls; its error is `O(h^2)` in the step
`h = 1e-4`). Its inverse is the Laplace (asymptotic) covariance of `u`; the standard errors
of `theta` follow by the delta method, `se(theta) = |d theta / d u| se(u)`, and the 95 %
intervals are `u +- 1.96 se(u)` mapped back (so a positive parameter's interval stays
positive). A parameter is reported identifiable when `H` is positive definite and its
standard error is below its own size: `se(u) < 1` for a log-parameter (the data pin it
within a factor `e`), `se(theta) < scale` for `a2` and `a3`, whose size is not their
estimate (a noisy estimate far from 0 would look learnt) but a stated scale: the library's
default value (`LIBRARY["advection"]`, `LIBRARY["decay"]`) unless `scales=` says
otherwise. The eigenvalues of `H` and its
flattest direction say which combination the data do not see.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Bool, Float

from ._defaults import LIBRARY
from ._estimate import check_estimate, likelihood_inputs, sampled_log_likelihood
from ._problem import Scenario
from .data import SensorData
from .plane._sampled import check_identify_names, with_prior

# name -> the optimiser's unknown: "log" (u = log theta, theta > 0) or "identity" (u = theta)
PARAMETERS = {
    "diffusion": "log",
    "advection": "identity",
    "decay": "identity",
    "process_intensity": "log",
    "measurement_intensity": "log",
    "prior_variance": "log",
    "prior_length_scale": "log",
}
PRIOR_PARAMETERS = ("prior_variance", "prior_length_scale")
PRIOR_START = {"prior_variance": 0.01, "prior_length_scale": 0.1}  # squared_exponential_prior's
_Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile
_HESSIAN_STEP = 1e-4  # central differences of the gradient, in u
_NEWTON_STEPS = 20
_FIRST_MOVE = 0.1  # L-BFGS's first step: its largest component, in u
_LBFGS_GRADIENT = 1e-3  # L-BFGS hands over to Newton's steps below this gradient, in u
_ARMIJO = 1e-4  # sufficient decrease
_BACKTRACKS = 30  # halvings before a line search gives up
IDENTIFIABLE_BELOW = 1.0  # relative standard error under which a parameter is learnt


class _Objective(eqx.Module):
    """`-log p(y | theta(u))`: the scenario and the data are leaves, so every data set of
    one shape (the replications) and every start share one compiled program."""

    scenario: Scenario
    inputs: tuple
    fixed_prior: Float[Array, " 2"]  # (variance, length scale) where the prior is rebuilt
    names: tuple = eqx.field(static=True)

    def natural(self, u):
        return jnp.stack([
            jnp.exp(u[j]) if PARAMETERS[name] == "log" else u[j]
            for j, name in enumerate(self.names)
        ])  # fmt: skip

    def scenario_at(self, u) -> Scenario:
        theta = self.natural(u)
        value = dict(zip(self.names, theta, strict=True))
        sc = self.scenario
        for name, where in (
            ("diffusion", lambda s: s.process.diffusion),
            ("advection", lambda s: s.process.advection),
            ("decay", lambda s: s.process.decay),
            ("process_intensity", lambda s: s.noise.process_intensity),
            ("measurement_intensity", lambda s: s.noise.measurement_intensity),
        ):
            if name in value:
                sc = eqx.tree_at(where, sc, value[name])
        if any(name in value for name in PRIOR_PARAMETERS):
            variance = value.get("prior_variance", self.fixed_prior[0])
            length = value.get("prior_length_scale", self.fixed_prior[1])
            if sc.dimension == 2:  # the plane's prior: p0 on the modes, its spectrum's length
                return with_prior(sc, variance, length)
            nodes = sc.mesh.nodes()
            gap = nodes[:, None] - nodes[None, :]
            prior = variance * jnp.exp(-0.5 * (gap / length) ** 2)
            sc = eqx.tree_at(lambda s: s.observer.prior, sc, prior, is_leaf=lambda x: x is None)
        return sc

    def __call__(self, u):
        return -sampled_log_likelihood(self.scenario_at(u), *self.inputs)


@eqx.filter_jit
def _value_and_grad(cost, u):
    return jax.value_and_grad(cost)(u)


class Identification(eqx.Module):
    """The parameters learnt from recorded data (`jaxsense.identify`), in the order asked.

    Attributes:
        names: the parameters' names (static).
        estimates: the maximum-likelihood estimates `theta_hat`, shape `(p,)`.
        standard_errors: Laplace standard errors `se(theta)` (inverse Hessian, delta
            method), `inf` where the Hessian is not positive definite.
        lower, upper: the 95 % intervals, `u_hat +- 1.96 se(u)` mapped back to `theta`.
        start: the starting values.
        identifiable: per parameter, whether the data pin it within its own size (module
            docstring).
        relative_standard_errors: `se(u)` for a log-parameter, `se(theta) / scale`
            otherwise: the quantity `identifiable` compares with 1.
        hessian: the Hessian of `-log p` in the unconstrained `u`, shape `(p, p)`.
        hessian_eigenvalues: its eigenvalues, ascending.
        flattest_direction: the eigenvector of the smallest eigenvalue (in `u`).
        log_likelihood: `log p(y | theta_hat)`.
        start_log_likelihood: `log p(y | start)`.
        newton_decrement: `g^T H^-1 g` at the end (`inf` if `H` is not positive definite).
        converged: `H` positive definite and the decrement below the tolerance.
        iterations: L-BFGS iterations plus Newton steps taken.
        evaluations: calls of the value-and-gradient program (the Hessian's included).

    Examples:
        >>> import jax
        >>> import jaxsense as js
        >>> truth = js.Scenario(js.Sensors([0.3, 0.7]), mesh=js.Mesh(8), t_final=1.0,
        ...                     noise=js.Noise(1e-3, 1e-3), observer=js.AveragedOutputs())
        >>> data, _ = js.draw_data(truth, jax.random.key(0), 0.05)
        >>> fit = js.identify(truth, data, ("advection", "measurement_intensity"))
        >>> fit.names, bool(fit.converged), fit.hessian.shape
        (('advection', 'measurement_intensity'), True, (2, 2))
        >>> sorted(fit.to_json()["parameters"]["measurement_intensity"])[:3]
        ['estimate', 'identifiable', 'lower']
    """

    estimates: Float[Array, " p"]
    standard_errors: Float[Array, " p"]
    lower: Float[Array, " p"]
    upper: Float[Array, " p"]
    start: Float[Array, " p"]
    identifiable: Bool[Array, " p"]
    relative_standard_errors: Float[Array, " p"]
    hessian: Float[Array, "p p"]
    hessian_eigenvalues: Float[Array, " p"]
    flattest_direction: Float[Array, " p"]
    log_likelihood: Float[Array, ""]
    start_log_likelihood: Float[Array, ""]
    newton_decrement: Float[Array, ""]
    converged: Bool[Array, ""]
    iterations: int = eqx.field(static=True)
    evaluations: int = eqx.field(static=True)
    names: tuple = eqx.field(static=True, default=())

    @property
    def condition_number(self) -> float:
        """`lambda_max / lambda_min` of the Hessian (`inf` if not positive definite)."""
        low, high = float(self.hessian_eigenvalues[0]), float(self.hessian_eigenvalues[-1])
        return high / low if low > 0 else math.inf

    def to_json(self) -> dict:
        """JSON-ready: per parameter its estimate, standard error, interval, start and
        identifiability (`null` for a non-finite value), then the fit's summary."""

        def number(x):
            x = float(x)
            return x if math.isfinite(x) else None

        parameters = {
            name: {
                "estimate": number(self.estimates[j]),
                "standard_error": number(self.standard_errors[j]),
                "lower": number(self.lower[j]),
                "upper": number(self.upper[j]),
                "start": number(self.start[j]),
                "transform": PARAMETERS[name],
                "relative_standard_error": number(self.relative_standard_errors[j]),
                "identifiable": bool(self.identifiable[j]),
            }
            for j, name in enumerate(self.names)
        }
        return {
            "parameters": parameters,
            "log_likelihood": number(self.log_likelihood),
            "start_log_likelihood": number(self.start_log_likelihood),
            "converged": bool(self.converged),
            "newton_decrement": number(self.newton_decrement),
            "iterations": self.iterations,
            "evaluations": self.evaluations,
            "hessian_eigenvalues": [number(v) for v in self.hessian_eigenvalues],
            "condition_number": number(self.condition_number),
            "flattest_direction": {
                name: number(v) for name, v in zip(self.names, self.flattest_direction, strict=True)
            },
            "confidence": 0.95,
        }


def check_parameters(parameters) -> tuple[str, ...]:
    """The parameter names as a tuple, or a `ValueError` naming the bad one."""
    if isinstance(parameters, str):
        parameters = (parameters,)
    names = tuple(parameters)
    if not names:
        raise ValueError(f"parameters=() is invalid: choose at least one of {tuple(PARAMETERS)}")
    for name in names:
        if name not in PARAMETERS:
            raise ValueError(f"parameter {name!r} is invalid: choose from {', '.join(PARAMETERS)}")
    if len(set(names)) != len(names):
        raise ValueError(f"parameters={names} is invalid: a parameter is named twice")
    return names


def _start_values(scenario: Scenario, names, start: dict) -> dict:
    values = {}
    for name in set(names) | set(PRIOR_PARAMETERS):
        if name in start:
            values[name] = start[name]
        elif name in PRIOR_PARAMETERS:
            values[name] = PRIOR_START[name]
        elif name in ("process_intensity", "measurement_intensity"):
            values[name] = getattr(scenario.noise, name)
        else:
            values[name] = getattr(scenario.process, name)
    for name in names:
        value = values[name]
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"start[{name!r}]={value!r} is invalid: need a number") from None
        if not math.isfinite(value) or (PARAMETERS[name] == "log" and not value > 0):
            need = "> 0" if PARAMETERS[name] == "log" else "finite"
            raise ValueError(
                f"the starting value of {name}={value!r} is invalid: need a finite value "
                f"{need}" + (" (its logarithm is the optimiser's unknown)" if need == "> 0" else "")
            )
        values[name] = value
    return values


_LBFGS = optax.scale_by_lbfgs(memory_size=10)


@eqx.filter_jit
def _lbfgs_direction(grad, state, u):
    return _LBFGS.update(grad, state, u)


def _lbfgs(cost, u, max_iterations):
    """optax's L-BFGS direction with a backtracking (Armijo) search in which a non-finite
    trial value (a sampled model that overflowed far from the data) counts as no
    decrease; until the gradient's largest component is below `_LBFGS_GRADIENT` (the
    Newton steps finish). Returns `(u, value, grad, first value, iterations, evaluations)`."""
    value, grad = _value_and_grad(cost, u)
    first = value
    if not np.isfinite(float(value)):
        raise RuntimeError(
            "the log-likelihood is non-finite at the starting values: give a start "
            "(`start=`) where the sampled model and its filter are finite"
        )
    state, fresh, evaluations, iterations = _LBFGS.init(u), True, 1, 0
    for _ in range(max_iterations):
        if float(jnp.max(jnp.abs(grad))) <= _LBFGS_GRADIENT:
            break
        direction, state = _lbfgs_direction(grad, state, u)
        if not float(direction @ grad) > 0:  # not a descent direction: steepest descent
            direction, state, fresh = grad, _LBFGS.init(u), True
        step = _FIRST_MOVE / float(jnp.max(jnp.abs(direction))) if fresh else 1.0
        for _ in range(_BACKTRACKS):
            trial = u - step * direction
            new_value, new_grad = _value_and_grad(cost, trial)
            evaluations += 1
            decrease = _ARMIJO * step * float(direction @ grad)
            if np.isfinite(float(new_value)) and float(new_value) <= float(value) - decrease:
                break
            step /= 2
        else:  # no decrease along the direction: stop here, the Newton steps judge
            break
        fresh = not float((trial - u) @ (new_grad - grad)) > 0
        if fresh:  # a pair that would make the direction ascend: forget the memory
            state = _LBFGS.init(trial)
        u, value, grad = trial, new_value, new_grad
        iterations += 1
    return u, value, grad, first, iterations, evaluations


def _hessian(cost, u):
    """Central differences of the exact gradient, symmetrised; `2 p` gradient calls."""
    p = u.shape[0]
    columns = []
    for j in range(p):
        e = jnp.zeros(p, u.dtype).at[j].set(_HESSIAN_STEP)
        plus, minus = _value_and_grad(cost, u + e)[1], _value_and_grad(cost, u - e)[1]
        columns.append((plus - minus) / (2 * _HESSIAN_STEP))
    h = np.asarray(jnp.stack(columns, axis=1))
    return 0.5 * (h + h.T), 2 * p


def identify(
    scenario: Scenario,
    data: SensorData,
    parameters: tuple[str, ...] | str = ("advection",),
    *,
    start: dict | None = None,
    scales: dict | None = None,
    max_iterations: int = 200,
    tolerance: float = 1e-9,
) -> Identification:
    """The maximum-likelihood estimates of `parameters` from recorded data, with Laplace
    standard errors, 95 % intervals and an identifiability report.

    Maximises `log_likelihood(scenario(theta), data)` (the sampled-data filter of the
    scenario's observer: with the Kalman gain, the exact likelihood of the sampled model)
    over `theta`, in `u = log theta` for positive parameters and `u = theta` for
    `advection` and `decay` (see the module docstring of `jaxsense._identify`). The other
    parameters stay at the scenario's values. The objective is compiled once per scenario
    structure and data shape: calls on new data of the same shape reuse it.

    Arguments:
        scenario: as for `estimate` (a line or plane `Scenario`, `AveragedOutputs`, noise
            with `r > 0`); its values are the starting point and the fixed parameters. In
            the plane (the block filter of `estimate`) the parameters are `diffusion`,
            `decay`, the intensities and the prior's (`prior_variance` its `p0`,
            `prior_length_scale` the one length scale `ℓ` of the process noise's and the
            prior's spectrum).
        data: the checked `SensorData`.
        parameters: names from `diffusion`, `advection`, `decay`, `process_intensity`,
            `measurement_intensity`, `prior_variance`, `prior_length_scale` (choosing a
            prior parameter replaces the scenario's prior by
            `squared_exponential_prior(mesh, variance, length_scale)`).
        start: starting values by name, overriding the scenario's (the prior's default
            to `variance=0.01`, `length_scale=0.1`; a prior parameter not chosen stays at
            its start).
        scales: the sizes against which the standard errors of `advection` and `decay`
            are judged identifiable (default `LIBRARY["advection"]` = 0.15,
            `LIBRARY["decay"]` = 3e-3: the paper's values), each `> 0`.
        max_iterations: L-BFGS iterations at most (`>= 1`); Newton steps follow.
        tolerance: the Newton decrement `g^T H^-1 g` below which the fit has converged.

    Returns:
        (Identification): estimates, standard errors, intervals, `identifiable`, the
            Hessian and its eigenvalues, the log-likelihood, `converged`, iterations.

    Raises:
        ValueError: if a parameter name is unknown or repeated, a starting value is not
            finite (or not `> 0` for a positive parameter), a scale is not `> 0`, or as
            `estimate`.
        RuntimeError: if the log-likelihood becomes non-finite during the descent.

    Examples:
        >>> import jax
        >>> import jaxsense as js
        >>> truth = js.Scenario(js.Sensors([0.3, 0.7]), mesh=js.Mesh(8), t_final=1.0,
        ...                     noise=js.Noise(1e-3, 1e-3), observer=js.AveragedOutputs())
        >>> data, _ = js.draw_data(truth, jax.random.key(0), 0.05)
        >>> fit = js.identify(truth, data, ("advection", "measurement_intensity"),
        ...                   start={"advection": 0.05, "measurement_intensity": 3e-3})
        >>> bool(fit.converged), fit.estimates.shape, bool(fit.lower[0] < fit.upper[0])
        (True, (2,), True)
        >>> js.identify(truth, data, ("wind",))
        Traceback (most recent call last):
        ...
        ValueError: parameter 'wind' is invalid: choose from diffusion, advection, ...
    """
    names = check_parameters(parameters)
    if scenario.dimension == 2:
        check_identify_names(names)
    start = {} if start is None else dict(start)
    for name in start:
        check_parameters((name,))
    if not isinstance(max_iterations, int) or max_iterations < 1:
        raise ValueError(f"max_iterations={max_iterations!r} is invalid: need an integer >= 1")
    if not (isinstance(tolerance, int | float) and math.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance={tolerance!r} is invalid: need a finite value > 0")
    scale = {name: abs(LIBRARY[name]) for name in ("advection", "decay")}
    for name, value in ({} if scales is None else dict(scales)).items():
        if name not in scale:
            raise ValueError(f"scales[{name!r}] is invalid: scales are for advection and decay")
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ValueError(f"scales[{name!r}]={value!r} is invalid: need a finite value > 0")
        scale[name] = float(value)
    check_estimate(scenario, data)
    values = _start_values(scenario, names, start)
    dtype = scenario.sensors.positions.dtype
    theta0 = np.array([values[name] for name in names], float)
    logs = np.array([PARAMETERS[name] == "log" for name in names])
    u0 = jnp.asarray(np.where(logs, np.log(np.where(logs, theta0, 1.0)), theta0), dtype)
    fixed = jnp.asarray([values[name] for name in PRIOR_PARAMETERS], dtype)
    cost = _Objective(scenario, likelihood_inputs(scenario, data), fixed, names)

    u, value, grad, value0, iterations, evaluations = _lbfgs(cost, u0, max_iterations)
    decrement, positive = math.inf, False
    for newton_step in range(_NEWTON_STEPS + 1):
        # the Hessian is always the final iterate's: the loop ends right after computing it
        hessian, calls = _hessian(cost, u)
        evaluations += calls
        eigenvalues = np.linalg.eigvalsh(hessian)
        positive = bool(eigenvalues[0] > 0)
        if not positive:  # no Newton step and no decrement: not converged
            decrement = math.inf
            break
        newton = np.linalg.solve(hessian, np.asarray(grad))
        decrement = float(np.asarray(grad) @ newton)
        if decrement <= tolerance or newton_step == _NEWTON_STEPS:
            break
        step = 1.0
        for _ in range(30):  # backtrack until the likelihood does not fall
            trial = u - step * jnp.asarray(newton, dtype)
            new_value, new_grad = _value_and_grad(cost, trial)
            evaluations += 1
            if np.isfinite(float(new_value)) and float(new_value) <= float(value):
                break
            step /= 2
        else:
            break
        u, value, grad = trial, new_value, new_grad
        iterations += 1
    sizes = np.array([scale.get(name, 1.0) for name in names])
    converged = positive and decrement <= tolerance
    return _result(cost, names, logs, sizes, theta0, u, value, value0, hessian, decrement,
                   positive, converged, iterations, evaluations)  # fmt: skip


def _result(cost, names, logs, sizes, theta0, u, value, value0, hessian, decrement, positive,
            converged, iterations, evaluations) -> Identification:  # fmt: skip
    u = np.asarray(u)
    theta = np.asarray(cost.natural(jnp.asarray(u)))
    eigenvalues, vectors = np.linalg.eigh(hessian)
    if positive:
        se_u = np.sqrt(np.diag(np.linalg.inv(hessian)))
    else:
        se_u = np.full(len(names), np.inf)
    jacobian = np.where(logs, theta, 1.0)  # d theta / d u
    se = np.abs(jacobian) * se_u
    low, high = u - _Z95 * se_u, u + _Z95 * se_u
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        lower = np.where(logs, np.exp(low), low)
        upper = np.where(logs, np.exp(high), high)
        relative = np.where(logs, se_u, se / sizes)
    relative = np.where(np.isnan(relative), np.inf, relative)
    return Identification(
        estimates=jnp.asarray(theta),
        standard_errors=jnp.asarray(se),
        lower=jnp.asarray(lower),
        upper=jnp.asarray(upper),
        start=jnp.asarray(theta0),
        identifiable=jnp.asarray(positive & (relative < IDENTIFIABLE_BELOW)),
        relative_standard_errors=jnp.asarray(relative),
        hessian=jnp.asarray(hessian),
        hessian_eigenvalues=jnp.asarray(eigenvalues),
        flattest_direction=jnp.asarray(vectors[:, 0]),
        log_likelihood=-jnp.asarray(value),
        start_log_likelihood=-jnp.asarray(value0),
        newton_decrement=jnp.asarray(decrement),
        converged=jnp.asarray(bool(converged)),
        iterations=int(iterations),
        evaluations=int(evaluations),
        names=names,
    )
