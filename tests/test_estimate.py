"""The field from recorded data (`jaxsense.estimate`, `log_likelihood`, `draw_data`) and
`jaxsense estimate` on the two committed example data sets.

The sampled-data filter is checked against an established discrete Kalman filter
(filterpy, on a sampled model built here independently with SciPy's `expm`), against the
continuous-time filters it discretises (first-order convergence of `tr(M P)` to the
Riccati/Lyapunov solution of `expected_error` as the sampling step halves), by its
innovations (standard normal and white on data drawn from its own model), and its
log-likelihood's gradient against central differences. Slow tier: every test compiles a
filter.
"""

from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import jaxsense as js
from jaxsense.cli import main

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow

MESH = js.Mesh(8)
PRIOR = js.squared_exponential_prior(MESH)


def scenario(gain=js.KALMAN, t_final=1.0, positions=(0.3, 0.7)) -> js.Scenario:
    return js.Scenario(
        js.Sensors(list(positions)), mesh=MESH, t_final=t_final, num_saves=5,
        noise=js.Noise(1e-3, 1e-3),
        observer=js.AveragedOutputs(gain, PRIOR, initial_state="prior"),
    )  # fmt: skip


@pytest.fixture(scope="module")
def drawn():
    sc = scenario()  # 21 samples: the shapes of the other tests' filters, compiled once
    data, truth = js.draw_data(sc, jax.random.key(3), 0.05)
    return sc, data, truth, js.estimate(sc, data)


def test_the_kalman_filter_is_filterpys_on_the_same_sampled_model(drawn):
    from filterpy.kalman import KalmanFilter

    sc, data, _, run = drawn
    step = data.step
    observer = js.Observer(sc, banded=False)
    f = np.asarray(observer.generator)
    g = np.asarray(observer.process_input)[:, None]
    n = f.shape[0]
    # Van Loan's block exponential: expm([[-F, g g^T], [0, F^T]] D) = [[., Phi^-1 Q], [0, Phi^T]]
    block = np.block([[-f, g @ g.T], [np.zeros((n, n)), f.T]]) * step
    e = scipy.linalg.expm(block)
    phi, q = e[n:, n:].T, e[n:, n:].T @ e[:n, n:]
    outputs = jax.jit(jax.vmap(lambda s: js.output_matrix(MESH, sc.sensors.shape, s)))
    cs = np.asarray(outputs(jnp.asarray(data.positions)))
    kf = KalmanFilter(dim_x=n, dim_z=2)
    kf.x, kf.P, kf.F, kf.Q = np.zeros((n, 1)), np.asarray(PRIOR), phi, 0.5 * (q + q.T)
    total, states, bounds = 0.0, [], []
    mass = np.asarray(observer.mass.to_dense())
    for i in range(data.times.size):
        if i:
            kf.predict()
        kf.update(data.outputs[i][:, None], R=1e-3 / step * np.eye(2), H=cs[i])
        total += kf.log_likelihood
        states.append(kf.x[:, 0].copy())
        bounds.append(np.sqrt(np.trace(mass @ kf.P)))
    # float64 through two discretisations (scaling-and-doubling against SciPy's expm) and
    # two filters (filterpy's Joseph form and log-likelihood): agreement to ~1e-9.
    np.testing.assert_allclose(np.asarray(run.estimates), states, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(np.asarray(run.error_bounds), bounds, rtol=1e-8)
    assert float(run.log_likelihood) == pytest.approx(total, rel=1e-9)


def test_over_draws_the_bound_is_the_expected_error_and_the_innovations_are_white_normal():
    # On data drawn from its own model (an honest prior), the Kalman filter's
    # E||x_i - xhat_i||^2_M = tr(M P_i): the mean over R independent draws at t = 0.5 and
    # t = 1 within 4 standard errors of that mean (estimated from the draws); and its
    # standardised innovations nu_i / sqrt(S_i,kk) are N(0, 1) and white: 4 standard errors
    # on their mean, variance and lag-one correlation (false alarms ~1e-4 each).
    sc, runs = scenario(), 100
    mass = np.asarray(js.assemble_mass(MESH).to_dense())
    squared, z = [], []
    for r in range(runs):
        data, truth = js.draw_data(sc, jax.random.key(100 + r), 0.05)
        run = js.estimate(sc, data)
        error = np.asarray(truth - run.estimates)[[10, 20]]
        squared.append(np.einsum("ki,ij,kj->k", error, mass, error))
        z.append(np.asarray(run.standardized_innovations))
    squared, z = np.array(squared), np.array(z)  # (R, 2), (R, k, m)
    bound = np.asarray(run.error_bounds)[[10, 20]] ** 2  # the same for every draw
    standard_error = squared.std(axis=0, ddof=1) / np.sqrt(runs)
    assert np.all(np.abs(squared.mean(axis=0) - bound) < 4 * standard_error), (
        squared.mean(axis=0), bound, standard_error)  # fmt: skip
    count = z.size
    assert abs(z.mean()) < 4 / np.sqrt(count)
    assert abs(z.var() - 1) < 4 * np.sqrt(2 / count)
    lagged = z[:, 1:] * z[:, :-1]
    assert abs(lagged.mean()) < 4 / np.sqrt(lagged.size)


def fixed_sensors(step, t_final=1.0, positions=(0.3, 0.7)) -> js.SensorData:
    # Zero outputs: the filter's covariance does not depend on the measurements.
    times = np.arange(np.rint(t_final / step) + 1) * step
    m = len(positions)
    return js.SensorData.from_rows(
        time=np.repeat(times, m), sensor=np.tile(np.arange(m), times.size),
        position=np.tile(positions, times.size), output=np.zeros(times.size * m),
        length=1.0, half_width=0.1,
    )  # fmt: skip


@pytest.mark.parametrize("gain", [js.KALMAN, js.Gain("scaled", 3.0)], ids=["kalman", "scaled"])
def test_the_sampled_filter_converges_to_the_continuous_one_at_first_order(gain):
    # The sampled model's tr(M P) against the continuous filter's (the Riccati equation,
    # or the Lyapunov equation of a fixed gain), at t = 0.25, 0.5, 0.75, 1: halving the
    # step halves the difference (measured order 1 +- 0.3, the usual pre-asymptotic band).
    sc = scenario(gain)
    continuous = np.asarray(js.expected_error(sc).expected_squared_errors)[1:]
    differences = []
    for step in (0.05, 0.025):
        bounds = np.asarray(js.estimate(sc, fixed_sensors(step)).error_bounds) ** 2
        at_saves = bounds[np.rint(np.linspace(0, 1, 5)[1:] / step).astype(int)]
        differences.append(np.abs(at_saves - continuous) / continuous)
    assert np.all(differences[0] < 1e-2)
    order = np.log2(differences[0] / differences[1])
    assert np.all((0.7 < order) & (order < 1.3)), order


def test_the_log_likelihood_gradient_matches_central_differences_also_under_vmap(drawn):
    # d log p / d(a1, a2, r): the learning objective of issue 31 item 3, through the
    # sampled model (scaling-and-doubling exponential) and the filter.
    sc, data, _, _ = drawn

    def objective(theta):
        s = eqx.tree_at(
            lambda s: (s.process.diffusion, s.process.advection, s.noise.measurement_intensity),
            sc, (theta[0], theta[1], theta[2]),
        )  # fmt: skip
        return js.log_likelihood(s, data)

    theta = jnp.array([5e-3, 0.15, 1e-3])
    gradient = np.asarray(jax.grad(objective)(theta))
    steps = jnp.array([1e-6, 1e-5, 1e-7])
    shifts = jnp.concatenate([jnp.diag(steps), -jnp.diag(steps)])
    # The six shifted likelihoods in one vmapped call (the replications of item 3 batch
    # like this), the same as one by one.
    values = np.asarray(jax.vmap(objective)(theta + shifts))
    assert values[0] == pytest.approx(float(objective(theta + shifts[0])), rel=1e-12)
    central = (values[:3] - values[3:]) / (2 * np.asarray(steps))
    # float64 central differences at these steps: ~1e-6 relative
    np.testing.assert_allclose(gradient, central, rtol=1e-5)


def test_the_committed_examples_run_through_the_command_line(tmp_path, capsys):
    # The data set drawn by jaxsense (examples/make_data.py, seed and true parameters in
    # its header) and the one written by plain NumPy (examples/numpy_data.py).
    for name, rows in (("line_example.csv", 202), ("numpy_example.csv", 40)):
        path = ROOT / "examples" / "data" / name
        out = tmp_path / name
        assert main(["estimate", "--data", str(path), "--out", str(out), "--elements", "8",
                     "--no-progress"]) == 0  # fmt: skip
        assert f"from {rows} rows" in capsys.readouterr().out
        files = np.load(out / "estimate.npz")
        data = js.read_data(path)
        assert files["estimate"].shape == (data.times.size, 9)  # nodes 0 ... 1
        assert np.all(files["estimate"][:, [0, -1]] == 0.0)  # Dirichlet
        assert files["innovations"].shape == data.outputs.shape
        assert np.all(np.diff(files["error_bound"]) < 0.01)  # no blow-up
        # The command line's log-likelihood is the library's on the same data and model
        # (the scenario built as the command builds it: its compiled filter is reused).
        mesh = js.Mesh(8)
        sc = js.Scenario(
            js.Sensors(jnp.asarray(data.positions[0]), js.SmoothedBox(0.1, 0.6)), mesh=mesh,
            noise=js.Noise(1e-3, 1e-3),
            observer=js.AveragedOutputs(js.KALMAN, js.squared_exponential_prior(mesh)),
        )  # fmt: skip
        assert float(files["log_likelihood"]) == pytest.approx(
            float(js.estimate(sc, data).log_likelihood), rel=1e-12
        )
        assert (out / "estimate.png").stat().st_size > 0 and (out / "estimate.json").exists()
    # The outputs exist: without --force nothing is overwritten, before any compute.
    assert main(["estimate", "--data", str(path), "--out", str(out), "--no-progress"]) == 2
    assert "refusing to overwrite" in capsys.readouterr().err


def test_estimate_refuses_a_scenario_it_cannot_serve():
    data = fixed_sensors(0.1, t_final=0.2)
    with pytest.raises(ValueError, match=r"observer=DistributedOutputs\(\) is invalid"):
        js.estimate(js.Scenario(js.Sensors([0.5]), mesh=MESH, noise=js.Noise()), data)
    with pytest.raises(ValueError, match=r"measurement_intensity=0\.0 is invalid"):
        js.estimate(eqx.tree_at(lambda s: s.noise, scenario(), js.Noise(1e-3, 0.0)), data)
    with pytest.raises(js.DataError, match=r"length=1 differs from the scenario's mesh"):
        js.estimate(eqx.tree_at(lambda s: s.mesh, scenario(), js.Mesh(8, 2.0)), data)
    with pytest.raises(ValueError, match=r"policy=LyapunovGuidance is invalid for draw_data"):
        js.draw_data(eqx.tree_at(lambda s: s.policy, scenario(), js.LyapunovGuidance()),
                     jax.random.key(0), 0.1)  # fmt: skip


def test_a_known_source_enters_the_sampled_model_exactly():
    # u_i = ∫_0^D exp((D - t) F0) M^-1 b(t_i + t) dt, the source's input over a sampling
    # step: for a source constant in time, D phi1(D F0) M^-1 b = F0^-1 (Phi - I) M^-1 b
    # (SciPy's expm and solve, to rounding); for one that varies, SciPy's Radau on
    # X' = F0 X + M^-1 b(t) from X = 0 (the substeps' quadratic rule: measured 2e-11,
    # falling 16x per halving of the substep).
    # And the filter is affine in it: the estimate of data drawn with the source is the
    # source-free filter's on the outputs less the source's response, plus that response.
    import scipy.integrate

    from jaxsense._estimate import source_inputs

    def varying(xi, t):
        return jnp.exp(-50.0 * (xi - 0.3) ** 2) * (1.0 + jnp.sin(3.0 * t))

    step = 0.05
    times = jnp.array([0.0, 0.4])
    for source in (lambda xi, t: varying(xi, 0.0) + 0 * t, varying):
        sc = eqx.tree_at(lambda s: s.process, scenario(), js.Process(source=source))
        observer = js.Observer(sc, banded=False)
        f = np.asarray(observer.generator)
        inputs = np.asarray(source_inputs(observer, times, step))
        for t, u in zip(np.asarray(times), inputs, strict=True):
            if source is varying:

                def rate(s, x, f=f, observer=observer):
                    return f @ x + np.asarray(observer.solve_mass(observer.source_load(s)))

                reference = scipy.integrate.solve_ivp(
                    rate, (t, t + step), np.zeros(f.shape[0]), method="Radau", rtol=1e-12,
                    atol=1e-14,
                ).y[:, -1]  # fmt: skip
                np.testing.assert_allclose(u, reference, rtol=0, atol=1e-9 * np.abs(u).max())
            else:
                load = np.asarray(observer.solve_mass(observer.source_load(t)))
                growth = scipy.linalg.expm(step * f) - np.eye(f.shape[0])
                exact = np.linalg.solve(f, growth @ load)
                np.testing.assert_allclose(u, exact, rtol=0, atol=1e-12 * np.abs(u).max())
    # One key draws the same noise and prior draw with and without the source: the truth
    # moves by the source's response R_i, the outputs by C_i R_i, and the filter, linear in
    # the data and the input with a gain that reads neither, moves by R_i too; the
    # innovations and the likelihood do not move.
    free = eqx.tree_at(lambda s: s.process, sc, js.Process())
    data, truth = js.draw_data(sc, jax.random.key(5), step)
    data0, truth0 = js.draw_data(free, jax.random.key(5), step)
    response = np.asarray(truth - truth0)
    assert np.abs(response).max() > 0.01
    with_source, without = js.estimate(sc, data), js.estimate(free, data0)
    np.testing.assert_allclose(
        np.asarray(with_source.estimates - without.estimates), response, rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(with_source.innovations, without.innovations, atol=1e-12)
    assert float(with_source.log_likelihood) == pytest.approx(float(without.log_likelihood))
