"""Deprecated alias of `jaxsense._fem`: import its public names from `jaxsense`.

`jaxsense.fem` was this module's path until the implementation modules became private. Its
public names are re-exported at `jaxsense` itself: `Mesh`, `Tridiagonal`, `assemble_advection`,
`assemble_mass`, `assemble_stiffness`, `assemble_weighted_mass`, `evaluate`, `interpolate`. The
rest is implementation, in the private module `jaxsense._fem`.

This file keeps users' `from jaxsense.fem import Mesh` and `import jaxsense.fem` working, with
a `DeprecationWarning` that names the new import. Python runs a module once and caches it, so
the warning comes at the first import of this alias in a process, not at every one.

The names come from a star import of `jaxsense._fem`: it copies only the names without a
leading underscore, and only their values at import time. Reading them here works (constants
included); assigning or monkeypatching one here does not reach `jaxsense._fem`, which is what
the library reads: patch the private module instead.
"""

import warnings as _warnings

from ._fem import *  # noqa: F403  (the alias's contents are the module's public names)

_warnings.warn(
    "jaxsense.fem is deprecated: import Mesh, Tridiagonal, assemble_advection, assemble_mass,"
    " assemble_stiffness, assemble_weighted_mass, evaluate, interpolate from jaxsense (the "
    "rest is private, in jaxsense._fem)",
    DeprecationWarning,
    stacklevel=2,  # the importer's line (the import system's own frames are skipped)
)
