"""The fair comparison: the paper's laws against gradient-based guidance.

Every policy has the same sensors (count, initial positions, shapes) and every moving
policy the same speed limit `v_max` (`StudyConfig.max_speed`):

- fixed sensors at the initial positions, and at the optimal placement;
- Case 1 with the period `dxi / v_max`, so that no jump (at most `dxi`) is longer than
  `v_max` times the period it is held for (the jump itself stays instantaneous, as in
  the paper: an advantage to Case 1), and the window-limited Case 1: the period
  `WINDOW_PERIOD` (shorter) and no jump longer than `v_max * WINDOW_PERIOD`;
- Case 2 as printed and reversed, the velocity saturated at `+-v_max`, and the reversed
  law with its gain tuned (over `TUNED_GAINS`, noise-free) under that saturation;
- the optimal open-loop path (from the initial positions, and from the optimal placement)
  and the receding-horizon law, `|v| <= v_max` by construction.

The designs (placement, open-loop path) and the receding-horizon predictions use the
reduced model of `StudyConfig.model_elements`, solved by the library's fixed-step engine
(`design_model`); every policy is evaluated on the full mesh, with `StudyConfig.solver`.
Noise-free, the designs minimise the realised `∫ ||e||^2 dt` from the paper's known initial
condition; with noise, the expected `∫ tr(M P) dt`. Noisy runs share their seeds across
policies, so paired differences are reported.

`speed_sweep` repeats the speed-limited policies, noise-free, at other speed limits.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Iterable
from concurrent.futures import Future
from pathlib import Path

import equinox as eqx
import numpy as np

from .._ahead import CompileAhead
from .._checks import check_speeds
from .._defaults import DesignSettings
from .._guidance import AbstractGuidance, FixedGuidance, LyapunovGuidance, SwitchingGuidance
from .._problem import Scenario, SolverSettings
from .._receding import plan
from .._sensors import admissible_bounds
from .._simulate import expected_error, simulate
from ..design import optimal_path, optimal_placement
from ..montecarlo import run_ensemble, statistics
from ..report import MeanEstimate, paired_difference, plus_minus
from .paper import (
    POLICIES,
    SENSOR_LAYOUTS,
    StudyConfig,
    check_success,
    make_policy,
    make_scenario,
)

# The window-limited Case 1 jumps every WINDOW_PERIOD by at most v_max * WINDOW_PERIOD. The
# period is shorter than Case 1's dxi / v_max: at it the unlimited law (jumps across the
# support, as at v_max >= dxi / WINDOW_PERIOD = 1) beats every policy limited to 0.2.
WINDOW_PERIOD = 0.1
COMPARED = (
    "fixed",
    "fixed-optimal",
    "case1",
    "case1-window",
    "case2",
    "case2-reversed",
    "case2-reversed-tuned",
    "open-loop",
    "open-loop-placed",
    "rhc",
)
LABELS = {
    "fixed": "fixed, initial positions",
    "fixed-optimal": "fixed, optimal placement",
    "case1": "Case 1 (3.5), period dxi/v_max",
    "case1-window": f"Case 1, period {WINDOW_PERIOD:g}, jumps <= v_max * {WINDOW_PERIOD:g}",
    "case2": "Case 2 (3.16) as printed, |v| <= v_max",
    "case2-reversed": "Case 2 reversed, |v| <= v_max",
    "case2-reversed-tuned": "Case 2 reversed, gain tuned, |v| <= v_max",
    "open-loop": "optimal open-loop path",
    "open-loop-placed": "optimal open-loop path from the optimal placement",
    "rhc": "receding-horizon gradient guidance",
}
# "The best of the paper's policies" is the best of these: the paper's laws and their
# variants under the speed limit (the window-limited Case 1, the reversed Case 2 with its
# gain tuned).
PAPER = (*POLICIES, "case1-window", "case2-reversed-tuned")
TUNED_GAINS = (1.0, 3.0, 10.0, 30.0, 100.0)
PREDICTABLE = (
    "fixed",
    "fixed-optimal",
    "open-loop",
    "open-loop-placed",
    "rhc",
)  # motion ignores measurements


def tune_reversed_case2(positions: Iterable[float], config: StudyConfig) -> dict[float, float]:
    """Noise-free `∫ ||e||^2 dt` of the reversed Case 2 law saturated at `v_max`, for
    every gain of `TUNED_GAINS` (on the full mesh).

    Under a speed limit a larger gain brings the law closer to "full speed along the
    gradient"; the best gain is the fair representative of the paper's idea.
    """
    base = make_scenario(list(positions), "fixed", config)
    values = {}
    for gain in TUNED_GAINS:
        law = LyapunovGuidance(gain, reverse=True, max_speed=config.max_speed)
        trajectory = simulate(_with_policy(base, law), throw=False)
        check_success(trajectory, f"reversed Case 2 with gain {gain:g}")
        values[gain] = float(trajectory.integrated_squared_error)
    return values


def paper_laws(config: StudyConfig, tuned_gain: float) -> dict[str, AbstractGuidance]:
    """The paper's policies under the speed limit (see the module docstring)."""
    return {
        "fixed": FixedGuidance(),
        "case1": SwitchingGuidance(config.half_width / config.max_speed, config.search_points),
        "case1-window": SwitchingGuidance(
            WINDOW_PERIOD, config.search_points, max_speed=config.max_speed
        ),
        "case2": LyapunovGuidance(config.gamma, max_speed=config.max_speed),
        "case2-reversed": LyapunovGuidance(config.gamma, reverse=True, max_speed=config.max_speed),
        "case2-reversed-tuned": LyapunovGuidance(
            tuned_gain, reverse=True, max_speed=config.max_speed
        ),
    }


def knot_velocities_of(trajectory, knot_times: np.ndarray) -> np.ndarray:
    """A finished run's sensor velocities at the knot times, `(m, knots)`."""
    times = np.asarray(trajectory.times)
    velocity = np.gradient(np.asarray(trajectory.sensor_positions), times, axis=0)
    return np.stack([np.interp(knot_times, times, v) for v in velocity.T])


def placement_starts(positions: Iterable[float], config: StudyConfig) -> np.ndarray:
    """Three starts: the initial layout, evenly spread sensors, and that spread shifted left
    (`design.placement_starts`' rows, a repeated one kept: the compiled-ahead programs
    and the documented histories have three)."""
    positions = np.asarray(list(positions), float)
    m = positions.size
    lower, upper = (float(b) for b in admissible_bounds(config.length, config.half_width))
    spread = lower + (upper - lower) * (np.arange(m) + 1) / (m + 1)
    shifted = lower + 0.6 * (spread - lower)
    return np.stack([positions, spread, shifted])


def design_model(scenario: Scenario) -> Scenario:
    """`scenario` as the designs and the receding-horizon planner solve it: with the
    library's fixed-step engine (`SolverSettings()`: ETDRK4 at dt 0.025, the covariance in
    the diffusion modes), whatever solver the policies are evaluated with.

    The engine is the cheapest at every accuracy below 1e-5 (benchmarks/README.md,
    "Work-precision"); an optimiser's objective needs no more, and the path designs'
    covariance solves are several times cheaper this way than on the paper's Tsit5 settings
    (`jaxsense compare`'s progress bars, benchmarks/results/compare_wall_time.json).
    """
    return eqx.tree_at(lambda s: s.solver, scenario, SolverSettings())


def _with_policy(scenario: Scenario, policy: AbstractGuidance) -> Scenario:
    # Built again, not `eqx.tree_at`: the scenario's own checks (a noisy Case 1's sample
    # window within its period) see the new policy.
    values = {name: getattr(scenario, name) for name in scenario.__dataclass_fields__}
    return Scenario(**{**values, "policy": policy})


def check_laws(
    config: StudyConfig,
    layouts: Iterable[Iterable[float]],
    *,
    noisy: bool,
    speeds: Iterable[float] = (),
) -> None:
    """Build every law of the comparison (`paper_laws`, at `config.max_speed` and, noise-free,
    at every speed of `speeds`) on every layout, so that a value the scenario refuses is
    reported before any compute."""
    limits = [(config, noisy)] + [
        (dataclasses.replace(config, max_speed=float(v)), False) for v in speeds
    ]
    for positions in layouts:
        for limited, with_noise in limits:
            base = make_scenario(list(positions), "fixed", limited, noisy=with_noise)
            for law in paper_laws(limited, TUNED_GAINS[0]).values():
                _with_policy(base, law).check_memory()


def paper_scenarios(
    positions: Iterable[float], config: StudyConfig, tuning: dict[float, float], *, noisy: bool
) -> dict[str, Scenario]:
    """The scenarios of the paper's laws under the speed limit (`paper_laws`, the reversed
    Case 2 tuned by `tuning`): they need no design."""
    base = make_scenario(list(positions), "fixed", config, noisy=noisy)
    laws = paper_laws(config, min(tuning, key=tuning.get))
    return {name: _with_policy(base, law) for name, law in laws.items()}


def design_scenarios(
    positions: Iterable[float],
    config: StudyConfig,
    settings: DesignSettings = DesignSettings(),
    *,
    noisy: bool,
    tuning: dict[float, float],
    progress: Callable[[Iterable, str], Iterable] = lambda it, desc: it,
    compiling: dict[str, Future | None] | None = None,
) -> tuple[dict[str, Scenario], dict]:
    """One scenario per compared policy (designs solved here) and the design records.

    `tuning` is `tune_reversed_case2`'s table; its best gain is used in both settings.
    `compiling`: futures of `design_programs`' programs being compiled ahead (claimed
    before each is run, `CompileAhead.claim`).
    """
    positions = list(positions)
    compiling = compiling or {}
    # The programs' own arguments are the calls' arguments: what is compiled ahead is what runs.
    programs = design_programs(positions, config, settings, noisy=noisy, tuning=tuning)
    base = make_scenario(positions, "fixed", config, noisy=noisy)
    _, (designed, starts), placement_keywords = programs["placement"]
    _, _, path_keywords = programs["path"]
    tuned_gain = min(tuning, key=tuning.get)
    scenarios = paper_scenarios(positions, config, tuning, noisy=noisy)
    objective = placement_keywords["objective"]
    CompileAhead.claim(compiling.get("placement"))
    placement = optimal_placement(
        designed,
        starts,
        **placement_keywords,
        iterations=settings.placement_iterations,
        learning_rate=settings.placement_learning_rate,
        method=settings.placement_method,
        tolerance=settings.placement_tolerance,
        progress=lambda it: progress(it, "placement"),
    )
    scenarios["fixed-optimal"] = eqx.tree_at(
        lambda s: s.sensors.positions, base, placement.positions
    )

    def best_path(start: Scenario, desc: str, initial_velocities=None):
        return optimal_path(
            start,
            **path_keywords,
            iterations=settings.path_iterations,
            tolerance=settings.path_tolerance,
            learning_rate=settings.path_learning_rate,
            initial_velocities=initial_velocities,
            progress=lambda it: progress(it, desc),
        )

    # The path objective is not convex: two starts, at rest and along the tuned Case 2
    # path (its noise-free run on the design model), and the better result is kept.
    knot_times = np.linspace(0.0, config.t_final, settings.path_knots)
    CompileAhead.claim(compiling.get("tuned Case 2 path"))
    case2_run = simulate(*programs["tuned Case 2 path"][1])
    check_success(case2_run, "the tuned Case 2 path on the design model")
    CompileAhead.claim(compiling.get("path"))
    starts = {"rest": None, "tuned Case 2 path": knot_velocities_of(case2_run, knot_times)}
    paths = {
        name: best_path(designed, f"open-loop path from {name}", v) for name, v in starts.items()
    }
    chosen = min(paths, key=lambda name: float(paths[name].objective))
    path = paths[chosen]
    scenarios["open-loop"] = _with_policy(base, path.policy)
    # Does motion still help once the sensors are placed optimally? The same design,
    # started from the optimal placement (so it starts no worse than that placement).
    placed_path = best_path(
        design_model(scenarios["fixed-optimal"]), "open-loop path from the placement"
    )
    scenarios["open-loop-placed"] = _with_policy(scenarios["fixed-optimal"], placed_path.policy)
    # The receding-horizon path depends on P only: plan it once, then every run follows it.
    CompileAhead.claim(compiling.get("rhc"))
    rhc_path = plan(*programs["rhc"][1])
    scenarios["rhc"] = _with_policy(base, rhc_path)
    records = {
        "objective": objective,
        "placement": {
            "starts": np.asarray(placement.starts).tolist(),
            "final_positions": np.asarray(placement.final_positions).tolist(),
            "histories": np.asarray(placement.histories).tolist(),
            "positions": np.asarray(placement.positions).tolist(),
            "converged": np.asarray(placement.converged).tolist(),
            "iterations": np.asarray(placement.iterations).tolist(),
        },
        "case2_reversed_tuning": {f"{g:g}": v for g, v in tuning.items()},
        "case2_reversed_tuned_gain": tuned_gain,
        "open_loop": {
            "histories": {name: np.asarray(p.history).tolist() for name, p in paths.items()},
            "chosen_start": chosen,
            "knot_velocities": np.asarray(path.policy.knot_velocities).tolist(),
        },
        "open_loop_placed": {
            "history": np.asarray(placed_path.history).tolist(),
            "knot_velocities": np.asarray(placed_path.policy.knot_velocities).tolist(),
        },
        "rhc": {"knot_velocities": np.asarray(rhc_path.knot_velocities).tolist()},
    }
    return {name: scenarios[name] for name in COMPARED}, records


def design_programs(
    positions: Iterable[float],
    config: StudyConfig,
    settings: DesignSettings = DesignSettings(),
    *,
    noisy: bool,
    tuning: dict[float, float],
) -> dict[str, tuple[Callable, tuple, dict]]:
    """The programs `design_scenarios` runs, as `(lower, args, keywords)` in the order it
    runs them (see `CompileAhead`): the placement's objective, the tuned Case 2 path on
    the design model (a start of the path design), the path's objective, the
    receding-horizon plan."""
    positions = list(positions)
    designed = design_model(make_scenario(positions, "fixed", config, noisy=noisy))
    law = paper_laws(config, min(tuning, key=tuning.get))["case2-reversed-tuned"]
    model = designed.with_elements(config.model_elements)
    if model.noise is not None:  # the Case 2 path's start is noise-free
        model = eqx.tree_at(lambda s: s.noise, model, None)
    objective = {"objective": "expected" if noisy else "realised"}
    reduced = {**objective, "model_elements": config.model_elements}
    path = {**reduced, "max_speed": config.max_speed, "knots": settings.path_knots}
    return {
        "placement": (
            optimal_placement.lower,
            (designed, placement_starts(positions, config)),
            reduced,
        ),
        "tuned Case 2 path": (simulate.lower, (_with_policy(model, law),), {}),
        "path": (optimal_path.lower, (designed,), path),
        "rhc": (plan.lower, (_with_policy(designed, make_policy("rhc", config)),), {}),
    }


def evaluation_programs(
    scenarios: dict[str, Scenario], config: StudyConfig, *, noisy: bool
) -> dict[tuple[str, str], tuple[Callable, Scenario, dict]]:
    """What `run_comparison` runs for each compared policy, as `(lower, scenario,
    keywords)` keyed by `(policy, "run" or "expected")` (see `CompileAhead`)."""
    if noisy:
        run = (run_ensemble.lower, {"runs": config.runs, "seed": config.seed})
    else:
        run = (simulate.lower, {"throw": False})
    programs = {}
    for name, scenario in scenarios.items():
        programs[name, "run"] = (run[0], scenario, run[1])
        if name in PREDICTABLE:
            programs[name, "expected"] = (expected_error.lower, scenario, {})
    return programs


DEFAULT_CONFIG = StudyConfig()


def run_comparison(
    config: StudyConfig = DEFAULT_CONFIG,
    settings: DesignSettings = DesignSettings(),
    *,
    layouts: dict[str, tuple[float, ...]] = SENSOR_LAYOUTS,
    noisy: bool = True,
    progress: Callable[[Iterable, str], Iterable] = lambda it, desc: it,
    parts: str | os.PathLike | None = None,
    compile_ahead: bool = True,
) -> dict:
    """Design and evaluate every compared policy for every layout, noise-free and noisy.

    Returns, per setting (`"noise-free"`, `"noisy"`) and layout, the scenarios, design
    records and results: the trajectory (noise-free) or ensemble statistics (noisy),
    and for the policies that ignore the measurements the expected error `tr(M P)`.
    With `parts` (a directory) the Monte Carlo ensembles keep their finished chunks
    there and a rerun resumes them (`run_ensemble(parts=...)`); the designs are
    recomputed (deterministic, so the resumed ensembles are the same ones).

    The work is ordered so that compiling overlaps running: after the Case 2 tuning, the
    noisy ensembles of the paper's laws (they need no design: runtime-bound), then the
    designs, then the remaining evaluations. With `compile_ahead` a background thread
    compiles the programs in that order (`CompileAhead`) while the main thread runs: the
    same programs and numbers as without it, in less time.
    """
    settings_list = ["noise-free"] + (["noisy"] if noisy else [])
    cases = [(setting, layout) for setting in settings_list for layout in layouts]
    results: dict = {case: {} for case in cases}

    def evaluate(setting, layout, name, scenario, compiling):
        CompileAhead.claim(compiling.get((name, "run")))
        if setting == "noise-free":
            trajectory = simulate(scenario, throw=False)
            check_success(trajectory, f"{name}, {layout}")
            result = {"trajectory": trajectory}
        else:
            ensemble = run_ensemble(
                scenario,
                runs=config.runs,
                seed=config.seed,
                parts=None if parts is None else Path(parts) / layout / name,
            )
            result = {"statistics": statistics(ensemble)}
        if name in PREDICTABLE:
            CompileAhead.claim(compiling.get((name, "expected")))
            result["expected"] = expected_error(scenario)
            check_success(result["expected"], f"the expected error of {name}, {layout}")
        results[setting, layout][name] = result

    def submit_evaluations(case, scenarios):
        programs = evaluation_programs(scenarios, config, noisy=case[0] == "noisy")
        return {
            key: ahead.submit(lower, scenario, **keywords)
            for key, (lower, scenario, keywords) in programs.items()
        }

    with CompileAhead(compile_ahead) as ahead:
        tunings = {
            layout: tune_reversed_case2(positions, config)
            for layout, positions in progress(list(layouts.items()), "tuning Case 2")
        }
        early = {
            case: paper_scenarios(layouts[case[1]], config, tunings[case[1]], noisy=True)
            for case in cases
            if case[0] == "noisy"
        }
        early_compiling = {case: submit_evaluations(case, early[case]) for case in early}
        design_compiling = {
            case: {
                name: ahead.submit(lower, *args, **keywords)
                for name, (lower, args, keywords) in design_programs(
                    layouts[case[1]],
                    config,
                    settings,
                    noisy=case[0] == "noisy",
                    tuning=tunings[case[1]],
                ).items()
            }
            for case in cases
        }
        for (setting, layout), scenarios in early.items():
            for name in progress(list(scenarios), f"{setting}, {layout}, the paper's laws"):
                evaluate(setting, layout, name, scenarios[name], early_compiling[setting, layout])
        designs = {}
        for setting, layout in cases:
            scenarios, records = design_scenarios(
                layouts[layout],
                config,
                settings,
                noisy=setting == "noisy",
                tuning=tunings[layout],
                progress=progress,
                compiling=design_compiling[setting, layout],
            )
            rest = {n: sc for n, sc in scenarios.items() if n not in results[setting, layout]}
            designs[setting, layout] = (
                scenarios,
                records,
                rest,
                submit_evaluations((setting, layout), rest),
            )
        out: dict = {setting: {} for setting in settings_list}
        for (setting, layout), (scenarios, records, rest, compiling) in designs.items():
            for name in progress(list(rest), f"{setting}, {layout}"):
                evaluate(setting, layout, name, rest[name], compiling)
            out[setting][layout] = {
                "scenarios": scenarios,
                "designs": records,
                "results": {name: results[setting, layout][name] for name in scenarios},
            }
    return out


# The v_max sweep: 2.0 is 10x the study's limit, beyond what the optimised paths use (the
# sweep reports the largest speed of each path and plan) and, for Case 1, beyond the
# support (the window-limited law is then the unlimited one at WINDOW_PERIOD).
SPEEDS = (0.05, 0.1, 0.2, 0.4, 2.0)
SPEED_SWEPT = ("case1", "case1-window", "case2-reversed-tuned", "open-loop-placed", "rhc")


def speed_sweep(
    config: StudyConfig = DEFAULT_CONFIG,
    settings: DesignSettings = DesignSettings(),
    *,
    layouts: dict[str, tuple[float, ...]] = SENSOR_LAYOUTS,
    speeds: Iterable[float] = SPEEDS,
    placements: dict[str, Iterable[float]] | None = None,
    progress: Callable[[Iterable, str], Iterable] = lambda it, desc: it,
) -> dict:
    """The noise-free `∫ ||e||^2 dt` of the speed-limited policies (`SPEED_SWEPT`, as in
    `design_scenarios`) at every speed limit of `speeds`, and of the optimal placement.

    Per speed the reversed Case 2 is tuned again over `TUNED_GAINS`, the path from the
    optimal placement is optimised again (Adam's step on `u`, `v = v_max tanh u`, scaled
    by `config.max_speed / v_max`, so that its first step changes the velocities as much
    at every limit) and the receding horizon planned again. The placement does not depend
    on the limit: it is optimised once per layout, or taken from `placements` (e.g. the
    comparison's own). Returns JSON-ready numbers.
    """
    speeds = [float(v) for v in speeds]
    check_speeds("max_speeds", speeds)
    placements = dict(placements or {})
    out: dict = {"speeds": speeds, "window_period": WINDOW_PERIOD, "layouts": {}}
    for layout, positions in layouts.items():
        positions = list(positions)
        base = make_scenario(positions, "fixed", config)
        designed = design_model(base)  # what the placement, paths and plans solve
        if layout not in placements:
            placements[layout] = optimal_placement(
                designed,
                placement_starts(positions, config),
                objective="realised",
                iterations=settings.placement_iterations,
                learning_rate=settings.placement_learning_rate,
                method=settings.placement_method,
                tolerance=settings.placement_tolerance,
                model_elements=config.model_elements,
                progress=lambda it, desc=f"placement, {layout}": progress(it, desc),
            ).positions
        placed = eqx.tree_at(lambda s: s.sensors.positions, base, np.asarray(placements[layout]))
        designed_placed = design_model(placed)
        entry = {
            "placement": np.asarray(placements[layout]).tolist(),
            "fixed-optimal": _realised(placed, f"fixed-optimal, {layout}"),
            "speeds": {},
        }
        for v in progress(speeds, f"v_max sweep, {layout}"):
            limited = dataclasses.replace(config, max_speed=v)
            tuning = tune_reversed_case2(positions, limited)
            tuned_gain = min(tuning, key=tuning.get)
            laws = paper_laws(limited, tuned_gain)
            values = {
                name: _realised(_with_policy(base, laws[name]), f"{name}, v_max={v:g}, {layout}")
                for name in ("case1", "case1-window", "case2-reversed-tuned")
            }
            path = optimal_path(
                designed_placed,
                max_speed=v,
                knots=settings.path_knots,
                objective="realised",
                iterations=settings.path_iterations,
                tolerance=settings.path_tolerance,
                learning_rate=settings.path_learning_rate * config.max_speed / v,
                model_elements=config.model_elements,
            )
            values["open-loop-placed"] = _realised(
                _with_policy(placed, path.policy), f"path, v_max={v:g}, {layout}"
            )
            rhc = plan(_with_policy(designed, make_policy("rhc", limited)))
            values["rhc"] = _realised(_with_policy(base, rhc), f"rhc, v_max={v:g}, {layout}")
            entry["speeds"][repr(v)] = {
                "integrated_squared_error": values,
                "case2_reversed_tuned_gain": tuned_gain,
                "path_largest_speed": float(np.abs(np.asarray(path.policy.knot_velocities)).max()),
                "rhc_largest_speed": float(np.abs(np.asarray(rhc.knot_velocities)).max()),
            }
        out["layouts"][layout] = entry
    return out


def _realised(scenario: Scenario, what: str) -> float:
    trajectory = simulate(scenario, throw=False)
    check_success(trajectory, what)
    return float(trajectory.integrated_squared_error)


def speed_sweep_table(sweep: dict) -> str:
    """`speed_sweep`'s numbers as Markdown: one table per layout, a column per speed."""
    lines = []
    columns = [f"{v:g}" for v in sweep["speeds"]]
    for layout, entry in sweep["layouts"].items():
        rows = entry["speeds"]
        lines += [
            f"### v_max sweep, noise-free, {layout} (∫‖e‖²dt)",
            "",
            f"Fixed sensors at the optimal placement {entry['placement']}: "
            f"{entry['fixed-optimal']:.5f} at every v_max.",
            "",
            "| policy | " + " | ".join(f"v_max = {c}" for c in columns) + " |",
            "|---|" + "---|" * len(columns),
        ]
        for name in SPEED_SWEPT:
            cells = [
                f"{rows[repr(v)]['integrated_squared_error'][name]:.5f}" for v in sweep["speeds"]
            ]
            lines.append(f"| {LABELS[name]} | " + " | ".join(cells) + " |")
        for key, label in (
            ("case2_reversed_tuned_gain", "tuned Case 2 gain γ"),
            ("path_largest_speed", "largest speed of the path"),
            ("rhc_largest_speed", "largest speed of the receding horizon"),
        ):
            cells = [f"{rows[repr(v)][key]:.3g}" for v in sweep["speeds"]]
            lines.append(f"| *{label}* | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def summarise_comparison(config: StudyConfig, comparison: dict) -> dict:
    """JSON-ready table: every policy's time-integrated error and its ratio to the best
    of the paper's policies and their speed-limited variants (`PAPER`) in the same setting."""
    summary: dict = {"config": config.as_dict(), "labels": LABELS, "settings": {}}
    for setting, by_layout in comparison.items():
        summary["settings"][setting] = {}
        for layout, entry in by_layout.items():
            results = entry["results"]
            rows: dict = {}
            runs: dict = {}
            for name, result in results.items():
                row: dict = {"label": LABELS[name]}
                if "trajectory" in result:
                    tr = result["trajectory"]
                    row["integrated_squared_error"] = float(tr.integrated_squared_error)
                    row["t"] = np.asarray(tr.times).tolist()
                    row["error_l2"] = np.asarray(tr.error_norms).tolist()
                    row["sensor_positions"] = np.asarray(tr.sensor_positions).tolist()
                else:
                    st = result["statistics"]
                    row["t"] = np.asarray(st.times).tolist()
                    row["error_l2"] = np.asarray(st.error_mean).tolist()  # the mean
                    row["sensor_positions"] = np.asarray(st.position_mean).tolist()
                    row["integrated_squared_error"] = float(st.integrated_squared_error_mean)
                    row["standard_error"] = MeanEstimate.of(
                        st.integrated_squared_error_runs
                    ).standard_error
                    row["failures"] = st.failures
                    runs[name] = np.asarray(st.integrated_squared_error_runs)
                if "expected" in result:
                    row["expected_integrated_error"] = float(
                        result["expected"].integrated_expected_error
                    )
                rows[name] = row
            best = min(PAPER, key=lambda p: rows[p]["integrated_squared_error"])
            for name, row in rows.items():
                row["vs_best_paper_policy"] = (
                    row["integrated_squared_error"] / rows[best]["integrated_squared_error"]
                )
                if runs:
                    paired = paired_difference(runs[name], runs[best])
                    row["paired_difference_vs_best_paper_policy"] = paired.as_dict()
            summary["settings"][setting][layout] = {
                "initial_positions": list(SENSOR_LAYOUTS.get(layout, ())),
                "best_paper_policy": best,
                "policies": rows,
                "designs": entry["designs"],
                "ranking": sorted(rows, key=lambda p: rows[p]["integrated_squared_error"]),
            }
    return summary


def comparison_table(summary: dict) -> str:
    """The summary as a Markdown table (one block per setting and layout)."""
    lines = []
    for setting, by_layout in summary["settings"].items():
        for layout, entry in by_layout.items():
            best = entry["best_paper_policy"]
            gain = entry["designs"]["case2_reversed_tuned_gain"]
            lines += [
                f"### {setting}, {layout} (best paper-derived policy: {LABELS[best]})",
                "",
                f"Tuned reversed Case 2 gain: γ = {gain:g}; open-loop path started from "
                f"{entry['designs']['open_loop']['chosen_start']}.",
                "",
                "| policy | ∫‖e‖²dt | vs best paper-derived policy | paired difference | "
                "predicted ∫tr(MP)dt |",
                "|---|---|---|---|---|",
            ]
            for row in entry["policies"].values():
                value = f"{row['integrated_squared_error']:.5f}"
                if "standard_error" in row:
                    value = plus_minus(row["integrated_squared_error"], row["standard_error"])
                paired = row.get("paired_difference_vs_best_paper_policy")
                paired = plus_minus(**paired, signed=True) if paired else ""
                expected = row.get("expected_integrated_error")
                expected = f"{expected:.5f}" if expected is not None else ""
                lines.append(
                    f"| {row['label']} | {value} | {row['vs_best_paper_policy']:.3f} | "
                    f"{paired} | {expected} |"
                )
            lines.append("")
    return "\n".join(lines)
