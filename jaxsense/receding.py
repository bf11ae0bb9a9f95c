"""Deprecated alias of `jaxsense._receding`: import its public names from `jaxsense`.

`jaxsense.receding` was this module's path until the implementation modules became private. Its
public names are re-exported at `jaxsense` itself: `plan`. The rest is implementation, in the
private module `jaxsense._receding`.

This file keeps users' `from jaxsense.receding import plan` and `import jaxsense.receding`
working, with a `DeprecationWarning` that names the new import. Python runs a module once and
caches it, so the warning comes at the first import of this alias in a process, not at every
one.

The names come from a star import of `jaxsense._receding`: it copies only the names without a
leading underscore, and only their values at import time. Reading them here works (constants
included); assigning or monkeypatching one here does not reach `jaxsense._receding`, which is
what the library reads: patch the private module instead.
"""

import warnings as _warnings

from ._receding import *  # noqa: F403  (the alias's contents are the module's public names)

_warnings.warn(
    "jaxsense.receding is deprecated: import plan from jaxsense (the rest is private, in "
    "jaxsense._receding)",
    DeprecationWarning,
    stacklevel=2,  # the importer's line (the import system's own frames are skipped)
)
