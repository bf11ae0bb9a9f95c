"""Input validation shared by the pytrees: concrete-value checks and leaf conversion.

Checks run only on concrete values; under `jit`/`vmap` (tracers) they are skipped, since
those values were validated when the module was first built.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import numpy as np


class StaticFunction(eqx.Module):
    """A plain function (of position, or of position and time) as a pytree without leaves:
    the function is static, as the initial fields always were, so a module holding one
    flattens to the same leaves as before and passes through `jax.vmap` (an
    `equinox.Module` is kept as it is instead, with its array leaves)."""

    function: Callable = eqx.field(static=True)

    def __call__(self, *args):
        return self.function(*args)

    def __repr__(self) -> str:
        return repr(self.function)


def require_float64(what: str) -> None:
    """Refuse to build `what` unless JAX computes in float64.

    The estimation errors fall to 1e-4 of their initial value and the solvers' tolerances
    reach 1e-10: in float32 the solves fail deep inside JAX or return silently inaccurate
    numbers. The library never changes JAX's configuration itself; the user's entry point
    does, before any array is created.
    """
    if not jax.config.read("jax_enable_x64"):
        raise RuntimeError(
            f"{what} needs float64, and JAX is in float32: call "
            'jax.config.update("jax_enable_x64", True) right after importing jax, before '
            "any array is created (the command line, the notebooks and the tests do)"
        )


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


def bool_leaf(value, name: str = "value"):
    """Converter for a boolean switch that should not be static: like `float_leaf`, a
    NumPy bool array (JAX arrays and tracers pass through), so that both settings run
    through one compiled program. Only `True`/`False` (also 1/0, or a boolean array);
    `name` is the field the error message names (`functools.partial(bool_leaf, name=...)`)."""
    if isinstance(value, jax.Array | jax.core.Tracer):
        return value
    if isinstance(value, bool | np.bool_) or (
        isinstance(value, np.ndarray) and value.dtype == bool and value.ndim == 0
    ):
        return np.asarray(value, dtype=bool)
    if isinstance(value, int | np.integer) and value in (0, 1):
        return np.asarray(bool(value))
    raise ValueError(f"{name}={value!r} is invalid: need True or False")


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
        shown = v.tolist() if v.dtype.kind in "biuf" else value  # -1.0, not array(-1.)
        raise ValueError(f"{name}={shown!r} is invalid: need a finite scalar {allowed}".rstrip())


def check_speeds(name: str, speeds) -> None:
    """Raise `ValueError` unless every entry of the speed list `name` is finite and > 0."""
    for v in speeds:
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} contains {v!r}: need finite speeds > 0")


def check_noise_range(sigma_min, sigma_max) -> None:
    """Raise `ValueError` unless `0 <= sigma_min <= sigma_max`, both finite (a noise
    profile's levels at the centre and at the rim)."""
    if not is_concrete(sigma_min, sigma_max):
        return
    lo, hi = float(sigma_min), float(sigma_max)
    if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 <= lo <= hi):
        raise ValueError(
            f"sigma_min={lo!r}, sigma_max={hi!r} are invalid: "
            "need finite 0 <= sigma_min <= sigma_max"
        )


def machine_memory() -> int:
    """Physical memory of this machine in bytes (16 GiB when the system does not say)."""
    import os

    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 16 * 2**30


# A run may plan to use at most this fraction of the machine's memory: XLA needs room for
# temporaries beyond the arrays `Scenario.memory_estimate` counts.
MEMORY_FRACTION = 0.5


def check_memory(what: str, estimate: int, remedy: str) -> None:
    """Raise `ValueError` when `estimate` bytes exceed `MEMORY_FRACTION` of the machine."""
    limit = MEMORY_FRACTION * machine_memory()
    if estimate > limit:
        raise ValueError(
            f"{what} needs about {estimate / 2**30:.3g} GiB, more than {MEMORY_FRACTION:.0%} "
            f"of this machine's {machine_memory() / 2**30:.3g} GiB: {remedy}"
        )
