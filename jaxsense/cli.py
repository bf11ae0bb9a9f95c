"""Command line: `jaxsense reproduce` and `jaxsense simulate`.

Argument errors exit with status 2 and one line on stderr; solver failures with status 1.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path

from . import __version__
from ._defaults import GUIDANCE_POLICIES, POLICIES, SENSOR_LAYOUTS, DesignSettings, StudyConfig
from ._io import save_npz, write_text

DEFAULTS = StudyConfig()


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line, without the usage block."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


class _Defaults(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    pass


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0 or value != value or value in (float("inf"),):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number > 0")
    return value


def _finite_float(text: str) -> float:
    value = float(text)
    if value != value or abs(value) == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def _nonnegative_float(text: str) -> float:
    value = _finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is negative")
    return value


def _int_at_least(lowest: int):
    def parse(text: str) -> int:
        value = int(text)
        if value < lowest:
            raise argparse.ArgumentTypeError(f"{text!r} is below the minimum {lowest}")
        return value

    return parse


MODEL_OPTIONS = (
    "t_final", "gamma", "switch_period", "search_points", "elements", "quadrature", "saves",
    "half_width", "diffusion", "advection", "decay", "solver", "rtol", "atol", "max_speed",
    "model_elements",
)  # fmt: skip
NOISE_OPTIONS = ("process_noise", "measurement_noise", "noise_step", "sample_window", "seed")
_KINDS = {
    "positive": _positive_float,
    "finite": _finite_float,
    "nonnegative": _nonnegative_float,
}


_OPTION_META = {f.name: f.metadata for f in dataclasses.fields(StudyConfig)}


def _add_config_option(p: argparse.ArgumentParser, name: str, default=None, help=None) -> None:
    """`--name` from the `StudyConfig` field `name`: its type, range, default and help."""
    meta = _OPTION_META[name]
    kind = meta["kind"]
    options: dict = {
        "default": getattr(DEFAULTS, name) if default is None else default,
        "help": meta["help"] if help is None else help,
    }
    if kind == "choice":
        options["choices"] = meta["choices"]
    elif kind == "integer":
        options["type"] = int if meta["minimum"] is None else _int_at_least(meta["minimum"])
    else:
        options["type"] = _KINDS[kind]
    p.add_argument(f"--{name.replace('_', '-')}", **options)


def _add_model_options(p: argparse.ArgumentParser) -> None:
    for name in MODEL_OPTIONS:
        _add_config_option(p, name)


def _add_noise_options(p: argparse.ArgumentParser, *, noisy_by_default: bool) -> None:
    for name in NOISE_OPTIONS:
        if name in ("process_noise", "measurement_noise") and not noisy_by_default:
            help = _OPTION_META[name]["help"] + " (0 and 0: noise-free)"
            _add_config_option(p, name, default=0.0, help=help)
        else:
            _add_config_option(p, name)


OUTPUT_MODELS = ("distributed", "averaged")
GAINS = ("adjoint", "scaled", "kalman")  # jaxsense.GAINS, without importing JAX
FILTER_PRIOR_VARIANCE = 0.01  # compare --gain: FilterComparisonSettings.prior_variance


def _add_filter_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--outputs",
        choices=OUTPUT_MODELS,
        default="distributed",
        help="measurement model: the paper's distributed output y = c x + d v, or one "
        "averaged scalar output per sensor, y_k = ∫ c_k x + v_k (the filters' model; see "
        "docs/optimal_filtering.md)",
    )
    _add_gain_options(
        p,
        gain_help="observer gain: C* (the paper's), --gain-scale times C*, or the Kalman-Bucy "
        "gain Pi C* / r (scaled and kalman need --outputs averaged)",
        prior_variance=0.0,
    )


def _add_gain_options(p: argparse.ArgumentParser, *, gain_help: str, prior_variance: float):
    p.add_argument("--gain", choices=GAINS, default="adjoint", help=gain_help)
    p.add_argument("--gain-scale", type=_positive_float, default=1.0, help="kappa of --gain scaled")
    p.add_argument(
        "--prior-variance",
        type=_nonnegative_float,
        default=prior_variance,
        help="variance of the Gaussian prior Sigma_0 on the initial error (squared-exponential "
        "field; 0: the initial error is known)",
    )
    p.add_argument(
        "--prior-length-scale",
        type=_positive_float,
        default=0.1,
        help="length scale of the prior's squared-exponential covariance",
    )


def _filter_gain(args):
    """The `Gain` of the options (`None`: the paper's distributed-output observer)."""
    if args.outputs == "distributed":
        if args.gain != "adjoint" or args.prior_variance > 0:
            raise ValueError(
                f"--gain {args.gain} with --prior-variance {args.prior_variance} is invalid "
                "with --outputs distributed: the paper's output noise d v has a rank-one "
                "covariance, so R^-1 (and a Kalman or prior-weighted gain) does not exist; "
                "use --outputs averaged"
            )
        return None
    policies = args.policy if isinstance(args.policy, list) else [args.policy]
    switched = [policy for policy in policies if policy.startswith("case1")]
    if switched:
        allowed = [p for p in GUIDANCE_POLICIES if not p.startswith("case1")]
        raise ValueError(
            f"--policy {' '.join(switched)} is invalid with --outputs averaged: Case 1 jumps to "
            "the largest distributed output error, which averaged outputs do not measure; "
            f"give --policy from {allowed}"
        )
    return _gain(args)


def _gain(args):
    """The `Gain` of `--gain` and `--gain-scale` (the scale only with `--gain scaled`)."""
    if args.gain != "scaled" and args.gain_scale != 1.0:
        raise ValueError(f"--gain-scale {args.gain_scale} is invalid: it needs --gain scaled")
    from ._filtering import Gain

    return Gain(args.gain, args.gain_scale)


# The default --policy lists; argparse keeps the default object itself, so `is` tells
# whether --policy was given.
MONTECARLO_POLICIES = list(POLICIES)
SWEEP_POLICIES = ["fixed", "case1", "case2"]


def _chosen_policies(args, default: list[str]) -> list[str]:
    """`--policy` as given; not given, the default list, without Case 1 for a filter (which
    cannot run it: see `_filter_gain`)."""
    if args.policy is default and args.outputs == "averaged":
        return [policy for policy in default if not policy.startswith("case1")]
    return list(args.policy)


def _filter_fields(args) -> dict:
    """The filter options as written to the JSON config."""
    names = ("outputs", "gain", "gain_scale", "prior_variance", "prior_length_scale")
    return {name: getattr(args, name) for name in names}


def _prior(args, mesh):
    """`Sigma_0` of `--prior-variance` and `--prior-length-scale` (`None` for variance 0)."""
    if args.prior_variance == 0:
        return None
    from ._filtering import squared_exponential_prior

    return squared_exponential_prior(mesh, args.prior_variance, args.prior_length_scale)


def _bars(args):
    """Progress bars on stderr, `progress(items, desc)`, hidden by `--no-progress`."""
    from tqdm import tqdm

    def bars(items, desc):
        return tqdm(items, desc=desc, disable=args.no_progress, file=sys.stderr, leave=False)

    return bars


def _config(args) -> StudyConfig:
    """The `StudyConfig` of the parsed options (the others keep their defaults)."""
    given = {name: getattr(args, name) for name in _OPTION_META if hasattr(args, name)}
    return dataclasses.replace(DEFAULTS, **given)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="jaxsense",
        description="Estimation of PDE-governed fields with mobile sensors "
        "(Demetriou & Hussein 2009), in JAX.",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    rep = sub.add_parser(
        "reproduce",
        formatter_class=_Defaults,
        help="run the paper's section-4 study and write Figures 4.1-4.5 and summary.json",
        description="Run the section-4 study (one sensor at 0.5; two at 0.475 and 0.525; "
        "fixed, Case 1, Case 2 and the reversed-sign Case 2) with the paper's values and "
        "documented defaults; write fig4_1.png ... fig4_5.png, fig2_1.png, "
        "fig_space_time_*.png (e(xi, t) with the sensor tracks), "
        "fig_case2_direction.png, fig_quadrature.png and summary.json.",
    )
    rep.add_argument(
        "--out",
        type=Path,
        default=Path("reproduction"),
        help="output directory (created if missing)",
    )
    rep.add_argument("--force", action="store_true", help="overwrite existing output files")
    rep.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    rep.add_argument(
        "--noise",
        action="store_true",
        help="also run the noisy variant of the study (Monte Carlo; writes "
        "fig4_2_noisy.png, fig4_4_noisy.png, fig4_5_noisy.png)",
    )
    _add_config_option(rep, "runs", help="Monte Carlo runs per policy and layout for --noise")
    _add_model_options(rep)
    _add_noise_options(rep, noisy_by_default=True)
    rep.set_defaults(func=_reproduce)

    cmp = sub.add_parser(
        "compare",
        formatter_class=_Defaults,
        help="fair comparison of the paper's laws with optimised and receding-horizon guidance",
        description="For one sensor at 0.5 and two at 0.475/0.525, with every moving policy "
        "limited to --max-speed: fixed sensors (initial and optimal placement), Case 1 "
        "(period dxi/v_max), Case 2 as printed and reversed (saturated), the optimal "
        "open-loop path (from the initial positions and from the optimal placement) and "
        "receding-horizon guidance; noise-free and over a Monte Carlo "
        "ensemble. Writes comparison.json, comparison.md and figures.",
    )
    cmp.add_argument("--out", type=Path, default=Path("comparison"), help="output directory")
    cmp.add_argument("--force", action="store_true", help="overwrite existing output files")
    cmp.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    cmp.add_argument("--no-noise", action="store_true", help="skip the noisy comparison")
    cmp.add_argument(
        "--layout",
        choices=list(SENSOR_LAYOUTS),
        nargs="+",
        default=list(SENSOR_LAYOUTS),
        help="sensor layouts to compare (the paper's two)",
    )
    _add_config_option(cmp, "runs", help="Monte Carlo runs per policy and layout")
    cmp.add_argument(
        "--placement-iterations",
        type=_int_at_least(1),
        default=DesignSettings.placement_iterations,
        help="Adam iterations per placement start",
    )
    cmp.add_argument(
        "--path-iterations",
        type=_int_at_least(1),
        default=DesignSettings.path_iterations,
        help="Adam iterations of the open-loop path",
    )
    _add_gain_options(
        cmp,
        gain_help="adjoint: the paper's comparison above (distributed outputs, C*). scaled or "
        "kalman: the filter comparison of docs/optimal_filtering.md instead (averaged "
        "outputs, an honest prior, that gain beside C*: designs, a v_max sweep, placements "
        "certified by a grid, rankings at n = 40/80/160, and --runs test draws scored out "
        "of sample after tuning on --train-runs draws)",
        prior_variance=FILTER_PRIOR_VARIANCE,
    )
    cmp.add_argument(
        "--max-speeds",
        type=_positive_float,
        nargs="+",
        default=None,
        metavar="V",
        help="also sweep the speed limit (noise-free): Case 1 both ways, the tuned Case 2, the "
        "optimal path from the placement and the receding horizon at every V (the paper "
        "comparison: comparison_speeds.png and speed_sweep in comparison.json); with --gain "
        "scaled or kalman, the speeds of the filter comparison's sweep (default there "
        "0.05 0.1 0.2 0.4 2)",
    )
    cmp.add_argument(
        "--train-runs",
        type=_int_at_least(2),
        default=32,
        help="filter comparison: training draws on which kappa and gamma are chosen",
    )
    _add_model_options(cmp)
    _add_noise_options(cmp, noisy_by_default=True)
    cmp.set_defaults(func=_compare)

    sim = sub.add_parser(
        "simulate",
        formatter_class=_Defaults,
        help="run one simulation and write JSON",
        description="Run one simulation and write JSON with config, t, error_l2, "
        "sensor_positions and solver statistics (to stdout without --output).",
    )
    sim.add_argument(
        "--policy",
        choices=GUIDANCE_POLICIES,
        default="fixed",
        help="guidance policy: fixed sensors, Case 1 (3.5), Case 2 (3.16) as "
        "printed, Case 2 with the sign reversed, Case 1 with no jump longer than "
        "--max-speed x --switch-period (case1-window; at the defaults that is dxi, the "
        "paper's Case 1), or receding-horizon gradient guidance (rhc: plans on the "
        "expected error, |v| <= --max-speed)",
    )
    sim.add_argument(
        "--sensors",
        type=_finite_float,
        nargs="+",
        default=[0.5],
        metavar="S",
        help="initial sensor centres in [dxi, l - dxi]",
    )
    sim.add_argument("--output", type=Path, default=None, help="JSON file (default: stdout)")
    sim.add_argument("--force", action="store_true", help="overwrite an existing --output")
    _add_filter_options(sim)
    sim.add_argument(
        "--expected",
        action="store_true",
        help="also write expected_error_l2 (sqrt tr(M P) at every save) and "
        "integrated_expected_squared_error (needs a policy that does not read the measurements)",
    )
    _add_model_options(sim)
    _add_noise_options(sim, noisy_by_default=False)
    sim.set_defaults(func=_simulate)

    mc = sub.add_parser(
        "montecarlo",
        formatter_class=_Defaults,
        help="Monte Carlo ensemble of noisy runs: statistics and plots",
        description="Run R noisy simulations per policy (vmapped over seeds, in chunks) and "
        "write montecarlo.json and montecarlo.npz (mean, standard deviation and quantiles "
        "of ||e(t)|| and of the sensor paths) and the plots montecarlo_error.png and "
        "montecarlo_paths.png. With --outputs averaged the runs are of the filter of --gain "
        "(with --prior-variance, each from its own draw of the initial error).",
    )
    mc.add_argument(
        "--policy",
        choices=GUIDANCE_POLICIES,
        nargs="+",
        default=MONTECARLO_POLICIES,
        help="policies to compare (with --outputs averaged the default leaves out case1, "
        "which a filter cannot run)",
    )
    mc.add_argument(
        "--sensors",
        type=_finite_float,
        nargs="+",
        default=[0.5],
        metavar="S",
        help="initial sensor centres in [dxi, l - dxi]",
    )
    _add_config_option(mc, "runs", help="number R of runs per policy")
    mc.add_argument(
        "--chunk-size",
        type=_int_at_least(1),
        default=64,
        help="runs vmapped together (memory grows with it)",
    )
    mc.add_argument(
        "--out", type=Path, default=Path("montecarlo"), help="output directory (created if missing)"
    )
    mc.add_argument("--force", action="store_true", help="overwrite existing output files")
    mc.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    _add_filter_options(mc)
    _add_model_options(mc)
    _add_noise_options(mc, noisy_by_default=True)
    mc.set_defaults(func=_montecarlo)

    sw = sub.add_parser(
        "sweep",
        formatter_class=_Defaults,
        help="sensor-count and gain sweeps in one compiled, vmapped call",
        description="For each policy, simulate m = 1 ... --max-sensors evenly spaced sensors "
        "(padded slots with an active mask), crossed with --gammas (Case 2) and "
        "--switch-periods (Case 1) when given, all in one compiled call; write sweep.json, "
        "sweep.npz, sweep_sensor_count.png and, with gains, sweep_gains.png. With --outputs "
        "averaged every member is a (noise-free) run of the filter of --gain.",
    )
    sw.add_argument(
        "--policy",
        choices=GUIDANCE_POLICIES,
        nargs="+",
        default=SWEEP_POLICIES,
        help="policies to sweep (with --outputs averaged the default leaves out case1, which "
        "a filter cannot run)",
    )
    sw.add_argument(
        "--max-sensors", type=_int_at_least(1), default=8, help="largest sensor count M"
    )
    sw.add_argument(
        "--gammas",
        type=_nonnegative_float,
        nargs="+",
        default=None,
        help="Case 2 gains to cross with the sensor counts",
    )
    sw.add_argument(
        "--switch-periods",
        type=_positive_float,
        nargs="+",
        default=None,
        help="Case 1 periods to cross with the sensor counts",
    )
    sw.add_argument(
        "--shard", action="store_true", help="split each batch over all JAX devices (jax.sharding)"
    )
    sw.add_argument(
        "--out", type=Path, default=Path("sweep"), help="output directory (created if missing)"
    )
    sw.add_argument("--force", action="store_true", help="overwrite existing output files")
    _add_filter_options(sw)
    for name in ("process_noise", "measurement_noise"):
        help = _OPTION_META[name]["help"] + " of the filters' model (--outputs averaged only: "
        _add_config_option(sw, name, help=help + "it sets their gains; the runs are noise-free)")
    _add_model_options(sw)
    sw.set_defaults(func=_sweep)
    return parser


def _refuse_overwrite(paths, force: bool) -> None:
    existing = [str(p) for p in paths if p.exists()]
    if existing and not force:
        raise FileExistsError(
            f"refusing to overwrite {', '.join(existing)}; pass --force to replace"
        )


def _prepare_output(out: Path, names, force: bool, option: str = "--out") -> None:
    """Before any compute: `out` must be a writable directory (or creatable), and none of
    the files `names` in it may be overwritten without `--force`."""
    from ._io import check_writable_directory

    check_writable_directory(option, out)
    _refuse_overwrite([out / name for name in names], force)


def _save_figures(out: Path, figures: dict) -> None:
    from ._io import save_figure

    for name, fig in figures.items():
        save_figure(out / name, fig)


def _simulate(args) -> int:
    import jax

    from ._simulate import simulate
    from .paper import check_success, make_scenario

    if args.output is not None:
        _prepare_output(args.output.parent, [args.output.name], args.force, "--output")
    config = _config(args)
    gain = _filter_gain(args)
    noisy = config.process_noise > 0 or config.measurement_noise > 0
    # The filters need the intensities even for a noise-free run (they set the gains).
    scenario = make_scenario(args.sensors, args.policy, config, noisy=noisy or gain is not None)
    key = jax.random.key(config.seed) if noisy else None
    prior = _prior(args, scenario.mesh)
    if args.expected:
        from ._covariance import check_predictable

        check_predictable(scenario)  # before the run: refuse early
    start = time.perf_counter()
    if gain is None:
        trajectory = simulate(scenario, key, throw=False)
        solver_name = "general_shark (fixed step)" if noisy else config.solver
    else:
        from ._filtering import simulate_filter

        trajectory = simulate_filter(scenario, gain, key, prior=prior)
        solver_name = "exponential_euler_maruyama (fixed step)" if noisy else "diagonal_etdrk4"
    trajectory.error_norms.block_until_ready()
    wall = time.perf_counter() - start
    check_success(trajectory, f"policy {args.policy}")
    payload = {
        "config": {
            "policy": args.policy,
            "sensors": list(args.sensors),
            "noisy": noisy,
            **_filter_fields(args),
            **config.as_dict(),
        },
        "t": trajectory.times.tolist(),
        "error_l2": trajectory.error_norms.tolist(),
        "sensor_positions": trajectory.sensor_positions.tolist(),
        "integrated_squared_error": float(trajectory.integrated_squared_error),
        "solver": {
            "name": solver_name,
            "rtol": config.rtol,
            "atol": config.atol,
            "num_steps": int(trajectory.num_steps),
            "num_rejected_steps": int(getattr(trajectory, "num_rejected_steps", 0)),
            "result": int(trajectory.result),
            "succeeded": bool(trajectory.succeeded),
            "wall_time_s": wall,
        },
    }
    if args.expected:
        payload |= _expected_fields(scenario, gain, prior)
    text = json.dumps(payload, indent=1)
    if args.output is None:
        print(text)
    else:
        write_text(args.output, text + "\n")
    return 0


def _expected_fields(scenario, gain, prior) -> dict:
    """`expected_error_l2` (sqrt tr(M P) at the saves) and its time integral."""
    import numpy as np

    if gain is None:
        from ._simulate import expected_error

        result = expected_error(scenario, throw=False)
    else:
        from ._filtering import filter_error

        result = filter_error(scenario, gain, prior=prior, throw=False)
    if int(result.result) != 0:
        raise RuntimeError(f"the expected-error solve failed (result {int(result.result)})")
    return {
        "expected_error_l2": np.sqrt(np.maximum(result.expected_squared_errors, 0.0)).tolist(),
        "integrated_expected_squared_error": float(result.integrated_expected_error),
    }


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
MONTECARLO_FILES = (
    "montecarlo.json",
    "montecarlo.npz",
    "montecarlo_error.png",
    "montecarlo_paths.png",
)


# Finished chunks of a long run, kept in the output directory until the run completes;
# the same command run again resumes from them.
PARTS = ".parts"


def _montecarlo(args) -> int:
    import numpy as np
    from tqdm import tqdm

    from . import montecarlo, paper, plot
    from ._filtering import _check as filter_check

    args.policy = _chosen_policies(args, MONTECARLO_POLICIES)
    out: Path = args.out
    _prepare_output(out, MONTECARLO_FILES, args.force)
    config = _config(args)
    if config.process_noise == 0 and config.measurement_noise == 0:
        raise ValueError("--process-noise and --measurement-noise are both 0: nothing is random")
    gain = _filter_gain(args)
    scenarios = {
        policy: paper.make_scenario(args.sensors, policy, config, noisy=True)
        for policy in args.policy
    }
    prior = _prior(args, next(iter(scenarios.values())).mesh)
    for scenario in scenarios.values():  # every check before the first run
        if gain is not None:
            filter_check(scenario, gain, prior)
        montecarlo.check_ensemble(scenario, args.runs, args.chunk_size, gain)
    start = time.perf_counter()
    stats = {}
    for policy, scenario in scenarios.items():
        chunks = tqdm(
            desc=f"{policy} runs",
            total=args.runs,
            unit="run",
            disable=args.no_progress,
            file=sys.stderr,
        )

        def progress(starts, bar=chunks):
            for first in starts:
                yield first
                bar.update(min(args.chunk_size, args.runs - first))

        ensemble = montecarlo.run_ensemble(
            scenario,
            runs=args.runs,
            seed=config.seed,
            chunk_size=args.chunk_size,
            progress=progress,
            parts=out / PARTS / policy,
            gain=gain,
            prior=prior,
        )
        chunks.close()
        stats[policy] = montecarlo.statistics(ensemble)
    wall = time.perf_counter() - start
    layout = f"sensors at {list(args.sensors)}"
    out.mkdir(parents=True, exist_ok=True)
    payload = {
        "config": {
            "policies": list(args.policy),
            "sensors": list(args.sensors),
            "chunk_size": args.chunk_size,
            **_filter_fields(args),
            **config.as_dict(),
        },
        "statistics": paper.summarise_noisy({layout: stats})[layout],
        "wall_time_s": wall,
    }
    write_text(out / "montecarlo.json", json.dumps(payload, indent=1) + "\n")
    arrays = {"times": np.asarray(next(iter(stats.values())).times)}
    for policy, st in stats.items():
        for name in montecarlo.PROFILE_FIELDS:
            arrays[f"{policy}/{name}"] = np.asarray(getattr(st, name))
    save_npz(out / "montecarlo.npz", arrays)
    # (the paper observer's ensemble keeps the title of the noisy Figure 4.2)
    titled = {} if gain is None else {"title": f"State error norms, {args.gain} gain, under noise"}
    figures = {
        "montecarlo_error.png": plot.figure_noisy_error_norms({layout: stats}, **titled),
        "montecarlo_paths.png": plot.figure_noisy_paths(
            {layout: stats},
            [p for p in args.policy if p != "fixed"],
            "Sensor paths under noise (mean, 5-95 % band)",
        ),
    }
    _save_figures(out, figures)
    shutil.rmtree(out / PARTS, ignore_errors=True)
    print(
        f"wrote {', '.join(MONTECARLO_FILES)} to {out}: {args.runs} runs per policy, "
        f"{len(stats)} policies in {wall:.0f} s"
    )
    return 0


SWEEP_FILES = ("sweep.json", "sweep.npz", "sweep_sensor_count.png", "sweep_gains.png")


def _sweep(args) -> int:
    import jax

    from . import paper, plot, sweep
    from ._filtering import _check as filter_check

    args.policy = _chosen_policies(args, SWEEP_POLICIES)
    out: Path = args.out
    _prepare_output(out, SWEEP_FILES, args.force)
    config = _config(args)
    if config.length - 2 * config.half_width <= 0:
        raise ValueError(f"--half-width={config.half_width} leaves no admissible position")
    observer_gain = _filter_gain(args)
    if observer_gain is None:
        for name in ("process_noise", "measurement_noise"):
            if getattr(config, name) != getattr(DEFAULTS, name):
                option = "--" + name.replace("_", "-")
                raise ValueError(
                    f"{option} {getattr(config, name)} is invalid with --outputs distributed: "
                    "the paper's sweep is noise-free (the intensities set the filters' gains, "
                    "with --outputs averaged)"
                )
    batches, coords, gains = {}, {}, {}
    for policy in args.policy:
        axes = {}
        if policy.startswith("case2") and args.gammas:
            axes["gamma"] = args.gammas
        if policy.startswith("case1") and args.switch_periods:
            axes["switch_period"] = args.switch_periods
        base = paper.make_scenario(
            [0.5 * config.length], policy, config, noisy=observer_gain is not None
        )
        if observer_gain is not None:  # every policy checked before any run
            filter_check(base, observer_gain, _prior(args, base.mesh))
        batches[policy], coords[policy] = sweep.grid(base, axes, max_sensors=args.max_sensors)
        gains[policy] = next(iter(axes), None)
    sizes = {policy: sweep.batch_size(b) for policy, b in batches.items()}
    if args.shard:
        mesh = sweep.device_mesh()
        batches = {
            p: sweep.shard(sweep.pad(b, mesh.devices.size)[0], mesh) for p, b in batches.items()
        }
    start = time.perf_counter()
    if observer_gain is None:
        trajectories = sweep.run_many(batches)
    else:
        prior = _prior(args, next(iter(batches.values())).mesh)
        trajectories = sweep.run_many(batches, gain=observer_gain, prior=prior)
    jax.block_until_ready(trajectories)
    wall = time.perf_counter() - start

    out.mkdir(parents=True, exist_ok=True)
    arrays, members, count_table, gain_table = {}, {}, {}, {}
    for policy, tr in trajectories.items():
        gain = gains[policy]
        default = None if gain is None else getattr(config, gain)
        tables = sweep.tabulate(policy, tr, coords[policy], sizes[policy], gain, default)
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
    save_npz(out / "sweep.npz", arrays)
    payload = {
        "config": {
            "policies": list(args.policy),
            "max_sensors": args.max_sensors,
            "gammas": args.gammas,
            "switch_periods": args.switch_periods,
            "placement": "evenly spaced in [dxi, l - dxi]",
            "shard": args.shard,
            "devices": jax.device_count(),
            **_filter_fields(args),
            **config.as_dict(),
        },
        "members": members,
        "sensor_count_table": count_table,
        "compiled_calls": 1,
        "wall_time_s": wall,
    }
    write_text(out / "sweep.json", json.dumps(payload, indent=1) + "\n")
    figures = {"sweep_sensor_count.png": plot.figure_sensor_count(count_table)}
    if gain_table:
        figures["sweep_gains.png"] = plot.figure_gain_sweep(gain_table)
    _save_figures(out, figures)
    total = sum(sizes.values())
    print(
        f"swept {total} members ({', '.join(f'{p}: {n}' for p, n in sizes.items())}) in one "
        f"compiled call, {wall:.0f} s; wrote {', '.join(sorted(figures))} and sweep.json/npz "
        f"to {out}"
    )
    return 0


def _reproduce(args) -> int:
    import jax
    from tqdm import tqdm

    from . import paper, plot

    out: Path = args.out
    _prepare_output(out, REPRODUCTION_FILES + (NOISY_FILES if args.noise else ()), args.force)
    config = _config(args)
    paper.check_config(
        config, SENSOR_LAYOUTS.values(), POLICIES, noisy=args.noise, runs=config.runs
    )

    def progress(items, desc):
        return tqdm(items, desc=desc, unit="run", disable=args.no_progress, file=sys.stderr)

    start = time.perf_counter()
    results = paper.run_study(config, progress=lambda it: progress(it, "section-4 runs"))
    quadrature = paper.quadrature_study(
        config, progress=lambda it: progress(it, "quadrature study")
    )
    velocity_map = paper.case2_velocity_map(config)
    sensitivity = paper.sensitivity_study(
        config, progress=lambda it: progress(it, "sensitivity study")
    )
    extra = paper.summarise_diagnostics(quadrature, velocity_map, sensitivity)
    summary = paper.summarise(config, results, extra)

    out.mkdir(parents=True, exist_ok=True)
    one = results["one sensor"]["fixed"]["scenario"]
    figures = {
        "fig2_1.png": plot.figure_2_1(one.sensors, 0.5 * config.length, config.length),
        "fig4_1.png": plot.figure_4_1(one),
        "fig4_2.png": plot.figure_4_2(results),
        "fig4_3.png": plot.figure_4_3(results, config.profile_times),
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
    _save_figures(out, figures)
    if args.noise:
        noisy = paper.run_noisy_study(
            config, progress=lambda it: progress(it, "noisy study"), parts=out / PARTS
        )
        summary["noisy"] = {
            "runs": config.runs,
            "seed": config.seed,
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
        _save_figures(out, noisy_figures)
        figures.update(noisy_figures)
    summary["wall_time_s"] = time.perf_counter() - start
    summary["versions"] = {"jax": jax.__version__, "jaxsense": __version__}
    write_text(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    shutil.rmtree(out / PARTS, ignore_errors=True)
    print(
        f"wrote {len(figures)} figures and summary.json to {out} in {summary['wall_time_s']:.0f} s"
    )
    return 0


COMPARISON_FILES = (
    "comparison.json",
    "comparison.md",
    "comparison_ratios.png",
    "comparison_noise_free.png",
    "comparison_noisy.png",
    "comparison_designs.png",
)


def _compare(args) -> int:
    import jax
    import matplotlib.pyplot as plt

    from . import comparison, paper, plot

    if args.gain != "adjoint":
        return _compare_filters(args)
    if args.gain_scale != 1.0 or args.prior_variance != FILTER_PRIOR_VARIANCE:
        raise ValueError(
            "--gain-scale and --prior-variance are invalid with --gain adjoint: they belong "
            "to the filter comparison (--gain scaled or kalman)"
        )
    out: Path = args.out
    names = [n for n in COMPARISON_FILES if not (args.no_noise and n == "comparison_noisy.png")]
    if args.max_speeds:
        names.append("comparison_speeds.png")
    _prepare_output(out, names, args.force)
    config = _config(args)
    layouts = {name: SENSOR_LAYOUTS[name] for name in args.layout}
    paper.check_config(
        config, layouts.values(), GUIDANCE_POLICIES, noisy=not args.no_noise, runs=config.runs
    )
    comparison.check_laws(
        config, layouts.values(), noisy=not args.no_noise, speeds=args.max_speeds or ()
    )
    settings = DesignSettings(
        placement_iterations=args.placement_iterations, path_iterations=args.path_iterations
    )
    if config.model_elements > config.elements:
        raise ValueError(
            f"--model-elements={config.model_elements} is invalid: the design model may not "
            f"be finer than the evaluation mesh (--elements={config.elements})"
        )

    progress = _bars(args)
    start = time.perf_counter()
    results = comparison.run_comparison(
        config,
        settings,
        layouts=layouts,
        noisy=not args.no_noise,
        progress=progress,
        parts=out / PARTS,
    )
    summary = comparison.summarise_comparison(config, results)
    summary["design_settings"] = dataclasses.asdict(settings)
    if args.max_speeds:
        placements = {
            layout: entry["designs"]["placement"]["positions"]
            for layout, entry in results["noise-free"].items()
        }  # the comparison's noise-free placement: it does not depend on v_max
        summary["speed_sweep"] = comparison.speed_sweep(
            config,
            settings,
            layouts=layouts,
            speeds=args.max_speeds,
            placements=placements,
            progress=progress,
        )
    out.mkdir(parents=True, exist_ok=True)
    figures = {"comparison_noise_free.png": plot.figure_comparison(summary, "noise-free")}
    if not args.no_noise:
        figures["comparison_noisy.png"] = plot.figure_comparison(summary, "noisy")
    ratios, ax = plt.subplots(figsize=(10, 5))
    plot.plot_comparison_ratios(summary, ax=ax)
    ratios.tight_layout()
    figures["comparison_ratios.png"] = ratios
    figures["comparison_designs.png"] = plot.figure_design_histories(summary)
    if args.max_speeds:
        figures["comparison_speeds.png"] = plot.figure_speed_sweep(
            summary["speed_sweep"], summary["labels"]
        )
    _save_figures(out, figures)
    summary["wall_time_s"] = time.perf_counter() - start
    summary["versions"] = {"jax": jax.__version__, "jaxsense": __version__}
    write_text(out / "comparison.json", json.dumps(summary, indent=1) + "\n")
    table = comparison.comparison_table(summary)
    if args.max_speeds:
        table += "\n" + comparison.speed_sweep_table(summary["speed_sweep"])
    write_text(out / "comparison.md", table)
    shutil.rmtree(out / PARTS, ignore_errors=True)
    print(table)
    print(
        f"wrote comparison.json, comparison.md and {len(figures)} figures to {out} in "
        f"{summary['wall_time_s']:.0f} s"
    )
    return 0


FILTER_COMPARISON_FILES = ("comparison.json", "comparison.md", "comparison_filters.png")


def _compare_filters(args) -> int:
    import dataclasses

    import jax

    from . import filter_comparison, paper, plot

    out: Path = args.out
    _prepare_output(out, FILTER_COMPARISON_FILES, args.force)
    gain = _gain(args)
    if args.no_noise:
        raise ValueError("--no-noise is invalid with --gain: the filters need noise (q, r > 0)")
    config = _config(args)
    layouts = {name: SENSOR_LAYOUTS[name] for name in args.layout}
    paper.check_config(config, list(layouts.values()), ("fixed", "case2"), noisy=True)
    settings = filter_comparison.FilterComparisonSettings(
        prior_variance=args.prior_variance,
        prior_length_scale=args.prior_length_scale,
        train_runs=args.train_runs,
        test_runs=config.runs,
    )
    if args.max_speeds:
        settings = dataclasses.replace(settings, speeds=tuple(args.max_speeds))
    for positions in layouts.values():  # every check before any compute
        base = filter_comparison.honest_scenario(positions, config)
        filter_comparison.check(base, gain, settings, config)
    design = DesignSettings(
        placement_iterations=args.placement_iterations, path_iterations=args.path_iterations
    )

    progress = _bars(args)
    start = time.perf_counter()
    result = filter_comparison.run_filter_comparison(
        config, gain, settings, design, layouts=layouts, progress=progress, parts=out / PARTS
    )
    summary = filter_comparison.summarise_filter_comparison(config, result)
    summary["settings"] = dataclasses.asdict(settings)
    summary["design_settings"] = dataclasses.asdict(design)
    _save_figures(out, {"comparison_filters.png": plot.figure_filter_comparison(summary)})
    summary["wall_time_s"] = time.perf_counter() - start
    summary["versions"] = {"jax": jax.__version__, "jaxsense": __version__}
    table = filter_comparison.filter_comparison_table(summary)
    write_text(out / "comparison.json", json.dumps(summary, indent=1) + "\n")
    write_text(out / "comparison.md", table)
    shutil.rmtree(out / PARTS, ignore_errors=True)
    print(table)
    print(f"wrote {', '.join(FILTER_COMPARISON_FILES)} to {out} in {summary['wall_time_s']:.0f} s")
    return 0


def main(argv: list[str] | None = None) -> int:
    # The arguments are parsed before JAX is imported: --help and argument errors answer
    # at once.
    parser = build_parser()
    args = parser.parse_args(argv)
    import jax
    import matplotlib

    # Float64 before any array exists: the estimation errors reach 1e-4 of their initial
    # value and the gradient checks need double precision.
    jax.config.update("jax_enable_x64", True)
    matplotlib.use("Agg")
    try:
        return args.func(args)
    except (ValueError, FileExistsError) as err:
        print(f"jaxsense {args.command}: error: {err}", file=sys.stderr)
        return 2
    except RuntimeError as err:
        print(f"jaxsense {args.command}: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        out = getattr(args, "out", None)
        kept = out is not None and (out / PARTS).is_dir()
        where = (
            f"finished parts are kept in {out / PARTS}; run the same command again to resume"
            if kept
            else "no partial results were kept"
        )
        print(f"jaxsense {args.command}: interrupted: {where}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
