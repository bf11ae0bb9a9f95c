"""What a jaxsense simulation costs: single runs, batches, sweeps, mesh size, gradients.

One run, so every ratio is same-run, on the paper's two-sensor Case 2 scenario (sensors at
0.475 and 0.525, gamma = 1, n = 80) with the library's default solver (ETDRK4 at dt 0.025,
the exact sensor rule; `PRESETS["library"]`; the modal engines are measured by
`work_precision.py --engines`):

- `baseline`: the SciPy baseline of `scipy_baseline.py` (the method it picked, read from
  results/scipy_baseline.json; that script is run first if the file is missing), timed here
  on [0, 10] and on the batch horizon;
- `single`: `jaxsense.simulate` on [0, 10]: trace+lower and compile time (AOT, without
  running), the first run after compilation, the median of warm runs;
- `gradient`: `jax.grad` of `integrated_squared_error` w.r.t. both initial positions and
  gamma (set with `eqx.tree_at`) against the forward run of the same function;
- `n_scaling`: per-step time (wall / num_steps) for n = 80 ... 10240 on the dense and the
  banded path of `Observer` (the Observer is assembled outside the timed call, so the
  dense path's O(n^3) set-up is reported separately), the log-log slope and the crossover;
- `n_scaling_ablation`: the banded step at n = 1280, 2560, 5120 with constant steps, whole
  and with the sensor terms left out, to show which part grows faster than n;
- `sensor_count_sweep`: fixed / Case 1 / Case 2 with m = 1 ... 8 sensors in one
  `sweep.run_many` call;
- `heterogeneous`: a batch whose members need very different step counts (diffusion a1 over
  a decade): `vmap` (lock-step: every member pays for the slowest) against `lax.map`,
  chunked `lax.map(batch_size=4)` and a Python loop of compiled runs;
- `batches`: 1, 16, 256, 1024 members over a grid of initial positions, through the
  library (`sweep.run(sweep.grid(...))`, which batches every leaf of the scenario) and
  through `vmap` over the positions leaf only; time per simulation against the baseline on
  the same (shorter) horizon;
- `flops`: a flop count per right-hand side and per step, the machine's measured matmul
  throughput, and the floor it implies against the measured times.

Run: `python benchmarks/bench_batch.py` (writes benchmarks/results/batch.json, ~8 min on 2 cores;
`--quick`: a 2-minute smoke run at small sizes, results/batch_quick.json). `--sections
single,gradient,batches` reruns those sections (and the baseline, which the single run's
and the batches' ratios need) and keeps the others from the existing batch.json;
each such run appends the sections it reran to `partial_runs`.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # see scipy_baseline.py

import dataclasses  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from jaxsense import configure_xla  # noqa: E402

# Before JAX starts its backend, which reads XLA_FLAGS once: the flag the results assume.
configure_xla()

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxsense as js  # noqa: E402
from jaxsense import sweep  # noqa: E402
from jaxsense._defaults import PRESETS  # noqa: E402
from jaxsense._observer import DENSE_LIMIT  # noqa: E402
from jaxsense.studies import paper  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
import scipy_baseline  # noqa: E402

RESULTS = Path(__file__).parent / "results"
POSITIONS = (0.475, 0.525)
T_BATCH = 0.5  # horizon of the batch-size study (saves every 0.05, as on [0, 10])
BATCH_SIZES = (1, 16, 256, 1024)
N_VALUES = (80, 160, 320, 640, 1280, 2560, 5120, 10240)
DENSE_MAX_N = 1280
ABLATION_N = (1280, 2560, 5120)
MAX_SENSORS = 8
# Issue 30's targets: a batch member >= 150x below the strongest SciPy method (toward
# 300x), a single run >= 20x, a reverse-mode gradient <= 3x its forward run.
TARGETS = {
    "batch1024_speedup_vs_baseline": 150.0,  # per-simulation time, at least 150x below
    "single_speedup_vs_baseline": 20.0,  # at least
    "gradient_over_forward": 3.0,  # at most
    "n_scaling_slope": 1.0,  # per-step time ~ n^slope, at most linear
}
# What each target's measurement is limited by (benchmarks/README.md, "Engines").
LIMITS = {
    "batch": "T = 0.5 here, where the baseline's start-up is much of its time (T = 10: "
    "below); per member, the dense n x n products of every step (eleven phi-matrix "
    "products a step: a batch makes them matrix-matrix products, bound by GEMM throughput)",
    "single": "the 400 steps' own work (11 dense n x n phi products and the sensor terms "
    "per step); SolverSettings('eigen') takes 0.65-1.06 of its time (engines.json)",
    "gradient": "the checkpointed adjoint replays each step before its VJP: forward + "
    "replay + VJP is at least 3 forward runs, in the nodal and the eigenvector basis alike",
}
STARTED = time.perf_counter()
# `--quick`: a smoke run of every section at small sizes (results/batch_quick.json).
QUICK = "--quick" in sys.argv
if QUICK:
    BATCH_SIZES = (1, 16)
    N_VALUES = (80, 160, 320)
    ABLATION_N = (160, 320)
    MAX_SENSORS = 2
SECTIONS = None  # `--sections a,b`: only these (and the baseline), merged into batch.json
if "--sections" in sys.argv:
    SECTIONS = set(sys.argv[sys.argv.index("--sections") + 1].split(","))


def log(*args):
    print(f"[{time.perf_counter() - STARTED:7.1f} s]", *args, file=sys.stderr, flush=True)


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def aot(fn, *args):
    """Trace, lower and compile `fn` for `args` without running it."""
    start = time.perf_counter()
    lowered = fn.lower(*args)
    lowered_at = time.perf_counter()
    compiled = lowered.compile()
    done = time.perf_counter()
    return compiled, {"trace_lower_s": lowered_at - start, "compile_s": done - lowered_at}


def timed(fn, *args, repeats: int = 3, warmup: bool = True) -> dict:
    """Median wall time of `fn(*args)` (blocked), after one untimed warm-up run."""
    out = None
    first = None
    if warmup:
        start = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        first = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return {
        "seconds": float(np.median(times)),
        "repeats_seconds": times,
        "first_run_s": first,
        "load_average": load(),
        "_out": out,
    }


def public(entry: dict) -> dict:
    return {k: v for k, v in entry.items() if not k.startswith("_")}


def scenario_for(t_final: float, policy: str = "case2", positions=POSITIONS, **config):
    saves = int(round(t_final / 0.05)) + 1 if t_final >= 0.05 else 2
    # The library's default solver and sensor rule, not the paper study's Tsit5 / Gauss.
    config = {**PRESETS["library"], **config}
    cfg = dataclasses.replace(paper.StudyConfig(), t_final=t_final, saves=saves, **config)
    return paper.make_scenario(positions, policy, cfg)


def step_stats(steps) -> dict:
    steps = np.asarray(steps)
    return {
        "num_steps_min": int(steps.min()),
        "num_steps_median": float(np.median(steps)),
        "num_steps_max": int(steps.max()),
        "num_steps_mean": float(steps.mean()),
        # the batched while-loop runs max(steps) iterations for every member
        "lockstep_efficiency_mean_over_max": float(steps.mean() / steps.max()),
    }


# ------------------------------------------------------------------------------ sections


def section_baseline() -> dict:
    method, jacobian = scipy_baseline.picked_method()
    log(f"baseline {method} (jac={jacobian}) on [0, 10] and [0, {T_BATCH}]")
    out = {"picked_by_scipy_baseline_py": {"method": method, "jacobian": jacobian}}
    for key, t_final in (("t10", 10.0), ("t_batch", T_BATCH)):
        trajectory = jax.block_until_ready(js.simulate(scenario_for(t_final)))
        out[key] = scipy_baseline.baseline_seconds(
            t_final, method=method, jacobian=jacobian, repeats=5, trajectory=trajectory
        )
    return out


def section_single(solver: str = PRESETS["library"]["solver"]) -> dict:
    scenario = scenario_for(10.0, solver=solver)
    fn = eqx.filter_jit(lambda s: js.simulate(s))
    compiled, compile_times = aot(fn, scenario)
    run = timed(compiled, scenario, repeats=5)
    trajectory = run["_out"]
    steps = int(trajectory.num_steps)
    # the ordinary first call (trace + compile + run) of a fresh scenario shape
    fresh = scenario_for(9.95, solver=solver)
    start = time.perf_counter()
    jax.block_until_ready(js.simulate(fresh))
    first_call = time.perf_counter() - start
    return {
        "solver": solver,
        **compile_times,
        "first_run_after_compile_s": run["first_run_s"],
        "run_median_s": run["seconds"],
        "run_repeats_s": run["repeats_seconds"],
        "num_steps": steps,
        "num_rejected_steps": int(trajectory.num_rejected_steps),
        "per_step_s": run["seconds"] / steps,
        "first_call_of_simulate_s (T=9.95, a new static shape)": first_call,
        "load_average": run["load_average"],
    }


def section_gradient(solver: str = PRESETS["library"]["solver"]) -> dict:
    base = scenario_for(10.0, solver=solver)

    def cost(params):
        scenario = eqx.tree_at(
            lambda s: (s.sensors.positions, s.policy.gamma),
            base,
            (params["positions"], params["gamma"]),
        )
        return js.simulate(scenario).integrated_squared_error

    params = {"positions": jnp.asarray(POSITIONS), "gamma": jnp.asarray(1.0)}
    forward, forward_compile = aot(jax.jit(cost), params)
    gradient, gradient_compile = aot(jax.jit(jax.grad(cost)), params)
    grads = jax.block_until_ready(gradient(params))
    jax.block_until_ready(forward(params))
    # Interleaved rounds (a shared machine's load moves between two separate timings):
    # the ratio of the minima, and of the medians.
    times = {"forward": [], "gradient": []}
    for _ in range(7):
        for name, fn in (("forward", forward), ("gradient", gradient)):
            start = time.perf_counter()
            jax.block_until_ready(fn(params))
            times[name].append(time.perf_counter() - start)
    f, g = min(times["forward"]), min(times["gradient"])
    return {
        "solver": solver,
        "scenario": "paper two-sensor Case 2, T = 10; d ISE / d (s_1(0), s_2(0), gamma)",
        "adjoint": "diffrax.RecursiveCheckpointAdjoint (jaxsense's default)",
        "timing": "7 interleaved rounds; forward_s, gradient_s and ratio from the minima",
        "forward_s": f,
        "gradient_s": g,
        "ratio": g / f,
        "ratio_of_medians": float(np.median(times["gradient"]) / np.median(times["forward"])),
        "repeats_s": times,
        "forward_compile": forward_compile,
        "gradient_compile": gradient_compile,
        "gradient_value": {k: np.asarray(v).tolist() for k, v in grads.items()},
        "load_average": load(),
    }


def horizon_for(n: int) -> float:
    """Horizon with ~350 steps at every n (explicit steps grow like n^2: dt ~ 58 / n^2).

    At n = 1280 it is 0.0125; below, the steps are accuracy-limited and the horizon
    longer, so that per-step times are not dominated by the fixed cost of a call.
    """
    return 0.0125 * (1280 / n) ** 2


def observer_solve(observer: js.Observer, y0, t_final, settings: js.SolverSettings):
    """The noise-free solve of `simulate`, for a given (pre-assembled) Observer."""
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(observer.vector_field),
        diffrax.Tsit5(),
        0.0,
        t_final,
        None,
        y0,
        saveat=diffrax.SaveAt(ts=jnp.linspace(0.0, t_final, 2), t1=True),
        stepsize_controller=diffrax.PIDController(rtol=settings.rtol, atol=settings.atol),
        adjoint=diffrax.RecursiveCheckpointAdjoint(),
        max_steps=settings.max_steps,
    )
    return sol.ys["cost"][-1], sol.stats["num_steps"]


def initial_state(scenario):
    mesh = scenario.mesh
    return {
        "state": js.interpolate(mesh, scenario.process.initial_condition),
        "estimate": js.interpolate(mesh, scenario.process.initial_estimate),
        "positions": scenario.sensors.positions,
        "cost": jnp.zeros(()),
    }


def section_n_scaling() -> dict:
    rows = []
    for n in N_VALUES:
        t_final = horizon_for(n)
        scenario = scenario_for(t_final, elements=n)
        y0 = initial_state(scenario)
        for banded in (False, True):
            if not banded and n > DENSE_MAX_N:
                continue
            start = time.perf_counter()
            observer = jax.block_until_ready(js.Observer(scenario, banded=banded))
            setup = time.perf_counter() - start
            fn = eqx.filter_jit(observer_solve)
            compiled, compile_times = aot(fn, observer, y0, t_final, scenario.solver)
            run = timed(compiled, observer, y0, t_final, scenario.solver, repeats=3)
            steps = int(run["_out"][1])
            row = {
                "n": n,
                "unknowns": n - 1,
                "path": "banded" if banded else "dense",
                "automatic_path": "banded" if n - 1 > DENSE_LIMIT else "dense",
                "t_final": t_final,
                "num_steps": steps,
                "run_s": run["seconds"],
                "per_step_s": run["seconds"] / steps,
                "observer_setup_s (eager, not in per_step)": setup,
                **compile_times,
                "load_average": run["load_average"],
            }
            rows.append(row)
            log(f"n={n:5d} {row['path']:6s} steps={steps:6d} per step {row['per_step_s']:.3e} s")
    # simulate() itself at n = 80 (automatic dense path, set-up inside the call)
    n0 = N_VALUES[0]
    scenario = scenario_for(horizon_for(n0), elements=n0)
    compiled, _ = aot(eqx.filter_jit(lambda s: js.simulate(s)), scenario)
    run = timed(compiled, scenario, repeats=3)
    cross_check = {
        "n": n0,
        "simulate_num_steps": int(run["_out"].num_steps),
        "simulate_per_step_s": run["seconds"] / int(run["_out"].num_steps),
        "note": "simulate() saves 201-style outputs and assembles the Observer inside the call",
    }

    def series(path):
        pts = [(r["n"], r["per_step_s"]) for r in rows if r["path"] == path]
        return np.array([p[0] for p in pts]), np.array([p[1] for p in pts])

    def slope(ns, ts, lo=0):
        keep = ns >= lo
        if keep.sum() < 2:
            return None
        return float(np.polyfit(np.log(ns[keep]), np.log(ts[keep]), 1)[0])

    nb, tb = series("banded")
    nd, td = series("dense")
    auto = np.array(
        [
            next(r["per_step_s"] for r in rows if r["n"] == n and r["path"] == r["automatic_path"])
            for n in N_VALUES
        ]
    )
    crossover = None
    for n, t_dense in zip(nd, td, strict=True):
        t_banded = tb[list(nb).index(n)]
        if t_banded < t_dense:
            crossover = int(n)
            break
    return {
        "scenario": "paper two-sensor Case 2, horizon per n (see horizon_for), 2 saves",
        "rows": rows,
        "slope_banded_all_n": slope(nb, tb),
        "slope_banded_n_ge_640": slope(nb, tb, 640),
        "slope_dense_all_n": slope(nd, td),
        "slope_dense_n_ge_320": slope(nd, td, 320),
        "slope_automatic_path_all_n": slope(np.array(N_VALUES, float), auto),
        "slope_automatic_path_n_ge_640": slope(np.array(N_VALUES, float), auto, 640),
        "dense_over_banded_per_step": {
            int(n): float(t / tb[list(nb).index(n)]) for n, t in zip(nd, td, strict=True)
        },
        "crossover_n (smallest measured n where banded is faster)": crossover,
        "library_DENSE_LIMIT_unknowns": DENSE_LIMIT,
        "cross_check_simulate": cross_check,
    }


def ablated_field(observer: js.Observer, *, gain: bool, velocity: bool):
    """`observer.vector_field` (banded path) with the sensor terms optionally left out."""
    o = observer

    def field(t, y, args):
        positions = o.admissible(y["positions"])
        error = y["state"] - y["estimate"]
        rhs = jnp.stack([o.system.matvec(y["state"]), o.system.matvec(y["estimate"])], axis=1)
        if gain:
            rhs = rhs.at[:, 1].add(
                js.apply_observer_gain(o.mesh, o.shape, positions, error, o.active)
            )
        rates = o.solve_mass(rhs)
        rate = o.policy.velocity(o.mesh, o.shape, positions, error) if velocity else 0 * positions
        return {
            "state": rates[:, 0],
            "estimate": rates[:, 1],
            "positions": rate,
            "cost": error @ o.mass.matvec(error),
        }

    return field


def section_n_scaling_ablation() -> dict:
    """Which part of the banded step grows faster than n: constant steps, parts left out."""
    steps = 450
    variants = {
        "full vector field": None,
        "without the Case 2 velocity": dict(gain=True, velocity=False),
        "without the sensor terms (matvecs, mass solve, cost, solver)": dict(
            gain=False, velocity=False
        ),
    }
    rows = []
    for n in ABLATION_N:
        t_final = horizon_for(n)
        scenario = scenario_for(t_final, elements=n)
        observer = js.Observer(scenario, banded=True)
        y0 = initial_state(scenario)
        for name, kw in variants.items():
            field = observer.vector_field if kw is None else ablated_field(observer, **kw)

            def solve(y0, field=field, t_final=t_final):
                return diffrax.diffeqsolve(
                    diffrax.ODETerm(field),
                    diffrax.Tsit5(),
                    0.0,
                    t_final,
                    t_final / steps,
                    y0,
                    saveat=diffrax.SaveAt(t1=True),
                    stepsize_controller=diffrax.ConstantStepSize(),
                    max_steps=steps + 1,
                ).ys["cost"]

            compiled, _ = aot(eqx.filter_jit(solve), y0)
            run = timed(compiled, y0, repeats=3)
            rows.append(
                {
                    "n": n,
                    "variant": name,
                    "per_step_s": run["seconds"] / steps,
                    "load_average": run["load_average"],
                }
            )
            log(f"ablation n={n:5d} {name}: {rows[-1]['per_step_s']:.3e} s/step")
    slopes = {}
    for name in variants:
        ns = np.array([r["n"] for r in rows if r["variant"] == name], float)
        ts = np.array([r["per_step_s"] for r in rows if r["variant"] == name])
        slopes[name] = float(np.polyfit(np.log(ns), np.log(ts), 1)[0]) if ns.size > 1 else None
    return {
        "scenario": f"banded path, Case 2, {steps} constant Tsit5 steps on horizon_for(n)",
        "rows": rows,
        "slopes": slopes,
    }


def section_sensor_sweep() -> dict:
    batches = {
        policy: sweep.sensor_count_batch(scenario_for(10.0, policy, (0.5,)), MAX_SENSORS)
        for policy in ("fixed", "case1", "case2")
    }
    compiled, compile_times = aot(sweep.run_many, batches)
    run = timed(compiled, batches, repeats=2)
    out = run["_out"]
    members = sum(sweep.batch_size(b) for b in batches.values())
    return {
        "scenario": "paper process, T = 10, m = 1..8 evenly spaced, fixed / case1 / case2",
        "members": members,
        **compile_times,
        "total_s": run["seconds"],
        "per_member_s": run["seconds"] / members,
        "repeats_s": run["repeats_seconds"],
        "num_steps": {k: np.asarray(v.num_steps).tolist() for k, v in out.items()},
        "all_succeeded": bool(all(np.all(np.asarray(v.result) == 0) for v in out.values())),
        "load_average": run["load_average"],
    }


def section_heterogeneous() -> dict:
    base = scenario_for(1.0)
    diffusions = jnp.asarray(np.geomspace(5e-3, 5e-2, 16))

    def member(a1):
        trajectory = js.simulate(eqx.tree_at(lambda s: s.process.diffusion, base, a1), throw=False)
        return trajectory.integrated_squared_error, trajectory.num_steps

    variants = {
        "vmap": eqx.filter_jit(lambda a: jax.vmap(member)(a)),
        "lax.map": eqx.filter_jit(lambda a: jax.lax.map(member, a)),
        "lax.map(batch_size=4), members sorted by a1": eqx.filter_jit(
            lambda a: jax.lax.map(member, a, batch_size=4)
        ),
    }
    out = {
        "scenario": "paper two-sensor Case 2, T = 1, diffusion a1 in geomspace(5e-3, 5e-2, 16)",
    }
    reference = None
    for name, fn in variants.items():
        compiled, compile_times = aot(fn, diffusions)
        run = timed(compiled, diffusions, repeats=2)
        cost, steps = (np.asarray(x) for x in run["_out"])
        if reference is None:
            reference = cost
        out[name] = {
            "seconds": run["seconds"],
            "per_member_s": run["seconds"] / diffusions.size,
            **compile_times,
            "max_relative_difference_of_ise_vs_vmap": float(
                np.max(np.abs(cost - reference) / reference)
            ),
            "load_average": run["load_average"],
        }
        log(f"heterogeneous {name}: {run['seconds']:.2f} s")
    out["num_steps"] = steps.tolist()
    out.update(step_stats(steps))
    out["sum_steps"] = int(steps.sum())
    out["members_times_max_steps"] = int(steps.size * steps.max())
    # a Python loop of compiled single runs (one compilation: a1 is an array leaf)
    scenarios = [eqx.tree_at(lambda s: s.process.diffusion, base, a) for a in diffusions]
    jax.block_until_ready(js.simulate(scenarios[0], throw=False))
    times = []
    for _ in range(2):
        start = time.perf_counter()
        for s in scenarios:
            jax.block_until_ready(js.simulate(s, throw=False))
        times.append(time.perf_counter() - start)
    out["python loop of simulate"] = {
        "seconds": float(np.median(times)),
        "per_member_s": float(np.median(times)) / diffusions.size,
        "load_average": load(),
    }
    return out


def position_grid(size: int) -> np.ndarray:
    if size == 1:
        return np.array([POSITIONS])
    k = math.isqrt(size)
    assert k * k == size
    s1, s2 = np.meshgrid(np.linspace(0.3, 0.475, k), np.linspace(0.525, 0.7, k), indexing="ij")
    return np.stack([s1.ravel(), s2.ravel()], axis=1)


def section_batches(baseline_s: float) -> dict:
    base = scenario_for(T_BATCH)

    @eqx.filter_jit
    def vmap_positions(positions):
        return jax.vmap(
            lambda p: js.simulate(eqx.tree_at(lambda s: s.sensors.positions, base, p), throw=False)
        )(positions)

    out = {
        "scenario": f"paper two-sensor Case 2, T = {T_BATCH}, grid of initial positions "
        "s1 in [0.3, 0.475] x s2 in [0.525, 0.7] (batch 1: the paper's 0.475, 0.525)",
        "library": {},
        "vmap_positions_leaf": {},
    }
    for size in BATCH_SIZES:
        grid = position_grid(size)
        repeats = {1: 5, 16: 3, 256: 2, 1024: 2}[size]
        start = time.perf_counter()
        batch, _ = sweep.grid(base, {"positions": grid.tolist()})
        grid_build = time.perf_counter() - start
        for key, fn, arg in (
            ("vmap_positions_leaf", vmap_positions, jnp.asarray(grid)),
            ("library", sweep.run, batch),
        ):
            if hasattr(fn, "lower"):
                compiled, compile_times = aot(fn, arg)
                warmup = size < 1024  # at 1024 the run after compilation is the measurement
            else:
                # `sweep.run` is not one jitted function (it splits the shared leaves
                # eagerly): its first call compiles, so it is the warm-up, untimed.
                compiled, compile_times, warmup = fn, {}, True
            # the library path is ~3x slower: one timed run at 1024 keeps the script short
            n_runs = 1 if (size == 1024 and key == "library") else repeats
            run = timed(compiled, arg, repeats=n_runs, warmup=warmup)
            trajectories = run["_out"]
            entry = {
                "members": size,
                "seconds": run["seconds"],
                "per_simulation_s": run["seconds"] / size,
                "speedup_vs_baseline": baseline_s / (run["seconds"] / size),
                "repeats_s": run["repeats_seconds"],
                "warm_up_run": warmup,
                **compile_times,
                **step_stats(trajectories.num_steps),
                "all_succeeded": bool(np.all(np.asarray(trajectories.result) == 0)),
                "load_average": run["load_average"],
            }
            if key == "library":
                entry["sweep_grid_build_s"] = grid_build
            out[key][size] = entry
            log(
                f"batch {size:5d} {key:20s} {entry['per_simulation_s']:.4f} s/sim "
                f"x{entry['speedup_vs_baseline']:.1f} vs baseline"
            )
            del trajectories, run
    return out


def section_vector_field() -> dict:
    """Throughput of the vector field alone (no solver): per member and evaluation."""
    base = scenario_for(10.0)
    observer = js.Observer(base)
    y = initial_state(base)
    y = {**y, "estimate": 0.1 * y["state"]}
    out = {}
    for size in (1, max(BATCH_SIZES)):
        positions = jnp.tile(jnp.asarray(POSITIONS), (size, 1))

        def shared(p):
            return observer.vector_field(0.0, {**y, "positions": p}, None)

        fn = jax.jit(jax.vmap(shared))
        run = timed(fn, positions, repeats=20)
        out[f"shared_observer_batch{size}_us_per_member"] = 1e6 * run["seconds"] / size
    out["note"] = (
        "one jitted call per measurement: at batch 1 the ~50 us of Python dispatch dominate"
    )
    # Where the time goes, at the largest batch: the matvecs against the sensor terms.
    size = max(BATCH_SIZES)
    rng = np.random.default_rng(0)
    unknowns = base.mesh.n_unknowns
    states = jnp.asarray(rng.standard_normal((size, unknowns)))
    estimates = jnp.asarray(rng.standard_normal((size, unknowns)))
    positions = jnp.tile(jnp.asarray(POSITIONS), (size, 1))
    o = observer
    parts = {
        "whole vector field": lambda x, h, p: o.vector_field(
            0.0, {"state": x, "estimate": h, "positions": p, "cost": jnp.zeros(())}, None
        ),
        "linear part (M^-1 A X, M^-1 A Xhat)": lambda x, h, p: (
            o.generator @ x,
            o.generator @ h,
        ),
        "observer gain (M^-1 Q(s) e)": lambda x, h, p: (
            o.mass_inverse @ js.apply_observer_gain(o.mesh, o.shape, p, x - h, o.active)
        ),
        "Case 2 velocity (3.16)": lambda x, h, p: o.policy.velocity(o.mesh, o.shape, p, x - h),
    }
    out[f"parts_batch{size}_us_per_member"] = {
        name: 1e6
        * timed(jax.jit(jax.vmap(f)), states, estimates, positions, repeats=20)["seconds"]
        / size
        for name, f in parts.items()
    }
    # as inside sweep.run: every member assembles its own Observer (its own M^-1 A)
    big = max(BATCH_SIZES)
    batch, _ = sweep.grid(base, {"positions": position_grid(big).tolist()})
    observers = jax.jit(jax.vmap(lambda s: js.Observer(s)))(batch)
    fn = jax.jit(jax.vmap(lambda o, p: o.vector_field(0.0, {**y, "positions": p}, None)))
    run = timed(fn, observers, batch.sensors.positions, repeats=20)
    out[f"per_member_observer_batch{big}_us_per_member"] = 1e6 * run["seconds"] / big
    out["load_average"] = load()
    return out


def flop_model(n: int = 80, m: int = 2, q: int = 2) -> dict:
    """Floating-point operations per right-hand side and per Tsit5 step.

    Counted from the code (an add or a multiply is one flop, a compare or a select none):
    the Gauss-point values of `e` (3 per point), the shaping function (~12 per point and
    sensor) and its square and sum (2), the load vector (4 per point), the Case 2
    velocity (jvp of the shape ~24, product and sum 3 per point and sensor; `w e^2` 3 per
    point), the cost `e^T M e` (7 per unknown); then `M^-1 A X`, `M^-1 A Xhat` and
    `M^-1 gain` as three dense matvecs (2 N^2 each) or, banded, two tridiagonal matvecs
    (5 N each) and a two-column tridiagonal solve (8 N per column). A Tsit5 step is six
    evaluations (FSAL) plus ~60 flops per state component for the stage sums, the error
    estimate and its norm. `minimal` is the same step with banded operators and the
    sensor terms evaluated only on the ~2 dxi / h + 1 elements each sensor covers.
    """
    N = n - 1
    P = n * q
    size = 2 * N + m + 1
    sensors_all = m * P * (12 + 2 + 24 + 3) + P * (3 + 4 + 3 + 3)
    support = m * (math.ceil(0.2 / (1.0 / n)) + 1) * q
    sensors_support = support * (12 + 2 + 24 + 3 + 3 + 4 + 3 + 3)
    cost = 7 * N
    dense = sensors_all + cost + 3 * 2 * N * N + N
    banded = sensors_all + cost + 2 * 5 * N + 2 * 8 * N + N
    minimal = sensors_support + cost + 2 * 5 * N + 2 * 8 * N + N
    solver = 60 * size
    return {
        "rhs_dense": dense,
        "rhs_banded": banded,
        "rhs_minimal": minimal,
        "step_dense": 6 * dense + solver,
        "step_banded": 6 * banded + solver,
        "step_minimal": 6 * minimal + solver,
    }


def section_flops(report: dict) -> dict:
    a = jnp.ones((1024, 1024))
    mm = jax.jit(lambda a: a @ a)
    run = timed(mm, a, repeats=5)
    peak = 2 * 1024**3 / run["seconds"]
    model = flop_model()
    batches = report.get("batches", {}).get("vmap_positions_leaf", {})
    biggest = batches[max(batches)] if batches else None
    baseline_batch = report["baseline"]["t_batch"]["seconds"]
    out = {
        "model": model,
        "model_doc": flop_model.__doc__.split("\n\n")[1].replace("\n", " ").strip(),
        "measured_matmul_gflops (1024^2 float64, XLA, all cores)": peak / 1e9,
    }
    if biggest is not None:
        steps = biggest["num_steps_mean"]  # each member's own steps: no lock-step in a floor
        executed = biggest["num_steps_max"]  # the batched while-loop runs the slowest's steps
        for kind in ("dense", "minimal"):
            per_sim = model[f"step_{kind}"] * steps
            floor = per_sim / peak
            out[kind] = {
                "flops_per_simulation": per_sim,
                "floor_s_per_simulation_at_matmul_rate": floor,
                "floor_speedup_vs_baseline": baseline_batch / floor,
            }
        measured = biggest["per_simulation_s"]
        out[f"measured_per_simulation_s (batch {max(batches)}, vmap over positions)"] = measured
        out["measured_gflops_dense_model_useful"] = model["step_dense"] * steps / measured / 1e9
        out["measured_gflops_dense_model_executed"] = (
            model["step_dense"] * executed / measured / 1e9
        )
        out["measured_over_dense_floor"] = (
            measured / out["dense"]["floor_s_per_simulation_at_matmul_rate"]
        )
        out["measured_over_minimal_floor"] = (
            measured / out["minimal"]["floor_s_per_simulation_at_matmul_rate"]
        )
    if "single" in report:
        # the same floor on [0, 10], with the single run's steps
        steps10 = report["single"]["num_steps"]
        floor10 = model["step_minimal"] * steps10 / peak
        out["minimal_t10"] = {
            "flops_per_simulation": model["step_minimal"] * steps10,
            "floor_s_per_simulation_at_matmul_rate": floor10,
            "floor_speedup_vs_baseline_t10": report["baseline"]["t10"]["seconds"] / floor10,
        }
    return out


def machine() -> dict:
    return {
        "platform": platform.platform(),
        "processor": platform.processor(),
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "jax_devices": [str(d) for d in jax.devices()],
        "diffrax": diffrax.__version__,
        "equinox": eqx.__version__,
        "numpy": np.__version__,
        "scipy": scipy_baseline.scipy.__version__,
        "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
    }


def targets(report: dict) -> dict:
    out = {}
    b = report.get("batches", {})
    for key in ("vmap_positions_leaf", "library"):
        rows = {int(size): row for size, row in b.get(key, {}).items()}  # str keys from JSON
        entry = rows.get(1024) or rows.get(max(BATCH_SIZES))
        if entry:
            out[f"batch{entry['members']}_speedup_vs_baseline [{key}]"] = {
                "target": f">= {TARGETS['batch1024_speedup_vs_baseline']:g}",
                "measured": entry["speedup_vs_baseline"],
                "met": entry["speedup_vs_baseline"] >= TARGETS["batch1024_speedup_vs_baseline"],
                "limited_by": LIMITS["batch"],
            }
    single = report.get("single")
    if single and "baseline" in report:
        speedup = report["baseline"]["t10"]["seconds"] / single["run_median_s"]
        out["single_run_speedup_vs_baseline_T10"] = {
            "target": f">= {TARGETS['single_speedup_vs_baseline']:g}",
            "measured": speedup,
            "met": speedup >= TARGETS["single_speedup_vs_baseline"],
            "limited_by": LIMITS["single"],
        }
    if "gradient" in report:
        r = report["gradient"]["ratio"]
        out["gradient_over_forward"] = {
            "target": f"<= {TARGETS['gradient_over_forward']:g}",
            "measured": r,
            "met": r <= TARGETS["gradient_over_forward"],
            "limited_by": LIMITS["gradient"],
        }
    if "n_scaling" in report:
        for key in ("slope_banded_n_ge_640", "slope_automatic_path_all_n", "slope_banded_all_n"):
            s = report["n_scaling"][key]
            if s is None:
                continue
            out[f"n_scaling {key}"] = {
                "target": f"<= {TARGETS['n_scaling_slope']:g}",
                "measured": s,
                "met": s <= TARGETS["n_scaling_slope"] + 0.05,  # fit noise
            }
    return out


def write(report: dict) -> None:
    report["targets"] = targets(report)
    report["load_average_now"] = load()
    report["elapsed_s"] = time.perf_counter() - STARTED
    RESULTS.mkdir(exist_ok=True)
    name = "batch_quick.json" if QUICK else "batch.json"
    (RESULTS / name).write_text(json.dumps(report, indent=1, default=float) + "\n")


def main() -> dict:
    report = {"machine": machine(), "load_average_start": load()}
    path = RESULTS / ("batch_quick.json" if QUICK else "batch.json")
    if SECTIONS is not None:
        kept = json.loads(path.read_text()) if path.exists() else {}
        rerun = SECTIONS | ({"baseline"} if SECTIONS & {"single", "batches"} else set())
        # Each partial run appends what it reran (the rest of the file is older).
        runs = kept.get("partial_runs", []) + [
            {"sections": sorted(rerun), "load_average_start": report["load_average_start"]}
        ]
        report = {**kept, **report, "partial_runs": runs}
    sections = (
        ("baseline", section_baseline),
        ("single", section_single),
        ("gradient", section_gradient),
        ("n_scaling", section_n_scaling),
        ("n_scaling_ablation", section_n_scaling_ablation),
        ("sensor_count_sweep", section_sensor_sweep),
        ("heterogeneous", section_heterogeneous),
        ("vector_field", section_vector_field),
    )

    def wanted(name):
        if SECTIONS is None or name in SECTIONS:
            return True
        # the single run's and the batches' ratios need the baseline of the same run
        return name == "baseline" and bool(SECTIONS & {"single", "batches"})

    for name, fn in sections:
        if not wanted(name):
            continue
        log(f"section {name} (load {load()})")
        start = time.perf_counter()
        report[name] = public(fn()) if name != "n_scaling" else fn()
        report[name]["section_s"] = time.perf_counter() - start
        write(report)
    if wanted("batches"):
        log(f"section batches (load {load()})")
        start = time.perf_counter()
        report["batches"] = section_batches(report["baseline"]["t_batch"]["seconds"])
        report["batches"]["section_s"] = time.perf_counter() - start
        write(report)
    if wanted("flops"):
        report["flops"] = section_flops(report)
    write(report)
    print(json.dumps(report["targets"], indent=1))
    log("done")
    return report


if __name__ == "__main__":
    main()
