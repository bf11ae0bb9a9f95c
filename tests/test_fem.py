"""P1 Galerkin building blocks: exact matrices, quadrature, fields, orientation, convergence."""

import functools

import hypothesis.extra.numpy as hnp
import jax
import jax.numpy as jnp
import numpy as np
import numpy_reference as ref
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxsense import (
    Mesh,
    Process,
    Tridiagonal,
    assemble_advection,
    assemble_mass,
    assemble_stiffness,
    assemble_system,
    assemble_weighted_mass,
    evaluate,
    interpolate,
)
from jaxsense._fem import at_quadrature, integrate, load_vector, slope_per_element

EXACT = 1e-13  # float64: the entries are sums of a few O(1) products, exact identities
LENGTH = 2.5  # not 1, so that a missing factor of h or l cannot hide


def dense(t: Tridiagonal) -> np.ndarray:
    return np.asarray(t.to_dense())


def close(actual, expected, rtol=EXACT, scale=None):
    """`assert_allclose` with an absolute floor at `rtol` times `scale` (by default the
    largest expected entry)."""
    expected = np.asarray(expected)
    scale = max(np.max(np.abs(expected)), 1e-300) if scale is None else scale
    np.testing.assert_allclose(np.asarray(actual), expected, rtol=rtol, atol=rtol * scale)


# ---------------------------------------------------------------- exact constant matrices


@pytest.mark.parametrize("order", [2, 3, 4, 5])
@pytest.mark.parametrize("n", [2, 3, 7, 80])
def test_constant_matrices_are_the_textbook_tridiagonals(n, order):
    mesh = Mesh(n, LENGTH, order)
    h = LENGTH / n
    m = n - 1
    close(dense(assemble_mass(mesh)), h / 6 * ref.tridiag(m, 1, 4, 1))
    close(dense(assemble_stiffness(mesh)), ref.tridiag(m, -1, 2, -1) / h)
    # NOTES item 1: sub-diagonal -1/2, super-diagonal +1/2 (G_ij = ∫ phi_j' phi_i).
    # Its zero diagonal is a cancellation of terms of size 1/2: exact up to their rounding
    # (on n = 2 the whole 1 x 1 matrix is that diagonal).
    close(dense(assemble_advection(mesh)), 0.5 * ref.tridiag(m, -1, 0, 1), scale=0.5)


def test_one_point_quadrature_is_not_exact_for_the_mass_matrix():
    # Why the order matters: the midpoint rule integrates phi_a phi_b (degree 2) wrongly,
    # h/4 tridiag(1, 2, 1) instead of h/6 tridiag(1, 4, 1). The library rejects order 1
    # (test_problem.py); the one-point rule is evaluated with the NumPy reference.
    n = 10
    h = LENGTH / n
    midpoint = ref.weighted_mass(n, LENGTH, 1, np.ones_like)
    close(midpoint, h / 4 * ref.tridiag(n - 1, 1, 2, 1))
    assert np.max(np.abs(midpoint - h / 6 * ref.tridiag(n - 1, 1, 4, 1))) > 0.1 * h
    # ... while two points already give the exact matrix (see the test above).
    close(ref.weighted_mass(n, LENGTH, 2, np.ones_like), dense(assemble_mass(Mesh(n, LENGTH))))


def test_row_sums_and_skew_symmetry():
    n = 12
    h = LENGTH / n
    mesh = Mesh(n, LENGTH)
    mass = dense(assemble_mass(mesh))
    stiffness = dense(assemble_stiffness(mesh))
    advection = dense(assemble_advection(mesh))
    # Interior rows see the whole partition of unity: ∫ phi_i = h, ∫ phi_i' = 0.
    np.testing.assert_allclose(mass[1:-1].sum(axis=1), h, rtol=EXACT)
    np.testing.assert_allclose(stiffness[1:-1].sum(axis=1), 0.0, atol=EXACT / h)
    np.testing.assert_allclose(advection[1:-1].sum(axis=1), 0.0, atol=EXACT)
    # Rows next to a Dirichlet end lose the boundary hat.
    np.testing.assert_allclose(mass[[0, -1]].sum(axis=1), 5 * h / 6, rtol=EXACT)
    np.testing.assert_allclose(stiffness[[0, -1]].sum(axis=1), 1 / h, rtol=EXACT)
    np.testing.assert_allclose(advection[[0, -1]].sum(axis=1), [0.5, -0.5], rtol=EXACT)
    np.testing.assert_allclose(advection + advection.T, 0.0, atol=EXACT)
    np.testing.assert_allclose(mass, mass.T, atol=EXACT * h)
    np.testing.assert_allclose(stiffness, stiffness.T, atol=EXACT / h)


# ---------------------------------------------------------------- Tridiagonal


@st.composite
def bands(draw):
    n = draw(st.integers(1, 25))
    # XLA on CPU flushes subnormals to zero, so they are not "floats" for this purpose
    floats = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False, allow_subnormal=False)
    lower, diagonal, upper, x = (draw(hnp.arrays(np.float64, n, elements=floats)) for _ in "abcd")
    return lower, diagonal, upper, x


@settings(max_examples=40, deadline=None)
@given(bands())
def test_tridiagonal_dense_and_matvec_agree(data):
    lower, diagonal, upper, x = data
    n = diagonal.size
    t = Tridiagonal(jnp.asarray(lower), jnp.asarray(diagonal), jnp.asarray(upper))
    expected = np.diag(diagonal)
    for i in range(1, n):
        expected[i, i - 1] = lower[i]  # lower[0] and upper[-1] lie outside the matrix
        expected[i - 1, i] = upper[i - 1]
    np.testing.assert_array_equal(dense(t), expected)  # pure placement, no arithmetic
    scale = (np.abs(lower) + np.abs(diagonal) + np.abs(upper)).max() * max(np.abs(x).max(), 1)
    # float64 sums of three products in different orders: a few ulps of the row scale
    np.testing.assert_allclose(t.matvec(jnp.asarray(x)), expected @ x, rtol=0, atol=1e-13 * scale)


# ---------------------------------------------------------------- weighted mass, load vector


def test_weighted_mass_with_unit_coefficient_is_the_mass_matrix():
    mesh = Mesh(9, LENGTH, 3)
    ones = jnp.ones((9, 3))
    close(dense(assemble_weighted_mass(mesh, ones)), dense(assemble_mass(mesh)))


@pytest.mark.parametrize("order", [2, 3, 7])
def test_weighted_mass_matches_independent_dense_quadrature(order):
    n = 17

    def kappa(x):
        return 1.0 + x**2 * np.sin(3.0 * x)

    mesh = Mesh(n, LENGTH, order)
    points, _ = mesh.quadrature()
    actual = dense(assemble_weighted_mass(mesh, kappa(np.asarray(points))))
    close(actual, ref.weighted_mass(n, LENGTH, order, kappa))


@pytest.mark.parametrize("order", [2, 3])
def test_load_vector_of_one_is_h_and_matches_quadrature(order):
    n = 11
    mesh = Mesh(n, LENGTH, order)
    points, _ = mesh.quadrature()
    np.testing.assert_allclose(load_vector(mesh, jnp.ones_like(points)), LENGTH / n, rtol=EXACT)
    close(load_vector(mesh, jnp.cos(points)), ref.load(n, LENGTH, order, np.cos))


@pytest.mark.parametrize("order", [2, 5])
def test_load_vector_is_adjoint_to_at_quadrature(order):
    # v . b(u v-products) = u^T M v holds for every rule, since M is built with the same rule.
    n = 13
    mesh = Mesh(n, LENGTH, order)
    rng = np.random.default_rng(0)
    u, v = (jnp.asarray(rng.standard_normal(n - 1)) for _ in range(2))
    lhs = v @ load_vector(mesh, at_quadrature(mesh, u))
    mass = dense(assemble_mass(mesh))
    np.testing.assert_allclose(lhs, np.asarray(u) @ mass @ np.asarray(v), rtol=1e-12)
    # And the field at the Gauss points is sum_i u_i phi_i(x_q) with the paper's hats.
    points, _ = mesh.quadrature()
    x = np.asarray(points).ravel()
    close(np.asarray(at_quadrature(mesh, u)).ravel(), ref.hats(n, LENGTH, x).T @ np.asarray(u))


def test_integrate_is_exact_up_to_degree_2q_minus_1():
    mesh = Mesh(5, LENGTH, 3)
    points, _ = mesh.quadrature()
    for k in range(6):
        exact = LENGTH ** (k + 1) / (k + 1)
        np.testing.assert_allclose(integrate(mesh, points**k), exact, rtol=EXACT)
    assert abs(integrate(mesh, points**6) - LENGTH**7 / 7) > 1e-8  # degree 6 > 2q - 1


# ---------------------------------------------------------------- fields


def field(x):
    return jnp.sin(np.pi * x / LENGTH) * (1 + x)


def test_interpolate_and_evaluate_at_nodes():
    n = 20
    mesh = Mesh(n, LENGTH)
    nodes = np.arange(1, n) * LENGTH / n
    coefficients = interpolate(mesh, field)
    close(coefficients, field(nodes))
    close(evaluate(mesh, coefficients, nodes), coefficients)
    np.testing.assert_array_equal(evaluate(mesh, coefficients, jnp.array([0.0, LENGTH])), 0.0)


def test_evaluate_is_linear_between_nodes_and_matches_the_hats():
    n = 20
    h = LENGTH / n
    mesh = Mesh(n, LENGTH)
    rng = np.random.default_rng(1)
    coefficients = jnp.asarray(rng.standard_normal(n - 1))
    full = np.concatenate([[0.0], np.asarray(coefficients), [0.0]])
    theta = rng.uniform(0, 1, 50)
    element = rng.integers(0, n, 50)
    x = (element + theta) * h
    expected = (1 - theta) * full[element] + theta * full[element + 1]
    close(evaluate(mesh, coefficients, x), expected)
    close(evaluate(mesh, coefficients, x), ref.hats(n, LENGTH, x).T @ np.asarray(coefficients))


def test_slope_per_element():
    n = 8
    h = LENGTH / n
    mesh = Mesh(n, LENGTH)
    coefficients = jnp.arange(1.0, n)
    full = np.concatenate([[0.0], np.arange(1.0, n), [0.0]])
    close(slope_per_element(mesh, coefficients), np.diff(full) / h)


# ---------------------------------------------------------------- orientation of advection


def centre_of_mass(mesh, coefficients):
    points, _ = mesh.quadrature()
    first_moment = load_vector(mesh, points) @ coefficients  # ∫ xi x, exact for P1 x
    return float(first_moment / (mesh.h * jnp.sum(coefficients)))  # ∫ x = h sum X


@pytest.mark.parametrize("advection, start", [(0.15, 0.3), (-0.15, 0.7)])
def test_advection_transports_towards_l_when_a2_positive(advection, start):
    # NOTES item 1. Small diffusion (element Péclet 0.375) so the bump keeps its shape and
    # its tails stay clear of the Dirichlet ends; then the centre moves at speed a2.
    n, t = 200, 2.0
    mesh = Mesh(n)
    process = Process(diffusion=1e-3, advection=advection, decay=3e-3)
    generator = np.linalg.solve(
        dense(assemble_mass(mesh)), np.asarray(assemble_system(mesh, process))
    )
    x0 = interpolate(mesh, lambda xi: jnp.exp(-(((xi - start) / 0.05) ** 2)))
    xt = scipy.linalg.expm(t * generator) @ np.asarray(x0)
    c0 = centre_of_mass(mesh, x0)
    ct = centre_of_mass(mesh, jnp.asarray(xt))
    assert c0 == pytest.approx(start, abs=1e-6)  # symmetric bump, negligible tails
    # 3%: diffusion and decay do not move the centre; what is left is the numerical
    # dispersion of P1 Galerkin and the exp(-36) boundary tails.
    assert (ct - c0) / t == pytest.approx(advection, rel=0.03)


# ---------------------------------------------------------------- eigenvalues, O(h^2)


def galerkin_eigenvalues(n, process, count=4):
    mesh = Mesh(int(n))
    values = scipy.linalg.eigvals(
        np.asarray(assemble_system(mesh, process)), dense(assemble_mass(mesh))
    )
    return values[np.argsort(-values.real)][:count]


def analytic_eigenvalues(process, count=4):
    k = np.arange(1, count + 1)
    a1, a2, a3 = process.diffusion, process.advection, process.decay
    return -(a1 * (k * np.pi) ** 2 + a2**2 / (4 * a1) + a3)


@functools.cache
def eigen_errors():
    process = Process()
    ns = np.array([40, 80, 160, 320])
    errors = np.array(
        [np.abs(galerkin_eigenvalues(n, process) - analytic_eigenvalues(process)) for n in ns]
    )
    return 1.0 / ns, errors


def slope(h, errors):
    return np.polyfit(np.log(h), np.log(errors), 1)[0]


def test_galerkin_eigenvalues_are_real_at_the_paper_values():
    # Element Péclet number < 1: the tridiagonal pencil has sub*super > 0, real spectrum.
    values = galerkin_eigenvalues(80, Process(), count=79)
    np.testing.assert_allclose(values.imag, 0.0, atol=1e-10)


@pytest.mark.parametrize("k", [1, 3, 4])
def test_galerkin_eigenvalues_converge_at_second_order(k):
    h, errors = eigen_errors()
    assert 1.8 <= slope(h, errors[:, k - 1]) <= 2.2


def test_galerkin_eigenvalues_worst_of_first_four_converge_at_second_order():
    h, errors = eigen_errors()
    assert 1.8 <= slope(h, errors.max(axis=1)) <= 2.2


def test_second_eigenvalue_error_constant_nearly_cancels():
    # Measured, then derived from the Toeplitz dispersion relation of the pencil: the
    # O(h^2) error of mode k is -(a1/12) (K^2 - 6 K P + P^2) h^2 with K = (k pi)^2,
    # P = a2^2 / (4 a1^2). At the paper's values P = 225 and K(2) = 39.5 sits near the root
    # K = (3 - 2 sqrt 2) P = 38.6, so mode 2's h^2 term is 34 times smaller than mode 1's
    # and no clean rate shows on these meshes. Check both the formula and the near-miss.
    process = Process()
    a1, a2 = process.diffusion, process.advection
    big_p = a2**2 / (4 * a1**2)
    h, errors = eigen_errors()
    signed = galerkin_eigenvalues(320, process) - analytic_eigenvalues(process)
    for k in (1, 3, 4):
        big_k = (k * np.pi) ** 2
        predicted = -(a1 / 12) * (big_k**2 - 6 * big_k * big_p + big_p**2) * h[-1] ** 2
        # the next term is O(h^4): 2 % at n = 320 is ample
        assert signed[k - 1] == pytest.approx(predicted, rel=0.02)
    assert np.all(errors[:, 1] < errors[:, 0] / 5)
    assert not 1.8 <= slope(h, errors[:, 1]) <= 2.2


def test_galerkin_eigenvalues_solve_the_discrete_dispersion_relation():
    # For the Toeplitz pencil tridiag(sub, diag, sup) - lambda h/6 tridiag(1, 4, 1) the
    # eigenvalues solve (diag - 4 mu) + 2 cos(k pi / n) sqrt((sub - mu)(sup - mu)) = 0,
    # mu = lambda h / 6: a quadratic in mu after squaring. An exact check of the assembly.
    n = 80
    h = 1.0 / n
    process = Process()
    a1, a2, a3 = process.diffusion, process.advection, process.decay
    sub, sup = a1 / h + a2 / 2 - a3 * h / 6, a1 / h - a2 / 2 - a3 * h / 6
    diag = -2 * a1 / h - 4 * a3 * h / 6
    expected = []
    for k in range(1, 5):
        c2 = 4 * np.cos(k * np.pi / n) ** 2
        # (diag - 4 mu)^2 = c2 (sub - mu)(sup - mu)
        roots = np.roots([16 - c2, -8 * diag + c2 * (sub + sup), diag**2 - c2 * sub * sup])
        ok = [r for r in roots.real if (diag - 4 * r) * np.cos(k * np.pi / n) <= 0]
        expected.append(max(ok) * 6 / h)
    # eigenvalues of a well-conditioned 79x79 pencil: ~1e-12 relative
    np.testing.assert_allclose(galerkin_eigenvalues(n, process).real, expected, rtol=1e-10)


# ---------------------------------------------------------------- jit and grad


@pytest.mark.parametrize("assemble", [assemble_mass, assemble_stiffness, assemble_advection])
def test_assembly_under_jit_equals_eager(assemble):
    mesh = Mesh(30, LENGTH, 3)
    eager, jitted = assemble(mesh), jax.jit(assemble)(mesh)
    for a, b in zip(jax.tree.leaves(eager), jax.tree.leaves(jitted), strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-15, atol=1e-15 * np.abs(a).max())  # ulp


def test_weighted_mass_and_system_under_jit_equal_eager():
    mesh = Mesh(30, LENGTH, 3)
    points, _ = mesh.quadrature()
    coefficient = 1 + points**2
    eager = assemble_weighted_mass(mesh, coefficient)
    jitted = jax.jit(assemble_weighted_mass, static_argnums=0)(mesh, coefficient)
    for a, b in zip(jax.tree.leaves(eager), jax.tree.leaves(jitted), strict=True):
        close(b, a, rtol=1e-15)  # fused vs unfused float64: a few ulps at most
    process = Process()
    close(jax.jit(assemble_system)(mesh, process), assemble_system(mesh, process), rtol=1e-15)


def test_grad_of_system_matches_central_differences():
    # A nonlinear scalar of A (one implicit-Euler step), differentiated w.r.t. a1, a2, a3.
    mesh = Mesh(40)
    mass = assemble_mass(mesh).to_dense()
    rng = np.random.default_rng(2)
    u, v = (jnp.asarray(rng.standard_normal(39)) for _ in range(2))

    def scalar(coefficients):
        a1, a2, a3 = coefficients
        process = Process(diffusion=a1, advection=a2, decay=a3)
        return u @ jnp.linalg.solve(mass - 0.5 * assemble_system(mesh, process), v)

    p0 = jnp.array([5e-3, 0.15, 3e-3])
    grad = jax.grad(scalar)(p0)
    fd = []
    for i in range(3):
        step = 1e-4 * p0[i]
        e = jnp.zeros(3).at[i].set(step)
        fd.append((scalar(p0 + e) - scalar(p0 - e)) / (2 * step))
    # central differences, relative step 1e-4: truncation ~1e-8, rounding ~1e-12/1e-7
    np.testing.assert_allclose(grad, fd, rtol=1e-6)
    assert np.all(np.abs(grad) > 1e-3)  # a zero gradient would pass trivially otherwise
