"""The expected estimation error: the Lyapunov equation of the error's second moment.

With `L = C*` the Galerkin error obeys `dE = F(s) E dt + (noise)`, `F(s) = M^-1 (A - Q(s))`,
whatever the true state is. If the sensor motion does not depend on the measurements
(fixed sensors, a planned path, the receding-horizon law on `P` itself), the second moment
`P = E[E E^T]` obeys `P' = F P + P F^T + S(s)` (`Observer.covariance_field`) and
`E||e(t)||^2 = tr(M P(t))` exactly, for the Galerkin model. It needs no knowledge of the
true state, so a vehicle can compute it online.

`P(0) = ebar_0 ebar_0^T + Sigma_0`: the known mean initial error (the paper's `x(0) - xhat(0)`)
plus an optional initial covariance. Without noise and with `Sigma_0 = 0`, `P = e e^T` and
`∫ tr(M P) dt` is the realised `∫ ||e||^2 dt` of `simulate`.

This module and `simulate.py` are the two places that call diffrax: this one integrates
the `n x n` matrix equation, which the receding-horizon planner also needs.
"""

from __future__ import annotations

import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ._fem import assemble_mass, interpolate
from ._guidance import AbstractSwitchedGuidance
from ._integrators import DiagonalExponentialRK, DiagonalLinearTerm, doublings
from ._observer import Observer, assemble_system_bands
from ._observers import AveragedOutputs
from ._problem import Noise, Scenario, SolverSettings
from ._sensors import noise_input_vectors, project_observer_gain
from .results import AbstractRun, result_code


class ExpectedError(AbstractRun):
    """The expected error of one scenario at `num_saves` uniform times from 0 to `t_final`.

    `expected_squared_errors[j] = tr(M P(t_j)) = E||e(t_j)||^2`;
    `integrated_expected_error = ∫_0^T tr(M P) dt`, integrated by the solver.

    Returned by `expected_error` (never built by hand); `k = num_saves`, `n` the mesh's
    unknowns, `m` the sensors.

    Attributes:
        times: the save times, `(k,)`.
        expected_squared_errors: `E||e(t_j)||^2`, `(k,)`.
        sensor_positions: `(k, m)`, in units of length.
        integrated_expected_error: `∫_0^T E||e||^2 dt`, a scalar.
        final_covariance: `P(T)`, `(n, n)`.
        num_steps: solver steps (fixed sensors: save intervals), a scalar.
        result: 0 on success, else a failure code.

    Examples:
        >>> import jaxsense as js
        >>> scenario = js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8), t_final=0.5,
        ...                        num_saves=3, noise=js.Noise())
        >>> expected = js.expected_error(scenario)
        >>> expected.times.tolist(), int(expected.num_steps)
        ([0.0, 0.25, 0.5], 2)
    """

    times: Float[Array, " k"]
    expected_squared_errors: Float[Array, " k"]
    sensor_positions: Float[Array, "k m"]
    integrated_expected_error: Float[Array, ""]
    final_covariance: Float[Array, "n n"]
    num_steps: Int[Array, ""]
    result: Int[Array, ""]

    @property
    def error_norms(self) -> Float[Array, " k"]:
        """The root-mean-square error norms `sqrt(E||e(t_j)||^2)` at the saves."""
        return jnp.sqrt(jnp.maximum(self.expected_squared_errors, 0.0))


def initial_error(scenario: Scenario) -> Float[Array, " n"]:
    """`ebar_0 = x(0) - xhat(0)`, the known initial error, in the Galerkin basis: zero for
    an honest prior (`AveragedOutputs(initial_state="prior")`), whose truth is drawn around
    the estimate's start."""
    mesh = scenario.mesh
    error = interpolate(mesh, scenario.process.initial_condition) - interpolate(
        mesh, scenario.process.initial_estimate
    )
    observer = scenario.observer
    if isinstance(observer, AveragedOutputs) and observer.honest:
        return jnp.zeros_like(error)
    return error


def initial_second_moment(
    scenario: Scenario, initial_covariance: Float[Array, "n n"] | None = None
) -> Float[Array, "n n"]:
    """`P(0) = ebar_0 ebar_0^T + Sigma_0` for the scenario's initial condition and estimate."""
    mesh = scenario.mesh
    e0 = initial_error(scenario)
    p0 = jnp.outer(e0, e0)
    if initial_covariance is None:
        return p0
    shape = (mesh.n_unknowns, mesh.n_unknowns)
    if jnp.shape(initial_covariance) != shape:
        raise ValueError(
            f"initial_covariance has shape {jnp.shape(initial_covariance)}: need {shape}, "
            "one row and column per Galerkin unknown"
        )
    return p0 + jnp.asarray(initial_covariance, p0.dtype)


def second_moment_view(scenario: Scenario) -> Scenario:
    """`scenario` as the second-moment solves (`expected_error`, `plan`) read it: only the
    noise intensities and the process shape enter, so its noise is replaced by a `Noise`
    with those and the default (static) time step and sample window, and no noise by zero
    intensities. A noise-free and a noisy scenario of the same sensors and policy then
    run through one compiled program, with the same numbers as before: zero intensities
    make the noise inputs exactly zero, as `noise=None` does."""
    noise = scenario.noise
    canonical = (
        Noise(0.0, 0.0)
        if noise is None
        else Noise(noise.process_intensity, noise.measurement_intensity, noise.process_shape)
    )
    # tree_at, not a new Scenario: the noisy scenario's checks of time steps against
    # t_final belong to the runs, not to this view.
    return eqx.tree_at(lambda s: s.noise, scenario, canonical, is_leaf=lambda x: x is None)


def check_predictable(scenario: Scenario) -> None:
    """Refuse a policy whose motion reads the measurements: `P` would not be exact."""
    policy = scenario.policy
    if policy.reads_measurements or isinstance(policy, AbstractSwitchedGuidance):
        raise ValueError(
            f"policy={type(policy).__name__} is invalid for the expected error: its "
            "motion depends on the measured error, so P' = F P + P F^T + S does not hold; "
            "need a policy with reads_measurements = False, such as FixedGuidance, "
            "OpenLoopGuidance or RecedingHorizonGuidance (use the Monte Carlo ensemble for "
            "the others)"
        )


class ModalBasis(eqx.Module):
    """The diffusion modes: `M`-orthonormal eigenvectors `V` of the symmetric part of `A`.

    `A = A_s + A_k` with `A_s = -a1 K - a3 M` symmetric (the stiff part: eigenvalues of
    `M^-1 A_s` down to `-12 a1 / h^2`) and `A_k = -a2 G` skew (advection, rates up to
    `sqrt(3) a2 / h`, ~21 at the paper's n = 80: non-stiff at the default step).
    With `A_s V = M V diag(lambda)`, `V^T M V = I` and `P = V P~ V^T`, the Lyapunov
    equation becomes

        P~' = (lambda_i + lambda_j) P~_ij + (B P~ + P~ B^T) + S~,
        B = V^T (A_k - Q(s)) V,   S~ = V^T M S(s) M V,   tr(M P) = tr(P~),

    whose stiff part is element-wise (exact in `DiagonalExponentialRK`) and whose rest
    costs two `n x n` products per evaluation. `V` is as well conditioned as `M`
    (`cond(V) = sqrt(cond(M)) <= sqrt(3)`), which the eigenvectors of the whole,
    non-normal `M^-1 A` are not: their condition number grows like `exp(a2 l / (2 a1))`
    (measured 8.5e5 at the paper's values), and a solve in that basis lost ~1e-6.

    Examples:
        >>> import numpy as np
        >>> import jaxsense as js
        >>> observer = js.Observer(js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(8)))
        >>> basis = js.ModalBasis(observer)
        >>> v, mass = np.asarray(basis.vectors), np.asarray(observer.mass.to_dense())
        >>> bool(np.allclose(v.T @ mass @ v, np.eye(7)))  # M-orthonormal
        True
        >>> bool(np.all(np.asarray(basis.eigenvalues) < 0))  # diffusion and decay damp
        True
    """

    eigenvalues: Float[Array, " n"]
    vectors: Float[Array, "n n"]
    advection: Float[Array, "n n"]  # V^T A_k V

    def __init__(self, observer: Observer):
        mass = observer.mass.to_dense()
        system = observer.system.to_dense()
        chol = jnp.linalg.cholesky(mass)
        half = jax.scipy.linalg.solve_triangular(chol, 0.5 * (system + system.T), lower=True)
        reduced = jax.scipy.linalg.solve_triangular(chol, half.T, lower=True)
        eigenvalues, y = jnp.linalg.eigh(0.5 * (reduced + reduced.T))
        self.eigenvalues = eigenvalues
        self.vectors = jax.scipy.linalg.solve_triangular(chol.T, y, lower=False)
        self.advection = self.vectors.T @ (0.5 * (system - system.T)) @ self.vectors

    def to_modal(self, p: Float[Array, "n n"], mass) -> Float[Array, "n n"]:
        """`P~ = V^-1 P V^-T` with `V^-1 = V^T M`."""
        left = self.vectors.T @ mass.matvec(p.T).T  # V^T M P
        return mass.matvec(left) @ self.vectors  # (V^T M P) M V

    def from_modal(self, p: Float[Array, "n n"]) -> Float[Array, "n n"]:
        return self.vectors @ p @ self.vectors.T


class _ModalRest(eqx.Module):
    """The non-stiff rest of the Lyapunov equation in the modal basis (see `ModalBasis`)."""

    observer: Observer
    basis: ModalBasis
    process_column: Float[Array, " n"]  # V^T M (M^-1 B1 sqrt(q)) = V^T B1 sqrt(q)

    def __init__(self, observer: Observer, basis: ModalBasis):
        self.observer = observer
        self.basis = basis
        self.process_column = basis.vectors.T @ observer.mass.matvec(observer.process_input)

    def coupling(self, positions: Float[Array, " m"]) -> Float[Array, "n n"]:
        """`B = V^T (A_k - Q(s)) V` at admissible `positions`."""
        observer = self.observer
        gain = project_observer_gain(
            observer.mesh, observer.shape, positions, self.basis.vectors, observer.active
        )
        return self.basis.advection - gain

    def forcing(self, positions: Float[Array, " m"]) -> Float[Array, "n n"]:
        """`S~ = V^T M S(s) M V` at admissible `positions`."""
        observer = self.observer
        # Channel k enters as sqrt(r) M^-1 n_k; in the modal basis V^-1 M^-1 = V^T.
        rows = noise_input_vectors(observer.mesh, observer.shape, observer.noise_shape, positions)
        channels = observer.measurement_scale * (observer.active[:, None] * rows)
        columns = jnp.concatenate([self.process_column[None], channels @ self.basis.vectors])
        return columns.T @ columns

    def __call__(self, t, y: dict, args) -> dict:
        observer = self.observer
        p = y["covariance"]
        positions = observer.admissible(y["positions"])
        # The barrier keeps XLA from fusing the sum into the product below, a fused CPU
        # loop measured several times slower than a plain matrix product.
        h = jax.lax.optimization_barrier(self.coupling(positions)) @ p
        return {
            "covariance": self.forcing(positions) + h + h.T,
            "positions": observer.sensor_velocity(
                t, y["positions"], jnp.zeros(p.shape[0], p.dtype)
            ),
            "cost": jnp.trace(p),
        }


def predict(
    observer: Observer,
    settings: SolverSettings,
    t0,
    t1,
    covariance: Float[Array, "n n"],
    positions: Float[Array, " m"],
    ts: Float[Array, " k"] | None = None,
    *,
    steps: int = 0,
    basis: ModalBasis | None = None,
    throw: bool = True,
    modes: int = 0,
):
    """Integrate `(P, s, ∫ tr(M P))` from `t0` to `t1` under `observer.policy`.

    With fixed-step settings (the default `etdrk4`, and the Lawson methods) the equation is
    solved in the eigenbasis of `F0` (`ModalBasis`; pass `basis` to reuse one) by
    `DiagonalExponentialRK` with `steps` equal steps, which must put every time of `ts`
    and every knot of the path on a step (`covariance_steps`); adaptive settings run their
    own solver in the nodal basis. Returns the state at `t1` (a dict, `P` in the nodal
    basis), `(tr(M P), s)` at `ts` (or `None`) and the solver's `(num_steps, result)`.
    """
    if settings.fixed_step:
        if steps < 1:
            raise ValueError(f"steps={steps!r} is invalid: a fixed-step solve needs steps >= 1")
        return _predict_modal(
            observer, settings, t0, t1, covariance, positions, ts, steps, basis, throw, modes
        )
    y0 = {
        "covariance": covariance,
        "positions": positions,
        "cost": jnp.zeros((), covariance.dtype),
    }

    def summary(t, y, args):
        p = y["covariance"]
        trace = jnp.sum(observer.mass.matvec(p).diagonal())
        return trace, observer.admissible(y["positions"])

    subs = [diffrax.SubSaveAt(t1=True)]
    if ts is not None:
        subs.append(diffrax.SubSaveAt(ts=ts, fn=summary))
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(observer.covariance_field),
        settings.make_solver(),
        t0,
        t1,
        None,
        y0,
        saveat=diffrax.SaveAt(subs=subs),
        stepsize_controller=settings.controller(observer.policy),
        adjoint=diffrax.RecursiveCheckpointAdjoint(),
        max_steps=settings.max_steps,
        throw=throw,
    )
    end = jax.tree.map(lambda a: a[-1], sol.ys[0])
    saved = sol.ys[1] if ts is not None else None
    return end, saved, (sol.stats["num_steps"], result_code(sol.result))


def _predict_modal(
    observer, settings, t0, t1, covariance, positions, ts, steps, basis, throw, modes=0
):
    basis = ModalBasis(observer) if basis is None else basis
    if 0 < modes < basis.eigenvalues.shape[0]:
        return _predict_head(
            observer, t0, t1, covariance, positions, ts, steps, basis, throw, modes
        )
    y0 = {
        "covariance": basis.to_modal(covariance, observer.mass),
        "positions": positions,
        "cost": jnp.zeros((), covariance.dtype),
    }

    def summary(t, y, args):
        return jnp.trace(y["covariance"]), observer.admissible(y["positions"])

    end, saved, stats = solve_modal(
        _ModalRest(observer, basis), basis, ("covariance",), t0, t1, y0, ts, summary, steps, throw
    )
    return {**end, "covariance": basis.from_modal(end["covariance"])}, saved, stats


# The rate above which a mode of the moving-sensor covariance is quasi-static
# (`head_modes`): its block relaxes in 1/(2 rate), under a tenth of the default step.
TAIL_RATE = 200.0


def head_modes(scenario: Scenario, rate: float = TAIL_RATE) -> int:
    """How many diffusion modes decay slower than `rate` (`|lambda| <= rate`): those
    `predict` time-steps when given `modes`; the rest it treats as quasi-static.

    Counted from the mesh's matrices outside any trace; `n` (every mode) when they are
    traced (a differentiated diffusion coefficient), so that the count stays static.
    The rate is physical, so the count barely grows with the mesh: the paper's process
    keeps 54 of 79 modes at n = 80 and all 39 at n = 40 (`|lambda| <= 96` there).
    """
    n = scenario.mesh.n_unknowns
    try:
        with jax.ensure_compile_time_eval():
            mass = np.asarray(assemble_mass(scenario.mesh).to_dense())
            system = np.asarray(assemble_system_bands(scenario.mesh, scenario.process).to_dense())
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return n
    # Sylvester's law: the modes with -lambda < rate are the negative eigenvalues of the
    # symmetric matrix T = -A_s - rate M (M is positive definite), counted as the negative
    # pivots of T = L D L^T, in O(n) for the tridiagonal matrices of P1 elements.
    shifted = -0.5 * (system + system.T) - rate * mass
    diagonal, off = np.diagonal(shifted), np.diagonal(shifted, 1)
    if not np.array_equal(shifted, np.diag(diagonal) + np.diag(off, 1) + np.diag(off, -1)):
        return int(np.sum(np.linalg.eigvalsh(shifted) < 0.0))
    count, pivot = 0, 1.0
    for i in range(n):
        pivot = diagonal[i] - (off[i - 1] ** 2 / pivot if i else 0.0)
        pivot = pivot if pivot != 0.0 else -1e-300  # an exact zero: count it with the slow modes
        count += pivot < 0.0
    return int(count)


class _QuasiStaticTail(eqx.Module):
    """The Lyapunov equation on the `K` slowest modes, the others quasi-static.

    With the modes split into a head `h` (time-stepped, `H = P~_hh`) and a tail `t` whose
    rates `|lambda_t|` exceed `TAIL_RATE`, the tail's blocks relax in `1 / (2 |lambda_t|)`,
    much faster than the sensors move or the head changes, so they follow their
    quasi-steady values to first order in `B / lambda_t`:

        X = P~_ht = -(H B_th^T + S~_ht) / (lambda_h + lambda_t)       (element-wise),
        H' = (lambda_h + lambda_h) H + B_hh H + B_ht X^T + (transpose) + S~_hh,
        tr P~_tt = sum_t -(S~_tt + 2 B_th X)_tt / (2 lambda_t),

    so a stage costs `K^2 n` instead of `n^3`, and `∫ tr(M P)` keeps the tail's variance
    and its coupling into the head. Measured against the full solve on the paper's
    moving paths at n = 80 (54 of 79 modes): 1e-7 relative on `∫ tr(M P)`
    (`tests/test_covariance.py`, `benchmarks/bench_covariance.py`); dropping the tail
    instead costs 5e-6.
    """

    full: _ModalRest
    tail: int = eqx.field(static=True)

    def _split(self, positions):
        b = self.full.coupling(positions)  # B = V^T (A_k - Q) V, modes in ascending rate
        observer = self.full.observer
        rows = noise_input_vectors(observer.mesh, observer.shape, observer.noise_shape, positions)
        channels = observer.measurement_scale * (observer.active[:, None] * rows)
        columns = jnp.concatenate(
            [self.full.process_column[None], channels @ self.full.basis.vectors]
        )
        return b, columns  # S~ = columns^T columns

    def coupled_tail(self, h, b, columns):
        """`(X, tr P~_tt)` quasi-static for the head `h` and the blocks at a time."""
        t = self.tail
        lam = self.full.basis.eigenvalues
        lam_t, lam_h = lam[:t], lam[t:]
        x = -(h @ b[:t, t:].T + columns[:, t:].T @ columns[:, :t]) / (lam_h[:, None] + lam_t)
        # (B_th X)_jj = sum_i B_th[j, i] X[i, j]
        coupled = jnp.sum(b[:t, t:] * x.T, axis=1)
        trace = jnp.sum((jnp.sum(columns[:, :t] ** 2, axis=0) + 2.0 * coupled) / (-2.0 * lam_t))
        return x, trace

    def tail_block(self, x, b, columns):
        """`P~_tt` quasi-static: `-(S~_tt + B_th X + X^T B_th^T) / (lambda_t + lambda_t)`."""
        t = self.tail
        lam_t = self.full.basis.eigenvalues[:t]
        coupled = b[:t, t:] @ x
        rate = columns[:, :t].T @ columns[:, :t] + coupled + coupled.T
        return -rate / (lam_t[:, None] + lam_t)

    def __call__(self, t, y: dict, args) -> dict:
        observer = self.full.observer
        h = y["covariance"]
        positions = observer.admissible(y["positions"])
        b, columns = self._split(positions)
        x, tail_trace = self.coupled_tail(h, b, columns)
        # [B_ht, B_hh] @ [X^T; H]: the head's own coupling and the tail's, one product.
        stacked = jnp.concatenate([x.T, h])
        rate = jax.lax.optimization_barrier(b[self.tail :]) @ stacked
        head = columns[:, self.tail :]
        return {
            "covariance": head.T @ head + rate + rate.T,
            "positions": observer.sensor_velocity(
                t, y["positions"], jnp.zeros(b.shape[0], h.dtype)
            ),
            "cost": jnp.trace(h) + tail_trace,
        }


def _predict_head(observer, t0, t1, covariance, positions, ts, steps, basis, throw, modes):
    # `predict` on the `modes` slowest modes, the others quasi-static (`_QuasiStaticTail`).
    tail = basis.eigenvalues.shape[0] - modes
    rest = _QuasiStaticTail(_ModalRest(observer, basis), tail)
    p0 = basis.to_modal(covariance, observer.mass)

    def tail_at(h, y_positions):
        s = observer.admissible(y_positions)
        b, columns = rest._split(s)
        return (b, columns), rest.coupled_tail(h, b, columns)

    # The tail starts at P~0_tt, not at its quasi-steady value, and relaxes to it at
    # 2 lambda_t: the difference's integral, sum_t (P~0_tt - Y_qs(0))_tt / (2 |lambda_t|).
    lam_t = basis.eigenvalues[:tail]
    start = _tail_variances(rest, p0[tail:, tail:], positions)
    transient = jnp.sum((jnp.diagonal(p0)[:tail] - start) / (-2.0 * lam_t))
    y0 = {
        "covariance": p0[tail:, tail:],
        "positions": positions,
        "cost": transient,
    }

    def summary(t, y, args):
        _, (_, trace) = tail_at(y["covariance"], y["positions"])
        return jnp.trace(y["covariance"]) + trace, observer.admissible(y["positions"])

    end, saved, stats = solve_modal(
        rest, basis.eigenvalues[tail:], ("covariance",), t0, t1, y0, ts, summary, steps, throw
    )
    h = end["covariance"]
    (b, columns), (x, _) = tail_at(h, end["positions"])
    full = jnp.block([[rest.tail_block(x, b, columns), x.T], [x, h]])
    return {**end, "covariance": basis.from_modal(full)}, saved, stats


def _tail_variances(rest: _QuasiStaticTail, h, positions):
    """The diagonal of the quasi-static `P~_tt` for the head `h` at `positions`."""
    observer = rest.full.observer
    b, columns = rest._split(observer.admissible(positions))
    x, _ = rest.coupled_tail(h, b, columns)
    return jnp.diagonal(rest.tail_block(x, b, columns))


def predict_fixed(
    observer: Observer, covariance: Float[Array, "n n"], positions, t_final, num_saves: int
):
    """`predict` for sensors that do not move, exactly: `(P(T), ∫ tr(M P))` and
    `tr(M P)` at `num_saves` uniform times from 0 to `t_final`.

    With fixed sensors the modal equation `P~' = F P~ + P~ F^T + S~` (`F = Lambda + B`) has
    constant coefficients, so one save interval `D` is an exact affine map,
    `P~_{k+1} = Phi P~_k Phi^T + Q` (`Phi = exp(D F)`), and `∫ tr P~` over it is
    `tr(P~_k W) + c` (`W = ∫_0^D exp(t F^T) exp(t F) dt`; `time_invariant_interval`). The
    saves then cost two `n x n` products each and no time-stepping error.
    """
    basis = ModalBasis(observer)
    rest = _ModalRest(observer, basis)
    positions = observer.admissible(positions)
    generator = jnp.diag(basis.eigenvalues) + rest.coupling(positions)
    p0 = basis.to_modal(covariance, observer.mass)
    end, integrated, traces = time_invariant_saves(
        generator, rest.forcing(positions), p0, t_final, num_saves
    )
    return basis.from_modal(end), integrated, traces, positions


def time_invariant_saves(generator, forcing, p0, t_final, num_saves: int):
    """`P' = F P + P F^T + S` with constant `F` (`generator`) and `S` (`forcing`) from
    `P(0) = p0`, exactly: `(P(T), ∫_0^T tr P, tr P at num_saves uniform times)`, one
    affine map per save interval (`time_invariant_interval`)."""
    interval = t_final / (num_saves - 1)
    phi, q, w, c = time_invariant_interval(generator, forcing, interval)

    def advance(p, _):
        return phi @ p @ phi.T + q, (jnp.trace(p), jnp.sum(p * w.T) + c)

    end, (traces, pieces) = jax.lax.scan(advance, p0, None, length=num_saves - 1)
    return end, jnp.sum(pieces), jnp.concatenate([traces, jnp.trace(end)[None]])


_LTI_TERMS = 18  # Taylor terms at ||D F||_1 <= 1/4: truncation below (1/2)^18 / 18! ~ 1e-21
# Long save intervals of fine meshes need many (||F||_1 ~ 12 a1 / h^2): up to ||D F|| ~ 3e8.
_LTI_DOUBLINGS = 30


def time_invariant_interval(generator, forcing, interval):
    """`(Phi, Q, W, c)` of `P' = F P + P F^T + S` over one interval `D` (`F`: `generator`):

        Phi = exp(D F),  Q = ∫_0^D exp(t F) S exp(t F^T) dt,
        W = ∫_0^D exp(t F^T) exp(t F) dt,  c = ∫_0^D tr Q(t) dt,

    so that `P(D) = Phi P(0) Phi^T + Q` and `∫_0^D tr P = tr(P(0) W) + c`. Taylor series
    at `d = D / 2^s` (`||d F||_1 <= 1/4`), then `s` doublings, each exact:
    `Q(2d) = Phi Q Phi^T + Q`, `W(2d) = W + Phi^T W Phi`, `c(2d) = 2 c + tr(Q W)`.
    No inverse and no exponential of `-F` is formed: stiff modes are harmless (a Van Loan
    block exponential would hold `exp(D |lambda|) ~ 1e16` at the fast modes).
    """
    s = doublings(
        interval * generator,
        0.25,
        _LTI_DOUBLINGS,
        "the save interval is too long for the exact fixed-sensor solve: raise num_saves",
    )
    d = interval / 2.0**s
    eye = jnp.eye(generator.shape[0], dtype=generator.dtype)
    phi, power = eye, eye
    q, term_q = d * forcing, forcing  # the partial sum, and L^j(S) with L(X) = F X + X F^T
    w, term_w = d * eye, eye  # the same for F^T
    c = 0.5 * d**2 * jnp.trace(forcing)
    for j in range(1, _LTI_TERMS):
        power = power @ (d * generator) / j
        phi = phi + power
        fq = generator @ term_q
        term_q = fq + fq.T
        fw = generator.T @ term_w
        term_w = fw + fw.T
        q = q + d ** (j + 1) / math.factorial(j + 1) * term_q
        w = w + d ** (j + 1) / math.factorial(j + 1) * term_w
        c = c + d ** (j + 2) / math.factorial(j + 2) * jnp.trace(term_q)

    def double(carry, i):
        def once(carry):
            phi, q, w, c = carry
            return phi @ phi, phi @ q @ phi.T + q, w + phi.T @ w @ phi, 2.0 * c + jnp.sum(q * w)

        return jax.lax.cond(i < s, once, lambda carry: carry, carry), None

    (phi, q, w, c), _ = jax.lax.scan(double, (phi, q, w, c), jnp.arange(_LTI_DOUBLINGS))
    return phi, q, w, c


def solve_modal(rest, basis: ModalBasis, matrices, t0, t1, y0, ts, summary, steps, throw):
    """Integrate `y0` (the leaves `matrices` in the modal basis, each `[..., n, n]`) with
    `DiagonalExponentialRK` and `steps` equal steps; the rest of the rate is `rest`.
    `basis` may also be the eigenvalues alone (those of the modes `y0` holds).

    Returns the state at `t1`, `summary(t, y, args)` at `ts` (or `None`) and
    `(num_steps, result)`.
    """
    lam = basis.eigenvalues if isinstance(basis, ModalBasis) else basis
    dt = (t1 - t0) / steps
    linear = DiagonalLinearTerm({name: lam[:, None] + lam[None, :] for name in matrices})
    terms = diffrax.MultiTerm(linear.with_step(dt), diffrax.ODETerm(rest))
    subs = [diffrax.SubSaveAt(t1=True)]
    if ts is not None:
        subs.append(diffrax.SubSaveAt(ts=ts, fn=summary))
    # Every step is a checkpoint: fixed steps are cheap to store and never replayed.
    sol = diffrax.diffeqsolve(
        terms,
        DiagonalExponentialRK(),
        t0,
        t1,
        dt,
        y0,
        saveat=diffrax.SaveAt(subs=subs),
        stepsize_controller=diffrax.ConstantStepSize(),
        adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints=steps),
        max_steps=steps,
        throw=throw,
    )
    end = jax.tree.map(lambda a: a[-1], sol.ys[0])
    saved = sol.ys[1] if ts is not None else None
    return end, saved, (sol.stats["num_steps"], result_code(sol.result))
