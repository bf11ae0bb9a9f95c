"""The plane's old spellings, kept working (issue 28: the line and the plane use one
vocabulary; CHANGELOG.md, "Deprecated").

Each old keyword or attribute warns `DeprecationWarning` naming the new one. The warning is
attributed to the code that used the old spelling, past equinox's frames (a Module's
`__init__` runs inside its metaclass's `__call__`): the tests turn DeprecationWarnings raised
from jaxsense into errors, so a use left inside the library fails there, while a user's use
only warns.
"""

from __future__ import annotations

import sys
import warnings


def warn_renamed(old: str, new: str, *, depth: int = 1) -> None:
    """Warn that `old` is deprecated in favour of `new`.

    `depth`: how many frames above the caller of this function the old spelling was
    written (1: the caller's caller), not counting equinox's frames in between.
    """
    # Frame k of sys._getframe is stacklevel k + 1 of warnings.warn.
    level = depth + 1
    frame = sys._getframe(level)
    while frame is not None and frame.f_globals.get("__name__", "").startswith("equinox"):
        frame, level = frame.f_back, level + 1
    warnings.warn(f"{old} is deprecated: use {new}", DeprecationWarning, stacklevel=level + 1)


def renamed_keyword(owner: str, old: str, new: str, old_value, new_value, default):
    """The value of keyword `new` of `owner(...)`, given either as `new` or (deprecated,
    with a warning) as `old`; `None` for `old_value` means it was not given. Both at once
    is refused.

    `default` is the object in `owner`'s signature: a parameter left out is bound to that
    very object, so identity tells "not given" from any value passed, an equal one included.
    """
    if old_value is None:
        return new_value
    if new_value is not default:
        raise TypeError(f"{owner}() got {new}= and its deprecated spelling {old}=: give {new}=")
    warn_renamed(f"{owner}({old}=...)", f"{owner}({new}=...)", depth=2)
    return old_value
