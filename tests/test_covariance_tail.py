"""The moving-sensor covariance on the slow modes with a quasi-static tail (`head_modes`).

`expected_error` time-steps only the modes slower than `TAIL_RATE` and takes the others'
blocks at their quasi-steady values (`_covariance._QuasiStaticTail`): measured here
against the full modal solve and the nodal Tsit5 solve on the library's mesh.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from jaxsense import (
    Mesh,
    Noise,
    Observer,
    OpenLoopGuidance,
    Scenario,
    Sensors,
    SolverSettings,
    expected_error,
)
from jaxsense._covariance import (
    head_modes,
    initial_second_moment,
    predict,
    second_moment_view,
)
from jaxsense._simulate import planned_scenario
from jaxsense._steps import grid_steps

NOISE = Noise(1e-3, 1e-3)
# An open-loop path, and a faster one like Case 2's first seconds (speeds up to 0.2).
SLOW = OpenLoopGuidance(
    0.1 * np.sin(np.linspace(0.0, 3.0, 11))[None] * np.array([[1.0], [-1.0]]), 0.2
)
FAST = OpenLoopGuidance(
    0.2 * np.cos(np.linspace(0.0, 6.0, 11))[None] * np.array([[-1.0], [1.0]]), 0.2
)


def _solve(scenario: Scenario, modes: int):
    """`predict` as `expected_error` calls it, on `modes` modes (0: all)."""
    view = planned_scenario(second_moment_view(scenario))
    observer = Observer(view)
    end, (traces, _), _ = predict(
        observer,
        view.solver,
        0.0,
        view.t_final,
        initial_second_moment(view),
        view.sensors.positions,
        view.save_times(),
        steps=grid_steps(view),
        modes=modes,
    )
    return end, traces


# One program per mesh and `modes` (the paths below differ only in their knot values).
solve = eqx.filter_jit(_solve)


def test_head_modes_counts_the_modes_slower_than_the_rate():
    # The O(n) pivot count against the generalised eigenvalues of (-A_s, M).
    for elements in (16, 80):
        scenario = Scenario(Sensors([0.5]), mesh=Mesh(elements))
        observer = Observer(scenario)
        system = np.asarray(observer.system.to_dense())
        rates = scipy.linalg.eigh(-0.5 * (system + system.T), np.asarray(observer.mass.to_dense()),
                                  eigvals_only=True)  # fmt: skip
        for rate in (50.0, 200.0, 1e4):
            assert head_modes(scenario, rate) == np.sum(rates < rate), (elements, rate)
    assert head_modes(Scenario(Sensors([0.5]), mesh=Mesh(16))) == 15  # all: 12 a1 / h^2 < 200


@pytest.mark.slow
def test_the_quasi_static_tail_matches_the_full_solve():
    # n = 80 (54 of 79 modes time-stepped), noise, the known initial error; sensors fixed
    # (a path of zero velocities), on the slow path and on the fast one.
    still = OpenLoopGuidance(np.zeros((2, 11)), 0.2)
    base = Scenario(Sensors([0.475, 0.525]), policy=still, t_final=2.0, num_saves=11,
                    noise=NOISE)  # fmt: skip
    modes = head_modes(base)
    assert modes == 54
    for policy in (still, SLOW, FAST):
        scenario = eqx.tree_at(lambda s: s.policy, base, policy)
        full, full_traces = solve(scenario, 0)
        head, head_traces = solve(scenario, modes)
        relative = abs(float(head["cost"] / full["cost"]) - 1.0)
        assert relative < 1e-6, relative  # measured 1.1e-7 (fixed), 1.6e-7, 2.4e-7
        # Save by save the tail's initial transient is missing (it is in the integral):
        # from t = 0.2 on below 1e-5.
        np.testing.assert_allclose(head_traces[1:], full_traces[1:], rtol=1e-5)
        np.testing.assert_allclose(head["positions"], full["positions"], rtol=1e-14)


@pytest.mark.slow
def test_the_default_moving_sensor_solve_matches_the_nodal_solve():
    # expected_error takes the quasi-static tail by default at n = 80; Tsit5 in the nodal
    # basis at rtol 1e-10 solves the whole equation.
    scenario = Scenario(Sensors([0.475, 0.525]), policy=FAST, t_final=1.0, num_saves=11,
                        noise=NOISE)  # fmt: skip
    nodal = expected_error(eqx.tree_at(lambda s: s.solver, scenario, SolverSettings("tsit5")))
    fast = expected_error(scenario)
    np.testing.assert_allclose(
        fast.integrated_expected_error, nodal.integrated_expected_error, rtol=1e-6
    )


@pytest.mark.slow
def test_quasi_static_tail_gradient_matches_central_differences():
    # n = 12 with the rate lowered to 4: some modes stepped, the rest quasi-static. The
    # gradient of the truncated model itself, against its own central differences.
    scenario = Scenario(Sensors([0.45, 0.6]), mesh=Mesh(12), policy=FAST, t_final=0.4,
                        num_saves=3, noise=NOISE)  # fmt: skip
    modes = head_modes(scenario, 4.0)
    assert 0 < modes < 11

    def cost(positions):
        s = eqx.tree_at(lambda s: s.sensors.positions, scenario, positions)
        return _solve(s, modes)[0]["cost"]

    positions = jnp.asarray([0.45, 0.6])
    grad = jax.jit(jax.grad(cost))(positions)
    value = jax.jit(cost)
    step = 1e-5
    for i in range(2):
        e = jnp.zeros(2).at[i].set(step)
        central = (value(positions + e) - value(positions - e)) / (2 * step)
        np.testing.assert_allclose(grad[i], central, rtol=1e-6)
