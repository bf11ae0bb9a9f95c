"""Monte Carlo ensembles: chunking, per-run reproducibility, statistics, 1/sqrt(R) errors."""

import functools
import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from jaxsense import FixedGuidance, LyapunovGuidance, Mesh, Noise, Scenario, Sensors, simulate
from jaxsense.montecarlo import QUANTILES, Ensemble, run_ensemble, run_keys, statistics

P_TWO_SIDED = 1e-6  # probability that a correct ensemble falls outside one bound

# Batched and unbatched XLA code may sum in another order: agreement to rounding, not
# bit for bit (measured: <= 6e-17 absolute on ||e|| ~ 0.2, i.e. a few ulps)
ROUNDING = {"rtol": 1e-13, "atol": 0.0}

SMALL = Scenario(
    Sensors(jnp.asarray([0.4, 0.6])),
    mesh=Mesh(8),
    policy=LyapunovGuidance(1.0),  # moving sensors, so positions differ between runs
    t_final=0.5,
    num_saves=6,
    noise=Noise(0.1, 0.1, time_step=0.01, sample_window=0.05),
)
RUNS, SEED = 6, 3


@functools.cache
def small_ensemble(chunk_size: int) -> Ensemble:
    return run_ensemble(SMALL, runs=RUNS, seed=SEED, chunk_size=chunk_size)


def assert_same_ensemble(a: Ensemble, b: Ensemble) -> None:
    np.testing.assert_array_equal(a.times, b.times)
    np.testing.assert_array_equal(a.result, b.result)
    for name in ("error_norms", "sensor_positions", "integrated_squared_error"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), **ROUNDING, err_msg=name)


@pytest.mark.slow
def test_ensemble_does_not_depend_on_chunk_size():
    seen = []

    def progress(starts):
        for start in starts:
            seen.append(start)
            yield start

    chunked = run_ensemble(SMALL, runs=RUNS, seed=SEED, chunk_size=4, progress=progress)
    assert seen == [0, 4]  # one full chunk, one padded chunk of 2
    whole = small_ensemble(6)
    assert chunked.runs == whole.runs == RUNS
    assert chunked.error_norms.shape == (RUNS, 6)
    assert chunked.sensor_positions.shape == (RUNS, 6, 2)
    assert_same_ensemble(chunked, whole)
    # a chunk larger than the ensemble is clipped to it (same compiled batch as chunk 6)
    assert_same_ensemble(run_ensemble(SMALL, runs=RUNS, seed=SEED, chunk_size=100), whole)
    # the runs are distinct, so the equalities above compare different numbers
    final = np.asarray(whole.error_norms[:, -1])
    assert len(np.unique(final)) == RUNS
    assert len(np.unique(np.asarray(whole.sensor_positions[:, -1, 0]))) == RUNS


def test_run_i_is_simulate_with_the_ith_key():
    ensemble = small_ensemble(6)
    keys = run_keys(SEED, RUNS)
    np.testing.assert_array_equal(
        jax.random.key_data(keys), jax.random.key_data(jax.random.split(jax.random.key(SEED), 6))
    )
    for i in (0, 3, RUNS - 1):
        tr = simulate(SMALL, keys[i])
        np.testing.assert_allclose(ensemble.error_norms[i], tr.error_norms, **ROUNDING)
        np.testing.assert_allclose(ensemble.sensor_positions[i], tr.sensor_positions, **ROUNDING)
        np.testing.assert_allclose(
            ensemble.integrated_squared_error[i], tr.integrated_squared_error, **ROUNDING
        )
        assert int(ensemble.result[i]) == int(tr.result) == 0
    # another seed is another ensemble
    other = run_ensemble(SMALL, runs=RUNS, seed=SEED + 1, chunk_size=6)
    assert not np.any(np.asarray(other.error_norms[:, -1] == ensemble.error_norms[:, -1]))


def test_statistics_equal_numpy_on_the_stacked_runs():
    ensemble = small_ensemble(6)
    st = statistics(ensemble)
    norms = np.asarray(ensemble.error_norms)
    paths = np.asarray(ensemble.sensor_positions)
    ise = np.asarray(ensemble.integrated_squared_error)
    exact = {"rtol": 1e-15, "atol": 0.0}  # the same NumPy reductions: rounding at most
    np.testing.assert_allclose(st.error_mean, norms.mean(0), **exact)
    np.testing.assert_allclose(st.error_std, norms.std(0, ddof=1), **exact)
    np.testing.assert_allclose(st.error_quantiles, np.quantile(norms, QUANTILES, axis=0), **exact)
    np.testing.assert_allclose(st.position_mean, paths.mean(0), **exact)
    np.testing.assert_allclose(st.position_std, paths.std(0, ddof=1), **exact)
    np.testing.assert_allclose(
        st.position_quantiles, np.quantile(paths, QUANTILES, axis=0), **exact
    )
    np.testing.assert_allclose(st.integrated_squared_error_mean, ise.mean(), **exact)
    np.testing.assert_allclose(st.integrated_squared_error_std, ise.std(ddof=1), **exact)
    np.testing.assert_allclose(
        st.error_standard_error, norms.std(0, ddof=1) / np.sqrt(RUNS), **exact
    )
    assert st.runs == RUNS and st.failures == 0
    assert st.quantile_levels == QUANTILES
    record = st.as_dict()
    assert record["runs"] == RUNS and np.shape(record["error_quantiles"]) == (5, 6)
    assert np.all(st.error_std[1:] > 0)  # the spread is real, the checks are not 0 == 0


def synthetic_ensemble(result) -> Ensemble:
    rng = np.random.default_rng(0)
    runs = len(result)
    return Ensemble(
        times=np.linspace(0.0, 1.0, 4),
        error_norms=rng.random((runs, 4)),
        sensor_positions=rng.random((runs, 4, 2)),
        integrated_squared_error=rng.random(runs),
        result=np.asarray(result, dtype=np.int32),
    )


def test_statistics_skip_failed_runs():
    ensemble = synthetic_ensemble([0, 4, 0, 0, 8])
    ok = np.array([True, False, True, True, False])
    st = statistics(ensemble, quantiles=(0.1, 0.9))
    assert st.runs == 5 and st.failures == 2 and st.quantile_levels == (0.1, 0.9)
    norms = np.asarray(ensemble.error_norms)[ok]
    np.testing.assert_allclose(st.error_mean, norms.mean(0), rtol=1e-15)
    np.testing.assert_allclose(st.error_std, norms.std(0, ddof=1), rtol=1e-15)
    np.testing.assert_allclose(st.error_standard_error, norms.std(0, ddof=1) / np.sqrt(3))
    np.testing.assert_allclose(
        st.position_quantiles,
        np.quantile(np.asarray(ensemble.sensor_positions)[ok], (0.1, 0.9), axis=0),
        rtol=1e-15,
    )
    np.testing.assert_allclose(
        st.integrated_squared_error_mean,
        np.asarray(ensemble.integrated_squared_error)[ok].mean(),
        rtol=1e-15,
    )
    # one successful run: no spread
    single = statistics(synthetic_ensemble([0, 1, 1]))
    np.testing.assert_array_equal(single.error_std, np.zeros(4))
    assert single.failures == 2
    with pytest.raises(RuntimeError, match="all 3 runs of the ensemble failed"):
        statistics(synthetic_ensemble([1, 2, 3]))


def test_ensemble_argument_errors():
    with pytest.raises(ValueError, match="scenario.noise is None: a Monte Carlo ensemble"):
        run_ensemble(Scenario(Sensors([0.5]), mesh=Mesh(8), t_final=0.5), runs=4)
    for runs in (0, -3, 2.0):
        with pytest.raises(ValueError, match=rf"runs={runs!r} is invalid: need an integer >= 1"):
            run_ensemble(SMALL, runs=runs)
    for size in (0, 1.5):
        with pytest.raises(
            ValueError, match=rf"chunk_size={size!r} is invalid: need an integer >= 1"
        ):
            run_ensemble(SMALL, runs=4, chunk_size=size)
    for workers in (0, 1.5, True):
        with pytest.raises(
            ValueError, match=rf"workers={workers!r} is invalid: need an integer >= 1"
        ):
            run_ensemble(SMALL, runs=4, workers=workers)


def test_chunks_run_side_by_side_with_the_same_numbers(tmp_path, monkeypatch):
    import jaxsense.montecarlo as montecarlo

    seen = []

    def progress(starts):
        for start in starts:
            seen.append(start)
            yield start

    one_at_a_time = run_ensemble(SMALL, runs=RUNS, seed=SEED, chunk_size=2, workers=1)
    side_by_side = run_ensemble(
        SMALL, runs=RUNS, seed=SEED, chunk_size=2, workers=3, progress=progress
    )
    assert seen == [0, 2, 4]  # in order, each once its chunk has finished
    for name in ("error_norms", "sensor_positions", "integrated_squared_error", "result"):
        np.testing.assert_array_equal(getattr(side_by_side, name), getattr(one_at_a_time, name))

    # the threads really run at once: each chunk waits until all three have started
    started = threading.Barrier(3, timeout=60)
    batch = montecarlo._batch

    def once_all_started(*args):
        started.wait()  # raises BrokenBarrierError if the chunks ran one after another
        return batch(*args)

    monkeypatch.setattr(montecarlo, "_batch", once_all_started)
    together = run_ensemble(SMALL, runs=RUNS, seed=SEED, chunk_size=2, workers=3)
    np.testing.assert_array_equal(together.error_norms, one_at_a_time.error_norms)
    monkeypatch.setattr(montecarlo, "_batch", batch)

    # interrupted with chunks in flight: what finished is kept, the rest runs on resuming
    def stop_at_first(starts):
        for _ in starts:
            raise KeyboardInterrupt
            yield

    with pytest.raises(KeyboardInterrupt):
        run_ensemble(
            SMALL, runs=RUNS, seed=SEED, chunk_size=2, workers=2, progress=stop_at_first,
            parts=tmp_path,
        )  # fmt: skip
    kept = len(list(tmp_path.rglob("*.npz")))
    assert kept >= 2  # the two chunks in flight finished and were kept
    computed = []
    monkeypatch.setattr(montecarlo, "_batch", lambda *a: computed.append(1) or batch(*a))
    resumed = run_ensemble(SMALL, runs=RUNS, seed=SEED, chunk_size=2, workers=2, parts=tmp_path)
    assert len(computed) == 3 - kept
    np.testing.assert_array_equal(resumed.error_norms, one_at_a_time.error_norms)


def test_workers_default_to_the_cores_on_the_cpu():
    import os

    from jaxsense.montecarlo import check_workers, default_workers

    assert default_workers() == len(os.sched_getaffinity(0))
    assert check_workers(None) == default_workers()
    assert check_workers(3) == 3


# ----------------------------------------------------------------- 1/sqrt(R)

TOTAL_RUNS = 4096
GROUPS = (16, 64, 256)  # runs per group: 256, 64 and 16 independent groups


def chi2_ratio_bounds(dof: float) -> tuple[float, float]:
    return (
        scipy.stats.chi2.ppf(P_TWO_SIDED / 2, dof) / dof,
        scipy.stats.chi2.isf(P_TWO_SIDED / 2, dof) / dof,
    )


def group_spread(values: np.ndarray, size: int) -> float:
    """Standard deviation of the means of consecutive groups of `size` runs."""
    return float(values.reshape(-1, size).mean(1).std(ddof=1))


def spread_dof(groups: int, size: int, kurtosis: float) -> float:
    """Effective chi-square degrees of freedom of a sample variance of group means.

    For `G` iid group means of excess kurtosis `k / R` (the mean of `R` iid values of
    excess kurtosis `k`), `Var(S^2) / sigma^4 = 2 / (G - 1) + k / (R G)`; a chi-square with
    `nu = 2 / that` degrees of freedom has the same relative variance.
    """
    return 2.0 / (2.0 / (groups - 1) + kurtosis / (size * groups))


def standard_error_checks(values: np.ndarray, sigma: float) -> dict:
    """For each group size R: the spread of group means over `sigma / sqrt(R)`, and its
    bounds; and the ratio of the spreads at R = 16 and R = 256 with its own bounds."""
    n = values.size
    kurtosis = max(float(scipy.stats.kurtosis(values)), 0.0)
    # sigma is itself estimated from the n runs: add its relative variance
    sigma_var = 2.0 / (n - 1) + kurtosis / n
    out = {}
    for size in GROUPS:
        groups = n // size
        dof = 2.0 / (2.0 / spread_dof(groups, size, kurtosis) + sigma_var)
        lo, hi = chi2_ratio_bounds(dof)
        ratio = group_spread(values, size) / (sigma / np.sqrt(size))
        out[size] = (ratio, np.sqrt(lo), np.sqrt(hi))
    # (S_16 / S_256)^2 / 16 is a ratio of two independent-ish chi-square / dof: an F law
    # (the two sets of groups share runs, which correlates them positively and only
    # narrows the law: the bounds are conservative)
    d_small = spread_dof(n // 16, 16, kurtosis)
    d_large = spread_dof(n // 256, 256, kurtosis)
    f_lo = scipy.stats.f.ppf(P_TWO_SIDED / 2, d_small, d_large)
    f_hi = scipy.stats.f.isf(P_TWO_SIDED / 2, d_small, d_large)
    ratio = group_spread(values, 16) / group_spread(values, 256)
    out["16/256"] = (ratio, 4 * np.sqrt(f_lo), 4 * np.sqrt(f_hi))
    return out


def within(checks: dict) -> bool:
    return all(lo < ratio < hi for ratio, lo, hi in checks.values())


@pytest.mark.slow
def test_standard_error_shrinks_like_one_over_sqrt_runs():
    scenario = Scenario(
        Sensors(jnp.asarray([0.5])),
        mesh=Mesh(8),
        policy=FixedGuidance(),
        t_final=1.0,
        num_saves=2,
        noise=Noise(1e-2, 1e-2, time_step=0.01, sample_window=0.01),
    )
    ensemble = run_ensemble(scenario, runs=TOTAL_RUNS, seed=5, chunk_size=1024)
    st = statistics(ensemble)
    assert st.failures == 0
    values = np.asarray(ensemble.error_norms[:, -1])  # ||e(T)||
    sigma = float(st.error_std[-1])
    # the library's standard error is sigma / sqrt(R) for the whole ensemble
    np.testing.assert_allclose(st.error_standard_error[-1], sigma / np.sqrt(TOTAL_RUNS), rtol=1e-15)
    checks = standard_error_checks(values, sigma)
    print({k: tuple(round(float(x), 3) for x in v) for k, v in checks.items()})
    for name, (ratio, lo, hi) in checks.items():
        assert lo < ratio < hi, (name, ratio, lo, hi)
    # Power: TOTAL_RUNS makes the bounds at R = 16 narrow enough to refuse a standard
    # error that shrank like R^-0.4 instead (a spread 16^0.1 = 1.32 times sigma / 4).
    # (The 16/256 ratio alone, 16 groups of 256, is far too wide to: [1.9, 14.9].)
    _, lo, hi = checks[16]
    assert not lo < 16**0.1 < hi, (lo, hi)
    # control: the same runs, each repeated 16 times in a row (as if keys were reused),
    # have the same sigma but group means that do not average out: the checks must see it
    repeated = np.repeat(values[: TOTAL_RUNS // 16], 16)
    assert not within(standard_error_checks(repeated, float(repeated.std(ddof=1))))


@pytest.mark.slow
def test_case1_ensemble_runs_and_matches_single_runs():
    """Case 1 inside the jitted ensemble: the switching period must stay static there.

    (Regression: a Case 1 ensemble once failed because the period was traced.)
    """
    from jaxsense import SwitchingGuidance

    scenario = Scenario(
        SMALL.sensors,
        mesh=SMALL.mesh,
        policy=SwitchingGuidance(0.1, 21),
        t_final=SMALL.t_final,
        num_saves=SMALL.num_saves,
        noise=SMALL.noise,
    )
    ensemble = run_ensemble(scenario, runs=3, seed=SEED, chunk_size=2)
    assert np.all(np.asarray(ensemble.result) == 0)
    for i, key in enumerate(run_keys(SEED, 3)):
        single = simulate(scenario, key)
        np.testing.assert_array_equal(ensemble.sensor_positions[i], single.sensor_positions)
        np.testing.assert_allclose(ensemble.error_norms[i], single.error_norms, **ROUNDING)
    # the noisy output moves the sensors, and differently in different runs
    final = np.asarray(ensemble.sensor_positions[:, -1, 0])
    assert np.ptp(final) > 0


def test_an_interrupted_ensemble_resumes_bit_for_bit(tmp_path, monkeypatch):
    import jaxsense.montecarlo as montecarlo

    def stop_after(count):
        def progress(starts):
            for index, start in enumerate(starts):
                if index == count:
                    raise KeyboardInterrupt
                yield start

        return progress

    with pytest.raises(KeyboardInterrupt):
        run_ensemble(
            SMALL,
            runs=RUNS,
            seed=SEED,
            chunk_size=2,
            progress=stop_after(2),
            parts=tmp_path,
            workers=1,
        )
    assert len(list(tmp_path.rglob("*.npz"))) == 2  # the two finished chunks were kept

    computed = []
    batch = montecarlo._batch
    monkeypatch.setattr(montecarlo, "_batch", lambda *a: computed.append(1) or batch(*a))
    resumed = run_ensemble(SMALL, runs=RUNS, seed=SEED, chunk_size=2, parts=tmp_path)
    assert len(computed) == 1  # only the third chunk ran again
    uninterrupted = run_ensemble(SMALL, runs=RUNS, seed=SEED, chunk_size=2)
    for name in ("error_norms", "sensor_positions", "integrated_squared_error", "result"):
        np.testing.assert_array_equal(getattr(resumed, name), getattr(uninterrupted, name))

    # another seed is another ensemble: nothing of the first is reused
    computed.clear()
    run_ensemble(SMALL, runs=RUNS, seed=SEED + 1, chunk_size=2, parts=tmp_path)
    assert len(computed) == 3
