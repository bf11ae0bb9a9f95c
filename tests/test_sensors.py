"""Shaping functions c and d, the observer matrix Q(s) and the noise input vectors."""

import jax
import jax.numpy as jnp
import numpy as np
import numpy_reference as ref
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import jaxsense._sensors as js_sensors
from jaxsense import (
    LyapunovGuidance,
    Mesh,
    QuarticNoiseProfile,
    SmoothedBox,
    apply_observer_gain,
    assemble_observer_gain,
    noise_input_vectors,
    output_error,
)

# 1 - 3 z^2 + 2 z^3 near z = 1 cancels to a few ulps of 1, so "exactly 0" means |c| <= 1e-15
ROUNDING = 1e-15
EXACT = 1e-13  # float64 identities between sums of a few O(1) terms

centres = st.floats(0.2, 0.8)
half_widths = st.floats(0.01, 0.2)
offsets = st.floats(-1.5, 1.5)  # (xi - s) / dxi
FEW = settings(max_examples=60, deadline=None)


def value(shape, xi, s):
    return float(shape(jnp.asarray(xi), jnp.asarray(s)))


def near_a_kink(u, kinks, margin):
    return any(abs(abs(u) - k) < margin for k in kinks)


# ---------------------------------------------------------------- SmoothedBox


@FEW
@given(centres, half_widths, offsets)
def test_smoothed_box_range_flat_top_and_support(s, dxi, u):
    shape = SmoothedBox(dxi)
    c = value(shape, s + u * dxi, s)
    assert -ROUNDING <= c <= 1.0 + ROUNDING
    if abs(u) <= 0.6 - 1e-9:
        assert c == 1.0  # the flat top is exact: z is clipped to 0
    if abs(u) >= 1.0 + 1e-9:
        assert c == 0.0  # beyond the support z is clipped to 1: 1 - 3 + 2 = 0 exactly
    if 0.6 + 1e-6 < abs(u) < 1.0 - 1e-6:
        assert 0.0 < c < 1.0  # the ramps are strictly between


@FEW
@given(centres, half_widths, offsets)
def test_smoothed_box_is_symmetric_and_is_the_papers_formula(s, dxi, u):
    shape = SmoothedBox(dxi)
    xi = s + u * dxi
    # slope <= 1.5 / (0.4 dxi) = 375 at dxi = 0.01 times ~1e-16 rounding of xi - s
    tol = 1e-12
    assert value(shape, xi, s) == pytest.approx(value(shape, 2 * s - xi, s), abs=tol)
    assert value(shape, xi, s) == pytest.approx(float(ref.paper_box(xi, s, dxi)), abs=tol)


@FEW
@given(centres, half_widths, st.sampled_from([-1.0, -0.6, 0.6, 1.0]))
def test_smoothed_box_is_c1_at_the_breakpoints(s, dxi, kink):
    shape = SmoothedBox(dxi)
    b = s + kink * dxi
    delta = 1e-4 * dxi
    left = (value(shape, b, s) - value(shape, b - delta, s)) / delta
    right = (value(shape, b + delta, s) - value(shape, b, s)) / delta
    # For a C¹ function the one-sided slopes differ by at most max|c''| delta, with
    # max|c''| = 6 / (0.4 dxi)^2. (A linear ramp would jump by 2.5 / dxi here.)
    c2 = 6.0 / (0.4 * dxi) ** 2
    assert abs(left - right) <= c2 * delta + 1e-8 / dxi  # + FD rounding 1e-16 / delta
    # Autodiff agrees: the slope is 0 on both sides of every breakpoint.
    slope = jax.grad(lambda x: shape(x, s))
    eps = 1e-9 * dxi
    for x in (b - eps, b + eps):
        assert abs(float(slope(jnp.asarray(x)))) <= c2 * eps * 1.01


def test_smoothed_box_slope_is_not_zero_mid_ramp():
    # Guards the C¹ test above: it must be checking a function that really ramps.
    shape = SmoothedBox(0.1)
    slope = float(jax.grad(lambda x: shape(x, 0.5))(jnp.asarray(0.5 + 0.08)))
    assert slope == pytest.approx(
        -1.5 / 0.04, rel=1e-12
    )  # c'(z = 1/2) = -3/2, dz/dxi = 1/(0.4 dxi)


# ---------------------------------------------------------------- QuarticNoiseProfile

# No subnormal sigma_min: XLA on CPU flushes subnormals to zero (found by hypothesis:
# sigma_min = 1.1e-308 came back as 0.0), which says nothing about the shaping function.
sigmas = st.tuples(st.floats(0.0, 1.0, allow_subnormal=False), st.floats(0.01, 2.0)).map(
    lambda t: (t[0], t[0] + t[1])
)


@FEW
@given(centres, half_widths, sigmas)
def test_noise_profile_extremes_and_monotonicity(s, dxi, sig):
    lo, hi = sig
    d = QuarticNoiseProfile(dxi, lo, hi)
    assert value(d, s, s) == pytest.approx(lo, abs=ROUNDING)
    for u in (-1.5, -1.0, 1.0, 1.2):
        assert value(d, s + u * dxi, s) == pytest.approx(hi, rel=1e-12)
    r = np.linspace(0.0, 1.0, 101)
    inside = np.asarray(d(jnp.asarray(s + r * dxi), s))
    assert np.all(np.diff(inside) > 0)  # 4 r (1 - r^2) (hi - lo) > 0 on (0, 1)
    np.testing.assert_allclose(inside, ref.noise_profile(s + r * dxi, s, dxi, lo, hi), rtol=1e-12)


@FEW
@given(centres, half_widths, sigmas, st.sampled_from([-1.0, 1.0]))
def test_noise_profile_is_c1_at_the_support_edge(s, dxi, sig, side):
    lo, hi = sig
    d = QuarticNoiseProfile(dxi, lo, hi)
    b = s + side * dxi
    delta = 1e-4 * dxi
    left = (value(d, b, s) - value(d, b - delta, s)) / delta
    right = (value(d, b + delta, s) - value(d, b, s)) / delta
    second = 8.0 * (hi - lo) / dxi**2  # |d''| <= 8 (hi - lo) / dxi^2 near |Xi| = 1
    assert abs(left - right) <= second * delta + 1e-9 / dxi


# ---------------------------------------------------------------- ∂c/∂s


def test_autodiff_dc_ds_matches_central_differences_and_the_hand_derivative():
    dxi = 0.1
    shape = SmoothedBox(dxi)
    rng = np.random.default_rng(3)
    s = 0.47
    u = rng.uniform(-1.3, 1.3, 400)
    u = u[[not near_a_kink(v, (0.0, 0.6, 1.0), 1e-3) for v in u]]
    xi = jnp.asarray(s + u * dxi)
    ad = jax.vmap(jax.grad(lambda c, x: shape(x, c)), in_axes=(None, 0))(jnp.asarray(s), xi)
    step = 1e-6
    fd = (shape(xi, s + step) - shape(xi, s - step)) / (2 * step)
    # central FD on a cubic: truncation |c'''| step^2 / 6 ~ 3e-8, rounding 1e-16 / step
    np.testing.assert_allclose(ad, fd, atol=1e-7)
    np.testing.assert_allclose(ad, ref.paper_box_ds(np.asarray(xi), s, dxi), atol=1e-10)
    assert np.max(np.abs(ad)) > 30  # the ramps were sampled (max slope 37.5)


# ---------------------------------------------------------------- Q(s)


@pytest.mark.parametrize(
    "positions, n, order",
    [([0.5], 80, 2), ([0.4567], 80, 2), ([0.3, 0.37], 80, 3), ([0.2, 0.55, 0.81], 50, 4)],
)
def test_observer_gain_matches_independent_quadrature(positions, n, order):
    mesh = Mesh(n, quadrature_order=order, sensor_rule="gauss")
    shape = SmoothedBox(0.1)
    q = np.asarray(assemble_observer_gain(mesh, shape, jnp.asarray(positions)).to_dense())
    expected = ref.observer_gain(n, 1.0, order, positions, 0.1)
    np.testing.assert_allclose(q, expected, rtol=EXACT, atol=EXACT * np.abs(expected).max())
    singles = sum(
        np.asarray(assemble_observer_gain(mesh, shape, jnp.asarray([p])).to_dense())
        for p in positions
    )
    np.testing.assert_allclose(q, singles, rtol=EXACT, atol=EXACT * np.abs(q).max())
    np.testing.assert_allclose(q, q.T, atol=EXACT * np.abs(q).max())
    eigenvalues = np.linalg.eigvalsh(q)
    assert eigenvalues.min() >= -EXACT * eigenvalues.max()  # PSD (exactly singular away)
    assert eigenvalues.max() > 0.001  # and not trivially zero
    rng = np.random.default_rng(4)
    e = rng.standard_normal(n - 1)
    applied = apply_observer_gain(mesh, shape, jnp.asarray(positions), jnp.asarray(e))
    np.testing.assert_allclose(applied, q @ e, rtol=1e-12, atol=1e-14)


def observer_gain_error(n, s, order):
    mesh = Mesh(n, quadrature_order=order, sensor_rule="gauss")
    q = np.asarray(assemble_observer_gain(mesh, SmoothedBox(0.1), jnp.asarray([s])).to_dense())
    exact = ref.observer_gain_exact(n, 1.0, [s], 0.1)
    return np.abs(q - exact).max() / np.abs(exact).max()


def test_observer_gain_is_exact_from_five_points_when_breakpoints_are_nodes():
    # n = 100, s = 0.5: the breakpoints 0.4, 0.44, 0.56, 0.6 are nodes, so c^2 phi_i phi_j
    # is a degree-8 polynomial on each element and 5 Gauss points (degree 9) are exact.
    assert observer_gain_error(100, 0.5, 2) > 1e-3  # the paper's rule is not
    assert observer_gain_error(100, 0.5, 3) > 1e-6
    for order in (5, 8, 20):
        assert observer_gain_error(100, 0.5, order) < 1e-13


def test_observer_gain_converges_algebraically_when_breakpoints_cut_elements():
    # With a breakpoint inside an element c^2 has a jump in its second derivative there,
    # so the composite Gauss error falls only like q^-3 (measured: 4e-3 relative at the
    # paper's q = 2, 2e-6 at q = 20, 3e-7 at q = 40, at n = 80, s = 0.4567).
    orders = np.array([5, 10, 20, 40])
    errors = np.array([observer_gain_error(80, 0.4567, int(q)) for q in orders])
    assert np.all(np.diff(errors) < 0)
    rate = np.polyfit(np.log(orders), np.log(errors), 1)[0]
    assert -3.5 <= rate <= -2.5
    assert observer_gain_error(80, 0.4567, 2) > 1e-3
    # 20 vs 40 points agree to ~2e-6 relative, not to rounding.
    shape, s = SmoothedBox(0.1), jnp.asarray([0.4567])
    q20, q40 = (
        np.asarray(
            assemble_observer_gain(
                Mesh(80, quadrature_order=q, sensor_rule="gauss"), shape, s
            ).to_dense()
        )
        for q in (20, 40)
    )
    assert np.abs(q20 - q40).max() / np.abs(q40).max() < 5e-6


def test_observer_gain_derivative_matches_central_differences():
    mesh = Mesh(40, quadrature_order=3)
    shape = SmoothedBox(0.1)

    def dense_q(positions):
        return assemble_observer_gain(mesh, shape, positions).to_dense()

    p0 = jnp.array([0.3123, 0.6371])
    jac = np.asarray(jax.jacfwd(dense_q)(p0))  # (n, n, m)
    step = 1e-6
    for k in range(2):
        e = jnp.zeros(2).at[k].set(step)
        fd = (dense_q(p0 + e) - dense_q(p0 - e)) / (2 * step)
        # With the exact rule Q is smooth in s: truncation ~1e-12, rounding 1e-17 / 1e-6
        np.testing.assert_allclose(jac[..., k], fd, atol=1e-8)
        assert np.abs(jac[..., k]).max() > 0.1
    # sensor k only moves the rows and columns of the hats under its own support
    # (sensor 0 covers nodes 9..16, sensor 1 nodes 22..29, of h = 1/40)
    assert np.abs(jac[20:, :, 0]).max() == 0.0
    assert np.abs(jac[:19, :, 1]).max() == 0.0


class _MovingRuleBox(SmoothedBox):
    # The same shape, not declared continuous: its sensor integrals are differentiated
    # through the moving quadrature points (the general path).
    continuous = False


class _MovingRuleNoise(QuarticNoiseProfile):
    continuous = False


def test_fixed_point_derivatives_equal_moving_rule_derivatives():
    # For continuous shapes the first derivative is taken at fixed points and written on
    # the moving rule (`on_support`): first and second derivatives in the positions and
    # the half-width must equal those through the moving rule. The second derivative of
    # the Case 2 rate (c dc/ds jumps in xi) is the case a fixed-point rule would miss.
    mesh = Mesh(40)
    error = jnp.sin(3.0 * jnp.arange(1, 40) / 40.0) + 0.2
    weight = lambda xi: 1.0 + xi  # noqa: E731

    def terms(box, noise):
        def of(positions, half_width):
            shape = box(half_width)
            return (
                apply_observer_gain(mesh, shape, positions, error),
                js_sensors.seen_error_energy_rate(mesh, shape, positions, error, weight),
                noise_input_vectors(mesh, shape, noise(half_width, 0.2, 1.5), positions),
            )

        return of

    args = (jnp.array([0.3123, 0.6371]), jnp.asarray(0.1))
    fast, moving = terms(SmoothedBox, QuarticNoiseProfile), terms(_MovingRuleBox, _MovingRuleNoise)
    for order in (jax.jacfwd, jax.jacrev):
        pair = [jax.jit(order(f, (0, 1)))(*args) for f in (fast, moving)]
        for a, b in zip(*pair, strict=True):
            for x, y in zip(a, b, strict=True):
                np.testing.assert_allclose(x, y, rtol=1e-10, atol=1e-10)
    hessians = [jax.jit(jax.jacfwd(jax.jacrev(f, (0, 1)), (0, 1)))(*args) for f in (fast, moving)]
    for x, y in zip(jax.tree.leaves(hessians[0]), jax.tree.leaves(hessians[1]), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-8 * max(1.0, np.abs(y).max()))
    # the rate's second derivative is the one with jump terms: large and nonzero
    assert np.abs(hessians[0][1][0][0]).max() > 1.0


# ---------------------------------------------------------------- noise input, output error


def test_noise_input_vectors_match_independent_quadrature():
    n, order, dxi = 60, 3, 0.1
    mesh = Mesh(n, quadrature_order=order, sensor_rule="gauss")
    shape, noise = SmoothedBox(dxi), QuarticNoiseProfile(dxi, 0.2, 1.5)
    positions = [0.33, 0.5, 0.71]
    rows = np.asarray(noise_input_vectors(mesh, shape, noise, jnp.asarray(positions)))
    assert rows.shape == (3, n - 1)
    for k, s in enumerate(positions):
        expected = ref.load(
            n,
            1.0,
            order,
            lambda x, s=s: ref.paper_box(x, s, dxi) * ref.noise_profile(x, s, dxi, 0.2, 1.5),
        )
        np.testing.assert_allclose(rows[k], expected, rtol=EXACT, atol=EXACT * expected.max())


# ---------------------------------------------------------------- the exact support rule


def piecewise_exact(n, positions, dxi, integrand):
    """`∫ integrand(x, s_k)` against every hat, element by element, cut at every
    breakpoint of `c` and `d`, 6 Gauss points per piece (independent of the library)."""
    h = 1.0 / n
    rows = []
    for s in positions:
        cuts = [s + f * dxi for f in (-1.0, -0.6, 0.6, 1.0)]
        edges = np.unique(np.concatenate([np.arange(n + 1) * h, cuts]))
        edges = edges[(edges >= s - dxi) & (edges <= s + dxi)]
        tau, w = np.polynomial.legendre.leggauss(6)
        a, b = edges[:-1, None], edges[1:, None]
        x = (0.5 * (a + b) + 0.5 * (b - a) * tau[None, :]).ravel()
        weights = (0.5 * (b - a) * w[None, :]).ravel()
        rows.append(ref.hats(n, 1.0, x) @ (weights * integrand(x, s)))
    return np.stack(rows)


@pytest.mark.parametrize(
    "positions",
    [
        [0.2, 0.55, 0.8123],
        pytest.param([0.5], marks=pytest.mark.slow),
        pytest.param([0.4567], marks=pytest.mark.slow),
        pytest.param([0.1, 0.9], marks=pytest.mark.slow),
    ],
)
def test_exact_rule_observer_gain_matches_independent_exact_integration(positions):
    mesh = Mesh(80)  # sensor_rule="exact", the default
    assert mesh.sensor_rule == "exact"
    q = np.asarray(
        assemble_observer_gain(mesh, SmoothedBox(0.1), jnp.asarray(positions)).to_dense()
    )
    expected = ref.observer_gain_exact(80, 1.0, positions, 0.1)
    # both exact (degree-8 pieces, 5 and 6 Gauss points): rounding only
    np.testing.assert_allclose(q, expected, rtol=0, atol=1e-15 * np.abs(expected).max() * 80)
    e = np.random.default_rng(0).standard_normal(79)
    applied = apply_observer_gain(mesh, SmoothedBox(0.1), jnp.asarray(positions), jnp.asarray(e))
    np.testing.assert_allclose(applied, expected @ e, rtol=1e-12, atol=1e-15)


def test_exact_rule_noise_inputs_and_case2_integrand_match_independent_integration():
    n, dxi, positions = 80, 0.1, [0.33, 0.4567, 0.71]
    mesh = Mesh(n)
    shape, noise = SmoothedBox(dxi), QuarticNoiseProfile(dxi, 0.2, 1.5)
    rows = np.asarray(noise_input_vectors(mesh, shape, noise, jnp.asarray(positions)))
    expected = piecewise_exact(
        n,
        positions,
        dxi,
        lambda x, s: ref.paper_box(x, s, dxi) * ref.noise_profile(x, s, dxi, 0.2, 1.5),
    )
    np.testing.assert_allclose(rows, expected, rtol=0, atol=1e-14 * np.abs(expected).max())
    # Case 2 (3.16) with gamma = 1: -2 ∫ c ∂c/∂s e^2, e piecewise linear.
    e = np.sin(np.arange(1, n) * 0.3)
    full = np.concatenate([[0.0], e, [0.0]])
    grid = np.linspace(0.0, 1.0, n + 1)
    seen = piecewise_exact(
        n,
        positions,
        dxi,
        lambda x, s: (
            ref.paper_box(x, s, dxi) * ref.paper_box_ds(x, s, dxi) * np.interp(x, grid, full) ** 2
        ),
    ).sum(axis=1)  # the hats sum to 1 inside the domain
    velocity = LyapunovGuidance(1.0).velocity(mesh, shape, jnp.asarray(positions), jnp.asarray(e))
    np.testing.assert_allclose(velocity, -2.0 * seen, rtol=1e-12)


def test_exact_rule_is_smooth_in_the_position_and_the_gauss_rule_is_not():
    # Second differences of the Case 2 velocity along s, at spacing 1e-5: O(step^2 v'')
    # for a smooth function (~1e-7 here), O(step) jumps of v' for a kinked one.
    e = jnp.sin(jnp.arange(1, 80) * 0.3)
    centres = jnp.linspace(0.3, 0.32, 2001)
    law = LyapunovGuidance(1.0)

    def second_differences(rule):
        mesh = Mesh(80, sensor_rule=rule)
        v = jax.vmap(lambda s: law.velocity(mesh, SmoothedBox(0.1), s[None], e)[0])(centres)
        return np.abs(np.diff(np.asarray(v), 2)).max()

    assert second_differences("exact") < 1e-6
    assert second_differences("gauss") > 1e-5


def test_exact_rule_visits_only_the_support_window():
    from jaxsense._sensors import support_window

    assert support_window(Mesh(80), SmoothedBox(0.1)) == 17  # ceil(0.2 / 0.0125) + 1
    assert support_window(Mesh(8000), SmoothedBox(0.1)) == 1601
    assert support_window(Mesh(80), SmoothedBox(0.1, support_bound=0.6)) == 80
    with pytest.raises(ValueError, match="exceeds support_bound"):
        SmoothedBox(0.2, support_bound=0.1)
    with pytest.raises(ValueError, match="support_bound=-1"):
        QuarticNoiseProfile(0.1, support_bound=-1.0)


def test_large_windows_gather_and_scatter_exactly_as_the_small_ones_multiply(monkeypatch):
    # Above _ONE_HOT_WINDOW elements a window maps pieces to elements by gather and
    # scatter-add (O(W)) instead of one-hot products (O(W^2)): the same sums, checked
    # against the independent exact integration and against the one-hot path, values and
    # derivatives in the positions.
    from jaxsense._sensors import support_window

    n, positions = 400, jnp.asarray([0.3312, 0.6])
    mesh, shape, noise = Mesh(n), SmoothedBox(0.1), QuarticNoiseProfile(0.1, 0.2, 1.5)
    assert support_window(mesh, shape) > js_sensors._ONE_HOT_WINDOW
    e = jnp.sin(jnp.arange(1, n) * 0.05)

    def terms():
        velocity = jax.jacfwd(lambda s: LyapunovGuidance(1.0).velocity(mesh, shape, s, e))
        return (
            assemble_observer_gain(mesh, shape, positions).to_dense(),
            apply_observer_gain(mesh, shape, positions, e),
            noise_input_vectors(mesh, shape, noise, positions),
            LyapunovGuidance(1.0).velocity(mesh, shape, positions, e),
            velocity(positions),
        )

    gathered = terms()
    expected = ref.observer_gain_exact(n, 1.0, np.asarray(positions), 0.1)
    np.testing.assert_allclose(
        gathered[0], expected, rtol=0, atol=1e-15 * np.abs(expected).max() * n
    )
    monkeypatch.setattr(js_sensors, "_ONE_HOT_WINDOW", 10**9)
    for got, one_hot in zip(gathered, terms(), strict=True):
        np.testing.assert_allclose(got, one_hot, rtol=1e-13, atol=1e-16)


def test_output_error_is_c_e_plus_d_v():
    shape, noise = SmoothedBox(0.1), QuarticNoiseProfile(0.1, 0.1, 1.0)
    xi = jnp.linspace(0.3, 0.7, 41)
    e = jnp.cos(xi)
    eps = output_error(shape, noise, 0.5, xi, e, 0.3)
    expected = ref.paper_box(np.asarray(xi), 0.5, 0.1) * np.cos(np.asarray(xi)) + 0.3 * (
        ref.noise_profile(np.asarray(xi), 0.5, 0.1, 0.1, 1.0)
    )
    np.testing.assert_allclose(eps, expected, rtol=1e-12)
    np.testing.assert_allclose(
        output_error(shape, None, 0.5, xi, e),
        expected - 0.3 * (ref.noise_profile(np.asarray(xi), 0.5, 0.1, 0.1, 1.0)),
        rtol=1e-12,
        atol=1e-15,
    )


# ---------------------------------------------------------------- jit and vmap


def test_observer_gain_under_vmap_and_jit_equals_a_loop():
    mesh = Mesh(40)
    shape = SmoothedBox(0.1)
    batch = jnp.array([[0.2, 0.5], [0.31, 0.72], [0.45, 0.46], [0.8, 0.15]])

    def bands(p):
        q = assemble_observer_gain(mesh, shape, p)
        return jnp.stack([q.lower, q.diagonal, q.upper])

    looped = np.stack([np.asarray(bands(p)) for p in batch])
    # same float64 operations, batched: equal to a few ulps
    np.testing.assert_allclose(jax.vmap(bands)(batch), looped, rtol=1e-14, atol=1e-17)
    np.testing.assert_allclose(jax.jit(jax.vmap(bands))(batch), looped, rtol=1e-14, atol=1e-17)
    noise = QuarticNoiseProfile(0.1)
    rows = jax.vmap(lambda p: noise_input_vectors(mesh, shape, noise, p))(batch)
    looped_rows = np.stack([np.asarray(noise_input_vectors(mesh, shape, noise, p)) for p in batch])
    np.testing.assert_allclose(rows, looped_rows, rtol=1e-14, atol=1e-17)


def test_shapes_accept_traced_half_width():
    # half_width is a leaf: differentiable, and the checks are skipped for tracers.
    def total(dxi):
        return jnp.sum(SmoothedBox(dxi)(jnp.array([0.43, 0.565, 0.58]), 0.5))  # on the ramps

    grad = jax.grad(total)(jnp.asarray(0.1))
    step = 1e-6
    fd = (total(0.1 + step) - total(0.1 - step)) / (2 * step)
    assert abs(float(grad)) > 1.0
    assert float(grad) == pytest.approx(float(fd), rel=1e-6)  # FD truncation ~1e-9
