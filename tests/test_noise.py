"""Noisy simulations: the noise-free path unchanged, reproducibility, the SDE's law, order.

The Galerkin SDE (N = n - 1 unknowns, `M` mass, `A = -a1 K - a2 G - a3 M`):

    dX    = M^-1 A X dt + M^-1 B1 sqrt(q) dW_0
    dXbar = M^-1 A Xbar dt                                   (nominal, noise-free)
    dXhat = M^-1 A Xhat dt + M^-1 Q(s)(X - Xhat) dt + sum_k M^-1 N_k sqrt(r) dW_k

with `B1_i = ∫ b1 phi_i` (`b1 = 1`) and `N_k = ∫ c_k d_k phi_i`. Every matrix the law
checks compare against comes from `numpy_reference` (dense quadrature, no jaxsense), and
the moments from the exact solution of the linear SDE (matrix exponentials), not from a
solver. Statistical checks use fixed keys (deterministic), with bounds of `Z` standard
errors of the estimator at hand, `Z` chosen so that a correct implementation falls outside
one bound with probability 1e-6.
"""

import functools
import textwrap
from pathlib import Path

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import numpy_reference as ref
import pytest
import scipy.linalg
import scipy.stats

from jaxsense import (
    FixedGuidance,
    LyapunovGuidance,
    Mesh,
    Noise,
    Observer,
    Process,
    Result,
    Scenario,
    Sensors,
    SolverSettings,
    SwitchingGuidance,
    simulate,
)
from jaxsense._brownian import GridBrownianPath
from jaxsense._defaults import LIBRARY, StudyConfig

Z = scipy.stats.norm.isf(0.5e-6)  # ~ 4.9: two-sided probability 1e-6 per bound

N_ELEMENTS = 20
# The noise model's references (and the pre-noise code) use the paper's Gauss rule and
# the adaptive Tsit5 for the noise-free runs; the default engine is tested elsewhere.
MESH = Mesh(N_ELEMENTS, sensor_rule="gauss")
NOISE_FREE_SOLVER = SolverSettings("tsit5")
T_FINAL = 2.0
SAVES = 9  # every 0.25
POSITIONS = (0.45, 0.55)
DXI = 0.1
SIGMA_MIN, SIGMA_MAX = 0.1, 1.0  # QuarticNoiseProfile defaults
STEP = 0.005  # GeneralShARK's step (NOISE_STEPS["shark"]); this file tests that method
WINDOW = 0.05  # a multiple of STEP and STEP / 2, below the Case 1 period
SWITCH_PERIOD, SEARCH_POINTS, GAMMA = 0.5, 201, 1.0  # the paper study's defaults
POLICIES = {
    "fixed": FixedGuidance(),
    "case1": SwitchingGuidance(SWITCH_PERIOD, SEARCH_POINTS),
    "case2": LyapunovGuidance(GAMMA),
}
PROCESS = Process()
A1, A2, A3 = float(PROCESS.diffusion), float(PROCESS.advection), float(PROCESS.decay)


def make_scenario(policy: str, noise: Noise | None = None, positions=POSITIONS) -> Scenario:
    return Scenario(
        Sensors(jnp.asarray(positions, dtype=float)),
        mesh=MESH,
        policy=POLICIES[policy],
        t_final=T_FINAL,
        num_saves=SAVES,
        noise=noise,
        solver=NOISE_FREE_SOLVER,
    )


def noise(q: float, r: float, step: float = STEP) -> Noise:
    # intensities are array leaves: every (q, r) at one step shares one compilation
    return Noise(q, r, time_step=step, sample_window=WINDOW, method="shark")


@functools.cache
def adaptive_run(policy: str):
    return simulate(make_scenario(policy))


@functools.cache
def noisy_run(policy: str, q: float, r: float, seed: int, step: float = STEP):
    return simulate(make_scenario(policy, noise(q, r, step)), jax.random.key(seed))


def leaves(trajectory) -> list[np.ndarray]:
    return [np.asarray(a) for a in jax.tree.leaves(trajectory)]


def all_fields(trajectory) -> np.ndarray:
    """States, estimates and sensor positions at every save time, flattened."""
    return np.concatenate(
        [
            np.ravel(trajectory.states),
            np.ravel(trajectory.estimates),
            np.ravel(trajectory.sensor_positions),
        ]
    )


# ----------------------------------------------------------------- the reference model


NODES = np.arange(1, N_ELEMENTS) / N_ELEMENTS
MASS, _, _, SYSTEM = ref.system_matrices(N_ELEMENTS, 1.0, A1, A2, A3)
X0 = np.sin(np.pi * NODES) * np.exp(-7 * NODES**2)  # nodal interpolant (NOTES item 4)
PROCESS_INPUT = np.linalg.solve(MASS, ref.load(N_ELEMENTS, 1.0, 2, np.ones_like))  # M^-1 B1


def measurement_inputs(positions) -> np.ndarray:
    """Columns `M^-1 N_k`, `N_k = ∫ c_k d_k phi_i`, from the printed shapes."""
    rows = [
        ref.load(
            N_ELEMENTS,
            1.0,
            2,
            lambda x, s=s: (
                ref.paper_box(x, s, DXI) * ref.noise_profile(x, s, DXI, SIGMA_MIN, SIGMA_MAX)
            ),
        )
        for s in positions
    ]
    return np.linalg.solve(MASS, np.stack(rows, axis=1))


def closed_loop(positions) -> np.ndarray:
    """`M^-1 (A - Q(s))`."""
    return np.linalg.solve(MASS, SYSTEM - ref.observer_gain(N_ELEMENTS, 1.0, 2, positions, DXI))


def covariances(drift: np.ndarray, source: np.ndarray, times: np.ndarray) -> np.ndarray:
    """`P(t)` of `P' = F P + P F^T + S`, `P(0) = 0`, at uniformly spaced `times`.

    Exactly: `P(t + tau) = e^{F tau} P(t) e^{F^T tau} + P(tau)`, with `P(tau)` from Van
    Loan's block exponential `expm([[-F, S], [0, F^T]] tau)`. `tau` is small (1/64 of the
    save spacing) because that block holds `e^{-F tau}`, whose size grows like
    `e^{|F| tau}`: over the whole horizon the cancellation would cost every digit.
    """
    n = drift.shape[0]
    spacing = times[1] - times[0]
    substeps = 64
    tau = spacing / substeps
    block = scipy.linalg.expm(np.block([[-drift, source], [np.zeros((n, n)), drift.T]]) * tau)
    p_tau = block[n:, n:].T @ block[:n, n:]
    e_tau = scipy.linalg.expm(drift * tau)
    out, p = [np.zeros((n, n))], np.zeros((n, n))
    for _ in range(len(times) - 1):
        for _ in range(substeps):
            p = e_tau @ p @ e_tau.T + p_tau
        out.append(p)
    return np.stack(out)


# ----------------------------------------------------------------- noise-free path


@pytest.mark.parametrize("policy", list(POLICIES))
def test_noise_free_run_is_unchanged_by_the_noise_code(policy):
    first = adaptive_run(policy)
    again = simulate(
        Scenario(
            Sensors(list(POSITIONS)),
            mesh=MESH,
            policy=POLICIES[policy],
            t_final=T_FINAL,
            num_saves=SAVES,
            solver=NOISE_FREE_SOLVER,
        )
    )
    for a, b in zip(leaves(first), leaves(again), strict=True):
        np.testing.assert_array_equal(a, b)
    # noise-free, the nominal process is the true state itself
    np.testing.assert_array_equal(first.nominal_states, first.states)
    assert bool(first.succeeded)


PRE_NOISE_COMMIT = "537015c"  # the last commit before the noise work (no Noise, no key)

# Run in a subprocess on the exported old package; argv: output file, package root, config.
_PRE_NOISE_SCRIPT = textwrap.dedent(
    """
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np
    import jaxsense
    from jaxsense import FixedGuidance, LyapunovGuidance, Mesh, Scenario, Sensors
    from jaxsense import SwitchingGuidance, simulate
    assert jaxsense.__file__.startswith(sys.argv[2]), jaxsense.__file__
    c = json.loads(sys.argv[3])
    policies = {
        "fixed": FixedGuidance(),
        "case1": SwitchingGuidance(c["switch_period"], c["search_points"]),
        "case2": LyapunovGuidance(c["gamma"]),
    }
    out = {}
    for name, policy in policies.items():
        scenario = Scenario(Sensors(jnp.asarray(c["positions"])), mesh=Mesh(c["elements"]),
                            policy=policy, t_final=c["t_final"], num_saves=c["saves"])
        tr = simulate(scenario)
        for field in c["fields"]:
            out[name + "/" + field] = np.asarray(getattr(tr, field))
    np.savez(sys.argv[1], **out)
    """
)
_COMPARED = (
    "states",
    "estimates",
    "sensor_positions",
    "error_norms",
    "integrated_squared_error",
    "num_steps",
)


@pytest.mark.slow
def test_noise_free_run_matches_the_pre_noise_code():
    """The noise-free path still gives the core study's results.

    The reference is stored: `tests/data/pre_noise_reference.npz` was written by
    `_PRE_NOISE_SCRIPT` on the package of commit `PRE_NOISE_COMMIT` (`git archive
    537015c jaxsense`), so the test needs no git history. Bitwise equality held until the
    banded-operator refactor reassociated a few sums. Fixed sensors and Case 1 (smooth
    right-hand sides) still agree to round-off (measured 4e-16). Case 2's velocity has
    kinks where quadrature points cross the shaping function's breakpoints, so a
    round-off change moves its adaptive step sequence (366 vs 370 steps) and the runs then
    agree to solver accuracy (measured 7e-8, against the 1e-6 bar of the tolerance study).
    """
    out = Path(__file__).resolve().parent / "data" / "pre_noise_reference.npz"
    before = np.load(out)
    for policy in POLICIES:
        now = adaptive_run(policy)
        smooth = policy != "case2"
        for field in _COMPARED:
            if field == "num_steps" and not smooth:
                continue
            np.testing.assert_allclose(
                np.asarray(getattr(now, field)),
                before[f"{policy}/{field}"],
                rtol=1e-12 if smooth else 1e-6,  # round-off / the tolerance-study bar
                atol=1e-14 if smooth else 1e-8,
                err_msg=f"{policy}: {field}",
            )


def test_key_without_noise_raises():
    with pytest.raises(ValueError, match="key or brownian was given but scenario.noise is None"):
        simulate(make_scenario("fixed"), jax.random.key(0))
    path = GridBrownianPath.sample(jax.random.key(0), 0.0, STEP, 400, 3)
    with pytest.raises(ValueError, match="key or brownian was given but scenario.noise is None"):
        simulate(make_scenario("fixed"), brownian=path)


def test_noise_needs_exactly_one_source_of_randomness():
    scenario = make_scenario("fixed", noise(1e-3, 1e-3))
    message = "scenario.noise is set: pass exactly one of key="
    with pytest.raises(ValueError, match=message):
        simulate(scenario)
    path = GridBrownianPath.sample(jax.random.key(0), 0.0, STEP, scenario.steps, 3)
    with pytest.raises(ValueError, match=message):
        simulate(scenario, jax.random.key(0), brownian=path)


@pytest.mark.parametrize(
    ("dt", "steps", "channels", "shape"),
    [
        (STEP, 399, 3, r"\(400, 3\)"),  # one step short
        (STEP, 400, 2, r"\(401, 2\)"),  # one channel per sensor missing
        (2 * STEP, 200, 3, r"\(201, 3\)"),  # the right horizon on the wrong grid
    ],
)
def test_brownian_with_wrong_grid_raises(dt, steps, channels, shape):
    """A path on another grid, with other channels or another length is refused."""
    scenario = make_scenario("fixed", noise(1e-3, 1e-3))
    path = GridBrownianPath.sample(jax.random.key(0), 0.0, dt, steps, channels)
    with pytest.raises(
        ValueError,
        match=rf"brownian has shape {shape}, t0=0.0 and dt={dt}: need shape \(401, 3\), "
        rf"t0=0 and dt=noise.time_step={STEP}",
    ):
        simulate(scenario, brownian=path)


# ----------------------------------------------------------------- zero intensities


def discrepancy(a, b) -> float:
    return float(np.max(np.abs(all_fields(a) - all_fields(b))))


@pytest.mark.slow
@pytest.mark.parametrize("policy", list(POLICIES))
def test_zero_intensities_are_the_deterministic_solution(policy):
    coarse = noisy_run(policy, 0.0, 0.0, seed=0)
    for a, b in zip(leaves(coarse), leaves(noisy_run(policy, 0.0, 0.0, seed=1)), strict=True):
        np.testing.assert_array_equal(a, b)
    fine = noisy_run(policy, 0.0, 0.0, seed=0, step=STEP / 2)
    # Tsit5 at rtol 1e-10, atol 1e-12: its error (< 1e-8) is 1e-3 of the discrepancies
    exact = adaptive_run(policy)
    d_coarse, d_fine = discrepancy(coarse, exact), discrepancy(fine, exact)
    halving = discrepancy(coarse, fine)
    print(
        f"{policy}: |dt - exact| {d_coarse:.3g}, |dt/2 - exact| {d_fine:.3g}, halving {halving:.3g}"
    )
    # GeneralShARK is second order on an ODE (measured ratio d_coarse / d_fine ~ 4.0);
    # order > log2(3) says the discrepancy is a discretisation error that vanishes...
    assert d_fine < d_coarse / 3, (d_coarse, d_fine)
    # ...and Richardson says it is the halving difference times 4/3 at order 2: within
    # a factor 2 of the halving estimate, there is no other error in the noisy path.
    assert d_coarse < 2 * halving, (d_coarse, halving)
    # measured: 3.7e-6 (fixed, Case 1), 2.3e-5 (Case 2) on states of size 0.46
    assert d_coarse < 1e-4
    if policy == "case1":
        # the jumps are decided on the same candidates: identical positions
        np.testing.assert_array_equal(coarse.sensor_positions, exact.sensor_positions)
    if policy != "fixed":
        # the comparison covers moving sensors
        assert not np.array_equal(exact.sensor_positions[-1], exact.sensor_positions[0])


# ----------------------------------------------------------------- seeds


@pytest.mark.parametrize(
    "policy", [pytest.param(p, marks=pytest.mark.slow) if p == "case1" else p for p in POLICIES]
)
def test_same_seed_same_run_different_seed_different_run(policy):
    a = noisy_run(policy, 1e-2, 1e-2, seed=3)
    b = simulate(make_scenario(policy, noise(1e-2, 1e-2)), jax.random.key(3))
    for x, y in zip(leaves(a), leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)
    c = noisy_run(policy, 1e-2, 1e-2, seed=4)
    np.testing.assert_array_equal(a.states[0], c.states[0])  # same initial condition
    assert np.all(np.asarray(a.states[1:] != c.states[1:]))
    assert np.all(np.asarray(a.estimates[1:] != c.estimates[1:]))
    assert float(a.integrated_squared_error) != float(c.integrated_squared_error)
    if policy == "case2":
        # the estimate, hence ebar and the velocity, depend on the measurement noise
        assert np.all(np.asarray(a.sensor_positions[1:] != c.sensor_positions[1:]))


@pytest.mark.parametrize("policy", ["fixed", "case2"])
def test_the_noisy_step_is_diffrax_general_shark(policy, monkeypatch):
    # `_shark.UnrolledShARK` writes GeneralShARK's stages out and skips the diffusion at
    # the first stage (equal to the one at y0 here, where the diffusion reads only the
    # sensor positions): the same run as diffrax's own solver, to rounding.
    from jaxsense import _simulate

    scenario, key = make_scenario(policy, noise(1e-2, 1e-2)), jax.random.key(3)
    ours = simulate.__wrapped__(scenario, key)
    made = []
    monkeypatch.setattr(
        _simulate, "UnrolledShARK", lambda **_: made.append(1) or diffrax.GeneralShARK()
    )
    theirs = simulate.__wrapped__(scenario, key)
    assert made  # the reference did run diffrax's solver
    for x, y in zip(leaves(ours), leaves(theirs), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("reuse", [False, True])
def test_unrolled_shark_on_a_diffusion_that_reads_the_state(reuse):
    # Multiplicative noise: written out in full the stages are GeneralShARK's; the
    # reuse_first_diffusion shortcut, valid only for jaxsense's kind of diffusion, is not.
    from jaxsense._shark import UnrolledShARK

    def g(t, y, args):
        return jnp.array([[0.3 * y[0], 0.1], [0.2 * jnp.cos(t), 0.4 * y[1] ** 2]])

    path = GridBrownianPath.sample(jax.random.key(0), 0.0, 0.01, 100, 2)

    def solve(solver):
        terms = diffrax.MultiTerm(
            diffrax.ODETerm(lambda t, y, args: -y + jnp.sin(t)), diffrax.ControlTerm(g, path)
        )
        saveat = diffrax.SaveAt(ts=jnp.linspace(0.0, 1.0, 11))
        return diffrax.diffeqsolve(
            terms, solver, 0.0, 1.0, 0.01, jnp.array([1.0, -0.5]), saveat=saveat
        ).ys

    ours, theirs = solve(UnrolledShARK(reuse_first_diffusion=reuse)), solve(diffrax.GeneralShARK())
    gap = float(jnp.max(jnp.abs(ours - theirs)))
    assert (gap > 1e-6) if reuse else (gap < 1e-13), gap


@pytest.mark.parametrize(
    "policy", [p if p == "fixed" else pytest.param(p, marks=pytest.mark.slow) for p in POLICIES]
)
def test_nominal_states_are_the_noise_free_solution(policy):
    noisy = noisy_run(policy, 1e-2, 1e-2, seed=3)
    zero = noisy_run(policy, 0.0, 0.0, seed=0)
    # The nominal rows of the diffusion are zero: the nominal path is that of the
    # zero-noise run, bit for bit, and the zero-noise run's own state to rounding (they are
    # different expressions of one step: equal bit for bit with XLA's default CPU emitters,
    # 1 ulp apart in 6 of 171 entries with the legacy ones the tests compile with).
    np.testing.assert_array_equal(noisy.nominal_states, zero.nominal_states)
    ulps = 4 * np.finfo(float).eps * float(np.max(np.abs(zero.states)))
    np.testing.assert_allclose(zero.nominal_states, zero.states, rtol=0, atol=ulps)
    exact = adaptive_run(policy).states
    d = float(np.max(np.abs(noisy.nominal_states - exact)))
    halving = float(
        np.max(np.abs(zero.states - noisy_run(policy, 0.0, 0.0, seed=0, step=STEP / 2).states))
    )
    assert d < 2 * halving, (d, halving)  # as in the zero-intensity test
    # while the true state itself is noisy, far beyond the discretisation error
    assert float(np.max(np.abs(noisy.states - noisy.nominal_states))) > 100 * d


@pytest.mark.slow
def test_a_fixed_step_beyond_stability_is_reported():
    # Mesh(20): M^-1 A has eigenvalues down to about -22, far outside the explicit
    # stability region at dt = 0.25; over 160 steps the state overflows to inf
    scenario = Scenario(
        Sensors(jnp.asarray(POSITIONS)),
        mesh=MESH,
        t_final=40.0,
        num_saves=9,
        noise=Noise(1e-2, 1e-2, time_step=0.25, sample_window=0.25, method="shark"),
    )
    tr = simulate(scenario, jax.random.key(0), throw=False)
    assert int(tr.result) == Result.NONFINITE_STATE and not bool(tr.succeeded)
    assert not np.all(np.isfinite(np.asarray(tr.error_norms)))
    with pytest.raises(eqx.EquinoxRuntimeError, match="the state became non-finite"):
        simulate(scenario, jax.random.key(0))


# ----------------------------------------------------------------- noise inputs


def test_noise_inputs_match_the_reference():
    q, r = 1e-2, 4e-2
    positions = jnp.asarray([0.3, 0.62])
    scenario = make_scenario("fixed", noise(q, r), positions=positions)
    observer = Observer(scenario)
    # float64 products of O(1) numbers: rounding only
    np.testing.assert_allclose(
        observer.process_input, np.sqrt(q) * PROCESS_INPUT, rtol=1e-12, atol=1e-15
    )
    expected = np.sqrt(r) * measurement_inputs(np.asarray(positions))
    np.testing.assert_allclose(
        observer.measurement_inputs(positions), expected, rtol=1e-12, atol=1e-15
    )
    # the diffusion operator routes channel 0 to X and channels 1.. to Xhat only
    y = {
        "state": jnp.zeros(19),
        "estimate": jnp.zeros(19),
        "nominal": jnp.zeros(19),
        "positions": positions,
        "cost": jnp.zeros(()),
    }
    dw = jnp.asarray([0.7, -1.3, 2.1])
    out = observer.diffusion(0.0, y, None).mv(dw)
    np.testing.assert_allclose(out["state"], 0.7 * np.sqrt(q) * PROCESS_INPUT, rtol=1e-12)
    np.testing.assert_allclose(out["estimate"], expected @ np.array([-1.3, 2.1]), rtol=1e-12)
    for name in ("nominal", "positions", "cost"):
        np.testing.assert_array_equal(out[name], np.zeros_like(y[name]))


# ----------------------------------------------------------------- the law of the SDE

ENSEMBLE_RUNS = 1024
# r >> q: N_k = ∫ c_k d_k phi_i is small (d = sigma_min = 0.1 at the centre), and the
# measurement noise must carry a fair share of the error covariance to be tested
Q_LAW, R_LAW = 1e-2, 1.0


@functools.cache
def law_ensemble():
    """`ENSEMBLE_RUNS` runs with fixed sensors: states and estimates at the save times."""
    scenario = make_scenario("fixed", noise(Q_LAW, R_LAW))
    keys = jax.random.split(jax.random.key(2009), ENSEMBLE_RUNS)
    run = eqx.filter_jit(jax.vmap(lambda k: simulate(scenario, k)))
    tr = run(keys)
    assert bool(jnp.all(tr.succeeded))
    return np.asarray(tr.times[0]), np.asarray(tr.states), np.asarray(tr.estimates)


def check_moments(samples, mean, covariance, label):
    """Mean, `E||.||_M^2 = tr(M P)` and a few entries of `P`, each within `Z` std errors.

    `samples` has shape (runs, times, n); `mean`, `covariance` are the exact moments.
    Returns the largest |z| of each check for the report.
    """
    runs = samples.shape[0]
    dev = samples - mean[None]
    worst = {"mean": 0.0, "trace": 0.0, "entries": 0.0}
    for j in range(1, samples.shape[1]):  # t = 0 is deterministic (checked apart)
        p = covariance[j]
        # each component of the sample mean is N(mean_i, P_ii / runs)
        z_mean = dev[:, j].mean(0) / np.sqrt(np.diag(p) / runs)
        assert np.max(np.abs(z_mean)) < Z, (label, j, z_mean)
        worst["mean"] = max(worst["mean"], float(np.max(np.abs(z_mean))))
        # E ||X - mean||_M^2 = tr(M P): the sample mean of iid squared norms
        y = np.einsum("ri,ij,rj->r", dev[:, j], MASS, dev[:, j])
        z_trace = (y.mean() - np.trace(MASS @ p)) / (y.std(ddof=1) / np.sqrt(runs))
        assert abs(z_trace) < Z, (label, j, y.mean(), np.trace(MASS @ p), z_trace)
        worst["trace"] = max(worst["trace"], abs(float(z_trace)))
        # entries: mid-domain variance, a neighbour and a far pair (known mean: no ddof)
        for a, b in ((4, 4), (9, 9), (9, 10), (4, 14)):
            prod = dev[:, j, a] * dev[:, j, b]
            z = (prod.mean() - p[a, b]) / (prod.std(ddof=1) / np.sqrt(runs))
            assert abs(z) < Z, (label, j, (a, b), prod.mean(), p[a, b], z)
            worst["entries"] = max(worst["entries"], abs(float(z)))
    return worst


@pytest.mark.slow
def test_open_loop_state_mean_and_covariance():
    times, states, _ = law_ensemble()
    np.testing.assert_array_equal(states[:, 0], np.broadcast_to(states[0, 0], states[:, 0].shape))
    np.testing.assert_allclose(states[0, 0], X0, rtol=1e-14)  # same interpolant, rounding
    drift = np.linalg.solve(MASS, SYSTEM)
    mean = np.stack([scipy.linalg.expm(drift * t) @ X0 for t in times])
    cov = covariances(drift, Q_LAW * np.outer(PROCESS_INPUT, PROCESS_INPUT), times)
    worst = check_moments(states, mean, cov, "state")
    # the noise is not negligible: the spread is many times the discretisation error
    assert np.sqrt(np.trace(MASS @ cov[-1])) > 1e-2
    print("state: largest |z|", worst)


@pytest.mark.slow
def test_observer_error_mean_and_covariance_fixed_sensors():
    times, states, estimates = law_ensemble()
    errors = states - estimates
    drift = closed_loop(POSITIONS)
    n_bar = measurement_inputs(POSITIONS)
    source = Q_LAW * np.outer(PROCESS_INPUT, PROCESS_INPUT) + R_LAW * n_bar @ n_bar.T
    mean = np.stack([scipy.linalg.expm(drift * t) @ X0 for t in times])
    cov = covariances(drift, source, times)
    worst = check_moments(errors, mean, cov, "error")
    # both sources matter here: without the measurement noise tr(M P_e) is much smaller
    without_r = covariances(drift, Q_LAW * np.outer(PROCESS_INPUT, PROCESS_INPUT), times)
    assert np.trace(MASS @ without_r[-1]) < 0.5 * np.trace(MASS @ cov[-1])
    # Power: ENSEMBLE_RUNS must let the trace check catch a model without the measurement
    # noise with probability >= 0.9: a gap of at least Z + 1.28 standard errors at T.
    dev = errors[:, -1] - mean[-1]
    squared = np.einsum("ri,ij,rj->r", dev, MASS, dev)
    gap = np.trace(MASS @ (cov[-1] - without_r[-1]))
    assert gap > (Z + 1.28) * squared.std(ddof=1) / np.sqrt(len(squared)), gap
    print("error: largest |z|", worst)


# ----------------------------------------------------------------- strong order

DT_REF = 0.02 / 32
FACTORS = (2, 4, 8, 16, 32)


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["fixed", "case2"])
def test_strong_order(policy):
    """Strong order >= 1.5 of GeneralShARK for the additive noise (q = r = 1).

    One fine Brownian path per seed, coarsened exactly, so every step size sees the same
    noise; the error is the mean over seeds of the final-state difference against the
    finest run.
    """
    steps = round(1.0 / DT_REF)
    seeds = jax.random.split(jax.random.key(11), 16)

    def final(key, factor):
        path = GridBrownianPath.sample(key, 0.0, DT_REF, steps, 2)
        if factor > 1:
            path = path.coarsen(factor)
        dt = DT_REF * factor
        scenario = Scenario(
            Sensors(jnp.asarray([0.5])),
            mesh=Mesh(8, sensor_rule="gauss"),  # as measured for the noise study
            policy=POLICIES[policy],
            t_final=1.0,
            num_saves=2,
            noise=Noise(1.0, 1.0, time_step=dt, sample_window=dt, method="shark"),
        )
        tr = simulate(scenario, brownian=path)
        return jnp.concatenate([tr.states[-1], tr.estimates[-1], tr.sensor_positions[-1]])

    finals = {f: jax.jit(jax.vmap(lambda k, f=f: final(k, f)))(seeds) for f in (1, *FACTORS)}
    errors = np.array(
        [float(jnp.mean(jnp.linalg.norm(finals[f] - finals[1], axis=1))) for f in FACTORS]
    )
    slope = np.polyfit(np.log(DT_REF * np.array(FACTORS)), np.log(errors), 1)[0]
    print(f"{policy}: errors {errors}, slope {slope:.3f}")
    assert np.all(np.diff(errors) > 0), errors
    assert slope >= 1.4, (slope, errors)


# ----------------------------------------------------------------- validation


NEED_NONNEGATIVE = "is invalid: need a finite scalar >= 0"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"process_intensity": -1e-3}, rf"process_intensity=.*-0\.001.* {NEED_NONNEGATIVE}"),
        ({"measurement_intensity": -2.0}, rf"measurement_intensity=.*-2\..* {NEED_NONNEGATIVE}"),
        ({"process_intensity": np.nan}, rf"process_intensity=.*nan.* {NEED_NONNEGATIVE}"),
        ({"measurement_intensity": np.inf}, rf"measurement_intensity=.*inf.* {NEED_NONNEGATIVE}"),
        ({"time_step": 0.0}, r"time_step=0\.0 is invalid: need a finite value > 0"),
        ({"time_step": -0.01}, r"time_step=-0\.01 is invalid: need a finite value > 0"),
        ({"time_step": np.inf}, r"time_step=inf is invalid: need a finite value > 0"),
        ({"sample_window": 0.0}, r"sample_window=0\.0 is invalid: need a finite value > 0"),
        (
            {"time_step": 0.005, "sample_window": 0.0075},
            r"sample_window=0\.0075 is invalid: need a whole multiple of time_step=0\.005",
        ),
        (
            {"time_step": 0.005, "sample_window": 0.0025},
            r"sample_window=0\.0025 is invalid: need a whole multiple of time_step=0\.005",
        ),
        ({"process_shape": 1.0}, r"process_shape=1\.0 is invalid: need a function b1\(xi\)"),
    ],
)
def test_noise_validation(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Noise(**kwargs)


def test_the_step_not_given_is_the_methods():
    # the exponential step (the default) runs at the noise-free dt, GeneralShARK at its own
    assert Noise().method == "exponential"
    assert Noise().time_step == LIBRARY["dt"] == 0.025
    assert Noise(method="shark").time_step == 0.005
    assert Noise(time_step=0.01, method="shark").time_step == 0.01
    assert StudyConfig().noise_step == 0.025
    assert StudyConfig(noise_method="shark").noise_step == 0.005


def test_scenario_validation_with_noise():
    step = Noise(time_step=0.005, sample_window=0.05)
    with pytest.raises(
        ValueError,
        match=r"t_final=1\.0025 is invalid with noise: need a whole multiple of "
        r"noise.time_step=0\.005",
    ):
        Scenario(Sensors([0.5]), t_final=1.0025, noise=step)
    with pytest.raises(
        ValueError,
        match=r"switch_period=0\.1025 is invalid with noise: need a whole multiple of "
        r"noise.time_step=0\.005",
    ):
        Scenario(Sensors([0.5]), policy=SwitchingGuidance(0.1025), t_final=1.0, noise=step)
    with pytest.raises(
        ValueError,
        match=r"noise.sample_window=0\.2 is invalid: it may not exceed switch_period=0\.1",
    ):
        Scenario(
            Sensors([0.5]),
            policy=SwitchingGuidance(0.1),
            t_final=1.0,
            noise=Noise(time_step=0.005, sample_window=0.2),
        )
    with pytest.raises(ValueError, match=r"noise='loud' is invalid: need a Noise or None"):
        Scenario(Sensors([0.5]), noise="loud")
    # the boundary cases are accepted: window equal to the period, period equal to T
    ok = Scenario(
        Sensors([0.5]),
        policy=SwitchingGuidance(0.1),
        t_final=0.1,
        noise=Noise(time_step=0.005, sample_window=0.1),
    )
    assert ok.steps == 20


def test_brownian_starting_late_raises():
    scenario = make_scenario("fixed", noise(1e-3, 1e-3))
    path = GridBrownianPath.sample(jax.random.key(0), 0.3, STEP, 400, 3)
    with pytest.raises(ValueError, match=r"t0=0.3 .* need shape \(401, 3\), t0=0"):
        simulate(scenario, brownian=path)
