"""GridBrownianPath: the law of its increments and Lévy areas, queries, exact coarsening.

Statistical checks use one fixed key, so they are deterministic; their bounds are the
`1e-6` two-sided quantiles of the estimator's distribution for the sample size at hand
(about 5 standard deviations), so a correct implementation would fail one of them for
fewer than one key in a hundred thousand.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from jaxsense._brownian import GridBrownianPath

P_TWO_SIDED = 1e-6  # probability that a correct sampler falls outside one bound
Z = scipy.stats.norm.isf(P_TWO_SIDED / 2)  # ~ 4.9 standard deviations

T0, DT = 1.5, 0.01  # t0 != 0, so an offset slip in the time-to-index map shows
STEPS, DIM = 4096, 8  # 32768 increments per statistic


def chi2_bounds(dof: int) -> tuple[float, float]:
    """`[lo, hi]` with `P(chi2_dof / dof outside) = P_TWO_SIDED`."""
    lo = scipy.stats.chi2.ppf(P_TWO_SIDED / 2, dof) / dof
    hi = scipy.stats.chi2.isf(P_TWO_SIDED / 2, dof) / dof
    return lo, hi


def check_gaussian(samples: np.ndarray, variance: float) -> None:
    """Zero mean and the given variance for iid `N(0, variance)` samples (flattened)."""
    x = np.asarray(samples).ravel()
    n = x.size
    # the sample mean of n iid N(0, v) is N(0, v / n)
    assert abs(x.mean()) < Z * np.sqrt(variance / n), x.mean()
    # with the mean known (0), sum x^2 / v ~ chi2_n
    lo, hi = chi2_bounds(n)
    ratio = np.mean(x**2) / variance
    assert lo < ratio < hi, (ratio, lo, hi)


def check_uncorrelated(a: np.ndarray, b: np.ndarray) -> None:
    """Independent Gaussian samples: `sqrt(n) * corr` is ~ N(0, 1) for large `n`."""
    a, b = np.asarray(a).ravel(), np.asarray(b).ravel()
    corr = np.mean(a * b) / np.sqrt(np.mean(a**2) * np.mean(b**2))
    assert abs(corr) < Z / np.sqrt(a.size), corr


@pytest.fixture(scope="module")
def path():
    return GridBrownianPath.sample(jax.random.key(20240607), T0, DT, STEPS, DIM)


def test_shapes_and_grid(path):
    assert path.values.shape == (STEPS + 1, DIM)
    assert path.levy_areas.shape == (STEPS, DIM)
    assert path.t0 == T0 and path.dt == DT
    assert path.t1 == pytest.approx(T0 + STEPS * DT, rel=1e-15)  # float64 rounding


def test_starts_at_zero(path):
    np.testing.assert_array_equal(path.values[0], np.zeros(DIM))
    np.testing.assert_array_equal(path.evaluate(T0), np.zeros(DIM))


def test_increments_are_n_0_dt(path):
    check_gaussian(np.diff(path.values, axis=0), DT)


def test_levy_areas_are_n_0_dt_over_12(path):
    check_gaussian(path.levy_areas, DT / 12)


def test_levy_areas_independent_of_increments(path):
    check_uncorrelated(np.diff(path.values, axis=0), path.levy_areas)


def test_channels_are_independent(path):
    w = np.diff(np.asarray(path.values), axis=0)
    check_uncorrelated(w[:, 0], w[:, 1])
    check_uncorrelated(w[:, 2], w[:, DIM - 1])


def test_different_keys_give_different_paths():
    a = GridBrownianPath.sample(jax.random.key(1), 0.0, DT, 16, 2)
    b = GridBrownianPath.sample(jax.random.key(2), 0.0, DT, 16, 2)
    assert np.all(np.asarray(a.values[1:] != b.values[1:]))
    c = GridBrownianPath.sample(jax.random.key(1), 0.0, DT, 16, 2)
    np.testing.assert_array_equal(a.values, c.values)
    np.testing.assert_array_equal(a.levy_areas, c.levy_areas)


def test_evaluate_sums_cell_increments(path):
    i, j = 37, 1234
    # the times a constant-step solver produces: t0 + k dt, rounded in float64
    t = lambda k: T0 + k * DT  # noqa: E731
    cells = sum(np.asarray(path.evaluate(t(k), t(k + 1))) for k in range(i, j))
    # ~1200 differences of values |W| < 10, each rounded at ~1e-15: worst case ~1e-12
    np.testing.assert_allclose(path.evaluate(t(i), t(j)), cells, rtol=0, atol=2e-12)
    np.testing.assert_array_equal(path.evaluate(t(j)), path.values[j])


def test_evaluate_one_cell_returns_its_levy_area(path):
    k = 101
    area = path.evaluate(T0 + k * DT, T0 + (k + 1) * DT, use_levy=True)
    np.testing.assert_array_equal(area.W, path.values[k + 1] - path.values[k])
    np.testing.assert_array_equal(area.H, path.levy_areas[k])
    assert float(area.dt) == pytest.approx(DT, rel=1e-12)  # difference of two grid times


def test_evaluate_under_jit_with_traced_times(path):
    f = jax.jit(lambda a, b: path.evaluate(a, b))
    np.testing.assert_array_equal(
        f(jnp.asarray(T0 + 3 * DT), jnp.asarray(T0 + 9 * DT)), path.values[9] - path.values[3]
    )


def exact_coarse_levy_area(fine: GridBrownianPath, factor: int) -> np.ndarray:
    """Space-time Lévy area of each coarse cell from its definition.

    `H_{s,t} = (1/h) ∫_s^t (W_u - W_s) du - W_{s,t} / 2`, and on a fine cell `[a, a + d]`
    `∫ (W_u - W_a) du = d (H + W_{a,a+d} / 2)`, so the coarse `H` follows from the fine
    values and areas without the pairwise recursion that `coarsen` uses.
    """
    values, areas, d = np.asarray(fine.values), np.asarray(fine.levy_areas), fine.dt
    out = []
    for start in range(0, areas.shape[0], factor):
        integral = 0.0
        for k in range(start, start + factor):
            w_cell = values[k + 1] - values[k]
            integral = integral + d * (values[k] - values[start]) + d * (areas[k] + w_cell / 2)
        h = factor * d
        out.append(integral / h - (values[start + factor] - values[start]) / 2)
    return np.stack(out)


@pytest.mark.parametrize("factor", [1, 2, 8, 64])
def test_coarsen_is_exact(path, factor):
    coarse = path.coarsen(factor)
    assert coarse.dt == DT * factor and coarse.t0 == T0
    assert coarse.levy_areas.shape == (STEPS // factor, DIM)
    np.testing.assert_array_equal(coarse.values, path.values[::factor])
    assert coarse.t1 == pytest.approx(path.t1, rel=1e-15)
    # one coarse cell's W is the sum of its fine cells' W
    k = 5
    fine_sum = sum(
        np.asarray(path.evaluate(T0 + j * DT, T0 + (j + 1) * DT))
        for j in range(k * factor, (k + 1) * factor)
    )
    got = coarse.evaluate(T0 + k * factor * DT, T0 + (k + 1) * factor * DT)
    # <= 64 differences of values |W| < 10, each rounded at ~1e-15
    np.testing.assert_allclose(got, fine_sum, rtol=0, atol=1e-13)
    # the combined H agrees with the definition of the space-time Lévy area
    expected = exact_coarse_levy_area(path, factor)
    # the same <= 64 roundings of O(10) values, scaled by d / h = 1 / factor
    np.testing.assert_allclose(coarse.levy_areas, expected, rtol=0, atol=1e-13)


@pytest.mark.parametrize("factor", [2, 16])
def test_coarsened_levy_area_law(factor):
    # a longer path so the coarse grid still has 32768 cells per statistic
    fine = GridBrownianPath.sample(jax.random.key(7), 0.0, DT, STEPS * factor, DIM)
    coarse = fine.coarsen(factor)
    check_gaussian(np.diff(coarse.values, axis=0), factor * DT)
    check_gaussian(coarse.levy_areas, factor * DT / 12)
    check_uncorrelated(np.diff(coarse.values, axis=0), coarse.levy_areas)


def test_coarsen_is_a_composition(path):
    # both are the same pairwise recursion, so equal to a few roundings of O(0.1) areas
    np.testing.assert_allclose(
        path.coarsen(2).coarsen(4).levy_areas, path.coarsen(8).levy_areas, rtol=0, atol=1e-14
    )


@pytest.mark.parametrize(
    ("steps", "factor", "message"),
    [
        (12, 3, "factor=3 is invalid: need a power of two"),
        (12, 6, "factor=6 is invalid: need a power of two"),
        (10, 5, "factor=5 is invalid: need a power of two"),
        (10, 10, "factor=10 is invalid: need a power of two"),
        (12, 0, "factor=0 is invalid: need a power of two"),
        (12, -2, "factor=-2 is invalid: need a power of two"),
        (12, 2.0, "factor=2.0 is invalid: need a power of two"),
        (12, 8, "factor=8 is invalid: need a divisor of steps=12"),
        (6, 4, "factor=4 is invalid: need a divisor of steps=6"),
    ],
)
def test_coarsen_rejects_bad_factors(steps, factor, message):
    fine = GridBrownianPath.sample(jax.random.key(0), 0.0, DT, steps, 2)
    with pytest.raises(ValueError, match=message):
        fine.coarsen(factor)
