"""End-to-end simulation against independent NumPy/SciPy solutions, tolerances, autodiff."""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import numpy_reference as ref
import pytest
import scipy.integrate
import scipy.linalg

from jaxsense import (
    FixedGuidance,
    LyapunovGuidance,
    Mesh,
    Observer,
    Process,
    Scenario,
    Sensors,
    SolverSettings,
    SwitchingGuidance,
    assemble_mass,
    assemble_observer_gain,
    assemble_stiffness,
    assemble_system,
    lyapunov_functional,
    paper_initial_condition,
    simulate,
)

N = 80
DXI = 0.1
NODES = np.arange(1, N) / N
PROCESS = Process()
A1, A2, A3 = (float(PROCESS.diffusion), float(PROCESS.advection), float(PROCESS.decay))
MASS, STIFFNESS, ADVECTION, SYSTEM = ref.system_matrices(N, 1.0, A1, A2, A3)
# The references below use the paper's two-point Gauss rule and compare at 1e-8 or
# tighter: they run the adaptive Tsit5 (rtol 1e-10) on that rule. The default engine
# (ETDRK4, exact sensor rule) is checked against them at its own accuracy where noted,
# and in tests/test_integrators.py.
GAUSS = Mesh(N, sensor_rule="gauss")
TIGHT = SolverSettings("tsit5")


def initial_error():
    """`E(0) = P_n x(0) - 0`: the nodal interpolant of the paper's x(0) (NOTES item 4)."""
    return np.sin(np.pi * NODES) * np.exp(-7 * NODES**2)


def l2_norm(errors):
    return np.sqrt(np.einsum("...i,ij,...j->...", errors, MASS, errors))


def generator(positions):
    """`M^-1 (A - Q(s))`, all from the NumPy reference."""
    q = ref.observer_gain(N, 1.0, 2, positions, DXI)
    return np.linalg.solve(MASS, SYSTEM - q)


POLICIES = {
    "fixed": FixedGuidance(),
    "case1": SwitchingGuidance(),
    "case2": LyapunovGuidance(),
    "case2_reversed": LyapunovGuidance(reverse=True),
}


@functools.cache
def paper_run(policy_name, tightened=False):
    """One sensor at l/2, the paper's defaults (T = 10, 201 saves), cached across tests."""
    solver = SolverSettings()
    scenario = Scenario(
        Sensors([0.5]),
        policy=POLICIES[policy_name],
        solver=solver.tightened() if tightened else solver,
    )
    return scenario, simulate(scenario)


# ---------------------------------------------------------------- fixed sensors


@pytest.mark.slow
@pytest.mark.parametrize("positions", [[0.5], [0.475, 0.525], [0.2, 0.8]])
def test_fixed_sensors_match_the_matrix_exponential(positions):
    default = Scenario(Sensors(positions), t_final=6.0, num_saves=13)
    scenario = eqx.tree_at(lambda s: s.solver, default, TIGHT)
    trajectory = simulate(scenario)
    mesh = scenario.mesh
    mass = np.asarray(assemble_mass(mesh).to_dense())
    q = np.asarray(
        assemble_observer_gain(mesh, scenario.sensors.shape, jnp.asarray(positions)).to_dense()
    )
    gen = np.linalg.solve(mass, np.asarray(assemble_system(mesh, scenario.process)) - q)
    e0 = initial_error()
    expected = np.array([l2_norm(scipy.linalg.expm(t * gen) @ e0) for t in trajectory.times])
    # Tsit5 at rtol 1e-10 / atol 1e-12 on states of size <= 1; the norm falls to ~1e-2
    np.testing.assert_allclose(trajectory.error_norms, expected, rtol=1e-8)
    # the default ETDRK4 at dt = 0.05 (measured 2e-7 on [0, 10])
    np.testing.assert_allclose(simulate(default).error_norms, expected, rtol=1e-6)
    np.testing.assert_array_equal(
        trajectory.sensor_positions, np.broadcast_to(positions, (13, len(positions)))
    )
    # The true state alone obeys M X' = A X.
    x_gen = np.linalg.solve(mass, np.asarray(assemble_system(mesh, scenario.process)))
    np.testing.assert_allclose(
        trajectory.states[-1], scipy.linalg.expm(6.0 * x_gen) @ e0, rtol=0, atol=1e-9
    )


# ---------------------------------------------------------------- Case 1


def case1_reference(positions, t_final, period, num_saves, search_points=201):
    """Case 1 written from the SwitchingGuidance docstring with expm per interval.

    Sensors hold their positions on `[t_k, t_k + dt)`; at `t_{k+1}` each jumps to the
    candidate of `s + linspace(-1, 1, P) dxi` inside `[dxi, l - dxi]` where `|c e|` is
    largest, the current position winning ties. Saves are right-continuous at switches.
    """
    n_intervals = int(np.ceil(t_final / period - 1e-9))
    starts = np.arange(n_intervals) * period
    times = np.linspace(0.0, t_final, num_saves)
    owner = np.clip(np.searchsorted(starts, times, side="right") - 1, 0, n_intervals - 1)
    offsets = np.linspace(-1.0, 1.0, search_points) * DXI
    centre = search_points // 2
    s = np.array(positions, dtype=float)
    e = initial_error()
    saved_e, saved_s = np.zeros((num_saves, N - 1)), np.zeros((num_saves, len(s)))
    for k, t0 in enumerate(starts):
        t1 = min(t0 + period, t_final) if k < n_intervals - 1 else t_final
        gen = generator(s)
        for j in np.flatnonzero(owner == k):
            saved_e[j] = scipy.linalg.expm((times[j] - t0) * gen) @ e
            saved_s[j] = s
        e = scipy.linalg.expm((t1 - t0) * gen) @ e
        full = np.concatenate([[0.0], e, [0.0]])
        new = s.copy()
        for i, si in enumerate(s):
            candidates = si + offsets
            size = np.abs(
                ref.paper_box(candidates, si, DXI)
                * np.interp(candidates, np.linspace(0, 1, N + 1), full)
            )
            size[(candidates < DXI) | (candidates > 1 - DXI)] = -np.inf
            best = int(np.argmax(size))
            if size[best] > size[centre]:
                new[i] = candidates[best]
        s = new
    return times, saved_e, saved_s


@pytest.mark.parametrize("positions", [[0.5], [0.475, 0.525]])
def test_case1_matches_an_independent_switched_solution(positions):
    t_final, period, num_saves = 2.0, 0.25, 17  # saves on multiples of 1/8: exact floats
    scenario = Scenario(
        Sensors(positions),
        mesh=GAUSS,
        policy=SwitchingGuidance(period),
        t_final=t_final,
        num_saves=num_saves,
        solver=TIGHT,
    )
    trajectory = simulate(scenario)
    times, errors, paths = case1_reference(positions, t_final, period, num_saves)
    # Same candidate grid; jnp.linspace and np.linspace differ in the last ulp only.
    np.testing.assert_allclose(trajectory.sensor_positions, paths, rtol=0, atol=1e-14)
    # The sensors did move, more than once (a non-trivial switching sequence).
    assert len(np.unique(paths[:, 0])) >= 3
    # expm vs Tsit5 at rtol 1e-10 over 8 intervals (measured 6e-13)
    np.testing.assert_allclose(trajectory.error_norms, l2_norm(errors), rtol=1e-10)
    np.testing.assert_allclose(trajectory.times, times, rtol=0, atol=1e-15)
    # The first switch is at t = period: the initial position is held until then.
    np.testing.assert_array_equal(trajectory.sensor_positions[:2], [positions, positions])


# ---------------------------------------------------------------- Case 2


def case2_reference(positions, gamma, t_final, times):
    """(3.16) with a hand-written ∂c/∂s, integrated by SciPy's DOP853."""
    x, w = ref.gauss_rule(N, 1.0, 2)
    phi = ref.hats(N, 1.0, x)  # (N - 1, points)
    mass_inverse = np.linalg.inv(MASS)
    process_generator = mass_inverse @ SYSTEM
    m = len(positions)

    def rhs(t, y):
        e, s = y[:-m], y[-m:]
        e_at = phi.T @ e
        c = np.stack([ref.paper_box(x, sk, DXI) for sk in s])
        dc_ds = np.stack([ref.paper_box_ds(x, sk, DXI) for sk in s])
        q_e = phi @ (w * np.sum(c**2, axis=0) * e_at)  # Q(s) E without forming Q
        de = process_generator @ e - mass_inverse @ q_e
        ds = -2 * gamma * np.sum(w * dc_ds * c * e_at**2, axis=1)
        return np.concatenate([de, ds])

    y0 = np.concatenate([initial_error(), positions])
    sol = scipy.integrate.solve_ivp(
        rhs, (0.0, t_final), y0, method="DOP853", t_eval=times, rtol=1e-11, atol=1e-13
    )
    assert sol.success
    return sol.y[:-m].T, sol.y[-m:].T


@pytest.mark.parametrize(
    "positions, reverse", [([0.5], False), ([0.5], True), ([0.475, 0.525], False)]
)
def test_case2_matches_an_independent_scipy_solution(positions, reverse):
    t_final, num_saves = 2.0, 11
    scenario = Scenario(
        Sensors(positions),
        mesh=GAUSS,
        policy=LyapunovGuidance(1.0, reverse=reverse),
        t_final=t_final,
        num_saves=num_saves,
        solver=TIGHT,
    )
    trajectory = simulate(scenario)
    gamma = -1.0 if reverse else 1.0
    errors, paths = case2_reference(
        np.array(positions), gamma, t_final, np.asarray(trajectory.times)
    )
    # Measured 1e-7 (norms) and 6e-8 (positions). Both solvers are set far tighter; what
    # is left comes from the kinks of the Case 2 velocity in s (d2c/ds2 jumps whenever a
    # Gauss point crosses a breakpoint of c), which neither adaptive solver locates.
    np.testing.assert_allclose(trajectory.error_norms, l2_norm(errors), rtol=1e-6)
    np.testing.assert_allclose(trajectory.sensor_positions, paths, rtol=0, atol=1e-6)
    moved = np.abs(paths[-1] - paths[0])
    assert np.all(moved > 0.05)  # the sensors travelled many Gauss-point spacings
    assert np.all((paths > DXI) & (paths < 1 - DXI))  # no projection at the bounds involved


# ---------------------------------------------------------------- the paper's runs


@pytest.mark.slow
@pytest.mark.parametrize("policy", list(POLICIES))
def test_error_decays_under_every_policy(policy):
    _, trajectory = paper_run(policy)
    norms = np.asarray(trajectory.error_norms)
    assert norms[-1] < norms[0]
    assert norms[-1] < 0.01 * norms[0]
    assert bool(trajectory.succeeded)


@pytest.mark.slow
@pytest.mark.parametrize("policy", list(POLICIES))
def test_tightening_tolerances_tenfold_changes_norms_below_1e_6(policy):
    # NOTES item 6 and the SolverSettings docstring.
    _, default = paper_run(policy)
    _, tight = paper_run(policy, tightened=True)
    a, b = np.asarray(default.error_norms), np.asarray(tight.error_norms)
    assert np.max(np.abs(a - b) / b) < 1e-6
    np.testing.assert_allclose(default.sensor_positions, tight.sensor_positions, atol=1e-6)
    assert int(tight.num_steps) > int(default.num_steps)  # the tighter run did more work


def test_trajectory_shapes_and_save_times():
    # the static configuration of the two-sensor Case 2 test above: no new compilation
    scenario = Scenario(Sensors([0.3, 0.6]), policy=LyapunovGuidance(), t_final=2.0, num_saves=11)
    trajectory = simulate(scenario)
    assert trajectory.times.shape == (11,)
    for name in ("states", "estimates", "errors"):
        assert getattr(trajectory, name).shape == (11, N - 1)
    assert trajectory.sensor_positions.shape == (11, 2)
    assert trajectory.error_norms.shape == (11,)
    assert trajectory.integrated_squared_error.shape == ()
    np.testing.assert_allclose(trajectory.times, np.linspace(0.0, 2.0, 11), rtol=0, atol=1e-15)
    assert float(trajectory.times[0]) == 0.0 and float(trajectory.times[-1]) == 2.0
    np.testing.assert_allclose(np.diff(trajectory.times), 0.2, rtol=1e-13)
    np.testing.assert_array_equal(trajectory.sensor_positions[0], [0.3, 0.6])
    np.testing.assert_array_equal(trajectory.estimates[0], 0.0)
    # nodes i*h vs i/n and XLA vs NumPy sin/exp: a few ulps
    np.testing.assert_allclose(trajectory.states[0], paper_initial_condition(NODES), rtol=1e-13)
    # ∫ ||e||^2 dt against the trapezoidal rule on the saves (11 saves: loose, 2 %)
    norms = np.asarray(trajectory.error_norms)
    assert float(trajectory.integrated_squared_error) == pytest.approx(
        np.trapezoid(norms**2, trajectory.times), rel=0.02
    )


def test_a_long_save_spacing_propagates_the_true_state_exactly():
    # Two saves 120 apart at n = 320: ||120 M^-1 A||_1 ~ 7e5 is far beyond any step (the
    # phi functions of a step refuse it) and needs 17 squarings of a Pade exponential
    # (JAX's default allows 16 and returns NaN beyond); the true state at the saves is
    # exp(120 F0) X0 all the same, against SciPy's expm. Found by benchmarks/per_step.py.
    n = 320
    scenario = Scenario(Sensors([0.5]), mesh=Mesh(n), t_final=120.0, num_saves=2)
    trajectory = simulate(scenario)
    mass, _, _, system = ref.system_matrices(n, 1.0, A1, A2, A3)
    nodes = np.arange(1, n) / n
    x0 = np.sin(np.pi * nodes) * np.exp(-7 * nodes**2)
    expected = scipy.linalg.expm(120.0 * np.linalg.solve(mass, system)) @ x0
    np.testing.assert_allclose(
        trajectory.states[-1], expected, rtol=0, atol=1e-8 * np.abs(expected).max()
    )
    assert bool(trajectory.succeeded) and np.all(np.isfinite(trajectory.error_norms))


# ---------------------------------------------------------------- jit, vmap


def random_state(m, seed):
    rng = np.random.default_rng(seed)
    return {
        "state": jnp.asarray(rng.standard_normal(N - 1)),
        "estimate": jnp.asarray(rng.standard_normal(N - 1)),
        "positions": jnp.asarray(rng.uniform(0.2, 0.8, m)),
        "cost": jnp.asarray(0.0),
    }


@pytest.mark.parametrize(
    "policy",
    [
        "case2",
        pytest.param("fixed", marks=pytest.mark.slow),
        pytest.param("case2_reversed", marks=pytest.mark.slow),
    ],
)
def test_vector_field_under_jit_equals_eager(policy):
    scenario = Scenario(Sensors([0.3, 0.6]), policy=POLICIES[policy])
    observer = Observer(scenario)
    y = random_state(2, 5)
    eager = observer.vector_field(0.0, y, None)
    jitted = eqx.filter_jit(observer.vector_field)(0.0, y, None)
    for key in eager:
        scale = float(jnp.max(jnp.abs(eager[key])))
        # fusion may reorder float64 sums: 1e-13 of the largest entry
        np.testing.assert_allclose(jitted[key], eager[key], rtol=0, atol=1e-13 * max(scale, 1.0))
    if policy != "fixed":
        assert np.all(np.abs(np.asarray(eager["positions"])) > 0)


@pytest.mark.slow
def test_simulate_equals_its_unjitted_body():
    scenario = Scenario(Sensors([0.5]), policy=LyapunovGuidance(), t_final=0.5, num_saves=5)
    jitted = simulate(scenario)
    eager = simulate.__wrapped__(scenario)
    # same operations, compiled in pieces vs whole: rounding-level differences only
    np.testing.assert_allclose(eager.error_norms, jitted.error_norms, rtol=1e-12)
    np.testing.assert_allclose(eager.sensor_positions, jitted.sensor_positions, rtol=1e-12)


@pytest.mark.slow
def test_vmap_over_initial_positions_equals_a_loop():
    base = Scenario(Sensors([0.5]), policy=LyapunovGuidance(), t_final=1.0, num_saves=6)
    starts = jnp.array([[0.3], [0.5], [0.62]])

    def run(p):
        trajectory = simulate(eqx.tree_at(lambda s: s.sensors.positions, base, p))
        return trajectory.error_norms, trajectory.sensor_positions

    batched_norms, batched_paths = jax.vmap(run)(starts)
    for i, p in enumerate(starts):
        norms, paths = run(p)
        # batched while-loops take each element's own adaptive steps; rounding in the
        # batched matmuls may nudge a step size, so allow solver-tolerance differences
        np.testing.assert_allclose(batched_norms[i], norms, rtol=1e-9)
        np.testing.assert_allclose(batched_paths[i], paths, rtol=0, atol=1e-9)
    assert not np.allclose(batched_norms[0], batched_norms[2])  # the runs differ


# ---------------------------------------------------------------- gradients


def cost_function(policy, settings, t_final=3.0):
    base = Scenario(Sensors([0.5]), policy=policy, t_final=t_final, num_saves=4, solver=settings)

    def cost(gamma, positions):
        scenario = base
        if isinstance(policy, LyapunovGuidance):
            scenario = eqx.tree_at(lambda s: s.policy.gamma, scenario, gamma)
        scenario = eqx.tree_at(lambda s: s.sensors.positions, scenario, positions)
        return simulate(scenario).integrated_squared_error

    return jax.jit(cost)


def test_gradient_for_fixed_sensors_matches_central_differences():
    cost = cost_function(FixedGuidance(), SolverSettings())
    gamma, p0 = jnp.asarray(1.0), jnp.array([0.5])
    grad = jax.grad(cost, argnums=1)(gamma, p0)
    step = 1e-6
    fd = (cost(gamma, p0 + step) - cost(gamma, p0 - step)) / (2 * step)
    # measured agreement 2e-9; the cost is smooth in s for fixed sensors (Q is C¹ in s
    # and the solve does not move it), solver noise ~1e-12 / step
    np.testing.assert_allclose(grad, [fd], rtol=1e-6)
    assert float(jnp.abs(grad[0])) > 0.01


@pytest.mark.slow
def test_gradient_for_case2_matches_central_differences():
    # The Case 2 velocity is only C^0 in s: d2c/ds2 jumps whenever a Gauss point crosses
    # a breakpoint of c. The cost stays C^1, but the RK scheme's sensitivity is not
    # error-controlled across those kinks, so autodiff converges slowly with the
    # tolerance (measured: 0.4 % off at the default Tsit5 1e-10, 2e-4 at Dopri8 1e-12),
    # and at the default tolerance the cost itself is noisy at 4e-9, too noisy for a
    # 1e-5 finite-difference step. Hence the tight solver and the wider steps here.
    settings = SolverSettings("dopri8", rtol=1e-12, atol=1e-14)
    cost = cost_function(LyapunovGuidance(1.0), settings)
    gamma, p0 = jnp.asarray(1.0), jnp.array([0.5])
    d_gamma, d_positions = jax.grad(cost, argnums=(0, 1))(gamma, p0)
    h_gamma, h_position = 1e-4, 1e-5  # FD noise ~2e-11 / h, truncation ~h^2
    fd_gamma = (cost(gamma + h_gamma, p0) - cost(gamma - h_gamma, p0)) / (2 * h_gamma)
    fd_position = (cost(gamma, p0 + h_position) - cost(gamma, p0 - h_position)) / (2 * h_position)
    np.testing.assert_allclose(d_gamma, fd_gamma, rtol=2e-4)  # measured 5e-5
    np.testing.assert_allclose(d_positions, [fd_position], rtol=1e-3)  # measured 2e-4
    assert float(d_gamma) > 0  # a larger printed gain raises the error (moves away faster)


# ---------------------------------------------------------------- Lyapunov functional V


def test_lyapunov_functional_with_unit_weight_is_a_quadratic_form():
    mesh = Mesh(N)
    scenario = Scenario(Sensors([0.3, 0.64]), policy=LyapunovGuidance())
    shape = scenario.sensors.shape
    positions = scenario.sensors.positions
    rng = np.random.default_rng(6)
    e = rng.standard_normal(N - 1)
    v = float(lyapunov_functional(mesh, PROCESS, shape, positions, jnp.asarray(e)))
    q = np.asarray(assemble_observer_gain(mesh, shape, positions).to_dense())
    stiffness = np.asarray(assemble_stiffness(mesh).to_dense())
    mass = np.asarray(assemble_mass(mesh).to_dense())
    quadratic = e @ (A1 * stiffness + A3 * mass + q) @ e  # the skew advection drops out
    assert v == pytest.approx(quadratic, rel=1e-12)
    # ... and it is the rate of decay of ||e||^2 / 2 along the observer's vector field.
    observer = Observer(scenario)
    y = {
        "state": jnp.asarray(e),
        "estimate": jnp.zeros(N - 1),
        "positions": positions,
        "cost": jnp.asarray(0.0),
    }
    f = observer.vector_field(0.0, y, None)
    e_dot = np.asarray(f["state"] - f["estimate"])
    assert v == pytest.approx(-(e @ mass @ e_dot), rel=1e-10)  # dense M^-1, cond(M) <= 3
    assert v > 0


def test_lyapunov_functional_with_a_weight_matches_its_integrated_form():
    # V = a1 ∫ g e'^2 + ∫ (a1 g' + a2 g) e e' + a3 ∫ g e^2 + ∫ g sum c^2 e^2, g = 1 + xi.
    mesh = GAUSS  # the reference integrates every term with the two-point rule
    policy = LyapunovGuidance(weight=lambda x: 1.0 + x)
    shape = Scenario(Sensors([0.5])).sensors.shape
    positions = jnp.array([0.45])
    e = np.sin(2 * np.pi * NODES) + NODES
    v = float(lyapunov_functional(mesh, PROCESS, shape, positions, jnp.asarray(e), policy))
    x, w = ref.gauss_rule(N, 1.0, 2)
    ex = ref.hats(N, 1.0, x).T @ e
    dex = ref.hat_slopes(N, 1.0, x).T @ e
    g, dg = 1.0 + x, np.ones_like(x)
    c2 = ref.paper_box(x, 0.45, DXI) ** 2
    expected = np.sum(
        w * (A1 * g * dex**2 + (A1 * dg + A2 * g) * ex * dex + A3 * g * ex**2 + g * c2 * ex**2)
    )
    assert v == pytest.approx(expected, rel=1e-12)
    unweighted = float(lyapunov_functional(mesh, PROCESS, shape, positions, jnp.asarray(e)))
    assert abs(v - unweighted) > 1e-3 * unweighted  # the weight is really used


@functools.cache
def lyapunov_along(policy_name):
    scenario, trajectory = paper_run(policy_name)
    values = jax.jit(
        jax.vmap(
            lambda p, e: lyapunov_functional(
                scenario.mesh, scenario.process, scenario.sensors.shape, p, e
            )
        )
    )(trajectory.sensor_positions, trajectory.errors)
    return np.asarray(values)


def test_lyapunov_functional_decreases_along_the_default_case2_run():
    # Measured on the 201 saves of the paper's one-sensor run (T = 10, gamma = 1): V is
    # strictly decreasing (largest change -2e-8, at t = 10); at 2001 saves too (-2e-9).
    values = lyapunov_along("case2")
    assert np.all(np.diff(values) < 0)
    assert values[-1] < 1e-3 * values[0]


@pytest.mark.slow
@pytest.mark.parametrize(
    "policy, rise", [("fixed", 1e-5), ("case2_reversed", 1e-4), ("case1", 1e-3)]
)
def test_lyapunov_functional_is_not_monotone_under_the_other_policies(policy, rise):
    # The contrast that makes the previous test informative. Measured largest rise between
    # saves: 4.2e-5 with the sensor held at l/2 (near t = 0.5; A - C*C is non-normal, and
    # section 3.2's bound relies on the gradient term), 4.8e-4 for the reversed law
    # (t = 0.4), 7.5e-3 for Case 1 (a jump at t = 0.2 changes Q, hence V, discontinuously).
    values = lyapunov_along(policy)
    assert np.max(np.diff(values)) > rise


# ---------------------------------------------------------------- solver failure


@pytest.mark.slow
@pytest.mark.parametrize("policy", [FixedGuidance(), SwitchingGuidance(0.25)])
def test_solver_failure_is_reported(policy):
    scenario = Scenario(
        Sensors([0.5]),
        policy=policy,
        t_final=1.0,
        num_saves=5,
        solver=SolverSettings("tsit5", max_steps=10),  # fixed-step solvers take no max_steps
    )
    trajectory = simulate(scenario, throw=False)
    assert int(trajectory.result) != 0
    assert not bool(trajectory.succeeded)
    with pytest.raises(RuntimeError, match="maximum number of solver steps"):
        simulate(scenario, throw=True)


@pytest.mark.parametrize("velocity", [0.3, -0.3])
def test_a_sensor_driven_into_a_bound_stops_on_it(velocity, monkeypatch):
    # Trajectory.sensor_positions are clipped into [dxi, l - dxi], so a bound check on
    # them cannot fail. With the clip removed, the integrated coordinate shows the motion
    # itself: the velocity projection of Observer.sensor_velocity stops it, within the
    # one step that straddles the bound (measured overshoot 0.00125 = 0.3 * dt / 6; the
    # sensors sense at the clipped position, on the bound).
    from jaxsense import OpenLoopGuidance

    monkeypatch.setattr(Observer, "admissible", lambda self, positions: positions)
    scenario = Scenario(
        Sensors(jnp.asarray([0.5])),
        mesh=Mesh(14),  # a shape no other test compiles: the patched method is traced
        policy=OpenLoopGuidance(jnp.asarray([[velocity]]), knot_spacing=1.0),
        t_final=3.0,
        num_saves=31,
    )
    tr = simulate(scenario)
    t, p = np.asarray(tr.times), np.asarray(tr.sensor_positions[:, 0])
    bound, dt = (0.9 if velocity > 0 else 0.1), scenario.solver.dt
    arrival = 0.4 / abs(velocity)
    moving, parked = t <= arrival - 0.05, t >= arrival + 0.05
    np.testing.assert_allclose(p[moving], 0.5 + velocity * t[moving], atol=1e-9)
    past = np.sign(velocity) * (p[parked] - bound)
    assert np.all((past >= 0) & (past <= abs(velocity) * dt))  # stopped within one step
    assert np.ptp(p[parked]) < 1e-12  # and stays there
