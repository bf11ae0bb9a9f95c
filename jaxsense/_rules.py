"""Rules on a problem's plain numbers, in NumPy without JAX.

The library's constructors and the command line apply the same functions, the command line
right after parsing (before JAX is imported, which takes seconds), so that each rule and its
message are written once.
"""

from __future__ import annotations

import numpy as np

# A centre computed to lie on a bound (e.g. l - half_width) may miss it by rounding.
_BOUND_SLACK = 1e-12


def check_sensor_centres(positions, half_width: float, length: float) -> None:
    """Raise `ValueError` unless the supports `[s - half_width, s + half_width]` fit in
    `[0, l]`: `0 < half_width < l/2` and every centre `s` in `[half_width, l - half_width]`
    (docs/reproduction.md §8).

    Arguments:
        positions: sensor centres, any shape (a batch too), or `None` to check only
            `half_width`.
        half_width: the support's half-width `dxi`.
        length: the domain's length `l`.
    """
    half_width = float(half_width)
    if not half_width < length / 2:
        raise ValueError(
            f"half_width={half_width} is invalid: need 0 < half_width < l/2 = {length / 2} "
            "so that a sensor's support fits in the domain"
        )
    if positions is None:
        return
    p = np.asarray(positions, dtype=float)
    lo, hi = half_width, length - half_width
    bad = p[(p < lo - _BOUND_SLACK) | (p > hi + _BOUND_SLACK)]
    if bad.size:
        where = (
            "outside [0, l]" if np.any((bad < 0) | (bad > length)) else "too close to the boundary"
        )
        raise ValueError(
            f"positions={p.tolist()} is invalid: {bad.tolist()} {where}; every centre "
            f"must lie in [half_width, l - half_width] = [{lo:g}, {hi:g}] so that its "
            "support stays inside the domain"
        )
