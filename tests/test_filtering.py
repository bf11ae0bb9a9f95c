"""The filters with moving sensors: the Kalman–Bucy gain against independent references."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from jaxsense import (
    AveragedOutputs,
    FixedGuidance,
    LyapunovGuidance,
    Mesh,
    Noise,
    Observer,
    OpenLoopGuidance,
    Scenario,
    Sensors,
    SolverSettings,
)
from jaxsense._filtering import (
    Gain,
    filter_error,
    output_matrix,
    simulate_filter,
    squared_exponential_prior,
)
from jaxsense.montecarlo import run_ensemble

MESH = Mesh(16)
NOISE = Noise(0.05, 0.05, time_step=0.002)
PRIOR = squared_exponential_prior(MESH, variance=0.01, length_scale=0.1)
DRIFT = OpenLoopGuidance([[0.1], [-0.1]], 1.0)  # constant velocities: s_k(t) = s_k + v_k t


def zero_field(xi):
    return 0.0 * xi


FIXED = FixedGuidance()


def scenario(policy=FIXED, t_final=2.0, known_error=True) -> Scenario:
    s = Scenario(
        Sensors(jnp.asarray([0.35, 0.65])),
        mesh=MESH,
        policy=policy,
        t_final=t_final,
        num_saves=11,
        noise=NOISE,
    )
    if known_error:
        return s
    # An honest prior: the initial estimate is the prior mean of the truth (ebar_0 = 0).
    process = type(s.process)(initial_condition=zero_field)
    return eqx.tree_at(lambda x: x.process, s, process)


def test_gain_and_prior_check_their_arguments():
    with pytest.raises(ValueError, match=r"gain='optimal' is invalid: choose one of"):
        Gain("optimal")
    with pytest.raises(ValueError, match=r"gain_scale=-1.0 is invalid: need a finite value > 0"):
        Gain("scaled", -1.0)
    with pytest.raises(ValueError, match=r"only the 'scaled' gain takes a scale"):
        Gain("kalman", 2.0)
    with pytest.raises(ValueError, match=r"length_scale=0 is invalid"):
        squared_exponential_prior(MESH, length_scale=0)
    noise_free = eqx.tree_at(lambda s: s.noise, scenario(), None)
    with pytest.raises(ValueError, match=r"scenario.noise=None is invalid for a filter"):
        filter_error(noise_free)
    exact = eqx.tree_at(lambda s: s.noise, scenario(), Noise(0.05, 0.0))
    with pytest.raises(ValueError, match=r"measurement_intensity=0.0 is invalid for the Kalman"):
        filter_error(exact, Gain("kalman"))
    with pytest.raises(ValueError, match=r"depends on the measured error"):
        filter_error(scenario(LyapunovGuidance(1.0)))
    with pytest.raises(ValueError, match=r"initial_covariance has shape \(3, 3\)"):
        filter_error(scenario(), prior=jnp.eye(3))
    huge = eqx.tree_at(lambda s: s.mesh, scenario(), Mesh(5000))
    with pytest.raises(ValueError, match=r"elements=5000 is invalid for a filter"):
        filter_error(huge)


def test_output_matrix_is_the_averaged_output():
    # C X = ∫ c(xi - s_k) x_h(xi) dxi, against a fine composite trapezoid rule.
    positions = jnp.asarray([0.3, 0.61])
    shape = Sensors(positions).shape
    x = jnp.sin(3.0 * MESH.nodes())
    c = output_matrix(MESH, shape, positions)
    xi = jnp.linspace(0.0, 1.0, 40_001)
    field = jnp.interp(xi, jnp.concatenate([jnp.zeros(1), MESH.nodes(), jnp.ones(1)]),
                       jnp.concatenate([jnp.zeros(1), x, jnp.zeros(1)]))  # fmt: skip
    reference = [jnp.trapezoid(shape(xi, s) * field, xi) for s in positions]
    np.testing.assert_allclose(c @ x, reference, rtol=1e-7)  # trapezoid: O(h^2) ~ 1e-9
    gauss = output_matrix(Mesh(16, sensor_rule="gauss", quadrature_order=6), shape, positions)
    np.testing.assert_allclose(gauss @ x, reference, rtol=1e-3)  # the kinks of c cap it


def test_prior_is_a_covariance():
    eigenvalues = np.linalg.eigvalsh(np.asarray(PRIOR))
    assert eigenvalues.min() > -1e-12 and np.isclose(PRIOR[3, 3], 0.01)
    np.testing.assert_allclose(PRIOR, PRIOR.T, atol=0)


@pytest.mark.parametrize(
    "gain",
    [Gain("adjoint"), pytest.param(Gain("scaled", 3.0), marks=pytest.mark.slow)],
    ids=["adjoint", "scaled"],
)
def test_a_fixed_gain_with_fixed_sensors_is_solved_exactly(gain):
    # Constant coefficients: filter_error solves P exactly from save to save. The stepped
    # solve of the same equation (sensors held by an open-loop path at rest) converges to
    # it at fourth order: the gap falls ~16x per halving of dt (measured 7e-8 at 0.025).
    s = scenario(known_error=False)
    exact = filter_error(s, gain, prior=PRIOR)
    at_rest = eqx.tree_at(lambda s: s.policy, s, OpenLoopGuidance([[0.0, 0.0], [0.0, 0.0]], 2.0))
    gaps = []
    for dt in (0.05, 0.025):
        stepped_scenario = eqx.tree_at(lambda s: s.solver, at_rest, SolverSettings(dt=dt))
        stepped = filter_error(stepped_scenario, gain, prior=PRIOR)
        gaps.append(
            np.abs(stepped.expected_squared_errors - exact.expected_squared_errors).max()
            / np.abs(exact.expected_squared_errors).max()
        )
    assert gaps[1] < 1e-6 and 8 < gaps[0] / gaps[1] < 40, gaps
    np.testing.assert_allclose(exact.filter_variances, exact.expected_squared_errors, rtol=0)
    assert int(exact.result) == 0


@pytest.mark.slow
def test_riccati_tends_to_the_algebraic_riccati_solution():
    # Fixed sensors, long horizon: Pi(T) against SciPy's solve_continuous_are on the same
    # Galerkin matrices (Pi F0^T ... in the estimation form: A -> F0^T, B -> C^T).
    s = scenario(t_final=20.0)
    result = filter_error(s, Gain("kalman"), prior=PRIOR)
    observer = Observer(s, banded=False)
    f0 = np.asarray(observer.generator)
    g = np.asarray(observer.process_input)[:, None]
    c = np.asarray(output_matrix(MESH, s.sensors.shape, s.sensors.positions))
    stationary = scipy.linalg.solve_continuous_are(f0.T, c.T, g @ g.T, 0.05 * np.eye(2))
    scale = np.abs(stationary).max()
    np.testing.assert_allclose(result.final_covariance, stationary, atol=1e-10 * scale)
    mass = np.asarray(observer.mass.to_dense())
    np.testing.assert_allclose(result.filter_variances[-1], np.trace(mass @ stationary), rtol=1e-10)


@pytest.mark.slow
@pytest.mark.parametrize("policy", [FixedGuidance(), DRIFT], ids=["fixed", "moving"])
def test_kalman_gain_is_optimal(policy):
    # With an honest prior the Kalman error variance is the smallest of all linear gains:
    # below C* and kappa C* for every kappa tried, at every save time.
    s = scenario(policy, known_error=False)
    kalman = filter_error(s, Gain("kalman"), prior=PRIOR)
    np.testing.assert_allclose(
        kalman.expected_squared_errors, kalman.filter_variances, rtol=1e-10
    )  # P = Pi
    for gain in [Gain("adjoint")] + [Gain("scaled", k) for k in (0.3, 3.0, 10.0)]:
        other = filter_error(s, gain, prior=PRIOR)
        assert np.all(
            np.asarray(kalman.expected_squared_errors)
            <= np.asarray(other.expected_squared_errors) * (1 + 1e-10)
        ), gain
        assert float(kalman.integrated_expected_error) < float(other.integrated_expected_error)


# Set by the power check below: at 512 runs a model that forgot the prior was only 2.6
# standard errors off at its best save (scaled gain: caught with probability ~0.03);
# at 3072, 6.2 (scaled) and 8.7 (Kalman).
RUNS = 3072


@pytest.mark.slow
@pytest.mark.parametrize("gain", [Gain("kalman"), Gain("scaled", 3.0)], ids=["kalman", "scaled"])
def test_monte_carlo_error_matches_the_filter_covariance(gain):
    # Sample paths (exponential Euler-Maruyama, dt = 0.002) from initial errors drawn from
    # N(ebar_0, Sigma_0) against tr(M P): 4.5 standard errors at 10 correlated times (a
    # correct model fails with probability < 1e-4; the weak O(dt) bias measured ~0.3 % of
    # tr(M P), 0.4 standard errors at 512 runs, ~1 at 3072; measured largest |z| 2.0).
    # The ensemble is montecarlo.run_ensemble's, the public path of `montecarlo --gain`.
    s = scenario(DRIFT)
    prediction = filter_error(s, gain, prior=PRIOR)
    observed = eqx.tree_at(lambda x: x.observer, s, AveragedOutputs(gain, PRIOR))
    runs = run_ensemble(observed, runs=RUNS, seed=3, chunk_size=1024)
    assert int(jnp.sum(runs.result != 0)) == 0
    squared = np.asarray(runs.error_norms) ** 2
    standard_error = squared.std(axis=0, ddof=1) / np.sqrt(RUNS)
    z = (squared.mean(axis=0) - np.asarray(prediction.expected_squared_errors)) / standard_error
    assert np.all(np.abs(z[1:]) < 4.5), z
    integrated = np.asarray(runs.integrated_squared_error)
    z_int = (integrated.mean() - float(prediction.integrated_expected_error)) / (
        integrated.std(ddof=1) / np.sqrt(RUNS)
    )
    assert abs(z_int) < 4.5, z_int
    # Power: a model that forgot the prior draws (Sigma_0 = 0) predicts a different
    # E||e||^2, most early on (the prior decays); RUNS must make that gap at least
    # 4.5 + 1.28 standard errors at some save, so that this test catches it with
    # probability >= 0.9. (In the integral it is only ~1.2 standard errors.)
    forgot = np.asarray(filter_error(s, gain).expected_squared_errors)
    gap = np.abs(np.asarray(prediction.expected_squared_errors) - forgot)[1:] / standard_error[1:]
    assert gap.max() > 4.5 + 1.28, gap
    print(f"largest |z| {np.abs(z[1:]).max():.2f}, z_int {z_int:.2f}, power gap {gap.max():.1f}")


@pytest.mark.slow
def test_discrete_kalman_filter_converges_to_the_kalman_bucy_solution():
    # filterpy's discrete Kalman filter, sampling the moving sensors every dt with
    # H_k = C(s(t_k)), R_d = r / dt, F_d = exp(dt F0) and the exact Q_d (Van Loan), against
    # Pi(T): the gap must shrink like dt.
    from filterpy.kalman import KalmanFilter

    s = scenario(DRIFT, t_final=1.0, known_error=False)
    target = np.asarray(filter_error(s, Gain("kalman"), prior=PRIOR).final_covariance)
    observer = Observer(s, banded=False)
    f0 = np.asarray(observer.generator)
    g = np.asarray(observer.process_input)[:, None]
    n = MESH.n_unknowns
    shape, start = s.sensors.shape, np.asarray(s.sensors.positions)
    velocity = np.asarray(DRIFT.knot_velocities[:, 0])
    gaps = []
    for steps in (25, 50, 100):
        dt = s.t_final / steps
        block = np.block([[-f0, g @ g.T], [np.zeros((n, n)), f0.T]]) * dt
        van_loan = scipy.linalg.expm(block)
        transition = van_loan[n:, n:].T
        kf = KalmanFilter(dim_x=n, dim_z=2)
        kf.F, kf.Q = transition, transition @ van_loan[:n, n:]
        kf.P, kf.R = np.asarray(PRIOR).copy(), 0.05 / dt * np.eye(2)
        for k in range(1, steps + 1):
            kf.predict()
            positions = jnp.asarray(start + velocity * k * dt)
            kf.H = np.asarray(output_matrix(MESH, shape, positions))
            kf.update(np.zeros(2))  # the covariance does not depend on the data
        gaps.append(np.abs(kf.P - target).max() / np.abs(target).max())
    assert gaps[2] < 0.6 * gaps[1] < 0.36 * gaps[0], gaps  # first order: ratios ~0.5
    assert gaps[2] < 2e-2, gaps


@pytest.mark.slow
def test_riccati_objective_gradients_match_central_differences():
    # d/ds and d/dv of ∫ tr(M Pi) dt (honest prior: P = Pi) through the fixed-step solve.
    base = scenario(DRIFT, t_final=1.0, known_error=False)

    def objective(positions, velocities):
        s = eqx.tree_at(lambda x: x.sensors.positions, base, positions)
        s = eqx.tree_at(lambda x: x.policy.knot_velocities, s, velocities)
        return filter_error(s, Gain("kalman"), prior=PRIOR).integrated_expected_error

    x, v = jnp.asarray([0.35, 0.65]), jnp.asarray([[0.1], [-0.1]])
    grad_x, grad_v = jax.grad(objective, argnums=(0, 1))(x, v)
    h = 1e-5
    for i in range(2):
        e = jnp.zeros(2).at[i].set(h)
        central = (objective(x + e, v) - objective(x - e, v)) / (2 * h)
        np.testing.assert_allclose(grad_x[i], central, rtol=1e-5)
        ev = jnp.zeros((2, 1)).at[i, 0].set(h)
        central = (objective(x, v + ev) - objective(x, v - ev)) / (2 * h)
        np.testing.assert_allclose(grad_v[i, 0], central, rtol=1e-5)
    assert np.all(np.abs(np.asarray(grad_x)) > 1e-6)  # measured 9.5e-6, 5.6e-6: a signal


@pytest.mark.slow
def test_noise_free_run_is_the_expected_error_without_noise():
    # No noise (q = r = 0: kappa C* does not need r) and no prior: P = e e^T, so tr(M P)
    # is the realised ||e||^2 of the run. Then a law that reads the error (Case 2) runs
    # with the Kalman gain.
    quiet = eqx.tree_at(lambda s: s.noise, scenario(DRIFT), Noise(0.0, 0.0))
    run = simulate_filter(quiet, Gain("scaled", 3.0))
    expected = filter_error(quiet, Gain("scaled", 3.0))
    # Two fixed-step solves (of E and of P = E E^T), each ~1e-8 from exact: measured 8e-9.
    np.testing.assert_allclose(run.error_norms**2, expected.expected_squared_errors, rtol=1e-7)
    np.testing.assert_allclose(
        run.integrated_squared_error, expected.integrated_expected_error, rtol=1e-7
    )
    case2 = simulate_filter(scenario(LyapunovGuidance(1.0)), Gain("kalman"), prior=PRIOR)
    assert int(case2.result) == 0 and np.all(np.isfinite(case2.error_norms))
    assert float(jnp.ptp(case2.sensor_positions[:, 0])) > 1e-3  # the law moved the sensor


@pytest.mark.slow
def test_gain_scale_is_traced_and_differentiable():
    # One compiled filter for every kappa (scale is an array leaf), vmap over kappa equals
    # the single runs, and d/dkappa of ∫ tr(M P) dt matches central differences.
    s = scenario(DRIFT, t_final=1.0, known_error=False)

    def objective(kappa):
        return filter_error(s, Gain("scaled", kappa), prior=PRIOR).integrated_expected_error

    kappas = jnp.asarray([0.5, 2.0, 8.0])
    batched = jax.vmap(objective)(kappas)
    single = [float(objective(float(k))) for k in kappas]
    np.testing.assert_allclose(batched, single, rtol=1e-12)
    assert single[0] != single[1] != single[2]
    h = 1e-5
    for kappa in (0.5, 8.0):
        central = (objective(kappa + h) - objective(kappa - h)) / (2 * h)
        np.testing.assert_allclose(jax.grad(objective)(kappa), central, rtol=1e-6)
    with pytest.raises(ValueError, match=r"gain_scale='big' is invalid"):
        Gain("scaled", "big")


@pytest.mark.slow
def test_receding_horizon_plans_on_the_kalman_filters_own_prediction():
    # The first plan of the receding horizon (from rest, t = 0) must be Adam on the Kalman
    # filter's predicted ∫ tr(M Pi) dt over the horizon: replayed here with optax on
    # filter_error of a scenario that ends at the horizon (independent step grids, so the
    # two agree to the solves' accuracy, not bit for bit).
    import optax

    from jaxsense import RecedingHorizonGuidance, plan_filter

    rhc = RecedingHorizonGuidance(
        max_speed=0.2, update_period=0.5, horizon_updates=2, iterations=4, learning_rate=0.3
    )
    s = eqx.tree_at(lambda x: x.policy, scenario(t_final=1.0, known_error=False), rhc)
    planned = np.asarray(plan_filter(s, Gain("kalman"), PRIOR).knot_velocities)
    horizon = scenario(t_final=1.0, known_error=False)

    def predicted(u):
        path = OpenLoopGuidance(0.2 * jnp.tanh(u), 0.5, 0.0)
        moved = eqx.tree_at(lambda x: x.policy, horizon, path)
        return filter_error(moved, Gain("kalman"), prior=PRIOR).integrated_expected_error

    u = jnp.zeros((2, 3))
    optimizer = optax.adam(0.3)
    state = optimizer.init(u)
    for _ in range(4):
        updates, state = optimizer.update(jax.grad(predicted)(u), state, u)
        u = optax.apply_updates(u, updates)
    replayed = np.asarray(0.2 * jnp.tanh(u))
    np.testing.assert_allclose(planned[:, :2], replayed[:, :2], rtol=1e-4, atol=1e-8)
    assert np.abs(planned).max() > 0.01  # the plan moves
    # filter_error follows the Kalman plan (not the C* plan of jaxsense.plan).
    followed = eqx.tree_at(lambda x: x.policy, s, plan_filter(s, Gain("kalman"), PRIOR))
    np.testing.assert_allclose(
        filter_error(s, Gain("kalman"), prior=PRIOR).integrated_expected_error,
        filter_error(followed, Gain("kalman"), prior=PRIOR).integrated_expected_error,
        rtol=1e-12,
    )
