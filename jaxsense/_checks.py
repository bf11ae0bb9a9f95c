"""Input validation shared by the pytrees: concrete-value checks and leaf conversion.

Checks run only on concrete values; under `jit`/`vmap` (tracers) they are skipped, since
those values were validated when the module was first built.
"""

from __future__ import annotations

import jax
import numpy as np


def is_concrete(*values) -> bool:
    """True when none of `values` is a tracer."""
    return not any(isinstance(v, jax.core.Tracer) for v in values)


def float_leaf(value):
    """Converter for differentiable scalar leaves.

    Python floats would be static to `eqx.filter_jit` (one compilation per value), so they
    become NumPy float64 arrays; JAX arrays and tracers pass through untouched. NumPy,
    not JAX, so that building a default at import time never creates a JAX array before
    the user has enabled float64.
    """
    if isinstance(value, jax.Array | jax.core.Tracer):
        return value
    return np.asarray(value, dtype=np.float64)


def check_scalar(name: str, value, *, positive: bool = False, nonnegative: bool = False):
    """Raise `ValueError` unless `value` is a finite scalar (and > 0 / >= 0 if asked)."""
    if not is_concrete(value):
        return
    v = np.asarray(value)
    ok = v.shape == () and bool(np.isfinite(v))
    if ok and positive:
        ok = bool(v > 0)
    if ok and nonnegative:
        ok = bool(v >= 0)
    if not ok:
        allowed = "> 0" if positive else ">= 0" if nonnegative else ""
        raise ValueError(f"{name}={value!r} is invalid: need a finite scalar {allowed}".rstrip())
