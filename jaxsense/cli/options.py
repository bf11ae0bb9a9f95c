"""The command line's options, as data: each is an `Option` (its flag and argparse's keyword
arguments), and `add_options` puts a list of them on a parser. A subcommand is data too: a
`CommandSpec` (its path, help, options, the function that runs it and what it writes), and
a `CommandGroup` names a level between (`plane`); `cli.build_parser` builds the parser
from the records and `cli.main` runs the record that the parsed arguments name.

The model and noise options are generated from `StudyConfig`'s field metadata (name,
type, default, allowed range, help), so the CLI and the Python API cannot drift; the
options that belong to one subcommand are written out here once and shared. Plain Python
(no JAX), so that `jaxsense --help` and argument errors answer at once.
"""

from __future__ import annotations

import argparse
import dataclasses
from argparse import Namespace
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal, NamedTuple

from .._defaults import (
    COMMAND_PRESETS,
    GUIDANCE_POLICIES,
    POLICIES,
    PRESETS,
    SENSOR_LAYOUTS,
    DesignSettings,
    StudyConfig,
)

DEFAULTS = StudyConfig()


class Option(NamedTuple):
    flag: str
    kwargs: dict
    # Other spellings of the same option (a renamed option keeps its old one: a contract).
    aliases: tuple[str, ...] = ()


def add_options(parser: argparse.ArgumentParser, options) -> None:
    for option in options:
        parser.add_argument(option.flag, *option.aliases, **option.kwargs)


OUTPUT_KINDS = ("directory", "file")


@dataclasses.dataclass(frozen=True)
class CommandSpec:
    """One subcommand: the parser is built from it and `main` runs it, so that a command is
    declared once, with its options, for the line and the plane alike."""

    path: tuple[str, ...]  # ("simulate",) or ("plane", "simulate"): the words that name it
    help: str  # one line, in the list of its group's commands
    description: str
    options: list[Option]
    run: Callable[[Namespace, Any], str]  # run(args, out: _io.Output | None) -> line to print
    # The names it writes in its output directory (refused before any compute if they
    # exist, without --force); a "file" command writes --output alone and needs none.
    files: Callable[[Namespace], list[str]] | None = None
    # "directory": `--out DIR`, its finished parts kept there until the run completes;
    # "file": `--output FILE`, one JSON file, written to stdout without --output.
    output: Literal["directory", "file"] = "directory"
    # The rules on its options alone, in plain Python: run right after parsing, before JAX
    # is imported, so that their refusals answer at once.
    check: Callable[[Namespace], None] | None = None

    def __post_init__(self):
        if not self.path or not all(isinstance(word, str) and word for word in self.path):
            raise ValueError(f"path={self.path!r} is invalid: give one or more words")
        if self.output not in OUTPUT_KINDS:
            raise ValueError(f"output={self.output!r} is invalid: choose one of {OUTPUT_KINDS}")
        if self.output == "directory" and self.files is None:
            raise ValueError(f"{' '.join(self.path)}: a directory command needs its files")


class CommandGroup(NamedTuple):
    """A level of the command tree that only holds commands (`jaxsense plane ...`)."""

    path: tuple[str, ...]
    help: str
    description: str


def positive_float(text: str) -> float:
    value = float(text)
    if not value > 0 or value != value or value in (float("inf"),):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number > 0")
    return value


def finite_float(text: str) -> float:
    value = float(text)
    if value != value or abs(value) == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def nonnegative_float(text: str) -> float:
    value = finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is negative")
    return value


def int_at_least(lowest: int):
    def parse(text: str) -> int:
        value = int(text)
        if value < lowest:
            raise argparse.ArgumentTypeError(f"{text!r} is below the minimum {lowest}")
        return value

    return parse


_KINDS = {"positive": positive_float, "finite": finite_float, "nonnegative": nonnegative_float}
OPTION_META = {f.name: f.metadata for f in dataclasses.fields(StudyConfig)}
# Fields whose default depends on another (None, filled in by `StudyConfig.__post_init__`,
# e.g. `noise_step` from `noise_method`): their options default to None, "not given".
DEPENDENT_DEFAULTS = tuple(f.name for f in dataclasses.fields(StudyConfig) if f.default is None)


# The fields a preset sets: their options default to None, which `line.config` reads
# as "the value of --preset".
PRESET_FIELDS = tuple(sorted({name for choices in PRESETS.values() for name in choices}))


def _preset_default(name: str) -> str:
    values = ", ".join(f"{preset}: {choices[name]}" for preset, choices in PRESETS.items())
    return f" (default: that of --preset; {values})"


def config_option(name: str, default=None, help: str | None = None) -> Option:
    """`--name` from the `StudyConfig` field `name`: its type, range, default and help."""
    meta = OPTION_META[name]
    kind = meta["kind"]
    kwargs: dict = {
        "default": getattr(DEFAULTS, name) if default is None else default,
        "help": meta["help"] if help is None else help,
    }
    if name in PRESET_FIELDS and default is None:
        kwargs["default"] = None
        kwargs["help"] += _preset_default(name)
    elif name in DEPENDENT_DEFAULTS and default is None:
        kwargs["default"] = None
    if kind == "choice":
        kwargs["choices"] = meta["choices"]
    elif kind == "integer":
        kwargs["type"] = int if meta["minimum"] is None else int_at_least(meta["minimum"])
    else:
        kwargs["type"] = _KINDS[kind]
    return Option(f"--{name.replace('_', '-')}", kwargs)


MODEL_FIELDS = (
    "t_final", "gamma", "switch_period", "search_points", "elements", "quadrature", "saves",
    "half_width", "diffusion", "advection", "decay", "solver", "rtol", "atol", "max_speed",
    "model_elements", "sensor_rule", "dt",
)  # fmt: skip
NOISE_FIELDS = (
    "process_noise", "measurement_noise", "noise_step", "noise_method", "sample_window", "seed",
)  # fmt: skip
MODEL = tuple(config_option(name) for name in MODEL_FIELDS)


def preset(command: str) -> Option:
    """`--preset`: the set of numerical choices (`_defaults.PRESETS`) the command starts
    from; `--solver` and `--sensor-rule` override its values one by one."""
    return Option(
        "--preset",
        {"choices": tuple(PRESETS), "default": COMMAND_PRESETS[command],
         "help": "numerical choices to start from: library (the Python API's defaults: "
         "ETDRK4 and the exact sensor rule) or paper (the section-4 study's: Tsit5 at --rtol "
         "and the two-point Gauss rule)"},
    )  # fmt: skip


def noise(*, noisy_by_default: bool) -> list[Option]:
    """The noise options; without `noisy_by_default` both intensities default to 0."""
    options = []
    for name in NOISE_FIELDS:
        if name in ("process_noise", "measurement_noise") and not noisy_by_default:
            help = OPTION_META[name]["help"] + " (0 and 0: noise-free)"
            options.append(config_option(name, default=0.0, help=help))
        else:
            options.append(config_option(name))
    return options


def out(default: str, created: bool = True) -> Option:
    help = "output directory" + (" (created if missing, not its parent)" if created else "")
    return Option("--out", {"type": Path, "default": Path(default), "help": help})


def flag(name: str, help: str) -> Option:
    """An on/off option (`store_true`)."""
    return Option(name, {"action": "store_true", "help": help})


FORCE = flag("--force", "overwrite existing output files")
NO_PROGRESS = flag("--no-progress", "hide the progress bar")
DEVICES = Option("--devices", {
    "type": int_at_least(1), "default": None, "metavar": "K",
    "help": "run the chunks on the first K devices, chunk j on device j mod K (default: "
            "every device, on the CPU one; the same numbers bit for bit whatever K)"})  # fmt: skip
NO_CACHE = flag(
    "--no-cache",
    "do not keep compiled programs on disk (default: kept in $JAXSENSE_CACHE_DIR, else "
    "~/.cache/jaxsense, and reused by the next run; JAXSENSE_CACHE=0 also turns it off)",
)
SENSORS = Option(
    "--sensors",
    {"type": finite_float, "nargs": "+", "default": [0.5], "metavar": "S",
     "help": "initial sensor centres in [dxi, l - dxi]"},
)  # fmt: skip
LAYOUTS = Option(
    "--layout",
    {"choices": list(SENSOR_LAYOUTS), "nargs": "+", "default": list(SENSOR_LAYOUTS),
     "help": "sensor layouts to compare (the paper's two)"},
)  # fmt: skip

# The default --policy lists; argparse keeps the default object itself, so `is` tells
# whether --policy was given (`line.chosen_policies`).
MONTECARLO_POLICIES = list(POLICIES)
SWEEP_POLICIES = ["fixed", "case1", "case2"]
_FILTER_CANNOT = "(with --outputs averaged the default leaves out case1, which a filter cannot run)"


def policies(default: list[str], what: str) -> Option:
    return Option(
        "--policy",
        {"choices": GUIDANCE_POLICIES, "nargs": "+", "default": default,
         "help": f"policies to {what} {_FILTER_CANNOT}"},
    )  # fmt: skip


def design_iterations() -> list[Option]:
    return [
        Option(
            "--placement-iterations",
            {"type": int_at_least(1), "default": DesignSettings.placement_iterations,
             "help": "Adam iterations per placement start"},
        ),
        Option(
            "--path-iterations",
            {"type": int_at_least(1), "default": DesignSettings.path_iterations,
             "help": "Adam iterations of the open-loop path"},
        ),
    ]  # fmt: skip


OUTPUT_MODELS = ("distributed", "averaged")
GAINS = ("adjoint", "scaled", "kalman")  # jaxsense.GAINS, without importing JAX
FILTER_PRIOR_VARIANCE = 0.01  # compare --gain: FilterComparisonSettings.prior_variance


def gain(help: str, *, prior_variance: float) -> list[Option]:
    """`--gain`, `--gain-scale` and the prior (`--prior-variance`, `--prior-length-scale`)."""
    return [
        Option("--gain", {"choices": GAINS, "default": "adjoint", "help": help}),
        Option(
            "--gain-scale",
            {"type": positive_float, "default": 1.0, "help": "kappa of --gain scaled"},
        ),
        Option(
            "--prior-variance",
            {"type": nonnegative_float, "default": prior_variance,
             "help": "variance of the Gaussian prior Sigma_0 on the initial error "
             "(squared-exponential field; 0: the initial error is known)"},
        ),
        Option(
            "--prior-length-scale",
            {"type": positive_float, "default": 0.1,
             "help": "length scale of the prior's squared-exponential covariance"},
        ),
    ]  # fmt: skip


INITIAL_STATES = ("paper", "prior")
INITIAL_STATE = Option(
    "--initial-state",
    {"choices": INITIAL_STATES, "default": "paper",
     "help": "with --outputs averaged and --prior-variance > 0, what the filter's prior "
     "means: paper (the true initial state is the paper's, known to the filter as the "
     "mean of its prior, P(0) = ebar_0 ebar_0^T + Sigma_0: then the Kalman gain is not "
     "optimal) or prior (the honest prior: the true initial state is drawn from the "
     "filter's prior, ebar_0 = 0, P(0) = Pi(0) = Sigma_0, with --seed)"},
)  # fmt: skip

FILTER = [
    Option(
        "--outputs",
        {"choices": OUTPUT_MODELS, "default": "distributed",
         "help": "measurement model: the paper's distributed output y = c x + d v, or one "
         "averaged scalar output per sensor, y_k = ∫ c_k x + v_k (the filters' model; see "
         "docs/optimal_filtering.md)"},
    ),
    *gain(
        "observer gain: C* (the paper's), --gain-scale times C*, or the Kalman-Bucy gain "
        "Pi C* / r (scaled and kalman need --outputs averaged)",
        prior_variance=0.0,
    ),
]  # fmt: skip
