"""An exponential stochastic step for the line's noisy runs: exact in the stiff linear part.

The noisy coupled system of `simulate` is, for the true state `X` and the estimate `Xhat`,

    dX    = F0 X dt                         + G dW_0,           F0 = M^-1 A, G = M^-1 B1 sqrt(q)
    dXhat = F0 Xhat dt + M^-1 Q(s)(X - Xhat) dt + N(s) dV,      N(s) = sqrt(r) M^-1 C*D(s)

with a stiff constant part `F0` (eigenvalues down to about -400 at n = 80) and a non-stiff
rest (the sensor gain `Q(s)`, rates O(1); the sensor motion). `StochasticExponentialRK2`
takes one step of size `h` as

    Yp      = e^{hF0} Y0 + h phi1(hF0) M^-1 r(t0, Y0) + xi,
    Y1      = Yp + h phi2(hF0) M^-1 (r(t1, Yp) - r(t0, Y0)),

the Cox-Matthews ETD2RK drift with the noise `xi` of the step added to the predictor (for
the non-stiff leaves, positions and cost, Heun's method). `xi` is the stochastic
convolution `∫_0^h e^{(h-u)F0} g dW(u)` of the step's diffusion columns `g`, frozen at
`t0`. Given the Brownian path's increment `W` and space-time Lévy area `H` of the step
(independent, variances `h` and `h/12`), its conditional mean is

    E[xi | W, H] = phi1(hF0) g W + 6 (phi1 - 2 phi2)(hF0) g H,

and for the process noise, whose column `G` is constant, the rest is sampled too: its
conditional covariance

    R = Q_h - h a a^T - h/12 b b^T,    Q_h = ∫_0^h e^{uF0} G G^T e^{uF0^T} du,
                                       a = phi1(hF0) G,  b = 6 (phi1 - 2 phi2)(hF0) G,

is computed once (`convolution_covariance`, by scaling and doubling) and drives `n`
auxiliary channels of the path. So the true state is sampled exactly (in law, at any
step: it is an Ornstein-Uhlenbeck process), and the measurement noise, whose columns move
with the sensors, enters at weak order one through its conditional mean. The nominal
process (3.9), `Xbar' = F0 Xbar` (`+ M^-1 b(t)` with a known source), reads neither the
sensors nor the noise: it is the same for every policy and every member of an ensemble,
propagated once (`nominal_table`) and read by the drift (Case 2's `ebar = Xbar - Xhat`).
"""

from __future__ import annotations

from typing import ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._integrators import doublings, phi_functions
from ._sensors import apply_observer_gain, noise_input_vectors

_DOUBLINGS = 48  # the most halvings of the step convolution_covariance may take
_TERMS = 18  # Taylor terms at ||tau L|| <= 1: truncation below 1/18! ~ 2e-16


def convolution_covariance(
    generator: Float[Array, "n n"], columns: Float[Array, "n k"], dt
) -> Float[Array, "n n"]:
    """`Q_h = ∫_0^h e^{u F} B B^T e^{u F^T} du`, the covariance of the stochastic convolution
    `∫_0^h e^{(h-u) F} B dW(u)` over one step `h = dt`; it is also `P(h)` of the Lyapunov
    equation `P' = F P + P F^T + B B^T`, `P(0) = 0`.

    Scaling and doubling, as `integrators.phi_functions`: at `tau = h / 2^s` with
    `||tau F||_1 <= 1/2`, Taylor series `Q(tau) = sum_j tau^{j+1} / (j+1)! L^j(B B^T)`
    (`L(X) = F X + X F^T`) and `e^{tau F}`, then `s` doublings
    `Q(2 tau) = Q(tau) + e^{tau F} Q(tau) e^{tau F^T}`. (Van Loan's block exponential
    gives the same matrix, but `jax.scipy.linalg.expm` of the `2n x 2n` block cost several
    whole runs: benchmarks/bench_noise.py, `--exponential`.)

    Arguments:
        generator: `F`, shape `(n, n)`.
        columns: `B`, shape `(n, k)`.
        dt: the step `h > 0`.

    Returns:
        `Q_h`, shape `(n, n)`, symmetric positive semi-definite.

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxsense._exponential_noise import convolution_covariance
        >>> q = convolution_covariance(-2.0 * jnp.eye(1), jnp.ones((1, 1)), 0.5)
        >>> round(float(q[0, 0]), 6)  # (1 - e^{-2}) / 4
        0.216166
    """
    dt = jnp.asarray(dt, generator.dtype)
    s = doublings(
        dt * generator, 0.5, _DOUBLINGS, "the step is too large for convolution_covariance"
    )
    tau = dt / 2.0**s
    x = tau * generator
    term = tau * (columns @ columns.T)
    q = term
    power = jnp.eye(generator.shape[0], dtype=generator.dtype)
    e = power
    for j in range(1, _TERMS):
        term = (tau / (j + 1)) * (generator @ term + term @ generator.T)
        q = q + term
        power = (power @ x) / j
        e = e + power

    def double(carry, i):
        def once(c):
            q, e = c
            return q + e @ q @ e.T, e @ e

        return jax.lax.cond(i < s, once, lambda c: c, carry), None

    (q, _), _ = jax.lax.scan(double, (q, e), jnp.arange(_DOUBLINGS))
    return 0.5 * (q + q.T)


class StochasticLinearTerm(diffrax.AbstractTerm):
    """The constant stiff part `F0` of the leaves `leaves`, with one step's matrices.

    Built once per scenario by `with_noise` for the step `dt`: `e^{hF0}`, `phi_k(hF0) M^-1`
    for the drift and `phi1(hF0) M^-1`, `6 (phi1 - 2 phi2)(hF0) M^-1` for the noise (both
    given before the mass solve, as `StiffLinearTerm`: the step needs no solve of its
    own), and for each leaf in `residuals` the factor of the conditional covariance `R`
    of its constant noise (module docstring), scaled to be driven by the increments of
    the path's last `n` channels.
    """

    leaves: tuple[str, ...] = eqx.field(static=True)
    step_size: Float[Array, ""]
    # [e^{hF0}, h phi1(hF0) M^-1, phi1(hF0) M^-1, 6 (phi1 - 2 phi2)(hF0) M^-1] side by
    # side: the predictor is one product of this with [y0; r0; M g W; M g H] (a few large
    # GEMMs for a batch instead of many small ones, and no mass solve per step).
    predictor: Float[Array, "n 4n"]
    phi2_mass: Float[Array, "n n"]  # h phi2(hF0) M^-1
    residuals: dict[str, Float[Array, "n n"]]  # leaf -> R^{1/2} / sqrt(h), symmetric
    generator: Float[Array, "n n"]
    mass_inverse: Float[Array, "n n"]

    @property
    def propagator(self) -> Float[Array, "n n"]:
        """`e^{hF0}`."""
        return self.predictor[:, : self.generator.shape[0]]

    @classmethod
    def with_noise(
        cls,
        generator: Float[Array, "n n"],
        mass_inverse: Float[Array, "n n"],
        leaves: tuple[str, ...],
        constant_columns: dict[str, Float[Array, " n"]],
        dt,
    ) -> StochasticLinearTerm:
        """The term for step `dt`, sampling the noise of each leaf of `constant_columns`
        (one constant column after the mass solve, e.g. the process noise `G`) exactly."""
        dt = jnp.asarray(dt, generator.dtype)
        _, (e, p1, p2, _) = phi_functions(dt * generator)
        levy = 6.0 * (p1 - 2.0 * p2)
        residuals = {}
        for leaf, column in constant_columns.items():
            full = convolution_covariance(generator, column[:, None], dt)
            a, b = p1 @ column, levy @ column
            rest = full - dt * jnp.outer(a, a) - (dt / 12.0) * jnp.outer(b, b)
            values, vectors = jnp.linalg.eigh(0.5 * (rest + rest.T))
            # R is PSD in exact arithmetic (a conditional covariance), but it is a
            # difference of nearly equal matrices (its largest eigenvalue ~1e-8 of Q_h's
            # at n = 8): eigenvalues below the rounding of that difference (~1e-16 of
            # Q_h) are noise, whose square roots would differ between two compilations
            # of the same sum. Those below 1e-12 of Q_h's largest entry are dropped
            # (variance lost: below n 1e-12 of Q_h's), and the root is the symmetric one,
            # unique however the eigenvectors of clustered eigenvalues come out.
            kept = values > 1e-12 * jnp.max(jnp.abs(full))
            # (the square root of a dropped value is taken at 1: a finite derivative)
            scale = jnp.where(kept, jnp.sqrt(jnp.where(kept, values, 1.0) / dt), 0.0)
            root = (vectors * scale) @ vectors.T
            residuals[leaf] = root
        p1_mass = p1 @ mass_inverse
        predictor = jnp.concatenate([e, dt * p1_mass, p1_mass, levy @ mass_inverse], axis=1)
        return cls(
            leaves, dt, predictor, dt * (p2 @ mass_inverse), residuals, generator, mass_inverse
        )

    @property
    def auxiliary_channels(self) -> int:
        """Channels of the path the residuals read (its last ones): `n`, or 0."""
        return self.generator.shape[0] if self.residuals else 0

    def vf(self, t, y, args):
        out = jax.tree.map(jnp.zeros_like, y)
        for leaf in self.leaves:
            out[leaf] = self.generator @ y[leaf]
        return out

    def contr(self, t0, t1, **kwargs):
        return t1 - t0

    def prod(self, vf, control):
        return jax.tree.map(lambda v: control * v, vf)


def _unwrap(term):
    # diffeqsolve wraps every term for the direction of time (forward only here).
    while not isinstance(term, StochasticLinearTerm | diffrax.ODETerm | diffrax.ControlTerm):
        term = term.term
    return term


class StochasticExponentialRK2(diffrax.AbstractItoSolver):
    """An exponential stochastic step for `dy = (F0 y + M^-1 r(t, y)) dt + g(t, y) dW` with
    additive noise (`g` reads the state only through leaves it does not drive).

    The stiff leaves (`StochasticLinearTerm.leaves`) take the ETD2RK predictor-corrector
    with the step's stochastic convolution added to the predictor (module docstring);
    the others Heun's method. `terms` is `MultiTerm(StochasticLinearTerm, ODETerm(r),
    ControlTerm(g, path))`: `r` returns the stiff leaves' rates before the mass solve (and
    the others' rates as they are), `g` a dict like `y` whose stiff leaves are `(n, k)`
    columns for the first `k` channels of the path, also before the mass solve (`M g`;
    the others are not read); the path
    (e.g. `GridBrownianPath`) gives `W` and the space-time Lévy area `H`, and its last
    `auxiliary_channels` channels drive the exact residuals. Exact for the linear part
    with zero rest and noise (stable at any step); second order in the drift, weak order
    one in the noise. Fixed, equal steps of
    the term's `step_size` (`diffrax.ConstantStepSize`).

    Examples:
        >>> import diffrax, jax, jax.numpy as jnp
        >>> from jaxsense._exponential_noise import (StochasticExponentialRK2,
        ...                                          StochasticLinearTerm)
        >>> f0 = -jnp.eye(2)
        >>> linear = StochasticLinearTerm.with_noise(f0, jnp.eye(2), ("x",), {}, 0.1)
        >>> rest = diffrax.ODETerm(lambda t, y, args: {"x": jnp.zeros(2)})
        >>> path = diffrax.VirtualBrownianTree(0.0, 1.0, 1e-3, (1,), jax.random.key(0),
        ...                                    levy_area=diffrax.SpaceTimeLevyArea)
        >>> noise = diffrax.ControlTerm(lambda t, y, args: {"x": jnp.zeros((2, 1))}, path)
        >>> sol = diffrax.diffeqsolve(diffrax.MultiTerm(linear, rest, noise),
        ...                           StochasticExponentialRK2(), 0.0, 1.0, 0.1,
        ...                           {"x": jnp.ones(2)})
        >>> bool(jnp.allclose(sol.ys["x"][-1], jnp.exp(-1.0)))
        True
    """

    term_structure: ClassVar = diffrax.MultiTerm[
        tuple[StochasticLinearTerm, diffrax.AbstractTerm, diffrax.AbstractTerm]
    ]
    interpolation_cls: ClassVar = diffrax.LocalLinearInterpolation

    def order(self, terms):
        return 2

    def strong_order(self, terms):
        return 0.5

    def init(self, terms, t0, t1, y0, args):
        return None

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del made_jump
        linear, rest, noise = (_unwrap(term) for term in terms.terms)
        h = t1 - t0
        h = eqx.error_if(
            h,
            jnp.abs(h - linear.step_size) > 1e-9 * linear.step_size,
            "StochasticExponentialRK2 needs steps of its term's step_size: use "
            "diffrax.ConstantStepSize with that dt0",
        )
        levy = noise.contr(t0, t1, use_levy=True)
        stiff = linear.leaves
        columns = {leaf: column for leaf, column in noise.vf(t0, y0, args).items() if leaf in stiff}

        def stack(tree):
            return jnp.stack([tree[leaf] for leaf in stiff], axis=1)

        # The noise of the step: its conditional mean given (W, H) (in the predictor's
        # product), plus the exact residual of the constant columns.
        k = columns[stiff[0]].shape[1]
        increments = jnp.stack([levy.W[:k], levy.H[:k]], axis=1)  # (k, 2): W and H at once
        zero = jnp.zeros_like(y0[stiff[0]])
        f0 = rest.vf(t0, y0, args)
        driven = [columns[leaf] @ increments for leaf in stiff]  # (n, 2) each
        sources = jnp.concatenate(
            [
                stack(y0),
                stack(f0),
                jnp.stack([d[:, 0] for d in driven], axis=1),
                jnp.stack([d[:, 1] for d in driven], axis=1),
            ]
        )
        xp = linear.predictor @ sources
        if linear.residuals:
            aux = levy.W[levy.W.shape[0] - linear.auxiliary_channels :]
            xp = xp + jnp.stack(
                [
                    linear.residuals[leaf] @ aux if leaf in linear.residuals else zero
                    for leaf in stiff
                ],
                axis=1,
            )
        predictor = dict(zip(stiff, xp.T, strict=True))
        for name, value in y0.items():
            if name not in stiff:
                predictor[name] = value + h * f0[name]
        f1 = rest.vf(t1, predictor, args)
        x1 = xp + linear.phi2_mass @ (stack(f1) - stack(f0))
        y1 = dict(zip(stiff, x1.T, strict=True))
        for name, value in y0.items():
            if name not in stiff:
                y1[name] = value + 0.5 * h * (f0[name] + f1[name])
        return y1, None, dict(y0=y0, y1=y1), None, diffrax.RESULTS.successful

    def func(self, terms, t0, y0, args):
        linear, rest, _ = (_unwrap(term) for term in terms.terms)
        vf = rest.vf(t0, y0, args)
        out = linear.vf(t0, y0, args)
        for name, value in vf.items():
            if name in linear.leaves:
                value = linear.mass_inverse @ value
            out[name] = out[name] + value
        return out


def nominal_table(
    propagator: Float[Array, "n n"], state0: Float[Array, " n"], steps: int, forcing=None
):
    """`Xbar(t_j)` for `j = 0 ... steps`, shape `(steps + 1, n)`: the nominal process (3.9)
    on the step grid, the same for every policy and every ensemble member.

    Without a source it is `e^{j h F0} X0`. With one, `forcing = (term, load)` (the
    `StochasticLinearTerm` and `load(t)`, the source's load vector before the mass solve)
    takes the ETD2RK step of `Xbar' = F0 Xbar + M^-1 b(t)`, the step the true state takes
    when its noise is zero, so that `x - xbar` is the noise's response alone."""
    if forcing is None:

        def advance(x, _):
            x = propagator @ x
            return x, x

        _, later = jax.lax.scan(advance, state0, None, length=steps)
    else:
        term, load = forcing
        n = state0.shape[0]
        h = term.step_size
        phi1_mass = term.predictor[:, n : 2 * n]  # h phi1(hF0) M^-1

        def advance(x, j):
            b0, b1 = load(j * h), load((j + 1) * h)
            x = propagator @ x + phi1_mass @ b0 + term.phi2_mass @ (b1 - b0)
            return x, x

        _, later = jax.lax.scan(advance, state0, jnp.arange(steps, dtype=state0.dtype))
    return jnp.concatenate([state0[None], later])


class NoisyRest(eqx.Module):
    """The non-stiff rest of the noisy system for `StochasticExponentialRK2`, and its noise.

    `y = {state, estimate, positions, cost}`: the estimate's rate `Q(s)(X - Xhat)` before
    the mass solve (the true state has none: it is all linear and noise), the sensors'
    velocity with `ebar = Xbar - Xhat` read from the nominal table (3.9)-(3.10), and
    `||e||^2` for the cost. A known source (`Process.source`) drives the state and the
    estimate alike (its load, before the mass solve, in both rates).
    """

    observer: object  # _observer.Observer
    nominal: Float[Array, "steps+1 n"]
    dt: float = eqx.field(static=True)

    @eqx.filter_jit
    def drift(self, t, y: dict, args) -> dict:
        observer = self.observer
        positions = observer.admissible(y["positions"])
        error = y["state"] - y["estimate"]
        gain = apply_observer_gain(observer.mesh, observer.shape, positions, error, observer.active)
        index = jnp.clip(jnp.round(t / self.dt).astype(jnp.int32), 0, self.nominal.shape[0] - 1)
        nominal_error = self.nominal[index] - y["estimate"]
        load = observer.source_load(t)  # zero without a source
        return {
            "state": load,
            "estimate": gain + load,
            "positions": observer.sensor_velocity(t, y["positions"], nominal_error),
            "cost": error @ observer.mass.matvec(error),
        }

    def diffusion(self, t, y: dict, args) -> dict:
        """Columns for the channels `(w, v_1, ..., v_m)` before the mass solve: `M G` into
        the state, `M N(s) = sqrt(r) C*D(s)` into the estimate (the positions carry no
        noise). `StochasticLinearTerm`'s noise matrices hold the solve."""
        observer = self.observer
        positions = observer.admissible(y["positions"])
        rows = noise_input_vectors(observer.mesh, observer.shape, observer.noise_shape, positions)
        inputs = observer.measurement_scale * (observer.active[:, None] * rows).T
        n, m = inputs.shape
        zeros = jax.tree.map(lambda a: jnp.zeros(a.shape + (1 + m,), a.dtype), y)
        return {
            **zeros,
            "state": zeros["state"].at[:, 0].set(observer.mass.matvec(observer.process_input)),
            "estimate": zeros["estimate"].at[:, 1:].set(inputs),
        }
