"""Filters in the plane: averaged outputs, the `C*` and `κ C*` gains and a reduced-rank
Kalman–Bucy gain.

Two observers run them: `jaxsense.AveragedOutputs(Gain(kind, κ), prior=p0,
initial_state)`, the line's observer, whose Kalman model reads `q, r, ℓ` from the
scenario's `PlaneNoise` and its modes from `plane.SolverSettings.modes`; and the older
`PlaneFilter(gain, modes, q, r, p0, ℓ)`, which carries its model itself. Both resolve to
one `FilterModel` when a run is built, and only that is read by the numerics.

Measurement model (as for the 1D filters, `docs/optimal_filtering.md`): one averaged
output per vehicle, `y_k = ∫ c_k x dξ + v_k`, `v` white with intensity `r I`. Process
noise is a smooth random field, white in time, whose L2-orthonormal sine modes are
independent with intensities `q · g_ij`, `g_ij = exp(-½ ℓ² π² (i²/lx² + j²/ly²))` (a
squared-exponential spectrum of length scale `ℓ`, `_grid.noise_spectrum`); the prior of
the initial error is `p0 · g_ij` on the same modes. `PlaneNoise` draws that field and the
output noise for Monte Carlo runs.

**Why reduced rank.** The full covariance of a 128 x 128 grid has 2.6·10⁸ entries. The
Kalman–Bucy gain is computed from the Riccati equation restricted to the `Kx x Ky`
lowest modes (a spectral Galerkin projection of the covariance: `P ≈ [[P_r, 0], [0, 0]]`),

    P_r' = F_r P_r + P_r F_rᵀ + Q_r - P_r H_rᵀ R⁻¹ H_r P_r,    K = P_r H_rᵀ R⁻¹,

with `F_r` the modal block of `-M⁻¹(a1 K + a3 M + Adv)` and `H_r` the outputs of the
lowest modes at the current positions; the gain corrects those modes only. Noise and
prior live mostly there (their spectrum falls like a Gaussian), diffusion damps the rest
fastest, and the advection's coupling out of the block is what the truncation neglects:
`tests/test_plane_filtering.py` measures that against the full Riccati solution on a
small grid. The diagonal of `F_r` (the diffusion) is integrated exactly
(`DiagonalExponentialRK`), like the field.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._checks import check_scalar, float_leaf
from .._defaults import PLANE
from .._observers import AbstractObserver, AveragedOutputs
from ._grid import Grid, Kronecker, noise_spectrum

GAINS = ("adjoint", "kalman")


class PlaneFilter(AbstractObserver):
    """Averaged outputs and the observer gain: `"adjoint"` (`L = C*`) or `"kalman"` (the
    reduced-rank Kalman–Bucy gain on the `modes = (Kx, Ky)` lowest modes). The noise
    intensities and the prior are the Kalman gain's model; the noise a run actually sees
    is the scenario's `PlaneNoise` (none by default). With the Kalman gain a run also
    reports the filter's own `expected_error_norms`. The fields, which are also the
    constructor's arguments (in this order):

    Attributes:
        gain: `"kalman"` (default) or `"adjoint"` (static).
        modes: `(Kx, Ky)`, the modes the Kalman gain keeps, two integers `>= 1` (default
            `PLANE["modes"]` = (12, 12); static).
        process_noise: the model's `q >= 0` (default `PLANE["process_noise"]` = 1e-3).
        measurement_noise: the model's `r > 0` (default `PLANE["measurement_noise"]`).
        prior_variance: the prior's variance `p0 >= 0` (default
            `PLANE["prior_variance"]` = 1e-2).
        length_scale: the process noise's length scale `ℓ >= 0`, in units of length
            (default `PLANE["length_scale"]` = 0.1).

    `AveragedOutputs(Gain(gain), prior=p0)` with a `PlaneNoise(q, r, ℓ)` and
    `plane.SolverSettings(modes=modes)` runs the same filter (the same numbers, bit for
    bit) and also offers `Gain("scaled", κ)` and the honest prior.

    Returns:
        (PlaneFilter): the observer, for `Scenario(observer=...)` in the plane.

    Raises:
        ValueError: if `gain` is not `"kalman"` or `"adjoint"`, `modes` not two integers
            `>= 1`, `measurement_noise` not `> 0` or another intensity negative or not
            finite.

    Examples:
        >>> import jax
        >>> import jaxsense as js
        >>> from jaxsense import plane
        >>> scenario = js.Scenario(plane.Sensors(), mesh=plane.Grid(8, 8), t_final=0.5,
        ...                        num_saves=3, observer=plane.PlaneFilter(modes=(3, 3)),
        ...                        noise=plane.PlaneNoise())
        >>> run = js.simulate(scenario, key=jax.random.key(0))
        >>> run.error_norms.shape, run.expected_error_norms.shape
        ((3,), (3,))
        >>> plane.PlaneFilter(gain="scaled")
        Traceback (most recent call last):
        ...
        ValueError: gain='scaled' is invalid: choose one of ('adjoint', 'kalman')
    """

    gain: str = eqx.field(static=True, default="kalman")
    modes: tuple[int, int] = eqx.field(static=True, default=PLANE["modes"])
    process_noise: Float[ArrayLike, ""] = eqx.field(
        default=PLANE["process_noise"], converter=float_leaf
    )
    measurement_noise: Float[ArrayLike, ""] = eqx.field(
        default=PLANE["measurement_noise"], converter=float_leaf
    )
    prior_variance: Float[ArrayLike, ""] = eqx.field(
        default=PLANE["prior_variance"], converter=float_leaf
    )
    length_scale: Float[ArrayLike, ""] = eqx.field(
        default=PLANE["length_scale"], converter=float_leaf
    )

    def __check_init__(self):
        if self.gain not in GAINS:
            raise ValueError(f"gain={self.gain!r} is invalid: choose one of {GAINS}")
        if len(self.modes) != 2 or not all(
            isinstance(k, int | np.integer) and k >= 1 for k in self.modes
        ):
            raise ValueError(f"modes={self.modes!r} is invalid: need two integers >= 1")
        check_scalar("process_noise", self.process_noise, nonnegative=True)
        check_scalar("measurement_noise", self.measurement_noise, positive=True)
        check_scalar("prior_variance", self.prior_variance, nonnegative=True)
        check_scalar("length_scale", self.length_scale, nonnegative=True)

    def describe(self) -> str:
        gain = "L = C*" if self.gain == "adjoint" else f"Kalman–Bucy on {self.modes} modes"
        return f"averaged outputs in the plane, {gain}"

    def block(self, grid: Grid) -> tuple[int, int]:
        """The modes actually kept (at most every mode of the grid)."""
        return kept_modes(self.modes, grid)

    def spectrum(self, grid: Grid) -> Float[Array, "Kx Ky"]:
        """Modal intensities per unit `q` (and `p0`) on the kept modes."""
        return noise_spectrum(grid, self.length_scale, self.block(grid))

    def resolved(self) -> FilterModel:
        """The one internal filter model this observer runs as (`FilterModel`).

        Examples:
            >>> from jaxsense import plane
            >>> plane.PlaneFilter(modes=(2, 3)).resolved().modes
            (2, 3)
        """
        return FilterModel(
            self.gain,
            self.modes,
            process_noise=self.process_noise,
            measurement_noise=self.measurement_noise,
            prior_variance=self.prior_variance,
            length_scale=self.length_scale,
        )


def kept_modes(modes: tuple[int, int], grid: Grid) -> tuple[int, int]:
    """`modes` clipped to the grid's: at most every mode of the grid.

    Examples:
        >>> from jaxsense.plane import Grid
        >>> kept_modes((12, 12), Grid(8, 8)), kept_modes((3, 5), Grid(8, 8))
        ((7, 7), (3, 5))
    """
    return min(modes[0], grid.nx - 1), min(modes[1], grid.ny - 1)


class FilterModel(eqx.Module):
    """What a planar run of averaged outputs needs: the gain and the Kalman gain's model.

    Both plane observers of averaged outputs resolve to it when a run is built, so one
    code path runs them: `PlaneFilter(gain, modes, q, r, p0, ℓ)` as it is, and
    `AveragedOutputs(Gain(kind, κ), prior=p0, initial_state)` with `q, r, ℓ` read from the
    scenario's `PlaneNoise` and `modes` from its `plane.SolverSettings`. `scale` is `κ` of
    `L = κ C*` (1 for the other gains), an array leaf: one program serves every `κ`.
    `honest` is `initial_state="prior"`: the true initial error is drawn from the prior.

    Examples:
        >>> from jaxsense import plane
        >>> model = plane.PlaneFilter("adjoint", (3, 3)).resolved()
        >>> model.gain, model.modes, float(model.scale)
        ('adjoint', (3, 3), 1.0)
    """

    gain: str = eqx.field(static=True)
    modes: tuple[int, int] = eqx.field(static=True)
    scale: Float[ArrayLike, ""] = eqx.field(default=1.0, converter=float_leaf)
    process_noise: Float[ArrayLike, ""] = eqx.field(default=0.0, converter=float_leaf)
    measurement_noise: Float[ArrayLike, ""] = eqx.field(default=1.0, converter=float_leaf)
    prior_variance: Float[ArrayLike, ""] = eqx.field(default=0.0, converter=float_leaf)
    length_scale: Float[ArrayLike, ""] = eqx.field(
        default=PLANE["length_scale"], converter=float_leaf
    )
    honest: bool = eqx.field(static=True, default=False)

    def block(self, grid: Grid) -> tuple[int, int]:
        """The modes actually kept (at most every mode of the grid)."""
        return kept_modes(self.modes, grid)

    def spectrum(self, grid: Grid) -> Float[Array, "Kx Ky"]:
        """Modal intensities per unit `q` (and `p0`) on the kept modes."""
        return noise_spectrum(grid, self.length_scale, self.block(grid))


def filter_model(scenario) -> FilterModel | None:
    """The scenario's averaged-output filter as a `FilterModel`, or `None` for the
    paper's distributed outputs.

    Examples:
        >>> import jaxsense as js
        >>> from jaxsense import plane
        >>> scenario = js.Scenario(plane.Sensors(), mesh=plane.Grid(8, 8),
        ...                        observer=js.AveragedOutputs(js.Gain("scaled", 3.0)),
        ...                        solver=plane.SolverSettings(modes=(4, 4)))
        >>> model = filter_model(scenario)
        >>> model.gain, model.modes, float(model.scale), float(model.prior_variance)
        ('scaled', (4, 4), 3.0, 0.0)
    """
    observer = scenario.observer
    if isinstance(observer, PlaneFilter):
        return observer.resolved()
    if not isinstance(observer, AveragedOutputs):
        return None
    noise = scenario.noise
    model = {}
    if noise is not None:
        model = dict(
            process_noise=noise.process_intensity,
            measurement_noise=noise.measurement_intensity,
            length_scale=noise.length_scale,
        )
    return FilterModel(
        observer.gain.kind,
        scenario.solver.modes,
        scale=observer.gain.scale,
        prior_variance=0.0 if observer.prior is None else observer.prior,
        honest=observer.honest,
        **model,
    )


def sine_columns(n: int, k: int) -> np.ndarray:
    """The first `k` orthonormal DST-I vectors of length `n - 1`, padded with the boundary
    zeros: `(n + 1, k)`, row `i` is node `i` (0 and `n` on the boundary)."""
    nodes = np.arange(0, n + 1)[:, None]
    modes = np.arange(1, k + 1)[None, :]
    return np.sqrt(2.0 / n) * np.sin(np.pi * nodes * modes / n)


def modal_advection(grid: Grid, wind: Kronecker, block: tuple[int, int]) -> Array:
    """The `r x r` block (`r = Kx Ky`, row-major modes) of `M⁻¹ Adv` in the modal basis:
    `Σ_k (Sx A_k Sx)[:Kx, :Kx] ⊗ (Sy B_k Sy)[:Ky, :Ky]`, rows divided by `μx μy`."""
    kx, ky = block
    sx = jnp.asarray(sine_columns(grid.nx, kx)[1:-1])
    sy = jnp.asarray(sine_columns(grid.ny, ky)[1:-1])
    if isinstance(wind, Kronecker):
        total = sum(
            jnp.kron(sx.T @ a.to_dense() @ sx, sy.T @ b.to_dense() @ sy)
            for a, b in zip(wind.x_factors, wind.y_factors, strict=True)
        )
    else:  # a general stencil (WindField): applied to each of the block's modes
        modes = jnp.einsum("ip,jq->pqij", sx, sy).reshape(kx * ky, *grid.shape)
        applied = jax.vmap(wind)(modes)  # (r, Nx, Ny): Adv ψ_q
        total = jnp.einsum("ip,jq,sij->pqs", sx, sy, applied).reshape(kx * ky, kx * ky)
    mx, _, my, _ = grid.mass_eigenvalues()
    mass = (mx[:kx, None] * my[None, :ky]).reshape(-1)
    return total / mass[:, None]


def block_outputs(windows, c_weights, grid: Grid, block: tuple[int, int]) -> Array:
    """`H[k, (i, j)] = ∫ c_k ψ_ij` for the block's modes `ψ_ij` (nodal values
    `Sx[:, i] Sy[:, j]ᵀ`), from each sensor's window: `(m, Kx Ky)`."""
    kx, ky = block
    sx, sy = jnp.asarray(sine_columns(grid.nx, kx)), jnp.asarray(sine_columns(grid.ny, ky))
    rows = (windows.size[0] + 1, kx)
    cols = (windows.size[1] + 1, ky)

    def one(start, weights):
        zero = jnp.zeros((), start.dtype)
        wx = jax.lax.dynamic_slice(sx, (start[0], zero), rows)  # window nodes x modes
        wy = jax.lax.dynamic_slice(sy, (start[1], zero), cols)
        at_x, at_y = windows.to_points(wx, 0, 0), windows.to_points(wy, 0, 1)  # points x modes
        return (at_x.T @ weights @ at_y).reshape(-1)

    return jax.vmap(one)(windows.starts, c_weights)
