"""Batches of scenarios in one compiled call: stacking, grids, sensor-count sweeps, sharding.

A batch is one `Scenario` whose array leaves carry a leading batch axis; `run` vmaps
`simulate` over it (never a Python loop over members) with `throw=False`, so a member
whose solver fails is reported in its own `Trajectory.result` and the others are kept.
`shard` spreads a batch over every JAX device (several GPUs, or several hosts under
`jax.distributed`) with a named sharding of the batch axis; the computation is unchanged.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import AxisType, NamedSharding, PartitionSpec
from jaxtyping import Array, Float, PRNGKeyArray

from ._checks import check_memory
from ._filtering import (
    FilterRun,
    Gain,
    check_filter,
    filter_steps,
    integrate_filter,
    noisy_filter_steps,
    older_gain_arguments,
)
from ._guidance import SwitchingGuidance
from ._observers import AveragedOutputs
from ._problem import Scenario
from ._simulate import Trajectory, fixed_steps, simulate_static
from .plane._simulate import PlaneTrajectory
from .plane._simulate import simulate_traced as simulate_plane

# The scenario leaf each named grid axis sets.
AXES: dict[str, Callable[[Scenario], Array]] = {
    "gamma": lambda s: s.policy.gamma,
    "switch_period": lambda s: s.policy.switch_period,
    "diffusion": lambda s: s.process.diffusion,
    "advection": lambda s: s.process.advection,
    "decay": lambda s: s.process.decay,
    "positions": lambda s: s.sensors.positions,
}


def evenly_spaced(
    count: int, slots: int, half_width: float, length: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """The default placement of `count` sensors in `slots` padded slots.

    Active centres split the admissible interval `[dxi, l - dxi]` into `count` equal cells
    and sit at their midpoints (one sensor: `l/2`); unused slots are parked at `l/2` and
    marked inactive.

    Arguments:
        count: the number of active sensors, `1 <= count <= slots`.
        slots: the number of padded slots.
        half_width: the support's half-width `dxi`, in units of length.
        length: the domain length `l`, in units of length (default 1).

    Returns:
        `(positions, active)`: NumPy arrays of shape `(slots,)`, the centres (units of length)
            and the boolean active mask (the first `count` slots).

    Raises:
        ValueError: if `count` is not in `1 ... slots`.

    Examples:
        >>> from jaxsense import sweep
        >>> positions, active = sweep.evenly_spaced(2, 3, half_width=0.1)
        >>> positions.round(6).tolist(), active.tolist()
        ([0.3, 0.7, 0.5], [True, True, False])
        >>> sweep.evenly_spaced(4, 3, half_width=0.1)
        Traceback (most recent call last):
        ...
        ValueError: count=4 is invalid: need 1 <= count <= slots=3
    """
    if not 1 <= count <= slots:
        raise ValueError(f"count={count} is invalid: need 1 <= count <= slots={slots}")
    lo, hi = half_width, length - half_width
    positions = np.full(slots, 0.5 * length)
    positions[:count] = lo + (hi - lo) * (np.arange(count) + 0.5) / count
    active = np.arange(slots) < count
    return positions, active


def stack(scenarios: Sequence[Scenario]) -> Scenario:
    """One batched scenario from members that differ only in array leaves.

    For Case 1 the number of switching intervals must be static across the batch, so
    `max_switches` is set from the shortest period when it is not given.

    Arguments:
        scenarios: the members, at least one, all with the same static parts (mesh,
            horizon, saves, policy kind, solver, noise settings) and leaf shapes (the same
            number of sensor slots: pad with `Sensors(..., active=...)`).

    Returns:
        One `Scenario` whose array leaves have a leading axis of `len(scenarios)`, for
        `run` (`member(batch, i)` gives member `i` back).

    Raises:
        ValueError: if `scenarios` is empty, or the members differ in a static field or
            in a leaf's shape.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import sweep
        >>> members = [js.Scenario(js.Sensors([s]), mesh=js.Mesh(8), t_final=0.5, num_saves=3)
        ...            for s in (0.3, 0.5, 0.7)]
        >>> batch = sweep.stack(members)
        >>> sweep.batch_size(batch), batch.sensors.positions.shape
        (3, (3, 1))
        >>> sweep.stack([])
        Traceback (most recent call last):
        ...
        ValueError: scenarios=[] is invalid: need at least one scenario
    """
    if not scenarios:
        raise ValueError("scenarios=[] is invalid: need at least one scenario")
    first = scenarios[0]
    if isinstance(first.policy, SwitchingGuidance) and first.policy.max_switches is None:
        periods = [float(s.policy.switch_period) for s in scenarios]
        count = max(1, math.ceil(first.t_final / min(periods) - 1e-9))
        scenarios = [
            eqx.tree_at(lambda s: s.policy, s, _with_max_switches(s.policy, count))
            for s in scenarios
        ]
    structures = {jax.tree.structure(s) for s in scenarios}
    if len(structures) > 1:
        raise ValueError(
            "scenarios differ in a static field (mesh, horizon, saves, policy kind, sensor "
            "slots, solver or noise settings): only array leaves may vary within a batch"
        )
    shapes = {tuple(np.shape(leaf) for leaf in jax.tree.leaves(s)) for s in scenarios}
    if len(shapes) > 1:
        raise ValueError("scenarios differ in array shapes (e.g. the number of sensor slots)")
    return jax.tree.map(lambda *leaves: jnp.stack([jnp.asarray(x) for x in leaves]), *scenarios)


def _with_max_switches(policy: SwitchingGuidance, count: int) -> SwitchingGuidance:
    return SwitchingGuidance(
        policy.switch_period, policy.search_points, max_switches=count, max_speed=policy.max_speed
    )


def batch_size(batch: Scenario) -> int:
    """Number of members of a batched scenario.

    Arguments:
        batch: a batched scenario (every array leaf has a leading member axis).

    Returns:
        The number of members, an `int`.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import sweep
        >>> base = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5, num_saves=3)
        >>> sweep.batch_size(sweep.sensor_count_batch(base, 3))
        3
    """
    return int(jax.tree.leaves(batch)[0].shape[0])


batch_size_of = batch_size  # for `run`, whose argument `batch_size` hides the function


def member(batch: Scenario, index: int) -> Scenario:
    """Member `index` of a batch, as an ordinary scenario.

    Arguments:
        batch: a batched scenario.
        index: the member's index along the batch axis.

    Returns:
        (Scenario): that member, every leaf without the batch axis.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import sweep
        >>> base = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5, num_saves=3)
        >>> second = sweep.member(sweep.sensor_count_batch(base, 3), 1)
        >>> second.sensors.positions.round(6).tolist(), second.sensors.active.tolist()
        ([0.3, 0.7, 0.5], [True, True, False])
    """
    return jax.tree.map(lambda leaf: leaf[index], batch)


def grid(
    base: Scenario,
    axes: Mapping[str, Sequence] | None = None,
    *,
    max_sensors: int | None = None,
    placements: Sequence[Sequence[float]] | None = None,
) -> tuple[Scenario, dict[str, list]]:
    """The Cartesian product of `axes` (names from `AXES`) applied to `base`.

    With `max_sensors`, a leading axis `sensors = 1 ... max_sensors` is added: every member
    has `max_sensors` slots, the first `m` active, placed by `placements[m - 1]` or
    `evenly_spaced`. Returns the batch and, for each axis, the value of every member
    (row-major order: the last axis varies fastest).

    Arguments:
        base: the scenario every member starts from (line).
        axes: axis name to its values: `"gamma"`, `"switch_period"` (of the policy),
            `"diffusion"`, `"advection"`, `"decay"` (of the process, scalars) or
            `"positions"` (sequences of `m` centres); `None`: no axis.
        max_sensors: add the leading `sensors` axis `1 ... max_sensors` (an integer
            `>= 1`), or `None`.
        placements: `placements[m - 1]` gives the `m` centres of the members with `m`
            sensors (default: `evenly_spaced`).

    Returns:
        `(batch, coords)`: the batched `Scenario` (see `stack`) and a dict of each axis's
        value per member, in member order.

    Raises:
        ValueError: for an unknown axis name, an axis without values, a value of the
            wrong shape, a `max_sensors` that is not an integer `>= 1`, or a grid that
            would not fit in memory.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import sweep
        >>> base = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5, num_saves=3)
        >>> batch, coords = sweep.grid(base, {"diffusion": [0.005, 0.01], "advection": [0.0, 0.15]})
        >>> coords["advection"]
        [0.0, 0.15, 0.0, 0.15]
        >>> sweep.run(batch).error_norms.shape
        (4, 3)
        >>> sweep.grid(base, {"speed": [1.0]})
        Traceback (most recent call last):
        ...
        ValueError: axes ['speed'] are unknown: choose from [...]
    """
    axes = dict(axes or {})
    unknown = set(axes) - set(AXES)
    if unknown:
        raise ValueError(f"axes {sorted(unknown)} are unknown: choose from {sorted(AXES)}")
    for name, values in axes.items():
        if len(values) == 0:
            raise ValueError(f"axis {name!r} has no values")
    if max_sensors is not None and (
        not isinstance(max_sensors, int | np.integer) or max_sensors < 1
    ):
        raise ValueError(f"max_sensors={max_sensors!r} is invalid: need an integer >= 1")
    count = (max_sensors or 1) * math.prod(len(values) for values in axes.values())
    slots = max_sensors or base.sensors.count
    per_member = 8 * base.num_saves * (3 * base.mesh.n_unknowns + slots + 1)
    check_memory(
        f"a grid of {count} members with {slots} sensor slots",
        count * per_member,
        "reduce max_sensors, the axis values or num_saves",
    )
    if max_sensors is None:
        bases = [(None, base)]
    else:
        bases = list(enumerate(_sensor_counts(base, max_sensors, placements), start=1))
    names = list(axes)
    members = []
    coords: dict[str, list] = {name: [] for name in names}
    if max_sensors is not None:
        coords = {"sensors": [], **coords}
    for count, scenario0 in bases:
        for combo in itertools.product(*(axes[name] for name in names)):
            scenario = scenario0
            for name, value in zip(names, combo, strict=True):
                current = AXES[name](scenario)
                if callable(current):
                    raise ValueError(
                        f"axis {name!r} is invalid for this scenario: its process's {name} "
                        "varies with position (a function or a PiecewiseLinear), not a "
                        "scalar; vary a PiecewiseLinear's values with jax.vmap instead"
                    )
                value = jnp.asarray(value, dtype=jnp.result_type(current))
                if value.shape != np.shape(current):
                    raise ValueError(
                        f"axis {name!r} value has shape {value.shape}: need {np.shape(current)}"
                    )
                scenario = eqx.tree_at(AXES[name], scenario, value)
                coords[name].append(np.asarray(value).tolist())
            if count is not None:
                coords["sensors"].append(count)
            members.append(scenario)
    return stack(members), coords


def sensor_count_batch(
    base: Scenario,
    max_sensors: int,
    placements: Sequence[Sequence[float]] | None = None,
) -> Scenario:
    """Members `m = 1 ... max_sensors`, padded to `max_sensors` slots with an active mask.

    Arguments:
        base: the scenario every member copies (its shapes, process, times, ...).
        max_sensors: the largest sensor count, an integer `>= 1`: the slots of every member.
        placements: one list of `m` centres (units of length) per count `m = 1 ...
            max_sensors`; `None` (default): `evenly_spaced`.

    Returns:
        (Scenario): the batch of `max_sensors` members, sensor positions and active mask of
            shape `(max_sensors, max_sensors)`.

    Raises:
        ValueError: if `max_sensors` is not an integer `>= 1`, or `placements` does not give
            one list of `m` positions for each count `m`.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import sweep
        >>> base = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5, num_saves=3)
        >>> batch = sweep.sensor_count_batch(base, 3)
        >>> batch.sensors.active.tolist()
        [[True, False, False], [True, True, False], [True, True, True]]
    """
    return grid(base, max_sensors=max_sensors, placements=placements)[0]


def _sensor_counts(base, max_sensors, placements) -> list[Scenario]:
    if not isinstance(max_sensors, int | np.integer) or max_sensors < 1:
        raise ValueError(f"max_sensors={max_sensors!r} is invalid: need an integer >= 1")
    if placements is not None and len(placements) != max_sensors:
        raise ValueError(
            f"placements has {len(placements)} entries: need one per sensor count 1..{max_sensors}"
        )
    hw = float(base.sensors.shape.half_width)
    members = []
    for count in range(1, max_sensors + 1):
        positions, active = evenly_spaced(count, max_sensors, hw, base.mesh.length)
        if placements is not None:
            given = np.asarray(placements[count - 1], dtype=float)
            if given.shape != (count,):
                raise ValueError(
                    f"placements[{count - 1}] has {given.size} positions: need {count}"
                )
            positions[:count] = given
        sensors = type(base.sensors)(
            positions, base.sensors.shape, base.sensors.noise_shape, active=active
        )
        members.append(_replace(base, sensors=sensors))
    return members


def _replace(scenario: Scenario, **fields) -> Scenario:
    """A scenario with some fields replaced, validated again."""
    values = {f: getattr(scenario, f) for f in scenario.__dataclass_fields__}
    values.update(fields)
    return Scenario(**values)


def split_shared(batch: Scenario) -> tuple[Scenario, Scenario]:
    """`(varying, shared)`: the leaves that differ between members keep their batch axis,
    the others are taken once (so operators, propagators and the true state built from
    them are computed once per batch, not once per member). `eqx.combine` joins them.

    Arguments:
        batch: a batched scenario.

    Returns:
        `(varying, shared)`: two scenarios with `None` where the other holds the leaf;
            `varying` keeps the batch axis, `shared` has none. The sensor positions vary if
            nothing does.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import sweep
        >>> base = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5, num_saves=3)
        >>> varying, shared = sweep.split_shared(sweep.sensor_count_batch(base, 3))
        >>> varying.sensors.positions.shape, shared.sensors.positions is None
        ((3, 3), True)
        >>> varying.process.diffusion is None, float(shared.process.diffusion)
        (True, 0.005)
    """

    def varies(leaf) -> bool:
        values = np.asarray(leaf)
        return not np.all(values == values[:1])

    mask = jax.tree.map(varies, batch)
    if not any(jax.tree.leaves(mask)):  # identical members: batch the positions anyway
        mask = eqx.tree_at(lambda s: s.sensors.positions, mask, True)
    varying = eqx.filter(batch, mask)
    shared = jax.tree.map(lambda leaf, v: None if v else leaf[0], batch, mask)
    return varying, shared


def _static_steps(batch: Scenario, steps_of: Callable[[Scenario], int] = fixed_steps) -> int:
    # The fixed-step count must be static: the largest any member needs (all members of
    # a fixed-step batch then take the same steps, so vmap loses nothing to lockstep).
    size = batch_size(batch)
    return max(
        steps_of(member(batch, i))
        for i in sorted({0, size - 1, *range(0, size, max(1, size // 16))})
    )


MODES = ("auto", "vmap", "map")


def _is_sharded(batch: Scenario) -> bool:
    def split(leaf) -> bool:
        sharding = getattr(leaf, "sharding", None)
        return (
            sharding is not None
            and len(sharding.device_set) > 1
            and not sharding.is_fully_replicated
        )

    return any(split(leaf) for leaf in jax.tree.leaves(batch))


def run(
    batch: Scenario,
    keys: PRNGKeyArray | None = None,
    *,
    mode: str = "auto",
    batch_size: int | None = None,
    gain: Gain | None = None,
    prior: Float[Array, "n n"] | None = None,
) -> Trajectory | FilterRun:
    """`simulate` every member of `batch` in one compiled call.

    Only the leaves that vary between members are batched (`split_shared`). `mode`:

    - `"vmap"`: one batched solve. Best when every member takes the same steps: the
      fixed-step solvers (the default), and every noisy run.
    - `"map"`: `jax.lax.map(..., batch_size=batch_size)`, members in sequence (or in
      vmapped chunks of `batch_size`). Best for adaptive solvers, whose members take
      different step counts: under `vmap` every member pays for the slowest one (measured
      lockstep efficiency 0.5-0.9).
    - `"auto"`: `"map"` for adaptive noise-free batches, `"vmap"` otherwise and for a
      batch placed on several devices by `shard` (each device runs its own members).

    `keys` (one per member) is required when the batch has noise (with a `gain`, below,
    they are optional). Failed members carry their code in `Trajectory.result`; the others
    are unaffected.

    With the batch's observer `AveragedOutputs(gain, prior, initial_state)` (the same for
    every member), every member is a run of that filter instead (`simulate_filter`: the
    averaged outputs, `prior` the covariance `Sigma_0` of the initial error), returned as
    one batched `FilterRun`; `gain` and `prior` say the same for a batch of the paper's
    observer (deprecated: give the batch the observer). The batch must carry the noise intensities
    (they set the gains); without `keys` the runs are noise-free, on the fixed grid of
    `solver.dt`. Every
    member starts from the known error `ebar_0` (the prior sets the Kalman filter's
    `Pi(0)`); runs from draws of the prior are `montecarlo.run_ensemble`'s.

    A batch of plane scenarios (`stack` of `Scenario(plane.Sensors(...))`s) runs in the
    plane: one batched `plane.PlaneTrajectory`, its filter the batch's observer.

    Arguments:
        batch: a batched `Scenario` (`stack` or `grid`).
        keys: one `jax.random.key` per member, shape `(members,)` (e.g.
            `jax.random.split(key, members)`); required with noise.
        mode: `"auto"` (default), `"vmap"` or `"map"` (above).
        batch_size: members per chunk under `"map"`, an integer `>= 1` (`None`: one).
        gain: deprecated: give the batch an `AveragedOutputs(gain)` observer.
        prior: deprecated, as `gain`.

    Returns:
        One `Trajectory` whose arrays have a leading member axis (e.g. `error_norms`
        `(members, num_saves)`); a batched `FilterRun` with an `AveragedOutputs`
        observer, a batched `plane.PlaneTrajectory` in the plane.

    Raises:
        ValueError: for an unknown `mode`; a `batch_size` that is not an integer `>= 1`;
            a noisy batch without `keys`; a batch that would not fit in memory; `gain` or
            `prior` with a plane batch.

    Examples:
        >>> import jax
        >>> import jaxsense as js
        >>> from jaxsense import sweep
        >>> noisy = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5,
        ...                     num_saves=3, noise=js.Noise())
        >>> batch = sweep.stack([noisy, noisy])
        >>> runs = sweep.run(batch, jax.random.split(jax.random.key(0), 2))
        >>> runs.error_norms.shape, runs.result.tolist()
        ((2, 3), [0, 0])
    """
    if mode not in MODES:
        raise ValueError(f"mode={mode!r} is invalid: choose one of {MODES}")
    if batch_size is not None and (not isinstance(batch_size, int) or batch_size < 1):
        raise ValueError(f"batch_size={batch_size!r} is invalid: need an integer >= 1 or None")
    if batch.dimension == 2:
        return _run_plane_batch(batch, keys, mode, batch_size, gain, prior)
    older = older_gain_arguments(batch, gain, prior, "sweep.run")  # deprecated: as observer
    if older or isinstance(batch.observer, AveragedOutputs):
        gain, prior = (gain, prior) if older else _shared_observer(batch)
        return _run_filters(batch, keys, mode, batch_size, gain, prior)
    if mode == "auto":
        adaptive = batch.noise is None and not batch.solver.fixed_step
        mode = "map" if adaptive and not _is_sharded(batch) else "vmap"
    members = batch_size_of(batch)
    at_once = members if mode == "vmap" else min(members, batch_size or 1)
    check_memory(
        f"sweep.run of {members} members ({at_once} at once)",
        at_once * batch.memory_estimate() + members * batch.trajectory_bytes(),
        "pass mode='map' with a smaller batch_size, or split the batch",
    )
    varying, shared = split_shared(batch)
    steps = _static_steps(batch) if batch.noise is None else 0
    return _run(varying, shared, keys, mode, batch_size, steps)


def _run_plane_batch(batch, keys, mode, chunk, gain, prior) -> PlaneTrajectory:
    """`run` for a batch of plane scenarios: `plane.simulate` of every member, one
    compiled call (the plane's steps are fixed, so `"auto"` is `"vmap"`)."""
    if any(given is not None for given in (gain, prior)):
        raise ValueError(
            "gain and prior are invalid for a batch of plane scenarios: its filter is the "
            "batch's observer (AveragedOutputs or a plane.PlaneFilter)"
        )
    # The honest prior draws each member's initial error from its key, noise or not.
    drawn = isinstance(batch.observer, AveragedOutputs) and batch.observer.honest
    if batch.noise is None and keys is not None and not drawn:
        raise ValueError("keys were given but the batch has no noise: the runs are noise-free")
    if (batch.noise is not None or drawn) and keys is None:
        needs = "noise" if batch.noise is not None else "an honest prior (initial_state='prior')"
        raise ValueError(f"the batch has {needs}: pass keys, one jax.random.key per member")
    members = batch_size_of(batch)
    mode = "vmap" if mode == "auto" else mode
    at_once = members if mode == "vmap" else min(members, chunk or 1)
    m = np.shape(batch.sensors.positions)[-2]
    check_memory(
        f"sweep.run of {members} planar members ({at_once} at once)",
        8
        * (
            at_once * batch.mesh.n_unknowns * (2 * batch.num_saves + 40)
            + members * batch.num_saves * (1 + 6 * m)
        ),
        "pass mode='map' with a smaller batch_size, or split the batch",
    )
    varying, shared = split_shared(batch)
    return _run_plane(varying, shared, keys, mode, chunk)


@eqx.filter_jit
def _run_plane(varying, shared, keys, mode, chunk) -> PlaneTrajectory:
    def one(args):
        part, key = args
        return simulate_plane(eqx.combine(part, shared), False, key)

    if mode == "vmap":
        return jax.vmap(one)((varying, keys))
    return jax.lax.map(one, (varying, keys), batch_size=chunk)


@eqx.filter_jit
def _run(varying, shared, keys, mode, chunk, steps) -> Trajectory:
    def one(args):
        part, key = args
        scenario = eqx.combine(part, shared)
        return simulate_static(scenario, key, throw=False, steps=steps)

    args = (varying, keys)
    if mode == "vmap":
        return jax.vmap(one)(args)
    return jax.lax.map(one, args, batch_size=chunk)


def _shared_observer(batch: Scenario) -> tuple[Gain, Array | None]:
    # One filter serves the batch: its gain and prior must not vary between members.
    first = member(batch, 0).observer
    for name, value in (("gain.scale", first.gain.scale), ("prior", first.prior)):
        batched = batch.observer.gain.scale if name == "gain.scale" else batch.observer.prior
        if value is not None and not np.all(np.asarray(batched) == np.asarray(value)):
            raise ValueError(
                f"observer.{name} varies between the batch's members: one filter runs a "
                "batch, give every member the same observer"
            )
    return first.gain, first.prior


def _run_filters(batch, keys, mode, chunk, gain, prior) -> FilterRun:
    check_filter(member(batch, 0), gain, prior)  # the kind and sizes every member shares
    members = batch_size_of(batch)
    at_once = members if mode in ("auto", "vmap") else min(members, chunk or 1)
    n = batch.mesh.n_unknowns
    per_member = batch.memory_estimate() + 8 * batch.num_saves * n
    if gain.kind == "kalman":
        per_member += 32 * n * n  # the Riccati matrix in each stage of a step
    check_memory(
        f"sweep.run of {members} filter members ({at_once} at once)",
        at_once * per_member + members * batch.trajectory_bytes(),
        "pass mode='map' with a smaller batch_size, or split the batch",
    )
    if keys is None:
        steps = _static_steps(batch, filter_steps)
    else:
        steps = noisy_filter_steps(batch)
    varying, shared = split_shared(batch)
    prior = None if prior is None else jnp.asarray(prior, batch.sensors.positions.dtype)
    return _run_filter_batch(varying, shared, keys, mode, chunk, steps, gain, prior)


@eqx.filter_jit
def _run_filter_batch(varying, shared, keys, mode, chunk, steps, gain, prior) -> FilterRun:
    def one(args):
        part, key = args
        scenario = eqx.combine(part, shared)
        return integrate_filter(scenario, gain, key, prior, None, steps)

    args = (varying, keys)
    if mode == "map":
        return jax.lax.map(one, args, batch_size=chunk)
    return jax.vmap(one)(args)  # fixed steps: no lockstep loss


def run_many(batches: Mapping[str, Scenario], keys: PRNGKeyArray | None = None, **options) -> dict:
    """Several batches (e.g. one per policy kind), each as `run` does it (`options`: those
    of `run`, the same for every batch).

    Arguments:
        batches: the batched scenarios by name.
        keys: the `keys` of `run`, one `jax.random.key` per member (shape `(members,)`), the
            same for every batch; required with noise, `None` (default) otherwise.
        **options (Any): the other options of `run`, the same for every batch.

    Returns:
        `{name: run(batch, keys, **options)}`: one batched `Trajectory` (or `FilterRun`,
            `plane.PlaneTrajectory`) per name.

    Raises:
        ValueError: as `run` raises it for any batch.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import sweep
        >>> base = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5, num_saves=3)
        >>> batch, coords = sweep.grid(base, max_sensors=2)  # members with 1 and 2 sensors
        >>> runs = sweep.run_many({"fixed": batch, "also fixed": batch})
        >>> {name: run.error_norms.shape for name, run in runs.items()}
        {'fixed': (2, 3), 'also fixed': (2, 3)}
    """
    return {name: run(b, keys, **options) for name, b in batches.items()}


def device_mesh(devices: Sequence[jax.Device] | None = None) -> jax.sharding.Mesh:
    """A one-axis (`"batch"`) mesh over the devices, with `Auto` axis types.

    `jax.make_mesh` defaults to explicit axis types in recent JAX, which breaks a
    vmapped diffrax solve under sharding; automatic axes work.

    Arguments:
        devices: the devices; `None` (default): `jax.devices()`.

    Returns:
        (jax.sharding.Mesh): the mesh, one `"batch"` axis with one entry per device.

    Examples:
        >>> import jax
        >>> from jaxsense import sweep
        >>> mesh = sweep.device_mesh()
        >>> mesh.axis_names, mesh.devices.size == len(jax.devices())
        (('batch',), True)
    """
    devices = jax.devices() if devices is None else list(devices)
    return jax.sharding.Mesh(np.asarray(devices), ("batch",), axis_types=(AxisType.Auto,))


def shard(batch: Scenario, mesh: jax.sharding.Mesh | None = None) -> Scenario:
    """Place a batch on every device of `mesh`, split along the batch axis.

    The batch size must be a multiple of the number of devices (pad with `pad`).
    Multi-host: call `jax.distributed.initialize()` first on every host; `jax.devices()`
    then lists the devices of all hosts and the same code runs unchanged.

    Arguments:
        batch: a batched scenario; its size must be a multiple of the mesh's devices.
        mesh: the device mesh; `None` (default): `device_mesh()`.

    Returns:
        (Scenario): the same batch, every leaf placed with `NamedSharding(mesh,
            PartitionSpec("batch"))`.

    Raises:
        ValueError: if the batch size is not a multiple of the number of devices.

    Examples:
        >>> import jax
        >>> import jaxsense as js
        >>> from jaxsense import sweep
        >>> base = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5, num_saves=3)
        >>> batch, members = sweep.pad(sweep.sensor_count_batch(base, 3), len(jax.devices()))
        >>> sharded = sweep.shard(batch)
        >>> sharded.sensors.positions.sharding.spec[0], members
        ('batch', 3)
    """
    mesh = device_mesh() if mesh is None else mesh
    size, devices = batch_size(batch), mesh.devices.size
    if size % devices:
        raise ValueError(
            f"batch size {size} is not a multiple of the {devices} devices: pad it first"
        )
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    return jax.tree.map(lambda leaf: jax.device_put(leaf, sharding), batch)


def pad(batch: Scenario, multiple: int) -> tuple[Scenario, int]:
    """Repeat the last member until the size is a multiple of `multiple`; returns the size.

    Arguments:
        batch: a batched scenario.
        multiple: the size to pad to a multiple of, an integer `>= 1` (e.g. the number of
            devices).

    Returns:
        `(padded, size)`: the padded batch and the number of members before padding.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import sweep
        >>> base = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5, num_saves=3)
        >>> padded, size = sweep.pad(sweep.sensor_count_batch(base, 3), 4)
        >>> sweep.batch_size(padded), size  # size: the members before padding
        (4, 3)
    """
    size = batch_size(batch)
    extra = (-size) % multiple
    if extra == 0:
        return batch, size
    padded = jax.tree.map(
        lambda leaf: jnp.concatenate([leaf, jnp.repeat(leaf[-1:], extra, axis=0)]), batch
    )
    return padded, size


def summarise(trajectories: Trajectory) -> dict[str, Float[np.ndarray, "..."]]:
    """Per-member scalars of a batched trajectory.

    Arguments:
        trajectories: a batched `Trajectory` (leading member axis, e.g. from `run`).

    Returns:
        `{"final_error_l2", "integrated_squared_error", "result", "num_steps"}`, NumPy arrays
            of shape `(members,)`.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import sweep
        >>> base = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5, num_saves=3)
        >>> batch, coords = sweep.grid(base, max_sensors=2)  # members with 1 and 2 sensors
        >>> numbers = sweep.summarise(sweep.run(batch))
        >>> sorted(numbers), numbers["result"].tolist()
        (['final_error_l2', 'integrated_squared_error', 'num_steps', 'result'], [0, 0])
    """
    return {
        "final_error_l2": np.asarray(trajectories.error_norms[:, -1]),
        "integrated_squared_error": np.asarray(trajectories.integrated_squared_error),
        "result": np.asarray(trajectories.result),
        "num_steps": np.asarray(trajectories.num_steps),
    }


class SweepTables(NamedTuple):
    """What `jaxsense sweep` writes for one policy's batch: the NPZ arrays (keys
    `policy/...`), one JSON record per member, the sensor-count table at the default gain,
    and the gain table (None without a gain axis).

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import sweep
        >>> base = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5, num_saves=3)
        >>> batch, coords = sweep.grid(base, max_sensors=2)  # members with 1 and 2 sensors
        >>> tables = sweep.tabulate("fixed", sweep.run(batch), coords, size=2)
        >>> isinstance(tables, sweep.SweepTables), tables._fields
        (True, ('arrays', 'members', 'sensor_count', 'gains'))
    """

    arrays: dict
    members: list
    sensor_count: dict
    gains: dict | None


def tabulate(
    policy: str,
    trajectories: Trajectory,
    coords: dict[str, list],
    size: int,
    gain: str | None = None,
    default: float | None = None,
) -> SweepTables:
    """The tables of a `grid(..., max_sensors=...)` batch's run (its first `size` members,
    padding dropped). With a `gain` axis, the sensor-count table is taken at the grid
    value nearest `default`.

    Arguments:
        policy: the policy's name, the prefix of the NPZ keys (`policy/...`).
        trajectories: the batch's run, a batched `Trajectory`.
        coords: the grid's coordinates (`grid`'s second result), one list per axis with an
            entry per member; it has `"sensors"`.
        size: the members before padding (`pad`'s second result).
        gain: the name of the gain axis in `coords`, if any; `None` (default): no gain axis.
        default: with `gain`, the gain value whose nearest grid value gives the sensor-count
            table.

    Returns:
        (SweepTables): `arrays` (NPZ arrays: times `(num_saves,)`, error norms and sensor
            paths `(size, num_saves, ...)`, per-member scalars `(size,)`), `members` (one dict
            per member), `sensor_count` (lists by sensor count) and `gains` (`None` without
            `gain`).

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import sweep
        >>> base = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5, num_saves=3)
        >>> batch, coords = sweep.grid(base, max_sensors=2)  # members with 1 and 2 sensors
        >>> tables = sweep.tabulate("fixed", sweep.run(batch), coords, size=2)
        >>> tables.sensor_count["sensors"], tables.gains
        ([1, 2], None)
        >>> [round(e, 4) for e in tables.sensor_count["final_error_l2"]]  # two sensors do better
        [0.2091, 0.1819]
        >>> tables.arrays["fixed/error_l2"].shape, sorted(tables.members[0])[:2]
        ((2, 3), ['final_error_l2', 'integrated_squared_error'])
    """
    numbers = {k: v[:size] for k, v in summarise(trajectories).items()}
    arrays = {
        f"{policy}/times": np.asarray(trajectories.times[0]),
        f"{policy}/error_l2": np.asarray(trajectories.error_norms[:size]),
        f"{policy}/sensor_positions": np.asarray(trajectories.sensor_positions[:size]),
        **{f"{policy}/{name}": values for name, values in numbers.items()},
        **{f"{policy}/coord_{name}": np.asarray(values) for name, values in coords.items()},
    }
    members = [
        {
            **{name: coords[name][i] for name in coords},
            **{name: numbers[name][i].item() for name in numbers},
        }
        for i in range(size)
    ]
    counts = np.asarray(coords["sensors"])
    gains = None
    if gain is None:
        pick = np.ones(size, bool)
    else:
        values = np.asarray(coords[gain])
        pick = values == values[np.argmin(np.abs(values - default))]
        gains = {
            "gain": gain,
            "values": sorted(set(values.tolist())),
            "by_sensors": {
                int(m): [
                    numbers["integrated_squared_error"][i] for i in np.flatnonzero(counts == m)
                ]
                for m in sorted(set(counts.tolist()))
            },
        }
    sensor_count = {
        "sensors": counts[pick].tolist(),
        "final_error_l2": numbers["final_error_l2"][pick].tolist(),
        "integrated_squared_error": numbers["integrated_squared_error"][pick].tolist(),
    }
    return SweepTables(arrays, members, sensor_count, gains)
