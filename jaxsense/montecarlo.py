"""Monte Carlo ensembles over seeds: one `vmap`ped, chunked batch of noisy runs.

Run `i` of an ensemble with seed `S` uses `jax.random.split(jax.random.key(S), R)[i]`, so
every run is reproducible on its own and an ensemble does not depend on the chunk size.

Chunks run `workers` at a time, each from its own thread (`jaxsense._ensemble`, the runner
the plane's ensembles share), over every device (`devices`; chunk `j` on device
`j mod D`, every process's under `jax.distributed`), with the same numbers bit for bit
whatever `workers`, the device count or the process count.

With a `Gain` the runs are of that filter (`simulate_filter`, averaged outputs) instead of
the paper's observer; with a prior `Sigma_0` as well, run `i` starts from the error
`ebar_0 + chol(Sigma_0) z_i`, `z_i` standard normal from `jax.random.fold_in(key_i, 1)` (its
noise still from `key_i`), so the ensemble samples what `filter_error` predicts.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._checks import check_memory
from ._covariance import initial_error
from ._ensemble import (  # noqa: F401  (Ensemble and the runner's checks: public here)
    FIELDS,
    Ensemble,
    check_counts,
    check_devices,
    check_workers,
    default_workers,
    run_chunks,
    run_keys,
)
from ._filtering import (
    Gain,
    check_observed,
    integrate_filter,
    older_gain_arguments,
    planned_for_filter,
    prior_draw,
    prior_factor,
)
from ._observers import AveragedOutputs
from ._problem import Scenario
from ._program import Program
from ._simulate import simulate
from .plane._design import planned_scenario as planned_plane
from .plane._montecarlo import run_ensemble as run_plane_ensemble

QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
# The statistics of EnsembleStatistics over time, and its scalar ones.
PROFILE_FIELDS = (
    "error_mean",
    "error_std",
    "error_quantiles",
    "position_mean",
    "position_std",
    "position_quantiles",
)
SCALAR_FIELDS = ("integrated_squared_error_mean", "integrated_squared_error_std")


class EnsembleStatistics(eqx.Module):
    """Mean, standard deviation and quantiles of `||e(t)||` and of the sensor paths.

    Statistics are over the runs that succeeded; `failures` counts the others.
    `*_standard_error` is the standard deviation divided by `sqrt(runs)`. The per-run
    `integrated_squared_error_runs` and `error_runs` (run `i` of every policy of a study
    sees the same noise) give paired differences between policies.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense.montecarlo import statistics
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3, noise=js.Noise())
        >>> stats = statistics(js.run_ensemble(scenario, runs=4, chunk_size=4, workers=1))
        >>> isinstance(stats, js.EnsembleStatistics), stats.error_mean.shape
        (True, (3,))
        >>> stats.position_mean.shape, stats.integrated_squared_error_runs.shape
        ((3, 1), (4,))
        >>> sorted(stats.as_dict())[:3]
        ['error_mean', 'error_quantiles', 'error_std']
    """

    times: Float[Array, " k"]
    runs: int = eqx.field(static=True)
    failures: int = eqx.field(static=True)
    quantile_levels: tuple[float, ...] = eqx.field(static=True)
    error_mean: Float[Array, " k"]
    error_std: Float[Array, " k"]
    error_quantiles: Float[Array, "q k"]
    position_mean: Float[Array, "k m"]
    position_std: Float[Array, "k m"]
    position_quantiles: Float[Array, "q k m"]
    integrated_squared_error_mean: Float[Array, ""]
    integrated_squared_error_std: Float[Array, ""]
    integrated_squared_error_runs: Float[Array, " runs"]  # per run, NaN where failed
    error_runs: Float[Array, "runs k"]  # ||e(t)|| of every run, NaN rows where failed

    @property
    def error_standard_error(self) -> Float[Array, " k"]:
        return self.error_std / np.sqrt(self.runs - self.failures)

    def as_dict(self) -> dict:
        """JSON-ready copy."""
        out = {
            "runs": self.runs,
            "failures": self.failures,
            "quantile_levels": list(self.quantile_levels),
        }
        for name in ("times", *PROFILE_FIELDS, *SCALAR_FIELDS):
            out[name] = np.asarray(getattr(self, name)).tolist()
        return out


@eqx.filter_jit
def _batch(scenario: Scenario, keys: Array, factor=None) -> tuple[Array, ...]:
    # `factor`: the prior's Cholesky factor, computed once per ensemble (a filter's only).
    observer = scenario.observer

    def one(key):
        if isinstance(observer, AveragedOutputs):
            if factor is None:
                error0 = initial_error(scenario)
            else:
                error0 = prior_draw(scenario, factor, key)
            tr = integrate_filter(
                scenario, observer.gain, key, observer.prior, error0, scenario.steps
            )
        else:
            tr = simulate(scenario, key, throw=False)
        return tuple(getattr(tr, name) for name in FIELDS)

    return jax.vmap(one)(keys)


def check_ensemble(
    scenario: Scenario,
    runs: int,
    chunk_size: int = 64,
    gain: Gain | None = None,
    workers: int = 1,
) -> None:
    """Raise `ValueError` when an ensemble would not fit in this machine's memory: each of
    the `workers` chunks in flight holds `chunk_size` runs, and the result keeps every
    run's error norms and paths.

    Arguments:
        scenario: the scenario (`Scenario`) of every run.
        runs: the number of runs in the ensemble.
        chunk_size: runs per vmapped chunk (default 64; at most `runs` are used).
        gain: the older spelling of the scenario's `AveragedOutputs(gain)` (`Gain`); `None`
            (default): `scenario.observer`.
        workers: chunks in flight at once (default 1).

    Returns:
        `None`, when the ensemble fits.

    Raises:
        ValueError: if the estimated memory exceeds what this machine has.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense.montecarlo import check_ensemble
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3, noise=js.Noise())
        >>> check_ensemble(scenario, runs=4, chunk_size=4)  # fits: returns None
        >>> check_ensemble(scenario, runs=10**12, chunk_size=10**9)
        Traceback (most recent call last):
        ...
        ValueError: an ensemble of 1000000000000 runs in chunks of 1000000000 needs about ...
    """
    # `gain`: the older spelling of the scenario's `AveragedOutputs(gain)`.
    observer = AveragedOutputs(gain) if isinstance(gain, Gain) else scenario.observer
    size = min(chunk_size, runs)
    in_flight = min(workers, -(-runs // size))
    n = scenario.mesh.n_unknowns
    # A filter run keeps its error at every save, and the Kalman gain an n x n Riccati
    # matrix in each stage of the step.
    per_run = scenario.memory_estimate() + scenario.trajectory_bytes()
    if isinstance(observer, AveragedOutputs):
        kalman = observer.gain.kind == "kalman"
        per_run += 8 * scenario.num_saves * n + (32 * n * n if kalman else 0)
    at_a_time = f", {in_flight} at a time" if in_flight > 1 else ""
    check_memory(
        f"an ensemble of {runs} runs in chunks of {size}{at_a_time}",
        in_flight * size * per_run + 8 * runs * scenario.num_saves * (scenario.sensors.count + 1),
        "reduce the chunk size, the workers, the runs or the saves",
    )


def run_ensemble(
    scenario: Scenario,
    *,
    runs: int,
    seed: int = 0,
    chunk_size: int = 64,
    progress: Callable[[Iterable], Iterable] = lambda it: it,
    parts: str | os.PathLike | None = None,
    gain: Gain | None = None,
    prior: Float[Array, "n n"] | None = None,
    workers: int | None = None,
    devices: int | Sequence[jax.Device] | None = None,
) -> Ensemble:
    """`runs` noisy simulations of `scenario`, vmapped in chunks of `chunk_size`, `workers`
    chunks at a time (`None`: `default_workers()`, one per CPU core on the CPU), over
    `devices` (`None`: every device, `jax.devices()`; on the CPU one per process).

    The runs are of `scenario.observer`: the paper's (`simulate`), or with
    `AveragedOutputs(gain, prior, initial_state)` that filter (`simulate_filter`, see the
    module docstring), every run from its own draw of the initial error from the prior
    `Sigma_0` (about `ebar_0`, zero for an honest prior). `gain` and `prior` say the same for
    a scenario of the paper's observer (deprecated: give the scenario the observer). A
    receding-horizon policy is planned once, for that filter, and every run follows it.

    Every chunk has the same size (the last is padded and trimmed), so the batch is
    compiled once. A run whose solver fails is kept with its `result` code.

    With `parts` (a directory), every finished chunk is kept there as it completes, and
    a later call with the same scenario, runs, seed and chunk size loads those chunks
    instead of running them again: an interrupted ensemble resumes, and the result is
    identical bit for bit to an uninterrupted one (the same keys through the same
    compiled batch). Chunks of a different ensemble are never reused. The result does
    not depend on `workers` either (each chunk is the same computation, on its own
    thread), nor on the devices: chunk `j` runs on device `j mod D` as the one-device
    program, so 1, 2 or 8 devices, or several processes under
    `jax.distributed.initialize()` (each runs and keeps the chunks of its own devices and
    returns the whole ensemble), give the same ensemble bit for bit
    (docs/guide/scale-out.md).

    A plane scenario (`Scenario(plane.Sensors(...))`) runs the plane's ensemble
    (`jaxsense.plane.run_ensemble`, one chunk at a time; its filter is the scenario's
    observer).

    Arguments:
        scenario (Scenario): a noisy `Scenario` (`noise` set), on the line or in the plane.
        runs (int): the number of runs, an integer `>= 1`.
        seed (int): the seed of the runs' keys (`run_keys(seed, runs)`); the same seed gives
            the same ensemble.
        chunk_size (int): runs per vmapped chunk, an integer `>= 1` (default 64).
        progress (Callable[[Iterable], Iterable]): wraps the iterable of chunks (e.g. `tqdm`);
            default: no progress.
        parts (str | os.PathLike | None): a directory to keep finished chunks in (resumable), or
            `None`.
        gain (Gain | None): deprecated: give the scenario an `AveragedOutputs(gain)` observer.
        prior (Float[Array, 'n n'] | None): deprecated, as `gain`.
        workers (int | None): chunks run at once, an integer `>= 1` (`None`: `default_workers()`).
        devices (int | Sequence[jax.Device] | None): the devices the chunks run on: `None`
            (default): `jax.devices()` (on the CPU the first device of each process: its
            threads already use every core); an integer `k`: the first `k` of them; or a
            sequence of distinct devices.

    Returns:
        An `Ensemble`: `times` `(num_saves,)`, `error_norms` `(runs, num_saves)`,
        `sensor_positions` `(runs, num_saves, m)`, `integrated_squared_error` `(runs,)`,
        `result` `(runs,)`; `statistics(ensemble)` summarises it.

    Raises:
        ValueError: if `scenario.noise` is `None`; if `runs`, `chunk_size` or `workers`
            is not an integer `>= 1`; if `devices` is not one of the above; if the
            ensemble would not fit in memory; for a plane scenario, if `gain`, `prior` or
            `workers > 1` is given.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense.montecarlo import statistics
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3, noise=js.Noise())
        >>> ensemble = js.run_ensemble(scenario, runs=4, chunk_size=4, workers=1)
        >>> ensemble.error_norms.shape, statistics(ensemble).error_mean.shape
        ((4, 3), (3,))
        >>> js.run_ensemble(js.Scenario(js.Sensors([0.5])), runs=4)
        Traceback (most recent call last):
        ...
        ValueError: scenario.noise is None: a Monte Carlo ensemble needs noise
    """
    if isinstance(scenario, Scenario) and scenario.dimension == 2:
        if any(given is not None for given in (gain, prior)) or workers not in (None, 1):
            raise ValueError(
                "gain, prior and workers are invalid for a plane scenario: its filter is the "
                "scenario's observer (AveragedOutputs or a PlaneFilter), and its chunks run one "
                "at a time"
            )
        return run_plane_ensemble(
            planned_plane(scenario), runs=runs, seed=seed, chunk_size=chunk_size, progress=progress,
            parts=parts, devices=devices,
        )  # fmt: skip
    if scenario.noise is None:
        raise ValueError("scenario.noise is None: a Monte Carlo ensemble needs noise")
    check_counts(runs, chunk_size)
    devices = check_devices(devices)
    workers = check_workers(workers, devices)
    if older_gain_arguments(scenario, gain, prior, "run_ensemble"):
        observer = AveragedOutputs(gain, prior)
        scenario = eqx.tree_at(lambda s: s.observer, scenario, observer)
    factor = None
    observer = scenario.observer
    if isinstance(observer, AveragedOutputs):
        check_observed(scenario)
        if observer.prior is not None:
            prior = jnp.asarray(observer.prior, scenario.sensors.positions.dtype)
            factor = prior_factor(prior)
        scenario = planned_for_filter(scenario, observer.gain, observer.prior)
    check_ensemble(scenario, runs, chunk_size, workers=workers)
    columns = run_chunks(
        lambda keys: _batch(scenario, keys, factor),
        scenario,
        runs=runs,
        seed=seed,
        chunk_size=chunk_size,
        progress=progress,
        parts=parts,
        workers=workers,
        devices=devices,
    )
    return Ensemble(scenario.save_times(), *columns)


def _lower_ensemble(scenario: Scenario, *, runs: int, seed: int = 0, chunk_size: int = 64):
    """`run_ensemble`'s program (the paper's observer) for one chunk,
    lowered, not run (see `jaxsense.simulate.lower`)."""
    if scenario.noise is None:
        raise ValueError("scenario.noise is None: a Monte Carlo ensemble needs noise")
    check_counts(runs, chunk_size)
    check_ensemble(scenario, runs, chunk_size)
    # the arguments as `run_chunks` passes them: another signature is another program
    return _batch.lower(scenario, run_keys(seed, runs)[: min(chunk_size, runs)], None)


run_ensemble = Program(run_ensemble, lower=_lower_ensemble)


def statistics(ensemble: Ensemble, quantiles: Iterable[float] = QUANTILES) -> EnsembleStatistics:
    """Statistics over the successful runs of an ensemble.

    Arguments:
        ensemble: a `run_ensemble` result.
        quantiles: the quantile levels, each in `[0, 1]` (default `QUANTILES`).

    Returns:
        An `EnsembleStatistics` (mean, standard deviation and quantiles over the runs at
        each save time; failed runs are counted in `failures` and left out).

    Raises:
        RuntimeError: if every run failed.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense.montecarlo import statistics
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3, noise=js.Noise())
        >>> stats = statistics(js.run_ensemble(scenario, runs=4, chunk_size=4, workers=1),
        ...                    quantiles=(0.1, 0.9))
        >>> stats.runs, stats.failures, stats.error_quantiles.shape
        (4, 0, (2, 3))
        >>> bool((stats.error_quantiles[0] <= stats.error_quantiles[1]).all())
        True
    """
    ok = np.asarray(ensemble.result) == 0
    if not ok.any():
        raise RuntimeError(f"all {ensemble.runs} runs of the ensemble failed")
    levels = tuple(float(q) for q in quantiles)
    norms = np.asarray(ensemble.error_norms)[ok]
    paths = np.asarray(ensemble.sensor_positions)[ok]
    ise = np.asarray(ensemble.integrated_squared_error)[ok]
    return EnsembleStatistics(
        times=np.asarray(ensemble.times),
        runs=ensemble.runs,
        failures=int((~ok).sum()),
        quantile_levels=levels,
        error_mean=norms.mean(0),
        error_std=norms.std(0, ddof=1) if len(norms) > 1 else np.zeros(norms.shape[1]),
        error_quantiles=np.quantile(norms, levels, axis=0),
        position_mean=paths.mean(0),
        position_std=paths.std(0, ddof=1) if len(paths) > 1 else np.zeros(paths.shape[1:]),
        position_quantiles=np.quantile(paths, levels, axis=0),
        integrated_squared_error_mean=ise.mean(),
        integrated_squared_error_std=ise.std(ddof=1) if len(ise) > 1 else np.zeros(()),
        integrated_squared_error_runs=np.where(
            ok, np.asarray(ensemble.integrated_squared_error), np.nan
        ),
        error_runs=np.where(ok[:, None], np.asarray(ensemble.error_norms), np.nan),
    )
