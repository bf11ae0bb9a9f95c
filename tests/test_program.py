"""`_program.Program`: the public functions with a `.lower` stay functions to their users
(called, documented, inspected as before); `.lower` reaches the function's own lowering."""

import functools
import inspect
import pydoc

import pytest

import jaxsense
from jaxsense import _simulate
from jaxsense._program import Program

# name -> its first parameters, as the function's `def` writes them
PROGRAMS = {
    "simulate": ["scenario", "key", "brownian", "throw"],
    "expected_error": ["scenario", "initial_covariance", "throw"],
    "plan": ["scenario", "initial_covariance"],
    "run_ensemble": ["scenario", "runs", "seed", "chunk_size"],
    "optimal_placement": ["scenario", "starts", "objective"],
    "optimal_path": ["scenario", "max_speed", "knots"],
}


@pytest.mark.parametrize(("name", "parameters"), PROGRAMS.items())
def test_each_public_program_keeps_its_name_docstring_and_signature(name, parameters):
    program = getattr(jaxsense, name)
    assert isinstance(program, Program) and callable(program.lower)
    assert program.__name__ == name and program.__module__.startswith("jaxsense.")
    signature = inspect.signature(program)
    assert list(signature.parameters)[: len(parameters)] == parameters
    assert signature == inspect.signature(program._function)
    summary = program._function.__doc__.splitlines()[0]
    assert program.__doc__ == program._function.__doc__
    text = pydoc.render_doc(program, renderer=pydoc.plaintext)  # what help() prints
    assert f"{name}({parameters[0]}: 'Scenario'" in text and summary in text


def test_simulate_without_jit_is_still_its_wrapped_function():
    # The jit-equivalence tests call `simulate.__wrapped__`, as for `jax.jit`'s functions.
    assert jaxsense.simulate.__wrapped__ is _simulate._simulate_eager
    assert list(inspect.signature(jaxsense.simulate).parameters) == PROGRAMS["simulate"]


def test_a_program_calls_its_function_and_lowers_with_its_lowering():
    calls = []

    def double(x, *, y=1):
        """Twice `x`."""
        calls.append(("call", x, y))
        return 2 * x

    program = Program(double, lower=lambda x, *, y=1: calls.append(("lower", x, y)) or "low")
    assert program(3, y=4) == 6 and program.lower(5) == "low"
    assert calls == [("call", 3, 4), ("lower", 5, 1)]
    assert program.__wrapped__ is double and repr(program).endswith("double>")


def test_a_program_binds_like_a_function_when_read_from_an_instance():
    class Holder:
        method = Program(lambda self, x: (self, x), lower=lambda self, x: None)

    holder = Holder()
    assert holder.method(1) == (holder, 1)
    assert isinstance(holder.method, functools.partial)
    assert Holder.method(holder, 2) == (holder, 2)
