"""Coefficients that vary with position, a known source and initial fields as arrays (the
line): the assembly against scikit-fem, identities with the constant case, the Lyapunov
functional, gradients and vmap through nodal coefficients, a manufactured solution's
measured L2 order, and every refusal."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import skfem

import jaxsense as js
from jaxsense import plane

N = 12  # elements of the fast tests' meshes


def a1(xi):
    return 0.01 * (1.0 + xi + jnp.sin(3.0 * xi) ** 2)


def a2(xi):
    return 0.3 * jnp.cos(2.0 * xi) - 0.1


def a3(xi):
    return 0.05 + 0.2 * xi**2


def _skfem_system(n, coefficients, intorder):
    """`-(∫ a1 φj' φi' + ∫ a2 φj' φi + ∫ a3 φj φi)` by scikit-fem, interior nodes only.

    `coefficients` are functions of a NumPy array of positions (or, for nodal values, the
    P1 field scikit-fem interpolates)."""
    mesh = skfem.MeshLine(np.linspace(0.0, 1.0, n + 1))
    basis = skfem.Basis(mesh, skfem.ElementLineP1(), intorder=intorder)
    d, v, m = coefficients

    @skfem.BilinearForm
    def form(u, t, w):  # u: trial (column j), t: test (row i)
        x = w.x[0]
        return -(d(x, w) * u.grad[0] * t.grad[0] + v(x, w) * u.grad[0] * t + m(x, w) * u * t)

    matrix = form.assemble(basis, **_nodal_fields(basis, coefficients)).toarray()
    order = np.argsort(basis.doflocs[0])[1:-1]  # the interior nodes, left to right
    return matrix[np.ix_(order, order)]


def _nodal_fields(basis, coefficients):
    return {
        f"c{i}": basis.interpolate(c.values)
        for i, c in enumerate(coefficients)
        if isinstance(c, _Nodal)
    }


class _Nodal:
    """Nodal values for scikit-fem: the P1 field it interpolates (`w["c<i>"]`)."""

    def __init__(self, index, values):
        self.index, self.values = index, np.asarray(values)

    def __call__(self, x, w):
        return w[f"c{self.index}"]


def _numpy(f):
    return lambda x, w: np.asarray(f(jnp.asarray(x)))


def test_variable_assembly_matches_scikit_fem():
    # Coefficients that the mesh's two-point Gauss rule integrates exactly against P1
    # products (a cubic a1, a quadratic a2, a linear a3; and nodal values, P1 on each
    # element): scikit-fem at a higher order must agree to rounding.
    polynomials = (
        lambda x: 0.01 + 0.02 * x**3,
        lambda x: 0.2 - 0.3 * x + 0.1 * x**2,
        lambda x: 0.1 + x,
    )
    mesh = js.Mesh(N)
    ours = js.assemble_system(mesh, js.Process(*polynomials))
    reference = _skfem_system(N, [_numpy(c) for c in polynomials], intorder=6)
    np.testing.assert_allclose(ours, reference, rtol=0, atol=1e-14)  # float64 rounding
    nodes = np.linspace(0.0, 1.0, N + 1)
    values = [np.asarray(c(jnp.asarray(nodes))) for c in (a1, a2, a3)]
    process = js.Process(*(js.PiecewiseLinear(v) for v in values))
    ours = js.assemble_system(mesh, process)
    reference = _skfem_system(N, [_Nodal(i, v) for i, v in enumerate(values)], intorder=6)
    np.testing.assert_allclose(ours, reference, rtol=0, atol=1e-14)


def test_constant_functions_assemble_the_constant_matrices():
    mesh = js.Mesh(N)
    constant = js.assemble_system(mesh, js.Process(5e-3, 0.15, 3e-3))
    functions = js.Process(
        lambda x: 5e-3 + 0 * x, js.PiecewiseLinear([0.15, 0.15]), lambda x: 3e-3 + 0 * x
    )
    assert not functions.constant_coefficients and js.Process().constant_coefficients
    np.testing.assert_allclose(js.assemble_system(mesh, functions), constant, rtol=1e-14)


def test_variable_advection_is_not_skew_and_its_symmetric_part_is_half_the_derivative():
    # sym(G) = -1/2 ∫ a2' φi φj (integration by parts, zero ends): for a2 = xi, -M/2.
    mesh = js.Mesh(N)
    g = js.assemble_weighted_advection(mesh, mesh.quadrature()[0]).to_dense()
    mass = js.assemble_mass(mesh).to_dense()
    np.testing.assert_allclose(0.5 * (g + g.T), -0.5 * mass, atol=1e-15)


@pytest.mark.slow  # compile-heavy: ~5 s
def test_lyapunov_functional_is_the_assembled_quadratic_form():
    # V = -E^T (A - Q(s)) E for g = 1, with every coefficient varying.
    mesh, box, s = js.Mesh(N), js.SmoothedBox(), jnp.array([0.5])
    process = js.Process(a1, a2, a3)
    e = js.interpolate(mesh, lambda xi: jnp.sin(jnp.pi * xi) * (1 + xi))
    v = jax.jit(lambda e: js.lyapunov_functional(mesh, process, box, s, e))(e)
    a = js.assemble_system(mesh, process)
    q = js.assemble_observer_gain(mesh, box, s).to_dense()
    np.testing.assert_allclose(v, -e @ (a - q) @ e, rtol=1e-12)


def test_piecewise_linear_initial_field_is_its_nodal_values():
    mesh = js.Mesh(N)
    nodes = np.linspace(0.0, 1.0, N + 1)
    field = js.PiecewiseLinear(js.paper_initial_condition(jnp.asarray(nodes)))
    process = js.Process(initial_condition=field, initial_estimate=js.PiecewiseLinear([0, 0]))
    np.testing.assert_allclose(
        js.interpolate(mesh, process.initial_condition),
        js.interpolate(mesh, js.paper_initial_condition),
        rtol=1e-14,
    )
    np.testing.assert_array_equal(js.interpolate(mesh, process.initial_estimate), 0.0)


def _system_functional(values, x):
    process = js.Process(diffusion=js.PiecewiseLinear(values), advection=a2, decay=a3)
    return x @ js.assemble_system(js.Mesh(N), process) @ jnp.sin(x)


def test_gradient_and_vmap_through_nodal_coefficients():
    # Compiled once each (eager dispatch of the assembly's small ops costs more).
    single = jax.jit(_system_functional)
    batched = jax.jit(jax.vmap(_system_functional, in_axes=(0, None)))
    values = jnp.array([0.01, 0.03, 0.02, 0.015])
    x = jnp.linspace(0.1, 1.0, N - 1)
    gradient = jax.jit(jax.grad(_system_functional))(values, x)
    step = 1e-6
    bumps = step * jnp.eye(values.shape[0])
    difference = (batched(values + bumps, x) - batched(values - bumps, x)) / (2 * step)
    # The functional is linear in the values: central differences are exact up to
    # rounding (~1e-16 / 1e-6 relative).
    np.testing.assert_allclose(gradient, difference, rtol=1e-8)
    batch = jnp.stack([values, 2 * values, values[::-1], values**0.5])
    looped = jnp.stack([single(v, x) for v in batch])
    np.testing.assert_allclose(batched(batch, x), looped, rtol=1e-14)


# ---------------------------------------------------------------- refusals


def test_nonpositive_diffusion_is_refused():
    with pytest.raises(ValueError, match=r"diffusion \(a1\)=PiecewiseLinear\(\[0.01, -0.01\]\)"):
        js.Process(diffusion=js.PiecewiseLinear([0.01, -0.01]))
    with pytest.raises(ValueError, match=r"diffusion \(a1\) is invalid: need a value > 0 every"):
        js.Scenario(js.Sensors([0.5]), process=js.Process(lambda x: 0.5 - x), mesh=js.Mesh(N))
    with pytest.raises(ValueError, match=r"advection \(a2\) is invalid: it is not finite"):
        js.Scenario(js.Sensors([0.5]), process=js.Process(advection=lambda x: 1 / (x - x)))


@pytest.mark.parametrize(
    "values, match",
    [
        ([1.0], r"values=\[1.0\] is invalid: need a 1-D array of at least two knot values"),
        ([[1.0, 2.0]], r"need a 1-D array"),
        ([1.0, np.nan], r"values=\[1.0, nan\] is invalid: every value must be finite"),
    ],
)
def test_bad_piecewise_linear_values_are_refused(values, match):
    with pytest.raises(ValueError, match=match):
        js.PiecewiseLinear(values)


def test_array_coefficients_and_fields_name_piecewise_linear():
    with pytest.raises(ValueError, match=r"advection \(a2\)=\[0.1, 0.2\] is invalid: .*Piecewise"):
        js.Process(advection=np.array([0.1, 0.2]))
    with pytest.raises(ValueError, match=r"initial_condition=.* or PiecewiseLinear\(values\)"):
        js.Process(initial_condition=np.zeros(5))
    with pytest.raises(ValueError, match=r"source=3.0 is invalid: need a function of \(xi, t\)"):
        js.Process(source=3.0)


def test_knots_must_span_the_mesh():
    process = js.Process(decay=js.PiecewiseLinear([0.0, 1.0], length=2.0))
    with pytest.raises(ValueError, match=r"decay \(a3\)=PiecewiseLinear\(..., length=2.0\)"):
        js.Scenario(js.Sensors([0.5]), process=process, mesh=js.Mesh(N))


def test_bad_sources_and_unsupported_paths_are_refused():
    sensors = js.Sensors([0.5])
    with pytest.raises(ValueError, match=r"source=.* is invalid: calling it as f\(xi, t\)"):
        js.Scenario(sensors, process=js.Process(source=lambda xi: xi), mesh=js.Mesh(N))
    with pytest.raises(ValueError, match=r"source is invalid: at an array of positions"):
        js.Scenario(sensors, process=js.Process(source=lambda xi, t: jnp.ones(3)))


def _source(xi, t):
    return 0.5 * jnp.exp(-50.0 * (xi - 0.3) ** 2) * (1.0 + jnp.sin(3.0 * t))


@pytest.mark.slow  # three noisy programs and a noise-free one
def test_a_source_drives_the_noisy_state_and_cancels_in_the_error():
    # The exponential noisy step: the known input enters the state, the estimate and the
    # nominal table by the same affine terms, so on one Brownian path the error, the
    # nominal error Case 2 reads and hence the sensors' path are the source-free run's: to
    # rounding for a source constant in time; for one that varies, Heun's stage for the
    # sensors reads the estimate's predictor against the nominal's corrected value, an
    # O(h^2) difference (h = 0.025). The state moves by the response to the source alone,
    # the noise-free run from a zero initial field (to the ETD2RK step's O(h^2), against
    # the noise-free ETDRK4).
    key = jax.random.key(4)
    base = js.Scenario(
        js.Sensors([0.3, 0.7]), mesh=js.Mesh(N), t_final=1.0, num_saves=6,
        policy=js.LyapunovGuidance(reverse=True), noise=js.Noise(method="exponential"),
    )  # fmt: skip
    plain = js.simulate(base, key)
    steady = js.simulate(
        eqx.tree_at(lambda s: s.process, base, js.Process(source=lambda xi, t: _source(xi, 0.0))),
        key,
    )
    np.testing.assert_allclose(steady.error_norms, plain.error_norms, rtol=1e-12)
    np.testing.assert_allclose(steady.sensor_positions, plain.sensor_positions, atol=1e-13)
    driven = js.simulate(eqx.tree_at(lambda s: s.process, base, js.Process(source=_source)), key)
    np.testing.assert_allclose(driven.error_norms, plain.error_norms, rtol=1e-5)
    np.testing.assert_allclose(driven.sensor_positions, plain.sensor_positions, atol=1e-4)
    alone = js.simulate(
        eqx.tree_at(
            lambda s: s.process,
            js.Scenario(js.Sensors([0.5]), mesh=js.Mesh(N), t_final=1.0, num_saves=6),
            js.Process(source=_source, initial_condition=js.zero_field),
        )
    )
    response = np.asarray(driven.states - plain.states)
    scale = np.abs(np.asarray(alone.states)).max()
    assert scale > 0.1  # the source moves the field by O(1)
    # Measured 1.9e-4 of the scale, 4.7e-5 at h / 2 and 1.2e-5 at h / 4 (second order).
    np.testing.assert_allclose(response, alone.states, rtol=0, atol=5e-4 * scale)
    # The nominal process carries the source too: x - xbar is the noise's response alone.
    np.testing.assert_allclose(
        driven.states - driven.nominal_states,
        plain.states - plain.nominal_states,
        rtol=0,
        atol=5e-4 * scale,
    )
    # The filters integrate the error, where the known input cancels exactly.
    averaged = eqx.tree_at(lambda s: s.observer, base, js.AveragedOutputs(js.Gain("scaled", 2.0)))
    with_source = eqx.tree_at(lambda s: s.process, averaged, js.Process(source=_source))
    np.testing.assert_array_equal(
        js.simulate(with_source, key).error_norms, js.simulate(averaged, key).error_norms
    )


def test_a_sweep_axis_over_a_varying_coefficient_is_refused():
    from jaxsense import sweep

    base = js.Scenario(js.Sensors([0.5]), process=js.Process(diffusion=a1), mesh=js.Mesh(N))
    with pytest.raises(ValueError, match=r"axis 'diffusion' is invalid for this scenario"):
        sweep.grid(base, {"diffusion": [0.005, 0.01]})


def test_the_plane_takes_varying_coefficients_and_names_piecewise_bilinear_for_arrays():
    # The plane's own checks are in tests/test_plane_variable_coefficients.py.
    assert not plane.PlaneProcess(diffusion=lambda xi, eta: 0.01 + 0 * xi).constant_coefficients
    with pytest.raises(ValueError, match=r"diffusion is invalid: an array .*PiecewiseBilinear"):
        plane.PlaneProcess(diffusion=np.full((3, 3), 0.01))
    with pytest.raises(ValueError, match=r"velocity=0.1 is invalid: need a function"):
        plane.WindField(0.1)


# ---------------------------------------------------------------- the plane's wind

GRID = plane.Grid(6, 5, 1.0, 1.2)


def test_wind_field_assembly_matches_scikit_fem_and_the_separable_winds():
    from test_plane import _skfem

    from jaxsense.plane._filtering import modal_advection

    def vx(x, y):
        return 0.1 + x * y**2

    def vy(x, y):
        return 0.2 - x**2 * y

    swirl, uniform = plane.Swirl(0.07), plane.ConstantWind()
    winds = {
        # Not separable; polynomial: exact for both rules.
        "polynomial": plane.WindField(lambda x, y: (vx(x, y), vy(x, y))),
        # The separable winds as functions (Swirl integrates with 6 points per axis).
        "swirl": plane.WindField(lambda x, y: swirl(x, y, GRID.lx, GRID.ly), quadrature_order=6),
        "uniform": plane.WindField(lambda x, y: (0.15 + 0 * x, 0.05 + 0 * y)),
    }

    @jax.jit  # one program: eager dispatch of the many small ops costs more
    def matrices():
        ours = {name: w.operator(GRID).to_dense() for name, w in winds.items()}
        theirs = {"swirl": swirl.operator(GRID).to_dense(),
                  "uniform": uniform.operator(GRID).to_dense()}  # fmt: skip
        blocks = [modal_advection(GRID, w.operator(GRID), (3, 2)) for w in (winds["swirl"], swirl)]
        return ours, theirs, blocks

    ours, theirs, blocks = matrices()
    reference = _skfem(6, 5, 1.0, 1.2, lambda u, v, w: (
        vx(w.x[0], w.x[1]) * u.grad[0] + vy(w.x[0], w.x[1]) * u.grad[1]) * v)  # fmt: skip
    np.testing.assert_allclose(ours["polynomial"], reference, atol=1e-15)  # float64 rounding
    for name in ("swirl", "uniform"):
        np.testing.assert_allclose(ours[name], theirs[name], atol=1e-16)
    # The Kalman gain's and the expected error's block M^-1 Adv on the lowest modes.
    np.testing.assert_allclose(blocks[0], blocks[1], atol=1e-14)


# ---------------------------------------------------------------- runs (slow tier)


def _manufactured(n, solver=None):
    """`u = exp(-t) sin(pi xi)` solves the process with `f = u_t - (a1 u')' + a2 u' + a3 u`."""

    def source(xi, t):
        s, c = jnp.sin(jnp.pi * xi), jnp.cos(jnp.pi * xi)
        da1 = 0.01 * (1.0 + 3.0 * jnp.sin(6.0 * xi))  # a1'
        flux = da1 * jnp.pi * c - a1(xi) * jnp.pi**2 * s  # (a1 u')' e^t
        return jnp.exp(-t) * (-s - flux + a2(xi) * jnp.pi * c + a3(xi) * s)

    process = js.Process(
        a1, a2, a3, initial_condition=lambda xi: jnp.sin(jnp.pi * xi), source=source
    )
    return js.Scenario(
        js.Sensors([0.5]),
        process=process,
        mesh=js.Mesh(int(n)),
        t_final=1.0,
        num_saves=3,
        **({} if solver is None else {"solver": solver}),
    )


def _l2_error(scenario, states):
    xi = np.linspace(0.0, 1.0, 4001)
    field = np.asarray(js.evaluate(scenario.mesh, states, jnp.asarray(xi)))
    exact = np.exp(-scenario.t_final) * np.sin(np.pi * xi)
    return np.sqrt(np.trapezoid((field - exact) ** 2, xi))


@pytest.mark.slow
def test_manufactured_solution_converges_at_second_order():
    sizes = np.array([8, 16, 32])
    scenarios = [_manufactured(n) for n in sizes]
    runs = [js.simulate(s) for s in scenarios]
    errors = np.array([_l2_error(s, r.states[-1]) for s, r in zip(scenarios, runs, strict=True)])
    slope = -np.polyfit(np.log(sizes), np.log(errors), 1)[0]
    print(f"L2 errors {errors.tolist()}, measured order {slope:.4f}")
    assert 1.85 < slope < 2.15, (errors, slope)  # P1 in L2: order 2
    adaptive = js.simulate(_manufactured(16, js.SolverSettings("tsit5", rtol=1e-10, atol=1e-12)))
    # The adaptive path (the source in the vector field of the state and of the estimate)
    # gives the run of the error form (the error does not see the source; the true state
    # is integrated with it).
    np.testing.assert_allclose(adaptive.states, runs[1].states, atol=1e-8)
    np.testing.assert_allclose(adaptive.estimates, runs[1].estimates, atol=1e-8)


@pytest.mark.slow
def test_runs_differentiate_and_vmap_through_nodal_coefficients():
    def scenario(values):
        process = js.Process(advection=js.PiecewiseLinear(values), decay=a3)
        return js.Scenario(
            js.Sensors([0.4]), process=process, mesh=js.Mesh(N), t_final=0.5, num_saves=3
        )

    def cost(values):
        return js.simulate(scenario(values)).integrated_squared_error

    values = jnp.array([0.1, 0.3, 0.2])
    gradient = jax.grad(cost)(values)
    step = 1e-5
    bumps = step * jnp.concatenate([jnp.eye(3), -jnp.eye(3)])
    batched = jax.vmap(cost)(values + bumps)  # one compiled batch for both checks
    # Central differences of a smooth solve: O(step^2) ~ 1e-10 relative, far below.
    np.testing.assert_allclose(gradient, (batched[:3] - batched[3:]) / (2 * step), rtol=1e-6)
    looped = jnp.stack([cost(v) for v in values + bumps])
    np.testing.assert_allclose(batched, looped, rtol=1e-12)
    # The expected error of moving sensors (the covariance in the modes of A's symmetric
    # part, which a varying a2 changes by 1/2 ∫ a2' phi_i phi_j) equals the realised
    # squared error without noise, to the two solves' accuracy.
    moving = eqx.tree_at(
        lambda s: s.policy,
        scenario(values),
        js.OpenLoopGuidance([[0.2, -0.1]], knot_spacing=0.25),
    )
    np.testing.assert_allclose(
        js.expected_error(moving).expected_squared_errors,
        js.simulate(moving).error_norms ** 2,
        rtol=1e-6,
    )


@pytest.mark.slow
def test_a_plane_run_with_a_wind_field_is_the_swirls_run():
    swirl = plane.Swirl(0.05)
    runs = [
        js.simulate(
            js.Scenario(plane.Sensors(), process=plane.PlaneProcess(wind=wind),
                        mesh=plane.Grid(8, 8), t_final=0.5, num_saves=3,
                        solver=plane.SolverSettings(dt=0.025))
        )
        for wind in (swirl, plane.WindField(lambda x, y: swirl(x, y), quadrature_order=6))
    ]  # fmt: skip
    np.testing.assert_allclose(runs[1].error_norms, runs[0].error_norms, rtol=1e-12)
