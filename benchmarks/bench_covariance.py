"""What the expected-error objective costs, and why the designs use a reduced model.

For the paper's one-sensor scenario (fixed at 0.5, noise q = r = 1e-3, [0, 10]) at
n = 40 and n = 80 elements:

- `realised`: `simulate` noise-free, its `∫ ||e||^2 dt` (a vector ODE): the baseline;
- `expected`: `expected_error`, the n x n Lyapunov equation of `P` and `∫ tr(M P) dt`;
- `*_grad`: the gradient of each with respect to the sensor position.

Each time is the median of 3 runs after compilation, reported with its ratio to the
baseline of the same mesh in the same run, and the objective's value (to show how close
the n = 40 design model is to n = 80).

`moving` (issue 30 item 3): the two-sensor open-loop path of `work_precision.cost_ratios`
(11 knots, speeds up to 0.1, q = r = 1e-3, T = 10) at n = 40, 80 and 160, and the same two
sensors fixed. Per mesh, in interleaved rounds (medians of `ROUNDS`): the noise-free
`simulate` of the same scenario (the baseline), `expected_error` as it is now (the modes
slower than `TAIL_RATE` time-stepped, the others quasi-static; `modes` of them) and as it
was (every mode time-stepped: `predict(..., modes=0)`, kept callable), their gradients in
both positions, and the relative difference of their `∫ tr(M P) dt`. The target: at most
3x the `simulate` at 1e-6 relative.

Run: `python benchmarks/bench_covariance.py` (writes benchmarks/results/covariance.json).
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

from jaxsense import configure_xla  # noqa: E402

# Before JAX starts its backend, which reads XLA_FLAGS once: the flag the results assume.
configure_xla()

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxsense as js  # noqa: E402
from jaxsense._covariance import (  # noqa: E402
    TAIL_RATE,
    head_modes,
    initial_second_moment,
    predict,
    second_moment_view,
)
from jaxsense._simulate import planned_scenario  # noqa: E402
from jaxsense._steps import grid_steps  # noqa: E402
from jaxsense.design import objective_function  # noqa: E402
from jaxsense.studies import paper  # noqa: E402

REPEATS = 3
ROUNDS = 5
TARGET = (
    "expected_error with moving sensors <= 3x simulate of the same scenario, "
    "<= 1e-6 relative on the integral"
)


def median_time(fn, *args) -> float:
    jax.block_until_ready(fn(*args))  # warm-up (compilation)
    times = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def all_modes(scenario) -> jax.Array:
    """`∫ tr(M P) dt` of the moving-sensor solve on every mode (the previous default)."""
    view = planned_scenario(second_moment_view(scenario))
    end, _, _ = predict(
        js.Observer(view),
        view.solver,
        0.0,
        view.t_final,
        initial_second_moment(view),
        view.sensors.positions,
        view.save_times(),
        steps=grid_steps(view),
        modes=0,
    )
    return end["cost"]


def interleaved(calls: dict) -> dict:
    """Medians of `ROUNDS` rounds, each calling every function once (the VM drifts)."""
    for fn, a in calls.values():
        jax.block_until_ready(fn(a))
    times = {name: [] for name in calls}
    for _ in range(ROUNDS):
        for name, (fn, a) in calls.items():
            start = time.perf_counter()
            jax.block_until_ready(fn(a))
            times[name].append(time.perf_counter() - start)
    return {name: float(np.median(t)) for name, t in times.items()}


def moving(elements: int, gradients: bool) -> dict:
    knots = 0.1 * np.sin(np.linspace(0.0, 3.0, 11))[None] * np.array([[1.0], [-1.0]])
    path = js.Scenario(
        js.Sensors([0.475, 0.525]),
        mesh=js.Mesh(elements),
        policy=js.OpenLoopGuidance(knots, 0.2),
        t_final=10.0,
        noise=js.Noise(1e-3, 1e-3),
    )
    fixed = eqx.tree_at(lambda s: s.policy, path, js.FixedGuidance())

    def at(scenario, p):
        return eqx.tree_at(lambda s: s.sensors.positions, scenario, p)

    def quiet(scenario):
        return eqx.tree_at(lambda s: s.noise, scenario, None, is_leaf=lambda x: x is None)

    fns = {
        "simulate_moving": lambda p: js.simulate(quiet(at(path, p))).integrated_squared_error,
        "expected_moving": lambda p: js.expected_error(at(path, p)).integrated_expected_error,
        "expected_moving_all_modes": lambda p: all_modes(at(path, p)),
        "simulate_fixed": lambda p: js.simulate(quiet(at(fixed, p))).integrated_squared_error,
        "expected_fixed": lambda p: js.expected_error(at(fixed, p)).integrated_expected_error,
    }
    p0 = jnp.asarray([0.475, 0.525])
    calls = {name: (jax.jit(fn), p0) for name, fn in fns.items()}
    if gradients:
        for name in ("expected_moving", "expected_moving_all_modes", "expected_fixed"):
            calls[name + "_grad"] = (jax.jit(jax.grad(fns[name])), p0)
    times = interleaved(calls)
    values = {name: float(calls[name][0](p0)) for name in fns}
    head, full = values["expected_moving"], values["expected_moving_all_modes"]
    entry = {
        "unknowns": elements - 1,
        "modes": head_modes(path),
        "tail_rate": TAIL_RATE,
        "values": values,
        "times_s": times,
        "moving_relative_difference": abs(head - full) / full,
        "moving_over_simulate": times["expected_moving"] / times["simulate_moving"],
        "moving_all_modes_over_simulate": (
            times["expected_moving_all_modes"] / times["simulate_moving"]
        ),
        "moving_speedup": times["expected_moving_all_modes"] / times["expected_moving"],
        "fixed_over_simulate": times["expected_fixed"] / times["simulate_fixed"],
        "load_average_1min": os.getloadavg()[0],
    }
    if gradients:
        for name in ("expected_moving", "expected_moving_all_modes", "expected_fixed"):
            entry[name + "_grad_over_forward"] = times[name + "_grad"] / times[name]
    return entry


def main() -> None:
    results: dict = {
        "machine": {
            "platform": platform.platform(),
            "devices": str(jax.devices()),
            "cpu_count": os.cpu_count(),
            "jax": jax.__version__,
        },
        "date": time.strftime("%Y-%m-%d"),
        "meshes": {},
    }
    for elements in (40, 80):
        config = dataclasses.replace(paper.StudyConfig(), elements=elements)
        scenario = paper.make_scenario((0.5,), "fixed", config, noisy=True)
        entry = {}
        for objective in ("realised", "expected"):
            cost = objective_function(scenario, objective)

            def of_position(p, cost=cost, scenario=scenario):
                return cost(eqx.tree_at(lambda s: s.sensors.positions, scenario, p))

            value = jax.jit(of_position)
            grad = jax.jit(jax.grad(of_position))
            p0 = jnp.asarray([0.5])
            entry[objective] = {
                "value": float(value(p0)),
                "time_s": median_time(value, p0),
                "grad_time_s": median_time(grad, p0),
            }
        base = entry["realised"]["time_s"]
        for record in (entry["realised"], entry["expected"]):
            record["time_vs_realised"] = record["time_s"] / base
            record["grad_vs_own_forward"] = record["grad_time_s"] / record["time_s"]
        entry["load_average_1min"] = os.getloadavg()[0]
        results["meshes"][str(elements)] = entry
    coarse, fine = results["meshes"]["40"], results["meshes"]["80"]
    results["design_model_relative_difference"] = {
        k: abs(coarse[k]["value"] - fine[k]["value"]) / fine[k]["value"]
        for k in ("realised", "expected")
    }
    results["expected_grad_time_ratio_80_over_40"] = (
        fine["expected"]["grad_time_s"] / coarse["expected"]["grad_time_s"]
    )
    results["moving"] = {
        "target": TARGET,
        "meshes": {str(n): moving(n, gradients=n <= 80) for n in (40, 80, 160)},
    }
    out = Path(__file__).parent / "results" / "covariance.json"
    out.write_text(json.dumps(results, indent=1) + "\n")
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
