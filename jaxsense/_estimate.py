"""The field from recorded outputs: the sampled-data filter, its innovations and likelihood.

Recorded outputs are samples `y_k(t_i)` at the uniform times `t_i = t_0 + i D` of a
`data.SensorData`, while the scenario's observers (3.1) are continuous in time. The filter
here works on the *sampled model*, the exact discretisation of the Galerkin process between
samples (docs/guide/data.md):

    X_{i+1} = Phi X_i + u_i + w_i,   Phi = exp(D M^-1 A),   w_i ~ N(0, Q),
    Q = ∫_0^D exp(t M^-1 A) q g g^T exp(t M^-1 A)^T dt   (g = M^-1 B1, `time_invariant_interval`),
    y_i = C(s(t_i)) X_i + v_i,   v_i ~ N(0, (r / D) I),

with `u_i` the known source's input over the step (`Process.source`; zero without one,
`source_inputs`), and where `r / D` is the variance of the continuous output noise of
intensity `r` averaged over one sampling step (so that as `D -> 0` the sampled model is the
continuous one). Between samples the estimate follows the model (`Xhat <- Phi Xhat + u_i`,
`P <- Phi P Phi^T + Q`); at each sample it is corrected by the innovation
`nu_i = y_i - C_i Xhat`: `Xhat <- Xhat + K_i nu_i`,
`P <- (I - K_i C_i) P (I - K_i C_i)^T + (r / D) K_i K_i^T` (Joseph's form: `P` is the error
covariance of any gain). The three gains:

- `Gain("kalman")`: `K_i = P C_i^T S_i^-1`, `S_i = C_i P C_i^T + (r / D) I`: the discrete
  Kalman filter of the sampled model (the Kalman–Bucy filter's sampled-data form:
  `K_i -> D Pi C^T / r` as `D -> 0`); `P` is its `Pi`.
- `Gain("adjoint")`, `Gain("scaled", kappa)`: `K_i = D kappa M^-1 C_i^T`, the continuous
  observer's innovation term `kappa C* (y - C xhat)` integrated over one step with the
  output held (zero-order hold). Stable only for `D kappa lambda_max(C M^-1 C^T) < 2`;
  `estimate` refuses a step that does not guarantee it.

The innovations are Gaussian, `nu_i ~ N(0, S_i)` with `S_i = C_i P C_i^T + (r / D) I`
under the model whatever the gain, so `sum_i log N(nu_i; 0, S_i)` is the data's
log-likelihood under the scenario (`log_likelihood`; the Kalman gain's is the exact one of
the sampled model). Sensors without a sample at `t_i` (`observed` false) have their rows
of `C_i` set to zero: they neither correct the estimate nor enter the likelihood.

In the plane the same filter runs on the plane filter's reduced model, the block of the
`Kx x Ky` lowest sine modes (`plane._sampled`: `Phi = exp(D F_r)`, `Q` by the same
`time_invariant_interval`, `C_i` the block's outputs `H_r(s_i)`, `M` the block's mass);
`draw_data` draws the truth on every mode of the grid.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, PRNGKeyArray

from ._checks import is_concrete
from ._covariance import time_invariant_interval
from ._fem import interpolate
from ._filtering import output_matrix, prior_factor
from ._guidance import FixedGuidance, OpenLoopGuidance
from ._integrators import exponential_inputs
from ._observer import Observer
from ._observers import AveragedOutputs
from ._problem import FIXED_STEP_LIMIT, Scenario, Sensors
from ._sensors import SmoothedBox
from .data import DataError, SensorData, check_sampled_gain
from .plane._sampled import block_model, check_draw, draw, filter_block
from .plane._sensors import RadialSmoothedBox
from .results import AbstractRun, Result


class Estimate(AbstractRun):
    """The field estimated from recorded outputs (`jaxsense.estimate`), at the sample times.

    Attributes:
        times: the sample times `t_i`, shape `(k,)`.
        estimates: the estimate after the update at `t_i`, Galerkin coefficients (the
            field at the interior nodes), shape `(k, n)`; in the plane the block's field
            at the grid's interior nodes, shape `(k, Nx, Ny)`.
        error_bounds: the filter's own error bound `sqrt(tr(M P_i))` after the update,
            shape `(k,)` (for the Kalman gain `P = Pi`; for the others the error covariance
            of that gain under the scenario's model).
        innovations: `nu_i = y_i - C_i xhat_i^-`, shape `(k, m)` (0 where not observed).
        innovation_variances: the diagonal of `S_i`, shape `(k, m)`.
        observed: which sensors had a sample at `t_i`, shape `(k, m)`.
        sensor_positions: the positions used, shape `(k, m)` (`(k, m, 2)` in the plane).
        log_likelihood: `sum_i log N(nu_i; 0, S_i)` over the observed outputs.
        result: the `Result` code (`NONFINITE_STATE` if the filter produced a non-finite
            value).

    Examples:
        >>> import jax
        >>> import jaxsense as js
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.2,
        ...                        noise=js.Noise(), observer=js.AveragedOutputs())
        >>> data, _ = js.draw_data(scenario, jax.random.key(0), 0.05)
        >>> run = js.estimate(scenario, data)
        >>> run.estimates.shape, run.innovations.shape, bool(run.succeeded)
        ((5, 7), (5, 1), True)
    """

    times: Float[Array, " k"]
    estimates: Float[Array, "k n"]
    error_bounds: Float[Array, " k"]
    innovations: Float[Array, "k m"]
    innovation_variances: Float[Array, "k m"]
    observed: Bool[Array, "k m"]
    sensor_positions: Float[Array, "k m"]
    log_likelihood: Float[Array, ""]
    result: Array

    @property
    def error_norms(self) -> Float[Array, " k"]:
        """The filter's own root-mean-square error bound `sqrt(tr(M P))` at the samples."""
        return self.error_bounds

    @property
    def standardized_innovations(self) -> Float[Array, "k m"]:
        """`nu_i / sqrt(S_i,kk)`: standard normal under the model (0 where not observed)."""
        return self.innovations / jnp.sqrt(self.innovation_variances)

    def to_json(self) -> dict:
        return super().to_json() | {"log_likelihood": float(self.log_likelihood)}


def _observer_of(scenario: Scenario) -> AveragedOutputs:
    observer = scenario.observer
    if not isinstance(observer, AveragedOutputs):
        raise ValueError(
            f"observer={type(observer).__name__}() is invalid for recorded data: the data "
            "format records one averaged output per sensor and sample; give the scenario "
            "observer=jaxsense.AveragedOutputs(gain, prior)"
        )
    return observer


def _shape_of(data: SensorData) -> SmoothedBox | RadialSmoothedBox:
    """The sensor shape of the data's header: the line's smoothed box, or its radial
    version in the plane (`plane.RadialSmoothedBox`, the disc of radius `half_width`)."""
    if data.space == "plane":
        return RadialSmoothedBox(data.half_width, data.flat_fraction)
    return SmoothedBox(data.half_width, data.flat_fraction)


def check_estimate(scenario: Scenario, data: SensorData) -> None:
    """Every check of `estimate(scenario, data)` that needs the scenario, before any
    compute: the space, the domain, the noise, the prior, the size and the sampling step."""
    if not isinstance(data, SensorData):
        raise ValueError(f"data={type(data).__name__} is invalid: need a jaxsense.SensorData")
    space = "line" if scenario.dimension == 1 else "plane"
    if data.space != space:
        raise ValueError(
            f"space={data.space!r} with a {scenario.dimension}-D scenario is invalid: the "
            f"data's space must be the scenario's ({space!r})"
        )
    observer = _observer_of(scenario)
    if space == "plane":
        _check_plane(scenario, data)
    else:
        _check_line(scenario, data, observer)
    noise = scenario.noise
    r = None if noise is None else noise.measurement_intensity
    # (under `jax.grad` or `vmap` of the intensities the caller checked their values)
    if r is None or (is_concrete(r) and not float(r) > 0):
        r = None if r is None else float(r)
        raise ValueError(
            f"measurement_intensity={r!r} is invalid for recorded data: the sampled outputs' "
            "noise variance r / step must be > 0 (give a jaxsense.Noise, in the plane a "
            "plane.PlaneNoise, with r > 0)"
        )
    gain = observer.gain
    if is_concrete(gain.scale):
        check_sampled_gain(data, gain.kind, float(gain.scale))


def _check_line(scenario: Scenario, data: SensorData, observer: AveragedOutputs) -> None:
    if not np.isclose(float(scenario.mesh.length), data.length, rtol=1e-12):
        raise DataError(
            f"{data.source}: header: length={data.length:g} differs from the scenario's "
            f"mesh length {float(scenario.mesh.length):g}"
        )
    n = scenario.mesh.n_unknowns
    if n > FIXED_STEP_LIMIT:
        raise ValueError(
            f"elements={scenario.mesh.n_elements} is invalid for a filter: its covariance is "
            f"a dense {n} x {n} matrix, allowed up to {FIXED_STEP_LIMIT} unknowns"
        )
    prior = observer.prior
    if prior is not None and jnp.shape(prior) != (n, n):
        raise ValueError(f"prior has shape {jnp.shape(prior)}: need ({n}, {n}) on the mesh")


def _check_plane(scenario: Scenario, data: SensorData) -> None:
    grid = scenario.mesh
    for name, side in (("lx", grid.lx), ("ly", grid.ly)):
        if not np.isclose(float(side), data.length, rtol=1e-12):
            raise DataError(
                f"{data.source}: header: length={data.length:g} differs from the scenario's "
                f"grid {name}={float(side):g} (the data's domain is the square [0, length]^2)"
            )
    kx, ky = filter_block(scenario)
    if kx * ky > FIXED_STEP_LIMIT:
        raise ValueError(
            f"modes={scenario.solver.modes!r} is invalid for a filter: its covariance on the "
            f"{kx} x {ky} block is a dense {kx * ky} x {kx * ky} matrix, allowed up to "
            f"{FIXED_STEP_LIMIT} modes"
        )


def sampled_model(scenario: Scenario, step):
    """`(observer, Phi, Q)`: the exact one-step map of the Galerkin process and its noise."""
    observer = Observer(scenario, banded=False)
    g = observer.process_input  # M^-1 B1 sqrt(q)
    phi, q, _, _ = time_invariant_interval(observer.generator, jnp.outer(g, g), step)
    return observer, phi, 0.5 * (q + q.T)


def source_inputs(observer: Observer, times: Array, step) -> Float[Array, "k n"]:
    """`u_i = ∫_0^D exp((D - t) F0) M^-1 b(t_i + t) dt`, the known source's contribution
    to `X_{i+1}` (`b(t)`: `Observer.source_load`; `_integrators.exponential_inputs`), zero
    without a source."""
    if observer.source is None:
        return jnp.zeros((times.shape[0], observer.mesh.n_unknowns), times.dtype)
    return exponential_inputs(
        observer.generator, observer.mass_inverse, observer.source_load, times, step
    )


class LineModel(eqx.Module):
    """The line's sampled model as the filter reads it (the plane's is
    `plane._sampled.BlockModel`): `Phi`, `Q`, `M`, `M^-1`, the start `x0`, `P0` and the
    output matrix `C(s)`, and the known source's inputs (`source_inputs`)."""

    mesh: eqx.Module
    shape: SmoothedBox
    phi: Array
    q: Array
    mass: Array
    mass_inverse: Array
    x0: Array
    p0: Array
    observer: Observer

    def output_matrix(self, positions):
        return output_matrix(self.mesh, self.shape, positions)

    def source_inputs(self, times, step):
        return source_inputs(self.observer, times, step)

    def to_field(self, coefficients):
        return coefficients


def _line_model(scenario: Scenario, shape, step) -> LineModel:
    observer, phi, q = sampled_model(scenario, step)
    obs = scenario.observer
    dtype = jnp.asarray(step).dtype
    n = scenario.mesh.n_unknowns
    x0 = interpolate(scenario.mesh, scenario.process.initial_estimate).astype(dtype)
    p0 = jnp.zeros((n, n), dtype) if obs.prior is None else jnp.asarray(obs.prior, dtype)
    return LineModel(scenario.mesh, shape, phi, q, observer.mass.to_dense(),
                     observer.mass_inverse, x0, p0, observer)  # fmt: skip


def sampled_filter_model(scenario: Scenario, shape, step):
    """The sampled model the filter runs on: the line's Galerkin model (`LineModel`), or
    the plane's block of lowest modes (`plane._sampled.BlockModel`)."""
    if scenario.dimension == 2:
        return block_model(scenario, shape, step)
    return _line_model(scenario, shape, step)


def _run_filter(scenario, shape, step, positions, outputs, observed, start=0.0):
    model = sampled_filter_model(scenario, shape, step)
    phi, q, mass = model.phi, model.q, model.mass
    obs = scenario.observer
    dtype = positions.dtype
    n = phi.shape[0]
    m = positions.shape[1]
    variance = scenario.noise.measurement_intensity / step
    eye_n, eye_m = jnp.eye(n, dtype=dtype), jnp.eye(m, dtype=dtype)

    def sample(carry, inputs):
        x, p = carry
        first, s, y, o, u = inputs
        x = jnp.where(first, x, phi @ x + u)
        p = jnp.where(first, p, phi @ p @ phi.T + q)
        weight = o.astype(dtype)
        c = model.output_matrix(s) * weight[:, None]
        nu = (y - c @ x) * weight
        innovation = c @ p @ c.T + variance * eye_m
        if obs.gain.kind == "kalman":
            k = jnp.linalg.solve(innovation, c @ p).T
        else:
            k = step * obs.gain.scale * model.mass_inverse @ c.T
        x = x + k @ nu
        a = eye_n - k @ c
        p = a @ p @ a.T + variance * k @ k.T
        p = 0.5 * (p + p.T)
        # The likelihood of the observed outputs: the unobserved rows and columns of S are
        # replaced by those of I (their innovations are 0), which adds nothing.
        masked = innovation * jnp.outer(weight, weight) + jnp.diag(1.0 - weight)
        factor = jnp.linalg.cholesky(masked)
        white = jax.scipy.linalg.solve_triangular(factor, nu, lower=True)
        log_det = 2.0 * jnp.sum(jnp.log(jnp.diag(factor)))
        ll = -0.5 * (white @ white + log_det + jnp.sum(weight) * jnp.log(2.0 * jnp.pi))
        bound = jnp.sqrt(jnp.maximum(jnp.trace(mass @ p), 0.0))
        return (x, p), (x, nu, jnp.diag(innovation), bound, ll)

    k_samples = positions.shape[0]
    first = jnp.arange(k_samples) == 0
    # The known input over the step that ends at each sample (none before the first).
    times = start + step * jnp.arange(-1, k_samples - 1, dtype=dtype)
    forced = model.source_inputs(times, step)
    x0, p0 = model.x0.astype(dtype), model.p0.astype(dtype)
    _, (xs, nus, variances, bounds, lls) = jax.lax.scan(
        sample, (x0, p0), (first, positions, outputs, observed, forced)
    )
    finite = jnp.all(jnp.isfinite(xs)) & jnp.all(jnp.isfinite(bounds))
    return model.to_field(xs), nus, variances, bounds, jnp.sum(lls), finite


_run_filter_jit = eqx.filter_jit(_run_filter)


def _arrays(scenario: Scenario, data: SensorData):
    dtype = scenario.sensors.positions.dtype
    return (
        jnp.asarray(data.step, dtype),
        jnp.asarray(data.positions, dtype),
        jnp.asarray(data.outputs, dtype),
        jnp.asarray(data.observed),
        jnp.asarray(data.times[0], dtype),
    )


def estimate(scenario: Scenario, data: SensorData) -> Estimate:
    """The field estimated from recorded outputs, by the scenario's observer.

    Runs the sampled-data form of `scenario.observer` (an `AveragedOutputs`: its gain, its
    prior `Sigma_0` and the process's `initial_estimate`) on the outputs and positions of
    `data` (see the module docstring of `jaxsense._estimate` and docs/guide/data.md): the
    process between samples is the exact discretisation of the scenario's Galerkin model
    (`scenario.process`, `scenario.mesh`, the noise intensities `q`, `r` of
    `scenario.noise`), the output noise of a sample has variance `r / step`. The filter
    starts at the first sample time. The scenario's own sensors, policy, `t_final` and
    saves are not used: the data's sensors (shape from its header) and times are.
    Differentiable in the scenario's leaves (`jax.grad` through the filter).

    In the plane (a plane scenario and `space: plane` data) the filter runs on the block of
    the `plane.SolverSettings.modes` lowest sine modes (docs/guide/data.md, "In the
    plane"): `q, r, ℓ` from its `PlaneNoise`, the prior `p0 g` on the block's modes, the
    estimate starting at the process's initial field with an honest prior, else at zero.

    Arguments:
        scenario: a `Scenario` (line or plane) whose observer is `AveragedOutputs` and
            whose `noise` has `r > 0`; its mesh length (the plane's `lx` and `ly`) must be
            the data's `length`.
        data: the checked `SensorData` (`jaxsense.read_data`, `draw_data`).

    Returns:
        (Estimate): `times` `(k,)`, `estimates` `(k, n)` (plane: `(k, Nx, Ny)`),
            `error_bounds` `(k,)`, `innovations` and `innovation_variances` `(k, m)`, `observed`,
            `sensor_positions`, `log_likelihood`, `result`.

    Raises:
        ValueError: if the data's space is not the scenario's, its observer is not
            `AveragedOutputs`, `noise` is `None` or `r = 0`, the prior's shape is wrong, or
            the mesh (the plane's block of modes) is too large for a dense covariance.
        DataError: if the data's length is not the mesh's, or (C* and kappa C*) the
            sampling step is too long for a stable sampled update.

    Examples:
        >>> import jax
        >>> import jaxsense as js
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.2,
        ...                        noise=js.Noise(), observer=js.AveragedOutputs())
        >>> data, truth = js.draw_data(scenario, jax.random.key(1), 0.05)
        >>> js.estimate(scenario, data).error_bounds.shape
        (5,)
    """
    check_estimate(scenario, data)
    xs, nus, variances, bounds, ll, finite = _run_filter_jit(
        scenario, _shape_of(data), *_arrays(scenario, data)
    )
    return Estimate(
        times=jnp.asarray(data.times),
        estimates=xs,
        error_bounds=bounds,
        innovations=nus,
        innovation_variances=variances,
        observed=jnp.asarray(data.observed),
        sensor_positions=jnp.asarray(data.positions),
        log_likelihood=ll,
        result=jnp.where(finite, int(Result.SUCCESSFUL), int(Result.NONFINITE_STATE)),
    )


def log_likelihood(scenario: Scenario, data: SensorData) -> Float[Array, ""]:
    """`log p(y | scenario)`: the innovations' Gaussian log-likelihood of the recorded
    outputs under the scenario's sampled model (the prediction error decomposition).

    With the Kalman gain this is the exact log-likelihood of the sampled linear-Gaussian
    model, `sum_i log N(nu_i; 0, S_i)` (docs/guide/data.md), the objective of learning the
    process's parameters from data. Differentiable in the scenario's leaves (the process
    coefficients, the noise intensities, the prior) and `vmap`-able over them.

    Arguments:
        scenario: as for `estimate`.
        data: the checked `SensorData`.

    Returns:
        The log-likelihood, a scalar.

    Raises:
        ValueError: as `estimate`.

    Examples:
        >>> import jax
        >>> import jaxsense as js
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.2,
        ...                        noise=js.Noise(), observer=js.AveragedOutputs())
        >>> data, _ = js.draw_data(scenario, jax.random.key(2), 0.05)
        >>> bool(jax.numpy.isfinite(js.log_likelihood(scenario, data)))
        True
    """
    check_estimate(scenario, data)
    # The filter of `estimate`, compiled once for both (the likelihood is one of its sums).
    return _run_filter_jit(scenario, _shape_of(data), *_arrays(scenario, data))[4]


def likelihood_inputs(scenario: Scenario, data: SensorData) -> tuple:
    """The arrays of `data` the filter reads, `(shape, step, positions, outputs, observed,
    start)`,
    in the scenario's dtype: the leaves of a likelihood that is compiled once and called
    with many data sets of one shape (`jaxsense.identify`)."""
    return (_shape_of(data), *_arrays(scenario, data))


def sampled_log_likelihood(scenario: Scenario, *inputs) -> Float[Array, ""]:
    """`log_likelihood` on `likelihood_inputs`, unchecked and not compiled: traceable
    inside another program (the objective of `jaxsense.identify`)."""
    return _run_filter(scenario, *inputs)[4]


def sensor_paths(scenario: Scenario, times: Array, substeps: int = 8) -> Array:
    """The sensors' positions at `times` under a policy that reads no measurement: fixed,
    or an open-loop path (its velocity integrated by the classical Runge–Kutta method,
    `substeps` steps per sampling step, projected like the solves' sensors)."""
    observer = Observer(scenario, banded=False)
    s0 = observer.admissible(scenario.sensors.positions)
    if isinstance(scenario.policy, FixedGuidance):
        return jnp.broadcast_to(s0, (times.shape[0], s0.shape[0]))
    zero = jnp.zeros(scenario.mesh.n_unknowns, s0.dtype)
    h = (times[1] - times[0]) / substeps

    def velocity(t, s):
        return observer.sensor_velocity(t, s, zero)

    def one(s, t):
        def sub(s, j):
            tj = t + j * h
            k1 = velocity(tj, s)
            k2 = velocity(tj + h / 2, s + h / 2 * k1)
            k3 = velocity(tj + h / 2, s + h / 2 * k2)
            k4 = velocity(tj + h, s + h * k3)
            return s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), None

        end, _ = jax.lax.scan(sub, s, jnp.arange(substeps))
        return end, observer.admissible(s)

    _, path = jax.lax.scan(one, s0, times)
    return path


def _draw(scenario, shape, step, times, key):
    observer, phi, q = sampled_model(scenario, step)
    obs = scenario.observer
    dtype = times.dtype
    n = scenario.mesh.n_unknowns
    positions = sensor_paths(scenario, times)
    m = positions.shape[1]
    start, noise_key = jax.random.split(key)
    x0 = interpolate(scenario.mesh, scenario.process.initial_condition).astype(dtype)
    if obs.honest:
        x_hat0 = interpolate(scenario.mesh, scenario.process.initial_estimate).astype(dtype)
        factor = prior_factor(jnp.asarray(obs.prior, dtype))
        x0 = x_hat0 + factor @ jax.random.normal(start, (n,), dtype)
    values, vectors = jnp.linalg.eigh(q)
    root = vectors * jnp.sqrt(jnp.maximum(values, 0.0))  # Q = root root^T (semidefinite)
    deviation = jnp.sqrt(scenario.noise.measurement_intensity / step)
    forced = source_inputs(observer, times, step)  # over the step that starts at t_i

    def advance(x, inputs):
        s, k, u = inputs
        kw, kv = jax.random.split(k)
        y = output_matrix(scenario.mesh, shape, s) @ x + deviation * jax.random.normal(
            kv, (m,), dtype
        )
        return phi @ x + u + root @ jax.random.normal(kw, (n,), dtype), (x, y)

    keys = jax.random.split(noise_key, times.shape[0])
    _, (states, outputs) = jax.lax.scan(advance, x0, (positions, keys, forced))
    return states, outputs, positions


_draw_jit = eqx.filter_jit(_draw)


def check_sampling(scenario: Scenario, sample_step, purpose: str) -> int:
    """The line's checks of a sampling design, for `purpose` (`draw_data`, the Fisher
    information): `SmoothedBox` sensors, a policy that reads no measurement and a step in
    `(0, t_final]`; returns the number of samples."""
    sensors = scenario.sensors
    if not isinstance(sensors, Sensors) or not isinstance(sensors.shape, SmoothedBox):
        raise ValueError(f"scenario.sensors is invalid: {purpose} needs line Sensors with a "
                         "SmoothedBox shape (the data format's shape)")  # fmt: skip
    if not isinstance(scenario.policy, FixedGuidance | OpenLoopGuidance):
        raise ValueError(
            f"policy={type(scenario.policy).__name__} is invalid for {purpose}: the sensors "
            "must not read the measurements (FixedGuidance or OpenLoopGuidance; plan a "
            "receding horizon first with jaxsense.plan_filter)"
        )
    t_final = float(scenario.t_final)
    if not (isinstance(sample_step, int | float) and 0 < sample_step <= t_final):
        raise ValueError(f"sample_step={sample_step!r} is invalid: need 0 < step <= {t_final:g}")
    return int(np.floor(t_final / sample_step + 1e-9)) + 1


def draw_data(
    scenario: Scenario,
    key: PRNGKeyArray,
    sample_step: float,
    *,
    metadata: dict | None = None,
) -> tuple[SensorData, Float[Array, "k n"]]:
    """Synthetic recorded data drawn from the scenario's sampled model, and its truth.

    The true state starts at the process's `initial_condition` (with an honest prior,
    `initial_state="prior"`, at a draw from `Sigma_0` around the `initial_estimate`) and
    follows the sampled model of `estimate` exactly: `X_{i+1} = Phi X_i + u_i + w_i`,
    `y_i = C(s_i) X_i + v_i`, `v_i ~ N(0, (r / step) I)`, at `t_i = i step` up to
    `scenario.t_final`. The sensors follow the scenario's policy, which must not read the
    measurements (`FixedGuidance` or `OpenLoopGuidance`).

    In the plane the truth is drawn on every mode of the grid (the full Galerkin model,
    dense: at most 2048 unknowns), from the blob (with an honest prior, plus a draw of
    `N(0, p0 g)` on every mode); the vehicles rest or follow their open-loop path through
    the autopilot (a noise-free run saved at the samples: `sample_step` must divide
    `t_final`); `truth` is the nodal field `(k, Nx, Ny)`.

    Arguments:
        scenario: a `Scenario` with `AveragedOutputs`, a `SmoothedBox` sensor shape (in
            the plane a `RadialSmoothedBox` and a square grid) and `noise` (its `q` and
            `r > 0`).
        key: a `jax.random.key`.
        sample_step: the sampling step, `> 0`, at most `t_final`.
        metadata: extra header keys (e.g. the seed and the true parameters).

    Returns:
        `(data, truth)`: the `SensorData` (sensors labelled `"0"`, `"1"`, ...) and the true
            Galerkin coefficients at the sample times, shape `(k, n)`.

    Raises:
        ValueError: if the policy reads the measurements, the shape is not a
            `SmoothedBox`, `sample_step` is not in `(0, t_final]` (in the plane: not a
            whole fraction of it, or the grid too large for the dense truth), or as
            `estimate`.

    Examples:
        >>> import jax
        >>> import jaxsense as js
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.2,
        ...                        noise=js.Noise(), observer=js.AveragedOutputs())
        >>> data, truth = js.draw_data(scenario, jax.random.key(0), 0.05, metadata={"seed": 0})
        >>> data.outputs.shape, truth.shape, data.metadata
        ((5, 1), (5, 7), {'seed': 0})
    """
    if scenario.dimension == 2:
        return _draw_plane(scenario, key, sample_step, metadata)
    count = check_sampling(scenario, sample_step, "draw_data")
    sensors = scenario.sensors
    times = sample_step * np.arange(count)
    shape = sensors.shape
    m = sensors.positions.shape[0]
    draft = SensorData(
        times=times, positions=np.zeros((count, m)), outputs=np.zeros((count, m)),
        observed=np.ones((count, m), bool), sensors=tuple(map(str, range(m))),
        length=float(scenario.mesh.length), half_width=float(shape.half_width),
        flat_fraction=shape.flat_fraction, source="draw_data",
    )  # fmt: skip
    check_estimate(scenario, draft)
    dtype = sensors.positions.dtype
    states, outputs, positions = _draw_jit(
        scenario, shape, jnp.asarray(sample_step, dtype), jnp.asarray(times, dtype), key
    )
    data = SensorData.from_rows(
        time=np.repeat(times, m),
        sensor=np.tile(np.arange(m), count).astype(str),
        position=np.asarray(positions).reshape(-1),
        output=np.asarray(outputs).reshape(-1),
        length=draft.length,
        half_width=draft.half_width,
        flat_fraction=draft.flat_fraction,
        sensors=[str(j) for j in range(m)],
        metadata=metadata,
        source="draw_data",
    )
    return data, states


def _draw_plane(scenario: Scenario, key, sample_step, metadata):
    count = check_draw(scenario, sample_step)
    grid, shape = scenario.mesh, scenario.sensors.shape
    if grid.lx != grid.ly:
        raise ValueError(
            f"grid lx={grid.lx:g}, ly={grid.ly:g} is invalid for draw_data: the data format's "
            "plane is the square [0, length]^2"
        )
    m = scenario.sensors.count
    draft = SensorData(
        times=np.arange(count) * sample_step, positions=np.zeros((count, m, 2)),
        outputs=np.zeros((count, m)), observed=np.ones((count, m), bool),
        sensors=tuple(map(str, range(m))), space="plane", length=float(grid.lx),
        half_width=float(shape.half_width), flat_fraction=shape.flat_fraction,
        source="draw_data",
    )  # fmt: skip
    check_estimate(scenario, draft)
    times, positions, outputs, truth = draw(scenario, key, sample_step, count)
    data = SensorData.from_rows(
        time=np.repeat(times, m), sensor=np.tile(np.arange(m), count).astype(str),
        position=positions.reshape(-1, 2), output=outputs.reshape(-1), space="plane",
        length=draft.length, half_width=draft.half_width, flat_fraction=draft.flat_fraction,
        sensors=list(draft.sensors), metadata=metadata, source="draw_data",
    )  # fmt: skip
    return data, truth
