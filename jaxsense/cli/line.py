"""What each of the line's `jaxsense` subcommands computes and writes, given its parsed
options.

Each command is a function that runs into an `_io.Output` and returns the line to print,
and the files it writes (refused before any compute if they exist, without `--force`) are
named here; `cli/__init__.py` records them, with their options, in the one registry of commands,
and owns the parser and the skeleton around them (output checks, errors, Ctrl-C,
clean-up). JAX and the library are imported inside the functions, so that
`jaxsense --help` does not import them.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import sys
import time
from argparse import Namespace
from pathlib import Path

from .. import __version__
from .._defaults import (
    GUIDANCE_POLICIES,
    INITIAL_ESTIMATES,
    POLICIES,
    SENSOR_LAYOUTS,
    DesignSettings,
    StudyConfig,
)
from .._io import Output
from .options import (
    DEFAULTS,
    FILTER_PRIOR_VARIANCE,
    MONTECARLO_POLICIES,
    OPTION_META,
    SWEEP_POLICIES,
)

REPRODUCTION_FILES = (
    "fig2_1.png",
    "fig4_1.png",
    "fig4_2.png",
    "fig4_3.png",
    "fig4_4.png",
    "fig4_5.png",
    "fig_case2_direction.png",
    "fig_quadrature.png",
    "fig_space_time_one_sensor.png",
    "fig_space_time_two_sensors.png",
    "summary.json",
)
NOISY_FILES = ("fig4_2_noisy.png", "fig4_4_noisy.png", "fig4_5_noisy.png")
MONTECARLO_FILES = ("montecarlo.json", "montecarlo.npz", "montecarlo_error.png",
                    "montecarlo_paths.png")  # fmt: skip
SWEEP_FILES = ("sweep.json", "sweep.npz", "sweep_sensor_count.png", "sweep_gains.png")
COMPARISON_FILES = (
    "comparison.json",
    "comparison.md",
    "comparison_ratios.png",
    "comparison_noise_free.png",
    "comparison_noisy.png",
    "comparison_designs.png",
)
ESTIMATE_FILES = ("estimate.npz", "estimate.json", "estimate.png")
PLANE_ESTIMATE_FILES = (*ESTIMATE_FILES, "estimate.gif")
IDENTIFY_FILES = ("identify.json",)
FILTER_COMPARISON_FILES = ("comparison.json", "comparison.md", "comparison_filters.png")


# --- options -> library objects ---------------------------------------------------------


def config(args: Namespace):
    """The `StudyConfig` of the parsed options: `--preset`'s choices, then every option
    given (an option a preset sets is None when not given; the others keep their
    defaults)."""
    given = {name: getattr(args, name) for name in OPTION_META if hasattr(args, name)}
    given = {name: value for name, value in given.items() if value is not None}
    return StudyConfig.preset(args.preset, **given)


def chosen_policies(args: Namespace, default: list[str]) -> list[str]:
    """`--policy` as given; not given, the default list, without Case 1 for a filter (which
    cannot run it: see `filter_gain`)."""
    if args.policy is default and args.outputs == "averaged":
        return [policy for policy in default if not policy.startswith("case1")]
    return list(args.policy)


# --- the rules on the options alone (plain Python: `cli.main` runs them before JAX) ---------


def check_filter_options(args: Namespace, policies: list[str]) -> None:
    """`--outputs`, `--gain`, `--gain-scale`, the prior and `--initial-state` together, for
    the `policies` that will run."""
    if args.outputs == "distributed":
        if args.gain != "adjoint" or args.prior_variance > 0:
            raise ValueError(
                f"--gain {args.gain} with --prior-variance {args.prior_variance} is invalid "
                "with --outputs distributed: the paper's output noise d v has a rank-one "
                "covariance, so R^-1 (and a Kalman or prior-weighted gain) does not exist; "
                "use --outputs averaged"
            )
    else:
        switched = [policy for policy in policies if policy.startswith("case1")]
        if switched:
            allowed = [p for p in GUIDANCE_POLICIES if not p.startswith("case1")]
            raise ValueError(
                f"--policy {' '.join(switched)} is invalid with --outputs averaged: Case 1 "
                "jumps to the largest distributed output error, which averaged outputs do not "
                f"measure; give --policy from {allowed}"
            )
    check_gain_scale(args)
    initial_state = getattr(args, "initial_state", "paper")
    if initial_state == "prior" and (args.outputs != "averaged" or args.prior_variance == 0):
        raise ValueError(
            f"--initial-state prior is invalid with --outputs {args.outputs} and "
            f"--prior-variance {args.prior_variance}: the true initial state is drawn from "
            "the filter's prior, which needs --outputs averaged and --prior-variance > 0"
        )


def check_gain_scale(args: Namespace) -> None:
    if args.gain != "scaled" and args.gain_scale != 1.0:
        raise ValueError(f"--gain-scale {args.gain_scale} is invalid: it needs --gain scaled")


def check_simulate(args: Namespace) -> None:
    check_filter_options(args, [args.policy])


def check_montecarlo(args: Namespace) -> None:
    check_filter_options(args, chosen_policies(args, MONTECARLO_POLICIES))
    if args.process_noise == 0 and args.measurement_noise == 0:
        raise ValueError("--process-noise and --measurement-noise are both 0: nothing is random")


def check_sweep(args: Namespace) -> None:
    check_filter_options(args, chosen_policies(args, SWEEP_POLICIES))
    if DEFAULTS.length - 2 * args.half_width <= 0:
        raise ValueError(f"--half-width={args.half_width} leaves no admissible position")
    if args.outputs == "distributed":
        for name in ("process_noise", "measurement_noise"):
            if getattr(args, name) != getattr(DEFAULTS, name):
                option = "--" + name.replace("_", "-")
                raise ValueError(
                    f"{option} {getattr(args, name)} is invalid with --outputs distributed: "
                    "the paper's sweep is noise-free (the intensities set the filters' gains, "
                    "with --outputs averaged)"
                )


def check_compare(args: Namespace) -> None:
    if args.model_elements > args.elements:
        raise ValueError(
            f"--model-elements={args.model_elements} is invalid: the design model may not "
            f"be finer than the evaluation mesh (--elements={args.elements})"
        )
    if args.gain == "adjoint":
        if args.gain_scale != 1.0 or args.prior_variance != FILTER_PRIOR_VARIANCE:
            raise ValueError(
                "--gain-scale and --prior-variance are invalid with --gain adjoint: they "
                "belong to the filter comparison (--gain scaled or kalman)"
            )
        return
    check_gain_scale(args)
    if args.no_noise:
        raise ValueError("--no-noise is invalid with --gain: the filters need noise (q, r > 0)")


# --- options -> library objects (these import JAX) ------------------------------------------


def filter_gain(args: Namespace):
    """The `Gain` of the options (`None`: the paper's distributed-output observer); the
    options were checked by the command's `check`."""
    return None if args.outputs == "distributed" else gain(args)


def gain(args: Namespace):
    """The `Gain` of `--gain` and `--gain-scale` (the scale only with `--gain scaled`)."""
    from .._filtering import Gain

    return Gain(args.gain, args.gain_scale)


def filter_fields(args: Namespace) -> dict:
    """The filter options as written to the JSON config."""
    names = ("outputs", "gain", "gain_scale", "prior_variance", "prior_length_scale")
    fields = {name: getattr(args, name) for name in names}
    if hasattr(args, "initial_state"):
        fields["initial_state"] = args.initial_state
    return fields


def observed(args: Namespace, scenario):
    """`scenario` with the observer of `--outputs`, `--gain`, the prior and
    `--initial-state`: unchanged for the paper's distributed outputs, else
    `AveragedOutputs(gain, Sigma_0, initial_state)` (the filter checks included)."""
    gain_ = filter_gain(args)
    initial_state = getattr(args, "initial_state", "paper")
    if gain_ is None:
        return scenario
    import equinox as eqx

    from .._filtering import check_observed
    from .._observers import AveragedOutputs

    observer = AveragedOutputs(gain_, prior(args, scenario.mesh), initial_state)
    scenario = eqx.tree_at(lambda s: s.observer, scenario, observer)
    check_observed(scenario)
    return scenario


def prior(args: Namespace, mesh):
    """`Sigma_0` of `--prior-variance` and `--prior-length-scale` (`None` for variance 0)."""
    if args.prior_variance == 0:
        return None
    from .._filtering import squared_exponential_prior

    return squared_exponential_prior(mesh, args.prior_variance, args.prior_length_scale)


@contextlib.contextmanager
def ticking(args: Namespace, desc: str):
    """A phase that cannot be counted (one compiled call): its name and the time it has
    taken so far, refreshed on stderr while it runs, hidden by `--no-progress`."""
    import threading

    from tqdm import tqdm

    bar = tqdm(desc=desc, bar_format="{desc}: {elapsed} elapsed", disable=args.no_progress,
               file=sys.stderr, leave=False)  # fmt: skip
    done = threading.Event()

    def tick():
        while not done.wait(0.5):
            bar.refresh()

    thread = threading.Thread(target=tick, daemon=True)
    if not args.no_progress:
        thread.start()
    try:
        yield
    finally:
        done.set()
        if thread.is_alive():
            thread.join()
        bar.close()


def bars(args: Namespace):
    """Progress bars on stderr, `progress(items, desc)`, hidden by `--no-progress`."""
    from tqdm import tqdm

    def progress(items, desc):
        return tqdm(items, desc=desc, disable=args.no_progress, file=sys.stderr, leave=False)

    return progress


def _versions() -> dict:
    import jax

    return {"jax": jax.__version__, "jaxsense": __version__}


# --- the subcommands ----------------------------------------------------------------------


def simulate(args: Namespace, out: Output | None) -> str:
    """One run: its JSON to `--output` (in `out`), or returned for stdout when `out` is None."""
    import jax

    from .._simulate import simulate
    from ..studies.paper import check_success, make_scenario

    config_ = config(args)
    noisy = config_.process_noise > 0 or config_.measurement_noise > 0
    # The filters need the intensities even for a noise-free run (they set the gains).
    filtered = args.outputs == "averaged"
    scenario = make_scenario(args.sensors, args.policy, config_, noisy=noisy or filtered)
    scenario = observed(args, scenario)
    # An honest prior draws the true initial state from --seed, noise or not.
    key = jax.random.key(config_.seed) if noisy or args.initial_state == "prior" else None
    if args.expected:
        from .._covariance import check_predictable

        check_predictable(scenario)  # before the run: refuse early
    start = time.perf_counter()
    trajectory = simulate(scenario, key, throw=False)
    trajectory.error_norms.block_until_ready()
    wall = time.perf_counter() - start
    check_success(trajectory, f"policy {args.policy}")
    payload = {
        "config": {
            "policy": args.policy,
            "sensors": list(args.sensors),
            "noisy": noisy,
            "preset": args.preset,
            **filter_fields(args),
            **config_.as_dict(),
        },
        **trajectory.to_json(),
        "solver": {
            "name": _solver_name(config_, filtered, key is not None),
            "rtol": config_.rtol,
            "atol": config_.atol,
            "num_steps": int(trajectory.num_steps),
            "num_rejected_steps": int(getattr(trajectory, "num_rejected_steps", 0)),
            "result": int(trajectory.result),
            "succeeded": bool(trajectory.succeeded),
            "wall_time_s": wall,
        },
    }
    if args.expected:
        payload |= _expected_fields(scenario)
        # The path the expected error used is the run's (planned from the model); a filter's
        # sample path is stepped with the noise and may differ slightly: kept beside it.
        payload["sample_sensor_positions"] = payload["sensor_positions"]
        payload["sensor_positions"] = payload.pop("expected_sensor_positions")
    if out is None:
        return json.dumps(payload, indent=1)
    out.json(args.output.name, payload)
    return ""


def _solver_name(config_, filtered: bool, noisy: bool) -> str:
    if filtered:
        return "exponential_euler_maruyama (fixed step)" if noisy else "diagonal_etdrk4"
    if not noisy:
        return config_.solver
    if config_.noise_method == "exponential":
        return "stochastic_exponential_rk2 (fixed step)"
    return "general_shark (fixed step)"


def _expected_fields(scenario) -> dict:
    """`expected_error_l2` (sqrt tr(M P) at the saves) and its time integral, and for the
    Kalman filter its own bound `filter_error_l2` (sqrt tr(M Pi))."""
    import numpy as np

    from .._simulate import expected_error

    result = expected_error(scenario, throw=False)
    if int(result.result) != 0:
        raise RuntimeError(f"the expected-error solve failed (result {int(result.result)})")
    fields = {
        "expected_error_l2": np.sqrt(np.maximum(result.expected_squared_errors, 0.0)).tolist(),
        "integrated_expected_squared_error": float(result.integrated_expected_error),
        "expected_sensor_positions": result.sensor_positions.tolist(),
    }
    gain_ = getattr(scenario.observer, "gain", None)
    if gain_ is not None and gain_.kind == "kalman":  # its own error bound, sqrt tr(M Pi)
        variances = np.maximum(result.filter_variances, 0.0)
        fields["filter_error_l2"] = np.sqrt(variances).tolist()
    return fields


def montecarlo(args: Namespace, out: Output) -> str:
    import numpy as np
    from tqdm import tqdm

    from .. import montecarlo, plot
    from ..studies import paper

    args.policy = chosen_policies(args, MONTECARLO_POLICIES)
    config_ = config(args)
    scenarios = {  # every check before the first run (the filter's in `observed`)
        policy: observed(args, paper.make_scenario(args.sensors, policy, config_, noisy=True))
        for policy in args.policy
    }
    devices = montecarlo.check_devices(args.devices)
    workers = montecarlo.check_workers(args.workers, devices)
    for scenario in scenarios.values():
        montecarlo.check_ensemble(scenario, args.runs, args.chunk_size, workers=workers)
    start = time.perf_counter()
    stats = {}
    for policy, scenario in scenarios.items():
        chunks = tqdm(
            desc=f"{policy} runs", total=args.runs, unit="run", disable=args.no_progress,
            file=sys.stderr,
        )  # fmt: skip

        def progress(starts, bar=chunks):
            for first in starts:
                yield first
                bar.update(min(args.chunk_size, args.runs - first))

        ensemble = montecarlo.run_ensemble(
            scenario,
            runs=args.runs,
            seed=config_.seed,
            chunk_size=args.chunk_size,
            progress=progress,
            parts=out.parts / policy,
            workers=workers,
            devices=devices,
        )
        chunks.close()
        stats[policy] = montecarlo.statistics(ensemble)
    wall = time.perf_counter() - start
    layout = f"sensors at {list(args.sensors)}"
    out.json(
        "montecarlo.json",
        {
            "config": {
                "policies": list(args.policy),
                "sensors": list(args.sensors),
                "chunk_size": args.chunk_size,
                "workers": workers,
                "devices": len(devices),
                "preset": args.preset,
                **filter_fields(args),
                **config_.as_dict(),
            },
            "statistics": paper.summarise_noisy({layout: stats})[layout],
            "wall_time_s": wall,
        },
    )
    arrays = {"times": np.asarray(next(iter(stats.values())).times)}
    for policy, st in stats.items():
        for name in montecarlo.PROFILE_FIELDS:
            arrays[f"{policy}/{name}"] = np.asarray(getattr(st, name))
    out.npz("montecarlo.npz", arrays)
    # (the paper observer's ensemble keeps the title of the noisy Figure 4.2)
    filtered = args.outputs == "averaged"
    titled = {"title": f"State error norms, {args.gain} gain, under noise"} if filtered else {}
    out.figures(
        {
            "montecarlo_error.png": plot.figure_noisy_error_norms({layout: stats}, **titled),
            "montecarlo_paths.png": plot.figure_noisy_paths(
                {layout: stats},
                [p for p in args.policy if p != "fixed"],
                "Sensor paths under noise (mean, 5-95 % band)",
            ),
        }
    )
    return (
        f"wrote {', '.join(MONTECARLO_FILES)} to {out.directory}: {args.runs} runs per policy, "
        f"{len(stats)} policies in {wall:.0f} s"
    )


def sweep(args: Namespace, out: Output) -> str:
    import jax

    from .. import plot, sweep
    from ..studies import paper

    args.policy = chosen_policies(args, SWEEP_POLICIES)
    config_ = config(args)
    filtered = args.outputs == "averaged"
    batches, coords, gains = {}, {}, {}
    for policy in args.policy:
        axes = {}
        if policy.startswith("case2") and args.gammas:
            axes["gamma"] = args.gammas
        if policy.startswith("case1") and args.switch_periods:
            axes["switch_period"] = args.switch_periods
        # every policy checked before any run (the filter's in `observed`)
        base = paper.make_scenario([0.5 * config_.length], policy, config_, noisy=filtered)
        base = observed(args, base)
        batches[policy], coords[policy] = sweep.grid(base, axes, max_sensors=args.max_sensors)
        gains[policy] = next(iter(axes), None)
    sizes = {policy: sweep.batch_size(b) for policy, b in batches.items()}
    if args.shard:
        mesh = sweep.device_mesh()
        batches = {
            p: sweep.shard(sweep.pad(b, mesh.devices.size)[0], mesh) for p, b in batches.items()
        }
    start = time.perf_counter()
    total = sum(sizes.values())
    with ticking(args, f"sweep: {total} members in one compiled call"):
        trajectories = sweep.run_many(batches)
        jax.block_until_ready(trajectories)
    wall = time.perf_counter() - start

    arrays, members, count_table, gain_table = {}, {}, {}, {}
    for policy, tr in trajectories.items():
        axis = gains[policy]  # the swept gain (gamma or switch_period), if any
        default = None if axis is None else getattr(config_, axis)
        tables = sweep.tabulate(policy, tr, coords[policy], sizes[policy], axis, default)
        arrays.update(tables.arrays)
        members[policy] = tables.members
        count_table[policy] = tables.sensor_count
        if tables.gains is not None:
            gain_table[policy] = tables.gains
        failed = [m for m in tables.members if m["result"] != 0]
        if failed:
            print(
                f"jaxsense sweep: warning: {len(failed)} {policy} member(s) failed: {failed}",
                file=sys.stderr,
            )
    out.npz("sweep.npz", arrays)
    payload = {
        "config": {
            "policies": list(args.policy),
            "max_sensors": args.max_sensors,
            "gammas": args.gammas,
            "switch_periods": args.switch_periods,
            "placement": "evenly spaced in [dxi, l - dxi]",
            "shard": args.shard,
            "devices": jax.device_count(),
            "preset": args.preset,
            **filter_fields(args),
            **config_.as_dict(),
        },
        "members": members,
        "sensor_count_table": count_table,
        "compiled_calls": 1,
        "wall_time_s": wall,
    }
    out.json("sweep.json", payload)
    figures = {"sweep_sensor_count.png": plot.figure_sensor_count(count_table)}
    if gain_table:
        figures["sweep_gains.png"] = plot.figure_gain_sweep(gain_table)
    out.figures(figures)
    return (
        f"swept {total} members ({', '.join(f'{p}: {n}' for p, n in sizes.items())}) in one "
        f"compiled call, {wall:.0f} s; wrote {', '.join(sorted(figures))} and sweep.json/npz "
        f"to {out.directory}"
    )


def reproduce(args: Namespace, out: Output) -> str:
    from tqdm import tqdm

    from .. import plot
    from ..studies import paper

    config_ = config(args)
    paper.check_config(
        config_, SENSOR_LAYOUTS.values(), POLICIES, noisy=args.noise, runs=config_.runs
    )

    def progress(items, desc):
        return tqdm(items, desc=desc, unit="run", disable=args.no_progress, file=sys.stderr)

    start = time.perf_counter()
    results = paper.run_study(config_, progress=lambda it: progress(it, "section-4 runs"))
    quadrature = paper.quadrature_study(
        config_, progress=lambda it: progress(it, "quadrature study")
    )
    velocity_map = paper.case2_velocity_map(config_)
    sensitivity = paper.sensitivity_study(
        config_, progress=lambda it: progress(it, "sensitivity study")
    )
    extra = paper.summarise_diagnostics(quadrature, velocity_map, sensitivity)
    summary = paper.summarise(config_, results, extra)

    one = results["one sensor"]["fixed"]["scenario"]
    figures = {
        "fig2_1.png": plot.figure_2_1(one.sensors, 0.5 * config_.length, config_.length),
        "fig4_1.png": plot.figure_4_1(one),
        "fig4_2.png": plot.figure_4_2(results),
        "fig4_3.png": plot.figure_4_3(results, config_.profile_times),
        "fig4_4.png": plot.figure_4_4(results),
        "fig4_5.png": plot.figure_4_5(results),
        "fig_case2_direction.png": plot.figure_case2_direction(velocity_map, one),
        "fig_quadrature.png": plot.figure_quadrature(quadrature, velocity_map),
        **{
            f"fig_space_time_{layout.replace(' ', '_')}.png": plot.figure_space_time(
                by_policy, layout
            )
            for layout, by_policy in results.items()
        },
    }
    written = len(figures)
    out.figures(figures)  # before the noisy study: an interrupted one keeps them
    if args.noise:
        noisy = paper.run_noisy_study(
            config_, progress=lambda it: progress(it, "noisy study"), parts=out.parts
        )
        summary["noisy"] = {
            "runs": config_.runs,
            "seed": config_.seed,
            "layouts": paper.summarise_noisy(noisy),
        }
        noisy_figures = {
            "fig4_2_noisy.png": plot.figure_noisy_error_norms(noisy),
            "fig4_4_noisy.png": plot.figure_noisy_paths(
                noisy, ["case1"], "Noisy Figure 4.4: Case 1 sensor paths"
            ),
            "fig4_5_noisy.png": plot.figure_noisy_paths(
                noisy, ["case2", "case2-reversed"], "Noisy Figure 4.5: Case 2 sensor paths"
            ),
        }
        written += len(noisy_figures)
        out.figures(noisy_figures)
    summary["wall_time_s"] = time.perf_counter() - start
    summary["versions"] = _versions()
    out.json("summary.json", summary)
    wall = summary["wall_time_s"]
    return f"wrote {written} figures and summary.json to {out.directory} in {wall:.0f} s"


def comparison_figures(summary: dict) -> dict:
    """`{file name: figure}` of `jaxsense compare` from its summary (comparison.json's
    content: the command draws them from it, and so can a script redrawing them)."""
    import matplotlib.pyplot as plt

    from .. import plot

    if "gains" in summary:  # `compare --gain`: the filters' comparison
        return {"comparison_filters.png": plot.figure_filter_comparison(summary)}
    figures = {}
    for setting in summary["settings"]:
        name = setting.replace("-", "_")
        figures[f"comparison_{name}.png"] = plot.figure_comparison(summary, setting)
    ratios, ax = plt.subplots(figsize=(10, 5))
    plot.plot_comparison_ratios(summary, ax=ax)
    ratios.tight_layout()
    figures["comparison_ratios.png"] = ratios
    figures["comparison_designs.png"] = plot.figure_design_histories(summary)
    if summary.get("speed_sweep"):
        figures["comparison_speeds.png"] = plot.figure_speed_sweep(
            summary["speed_sweep"], summary["labels"]
        )
    return figures


def compare(args: Namespace, out: Output) -> str:
    if args.gain != "adjoint":
        return compare_filters(args, out)
    from ..studies import comparison, paper

    config_ = config(args)
    layouts = {name: SENSOR_LAYOUTS[name] for name in args.layout}
    paper.check_config(
        config_, layouts.values(), GUIDANCE_POLICIES, noisy=not args.no_noise, runs=config_.runs
    )
    comparison.check_laws(
        config_, layouts.values(), noisy=not args.no_noise, speeds=args.max_speeds or ()
    )
    settings = DesignSettings(
        placement_iterations=args.placement_iterations, path_iterations=args.path_iterations
    )

    progress = bars(args)
    start = time.perf_counter()
    results = comparison.run_comparison(
        config_, settings, layouts=layouts, noisy=not args.no_noise, progress=progress,
        parts=out.parts,
    )  # fmt: skip
    summary = comparison.summarise_comparison(config_, results)
    summary["design_settings"] = dataclasses.asdict(settings)
    if args.max_speeds:
        placements = {
            layout: entry["designs"]["placement"]["positions"]
            for layout, entry in results["noise-free"].items()
        }  # the comparison's noise-free placement: it does not depend on v_max
        summary["speed_sweep"] = comparison.speed_sweep(
            config_, settings, layouts=layouts, speeds=args.max_speeds, placements=placements,
            progress=progress,
        )  # fmt: skip
    figures = comparison_figures(summary)
    out.figures(figures)
    summary["wall_time_s"] = time.perf_counter() - start
    summary["versions"] = _versions()
    out.json("comparison.json", summary)
    table = comparison.comparison_table(summary)
    if args.max_speeds:
        table += "\n" + comparison.speed_sweep_table(summary["speed_sweep"])
    out.text("comparison.md", table)
    return (
        f"{table}\nwrote comparison.json, comparison.md and {len(figures)} figures to "
        f"{out.directory} in {summary['wall_time_s']:.0f} s"
    )


def compare_filters(args: Namespace, out: Output) -> str:
    from ..studies import filter_comparison, paper

    gain_ = gain(args)
    config_ = config(args)
    layouts = {name: SENSOR_LAYOUTS[name] for name in args.layout}
    paper.check_config(config_, list(layouts.values()), ("fixed", "case2"), noisy=True)
    settings = filter_comparison.FilterComparisonSettings(
        prior_variance=args.prior_variance,
        prior_length_scale=args.prior_length_scale,
        train_runs=args.train_runs,
        test_runs=config_.runs,
    )
    if args.max_speeds:
        settings = dataclasses.replace(settings, speeds=tuple(args.max_speeds))
    for positions in layouts.values():  # every check before any compute
        base = filter_comparison.honest_scenario(positions, config_)
        filter_comparison.check(base, gain_, settings, config_)
    design = DesignSettings(
        placement_iterations=args.placement_iterations, path_iterations=args.path_iterations
    )

    start = time.perf_counter()
    result = filter_comparison.run_filter_comparison(
        config_, gain_, settings, design, layouts=layouts, progress=bars(args), parts=out.parts
    )
    summary = filter_comparison.summarise_filter_comparison(config_, result)
    summary["settings"] = dataclasses.asdict(settings)
    summary["design_settings"] = dataclasses.asdict(design)
    out.figures(comparison_figures(summary))
    summary["wall_time_s"] = time.perf_counter() - start
    summary["versions"] = _versions()
    table = filter_comparison.filter_comparison_table(summary)
    out.json("comparison.json", summary)
    out.text("comparison.md", table)
    return (
        f"{table}\nwrote {', '.join(FILTER_COMPARISON_FILES)} to {out.directory} in "
        f"{summary['wall_time_s']:.0f} s"
    )


# --- what each writes ---------------------------------------------------------------------


def reproduction_files(args: Namespace) -> list[str]:
    return list(REPRODUCTION_FILES + (NOISY_FILES if args.noise else ()))


def comparison_files(args: Namespace) -> list[str]:
    if args.gain != "adjoint":
        return list(FILTER_COMPARISON_FILES)
    names = [n for n in COMPARISON_FILES if not (args.no_noise and n == "comparison_noisy.png")]
    return names + (["comparison_speeds.png"] if args.max_speeds else [])


def check_estimate(args: Namespace) -> None:
    """Read and check `--data` before JAX is imported (one line naming the row and the
    problem); the checked data rides on `args` to `estimate`."""
    from ..data import check_sampled_gain, read_data

    if args.data is None:
        raise ValueError("--data is required: the recorded data, a .csv or .npz file of the "
                         "format of docs/guide/data.md")  # fmt: skip
    check_gain_scale(args)
    args.sensor_data = read_data(args.data)
    check_sampled_gain(args.sensor_data, args.gain, args.gain_scale)
    args.initial_estimate_values = _initial_estimate(args.initial_estimate)
    if args.sensor_data.space == "plane" and args.initial_estimate != "zero":
        raise ValueError(
            f"--initial-estimate {args.initial_estimate} is invalid for plane data: the "
            "plane's estimate starts at zero on its block of modes (a line option)"
        )


def _initial_estimate(text: str):
    """`--initial-estimate`: a name of `INITIAL_ESTIMATES`, or the values of a `.npy` file
    (a 1-D array of at least two finite values), read and checked before any compute."""
    import numpy as np

    if text in INITIAL_ESTIMATES:
        return text
    allowed = f"{' or '.join(INITIAL_ESTIMATES)} or a .npy file of values"
    path = Path(text)
    if path.suffix != ".npy":
        raise ValueError(f"--initial-estimate {text} is invalid: give {allowed}")
    try:
        values = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as error:
        raise ValueError(f"--initial-estimate {text}: cannot read it ({error})") from None
    if values.ndim != 1 or values.shape[0] < 2 or values.dtype.kind not in "biuf":
        raise ValueError(
            f"--initial-estimate {text}: an array of shape {values.shape} and dtype "
            f"{values.dtype} is invalid: need a 1-D array of at least two numbers (the "
            "field's values at equally spaced points, ends included)"
        )
    if not np.all(np.isfinite(values)):
        raise ValueError(f"--initial-estimate {text}: every value must be finite")
    return values.astype(float)


def _data_process(args: Namespace, length: float):
    """The `Process` of the model options: `--initial-estimate`, and each coefficient a
    constant or, with `--NAME-knots K`, a flat `PiecewiseLinear` on K knots to learn."""
    import numpy as np

    from .._problem import PiecewiseLinear, Process, paper_initial_condition, zero_field

    coefficients = {}
    for name in ("diffusion", "advection", "decay"):
        value, knots = getattr(args, name), getattr(args, f"{name}_knots", 0)
        coefficients[name] = PiecewiseLinear(np.full(knots, value), length) if knots else value
    chosen = args.initial_estimate_values
    if isinstance(chosen, str):
        initial = {"zero": zero_field, "paper": paper_initial_condition}[chosen]
    else:
        initial = PiecewiseLinear(chosen, length)
    return Process(**coefficients, initial_estimate=initial)


def estimate_files(args: Namespace) -> list[str]:
    """What `jaxsense estimate` writes: in the plane also the animation."""
    plane = getattr(args, "sensor_data", None) is not None and args.sensor_data.space == "plane"
    return list(PLANE_ESTIMATE_FILES if plane else ESTIMATE_FILES)


def _plane_data_scenario(args: Namespace, data):
    """The plane scenario of the model options on the data's square and radial shape: the
    filter's block `--modes`, the prior `--prior-variance` on the modes, whose length scale
    (`--prior-length-scale`) is the process noise's too (the plane's one spectrum)."""
    from .. import plane
    from .._observers import AveragedOutputs
    from .._problem import Scenario

    nx, ny = (args.grid * 2)[:2]
    grid = plane.Grid(nx, ny, data.length, data.length)
    shape = plane.RadialSmoothedBox(data.half_width, data.flat_fraction)
    return Scenario(
        plane.Sensors(data.positions[0], shape),
        process=plane.PlaneProcess(args.diffusion, args.decay, plane.ConstantWind(*args.wind)),
        # (rounded: the duration of the samples, without the grid's last-bit noise)
        mesh=grid, t_final=round(float(data.times[-1] - data.times[0]), 12),
        solver=plane.SolverSettings(modes=tuple(args.modes)),
        noise=plane.PlaneNoise(args.process_noise, args.measurement_noise,
                               args.prior_length_scale),
        observer=AveragedOutputs(gain(args), args.prior_variance),
        # the recorded vehicles are where they were: no separation rule to impose
        motion=plane.Vehicles(min_separation=0.0),
    )  # fmt: skip


def _data_scenario(args: Namespace, data):
    """The scenario of the model options on the data's domain and sensor shape (line or
    plane, as the data's header says)."""
    import jax.numpy as jnp

    if data.space == "plane":
        return _plane_data_scenario(args, data)

    from .._fem import Mesh
    from .._observers import AveragedOutputs
    from .._problem import Noise, Scenario, Sensors
    from .._sensors import SmoothedBox

    mesh = Mesh(args.elements, data.length)
    shape = SmoothedBox(data.half_width, data.flat_fraction)
    first = jnp.asarray(data.positions[0], float)
    return Scenario(
        Sensors(first, shape),
        process=_data_process(args, data.length),
        mesh=mesh,
        noise=Noise(args.process_noise, args.measurement_noise),
        observer=AveragedOutputs(gain(args), prior(args, mesh)),
    )


def estimate(args: Namespace, out: Output) -> str:
    """`jaxsense estimate`: the field from `--data` by the observer of `--gain`, written as
    estimate.npz (field, innovations, bounds), estimate.json (summary) and estimate.png."""
    import numpy as np

    from .._estimate import estimate as run_estimate
    from ..plot import figure_estimate

    data = args.sensor_data
    scenario = _data_scenario(args, data)
    mesh = scenario.mesh
    with ticking(args, "estimate"):
        start = time.perf_counter()
        run = run_estimate(scenario, data)
        run.estimates.block_until_ready()
        wall = time.perf_counter() - start
    if not bool(run.succeeded):
        raise RuntimeError("the filter produced a non-finite value (result code "
                           f"{int(run.result)}); nothing was written")  # fmt: skip
    if data.space == "plane":
        return _estimate_plane(args, out, data, scenario, run, wall)
    nodes = np.asarray(mesh.nodes())
    points = np.concatenate([[0.0], nodes, [data.length]])
    estimates = np.asarray(run.estimates)
    field = np.pad(estimates, ((0, 0), (1, 1)))  # Dirichlet: zero at both ends
    z = np.asarray(run.standardized_innovations)[data.observed]
    bounds = np.asarray(run.error_bounds)
    out.npz("estimate.npz", {
        "times": np.asarray(run.times), "points": points, "estimate": field,
        "error_bound": bounds, "innovations": np.asarray(run.innovations),
        "innovation_variances": np.asarray(run.innovation_variances),
        "observed": data.observed, "sensor_positions": data.positions,
        "sensors": np.asarray(data.sensors), "log_likelihood": float(run.log_likelihood),
    })  # fmt: skip
    out.json("estimate.json", {
        "data": str(args.data), "rows": data.num_rows, "sensors": list(data.sensors),
        "sampling_step": data.step, "t0": float(data.times[0]), "t1": float(data.times[-1]),
        "config": {
            "gain": args.gain, "gain_scale": args.gain_scale,
            "prior_variance": args.prior_variance,
            "prior_length_scale": args.prior_length_scale, "elements": args.elements,
            "diffusion": args.diffusion, "advection": args.advection, "decay": args.decay,
            "process_noise": args.process_noise, "measurement_noise": args.measurement_noise,
            "half_width": data.half_width, "length": data.length,
            "initial_estimate": args.initial_estimate,
        },
        "log_likelihood": float(run.log_likelihood),
        "standardized_innovations": {"mean": float(z.mean()), "variance": float(z.var())},
        "final_error_bound": float(bounds[-1]), "wall_time_s": wall, "versions": _versions(),
    })  # fmt: skip
    label = {"adjoint": "C*", "scaled": f"{args.gain_scale:g} C*", "kalman": "Kalman"}
    title = f"Estimate from {args.data.name} ({label[args.gain]} gain, sampled-data filter)"
    out.figures({"estimate.png": figure_estimate(
        run.times, points, field, bounds, data.positions, title=title)})  # fmt: skip
    return (
        f"estimated the field from {data.num_rows} rows of {args.data} ({args.gain} gain): "
        f"log-likelihood {float(run.log_likelihood):.6g}, final error bound "
        f"{bounds[-1]:.3g}; wrote {', '.join(str(out.directory / n) for n in ESTIMATE_FILES)}"
    )


def _estimate_plane(args: Namespace, out: Output, data, scenario, run, wall: float) -> str:
    """`jaxsense estimate` in the plane: estimate.npz, estimate.json, estimate.png (the
    estimate at five samples and the bound) and estimate.gif (every sample)."""
    import sys

    import numpy as np
    from tqdm import tqdm

    from .. import plot
    from .._io import save_animation

    grid = scenario.mesh
    xs = np.linspace(0.0, grid.lx, grid.nx + 1)
    ys = np.linspace(0.0, grid.ly, grid.ny + 1)
    estimates = np.asarray(run.estimates)
    field = np.pad(estimates, ((0, 0), (1, 1), (1, 1)))  # Dirichlet: zero on the boundary
    z = np.asarray(run.standardized_innovations)[data.observed]
    bounds = np.asarray(run.error_bounds)
    modes = [min(k, n - 1) for k, n in zip(args.modes, (grid.nx, grid.ny), strict=True)]
    out.npz("estimate.npz", {
        "times": np.asarray(run.times), "x": xs, "y": ys, "estimate": field,
        "error_bound": bounds, "innovations": np.asarray(run.innovations),
        "innovation_variances": np.asarray(run.innovation_variances),
        "observed": data.observed, "sensor_positions": data.positions,
        "sensors": np.asarray(data.sensors), "log_likelihood": float(run.log_likelihood),
        "modes": np.asarray(modes),
    })  # fmt: skip
    out.json("estimate.json", {
        "data": str(args.data), "space": "plane", "rows": data.num_rows,
        "sensors": list(data.sensors), "sampling_step": data.step,
        "t0": float(data.times[0]), "t1": float(data.times[-1]),
        "config": {
            "gain": args.gain, "gain_scale": args.gain_scale,
            "prior_variance": args.prior_variance,
            "prior_length_scale": args.prior_length_scale, "grid": [grid.nx, grid.ny],
            "modes": modes, "diffusion": args.diffusion, "wind": list(args.wind),
            "decay": args.decay, "process_noise": args.process_noise,
            "measurement_noise": args.measurement_noise, "half_width": data.half_width,
            "length": data.length,
        },
        "log_likelihood": float(run.log_likelihood),
        "standardized_innovations": {"mean": float(z.mean()), "variance": float(z.var())},
        "final_error_bound": float(bounds[-1]), "wall_time_s": wall, "versions": _versions(),
    })  # fmt: skip
    label = {"adjoint": "C*", "scaled": f"{args.gain_scale:g} C*", "kalman": "Kalman"}
    title = (f"Estimate from {args.data.name} ({label[args.gain]} gain on the "
             f"{modes[0]} x {modes[1]} lowest modes, sampled-data filter)")  # fmt: skip
    extent, radius = (grid.lx, grid.ly), data.half_width
    indices = np.linspace(0, len(run.times) - 1, 5).round().astype(int).tolist()
    times = np.asarray(run.times)
    figure = plot.figure_plane_estimate(
        times, estimates, bounds, data.positions, extent, radius, indices, title=title
    )
    out.figures({"estimate.png": figure})
    animation = plot.animate_plane_estimate(
        times, estimates, data.positions, extent, radius, title=title
    )
    with tqdm(desc="rendering estimate.gif", total=len(times), unit="frame",
              disable=args.no_progress, file=sys.stderr) as bar:  # fmt: skip
        save_animation(out.directory / "estimate.gif", animation, 10,
                       progress=lambda frame, frames: bar.update(1))  # fmt: skip
    return (
        f"estimated the field from {data.num_rows} rows of {args.data} ({args.gain} gain, "
        f"{modes[0]} x {modes[1]} modes): log-likelihood {float(run.log_likelihood):.6g}, "
        f"final error bound {bounds[-1]:.3g}; wrote "
        f"{', '.join(str(out.directory / n) for n in PLANE_ESTIMATE_FILES)}"
    )


def check_identify(args: Namespace) -> None:
    """Read and check `--data` and the names of `--parameters` before any compute."""
    from .._identify import check_parameters

    args.gain, args.gain_scale = "kalman", 1.0  # the likelihood is the Kalman filter's
    names = [name.strip() for name in str(args.parameters).split(",") if name.strip()]
    try:
        args.parameter_names = check_parameters(names)
    except ValueError as error:
        raise ValueError(f"--parameters: {error}") from None
    for name in ("diffusion", "advection", "decay"):
        knots = getattr(args, f"{name}_knots")
        if knots == 1:
            raise ValueError(f"--{name}-knots 1 is invalid: a profile needs K >= 2 knots "
                             "(0: a constant)")  # fmt: skip
        if knots and name not in args.parameter_names:
            raise ValueError(
                f"--{name}-knots {knots} is invalid without {name} in --parameters: the "
                "profile's knot values are what is learnt"
            )
    check_estimate(args)
    if args.sensor_data.space == "plane":
        from ..plane._sampled import check_identify_names

        for name in ("diffusion", "advection", "decay"):
            if getattr(args, f"{name}_knots"):
                raise ValueError(f"--{name}-knots is invalid for plane data: profiles are "
                                 "learnt on the line only")  # fmt: skip

        try:
            check_identify_names(args.parameter_names)
        except ValueError as error:
            raise ValueError(f"--parameters: {error}") from None
    chosen = [name.strip() for name in args.profile_likelihood.split(",") if name.strip()]
    for name in chosen:
        if name != "all" and name.split("[")[0] not in args.parameter_names:
            raise ValueError(
                f"--profile-likelihood {name} is invalid: name a parameter of --parameters "
                f"({', '.join(args.parameter_names)}), one of a profile's knots NAME[i], or all"
            )
    args.profile_likelihood_names = True if "all" in chosen else tuple(chosen)
    if any(name.startswith("prior_") for name in names) and args.prior_variance == 0:
        raise ValueError("--prior-variance=0 is invalid with a prior parameter to learn: "
                         "give its starting value > 0")  # fmt: skip


def identify(args: Namespace, out: Output) -> str:
    """`jaxsense identify`: the maximum-likelihood parameters of `--data`, written as
    identify.json."""
    from .._identify import identify as run_identify

    data = args.sensor_data
    scenario = _data_scenario(args, data)
    start = {"prior_variance": args.prior_variance,
             "prior_length_scale": args.prior_length_scale}  # fmt: skip
    with ticking(args, "identify"):
        begin = time.perf_counter()
        fit = run_identify(scenario, data, args.parameter_names, start=start,
                           profile_likelihood=args.profile_likelihood_names)  # fmt: skip
        wall = time.perf_counter() - begin
    out.json("identify.json", {
        "data": str(args.data), "rows": data.num_rows, "sensors": list(data.sensors),
        "sampling_step": data.step, **fit.to_json(),
        "config": {
            "parameters": list(args.parameter_names), "gain": "kalman",
            "prior_variance": args.prior_variance,
            "prior_length_scale": args.prior_length_scale, "elements": args.elements,
            "diffusion": args.diffusion, "advection": args.advection, "decay": args.decay,
            "process_noise": args.process_noise, "measurement_noise": args.measurement_noise,
            "half_width": data.half_width, "length": data.length,
            "initial_estimate": args.initial_estimate,
            **{f"{name}_knots": getattr(args, f"{name}_knots")
               for name in ("diffusion", "advection", "decay")},
            "profile_likelihood": args.profile_likelihood,
            **({"space": "plane", "grid": [scenario.mesh.nx, scenario.mesh.ny],
                "modes": list(args.modes), "wind": list(args.wind)}
               if data.space == "plane" else {}),
        },
        "wall_time_s": wall, "versions": _versions(),
    })  # fmt: skip
    def interval(j):  # the profile-likelihood interval, where it was computed
        low = fit.profile_likelihood_lower
        if low is None or math.isnan(float(low[j])):  # NaN: not profiled
            return ""
        return (f" (95 % profile likelihood [{float(low[j]):.4g}, "
                f"{float(fit.profile_likelihood_upper[j]):.4g}])")  # fmt: skip

    summary = ", ".join(
        f"{name} {float(fit.estimates[j]):.4g} +- {float(fit.standard_errors[j]):.2g}"
        + interval(j)
        + ("" if bool(fit.identifiable[j]) else " (not identifiable from these data)")
        for j, name in enumerate(fit.names)
    )
    state = "converged" if bool(fit.converged) else "NOT converged"
    return (
        f"identified from {data.num_rows} rows of {args.data} ({state}, log-likelihood "
        f"{float(fit.log_likelihood):.6g}): {summary}; wrote {out.directory / 'identify.json'}"
    )
