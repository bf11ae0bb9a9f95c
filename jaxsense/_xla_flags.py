"""One XLA CPU flag that jaxsense sets at import: no YNNPACK reductions.

jaxlib 0.10's CPU backend hands large reductions to YNNPACK ("YNN fusions"). On the sensor
integrals that is a pessimisation: the reduction no longer fuses with the element-wise
shape evaluation before it, so every intermediate array (8 of them for Case 2's
`∫ c ∂c/∂s e²` under `vmap`) is written to memory and read back. It happens once the
arrays are large, i.e. in batches: measured on this project's 2-core machine, Case 2's
velocity per member of a vmapped batch of 64 took 7–8 µs with YNN reductions and
0.6–1.0 µs without (1.3–1.8 µs as a single run), and a noisy run per member of a vmapped
batch of 64 took 47–53 ms against 27–29 ms (`benchmarks/bench_noise.py`). YNNPACK's matrix
products, which are faster than XLA's own here, are kept.

XLA reads `XLA_FLAGS` once, when JAX starts its backend (the first array or compilation,
not `import jax`). `import jaxsense` therefore appends
`--xla_cpu_experimental_ynn_fusion_type=-reduce` to `XLA_FLAGS`, unless

- `XLA_FLAGS` already sets `xla_cpu_experimental_ynn_fusion_type` (your choice wins),
- `JAXSENSE_XLA_FLAGS=0` is set in the environment (jaxsense leaves `XLA_FLAGS` alone), or
- the installed jaxlib is not 0.10.x, the version on which the flag was measured (an
  unknown flag in `XLA_FLAGS` aborts the process when XLA parses it; the wheels of 0.10.0
  and 0.10.1 were checked to know the flag and its `-` syntax, 0.10.2 is the one measured).

If JAX's backend started before `import jaxsense`, the flag has no effect (harmless).
It applies to the whole process (also to your own JAX code on the CPU).
"""

from __future__ import annotations

import os
from importlib import metadata

FLAG = "--xla_cpu_experimental_ynn_fusion_type=-reduce"
_NAME = "xla_cpu_experimental_ynn_fusion_type"
_MEASURED_ON = (0, 10)  # jaxlib minor version


def _jaxlib_minor() -> tuple[int, int] | None:
    try:
        major, minor = metadata.version("jaxlib").split(".")[:2]
        return int(major), int(minor)
    except (metadata.PackageNotFoundError, ValueError):
        return None


def wanted(environ=os.environ, jaxlib: tuple[int, int] | None = None) -> bool:
    """Whether `apply` would append `FLAG` (see the module docstring)."""
    if environ.get("JAXSENSE_XLA_FLAGS", "1") == "0" or _NAME in environ.get("XLA_FLAGS", ""):
        return False
    return (jaxlib if jaxlib is not None else _jaxlib_minor()) == _MEASURED_ON


def apply(environ=os.environ) -> None:
    """Append `FLAG` to `XLA_FLAGS` where `wanted`."""
    if wanted(environ):
        environ["XLA_FLAGS"] = f"{environ.get('XLA_FLAGS', '')} {FLAG}".strip()
