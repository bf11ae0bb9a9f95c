"""The expected-error objective: the Lyapunov equation of the error's second moment."""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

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
from jaxsense._covariance import initial_second_moment, predict, time_invariant_interval
from jaxsense.montecarlo import run_ensemble

# Gauss points exact for the quartic Q(s) entries on the flat part; 16 elements keep the
# n x n equation cheap while leaving the sensor support a few elements wide.
MESH = Mesh(16, quadrature_order=4)
PATH = OpenLoopGuidance([[0.1, -0.15, 0.05], [-0.1, 0.0, 0.2]], 0.5)  # knots at 0, 0.5, 1
NOISE = Noise(0.05, 0.05, time_step=0.005)  # strong, so the noise part is tested


FIXED = FixedGuidance()


def scenario(policy=FIXED, noise=None, positions=(0.35, 0.65)) -> Scenario:
    return Scenario(
        Sensors(jnp.asarray(positions)),
        mesh=MESH,
        policy=policy,
        t_final=1.0,
        num_saves=11,
        noise=noise,
    )


@pytest.mark.slow
@pytest.mark.parametrize("policy", [FixedGuidance(), PATH], ids=["fixed", "open-loop"])
def test_without_noise_the_expected_error_is_the_realised_error(policy):
    # P(0) = e0 e0^T and S = 0 give P(t) = e(t) e(t)^T: tr(M P) = ||e||^2 exactly.
    # Both solves adaptive at rtol 1e-10 (the default fixed-step methods are accurate to
    # ~1e-8 only: test_the_modal_solver_converges_at_fourth_order below).
    adaptive = eqx.tree_at(lambda s: s.solver, scenario(policy), SolverSettings("tsit5"))
    run = simulate(adaptive)
    expected = expected_error(adaptive)
    tolerance = {"rtol": 1e-8}  # two adaptive solves at rtol 1e-10
    np.testing.assert_allclose(
        expected.integrated_expected_error, run.integrated_squared_error, **tolerance
    )
    np.testing.assert_allclose(expected.expected_squared_errors, run.error_norms**2, **tolerance)
    # The open-loop velocity has kinks at its knots; the step controller crosses them to
    # ~1e-8 (measured 8e-9), differently in the two solves.
    np.testing.assert_allclose(expected.sensor_positions, run.sensor_positions, atol=5e-8)
    e = run.errors[-1]
    np.testing.assert_allclose(expected.final_covariance, jnp.outer(e, e), atol=1e-11)


def test_covariance_field_is_the_lyapunov_equation():
    # One evaluation against the dense formula F P + P F^T + S with F = M^-1 (A - Q(s)).
    noisy = scenario(noise=NOISE)
    observer = Observer(noisy)
    n = MESH.n_unknowns
    root = jax.random.normal(jax.random.key(0), (n, n))
    p = root @ root.T
    positions = jnp.asarray([0.3, 0.62])
    rate = observer.covariance_field(
        0.0, {"covariance": p, "positions": positions, "cost": 0.0}, None
    )
    from jaxsense import assemble_observer_gain, assemble_system

    mass = observer.mass.to_dense()
    drift = jnp.linalg.solve(
        mass,
        assemble_system(MESH, noisy.process)
        - assemble_observer_gain(MESH, noisy.sensors.shape, positions).to_dense(),
    )
    inputs = jnp.concatenate(
        [observer.process_input[:, None], observer.measurement_inputs(positions)], axis=1
    )
    reference = drift @ p + p @ drift.T + inputs @ inputs.T
    np.testing.assert_allclose(rate["covariance"], reference, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(rate["cost"], jnp.trace(mass @ p), rtol=1e-13)
    np.testing.assert_array_equal(rate["positions"], 0.0)


def test_modal_rest_is_the_lyapunov_equation():
    # The modal form of covariance.ModalBasis, one evaluation: with P = V P~ V^T,
    # V [(lambda_i + lambda_j) P~_ij + rest(P~)] V^T is the nodal Lyapunov rate.
    from jaxsense._covariance import ModalBasis, _ModalRest

    noisy = scenario(PATH, NOISE)
    observer = Observer(noisy)
    basis = ModalBasis(observer)
    n = MESH.n_unknowns
    root = jax.random.normal(jax.random.key(1), (n, n))
    p = root @ root.T
    y = {"covariance": p, "positions": jnp.asarray([0.3, 0.62]), "cost": 0.0}
    nodal = observer.covariance_field(0.3, y, None)
    modal_p = basis.to_modal(p, observer.mass)
    lam = basis.eigenvalues
    rest = _ModalRest(observer, basis)(0.3, {**y, "covariance": modal_p}, None)
    rate = basis.from_modal((lam[:, None] + lam[None, :]) * modal_p + rest["covariance"])
    scale = jnp.max(jnp.abs(nodal["covariance"]))
    np.testing.assert_allclose(rate, nodal["covariance"], atol=1e-12 * scale)
    np.testing.assert_allclose(rest["cost"], nodal["cost"], rtol=1e-12)  # tr(P~) = tr(M P)
    np.testing.assert_allclose(rest["positions"], nodal["positions"], rtol=1e-14)
    # V is M-orthonormal, so the basis is as well conditioned as M.
    np.testing.assert_allclose(
        basis.vectors.T @ observer.mass.to_dense() @ basis.vectors, jnp.eye(n), atol=1e-12
    )


@pytest.mark.slow
def test_the_modal_solver_converges_at_fourth_order():
    # The default fixed-step covariance solve (DiagonalExponentialRK in the modal basis)
    # against Tsit5 at rtol 1e-12 in the nodal basis, with noise and a moving path.
    base = scenario(PATH, NOISE)
    tight = expected_error(
        eqx.tree_at(lambda s: s.solver, base, SolverSettings("tsit5", 1e-12, 1e-14))
    )
    reference = np.asarray(tight.expected_squared_errors[1:])
    errors = []
    for dt in (0.1, 0.05, 0.025):
        run = expected_error(eqx.tree_at(lambda s: s.solver, base, SolverSettings(dt=dt)))
        errors.append(np.max(np.abs(run.expected_squared_errors[1:] / reference - 1)))
    orders = np.log2(np.asarray(errors[:-1]) / np.asarray(errors[1:]))
    assert np.all(orders > 3.5), (errors, orders)  # measured 4.1, 4.1
    assert errors[-1] < 1e-7, errors  # at the default step: measured 1.9e-8 (n = 16)


MC_RUNS = 1024


@pytest.mark.slow
@pytest.mark.parametrize("policy", [FixedGuidance(), PATH], ids=["fixed", "open-loop"])
def test_expected_error_matches_the_monte_carlo_ensemble(policy):
    noisy = scenario(policy, NOISE)
    prediction = expected_error(noisy)
    ensemble = run_ensemble(noisy, runs=MC_RUNS, seed=11, chunk_size=512)
    assert int(jnp.sum(ensemble.result != 0)) == 0
    squared = np.asarray(ensemble.error_norms) ** 2
    mean = squared.mean(axis=0)
    standard_error = squared.std(axis=0, ddof=1) / np.sqrt(MC_RUNS)
    # 4.5 standard errors on each of 10 correlated times: a correct model fails < 1e-4.
    z = np.abs(mean[1:] - np.asarray(prediction.expected_squared_errors[1:])) / standard_error[1:]
    assert np.all(z < 4.5), z
    integrated = np.asarray(ensemble.integrated_squared_error)
    z_int = abs(integrated.mean() - float(prediction.integrated_expected_error)) / (
        integrated.std(ddof=1) / np.sqrt(MC_RUNS)
    )
    assert z_int < 4.5, z_int
    # The noise must matter, or the test would only repeat the noise-free identity.
    noise_free = float(expected_error(scenario(policy)).integrated_expected_error)
    gap = float(prediction.integrated_expected_error) - noise_free
    assert gap > 10 * integrated.std(ddof=1) / np.sqrt(MC_RUNS)


@pytest.mark.slow
def test_initial_covariance_adds_its_propagated_trace():
    # Linearity: P0 = e0 e0^T + Sigma0 adds the expected error of Sigma0 alone.
    n = MESH.n_unknowns
    sigma = 1e-3 * jnp.eye(n)
    base = scenario()
    zero_ic = eqx.tree_at(
        lambda s: s.process, base, type(base.process)(initial_condition=lambda x: 0 * x)
    )
    both = expected_error(base, initial_covariance=sigma).integrated_expected_error
    parts = (
        expected_error(base).integrated_expected_error
        + expected_error(zero_ic, initial_covariance=sigma).integrated_expected_error
    )
    np.testing.assert_allclose(both, parts, rtol=1e-8)
    np.testing.assert_allclose(initial_second_moment(zero_ic, sigma), sigma, atol=0)


def test_expected_error_gradient_matches_central_differences():
    noisy = scenario(noise=NOISE)

    def objective(positions):
        s = eqx.tree_at(lambda x: x.sensors.positions, noisy, positions)
        return expected_error(s).integrated_expected_error

    x = jnp.asarray([0.35, 0.65])
    grad = jax.grad(objective)(x)
    h = 1e-5
    for i in range(2):
        e = jnp.zeros(2).at[i].set(h)
        central = (objective(x + e) - objective(x - e)) / (2 * h)
        np.testing.assert_allclose(grad[i], central, rtol=1e-5)  # O(h^2) + solver noise
    assert np.all(np.abs(np.asarray(grad)) > 1e-4)  # a real signal, not a flat objective


@pytest.mark.slow
def test_batched_gradients_equal_member_gradients():
    # vmap of grad through the fixed-step modal solve, against one member at a time.
    noisy = scenario(PATH, NOISE)

    def objective(positions):
        s = eqx.tree_at(lambda x: x.sensors.positions, noisy, positions)
        return expected_error(s).integrated_expected_error

    batch = jnp.asarray([[0.3, 0.6], [0.4, 0.7], [0.5, 0.55]])
    batched = jax.vmap(jax.grad(objective))(batch)
    single = jnp.stack([jax.grad(objective)(b) for b in batch])
    np.testing.assert_allclose(batched, single, rtol=1e-8, atol=1e-12)
    assert np.all(np.abs(np.asarray(single)) > 1e-5)


def test_expected_error_is_jit_and_vmap_consistent():
    noisy = scenario(noise=NOISE)

    def objective(positions):
        s = eqx.tree_at(lambda x: x.sensors.positions, noisy, positions)
        return expected_error(s).integrated_expected_error

    batch = jnp.asarray([[0.3, 0.6], [0.4, 0.7], [0.5, 0.55]])
    vmapped = jax.vmap(objective)(batch)
    single = jnp.stack([objective(b) for b in batch])
    np.testing.assert_allclose(vmapped, single, rtol=1e-8)  # batched kernels round differently


@pytest.mark.parametrize(
    "policy",
    [LyapunovGuidance(1.0), SwitchingGuidance(0.5)],
    ids=["case2", "case1"],
)
def test_policies_that_read_the_measurements_are_refused(policy):
    with pytest.raises(ValueError, match="depends on the measured error"):
        expected_error(scenario(policy))


def test_initial_covariance_shape_is_checked():
    with pytest.raises(ValueError, match=r"initial_covariance has shape \(3, 3\): need \(15, 15\)"):
        expected_error(scenario(), initial_covariance=jnp.eye(3))


def test_time_invariant_interval_matches_scipy_quadrature():
    # (Phi, Q, W, c) of P' = F P + P F^T + S over one interval, against SciPy's expm and
    # adaptive quadrature, for a stiff, non-normal F (rates -0.5 ... -600: the fast ones
    # would overflow a Van Loan block exponential, exp(600 * 0.05) ~ 1e13).
    rng = np.random.default_rng(3)
    n, interval = 6, 0.05
    rates = -np.geomspace(0.5, 600.0, n)
    basis = np.eye(n) + 0.3 * rng.standard_normal((n, n))
    generator = basis @ np.diag(rates) @ np.linalg.inv(basis) + 2.0 * rng.standard_normal((n, n))
    columns = rng.standard_normal((n, 2))
    forcing = columns @ columns.T
    phi, q, w, c = time_invariant_interval(
        jnp.asarray(generator), jnp.asarray(forcing), jnp.asarray(interval)
    )

    def flow(t):
        return scipy.linalg.expm(t * generator)

    quad = functools.partial(
        scipy.integrate.quad_vec, a=0.0, b=interval, epsabs=1e-15, epsrel=1e-12
    )
    q_ref = quad(lambda t: flow(t) @ forcing @ flow(t).T)[0]
    w_ref = quad(lambda t: flow(t).T @ flow(t))[0]
    # c = ∫_0^D tr Q(t) dt = ∫_0^D (D - t) tr(exp(tF) S exp(tF^T)) dt
    c_ref = quad(lambda t: (interval - t) * np.trace(flow(t) @ forcing @ flow(t).T))[0]
    np.testing.assert_allclose(phi, flow(interval), rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(q, q_ref, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(w, w_ref, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(c, c_ref, rtol=1e-9)


def test_fixed_sensors_are_solved_exactly_whatever_the_solver():
    # Fixed sensors take the exact save-to-save map (predict_fixed) with any solver
    # settings: equal to the Lyapunov equation time-stepped by Tsit5 at rtol 1e-12 in the
    # nodal basis (`predict`, what moving sensors get), and independent of the settings.
    base = scenario(noise=NOISE)
    tsit5 = SolverSettings("tsit5", 1e-12, 1e-14)
    observer = Observer(eqx.tree_at(lambda s: s.solver, base, tsit5))
    end, (traces, _), (steps, result) = predict(
        observer,
        tsit5,
        0.0,
        base.t_final,
        initial_second_moment(base),
        base.sensors.positions,
        base.save_times(),
    )
    assert int(result) == 0 and int(steps) > 10 * base.num_saves  # really time-stepped
    for settings in (SolverSettings(dt=0.1), SolverSettings(dt=0.025), tsit5):
        run = expected_error(eqx.tree_at(lambda s: s.solver, base, settings))
        np.testing.assert_allclose(run.expected_squared_errors, traces, rtol=1e-10)
        np.testing.assert_allclose(run.integrated_expected_error, end["cost"], rtol=1e-10)
        np.testing.assert_allclose(run.final_covariance, end["covariance"], atol=1e-13)
        fixed = np.broadcast_to(base.sensors.positions, run.sensor_positions.shape)
        np.testing.assert_allclose(run.sensor_positions, fixed, atol=0)
        assert int(run.num_steps) == base.num_saves - 1 and bool(run.succeeded)
