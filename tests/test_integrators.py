"""The exponential integrators: phi functions, convergence orders, the default's accuracy,
gradients against central differences (also under vmap), and misuse."""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from jaxsense import (
    LawsonRK,
    LyapunovGuidance,
    Mesh,
    Observer,
    Process,
    Scenario,
    Sensors,
    SolverSettings,
    fixed_steps,
    phi_functions,
    simulate,
)

T = 2.0  # short horizon: 80 steps of the default 0.025, saves every 0.05
SAVES = 41
CHECK = np.arange(20, 41, 20)  # t = 1, 2


def paper_run(solver: SolverSettings, positions=(0.475, 0.525), gamma=1.0) -> Scenario:
    return Scenario(
        Sensors(jnp.asarray(positions)),
        policy=LyapunovGuidance(gamma),
        t_final=T,
        num_saves=SAVES,
        solver=solver,
    )


@pytest.fixture(scope="module")
def reference():
    return simulate(paper_run(SolverSettings("dopri8", rtol=1e-13, atol=1e-15)))


def deviation(run, reference) -> float:
    got, want = np.asarray(run.error_norms)[CHECK], np.asarray(reference.error_norms)[CHECK]
    return float(np.max(np.abs(got / want - 1.0)))


def augmented_phis(z: np.ndarray) -> list[np.ndarray]:
    """phi_0..phi_3 from one expm of the block matrix [[z, I, 0, 0], [0, 0, I, 0], ...]."""
    n = z.shape[0]
    block = np.zeros((4 * n, 4 * n))
    block[:n, :n] = z
    for i in range(3):
        block[i * n : (i + 1) * n, (i + 1) * n : (i + 2) * n] = np.eye(n)
    e = scipy.linalg.expm(block)
    return [e[:n, k * n : (k + 1) * n] for k in range(4)]


@pytest.mark.parametrize("scale", [0.0, 0.01, 0.05, 0.4])
def test_phi_functions_match_scipy_block_exponential(scale):
    # scale 0: z = 0 (phi_k = 1/k!, a singular z); 0.4: ||z||_1 ~ 150, seven doublings.
    z = scale * np.asarray(Observer(paper_run(SolverSettings())).generator)
    half, full = phi_functions(jnp.asarray(z))
    for got, want in ((full, augmented_phis(z)), (half, augmented_phis(z / 2))):
        for k in range(4):
            # float64 scaling and squaring of a non-normal matrix: a few 1e-14
            np.testing.assert_allclose(got[k], want[k], atol=1e-13 * np.abs(want[k]).max())


def test_etdrk4_converges_at_fourth_order_and_the_default_meets_1e_6(reference):
    steps = [0.05, 0.025, 0.0125]
    errors = [deviation(simulate(paper_run(SolverSettings(dt=dt))), reference) for dt in steps]
    slope = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert slope >= 3.5  # measured 4.6-4.9 (Krogstad: stiff order 3, classical 4)
    default = simulate(paper_run(SolverSettings()))
    assert deviation(default, reference) <= 1e-6  # measured 6e-9 at T = 10
    assert int(default.num_steps) == 80


def test_eigen_engine_is_the_default_method_in_another_basis(reference):
    # SolverSettings("eigen"): ETDRK4-B in the eigenvectors of M^-1 A, which is the same
    # method as the nodal default (phi(h F0) = V phi(h Lambda) V^-1) up to rounding
    # amplified by cond(V) (8.5e5 here).
    run = simulate(paper_run(SolverSettings("eigen")))
    default = simulate(paper_run(SolverSettings()))
    assert deviation(run, default) <= 1e-10  # measured 5e-13
    assert deviation(run, reference) <= 1e-6
    np.testing.assert_allclose(run.states, default.states, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(run.estimates, default.estimates, rtol=0, atol=1e-9)  # 1.7e-11
    assert int(run.num_steps) == 80


@pytest.mark.slow
def test_eigen_engine_converges_at_the_default_order(reference):
    steps = [0.05, 0.025]  # 0.025: compiled by the fast test
    errors = [
        deviation(simulate(paper_run(SolverSettings("eigen", dt=dt))), reference) for dt in steps
    ]
    slope = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert slope >= 3.5  # measured 4.7 (9.7e-8, 3.8e-9; 3.9e-11 at 0.0125), as the nodal one


@pytest.mark.slow
def test_eigen_engine_matches_the_default_for_case1():
    # Period 0.3 on T = 2: the last interval is shorter, so it computes its step's
    # coefficients in the solver (the others use the cached ones).
    from jaxsense import SwitchingGuidance

    runs = [
        simulate(eqx.tree_at(lambda s: s.policy, paper_run(settings), SwitchingGuidance(0.3)))
        for settings in (SolverSettings(), SolverSettings("eigen"))
    ]
    assert deviation(runs[1], runs[0]) <= 1e-10  # measured 8e-13 (period 0.5)
    np.testing.assert_allclose(runs[1].sensor_positions, runs[0].sensor_positions, atol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("elements", "message"),
    [(48, "ill-conditioned.*etdrk4"), (24, "real eigenvalues.*etdrk4")],
)
def test_eigen_engine_refuses_a_basis_it_cannot_trust(elements, message):
    # Half the paper's diffusion: at n = 48 cond(V) ~ 2e12, past EIGEN_CONDITION_LIMIT; at
    # n = 24 the cell Peclet number a2 h / (2 a1) is 1.25 > 1 and eigenvalues are complex.
    scenario = Scenario(
        Sensors([0.5]),
        process=Process(diffusion=2.5e-3),
        mesh=Mesh(elements),
        t_final=0.1,
        num_saves=2,
        solver=SolverSettings("eigen"),
    )
    with pytest.raises(Exception, match=message):
        simulate(scenario)


@pytest.mark.slow
def test_lawson_methods_converge_with_their_reduced_order(reference):
    # Integrating factors lose order on this stiff problem (NOTES: ||h F0|| ~ 20):
    # measured ~3 for RK4; both still converge, far less accurately than Krogstad.
    for solver, lowest in (("lawson4", 2.5), ("lawson3", 2.0)):
        steps = [0.025, 0.0125]
        errors = [
            deviation(simulate(paper_run(SolverSettings(solver, dt=dt))), reference) for dt in steps
        ]
        assert np.log(errors[0] / errors[1]) / np.log(2.0) >= lowest
        assert errors[1] < 1e-4


def test_adaptive_solvers_still_available_and_accurate(reference):
    run = simulate(paper_run(SolverSettings("tsit5")))
    assert deviation(run, reference) < 1e-8  # smooth sensor terms: the controller sees all


def cost(gamma, positions, solver):
    scenario = paper_run(solver)
    scenario = eqx.tree_at(lambda s: s.policy.gamma, scenario, gamma)
    scenario = eqx.tree_at(lambda s: s.sensors.positions, scenario, positions)
    return simulate(scenario).integrated_squared_error


@pytest.mark.slow
@pytest.mark.parametrize("name", ["etdrk4", "eigen", "lawson4"])
def test_gradient_matches_central_differences(name):
    # A fixed-step solution is a smooth function of the parameters (no step control), so
    # its gradient is that of the discrete scheme: central differences at h = 1e-5 agree
    # to truncation h^2 |f'''| and rounding 1e-16 / h.
    solver = SolverSettings(name)
    gamma, positions = jnp.asarray(1.0), jnp.asarray([0.475, 0.525])
    d_gamma, d_pos = jax.grad(cost, argnums=(0, 1))(gamma, positions, solver)
    h = 1e-5
    fd_gamma = (cost(gamma + h, positions, solver) - cost(gamma - h, positions, solver)) / (2 * h)
    np.testing.assert_allclose(d_gamma, fd_gamma, rtol=1e-6)
    for k in range(2):
        e = jnp.zeros(2).at[k].set(h)
        fd = (cost(gamma, positions + e, solver) - cost(gamma, positions - e, solver)) / (2 * h)
        np.testing.assert_allclose(d_pos[k], fd, rtol=1e-6)
    assert abs(float(d_pos[0])) > 1e-4  # not trivially zero


@pytest.mark.slow
def test_gradient_through_the_phi_functions_matches_central_differences():
    # The diffusion a1 enters M^-1 A, hence every phi matrix: the gradient goes through
    # the scaling-and-doubling loop (lax.cond inside lax.scan).
    def loss(a1):
        scenario = eqx.tree_at(lambda s: s.process.diffusion, paper_run(SolverSettings()), a1)
        return simulate(scenario).integrated_squared_error

    a1, h = jnp.asarray(5e-3), 1e-7
    grad = jax.grad(loss)(a1)
    fd = (loss(a1 + h) - loss(a1 - h)) / (2 * h)
    np.testing.assert_allclose(grad, fd, rtol=1e-5)  # FD truncation and rounding ~1e-8
    assert abs(float(grad)) > 1e-2


@pytest.mark.slow
@pytest.mark.parametrize("name", ["etdrk4", "eigen", "tsit5"])
def test_batched_gradient_equals_member_by_member_gradients(name):
    # vmap of grad through the solve: adaptive solves under vmap are a reported source of
    # silently wrong gradients elsewhere; here every member must match its own gradient.
    solver = SolverSettings(name)
    starts = jnp.asarray([[0.475, 0.525], [0.3, 0.6], [0.42, 0.71]])
    grad = jax.grad(cost, argnums=1)
    batched = jax.vmap(lambda p: grad(jnp.asarray(1.0), p, solver))(starts)
    looped = jnp.stack([grad(jnp.asarray(1.0), p, solver) for p in starts])
    # fixed steps: the same float64 operations; adaptive: the batched step sequence is
    # the slowest member's, so only solver tolerance (rtol 1e-10 on the state) remains
    rtol = 1e-5 if name == "tsit5" else 1e-10
    np.testing.assert_allclose(batched, looped, rtol=rtol, atol=1e-14)


@pytest.mark.slow
def test_jit_equals_eager():
    scenario = paper_run(SolverSettings())
    jitted, eager = simulate(scenario), simulate.__wrapped__(scenario)
    np.testing.assert_allclose(jitted.error_norms, eager.error_norms, rtol=1e-12)


def test_steps_land_on_saves_and_knots():
    from jaxsense import OpenLoopGuidance, SwitchingGuidance

    base = paper_run(SolverSettings())
    assert fixed_steps(base) == 80
    assert fixed_steps(eqx.tree_at(lambda s: s.solver, base, SolverSettings(dt=0.02))) == 120
    assert fixed_steps(eqx.tree_at(lambda s: s.solver, base, SolverSettings(dt=0.05))) == 40
    path = OpenLoopGuidance(jnp.zeros((2, 3)), 0.3, 0.1)  # knots at 0.1, 0.4, 0.7
    assert fixed_steps(eqx.tree_at(lambda s: s.policy, base, path)) == 80  # on the grid
    path = OpenLoopGuidance(jnp.zeros((2, 3)), 0.37, 0.0)
    steps = fixed_steps(eqx.tree_at(lambda s: s.policy, base, path))
    step = T / steps
    assert steps % 40 == 0 and step <= 0.025 and abs(0.37 / step - round(0.37 / step)) < 1e-7
    case1 = eqx.tree_at(lambda s: s.policy, base, SwitchingGuidance(0.5))
    assert fixed_steps(case1) == 20  # per interval: 0.5 / 0.025
    assert fixed_steps(eqx.tree_at(lambda s: s.solver, base, SolverSettings("tsit5"))) == 0


@pytest.mark.slow
def test_lawson_integrates_the_lyapunov_form():
    # P' = F0 P + P F0^T - (M^-1 Q P + P Q M^-1) for fixed sensors, against Tsit5 at 1e-12.
    scenario = paper_run(SolverSettings())
    observer = Observer(scenario)
    positions = scenario.sensors.positions

    def rest(t, y, args):
        return observer.covariance_rest(t, {**y, "positions": positions, "cost": 0.0}, None)

    e0 = jnp.sin(jnp.arange(1, 80) * 0.2)
    p0 = {"covariance": jnp.outer(e0, e0), "positions": positions, "cost": jnp.zeros(())}
    linear = observer.linear_term("covariance", "lyapunov")

    def solve(solver, terms, dt0, controller):
        sol = diffrax.diffeqsolve(
            terms, solver, 0.0, 1.0, dt0, p0, stepsize_controller=controller, max_steps=100_000
        )
        return sol.ys["covariance"][-1]

    terms = diffrax.MultiTerm(linear, diffrax.ODETerm(rest))
    full = diffrax.ODETerm(lambda t, y, args: LawsonRK().func(terms, t, y, args))
    want = solve(diffrax.Tsit5(), full, None, diffrax.PIDController(rtol=1e-12, atol=1e-14))
    errors = [
        float(jnp.abs(solve(LawsonRK(), terms, dt, diffrax.ConstantStepSize()) - want).max())
        for dt in (0.05, 0.025)
    ]
    # Lawson's reduced order on the stiff Lyapunov form: measured 2.5 (3.0e-5 -> 5.1e-6 of
    # max |P| = 0.13); the covariance therefore stays on the adaptive Tsit5 by default.
    assert errors[1] < errors[0] / 4 and errors[1] < 1e-4 * float(jnp.abs(want).max())


@pytest.mark.slow
def test_unequal_steps_are_refused():
    scenario = paper_run(SolverSettings())
    observer = Observer(scenario)
    terms = diffrax.MultiTerm(observer.linear_term("error"), diffrax.ODETerm(observer.error_field))
    y0 = {"error": jnp.ones(79), "positions": scenario.sensors.positions, "cost": jnp.zeros(())}
    with pytest.raises(Exception, match="equal steps"):
        diffrax.diffeqsolve(
            terms,
            SolverSettings().make_solver(),
            0.0,
            1.0,
            None,
            y0,
            stepsize_controller=diffrax.StepTo(ts=jnp.asarray([0.0, 0.1, 0.3, 1.0])),
        )
    with pytest.raises(ValueError, match="dt=-1"):
        SolverSettings(dt=-1.0)
    with pytest.raises(ValueError, match="solver='rk45'"):
        SolverSettings("rk45")
