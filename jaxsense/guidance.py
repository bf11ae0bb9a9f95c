"""Deprecated alias of `jaxsense._guidance`: import its public names from `jaxsense`.

`jaxsense.guidance` was this module's path until the implementation modules became private. Its
public names are re-exported at `jaxsense` itself: `AbstractContinuousGuidance`,
`AbstractGuidance`, `AbstractPlannedGuidance`, `AbstractSwitchedGuidance`, `FixedGuidance`,
`LyapunovGuidance`, `OpenLoopGuidance`, `RecedingHorizonGuidance`, `SwitchingGuidance`. The
rest is implementation, in the private module `jaxsense._guidance`.

This file keeps users' `from jaxsense.guidance import LyapunovGuidance` and `import
jaxsense.guidance` working, with a `DeprecationWarning` that names the new import. Python runs
a module once and caches it, so the warning comes at the first import of this alias in a
process, not at every one.

The names come from a star import of `jaxsense._guidance`: it copies only the names without a
leading underscore, and only their values at import time. Reading them here works (constants
included); assigning or monkeypatching one here does not reach `jaxsense._guidance`, which is
what the library reads: patch the private module instead.
"""

import warnings as _warnings

from ._guidance import *  # noqa: F403  (the alias's contents are the module's public names)

_warnings.warn(
    "jaxsense.guidance is deprecated: import AbstractContinuousGuidance, AbstractGuidance, "
    "AbstractPlannedGuidance, AbstractSwitchedGuidance, FixedGuidance, LyapunovGuidance, "
    "OpenLoopGuidance, RecedingHorizonGuidance, SwitchingGuidance from jaxsense (the rest is "
    "private, in jaxsense._guidance)",
    DeprecationWarning,
    stacklevel=2,  # the importer's line (the import system's own frames are skipped)
)
