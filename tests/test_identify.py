"""Learning the process from data (`jaxsense.identify`, `jaxsense identify`).

Checked by: the objective's gradient in the unconstrained parameters against central
differences; a replication study on data drawn by `draw_data` with known parameters (the
estimates' mean against the truth within its standard error, the 95 % intervals' coverage
within the binomial range); an unidentifiable parameter flagged (a flat profile of the
likelihood); the command line on the two committed example data sets. The fast tier checks
only the refusals, before any compute.
"""

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import jaxsense as js
from jaxsense._estimate import likelihood_inputs
from jaxsense._identify import PARAMETERS, WIND_PARAMETERS, _Objective, _value_and_grad
from jaxsense.cli import main

ROOT = Path(__file__).resolve().parents[1]
MESH = js.Mesh(8)
NAMES = ("advection", "decay", "measurement_intensity")  # one compiled objective for all
TRUTH = np.array([0.15, 3e-3, 1e-4])
START = {"advection": 0.05, "decay": 0.0, "measurement_intensity": 3e-4}
STEP = 0.05


def scenario() -> js.Scenario:
    # The initial field is known up to an honest prior, so the likelihood is the model's.
    process = js.Process(
        initial_condition=js.paper_initial_condition, initial_estimate=js.paper_initial_condition
    )
    return js.Scenario(
        js.Sensors([0.2, 0.4, 0.6, 0.8]), process=process, mesh=MESH, t_final=2.0,
        noise=js.Noise(1e-3, 1e-4),
        observer=js.AveragedOutputs(js.KALMAN, js.squared_exponential_prior(MESH),
                                    initial_state="prior"),
    )  # fmt: skip


@pytest.fixture(scope="module")
def replications():
    sc = scenario()
    count = 100
    fits = []
    for seed in range(count):
        data, _ = js.draw_data(sc, jax.random.key(seed), STEP)
        fits.append(js.identify(sc, data, NAMES, start=START))
    return sc, fits


@pytest.mark.slow
def test_the_objectives_gradient_in_every_unconstrained_parameter_is_central_differences():
    # All seven parameters in one program: every path into the scenario (the process, the
    # noise, the rebuilt prior) and every transform is differentiated.
    names = tuple(name for name in PARAMETERS if name not in WIND_PARAMETERS)  # the line's
    sc = scenario()
    data, _ = js.draw_data(sc, jax.random.key(1000), STEP)
    cost = _Objective(sc, likelihood_inputs(sc, data), jnp.array([0.01, 0.1]), names)
    u = jnp.array([math.log(6e-3), 0.1, 0.01, math.log(2e-3), math.log(2e-4), math.log(0.02),
                   math.log(0.15)])  # fmt: skip
    _, grad = _value_and_grad(cost, u)
    h = 1e-5
    for j in range(len(names)):
        e = jnp.zeros(len(names)).at[j].set(h)
        difference = (_value_and_grad(cost, u + e)[0] - _value_and_grad(cost, u - e)[0]) / (2 * h)
        # central differences' error O(h^2 f''') plus rounding ~1e-16 |f| / h
        assert float(grad[j]) == pytest.approx(float(difference), rel=1e-6, abs=1e-6), names[j]


@pytest.mark.slow
def test_over_replications_the_estimates_are_unbiased_and_the_intervals_cover(replications):
    _, fits = replications
    count = len(fits)
    assert all(bool(f.converged) for f in fits)
    estimates = np.array([f.estimates for f in fits])
    inside = np.array([(f.lower <= TRUTH) & (TRUTH <= f.upper) for f in fits])
    # The coverage count of a calibrated 95 % interval over 100 draws is Binomial(100, 0.95):
    # at least 89 with probability 99.5 %, and at most 99 (the upper bound) with
    # probability 99.4 % (all 100 has 0.95^100 = 0.6 %).
    low, high = stats.binom.ppf(0.005, count, 0.95), 0.99 * count
    for j in (0, 2):  # advection and r: identified by these data
        mean = estimates[:, j].mean()
        standard_error = estimates[:, j].std(ddof=1) / math.sqrt(count)
        # the mean within 3 standard errors of the truth (a 0.3 % two-sided false alarm;
        # maximum likelihood's O(1/k) bias is well below one standard error here)
        assert abs(mean - TRUTH[j]) <= 3 * standard_error, (j, mean, standard_error)
        assert low <= inside[:, j].sum() <= high, (j, inside[:, j].sum())
        # the Laplace standard errors are the estimates' spread (within 25 %)
        laplace = np.median([float(f.standard_errors[j]) for f in fits])
        assert laplace == pytest.approx(estimates[:, j].std(ddof=1), rel=0.25)
        assert all(bool(f.identifiable[j]) for f in fits)


@pytest.mark.slow
def test_a_decay_the_data_cannot_see_is_flagged_and_its_profile_is_flat(replications):
    sc, fits = replications
    # a3 = 3e-3 over t = 2 changes the field by 0.6 %: far below the noise.
    flagged = np.mean([not bool(f.identifiable[1]) for f in fits])
    assert flagged >= 0.95
    fit = fits[0]
    assert float(fit.relative_standard_errors[1]) > 1.0
    assert float(fit.standard_errors[1]) > 3 * abs(TRUTH[1])
    # The profile: the log-likelihood at a3 = 0 and at twice the truth differs by less
    # than the 95 % likelihood-ratio threshold (chi2_1 / 2 = 1.92): a flat profile.
    data, _ = js.draw_data(sc, jax.random.key(0), STEP)
    cost = _Objective(sc, likelihood_inputs(sc, data), jnp.array([0.01, 0.1]), NAMES)
    at = [float(_value_and_grad(cost, jnp.array([0.15, a3, math.log(1e-4)]))[0])
          for a3 in (0.0, 6e-3)]  # fmt: skip
    assert abs(at[0] - at[1]) < 1.92


def run_identify(path, out, capsys, *extra):
    code = main(["identify", "--data", str(path), "--out", str(out), "--no-progress", *extra])
    return code, capsys.readouterr()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["line_example.csv", "numpy_example.csv"])
def test_identify_runs_on_the_committed_example_data(tmp_path, capsys, name):
    out = tmp_path / "out"
    profiled = name == "numpy_example.csv"  # and r's profile-likelihood interval
    code, captured = run_identify(
        ROOT / "examples" / "data" / name, out, capsys,
        "--parameters", "advection,measurement_intensity", "--elements", "8",
        *(["--profile-likelihood", "measurement_intensity"] if profiled else []),
    )  # fmt: skip
    assert code == 0, captured.err
    assert ("95 % profile likelihood [" in captured.out) == profiled, captured.out
    written = json.loads((out / "identify.json").read_text())
    assert list(written["parameters"]) == ["advection", "measurement_intensity"]
    r = written["parameters"]["measurement_intensity"]
    assert r["lower"] < r["estimate"] < r["upper"] and r["standard_error"] > 0
    if profiled:
        assert r["profile_likelihood_lower"] < r["estimate"] < r["profile_likelihood_upper"]
        assert "profile_likelihood_lower" not in written["parameters"]["advection"]
    assert written["log_likelihood"] >= written["start_log_likelihood"]
    assert isinstance(written["converged"], bool)


def test_unknown_parameter_names_and_bad_starts_are_refused_before_any_compute(tmp_path, capsys):
    out = tmp_path / "out"
    code, captured = run_identify(ROOT / "examples" / "data" / "numpy_example.csv", out, capsys,
                                  "--parameters", "advection,wind")  # fmt: skip
    assert code == 2 and not out.exists()
    assert "--parameters: parameter 'wind' is invalid: choose from diffusion" in captured.err
    code, captured = run_identify(ROOT / "examples" / "data" / "numpy_example.csv", out, capsys,
                                  "--profile-likelihood", "decay")  # fmt: skip
    assert code == 2 and not out.exists()
    assert "--profile-likelihood decay is invalid: name a parameter of --parameters" in (
        captured.err
    )
    bad = tmp_path / "bad.csv"  # the data's checks are estimate's: a bad file, one line
    bad.write_text((ROOT / "examples" / "data" / "numpy_example.csv").read_text()
                   .replace("0.0500,probe,0.522479", "0.0500,probe,1.522479"))  # fmt: skip
    code, captured = run_identify(bad, out, capsys)
    assert code == 2 and not out.exists() and captured.err.count("\n") == 1
    assert "row 2" in captured.err and "jaxsense identify: error:" in captured.err, captured.err
    with pytest.raises(ValueError, match="a parameter is named twice"):
        js.identify(None, None, ("advection", "advection"))
    with pytest.raises(ValueError, match="parameters=.. is invalid: choose at least one"):
        js.identify(None, None, ())


def test_the_pages_replication_table_is_the_one_its_script_writes_from_the_json():
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "identification_numbers", ROOT / "docs" / "identification_numbers.py"
    )
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    numbers = json.loads((ROOT / "docs" / "identification.json").read_text())
    page = (ROOT / "docs" / "identification.md").read_text()
    assert f"{script.BEGIN}\n{script.render(numbers)}\n{script.END}" in page
    assert numbers["replications"] >= 50 and set(numbers["parameters"]) == set(script.NAMES)
