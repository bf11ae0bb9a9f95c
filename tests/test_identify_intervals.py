"""Profile-likelihood intervals (`identify(..., profile_likelihood=...)`).

Checked by: on a quadratic cost the profile-likelihood ends are the Laplace ends
`m_j +- 1.96 sqrt((A^-1)_jj)` (the others re-optimised exactly); on a bent cost whose
profile is known in closed form (`exp(v) - v`, the other unknown following `sin(v)`) the
ends are the roots of `2 (exp(v) - v - 1) = 3.84` (SciPy's brentq); a likelihood that never
falls that far gives open ends; on a real fit each end's deviance, the others
re-optimised by SciPy's BFGS rather than by the library's Newton steps, is chi-square(1)'s
95 % quantile, and for the well identified `r` the two intervals nearly agree (the
likelihood is near quadratic in `log r`); bad names are refused before any compute.
"""

import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import optimize, stats

import jaxsense as js
from jaxsense._estimate import likelihood_inputs
from jaxsense._identify import _hessian, _Objective, _profile_end, _value_and_grad

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "data" / "line_example.csv"
Z95 = stats.norm.ppf(0.975)
CHI2 = stats.chi2.ppf(0.95, 1)


def _ends(cost, u, j, width):
    value = float(cost(u))
    hessian, _ = _hessian(cost, u)
    return [_profile_end(cost, u, value, hessian, j, side, width)[0] for side in (-1, 1)]


# --- fast: costs whose profile is known -------------------------------------------------------


def test_on_a_quadratic_cost_the_profile_ends_are_the_laplace_ends():
    a = jnp.array([[4.0, 1.0], [1.0, 2.0]])
    m = jnp.array([0.3, -1.0])

    def quadratic(u):
        return 0.5 * (u - m) @ a @ (u - m) + 7.0

    se = np.sqrt(np.diag(np.linalg.inv(np.asarray(a))))
    # a first trial inside the end (doubled past it) and one beyond it: both land on it
    for j, width in ((0, 0.4 * Z95 * se[0]), (1, 3 * Z95 * se[1])):
        lower, upper = _ends(quadratic, m, j, width)
        # the signed root is linear here: exact up to rounding
        assert lower == pytest.approx(float(m[j]) - Z95 * se[j], abs=1e-9)
        assert upper == pytest.approx(float(m[j]) + Z95 * se[j], abs=1e-9)


def test_on_a_bent_cost_the_ends_are_the_roots_of_its_known_profile():
    # min over u1 of exp(u0) - u0 + 2.5 (u1 - sin u0)^2 is exp(u0) - u0: minimum 1 at 0
    def bent(u):
        return jnp.exp(u[0]) - u[0] + 2.5 * (u[1] - jnp.sin(u[0])) ** 2

    lower, upper = _ends(bent, jnp.zeros(2), 0, Z95)
    deviance = lambda v: 2 * (math.exp(v) - v - 1) - CHI2  # noqa: E731
    # the ends' tolerance: 1e-4 on the signed root sqrt(deviance), whose slope is ~0.5-1.3
    assert lower == pytest.approx(optimize.brentq(deviance, -10, 0), abs=5e-4)
    assert upper == pytest.approx(optimize.brentq(deviance, 0, 10), abs=5e-4)
    # not the Laplace ends -1.96, 1.96: the profile is skewed
    assert lower < -Z95 - 0.5 and upper < Z95 - 0.3


def test_a_likelihood_that_never_falls_far_enough_gives_open_ends():
    # the deviance 2 (1 - exp(-v^2 / 2)) stays below 2 < 3.84 in v = u0
    def flat(u):
        return 1 - jnp.exp(-(u[0] ** 2) / 2) + u[1] ** 2

    assert _ends(flat, jnp.zeros(2), 0, Z95) == [-math.inf, math.inf]


def test_an_end_beyond_which_the_model_overflows_is_where_it_overflows():
    # the deviance u0^2 would reach 3.84 at 1.96, but the cost is infinite beyond u0 = 1
    def overflowing(u):
        return jnp.where(u[0] > 1.0, jnp.inf, 0.5 * u[0] ** 2) + 0.5 * (u[1] - u[0]) ** 2

    lower, upper = _ends(overflowing, jnp.zeros(2), 0, Z95)
    assert lower == pytest.approx(-Z95, abs=1e-9) and upper == pytest.approx(1.0, abs=1e-8)


def test_profile_likelihood_names_must_be_unknowns_of_the_fit():
    sc = js.Scenario(js.Sensors([0.3, 0.6]), mesh=js.Mesh(8), noise=js.Noise(1e-3, 1e-3),
                     observer=js.AveragedOutputs())  # fmt: skip
    data = js.read_data(EXAMPLE)
    for bad in ("decay", ("advection[0]",), 3):
        with pytest.raises(ValueError, match="profile_likelihood=.* is invalid: name an unknown"):
            js.identify(sc, data, ("advection",), profile_likelihood=bad)


# --- slow: a real fit ----------------------------------------------------------------------


@pytest.mark.slow
def test_on_a_real_fit_each_end_is_where_the_deviance_reaches_the_chi_square_quantile():
    mesh = js.Mesh(4)
    process = js.Process(initial_condition=js.paper_initial_condition,
                         initial_estimate=js.paper_initial_condition)  # fmt: skip
    sc = js.Scenario(js.Sensors([0.3, 0.7]), process=process, mesh=mesh, t_final=1.0,
                     noise=js.Noise(1e-3, 1e-4),
                     observer=js.AveragedOutputs(js.KALMAN, js.squared_exponential_prior(mesh),
                                                 initial_state="prior"))  # fmt: skip
    data, _ = js.draw_data(sc, jax.random.key(0), 0.05)
    names = ("advection", "measurement_intensity")
    fit = js.identify(sc, data, names, profile_likelihood=True)
    assert bool(fit.converged)
    cost = _Objective(sc, likelihood_inputs(sc, data), jnp.array([0.01, 0.1]), names)
    logs = np.array([False, True])
    for j in range(2):
        other = 1 - j
        u_fit = np.where(logs, np.log(np.asarray(fit.estimates)), np.asarray(fit.estimates))
        lower, upper = (
            float(fit.profile_likelihood_lower[j]),
            float(fit.profile_likelihood_upper[j]),
        )
        assert lower < float(fit.estimates[j]) < upper
        for end in (lower, upper):
            held = math.log(end) if logs[j] else end

            def partial(x, held=held, j=j, other=other):
                u = np.empty(2)
                u[j], u[other] = held, x[0]
                value, grad = _value_and_grad(cost, jnp.asarray(u))
                return float(value), np.asarray(grad)[[other]]

            best = optimize.minimize(partial, u_fit[[other]], jac=True, method="BFGS",
                                     options={"gtol": 1e-8})  # fmt: skip
            deviance = 2 * (best.fun + float(fit.log_likelihood))
            # 1e-4 on sqrt(deviance) at 1.96: 4e-4 on the deviance, plus BFGS's accuracy
            assert deviance == pytest.approx(CHI2, abs=2e-3), (fit.names[j], end, deviance)
    # r's likelihood is near quadratic in log r: the two intervals nearly agree
    length = float(fit.upper[1] - fit.lower[1])
    assert abs(float(fit.profile_likelihood_lower[1] - fit.lower[1])) < 0.1 * length
    assert abs(float(fit.profile_likelihood_upper[1] - fit.upper[1])) < 0.1 * length
    row = fit.to_json()["parameters"]["measurement_intensity"]
    assert row["profile_likelihood_lower"] == pytest.approx(float(fit.profile_likelihood_lower[1]))
