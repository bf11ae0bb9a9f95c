"""Deprecated alias of `jaxsense._brownian`, which is implementation (private).

`jaxsense.brownian` was this module's path until the implementation modules became private.
Nothing in it is public: `GridBrownianPath` serves the noise runs, and the tests and benchmarks
import it from `jaxsense._brownian`.

This file keeps users' `from jaxsense.brownian import GridBrownianPath` and `import
jaxsense.brownian` working, with a `DeprecationWarning` that names the new import. Python runs
a module once and caches it, so the warning comes at the first import of this alias in a
process, not at every one.

The names come from a star import of `jaxsense._brownian`: it copies only the names without a
leading underscore, and only their values at import time. Reading them here works (constants
included); assigning or monkeypatching one here does not reach `jaxsense._brownian`, which is
what the library reads: patch the private module instead.
"""

import warnings as _warnings

from ._brownian import *  # noqa: F403  (the alias's contents are the module's public names)

_warnings.warn(
    "jaxsense.brownian is deprecated: it is private now, import GridBrownianPath from "
    "jaxsense._brownian",
    DeprecationWarning,
    stacklevel=2,  # the importer's line (the import system's own frames are skipped)
)
