"""`Program`: a public function that can also lower the program it runs, without running it.

`simulate`, `expected_error`, `plan`, `run_ensemble`, `optimal_placement` and
`optimal_path` are each one of these: called, they are the function; `.lower(...)` with the
same arguments is their compiled program(s), lowered, as `jax.jit`'s `.lower` is.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable


class Program:
    """`function`, with a `.lower(...)` of its own arguments.

    The name, docstring, module and signature are the function's, so `help` and
    `inspect.signature` show it. `__wrapped__` is `unjitted` where given (the function
    without `jit`, for debugging and the jit-equivalence tests, as `jax.jit`'s is), else
    the function itself.
    """

    def __init__(
        self, function: Callable, *, lower: Callable, unjitted: Callable | None = None
    ) -> None:
        functools.update_wrapper(self, function)
        # Set explicitly: `inspect.signature` would otherwise follow `__wrapped__`.
        self.__signature__ = inspect.signature(function)
        if unjitted is not None:
            self.__wrapped__ = unjitted
        self._function = function
        self._lower = lower

    def __call__(self, *args, **kwargs):
        return self._function(*args, **kwargs)

    def lower(self, *args, **kwargs):
        """The program(s) that calling with these arguments runs, lowered, not run (like
        `jax.jit`'s `.lower`): its `.compile()` fills the cache that a later call with
        arguments of the same structure and shapes reads, so that call runs without
        compiling (e.g. compiled on another thread meanwhile: `_ahead.CompileAhead`)."""
        return self._lower(*args, **kwargs)

    def __get__(self, instance, owner=None):
        # Read from an instance, bound as a function would be. Being a descriptor also makes
        # pydoc document it as a routine, with its signature and docstring (`help`).
        return self if instance is None else functools.partial(self, instance)

    def __repr__(self) -> str:
        return f"<jaxsense program {self.__module__}.{self.__qualname__}>"
