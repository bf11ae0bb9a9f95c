"""Deprecated alias of `jaxsense._covariance`: import its public names from `jaxsense`.

`jaxsense.covariance` was this module's path until the implementation modules became private.
Its public names are re-exported at `jaxsense` itself: `ExpectedError`, `ModalBasis`. The rest
is implementation, in the private module `jaxsense._covariance`.

This file keeps users' `from jaxsense.covariance import ExpectedError` and `import
jaxsense.covariance` working, with a `DeprecationWarning` that names the new import. Python
runs a module once and caches it, so the warning comes at the first import of this alias in a
process, not at every one.

The names come from a star import of `jaxsense._covariance`: it copies only the names without a
leading underscore, and only their values at import time. Reading them here works (constants
included); assigning or monkeypatching one here does not reach `jaxsense._covariance`, which is
what the library reads: patch the private module instead.
"""

import warnings as _warnings

from ._covariance import *  # noqa: F403  (the alias's contents are the module's public names)

_warnings.warn(
    "jaxsense.covariance is deprecated: import ExpectedError, ModalBasis from jaxsense (the "
    "rest is private, in jaxsense._covariance)",
    DeprecationWarning,
    stacklevel=2,  # the importer's line (the import system's own frames are skipped)
)
