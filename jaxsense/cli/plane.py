"""`jaxsense plane simulate | montecarlo | compare | animate`: the options (as data, no
JAX), what each computes and writes, and the commands' records (`GROUP`, `COMMANDS`: one
`CommandSpec` each, in the one registry `cli/__init__.py` builds its parser from).

The model options' defaults are the Python API's: both read `jaxsense._defaults.PLANE`
(`PLANE_COMMANDS`: the commands' own study choices, two vehicles under Case 1 and shorter
designs); `tests/test_plane_cli.py` checks that they agree.
"""

from __future__ import annotations

import argparse
import json
import time
from argparse import Namespace
from pathlib import Path

from .._defaults import PLANE, PLANE_COMMANDS
from .._rules import check_plane_positions, check_plane_separation
from .options import (
    DEVICES,
    FORCE,
    NO_PROGRESS,
    CommandGroup,
    CommandSpec,
    Option,
    finite_float,
    flag,
    int_at_least,
    nonnegative_float,
)
from .options import positive_float as positive

POLICIES = ("fixed", "case1", "case2", "case2-reversed", "designed", "rhc")
DESIGNED = ("designed", "rhc")  # planned before the run, from the model alone
# The observers of `compare`: the paper's distributed outputs with C*, or one averaged
# output per vehicle with C* or the Kalman gain.
OBSERVERS = ("distributed", "adjoint", "kalman")
ANIMATION_FILES = (
    "plane_animation.gif",
    "plane_snapshots.png",
    "plane_error.png",
    "plane_run.json",
)


def point(text: str) -> tuple[float, float]:
    """`"x,y"` as a pair of finite floats."""
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a point x,y") from None
    if not all(abs(v) < float("inf") for v in (x, y)):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite point x,y")
    return (x, y)


MODEL = [
    Option("--policy", {
        "choices": POLICIES, "default": PLANE_COMMANDS["policy"],
        "help": "guidance: vehicles at rest, Case 1 (steer to the largest |c e| of the support, "
        "re-chosen every --switch-period), Case 2 (3.16) as printed or with the sign "
        "reversed, a gradient-designed open-loop path (--knots, --design-iterations) or the "
        "receding-horizon plan (--update-period, --horizon, --rhc-iterations)"}),
    Option("--positions", {
        "type": point, "nargs": "+", "default": list(PLANE_COMMANDS["positions"]), "metavar": "X,Y",
        "help": "initial vehicle positions (one X,Y per vehicle)"}),
    Option("--grid", {
        "type": int_at_least(2), "nargs": "+", "default": [PLANE["grid"]], "metavar": "N",
        "help": "elements per side: N (square) or NX NY"}),
    Option("--length", {"type": positive, "nargs": 2, "default": [PLANE["length"]] * 2,
                        "metavar": ("LX", "LY"), "help": "side lengths of the rectangle"}),
    Option("--wind", {"type": finite_float, "nargs": 2, "default": list(PLANE["wind"]),
                      "metavar": ("VX", "VY"), "help": "constant wind a2"}),
    Option("--swirl", {"type": finite_float, "default": None, "metavar": "S",
                       "help": "a cellular swirl of this strength instead of --wind"}),
    Option("--diffusion", {"type": positive, "default": PLANE["diffusion"], "help": "a1"}),
    Option("--decay", {"type": nonnegative_float, "default": PLANE["decay"], "help": "a3"}),
    Option("--blob", {"type": point, "default": PLANE["blob_center"], "metavar": "X,Y",
                      "help": "centre of the initial blob"}),
    Option("--blob-width", {"type": positive, "default": PLANE["blob_width"],
                            "help": "width of the blob"}),
    Option("--half-width", {"type": positive, "default": PLANE["half_width"],
                            "help": "sensor support half-width r (the disc's radius; "
                            "--radius is the same option)"},
           aliases=("--radius",)),
    Option("--max-speed", {"type": nonnegative_float, "default": PLANE["max_speed"],
                           "help": "vehicle |v| limit"}),
    Option("--max-acceleration", {"type": positive, "default": PLANE["max_acceleration"],
                                  "help": "vehicle |a| limit"}),
    Option("--response-time", {"type": positive, "default": PLANE["response_time"],
                               "help": "autopilot time constant of velocity tracking"}),
    Option("--min-separation", {"type": nonnegative_float, "default": PLANE["min_separation"],
                                "help": "least distance between vehicle centres"}),
    Option("--gamma", {"type": nonnegative_float, "default": PLANE["gamma"],
                       "help": "Case 2 gain"}),
    Option("--switch-period", {"type": positive, "default": PLANE["switch_period"],
                               "help": "Case 1: period of choosing a new target"}),
    Option("--t-final", {"type": positive, "default": PLANE["t_final"], "help": "final time T"}),
    Option("--dt", {"type": positive, "default": None,
                    "help": "time step, an upper bound (default: the largest divisor of the "
                    f"control period {PLANE['control_period']} with an advective CFL number "
                    "|a2| dt / h <= 1.25)"}),
    Option("--saves", {"type": int_at_least(2), "default": PLANE["saves"], "help": "saved times"}),
    Option("--outputs", {
        "choices": ("distributed", "averaged"), "default": "distributed",
        "help": "distributed: the paper's output c x on each support, gain C*; averaged: one "
        "output ∫ c_k x + v_k per vehicle, gain --gain"}),
    Option("--gain", {
        "choices": ("adjoint", "scaled", "kalman"), "default": "adjoint",
        "help": "with --outputs averaged: C*, --gain-scale times C*, or the reduced-rank "
        "Kalman-Bucy gain"}),
    Option("--gain-scale", {"type": positive, "default": 1.0,
                            "help": "with --gain scaled: kappa of kappa C*"}),
    Option("--initial-state", {
        "choices": ("paper", "prior"), "default": "paper",
        "help": "with --outputs averaged: 'paper', the blob is the true initial field, known "
        "to the filter as its prior's mean; 'prior', the honest prior: the true initial "
        "error is drawn from the prior (variance --prior-variance on the modes) around the "
        "estimate's start, so the Kalman gain's own variance is its expected error "
        "(simulate and animate draw it from jax.random.key(0), montecarlo and compare once "
        "per run)"}),
    Option("--modes", {"type": int_at_least(1), "nargs": 2, "default": list(PLANE["modes"]),
                       "metavar": ("KX", "KY"), "help": "Kalman gain: the lowest modes kept"}),
    Option("--process-noise", {"type": nonnegative_float, "default": PLANE["process_noise"],
                               "help": "Kalman gain: process noise intensity q"}),
    Option("--measurement-noise", {"type": positive, "default": PLANE["measurement_noise"],
                                   "help": "Kalman gain: measurement noise intensity r"}),
    Option("--prior-variance", {"type": nonnegative_float, "default": PLANE["prior_variance"],
                                "help": "Kalman gain: prior variance p0 of the initial error"}),
    Option("--knots", {"type": int_at_least(2), "default": PLANE["path_knots"],
                       "help": "designed: velocity knots over [0, T]"}),
    Option("--design-iterations", {"type": int_at_least(1),
                                   "default": PLANE_COMMANDS["design_iterations"],
                                   "help": "designed: Adam iterations"}),
    Option("--update-period", {"type": positive, "default": PLANE["update_period"],
                               "help": "rhc: time between re-plans (divides T)"}),
    Option("--horizon", {"type": positive, "default": PLANE["horizon"],
                         "help": "rhc: planning horizon (a multiple of --update-period)"}),
    Option("--rhc-iterations", {"type": int_at_least(1), "default": PLANE["rhc_iterations"],
                                "help": "rhc: Adam iterations per update"}),
    Option("--mobility-cost", {"type": nonnegative_float, "default": 0.0,
                               "help": "designed, rhc: weight of the vehicles' effort "
                               "∫ Σ|u|² dt (u: acceleration) added to ∫‖e‖² dt"}),
]  # fmt: skip
NOISE_HELP = (
    " The runs see process noise of intensity --process-noise (a smooth random field, "
    f"length scale {PLANE['length_scale']}) and output noise of intensity "
    "--measurement-noise (the Kalman gain's model is the same noise); designs use the "
    "noise-free model only, so the runs are out of sample."
)
ENSEMBLE = [
    Option("--runs", {"type": int_at_least(1), "default": 64, "help": "Monte Carlo runs"}),
    Option("--seed", {"type": int_at_least(0), "default": 0,
                      "help": "run i uses jax.random.split(key(seed), runs)[i]"}),
    Option("--chunk-size", {"type": int_at_least(1), "default": 16,
                            "help": "runs vmapped together"}),
    NO_PROGRESS,
    DEVICES,
]  # fmt: skip


def check_model(args: Namespace) -> None:
    """The rules on the model options alone, in plain Python: run before JAX is imported,
    with the messages of the constructors that apply them again (`jaxsense._rules`)."""
    if len(args.grid) > 2:
        raise ValueError(f"--grid={args.grid} is invalid: give N or NX NY")
    lx, ly = args.length
    check_plane_positions(args.positions, args.half_width, lx, ly)
    check_plane_separation(args.positions, args.min_separation)
    if args.dt is not None and args.dt > args.t_final:
        raise ValueError(f"dt={args.dt!r} is invalid: need None or 0 < dt <= t_final")
    if args.outputs == "distributed" and args.gain != "adjoint":
        raise ValueError(
            f"--gain={args.gain} is invalid with --outputs distributed: use "
            "--outputs averaged (the paper's distributed output has no Kalman gain)"
        )
    check_observer_options(args)


def check_observer_options(args: Namespace) -> None:
    """`--gain-scale` and `--initial-state` against the observer they belong to (`compare`
    chooses the observers itself: there `--initial-state` is its averaged observers')."""
    if args.gain_scale != 1.0 and args.gain != "scaled":
        raise ValueError(f"--gain-scale {args.gain_scale} is invalid: it needs --gain scaled")
    if args.initial_state != "prior":
        return
    if args.outputs != "averaged" and getattr(args, "observers", None) is None:
        raise ValueError(
            "--initial-state prior is invalid with --outputs distributed: the honest prior "
            "is the averaged outputs' filter's (use --outputs averaged)"
        )
    if args.prior_variance == 0:
        raise ValueError(
            "--initial-state prior is invalid with --prior-variance 0: the true initial "
            "error is drawn from the prior"
        )


def files(args: Namespace) -> list[str]:
    """The names the command that parsed `args` writes in its directory (its record's)."""
    return args.spec.files(args)


def scenario(args: Namespace, noise: bool = False):
    """The plane `Scenario` of the options (validated by its constructors; a designed
    policy's vehicles at rest, see `designed`), with `noise` a `PlaneNoise` of the
    options' intensities."""
    from ..plane import (
        Blob,
        ConstantWind,
        FixedGuidance,
        Grid,
        LyapunovGuidance,
        PlaneFilter,
        PlaneNoise,
        PlaneProcess,
        RadialSmoothedBox,
        Sensors,
        SolverSettings,
        Swirl,
        SwitchingGuidance,
        Vehicles,
    )  # fmt: skip

    if len(args.grid) > 2:
        raise ValueError(f"--grid={args.grid} is invalid: give N or NX NY")
    nx, ny = (args.grid * 2)[:2]
    lx, ly = args.length
    wind = ConstantWind(*args.wind) if args.swirl is None else Swirl(args.swirl)
    policy = {
        "fixed": FixedGuidance(),
        "designed": FixedGuidance(),
        "rhc": FixedGuidance(),
        "case1": SwitchingGuidance(switch_period=args.switch_period),
        "case2": LyapunovGuidance(args.gamma),
        "case2-reversed": LyapunovGuidance(args.gamma, reverse=True),
    }[args.policy]
    if args.outputs == "distributed" and args.gain != "adjoint":
        raise ValueError(
            f"--gain={args.gain} is invalid with --outputs distributed: use "
            "--outputs averaged (the paper's distributed output has no Kalman gain)"
        )
    filter_ = None
    solver = SolverSettings(args.dt)
    if args.outputs == "averaged" and (args.gain == "scaled" or args.initial_state == "prior"):
        # The scenario's AveragedOutputs (the PlaneFilter below runs the same code path):
        # its Kalman model is the runs' own noise, and the modes kept are the solver's.
        from .. import AveragedOutputs, Gain

        if args.gain == "kalman" and not noise:
            raise ValueError(
                "--initial-state prior with --gain kalman is invalid for a noise-free run: "
                "the Kalman gain's model is the runs' noise (use jaxsense plane montecarlo "
                "or compare)"
            )
        scale = args.gain_scale if args.gain == "scaled" else 1.0
        filter_ = AveragedOutputs(Gain(args.gain, scale), args.prior_variance, args.initial_state)
        solver = SolverSettings(args.dt, modes=tuple(args.modes))
    elif args.outputs == "averaged":
        filter_ = PlaneFilter(
            args.gain,
            tuple(args.modes),
            args.process_noise,
            args.measurement_noise,
            args.prior_variance,
        )
    from .. import Scenario

    return Scenario(
        Sensors(tuple(args.positions), RadialSmoothedBox(args.half_width)),
        PlaneProcess(args.diffusion, args.decay, wind, Blob(args.blob, args.blob_width)),
        Grid(nx, ny, lx, ly),
        policy,
        args.t_final,
        args.saves,
        solver,
        PlaneNoise(args.process_noise, args.measurement_noise) if noise else None,
        filter_,
        Vehicles(args.max_speed, args.max_acceleration, args.response_time, args.min_separation),
    )


def designed(args: Namespace, scenario_):
    """`(scenario, design)`: the scenario with the designed or receding-horizon plan as its
    policy (from the noise-free model), or unchanged (`design` None) for the other laws."""
    import sys

    import equinox as eqx
    from tqdm import tqdm

    from ..plane import optimal_path, receding_horizon

    if args.policy not in DESIGNED:
        return scenario_, None

    def progress(desc, unit):  # on stderr, hidden by --no-progress
        hide = getattr(args, "no_progress", False)
        return lambda items: tqdm(
            items, desc=desc, unit=unit, disable=hide, file=sys.stderr, leave=False
        )

    if args.policy == "designed":
        design = optimal_path(
            scenario_,
            knots=args.knots,
            iterations=args.design_iterations,
            mobility_cost=args.mobility_cost,
            progress=progress("designing the path", "step"),
        )
    else:
        design = receding_horizon(
            scenario_,
            update_period=args.update_period,
            horizon=args.horizon,
            iterations=args.rhc_iterations,
            mobility_cost=args.mobility_cost,
            progress=progress("receding-horizon plans", "update"),
        )
    return eqx.tree_at(lambda s: s.policy, scenario_, design.policy), design


def _design_fields(design) -> dict:
    if design is None:
        return {}
    return {
        "design": {
            "objective": float(design.objective),
            "history": [float(v) for v in design.history],
            "knot_velocities": design.policy.knot_velocities.tolist(),
            # the descent's stopping rule (None for a receding horizon's fixed steps)
            "converged": None if design.converged is None else bool(design.converged),
            "iterations": design.iterations,
        }
    }


def _config(args: Namespace) -> dict:
    # What names the command and where it writes are not the run's configuration.
    skip = {"command", "plane_command", "spec", "output", "out", "force", "fps", "mp4",
            "no_progress"}  # fmt: skip
    config = {k: v for k, v in vars(args).items() if k not in skip}
    config["positions"] = [list(p) for p in args.positions]
    config["blob"] = list(args.blob)
    # `--radius` became `--half-width` (one vocabulary with the line): the JSON keeps the
    # key it always had, beside the new one (JSON fields are a contract).
    config["radius"] = args.half_width
    return config


def _run(args: Namespace, save_fields: bool):
    from ..plane import simulate

    start = time.perf_counter()
    scenario_, design = designed(args, scenario(args))
    key = None
    if args.initial_state == "prior":  # the honest prior's draw of the initial error
        import jax

        key = jax.random.key(0)
    run = simulate(scenario_, save_fields=save_fields, key=key)
    run.error_norms.block_until_ready()
    wall = time.perf_counter() - start
    if int(run.result) != 0:
        raise RuntimeError(
            f"the planar solve failed (result code {int(run.result)}: "
            f"{'the state became non-finite' if int(run.result) == -1 else 'diffrax error'}); "
            f"try a smaller --dt than {scenario_.solver.dt:g}"
        )
    payload = {
        "config": _config(args),
        **run.to_json(),
        "solver": {
            "name": "plane ETDRK4 (modal diffusion exact, fixed step)",
            "dt": scenario_.solver.dt,
            "num_steps": int(run.num_steps),
            "grid": [scenario_.mesh.nx, scenario_.mesh.ny],
            "contacts": int(run.contacts),
            "result": int(run.result),
            "succeeded": True,
            "wall_time_s": wall,
        },
        **_design_fields(design),
    }
    return scenario_, run, payload


def simulate(args: Namespace, out) -> str:
    _, _, payload = _run(args, save_fields=False)
    if out is None:
        return json.dumps(payload, indent=1)
    out.json(args.output.name, payload)
    return ""


def animate(args: Namespace, out) -> str:
    import shutil
    import sys

    import numpy as np
    from tqdm import tqdm

    if args.mp4 and shutil.which("ffmpeg") is None:  # refused before the run
        raise ValueError("--mp4 needs ffmpeg on the PATH (the GIF needs only pillow)")

    from .. import plot
    from .._io import save_animation

    scenario_, run, payload = _run(args, save_fields=True)
    times, tracks = np.asarray(run.times), np.asarray(run.sensor_positions)
    extent = (scenario_.mesh.lx, scenario_.mesh.ly)
    radius = float(scenario_.sensors.shape.half_width)  # the disc's radius, as the plots draw it
    states, errors = np.asarray(run.states), np.asarray(run.errors)
    indices = np.linspace(0, len(times) - 1, 5).round().astype(int).tolist()
    title = f"jaxsense plane animate: {args.policy}, {layout_title(args, noise=False)}, noise-free"
    snapshots = plot.figure_plane_snapshots(
        times, states, errors, tracks, extent, radius, indices, title=title
    )
    figure, ax = plot.plt.subplots(figsize=(6, 4))
    curves = {args.policy: run.error_norms}
    if run.expected_error_norms is not None:
        curves["expected by the Kalman model, sqrt(tr(M P))"] = run.expected_error_norms
    plot.plot_curves(times, curves, ax, log=True)
    ax.set_ylabel("‖e(t)‖ (L2)")
    ax.set_title(f"‖e(t)‖ of the run ({args.policy}; nondimensional units)", fontsize="medium")
    figure.tight_layout()
    out.figures({"plane_snapshots.png": snapshots, "plane_error.png": figure})
    for suffix in (".gif", ".mp4") if args.mp4 else (".gif",):
        animation = plot.animate_plane(
            times, states, errors, tracks, extent, radius, fps=args.fps, title=title
        )
        with tqdm(desc=f"rendering plane_animation{suffix}", total=len(times), unit="frame",
                  disable=args.no_progress, file=sys.stderr) as bar:  # fmt: skip
            save_animation(
                out.directory / f"plane_animation{suffix}",
                animation,
                args.fps,
                progress=lambda frame, frames: bar.update(1),
            )
    out.json("plane_run.json", payload)
    return f"wrote {', '.join(files(args))} to {out.directory}"


def _ensemble(args: Namespace, scenario_, parts, label: str):
    """The ensemble of `scenario_` and its statistics, with a progress bar."""
    import sys

    from tqdm import tqdm

    from ..montecarlo import statistics
    from ..plane._montecarlo import run_ensemble

    bar = tqdm(desc=f"{label} runs", total=args.runs, unit="run", disable=args.no_progress,
               file=sys.stderr)  # fmt: skip

    def progress(starts):
        for first in starts:
            yield first
            bar.update(min(args.chunk_size, args.runs - first))

    ensemble = run_ensemble(
        scenario_,
        runs=args.runs,
        seed=args.seed,
        chunk_size=args.chunk_size,
        progress=progress,
        parts=parts,
        devices=args.devices,
    )
    bar.close()
    return ensemble, statistics(ensemble)


def _summary(stats) -> dict:
    """The scalar results of an ensemble, with standard errors."""
    import numpy as np

    ok = stats.runs - stats.failures
    final = stats.error_runs[:, -1]
    return {
        "runs": stats.runs,
        "failures": stats.failures,
        "integrated_squared_error_mean": float(stats.integrated_squared_error_mean),
        "integrated_squared_error_standard_error": float(
            stats.integrated_squared_error_std / np.sqrt(ok)
        ),
        "final_error_mean": float(np.nanmean(final)),
        "final_error_standard_error": float(np.nanstd(final, ddof=1) / np.sqrt(ok))
        if ok > 1
        else 0.0,
    }


def montecarlo(args: Namespace, out) -> str:
    from .. import plot

    start = time.perf_counter()
    scenario_, design = designed(args, scenario(args, noise=True))
    _, stats = _ensemble(args, scenario_, out.parts / args.policy, args.policy)
    wall = time.perf_counter() - start
    out.json(
        "plane_montecarlo.json",
        {
            "config": _config(args),
            "statistics": stats.as_dict(),
            **_summary(stats),
            **_design_fields(design),
            "wall_time_s": wall,
        },
    )
    figure, ax = plot.plt.subplots(figsize=(6, 4))
    _band(ax, stats, args.policy)
    ax.set_ylabel("‖e(t)‖ (L2)")
    ax.set_title(f"{args.runs} runs: mean and 5–95 % band")
    ax.legend()
    figure.tight_layout()
    out.figures({"plane_montecarlo.png": figure})
    return f"wrote {', '.join(files(args))} to {out.directory}"


def _band(ax, stats, name: str):
    from .. import plot

    (line,) = plot.plot_curves(stats.times, {name: stats.error_mean}, ax, legend=False)
    low, high = stats.quantile_levels.index(0.05), stats.quantile_levels.index(0.95)
    ax.fill_between(
        stats.times,
        stats.error_quantiles[low],
        stats.error_quantiles[high],
        color=line.get_color(),
        alpha=0.2,
        linewidth=0,
    )


def compare(args: Namespace, out) -> str:
    import numpy as np

    from .. import plot

    start = time.perf_counter()
    rows, skipped, curves = [], [], {}
    for observer in args.observers:
        outputs = "distributed" if observer == "distributed" else "averaged"
        gain = "kalman" if observer == "kalman" else "adjoint"
        base = {}
        for policy in args.policies:
            if policy == "case1" and observer != "distributed":
                skipped.append({"policy": policy, "observer": observer,
                                "reason": "Case 1 needs the distributed outputs"})  # fmt: skip
                continue
            # Each cell is a `plane montecarlo` run with these three options (a copy: the
            # command's own namespace stays as parsed).
            cell = Namespace(**{**vars(args), "outputs": outputs, "gain": gain, "policy": policy})
            if outputs == "distributed":  # --initial-state is the averaged observers'
                cell.initial_state = "paper"
            scenario_, design = designed(cell, scenario(cell, noise=True))
            label = f"{policy}, {observer}"
            _, stats = _ensemble(cell, scenario_, out.parts / f"{policy}-{observer}", label)
            row = {"policy": policy, "observer": observer, **_summary(stats)}
            if design is not None:
                row["design_objective"] = float(design.objective)
            base[policy] = stats.integrated_squared_error_runs
            curves[(policy, observer)] = stats
            rows.append(row)
        if "fixed" in base:  # paired differences: the same noise in every run
            for row in rows:
                if row["observer"] == observer:
                    diff = base[row["policy"]] - base["fixed"]
                    ok = np.isfinite(diff)
                    row["difference_from_fixed_mean"] = float(diff[ok].mean())
                    row["difference_from_fixed_standard_error"] = (
                        float(diff[ok].std(ddof=1) / np.sqrt(ok.sum())) if ok.sum() > 1 else 0.0
                    )
    wall = time.perf_counter() - start
    config = _config(args)
    for name in ("policy", "outputs", "gain"):
        config.pop(name, None)
    out.json(
        "plane_compare.json",
        {
            "config": config,
            "rows": rows,
            "skipped": skipped,
            "t": np.asarray(stats_times(curves)).tolist(),
            "error_mean": {f"{p}, {o}": s.error_mean.tolist() for (p, o), s in curves.items()},
            "wall_time_s": wall,
        },
    )
    out.text("plane_compare.md", compare_table(rows, args.runs))
    figure = plot.figure_plane_compare(
        stats_times(curves),
        {key: s.error_mean for key, s in curves.items()},
        runs=args.runs,
        title=f"jaxsense plane compare: {layout_title(args)}",
    )
    out.figures({"plane_compare.png": figure})
    return f"wrote {', '.join(files(args))} to {out.directory}"


def layout_title(args: Namespace, noise: bool = True) -> str:
    """The study's layout in one line, for a figure's title: the vehicles and where they
    start, the grid and (`noise`) the noise intensities."""
    m = len(args.positions)
    where = ", ".join(f"({x:g}, {y:g})" for x, y in args.positions)
    nx, ny = (args.grid * 2)[:2]
    text = f"{m} vehicle{'s' if m > 1 else ''} from {where}, {nx} × {ny} grid, T = {args.t_final:g}"
    if noise:
        text += f", q = {args.process_noise:g}, r = {args.measurement_noise:g}"
    return text


def stats_times(curves: dict):
    return next(iter(curves.values())).times


def compare_table(rows: list[dict], runs: int) -> str:
    """The comparison as a Markdown table (± one standard error over `runs` runs)."""
    lines = [
        f"Mean over {runs} noisy runs ± one standard error; Δ is the paired difference of "
        "∫‖e‖² dt from the fixed vehicles with the same observer and noise.",
        "",
        "| observer | policy | ∫‖e‖² dt | ‖e(T)‖ | Δ ∫‖e‖² dt vs fixed |",
        "|---|---|---|---|---|",
    ]
    for row in rows:
        diff = (
            f"{row['difference_from_fixed_mean']:+.3e} ± "
            f"{row['difference_from_fixed_standard_error']:.1e}"
            if "difference_from_fixed_mean" in row
            else "–"
        )
        lines.append(
            f"| {row['observer']} | {row['policy']} | "
            f"{row['integrated_squared_error_mean']:.4e} ± "
            f"{row['integrated_squared_error_standard_error']:.1e} | "
            f"{row['final_error_mean']:.4f} ± {row['final_error_standard_error']:.4f} | "
            f"{diff} |"
        )
    return "\n".join(lines) + "\n"


# --- the commands (cli/__init__.py builds the parser from these and runs the one given) -

GROUP = CommandGroup(
    ("plane",),
    "the plane: a 2D field watched by sensor vehicles (simulate, montecarlo, compare, animate)",
    "Diffusion-advection on a rectangle, sensor vehicles with speed and acceleration limits, "
    "the paper's laws as their commands (jaxsense.plane).",
)
COMMANDS = [
    CommandSpec(
        ("plane", "simulate"),
        "run one planar simulation and write JSON",
        "Run one simulation in the plane and write JSON with config, t, error_l2, "
        "sensor_positions ([K][m][2]), velocities, control_effort (∫ Σ|u|² dt so far), "
        "expected_error_l2 (Kalman gain: "
        "sqrt(tr(M P)) of its reduced covariance) and solver statistics (to stdout without "
        "--output).",
        [*MODEL,
         Option("--output", {"type": Path, "default": None, "help": "JSON file (default: stdout)"}),
         NO_PROGRESS, flag("--force", "overwrite an existing --output")],
        run=simulate, output="file", check=check_model,
    ),
    CommandSpec(
        ("plane", "montecarlo"),
        "a Monte Carlo ensemble of noisy planar runs",
        "Run --runs noisy simulations of one planar scenario and write "
        "plane_montecarlo.json (mean, standard deviation and quantiles of ||e(t)|| and of "
        "the tracks; the integrated squared error with its standard error) and "
        "plane_montecarlo.png. Finished chunks are kept: an interrupted run resumes."
        + NOISE_HELP,
        [*MODEL, *ENSEMBLE,
         Option("--out", {"type": Path, "default": Path("plane_montecarlo"),
                          "help": "output directory (created if missing, not its parent)"}),
         FORCE],
        run=montecarlo, check=check_model,
        files=lambda args: ["plane_montecarlo.json", "plane_montecarlo.png"],
    ),
    CommandSpec(
        ("plane", "compare"),
        "compare guidance laws and observers on the same noise",
        "Run every --policies x --observers pair on the same --runs noise samples (common "
        "random numbers) and write plane_compare.json, plane_compare.md (the table: "
        "integrated squared error and final error with standard errors, and the paired "
        "difference from the fixed vehicles) and plane_compare.png. Case 1 needs the "
        "distributed outputs and is skipped with the averaged observers." + NOISE_HELP,
        [*MODEL, *ENSEMBLE,
         Option("--policies", {"choices": POLICIES, "nargs": "+", "default": list(POLICIES),
                               "help": "guidance laws (--policy is ignored)"}),
         Option("--observers", {"choices": OBSERVERS, "nargs": "+", "default": list(OBSERVERS),
                                "help": "distributed outputs with C*, or averaged outputs "
                                "with C* (adjoint) or the Kalman gain (--outputs and --gain "
                                "are ignored)"}),
         Option("--out", {"type": Path, "default": Path("plane_compare"),
                          "help": "output directory (created if missing, not its parent)"}),
         FORCE],
        run=compare, check=check_model,
        files=lambda args: ["plane_compare.json", "plane_compare.md", "plane_compare.png"],
    ),
    CommandSpec(
        ("plane", "animate"),
        "animate one planar run: field, estimate, error and vehicle tracks",
        "Run one simulation in the plane and write plane_animation.gif (and .mp4 with "
        "--mp4, through ffmpeg), plane_snapshots.png (field, estimate and error at five "
        "times), plane_error.png (||e(t)||) and plane_run.json.",
        [*MODEL,
         Option("--out", {"type": Path, "default": Path("plane"),
                          "help": "output directory (created if missing, not its parent)"}),
         Option("--fps", {"type": int_at_least(1), "default": 10, "help": "frames per second"}),
         flag("--mp4", "also write plane_animation.mp4 (needs ffmpeg)"),
         NO_PROGRESS, FORCE],
        run=animate, check=check_model,
        files=lambda args: [*ANIMATION_FILES, *(["plane_animation.mp4"] if args.mp4 else [])],
    ),
]  # fmt: skip
