"""The one XLA flag `import jaxsense` sets (jaxsense/_xla_flags.py): when, and its effect."""

import os
import subprocess
import sys

import jax
import pytest

from jaxsense import _xla_flags

MEASURED = (0, 10)


@pytest.mark.parametrize(
    ("environ", "jaxlib", "wanted"),
    [
        ({}, MEASURED, True),
        ({"XLA_FLAGS": "--xla_backend_optimization_level=0"}, MEASURED, True),
        ({}, (0, 9), False),  # not measured there: an unknown flag would abort XLA
        ({}, (0, 11), False),
        ({}, (1, 0), False),
        ({"JAXSENSE_XLA_FLAGS": "0"}, MEASURED, False),
        ({"XLA_FLAGS": "--xla_cpu_experimental_ynn_fusion_type=reduce"}, MEASURED, False),
    ],
)
def test_the_flag_is_wanted_only_where_measured_and_not_chosen_by_the_user(environ, jaxlib, wanted):
    assert _xla_flags.wanted(environ, jaxlib) is wanted


def test_apply_appends_to_the_users_flags_once(monkeypatch):
    monkeypatch.setattr(_xla_flags, "_jaxlib_minor", lambda: MEASURED)
    environ = {"XLA_FLAGS": "--xla_backend_optimization_level=0"}
    _xla_flags.apply(environ)
    _xla_flags.apply(environ)  # a second import (e.g. a reload) adds nothing
    assert environ["XLA_FLAGS"] == f"--xla_backend_optimization_level=0 {_xla_flags.FLAG}"


WANTED_HERE = _xla_flags.wanted(os.environ | {"XLA_FLAGS": ""})


@pytest.mark.skipif(not WANTED_HERE, reason="not wanted here (jaxlib, or opted out)")
def test_batched_reductions_are_not_handed_to_ynnpack():
    # conftest's XLA_FLAGS plus jaxsense's flag, set at import, before JAX's backend started.
    assert _xla_flags.FLAG in os.environ["XLA_FLAGS"]
    if jax.default_backend() != "cpu":
        pytest.skip("a CPU backend flag")
    # A reduction as large as Case 2's velocity under vmap (64 members x 2 sensors x 160
    # Gauss points): here, with the flag, no YNN fusion; without it, one (a fresh process).
    assert _ynn_fusions(os.environ) == 0
    others = os.environ["XLA_FLAGS"].replace(_xla_flags.FLAG, "").strip()  # conftest's
    assert _ynn_fusions(os.environ | {"JAXSENSE_XLA_FLAGS": "0", "XLA_FLAGS": others}) >= 1


YNN_PROBE = """
import jaxsense, jax, jax.numpy as jnp
x = jnp.ones((64, 2, 80, 2))
f = jax.jit(lambda x: jnp.sum(jnp.clip(jnp.abs(x - 0.3) * 2.0, 0.0, 1.0) ** 2, axis=(1, 2, 3)))
print(f.lower(x).compile().as_text().count("__ynn_fusion"))
"""


def _ynn_fusions(environ) -> int:
    done = subprocess.run(
        [sys.executable, "-c", YNN_PROBE], env=environ, capture_output=True, text=True, check=True
    )
    return int(done.stdout.split()[-1])
