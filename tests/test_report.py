"""Shared statistics: paired differences and standard errors."""

import numpy as np
import scipy.stats

from jaxsense.report import MeanEstimate, paired_difference, plus_minus, standard_error


def test_paired_difference_leaves_out_failed_runs_and_matches_scipy():
    rng = np.random.default_rng(0)
    base = rng.normal(1.0, 0.3, 50)
    runs = base + rng.normal(0.1, 0.01, 50)
    runs[3], base[7] = np.nan, np.nan  # two failed runs, one in each policy
    paired = paired_difference(runs, base)
    keep = np.isfinite(runs) & np.isfinite(base)
    assert paired.runs == 48
    np.testing.assert_allclose(paired.mean, np.mean(runs[keep] - base[keep]), rtol=1e-14)
    np.testing.assert_allclose(
        paired.standard_error, scipy.stats.sem(runs[keep] - base[keep]), rtol=1e-12
    )
    # the pairing is the point: far below the standard error of the unpaired difference
    assert paired.standard_error < 0.1 * np.hypot(
        scipy.stats.sem(runs[keep]), scipy.stats.sem(base[keep])
    )


def test_paired_difference_of_time_series_pairs_whole_runs():
    runs = np.array([[1.0, 2.0], [3.0, np.nan], [5.0, 6.0]])
    base = np.zeros((3, 2))
    paired = paired_difference(runs, base)
    assert paired.runs == 2  # run 1 failed at some time: left out entirely
    np.testing.assert_allclose(paired.mean, [3.0, 4.0])
    np.testing.assert_allclose(paired.standard_error, [2.0, 2.0])


def test_standard_error_of_one_value_is_zero():
    assert standard_error(np.array([2.0])) == 0.0


def test_mean_estimate_leaves_out_failed_runs_and_matches_scipy():
    rng = np.random.default_rng(1)
    values = rng.normal(0.03, 0.002, 40)
    values[[2, 9]] = np.nan  # two failed runs
    estimate = MeanEstimate.of(values)
    finite = values[np.isfinite(values)]
    assert estimate.runs == 38
    np.testing.assert_allclose(estimate.mean, finite.mean(), rtol=1e-14)
    np.testing.assert_allclose(estimate.standard_error, scipy.stats.sem(finite), rtol=1e-12)


def test_tables_write_estimates_and_signed_differences_alike():
    assert MeanEstimate(0.031284, 0.000123, 10).format() == "0.03128 ± 0.00012"
    assert plus_minus(0.002, 0.0004, signed=True) == "+0.00200 ± 0.00040"
    assert plus_minus(-0.002, 0.0004, signed=True) == "-0.00200 ± 0.00040"
    difference = paired_difference(np.array([1.0, 2.0, 4.0]), np.zeros(3))
    assert difference.format(2) == f"+2.33 ± {scipy.stats.sem([1.0, 2.0, 4.0]):.2f}"
