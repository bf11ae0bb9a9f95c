"""Monte Carlo ensembles in the plane: one `vmap`ped, chunked batch of noisy runs.

Run `i` of an ensemble with seed `S` uses `jax.random.split(jax.random.key(S), R)[i]`
(as in 1D, `jaxsense.montecarlo`), so a run is reproducible on its own, an ensemble does
not depend on the chunk size, and ensembles of different policies with the same seed see
the same noise (common random numbers: paired differences have small standard errors).
The result is a `jaxsense.montecarlo.Ensemble` (positions `[runs, k, m, 2]`);
`jaxsense.montecarlo.statistics` summarises it.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp

from .._checks import check_memory
from .._ensemble import Ensemble, check_counts, check_devices, local_devices, run_chunks
from .._problem import Scenario
from ._simulate import simulate_traced


@eqx.filter_jit
def _batch(scenario: Scenario, keys):
    def one(key):
        run = simulate_traced(scenario, False, key)
        return run.error_norms, run.sensor_positions, run.integrated_squared_error, run.result

    return jax.vmap(one)(keys)


def run_ensemble(
    scenario: Scenario,
    *,
    runs: int,
    seed: int = 0,
    chunk_size: int = 16,
    progress: Callable[[Iterable], Iterable] = lambda it: it,
    parts: str | os.PathLike | None = None,
    devices: int | Sequence[jax.Device] | None = None,
) -> Ensemble:
    """`runs` noisy simulations of `scenario`, vmapped in chunks of `chunk_size`, one
    chunk at a time on each of `devices` (as `jaxsense.run_ensemble`: the same ensemble
    bit for bit whatever the devices).

    `integrated_squared_error` is `∫_0^T ‖e‖² dt`, the solver's integral (as on the
    line). A run whose solve fails is kept with its `result` code. With `parts` (a
    directory) finished chunks are kept as they complete and an interrupted ensemble
    resumes from them, bit for bit (as `jaxsense.run_ensemble`), which calls this for a
    plane scenario.

    Arguments:
        scenario: a plane `Scenario` with a `PlaneNoise`.
        runs: the number of runs, an integer `>= 1`.
        seed: the seed of the runs' keys.
        chunk_size: runs per vmapped chunk, an integer `>= 1` (default 16).
        progress: wraps the iterable of chunks (e.g. `tqdm`).
        parts: a directory to keep finished chunks in, or `None`.
        devices: `None` (default): every device (`jax.devices()`; on the CPU the first of
            each process); an integer `k`: the first `k`; or a sequence of distinct
            `jax.Device`s.

    Returns:
        An `Ensemble`: `error_norms` `(runs, num_saves)`, `sensor_positions`
        `(runs, num_saves, m, 2)`, `integrated_squared_error` and `result` `(runs,)`.

    Raises:
        TypeError: if `scenario` is not a plane scenario.
        ValueError: if `scenario.noise` is `None`, `runs` or `chunk_size` is not an
            integer `>= 1`, `devices` is not one of the above, or the chunks would not fit
            in memory.

    Examples:
        >>> from jaxsense import Scenario, plane
        >>> scenario = Scenario(plane.Sensors(), mesh=plane.Grid(8, 8), t_final=0.5,
        ...                     num_saves=3, noise=plane.PlaneNoise())
        >>> ensemble = plane.run_ensemble(scenario, runs=2, chunk_size=2)
        >>> ensemble.sensor_positions.shape, ensemble.result.tolist()
        ((2, 3, 1, 2), [0, 0])
    """
    if not (isinstance(scenario, Scenario) and scenario.dimension == 2):
        raise TypeError(
            f"scenario={type(scenario).__name__} is invalid: need a Scenario of the plane "
            "(Scenario(plane.Sensors(...)))"
        )
    if scenario.noise is None:
        raise ValueError("scenario.noise is None: a Monte Carlo ensemble needs a PlaneNoise")
    check_counts(runs, chunk_size)
    devices = check_devices(devices)
    # one chunk in flight on each of this process's devices
    workers = max(1, min(len(local_devices(devices)), -(-runs // min(chunk_size, runs))))
    scenario.check_memory()
    size = min(chunk_size, runs)
    grid = scenario.mesh
    # A run's stages hold a few dozen fields; the result keeps every run's norms and paths.
    check_memory(
        f"an ensemble of {runs} planar runs in chunks of {size}"
        + (f", {workers} at a time" if workers > 1 else ""),
        8
        * (
            workers * size * 60 * grid.n_unknowns
            + runs * scenario.num_saves * (1 + 6 * scenario.sensors.count)
        ),
        "reduce the chunk size, the runs or the grid",
    )
    columns = run_chunks(
        lambda keys: _batch(scenario, keys),
        scenario,
        runs=runs,
        seed=seed,
        chunk_size=size,
        progress=progress,
        parts=parts,
        workers=workers,
        devices=devices,
    )
    times = jnp.linspace(0.0, scenario.t_final, scenario.num_saves)
    return Ensemble(times, *columns)
