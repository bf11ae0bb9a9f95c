"""`fisher_information`: exact identities, its gradient in the path, and the Monte Carlo
variance of the score."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsense as js

STEP = 0.1


def _scenario(policy=None, *, q=1e-3, r=1e-4, prior=True, t_final=0.5, sensors=(0.5,)):
    mesh = js.Mesh(8)
    process = js.Process(
        initial_condition=js.paper_initial_condition, initial_estimate=js.paper_initial_condition
    )
    observer = (
        js.AveragedOutputs(js.KALMAN, js.squared_exponential_prior(mesh), initial_state="prior")
        if prior
        else js.AveragedOutputs()
    )
    return js.Scenario(
        js.Sensors(list(sensors)), process=process, mesh=mesh, t_final=t_final,
        noise=js.Noise(q, r), observer=observer,
        policy=js.FixedGuidance() if policy is None else policy,
    )  # fmt: skip


def test_fisher_information_refuses_bad_input_before_any_compute():
    sc = _scenario()
    with pytest.raises(ValueError, match="parameter 'gravity' is invalid"):
        js.fisher_information(sc, STEP, ("gravity",))
    with pytest.raises(ValueError, match="named twice"):
        js.fisher_information(sc, STEP, ("advection", "advection"))
    with pytest.raises(ValueError, match=r"sample_step=0.0 is invalid"):
        js.fisher_information(sc, 0.0)
    closed = eqx.tree_at(lambda s: s.policy, sc, js.LyapunovGuidance(reverse=True))
    with pytest.raises(ValueError, match="policy=LyapunovGuidance is invalid"):
        js.fisher_information(closed, STEP)


@pytest.mark.slow
def test_without_process_noise_or_prior_the_information_is_that_of_a_known_mean():
    # q = 0 and no prior: y = mu(a2) + v, v ~ N(0, (r / D) I). So I_rr = (k m) / (2 r^2),
    # r carries no information on a2 (I_ar = 0), and I_aa = (D / r) |d mu / d a2|^2, with
    # d mu / d a2 by central differences of draw_data's outputs (one key: the same noise
    # cancels in the difference), an independent path (draw_data's scan) to the stacked
    # mean of fisher_information.
    r, h = 1e-4, 1e-5
    path = js.OpenLoopGuidance([[0.1, -0.1, 0.05]], knot_spacing=0.25)
    sc = _scenario(path, q=0.0, r=r, prior=False)
    info = np.asarray(js.fisher_information(sc, STEP, ("advection", "measurement_intensity")))
    samples = 6  # t = 0, 0.1, ..., 0.5; one sensor
    assert info[1, 1] == pytest.approx(samples / (2 * r**2), rel=1e-10)
    assert abs(info[0, 1]) <= 1e-10 * np.sqrt(info[0, 0] * info[1, 1])

    def outputs(a):
        moved = eqx.tree_at(lambda s: s.process.advection, sc, a)
        return np.asarray(js.draw_data(moved, jax.random.key(3), STEP)[0].outputs)

    d_mu = (outputs(0.15 + h) - outputs(0.15 - h)) / (2 * h)
    assert info[0, 0] == pytest.approx(STEP / r * np.sum(d_mu**2), rel=1e-6)


@pytest.mark.slow
def test_the_information_s_gradient_in_the_path_matches_central_differences_and_vmaps():
    path = js.OpenLoopGuidance([[0.1, -0.05, 0.1]], knot_spacing=0.25)
    sc = _scenario(path)

    def info(v):
        moved = eqx.tree_at(lambda s: s.policy.knot_velocities, sc, v)
        return js.fisher_information(moved, STEP)[0, 0]

    v = path.knot_velocities
    grad = np.asarray(jax.grad(info)(v))
    h = 1e-6
    for j in range(v.shape[1]):
        e = jnp.zeros_like(v).at[0, j].set(h)
        central = (float(info(v + e)) - float(info(v - e))) / (2 * h)
        assert grad[0, j] == pytest.approx(central, rel=1e-5, abs=1e-6 * abs(float(info(v))))
    # under vmap (two paths at once), the gradients are the member-by-member ones
    batch = jnp.stack([v, -v])
    batched = np.asarray(jax.vmap(jax.grad(info))(batch))
    np.testing.assert_allclose(batched[0], grad, rtol=1e-10)
    np.testing.assert_allclose(batched[1], np.asarray(jax.grad(info)(-v)), rtol=1e-10)


@pytest.mark.slow
def test_the_information_is_the_monte_carlo_variance_of_the_score():
    # E[score^2] = I for data drawn from the model (honest prior). Over N = 300 data sets
    # the mean of score^2 has a relative standard error of about sqrt(2 / N) = 8 % (a
    # Gaussian score); the estimate's own standard error is computed and 4 of them allowed.
    sc = _scenario(t_final=1.0, sensors=(0.3, 0.6))
    info = float(js.fisher_information(sc, STEP)[0, 0])

    def log_likelihood(a, data):
        return js.log_likelihood(eqx.tree_at(lambda s: s.process.advection, sc, a), data)

    grad = jax.grad(log_likelihood)
    squares = np.array(
        [float(grad(0.15, js.draw_data(sc, jax.random.key(seed), STEP)[0])) ** 2
         for seed in range(300)]
    )  # fmt: skip
    mean, se = squares.mean(), squares.std(ddof=1) / np.sqrt(squares.size)
    assert abs(mean - info) <= 4 * se, (mean, se, info)
    assert se <= 0.15 * info  # the test has power: its error is a fraction of I


def test_a_callable_objective_is_the_design_s_cost_as_given():
    from jaxsense.design import objective_function

    sc = _scenario()

    def cost(s):
        return 1.0 / js.fisher_information(s, STEP)[0, 0]

    assert objective_function(sc, cost) is cost
    with pytest.raises(ValueError, match="gain and prior are invalid with a callable"):
        objective_function(sc, cost, gain=js.KALMAN)
