"""The command line end to end: JSON schema, files written, overwrite refusal (bad input:
test_bad_input.py)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from jaxsense.cli import REPRODUCTION_FILES, main
from jaxsense.cli.line import config as study_config

SHORT = ["--t-final", "1", "--saves", "11"]


def run_cli(*args):
    """Run `python -m jaxsense` in a subprocess (as a user would) and capture everything."""
    return subprocess.run(
        [sys.executable, "-m", "jaxsense", *args], capture_output=True, text=True, timeout=600
    )


def test_simulate_json_schema_to_stdout(capsys):
    assert main(["simulate", "--policy", "case2", "--sensors", "0.4", "0.6", *SHORT]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"config", "t", "error_l2", "sensor_positions", "solver"}
    np.testing.assert_allclose(out["t"], np.linspace(0.0, 1.0, 11), rtol=0, atol=1e-15)
    assert len(out["error_l2"]) == 11
    assert np.shape(out["sensor_positions"]) == (11, 2)
    assert out["sensor_positions"][0] == [0.4, 0.6]
    # every parameter, defaults included
    config = out["config"]
    for key in (
        "policy",
        "sensors",
        "gamma",
        "switch_period",
        "elements",
        "quadrature",
        "saves",
        "t_final",
        "diffusion",
        "advection",
        "decay",
        "half_width",
        "rtol",
        "atol",
        "solver",
        "search_points",
    ):
        assert key in config, key
    assert config["elements"] == 80 and config["quadrature"] == 2  # paper values
    assert config["diffusion"] == 5e-3 and config["advection"] == 0.15
    assert out["solver"]["succeeded"] is True and out["solver"]["num_steps"] > 0
    # the error decays
    assert out["error_l2"][-1] < out["error_l2"][0]


def test_simulate_case1_moves_sensor(capsys):
    args = ["simulate", "--policy", "case1", "--switch-period", "0.25", *SHORT]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    positions = np.asarray(out["sensor_positions"])[:, 0]
    assert positions[0] == 0.5
    assert np.any(positions != 0.5)
    # piecewise constant between switches: at most 4 distinct values in [0, 1]
    assert len(np.unique(positions)) <= 4


def test_simulate_output_file_and_refusal(tmp_path, capsys):
    target = tmp_path / "run.json"
    assert main(["simulate", *SHORT, "--output", str(target)]) == 0
    first = target.read_text()
    assert json.loads(first)["config"]["policy"] == "fixed"
    capsys.readouterr()
    # a second run must not overwrite without --force
    assert main(["simulate", *SHORT, "--policy", "case2", "--output", str(target)]) == 2
    err = capsys.readouterr().err
    assert "refusing to overwrite" in err and "--force" in err
    assert target.read_text() == first
    assert main(["simulate", *SHORT, "--policy", "case2", "--output", str(target), "--force"]) == 0
    assert json.loads(target.read_text())["config"]["policy"] == "case2"


def test_an_output_directory_is_created_only_inside_one_that_exists(tmp_path):
    # Checked (and nothing made) before compute; the writes create the directory itself.
    from jaxsense.cli import _output, build_parser

    args = build_parser().parse_args(["montecarlo", "--out", str(tmp_path / "new")])
    assert _output(args).directory == tmp_path / "new"
    args = build_parser().parse_args(["montecarlo", "--out", str(tmp_path / "new" / "deeper")])
    with pytest.raises(ValueError, match=r"--out=.*deeper is invalid: its parent .*new does"):
        _output(args)
    assert list(tmp_path.iterdir()) == []


def test_help_lists_every_option_with_default():
    result = run_cli("simulate", "--help")
    assert result.returncode == 0
    for option in (
        "--policy",
        "--sensors",
        "--t-final",
        "--gamma",
        "--switch-period",
        "--elements",
        "--quadrature",
        "--saves",
        "--output",
        "--force",
    ):
        assert option in result.stdout, option
    assert "(default: 0.5)" in result.stdout  # --switch-period
    result = run_cli("reproduce", "--help")
    assert result.returncode == 0 and "--out" in result.stdout and "--force" in result.stdout


@pytest.mark.slow
def test_reproduce_writes_every_file_and_refuses_overwrite(tmp_path):
    out = tmp_path / "repro"
    result = run_cli("reproduce", "--out", str(out), "--t-final", "2", "--saves", "41")
    assert result.returncode == 0, result.stderr[-2000:]
    for name in REPRODUCTION_FILES:
        assert (out / name).stat().st_size > 0, name
    assert (out / "fig4_2.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["t_final"] == 2.0
    for layout in ("one sensor", "two sensors"):
        policies = summary["layouts"][layout]["policies"]
        assert set(policies) == {"fixed", "case1", "case2", "case2-reversed"}
        for record in policies.values():
            assert len(record["error_l2"]) == 41
            assert record["error_l2"][-1] < record["error_l2"][0]
    assert "progress" not in result.stdout  # the bar goes to stderr
    stamp = (out / "summary.json").stat().st_mtime_ns
    again = run_cli("reproduce", "--out", str(out), "--t-final", "2", "--saves", "41")
    assert again.returncode == 2 and "refusing to overwrite" in again.stderr
    assert (out / "summary.json").stat().st_mtime_ns == stamp


def test_every_option_default_is_the_study_config_default():
    # One source of defaults: the options are generated from StudyConfig's fields, so
    # the command line and the Python API cannot drift apart. The options a preset sets
    # (solver, sensor rule) default to the subcommand's preset.
    import argparse
    import dataclasses

    from jaxsense._defaults import COMMAND_PRESETS
    from jaxsense.cli import build_parser
    from jaxsense.studies.paper import StudyConfig

    fields = {f.name for f in dataclasses.fields(StudyConfig)}
    parser = build_parser()
    subparsers = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    checked = 0
    for command, sub in subparsers.choices.items():
        if command not in COMMAND_PRESETS:
            continue
        args = parser.parse_args([command])
        defaults = StudyConfig.preset(COMMAND_PRESETS[command])
        assert args.preset == COMMAND_PRESETS[command]
        resolved = study_config(args)
        for action in sub._actions:
            if action.dest not in fields:
                continue
            expected = getattr(defaults, action.dest)
            if command == "simulate" and action.dest in ("process_noise", "measurement_noise"):
                expected = 0.0  # simulate is noise-free unless asked
            assert getattr(resolved, action.dest) == expected, (command, action.dest)
            checked += 1
    assert checked >= 5 * 18  # every model option of every subcommand


def test_presets_resolve_the_numerical_choices():
    from jaxsense._defaults import LIBRARY, PRESETS
    from jaxsense.cli import build_parser
    from jaxsense.studies.paper import StudyConfig

    parser = build_parser()
    assert study_config(parser.parse_args(["simulate"])).solver == LIBRARY["solver"] == "etdrk4"
    assert study_config(parser.parse_args(["simulate"])).sensor_rule == LIBRARY["sensor_rule"]
    paper = study_config(parser.parse_args(["simulate", "--preset", "paper"]))
    assert (
        (paper.solver, paper.sensor_rule)
        == ("tsit5", "gauss")
        == tuple(PRESETS["paper"][k] for k in ("solver", "sensor_rule"))
    )
    assert paper == StudyConfig(process_noise=0.0, measurement_noise=0.0)
    # an option given wins over the preset's value
    mixed = study_config(parser.parse_args(["reproduce", "--solver", "dopri5"]))
    assert (mixed.solver, mixed.sensor_rule) == ("dopri5", "gauss")
    with pytest.raises(ValueError, match="preset='fast' is invalid: choose one of"):
        StudyConfig.preset("fast")


def test_simulate_at_defaults_is_the_python_api_at_defaults(cli):
    # The command line's defaults are the library's: the same solver, sensor rule and
    # numbers (rtol 1e-12: two calls of the same compiled program, up to the JSON's
    # float printing, which round-trips float64 exactly).
    import jaxsense as js

    for policy, law in (("fixed", js.FixedGuidance()), ("case2", js.LyapunovGuidance())):
        result = cli("simulate", "--policy", policy)
        assert result.returncode == 0, result.stderr
        payload = json.loads(result.stdout)
        run = js.simulate(js.Scenario(js.Sensors([0.5]), policy=law))
        np.testing.assert_allclose(payload["error_l2"], run.error_norms, rtol=1e-12, atol=0)
        np.testing.assert_allclose(
            payload["sensor_positions"], run.sensor_positions, rtol=1e-12, atol=0
        )
        assert payload["solver"]["num_steps"] == int(run.num_steps)
        assert payload["solver"]["name"] == js.SolverSettings().solver
        assert payload["config"]["preset"] == "library"


def test_options_outside_the_study_config_default_to_the_library_defaults():
    # The CLI keeps its own copies of a few library defaults (it imports no JAX before
    # parsing, so that --help answers at once): they must equal the library's.
    import inspect

    from jaxsense import montecarlo
    from jaxsense.cli import build_parser
    from jaxsense.studies import filter_comparison

    parser = build_parser()
    settings = filter_comparison.FilterComparisonSettings()
    chunk = inspect.signature(montecarlo.run_ensemble).parameters["chunk_size"].default
    assert parser.parse_args(["montecarlo"]).chunk_size == chunk
    compare = parser.parse_args(["compare"])
    assert compare.train_runs == settings.train_runs
    assert compare.prior_variance == settings.prior_variance
    assert compare.prior_length_scale == settings.prior_length_scale


OPTION_CASES = [
    ("case2", ["--gamma", "3"]),
    ("case1", ["--search-points", "51"]),
    ("case1", ["--switch-period", "0.25"]),
    ("fixed", ["--half-width", "0.15"]),
    ("fixed", ["--diffusion", "0.01"]),
    ("fixed", ["--advection", "0.3"]),
    ("fixed", ["--decay", "0.1"]),
    ("fixed", ["--elements", "40"]),
    ("case2", ["--solver", "dopri5"]),
    ("case2", ["--dt", "0.05"]),
    ("case2", ["--sensor-rule", "gauss"]),
    # options that act only under the paper preset's Tsit5 and Gauss rule (the library's
    # ETDRK4 has no tolerances; its exact sensor rule no quadrature order)
    ("case2", ["--preset", "paper", "--quadrature", "3"]),
    ("case2", ["--preset", "paper", "--rtol", "1e-7"]),
    ("case2", ["--preset", "paper", "--atol", "1e-7"]),
]


@pytest.mark.slow
@pytest.mark.parametrize(("policy", "option"), OPTION_CASES, ids=[o[-2] for _, o in OPTION_CASES])
def test_each_option_takes_effect_as_the_library_predicts(policy, option, capsys):
    # The CLI's output with the option equals the library's run of the scenario with that
    # parameter, and differs from the run without it (in the error norms, or for the
    # solver options at least in the steps taken).
    import dataclasses

    import jaxsense as js
    from jaxsense.studies import paper

    preset, option = (option[:2], option[2:]) if option[0] == "--preset" else ([], option)
    base = ["simulate", "--policy", policy, *SHORT, *preset]
    assert main(base) == 0
    default = json.loads(capsys.readouterr().out)
    assert main([*base, *option]) == 0
    changed = json.loads(capsys.readouterr().out)

    name = option[0][2:].replace("-", "_")
    start = paper.StudyConfig.preset(preset[1] if preset else "library")  # simulate's
    value = type(getattr(start, name))(option[1])
    study = dataclasses.replace(start, t_final=1.0, saves=11, **{name: value})
    predicted = js.simulate(paper.make_scenario([0.5], policy, study))
    np.testing.assert_allclose(changed["error_l2"], predicted.error_norms, rtol=1e-12, atol=0)
    assert changed["config"][name] == value
    moved = np.max(np.abs(np.subtract(changed["error_l2"], default["error_l2"])))
    steps = changed["solver"]["num_steps"] != default["solver"]["num_steps"]
    assert moved > 1e-9 or (name in ("solver", "rtol", "atol", "dt") and steps), (moved, steps)


FILTER = ["--outputs", "averaged", "--process-noise", "1e-3", "--measurement-noise", "1e-3"]


@pytest.mark.slow
def test_simulate_kalman_gain_writes_the_expected_error(capsys):
    # --gain kalman --expected: the run and sqrt tr(M P) at every save, which for the
    # Kalman gain (and its prior) equal filter_error's.
    from jaxsense import Gain, filter_error, squared_exponential_prior
    from jaxsense.studies.paper import StudyConfig, make_scenario

    args = [*SHORT, *FILTER, "--elements", "20", "--prior-variance", "0.01", "--expected"]
    assert main(["simulate", "--gain", "kalman", "--sensors", "0.3", "0.7", *args]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["config"]["gain"] == "kalman" and payload["config"]["outputs"] == "averaged"
    study = StudyConfig.preset("library", t_final=1.0, saves=11, elements=20,
                               process_noise=1e-3, measurement_noise=1e-3)  # fmt: skip
    scenario = make_scenario([0.3, 0.7], "fixed", study, noisy=True)
    prior = squared_exponential_prior(scenario.mesh, 0.01, 0.1)
    expected = filter_error(scenario, Gain("kalman"), prior=prior)
    np.testing.assert_allclose(
        payload["expected_error_l2"], np.sqrt(expected.expected_squared_errors), rtol=1e-10
    )
    assert payload["integrated_expected_squared_error"] == pytest.approx(
        float(expected.integrated_expected_error), rel=1e-10
    )
    assert len(payload["error_l2"]) == 11 and payload["solver"]["succeeded"]
    # The Kalman gain beats C* on the same (averaged-output) model and prior.
    assert main(["simulate", "--gain", "adjoint", "--sensors", "0.3", "0.7", *args]) == 0
    adjoint = json.loads(capsys.readouterr().out)
    assert (
        payload["integrated_expected_squared_error"] < adjoint["integrated_expected_squared_error"]
    )


def test_filter_options_are_checked(capsys):
    assert main(["simulate", "--gain", "kalman", *SHORT]) == 2
    assert "use --outputs averaged" in capsys.readouterr().err
    assert main(["simulate", "--gain-scale", "2", *SHORT, *FILTER]) == 2
    assert "--gain-scale 2.0 is invalid: it needs --gain scaled" in capsys.readouterr().err
    assert main(["simulate", "--expected", "--policy", "case2", *SHORT]) == 2
    assert "depends on the measured error" in capsys.readouterr().err


HONEST = [
    "--t-final", "2", "--saves", "21", "--elements", "20", "--sensors", "0.3", "0.7",
    *FILTER, "--prior-variance", "0.01", "--initial-state", "prior", "--expected",
]  # fmt: skip


@pytest.mark.slow  # five filters' expected errors through the CLI, each compiled: ~45 s
def test_the_honest_prior_makes_the_kalman_gain_the_best(cli):
    # --initial-state prior: the true initial state is drawn from the filter's prior
    # (ebar_0 = 0), so P(0) = Pi(0) and the Kalman-Bucy gain minimises tr(M P) at every
    # time among all gains: it must beat C* and kappa C* (kappa = 0.3, 3, 10) at every save
    # (strictly after t = 0, where all equal tr(M Sigma_0)), and its expected error is the
    # filter's own, sqrt tr(M Pi) (rtol 1e-10: one solve gives both, P and Pi are
    # propagated by the same equations in exact arithmetic).
    def run(*gain):
        done = cli("simulate", *HONEST, *gain)
        assert done.returncode == 0, done.stderr
        return json.loads(done.stdout)

    kalman = run("--gain", "kalman")
    assert kalman["config"]["initial_state"] == "prior"
    expected = np.asarray(kalman["expected_error_l2"])
    np.testing.assert_allclose(expected, kalman["filter_error_l2"], rtol=1e-10, atol=0)
    others = [run("--gain", "adjoint")] + [
        run("--gain", "scaled", "--gain-scale", kappa) for kappa in ("0.3", "3", "10")
    ]
    for other in others:
        assert "filter_error_l2" not in other  # C* and kappa C* have no covariance of their own
        worse = np.asarray(other["expected_error_l2"])
        np.testing.assert_allclose(worse[0], expected[0], rtol=1e-12)
        assert np.all(expected[1:] < worse[1:]), (other["config"]["gain_scale"], worse - expected)
    # The sample run starts from a draw of the prior (not the paper's initial error): its
    # initial error norm differs from the paper initial state's, and the seed fixes it.
    paper = run("--gain", "kalman", "--initial-state", "paper")
    assert kalman["error_l2"][0] != pytest.approx(paper["error_l2"][0], rel=1e-3)
    assert run("--gain", "kalman", "--seed", "1")["error_l2"][0] != kalman["error_l2"][0]
    # With --expected, sensor_positions are the path the expected error used
    assert np.shape(kalman["sensor_positions"]) == np.shape(kalman["sample_sensor_positions"])


def test_the_honest_prior_needs_a_filter_with_a_prior(cli):
    done = cli("simulate", "--initial-state", "prior", *SHORT)
    assert done.returncode == 2
    assert "--initial-state prior is invalid with --outputs distributed" in done.stderr
    done = cli("simulate", "--initial-state", "prior", *SHORT, *FILTER)
    assert done.returncode == 2 and "--prior-variance > 0" in done.stderr


def _parsers(parser):
    """`parser` and every parser below it (the subcommands, the plane group's too)."""
    yield parser
    if parser.commands is not None:
        for sub in parser.commands.choices.values():
            yield from _parsers(sub)


def test_no_parser_expands_abbreviations(capsys):
    # Parsed only (an abbreviation that slipped through would start a run from main()); the
    # refusals through main() are in test_bad_input.py.
    from jaxsense.cli import build_parser

    parser = build_parser()
    parsers = list(_parsers(parser))
    assert len(parsers) >= 1 + 6 + 4  # the top level, its commands, the plane group's
    assert all(p.allow_abbrev is False for p in parsers), [p.prog for p in parsers]
    # `--output` is a prefix of animate's `--outputs`: it was silently read as that.
    for args, refused in [
        (["plane", "animate", "--output", "x.gif"], "--output"),
        (["simulate", "--sens", "0.5"], "--sens"),
        (["montecarlo", "--chunk", "3"], "--chunk"),
    ]:
        with pytest.raises(SystemExit) as exit_:
            parser.parse_args(args)
        err = capsys.readouterr().err
        assert exit_.value.code == 2
        assert f"unrecognized arguments: {refused} " in err, err
        assert "invalid choice" not in err


@pytest.mark.parametrize(
    ("args", "dest", "value"),
    [
        (["simulate", "--advection", "-0.15"], "advection", -0.15),
        (["simulate", "--advection", "-1.5e-1"], "advection", -0.15),
        (["simulate", "--advection", "-1E-1", "--force"], "advection", -0.1),
        (["montecarlo", "--sensors", "-1e-3", "0.5", "--force"], "sensors", [-1e-3, 0.5]),
        (["plane", "simulate", "--wind", "-0.1", "0.05"], "wind", [-0.1, 0.05]),
        (["plane", "simulate", "--wind", "-1e-1", "-5e-2", "--force"], "wind", [-0.1, -0.05]),
        (["plane", "simulate", "--swirl", "-5e-2"], "swirl", -0.05),
        (["plane", "simulate", "--positions", "-0.1,0.5", "0.4,-2e-1"], "positions",
         [(-0.1, 0.5), (0.4, -0.2)]),
    ],
)  # fmt: skip
def test_negative_numbers_are_values(args, dest, value):
    # argparse's own pattern for a negative number has no exponent: `-1e-1` was taken for an
    # option and the option before it refused with "expected one argument".
    from jaxsense.cli import build_parser

    parsed = build_parser().parse_args(args)
    assert getattr(parsed, dest) == value  # float() of each spelling is the same double
    assert parsed.force == ("--force" in args)  # an option after the value still is one


def test_nothing_is_suggested_for_what_is_like_no_option(capsys):
    from jaxsense.cli import build_parser

    with pytest.raises(SystemExit):
        build_parser().parse_args(["simulate", "--zzzzzz", "-5"])
    assert capsys.readouterr().err.endswith("unrecognized arguments: --zzzzzz -5\n")


# The commands the README and the docs name: the registry must hold exactly these.
DOCUMENTED_COMMANDS = {
    ("reproduce",),
    ("compare",),
    ("simulate",),
    ("estimate",),
    ("identify",),
    ("montecarlo",),
    ("sweep",),
    ("plane", "simulate"),
    ("plane", "montecarlo"),
    ("plane", "compare"),
    ("plane", "animate"),
}


def test_the_registry_is_the_one_source_of_the_commands(capsys):
    # The parser is built from the records and `main` runs the record the arguments name:
    # a command the parser has without a record, or a record that dispatches elsewhere,
    # would be a second table again.
    from jaxsense.cli import COMMANDS, GROUPS, REGISTRY, build_parser

    parser = build_parser()
    assert [spec.path for spec in REGISTRY] == list(dict.fromkeys(s.path for s in REGISTRY))
    assert {spec.path for spec in REGISTRY} == DOCUMENTED_COMMANDS
    leaves = {tuple(p.prog.split()[1:]) for p in _parsers(parser) if p.commands is None}
    assert leaves == DOCUMENTED_COMMANDS  # every command of the parser is a record's
    assert set(COMMANDS) == {" ".join(path) for path in DOCUMENTED_COMMANDS}
    for spec in REGISTRY:
        args = parser.parse_args(list(spec.path))
        assert args.spec is spec and COMMANDS[" ".join(spec.path)] is spec
        flags = {option.flag for option in spec.options}
        # where it writes is the record's: --output FILE (stdout without) or --out DIR
        assert {"file": "--output", "directory": "--out"}[spec.output] in flags, spec.path
        if spec.output == "directory":
            names = spec.files(args)
            assert names and all("/" not in name for name in names), (spec.path, names)
        with pytest.raises(SystemExit) as exit_:
            main([*spec.path, "--help"])
        assert exit_.value.code == 0
        shown = capsys.readouterr().out
        assert shown.startswith(f"usage: jaxsense {' '.join(spec.path)} "), shown[:80]
        assert spec.description.split()[0] in shown and all(flag in shown for flag in flags)
    for path in [(), *GROUPS]:  # the groups list their records' commands
        with pytest.raises(SystemExit) as exit_:
            main([*path, "--help"])
        assert exit_.value.code == 0
        shown = capsys.readouterr().out
        below = [s.path[len(path)] for s in REGISTRY if s.path[: len(path)] == path]
        assert all(word in shown for word in below), (path, below)
