"""The chunked, resumable ensemble runner shared by the line's and the plane's Monte Carlo:
`runs` keys split from one seed, run in chunks of equal size (one compilation), each chunk
kept on disk as it completes and reused by a later call of the same ensemble, several chunks
at a time from threads, over every device.

Chunks run `workers` at a time, each from its own thread: XLA's CPU runtime runs one
batch of small arrays on one core, so on a machine with several cores the chunks of an
ensemble run side by side, with the same numbers bit for bit
(benchmarks/results/compare_wall_time.json, "run_ensemble_workers").

Over several devices (`devices`: several GPUs, forced host devices, or every process's
devices under `jax.distributed.initialize()`), chunk `j` runs on device `j mod D`, as the
one-device program on its own device: the run of a seed is then the same computation
whatever the device count, so the ensemble is identical bit for bit on 1, 2 or 8 devices
and over several processes. (The one SPMD program of a `NamedSharding`-sharded chunk is
not: on forced host devices its error norms differed from the one-device program's in
the last bit, about 1e-17; see docs/guide/scale-out.md.) Under several processes each
process runs, and keeps under `parts`, only the chunks of its own devices (nothing is
written twice), and every process returns the whole ensemble (`process_allgather`).
"""

from __future__ import annotations

import hashlib
import os
import re
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ._io import save_npz
from .results import AbstractRun

# What a batch returns for each run, in this order (and what a kept chunk holds).
FIELDS = ("error_norms", "sensor_positions", "integrated_squared_error", "result")


class Ensemble(AbstractRun):
    """Per-run outputs of an ensemble (only what the statistics need).

    Returned by `run_ensemble`; `k = num_saves`, `m` the sensors (`(k, m, 2)` per run in
    the plane).

    Attributes:
        times: the save times, `(k,)`.
        error_norms: `||e(t)||` of every run, `(runs, k)`.
        sensor_positions: `(runs, k, m)`.
        integrated_squared_error: `∫_0^T ||e||^2 dt` of every run, `(runs,)`.
        result: each run's code, `(runs,)` (0: success).

    Examples:
        >>> import jaxsense as js
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3, noise=js.Noise())
        >>> ensemble = js.run_ensemble(scenario, runs=3, chunk_size=3, workers=1)
        >>> ensemble.runs, ensemble.sensor_positions.shape, ensemble.result.tolist()
        (3, (3, 3, 1), [0, 0, 0])
    """

    times: Float[Array, " k"]
    error_norms: Float[Array, "runs k"]
    sensor_positions: Float[Array, "runs k m"]
    integrated_squared_error: Float[Array, " runs"]
    result: Int[Array, " runs"]

    @property
    def runs(self) -> int:
        return self.error_norms.shape[0]


def run_keys(seed: int, runs: int) -> Array:
    """The PRNG key of every run of an ensemble."""
    return jax.random.split(jax.random.key(seed), runs)


def check_devices(devices) -> list:
    """The devices an ensemble runs on: `None`: `jax.devices()` (every process's under
    `jax.distributed`), but on the CPU the first device of each process (forced host
    devices share the cores that the threads of one device already use, and were slower:
    benchmarks/results/devices.json); an integer `k`: the first `k` of `jax.devices()`;
    or a non-empty sequence of distinct `jax.Device`s. `ValueError` otherwise, before any
    run."""
    every = jax.devices()
    if devices is None:
        if jax.default_backend() != "cpu":
            return every
        first = {}
        for device in every:
            first.setdefault(device.process_index, device)
        return list(first.values())
    if isinstance(devices, int | np.integer) and not isinstance(devices, bool):
        if not 1 <= devices <= len(every):
            raise ValueError(
                f"devices={devices!r} is invalid: need an integer in [1, {len(every)}] "
                f"(this run has {len(every)} devices), a sequence of jax.Device, or None"
            )
        return every[: int(devices)]
    if (
        isinstance(devices, Sequence)
        and not isinstance(devices, str)
        and len(devices) > 0
        and all(isinstance(d, jax.Device) for d in devices)
        and len(set(devices)) == len(devices)
    ):
        return list(devices)
    raise ValueError(
        f"devices={devices!r} is invalid: need None (every device), an integer in "
        f"[1, {len(every)}] (the first devices), or a non-empty sequence of distinct jax.Device"
    )


def local_devices(devices: Sequence) -> list:
    """The devices of `devices` that this process drives."""
    return [d for d in devices if d.process_index == jax.process_index()]


def on_device(x: Array, device) -> Array:
    """`x` on `device`: itself where it is there already (left uncommitted, so that the
    call finds the program compiled ahead for the default device), else a copy put there."""
    return x if x.devices() == {device} else jax.device_put(x, device)


def default_workers(devices: Sequence | None = None) -> int:
    """How many chunks of an ensemble run at once by default: on the CPU one per core
    this process may use (a batch runs on one core, see the module docstring), and at
    least one per local device of `devices`; on an accelerator one per local device
    (each device's executions queue on it anyway). `None`: the default device alone."""
    local = 1 if devices is None else max(1, len(local_devices(devices)))
    if jax.default_backend() != "cpu":
        return local
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, cores, local)


def check_workers(workers, devices: Sequence | None = None) -> int:
    """`workers`, or `default_workers(devices)` for `None`; `ValueError` unless an integer
    >= 1."""
    if workers is None:
        return default_workers(devices)
    if isinstance(workers, bool) or not isinstance(workers, int | np.integer) or workers < 1:
        raise ValueError(f"workers={workers!r} is invalid: need an integer >= 1 (or None)")
    return int(workers)


def check_counts(runs, chunk_size) -> None:
    """Raise `ValueError` unless the run count and chunk size are integers >= 1."""
    for name, value in (("runs", runs), ("chunk_size", chunk_size)):
        if not isinstance(value, int | np.integer) or value < 1:
            raise ValueError(f"{name}={value!r} is invalid: need an integer >= 1")


def run_chunks(
    batch,
    fingerprint,
    *,
    runs,
    seed,
    chunk_size,
    progress,
    parts,
    workers: int = 1,
    devices: Sequence | None = None,
) -> list[Array]:
    """The columns `FIELDS` of `batch(keys)` over all of an ensemble's keys, in chunks of
    equal size (the last padded with the first keys and trimmed: one compilation), each
    kept under `parts` (when given) as it completes and loaded from there on a later call
    with the same `fingerprint`, runs, seed and chunk size (see `run_ensemble`). Chunk `j`
    runs on `devices[j % len(devices)]` (`None`: the default device), by the process that
    drives that device (module docstring). With `workers > 1`, that many chunks run at
    once, each from its own thread (JAX compiles a program once per device even when two
    threads call it first at the same time); `progress` still sees this process's chunks'
    starts in order, each once that chunk has finished."""
    size = min(chunk_size, runs)
    keys = run_keys(seed, runs)
    store = None if parts is None else _ChunkStore(Path(parts), fingerprint, runs, seed, size)
    devices = jax.local_devices()[:1] if devices is None else list(devices)
    here = jax.process_index()

    def chunk_at(start: int) -> list[np.ndarray]:
        kept = None if store is None else store.load(start)
        if kept is None:
            chunk = keys[start : start + size]
            valid = chunk.shape[0]
            if valid < size:
                chunk = jnp.concatenate([chunk, keys[: size - valid]])
            chunk = on_device(chunk, devices[(start // size) % len(devices)])
            kept = [np.asarray(a[:valid]) for a in batch(chunk)]
            if store is not None:
                store.save(start, kept)
        return kept

    every = list(range(0, runs, size))
    starts = [s for s in every if devices[(s // size) % len(devices)].process_index == here]
    workers = max(1, min(workers, len(starts)))
    if workers == 1:
        done = [chunk_at(start) for start in progress(starts)]
    else:
        pool = ThreadPoolExecutor(workers, thread_name_prefix="jaxsense-chunk")
        try:
            futures = {start: pool.submit(chunk_at, start) for start in starts}
            done = [futures[start].result() for start in progress(starts)]
        finally:
            # On an error (Ctrl-C included) the chunks not yet started are dropped; those
            # running finish (a compiled call cannot be interrupted) and are kept in `parts`.
            pool.shutdown(wait=True, cancel_futures=True)
    if len(starts) < len(every):  # other processes ran the other chunks
        done = _gather(dict(zip(starts, done, strict=True)), every, size, runs, batch, keys)
    return [jnp.asarray(np.concatenate(column)) for column in zip(*done, strict=True)]


def _gather(mine: dict, every: list[int], size: int, runs: int, batch, keys) -> list:
    """Every chunk of the ensemble on every process, from the chunks each process ran
    (`mine`: start -> columns): one `process_allgather` of equal-shaped buffers, each
    chunk taken from the process that filled it."""
    from jax.experimental import multihost_utils

    shapes = jax.eval_shape(batch, keys[:size])
    buffers = [np.zeros((len(every), *s.shape), s.dtype) for s in shapes]
    filled = np.zeros(len(every), bool)
    for j, start in enumerate(every):
        if start in mine:
            filled[j] = True
            for buffer, column in zip(buffers, mine[start], strict=True):
                buffer[j, : len(column)] = column
    everyone = multihost_utils.process_allgather((filled, buffers))
    owner = np.argmax(np.asarray(everyone[0]), axis=0)  # the process that ran chunk j
    return [
        [np.asarray(b)[owner[j], j, : min(size, runs - start)] for b in everyone[1]]
        for j, start in enumerate(every)
    ]


class _ChunkStore:
    """Finished chunks of one ensemble in a directory, under a fingerprint of everything
    that determines them (the leaves and structure of the scenario, its observer included;
    runs, seed, chunk size)."""

    def __init__(self, directory: Path, scenario, runs: int, seed: int, size: int):
        digest = hashlib.sha256()
        leaves, treedef = jax.tree.flatten(scenario)
        # The structure holds the static fields; functions print with their address.
        structure = re.sub(r" at 0x[0-9a-f]+", "", str(treedef))
        digest.update(f"{structure}|{runs}|{seed}|{size}".encode())
        for leaf in leaves:
            if eqx.is_array_like(leaf):
                digest.update(np.asarray(leaf).tobytes())
            else:  # e.g. an initial condition: by name (a repr would hold its address)
                name = getattr(leaf, "__qualname__", type(leaf).__qualname__)
                digest.update(f"{getattr(leaf, '__module__', '')}.{name}".encode())
        self.directory = directory / digest.hexdigest()[:16]

    def _path(self, start: int) -> Path:
        return self.directory / f"runs_{start:09d}.npz"

    def load(self, start: int):
        path = self._path(start)
        if not path.exists():
            return None
        with np.load(path) as stored:
            return [stored[name] for name in FIELDS]

    def save(self, start: int, arrays) -> None:
        save_npz(self._path(start), dict(zip(FIELDS, arrays, strict=True)))
