"""Deprecated alias of `jaxsense._observer`: import its public names from `jaxsense`.

`jaxsense.observer` was this module's path until the implementation modules became private. Its
public names are re-exported at `jaxsense` itself: `Observer`, `assemble_system`, `error_norm`,
`lyapunov_functional`. The rest is implementation, in the private module `jaxsense._observer`.

This file keeps users' `from jaxsense.observer import Observer` and `import jaxsense.observer`
working, with a `DeprecationWarning` that names the new import. Python runs a module once and
caches it, so the warning comes at the first import of this alias in a process, not at every
one.

The names come from a star import of `jaxsense._observer`: it copies only the names without a
leading underscore, and only their values at import time. Reading them here works (constants
included); assigning or monkeypatching one here does not reach `jaxsense._observer`, which is
what the library reads: patch the private module instead.
"""

import warnings as _warnings

from ._observer import *  # noqa: F403  (the alias's contents are the module's public names)

_warnings.warn(
    "jaxsense.observer is deprecated: import Observer, assemble_system, error_norm, "
    "lyapunov_functional from jaxsense (the rest is private, in jaxsense._observer)",
    DeprecationWarning,
    stacklevel=2,  # the importer's line (the import system's own frames are skipped)
)
