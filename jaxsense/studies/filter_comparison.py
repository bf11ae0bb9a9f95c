"""Is motion worth more than a better gain? The comparison of `jaxsense compare --gain`.

The setting of docs/optimal_filtering.md: the paper's process, sensors and noise
intensities, *averaged* outputs (`jaxsense.Gain`), and an honest Gaussian prior on the
initial condition (squared-exponential, the estimate starts at its mean, so
`ebar_0 = 0` and `P(0) = Pi(0) = Sigma_0`). For each layout and for the paper's gain `C*`
beside the chosen one:

- **designs** on the reduced model (`StudyConfig.model_elements`, objective `"filter"`):
  the optimal placement, the optimal speed-limited open-loop path from it for every
  speed of `FilterComparisonSettings.speeds`, and the receding horizon from it, planned on
  the filter's own predicted error covariance (`plan_filter`);
- **exact scores**: `∫ tr(M P) dt` of every design (no Monte Carlo: these policies do
  not read the measurements), at the evaluation mesh and at `check_elements`, where the
  rankings are re-checked;
- **certification**: the optimiser's placement against a brute-force grid;
- **out of sample**: the scaled gain's `kappa` and the reversed Case 2's `gamma` (a law
  that reads the estimate, so only Monte Carlo can score it) are chosen on *training*
  draws (initial condition from the prior, noise seeds); every policy is then scored on
  separate *test* draws, the same draws for every policy, with paired differences
  against fixed `C*` sensors and their standard errors.

Every stage is kept in `parts` as it finishes; a rerun with the same arguments resumes
from there (the stages are deterministic, so the result is the same bit for bit).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import json
import os
from collections.abc import Callable, Iterable
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import check_memory, check_speeds
from .._defaults import DesignSettings, StudyConfig
from .._ensemble import check_devices, local_devices, on_device
from .._filtering import (
    Gain,
    check_filter,
    filter_error,
    integrate_filter,
    noisy_filter_steps,
    plan_filter,
    prior_factor,
    squared_exponential_prior,
)
from .._guidance import LyapunovGuidance, OpenLoopGuidance
from .._io import write_text
from .._problem import Scenario, SolverSettings, zero_field
from .._sensors import admissible_bounds
from ..design import objective_function, optimal_path, optimal_placement
from ..report import MeanEstimate, paired_difference, plus_minus
from .comparison import TUNED_GAINS, placement_starts
from .paper import check_success, make_policy, make_scenario

ADJOINT = Gain("adjoint")
# Paper positions; optimal placement; the optimal path and the receding horizon from it.
MOTIONS = ("fixed", "placed", "path", "rhc")
LABELS = {
    "fixed": "fixed, initial positions",
    "placed": "fixed, optimal placement",
    "path": "optimal open-loop path from the optimal placement",
    "rhc": "receding horizon on this filter's P, from the optimal placement",
    "scaled-tuned": "kappa C*, kappa chosen on training draws, initial positions",
    "case2-tuned": "Case 2 reversed, gamma chosen on training draws, |v| <= v_max",
}


@dataclasses.dataclass(frozen=True)
class FilterComparisonSettings:
    """The filter comparison's own settings (the model's are `StudyConfig`'s)."""

    prior_variance: float = 0.01
    prior_length_scale: float = 0.1
    # The v_max sweep; 2.0 is 10x the paper study's limit, as good as unlimited here (the
    # summary reports the largest speed each optimal path actually uses).
    speeds: tuple[float, ...] = (0.05, 0.1, 0.2, 0.4, 2.0)
    check_elements: tuple[int, ...] = (40, 160)
    grid_points: int = 41  # per coordinate of the certification grid
    train_runs: int = 32
    test_runs: int = 64
    kappas: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
    gammas: tuple[float, ...] = TUNED_GAINS
    chunk_size: int = 16


def honest_scenario(positions: Iterable[float], config: StudyConfig) -> Scenario:
    """The paper's noisy scenario with the estimate at the prior mean of the truth
    (`ebar_0 = 0`) and the default fixed-step solver."""
    base = make_scenario(positions, "fixed", config, noisy=True)
    base = eqx.tree_at(lambda s: s.solver, base, SolverSettings())
    process = dataclasses.replace(base.process, initial_condition=zero_field)
    return eqx.tree_at(lambda s: s.process, base, process)


def check(base: Scenario, gain: Gain, settings: FilterComparisonSettings, config) -> None:
    """Every argument of a comparison of `base` (`honest_scenario`), before any compute."""
    if config.model_elements > config.elements:
        raise ValueError(
            f"model_elements={config.model_elements} is invalid: the design model may not be "
            f"finer than the evaluation mesh (elements={config.elements})"
        )
    for name in ("train_runs", "test_runs"):
        value = getattr(settings, name)
        if not isinstance(value, int) or value < 2:
            raise ValueError(f"{name}={value!r} is invalid: need an integer >= 2")
    check_speeds("speeds", settings.speeds)
    if not settings.prior_variance > 0:
        raise ValueError(
            f"prior_variance={settings.prior_variance!r} is invalid for the filter comparison: "
            "its initial condition is unknown (the estimate starts at the prior mean), need a "
            "variance > 0"
        )
    squared_exponential_prior(base.mesh, settings.prior_variance, settings.prior_length_scale)
    for n in sorted({config.model_elements, config.elements, *settings.check_elements}):
        model = base.with_elements(n)
        for g in (ADJOINT, gain):
            check_filter(model, g, None)
    n, saves = base.mesh.n_unknowns, base.num_saves
    batch = settings.chunk_size * saves * (n + base.sensors.count) * 8
    riccati = settings.chunk_size * n * n * 8 * 6  # the batched Riccati and its stages
    check_memory(
        "a Monte Carlo batch of the filter comparison",
        batch + riccati,
        f"reduce elements ({config.elements}) or saves ({saves})",
    )


def _gain_name(gain: Gain) -> str:
    names = {"adjoint": "C*", "kalman": "Kalman-Bucy"}
    return names.get(gain.kind, f"{float(gain.scale):g} C*")


class _Stages:
    """Finished stages as JSON files in `parts` (or nowhere), under a fingerprint."""

    def __init__(self, parts, fingerprint: dict):
        self.directory = None if parts is None else Path(parts)
        if self.directory is None:
            return
        stamp = self.directory / "fingerprint.json"
        text = json.dumps(fingerprint, sort_keys=True)
        if stamp.exists() and stamp.read_text() != text:
            for old in self.directory.glob("*.json"):
                old.unlink()  # another comparison's stages: never reused
        self.directory.mkdir(parents=True, exist_ok=True)
        write_text(stamp, text)

    def __call__(self, name: str, compute: Callable[[], dict]) -> dict:
        path = None if self.directory is None else self.directory / f"{name}.json"
        if path is not None and path.exists():
            return json.loads(path.read_text())
        value = compute()
        if path is not None:
            write_text(path, json.dumps(value))
        return value


def _with(scenario: Scenario, *, positions=None, policy=None, elements=None) -> Scenario:
    if positions is not None:
        scenario = eqx.tree_at(lambda s: s.sensors.positions, scenario, jnp.asarray(positions))
    if policy is not None:
        scenario = eqx.tree_at(lambda s: s.policy, scenario, policy)
    return scenario.with_elements(elements)


def _score(scenario: Scenario, gain: Gain, prior_of) -> float:
    error = filter_error(scenario, gain, prior=prior_of(scenario.mesh))
    check_success(error, "the filter's expected error")
    return float(error.integrated_expected_error)


def _designs(base, gain, config, settings, design_settings, prior_of, progress) -> dict:
    """Optimal placement, then the optimal path from it at every speed (on the model)."""
    common = dict(model_elements=config.model_elements, gain=gain, prior=prior_of)
    placement = optimal_placement(
        base,
        placement_starts(np.asarray(base.sensors.positions), config),
        objective="filter",
        iterations=design_settings.placement_iterations,
        learning_rate=design_settings.placement_learning_rate,
        method=design_settings.placement_method,
        tolerance=design_settings.placement_tolerance,
        progress=lambda it: progress(it, f"placement, {_gain_name(gain)}"),
        **common,
    )
    placed = _with(base, positions=placement.positions)
    paths = {}
    # The sweep's speeds and the table's own v_max (the path every other stage scores),
    # also when the sweep leaves it out.
    for speed in sorted({*settings.speeds, config.max_speed}):
        # Adam's step is set on u (v = v_max tanh u): scaled by v_max_paper / v_max, the
        # first step changes the velocities by the same amount at every speed limit (else
        # at v_max = 2 the first step overshoots and the path never leaves rest).
        path = optimal_path(
            placed,
            max_speed=speed,
            knots=design_settings.path_knots,
            objective="filter",
            iterations=design_settings.path_iterations,
            tolerance=design_settings.path_tolerance,
            learning_rate=design_settings.path_learning_rate * config.max_speed / speed,
            progress=lambda it, v=speed: progress(it, f"path v_max={v:g}, {_gain_name(gain)}"),
            **common,
        )
        velocities = np.asarray(path.policy.knot_velocities)
        paths[repr(float(speed))] = {
            "knot_velocities": velocities.tolist(),
            "largest_speed": float(np.abs(velocities).max()),
            "model_objective": float(path.objective),
        }
    # The receding horizon plans on this filter's own predicted P (plan_filter), on the
    # reduced model, with the comparison's settings (StudyConfig.rhc_*).
    rhc = plan_filter(_with(placed, policy=make_policy("rhc", config)), gain, prior_of)
    return {
        "positions": np.asarray(placement.positions).tolist(),
        "model_objective": float(placement.objective),
        "converged": np.asarray(placement.converged).tolist(),
        "iterations": np.asarray(placement.iterations).tolist(),
        "paths": paths,
        "rhc": {
            "knot_velocities": np.asarray(rhc.knot_velocities).tolist(),
            "knot_spacing": float(rhc.knot_spacing),
        },
    }


def _design_scenario(base: Scenario, design: dict, motion: str, speed: float) -> Scenario:
    """The scenario of one design: `motion` in `MOTIONS`, the path at `speed`."""
    if motion == "fixed":
        return base
    placed = _with(base, positions=design["positions"])
    if motion == "placed":
        return placed
    if motion == "rhc":
        rhc = design["rhc"]
        path = OpenLoopGuidance(rhc["knot_velocities"], rhc["knot_spacing"], 0.0)
        return _with(placed, policy=path)
    velocities = jnp.asarray(design["paths"][repr(float(speed))]["knot_velocities"])
    spacing = base.t_final / (velocities.shape[1] - 1)
    # Inside the limit by construction (v_max tanh(u)); without `max_speed` (static) one
    # compilation scores the paths of every speed.
    return _with(placed, policy=OpenLoopGuidance(velocities, spacing, 0.0))


def _certify(base, gain, config, settings, design, prior_of) -> dict:
    """The best of a brute-force grid of placements on the design model (all pairs
    `s_1 < s_2` for two sensors) against the optimiser's placement."""
    model = _with(base, elements=config.model_elements)
    cost = objective_function(model, "filter", gain=gain, prior=prior_of)
    lower, upper = (float(b) for b in admissible_bounds(config.length, config.half_width))
    m = model.sensors.count
    points = settings.grid_points if m > 1 else 2 * settings.grid_points - 1
    axis = np.linspace(lower, upper, points)
    grid = np.asarray([p for p in itertools.combinations(axis, m)])
    evaluate = jax.jit(jax.vmap(lambda x: cost(_with(model, positions=x))))
    size = settings.chunk_size * 4
    values = []
    for start in range(0, len(grid), size):
        chunk = grid[start : start + size]
        padded = np.concatenate([chunk, np.repeat(chunk[-1:], size - len(chunk), 0)])
        values.append(np.asarray(evaluate(jnp.asarray(padded)))[: len(chunk)])
    values = np.concatenate(values)
    best = int(values.argmin())
    optimiser = design["model_objective"]
    return {
        "grid_spacing": float(axis[1] - axis[0]),
        "grid_size": len(grid),
        "grid_best_positions": grid[best].tolist(),
        "grid_best_objective": float(values[best]),
        "optimiser_positions": design["positions"],
        "optimiser_objective": optimiser,
        "relative_gap": (optimiser - float(values[best])) / float(values[best]),
    }


def _draws(scenario: Scenario, prior, runs: int, seed: int):
    """Initial errors from N(0, Sigma_0) and noise keys: draw `i` is the same for every
    policy (paired)."""
    n = scenario.mesh.n_unknowns
    init_key, noise_key = jax.random.split(jax.random.key(seed))
    errors = jax.random.normal(init_key, (runs, n)) @ prior_factor(prior).T
    return errors, jax.random.split(noise_key, runs)


@eqx.filter_jit
def _batch(scenario, gain, prior, keys, errors, steps: int):
    # Module level: one compilation per policy kind, whatever its parameters (kappa,
    # gamma, the path's velocities are leaves).
    runs = jax.vmap(lambda key, error: integrate_filter(scenario, gain, key, prior, error, steps))(
        keys, errors
    )
    return jnp.where(runs.result == 0, runs.integrated_squared_error, jnp.nan)


def _monte_carlo(scenario, gain, prior, draws, chunk_size, devices=None) -> np.ndarray:
    """`∫ ||e||^2 dt` of each draw (NaN where the solver failed). Chunk `j` runs on this
    process's device `j mod D` of `check_devices(devices)` (`None`: every accelerator; on
    the CPU the default device) as the one-device program, as `run_ensemble`'s chunks do,
    so the numbers are the same on any number of devices; the chunks are dispatched
    before any is read, so they run on their devices at once."""
    check_filter(scenario, gain, prior)
    errors, keys = draws
    steps = noisy_filter_steps(scenario)
    here = local_devices(check_devices(devices)) or jax.local_devices()[:1]
    chunks = [slice(i, i + chunk_size) for i in range(0, len(keys), chunk_size)]
    pending = [
        _batch(scenario, gain, prior, on_device(keys[c], d), on_device(errors[c], d), steps)
        for c, d in zip(chunks, itertools.cycle(here))
    ]
    return np.concatenate([np.asarray(p) for p in pending])


def run_filter_comparison(
    config: StudyConfig,
    gain: Gain,
    settings: FilterComparisonSettings = FilterComparisonSettings(),
    design_settings: DesignSettings = DesignSettings(),
    *,
    layouts: dict[str, tuple[float, ...]],
    progress: Callable[[Iterable, str], Iterable] = lambda it, desc: it,
    parts: str | os.PathLike | None = None,
) -> dict:
    """Every stage of the comparison (module docstring) for every layout, JSON-ready."""
    gains = {"adjoint": ADJOINT} if gain.kind == "adjoint" else {"adjoint": ADJOINT, "chosen": gain}
    fingerprint = {
        "config": config.as_dict(),
        "gain": [gain.kind, float(gain.scale)],
        "settings": dataclasses.asdict(settings),
        "design": dataclasses.asdict(design_settings),
        "layouts": layouts,
    }
    stage = _Stages(parts, fingerprint)
    prior_of = functools.partial(
        squared_exponential_prior,
        variance=settings.prior_variance,
        length_scale=settings.prior_length_scale,
    )
    bases = {layout: honest_scenario(p, config) for layout, p in layouts.items()}
    for base in bases.values():  # every argument, before any compute
        check(base, gain, settings, config)
    out: dict = {"gains": {k: _gain_name(g) for k, g in gains.items()}, "layouts": {}}
    for layout, base in bases.items():
        entry: dict = {"designs": {}, "certification": {}, "exact": {}}
        for key, g in gains.items():
            design = stage(
                f"{layout}-{key}-designs",
                functools.partial(
                    _designs, base, g, config, settings, design_settings, prior_of, progress
                ),
            )
            entry["designs"][key] = design
            entry["certification"][key] = stage(
                f"{layout}-{key}-certification",
                functools.partial(_certify, base, g, config, settings, design, prior_of),
            )
            entry["exact"][key] = stage(
                f"{layout}-{key}-exact",
                functools.partial(_exact, base, g, config, settings, design, prior_of),
            )
        entry["out_of_sample"] = stage(
            f"{layout}-out-of-sample",
            functools.partial(
                _out_of_sample, base, gains, entry["designs"], config, settings, prior_of,
                progress,
            ),
        )  # fmt: skip
        out["layouts"][layout] = entry
    return out


def _exact(base, gain, config, settings, design, prior_of) -> dict:
    """`∫ tr(M P) dt` of every design at every mesh, and of the path at every speed."""
    table = {}
    for n in sorted({config.elements, *settings.check_elements}):
        table[str(n)] = {
            motion: _score(
                _with(_design_scenario(base, design, motion, config.max_speed), elements=n),
                gain,
                prior_of,
            )
            for motion in MOTIONS
        }
    table["speeds"] = {
        repr(float(v)): _score(_design_scenario(base, design, "path", v), gain, prior_of)
        for v in settings.speeds
    }
    return table


def _out_of_sample(base, gains, designs, config, settings, prior_of, progress) -> dict:
    prior = prior_of(base.mesh)
    train = _draws(base, prior, settings.train_runs, config.seed)
    test = _draws(base, prior, settings.test_runs, config.seed + 1)

    def mc(scenario, g, draws):
        return _monte_carlo(scenario, g, prior, draws, settings.chunk_size)

    # Tuned on the training draws: kappa of the scaled gain (fixed sensors) and gamma of
    # the reversed Case 2 (with C* and with the chosen gain).
    tuning: dict = {"kappa": {}, "gamma": {}}
    for kappa in progress(settings.kappas, "tuning kappa"):
        tuning["kappa"][repr(kappa)] = float(np.nanmean(mc(base, Gain("scaled", kappa), train)))

    def case2(gamma):
        return _with(base, policy=LyapunovGuidance(gamma, reverse=True, max_speed=config.max_speed))

    for key, g in gains.items():
        tuning["gamma"][key] = {
            repr(gamma): float(np.nanmean(mc(case2(gamma), g, train)))
            for gamma in progress(settings.gammas, f"tuning gamma, {_gain_name(g)}")
        }
    best_kappa = float(min(tuning["kappa"], key=tuning["kappa"].get))
    policies: dict = {}
    for key, g in gains.items():
        for motion in MOTIONS:
            s = _design_scenario(base, designs[key], motion, config.max_speed)
            policies[f"{key}/{motion}"] = (s, g, _score(s, g, prior_of))
        best_gamma = float(min(tuning["gamma"][key], key=tuning["gamma"][key].get))
        policies[f"{key}/case2-tuned"] = (case2(best_gamma), g, None)
    policies["scaled-tuned/fixed"] = (
        base, Gain("scaled", best_kappa), _score(base, Gain("scaled", best_kappa), prior_of)
    )  # fmt: skip
    scores = {
        name: mc(s, g, test) for name, (s, g, _) in progress(list(policies.items()), "test draws")
    }
    baseline = scores["adjoint/fixed"]
    table = {}
    for name, values in scores.items():
        estimate = MeanEstimate.of(values)
        table[name] = {
            "test_mean": estimate.mean,
            "test_standard_error": estimate.standard_error,
            "failed": int(np.sum(~np.isfinite(values))),
            "exact": policies[name][2],
            "difference_vs_adjoint_fixed": paired_difference(values, baseline).as_dict(),
        }
    return {
        "train_runs": settings.train_runs,
        "test_runs": settings.test_runs,
        "tuning": tuning,
        "best_kappa": best_kappa,
        "scores": table,
    }


def gain_motion_split(adjoint: dict, chosen: dict) -> dict:
    """How much of the reduction from fixed `C*` sensors to the chosen gain on the best
    path comes from the gain and how much from the motion (placement and path).

    The two steps do not commute, so both orders are given, and their average (the
    Shapley value of the two 'players' gain and motion).
    """
    start, end = adjoint["fixed"], chosen["path"]
    gain_first = {"gain": start - chosen["fixed"], "motion": chosen["fixed"] - end}
    motion_first = {"motion": start - adjoint["path"], "gain": adjoint["path"] - end}
    shapley = {k: (gain_first[k] + motion_first[k]) / 2 for k in ("gain", "motion")}
    total = start - end
    return {
        "total": total,
        "gain_first": gain_first,
        "motion_first": motion_first,
        "shapley": shapley,
        "gain_share": shapley["gain"] / total if total else float("nan"),
    }


def summarise_filter_comparison(config: StudyConfig, result: dict) -> dict:
    """The result plus, per layout, the gain-vs-motion split and the rankings at every
    mesh (JSON-ready)."""
    summary = {"config": config.as_dict(), "labels": LABELS, **result}
    n = str(config.elements)
    for entry in summary["layouts"].values():
        exact = entry["exact"]
        if "chosen" in exact:
            entry["split"] = gain_motion_split(exact["adjoint"][n], exact["chosen"][n])
        rankings = {}
        for mesh in exact["adjoint"]:
            if mesh == "speeds":
                continue
            values = {
                f"{key}/{motion}": table[mesh][motion]
                for key, table in exact.items()
                for motion in MOTIONS
            }
            rankings[mesh] = sorted(values, key=values.get)
        entry["rankings"] = rankings
        entry["rankings_agree"] = len({tuple(r) for r in rankings.values()}) == 1
    return summary


def filter_comparison_table(summary: dict) -> str:
    """The summary as Markdown tables."""
    gains = summary["gains"]
    n = str(summary["config"]["elements"])
    lines = [
        f"# Filter comparison: {gains.get('chosen', 'C*')} against C* (averaged outputs)",
        "",
        "∫ tr(M P) dt, exact (the error covariance of each filter); honest Gaussian prior; "
        f"n = {n}; moving policies limited to v_max = {summary['config']['max_speed']:g} "
        "unless a speed is given.",
    ]
    keys = list(gains)
    header = " | ".join(gains[k] for k in keys)
    for layout, entry in summary["layouts"].items():
        exact = entry["exact"]
        lines += ["", f"## {layout}", "", f"| policy | {header} |", "|---" * (len(keys) + 1) + "|"]
        for motion in MOTIONS:
            cells = " | ".join(f"{exact[k][n][motion]:.5f}" for k in keys)
            lines.append(f"| {LABELS[motion]} | {cells} |")
        if "split" in entry:
            split = entry["split"]
            lines += [
                "",
                f"Fixed C* to {gains['chosen']} on the best path: −{split['total']:.5f}; "
                f"of it the gain {split['shapley']['gain']:.5f} and the motion "
                f"{split['shapley']['motion']:.5f} (average of both orders; gain first: "
                f"{split['gain_first']['gain']:.5f} + {split['gain_first']['motion']:.5f}, "
                f"motion first: {split['motion_first']['motion']:.5f} + "
                f"{split['motion_first']['gain']:.5f}); gain share "
                f"{100 * split['gain_share']:.0f} %.",
            ]
        lines += ["", "| v_max | " + header + " | largest speed used |", "|---" * (len(keys) + 2)
                  + "|"]  # fmt: skip
        for speed in exact[keys[0]]["speeds"]:
            cells = " | ".join(f"{exact[k]['speeds'][speed]:.5f}" for k in keys)
            used = ", ".join(
                f"{entry['designs'][k]['paths'][speed]['largest_speed']:.3f}" for k in keys
            )
            lines.append(f"| {float(speed):g} | {cells} | {used} |")
        lines += ["", "Rankings (best first) at every mesh: " + (
            "the same at every mesh." if entry["rankings_agree"] else "they differ."
        )]  # fmt: skip
        for mesh, ranking in entry["rankings"].items():
            lines.append(f"- n = {mesh}: " + " < ".join(ranking))
        lines += ["", "| placement certified by a grid | " + header + " |",
                  "|---" * (len(keys) + 1) + "|"]  # fmt: skip
        cert = entry["certification"]
        for label, field in (
            ("optimiser", "optimiser_positions"),
            ("grid best", "grid_best_positions"),
        ):
            cells = " | ".join(
                ", ".join(f"{x:.3f}" for x in cert[k][field])
                + f" ({cert[k][field.replace('positions', 'objective')]:.6f})"
                for k in keys
            )
            lines.append(f"| {label} | {cells} |")
        gaps = " | ".join(f"{100 * cert[k]['relative_gap']:+.3f} %" for k in keys)
        lines.append(f"| optimiser above the grid best | {gaps} |")
        oos = entry["out_of_sample"]
        lines += [
            "",
            f"Out of sample: kappa and gamma chosen on {oos['train_runs']} training draws "
            f"(best kappa {oos['best_kappa']:g}), every policy scored on the same "
            f"{oos['test_runs']} test draws; ∫ ||e||^2 dt.",
            "",
            "| policy | gain | test mean ± s.e. | exact | paired difference vs fixed C* ± s.e. |",
            "|---|---|---|---|---|",
        ]
        for name, score in oos["scores"].items():
            key, policy = name.split("/")
            gain = gains.get(key, f"{oos['best_kappa']:g} C* (kappa from training)")
            label = LABELS.get(policy, policy)
            if policy == "case2-tuned":
                tuning = oos["tuning"]["gamma"][key]
                label = label.replace("gamma", f"gamma = {min(tuning, key=tuning.get)}")
            exact_value = "–" if score["exact"] is None else f"{score['exact']:.5f}"
            diff = score["difference_vs_adjoint_fixed"]
            test = plus_minus(score["test_mean"], score["test_standard_error"])
            lines.append(
                f"| {label} | {gain} | {test} | {exact_value} | {plus_minus(**diff, signed=True)} |"
            )
    return "\n".join(lines) + "\n"
