"""Learning a coefficient's profile (its knot values) and the filter's initial estimate.

Checked by: the objective's gradient in every unconstrained unknown (the log of a1's knots,
a2's and a3's knots, r) under `jax.vmap` over a batch of parameter values against the
member-by-member gradients and against central differences (also under `vmap`); a small
replication study of a varying a2 (coverage within the binomial range); the command line
with `--advection-knots` and `--initial-estimate` (JSON per knot); the filter's start mean
being the process's initial estimate; the refusals before any compute (fast tier).
"""

import importlib.util
import json
import math
from argparse import Namespace
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import jaxsense as js
from jaxsense._estimate import likelihood_inputs
from jaxsense._identify import _Objective, _value_and_grad, profile_counts
from jaxsense.cli import main
from jaxsense.cli.line import _data_process, _initial_estimate

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "data" / "line_example.csv"


def _script():
    spec = importlib.util.spec_from_file_location(
        "identification_profile_numbers", ROOT / "docs" / "identification_profile_numbers.py"
    )
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    return script


def run_cli(command, capsys, *extra):
    code = main([command, "--no-progress", *extra])
    return code, capsys.readouterr()


# --- fast: refusals before any compute ------------------------------------------------------


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--advection-knots", "1"], "--advection-knots 1 is invalid: a profile needs K >= 2"),
        (["--decay-knots", "3"], "--decay-knots 3 is invalid without decay in --parameters"),
        (["--initial-estimate", "bump"], "--initial-estimate bump is invalid: give zero or paper"),
        (["--initial-estimate", "missing.npy"], "--initial-estimate missing.npy: cannot read it"),
    ],
)
def test_bad_profile_and_initial_estimate_options_are_refused_in_one_line(
    tmp_path, capsys, extra, message
):
    out = tmp_path / "out"
    code, captured = run_cli("identify", capsys, "--data", str(EXAMPLE), "--out", str(out),
                             *extra)  # fmt: skip
    assert code == 2 and not out.exists(), captured.err
    assert message in captured.err and captured.err.count("\n") == 1, captured.err


def test_an_initial_estimate_file_must_be_a_finite_1d_array(tmp_path, capsys):
    out = tmp_path / "out"
    for name, values, message in [
        ("square.npy", np.zeros((3, 3)), "an array of shape (3, 3)"),
        ("nan.npy", np.array([0.0, np.nan, 0.0]), "every value must be finite"),
    ]:
        np.save(tmp_path / name, values)
        code, captured = run_cli("estimate", capsys, "--data", str(EXAMPLE), "--out", str(out),
                                 "--initial-estimate", str(tmp_path / name))  # fmt: skip
        assert code == 2 and not out.exists() and message in captured.err, captured.err
    # a good file becomes the process's initial estimate, a PiecewiseLinear on the data
    values = np.array([0.0, 0.2, 0.1, 0.0])
    np.save(tmp_path / "good.npy", values)
    args = Namespace(initial_estimate_values=_initial_estimate(str(tmp_path / "good.npy")),
                     diffusion=5e-3, advection=0.15, decay=3e-3)  # fmt: skip
    process = _data_process(args, 1.0)
    assert isinstance(process.initial_estimate, js.PiecewiseLinear)
    np.testing.assert_array_equal(process.initial_estimate.values, values)
    assert _data_process(
        Namespace(**{**vars(args), "initial_estimate_values": "paper", "advection_knots": 3}), 1.0
    ).advection.values.shape == (3,)


def test_identify_refuses_a_function_coefficient_and_a_start_of_the_wrong_knot_count():
    data = js.read_data(EXAMPLE)
    base = js.Scenario(js.Sensors([0.3, 0.6]), mesh=js.Mesh(8), noise=js.Noise(1e-3, 1e-3),
                       observer=js.AveragedOutputs())  # fmt: skip
    river = eqx.tree_at(lambda s: s.process.advection, base, js.PiecewiseLinear([0.1, 0.2]))
    assert profile_counts(river, ("advection", "decay")) == (2, None)
    function = eqx.tree_at(lambda s: s.process, base, js.Process(advection=lambda xi: 0.1 + xi))
    with pytest.raises(ValueError, match="holds advection as a function"):
        js.identify(function, data, ("advection",))
    with pytest.raises(ValueError, match=r"need a number or 2 knot values"):
        js.identify(river, data, ("advection",), start={"advection": [0.1, 0.2, 0.3]})
    soil = eqx.tree_at(lambda s: s.process.diffusion, base, js.PiecewiseLinear([5e-3, 5e-3]))
    with pytest.raises(ValueError, match=r"diffusion=\[0.005, -0.001\] is invalid: need a fin"):
        js.identify(soil, data, ("diffusion",), start={"diffusion": [5e-3, -1e-3]})


def test_the_pages_profile_table_is_the_one_its_script_writes_from_the_json():
    script = _script()
    numbers = json.loads((ROOT / "docs" / "identification_profile.json").read_text())
    page = (ROOT / "docs" / "identification.md").read_text()
    assert f"{script.BEGIN}\n{script.render(numbers)}\n{script.END}" in page
    assert numbers["replications"] >= 50
    assert list(numbers["parameters"]) == [
        "advection[0]", "advection[1]", "advection[2]", "measurement_intensity"
    ]  # fmt: skip
    # the sequence of designs and the profile-likelihood intervals, written the same way
    sequence = f"{script.SEQUENCE_BEGIN}\n{script.render_sequence(numbers)}\n{script.SEQUENCE_END}"
    assert sequence in page
    likelihood = script.render_likelihood(numbers)
    assert f"{script.LIKELIHOOD_BEGIN}\n{likelihood}\n{script.LIKELIHOOD_END}" in page
    # nested designs (each holds the previous one's sensors), the first one the study's
    designs = [set(script.positions(h)) for h in script.SEQUENCE]
    assert all(small < large for small, large in zip(designs, designs[1:], strict=False))
    assert [e["sensors"] for e in numbers["sequence"]] == [len(d) for d in designs]
    first = numbers["sequence"][0]["parameters"]  # the m = 4 design: the study, reproduced
    for name, row in numbers["parameters"].items():
        assert {key: first[name][key] for key in row} == row, name
    assert script.binomial_range(200) == (184, 196)  # 92 %-98 %, as the page says


# --- slow: gradients under vmap, a small replication study, the command line ----------------


@pytest.mark.slow
def test_the_gradient_under_vmap_is_the_members_and_central_differences():
    # Every kind of unknown in one small program: log-knots of a1, knots of a2 and a3, log r.
    mesh = js.Mesh(4)
    process = js.Process(
        diffusion=js.PiecewiseLinear([5e-3, 8e-3]), advection=js.PiecewiseLinear([0.1, 0.2, 0.1]),
        decay=js.PiecewiseLinear([0.0, 0.05]), initial_estimate=js.paper_initial_condition,
    )  # fmt: skip
    observer = js.AveragedOutputs(js.KALMAN, js.squared_exponential_prior(mesh))
    sc = js.Scenario(js.Sensors([0.3, 0.7]), process=process, mesh=mesh, t_final=0.5,
                     noise=js.Noise(1e-3, 1e-4), observer=observer)  # fmt: skip
    data, _ = js.draw_data(sc, jax.random.key(3), 0.05)
    names = ("diffusion", "advection", "decay", "measurement_intensity")
    cost = _Objective(sc, likelihood_inputs(sc, data), jnp.array([0.01, 0.1]), names,
                      profile_counts(sc, names))  # fmt: skip
    u0 = jnp.array([math.log(5e-3), math.log(8e-3), 0.1, 0.2, 0.1, 0.0, 0.05, math.log(1e-4)])
    p = u0.shape[0]
    batch = u0 + 0.05 * jax.random.normal(jax.random.key(4), (3, p))
    batched = eqx.filter_jit(lambda c, u: jax.vmap(jax.grad(c))(u))(cost, batch)
    members = jnp.stack([_value_and_grad(cost, u)[1] for u in batch])
    np.testing.assert_allclose(batched, members, rtol=1e-10, atol=1e-10)
    # central differences of the values (2 p per member, by the compiled program above)
    h = 1e-5
    differences = jnp.array([
        [(_value_and_grad(cost, u + e)[0] - _value_and_grad(cost, u - e)[0]) / (2 * h)
         for e in h * jnp.eye(p)]
        for u in batch
    ])  # fmt: skip
    # central differences' error O(h^2 f''') plus rounding ~1e-16 |f| / h
    np.testing.assert_allclose(batched, differences, rtol=1e-6, atol=1e-6)


@pytest.mark.slow
def test_a_varying_advection_is_learnt_on_its_knots_with_calibrated_intervals():
    # The docs' profile study (docs/identification_profile_numbers.py) at 12 replications.
    script = _script()
    count = 12
    runs = script.replicate(count)
    assert runs["names"] == ("advection[0]", "advection[1]", "advection[2]",
                             "measurement_intensity")  # fmt: skip
    assert runs["knots"] == (0.0, 0.5, 1.0, None)
    assert runs["converged"].all()
    truth = script.truths()
    inside = (runs["lower"] <= truth) & (truth <= runs["upper"])
    # A calibrated 95 % interval covers Binomial(12, 0.95) times: at least 9 with
    # probability 99.8 %. The middle knot and r are identified in (almost) every fit.
    low = stats.binom.ppf(0.005, count, 0.95)
    for j in (0, 1, 3):
        assert inside[:, j].sum() >= low, (j, inside[:, j].sum())
    assert runs["identifiable"][:, 1].mean() >= 0.8 and runs["identifiable"][:, 3].all()
    # the middle knot's mean within 3 of its standard errors of the truth
    est = runs["estimates"][:, 1]
    assert abs(est.mean() - truth[1]) <= 3 * est.std(ddof=1) / math.sqrt(count)


@pytest.mark.slow
def test_identify_on_the_example_learns_a_profile_from_its_initial_estimate(tmp_path, capsys):
    out = tmp_path / "out"
    code, captured = run_cli(
        "identify", capsys, "--data", str(EXAMPLE), "--out", str(out), "--elements", "8",
        "--parameters", "advection,measurement_intensity", "--advection-knots", "2",
        "--initial-estimate", "paper",
    )  # fmt: skip
    assert code == 0, captured.err
    written = json.loads((out / "identify.json").read_text())
    assert list(written["parameters"]) == ["advection[0]", "advection[1]",
                                           "measurement_intensity"]  # fmt: skip
    for label, knot in (("advection[0]", 0.0), ("advection[1]", 1.0)):
        row = written["parameters"][label]
        assert row["parameter"] == "advection" and row["knot"] == knot
        assert row["start"] == 0.15 and row["lower"] < row["estimate"] < row["upper"]
    assert written["parameters"]["measurement_intensity"]["knot"] is None
    assert written["config"]["initial_estimate"] == "paper"
    assert written["config"]["advection_knots"] == 2
    assert set(written["flattest_direction"]) == set(written["parameters"])


@pytest.mark.slow
def test_the_filter_starts_at_the_processs_initial_estimate():
    # Without a prior (P0 = 0) the first update has zero gain: the estimate at the first
    # sample is the initial estimate's interpolant, whichever it is.
    mesh = js.Mesh(8)
    sc = js.Scenario(js.Sensors([0.3, 0.6]), mesh=mesh, noise=js.Noise(1e-3, 1e-3),
                     observer=js.AveragedOutputs(js.KALMAN, None))  # fmt: skip
    data = js.read_data(EXAMPLE)
    # (two profiles: one compiled filter; a function initial field is static, one each)
    for initial in (js.PiecewiseLinear([0.0, 0.0, 0.0]), js.PiecewiseLinear([0.0, 0.3, 0.1])):
        started = eqx.tree_at(lambda s: s.process, sc, js.Process(initial_estimate=initial))
        first = js.estimate(started, data).estimates[0]
        np.testing.assert_allclose(first, js.interpolate(mesh, initial), rtol=0, atol=1e-14)
