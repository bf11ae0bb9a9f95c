"""Deprecated alias of `jaxsense._problem`: import its public names from `jaxsense`.

`jaxsense.problem` was this module's path until the implementation modules became private. Its
public names are re-exported at `jaxsense` itself: `Noise`, `Process`, `Scenario`, `Sensors`,
`SolverSettings`, `paper_initial_condition`, `zero_field`. The rest is implementation, in the
private module `jaxsense._problem`.

This file keeps users' `from jaxsense.problem import Noise` and `import jaxsense.problem`
working, with a `DeprecationWarning` that names the new import. Python runs a module once and
caches it, so the warning comes at the first import of this alias in a process, not at every
one.

The names come from a star import of `jaxsense._problem`: it copies only the names without a
leading underscore, and only their values at import time. Reading them here works (constants
included); assigning or monkeypatching one here does not reach `jaxsense._problem`, which is
what the library reads: patch the private module instead.
"""

import warnings as _warnings

from ._problem import *  # noqa: F403  (the alias's contents are the module's public names)

_warnings.warn(
    "jaxsense.problem is deprecated: import Noise, Process, Scenario, Sensors, "
    "SolverSettings, paper_initial_condition, zero_field from jaxsense (the rest is private, "
    "in jaxsense._problem)",
    DeprecationWarning,
    stacklevel=2,  # the importer's line (the import system's own frames are skipped)
)
