"""A Brownian path sampled once on a fixed time grid, with its space-time Lévy area.

diffrax's `VirtualBrownianTree` can answer any query interval but costs a tree descent per
step; a Monte Carlo run with a fixed step only ever asks for the increments of its own grid.
`GridBrownianPath` draws those increments (and the space-time Lévy areas that
additive-noise solvers such as ShARK need) in one vectorised call from a PRNG key, so a run
is reproducible from one integer seed, `vmap`s over keys, and is differentiable with respect
to everything except the noise itself.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray


class GridBrownianPath(diffrax.AbstractBrownianPath):
    """Brownian motion of `dim` independent channels on the grid `t0 + k dt`, `k <= steps`.

    Queries must start and end on grid points (a constant-step solve with the same `dt`
    does exactly that); one-cell queries also return the cell's space-time Lévy area `H`.
    """

    t0: float = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    values: Float[Array, "steps+1 dim"]  # W(t_k), W(t_0) = 0
    levy_areas: Float[Array, "steps dim"]  # H over [t_k, t_{k+1}]
    levy_area: type = eqx.field(static=True, default=diffrax.SpaceTimeLevyArea)

    @property
    def t1(self) -> float:
        return self.t0 + self.dt * self.levy_areas.shape[0]

    @classmethod
    def sample(
        cls, key: PRNGKeyArray, t0: float, dt: float, steps: int, dim: int, dtype=float
    ) -> GridBrownianPath:
        """Draw `W` increments `~ N(0, dt)` and Lévy areas `H ~ N(0, dt/12)`, independent."""
        k_w, k_h = jax.random.split(key)
        w = jnp.sqrt(dt) * jax.random.normal(k_w, (steps, dim), dtype)
        h = jnp.sqrt(dt / 12.0) * jax.random.normal(k_h, (steps, dim), dtype)
        values = jnp.concatenate([jnp.zeros((1, dim), dtype), jnp.cumsum(w, axis=0)])
        return cls(t0, dt, values, h)

    def coarsen(self, factor: int) -> GridBrownianPath:
        """The same path on a grid `factor` times coarser (exact, not resampled).

        Adjacent cells of lengths `a` and `b` combine as `W = W1 + W2` and
        `H = (a H1 + b H2)/(a + b) + (b W1 - a W2) / (2 (a + b))`.
        """
        steps = self.levy_areas.shape[0]
        if not isinstance(factor, int | np.integer) or factor < 1 or factor & (factor - 1):
            raise ValueError(f"factor={factor!r} is invalid: need a power of two")
        if steps % factor:
            raise ValueError(f"factor={factor} is invalid: need a divisor of steps={steps}")
        w, h, length = jnp.diff(self.values, axis=0), self.levy_areas, self.dt
        while w.shape[0] > steps // factor:
            w1, w2 = w[0::2], w[1::2]
            h1, h2 = h[0::2], h[1::2]
            h = 0.5 * (h1 + h2) + 0.25 * (w1 - w2)
            w = w1 + w2
            length = 2 * length
        return GridBrownianPath(self.t0, length, self.values[::factor], h)

    def _index(self, t) -> Array:
        return jnp.round((t - self.t0) / self.dt).astype(jnp.int32)

    def evaluate(self, t0, t1=None, left=True, use_levy=False):
        j0 = self._index(t0)
        if t1 is None:
            return self.values[j0]
        w = self.values[self._index(t1)] - self.values[j0]
        if not use_levy:
            return w
        return diffrax.SpaceTimeLevyArea(dt=t1 - t0, W=w, H=self.levy_areas[j0])
