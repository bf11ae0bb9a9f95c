"""What a Brownian path costs: noisy runs against a noise-free run with the same steps.

Compares, for the paper's two-sensor Case 2 scenario on [0, 10] with the fixed step
0.005 (2000 steps):

- `ode`: the noise-free drift alone, diffrax `Ralston` (2 drift evaluations per step, as
  GeneralShARK makes), constant step: the baseline;
- `sde_grid`: `jaxsense.simulate` with noise (GeneralShARK written out) on a `GridBrownianPath`;
- `sde_tree`: the same SDE on diffrax's `VirtualBrownianTree` (tolerance dt/8);
- `sde_grid_batch64`: per-run time of a vmapped batch of 64 seeds (Monte Carlo use);
- `shark_general` / `shark_unrolled` (and `_batch64_per_run`): the bare solve on the grid
  path with diffrax's `GeneralShARK` against `jaxsense._shark.UnrolledShARK` (what
  `simulate` uses: the same tableau, its stages written out), same terms, same path.

- `xla_flag`: the batch of 64 and the single run again, each in a fresh process with and
  without the XLA flag that `jaxsense.configure_xla()` sets (`jaxsense/_xla_flags.py`),
  alternating, 3 processes each. Each child's environment is built explicitly: this
  process has the flag in its `os.environ` (it calls `configure_xla` below), and a child
  that inherited it would run with the flag whatever it was asked for.

Run: `python benchmarks/bench_noise.py` (writes benchmarks/results/noise.json).

`python benchmarks/bench_noise.py --exponential` (writes
benchmarks/results/noise_exponential.json) times, on the same scenario over [0, 10]:

- `noise_free`: `jaxsense.simulate` without noise (ETDRK4, 400 steps of 0.025): the baseline;
- `shark`: `Noise(method="shark")` (GeneralShARK, 2000 steps of 0.005; the default until
  the exponential step replaced it);
- `exponential`: the default noisy run, `Noise(method="exponential")` at 0.025
  (StochasticExponentialRK2, 400 steps), and `exponential_dt0.05` (200 steps);
- `..._batch256_per_member`: per member of a vmapped batch of 256 keys;

in interleaved rounds (min, first quartile and median over the rounds), and with
`--shift` `paper_shift`: the paper study's noisy numbers as committed with GeneralShARK
(docs/figures/summary.json before the default changed, 256 runs) against 128 runs of the
exponential step, in standard errors of their difference, with the fixed sensors' Lyapunov
`∫ tr(M P) dt` beside them. Without `--shift` the file's earlier `paper_shift` is kept (the
study itself now runs the exponential step: docs/reproduction.md tables its old and new
numbers, 256 runs each). `fixed_sensor_check`: the default step's fixed-sensor mean over 2048
runs (seed 7) against the Lyapunov `∫ tr(M P) dt`, in standard errors.

Targets (issue 30): `exponential / noise_free <= 1.5`, and per member of the batch of 256
`<= 0.3` of a single `exponential` run.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

from jaxsense import _xla_flags, configure_xla  # noqa: E402

# Before JAX starts its backend, which reads XLA_FLAGS once: the flag the results assume.
configure_xla()

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxsense as js  # noqa: E402
from jaxsense._brownian import GridBrownianPath  # noqa: E402
from jaxsense._shark import UnrolledShARK  # noqa: E402
from jaxsense.studies import paper  # noqa: E402

REPEATS = 5


def median_time(fn, *args) -> float:
    jax.block_until_ready(fn(*args))  # warm-up (compilation)
    times = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def flag_run() -> dict:
    """`simulate` with noise, single and per member of a vmapped batch of 64 (this process)."""
    scenario = paper.make_scenario((0.475, 0.525), "case2", paper.StudyConfig(), noisy=True)
    single = eqx.filter_jit(lambda key: js.simulate(scenario, key).integrated_squared_error)
    batch = eqx.filter_jit(
        jax.vmap(lambda key: js.simulate(scenario, key).integrated_squared_error)
    )
    key = jax.random.key(0)
    return {
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "sde_grid": median_time(single, key),
        "sde_grid_batch64_per_run": median_time(batch, jax.random.split(key, 64)) / 64,
    }


def flag_environments() -> dict[str, dict[str, str]]:
    """The environments of the "with" and "without" children, built from this process's
    environment with `XLA_FLAGS` rebuilt: the same other flags, then jaxsense's flag or
    not (and `JAXSENSE_XLA_FLAGS=0`, so that the child's own `configure_xla` adds none)."""
    base = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXSENSE_XLA_FLAGS")}
    # The user's other flags stay; any choice of the YNN option goes (the A/B sets it).
    others = [f for f in os.environ.get("XLA_FLAGS", "").split() if _xla_flags._NAME not in f]
    return {
        "with_flag": base | {"XLA_FLAGS": " ".join([*others, _xla_flags.FLAG])},
        "without_flag": base | {"XLA_FLAGS": " ".join(others), "JAXSENSE_XLA_FLAGS": "0"},
    }


def flag_ablation(processes: int = 3) -> dict:
    """`flag_run` in fresh processes, with and without jaxsense's XLA flag, alternating."""
    if _xla_flags._jaxlib_minor() != _xla_flags._MEASURED_ON:
        # The flag is only known to exist there: elsewhere it could abort XLA.
        return {"skipped": f"jaxlib {_xla_flags._jaxlib_minor()}, flag measured on 0.10"}
    runs = {"with_flag": [], "without_flag": []}
    environments = flag_environments()
    for _ in range(processes):
        for name, env in environments.items():
            out = subprocess.run(
                [sys.executable, __file__, "--flag-run"],
                env=env, check=True, capture_output=True, text=True,
            ).stdout  # fmt: skip
            run = json.loads(out.strip().splitlines()[-1])
            # What the child ran with, as it saw it: the A/B must differ in the flag.
            if (_xla_flags.FLAG in run["xla_flags"].split()) != (name == "with_flag"):
                raise RuntimeError(f"{name} child ran with XLA_FLAGS={run['xla_flags']!r}")
            runs[name].append(run)
    medians = {
        name: {
            key: float(np.median([r[key] for r in rs]))
            for key in ("sde_grid", "sde_grid_batch64_per_run")
        }
        for name, rs in runs.items()
    }
    return {
        "runs": runs,
        "medians_s": medians,
        "without_over_with": {
            key: medians["without_flag"][key] / medians["with_flag"][key]
            for key in medians["with_flag"]
        },
    }


def main() -> None:
    config = paper.StudyConfig()
    scenario = paper.make_scenario((0.475, 0.525), "case2", config, noisy=True)
    observer = js.Observer(scenario)
    dt = scenario.noise.time_step
    y0 = {
        "state": js.interpolate(scenario.mesh, scenario.process.initial_condition),
        "estimate": js.interpolate(scenario.mesh, scenario.process.initial_estimate),
        "nominal": js.interpolate(scenario.mesh, scenario.process.initial_condition),
        "positions": scenario.sensors.positions,
        "cost": jnp.zeros(()),
    }
    saveat = diffrax.SaveAt(ts=scenario.save_times())

    @eqx.filter_jit
    def ode(y0):
        return diffrax.diffeqsolve(
            diffrax.ODETerm(observer.vector_field),
            diffrax.Ralston(),
            0.0,
            scenario.t_final,
            dt,
            y0,
            saveat=saveat,
            max_steps=scenario.steps + 1,
        ).ys["cost"]

    @eqx.filter_jit
    def sde_grid(key):
        return js.simulate(scenario, key).integrated_squared_error

    @eqx.filter_jit
    def sde_tree(key):
        path = diffrax.VirtualBrownianTree(
            0.0,
            scenario.t_final,
            tol=dt / 8,
            shape=(1 + scenario.sensors.count,),
            key=key,
            levy_area=diffrax.SpaceTimeLevyArea,
        )
        terms = diffrax.MultiTerm(
            diffrax.ODETerm(observer.vector_field),
            diffrax.ControlTerm(observer.diffusion, path),
        )
        return diffrax.diffeqsolve(
            terms,
            diffrax.GeneralShARK(),
            0.0,
            scenario.t_final,
            dt,
            y0,
            saveat=saveat,
            max_steps=scenario.steps + 1,
        ).ys["cost"]

    def shark(solver):
        @eqx.filter_jit
        def solve(key):
            path = GridBrownianPath.sample(key, 0.0, dt, scenario.steps, 1 + scenario.sensors.count)
            terms = diffrax.MultiTerm(
                diffrax.ODETerm(observer.vector_field),
                diffrax.ControlTerm(observer.diffusion, path),
            )
            return diffrax.diffeqsolve(
                terms, solver, 0.0, scenario.t_final, dt, y0, saveat=saveat,
                max_steps=scenario.steps + 1,
            ).ys["cost"]  # fmt: skip

        return solve, eqx.filter_jit(jax.vmap(solve))

    general, general_batch = shark(diffrax.GeneralShARK())
    unrolled, unrolled_batch = shark(UnrolledShARK(reuse_first_diffusion=True))

    @eqx.filter_jit
    def sde_batch(keys):
        return jax.vmap(lambda k: js.simulate(scenario, k).integrated_squared_error)(keys)

    key = jax.random.key(0)
    keys = jax.random.split(key, 64)
    results = {
        "ode": median_time(ode, y0),
        "sde_grid": median_time(sde_grid, key),
        "sde_tree": median_time(sde_tree, key),
        "sde_grid_batch64_per_run": median_time(sde_batch, keys) / 64,
        "shark_general": median_time(general, key),
        "shark_unrolled": median_time(unrolled, key),
        "shark_general_batch64_per_run": median_time(general_batch, keys) / 64,
        "shark_unrolled_batch64_per_run": median_time(unrolled_batch, keys) / 64,
    }
    gaps = np.abs(np.asarray(general(key)) - np.asarray(unrolled(key)))
    unrolled_vs_general = float(gaps.max() / np.abs(np.asarray(general(key))).max())
    ratios = {f"{name}/ode": t / results["ode"] for name, t in results.items() if name != "ode"}
    report = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpus": jax.local_device_count(),
            "jax": jax.__version__,
        },
        "scenario": {
            "policy": "case2",
            "sensors": [0.475, 0.525],
            "steps": scenario.steps,
            "dt": dt,
            "elements": scenario.mesh.n_elements,
        },
        "seconds": results,
        "ratios": {
            **ratios,
            "shark_general/shark_unrolled": results["shark_general"] / results["shark_unrolled"],
            "shark_general_batch/shark_unrolled_batch": results["shark_general_batch64_per_run"]
            / results["shark_unrolled_batch64_per_run"],
        },
        "unrolled_vs_general_max_relative_gap": unrolled_vs_general,
        "load_average": os.getloadavg(),
        "target": "sde_grid/ode <= 3",
        "xla_flag": flag_ablation(),
    }
    out = Path(__file__).parent / "results" / "noise.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")
    print(json.dumps(report, indent=1))


ROUNDS = 15  # interleaved rounds of the exponential comparison (the machine is shared)


def _exponential_noise(noise: js.Noise, step: float | None, method="exponential") -> js.Noise:
    return js.Noise(
        noise.process_intensity,
        noise.measurement_intensity,
        noise.process_shape,
        time_step=step,
        sample_window=noise.sample_window,
        method=method,
    )


def exponential_timings(scenario) -> dict:
    """Interleaved rounds (each run once per round): on a shared machine the load changes
    within seconds, so runs compared in one round see the same load; min and first
    quartile over the rounds."""
    runs = {
        # The library's noise-free default (the paper study's preset is Tsit5).
        "noise_free": eqx.tree_at(
            lambda s: (s.noise, s.solver),
            scenario,
            (None, js.SolverSettings()),
            is_leaf=lambda x: x is None,
        ),
        "shark": eqx.tree_at(
            lambda s: s.noise, scenario, _exponential_noise(scenario.noise, 0.005, "shark")
        ),
        "exponential": eqx.tree_at(
            lambda s: s.noise, scenario, _exponential_noise(scenario.noise, 0.025)
        ),
        "exponential_dt0.05": eqx.tree_at(
            lambda s: s.noise, scenario, _exponential_noise(scenario.noise, 0.05)
        ),
    }
    key = jax.random.key(0)
    keys = jax.random.split(key, 256)
    calls = {}
    for name, sc in runs.items():
        noisy = sc.noise is not None
        single = eqx.filter_jit(
            lambda k, sc=sc, noisy=noisy: js.simulate(sc, k if noisy else None).error_norms
        )
        calls[name] = (single, key, 1)
        if name.startswith("exponential"):
            batch = eqx.filter_jit(
                jax.vmap(lambda k, sc=sc: js.simulate(sc, k, throw=False).error_norms)
            )
            calls[f"{name}_batch256_per_member"] = (batch, keys, 256)
    for fn, arg, _ in calls.values():
        jax.block_until_ready(fn(arg))  # warm-up (compilation)
    times = {name: [] for name in calls}
    for i in range(ROUNDS):
        for name, (fn, arg, count) in calls.items():
            if count > 1 and i % 3:  # the batches (seconds each) in every third round
                continue
            start = time.perf_counter()
            jax.block_until_ready(fn(arg))
            times[name].append((time.perf_counter() - start) / count)
    return {
        name: {
            "min": float(np.min(v)),
            "q25": float(np.quantile(v, 0.25)),
            "median": float(np.median(v)),
            "repeats": len(v),
        }
        for name, v in times.items()
    }


SHARK_SUMMARY_COMMIT = "32995a0"  # the last commit whose summary.json ran GeneralShARK


def paper_shift(config, runs: int) -> dict:
    """The paper's noisy numbers as committed with GeneralShARK (256 runs at 0.005) against
    `runs` runs of the exponential step at 0.025, in standard errors of the difference."""
    # the study's summary as last committed with GeneralShARK, the default then
    shown = subprocess.run(
        ["git", "show", f"{SHARK_SUMMARY_COMMIT}:docs/figures/summary.json"],
        cwd=Path(__file__).parents[1], capture_output=True, text=True, check=True,
    )  # fmt: skip
    committed = json.loads(shown.stdout)["noisy"]["layouts"]
    out = {}
    for layout, positions in paper.SENSOR_LAYOUTS.items():
        out[layout] = {}
        costs = {}
        for policy in ("fixed", "case1", "case2", "case2-reversed"):
            sc = paper.make_scenario(positions, policy, config, noisy=True)
            sc = eqx.tree_at(lambda s: s.noise, sc, _exponential_noise(sc.noise, 0.025))
            ensemble = js.run_ensemble(sc, runs=runs, seed=1, chunk_size=runs)
            cost = np.asarray(ensemble.integrated_squared_error)
            costs[policy] = cost
            old = committed[layout]["policies"][policy]
            mean, se = float(cost.mean()), float(cost.std(ddof=1) / np.sqrt(runs))
            record = {
                "mean": mean,
                "se": se,
                "committed_mean": old["integrated_squared_error_mean"],
                "committed_se": old["integrated_squared_error_standard_error"],
            }
            record["shift_se"] = (mean - record["committed_mean"]) / float(
                np.hypot(se, record["committed_se"])
            )
            if policy == "fixed":
                expected = js.expected_error(
                    eqx.tree_at(lambda s: s.solver, sc, js.SolverSettings())
                )
                lyapunov = float(expected.integrated_expected_error)
                record["lyapunov"] = lyapunov
                record["z_vs_lyapunov"] = (mean - lyapunov) / se
                record["committed_z_vs_lyapunov"] = (record["committed_mean"] - lyapunov) / record[
                    "committed_se"
                ]
            else:
                paired = cost - costs["fixed"]
                p_mean = float(paired.mean())
                p_se = float(paired.std(ddof=1) / np.sqrt(runs))
                old_p = old["paired_difference_vs_fixed"]
                record["paired_vs_fixed"] = {
                    "mean": p_mean,
                    "se": p_se,
                    "committed_mean": old_p["mean"],
                    "committed_se": old_p["standard_error"],
                    "shift_se": (p_mean - old_p["mean"])
                    / float(np.hypot(p_se, old_p["standard_error"])),
                }
            out[layout][policy] = record
    return out


def fixed_sensor_check(config, runs: int = 2048, seed: int = 7) -> dict:
    """The default (exponential) step's fixed-sensor mean `∫ ||e||^2 dt` over `runs` runs
    against the exact expectation `∫ tr(M P) dt` (Lyapunov), in standard errors."""
    out = {}
    for layout, positions in paper.SENSOR_LAYOUTS.items():
        sc = paper.make_scenario(positions, "fixed", config, noisy=True)
        expected = js.expected_error(eqx.tree_at(lambda s: s.solver, sc, js.SolverSettings()))
        lyapunov = float(expected.integrated_expected_error)
        cost = np.asarray(js.run_ensemble(sc, runs=runs, seed=seed).integrated_squared_error)
        mean, se = float(cost.mean()), float(cost.std(ddof=1) / np.sqrt(runs))
        out[layout] = {"method": sc.noise.method, "step": sc.noise.time_step, "runs": runs,
                       "seed": seed, "mean": mean, "se": se, "lyapunov": lyapunov,
                       "z": (mean - lyapunov) / se}  # fmt: skip
    return out


def exponential_main() -> None:
    config = paper.StudyConfig()
    scenario = paper.make_scenario((0.475, 0.525), "case2", config, noisy=True)
    seconds = exponential_timings(scenario)
    best = {name: t["min"] for name, t in seconds.items()}
    ratios = {
        "shark/noise_free": best["shark"] / best["noise_free"],
        "exponential/noise_free": best["exponential"] / best["noise_free"],
        "exponential_dt0.05/noise_free": best["exponential_dt0.05"] / best["noise_free"],
        "exponential/shark": best["exponential"] / best["shark"],
        "exponential_batch256_per_member/exponential": best["exponential_batch256_per_member"]
        / best["exponential"],
        "exponential_dt0.05_batch256_per_member/exponential_dt0.05": best[
            "exponential_dt0.05_batch256_per_member"
        ]
        / best["exponential_dt0.05"],
    }
    shift_runs = 128
    out = Path(__file__).parent / "results" / "noise_exponential.json"
    if "--shift" in sys.argv:
        shift = {"runs": shift_runs, "seed": 1, "layouts": paper_shift(config, shift_runs)}
    else:
        shift = json.loads(out.read_text())["paper_shift"]
    report = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpus": jax.local_device_count(),
            "cpu_count": os.cpu_count(),
            "jax": jax.__version__,
        },
        "scenario": {
            "policy": "case2",
            "sensors": [0.475, 0.525],
            "t_final": scenario.t_final,
            "elements": scenario.mesh.n_elements,
            "sensor_rule": scenario.mesh.sensor_rule,
            "steps": {
                "noise_free": 400,
                "shark": 2000,
                "exponential": 400,
                "exponential_dt0.05": 200,
            },
        },  # fmt: skip
        "seconds": seconds,
        "ratios_of_min": ratios,
        "targets": {
            "exponential/noise_free": 1.5,
            "exponential_batch256_per_member/exponential": 0.3,
        },
        "load_average_before_shift": os.getloadavg(),
        "paper_shift": shift,
        "fixed_sensor_check": fixed_sensor_check(config),
    }
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    if "--exponential" in sys.argv:
        exponential_main()
    elif "--flag-run" in sys.argv:
        print(json.dumps(flag_run()))
    else:
        main()
