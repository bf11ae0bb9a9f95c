"""The noise options of the command line: `jaxsense montecarlo` and `simulate --seed`."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import numpy_reference as ref
import pytest

from jaxsense.cli import MONTECARLO_FILES, main

ROOT = Path(__file__).resolve().parents[1]
MC_ARGS = [
    "montecarlo",
    "--runs",
    "4",
    "--chunk-size",
    "2",
    "--t-final",
    "1",
    "--saves",
    "11",
    "--policy",
    "fixed",
    "case2",
    "--no-progress",
]
STATISTICS = (
    "error_mean",
    "error_std",
    "error_quantiles",
    "position_mean",
    "position_std",
    "position_quantiles",
)


def run_cli(*args):
    """`python -m jaxsense` in a subprocess, importing this checkout's package."""
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    return subprocess.run(
        [sys.executable, "-m", "jaxsense", *args],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
        cwd=ROOT,
    )


def initial_error_norm(n: int = 80) -> float:
    """`||P_n x(0) - 0||_L2` from the NumPy reference (every run starts there)."""
    nodes = np.arange(1, n) / n
    x0 = np.sin(np.pi * nodes) * np.exp(-7 * nodes**2)
    mass = ref.system_matrices(n, 1.0, 5e-3, 0.15, 3e-3)[0]
    return float(np.sqrt(x0 @ mass @ x0))


@pytest.fixture(scope="module")
def montecarlo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("mc") / "out"
    done = run_cli(*MC_ARGS, "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert "4 runs per policy, 2 policies" in done.stdout
    return out


def test_montecarlo_writes_its_files(montecarlo_dir):
    out = montecarlo_dir
    assert sorted(p.name for p in out.iterdir()) == sorted(MONTECARLO_FILES)
    for name in ("montecarlo_error.png", "montecarlo_paths.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000  # a drawn figure

    payload = json.loads((out / "montecarlo.json").read_text())
    assert set(payload) >= {"config", "statistics", "wall_time_s"}
    config = payload["config"]
    assert config["policies"] == ["fixed", "case2"] and config["sensors"] == [0.5]
    assert config["runs"] == 4 and config["chunk_size"] == 2 and config["t_final"] == 1.0
    for key in ("process_noise", "measurement_noise", "noise_step", "sample_window", "seed"):
        assert key in config, key
    assert config["process_noise"] > 0 and config["measurement_noise"] > 0  # noisy defaults

    stats = payload["statistics"]
    assert set(stats["policies"]) == {"fixed", "case2"}
    assert sorted(stats["ranking_by_mean_integrated_squared_error"]) == ["case2", "fixed"]
    npz = np.load(out / "montecarlo.npz")
    assert set(npz.files) == {"times"} | {
        f"{policy}/{name}" for policy in ("fixed", "case2") for name in STATISTICS
    }
    np.testing.assert_allclose(npz["times"], np.linspace(0.0, 1.0, 11), rtol=0, atol=1e-15)
    expected_shapes = {
        "error_mean": (11,),
        "error_std": (11,),
        "error_quantiles": (5, 11),
        "position_mean": (11, 1),
        "position_std": (11, 1),
        "position_quantiles": (5, 11, 1),
    }
    e0 = initial_error_norm()
    for policy, record in stats["policies"].items():
        assert record["runs"] == 4 and record["failures"] == 0
        for name in (*STATISTICS, "integrated_squared_error_mean", "integrated_squared_error_std"):
            assert name in record, (policy, name)
        for name, shape in expected_shapes.items():
            assert np.shape(record[name]) == shape, (policy, name)
            # the npz holds the same numbers as the JSON
            np.testing.assert_array_equal(npz[f"{policy}/{name}"], record[name])
        mean, std = np.asarray(record["error_mean"]), np.asarray(record["error_std"])
        # every run starts from the same estimate error; the noise spreads them later
        assert std[0] == 0.0
        np.testing.assert_allclose(mean[0], e0, rtol=1e-12)  # same interpolant, rounding
        assert np.all(std[1:] > 0)
        quantiles = np.asarray(record["error_quantiles"])
        assert np.all(np.diff(quantiles, axis=0) >= 0)  # 5 % <= 25 % <= ... <= 95 %
        np.testing.assert_array_equal(np.asarray(record["position_mean"])[0], [0.5])
    fixed = np.asarray(stats["policies"]["fixed"]["position_std"])
    np.testing.assert_array_equal(fixed, np.zeros_like(fixed))  # fixed sensors stay put
    assert np.asarray(stats["policies"]["case2"]["position_std"])[-1, 0] > 0


def test_montecarlo_refuses_to_overwrite(montecarlo_dir, cli):
    before = {p.name: p.read_bytes() for p in montecarlo_dir.iterdir()}
    done = cli(*MC_ARGS, "--out", str(montecarlo_dir))
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert "refusing to overwrite" in lines[0] and "--force" in lines[0]
    assert {p.name: p.read_bytes() for p in montecarlo_dir.iterdir()} == before


def test_montecarlo_without_noise_is_an_argument_error(tmp_path, cli):
    out = tmp_path / "none"
    done = cli("montecarlo", "--process-noise", "0", "--measurement-noise", "0", "--out", str(out))
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "jaxsense montecarlo: error: --process-noise and --measurement-noise are both 0: "
        "nothing is random"
    ]
    assert not out.exists()


def test_montecarlo_gain_runs_that_filter_from_prior_draws(tmp_path, capsys):
    # `--outputs averaged --gain kalman --prior-variance v`: the CLI's ensemble is
    # run_ensemble's with that gain and prior (whose statistics are checked against
    # tr(M P) in test_filtering), and every run starts from its own draw of the error.
    import equinox as eqx

    import jaxsense.montecarlo as montecarlo
    from jaxsense import AveragedOutputs, Gain
    from jaxsense._filtering import squared_exponential_prior
    from jaxsense.cli import build_parser
    from jaxsense.cli.line import config as _config
    from jaxsense.studies import paper

    args = [
        *MC_ARGS[:-3], "fixed", "--elements", "10", "--model-elements", "10",
        "--outputs", "averaged", "--gain", "kalman", "--prior-variance", "0.01",
    ]  # fmt: skip
    assert main([*args, "--no-progress", "--out", str(tmp_path / "mc")]) == 0
    capsys.readouterr()
    payload = json.loads((tmp_path / "mc" / "montecarlo.json").read_text())
    config = payload["config"]
    assert (config["outputs"], config["gain"], config["prior_variance"]) == (
        "averaged", "kalman", 0.01
    )  # fmt: skip
    record = payload["statistics"]["policies"]["fixed"]
    assert record["failures"] == 0 and np.asarray(record["error_std"])[0] > 0

    study = _config(build_parser().parse_args(args))
    scenario = paper.make_scenario([0.5], "fixed", study, noisy=True)
    prior = squared_exponential_prior(scenario.mesh, 0.01, 0.1)
    scenario = eqx.tree_at(lambda s: s.observer, scenario, AveragedOutputs(Gain("kalman"), prior))
    ensemble = montecarlo.run_ensemble(scenario, runs=4, seed=study.seed, chunk_size=2)
    stats = montecarlo.statistics(ensemble)
    np.testing.assert_array_equal(record["error_mean"], np.asarray(stats.error_mean))


SMALL = ["--elements", "20", "--t-final", "1", "--saves", "11"]


def simulate_json(capsys, *args) -> dict:
    assert main(["simulate", *SMALL, *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_simulate_seed_fixes_the_noise(capsys):
    first = simulate_json(capsys, "--process-noise", "1e-3", "--seed", "3")
    again = simulate_json(capsys, "--process-noise", "1e-3", "--seed", "3")
    other = simulate_json(capsys, "--process-noise", "1e-3", "--seed", "4")
    assert first["config"]["noisy"] is True and first["config"]["seed"] == 3
    assert first["config"]["process_noise"] == 1e-3
    assert first["config"]["measurement_noise"] == 0.0  # simulate is noise-free by default
    assert first["solver"]["name"] == "stochastic_exponential_rk2 (fixed step)"  # the default
    assert first["config"]["noise_method"] == "exponential"
    assert first["solver"]["num_steps"] == round(1.0 / first["config"]["noise_step"]) == 40
    assert first["error_l2"] == again["error_l2"]
    assert first["integrated_squared_error"] == again["integrated_squared_error"]
    assert first["error_l2"][0] == other["error_l2"][0]  # same initial error
    assert all(a != b for a, b in zip(first["error_l2"][1:], other["error_l2"][1:], strict=True))


@pytest.mark.slow  # a program of its own (GeneralShARK, no longer the default)
def test_simulate_with_the_shark_noise_step(capsys):
    # --noise-method shark runs Noise(method="shark") at its own step when --noise-step is
    # not given: the JSON names the step and its count, and the Python API's run of the
    # same key gives the same numbers.
    args = ["--process-noise", "1e-3", "--seed", "3"]
    run = simulate_json(capsys, *args, "--noise-method", "shark")
    assert run["config"]["noise_method"] == "shark" and run["config"]["noise_step"] == 0.005
    assert run["solver"]["name"] == "general_shark (fixed step)"
    assert run["solver"]["num_steps"] == 200  # T / noise step
    import jax

    import jaxsense as js
    from jaxsense.cli import build_parser
    from jaxsense.cli.line import config as _config
    from jaxsense.studies import paper

    parsed = build_parser().parse_args(["simulate", *SMALL, *args, "--noise-method", "shark"])
    scenario = paper.make_scenario([0.5], "fixed", _config(parsed), noisy=True)
    assert scenario.noise.method == "shark" and scenario.noise.time_step == 0.005
    python = js.simulate(scenario, jax.random.key(3))
    np.testing.assert_allclose(run["error_l2"], np.asarray(python.error_norms), rtol=1e-12)


def test_simulate_without_noise_ignores_the_seed(capsys):
    a = simulate_json(capsys, "--seed", "3")
    b = simulate_json(capsys, "--seed", "4")
    assert a["config"]["noisy"] is False and a["solver"]["name"] == "etdrk4"  # the library's
    assert a["error_l2"] == b["error_l2"]
    # and the noisy run of the same model differs from it
    noisy = simulate_json(capsys, "--measurement-noise", "1e-3", "--seed", "3")
    assert noisy["error_l2"][1:] != a["error_l2"][1:]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--process-noise", "-1"], "argument --process-noise: '-1' is negative"),
        (["--measurement-noise", "nan"], "argument --measurement-noise: 'nan' is not a finite"),
        (["--noise-step", "0"], "argument --noise-step: '0' is not a finite number > 0"),
        (
            ["--process-noise", "1e-3", "--noise-step", "0.003", "--sample-window", "0.006"],
            "t_final=1.0 is invalid with noise: need a whole multiple of noise.time_step=0.003",
        ),
    ],
)
def test_simulate_noise_argument_errors(capsys, args, message):
    try:
        code = main(["simulate", *SMALL, *args])
    except SystemExit as exit_:  # argparse rejects a malformed value itself
        code = exit_.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


@pytest.mark.slow
def test_an_interrupted_montecarlo_resumes_to_the_same_files(tmp_path, monkeypatch, capsys):
    # Interrupt in-process after one chunk (as Ctrl-C would), resume in a fresh process,
    # and compare with an uninterrupted run: the NPZ arrays are identical bit for bit.
    import jaxsense.montecarlo as montecarlo

    args = [*MC_ARGS[:-3], "fixed", "--no-progress"]  # one policy, 2 chunks of 2 runs
    batch, calls = montecarlo._batch, []

    def interrupt_second(*a):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return batch(*a)

    monkeypatch.setattr(montecarlo, "_batch", interrupt_second)
    out = tmp_path / "resumed"
    assert main([*args, "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and "resume" in err and "Traceback" not in err
    assert not (out / "montecarlo.npz").exists()
    monkeypatch.undo()

    resumed = run_cli(*args, "--out", str(out))
    assert resumed.returncode == 0, resumed.stderr
    assert not (out / ".parts").exists()  # removed once the run completed
    assert main([*args, "--out", str(tmp_path / "whole")]) == 0
    with np.load(out / "montecarlo.npz") as a, np.load(tmp_path / "whole" / "montecarlo.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for name in a.files:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_default_policies_leave_out_case1_for_a_filter():
    # A filter cannot run Case 1 (the averaged outputs do not measure its argmax): the
    # default lists of montecarlo and sweep drop it with --outputs averaged; a --policy
    # that names it is kept, and refused (test_bad_input.py).
    from jaxsense.cli import MONTECARLO_POLICIES, SWEEP_POLICIES, build_parser
    from jaxsense.cli.line import chosen_policies as _chosen_policies

    parser = build_parser()
    for command, default in (("montecarlo", MONTECARLO_POLICIES), ("sweep", SWEEP_POLICIES)):
        assert "case1" in default
        averaged = parser.parse_args([command, "--outputs", "averaged"])
        assert _chosen_policies(averaged, default) == [p for p in default if p != "case1"]
        assert _chosen_policies(parser.parse_args([command]), default) == default
        given = parser.parse_args([command, "--outputs", "averaged", "--policy", "case1"])
        assert _chosen_policies(given, default) == ["case1"]
