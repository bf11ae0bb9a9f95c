"""`Noise(method="exponential")`: the exponential stochastic step of the line's noisy runs.

`StochasticExponentialRK2` (`jaxsense/_exponential_noise.py`) propagates `F0 = M^-1 A`
exactly, samples the process noise's stochastic convolution from its exact covariance and
injects the measurement noise through its conditional mean given the path's `W` and `H`.
The fast checks are identities (the linear flow, the convolution's covariance, the split
of that covariance between the path and the auxiliary channels), `jit`/`vmap`, a gradient;
the slow ones statistics (Monte Carlo against the Lyapunov `tr(M P)`, the weak order).
"""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import scipy.stats

from jaxsense import (
    FixedGuidance,
    LyapunovGuidance,
    Mesh,
    Noise,
    Observer,
    OpenLoopGuidance,
    Scenario,
    Sensors,
    SolverSettings,
    SwitchingGuidance,
    expected_error,
    simulate,
)
from jaxsense._brownian import GridBrownianPath
from jaxsense._exponential_noise import (
    StochasticExponentialRK2,
    StochasticLinearTerm,
    convolution_covariance,
)
from jaxsense._simulate import _simulate_eager

Z = scipy.stats.norm.isf(0.5e-6)  # ~ 4.9: two-sided probability 1e-6 per bound
STEP = 0.025  # the noise-free default dt: the step this method is meant for


def scenario(policy=None, *, q=1e-2, r=1e-2, step=STEP, positions=(0.3, 0.7), t_final=0.5,
             mesh=None, num_saves=3):  # fmt: skip
    return Scenario(
        Sensors(jnp.asarray(positions)),
        mesh=Mesh(8) if mesh is None else mesh,
        policy=FixedGuidance() if policy is None else policy,
        t_final=t_final,
        num_saves=num_saves,
        noise=Noise(q, r, time_step=step, sample_window=0.05, method="exponential"),
    )


def linear_parts(s: Scenario):
    observer = Observer(s)
    linear = observer.linear_term("state")
    return observer, np.asarray(linear.generator), np.asarray(linear.mass_inverse)


# ------------------------------------------------------------------ identities


def test_the_linear_part_is_exact():
    """Zero rest and zero noise: the step is `expm(h F0)` to rounding, at a step far past
    any explicit method's stability limit (`h |lambda_max|` ~ 4 here)."""
    _, f0, mass_inverse = linear_parts(scenario())
    y0 = np.sin(np.arange(1, f0.shape[0] + 1))
    linear = StochasticLinearTerm.with_noise(
        jnp.asarray(f0), jnp.asarray(mass_inverse), ("x",), {}, 0.1
    )
    rest = diffrax.ODETerm(lambda t, y, args: {"x": jnp.zeros_like(y["x"])})
    path = GridBrownianPath.sample(jax.random.key(0), 0.0, 0.1, 5, 1)
    noise = diffrax.ControlTerm(lambda t, y, args: {"x": jnp.zeros((y["x"].shape[0], 1))}, path)
    sol = diffrax.diffeqsolve(
        diffrax.MultiTerm(linear, rest, noise), StochasticExponentialRK2(), 0.0, 0.5, 0.1,
        {"x": jnp.asarray(y0)}, stepsize_controller=diffrax.ConstantStepSize(),
    )  # fmt: skip
    exact = scipy.linalg.expm(0.5 * f0) @ y0
    np.testing.assert_allclose(sol.ys["x"][-1], exact, rtol=1e-12, atol=1e-14)  # rounding


def test_without_process_noise_the_true_state_is_the_exact_flow():
    """`q = 0`: the true state has no rest, so `simulate`'s states are `expm(t F0) X0`
    (and equal the nominal process, propagated once, outside the steps)."""
    run = simulate(scenario(q=0.0), jax.random.key(3))
    _, f0, _ = linear_parts(scenario())
    x0 = np.asarray(run.states[0])
    exact = np.stack([scipy.linalg.expm(t * f0) @ x0 for t in np.asarray(run.times)])
    np.testing.assert_allclose(run.states, exact, rtol=1e-11, atol=1e-14)  # rounding
    np.testing.assert_allclose(run.nominal_states, exact, rtol=1e-11, atol=1e-14)
    assert float(jnp.max(jnp.abs(run.estimates[-1] - exact[-1]))) > 1e-3  # noise is there


def test_the_convolution_covariance_is_the_lyapunov_increment():
    """`Q_h` solves `P' = F P + P F^T + G G^T`, `P(0) = 0`, at `h`: the identity
    `F Q + Q F^T + G G^T = e^{hF} G G^T e^{hF^T}` (the derivative of `Q_h` in `h`), and a
    fine quadrature of the integral."""
    observer, f0, _ = linear_parts(scenario())
    g = np.asarray(observer.process_input)[:, None]
    q = np.asarray(convolution_covariance(jnp.asarray(f0), jnp.asarray(g), STEP))
    e = scipy.linalg.expm(STEP * f0)
    lhs = f0 @ q + q @ f0.T + g @ g.T
    np.testing.assert_allclose(lhs, e @ g @ g.T @ e.T, rtol=0, atol=1e-11 * np.abs(lhs).max())
    nodes, weights = np.polynomial.legendre.leggauss(20)
    u = 0.5 * STEP * (nodes + 1)
    quadrature = sum(
        0.5 * STEP * w * (scipy.linalg.expm(s * f0) @ g @ g.T @ scipy.linalg.expm(s * f0).T)
        for s, w in zip(u, weights, strict=True)
    )
    np.testing.assert_allclose(q, quadrature, rtol=0, atol=1e-12 * np.abs(q).max())


def test_the_process_increment_has_the_exact_covariance():
    """The state's increment `phi1 G W + 6 (phi1 - 2 phi2) G H + R z` (W ~ N(0, h),
    H ~ N(0, h/12), z the auxiliary increments ~ N(0, h I)) has covariance `Q_h`: the
    conditional mean's part and the residual add up to it exactly."""
    observer, f0, mass_inverse = linear_parts(scenario())
    g = observer.process_input
    term = StochasticLinearTerm.with_noise(
        jnp.asarray(f0), jnp.asarray(mass_inverse), ("state",), {"state": g}, STEP
    )
    n = f0.shape[0]
    # the noise matrices act on the columns before the mass solve, M G
    phi1, levy = term.predictor[:, 2 * n : 3 * n], term.predictor[:, 3 * n :]
    raw = observer.mass.matvec(g)
    a, b, res = phi1 @ raw, levy @ raw, term.residuals["state"]
    total = STEP * jnp.outer(a, a) + STEP / 12 * jnp.outer(b, b) + STEP * res @ res.T
    q = convolution_covariance(jnp.asarray(f0), g[:, None], STEP)
    np.testing.assert_allclose(total, q, rtol=0, atol=1e-10 * float(jnp.abs(q).max()))
    assert float(jnp.abs(res).max()) > 0  # the path's W and H alone would not do


# --------------------------------------------------------- simulate, jit, vmap


@pytest.mark.slow  # compile-bound: the eager run and a vmapped program of its own
def test_jit_and_vmap_agree_with_the_eager_run():
    """A batch equals its members run one by one, and the jitted run the eager one, to
    rounding (1e-12 of the largest entry: the batch's products are GEMMs of other shapes;
    the residual covariance's eigenvalues at rounding level are dropped, as they would
    differ between compilations by far more, ~1e-9)."""
    s = scenario(LyapunovGuidance())
    keys = jax.random.split(jax.random.key(1), 3)
    batch = jax.vmap(lambda k: simulate(s, k))(keys)
    for i, key in enumerate(keys):
        eager = _simulate_eager(s, key)
        single = simulate(s, key)
        for name in ("states", "estimates", "sensor_positions", "error_norms"):
            scale = float(jnp.max(jnp.abs(getattr(single, name))))
            np.testing.assert_allclose(getattr(single, name), getattr(eager, name),
                                       rtol=0, atol=1e-12 * scale)  # fmt: skip
            np.testing.assert_allclose(getattr(batch, name)[i], getattr(single, name),
                                       rtol=0, atol=1e-12 * scale)  # fmt: skip


def test_same_key_same_run_and_the_default_method_is_exponential():
    s = scenario()
    a, b = simulate(s, jax.random.key(5)), simulate(s, jax.random.key(5))
    np.testing.assert_array_equal(a.estimates, b.estimates)
    assert Noise().method == "exponential" and Noise().time_step == 0.025
    with pytest.raises(ValueError, match=r"method='euler' is invalid: choose one of"):
        Noise(method="euler")


@pytest.mark.slow  # a switched program of its own
def test_case1_intervals_a_few_ulps_long_take_their_whole_steps():
    # In floats the interval [0.2, 0.1 + 0.2] is longer than 4 steps of 0.025, and diffrax's
    # ConstantStepSize would take ceil(...) = 5 shorter steps, which the step refuses (the
    # comparison's window-limited Case 1 failed so): the solve takes the stretch's 4.
    run = simulate(scenario(SwitchingGuidance(0.1, 11)), jax.random.key(0), throw=False)
    assert int(run.result) == 0 and int(run.num_steps) == round(0.5 / STEP)


def test_a_mesh_beyond_the_dense_limit_is_refused():
    from jaxsense._problem import FIXED_STEP_LIMIT

    big = Scenario(
        Sensors(jnp.asarray([0.5])),
        mesh=Mesh(FIXED_STEP_LIMIT + 2),  # n_unknowns = n_elements - 1
        solver=SolverSettings("tsit5"),  # (the noise-free default refuses it too)
        noise=Noise(time_step=STEP, method="exponential"),
    )  # built: a filter swapped in later would not run the step
    with pytest.raises(ValueError, match=r"noise.method='exponential' is invalid with n_elem"):
        simulate(big, jax.random.key(0))  # refused when the step is built, before any solve


def test_a_ready_path_needs_the_auxiliary_channels():
    s = scenario()
    channels = 1 + 2 + s.mesh.n_unknowns
    path = GridBrownianPath.sample(jax.random.key(0), 0.0, STEP, s.steps, channels)
    run = simulate(s, brownian=path)
    assert int(run.result) == 0
    short = GridBrownianPath.sample(jax.random.key(0), 0.0, STEP, s.steps, 3)
    with pytest.raises(ValueError, match=rf"need shape \({s.steps + 1}, {channels}\)"):
        simulate(s, brownian=short)


def test_case1_reads_its_sample_window_from_the_measurement_channels():
    """Case 1 jumps on the output averaged over `sample_window`: with the auxiliary
    channels appended, the window still reads channels `1..m` (measurement noise moves
    the jumps; noise-free outputs give the noise-free jumps)."""
    policy = SwitchingGuidance(switch_period=0.25)
    quiet = simulate(scenario(policy, q=0.0, r=0.0), jax.random.key(0))
    noise_free = simulate(
        Scenario(
            Sensors(jnp.asarray([0.3, 0.7])), mesh=Mesh(8), policy=policy, t_final=0.5, num_saves=3
        )  # fmt: skip
    )
    np.testing.assert_allclose(quiet.sensor_positions, noise_free.sensor_positions, atol=1e-6)
    noisy = simulate(scenario(policy, r=1.0), jax.random.key(0))
    assert float(jnp.max(jnp.abs(noisy.sensor_positions - quiet.sensor_positions))) > 1e-4


def test_gradient_wrt_a_sensor_position_matches_central_differences():
    key = jax.random.key(2)

    def cost(position):
        s = scenario(positions=jnp.stack([position, jnp.asarray(0.7)]))
        return simulate(s, key).integrated_squared_error

    x = jnp.asarray(0.3)
    grad = float(jax.grad(cost)(x))
    eps = 1e-5
    fd = float((cost(x + eps) - cost(x - eps)) / (2 * eps))
    # central differences in float64: truncation ~eps^2, rounding ~1e-16/eps
    assert grad == pytest.approx(fd, rel=1e-6), (grad, fd)
    assert abs(grad) > 1e-6


@pytest.mark.slow  # compile-bound: a reverse-mode program of its own
def test_gradients_wrt_the_noise_intensity_and_the_diffusion_match_central_differences():
    """Through the step's matrices (the residual's eigendecomposition included)."""
    from jaxsense import Process

    key = jax.random.key(2)

    def cost(q, a1):
        s = Scenario(Sensors(jnp.asarray([0.3, 0.7])), mesh=Mesh(8), t_final=0.5,
                     num_saves=3, process=Process(diffusion=a1),
                     noise=Noise(q, 1e-2, time_step=STEP, method="exponential"))  # fmt: skip
        return simulate(s, key).integrated_squared_error

    q, a1 = jnp.asarray(1e-2), jnp.asarray(5e-3)
    grad_q, grad_a1 = (float(g) for g in jax.grad(cost, argnums=(0, 1))(q, a1))
    fd_q = float((cost(q + 1e-6, a1) - cost(q - 1e-6, a1)) / 2e-6)
    fd_a1 = float((cost(q, a1 + 1e-8) - cost(q, a1 - 1e-8)) / 2e-8)
    assert grad_q == pytest.approx(fd_q, rel=1e-6), (grad_q, fd_q)
    assert grad_a1 == pytest.approx(fd_a1, rel=1e-5), (grad_a1, fd_a1)


# ------------------------------------------------------------------ statistics


def mc_against_lyapunov(s: Scenario, runs: int, seed: int):
    """z-scores of the Monte Carlo mean of `||e||^2` at the saves after 0 and of
    `∫ ||e||^2 dt` against the Lyapunov `tr(M P)` (`expected_error`)."""
    batch = eqx.filter_jit(jax.vmap(lambda k: simulate(s, k, throw=False)))
    out = batch(jax.random.split(jax.random.key(seed), runs))
    assert np.all(np.asarray(out.result) == 0)
    expected = expected_error(s)
    squares = np.asarray(out.error_norms[:, 1:]) ** 2
    z_saves = (squares.mean(0) - np.asarray(expected.expected_squared_errors[1:])) / (
        squares.std(0, ddof=1) / np.sqrt(runs)
    )
    integral = np.asarray(out.integrated_squared_error)
    z_integral = (integral.mean() - float(expected.integrated_expected_error)) / (
        integral.std(ddof=1) / np.sqrt(runs)
    )
    return z_saves, z_integral


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["fixed", "open_loop"])
def test_monte_carlo_matches_the_lyapunov_expected_error(policy):
    """The mean of `||e||^2` over 1024 runs at `h = 0.025` lies within `Z` standard errors
    of `tr(M P)` (a bias of the step would show as a drift of the z-scores)."""
    policies = {
        "fixed": FixedGuidance(),
        "open_loop": OpenLoopGuidance(
            knot_velocities=jnp.asarray([[0.2, 0.1, -0.1, 0.0, 0.05]]), knot_spacing=0.5
        ),
    }
    positions = (0.3, 0.7) if policy == "fixed" else (0.3,)
    s = scenario(policies[policy], positions=positions, mesh=Mesh(20), t_final=2.0,
                 num_saves=5, q=1e-2, r=1e-2)  # fmt: skip
    z_saves, z_integral = mc_against_lyapunov(s, 1024, seed=7)
    print(policy, "z at the saves", z_saves.round(2), "integral", round(z_integral, 2))
    assert np.all(np.abs(z_saves) < Z), z_saves
    assert abs(z_integral) < Z, z_integral


def scheme_second_moment(s: Scenario) -> float:
    """`E||e(T)||^2` of the scheme itself, without sampling: with fixed sensors one step is
    affine in `y = (X, Xhat)` and in the path's Gaussian increments, so the mean and the
    covariance follow exactly from the step's Jacobians (taken from the solver's `step`)."""
    from jaxsense._exponential_noise import NoisyRest, nominal_table
    from jaxsense._fem import interpolate

    observer = Observer(s)
    linear = observer.linear_term("state")
    h = s.noise.time_step
    term = StochasticLinearTerm.with_noise(
        linear.generator, linear.mass_inverse, ("state", "estimate"),
        {"state": observer.process_input}, h,
    )  # fmt: skip
    x0 = interpolate(s.mesh, s.process.initial_condition)
    rest = NoisyRest(observer, nominal_table(term.propagator, x0, 1), h)
    n, channels = x0.shape[0], 1 + s.sensors.count + x0.shape[0]

    def step(x, w, levy):
        path = GridBrownianPath(0.0, h, jnp.stack([jnp.zeros(channels), w]), levy[None])
        terms = diffrax.MultiTerm(
            term, diffrax.ODETerm(rest.drift), diffrax.ControlTerm(rest.diffusion, path)
        )
        y0 = {"state": x[:n], "estimate": x[n:], "positions": s.sensors.positions,
              "cost": jnp.zeros(())}  # fmt: skip
        t0, t1 = jnp.asarray(0.0), jnp.asarray(h)
        y1 = StochasticExponentialRK2().step(terms, t0, t1, y0, None, None, False)[0]
        return jnp.concatenate([y1["state"], y1["estimate"]])

    zeros = (jnp.zeros(2 * n), jnp.zeros(channels), jnp.zeros(channels))
    jac, d_w, d_h = (np.asarray(a) for a in jax.jit(jax.jacfwd(step, (0, 1, 2)))(*zeros))
    noise = h * d_w @ d_w.T + h / 12 * d_h @ d_h.T  # Var W = h, Var H = h / 12
    mean = np.concatenate([x0, interpolate(s.mesh, s.process.initial_estimate)])
    cov = np.zeros((2 * n, 2 * n))
    for _ in range(s.steps):
        mean, cov = jac @ mean, jac @ cov @ jac.T + noise
    to_error = np.concatenate([np.eye(n), -np.eye(n)], axis=1)
    mass = np.asarray(observer.mass.to_dense())
    e = to_error @ mean
    return float(e @ mass @ e + np.trace(mass @ to_error @ cov @ to_error.T))


def weak_scenario(h: float, mesh: Mesh) -> Scenario:
    return Scenario(
        Sensors(jnp.asarray([0.3, 0.7])), mesh=mesh, t_final=2.0, num_saves=3,
        noise=Noise(1e-2, 1e-2, time_step=h, sample_window=0.1, method="exponential"),
    )  # fmt: skip


WEAK_STEPS = (0.1, 0.05, 0.025, 0.0125)


@pytest.mark.slow
def test_weak_order_of_the_second_moment_with_fixed_sensors():
    """The scheme's exact `E||e(T)||^2` against the Lyapunov `tr(M P(T))`: weak order two
    for fixed sensors (measured slope 2.0 at n = 8 and 20; relative error 2e-5 at the
    default step 0.025), at once below any Monte Carlo resolution."""
    mesh = Mesh(8)
    exact = float(expected_error(weak_scenario(0.1, mesh)).expected_squared_errors[-1])
    errors = np.array([scheme_second_moment(weak_scenario(h, mesh)) - exact for h in WEAK_STEPS])
    slope = np.polyfit(np.log(WEAK_STEPS), np.log(np.abs(errors)), 1)[0]
    print("weak errors", errors, "relative", errors / exact, "slope", slope)
    assert np.all(np.diff(np.abs(errors)) < 0), errors
    assert slope >= 1.8, (slope, errors)
    assert abs(errors[2]) < 1e-4 * exact  # at the noise-free default step


@pytest.mark.slow
def test_monte_carlo_weak_errors_match_the_scheme():
    """Weak errors of `E||e(T)||^2` estimated by Monte Carlo on coupled paths (one fine path
    at 0.0125 coarsened exactly) agree with the scheme's exact ones within `Z` standard
    errors: the sampled runs have the law the step's analysis says."""
    mesh, ref_step, steps = Mesh(8), WEAK_STEPS[-1], WEAK_STEPS[:-1]
    channels = 1 + 2 + mesh.n_unknowns

    def finals(key):
        fine = GridBrownianPath.sample(key, 0.0, ref_step, round(2.0 / ref_step), channels)
        out = []
        for h in (*steps, ref_step):
            path = fine if h == ref_step else fine.coarsen(round(h / ref_step))
            run = simulate(weak_scenario(h, mesh), brownian=path, throw=False)
            out.append(run.error_norms[-1] ** 2)
        return jnp.stack(out)

    keys = jax.random.split(jax.random.key(4), 1024)
    values = np.asarray(eqx.filter_jit(jax.vmap(finals))(keys))
    diff = values[:, :-1] - values[:, -1:]
    errors, se = diff.mean(0), diff.std(0, ddof=1) / np.sqrt(diff.shape[0])
    exact_ref = scheme_second_moment(weak_scenario(ref_step, mesh))
    predicted = np.array([scheme_second_moment(weak_scenario(h, mesh)) - exact_ref for h in steps])
    print("weak errors", errors, "se", se, "predicted", predicted)
    assert np.all(np.abs(errors - predicted) < Z * se), (errors, predicted, se)
