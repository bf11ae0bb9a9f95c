"""Learning the process from recorded data: maximum likelihood through the sampled-data filter.

`identify(scenario, data, parameters)` maximises the Kalman filter's innovation
log-likelihood `log p(y | theta)` (`jaxsense.log_likelihood`, the exact likelihood of the
sampled linear-Gaussian model) over the chosen parameters `theta`, the others held at the
scenario's values:

- `diffusion` (`a1 > 0`), `advection` (`a2`), `decay` (`a3`): the `Process` coefficients;
- `process_intensity` (`q > 0`), `measurement_intensity` (`r > 0`): the `Noise` fields;
- `wind_x`, `wind_y` (in the plane): the components `(vx, vy)` of a `ConstantWind`, the
  plane's `a2`;
- `prior_variance`, `prior_length_scale` (`> 0`): the filter's prior
  `Sigma_0 = squared_exponential_prior(mesh, variance, length_scale)`, rebuilt from them
  (choosing either replaces the scenario's prior matrix by that family).

Positivity is by reparametrisation: the optimiser works in `u = log theta` for the
positive parameters and `u = theta` for `a2` (the plane's wind components too) and `a3`
(both signs are physical: transport either way, growth or decay). The descent is optax's
L-BFGS direction with a backtracking (Armijo) search, as in `jaxsense._descent` but
counting a non-finite trial value as no decrease (every trial point one call of one
compiled value-and-gradient program), finished by Newton steps on the Hessian; `converged`
says that the Hessian is positive definite and the Newton decrement `g^T H^-1 g` (twice the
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

A coefficient that the scenario's process holds as a `PiecewiseLinear(values)` (a profile
on `k` equally spaced knots) is learnt as its `k` knot values: each knot value is one more
unknown, with the coefficient's transform (`log` for every knot of `a1`, so the profile
stays positive, the identity for `a2` and `a3`), and gets its own standard error, interval
and identifiability flag; the unknowns are named `advection[0]`, ..., `advection[k-1]`
(`Identification.names`, `knots` their positions). A coefficient given as a plain function
of position cannot be learnt (it has no values to learn): give its profile instead.

Where the log-likelihood is not near quadratic (a weakly identified unknown) the Laplace
interval is too short; `profile_likelihood=` asks for the 95 % profile-likelihood interval
of chosen unknowns instead: the values `v` of `u_j` where the deviance
`2 (min over the others of cost(u) with u_j = v - cost at the fit)` stays below
chi-square(1)'s 95 % quantile, 3.84. Each end is a root of the signed root
`sqrt(deviance) - 1.96` (regula falsi, from the Laplace end, doubling until bracketed),
the others re-optimised by Newton steps at every trial value. As a set of values of `u_j`
mapped back it does not depend on the transform.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Bool, Float

from ._defaults import IDENTIFY, LIBRARY, PLANE
from ._estimate import check_estimate, likelihood_inputs, sampled_log_likelihood
from ._problem import PiecewiseLinear, Scenario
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
    "wind_x": "identity",  # the plane's ConstantWind (vx, vy): its a2
    "wind_y": "identity",
}
WIND_PARAMETERS = {"wind_x": "vx", "wind_y": "vy"}
PRIOR_PARAMETERS = ("prior_variance", "prior_length_scale")
COEFFICIENTS = ("diffusion", "advection", "decay")  # the ones that may be a profile
PRIOR_START = {"prior_variance": 0.01, "prior_length_scale": 0.1}  # squared_exponential_prior's
_Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile
_HESSIAN_STEP = 1e-4  # central differences of the gradient, in u
_NEWTON_STEPS = 20
_FIRST_MOVE = 0.1  # L-BFGS's first step: its largest component, in u
_LBFGS_GRADIENT = 1e-3  # L-BFGS hands over to Newton's steps below this gradient, in u
_ARMIJO = 1e-4  # sufficient decrease
_BACKTRACKS = 30  # halvings before a line search gives up
IDENTIFIABLE_BELOW = 1.0  # relative standard error under which a parameter is learnt
_CHI2_95 = _Z95**2  # chi-square(1)'s 95 % quantile: the profile likelihood's threshold
_PROFILE_DOUBLINGS = 6  # doublings of the search beyond the Laplace end before an end is open
_PROFILE_TOLERANCE = 1e-4  # on the signed root sqrt(deviance) at an end (1.96 there)
_PROFILE_ROOT_STEPS = 30  # regula falsi steps at most per end


class _Objective(eqx.Module):
    """`-log p(y | theta(u))`: the scenario and the data are leaves, so every data set of
    one shape (the replications) and every start share one compiled program."""

    scenario: Scenario
    inputs: tuple
    fixed_prior: Float[Array, " 2"]  # (variance, length scale) where the prior is rebuilt
    names: tuple = eqx.field(static=True)
    # per name, the knot count of a profile (its values are unknowns), None for a scalar
    counts: tuple | None = eqx.field(static=True, default=None)

    def blocks(self):
        """`(name, its first unknown, its knot count or None)` per parameter."""
        counts = (None,) * len(self.names) if self.counts is None else self.counts
        first = 0
        for name, count in zip(self.names, counts, strict=True):
            yield name, first, count
            first += 1 if count is None else count

    def natural(self, u):
        kinds = [PARAMETERS[name] for name, _, count in self.blocks() for _ in range(count or 1)]
        return jnp.stack([jnp.exp(u[j]) if kind == "log" else u[j]
                          for j, kind in enumerate(kinds)])  # fmt: skip

    def scenario_at(self, u) -> Scenario:
        theta = self.natural(u)
        sc = self.scenario
        value = {}
        for name, first, count in self.blocks():
            if count is None:
                value[name] = theta[first]
            else:  # a profile: its knot values
                knots = theta[first : first + count]
                sc = eqx.tree_at(lambda s, n=name: getattr(s.process, n).values, sc, knots)
        for name, where in (
            ("diffusion", lambda s: s.process.diffusion),
            ("advection", lambda s: s.process.advection),
            ("decay", lambda s: s.process.decay),
            ("process_intensity", lambda s: s.noise.process_intensity),
            ("measurement_intensity", lambda s: s.noise.measurement_intensity),
            ("wind_x", lambda s: s.process.wind.vx),
            ("wind_y", lambda s: s.process.wind.vy),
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

    Every array has one entry per unknown: one per scalar parameter, one per knot of a
    profile (a coefficient the scenario holds as a `PiecewiseLinear`).

    Attributes:
        names: the unknowns' names (static): the parameter's name for a scalar,
            `name[i]` for the `i`-th knot of a profile.
        knots: per unknown, the knot's position for a profile, `None` for a scalar
            (static).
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
        evaluations: calls of the value-and-gradient program (the Hessian's and the
            profile likelihood's included).
        profile_likelihood_lower, profile_likelihood_upper: the 95 % profile-likelihood
            intervals of the unknowns `identify(..., profile_likelihood=...)` asked for
            (`nan` for the others; an end the likelihood never falls to is open: `-inf`
            or `inf`, `0` for the lower end of a positive parameter; `None` when none was
            asked for).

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
        ['estimate', 'identifiable', 'knot']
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
    knots: tuple = eqx.field(static=True, default=())
    profile_likelihood_lower: Float[Array, " p"] | None = None
    profile_likelihood_upper: Float[Array, " p"] | None = None

    def parameter(self, j: int) -> str:
        """The parameter the `j`-th unknown belongs to (`advection` for `advection[2]`)."""
        return self.names[j].split("[")[0]

    def profile(self, name: str) -> dict:
        """The learnt profile of the coefficient `name`, gathered over its knots.

        Arguments:
            name: a coefficient learnt as a profile (`diffusion`, `advection`, `decay`).

        Returns:
            A dict of NumPy arrays over the knots: `knots` (positions), `estimate`,
                `standard_error`, `lower`, `upper`, `identifiable`.

        Raises:
            ValueError: if `name` was not learnt as a profile.
        """
        knots = self.knots or (None,) * len(self.names)
        rows = [j for j, k in enumerate(knots) if k is not None and self.parameter(j) == name]
        if not rows:
            learnt = sorted({self.parameter(j) for j, k in enumerate(knots) if k is not None})
            raise ValueError(f"profile {name!r} is invalid: the profiles learnt are {learnt}")
        return {
            "knots": np.array([knots[j] for j in rows]),
            "estimate": np.asarray(self.estimates)[rows],
            "standard_error": np.asarray(self.standard_errors)[rows],
            "lower": np.asarray(self.lower)[rows],
            "upper": np.asarray(self.upper)[rows],
            "identifiable": np.asarray(self.identifiable)[rows],
        }

    @property
    def condition_number(self) -> float:
        """`lambda_max / lambda_min` of the Hessian (`inf` if not positive definite)."""
        low, high = float(self.hessian_eigenvalues[0]), float(self.hessian_eigenvalues[-1])
        return high / low if low > 0 else math.inf

    def to_json(self) -> dict:
        """JSON-ready: per unknown (a scalar parameter, or one knot of a profile) its
        estimate, standard error, interval, start, identifiability, `parameter` and `knot`
        (the knot's position, `null` for a scalar; `null` for any non-finite value), for
        the unknowns profiled `profile_likelihood_lower` and `_upper` (`null` for an open
        end, `0` for the open lower end of a positive parameter), then the fit's summary."""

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
                "transform": PARAMETERS[self.parameter(j)],
                "relative_standard_error": number(self.relative_standard_errors[j]),
                "identifiable": bool(self.identifiable[j]),
                "parameter": self.parameter(j),
                "knot": None if not self.knots or self.knots[j] is None else self.knots[j],
            }
            for j, name in enumerate(self.names)
        }
        if self.profile_likelihood_lower is not None:  # only the unknowns profiled
            for j, name in enumerate(self.names):
                if not np.isnan(float(self.profile_likelihood_lower[j])):
                    parameters[name]["profile_likelihood_lower"] = number(
                        self.profile_likelihood_lower[j]
                    )
                    parameters[name]["profile_likelihood_upper"] = number(
                        self.profile_likelihood_upper[j]
                    )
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


def profile_counts(scenario: Scenario, names) -> tuple:
    """Per parameter, the knot count of the profile the scenario's process holds for it
    (a `PiecewiseLinear` coefficient: its values are learnt), `None` for a scalar; a
    `ValueError` for a coefficient that is a plain function (nothing to learn)."""
    counts = []
    for name in names:
        value = getattr(scenario.process, name) if name in COEFFICIENTS else None
        if isinstance(value, PiecewiseLinear):
            counts.append(int(jnp.shape(value.values)[0]))
        elif callable(value):
            raise ValueError(
                f"parameter {name!r} is invalid for this scenario: its process holds {name} "
                f"as a function ({value!r}), which has no values to learn; give a scalar, or "
                f"PiecewiseLinear(values) to learn its profile's knot values"
            )
        else:
            counts.append(None)
    return tuple(counts)


def _start_values(scenario: Scenario, names, counts, start: dict) -> dict:
    """Per name its starting value: a float, or for a profile an array of its knot values
    (a scalar `start` is every knot's)."""
    values = {}
    for name in set(names) | set(PRIOR_PARAMETERS):
        if name in start:
            values[name] = start[name]
        elif name in PRIOR_PARAMETERS:
            values[name] = PRIOR_START[name]
        elif name in ("process_intensity", "measurement_intensity"):
            values[name] = getattr(scenario.noise, name)
        elif name in WIND_PARAMETERS:
            values[name] = getattr(scenario.process.wind, WIND_PARAMETERS[name])
        else:
            value = getattr(scenario.process, name)
            values[name] = value.values if isinstance(value, PiecewiseLinear) else value
    for name, count in zip(names, counts, strict=True):
        value = values[name]
        try:
            array = np.asarray(value, float)
        except (TypeError, ValueError):
            raise ValueError(f"start[{name!r}]={value!r} is invalid: need a number") from None
        if count is None and array.ndim != 0:
            raise ValueError(f"start[{name!r}]={value!r} is invalid: need a number")
        if count is not None:
            if array.ndim == 0:
                array = np.full(count, float(array))
            if array.shape != (count,):
                raise ValueError(
                    f"start[{name!r}]={value!r} is invalid: need a number or {count} knot "
                    f"values (the scenario's profile of {name} has {count} knots)"
                )
        if not np.all(np.isfinite(array)) or (PARAMETERS[name] == "log" and not np.all(array > 0)):
            need = "> 0" if PARAMETERS[name] == "log" else "finite"
            shown = array.tolist() if array.ndim else float(array)
            raise ValueError(
                f"the starting value of {name}={shown!r} is invalid: need a finite value "
                f"{need}" + (" (its logarithm is the optimiser's unknown)" if need == "> 0" else "")
            )
        values[name] = float(array) if count is None else array
    return values


def _unknowns(scenario: Scenario, names, counts) -> tuple[tuple, tuple]:
    """The unknowns' names (`name`, or `name[i]` per knot) and knot positions."""
    labels, knots = [], []
    for name, count in zip(names, counts, strict=True):
        if count is None:
            labels.append(name)
            knots.append(None)
        else:
            at = np.asarray(getattr(scenario.process, name).knots())
            labels += [f"{name}[{i}]" for i in range(count)]
            knots += [float(x) for x in at]
    return tuple(labels), tuple(knots)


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


def _backtrack(cost, u, value, move):
    """The step `u - t move` with the largest `t = 1, 1/2, 1/4, ...` (at most `_BACKTRACKS`
    halvings) at which the value is finite and does not rise: `(trial, value, grad,
    calls)`, with `trial = None` where no such step was found."""
    step = 1.0
    for calls in range(1, _BACKTRACKS + 1):
        trial = u - step * move
        new_value, new_grad = _value_and_grad(cost, trial)
        if np.isfinite(float(new_value)) and float(new_value) <= float(value):
            return trial, new_value, new_grad, calls
        step /= 2
    return None, None, None, _BACKTRACKS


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


def _minimise_others(cost, u, j, hessian_at_fit):
    """`min over u_others of cost(u)` with `u[j]` held: Newton steps on the others'
    Hessian (central differences of the gradient), each backtracked until the value does
    not rise, from `u`. Returns `(u, value, evaluations)`; `value` is `inf` where the
    likelihood is non-finite at the start (an end beyond which the model overflows)."""
    others = np.array([k for k in range(u.shape[0]) if k != j])
    value, grad = _value_and_grad(cost, u)
    evaluations = 1
    if not np.isfinite(float(value)):
        return u, math.inf, evaluations
    for _ in range(_NEWTON_STEPS):
        if not others.size:
            break
        columns = []
        for k in others:
            e = jnp.zeros(u.shape[0], u.dtype).at[k].set(_HESSIAN_STEP)
            plus, minus = _value_and_grad(cost, u + e)[1], _value_and_grad(cost, u - e)[1]
            columns.append(np.asarray(plus - minus)[others] / (2 * _HESSIAN_STEP))
        evaluations += 2 * others.size
        block = np.stack(columns, axis=1)
        block = 0.5 * (block + block.T)
        if not np.linalg.eigvalsh(block)[0] > 0:  # not convex here: the fit's block instead
            block = hessian_at_fit[np.ix_(others, others)]
        g = np.asarray(grad)[others]
        newton = np.linalg.solve(block, g)
        if float(g @ newton) <= 1e-10:  # the decrement: 2 x the value still to gain
            break
        move = jnp.zeros_like(u).at[others].set(jnp.asarray(newton, u.dtype))
        trial, new_value, new_grad, calls = _backtrack(cost, u, value, move)
        evaluations += calls
        if trial is None:
            break
        u, value, grad = trial, new_value, new_grad
    return u, float(value), evaluations


def _profile_end(cost, u_fit, value_fit, hessian, j, side, width):
    """One end of the 95 % profile-likelihood interval of `u[j]`: the value on `side`
    (+1 or -1) of the fit where the deviance `2 (min over the others of cost - cost at
    the fit)` reaches chi-square(1)'s 95 % quantile. Its signed root `z = sqrt(deviance)`
    is found by regula falsi (Illinois) on `z - 1.96` (near linear where the likelihood
    is near quadratic), the first trial at the Laplace end `width` away and doubling
    beyond it until bracketed; an end not reached after `_PROFILE_DOUBLINGS` doublings
    is open (`side * inf`); next to a trial where the model overflows, bisection (an end
    where it never falls that far before overflowing is where it overflows). Each trial
    re-optimises the others from the last trial's, moved along the fit's conditional
    direction `-H_oo^-1 H_oj`. Returns `(end, calls)`."""
    p = u_fit.shape[0]
    others = [k for k in range(p) if k != j]
    direction = np.zeros(p)
    direction[j] = 1.0
    if others:
        h_oo = hessian[np.ix_(others, others)]
        if np.linalg.eigvalsh(h_oo)[0] > 0:
            direction[others] = -np.linalg.solve(h_oo, hessian[others, j])
    evaluations = 0
    last = (0.0, u_fit)  # the offset and the optimum of the others there

    def root(offset):
        nonlocal evaluations, last
        start = last[1] + jnp.asarray((offset - last[0]) * direction, u_fit.dtype)
        start = start.at[j].set(u_fit[j] + offset)
        u, value, calls = _minimise_others(cost, start, j, hessian)
        evaluations += calls
        if not math.isfinite(value):
            return math.inf
        last = (offset, u)
        return math.sqrt(max(2 * (value - value_fit), 0.0)) - _Z95

    a, fa = 0.0, -_Z95
    b = side * width
    fb = root(b)
    for _ in range(_PROFILE_DOUBLINGS):
        if fb >= 0:
            break
        a, fa, b = b, fb, 2 * b
        fb = root(b)
    else:
        if fb < 0:
            return side * math.inf, evaluations
    for _ in range(_PROFILE_ROOT_STEPS):
        # bisection next to a trial where the model overflowed (an infinite deviance,
        # beyond the threshold), regula falsi otherwise
        c = 0.5 * (a + b) if math.isinf(fa) or math.isinf(fb) else b - fb * (b - a) / (fb - fa)
        fc = root(c)
        if abs(fc) <= _PROFILE_TOLERANCE:
            return float(u_fit[j] + c), evaluations
        if fc * fb < 0:
            a, fa = b, fb
        elif math.isfinite(fa):  # Illinois: the end kept has its value halved
            fa /= 2
        b, fb = c, fc
    return float(u_fit[j] + b), evaluations


def _profile_likelihood_rows(labels, names, chosen) -> list[int]:
    """The unknowns (indices into `labels`) that `identify`'s `profile_likelihood` names:
    `True` for all, an unknown's label, or a parameter's name for all its knots."""
    if chosen is True:
        return list(range(len(labels)))
    if chosen is False or chosen is None:
        return []
    try:
        chosen = (chosen,) if isinstance(chosen, str) else tuple(chosen)
    except TypeError:  # not a name, nor names: the item is the whole value
        chosen = (chosen,)
    rows = []
    for item in chosen:
        found = [j for j, label in enumerate(labels) if item in (label, label.split("[")[0])]
        if not isinstance(item, str) or not found:
            raise ValueError(
                f"profile_likelihood={item!r} is invalid: name an unknown of the fit "
                f"({', '.join(labels)}), a parameter of {names}, or True for all"
            )
        rows += [j for j in found if j not in rows]
    return sorted(rows)


def identify(
    scenario: Scenario,
    data: SensorData,
    parameters: tuple[str, ...] | str = IDENTIFY["parameters"],
    *,
    start: dict | None = None,
    scales: dict | None = None,
    max_iterations: int = IDENTIFY["max_iterations"],
    tolerance: float = IDENTIFY["tolerance"],
    profile_likelihood: tuple[str, ...] | str | bool = (),
) -> Identification:
    """The maximum-likelihood estimates of `parameters` from recorded data, with Laplace
    standard errors, 95 % intervals and an identifiability report.

    Maximises `log_likelihood(scenario(theta), data)` (the sampled-data filter of the
    scenario's observer: with the Kalman gain, the exact likelihood of the sampled model)
    over `theta`, in `u = log theta` for positive parameters and `u = theta` for
    `advection`, `decay` and the wind's components (see the module docstring of
    `jaxsense._identify`). The other parameters stay at the scenario's values. The
    objective is compiled once per scenario structure and data shape: calls on new data of
    the same shape reuse it.

    A coefficient that the scenario's process holds as `PiecewiseLinear(values)` is learnt
    as a profile: its knot values are the unknowns (`log` for `diffusion`'s, so every knot
    stays `> 0`), each reported like a scalar parameter under the name `name[i]`
    (`Identification.profile(name)` gathers them); the scenario's values are the start.

    Arguments:
        scenario: as for `estimate` (a line or plane `Scenario`, `AveragedOutputs`, noise
            with `r > 0`); its values are the starting point and the fixed parameters. In
            the plane (the block filter of `estimate`) the parameters are `diffusion`,
            `decay`, `wind_x` and `wind_y` (a `ConstantWind`'s components), the
            intensities and the prior's (`prior_variance` its `p0`,
            `prior_length_scale` the one length scale `ℓ` of the process noise's and the
            prior's spectrum).
        data: the checked `SensorData`.
        parameters: names from `diffusion`, `advection`, `decay`, `process_intensity`,
            `measurement_intensity`, `prior_variance`, `prior_length_scale` (choosing a
            prior parameter replaces the scenario's prior by
            `squared_exponential_prior(mesh, variance, length_scale)`; default
            `IDENTIFY["parameters"]`, advection).
        start: starting values by name, overriding the scenario's (the prior's default
            to `variance=0.01`, `length_scale=0.1`; a prior parameter not chosen stays at
            its start); for a profile a number (every knot's) or one value per knot.
        scales: the sizes against which the standard errors of `advection`, `decay`,
            `wind_x` and `wind_y` are judged identifiable (default `LIBRARY["advection"]` = 0.15,
            `LIBRARY["decay"]` = 3e-3: the paper's values; for `wind_x` and `wind_y`
            the plane's default speed `|PLANE["wind"]|` = 0.158), each `> 0`.
        max_iterations: L-BFGS iterations at most (`>= 1`); Newton steps follow.
        tolerance: the Newton decrement `g^T H^-1 g` below which the fit has converged.
        profile_likelihood: the unknowns (`Identification.names`, or a parameter's name
            for all its knots; `True` for all) whose 95 % profile-likelihood intervals to
            compute: the set of values where `2 (log L_max - max over the others of
            log L) <= 3.84` (chi-square(1)'s 95 % quantile), the others re-optimised by
            Newton steps at every trial value (about a hundred likelihood gradients per
            end). Unlike the Laplace interval it follows a likelihood that is not
            quadratic (it is invariant under the transform `u`); an end where the
            likelihood never falls that far within 64 Laplace half-widths is open
            (`inf`). Default `()`: none.

    Returns:
        (Identification): estimates, standard errors, intervals, `identifiable`, the
            Hessian and its eigenvalues, the log-likelihood, `converged`, iterations, and
            the profile-likelihood intervals asked for.

    Raises:
        ValueError: if a parameter name is unknown or repeated, a chosen coefficient is a
            plain function of position (no values to learn), a starting value is not
            finite (or not `> 0` for a positive parameter) or a profile's start has the
            wrong number of knots, a scale is not `> 0`, `profile_likelihood` names no
            unknown of the fit, or as `estimate`.
        RuntimeError: if the log-likelihood becomes non-finite during the descent.

    Examples:
        >>> import equinox as eqx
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

        The 95 % profile-likelihood interval of `r` beside its Laplace interval (`nan`
        for the unknowns not asked for):

        >>> import numpy as np
        >>> fit = js.identify(truth, data, ("advection", "measurement_intensity"),
        ...                   profile_likelihood="measurement_intensity")
        >>> low, high = fit.profile_likelihood_lower, fit.profile_likelihood_upper
        >>> bool(low[1] < fit.estimates[1] < high[1]), bool(np.isnan(low[0]))
        (True, True)

        A profile: the process holds `a2` on three knots, whose values are learnt.

        >>> river = eqx.tree_at(lambda s: s.process.advection, truth,
        ...                     js.PiecewiseLinear([0.15, 0.15, 0.15]))
        >>> fit = js.identify(river, data, ("advection",))
        >>> fit.names, fit.knots
        (('advection[0]', 'advection[1]', 'advection[2]'), (0.0, 0.5, 1.0))
        >>> fit.profile("advection")["estimate"].shape
        (3,)
        >>> fit.profile("decay")
        Traceback (most recent call last):
        ...
        ValueError: profile 'decay' is invalid: the profiles learnt are ['advection']
    """
    names = check_parameters(parameters)
    if scenario.dimension == 2:
        check_identify_names(names, scenario)
    elif any(name in WIND_PARAMETERS for name in names):
        wind = next(name for name in names if name in WIND_PARAMETERS)
        raise ValueError(
            f"parameter {wind!r} is invalid on the line: it is the plane's wind; the line's "
            "transport speed is 'advection'"
        )
    start = {} if start is None else dict(start)
    for name in start:
        check_parameters((name,))
    if not isinstance(max_iterations, int) or max_iterations < 1:
        raise ValueError(f"max_iterations={max_iterations!r} is invalid: need an integer >= 1")
    if not (isinstance(tolerance, int | float) and math.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance={tolerance!r} is invalid: need a finite value > 0")
    scale = {name: abs(LIBRARY[name]) for name in ("advection", "decay")}
    scale |= dict.fromkeys(WIND_PARAMETERS, math.hypot(*PLANE["wind"]))  # the default speed
    for name, value in ({} if scales is None else dict(scales)).items():
        if name not in scale:
            raise ValueError(f"scales[{name!r}] is invalid: scales are for advection, decay, "
                             "wind_x and wind_y")  # fmt: skip
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ValueError(f"scales[{name!r}]={value!r} is invalid: need a finite value > 0")
        scale[name] = float(value)
    check_estimate(scenario, data)
    counts = profile_counts(scenario, names)
    values = _start_values(scenario, names, counts, start)
    labels, knots = _unknowns(scenario, names, counts)
    profiled = _profile_likelihood_rows(labels, names, profile_likelihood)
    dtype = scenario.sensors.positions.dtype
    theta0 = np.concatenate([np.atleast_1d(values[name]) for name in names]).astype(float)
    logs = np.array([PARAMETERS[label.split("[")[0]] == "log" for label in labels])
    u0 = jnp.asarray(np.where(logs, np.log(np.where(logs, theta0, 1.0)), theta0), dtype)
    fixed = jnp.asarray([values[name] for name in PRIOR_PARAMETERS], dtype)
    cost = _Objective(scenario, likelihood_inputs(scenario, data), fixed, names, counts)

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
        trial, new_value, new_grad, calls = _backtrack(cost, u, value, jnp.asarray(newton, dtype))
        evaluations += calls
        if trial is None:
            break
        u, value, grad = trial, new_value, new_grad
        iterations += 1
    sizes = np.array([scale.get(label.split("[")[0], 1.0) for label in labels])
    converged = positive and decrement <= tolerance
    fit = _result(cost, (labels, knots), logs, sizes, theta0, u, value, value0, hessian,
                  decrement, positive, converged, iterations, evaluations)  # fmt: skip
    if not profiled:
        return fit
    ends = np.full((2, len(labels)), np.nan)
    for j in profiled:
        se_u = float(fit.standard_errors[j]) / (float(fit.estimates[j]) if logs[j] else 1.0)
        width = _Z95 * se_u if math.isfinite(se_u) and se_u > 0 else 1.0
        for row, side in ((0, -1), (1, 1)):
            end, calls = _profile_end(cost, u, float(value), hessian, j, side, width)
            ends[row, j] = math.exp(end) if logs[j] else end  # exp(-inf) = 0, exp(inf) = inf
            evaluations += calls
    return dataclasses.replace(
        fit, profile_likelihood_lower=jnp.asarray(ends[0]),
        profile_likelihood_upper=jnp.asarray(ends[1]), evaluations=int(evaluations),
    )  # fmt: skip


def _result(cost, names, logs, sizes, theta0, u, value, value0, hessian, decrement, positive,
            converged, iterations, evaluations) -> Identification:  # fmt: skip
    names, knots = names  # the unknowns' names and knot positions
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
        knots=knots,
    )
