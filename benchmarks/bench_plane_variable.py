"""The plane's coefficients that vary with position and its source (issue 31, item 1): cost,
stability and time order of the split engine.

1. Cost. The plane's default scenario (64 x 64, T = 10, the default step, two vehicles
   under Case 2, the fields saved) and the Kalman gain's run (12 x 12 modes), each with
   constant `a1`, `a3` (the baseline: the fast path), with `a1` a `PiecewiseBilinear` on
   the grid's nodes varying by a factor 10 and `a3` a function (the general path), and
   varying plus a source `f(ξ, η, t)`: interleaved rounds, medians and their ratios to the
   constant run, and each variant's first call (trace and compile).
2. Stability. The spectral radius of the process's one-step map (every column of the
   identity through one step, by `vmap`) on a 16 x 16 grid, at the default step and 4, 20
   and 100 times it, for constant `a1` and `a1` varying by factors 10 and 100.
3. Time order. The varying process with a wind field and a source on a 32 x 32 grid to
   T = 1, at dt = 0.05, 0.025, 0.0125 against dt = 0.05 / 32: the L2 difference of the
   final fields and the slope of its logarithm; the same with constant `a1`, `a3` (the
   baseline).

Writes `results/plane_variable.json`. Run: `python benchmarks/bench_plane_variable.py`
(about 5 minutes on 2 cores).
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
from jaxsense import plane  # noqa: E402
from jaxsense.plane._grid import to_modal  # noqa: E402

RESULTS = Path(__file__).parent / "results"
ROUNDS = 5
N = 64


def tenfold(x, y):
    """`a1` from 5e-3 to 5e-2: a factor 10."""
    return 5e-3 * (1 + 9 * (0.5 + 0.5 * jnp.sin(2 * jnp.pi * x) * jnp.cos(3 * jnp.pi * y)))


def hundredfold(x, y):
    return 5e-4 * (1 + 99 * (0.5 + 0.5 * jnp.sin(2 * jnp.pi * x) * jnp.cos(3 * jnp.pi * y)))


def decay(x, y):
    return 3e-3 * (1 + x + y)


def source(x, y, t):
    return 0.1 * jnp.exp(-((x - 0.3) ** 2 + (y - 0.6) ** 2) / 0.01) * jnp.cos(t)


def processes() -> dict[str, plane.PlaneProcess]:
    xs = jnp.linspace(0.0, 1.0, N + 1)
    nodal = plane.PiecewiseBilinear(tenfold(xs[:, None], xs[None, :]))
    return {
        "constant": plane.PlaneProcess(),
        "varying": plane.PlaneProcess(nodal, decay),
        "varying + source": plane.PlaneProcess(nodal, decay, source=source),
    }


def scenarios() -> dict[str, dict[str, js.Scenario]]:
    sensors = plane.Sensors([(0.45, 0.4), (0.45, 0.6)])
    kalman = dict(
        observer=js.AveragedOutputs(js.KALMAN, 1e-2), noise=plane.PlaneNoise(),
        solver=plane.SolverSettings(modes=(12, 12)),
    )  # fmt: skip
    out = {"simulate (Case 2, fields saved)": {}, "simulate (Kalman gain, noisy)": {}}
    for name, process in processes().items():
        out["simulate (Case 2, fields saved)"][name] = js.Scenario(
            sensors, process=process, mesh=plane.Grid(N, N), policy=plane.LyapunovGuidance()
        )
        out["simulate (Kalman gain, noisy)"][name] = js.Scenario(
            sensors, process=process, mesh=plane.Grid(N, N), **kalman
        )
    return out


def call(entry: str, scenario: js.Scenario):
    if "Kalman" in entry:
        run = plane.simulate(scenario, key=jax.random.key(0))
    else:
        run = plane.simulate(scenario, save_fields=True)
    return jax.block_until_ready(run.error_norms)


def cost() -> dict:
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
                "final_error": final[name],
            }
            for name in variants
        }
        print(entry, json.dumps(rows[entry], indent=1), flush=True)
    return rows


def spectral_radius(n: int, a1, factor: float) -> tuple[float, float]:
    grid = plane.Grid(n, n)
    dt = js.Scenario(plane.Sensors(), mesh=grid).solver.dt * factor

    def step(values):
        process = plane.PlaneProcess(a1, initial=plane.PiecewiseBilinear(values))
        scenario = js.Scenario(plane.Sensors(), process=process, mesh=grid, t_final=dt,
                               num_saves=2, solver=plane.SolverSettings(dt, dt))  # fmt: skip
        return plane.simulate(scenario, save_fields=True).states[-1].ravel()

    k = (n - 1) ** 2
    columns = jnp.pad(jnp.eye(k).reshape(k, n - 1, n - 1), ((0, 0), (1, 1), (1, 1)))
    matrix = np.asarray(jax.jit(jax.vmap(step))(columns)).T
    return dt, float(np.abs(np.linalg.eigvals(matrix)).max())


def stability() -> list[dict]:
    rows = []
    for name, a1 in (("constant 5e-3", 5e-3), ("x10 (5e-3..5e-2)", tenfold),
                     ("x100 (5e-4..5e-2)", hundredfold)):  # fmt: skip
        for factor in (1.0, 4.0, 20.0, 100.0):
            dt, radius = spectral_radius(16, a1, factor)
            rows.append({"a1": name, "dt": dt, "dt_over_default": factor, "radius": radius})
            print(rows[-1], flush=True)
    return rows


def time_order() -> dict:
    grid = plane.Grid(32, 32)
    wind = plane.WindField(lambda x, y: (0.15 + 0.1 * y, 0.05 - 0.1 * x))
    variants = {
        "varying": plane.PlaneProcess(tenfold, decay, wind, source=source),
        "constant (baseline)": plane.PlaneProcess(5e-3, 3e-3, wind, source=source),
    }
    steps = [0.05, 0.025, 0.0125]
    mass = grid.mass()
    out = {"steps": steps, "reference_step": 0.05 / 32}
    for name, process in variants.items():

        def final(dt, process=process):
            scenario = js.Scenario(plane.Sensors(), process=process, mesh=grid, t_final=1.0,
                                   num_saves=2, solver=plane.SolverSettings(dt, 0.05))  # fmt: skip
            return to_modal(plane.simulate(scenario, save_fields=True).states[-1])

        reference = final(0.05 / 32)
        errors = [float(jnp.sqrt(jnp.sum(mass * (final(dt) - reference) ** 2))) for dt in steps]
        out[name] = {
            "l2_differences": errors,
            "order": float(np.polyfit(np.log(steps), np.log(errors), 1)[0]),
            "field_l2": float(jnp.sqrt(jnp.sum(mass * reference**2))),
        }
        print("time order", name, out[name], flush=True)
    return out


def main() -> None:
    start = time.time()
    result = {
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "jax": jax.__version__,
            "equinox": eqx.__version__,
        },
        "date": time.strftime("%Y-%m-%d"),
        "what": f"{N} x {N}, T = 10, the default step, 101 saves, two vehicles at (0.45, "
        f"0.4), (0.45, 0.6); medians of {ROUNDS} interleaved rounds after a warm-up; "
        "baseline: constant a1, a3 (the fast path) in the same run",
        "cost": cost(),
        "stability": stability(),
        "time_order": time_order(),
    }
    result["load_average"] = [round(x, 2) for x in os.getloadavg()]
    result["wall_s"] = time.time() - start
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "plane_variable.json").write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
