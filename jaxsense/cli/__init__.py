"""Command line: `jaxsense reproduce | compare | simulate | estimate | identify | montecarlo |
sweep | plane` (`plane simulate | montecarlo | compare | animate`).

A thin layer over one registry of commands, line and plane (`REGISTRY`: an
`options.CommandSpec` each, with its path, options, the function that runs it and what it
writes): the parser is built from it, and the parsed arguments carry the record that
`main` runs. The options are data (`cli/options.py`); what the line's commands compute is
`cli/line.py`, the plane's `cli/plane.py`, beside their records. Here are the parser and the
skeleton every command shares (outputs checked before any compute, errors as one line,
Ctrl-C, finished parts cleaned up). A wing: nothing numerical imports the command line
(tests/test_architecture.py).
Argument errors exit with status 2 and one line on stderr; solver failures with status 1.
"""

from __future__ import annotations

import argparse
import difflib
import re
import sys
from pathlib import Path

from .._defaults import IDENTIFY, INITIAL_ESTIMATES
from .._io import PARTS, Output
from .._rules import check_sensor_centres
from . import line as c
from . import options as o
from . import plane as plane_cli
from .line import (  # noqa: F401  (the file lists are part of the CLI's interface)
    COMPARISON_FILES,
    FILTER_COMPARISON_FILES,
    MONTECARLO_FILES,
    NOISY_FILES,
    REPRODUCTION_FILES,
    SWEEP_FILES,
)
from .options import (  # noqa: F401
    FILTER_PRIOR_VARIANCE,
    MONTECARLO_POLICIES,
    SWEEP_POLICIES,
    CommandGroup,
    CommandSpec,
)

DEFAULTS = o.DEFAULTS  # kept: `jaxsense.cli.DEFAULTS` was the StudyConfig() of the options


# A token that starts with "-" and that float() reads (an exponent, inf or nan allowed), or
# a list of them joined by commas (a plane point such as -0.1,0.5): a value, never an option.
# argparse's own pattern knows only plain decimals, so `--process-noise -1e-3` was refused as
# "expected one argument" instead of reaching the option's range check. No option of ours is
# spelled like a number, so nothing else changes.
_NUMBER = r"(?:(?:\d[\d_]*(?:\.[\d_]*)?|\.\d[\d_]*)(?:e[+-]?\d+)?|inf(?:inity)?|nan)"
NEGATIVE_NUMBER = re.compile(rf"^-{_NUMBER}(?:,[+-]?{_NUMBER})*$", re.IGNORECASE)


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line, without the usage block, that takes
    no abbreviations and suggests the closest option or choice for a mistyped one."""

    def __init__(self, *args, **kwargs):
        # With `--out` and `--outputs` defined, argparse read `--output x` as `--outputs x`:
        # an option is spelled in full or refused.
        kwargs.setdefault("allow_abbrev", False)
        self.options: dict[str, argparse.Action] = {}  # option string -> its action
        self.commands: argparse.Action | None = None  # the subcommands, if any
        super().__init__(*args, **kwargs)
        # The only hook argparse has for "this token is a number" (see NEGATIVE_NUMBER);
        # tests/test_cli.py fails if an argparse stops reading it.
        self._negative_number_matcher = NEGATIVE_NUMBER

    def add_argument(self, *args, **kwargs):
        action = super().add_argument(*args, **kwargs)
        self.options.update(dict.fromkeys(action.option_strings, action))
        return action

    def add_subparsers(self, **kwargs):
        self.commands = super().add_subparsers(**kwargs)
        return self.commands

    def _check_value(self, action, value):
        # argparse's check of `choices`, with the closest valid choices added to its message.
        try:
            super()._check_value(action, value)
        except argparse.ArgumentError as err:
            close = difflib.get_close_matches(str(value), [str(c) for c in action.choices])
            if not close:
                raise
            raise argparse.ArgumentError(action, f"{err.message}{_did_you_mean(close)}") from None

    def parse_args(self, args=None, namespace=None):
        # argparse's parse_args, with a suggestion after each unrecognised option: the
        # subcommand that read the options is the one whose spellings are the candidates.
        namespace, extras = self.parse_known_args(args, namespace)
        if extras:
            parser = self
            while parser.commands is not None:
                chosen = getattr(namespace, parser.commands.dest, None)
                if chosen not in parser.commands.choices:
                    break
                parser = parser.commands.choices[chosen]
            self.error(f"unrecognized arguments: {' '.join(map(parser._suggest, extras))}")
        return namespace

    def _suggest(self, token: str) -> str:
        """`token`, followed by the closest option spellings if it is an unknown option."""
        if not token.startswith("-") or NEGATIVE_NUMBER.match(token):
            return token
        # Compared without the dashes, which every spelling shares and which would make
        # `--polcy` as close to `--rtol` as to `--policy`.
        names = {option.lstrip("-"): option for option in self.options}
        typed = token.split("=", 1)[0].lstrip("-")
        close = difflib.get_close_matches(typed, list(names))
        return token + _did_you_mean([names[name] for name in close])

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _did_you_mean(close: list[str]) -> str:
    return f" (did you mean {' or '.join(close)}?)" if close else ""


class _Defaults(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    pass


_SWEEP_INTENSITIES = [
    o.config_option(
        name,
        help=o.OPTION_META[name]["help"] + " of the filters' model (--outputs averaged only: "
        "it sets their gains; the runs are noise-free)",
    )
    for name in ("process_noise", "measurement_noise")
]

# `jaxsense estimate` and `jaxsense identify`: the data file and the model it is read with.
DATA_FILE = o.Option(
    "--data",
    {"type": Path, "default": None, "metavar": "FILE",
     "help": "the recorded data (.csv or .npz; required)"},
)  # fmt: skip
DATA_MODEL = (
    *(o.config_option(name) for name in (
        "elements", "diffusion", "advection", "decay", "process_noise")),
    o.config_option("measurement_noise", help=o.OPTION_META["measurement_noise"]["help"]
                    + "; a sample's noise variance is r / (sampling step)"),
    o.Option("--initial-estimate", {
        "default": IDENTIFY["initial_estimate"], "metavar": "|".join((*INITIAL_ESTIMATES,
                                                                      "FILE.npy")),
        "help": "the filter's initial estimate (the mean of its prior at the first sample): "
        "zero, paper (the paper's initial field, Figure 4.1) or a .npy file of the field's "
        "values at equally spaced points spanning the data's length, ends included"}),
)  # fmt: skip
# `jaxsense identify`: a coefficient learnt as a profile on K equally spaced knots.
PROFILE_KNOTS = tuple(
    o.Option(f"--{name}-knots", {
        "type": o.int_at_least(0), "default": IDENTIFY["knots"], "metavar": "K",
        "help": f"learn {name} ({symbol}) as a piecewise-linear profile on K >= 2 equally "
        f"spaced knots, each starting at --{name} (needs {name} in --parameters); 0: a "
        "constant"})
    for name, symbol in (("diffusion", "a1"), ("advection", "a2"), ("decay", "a3"))
)  # fmt: skip

# `jaxsense estimate` on plane data: the grid, the wind and the filter's block (the line's
# `--elements` and `--advection` are not read there).
PLANE_DATA_HELP = {
    "--modes": "the filter's block, the KX x KY lowest sine modes (every "
    "gain runs on it; at most the grid's)"
}
PLANE_DATA_MODEL = tuple(
    o.Option(
        option.flag,
        {
            **option.kwargs,
            "help": "plane data: " + PLANE_DATA_HELP.get(option.flag, option.kwargs["help"]),
        },
    )
    for option in plane_cli.MODEL
    if option.flag in ("--grid", "--wind", "--modes")
)

# The line's commands; the plane's are beside their options in cli/plane.py.
LINE_COMMANDS = [
    CommandSpec(
        ("reproduce",),
        "run the paper's section-4 study and write Figures 4.1-4.5 and summary.json",
        "Run the section-4 study (one sensor at 0.5; two at 0.475 and 0.525; fixed, Case 1, "
        "Case 2 and the reversed-sign Case 2) with the paper's values and documented "
        "defaults; write fig4_1.png ... fig4_5.png, fig2_1.png, fig_space_time_*.png "
        "(e(xi, t) with the sensor tracks), fig_case2_direction.png, fig_quadrature.png and "
        "summary.json.",
        [
            o.out("reproduction"), o.FORCE, o.NO_PROGRESS,
            o.flag("--noise", "also run the noisy variant of the study (Monte Carlo; writes "
                  "fig4_2_noisy.png, fig4_4_noisy.png, fig4_5_noisy.png)"),
            o.config_option("runs", help="Monte Carlo runs per policy and layout for --noise"),
            o.preset("reproduce"), *o.MODEL, *o.noise(noisy_by_default=True),
        ],
        run=c.reproduce, files=c.reproduction_files,
    ),
    CommandSpec(
        ("compare",),
        "fair comparison of the paper's laws with optimised and receding-horizon guidance",
        "For one sensor at 0.5 and two at 0.475/0.525, with every moving policy limited to "
        "--max-speed: fixed sensors (initial and optimal placement), Case 1 (period "
        "dxi/v_max), Case 2 as printed and reversed (saturated), the optimal open-loop path "
        "(from the initial positions and from the optimal placement) and receding-horizon "
        "guidance; noise-free and over a Monte Carlo ensemble. Writes comparison.json, "
        "comparison.md and figures.",
        [
            o.out("comparison", created=False), o.FORCE, o.NO_PROGRESS,
            o.flag("--no-noise", "skip the noisy comparison"), o.LAYOUTS,
            o.config_option("runs", help="Monte Carlo runs per policy and layout"),
            *o.design_iterations(),
            *o.gain(
                "adjoint: the paper's comparison above (distributed outputs, C*). scaled or "
                "kalman: the filter comparison of docs/optimal_filtering.md instead (averaged "
                "outputs, an honest prior, that gain beside C*: designs, a v_max sweep, "
                "placements certified by a grid, rankings at n = 40/80/160, and --runs test "
                "draws scored out of sample after tuning on --train-runs draws)",
                prior_variance=o.FILTER_PRIOR_VARIANCE,
            ),
            o.Option("--max-speeds", {
                "type": o.positive_float, "nargs": "+", "default": None, "metavar": "V",
                "help": "also sweep the speed limit (noise-free): Case 1 both ways, the tuned "
                "Case 2, the optimal path from the placement and the receding horizon at every "
                "V (the paper comparison: comparison_speeds.png and speed_sweep in "
                "comparison.json); with --gain scaled or kalman, the speeds of the filter "
                "comparison's sweep (default there 0.05 0.1 0.2 0.4 2)"}),
            o.Option("--train-runs", {
                "type": o.int_at_least(2), "default": 32,
                "help": "filter comparison: training draws on which kappa and gamma are "
                "chosen"}),
            o.preset("compare"), *o.MODEL, *o.noise(noisy_by_default=True),
        ],
        run=c.compare, files=c.comparison_files, check=c.check_compare,
    ),
    CommandSpec(
        ("simulate",),
        "run one simulation and write JSON",
        "Run one simulation and write JSON with config, t, error_l2, sensor_positions and "
        "solver statistics (to stdout without --output).",
        [
            o.Option("--policy", {
                "choices": o.GUIDANCE_POLICIES, "default": "fixed",
                "help": "guidance policy: fixed sensors, Case 1 (3.5), Case 2 (3.16) as "
                "printed, Case 2 with the sign reversed, Case 1 with no jump longer than "
                "--max-speed x --switch-period (case1-window; at the defaults that is dxi, "
                "the paper's Case 1), or receding-horizon gradient guidance (rhc: plans on "
                "the expected error, |v| <= --max-speed)"}),
            o.SENSORS,
            o.Option("--output", {"type": Path, "default": None,
                                  "help": "JSON file (default: stdout)"}),
            o.flag("--force", "overwrite an existing --output"),
            *o.FILTER, o.INITIAL_STATE,
            o.flag("--expected", "also write expected_error_l2 (sqrt tr(M P) at every save) "
                  "and integrated_expected_squared_error (needs a policy that does not read "
                  "the measurements)"),
            o.preset("simulate"), *o.MODEL, *o.noise(noisy_by_default=False),
        ],
        run=c.simulate, output="file", check=c.check_simulate,
    ),
    CommandSpec(
        ("montecarlo",),
        "Monte Carlo ensemble of noisy runs: statistics and plots",
        "Run R noisy simulations per policy (vmapped over seeds, in chunks) and write "
        "montecarlo.json and montecarlo.npz (mean, standard deviation and quantiles of "
        "||e(t)|| and of the sensor paths) and the plots montecarlo_error.png and "
        "montecarlo_paths.png. With --outputs averaged the runs are of the filter of --gain "
        "(with --prior-variance, each from its own draw of the initial error).",
        [
            o.policies(o.MONTECARLO_POLICIES, "compare"), o.SENSORS,
            o.config_option("runs", help="number R of runs per policy"),
            o.Option("--chunk-size", {"type": o.int_at_least(1), "default": 64,
                                      "help": "runs vmapped together (memory grows with it)"}),
            o.Option("--workers", {"type": o.int_at_least(1), "default": None,
                                   "help": "chunks run at once, one thread each (default: one "
                                           "per CPU core; memory grows with it)"}),
            o.DEVICES,
            o.out("montecarlo"), o.FORCE, o.NO_PROGRESS, *o.FILTER, o.INITIAL_STATE,
            o.preset("montecarlo"), *o.MODEL, *o.noise(noisy_by_default=True),
        ],
        run=c.montecarlo, files=lambda args: list(MONTECARLO_FILES), check=c.check_montecarlo,
    ),
    CommandSpec(
        ("estimate",),
        "estimate the field from recorded outputs (a data file) and write it",
        "Run the observer of --gain (the sampled-data filter: the exact discretisation of "
        "the model between samples, an update at each sample) on the outputs and sensor "
        "positions recorded in --data (CSV or NPZ, the format of docs/guide/data.md), and "
        "write estimate.npz (the estimated field at the nodes over time, the innovations, "
        "the filter's own error bound sqrt tr(M P), the log-likelihood), estimate.json and "
        "estimate.png (a space-time image). The file is checked before any compute; a bad "
        "one gets one line naming the row and the problem, and nothing is written.",
        [
            DATA_FILE,
            o.out("estimate"), o.FORCE, o.NO_PROGRESS,
            o.Option("--gain", {"choices": o.GAINS, "default": "kalman",
                                "help": "observer gain: the Kalman filter of the sampled "
                                "model, C*, or --gain-scale times C*"}),
            *o.gain("", prior_variance=o.FILTER_PRIOR_VARIANCE)[1:],
            *DATA_MODEL, *PLANE_DATA_MODEL,
        ],
        run=c.estimate, files=c.estimate_files, check=c.check_estimate,
    ),
    CommandSpec(
        ("identify",),
        "learn the process's parameters from recorded outputs (a data file)",
        "Maximise the Kalman filter's innovation log-likelihood of the outputs recorded in "
        "--data (the sampled-data filter of `jaxsense estimate`) over --parameters, by "
        "gradients through the filter (L-BFGS, then Newton steps), starting from the model "
        "options' values; write identify.json: per parameter the estimate, its standard "
        "error (Laplace: the inverse Hessian, by the delta method), the 95 % interval and "
        "whether the data identify it, and the fit's log-likelihood, convergence and "
        "Hessian eigenvalues. The file and the names are checked before any compute.",
        [
            DATA_FILE,
            o.Option("--parameters", {"default": ",".join(IDENTIFY["parameters"]),
                                      "metavar": "NAMES",
                                      "help": "comma-separated names from diffusion, "
                                      "advection, decay, process_intensity, "
                                      "measurement_intensity, prior_variance, "
                                      "prior_length_scale (plane data: all but "
                                      "advection, and wind_x, wind_y, the constant "
                                      "wind's components; prior_length_scale is the one "
                                      "length scale of the process noise and the prior)"}),
            o.out("identify"), o.FORCE, o.NO_PROGRESS,
            *o.gain("", prior_variance=o.FILTER_PRIOR_VARIANCE)[2:],
            *DATA_MODEL, *PLANE_DATA_MODEL,
            *PROFILE_KNOTS,
            o.Option("--profile-likelihood", {"default": "", "metavar": "NAMES",
                                              "help": "comma-separated names of --parameters "
                                              "(a profile's name: all its knots; or all) "
                                              "whose 95 %% profile-likelihood intervals to "
                                              "compute as well (about a hundred likelihood "
                                              "gradients per end); default: none"}),
        ],
        run=c.identify, files=lambda args: list(c.IDENTIFY_FILES), check=c.check_identify,
    ),
    CommandSpec(
        ("sweep",),
        "sensor-count and gain sweeps in one compiled, vmapped call",
        "For each policy, simulate m = 1 ... --max-sensors evenly spaced sensors (padded "
        "slots with an active mask), crossed with --gammas (Case 2) and --switch-periods "
        "(Case 1) when given, all in one compiled call; write sweep.json, sweep.npz, "
        "sweep_sensor_count.png and, with gains, sweep_gains.png. With --outputs averaged "
        "every member is a (noise-free) run of the filter of --gain.",
        [
            o.policies(o.SWEEP_POLICIES, "sweep"),
            o.Option("--max-sensors", {"type": o.int_at_least(1), "default": 8,
                                       "help": "largest sensor count M"}),
            o.Option("--gammas", {"type": o.nonnegative_float, "nargs": "+", "default": None,
                                  "help": "Case 2 gains to cross with the sensor counts"}),
            o.Option("--switch-periods", {
                "type": o.positive_float, "nargs": "+", "default": None,
                "help": "Case 1 periods to cross with the sensor counts"}),
            o.flag("--shard", "split each batch over all JAX devices (jax.sharding)"),
            o.out("sweep"), o.FORCE, o.NO_PROGRESS, *o.FILTER, *_SWEEP_INTENSITIES,
            o.preset("sweep"), *o.MODEL,
        ],
        run=c.sweep, files=lambda args: list(SWEEP_FILES), check=c.check_sweep,
    ),
]  # fmt: skip

# THE registry: the parser is built from it and `main` runs the record the arguments name.

REGISTRY: tuple[CommandSpec, ...] = (*LINE_COMMANDS, *plane_cli.COMMANDS)
GROUPS: dict[tuple[str, ...], CommandGroup] = {plane_cli.GROUP.path: plane_cli.GROUP}
# Kept: the commands by their words ("simulate", "plane simulate"), read from the registry.
COMMANDS = {" ".join(spec.path): spec for spec in REGISTRY}


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command of `REGISTRY`, nested as its path says; the namespace
    it returns holds the record of the command given, as `spec`."""
    parser = _Parser(
        prog="jaxsense",
        description="Estimation of PDE-governed fields with mobile sensors "
        "(Demetriou & Hussein 2009), in JAX.",
    )
    parsers = {(): parser}  # path -> the parser of that group (the top level: ())

    def group(path: tuple[str, ...]) -> _Parser:
        if path not in parsers:
            above = group(path[:-1])
            parsers[path] = _commands_of(above, path[:-1]).add_parser(
                path[-1], help=GROUPS[path].help, description=GROUPS[path].description
            )
        return parsers[path]

    for spec in REGISTRY:
        above = group(spec.path[:-1])
        p = _commands_of(above, spec.path[:-1]).add_parser(
            spec.path[-1], formatter_class=_Defaults, help=spec.help, description=spec.description
        )
        o.add_options(p, [*spec.options, o.NO_CACHE])
        p.set_defaults(spec=spec)
    return parser


def _commands_of(parser: _Parser, path: tuple[str, ...]) -> argparse.Action:
    """The subcommands of the group at `path`, added on first use. Their `dest` is
    `command` at the top and `<group>_command` below (`plane_command`): the names the
    namespace always had."""
    if parser.commands is None:
        dest = "_".join((*path, "command"))
        parser.add_subparsers(dest=dest, required=True, parser_class=_Parser)
    return parser.commands


def _output(args) -> Output | None:
    """Before any compute: the output directory must be writable (or creatable in one that
    exists), and none of the command's files in it may be overwritten without `--force`."""
    from .._io import check_writable_directory, check_writable_file

    spec = args.spec
    if spec.output == "file":
        if args.output is None:
            return None
        check_writable_file("--output", args.output)
        directory, names = args.output.parent, [args.output.name]
    else:
        directory, names = args.out, spec.files(args)
        check_writable_directory("--out", directory)
    existing = [str(directory / n) for n in names]
    existing = [path for path in existing if Path(path).exists()]
    if existing and not args.force:
        raise FileExistsError(
            f"refusing to overwrite {', '.join(existing)}; pass --force to replace"
        )
    # One JSON file is written whole; a directory command keeps its finished parts.
    return Output(directory, resumable=spec.output == "directory")


def _check_values(args) -> None:
    """The rules on the arguments' values that need no JAX (the library applies the same
    functions when it builds the problem), so that their refusals answer at once."""
    if getattr(args, "sensors", None) is not None:
        check_sensor_centres(args.sensors, args.half_width, o.DEFAULTS.length)
    if args.spec.check is not None:
        args.spec.check(args)


def main(argv: list[str] | None = None) -> int:
    # The arguments are parsed, and what can be checked without JAX is checked, before JAX
    # is imported (seconds): --help and those errors answer at once.
    args = build_parser().parse_args(argv)
    command = " ".join(args.spec.path)  # the words that name it, as its parser's prog has
    try:
        _check_values(args)
        out = _output(args)
        from .. import _cache
        from .._xla_flags import configure_xla

        # Compiled programs kept on disk for the next run (`_cache`): equinox must be told
        # before it is imported to report failed checks through the results' codes.
        cache = not args.no_cache and _cache.wanted()
        if cache:
            _cache.errors_as_results()
        configure_xla()  # before JAX starts its backend, which reads XLA_FLAGS once
        import jax
        import matplotlib

        if cache:
            _cache.configure_cache()

        # Float64 before any array exists: the estimation errors reach 1e-4 of their
        # initial value and the gradient checks need double precision.
        jax.config.update("jax_enable_x64", True)
        matplotlib.use("Agg")
        message = args.spec.run(args, out)
        if out is not None:
            out.finish()  # the run is complete: its finished parts are no longer needed
        if message:
            print(message)
        return 0
    except (ValueError, FileExistsError) as err:
        print(f"jaxsense {command}: error: {err}", file=sys.stderr)
        return 2
    except RuntimeError as err:
        print(f"jaxsense {command}: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        out = getattr(args, "out", None)
        kept = out is not None and (out / PARTS).is_dir()
        where = (
            f"finished parts are kept in {out / PARTS}; run the same command again to resume"
            if kept
            else "no partial results were kept"
        )
        print(f"jaxsense {command}: interrupted: {where}", file=sys.stderr)
        return 130
