"""The expected Fisher information of the process's parameters for a sampling design.

The data that `jaxsense.draw_data` draws and `jaxsense.identify` fits are, stacked over the
`k` samples and `m` sensors, one Gaussian vector `y ~ N(mu(theta), Sigma(theta))` of the
sampled model (`jaxsense._estimate`): with `X_0 ~ N(xhat_0, Sigma_0)` (the filter's
initial estimate and prior), `X_{i+1} = Phi X_i + w_i`, `y_i = C(s_i) X_i + v_i`,

    mu_i = C_i Phi^i xhat_0,
    Sigma_ij = C_i Phi^(i-j) V_j C_j^T + (r / D) delta_ij I   (i >= j),
    V_0 = Sigma_0,  V_{j+1} = Phi V_j Phi^T + Q.

Its expected Fisher information is exact and closed-form,

    I_ab = d_a mu^T Sigma^-1 d_b mu + 1/2 tr(Sigma^-1 d_a Sigma Sigma^-1 d_b Sigma),

with the derivatives in the natural parameters by forward-mode autodiff. `1 / sqrt(I)` (the
diagonal of `I^-1`) is the Cramér–Rao bound on an unbiased estimator's standard error, the
Laplace standard error `jaxsense.identify` reports in the limit of much data. Where the
sensors go enters through `C(s_i)`, the path of the scenario's policy at the sample times
(as `draw_data` moves them), so `I` is differentiable in the path: a path can be designed to
maximise it (`jaxsense.optimal_path(..., objective=...)` with a callable objective). The
stacked form costs `O((k m)^3)`: meant for the small models of identification studies.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._checks import is_concrete
from ._estimate import (
    check_estimate,
    check_sampling,
    sampled_model,
    sensor_paths,
    source_inputs,
)
from ._fem import interpolate
from ._filtering import output_matrix
from ._problem import Scenario
from .data import SensorData

# The parameters whose information is computed, and where each sits in the scenario.
FISHER_PARAMETERS = {
    "diffusion": lambda s: s.process.diffusion,
    "advection": lambda s: s.process.advection,
    "decay": lambda s: s.process.decay,
    "process_intensity": lambda s: s.noise.process_intensity,
    "measurement_intensity": lambda s: s.noise.measurement_intensity,
}


def _moments(scenario: Scenario, step, times, positions):
    """`(mu, Sigma)` of the stacked outputs, shapes `(k m,)` and `(k m, k m)`."""
    observer, phi, q = sampled_model(scenario, step)
    forced = source_inputs(observer, times, step)  # a known source's input, step by step
    dtype = times.dtype
    n = scenario.mesh.n_unknowns
    k, m = positions.shape
    obs = scenario.observer
    shape = scenario.sensors.shape
    c = jax.vmap(lambda s: output_matrix(scenario.mesh, shape, s))(positions)  # (k, m, n)
    x0 = interpolate(scenario.mesh, scenario.process.initial_estimate).astype(dtype)
    v0 = jnp.zeros((n, n), dtype) if obs.prior is None else jnp.asarray(obs.prior, dtype)

    def advance(carry, u):
        x, v, power = carry
        return (phi @ x + u, phi @ v @ phi.T + q, phi @ power), (x, v, power)

    _, (means, covariances, powers) = jax.lax.scan(
        advance, (x0, v0, jnp.eye(n, dtype=dtype)), forced
    )
    mu = jnp.einsum("imn,in->im", c, means).reshape(-1)
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    lag = np.maximum(i - j, 0)
    # Cov(X_i, X_j) = Phi^(i-j) V_j for i >= j; the upper blocks are their transposes.
    cross = jnp.einsum("ijab,jbc->ijac", powers[lag], covariances)
    blocks = jnp.einsum("ima,ijab,jnb->ijmn", c, cross, c)
    lower = jnp.asarray(i >= j)[:, :, None, None]
    blocks = jnp.where(lower, blocks, jnp.swapaxes(jnp.swapaxes(blocks, 0, 1), 2, 3))
    sigma = blocks.transpose(0, 2, 1, 3).reshape(k * m, k * m)
    variance = scenario.noise.measurement_intensity / step
    sigma = 0.5 * (sigma + sigma.T) + variance * jnp.eye(k * m, dtype=dtype)
    return mu, sigma


def _information(scenario: Scenario, names: tuple, step, times):
    positions = sensor_paths(scenario, times)
    theta = jnp.stack([jnp.asarray(FISHER_PARAMETERS[name](scenario), times.dtype)
                       for name in names])  # fmt: skip

    def moments(values):
        sc = scenario
        for name, value in zip(names, values, strict=True):
            sc = eqx.tree_at(FISHER_PARAMETERS[name], sc, value)
        return _moments(sc, step, times, positions)

    def along(tangent):  # the moments and their derivative along one parameter
        return jax.jvp(moments, (theta,), (tangent,))

    # d_mu (p, k m), d_sigma (p, k m, k m); the moments themselves computed once
    (_, sigma), (d_mu, d_sigma) = jax.vmap(along, out_axes=(None, 0))(
        jnp.eye(len(names), dtype=times.dtype)
    )
    factor = jax.scipy.linalg.cho_factor(sigma, lower=True)
    white_mu = jax.vmap(lambda d: jax.scipy.linalg.cho_solve(factor, d))(d_mu)  # Sigma^-1 d mu
    solved = jax.vmap(lambda d: jax.scipy.linalg.cho_solve(factor, d))(d_sigma)  # Sigma^-1 dS
    mean_part = d_mu @ white_mu.T
    covariance_part = 0.5 * jnp.einsum("aij,bji->ab", solved, solved)
    information = mean_part + covariance_part
    return 0.5 * (information + information.T)


_information_jit = eqx.filter_jit(_information)


def _check(scenario: Scenario, names, sample_step) -> tuple[tuple, int]:
    if isinstance(names, str):
        names = (names,)
    names = tuple(names)
    if not names:
        raise ValueError(
            f"parameters=() is invalid: choose at least one of {', '.join(FISHER_PARAMETERS)}"
        )
    for name in names:
        if name not in FISHER_PARAMETERS:
            raise ValueError(
                f"parameter {name!r} is invalid for the Fisher information: choose from "
                f"{', '.join(FISHER_PARAMETERS)}"
            )
    if len(set(names)) != len(names):
        raise ValueError(f"parameters={names} is invalid: a parameter is named twice")
    count = check_sampling(scenario, sample_step, "the Fisher information")
    sensors = scenario.sensors
    m = sensors.positions.shape[0]
    shape = sensors.shape
    if not is_concrete(shape.half_width):  # traced (a design's objective): checked outside
        return names, count
    draft = SensorData(
        times=sample_step * np.arange(count), positions=np.zeros((count, m)),
        outputs=np.zeros((count, m)), observed=np.ones((count, m), bool),
        sensors=tuple(map(str, range(m))), length=float(scenario.mesh.length),
        half_width=float(shape.half_width), flat_fraction=shape.flat_fraction,
        source="fisher_information",
    )  # fmt: skip
    check_estimate(scenario, draft)
    return names, count


def fisher_information(
    scenario: Scenario, sample_step: float, parameters: Sequence[str] = ("advection",)
) -> Float[Array, "p p"]:
    """The expected Fisher information of `parameters` in the data `draw_data` would draw.

    The exact information of the stacked Gaussian outputs of the sampled model (module
    docstring of `jaxsense._fisher`): samples every `sample_step` from `t = 0` to
    `scenario.t_final`, the sensors moved by the scenario's (open-loop) policy, the initial
    state `N(xhat_0, Sigma_0)` with the process's `initial_estimate` and the observer's
    prior (zero covariance without one): the model `jaxsense.identify` fits, and the one
    `draw_data` draws from when the prior is honest (`initial_state="prior"`).
    Differentiable in the scenario's leaves, the path's knot velocities included (a
    design objective: see `jaxsense.optimal_path`); jit-compiled when called with a
    concrete scenario.

    Arguments:
        scenario: a line `Scenario` as for `draw_data` (`AveragedOutputs`, a `SmoothedBox`
            sensor shape, `noise` with `r > 0`, a `FixedGuidance` or `OpenLoopGuidance`).
        sample_step: the sampling step `D`, `0 < D <= t_final`.
        parameters: names among `diffusion`, `advection`, `decay`, `process_intensity`,
            `measurement_intensity` (natural units, not `identify`'s log transforms).

    Returns:
        The information matrix `I`, shape `(p, p)`, in the parameters' natural units; the
            Cramér–Rao standard errors are `sqrt(diag(I^-1))`.

    Raises:
        ValueError: for an unknown or repeated parameter, a policy that reads the
            measurements, a `sample_step` outside `(0, t_final]`, or `estimate`'s checks.

    Examples:
        >>> import jax
        >>> import jaxsense as js
        >>> mesh = js.Mesh(8)
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=mesh, t_final=0.5,
        ...     noise=js.Noise(1e-3, 1e-4),
        ...     process=js.Process(initial_estimate=js.paper_initial_condition),
        ...     observer=js.AveragedOutputs(js.KALMAN, js.squared_exponential_prior(mesh)))
        >>> info = js.fisher_information(scenario, 0.1, ("advection", "decay"))
        >>> info.shape, bool(info[0, 0] > 0)
        ((2, 2), True)
        >>> js.fisher_information(scenario, 0.1, ("gravity",))
        Traceback (most recent call last):
        ...
        ValueError: parameter 'gravity' is invalid for the Fisher information: choose from ...
    """
    names, count = _check(scenario, parameters, sample_step)
    dtype = scenario.sensors.positions.dtype
    times = jnp.asarray(sample_step * np.arange(count), dtype)
    step = jnp.asarray(sample_step, dtype)
    return _information_jit(scenario, names, step, times)
