"""Coefficients that vary with position in the plane, a known source and initial fields as
arrays: the assembly against scikit-fem, the filters' modal block, the constant case as
functions, a manufactured solution's measured L2 order, gradients and vmap through nodal
coefficients, and every refusal. The split engine's stability and time order are measured
in benchmarks/bench_plane_variable.py."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import skfem
from test_plane import _skfem

import jaxsense as js
from jaxsense import plane
from jaxsense.plane._coefficients import (
    assemble_load,
    assemble_mass,
    assemble_stiffness,
    at_points,
    explicit_operator,
    gauss_rule,
    process_rates,
)
from jaxsense.plane._filtering import modal_advection, sine_columns

NX, NY, LX, LY = 6, 5, 1.0, 1.2  # a non-square rectangle with unequal counts
GRID = plane.Grid(NX, NY, LX, LY)


def a1(x, y):
    return 0.01 * (1.0 + 0.5 * x + y**2)


def a3(x, y):
    return 0.1 + x * y


def _nodes(grid):
    return np.linspace(0, grid.lx, grid.nx + 1), np.linspace(0, grid.ly, grid.ny + 1)


# ---------------------------------------------------------------- assembly (fast)


def test_varying_assembly_matches_scikit_fem():
    # Polynomial coefficients (exact for both rules) and nodal values (a Q1 field: exact
    # too): scikit-fem's Q1 assembly with the same coefficients must agree to rounding.
    xs, ys = _nodes(GRID)
    nodal = plane.PiecewiseBilinear(0.01 + 0.005 * np.cos(3 * xs[:, None]) * ys[None, :], LX, LY)

    def polynomial(x, y):
        return 0.01 + x * y**2 - 0.3 * x**3

    class Source(eqx.Module):
        amplitude: jax.Array  # a leaf: the unforced run below is the same program

        def __call__(self, x, y, t):
            return self.amplitude * source(x, y, t)

    def source(x, y, t):
        return (1.0 + t) * (x**2 - y)

    @jax.jit
    def ours():
        points, *_ = gauss_rule(GRID, 4)
        k = assemble_stiffness(GRID, at_points(polynomial, points), 4).to_dense()
        m = assemble_mass(GRID, at_points(a3, points), 4).to_dense()
        kn = assemble_stiffness(GRID, at_points(nodal, points), 4).to_dense()
        load = assemble_load(GRID, source(*points, 0.5), 4)
        return k, m, kn, load

    k, m, kn, load = ours()

    def stiffness(coefficient):
        return lambda u, v, w: coefficient(w) * (u.grad[0] * v.grad[0] + u.grad[1] * v.grad[1])

    reference = _skfem(NX, NY, LX, LY, stiffness(lambda w: polynomial(*w.x)))
    np.testing.assert_allclose(k, reference, atol=1e-14)  # float64 rounding
    reference = _skfem(NX, NY, LX, LY, lambda u, v, w: a3(*w.x) * u * v)
    np.testing.assert_allclose(m, reference, atol=1e-15)
    # The nodal field as scikit-fem's own Q1 interpolant.
    mesh = skfem.MeshQuad.init_tensor(*_nodes(GRID))
    basis = skfem.Basis(mesh, skfem.ElementQuad1(), intorder=8)
    values = np.asarray(nodal(*basis.doflocs))

    @skfem.BilinearForm
    def form(u, v, w):
        return w["a"] * (u.grad[0] * v.grad[0] + u.grad[1] * v.grad[1])

    full = form.assemble(basis, a=basis.interpolate(values)).toarray()
    order = _interior_order(basis)
    np.testing.assert_allclose(kn, full[np.ix_(order, order)], atol=1e-15)
    loads = skfem.LinearForm(lambda v, w: source(*w.x, 0.5) * v).assemble(basis)[order]
    np.testing.assert_allclose(np.ravel(load), loads, atol=1e-15)


def _interior_order(basis):
    x, y = basis.doflocs
    eps = 1e-12
    inner = np.flatnonzero((x > eps) & (x < LX - eps) & (y > eps) & (y < LY - eps))
    i = np.rint(x[inner] / (LX / NX)).astype(int) - 1
    j = np.rint(y[inner] / (LY / NY)).astype(int) - 1
    return inner[np.argsort(i * (NY - 1) + j)]


def test_the_filters_block_is_the_varying_operator_in_the_sine_modes():
    # F_r = diag(rates of ā1, ā3) - block(M⁻¹ [Adv + K(a1 - ā1) + M(a3 - ā3)]) must be the
    # modal matrix of -M⁻¹(K(a1) + M(a3) + Adv), built here from scikit-fem's matrices.
    n = 6
    grid = plane.Grid(n, n)
    wind = plane.WindField(lambda x, y: (0.1 + 0.1 * y, -0.05 + 0.1 * x))
    process = plane.PlaneProcess(a1, a3, wind)

    @jax.jit
    def block():
        rates = process_rates(process, grid).reshape(-1)
        return jnp.diag(rates) - modal_advection(grid, explicit_operator(process, grid), (5, 5))

    ours = block()
    mass = _skfem(n, n, 1.0, 1.0, lambda u, v, w: u * v)
    system = _skfem(n, n, 1.0, 1.0, lambda u, v, w: (
        a1(*w.x) * (u.grad[0] * v.grad[0] + u.grad[1] * v.grad[1]) + a3(*w.x) * u * v
        + ((0.1 + 0.1 * w.x[1]) * u.grad[0] + (-0.05 + 0.1 * w.x[0]) * u.grad[1]) * v
    ))  # fmt: skip
    s1 = sine_columns(n, n - 1)[1:-1]
    basis = np.kron(s1, s1)
    reference = basis.T @ -np.linalg.solve(mass, system) @ basis
    np.testing.assert_allclose(ours, reference, atol=1e-12 * np.abs(reference).max())


def test_piecewise_bilinear_interpolates_and_differentiates():
    field = plane.PiecewiseBilinear([[0.0, 1.0, 4.0], [2.0, 3.0, 0.0]], lx=2.0, ly=1.0)
    xi, eta = jnp.array([0.0, 1.0, 2.0, 2.5]), jnp.array([0.5, 0.25, 1.0, 0.0])

    @jax.jit  # one program: eager dispatch of the small ops costs more
    def evaluate(values):
        def at(v):
            return eqx.tree_at(lambda f: f.values, field, v)

        return at(values)(xi, eta), jax.grad(lambda v: at(v)(0.5, 0.75))(values)

    values, gradient = evaluate(jnp.asarray(field.values))
    # Corners and edges exact, the middle bilinear, constant beyond the edges.
    np.testing.assert_allclose(values, [1.0, 1.5, 0.0, 2.0], rtol=1e-15)
    # ξ = 0.5 is a quarter of the way to the last knot, η = 0.75 half-way between knots 1, 2.
    np.testing.assert_allclose(gradient, [[0.0, 0.375, 0.375], [0.0, 0.125, 0.125]])


def _step_functional(values, u):
    """A smooth functional of everything a step reads from nodal a1 values: the explicit
    stencil (with the remainder `K(a1 - ā1)`) and the diagonal rates of `ā1`."""
    process = plane.PlaneProcess(plane.PiecewiseBilinear(values, LX, LY))
    stencil = explicit_operator(process, GRID)
    return jnp.sum(u * stencil(jnp.sin(u))) + jnp.sum(process_rates(process, GRID) * u**2)


def test_gradient_and_vmap_through_nodal_diffusion():
    # Two programs: the batch, and the value with its gradient (also the loop's member).
    single = jax.jit(jax.value_and_grad(_step_functional))
    batched = jax.jit(jax.vmap(_step_functional, in_axes=(0, None)))
    values = jnp.array([[1e-2, 2e-2, 1.2e-2], [3e-2, 1.5e-2, 2.5e-2]])  # ā1 = 3e-2, unique
    u = jnp.outer(jnp.linspace(0.2, 1.0, NX - 1), jnp.linspace(1.0, 0.5, NY - 1))
    gradient = single(values, u)[1].ravel()
    step = 1e-7
    bumps = step * jnp.eye(6).reshape(6, 2, 3)
    difference = (batched(values + bumps, u) - batched(values - bumps, u)) / (2 * step)
    # Linear in the values (ā1 moves with the largest one): central differences exact up to
    # rounding, ~eps |f| / step ~ 1e-9 of the largest entry.
    scale = float(jnp.abs(difference).max())
    np.testing.assert_allclose(gradient, difference, rtol=1e-7, atol=1e-9 * scale)
    assert abs(gradient[3]) > 0  # the largest value reaches the rates through ā1
    batch = jnp.stack([values, 2 * values, values[::-1], values**0.5])
    looped = jnp.stack([single(v, u)[0] for v in batch])
    np.testing.assert_allclose(batched(batch, u), looped, rtol=1e-14)


# ---------------------------------------------------------------- refusals (fast)


@pytest.mark.parametrize(
    "build, error, match",
    [
        (lambda: plane.PiecewiseBilinear([1.0, 2.0]), ValueError, r"values has shape \(2,\)"),
        (lambda: plane.PiecewiseBilinear([[1.0, np.nan], [1.0, 1.0]]), ValueError,
         r"values is invalid: every value must be finite"),
        (lambda: plane.PiecewiseBilinear(np.ones((2, 2)), lx=0.0), ValueError,
         r"lx=0.0 is invalid: need a finite length > 0"),
        (lambda: plane.PlaneProcess(diffusion=plane.PiecewiseBilinear([[1e-2, 0], [1e-2, 1e-2]])),
         ValueError, r"diffusion=PiecewiseBilinear\(...\) is invalid: need every value > 0"),
        (lambda: plane.PlaneProcess(decay=plane.PiecewiseBilinear([[0, -1.0], [0, 0]])),
         ValueError, r"decay=PiecewiseBilinear\(...\) is invalid: need every value >= 0"),
        (lambda: plane.PlaneProcess(diffusion=np.ones((3, 3))), ValueError,
         r"diffusion is invalid: an array of shape \(3, 3\) was given; .*PiecewiseBilinear"),
        (lambda: plane.PlaneProcess(decay=float("inf")), ValueError, r"decay=inf is invalid"),
        (lambda: plane.PlaneProcess(initial=np.zeros((7, 7))), TypeError,
         r"initial=an array of shape \(7, 7\) is invalid: need a function of \(ξ, η, lx, ly\) "
         r"or PiecewiseBilinear"),
        (lambda: plane.PlaneProcess(source=1.0), TypeError,
         r"source=1.0 is invalid: need a function of \(ξ, η, t\)$"),
        (lambda: plane.PlaneProcess(quadrature_order=9), ValueError,
         r"quadrature_order=9 is invalid: need an integer in 1..8"),
    ],
)  # fmt: skip
def test_bad_processes_are_refused(build, error, match):
    with pytest.raises(error, match=match):
        build()


@pytest.mark.parametrize(
    "process, match",
    [
        (plane.PlaneProcess(diffusion=lambda x, y: 0.01 - 0.02 * x), r"diffusion is invalid: "
         r"need a value > 0 everywhere, and it is .* at \(ξ, η\) = \(0.9\d*, "),
        (plane.PlaneProcess(decay=lambda x, y: y - 0.5), r"decay is invalid: need a value >= 0"),
        (plane.PlaneProcess(diffusion=lambda x, y: 1e-2 / (x - 0.25)), r"diffusion is invalid:"
         r" need a value > 0"),
        (plane.PlaneProcess(decay=lambda x, y: jnp.log(x - x)), r"decay is invalid: it is not "
         r"finite at some of the grid's points"),
        (plane.PlaneProcess(diffusion=lambda x, y: jnp.ones(3)), r"diffusion is invalid: "
         r"at positions of shape .* it returned shape \(3,\)"),
        (plane.PlaneProcess(source=lambda x, y: x), r"source is invalid: calling it as "
         r"f\(ξ, η, t\) on arrays of positions failed \(TypeError"),
        (plane.PlaneProcess(initial=lambda x, y, lx, ly: np.nan * x), r"initial is invalid: "
         r"it is not finite"),
        (plane.PlaneProcess(decay=plane.PiecewiseBilinear(np.ones((3, 3)), ly=2.0)),
         r"decay=PiecewiseBilinear\(..., lx=1.0, ly=2.0\) is invalid: its knots must span "
         r"the grid's rectangle"),
    ],
)  # fmt: skip
def test_bad_fields_are_refused_when_the_scenario_is_built(process, match):
    with pytest.raises(ValueError, match=match):
        js.Scenario(plane.Sensors(), process=process, mesh=plane.Grid(8, 8), t_final=0.5)


def test_the_honest_prior_takes_no_initial_estimate():
    process = plane.PlaneProcess(initial_estimate=lambda x, y, lx, ly: 0 * x)
    with pytest.raises(ValueError, match=r"initial_estimate is invalid with the honest prior"):
        js.Scenario(plane.Sensors(), process=process, mesh=plane.Grid(8, 8), t_final=0.5,
                    observer=js.AveragedOutputs(js.Gain("adjoint"), 1e-2, "prior"))  # fmt: skip


# ---------------------------------------------------------------- runs (slow tier)


def _scenario(process, n=8, **parts):
    parts = dict(t_final=0.5, num_saves=3, solver=plane.SolverSettings(dt=0.025)) | parts
    return js.Scenario(plane.Sensors([(0.45, 0.5)]), process=process, mesh=plane.Grid(n, n),
                       **parts)  # fmt: skip


@pytest.mark.slow
def test_runs_vmap_over_nodal_fields_and_constant_fields_give_the_constant_run():
    # One batch of nodal a1, a3 and x̂(0) values through one compiled program, against the
    # same program member by member and against the constant coefficients' fast path.
    grid = plane.Grid(8, 8)
    swirl = plane.Swirl(0.05)

    def process(a1_values, a3_values, estimate):
        return plane.PlaneProcess(
            plane.PiecewiseBilinear(a1_values), plane.PiecewiseBilinear(a3_values), swirl,
            initial_estimate=plane.PiecewiseBilinear(estimate),
        )  # fmt: skip

    def run(a1_values, a3_values, estimate):
        return plane.simulate(_scenario(process(a1_values, a3_values, estimate)), save_fields=True)

    blob = jnp.pad(grid.interpolate(lambda x, y: plane.Blob()(x, y)), 1)  # x̂(0) = x(0)
    zero = jnp.zeros((9, 9))
    a1_batch = jnp.array([[[1e-2, 2e-2], [3e-2, 1.5e-2]], [[5e-3] * 2] * 2, [[5e-3] * 2] * 2])
    a3_batch = jnp.array([[[0.0, 0.1], [0.2, 0.05]], [[3e-3] * 2] * 2, [[3e-3] * 2] * 2])
    batch = jax.vmap(run)(a1_batch, a3_batch, jnp.stack([zero, zero, blob]))
    for k in (0, 2):
        member = run(a1_batch[k], a3_batch[k], (zero, zero, blob)[k])
        np.testing.assert_allclose(batch.states[k], member.states, rtol=0, atol=1e-14)
        np.testing.assert_allclose(batch.error_norms[k], member.error_norms, rtol=1e-12)
    constant = plane.simulate(_scenario(plane.PlaneProcess(5e-3, 3e-3, swirl)), save_fields=True)
    # The swirl's Kronecker operator as a stencil and a zero remainder: rounding only.
    np.testing.assert_allclose(batch.error_norms[1], constant.error_norms, rtol=1e-12)
    np.testing.assert_allclose(batch.states[1], constant.states, rtol=0, atol=1e-13)
    # x̂(0) = x(0): the noise-free error stays 0 while the field moves.
    assert np.all(np.asarray(batch.error_norms[2]) == 0.0)
    assert np.abs(batch.states[2, -1]).max() > 0.1


def _manufactured(n):
    """`u = e^{-t} sin(πξ) sin(πη)` solves the process with varying a1, a3, a wind field and
    `f = u_t - ∇·(a1 ∇u) + a2·∇u + a3 u`."""

    def wind(x, y):
        return 0.1 + 0.1 * y, -0.05 + 0.1 * x

    class Source(eqx.Module):
        amplitude: jax.Array  # a leaf: the unforced run below is the same program

        def __call__(self, x, y, t):
            return self.amplitude * source(x, y, t)

    def source(x, y, t):
        sx, sy = jnp.sin(jnp.pi * x), jnp.sin(jnp.pi * y)
        cx, cy = jnp.cos(jnp.pi * x), jnp.cos(jnp.pi * y)
        u, ux, uy = sx * sy, jnp.pi * cx * sy, jnp.pi * sx * cy
        divergence = -2 * jnp.pi**2 * a1(x, y) * u + 0.005 * ux + 0.02 * y * uy  # ∇·(a1 ∇u)
        vx, vy = wind(x, y)
        return jnp.exp(-t) * (-u - divergence + vx * ux + vy * uy + a3(x, y) * u)

    process = plane.PlaneProcess(
        a1, a3, plane.WindField(wind),
        initial=lambda x, y, lx, ly: jnp.sin(jnp.pi * x) * jnp.sin(jnp.pi * y),
        source=Source(jnp.asarray(1.0)),
    )  # fmt: skip
    return _scenario(process, int(n), num_saves=2)


def _l2_error(grid, nodal, t):
    padded = plane.PiecewiseBilinear(jnp.pad(nodal, 1), grid.lx, grid.ly)
    (px, py), weights, *_ = gauss_rule(grid, 4)
    exact = jnp.exp(-t) * jnp.sin(jnp.pi * px) * jnp.sin(jnp.pi * py)
    return float(jnp.sqrt(jnp.sum(weights * (padded(px, py) - exact) ** 2)))


@pytest.mark.slow
def test_manufactured_solution_converges_at_second_order():
    sizes = np.array([8, 16, 32])
    scenarios = [_manufactured(n) for n in sizes]
    runs = [plane.simulate(s, save_fields=True) for s in scenarios]
    pairs = zip(scenarios, runs, strict=True)
    errors = np.array([_l2_error(s.mesh, r.states[-1], 0.5) for s, r in pairs])
    order = -np.polyfit(np.log(sizes), np.log(errors), 1)[0]
    print(f"L2 errors {errors.tolist()}, measured order {order:.4f}")
    assert 1.8 < order < 2.2, (errors, order)  # Q1 in L2: order 2
    # The source drives the truth only: without it the error is the same run.
    unforced = eqx.tree_at(lambda s: s.process.source.amplitude, scenarios[0], 0.0)
    np.testing.assert_array_equal(plane.simulate(unforced).error_norms, runs[0].error_norms)


@pytest.mark.slow
def test_the_split_steps_scalar_amplification_stays_inside_the_unit_disc():
    # One mode: the exact part's rate -ā k, the explicit remainder +(ā - a) k (0 < a <= ā).
    # ETD1 tends to (ā - a)/ā as k dt grows; ETDRK4-B (the plane's step) must stay in the
    # unit disc for every k dt, a/ā from 0.05 to 1 (docs/plane.md quotes these numbers).
    import diffrax

    z = -np.logspace(-2, 5, 400)
    ratios = np.array([0.05, 0.1, 0.3, 0.5, 0.9, 1.0])[:, None]
    stiff = jnp.asarray(np.broadcast_to(z, (6, 400)))
    remainder = jnp.asarray(-(1 - ratios) * z)
    terms = diffrax.MultiTerm(
        js.DiagonalLinearTerm({"p": stiff}),
        diffrax.ODETerm(lambda t, y, args: {"p": remainder * y["p"]}),
    )
    solution = diffrax.diffeqsolve(
        terms, js.DiagonalExponentialRK(), 0.0, 1.0, 1.0, {"p": jnp.ones_like(stiff)},
        stepsize_controller=diffrax.ConstantStepSize(),
    )  # fmt: skip
    amplification = np.abs(np.asarray(solution.ys["p"][-1]))
    print("largest |R| per a/ā", amplification.max(axis=1), "at k dt = -1e5", amplification[:, -1])
    assert np.all(amplification < 1.0)
