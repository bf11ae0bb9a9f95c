"""Bad input is refused before any compute, by every subcommand, with one line naming it.

Each case runs `jaxsense.cli.main` in-process with `diffrax.diffeqsolve` replaced by a
function that records the call and fails: a refusal must come before the first solve. That,
not a wall time, is what "before any compute" means here (a time bound fails under load).
"""

import subprocess
import sys

import diffrax
import numpy as np
import pytest

from jaxsense.cli import main

SHORT = ["--t-final", "1", "--saves", "11"]
NOISY = ["--process-noise", "1e-3"]

CASES = [
    # simulate: ranges of the model
    (["simulate", "--elements", "1"], "--elements"),
    (["simulate", "--quadrature", "1"], "--quadrature"),
    (["simulate", "--saves", "1"], "--saves"),
    (["simulate", "--t-final", "0"], "--t-final"),
    (["simulate", "--t-final", "inf"], "--t-final"),
    (["simulate", "--t-final", "nan"], "--t-final"),
    (["simulate", "--sensors", "0.05"], "positions"),
    (["simulate", "--sensors", "1.5"], "outside"),
    (["simulate", "--sensors"], "--sensors"),
    (["simulate", "--sensors", "2"], "positions=[2.0] is invalid: [2.0] outside [0, l]"),
    (["montecarlo", "--sensors", "0.5", "0.95"], "[0.95] too close to the boundary"),
    (["montecarlo", "--half-width", "0.3", "--sensors", "0.2"], "= [0.3, 0.7]"),
    (["simulate", "--half-width", "0.6"], "half_width"),
    (["simulate", "--half-width", "-0.1"], "--half-width"),
    (["simulate", "--diffusion", "0"], "--diffusion"),
    (["simulate", "--advection", "nan"], "--advection"),
    (["simulate", "--gamma", "-1"], "gamma"),
    (["simulate", "--gamma", "nan"], "--gamma"),
    (["simulate", "--search-points", "2"], "--search-points"),
    (["simulate", "--search-points", "4"], "search_points"),
    (["simulate", "--switch-period", "-0.1"], "--switch-period"),
    (["simulate", "--policy", "case3"], "--policy"),
    (["simulate", "--solver", "euler"], "--solver"),
    (["simulate", "--max-speed", "0"], "--max-speed"),
    (["simulate", "--model-elements", "1"], "--model-elements"),
    (["simulate", "--seed", "abc"], "--seed"),
    # tolerances float64 cannot deliver
    (["simulate", "--rtol", "1e-20"], "rtol"),
    (["simulate", "--rtol", "2"], "rtol"),
    (["simulate", "--atol", "-1"], "--atol"),
    # noise
    (["simulate", "--process-noise", "-1"], "--process-noise"),
    (["simulate", *NOISY, "--noise-step", "0"], "--noise-step"),
    (["simulate", *NOISY, "--noise-step", "0.003"], "time_step"),
    (["simulate", *NOISY, "--policy", "case1", "--sample-window", "1"], "sample_window"),
    # sizes that would exhaust memory, refused with the estimate
    (["simulate", "--elements", "100000000", "--solver", "tsit5"], "GiB"),
    # the default (exponential) solver refuses such a mesh first, by its own limit
    (["simulate", "--elements", "100000000"], "solver='etdrk4' is invalid with n_elements="),
    (["simulate", "--saves", "1000000000"], "GiB"),
    (["simulate", "--policy", "case1", "--switch-period", "1e-9"], "GiB"),
    # outputs that cannot be written, refused before computing
    (["simulate", "--output", "/proc/x.json"], "--output"),
    (["simulate", "--output", "/dev/null/x.json"], "--output"),
    # an output's parent must exist: a mistyped path is refused, not created (relative
    # paths are inside the test's empty working directory)
    (
        ["simulate", "--output", "missing/x.json"],
        "--output=missing/x.json is invalid: its directory missing does not exist",
    ),
    (["simulate", "--output", "/nonexistent/dir/x.json"], "its directory /nonexistent/dir"),
    (
        ["montecarlo", "--out", "missing/mc"],
        "--out=missing/mc is invalid: its parent missing does not exist",
    ),
    (
        ["montecarlo", "--out", "/nonexistent/dir/x"],
        "--out=/nonexistent/dir/x is invalid: its parent /nonexistent/dir does not exist",
    ),
    (["plane", "simulate", "--output", "missing/p.json"], "--output=missing/p.json"),
    (["plane", "animate", "--out", "missing/p"], "--out=missing/p is invalid: its parent"),
    # montecarlo
    (["montecarlo", "--runs", "1"], "--runs"),
    (["montecarlo", "--chunk-size", "0"], "--chunk-size"),
    (["montecarlo", "--runs", "100000000"], "GiB"),
    (["montecarlo", "--process-noise", "0", "--measurement-noise", "0"], "nothing is random"),
    (["montecarlo", "--policy", "case4"], "--policy"),
    (["montecarlo", "--out", "/proc/mc"], "--out"),
    (["montecarlo", "--gain", "kalman"], "--outputs averaged"),
    (["montecarlo", "--outputs", "averaged", "--policy", "case1"], "--policy case1 is invalid"),
    (["simulate", "--outputs", "averaged", "--policy", "case1-window"], "--policy case1-window"),
    (["montecarlo", "--prior-variance", "0.01"], "--outputs averaged"),
    (
        ["montecarlo", "--outputs", "averaged", "--policy", "fixed", "--gain-scale", "2"],
        "--gain-scale",
    ),
    (
        [
            "montecarlo",
            "--outputs",
            "averaged",
            "--policy",
            "fixed",
            "--gain",
            "kalman",
            "--measurement-noise",
            "0",
        ],
        "measurement_intensity",
    ),
    # sweep
    (["sweep", "--max-sensors", "0"], "--max-sensors"),
    (["sweep", "--max-sensors", "100000"], "GiB"),
    (["sweep", "--gammas", "-1"], "--gammas"),
    (["sweep", "--switch-periods", "0"], "--switch-periods"),
    (["sweep", "--half-width", "0.5"], "--half-width"),
    (["sweep", "--out", "/proc/sw"], "--out"),
    (["sweep", "--gain", "kalman"], "--outputs averaged"),
    (["sweep", "--process-noise", "0.1"], "--process-noise"),
    (["sweep", "--outputs", "averaged", "--policy", "fixed", "case1"], "--policy case1 is"),
    (
        [
            "sweep",
            "--outputs",
            "averaged",
            "--policy",
            "fixed",
            "--measurement-noise",
            "0",
            "--gain",
            "kalman",
        ],
        "measurement_intensity",
    ),  # fmt: skip
    (
        "sweep --outputs averaged --policy fixed --elements 5000 --solver tsit5".split(),
        "elements=5000 is invalid for a filter",
    ),
    # reproduce
    (["reproduce", "--runs", "1"], "--runs"),
    (["reproduce", "--out", "/proc/rep"], "--out"),
    (["reproduce", "--elements", "100000000"], "GiB"),
    (["reproduce", "--noise", "--runs", "100000000"], "GiB"),
    (["reproduce", "--switch-period", "1e-9"], "GiB"),
    # compare
    (["compare", "--model-elements", "100"], "--model-elements"),
    (["compare", "--placement-iterations", "0"], "--placement-iterations"),
    (["compare", "--layout", "three sensors"], "--layout"),
    (["compare", "--out", "/proc/cmp"], "--out"),
    (["compare", "--runs", "100000000"], "GiB"),
    (["compare", "--prior-variance", "0.5"], "--prior-variance"),
    (["compare", "--max-speeds", "0"], "--max-speeds"),
    (["compare", "--max-speeds", "inf"], "--max-speeds"),
    (["compare", "--sample-window", "0.25"], "sample_window"),  # > the window Case 1's 0.1
    (["compare", "--max-speeds", "1e9"], "GiB"),  # Case 1 at period dxi / 1e9
    # compare --gain: the filter comparison
    (["compare", "--gain", "kalman", "--no-noise"], "--no-noise"),
    (["compare", "--gain", "kalman", "--gain-scale", "2"], "--gain-scale"),
    (["compare", "--gain", "kalman", "--measurement-noise", "0"], "measurement_intensity"),
    (["compare", "--gain", "kalman", "--elements", "5000"], "elements=5000"),
    (["compare", "--gain", "kalman", "--model-elements", "100"], "--model-elements=100"),
    (["compare", "--gain", "kalman", "--train-runs", "1"], "--train-runs"),
    (["compare", "--gain", "kalman", "--prior-length-scale", "0"], "--prior-length-scale"),
    (["compare", "--gain", "kalman", "--prior-variance", "0"], "prior_variance=0.0"),
    (["compare", "--gain", "optimal"], "--gain"),
    (["compare", "--gain", "scaled", "--out", "/proc/cmpk"], "--out"),
    # no subcommand
    ([], "command"),
    # negative numbers reach the option's own check (an exponent is a number too)
    (["simulate", "--process-noise", "-1e-3"], "--process-noise: '-1e-3' is negative"),
    (["simulate", "--t-final", "-2"], "--t-final: '-2' is not a finite number > 0"),
    (["simulate", "--advection", "-inf"], "--advection: '-inf' is not a finite number"),
    (["sweep", "--gammas", "1", "-1e-2"], "--gammas: '-1e-2' is negative"),
    (["plane", "simulate", "--radius", "-1e-1"], "--radius: '-1e-1' is not a finite"),
    # no abbreviations; the closest spellings suggested
    (["plane", "animate", "--output", "x.gif"], "unrecognized arguments: --output (did you"),
    (["simulate", "--sens", "0.5"], "unrecognized arguments: --sens (did you mean --sensors"),
    (["simulate", "--polcy", "case2"], "arguments: --polcy (did you mean --policy?) case2"),
    (["simulate", "--outptu=x.json"], "--outptu=x.json (did you mean --output or --outputs?)"),
    (["montecarlo", "--chunk", "3"], "--chunk (did you mean --chunk-size?)"),
    (["plane", "simulate", "--wnd", "0", "0"], "--wnd (did you mean --wind?)"),
    (["simulate", "--policy", "case3"], "invalid choice: 'case3'"),
    (["simulate", "--policy", "case3"], "(did you mean case2 or case1?)"),
    (["simulate", "--solver", "tsit"], "(did you mean tsit5?)"),
    (["plane", "compare", "--observers", "kalmn"], "(did you mean kalman?)"),
    (["simulat"], "invalid choice: 'simulat'"),
    (["simulat"], "(did you mean simulate or estimate?)"),  # the closest first
]


@pytest.fixture
def no_solves(monkeypatch):
    """The solves started: each one is recorded (in case a caller swallows the error) and
    fails."""
    started = []

    def refuse(*args, **kwargs):
        started.append(args)
        raise AssertionError("a solve started before the bad input was refused")

    monkeypatch.setattr(diffrax, "diffeqsolve", refuse)
    return started


def test_enough_cases():
    assert len(CASES) >= 40


@pytest.mark.parametrize(("args", "needle"), CASES, ids=[" ".join(a) for a, _ in CASES])
def test_refused_before_compute_with_one_line(
    args, needle, tmp_path, monkeypatch, capsys, no_solves
):
    monkeypatch.chdir(tmp_path)  # default output directories land here
    try:
        code = main(args)
    except SystemExit as exit_:  # argparse's refusals
        code = exit_.code
    captured = capsys.readouterr()
    assert no_solves == []  # refused before the first solve
    assert code == 2, captured.err
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert needle in lines[0], lines[0]
    assert "Traceback" not in captured.err
    assert captured.out == ""
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_a_refusal_from_a_fresh_process_has_no_traceback(tmp_path):
    # The in-process cases above share one interpreter; this is what a user's shell sees.
    result = subprocess.run(
        [sys.executable, "-m", "jaxsense", "simulate", "--rtol", "1e-20"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "rtol=1e-20 is invalid" in result.stderr
    assert "Traceback" not in result.stderr and result.stdout == ""


@pytest.mark.parametrize(
    ("args", "positions", "half_width"),
    [
        (["simulate", "--sensors", "2"], [2.0], 0.1),
        (["simulate", "--sensors", "0.5", "0.05"], [0.5, 0.05], 0.1),
        (["montecarlo", "--half-width", "0.2", "--sensors", "0.85"], [0.85], 0.2),
        (["montecarlo", "--half-width", "0.6"], [0.5], 0.6),
    ],
)
def test_the_cli_refuses_sensors_in_the_library_s_words(args, positions, half_width, cli):
    # The command line checks the centres before it imports JAX; its line is the one the
    # library's Scenario gives for the same problem.
    from jaxsense.studies.paper import StudyConfig, make_scenario

    with pytest.raises(ValueError) as library:
        make_scenario(positions, "fixed", StudyConfig(half_width=half_width))
    result = cli(*args)
    assert result.returncode == 2
    assert result.stderr == f"jaxsense {args[0]}: error: {library.value}\n"


# Refusals of the options alone: each answers before JAX is imported (the records' checks).
BEFORE_JAX = [
    (["simulate", "--sensors", "0.5", "2"], "positions=[0.5, 2.0] is invalid: [2.0] outside"),
    (["simulate", "--gain", "kalman"], "use --outputs averaged"),
    (["simulate", "--initial-state", "prior"], "--initial-state prior is invalid"),
    (["simulate", "--outputs", "averaged", "--gain-scale", "2"], "it needs --gain scaled"),
    (["montecarlo", "--process-noise", "0", "--measurement-noise", "0"], "nothing is random"),
    (["montecarlo", "--outputs", "averaged", "--policy", "case1"], "--policy case1 is invalid"),
    (["sweep", "--process-noise", "0.1"], "the paper's sweep is noise-free"),
    (["compare", "--model-elements", "100"], "--model-elements=100 is invalid"),
    (["compare", "--gain", "kalman", "--no-noise"], "--no-noise is invalid with --gain"),
    (["plane", "simulate", "--positions", "0.05,0.5"], "must lie inside the rectangle"),
    (["plane", "montecarlo", "--positions", "0.5,0.5", "0.52,0.5"], "min_separation=0.1"),
    (["plane", "animate", "--grid", "8", "8", "8"], "--grid=[8, 8, 8] is invalid"),
    (["plane", "compare", "--t-final", "1", "--dt", "2"], "dt=2.0 is invalid"),
    (["plane", "simulate", "--gain", "kalman"], "use --outputs averaged"),
]


def test_option_refusals_come_before_jax_is_imported(tmp_path):
    # A fresh interpreter (this one has JAX already): every refusal leaves JAX unimported.
    code = (
        "import sys\n"
        "from jaxsense.cli import main\n"
        f"for argv in {[argv for argv, _ in BEFORE_JAX]!r}:\n"
        "    assert main([*argv, '--output' if 'simulate' in argv[:2] else '--out', "
        f"{str(tmp_path / 'x')!r}]) == 2, argv\n"
        "print(sorted(m for m in ('jax', 'equinox', 'diffrax') if m in sys.modules))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout == "[]\n"
    lines = result.stderr.strip().splitlines()
    assert len(lines) == len(BEFORE_JAX), lines
    for line, (argv, message) in zip(lines, BEFORE_JAX, strict=True):
        command = " ".join(argv[:2] if argv[0] == "plane" else argv[:1])
        assert line.startswith(f"jaxsense {command}: error: ") and message in line, line
    assert not (tmp_path / "x").exists()


def test_a_large_sweep_is_not_refused_for_its_member_count():
    # The memory estimate of a batch counts sensor slots on the last axis, not members.
    import jax.numpy as jnp

    from jaxsense import Mesh, Scenario, Sensors, sweep

    base = Scenario(Sensors(jnp.asarray([0.5])), mesh=Mesh(8), t_final=0.5, num_saves=3)
    batch, _ = sweep.grid(base, {"positions": [[p] for p in np.linspace(0.2, 0.8, 50)]})
    per_member = base.memory_estimate() + base.trajectory_bytes()
    assert batch.memory_estimate() + batch.trajectory_bytes() == per_member
