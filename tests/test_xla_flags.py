"""The one XLA flag jaxsense recommends (jaxsense/_xla_flags.py): `import jaxsense` leaves
`XLA_FLAGS` alone, `jaxsense.configure_xla()` sets the flag where it was measured, and the
flag keeps batched reductions out of YNNPACK."""

import os
import subprocess
import sys

import jax
import pytest

import jaxsense
from jaxsense import _xla_flags

FLAG = _xla_flags.FLAG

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


@pytest.mark.parametrize(
    ("environ", "applied", "reason"),
    [
        ({}, True, "added"),
        ({"JAXSENSE_XLA_FLAGS": "0"}, False, "JAXSENSE_XLA_FLAGS=0"),
        ({"XLA_FLAGS": "--xla_cpu_experimental_ynn_fusion_type=reduce"}, False, "chooses"),
        ({"XLA_FLAGS": _xla_flags.FLAG, "JAXSENSE_XLA_FLAGS": "0"}, True, "already has"),
    ],
)
def test_configure_xla_says_what_it_did(monkeypatch, environ, applied, reason):
    monkeypatch.setattr(_xla_flags, "_jaxlib_minor", lambda: MEASURED)
    before = dict(environ)
    done = jaxsense.configure_xla(environ)
    assert done.applied is applied and reason in done.reason
    assert (_xla_flags.FLAG in environ.get("XLA_FLAGS", "")) is applied
    if not applied:
        assert environ == before  # left alone


def test_configure_xla_leaves_an_unmeasured_jaxlib_alone(monkeypatch):
    monkeypatch.setattr(_xla_flags, "_jaxlib_minor", lambda: (0, 11))
    environ = {}
    done = jaxsense.configure_xla(environ)
    assert not done.applied and "jaxlib 0.11, not 0.10" in done.reason and environ == {}


def test_configure_xla_appends_to_the_users_flags_once(monkeypatch):
    monkeypatch.setattr(_xla_flags, "_jaxlib_minor", lambda: MEASURED)
    environ = {"XLA_FLAGS": "--xla_backend_optimization_level=0"}
    assert jaxsense.configure_xla(environ).applied
    assert jaxsense.configure_xla(environ).applied  # a second call adds nothing
    assert environ["XLA_FLAGS"] == f"--xla_backend_optimization_level=0 {_xla_flags.FLAG}"


IMPORT_PROBE = """
import os, sys
before = os.environ.get("XLA_FLAGS")
import jaxsense
print(repr(before), repr(os.environ.get("XLA_FLAGS")), "jax" in sys.modules)
print(jaxsense.configure_xla().applied, repr(os.environ.get("XLA_FLAGS")))
"""


def test_import_jaxsense_leaves_xla_flags_alone_and_configure_xla_sets_them():
    environ = {k: v for k, v in os.environ.items() if k != "JAXSENSE_XLA_FLAGS"}
    environ["XLA_FLAGS"] = "--xla_backend_optimization_level=0"
    done = subprocess.run(
        [sys.executable, "-c", IMPORT_PROBE], env=environ, capture_output=True, text=True,
        check=True,
    )  # fmt: skip
    imported, configured = done.stdout.splitlines()[-2:]
    users = repr("--xla_backend_optimization_level=0")
    assert imported == f"{users} {users} False"  # unchanged, and JAX not imported
    if _xla_flags.wanted(environ):
        assert configured == f"True {repr(f'--xla_backend_optimization_level=0 {FLAG}')}"
    else:
        assert configured == f"False {users}"


WANTED_HERE = _xla_flags.wanted(os.environ | {"XLA_FLAGS": ""})


@pytest.mark.skipif(not WANTED_HERE, reason="not wanted here (jaxlib, or opted out)")
def test_batched_reductions_are_not_handed_to_ynnpack():
    # conftest's XLA_FLAGS plus jaxsense's flag (the root conftest calls configure_xla).
    assert FLAG in os.environ["XLA_FLAGS"]
    if jax.default_backend() != "cpu":
        pytest.skip("a CPU backend flag")
    # A reduction as large as Case 2's velocity under vmap (64 members x 2 sensors x 160
    # Gauss points), in fresh processes that start from conftest's flags without jaxsense's
    # and call configure_xla after `import jax`: with the flag, no YNN fusion; opted out, one.
    others = os.environ["XLA_FLAGS"].replace(FLAG, "").strip()  # conftest's
    assert _ynn_fusions(os.environ | {"XLA_FLAGS": others}) == 0
    assert _ynn_fusions(os.environ | {"JAXSENSE_XLA_FLAGS": "0", "XLA_FLAGS": others}) >= 1


YNN_PROBE = """
import jax, jax.numpy as jnp, jaxsense
jaxsense.configure_xla()  # after `import jax`, before its backend starts: still in time
x = jnp.ones((64, 2, 80, 2))
f = jax.jit(lambda x: jnp.sum(jnp.clip(jnp.abs(x - 0.3) * 2.0, 0.0, 1.0) ** 2, axis=(1, 2, 3)))
print(f.lower(x).compile().as_text().count("__ynn_fusion"))
"""


def _ynn_fusions(environ) -> int:
    done = subprocess.run(
        [sys.executable, "-c", YNN_PROBE], env=environ, capture_output=True, text=True, check=True
    )
    return int(done.stdout.split()[-1])
