"""The study's names and defaults, in plain Python (no JAX): `StudyConfig` is the one
source of the defaults of the paper study, the comparison and the command line, whose
options are generated from its fields. Kept free of heavy imports so that
`jaxsense --help` and argument errors answer at once.
"""

from __future__ import annotations

import dataclasses

# Every solver name `SolverSettings` accepts (checked against its classes in `_problem`).
SOLVERS = ("etdrk4", "lawson4", "lawson3", "tsit5", "dopri5", "dopri8", "kvaerno5")

POLICIES = ("fixed", "case1", "case2", "case2-reversed")  # the paper's study
# Every policy a scenario can be given by name. "case1-window": Case 1 with no jump longer
# than max_speed * switch_period (SwitchingGuidance(max_speed=...); not in the paper; at
# the defaults, 0.2 * 0.5 = dxi, it is the paper's Case 1: give a shorter --switch-period).
GUIDANCE_POLICIES = (*POLICIES, "case1-window", "rhc")
POLICY_LABELS = {
    "fixed": "fixed",
    "case1": "Case 1 (3.5)",
    "case1-window": "Case 1, jumps <= v_max dt (not in paper)",
    "case2": "Case 2 (3.16), as printed",
    "case2-reversed": "Case 2, reversed sign (not in paper)",
    "rhc": "receding-horizon gradient guidance (not in paper)",
}
SENSOR_LAYOUTS = {"one sensor": (0.5,), "two sensors": (0.475, 0.525)}


def _param(default, help: str, *, kind: str, minimum: int | None = None, choices=None):
    """A `StudyConfig` field that is also a command-line option (`--name-with-dashes`):
    `kind` is what the option accepts ("positive", "nonnegative", "finite" floats,
    "integer" >= `minimum`, or one of `choices`); the CLI is generated from these."""
    metadata = {"help": help, "kind": kind, "minimum": minimum, "choices": choices}
    return dataclasses.field(default=default, metadata=metadata)


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """Every parameter of the section-4 study. Paper values unless marked otherwise.

    This is the one source of the defaults: the options of `jaxsense` are generated from
    the fields declared with `_param` (name, type, default, allowed range, help).
    """

    diffusion: float = _param(5e-3, "a1 (paper)", kind="positive")
    advection: float = _param(0.15, "a2 (paper)", kind="finite")
    decay: float = _param(3e-3, "a3 (paper)", kind="finite")
    length: float = 1.0  # l, paper
    half_width: float = _param(0.1, "sensor half-support dxi = l/10 (paper)", kind="positive")
    flat_fraction: float = 0.6  # c = 1 on |xi - s| <= 0.6 dxi, paper
    sigma_min: float = 0.1  # d at the sensor centre; not stated (unused without noise)
    sigma_max: float = 1.0  # d outside the support; not stated (unused without noise)
    elements: int = _param(
        80, "number n of P1 elements, n - 1 unknowns (paper)", kind="integer", minimum=2
    )
    quadrature: int = _param(
        2, "Gauss-Legendre points per element for every integral (paper)", kind="integer",
        minimum=2,
    )  # fmt: skip
    sensor_rule: str = "gauss"  # the paper's composite rule for the sensor integrals too
    t_final: float = _param(
        10.0, "final time T (not stated: 1.5 transport times l/a2)", kind="positive"
    )
    saves: int = _param(
        201, "number K of uniform save times from 0 to T inclusive", kind="integer", minimum=2
    )
    gamma: float = _param(1.0, "Case 2 gain gamma >= 0 of (3.16) (not stated)", kind="finite")
    switch_period: float = _param(
        0.5, "Case 1 switching period dt of (3.5) (not stated: dxi/period = 0.2 > a2)",
        kind="positive",
    )  # fmt: skip
    search_points: int = _param(
        201, "Case 1 argmax grid: odd number of candidates over the support (spacing dxi/100)",
        kind="integer", minimum=3,
    )  # fmt: skip
    solver: str = _param(
        "tsit5", "time integrator (SolverSettings.solver)", kind="choice", choices=SOLVERS
    )
    rtol: float = _param(1e-10, "relative tolerance of the adaptive solvers", kind="positive")
    atol: float = _param(1e-12, "absolute tolerance of the adaptive solvers", kind="positive")
    profile_times: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)  # Figure 4.3 snapshots
    # The noisy study (not in the paper's section 4; see docs/reproduction.md, "Noise").
    process_noise: float = _param(
        1e-3, "intensity q of the process noise b1 w(t), b1 = 1", kind="nonnegative"
    )
    measurement_noise: float = _param(
        1e-3, "intensity r of each sensor's noise v_k(t)", kind="nonnegative"
    )
    noise_step: float = _param(
        0.005, "fixed step of the SDE solver (GeneralShARK)", kind="positive"
    )
    sample_window: float = _param(
        0.05, "Case 1: window over which a sensor averages its noisy output", kind="positive"
    )
    runs: int = _param(256, "Monte Carlo runs per policy (and layout)", kind="integer", minimum=2)
    seed: int = _param(0, "integer seed of the noise", kind="integer")
    # Gradient-based guidance (not in the paper; see docs/gradient_guidance.md).
    max_speed: float = _param(
        0.2, "speed limit v_max of the rhc policy (and of every moving policy in compare)",
        kind="positive",
    )  # fmt: skip
    rhc_update_period: float = 0.5  # receding horizon: plan every 0.5 s ...
    rhc_horizon_updates: int = 4  # ... over a 2 s horizon ...
    rhc_iterations: int = 10  # ... with 10 Adam steps ...
    rhc_learning_rate: float = 0.1  # ... on u, v = v_max tanh(u)
    model_elements: int = _param(
        40, "elements of the reduced model that rhc predicts with and compare designs on",
        kind="integer", minimum=2,
    )  # fmt: skip

    def as_dict(self) -> dict:
        """JSON-ready copy (tuples become lists)."""
        return {
            k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()
        }


@dataclasses.dataclass(frozen=True)
class DesignSettings:
    """Optimiser settings of the designs (not in the paper)."""

    placement_iterations: int = 25
    placement_learning_rate: float = 0.01  # in units of length
    path_knots: int = 21  # one velocity knot every T/20 = 0.5 s
    path_iterations: int = 40
    path_learning_rate: float = 0.1  # on u, v = v_max tanh(u)
