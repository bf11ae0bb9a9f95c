"""Problem pytrees: the paper's defaults and every validation message."""

import numpy as np
import pytest

from jaxsense import (
    LyapunovGuidance,
    Mesh,
    Process,
    QuarticNoiseProfile,
    Scenario,
    Sensors,
    SmoothedBox,
    SolverSettings,
)

NAN, INF = float("nan"), float("inf")


def test_defaults_are_the_papers_section_4_values():
    process = Process()
    assert (float(process.diffusion), float(process.advection), float(process.decay)) == (
        5e-3,
        0.15,
        3e-3,
    )
    scenario = Scenario(Sensors([0.5]))
    assert scenario.mesh.n_elements == 80 and scenario.mesh.length == 1.0
    assert scenario.mesh.quadrature_order == 2  # the paper's two-point Gauss rule
    assert float(scenario.sensors.shape.half_width) == 0.1  # dxi = l / 10
    assert float(scenario.sensors.noise_shape.half_width) == 0.1
    xi = np.linspace(0, 1, 11)
    np.testing.assert_allclose(
        process.initial_condition(xi), np.sin(np.pi * xi) * np.exp(-7 * xi**2), rtol=1e-15
    )
    np.testing.assert_array_equal(process.initial_estimate(xi), 0.0)


def test_positions_on_the_admissible_bounds_are_accepted():
    scenario = Scenario(Sensors([0.1, 0.9]))
    np.testing.assert_array_equal(scenario.sensors.positions, [0.1, 0.9])
    assert scenario.sensors.count == 2


def test_tightened_divides_both_tolerances():
    tight = SolverSettings("dopri5", 1e-8, 1e-9, 1234).tightened()
    assert (tight.solver, tight.max_steps) == ("dopri5", 1234)
    assert tight.rtol == pytest.approx(1e-9, rel=1e-15)
    assert tight.atol == pytest.approx(1e-10, rel=1e-15)


# ---------------------------------------------------------------- sensors and scenario


@pytest.mark.parametrize("positions", [[1.2], [-0.3], [0.5, 1.01]])
def test_sensor_outside_the_domain(positions):
    with pytest.raises(ValueError, match=r"positions=.* outside \[0, l\]"):
        Scenario(Sensors(positions))


@pytest.mark.parametrize("positions", [[0.05], [0.5, 0.95], [0.0999]])
def test_sensor_support_leaving_the_domain(positions):
    with pytest.raises(ValueError, match=r"positions=.* too close to the boundary; .*\[0.1, 0.9\]"):
        Scenario(Sensors(positions))


def test_support_check_uses_the_sensors_half_width():
    Scenario(Sensors([0.15], half_width=0.1))
    with pytest.raises(ValueError, match=r"positions=.* \[0.2, 0.8\]"):
        Scenario(Sensors([0.15], half_width=0.2))


@pytest.mark.parametrize("half_width", [0.0, -0.1, NAN, INF])
def test_half_width_must_be_positive_and_finite(half_width):
    with pytest.raises(ValueError, match=r"half_width=.* is invalid: need a finite scalar > 0"):
        Sensors([0.5], half_width=half_width)
    with pytest.raises(ValueError, match=r"half_width=.* is invalid: need a finite scalar > 0"):
        SmoothedBox(half_width)
    with pytest.raises(ValueError, match=r"half_width=.* is invalid: need a finite scalar > 0"):
        QuarticNoiseProfile(half_width)


@pytest.mark.parametrize("half_width", [0.5, 0.7])
def test_half_width_must_be_below_half_the_domain(half_width):
    with pytest.raises(ValueError, match=r"half_width=.* is invalid: need 0 < half_width < l/2"):
        Scenario(Sensors([0.5], half_width=half_width))


def test_half_width_given_twice():
    with pytest.raises(ValueError, match="half_width is given twice"):
        Sensors([0.5], SmoothedBox(0.1), half_width=0.1)


def test_mismatched_half_widths_of_shape_and_noise_shape():
    with pytest.raises(
        ValueError, match=r"noise_shape.half_width=0.2 differs from shape.half_width=0.1"
    ):
        Sensors([0.5], SmoothedBox(0.1), QuarticNoiseProfile(0.2))


def test_empty_sensor_list():
    with pytest.raises(ValueError, match=r"positions=\[\] is invalid: need at least one sensor"):
        Sensors([])


@pytest.mark.parametrize("positions", [[[0.5]], [[0.3, 0.5], [0.4, 0.6]], 0.5])
def test_positions_must_be_one_dimensional(positions):
    with pytest.raises(ValueError, match=r"positions has shape .*: need a 1-D list"):
        Sensors(positions)


@pytest.mark.parametrize("bad", [NAN, INF, -INF])
def test_positions_must_be_finite(bad):
    with pytest.raises(ValueError, match=r"positions=.* is invalid: every value must be finite"):
        Sensors([0.5, bad])


def test_shapes_must_be_shapes():
    with pytest.raises(ValueError, match=r"shape=.* is invalid: need an AbstractShape"):
        Sensors([0.5], shape=lambda xi, s: xi)
    with pytest.raises(ValueError, match=r"noise_shape=.* is invalid: need an AbstractShape"):
        Sensors([0.5], noise_shape="quartic")


@pytest.mark.parametrize("fraction", [-0.1, 1.0, 1.5])
def test_flat_fraction_is_validated(fraction):
    with pytest.raises(ValueError, match=r"flat_fraction=.* is invalid: need 0 <= value < 1"):
        SmoothedBox(0.1, fraction)


@pytest.mark.parametrize("lo, hi", [(0.5, 0.1), (-0.1, 1.0), (0.1, NAN), (0.1, INF)])
def test_noise_levels_are_validated(lo, hi):
    with pytest.raises(ValueError, match=r"sigma_min=.*, sigma_max=.* are invalid"):
        QuarticNoiseProfile(0.1, lo, hi)


def test_policy_must_be_a_guidance():
    with pytest.raises(ValueError, match=r"policy=.* is invalid: need an AbstractGuidance"):
        Scenario(Sensors([0.5]), policy="case2")


@pytest.mark.parametrize("t_final", [0.0, -1.0, NAN, INF])
def test_t_final_is_validated(t_final):
    with pytest.raises(ValueError, match=r"t_final=.* is invalid: need a finite value > 0"):
        Scenario(Sensors([0.5]), t_final=t_final)


@pytest.mark.parametrize("num_saves", [1, 0, -5, 10.0])
def test_num_saves_is_validated(num_saves):
    with pytest.raises(ValueError, match=r"num_saves=.* is invalid: need an integer >= 2"):
        Scenario(Sensors([0.5]), num_saves=num_saves)


# ---------------------------------------------------------------- mesh


@pytest.mark.parametrize("n", [1, 0, -4, 80.0, 2.5, "80"])
def test_mesh_elements_must_be_an_integer_of_at_least_two(n):
    with pytest.raises(ValueError, match=r"n_elements=.* is invalid: need an integer >= 2"):
        Mesh(n)


@pytest.mark.parametrize("order", [0, 1, 65, 2.0])
def test_quadrature_order_is_validated(order):
    with pytest.raises(ValueError, match=r"quadrature_order=.* is invalid: need an integer"):
        Mesh(80, quadrature_order=order)


@pytest.mark.parametrize("length", [0.0, -1.0, NAN, INF])
def test_mesh_length_is_validated(length):
    with pytest.raises(ValueError, match=r"length=.* is invalid: need a finite value > 0"):
        Mesh(80, length)


# ---------------------------------------------------------------- process


@pytest.mark.parametrize("value", [0.0, -1e-3, NAN, INF])
def test_diffusion_must_be_positive_and_finite(value):
    with pytest.raises(
        ValueError, match=r"diffusion \(a1\)=.* is invalid: need a finite scalar > 0"
    ):
        Process(diffusion=value)


@pytest.mark.parametrize("name, label", [("advection", "a2"), ("decay", "a3")])
@pytest.mark.parametrize("value", [NAN, INF, -INF, np.ones(2)])
def test_other_coefficients_must_be_finite_scalars(name, label, value):
    with pytest.raises(
        ValueError, match=rf"{name} \({label}\)=.* is invalid: need a finite scalar"
    ):
        Process(**{name: value})


def test_negative_advection_and_decay_are_allowed():
    process = Process(advection=-0.15, decay=-1e-3)
    assert float(process.advection) == -0.15


@pytest.mark.parametrize("name", ["initial_condition", "initial_estimate"])
def test_initial_fields_must_be_functions(name):
    with pytest.raises(ValueError, match=rf"{name}=.* is invalid: need a function of xi"):
        Process(**{name: "sin"})


# ---------------------------------------------------------------- solver settings


def test_bad_solver_name():
    with pytest.raises(ValueError, match=r"solver='rk4' is invalid: choose one of"):
        SolverSettings(solver="rk4")


@pytest.mark.parametrize("name", ["rtol", "atol"])
@pytest.mark.parametrize("value", [0.0, 1.0, -1e-8, NAN, INF])
def test_tolerances_are_validated(name, value):
    with pytest.raises(ValueError, match=rf"{name}=.* is invalid: need a value in \(0, 1\)"):
        SolverSettings(**{name: value})


@pytest.mark.parametrize("value", [0, -1, 10.5])
def test_max_steps_is_validated(value):
    with pytest.raises(ValueError, match=r"max_steps=.* is invalid: need an integer >= 1"):
        SolverSettings(max_steps=value)


def test_gamma_message_names_the_reverse_option():
    with pytest.raises(ValueError, match=r"gamma=.*chosen with reverse=True"):
        LyapunovGuidance(-1.0)


@pytest.mark.parametrize("value", ["yes", 2, None, 0.5])
def test_reverse_is_true_or_false(value):
    with pytest.raises(ValueError, match=r"reverse=.* is invalid: need True or False"):
        LyapunovGuidance(reverse=value)
    assert bool(LyapunovGuidance(reverse=1).reverse) and not bool(LyapunovGuidance().reverse)
