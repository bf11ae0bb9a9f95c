"""Deprecated alias of `jaxsense._sensors`: import its public names from `jaxsense`.

`jaxsense.sensors` was this module's path until the implementation modules became private. Its
public names are re-exported at `jaxsense` itself: `AbstractShape`, `QuarticNoiseProfile`,
`SmoothedBox`, `admissible_bounds`, `apply_observer_gain`, `assemble_observer_gain`,
`noise_input_vectors`, `output_error`. The rest is implementation, in the private module
`jaxsense._sensors`.

This file keeps users' `from jaxsense.sensors import SmoothedBox` and `import jaxsense.sensors`
working, with a `DeprecationWarning` that names the new import. Python runs a module once and
caches it, so the warning comes at the first import of this alias in a process, not at every
one.

The names come from a star import of `jaxsense._sensors`: it copies only the names without a
leading underscore, and only their values at import time. Reading them here works (constants
included); assigning or monkeypatching one here does not reach `jaxsense._sensors`, which is
what the library reads: patch the private module instead.
"""

import warnings as _warnings

from ._sensors import *  # noqa: F403  (the alias's contents are the module's public names)

_warnings.warn(
    "jaxsense.sensors is deprecated: import AbstractShape, QuarticNoiseProfile, SmoothedBox, "
    "admissible_bounds, apply_observer_gain, assemble_observer_gain, noise_input_vectors, "
    "output_error from jaxsense (the rest is private, in jaxsense._sensors)",
    DeprecationWarning,
    stacklevel=2,  # the importer's line (the import system's own frames are skipped)
)
