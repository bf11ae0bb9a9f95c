"""The field from recorded data in the plane (`jaxsense.estimate`, `log_likelihood`,
`draw_data` on a plane scenario) and `jaxsense estimate` on the committed plane example.

The filter is the line's sampled-data filter on the plane filter's block of lowest modes
(`plane._sampled.BlockModel`). It is checked against filterpy's `KalmanFilter` on the same
block model built here independently (SciPy's `expm` of Van Loan's block matrix); with every
mode kept, its own bound `tr(M P)` is its mean squared error over draws of the full model and
its innovations are standard normal; with fewer modes its bound misses what the block
neglects (measured in docs/plane_estimate.json). Fast: the refusals before any compute and
the disc's energy; slow: everything that compiles a filter.
"""

from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import jaxsense as js
from jaxsense import plane
from jaxsense.cli import main
from jaxsense.data import disc_energy
from jaxsense.plane._sampled import block_model

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "data" / "plane_example.csv"
GRID = plane.Grid(8, 8)


def scenario(modes=(3, 3), gain=js.KALMAN, honest=True, grid=GRID, t_final=1.0) -> js.Scenario:
    return js.Scenario(
        plane.Sensors([(0.3, 0.4), (0.65, 0.6)]), mesh=grid, t_final=t_final,
        noise=plane.PlaneNoise(1e-3, 1e-3),
        observer=js.AveragedOutputs(gain, 1e-2, initial_state="prior" if honest else "paper"),
        solver=plane.SolverSettings(modes=modes),
    )  # fmt: skip


def plane_rows(step=0.1, count=3, positions=((0.3, 0.4), (0.65, 0.6)), length=1.0):
    times = np.arange(count) * step
    m = len(positions)
    return js.SensorData.from_rows(
        time=np.repeat(times, m), sensor=np.tile(np.arange(m), count).astype(str),
        position=np.tile(np.asarray(positions), (count, 1)), output=np.zeros(count * m),
        space="plane", length=length, half_width=0.1,
    )  # fmt: skip


# --- fast: refusals before any compute ----------------------------------------------------


def test_the_disc_energy_is_the_radial_boxs_integral_of_c_squared():
    box = plane.RadialSmoothedBox(0.1, 0.6)
    rho = np.linspace(0.0, 0.1, 20001)
    numeric = np.trapezoid(np.asarray(box(rho, 0.0)) ** 2 * 2 * np.pi * rho, rho)
    assert disc_energy(0.1, 0.6) == pytest.approx(numeric, rel=1e-7)  # trapezoid, 2e4 cells


def test_estimate_refuses_plane_data_it_cannot_serve_before_any_compute():
    data = plane_rows()
    line = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), noise=js.Noise(),
                       observer=js.AveragedOutputs())  # fmt: skip
    with pytest.raises(ValueError, match=r"space='plane' with a 1-D scenario is invalid"):
        js.estimate(line, data)
    with pytest.raises(ValueError, match=r"observer=DistributedOutputs\(\) is invalid"):
        js.estimate(js.Scenario(plane.Sensors(), mesh=GRID, noise=plane.PlaneNoise()), data)
    wide = scenario(grid=plane.Grid(8, 8, 2.0, 2.0))
    with pytest.raises(js.DataError, match=r"length=1 differs from the scenario's grid lx=2"):
        js.log_likelihood(wide, data)
    adjoint = js.Scenario(
        plane.Sensors(), mesh=GRID, observer=js.AveragedOutputs(js.Gain("adjoint"))
    )
    with pytest.raises(ValueError, match=r"measurement_intensity=None is invalid"):
        js.estimate(adjoint, data)
    with pytest.raises(js.DataError, match=r"sampling step 0\.1 is too long for the scaled"):
        js.estimate(scenario(gain=js.Gain("scaled", 1000.0)), data)
    designed = eqx.tree_at(lambda s: s.policy, scenario(), plane.LyapunovGuidance())
    with pytest.raises(ValueError, match=r"policy=LyapunovGuidance is invalid for draw_data"):
        js.draw_data(designed, jax.random.key(0), 0.1)
    with pytest.raises(ValueError, match=r"sample_step=0\.3 is invalid in the plane"):
        js.draw_data(scenario(), jax.random.key(0), 0.3)
    with pytest.raises(ValueError, match=r"grid 64 x 64 is invalid for draw_data"):
        js.draw_data(scenario(grid=plane.Grid(64, 64)), jax.random.key(0), 0.1)


def test_the_committed_plane_example_is_valid_data_with_its_truth_in_the_header():
    data = js.read_data(EXAMPLE)
    assert data.space == "plane" and data.sensors == ("0", "1") and data.num_rows == 82
    assert data.positions.shape == (41, 2, 2) and data.step == pytest.approx(0.05)
    assert data.metadata["seed"] == "0" and data.metadata["true_measurement_noise"] == "1e-05"


def test_the_command_line_refuses_bad_plane_runs_before_any_compute(tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["identify", "--data", str(EXAMPLE), "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "--parameters: parameter 'advection' is invalid in the plane" in err
    assert not out.exists()
    bad = tmp_path / "bad.csv"
    text = EXAMPLE.read_text().replace("0.0,1,0.6,0.6,", "0.0,1,0.6,0.95,", 1)
    bad.write_text(text)
    code = main(["estimate", "--data", str(bad), "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "row 2: position_2 0.95 puts sensor '1''s support" in err, err
    assert not out.exists()


# --- slow: the filter ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def drawn():
    # The structure of the command line's scenario on the committed example's first 11
    # samples with --grid 8 --modes 3 3 (the estimate starts at zero): compiled once.
    sc = scenario(honest=False, t_final=0.5)
    data, truth = js.draw_data(sc, jax.random.key(5), 0.05)
    return sc, data, truth, js.estimate(sc, data)


def van_loan(f, forcing, step):
    n = f.shape[0]
    e = scipy.linalg.expm(np.block([[-f, forcing], [np.zeros((n, n)), f.T]]) * step)
    phi = e[n:, n:].T
    return phi, phi @ e[:n, n:]


@pytest.mark.slow
def test_the_block_filter_is_filterpys_on_the_same_sampled_block_model(drawn):
    from filterpy.kalman import KalmanFilter

    sc, data, _, run = drawn
    kx, ky = 3, 3
    step, r = data.step, 1e-3
    # The block model from the plane's pieces, assembled here: F_r = diag(rates) - M^-1 Adv
    # on the block, the process noise q g on its modes, H_r from the sensors' windows.
    rates = np.asarray(GRID.diffusion_rates(5e-3, 3e-3))[:kx, :ky].reshape(-1)
    advection = np.asarray(plane._filtering.modal_advection(
        GRID, plane.ConstantWind().operator(GRID), (kx, ky)))  # fmt: skip
    spectrum = np.asarray(plane._grid.noise_spectrum(GRID, 0.1, (kx, ky))).reshape(-1)
    phi, q = van_loan(np.diag(rates) - advection, np.diag(1e-3 * spectrum), step)
    model = block_model(sc, plane.RadialSmoothedBox(0.1), jnp.asarray(step))
    outputs = jax.jit(jax.vmap(model.output_matrix))
    hs = np.asarray(outputs(jnp.asarray(data.positions)))
    mass = np.asarray(GRID.mass())[:kx, :ky].reshape(-1)
    kf = KalmanFilter(dim_x=kx * ky, dim_z=2)
    kf.x = np.zeros((kx * ky, 1))  # the estimate starts at zero (initial_state="paper")
    kf.P, kf.F, kf.Q = np.diag(1e-2 * spectrum), phi, 0.5 * (q + q.T)
    total, states, bounds = 0.0, [], []
    for i in range(data.times.size):
        if i:
            kf.predict()
        kf.update(data.outputs[i][:, None], R=r / step * np.eye(2), H=hs[i])
        total += kf.log_likelihood
        states.append(kf.x[:, 0].copy())
        bounds.append(np.sqrt(np.sum(mass * np.diag(kf.P))))
    ours = np.asarray(plane._grid.to_modal(run.estimates))[:, :kx, :ky].reshape(len(states), -1)
    # float64 through two discretisations (scaling and doubling against SciPy's expm) and
    # two filters (filterpy's Joseph form and log-likelihood): agreement to ~1e-9.
    np.testing.assert_allclose(ours, states, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(np.asarray(run.error_bounds), bounds, rtol=1e-8)
    assert float(run.log_likelihood) == pytest.approx(total, rel=1e-9)
    # the modes outside the block are zero in the estimate
    outside = np.asarray(plane._grid.to_modal(run.estimates))
    assert np.abs(outside[:, kx:, :]).max() < 1e-12 and np.abs(outside[:, :, ky:]).max() < 1e-12


@pytest.mark.slow
def test_over_draws_the_bound_is_the_mean_squared_error_and_the_innovations_are_normal():
    # Every mode of the 8 x 8 grid kept (7 x 7): the filter's model is the truth's, so
    # E||x_i - xhat_i||^2 = tr(M P_i): the mean over R = 60 draws at t = 0.5 and 1 within 4
    # standard errors (false alarm ~1e-4 each); the standardised innovations N(0, 1): 4
    # standard errors on their mean and variance. The 3 x 3 block's estimate on the same
    # data is no better than that optimal one (paired, 4 standard errors).
    full, small = scenario((7, 7)), scenario((3, 3))
    mass = np.asarray(GRID.mass())
    runs, index = 60, [10, 20]
    squared, squared_small, z = [], [], []
    for r in range(runs):
        data, truth = js.draw_data(full, jax.random.key(200 + r), 0.05)
        for sc, out in ((full, squared), (small, squared_small)):
            run = js.estimate(sc, data)
            error = np.asarray(plane._grid.to_modal(truth - run.estimates))[index]
            out.append(np.sum(mass * error**2, axis=(1, 2)))
            if sc is full:
                z.append(np.asarray(run.standardized_innovations))
                bound = np.asarray(run.error_bounds)[index] ** 2
    squared, squared_small, z = np.array(squared), np.array(squared_small), np.array(z)
    se = squared.std(axis=0, ddof=1) / np.sqrt(runs)
    assert np.all(np.abs(squared.mean(axis=0) - bound) < 4 * se), (squared.mean(0), bound, se)
    assert abs(z.mean()) < 4 / np.sqrt(z.size)
    assert abs(z.var() - 1) < 4 * np.sqrt(2 / z.size)
    difference = squared_small - squared
    se_difference = difference.std(axis=0, ddof=1) / np.sqrt(runs)
    assert np.all(difference.mean(axis=0) > -4 * se_difference), (difference.mean(0), se_difference)


@pytest.mark.slow
def test_the_plane_log_likelihood_gradient_matches_central_differences(drawn):
    sc, data, _, _ = drawn

    def objective(theta):
        s = eqx.tree_at(
            lambda s: (s.process.diffusion, s.process.wind.vx, s.noise.measurement_intensity),
            sc, (theta[0], theta[1], theta[2]),
        )  # fmt: skip
        return js.log_likelihood(s, data)

    theta = jnp.array([5e-3, 0.15, 1e-3])
    gradient = np.asarray(jax.grad(objective)(theta))
    steps = np.array([1e-6, 1e-5, 1e-7])
    central = [
        (float(objective(theta.at[j].add(h))) - float(objective(theta.at[j].add(-h)))) / (2 * h)
        for j, h in enumerate(steps)
    ]
    # float64 central differences at these steps: ~1e-6 relative
    np.testing.assert_allclose(gradient, central, rtol=1e-5)


@pytest.mark.slow
def test_the_committed_plane_example_runs_through_the_command_line(drawn, tmp_path, capsys):
    # Its first 11 sample times (22 rows; the whole file is checked by the fast tier): the
    # filter compiled by `drawn`, an animation of 11 frames.
    lines = EXAMPLE.read_text().splitlines()
    first = lines.index("time,sensor,position_1,position_2,output") + 1
    path = tmp_path / "plane_example_start.csv"
    path.write_text("\n".join(lines[: first + 22]) + "\n")
    out = tmp_path / "estimate"
    args = ["estimate", "--data", str(path), "--out", str(out), "--grid", "8",
            "--modes", "3", "3", "--measurement-noise", "1e-5", "--no-progress"]  # fmt: skip
    assert main(args) == 0
    assert "from 22 rows" in capsys.readouterr().out
    data = js.read_data(path)
    files = np.load(out / "estimate.npz")
    assert files["estimate"].shape == (11, 9, 9)  # nodes 0 ... 1 both ways
    field = files["estimate"]
    assert np.all(field[:, [0, -1], :] == 0) and np.all(field[:, :, [0, -1]] == 0)  # Dirichlet
    assert files["innovations"].shape == data.outputs.shape and files["modes"].tolist() == [3, 3]
    # The command line's log-likelihood is the library's on the same data and model (the
    # drawn fixture's scenario, its r replaced by the example's).
    sc = eqx.tree_at(lambda s: s.noise, drawn[0], plane.PlaneNoise(1e-3, 1e-5))
    assert float(files["log_likelihood"]) == pytest.approx(
        float(js.log_likelihood(sc, data)), rel=1e-12
    )
    for name in ("estimate.png", "estimate.gif", "estimate.json"):
        assert (out / name).stat().st_size > 0
    # The outputs exist: without --force nothing is overwritten, before any compute.
    assert main(args) == 2
    assert "refusing to overwrite" in capsys.readouterr().err


@pytest.mark.slow
def test_identify_learns_the_planes_constants_through_the_same_likelihood():
    # An informative draw (every mode kept, p0 = 1, r = 1e-6, t = 2): from a start away from
    # the truth, a converged fit whose 4-standard-error intervals hold the true diffusion and
    # output noise (false alarm ~1e-4 each, if the Laplace errors are right: their coverage
    # over 200 draws is in docs/plane_estimate.json); the decay is reported not learnt.
    truth = js.Scenario(
        plane.Sensors([(0.3, 0.4), (0.65, 0.6)]), mesh=GRID, t_final=2.0,
        noise=plane.PlaneNoise(1e-3, 1e-6),
        observer=js.AveragedOutputs(js.KALMAN, 1.0, initial_state="prior"),
        solver=plane.SolverSettings(modes=(7, 7)),
    )  # fmt: skip
    data, _ = js.draw_data(truth, jax.random.key(7), 0.05)
    names = ("diffusion", "decay", "measurement_intensity")
    fit = js.identify(truth, data, names, start={"diffusion": 1e-2, "decay": 0.0,
                                                 "measurement_intensity": 3e-6})  # fmt: skip
    assert bool(fit.converged)
    estimates, errors = np.asarray(fit.estimates), np.asarray(fit.standard_errors)
    for j, true in ((0, 5e-3), (2, 1e-6)):
        assert abs(estimates[j] - true) < 4 * errors[j], (names[j], estimates[j], errors[j])
    assert np.asarray(fit.identifiable).tolist() == [True, False, True]
    with pytest.raises(ValueError, match=r"parameter 'advection' is invalid in the plane"):
        js.identify(truth, data, ("advection",))
    swirl = eqx.tree_at(lambda s: s.process.wind, truth, plane.Swirl())
    with pytest.raises(ValueError, match=r"parameter 'wind_x' is invalid with wind=Swirl"):
        js.identify(swirl, data, ("wind_x",))
    line = js.Scenario(js.Sensors([0.5]), noise=js.Noise(), observer=js.AveragedOutputs())
    with pytest.raises(ValueError, match=r"parameter 'wind_y' is invalid on the line"):
        js.identify(line, data, ("wind_y",))


@pytest.mark.slow
def test_identify_learns_the_planes_wind():
    # The plane's a2, a ConstantWind (0.15, 0.05), learnt as wind_x, wind_y with r from a
    # start at rest, by four sensors (with two, on this draw, the likelihood of the wind has
    # a second maximum that a start at rest finds: docs/guide/data.md): a converged fit
    # whose 4-standard-error intervals hold the truth, every component identifiable.
    truth = js.Scenario(
        plane.Sensors([(0.3, 0.4), (0.65, 0.6), (0.5, 0.3), (0.4, 0.7)]), mesh=GRID,
        t_final=2.0, noise=plane.PlaneNoise(1e-3, 1e-6),
        observer=js.AveragedOutputs(js.KALMAN, 1.0, initial_state="prior"),
        solver=plane.SolverSettings(modes=(7, 7)),
    )  # fmt: skip
    data, _ = js.draw_data(truth, jax.random.key(7), 0.05)
    names = ("wind_x", "wind_y", "measurement_intensity")
    fit = js.identify(truth, data, names, start={"wind_x": 0.0, "wind_y": 0.0,
                                                 "measurement_intensity": 3e-6})  # fmt: skip
    assert bool(fit.converged)
    estimates, errors = np.asarray(fit.estimates), np.asarray(fit.standard_errors)
    for j, true in enumerate((0.15, 0.05, 1e-6)):
        assert abs(estimates[j] - true) < 4 * errors[j], (names[j], estimates[j], errors[j])
    assert np.asarray(fit.identifiable).tolist() == [True, True, True]


@pytest.mark.slow
def test_varying_coefficients_and_a_source_enter_the_sampled_block_model():
    # The block model's generator is the runs' (the reference rates on the diagonal, the
    # explicit stencil's block); and a known source enters the truth and the filter by the
    # same input: with every mode in the block, on one key the truth moves by the source's
    # response R_i and so does the estimate (the filter is affine in the data and the
    # input, with a gain that reads neither); the innovations and the likelihood do not.
    from jaxsense.plane._coefficients import explicit_operator, process_rates
    from jaxsense.plane._filtering import modal_advection
    from jaxsense.plane._sampled import block_model

    def a1(x, y):
        return 5e-3 * (1.0 + x + y**2)

    def source(x, y, t):
        return jnp.exp(-20.0 * ((x - 0.4) ** 2 + (y - 0.5) ** 2)) * (1.0 + jnp.sin(3.0 * t))

    grid = plane.Grid(6, 6)
    varying = plane.PlaneProcess(diffusion=a1, decay=lambda x, y: 3e-3 + 0 * x)
    base = eqx.tree_at(
        lambda s: s.process, scenario(modes=(5, 5), grid=grid, t_final=0.3), varying
    )
    model = block_model(base, base.sensors.shape, jnp.asarray(0.05))
    expected = jnp.diag(process_rates(varying, grid).reshape(-1)) - modal_advection(
        grid, explicit_operator(varying, grid), (5, 5)
    )
    np.testing.assert_allclose(model.generator, expected, rtol=0, atol=1e-14)
    np.testing.assert_allclose(
        model.phi, scipy.linalg.expm(0.05 * np.asarray(expected)), rtol=0, atol=1e-12
    )
    forced = eqx.tree_at(lambda s: s.process.source, base, source, is_leaf=lambda x: x is None)
    data, truth = js.draw_data(forced, jax.random.key(2), 0.05)
    data0, truth0 = js.draw_data(base, jax.random.key(2), 0.05)
    response = np.asarray(truth - truth0)
    assert np.abs(response).max() > 0.01
    with_source, without = js.estimate(forced, data), js.estimate(base, data0)
    np.testing.assert_allclose(
        np.asarray(with_source.estimates - without.estimates), response, rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(with_source.innovations, without.innovations, atol=1e-12)
    assert float(with_source.log_likelihood) == pytest.approx(float(without.log_likelihood))
