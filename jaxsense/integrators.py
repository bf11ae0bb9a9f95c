"""Deprecated alias of `jaxsense._integrators`: import its public names from `jaxsense`.

`jaxsense.integrators` was this module's path until the implementation modules became private.
Its public names are re-exported at `jaxsense` itself: `DiagonalExponentialRK`,
`DiagonalLinearTerm`, `ExponentialRK`, `LawsonRK`, `StiffLinearTerm`, `phi_functions`,
`phi_scalars`. The rest is implementation, in the private module `jaxsense._integrators`.

This file keeps users' `from jaxsense.integrators import ExponentialRK` and `import
jaxsense.integrators` working, with a `DeprecationWarning` that names the new import. Python
runs a module once and caches it, so the warning comes at the first import of this alias in a
process, not at every one.

The names come from a star import of `jaxsense._integrators`: it copies only the names without
a leading underscore, and only their values at import time. Reading them here works (constants
included); assigning or monkeypatching one here does not reach `jaxsense._integrators`, which
is what the library reads: patch the private module instead.
"""

import warnings as _warnings

from ._integrators import *  # noqa: F403  (the alias's contents are the module's public names)

_warnings.warn(
    "jaxsense.integrators is deprecated: import DiagonalExponentialRK, DiagonalLinearTerm, "
    "ExponentialRK, LawsonRK, StiffLinearTerm, phi_functions, phi_scalars from jaxsense (the "
    "rest is private, in jaxsense._integrators)",
    DeprecationWarning,
    stacklevel=2,  # the importer's line (the import system's own frames are skipped)
)
