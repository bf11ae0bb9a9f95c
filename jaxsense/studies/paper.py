"""The paper's section-4 study: scenarios, the runs behind Figures 4.1-4.5, the summary.

Every value the paper states is used as stated; every value it leaves open has a default
here, and `docs/reproduction.md` gives the reason for each.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Iterable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .._defaults import (  # noqa: F401  (re-exported: the study's names and defaults)
    GUIDANCE_POLICIES,
    POLICIES,
    POLICY_LABELS,
    SENSOR_LAYOUTS,
    StudyConfig,
)
from .._fem import Mesh, evaluate
from .._guidance import (
    AbstractGuidance,
    FixedGuidance,
    LyapunovGuidance,
    RecedingHorizonGuidance,
    SwitchingGuidance,
)
from .._observer import lyapunov_functional
from .._problem import Noise, Process, Scenario, Sensors, SolverSettings
from .._sensors import QuarticNoiseProfile, SmoothedBox
from .._simulate import Trajectory, simulate
from ..montecarlo import EnsembleStatistics, check_ensemble, run_ensemble, statistics
from ..report import MeanEstimate, paired_difference


def make_policy(name: str, config: StudyConfig = StudyConfig()) -> AbstractGuidance:
    """The guidance policy called `name` (one of `GUIDANCE_POLICIES`) with the config's gains.

    Both gains are validated whichever policy is asked for, so a bad value is reported
    even when this policy would not use it.
    """
    switching = SwitchingGuidance(config.switch_period, config.search_points)
    LyapunovGuidance(config.gamma)
    if name == "fixed":
        return FixedGuidance()
    if name == "case1":
        return switching
    if name == "case1-window":
        speed = config.max_speed
        return SwitchingGuidance(config.switch_period, config.search_points, max_speed=speed)
    if name in ("case2", "case2-reversed"):
        return LyapunovGuidance(config.gamma, reverse=name == "case2-reversed")
    if name == "rhc":
        return RecedingHorizonGuidance(
            max_speed=config.max_speed,
            update_period=config.rhc_update_period,
            horizon_updates=config.rhc_horizon_updates,
            iterations=config.rhc_iterations,
            learning_rate=config.rhc_learning_rate,
            model_elements=config.model_elements,
        )
    raise ValueError(f"policy={name!r} is invalid: choose one of {GUIDANCE_POLICIES}")


def make_noise(config: StudyConfig = StudyConfig()) -> Noise:
    """The config's process and measurement noise."""
    return Noise(
        config.process_noise,
        config.measurement_noise,
        time_step=config.noise_step,
        sample_window=config.sample_window,
        method=config.noise_method,
        filter_time_step=config.filter_step(),
    )


def make_scenario(
    positions: Iterable[float],
    policy: str,
    config: StudyConfig = StudyConfig(),
    *,
    noisy: bool = False,
) -> Scenario:
    """The paper's process and sensors with the given initial positions and policy.

    With `noisy=True` the config's noise is added (simulate it with a PRNG key).
    """
    return Scenario(
        sensors=Sensors(
            jnp.asarray(list(positions), dtype=float),
            SmoothedBox(config.half_width, config.flat_fraction),
            QuarticNoiseProfile(config.half_width, config.sigma_min, config.sigma_max),
        ),
        process=Process(config.diffusion, config.advection, config.decay),
        mesh=Mesh(config.elements, config.length, config.quadrature, config.sensor_rule),
        policy=make_policy(policy, config),
        t_final=config.t_final,
        num_saves=config.saves,
        solver=SolverSettings(config.solver, config.rtol, config.atol, dt=config.dt),
        noise=make_noise(config) if noisy else None,
    )


def check_config(
    config: StudyConfig,
    layouts: Iterable[Iterable[float]],
    policies: Iterable[str],
    *,
    noisy: bool = False,
    runs: int | None = None,
) -> None:
    """Build every scenario a study of `config` would run (cheap: nothing is solved), so
    that a bad value, or a size that would not fit in memory, is reported before any
    compute. With `runs`, the Monte Carlo ensembles of the noisy scenarios are checked too."""
    for positions in layouts:
        for policy in policies:
            make_scenario(positions, policy, config).check_memory()
            if noisy:
                scenario = make_scenario(positions, policy, config, noisy=True)
                scenario.check_memory()
                if runs is not None:
                    check_ensemble(scenario, runs)


def check_success(trajectory: Trajectory, what: str) -> None:
    """Raise a `RuntimeError` naming the run if the solver did not succeed."""
    if not bool(trajectory.succeeded):
        raise RuntimeError(
            f"the solver failed for {what} (diffrax result code {int(trajectory.result)}); "
            "try a larger max_steps or looser tolerances"
        )


def lyapunov_along(scenario: Scenario, trajectory: Trajectory) -> np.ndarray:
    """`V(t)` of (3.12) at the save times of a finished run."""
    policy = scenario.policy if isinstance(scenario.policy, LyapunovGuidance) else None

    def one(positions, error):
        return lyapunov_functional(
            scenario.mesh, scenario.process, scenario.sensors.shape, positions, error, policy
        )

    return np.asarray(jax.vmap(one)(trajectory.sensor_positions, trajectory.errors))


def run_study(
    config: StudyConfig = StudyConfig(),
    *,
    policies: Iterable[str] = POLICIES,
    progress: Callable[[Iterable], Iterable] = lambda it: it,
) -> dict:
    """Run every policy for the one- and two-sensor layouts; return arrays by layout/policy."""
    runs = [(layout, policy) for layout in SENSOR_LAYOUTS for policy in policies]
    results: dict = {layout: {} for layout in SENSOR_LAYOUTS}
    for layout, policy in progress(runs):
        scenario = make_scenario(SENSOR_LAYOUTS[layout], policy, config)
        trajectory = simulate(scenario, throw=False)
        check_success(trajectory, f"{policy}, {layout}")
        results[layout][policy] = {"scenario": scenario, "trajectory": trajectory}
    return results


def profiles(
    scenario: Scenario, trajectory: Trajectory, times: Iterable[float], points: np.ndarray
) -> np.ndarray:
    """Error profiles `e(t, xi)` at the save times nearest to `times`."""
    saved = np.asarray(trajectory.times)
    rows = [int(np.argmin(np.abs(saved - t))) for t in times]
    return np.stack(
        [np.asarray(evaluate(scenario.mesh, trajectory.errors[j], points)) for j in rows]
    )


def case2_velocity_map(
    config: StudyConfig = StudyConfig(),
    orders: Iterable[int] = (2, 16),
    centres: np.ndarray | None = None,
) -> dict:
    """Case 2 velocity (3.16) at t = 0 of one sensor placed anywhere (docs/reproduction.md §5, §7).

    One curve per Gauss rule: with few points the velocity is only piecewise smooth in
    the sensor position, since the sensor's breakpoints cross the quadrature points.
    """
    if centres is None:
        centres = np.linspace(config.half_width, config.length - config.half_width, 321)
    law = LyapunovGuidance(config.gamma)
    velocities = {}
    for order in orders:
        scenario = make_scenario([0.5], "case2", dataclasses.replace(config, quadrature=order))
        mesh, shape = scenario.mesh, scenario.sensors.shape
        nodes = mesh.nodes()
        error0 = scenario.process.initial_condition(nodes) - scenario.process.initial_estimate(
            nodes
        )
        velocities[order] = np.asarray(
            jax.vmap(law.velocity, in_axes=(None, None, 0, None))(
                mesh, shape, jnp.asarray(centres)[:, None], error0
            )[:, 0]
        )
    return {"centres": np.asarray(centres), "velocity_printed": velocities}


def sensitivity_study(
    config: StudyConfig = StudyConfig(),
    switch_periods: Iterable[float] = (0.1, 0.25, 0.5, 1.0),
    gammas: Iterable[float] = (0.1, 1.0, 10.0),
    *,
    progress: Callable[[Iterable], Iterable] = lambda it: it,
) -> dict:
    """Time-integrated error, relative to fixed sensors, against the unstated gains.

    The paper gives neither the Case 1 period nor the Case 2 gain, so the comparison of
    the policies is reported over a range of each rather than at one chosen value.
    """
    runs = [(layout, "fixed", None) for layout in SENSOR_LAYOUTS]
    runs += [(layout, "case1", dt) for layout in SENSOR_LAYOUTS for dt in switch_periods]
    runs += [
        (layout, policy, g)
        for layout in SENSOR_LAYOUTS
        for policy in ("case2", "case2-reversed")
        for g in gammas
    ]
    ise: dict = {layout: {} for layout in SENSOR_LAYOUTS}
    for layout, policy, value in progress(runs):
        if policy == "case1":
            cfg = dataclasses.replace(config, switch_period=value)
        elif value is not None:
            cfg = dataclasses.replace(config, gamma=value)
        else:
            cfg = config
        trajectory = simulate(make_scenario(SENSOR_LAYOUTS[layout], policy, cfg), throw=False)
        check_success(trajectory, f"{policy} ({value}), {layout}")
        key = policy if value is None else f"{policy}:{value:g}"
        ise[layout][key] = float(trajectory.integrated_squared_error)
    return {
        layout: {key: v / values["fixed"] for key, v in values.items()}
        for layout, values in ise.items()
    }


def quadrature_study(
    config: StudyConfig = StudyConfig(),
    orders: Iterable[int] = (2, 3, 4, 8, 16),
    *,
    policy: str = "case2",
    progress: Callable[[Iterable], Iterable] = lambda it: it,
) -> dict:
    """Sensitivity of one run to the Gauss rule (docs/reproduction.md §5), single sensor at 0.5."""
    out = {}
    for order in progress(list(orders)):
        cfg = dataclasses.replace(config, quadrature=order)
        scenario = make_scenario(SENSOR_LAYOUTS["one sensor"], policy, cfg)
        trajectory = simulate(scenario, throw=False)
        check_success(trajectory, f"{policy} with quadrature order {order}")
        out[order] = trajectory
    return out


def summarise(config: StudyConfig, results: dict, extra: dict | None = None) -> dict:
    """The JSON-ready numbers behind the figures, plus derived comparisons."""
    summary: dict = {"config": config.as_dict(), "layouts": {}}
    for layout, by_policy in results.items():
        entry: dict = {"initial_positions": list(SENSOR_LAYOUTS[layout]), "policies": {}}
        baseline = float(by_policy["fixed"]["trajectory"].integrated_squared_error)
        for policy, run in by_policy.items():
            tr: Trajectory = run["trajectory"]
            norms = np.asarray(tr.error_norms)
            ise = float(tr.integrated_squared_error)
            record = {
                "label": POLICY_LABELS[policy],
                "t": np.asarray(tr.times).tolist(),
                "error_l2": norms.tolist(),
                "sensor_positions": np.asarray(tr.sensor_positions).tolist(),
                "integrated_squared_error": ise,
                "integrated_squared_error_vs_fixed": ise / baseline,
                "final_error_l2": float(norms[-1]),
                "num_steps": int(tr.num_steps),
                "num_rejected_steps": int(tr.num_rejected_steps),
            }
            for t_mark in (1.0, 2.0, 5.0):
                j = int(np.argmin(np.abs(np.asarray(tr.times) - t_mark)))
                record[f"error_l2_at_{t_mark:g}"] = float(norms[j])
            if policy.startswith("case2"):
                v = lyapunov_along(run["scenario"], tr)
                record["lyapunov_V"] = v.tolist()
                record["lyapunov_V_max_increase"] = float(max(0.0, np.max(np.diff(v))))
            entry["policies"][policy] = record
        ranking = sorted(
            entry["policies"], key=lambda p: entry["policies"][p]["integrated_squared_error"]
        )
        entry["ranking_by_integrated_squared_error"] = ranking
        summary["layouts"][layout] = entry
    if extra:
        summary.update(extra)
    return summary


def run_noisy_study(
    config: StudyConfig = StudyConfig(),
    *,
    policies: Iterable[str] = POLICIES,
    progress: Callable[[Iterable], Iterable] = lambda it: it,
    parts: str | os.PathLike | None = None,
) -> dict[str, dict[str, EnsembleStatistics]]:
    """Monte Carlo statistics of every policy for both layouts, with the config's noise.

    With `parts` (a directory) every ensemble keeps its finished chunks there and a rerun
    resumes them, bit for bit (`run_ensemble(parts=...)`).
    """
    runs = [(layout, policy) for layout in SENSOR_LAYOUTS for policy in policies]
    out: dict = {layout: {} for layout in SENSOR_LAYOUTS}
    for layout, policy in progress(runs):
        scenario = make_scenario(SENSOR_LAYOUTS[layout], policy, config, noisy=True)
        ensemble = run_ensemble(
            scenario,
            runs=config.runs,
            seed=config.seed,
            parts=None if parts is None else Path(parts) / layout / policy,
        )
        out[layout][policy] = statistics(ensemble)
    return out


def summarise_diagnostics(quadrature: dict, velocity_map: dict, sensitivity: dict) -> dict:
    """JSON-ready records of the diagnostic studies (`quadrature_study`,
    `case2_velocity_map`, `sensitivity_study`) for `summary.json`."""
    reference = quadrature[max(quadrature)]
    return {
        "quadrature_study": {
            "policy": "case2",
            "positions": list(SENSOR_LAYOUTS["one sensor"]),
            "orders": {
                str(order): {
                    "integrated_squared_error": float(tr.integrated_squared_error),
                    "max_abs_error_l2_difference_vs_highest": float(
                        abs(tr.error_norms - reference.error_norms).max()
                    ),
                    "max_abs_position_difference_vs_highest": float(
                        abs(tr.sensor_positions - reference.sensor_positions).max()
                    ),
                    "final_position": float(tr.sensor_positions[-1, 0]),
                }
                for order, tr in quadrature.items()
            },
        },
        "case2_velocity_map_t0": {
            "centres": velocity_map["centres"].tolist(),
            "velocity_printed_by_quadrature": {
                str(order): v.tolist() for order, v in velocity_map["velocity_printed"].items()
            },
        },
        "sensitivity_integrated_squared_error_vs_fixed": sensitivity,
    }


def summarise_noisy(stats: dict[str, dict[str, EnsembleStatistics]]) -> dict:
    """JSON-ready noisy statistics with the ranking by mean time-integrated error."""
    summary = {}
    for layout, by_policy in stats.items():
        records = {policy: st.as_dict() for policy, st in by_policy.items()}
        baseline = (
            float(by_policy["fixed"].integrated_squared_error_mean)
            if ("fixed" in by_policy)
            else None
        )
        for policy, st in by_policy.items():
            mean = float(st.integrated_squared_error_mean)
            estimate = MeanEstimate.of(st.integrated_squared_error_runs)
            records[policy]["integrated_squared_error_standard_error"] = estimate.standard_error
            if baseline is not None:
                records[policy]["integrated_squared_error_mean_vs_fixed"] = mean / baseline
                records[policy]["paired_difference_vs_fixed"] = paired_difference(
                    st.integrated_squared_error_runs,
                    by_policy["fixed"].integrated_squared_error_runs,
                ).as_dict()
        summary[layout] = {
            "policies": records,
            "ranking_by_mean_integrated_squared_error": sorted(
                records, key=lambda p: records[p]["integrated_squared_error_mean"]
            ),
        }
    return summary
