"""The cost of coefficients that vary with position and of a known source (issue 31, item 1).

The paper's two-sensor Case 2 run (n = 80, T = 10, the default ETDRK4 at dt = 0.025, 201
saves) and the fixed sensors' expected error (the same process, q = r = 1e-3), each timed
with the paper's constant coefficients (the baseline), with all three coefficients
varying (`a1` a `PiecewiseLinear` on the mesh's 81 nodes, `a2` and `a3` functions of
position), and varying plus a source `f(xi, t)`. The three variants are timed in
interleaved rounds (medians over `ROUNDS`), after a warm-up that also measures each
variant's first call (trace and compile). Writes `results/variable_coefficients.json`.

Run: `python benchmarks/bench_variable.py` (about 2 minutes on 2 cores).
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

from jaxsense import configure_xla  # noqa: E402

configure_xla()

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxsense as js  # noqa: E402

RESULTS = Path(__file__).parent / "results"
ROUNDS = 7
N = 80


def processes() -> dict[str, js.Process]:
    nodes = jnp.linspace(0.0, 1.0, N + 1)
    varying = dict(
        diffusion=js.PiecewiseLinear(5e-3 * (1.0 + 0.5 * jnp.sin(2 * jnp.pi * nodes))),
        advection=lambda xi: 0.15 * (1.0 + 0.3 * jnp.cos(jnp.pi * xi)),
        decay=lambda xi: 3e-3 * (1.0 + xi),
    )
    return {
        "constant": js.Process(),
        "varying": js.Process(**varying),
        "varying + source": js.Process(
            **varying, source=lambda xi, t: 0.1 * jnp.exp(-100 * (xi - 0.3) ** 2) * jnp.cos(t)
        ),
    }


def scenarios() -> dict[str, dict[str, js.Scenario]]:
    out = {"simulate (Case 2)": {}, "expected_error (fixed)": {}}
    for name, process in processes().items():
        out["simulate (Case 2)"][name] = js.Scenario(
            js.Sensors([0.475, 0.525]), process=process, mesh=js.Mesh(N),
            policy=js.LyapunovGuidance(),
        )  # fmt: skip
        out["expected_error (fixed)"][name] = js.Scenario(
            js.Sensors([0.475, 0.525]), process=process, mesh=js.Mesh(N), noise=js.Noise()
        )
    return out


def call(entry: str, scenario: js.Scenario):
    if entry.startswith("simulate"):
        return jax.block_until_ready(js.simulate(scenario).error_norms)
    return jax.block_until_ready(js.expected_error(scenario).expected_squared_errors)


def main() -> None:
    rows = {}
    for entry, variants in scenarios().items():
        first, walls, final = {}, {name: [] for name in variants}, {}
        for name, scenario in variants.items():
            start = time.perf_counter()
            final[name] = float(call(entry, scenario)[-1])
            first[name] = time.perf_counter() - start
        for _ in range(ROUNDS):
            for name, scenario in variants.items():
                start = time.perf_counter()
                call(entry, scenario)
                walls[name].append(time.perf_counter() - start)
        medians = {name: float(np.median(w)) for name, w in walls.items()}
        rows[entry] = {
            name: {
                "median_s": medians[name],
                "min_s": float(np.min(walls[name])),
                "first_call_s": first[name],
                "over_constant": medians[name] / medians["constant"],
                "final_value": final[name],
            }
            for name in variants
        }
        print(entry, json.dumps(rows[entry], indent=1), flush=True)
    result = {
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "jax": jax.__version__,
            "equinox": eqx.__version__,
            "jaxsense": js.__version__ if hasattr(js, "__version__") else None,
        },
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "date": time.strftime("%Y-%m-%d"),
        "what": f"n = {N}, T = 10, ETDRK4 dt = 0.025, 201 saves, sensors 0.475/0.525; "
        f"medians of {ROUNDS} interleaved rounds after a warm-up; baseline: constant "
        "coefficients in the same run",
        "rows": rows,
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "variable_coefficients.json").write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
