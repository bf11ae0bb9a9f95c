"""The plane's sampled model: the exact discretisation between samples on a block of modes.

`jaxsense.estimate` in the plane runs the line's sampled-data filter (`jaxsense._estimate`)
on the plane filter's own reduced model, the `Kx x Ky` lowest sine modes of the grid
(`plane.SolverSettings.modes`, `_filtering`): with `Z_r` the block's modal coefficients
(row-major `(i, j)`),

    Z_r' = F_r Z_r + w_r,   F_r = diag(rates_r) - (M⁻¹ Adv)_r,   w_r ~ intensity q g_r,
    Z_{r,i+1} = Phi Z_{r,i} + w_i,  Phi = exp(D F_r),  Q = ∫_0^D exp(t F_r) q g_r exp(t F_r)ᵀ dt,
    y_i = H_r(s(t_i)) Z_{r,i} + v_i,   H_r[k, (i, j)] = ∫ c_k ψ_ij,   v_i ~ N(0, (r / D) I),

(`rates_r` the diffusion and decay of the block's modes, `(M⁻¹ Adv)_r` `modal_advection`,
`g_r` the process noise's spectrum `noise_spectrum`, `H_r` `block_outputs`; `Phi` and `Q`
by `time_invariant_interval`, as on the line). The estimate is the block's field, the modes
outside it are zero in it: what that neglects is said and measured in docs/guide/data.md.

`draw` draws the truth of `jaxsense.draw_data` from the same construction on *every* mode of
the grid (the full Galerkin model of the plane, dense: small grids), so a filter on a block
smaller than the grid meets the modes it neglects.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._covariance import time_invariant_interval
from .._integrators import exponential_inputs
from .._problem import FIXED_STEP_LIMIT
from ._coefficients import explicit_operator, initial_values, process_rates, source_load
from ._filtering import block_outputs, filter_model, kept_modes, modal_advection
from ._grid import ConstantWind, Grid, noise_spectrum, to_modal, to_nodal
from ._guidance import FixedGuidance, OpenLoopGuidance
from ._sensors import RadialSmoothedBox, sensor_terms


class BlockModel(eqx.Module):
    """The sampled model on a block of modes (`r = Kx Ky` of them, row-major `(i, j)`):
    what the sampled-data filter reads. `mass` and `mass_inverse` are `M` and `M⁻¹` on the
    block (diagonal, held dense: `r` is small); `x0`, `p0` the estimate's start and its
    error covariance; `generator` the block's `F_r`, whose exponential `phi` is, and
    `process` the scenario's, whose known source enters by `source_inputs`.

    Examples:
        >>> import jax.numpy as jnp
        >>> import jaxsense as js
        >>> from jaxsense import plane
        >>> scenario = js.Scenario(plane.Sensors(), mesh=plane.Grid(8, 8), t_final=0.5,
        ...                        noise=plane.PlaneNoise(), observer=js.AveragedOutputs(),
        ...                        solver=plane.SolverSettings(modes=(2, 3)))
        >>> model = block_model(scenario, plane.RadialSmoothedBox(0.1), jnp.asarray(0.05))
        >>> model.phi.shape, model.output_matrix(jnp.asarray([[0.5, 0.5]])).shape
        ((6, 6), (1, 6))
    """

    grid: Grid
    shape: RadialSmoothedBox
    block: tuple[int, int] = eqx.field(static=True)
    phi: Float[Array, "r r"]
    q: Float[Array, "r r"]
    mass: Float[Array, "r r"]
    mass_inverse: Float[Array, "r r"]
    x0: Float[Array, " r"]
    p0: Float[Array, "r r"]
    generator: Float[Array, "r r"]
    process: eqx.Module  # the scenario's PlaneProcess (its source, on the block)

    def output_matrix(self, positions: Float[Array, "m 2"]) -> Float[Array, "m r"]:
        """`H_r(s)`: the averaged outputs `∫ c_k ψ_ij` of the block's modes."""
        terms = sensor_terms(self.grid, self.shape, positions)
        return block_outputs(terms.windows, terms.c * terms.weights, self.grid, self.block)

    def source_inputs(self, times, step) -> Float[Array, "k r"]:
        """The known source's input over each step on the block (`_estimate.source_inputs`
        of the line; zero without a source)."""
        if self.process.source is None:
            return jnp.zeros((times.shape[0], self.phi.shape[0]), times.dtype)
        kx, ky = self.block

        def load(t):  # the load's modal coefficients on the block (the DST is orthonormal)
            return to_modal(source_load(self.process, self.grid, t))[:kx, :ky].reshape(-1)

        return exponential_inputs(self.generator, self.mass_inverse, load, times, step)

    def to_field(self, coefficients: Float[Array, "k r"]) -> Float[Array, "k Nx Ny"]:
        """Nodal fields at the interior nodes of the block's coefficients (the modes
        outside the block zero)."""
        kx, ky = self.block
        modal = coefficients.reshape(*coefficients.shape[:-1], kx, ky)
        nx, ny = self.grid.shape
        pad = [(0, 0)] * (modal.ndim - 2) + [(0, nx - kx), (0, ny - ky)]
        return to_nodal(jnp.pad(modal, pad))


def filter_block(scenario) -> tuple[int, int]:
    """The filter's block: `scenario.solver.modes`, at most the grid's."""
    return kept_modes(scenario.solver.modes, scenario.mesh)


def initial_modes(scenario, field=None) -> Float[Array, "Nx Ny"]:
    """The process's initial field (or `field`, a function or `PiecewiseBilinear`) on every
    mode."""
    field = scenario.process.initial if field is None else field
    return to_modal(initial_values(field, scenario.mesh))


def block_model(scenario, shape: RadialSmoothedBox, step, block=None) -> BlockModel:
    """The sampled model of `scenario` on `block` (default: the filter's, `filter_block`)
    with sampling step `step`; the estimate starts as the plane's filters do: at the
    process's initial field with an honest prior (`initial_state="prior"`), else at its
    `initial_estimate` (zero by default), with `P = p0 g` on the block. Varying
    coefficients enter as in the runs: the reference rates on the diagonal and the explicit
    stencil's block (`_coefficients`)."""
    grid = scenario.mesh
    block = filter_block(scenario) if block is None else block
    kx, ky = block
    process, noise = scenario.process, scenario.noise
    rates = process_rates(process, grid)[:kx, :ky].reshape(-1)
    advection = modal_advection(grid, explicit_operator(process, grid), block)
    generator = jnp.diag(rates) - advection
    spectrum = noise_spectrum(grid, noise.length_scale, block).reshape(-1)
    forcing = jnp.diag(noise.process_intensity * spectrum)
    phi, q, _, _ = time_invariant_interval(generator, forcing, step)
    mass = grid.mass()[:kx, :ky].reshape(-1)
    f = filter_model(scenario)
    x0 = jnp.zeros(kx * ky, mass.dtype)
    if f.honest:
        x0 = initial_modes(scenario)[:kx, :ky].reshape(-1)
    elif process.initial_estimate is not None:
        x0 = initial_modes(scenario, process.initial_estimate)[:kx, :ky].reshape(-1)
    return BlockModel(
        grid=grid, shape=shape, block=block, phi=phi, q=0.5 * (q + q.T),
        mass=jnp.diag(mass), mass_inverse=jnp.diag(1.0 / mass), x0=x0,
        p0=jnp.diag(f.prior_variance * spectrum), generator=generator, process=process,
    )  # fmt: skip


def check_draw(scenario, sample_step: float) -> int:
    """The plane's refusals of `draw_data` (the shape, the policy, the step, the grid's
    size); returns the number of samples."""
    if not isinstance(scenario.policy, FixedGuidance | OpenLoopGuidance):
        raise ValueError(
            f"policy={type(scenario.policy).__name__} is invalid for draw_data: the vehicles "
            "must not read the measurements (plane.FixedGuidance or plane.OpenLoopGuidance)"
        )
    t_final = float(scenario.t_final)
    if not (isinstance(sample_step, int | float) and 0 < sample_step <= t_final):
        raise ValueError(f"sample_step={sample_step!r} is invalid: need 0 < step <= {t_final:g}")
    intervals = t_final / sample_step
    if abs(intervals - round(intervals)) > 1e-9 * max(1.0, intervals):
        raise ValueError(
            f"sample_step={sample_step!r} is invalid in the plane: need a whole fraction of "
            f"t_final={t_final:g} (the vehicles' paths are saved at the samples)"
        )
    grid = scenario.mesh
    if grid.n_unknowns > FIXED_STEP_LIMIT:
        raise ValueError(
            f"grid {grid.nx} x {grid.ny} is invalid for draw_data: the truth is drawn on every "
            f"mode of the grid, a dense model of {grid.n_unknowns} unknowns, allowed up to "
            f"{FIXED_STEP_LIMIT}; draw on a coarser grid (the data do not depend on the grid)"
        )
    return round(intervals) + 1


def _paths(scenario, count: int) -> Float[Array, "k m 2"]:
    """The vehicles' positions at the `count` samples: at rest, or by a noise-free run of
    the scenario saved there (its paths do not depend on the measurements)."""
    positions = jnp.asarray(scenario.sensors.positions)
    if isinstance(scenario.policy, FixedGuidance):
        return jnp.broadcast_to(positions, (count, *positions.shape))
    from .._observers import DistributedOutputs
    from .._problem import Scenario
    from ._simulate import simulate

    paths = Scenario(
        scenario.sensors, process=scenario.process, mesh=scenario.mesh,
        policy=scenario.policy, t_final=scenario.t_final, num_saves=count,
        solver=scenario.solver, observer=DistributedOutputs(), motion=scenario.motion,
    )  # fmt: skip
    return simulate(paths).sensor_positions


def _draw(scenario, shape, step, positions, key):
    grid = scenario.mesh
    model = block_model(scenario, shape, step, grid.shape)
    n = grid.n_unknowns
    dtype = positions.dtype
    start, noise_key = jax.random.split(key)
    x0 = initial_modes(scenario).reshape(-1)
    f = filter_model(scenario)
    if f.honest:  # the truth at a draw from the prior around the estimate's start
        spectrum = noise_spectrum(grid, scenario.noise.length_scale).reshape(-1)
        x0 = x0 + jnp.sqrt(f.prior_variance * spectrum) * jax.random.normal(start, (n,), dtype)
    values, vectors = jnp.linalg.eigh(model.q)
    root = vectors * jnp.sqrt(jnp.maximum(values, 0.0))  # Q = root root^T (semidefinite)
    deviation = jnp.sqrt(scenario.noise.measurement_intensity / step)
    m = positions.shape[1]

    times = step * jnp.arange(positions.shape[0], dtype=dtype)
    forced = model.source_inputs(times, step)  # over the step that starts at t_i

    def advance(x, inputs):
        s, k, u = inputs
        kw, kv = jax.random.split(k)
        y = model.output_matrix(s) @ x + deviation * jax.random.normal(kv, (m,), dtype)
        return model.phi @ x + u + root @ jax.random.normal(kw, (n,), dtype), (x, y)

    keys = jax.random.split(noise_key, positions.shape[0])
    _, (states, outputs) = jax.lax.scan(advance, x0, (positions, keys, forced))
    return model.to_field(states), outputs


_draw_jit = eqx.filter_jit(_draw)


def draw(scenario, key, sample_step: float, count: int):
    """`(times, positions, outputs, truth)` of `draw_data` in the plane (checked by the
    caller): the truth's nodal fields `(k, Nx, Ny)`."""
    dtype = jnp.asarray(scenario.sensors.positions).dtype
    times = sample_step * np.arange(count)
    positions = jnp.asarray(_paths(scenario, count), dtype)
    shape = scenario.sensors.shape
    truth, outputs = _draw_jit(scenario, shape, jnp.asarray(sample_step, dtype), positions, key)
    return times, np.asarray(positions), np.asarray(outputs), truth


# `jaxsense.identify` in the plane: the constants the plane has (a `ConstantWind`'s
# components as `wind_x`, `wind_y`), the prior's variance `p0` of the modes and the one
# length scale `ℓ` of the process noise's and the prior's spectrum.
IDENTIFIABLE = (
    "diffusion",
    "decay",
    "wind_x",
    "wind_y",
    "process_intensity",
    "measurement_intensity",
    "prior_variance",
    "prior_length_scale",
)


def check_identify_names(names, scenario=None) -> None:
    """Refuse a parameter of `identify` that the plane (or the scenario's wind) does not
    have."""
    other = [name for name in names if name not in IDENTIFIABLE]
    if other:
        raise ValueError(
            f"parameter {other[0]!r} is invalid in the plane: choose from "
            f"{', '.join(IDENTIFIABLE)} (the wind's components are wind_x and wind_y; "
            "prior_length_scale is the plane's one spectrum's length scale, of the process "
            "noise and the prior alike)"
        )
    wind = None if scenario is None else scenario.process.wind
    if wind is not None and not isinstance(wind, ConstantWind):
        learnt = [name for name in names if name.startswith("wind_")]
        if learnt:
            raise ValueError(
                f"parameter {learnt[0]!r} is invalid with wind={type(wind).__name__}: "
                "wind_x and wind_y are a ConstantWind's components (vx, vy)"
            )


def with_prior(scenario, variance, length_scale):
    """The scenario with the prior `p0 = variance` on the modes and the spectrum's length
    scale `ℓ = length_scale` (the process noise's too)."""
    scenario = eqx.tree_at(lambda s: s.noise.length_scale, scenario, length_scale)
    return eqx.tree_at(lambda s: s.observer.prior, scenario, variance, is_leaf=lambda x: x is None)
